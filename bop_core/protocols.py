"""The contracts between the core and its backends (paper sections 3, 4.1 and 4.5).

Every backend kind is a :class:`typing.Protocol`: a backend satisfies it by having the
members, not by inheriting. All protocols are ``runtime_checkable``, so
``isinstance(obj, Annotator)`` checks that the members exist (not their signatures);
:func:`bop_core.plugins.load_backend` does this for every backend it creates.

Conventions shared by all protocols:

- Lengths in metres, angles in radians, times in seconds.
- Poses are :class:`~bop_core.geometry.Pose` ``T_parent_child``; the parent frame is
  named wherever it is not implied.
- A *control reference* is the action space of the paper (section 3): a vector (m,)
  of displacements of the platform's controlled quantity (end-effector Cartesian
  displacement, fork displacement, vehicle path increment), in the platform's control
  frame. ``Demonstration.actions`` rows are control references; the platform documents
  their layout in ``metadata['action_names']`` / ``metadata['units']``.
- Errors are subclasses of :class:`bop_core.errors.BopError`; each method names the ones
  it raises.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    from pathlib import Path

    import numpy as np

    from bop_core.abstraction.types import Abstraction, AbstractionBounds
    from bop_core.data.annotation import Judgement, Label, SkillVocabulary
    from bop_core.data.demonstration import Demonstration, SkillClip, Snapshot
    from bop_core.geometry import Pose, PoseEstimate
    from bop_core.graph.model import TransitionGraph
    from bop_core.planning.model import Domain, Plan, Problem
    from bop_core.scenarios.base import ScenarioOptions, ScenarioResult


@runtime_checkable
class Perception(Protocol):
    """A perception stack: one 6-DoF pose estimate per tracked entity (paper 4.1.1).

    Platform-agnostic by design: any detector, tracker or mapping back end that can
    say *where each entity is relative to the sensor* satisfies it.
    """

    def observe(self) -> list[PoseEstimate]:
        """The entities tracked at the latest sensor update.

        Returns one :class:`~bop_core.geometry.PoseEstimate` per tracked entity, with
        ``pose`` = ``T_sensor_entity`` expressed in the sensor frame named by ``frame``,
        a ``track_id`` that stays the same for the same physical entity across calls,
        the semantic ``label``, a (6, 6) covariance (position m^2, then rotation rad^2)
        and the acquisition ``timestamp`` in seconds. Track ids are unique within one
        call. An empty list means nothing is tracked (not an error).

        Raises :class:`~bop_core.errors.PerceptionError` when the sensors cannot deliver
        (not started, disconnected, uncalibrated).
        """
        ...


@runtime_checkable
class ControlPrior(Protocol):
    """The platform's working low-level controllers and motion planner (paper 4.2, 4.5).

    Skill policies output control references; the control prior turns them into
    actuator commands. Augmentation uses :meth:`plan_reference` as the motion planner
    that replans a feasible trajectory through projected waypoints (paper eq. 6).
    """

    def track(self, reference: np.ndarray) -> None:
        """Track one control reference (m,) for one control period.

        ``reference`` is a displacement in the platform's control frame and units (see
        the module docstring). Blocks until the period has been executed (real robot) or
        simulated.

        Raises :class:`~bop_core.errors.ControlError` when ``reference`` has the wrong
        shape or non-finite entries, or the controller cannot track it (limits, faults).
        """
        ...

    def plan_reference(self, waypoints: list[Pose]) -> np.ndarray:
        """A feasible control-reference trajectory (N, m) passing through ``waypoints``.

        ``waypoints`` are K >= 2 poses ``T_world_controlled`` of the controlled frame
        (end effector, forks or vehicle) in the platform's world frame. The returned rows
        are control references in the same layout as ``Demonstration.actions``; applied
        in order from the first waypoint they reach the last one within the platform's
        tracking tolerance.

        Raises :class:`~bop_core.errors.ControlError` when fewer than two waypoints are
        given or no feasible trajectory exists (unreachable, kinematic limits,
        collisions).
        """
        ...


@runtime_checkable
class Annotator(Protocol):
    """A foundation-model annotator (paper 4.3.1): classifies skills and compares states.

    ``name`` identifies the backend and model in reports (e.g. ``"gemini-2.5-flash"``).
    """

    name: str

    def classify_skill(self, clip: SkillClip, vocabulary: SkillVocabulary) -> Label:
        """Which vocabulary skill the clip shows.

        ``clip.frames`` are RGB images (H, W, 3) uint8 sampled uniformly over the skill;
        ``clip.trajectory_summary`` is a short text summary of the control trajectory.
        Returns a :class:`~bop_core.data.annotation.Label` whose ``name`` is one of
        ``vocabulary.skills`` and whose ``confidence`` is in [0, 1].

        Raises :class:`~bop_core.errors.AnnotationError` when the backend fails or
        answers outside the vocabulary.
        """
        ...

    def same_state(self, a: Snapshot, b: Snapshot, hints: str) -> Judgement:
        """Whether two snapshots show the same task-level (symbolic) state.

        ``a.image`` and ``b.image`` are RGB (H, W, 3) uint8; ``hints`` are the user's
        one or two sentences of domain hints. Positional differences that do not change
        the task-level state (a pallet a few centimetres further left) are "same".
        Returns a :class:`~bop_core.data.annotation.Judgement` with confidence in [0, 1].

        Raises :class:`~bop_core.errors.AnnotationError` when the backend fails.
        """
        ...


@runtime_checkable
class AbstractionSolver(Protocol):
    """Synthesises a STRIPS/PDDL domain from labelled transition graphs (paper 4.3.2)."""

    def solve(self, graphs: list[TransitionGraph], bounds: AbstractionBounds | None = None,
              time_limit_s: float | None = None,
              progress: Callable[[str], None] | None = None) -> Abstraction:
        """The smallest model that explains every graph within ``bounds``.

        Each graph's nodes are abstract states and its edges ``n -L-> m`` must be
        explained by a grounding of action ``L`` applicable in ``n`` that yields exactly
        ``m``; distinct nodes get distinct valuations. The returned
        :class:`~bop_core.abstraction.types.Abstraction` has ``node_states`` keyed by
        ``graph.name`` then node id. ``time_limit_s`` is wall-clock seconds for the whole
        search (``None``: no limit); ``progress`` receives one human-readable line per
        search step.

        Raises :class:`~bop_core.errors.AbstractionError` (with the tried bounds and, where
        found, the conflicting nodes/edges) when no model exists within the bounds or the
        time limit, and :class:`~bop_core.errors.GraphFormatError` for malformed graphs.
        """
        ...


@runtime_checkable
class SkillPolicy(Protocol):
    """A closed-loop skill policy at the control-reference level (LeRobot convention).

    A diffusion skill automaton, a VLA wrapper or a scripted controller all fit.
    """

    def reset(self) -> None:
        """Forget internal state (observation queues, active sub-policy) before a new run."""
        ...

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        """The next control reference (m,) for observation ``obs`` (d,).

        ``obs`` is the oracle's ego-centric observation (paper eq. 3): entity positions
        relative to the controlled frame, metres/radians, in the layout the policy was
        trained on. Raises :class:`~bop_core.errors.PolicyError` when ``obs`` has the
        wrong shape or non-finite entries.
        """
        ...

    def termination(self, history: np.ndarray) -> float:
        """Probability in [0, 1] that the skill has finished, given ``history`` (H, d).

        ``history`` holds the most recent H observations, oldest first, in the layout of
        :meth:`select_action`. The executor advances when the value reaches its
        threshold tau_beta. Raises :class:`~bop_core.errors.PolicyError` on a malformed
        history.
        """
        ...


@runtime_checkable
class Planner(Protocol):
    """A classical planner over learned PDDL domains (paper 4.5.2)."""

    name: str

    def plan(self, domain: Domain, problem: Problem, time_limit_s: float | None = None) -> Plan:
        """A plan from ``problem.init`` to a state satisfying ``problem.goal``.

        ``time_limit_s`` is wall-clock seconds (``None``: the backend's default).
        Raises :class:`~bop_core.errors.UnsolvableTaskError` when the planner proves the
        task unsolvable and :class:`~bop_core.errors.PlanningError` on timeout, malformed
        input or a planner crash (the message carries the planner's own output).
        """
        ...


@runtime_checkable
class Platform(Protocol):
    """A robot, real or simulated, with its perception, control prior and augmentation.

    ``name`` identifies the platform (e.g. ``"forklift-adapt"``); ``perception`` and
    ``control_prior`` are the platform's :class:`Perception` and :class:`ControlPrior`.
    """

    name: str
    perception: Perception
    control_prior: ControlPrior

    def reset(self, seed: int | None = None) -> None:
        """Bring the platform to its start configuration; ``seed`` fixes any randomness
        (scene sampling, sensor noise) so that the same seed gives the same episode.
        Raises :class:`~bop_core.errors.PlatformError` when it cannot be reset."""
        ...

    def observe(self) -> dict[str, np.ndarray]:
        """The raw observation: channel name -> array (proprioception in SI units,
        images (H, W, 3) uint8), including ``"time"`` as a 0-d array of seconds.
        Raises :class:`~bop_core.errors.PlatformError` before :meth:`reset`."""
        ...

    def apply(self, action: np.ndarray) -> None:
        """Execute one control reference (m,) through the control prior for one period.
        Raises :class:`~bop_core.errors.ControlError` on a malformed or untrackable
        action and :class:`~bop_core.errors.PlatformError` after :meth:`stop`.

        A platform with more than one control prior also accepts ``apply(action,
        level=name)`` for each name in its ``reference_levels`` attribute (e.g. a goal
        for a navigation module, executed until reached), and ``action_limits(level)``."""
        ...

    def stop(self) -> None:
        """Bring the platform to a safe standstill; safe to call more than once."""
        ...

    def project(self, demonstration: Demonstration, source_entity: str,
                target_entity: str) -> Demonstration:
        """Project a demonstration recorded on ``source_entity`` onto ``target_entity``.

        Paper section 4.2, eqs. 4-6: the demonstration's waypoints are re-based to the
        target's start pose, the residual to the target's end pose is distributed along
        the arc length, and :meth:`ControlPrior.plan_reference` replans a feasible
        trajectory. Returns a new demonstration with a fresh id (metadata records the
        source id and both entities); the input is not modified.

        Raises :class:`~bop_core.errors.PlatformError` when either entity is unknown to
        the demonstration's scene and :class:`~bop_core.errors.ControlError` when no
        feasible trajectory exists.
        """
        ...


@runtime_checkable
class Scenario(Protocol):
    """An end-to-end run of the method (``bop demo NAME``): record or load demonstrations,
    learn, evaluate, and write ``out_dir/report.html``.

    ``name`` is what users type; ``description`` one line for ``bop plugins``.
    """

    name: str
    description: str

    def run(self, out_dir: Path, options: ScenarioOptions,
            progress: Callable[[str], None]) -> ScenarioResult:
        """Run into the empty directory ``out_dir`` and report every stage through
        ``progress``. Returns the result even when a stage fails (``ok=False``, with the
        report saying which); raises :class:`~bop_core.errors.BopError` only for input
        that makes the run impossible (naming the option or file)."""
        ...


#: Backend kind (as used by :mod:`bop_core.plugins`) -> the protocol its backends satisfy.
PROTOCOL_BY_KIND: dict[str, type] = {
    "annotator": Annotator,
    "abstraction_solver": AbstractionSolver,
    "planner": Planner,
    "skill_policy": SkillPolicy,
    "platform": Platform,
    "perception": Perception,
    "scenario": Scenario,
}


def missing_members(obj: object, protocol: type) -> list[str]:
    """The members of ``protocol`` that ``obj`` lacks (attributes and methods), sorted.

    Unlike ``isinstance(obj, protocol)`` this says *which* members are missing, and it
    also reports a method that exists but is not callable.
    """
    required: dict[str, bool] = {}  # member name -> must be callable
    for cls in reversed(protocol.__mro__):
        if cls in (object, Protocol) or not getattr(cls, "_is_protocol", False):
            continue
        for attr in getattr(cls, "__annotations__", {}):
            required.setdefault(attr, False)
        for attr, value in vars(cls).items():
            if not attr.startswith("_") and callable(value):
                required[attr] = True
    missing = []
    for attr, must_call in required.items():
        if not hasattr(obj, attr) or (must_call and not callable(getattr(obj, attr))):
            missing.append(attr)
    return sorted(missing)
