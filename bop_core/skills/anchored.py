"""Anchored actions: planar control references re-expressed in the frame of an entity.

A platform whose control reference holds a planar target pose relative to the end
effector (e.g. the forklift's ``[dx, dy, dtheta, ...]``: the fork-tip target of the next
control period in the fork-tip frame) makes a policy learn, from few demonstrations, a
function it only sees at a handful of relative poses: "steer toward the pallet's centre
line" is a different ``dy`` for every lateral offset. Expressed in the frame of the entity
the skill acts on (the *anchor*), the same demonstrations ask for almost one target: on the
pallet's centre line, heading along it. This module converts both ways:

- training (:func:`policy_targets`): ``T_A_target = T_W_A^-1 T_W_ee (dx, dy, dtheta)``, the
  target's planar pose in the anchor frame ``A``, as the advance along the anchor's x axis
  ``x_A(target) - x_A(ee)`` (m), the absolute lateral position ``y_A`` (m) and
  ``cos theta_A, sin theta_A`` (continuous where the heading wraps), followed by the other
  active action dims unchanged. The advance is incremental because a reference's distance
  is also its speed (a few centimetres per period): an absolute ``x_A`` would carry the
  network's error over the whole approach length into the speed. A *goal-level* reference
  (``AnchoredActions.goal_levels``: the layout's ``reference_level`` is a goal for a
  planner, such as the forklift's navigation module) keeps the absolute ``x_A``
  (``ObservationLayout.anchor_x_absolute``): a goal is one place whatever the robot's
  distance to it;
- execution (:func:`decode_policy_action`): the same target read back into the end-effector
  frame with the *current* poses of the end effector and the anchor, so an action chunk
  keeps pointing at the same place in the anchor's frame while the robot moves.

Stop line (``AnchoredActions.stop_line``, ``ObservationLayout.anchor_stop_line``). An
advance says how fast to go, not where to stop, and a stop point the observation pins
down only to a centimetre (a fork insertion ends 5 cm before the backrest meets the
pallet) is a step the network smooths over: it kept advancing through the stop. With the
stop line the policy also predicts, as its last entry, the anchored ``x`` of the
controlled frame where the straight motion under way ends (:func:`motion_stops`: the
next step at which the advance stops or reverses; the current ``x`` when it stands still;
with an anchor that rides along, such as a lifted pallet, where the motion would end were
the anchor to stay put), which is one constant over a whole line drive, and the executor
clips the advance so the target never passes it (:func:`decode_policy_action`). Ignored in
a layout with the absolute ``x_A`` (a goal is its own stop).

Held entity. When the skill starts with an entity on the end effector (an unload: the
pallet on the forks), the target is that entity's pose in the anchor frame (where the
pallet should go: onto the place line, whatever its offset on the forks) and the end
effector's target follows from their current relative pose, at training and at run time.

Height (``AnchoredActions.height_dim``, e.g. the forklift's ``dz``). A height *change* per
period integrates the network's error (a bias of 3 mm per period lowers a carried pallet
10 cm in 30 periods); anchored, the entry is the target height above the *height anchor*,
an entity that stays put in every demonstration (a place), ``z_ee + dz - z_H``, and is
decoded back with the current heights, so holding a height is predicting a constant.

Planar means ``(x, y, yaw)`` in the world's ground plane: yaw is the heading of a frame's
x axis (``atan2(R[1, 0], R[0, 0])``, a small pitch such as a mast tilt is ignored), and the
references' pose dims compose as planar poses. 6-DoF anchoring is not implemented.

The anchor of an operator (:func:`choose_anchor`) is one of its entities that the end
effector does *not* carry at the start of its demonstrations, preferring the one the skill
moves: for a load the pallet, for an unload the drop-off place (the pallet rides on the
forks), for a navigation its target (the place nearest where it ends).
The choice is stored in the layout (``ObservationLayout.action_anchor``) with the pose
dims (``anchor_pose_dims``), so the executor decodes what the policy was trained on.

Per phase (``AnchoredActions.per_phase``, :func:`choose_phase_anchors`). The phases of an
automaton may act differently: an unload steers the carried pallet onto the drop-off,
then backs the forks out of the pallet it has set down. Each phase then gets its own
anchor, held entity and height anchor (``ObservationLayout.phase_anchors``), and a phase
whose lateral and heading targets are much more constant as *changes* from the current
pose than as absolute values (a retract holds whatever line it is on) encodes them that
way (``anchor_relative_pose``). The executor decodes each step with its phase's
entry, and each phase's sub-policy is trained on the demonstrations encoded as it acts.

Held line (``AnchoredActions.hold_pose``, ``PhaseAnchor.anchor_hold_pose``). A later phase
whose lateral and heading targets stay constant within every demonstration while they
differ between demonstrations (a retract backs out on whatever line the forks stand on:
within 5 mm of it in each forklift demonstration, spread 4.7 cm over them) asks the
network for a value only the previous phase knows exactly; predicted, its error of a few
centimetres moved the side shift while the tines were still in the pockets. Such a phase
(within-demonstration spread at most :data:`HOLD_SPREAD_RATIO` of the overall spread,
lateral and heading) holds them: the executor keeps the lateral and heading of the
target the previous phase last sent, in the new phase's anchor frame
(:func:`held_line`), and the policy's lateral and heading entries are ignored
(:func:`decode_policy_action` with ``hold``); its advance and stop line still drive.

Demonstrated line (``AnchoredActions.mean_line``, ``PhaseAnchor.anchor_line`` and
``anchor_stop``). A line drive whose lateral and heading targets settle on one line in
every demonstration, a different one in each, follows a line that nothing in the
observation explains: a forklift operator puts the pallet on the drop-off's line as its
own estimate of the pallet on the forks has it (5 demonstrations' pallets ended 10 cm to
one side to 4 cm to the other), and each demonstration keeps to its line once on it. A
network conditioned on the observation reproduces whichever demonstration's line is
nearest. Such a phase (not a goal, not held, not relative; the held-line criterion over
the second half of each demonstration's phase) steers to the mean line instead, the
average of each demonstration's median lateral target and heading there
(:func:`demonstrated_line`); the policy's lateral and heading entries are ignored
(:func:`decode_policy_action`). Its stop line likewise: a line drive that stops at one
place in each demonstration (the same criterion on the stop-line labels) stops at the
mean of those places, not where the network's stop line says (set-downs 13 cm short and
10 cm long at 5 demonstrations, whose own lay within 2 cm of the drop-off); its advance
still drives.

Envelope (``AnchoredActions.x_envelope``, ``anchor_x_range``). The controlled frame's
anchored ``x`` stays, in every demonstration, within a range (a fork tip never deeper
than 1.133 m into a pallet whose backrest contact starts at 1.145 m); the executor never
advances it out of that range plus :data:`X_RANGE_MARGIN` (:func:`x_range`). A stop line
predicted a few centimetres too deep (the network's draws spread most at the end of a
drive) then cannot push the backrest into the pallet.

Approach (:data:`APPROACH_FRACTION`). A control reference is a displacement for one
control period, and a controller that turns it into a speed (the forklift's: advance /
period, reached with its acceleration limit) arrives at a line at the speed of the last
full advance. Cut only at the line, a learned load that asked for 2-9 cm per period up to
its envelope's end came in at 0.26 m/s and ran 2.6-3.4 cm past it, into the backrest's
contact 1.5 cm beyond (the 30-demonstration run: 1275 N in 4 of 6 traced loads). Each
decoded advance towards the envelope's end therefore covers at most this fraction of the
room left, so the drive slows geometrically over its last centimetres and stops there:
the speed it asks for is then ``fraction / period`` times the room, and following that
takes a deceleration of ``fraction / period`` times the speed (0.8 m/s^2 at 0.26 m/s with
the forklift's 0.3 and 0.1 s, within its 1 m/s^2). Stop lines keep the plain cut: a stop
line is where the demonstrations stop, reached at their own pace; the envelope's end is
the deepest any of them went, a limit not to be reached at speed.

First stop (``AnchoredActions.stop_range``, ``anchor_stop_range``, :func:`first_stop_range`).
How far a phase's motion goes in its first direction (a fork insertion's depth, however
the operator paused or realigned on the way) lies within a few centimetres over the
demonstrations (1.07-1.13 m at 10 forklift demonstrations), while the network's stop
line still spreads (0.4-1.8 m over one insertion): learned loads stopped 13-16 cm short
of the shallowest demonstration, lifted the pallet on the tines' front part, and the
unload, which had never seen the pallet that far forward on the forks, never set it
down. Until the controlled frame first reaches the range of the demonstrations' first
stops, the executor keeps the stop line within it; from then on, and once the policy
advances away from the range, the policy's own stop line drives (the back-out after a
lift). A phase with a demonstrated stop (``anchor_stop``) has no need of it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_core.oracle import OracleError

#: Entries of the anchored pose block in the policy's action vector (the first is
#: ``x_anchor`` in a layout with ``anchor_x_absolute``).
ANCHORED_POSE_NAMES = ("advance_x_anchor", "y_anchor", "cos_heading_anchor",
                       "sin_heading_anchor")
#: Name of the last policy action entry of a layout with ``anchor_stop_line``.
STOP_LINE_NAME = "stop_x_anchor"
#: An advance smaller than this (m per control period) counts as standing still when the
#: stop line's labels are computed (:func:`motion_stops`).
STILL_ADVANCE = 2e-3
#: A later phase holds its line when the mean within-demonstration standard deviation of
#: its lateral and heading targets is at most this fraction of their overall one.
HOLD_SPREAD_RATIO = 0.25
#: Room (m) added on both sides of the demonstrated anchored ``x`` range (``x_envelope``).
#: None: the range already holds the operators' own overshoot, and a tip allowed 1 cm
#: deeper than the deepest demonstration still touched the forklift's backrest (the
#: vehicle runs on a little past its target).
X_RANGE_MARGIN = 0.0
#: The largest fraction of the room left to the end of the ``x`` envelope that one
#: decoded advance covers (module docstring, "Approach").
APPROACH_FRACTION = 0.3


class AnchoredActions(BaseModel):
    """Whether and how training anchors the actions (module docstring).

    ``pose_dims`` are the control-reference entries that form the planar target
    ``(x, y, yaw)`` in the end-effector frame (m, m, rad). An entity counts as carried at
    a demonstration's start when it moves along over the first ``carried_travel`` metres
    the end effector moves (:func:`carried_at_start`); one that moves less than
    ``carried_tolerance`` (m) in a whole demonstration stays put. ``anchors`` overrides
    the choice per operator name (the entity, e.g. ``"?x2"``); the operators named in
    ``skip`` keep their actions in the end-effector frame.
    ``height_dim`` (an action entry that changes the end effector's height, m) is encoded
    as the target height above the height anchor (module docstring); ``None`` leaves it.
    ``steer_held``: the target is the held entity's when the skill starts holding one.
    ``goal_levels``: reference levels (``Demonstration.metadata["reference_level"]``)
    whose actions are goals, anchored with the absolute ``x_A`` (module docstring).
    ``per_phase``: each phase of a multi-phase automaton chooses its own anchor, held
    entity, height anchor and absolute or relative pose targets
    (:func:`choose_phase_anchors`). ``stop_line``: the policy also predicts where the
    motion under way ends, and the executor never advances past it (module docstring).
    ``hold_pose``: with ``per_phase``, a later phase that keeps its lateral and heading
    targets constant in every demonstration holds them where the previous phase left
    the target ("Held line"). ``x_envelope``: the executor keeps the controlled frame's
    anchored ``x`` within the range of the demonstrations ("Envelope"). ``mean_line``:
    with ``per_phase``, a phase that holds no earlier line but settles its lateral and
    heading targets on one line in every demonstration steers to their mean over the
    demonstrations ("Demonstrated line"). ``stop_range``: with ``per_phase`` and
    ``stop_line``, a phase without a demonstrated stop keeps its stop line within the
    range of how far the demonstrations went in their first direction until it gets
    there ("First stop").
    """

    model_config = ConfigDict(frozen=True, extra="forbid")
    enabled: bool = False
    pose_dims: tuple[int, int, int] = (0, 1, 2)
    carried_travel: float = Field(0.2, gt=0)
    carried_tolerance: float = Field(0.02, gt=0)
    anchors: dict[str, str] = {}
    skip: tuple[str, ...] = ()
    height_dim: int | None = None
    steer_held: bool = True
    goal_levels: tuple[str, ...] = ()
    per_phase: bool = False
    stop_line: bool = False
    hold_pose: bool = False
    mean_line: bool = False
    x_envelope: bool = False
    stop_range: bool = False


def planar_poses(stack: np.ndarray) -> np.ndarray:
    """``(N, 3)`` planar ``(x, y, yaw)`` (m, m, rad) of world poses ``(N, 4, 4)``."""
    poses = np.asarray(stack, dtype=float).reshape(-1, 4, 4)
    return np.stack([poses[:, 0, 3], poses[:, 1, 3],
                     np.arctan2(poses[:, 1, 0], poses[:, 0, 0])], axis=1)


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Planar ``a (+) b`` row-wise for ``(N, 3)`` arrays."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.stack([a[:, 0] + c * b[:, 0] - s * b[:, 1], a[:, 1] + s * b[:, 0] + c * b[:, 1],
                     a[:, 2] + b[:, 2]], axis=1)


def _relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Planar ``a^-1 (+) b`` row-wise (``b`` in the frame of ``a``), yaw wrapped."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    yaw = b[:, 2] - a[:, 2]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, np.arctan2(np.sin(yaw), np.cos(yaw))],
                    axis=1)


def _plain_dims(active: Sequence[int], pose_dims: Sequence[int]) -> list[int]:
    return [d for d in active if d not in pose_dims]


def check_pose_dims(operator: str, active: Sequence[int], pose_dims: Sequence[int]) -> None:
    """Raise :class:`OracleError` unless every pose dim is an active action dim."""
    missing = [d for d in pose_dims if d not in active]
    if missing:
        raise OracleError(f"operator {operator!r}: anchored pose dims {tuple(pose_dims)} are "
                          f"not all active (active {tuple(active)}, missing {missing}); "
                          "turn anchored actions off for it or demonstrate planar motion")


def policy_action_size(layout) -> int:
    """Size of the policy's action vector for ``layout`` (one more than the active dims
    when the layout anchors its actions: the heading becomes ``cos, sin``; one more with
    the stop line)."""
    if not layout.action_anchor:
        return layout.reduced_action_size
    return layout.reduced_action_size + 1 + (1 if layout.anchor_stop_line else 0)


def motion_stops(along: np.ndarray, advance: np.ndarray, still: float = STILL_ADVANCE,
                 anchor_travel: np.ndarray | None = None) -> np.ndarray:
    """The stop line's labels ``(T,)``: for each step, the anchored ``x`` (m) where the
    straight motion under way ends.

    ``along (T,)`` is the controlled frame's anchored ``x`` at each step and ``advance
    (T,)`` the advance commanded there. A step whose ``|advance|`` is below ``still`` stands
    still and its stop is where it is. A moving step's run ends at the first later step
    that stands still or moves the other way (or with the demonstration); its stop is
    ``along`` there, or, when the anchor moved along with the controlled frame so that
    ``along`` changed by less than half the advances commanded (a carried pallet as the
    anchor), ``along`` now plus the advances still to come: where the motion would end if
    the anchor stayed put. ``anchor_travel (T,)`` (the anchor's cumulative path in the
    world, m) restricts that case to runs in which the anchor did move at least half as
    far as commanded; otherwise a controlled frame that stayed behind (a held pallet just
    set down while the forks back out) stops where it is.
    """
    x = np.asarray(along, dtype=float)
    adv = np.asarray(advance, dtype=float)
    count = len(x)
    sign = np.where(np.abs(adv) < still, 0.0, np.sign(adv))
    ends = np.arange(count)  # for each step, the index just after its run
    end = count
    for t in range(count - 1, -1, -1):
        if sign[t] == 0.0 or (t + 1 < count and sign[t + 1] != sign[t]):
            end = t + 1
        ends[t] = end
    commanded = np.concatenate([[0.0], np.cumsum(adv)])
    travel = None if anchor_travel is None else np.asarray(anchor_travel, dtype=float)
    stops = x.copy()
    for t in np.flatnonzero(sign != 0.0):
        e = ends[t]
        to_come = commanded[e] - commanded[t]
        seen = (x[e] if e < count else x[-1] + adv[-1]) - x[t]
        if abs(seen) >= 0.5 * abs(to_come):
            stops[t] = x[t] + seen  # the controlled frame followed the advances
        elif travel is None or travel[min(e, count - 1)] - travel[t] >= 0.5 * abs(to_come):
            stops[t] = x[t] + to_come  # the anchor rode along
        else:
            stops[t] = x[min(e, count - 1)]  # the controlled frame stayed behind
    return stops


def _controlled(layout, ee_planar: np.ndarray, held: np.ndarray | None, count: int
                ) -> np.ndarray:
    """Planar poses of the controlled frame: the held entity's (module docstring), else
    the end effector's."""
    if layout.held_entity is None:
        return ee_planar
    if held is None:
        raise OracleError(f"operator {layout.operator!r}: the layout steers the held entity "
                          f"{layout.held_entity!r}; pass that entity's pose")
    poses = planar_poses(held)
    return np.repeat(poses, count, axis=0) if len(poses) == 1 else poses


def policy_targets(layout, actions: np.ndarray, ee: np.ndarray, anchor: np.ndarray,
                   height_anchor: np.ndarray | None = None, held: np.ndarray | None = None
                   ) -> np.ndarray:
    """The policy's training targets ``(T, policy_action_size)`` from control references
    ``(T, action_size)`` with the end-effector, anchor, height anchor and held entity's
    world poses ``(T, 4, 4)`` at each step (module docstring)."""
    acts = np.asarray(actions, dtype=float)
    pose_dims = list(layout.anchor_pose_dims)
    ee_planar, anchor_planar = planar_poses(ee), planar_poses(anchor)
    if not (len(acts) == len(ee_planar) == len(anchor_planar)):
        raise OracleError(f"operator {layout.operator!r}: {len(acts)} actions but "
                          f"{len(ee_planar)} end-effector and {len(anchor_planar)} anchor poses")
    controlled = _controlled(layout, ee_planar, held, len(acts))
    ee_target = _compose(ee_planar, acts[:, pose_dims])
    controlled_target = _compose(ee_target, _relative(ee_planar, controlled))
    target = _relative(anchor_planar, controlled_target)
    now = _relative(anchor_planar, controlled)
    advance = target[:, 0] if layout.anchor_x_absolute else target[:, 0] - now[:, 0]
    if layout.anchor_relative_pose:
        target = target.copy()
        target[:, 1] -= now[:, 1]
        target[:, 2] = np.arctan2(np.sin(target[:, 2] - now[:, 2]),
                                  np.cos(target[:, 2] - now[:, 2]))
    plain_dims = _plain_dims(layout.active_action_dims, pose_dims)
    plain = acts[:, plain_dims].copy()
    if layout.anchor_height_dim is not None:
        column = plain_dims.index(layout.anchor_height_dim)
        heights = np.asarray(ee, dtype=float).reshape(-1, 4, 4)[:, 2, 3]
        plain[:, column] += heights - _heights(layout, height_anchor, len(acts))
    columns = [advance[:, None], target[:, 1:2], np.cos(target[:, 2:3]),
               np.sin(target[:, 2:3]), plain]
    if layout.anchor_stop_line:
        steps = np.linalg.norm(np.diff(anchor_planar[:, :2], axis=0), axis=1)
        travel = np.concatenate([[0.0], np.cumsum(steps)])
        columns.append(motion_stops(now[:, 0], target[:, 0] - now[:, 0],
                                    anchor_travel=travel)[:, None])
    return np.concatenate(columns, axis=1)


def _heights(layout, height_anchor: np.ndarray | None, count: int) -> np.ndarray:
    if height_anchor is None:
        raise OracleError(f"operator {layout.operator!r}: the layout anchors its height dim "
                          f"{layout.anchor_height_dim} to {layout.height_anchor!r}; pass that "
                          "entity's pose")
    heights = np.asarray(height_anchor, dtype=float).reshape(-1, 4, 4)[:, 2, 3]
    return np.broadcast_to(heights, (count,)) if len(heights) == 1 else heights


def _controlled_in_anchor(layout, ee_target: np.ndarray, ee: np.ndarray, anchor: np.ndarray,
                          held: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Anchor-frame planar poses ``(3,)`` of the controlled frame now and at the
    end-effector target ``ee_target`` (world planar ``(x, y, yaw)``), with the current
    end-effector, anchor and held-entity poses ``(4, 4)``."""
    ee_planar, anchor_planar = planar_poses(ee), planar_poses(anchor)
    controlled = _controlled(layout, ee_planar, held, 1)
    target = _compose(np.asarray(ee_target, dtype=float).reshape(1, 3),
                      _relative(ee_planar, controlled))
    return _relative(anchor_planar, controlled)[0], _relative(anchor_planar, target)[0]


def anchored_pose(layout, ee: np.ndarray, anchor: np.ndarray,
                  held: np.ndarray | None = None) -> np.ndarray:
    """``(x_A, y_A, heading_A)`` (m, m, rad): the controlled frame's planar pose in
    ``layout``'s anchor frame now, from the end-effector, anchor and held-entity poses
    ``(4, 4)``."""
    controlled = _controlled(layout, planar_poses(ee), held, 1)
    return _relative(planar_poses(anchor), controlled)[0]


def pose_entries(layout, target: np.ndarray, ee: np.ndarray, anchor: np.ndarray,
                 held: np.ndarray | None = None) -> np.ndarray:
    """The control reference's pose entries ``(dx, dy, dtheta)`` (the end-effector target
    in the current end-effector frame) that put the controlled frame at ``target``, a
    planar ``(x, y, heading)`` in ``layout``'s anchor frame, from the current end-effector,
    anchor and held-entity poses ``(4, 4)``."""
    ee_planar, anchor_planar = planar_poses(ee), planar_poses(anchor)
    controlled = _controlled(layout, ee_planar, held, 1)
    world = _compose(anchor_planar, np.asarray(target, dtype=float).reshape(1, 3))
    ee_target = _compose(world, _relative(controlled, ee_planar))
    return _relative(ee_planar, ee_target)[0]


def rest_target(layout, ee_target: np.ndarray, ee: np.ndarray, anchor: np.ndarray,
                held: np.ndarray | None = None) -> np.ndarray:
    """The anchor-frame planar pose ``(3,)`` a controlled frame standing still keeps:
    where it stands, moved sideways (in its own frame) by the lateral offset of the
    end-effector target ``ee_target`` (world planar ``(x, y, yaw)``) asked last, with its
    own heading. A lateral a side shift takes up stays; nothing asks the base to turn or
    to creep along (a target on the line ahead of a frame turned by a degree lies a few
    millimetres in front of it)."""
    now, target = _controlled_in_anchor(layout, ee_target, ee, anchor, held)
    lateral = _relative(now[None], target[None])[0, 1]
    return _compose(now[None], np.array([[0.0, lateral, 0.0]]))[0]


def held_line(layout, ee_target: np.ndarray, ee: np.ndarray, anchor: np.ndarray,
              held: np.ndarray | None = None) -> tuple[float, float]:
    """``(y_A, heading_A)`` (m, rad) a held-line phase of ``layout`` keeps: those of the
    controlled frame at the end-effector target ``ee_target`` (a planar ``(x, y, yaw)`` in
    the world, what the previous step sent), in ``layout``'s anchor frame, with the current
    end-effector, anchor and held-entity poses ``(4, 4)`` ("Held line")."""
    _, line = _controlled_in_anchor(layout, ee_target, ee, anchor, held)
    return float(line[1]), float(line[2])


def sent_target(layout, full: np.ndarray, ee: np.ndarray) -> np.ndarray:
    """The world planar ``(x, y, yaw)`` of the end-effector target a control reference
    ``full`` (``(action_size,)``) asks for from end-effector pose ``ee`` ``(4, 4)``."""
    pose = np.asarray(full, dtype=float)[list(layout.anchor_pose_dims)].reshape(1, 3)
    return _compose(planar_poses(ee), pose)[0]


def anchored_advance(layout, ee_target: np.ndarray, ee: np.ndarray, anchor: np.ndarray,
                     held: np.ndarray | None = None) -> float:
    """How far (m) the end-effector target ``ee_target`` (world planar ``(x, y, yaw)``,
    e.g. :func:`sent_target` of a control reference) moves the controlled frame along the
    anchor's x axis, at the current end-effector, anchor and held-entity poses ``(4, 4)``
    (the advance :func:`decode_policy_action` decoded, after any stop-line clip)."""
    now, target = _controlled_in_anchor(layout, ee_target, ee, anchor, held)
    return float(target[0] - now[0])


def _short_of(advance: float, room: float, fraction: float = 1.0) -> float:
    """``advance`` (m) cut so it covers at most ``fraction`` of the ``room`` (m) left to a
    line ahead (+) or behind (-) (1: it does not pass the line; less: the drive slows down
    to it, module docstring "Approach"); a line already passed holds the motion towards
    it at zero."""
    limit = fraction * room
    return min(advance, max(limit, 0.0)) if advance > 0 else max(advance, min(limit, 0.0))


def decode_policy_action(layout, vector: np.ndarray, ee: np.ndarray, anchor: np.ndarray,
                         height_anchor: np.ndarray | None = None,
                         held: np.ndarray | None = None,
                         hold: tuple[float, float] | None = None) -> np.ndarray:
    """The full control reference ``(action_size,)`` for one policy output (inverse of
    :func:`policy_targets` at the current end-effector and anchor poses ``(4, 4)``); the
    dims the oracle pruned are zero. ``hold`` (``(y_A, heading_A)`` from
    :func:`held_line`) replaces the policy's lateral and heading entries in a layout with
    ``anchor_hold_pose``; such a layout needs it."""
    vec = np.asarray(vector, dtype=float).reshape(-1)
    if vec.shape != (policy_action_size(layout),):
        raise OracleError(f"operator {layout.operator!r}: anchored policy action has shape "
                          f"{vec.shape}, expected ({policy_action_size(layout)},) = "
                          f"{ANCHORED_POSE_NAMES} + the other active dims"
                          + (f" + {STOP_LINE_NAME}" if layout.anchor_stop_line else ""))
    heading = math.atan2(vec[3], vec[2])
    now = anchored_pose(layout, ee, anchor, held)
    along = 0.0 if layout.anchor_x_absolute else now[0]
    advance = vec[0]
    if layout.anchor_stop_line and not layout.anchor_x_absolute:
        stop = vec[-1] if layout.anchor_stop is None else layout.anchor_stop
        advance = _short_of(advance, stop - now[0])  # the stop line ahead / behind
    lateral = vec[1]
    if layout.anchor_relative_pose:
        lateral, heading = lateral + now[1], heading + now[2]
    if layout.anchor_x_range is not None and not layout.anchor_x_absolute:
        low, high = layout.anchor_x_range
        advance = _short_of(advance, (high if advance > 0 else low) - now[0],
                            APPROACH_FRACTION)
    if layout.anchor_line is not None:
        lateral, heading = layout.anchor_line
    if layout.anchor_hold_pose:
        if hold is None:
            raise OracleError(f"operator {layout.operator!r}: this phase holds its line; "
                              "pass hold=held_line(...) from the previous target")
        lateral, heading = hold
    full = np.zeros(layout.action_size)
    pose_dims = list(layout.anchor_pose_dims)
    full[pose_dims] = pose_entries(layout, np.array([along + advance, lateral, heading]),
                                   ee, anchor, held)
    plain_dims = _plain_dims(layout.active_action_dims, pose_dims)
    full[plain_dims] = vec[len(ANCHORED_POSE_NAMES):len(ANCHORED_POSE_NAMES) + len(plain_dims)]
    if layout.anchor_height_dim is not None:
        ee_height = float(np.asarray(ee, dtype=float).reshape(4, 4)[2, 3])
        full[layout.anchor_height_dim] += float(_heights(layout, height_anchor, 1)[0]) - ee_height
    return full


def with_plain_values(layout, vector: np.ndarray, values: Mapping[int, float]) -> np.ndarray:
    """``vector`` (a policy action of ``layout``) with the plain (non-pose) action dims in
    ``values`` (full action index -> value) replaced."""
    vec = np.array(vector, dtype=float, copy=True)
    plain = _plain_dims(layout.active_action_dims, layout.anchor_pose_dims)
    for dim, value in values.items():
        if dim not in plain:
            raise OracleError(f"operator {layout.operator!r}: action dim {dim} is not a plain "
                              f"active dim of the anchored layout (plain: {plain})")
        vec[len(ANCHORED_POSE_NAMES) + plain.index(dim)] = value
    return vec


def carried_at_start(ee: np.ndarray, entity: np.ndarray, travel: float) -> bool:
    """Whether ``entity`` (world poses ``(T, 4, 4)``) rides with the end effector ``ee``
    over its first ``travel`` metres of motion: it moves at least half as far in the plane
    (its pose relative to the end effector may change a little, e.g. by a side shift);
    ``False`` when the end effector never moves that far."""
    positions = np.asarray(ee, dtype=float)[:, :2, 3]
    moved = np.linalg.norm(positions - positions[0], axis=1)
    reach = np.nonzero(moved >= travel)[0]
    if len(reach) == 0:
        return False
    end = int(reach[0])
    shifted = np.asarray(entity, dtype=float)[:, :2, 3]
    return bool(np.linalg.norm(shifted[end] - shifted[0]) >= 0.5 * moved[end])


def choose_anchor(operator: str, entities: Sequence[str],
                  demos: Sequence[tuple[np.ndarray, Mapping[str, np.ndarray]]],
                  config: AnchoredActions) -> str:
    """The anchor entity of ``operator``: ``config.anchors[operator]`` if given, else,
    among the ``entities`` that no demonstration carries at its start, the first the
    skill moves (the object it acts on: a pallet being loaded), else the one nearest the
    end effector where the demonstrations end (median planar distance: a navigation's
    target rather than its start). ``demos`` holds one ``(ee stack, {entity: stack})`` per
    demonstration. Raises :class:`OracleError` when every entity is carried."""
    if operator in config.anchors:
        anchor = config.anchors[operator]
        if anchor not in entities:
            raise OracleError(f"anchored actions: anchors[{operator!r}] = {anchor!r} is not one "
                              f"of the operator's entities {tuple(entities)}")
        return anchor
    free = [e for e in entities
            if not any(carried_at_start(ee, stacks[e], config.carried_travel)
                       for ee, stacks in demos)]
    if not free:
        raise OracleError(f"operator {operator!r}: every entity {tuple(entities)} moves with "
                          "the end effector in its demonstrations, so none can anchor the "
                          f"actions; set anchors[{operator!r}] or turn anchored actions off")

    def moved(entity: str) -> bool:
        return float(np.median([np.linalg.norm(stacks[entity][-1, :2, 3]
                                               - stacks[entity][0, :2, 3])
                                for _, stacks in demos])) > config.carried_tolerance

    acted_on = [e for e in free if moved(e)]
    if acted_on:
        return acted_on[0]

    def end_distance(entity: str) -> float:
        return float(np.median([np.linalg.norm(ee[-1, :2, 3] - stacks[entity][-1, :2, 3])
                                for ee, stacks in demos]))

    return min(free, key=end_distance)


def choose_height_anchor(operator: str, entities: Sequence[str],
                         demos: Sequence[tuple[np.ndarray, Mapping[str, np.ndarray]]],
                         preferred: str, tolerance: float) -> str:
    """The height anchor of ``operator``: ``preferred`` (the planar anchor) when no
    demonstration moves it by more than ``tolerance`` (m), else the first of ``entities``
    that stays put in every demonstration. Raises :class:`OracleError` when all move."""
    def still(entity: str) -> bool:
        return all(float(np.linalg.norm(stacks[entity][:, :3, 3] - stacks[entity][0, :3, 3],
                                        axis=1).max()) <= tolerance for _, stacks in demos)

    for entity in (preferred, *[e for e in entities if e != preferred]):
        if still(entity):
            return entity
    raise OracleError(f"operator {operator!r}: every entity {tuple(entities)} moves in its "
                      "demonstrations; none can anchor the height (set height_dim=None)")


def x_range(layout, parts: Sequence[tuple[np.ndarray, Mapping[str, np.ndarray]]]
            ) -> tuple[float, float] | None:
    """``(low, high)`` (m): the anchored ``x`` range of ``layout``'s controlled frame over
    the demonstration samples ``parts`` (end-effector poses ``(T, 4, 4)`` and entity pose
    stacks), widened by :data:`X_RANGE_MARGIN`; ``None`` without samples."""
    values = []
    for ee, stacks in parts:
        if len(ee) == 0:
            continue
        held = stacks[layout.held_entity] if layout.held_entity else None
        controlled = _controlled(layout, planar_poses(ee), held, len(ee))
        values.append(_relative(planar_poses(stacks[layout.action_anchor]), controlled)[:, 0])
    if not values:
        return None
    xs = np.concatenate(values)
    return float(xs.min() - X_RANGE_MARGIN), float(xs.max() + X_RANGE_MARGIN)


def first_stop_range(rows: Sequence[np.ndarray]) -> tuple[float, float] | None:
    """``(low, high)`` (m): over one phase's demonstration targets ``rows`` (each
    ``(T, k)`` from :func:`policy_targets` of a layout with the stop line: the advance
    first, the stop label last), the range of how far each demonstration's motion went in
    its first direction (that of its first step advancing at least
    :data:`STILL_ADVANCE`): its farthest stop label that way. A pause, or a short move
    back to realign (an operator backing off the pallet's face before driving in), does
    not end the motion ("First stop"); ``None`` when none moves."""
    stops = []
    for r in rows:
        moving = np.nonzero(np.abs(r[:, 0]) >= STILL_ADVANCE)[0]
        if len(moving):
            sign = math.copysign(1.0, r[moving[0], 0])
            stops.append(sign * float(np.max(sign * r[:, -1])))
    return (min(stops), max(stops)) if stops else None


def _phase_targets(layout, parts, actions) -> list[np.ndarray]:
    """``policy_targets`` of each non-empty phase sample of ``parts`` (with its control
    references ``actions``)."""
    rows = []
    for (ee, stacks), acts in zip(parts, actions, strict=True):
        if len(acts) == 0:
            continue
        held = stacks[layout.held_entity] if layout.held_entity else None
        height = stacks[layout.height_anchor] if layout.height_anchor else None
        rows.append(policy_targets(layout, acts, ee, stacks[layout.action_anchor], height, held))
    return rows


def _lateral_heading(targets: np.ndarray) -> np.ndarray:
    return np.stack([targets[:, 1], np.arctan2(targets[:, 3], targets[:, 2])], axis=1)


def _stop_column(targets: np.ndarray) -> np.ndarray:
    return targets[:, -1:]


def _spread(rows: list[np.ndarray], of=_lateral_heading) -> np.ndarray:
    """Standard deviations of the columns ``of(targets)`` (by default the lateral target,
    m, and heading, rad) over the phase targets ``rows`` (:func:`_phase_targets`)."""
    if not rows:  # as many columns as ``of`` gives
        return np.zeros(of(np.zeros((1, 6))).shape[1])
    return of(np.concatenate(rows)).std(axis=0)


def _within_spread(rows: list[np.ndarray], of=_lateral_heading) -> np.ndarray:
    """Mean over demonstrations (weighted by samples) of the standard deviations of the
    columns ``of(targets)`` (:func:`_spread`) within each one's phase targets ``rows``."""
    if not rows:  # as many columns as ``of`` gives
        return np.full(of(np.zeros((1, 6))).shape[1], np.inf)
    weights = np.array([len(r) for r in rows], dtype=float)
    spreads = np.stack([of(r).std(axis=0) for r in rows])
    return (weights[:, None] * spreads).sum(axis=0) / weights.sum()


def _steady(rows: list[np.ndarray], of=_lateral_heading) -> bool:
    """Whether each demonstration keeps to one value of the columns ``of(targets)``
    while the demonstrations differ: the within-demonstration spread at most
    :data:`HOLD_SPREAD_RATIO` of the overall spread in every column."""
    return bool(np.all(_within_spread(rows, of) <= HOLD_SPREAD_RATIO * _spread(rows, of)))


def demonstrated_line(rows: list[np.ndarray]) -> tuple[float, float]:
    """``(y_A, heading_A)`` (m, rad): the mean over demonstrations of each one's median
    lateral target and heading in the phase targets ``rows`` (:func:`_phase_targets`;
    headings averaged on the circle)."""
    lines = np.stack([np.median(_lateral_heading(r), axis=0) for r in rows])
    heading = math.atan2(float(np.sin(lines[:, 1]).mean()), float(np.cos(lines[:, 1]).mean()))
    return float(lines[:, 0].mean()), heading


def choose_phase_anchors(layout, demos: Sequence[tuple[np.ndarray, Mapping[str, np.ndarray]]],
                         phase_ranges: Sequence[Sequence[tuple[int, int]]],
                         config: AnchoredActions,
                         actions: Sequence[np.ndarray] | None = None,
                         goal_phases: Sequence[int] = ()) -> list:
    """One :class:`~bop_core.oracle.PhaseAnchor` per phase of ``layout``'s operator, from
    each phase's samples ``phase_ranges[d][j] = (start, end)`` of demonstration ``d``: the
    skill's anchor unless the phase carries it (then the rules of :func:`choose_anchor`;
    an override in ``config.anchors`` holds for every phase), the entity the phase holds
    from its start (none once a pallet is set down: the retract no longer steers it) and
    the height anchor (:func:`choose_height_anchor`). With the demonstrations' control
    references ``actions``, a phase whose lateral and heading targets are at least twice as
    constant as changes from the current pose than as absolute values (a retract holds
    whatever line it is on) gets ``anchor_relative_pose``; with ``config.hold_pose`` a
    later phase with constant targets in every demonstration holds the previous line, and
    with ``config.mean_line`` one that holds none but settles on one line in the second
    half of every demonstration steers to :func:`demonstrated_line` over those halves.
    ``goal_phases`` (indices) act at a goal level: their targets are goals, neither held
    nor averaged."""
    from bop_core.oracle import PhaseAnchor

    operator, entities = layout.operator, layout.entities
    counts = {len(r) for r in phase_ranges}
    if len(counts) != 1:
        raise OracleError(f"operator {operator!r}: its demonstrations have different phase "
                          f"counts {sorted(counts)}; segment them into the same phases")
    phases = []
    for j in range(counts.pop()):
        parts = [(ee[r[j][0]:r[j][1]], {e: s[r[j][0]:r[j][1]] for e, s in stacks.items()})
                 for (ee, stacks), r in zip(demos, phase_ranges, strict=True)]
        # the skill's own anchor while the phase does not carry it (the frame the whole
        # skill is about: an unload's drop-off), else the rules of choose_anchor
        free = not any(carried_at_start(ee, stacks[layout.action_anchor],
                                        config.carried_travel) for ee, stacks in parts)
        anchor = config.anchors.get(operator) or (
            layout.action_anchor if free else choose_anchor(operator, entities, parts, config))
        held = [e for e in entities if e != anchor and config.steer_held and
                all(carried_at_start(ee, stacks[e], config.carried_travel)
                    for ee, stacks in parts)]
        height = None
        if layout.anchor_height_dim is not None:
            # the skill's height anchor (a place, whose height is known exactly) while it
            # stays put in the phase: a pallet resting during a short phase would bring
            # the map's height error into the fork height
            preferred = layout.height_anchor or anchor
            height = choose_height_anchor(operator, entities, parts, preferred,
                                          config.carried_tolerance)
        phase = PhaseAnchor(action_anchor=anchor, held_entity=held[0] if held else None,
                            height_anchor=height)
        if actions is not None:
            view = layout.model_copy(update={**phase.model_dump(), "phase_anchors": (),
                                             "anchor_relative_pose": False})
            acts = [a[r[j][0]:r[j][1]] for a, r in zip(actions, phase_ranges, strict=True)]
            rows = _phase_targets(view, parts, acts)
            absolute = _spread(rows)
            relative = _spread(_phase_targets(
                view.model_copy(update={"anchor_relative_pose": True}), parts, acts))
            if np.all(relative <= 0.5 * absolute):
                phase = phase.model_copy(update={"anchor_relative_pose": True})
            steady = j not in goal_phases and _steady(rows)
            # a line drive's settled part: the second half of each demonstration's phase
            settled = [r[len(r) // 2:] for r in rows]
            if config.hold_pose and j > 0 and steady:
                phase = phase.model_copy(update={"anchor_hold_pose": True})
            elif config.mean_line and j not in goal_phases and rows and \
                    not phase.anchor_relative_pose and _steady(settled):
                phase = phase.model_copy(update={"anchor_line": demonstrated_line(settled)})
                if view.anchor_stop_line and _steady(settled, _stop_column):
                    stop = float(np.mean([np.median(r[:, -1]) for r in settled]))
                    phase = phase.model_copy(update={"anchor_stop": stop})
            if config.stop_range and view.anchor_stop_line and j not in goal_phases and \
                    phase.anchor_stop is None and not phase.anchor_x_absolute:
                phase = phase.model_copy(update={"anchor_stop_range": first_stop_range(rows)})
        if config.x_envelope:
            view = layout.model_copy(update={**phase.model_dump(), "phase_anchors": ()})
            phase = phase.model_copy(update={"anchor_x_range": x_range(view, parts)})
        phases.append(phase)
    return phases
