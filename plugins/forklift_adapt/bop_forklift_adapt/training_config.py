"""How the forklift's skills are trained (the oracle layout, phases, model sizes).

One place to tune skill learning for the forklift; :func:`forklift_training_config` is
what ``bop demo forklift`` and the benchmarks use. Why each setting (measured on the
10-demonstration run, see the task report):

- **planar observation** (:data:`PLANAR_AXES_BY_LABEL`, :data:`PLANAR_ROTATION_AXES`): the
  pallet map's height and tilt carry centimetre noise (a pallet 2.7 cm "lower" than it is
  looked exactly like a lifted one, so the load lifted at once); the fork height comes
  exactly from the places, whose relative ``z`` is minus the tip height;
- **normalization floor** (:data:`OBSERVATION_MIN_HALF_RANGE`): a dimension that barely
  varies in the demonstrations is not blown up to ``[-1, 1]``;
- **trimmed approach** (:data:`TRIMMED_PHASES`): the operator's unload starts with a
  Hybrid A* re-plan of the approach by the navigation module even when the forklift
  already stands within a few centimetres of the pre-drop pose (10 of 10 unload
  demonstrations back up and come forward again); those maneuvers are not a function of
  the pose and the learned skill averaged them into aimless swerving. The unload is
  learned from the line drive on (place) and starts with it. The load's approach is
  recorded as one navigation goal instead (``OperatorVariability.approach_as_goal``): its
  goal phase asks the navigation module for the pre-insertion pose, in the pallet's
  frame, and the line drive (align) starts from there as in the demonstrations;
- **anchored actions** (:mod:`bop_core.skills.anchored`): the policy predicts the fork-tip
  target in the frame of the pallet (load), the drop-off place (unload) or the target place
  (navigate), where the operator's line drives ask for one target (on the centre line,
  heading along it) whatever the offset; in the fork-tip frame the same drives ask for a
  different lateral reference at every offset, and 10 demonstrations left the held-out
  ``dy`` error at 4 cm, more than the 6 cm pocket clearance allows; the fork height is the
  target height above the place (a per-period ``dz`` integrated the network's bias and set
  a carried pallet down 1 m short of its drop-off);
- **navigate at the navigation reference level** (:data:`~bop_forklift_adapt.control.
  reference.NAVIGATION_LEVEL`, paper 4.2.2's K = 2): its demonstrations record the goal
  the operator drove to, and the skill learns that goal in the target place's frame
  (absolute ``x_A``); the platform's navigation module drives there. Learned per period
  (the path tracker's carrot), 10 demonstrations over a dozen routes with reverse segments
  never reached a goal: the policy hovered 1-2 m off it or reversed, every trial;
- **action chunks** (``horizon`` 16, 8 executed): the sub-policy commits to a motion
  instead of re-drawing a mode every period;
- **corrective copies** (:class:`~bop_core.skills.corrective.CorrectiveAugmentation`,
  lateral and heading offsets only: an along-track offset would teach to drive back to
  where the demonstration was at that time);
- **one phase** per default-level part: navigate, load (after its goal phase, the
  approach), two for unload (place | lower + retract): on the load the change points
  still split inside the line drive in a third of the demonstrations, so more load
  phases would train termination on inconsistent events (5 demonstrations, load in 2
  phases: 4 of the first 16 cycles never finished the load);
- **change points on the drive and the lift** (:data:`SEGMENTATION_CHANNELS`, ``dx`` and
  ``dz``): on all five reference entries the unload's cut fell half-way through the
  retract in half of the demonstrations (the side shift re-centres there, a step in
  ``dy`` and ``dtheta``), and the place phase learned to lower the pallet itself and
  often never terminated (the dominant failure at 5 demonstrations); on ``dx`` and ``dz``
  every unload is cut 2-4 samples before the set-down;
- **per-phase anchors** (``AnchoredActions.per_phase``): the unload's place phase steers
  the carried pallet onto the drop-off; its lower + retract phase no longer steers the
  pallet it has set down (still in the drop-off's frame). Steering the set-down pallet,
  the retract turned it back to the place's heading and pushed it 8-16 cm sideways;
  anchored to the pallet itself, 14-45 cm. On the 10-demonstration run (10 trials): 0 %
  strong / 50 % soft before, 10 % / 80 % with it; forcing the retract's lateral and
  heading targets relative (``anchor_relative_pose``) gave 20 % / 80 %, but the data rule
  does not pick it there (spreads 4.1 cm / 1.0 deg relative against 5.1 cm / 0.65 deg);
- **demonstrated line** (``AnchoredActions.mean_line``): the unload's place phase
  steers the pallet to the mean of the lines the demonstrations settled on (each
  operator puts it where its own estimate of the pallet on the forks says, 10 cm to one
  side to 4 cm to the other of the drop-off's line in the 5-demonstration run); the
  network reproduced the nearest demonstration's line (set-downs up to 12 cm aside);
- **held line** (``AnchoredActions.hold_pose``): the unload's retract keeps the lateral
  and heading target the place phase left (within 5 mm / 0.03 deg of constant in each
  demonstration, 4.7 cm / 0.6 deg over them). Predicted, the lateral error moved the side
  shift by up to 7 cm while the tines were still in the pockets (4 of 20 cycles pushed
  a centre or side block at 1275 N);
- **envelope** (``AnchoredActions.x_envelope``): the fork tip never goes deeper into the
  pallet (nor the carried pallet past the drop-off) than in any demonstration (1.133 m
  on the 10-demonstration run; the backrest touches at 1.145 m). The load's stop line
  was predicted up to 1.35 m deep near the end of the insertion. 20 trials on one run:
  75 % / 80 % strong / soft without it, 75 % / 95 % with 1 cm of margin, 95 % / 95 %
  without margin;
- **first stop** (``AnchoredActions.stop_range``): until the fork tip first reaches the
  range of the demonstrations' insertion depths (1.07-1.13 m at 10 demonstrations) the
  load's stop line is kept inside it. The network's stop line spread 0.4-1.8 m over one
  insertion; three of 50 loads at 10 demonstrations stopped at 0.95-0.97 m, lifted the
  pallet on the tines' front part, and the unload never set it down. With the
  executor's approach line (``ExecutorConfig.hold_line_near_stop`` at
  ``experiments.APPROACH_LINE_REACH``: no side shift over the last 50 cm of an
  insertion, where three other loads asked for 3-7 cm more and struck the pallet's
  blocks), the same 10-demonstration skills (50 cycles, 20 long-horizon tasks) went
  from 88 % strong and 16/20 to 98 % and 19/20 (94 % and 18/20 with the line alone, held
  over 15 cm);
- **stop line** (``AnchoredActions.stop_line``): the policy also predicts where the line
  drive under way ends and never advances past it. The network's advance did not slow
  down at the insertion depth (it predicted 2 cm per period at the stop on its own
  training data), so loads drove the backrest into the pallet; the stop is one constant
  per line drive, which it learns to a centimetre or two;
- **consensus of 16 draws** (:data:`CONSENSUS`): one draw's lateral target spread 2.5 cm
  at a fixed observation, more than a third of the pocket clearance; the consensus spread
  0.9 cm. Alone it scored lower (the majority of draws keeps advancing at the stop, where
  a single draw sometimes stops); with the stop line it scored higher. On one
  10-demonstration run (20 trials, strong / soft): 5 % / 75 % without either, 25 % / 50 %
  with the stop line, 40 % / 60 % with both (4 of 16 draws averaged); on a second run,
  with the executor confirming each operator's effects, 40 % / 70 % with 4 of 16 and
  60 % / 70 % with 8 of 16;
- **sizes**: diffusion 3000 steps and the small termination predictor keep the training of
  all phases near 3 minutes on a shared 2-core CPU; inference on one thread
  (``inference_threads``) keeps a control period near 5 ms.
"""

from __future__ import annotations

import math
from typing import Any

from bop_core.segmentation import SegmentationConfig
from bop_core.skills.anchored import AnchoredActions
from bop_core.training import TrainingConfig
from bop_forklift_adapt.control.reference import NAVIGATION_LEVEL

#: Phases per skill: navigate is one motion; load is one line drive in + lift + retract
#: (the change points do not place the lift consistently); unload is place | lower +
#: retract.
FORKLIFT_PHASES = {"navigate": 1, "load_pallet": 1, "unload_pallet": 2}
#: Control-reference entries the change points are detected on: the drive ``dx`` and the
#: lift ``dz`` (module docstring; the steering entries step inside a retract).
SEGMENTATION_CHANNELS = (0, 3)
#: Firing thresholds of single phases (``TrainingConfig.termination_thresholds``); none:
#: every phase fires at 0.5. The unload's place phase sets the pallet down where it ends:
#: at 0.5 its predictor fired while the forklift still advanced 3 cm per period (5 of 20
#: pallets set down 10.0-11.4 cm off). 0.85 cured that but fired late: after the set-down
#: the phase kept steering the pallet it no longer held, and the side shift pushed a block
#: (8 of 20 cycles soft only). The forklift's executor now lets a phase hand over only
#: once its motion has ended (``ExecutorConfig.handover_at_rest``,
#: :func:`~bop_forklift_adapt.experiments.executor_config`), so 0.5 is safe: on one
#: 10-demonstration run (20 trials) 45 % / 90 % strong / soft at 0.85, 75 % / 80 % at 0.5.
PHASE_THRESHOLDS: dict[str, dict[int, float]] = {}
#: Recorded phases of the operator's controller that re-plan the approach with the
#: navigation module per period (``Demonstration.metadata["phases"]``); skills are learned
#: after them. The load records its first approach as a navigation goal
#: (``approach_goal``, kept: it is the load's goal phase); a load's ``retry`` (a second
#: approach after backing off a misaligned line drive) is not trimmed, since that would
#: also cut the goal phase before it.
TRIMMED_PHASES = ("approach",)
#: Smallest half range (m, or unitless for rotation entries) of the observation
#: normalization: dims that barely vary in the demonstrations stay small inputs.
OBSERVATION_MIN_HALF_RANGE = 0.05
#: The yaw entries of the 6d relative rotation (cos, sin of the relative heading): the
#: forklift and what it handles stay level, so the other entries are constant up to the
#: pallet map's tilt noise.
PLANAR_ROTATION_AXES = ("r00", "r10")
#: Pallets are seen in the plane only: the map's pallet height is centimetre noise, the
#: fork height comes exactly from the places (their relative z is minus the tip height).
PLANAR_AXES_BY_LABEL = {"pallet": ("x", "y")}
#: The control reference's planar target ``(dx, dy, dtheta)`` (fork-tip frame), anchored
#: in the frame of the entity each skill acts on.
REFERENCE_POSE_DIMS = (0, 1, 2)
#: The reference's fork height change ``dz``: anchored as the target height above a place.
REFERENCE_HEIGHT_DIM = 3
#: Chunks drawn per policy call and how many of them around the medoid are averaged
#: (:func:`bop_core.skills.diffusion.consensus_chunk`): one draw's lateral target spread
#: 2.5 cm (the pockets leave 6.4 cm), the mean of 4 of 16 draws 0.9 cm; with 8 of 16 the
#: unload's stop line is steadier too (20 trials: 40 % / 70 % -> 60 % / 70 %).
CONSENSUS = dict(consensus_samples=16, consensus_neighbours=8)
#: Corrective copies per demonstration and their offsets (m, m, rad): lateral and heading.
CORRECTIVE = dict(copies=4, sigma=(0.0, 0.2, math.radians(11.5)))


def forklift_training_config(seed: int = 0, *, small: bool = False, **overrides: Any
                             ) -> TrainingConfig:
    """Skill training for the forklift's demonstrations (module docstring).

    Channels: ``ee_pose`` (the fork-tip frame) and ``pose.<entity>``; every entity is seen
    with its relative transform to the fork tip (the vehicle steers in its own frame, so
    it must see its heading error; :func:`bop_core.oracle.build_layout`), in the plane for
    pallets. ``small`` gives the tiny CI networks of :meth:`TrainingConfig.small` (same
    observation, phases and data; fewer steps, no corrective copies). ``overrides`` replace
    top-level fields (a ``diffusion`` / ``termination`` dict replaces the whole dict).
    """
    robust = dict(observation_min_half_range=OBSERVATION_MIN_HALF_RANGE, inference_threads=1)
    chunks = dict(horizon=16, n_action_steps=8, **CONSENSUS)
    common: dict[str, Any] = dict(
        ee_channel="ee_pose", pose_prefix="pose.", relative_transform="all",
        rotation_encoding="6d", rotation_axes=PLANAR_ROTATION_AXES,
        axes_by_label=dict(PLANAR_AXES_BY_LABEL), trim_leading_phases=TRIMMED_PHASES,
        segmentation=SegmentationConfig(min_size=5, smoothing=5,
                                        channels=SEGMENTATION_CHANNELS),
        n_phases=dict(FORKLIFT_PHASES), phase_overlap=4, threads=1,
        termination_thresholds={name: dict(phases)
                                for name, phases in PHASE_THRESHOLDS.items()},
        anchored_actions=AnchoredActions(enabled=True, pose_dims=REFERENCE_POSE_DIMS,
                                         height_dim=REFERENCE_HEIGHT_DIM,
                                         goal_levels=(NAVIGATION_LEVEL,), per_phase=True,
                                         stop_line=True, hold_pose=True, x_envelope=True,
                                         mean_line=True, stop_range=True))
    if small:
        tiny = TrainingConfig.small(seed=seed)
        common.update(diffusion={**tiny.diffusion, **robust, **chunks},
                      termination={**tiny.termination, **robust})
        common.update(overrides)
        return TrainingConfig.small(seed=seed, **common)
    base: dict[str, Any] = dict(
        seed=seed, corrective=dict(CORRECTIVE),
        diffusion=dict(hidden_dim=128, n_blocks=3, step_embedding_dim=64,
                       training_steps=3000, batch_size=256, learning_rate=1e-3,
                       **robust, **chunks),
        termination=dict(window=16, hidden_dim=32, layers=1, heads=2, delta=6,
                         training_steps=400, batch_size=128, learning_rate=2e-3, **robust))
    base.update(common)
    base.update(overrides)
    return TrainingConfig(**base)
