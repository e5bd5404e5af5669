"""Algorithm 1 (paper 4.5): plan, then run each operator's skill closed-loop on the platform.

For a task ``(s0, sg)`` over the learned domain (objects are the entity names of the scene,
e.g. through rho of the training scene, :attr:`SkillLibraryManifest.object_entities`):

1. plan ``P = [o_1, ...]`` with the planner (Fast Downward by default);
2. for each operator: ground its entities (perception -> :func:`~bop_core.grounding.ground_entities`
   -> rho), then run the operator's SkillPolicy closed-loop: oracle observation (eq. 22)
   -> ``select_action`` -> expand the pruned dims -> clamp to the platform's limits ->
   ``platform.apply`` -> new observation -> ``termination(H_t)``; a skill automaton moves
   through its phases and is complete when its last phase terminates;
3. apply the operator's effects to the symbolic state; succeed when ``s |= sg``.

Beyond the paper's open loop: when a :class:`StateEvaluator` is available (a platform with
``evaluate_state()``, or :class:`SnapshotStateEvaluator` over the training snapshots), the
executor compares the observed symbolic state with the expected one before every operator
and at the end, and replans from the observed state on a mismatch (at most
``ExecutorConfig.max_replans`` times).

Reference levels: a platform may offer more than one control prior, e.g. a per-period
tracker and a navigation module that takes a goal. A skill whose layout names a
``reference_level`` (recorded in its demonstrations' metadata) has its actions sent with
``platform.apply(action, level=...)``; the platform lists what it accepts in
``reference_levels`` and ``action_limits(level)`` bounds each level.

Safety: actions are clamped to ``platform.action_limits()`` when the platform has it;
every operator has a step and an optional wall-clock limit; every phase of an automaton
has its own step limit; whatever happens (success, failure, an exception, Ctrl-C) the run
ends with ``platform.stop()``. Skills, layouts and the task are checked before the first
command: a missing or corrupt policy, a layout that does not fit the domain or the
platform, or a malformed goal raises a :class:`~bop_core.errors.BopError` and nothing is
sent to the robot.

Log: ``<run_dir>/execution.jsonl`` (written as ``execution.jsonl.partial`` and renamed when
the run ends), one JSON object per line with ``kind`` = ``start``, ``plan``, ``check``,
``grounding``, ``step`` (observation, policy action, sent action, termination probability,
phase, operator), ``operator_end`` or ``outcome``, so a failure can be traced to
perception, grounding, planning or a skill; ``<run_dir>/outcome.json`` holds the
:class:`ExecutionOutcome`.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NamedTuple, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_core.data.demonstration import Demonstration, Snapshot
from bop_core.errors import (
    BopError,
    PerceptionError,
    PolicyError,
)
from bop_core.geometry import Pose, PoseEstimate
from bop_core.graph.model import TransitionGraph
from bop_core.grounding import Grounding, GroundingError, ground_entities
from bop_core.oracle import (
    ObservationLayout,
    OracleError,
    build_observation,
    entity_keys,
    expand_action,
)
from bop_core.planning.model import Atom, Domain, GroundAction, Plan, State
from bop_core.planning.pddl_io import check_state
from bop_core.planning.problems import problem_from_atoms
from bop_core.skills.anchored import (
    STILL_ADVANCE,
    anchored_advance,
    anchored_pose,
    decode_policy_action,
    held_line,
    pose_entries,
    rest_target,
    sent_target,
)

FailedModule = Literal["perception", "grounding", "planning", "skill", "platform"]
LOG_FILE = "execution.jsonl"
OUTCOME_FILE = "outcome.json"


class ExecutionError(BopError):
    """The executor was given something it cannot run (before any robot command)."""


@runtime_checkable
class StateEvaluator(Protocol):
    """An optional platform capability: the symbolic state seen by perception now.

    Returns the ground atoms (learned-domain predicates over the task's object names) that
    hold, or ``None`` when the state cannot be recognised (the executor then trusts the
    symbolic state it tracks). An evaluator may also offer ``knows_state(state) -> bool``:
    whether it would recognise ``state`` (one of its training states); the executor then
    reads ``None`` where a known state was expected as "the skill is not done yet"
    (:attr:`ExecutorConfig.confirm_effects`).
    """

    def evaluate_state(self) -> frozenset[Atom] | None: ...


def bind_atoms(atoms: Iterable[Atom], binding: Mapping[str, str]) -> frozenset[Atom]:
    """Lifted atoms of an operator grounded by ``binding`` (parameter -> object)."""
    return frozenset(Atom(a.predicate, tuple(binding.get(x, x) for x in a.args)) for a in atoms)


#: An operator's bound (add, delete) effects and the objects it was bound to.
BoundEffects = tuple[frozenset[Atom], frozenset[Atom], frozenset[str]]


def effects_hold(added: frozenset[Atom], deleted: frozenset[Atom], objects: frozenset[str],
                 observed: frozenset[Atom]) -> bool:
    """Whether an operator's own effects show in the observed state.

    Only effects on the operator's objects are checked (atoms with arguments, all of them
    bound objects), so a change elsewhere in the scene (someone moved another object) is
    not blamed on the skill; an operator with no such effects is checked on all of them.
    """
    def own(atoms: frozenset[Atom]) -> frozenset[Atom]:
        return frozenset(a for a in atoms if a.args and set(a.args) <= objects)

    add, delete = own(added), own(deleted - added)
    if not add and not delete:
        add, delete = added, deleted - added
    return add <= observed and not delete & observed


def rename_atoms(atoms: Iterable[Atom], mapping: Mapping[str, str]) -> frozenset[Atom]:
    """Atoms with every argument renamed through ``mapping`` (others unchanged), e.g. learned
    objects -> entity names with rho of the training scene."""
    return frozenset(Atom(a.predicate, tuple(mapping.get(x, x) for x in a.args)) for a in atoms)


class SnapshotStateEvaluator:
    """Recognises the symbolic state by matching the current scene with training snapshots.

    Each node of the training ``graph`` has a representative snapshot
    (``metadata['representative']`` = ``"<demonstration id>:<start|end>"``) and a valuation
    in ``node_states`` (learned objects). :meth:`evaluate_state` asks
    ``annotator.same_state(now, representative, hints)`` for every node and returns the
    valuation of the node judged the same with the highest confidence (at least
    ``min_confidence``), renamed through ``object_entities`` (rho); ``None`` when no node
    matches. ``snapshot`` returns the platform's current :class:`Snapshot`.
    """

    def __init__(self, snapshot: Callable[[], Snapshot], annotator: Any, graph: TransitionGraph,
                 node_states: Mapping[int, State], demonstrations: Sequence[Demonstration],
                 object_entities: Mapping[str, str], *, hints: str = "",
                 min_confidence: float = 0.6):
        by_id = {d.id: d for d in demonstrations}
        self._snapshot = snapshot
        self._annotator = annotator
        self._hints = hints
        self._min_confidence = min_confidence
        self._nodes: list[tuple[int, Snapshot, frozenset[Atom]]] = []
        for node_id, node in sorted(graph.nodes.items()):
            if node_id not in node_states:
                continue
            reference = str(node.metadata.get("representative", ""))
            demo_id, _, boundary = reference.rpartition(":")
            if demo_id not in by_id or boundary not in ("start", "end"):
                raise ExecutionError(f"graph node {node_id}: representative snapshot "
                                     f"{reference!r} is not a start/end of the given "
                                     "demonstrations")
            demo = by_id[demo_id]
            self._nodes.append((node_id, demo.start if boundary == "start" else demo.end,
                                rename_atoms(node_states[node_id], object_entities)))
        if not self._nodes:
            raise ExecutionError("SnapshotStateEvaluator: no graph node has a valuation")
        self.last_node: int | None = None

    def evaluate_state(self) -> frozenset[Atom] | None:
        now = self._snapshot()
        best: tuple[float, int, frozenset[Atom]] | None = None
        for node_id, reference, state in self._nodes:
            judgement = self._annotator.same_state(now, reference, self._hints)
            if judgement.same and judgement.confidence >= self._min_confidence and (
                    best is None or judgement.confidence > best[0]):
                best = (judgement.confidence, node_id, state)
        self.last_node = None if best is None else best[1]
        return None if best is None else best[2]

    def knows_state(self, state: frozenset[Atom]) -> bool:
        """Whether ``state`` is the valuation of one of the training nodes."""
        return any(state == known for _, _, known in self._nodes)


#: Stop-line predictions of the current phase whose median a finishing line drive goes to
#: (``ExecutorConfig.handover_finish_advance``): the stop is one constant per line drive,
#: and single draws spread several centimetres around it.
STOP_MEMORY = 16


class _AnchoredMotion:
    """One operator run's memory of its anchored steps: the target it last sent (world
    planar ``(x, y, yaw)``), the line a held-line phase keeps (``PhaseAnchor.
    anchor_hold_pose``) and the direction the current phase's motion began in
    (``ExecutorConfig.handover_at_rest``)."""

    def __init__(self) -> None:
        self.last_target: np.ndarray | None = None
        self.hold: tuple[int | None, tuple[float, float]] | None = None  # (phase, line)
        self.heading: tuple[int | None, float] | None = None  # (phase, sign of motion)
        self.held: tuple[int | None, int] = (None, 0)  # (phase, steps held so far)
        self.still: tuple[int | None, int] = (None, 0)  # (phase, consecutive steps at rest)
        self.stops: tuple[int | None, deque[float]] = (None, deque(maxlen=STOP_MEMORY))
        # (phase, (anchored x where a line drive came to rest at its stop, its target))
        self.rest_line: tuple[int | None, tuple[float, np.ndarray]] | None = None
        # (phase, consecutive steps standing still; -1 while its motion has not begun)
        self.standing: tuple[int | None, int] = (None, -1)
        # (phase, (y_A, heading_A) kept over the final approach to where it stops)
        self.approach: tuple[int | None, tuple[float, float]] | None = None
        # (phase, side of the first-stop range the phase began on: -1 below, +1 above,
        # 0 once inside or reached)
        self.first_stop: tuple[int | None, int] = (None, 0)

    def wait(self, phase: int | None) -> None:
        """Count one step in which ``phase``'s firing is held back (its motion goes on)."""
        self.held = (phase, self.waited(phase) + 1)

    def waited(self, phase: int | None) -> int:
        """Steps ``phase``'s firing has been held back so far."""
        return self.held[1] if self.held[0] == phase else 0

    def resting(self, phase: int | None) -> int:
        """Consecutive steps, up to now, in which ``phase``'s motion has not been under
        way (:meth:`sent`)."""
        return self.still[1] if self.still[0] == phase else 0

    def decode(self, view: ObservationLayout, reduced: np.ndarray, frames, phase: int | None,
               finish_advance: float | None = None, hold_at_rest: float | None = None,
               hold_near_stop: float | None = None) -> np.ndarray:
        """The control reference for the policy output ``reduced`` in phase ``phase``.

        ``finish_advance`` (m per control period, ``ExecutorConfig.handover_finish_
        advance``): once the phase's firing is held back, a line drive with a stop line
        advances at least this much towards the median of its last :data:`STOP_MEMORY`
        stop-line predictions, where it hands over. ``hold_at_rest`` (m,
        ``ExecutorConfig.hold_line_at_rest``): once such a line drive's motion has begun
        (an advance of at least ``STILL_ADVANCE`` either way) and stands still (less than
        that) this near where its demonstrations stop, the target stays where the frame
        stands, as far to the side as the one it last sent (a side shift keeps its place)
        and with the frame's own heading (no turning at standstill); only the advance along
        the anchor's x (clipped as decoded) and the other dims act (:meth:`_rest_target`).
        ``hold_near_stop`` (m, ``ExecutorConfig.hold_line_near_stop``): a line drive that
        follows the policy's line keeps, from the first step its motion is under way this
        near where its demonstrations stop, the line (lateral and heading in the anchor
        frame) of the target it sent last, until it is farther than that again or the
        phase ends (:meth:`_approach_line`). A layout with ``anchor_stop_range`` keeps
        the predicted stop line of the phase's first motion within it
        (:meth:`_first_stop_kept`).
        """
        # an incremental drive along the anchor's x with a stop line (not a goal)
        line_drive = view.anchor_stop_line and not view.anchor_x_absolute
        if line_drive:
            if view.anchor_stop_range is not None and view.anchor_stop is None:
                reduced = self._first_stop_kept(view, reduced, frames, phase)
            if self.stops[0] != phase:
                self.stops = (phase, deque(maxlen=STOP_MEMORY))
            self.stops[1].append(float(reduced[-1]))
            if finish_advance is not None and self.waited(phase) > 0 and \
                    self.heading is not None and self.heading[0] == phase:
                reduced = np.array(reduced, dtype=float, copy=True)
                sign = self.heading[1]
                reduced[-1] = float(np.median(self.stops[1]))
                reduced[0] = sign * max(sign * reduced[0], finish_advance)
        hold = None
        if view.anchor_hold_pose:
            if self.hold is None or self.hold[0] != phase:
                # the line the previous phase left the target on (else where the
                # controlled frame stands now)
                start = self.last_target if self.last_target is not None else \
                    sent_target(view, np.zeros(view.action_size), frames.ee)
                self.hold = (phase, held_line(view, start, frames.ee, frames.anchor,
                                              frames.held))
            hold = self.hold[1]
        if hold_near_stop is not None and hold is None and view.anchor_line is None and \
                line_drive:
            line = self._approach_line(view, frames, phase, hold_near_stop)
            if line is not None:
                view = view.model_copy(update={"anchor_line": line})
        full = decode_policy_action(view, reduced, frames.ee, frames.anchor,
                                    frames.height_anchor, frames.held, hold=hold)
        if hold_at_rest is not None and hold is None and line_drive:
            rest = self._rest_target(view, frames, phase, hold_at_rest)
            if rest is not None:
                # the policy's advance along the anchor's x (clipped as decoded) only
                target = rest.copy()
                target[0] += anchored_advance(view, sent_target(view, full, frames.ee),
                                              frames.ee, frames.anchor, frames.held)
                full[list(view.anchor_pose_dims)] = pose_entries(
                    view, target, frames.ee, frames.anchor, frames.held)
        return full

    def _first_stop_kept(self, view: ObservationLayout, reduced: np.ndarray, frames,
                         phase: int | None) -> np.ndarray:
        """``reduced`` with its stop line kept within the phase's ``anchor_stop_range``
        until the controlled frame first reaches that range from the side the phase began
        on (:mod:`bop_core.skills.anchored`, "First stop"); unchanged from then on, in a
        phase that began inside it, and once the policy advances away from the range (a
        retract that begins a centimetre short of where its demonstrations crept forward
        to backs out at once instead of standing still)."""
        low, high = view.anchor_stop_range
        here = float(anchored_pose(view, frames.ee, frames.anchor, frames.held)[0])
        if self.first_stop[0] != phase:
            self.first_stop = (phase, -1 if here < low else 1 if here > high else 0)
        side = self.first_stop[1]
        away = side * float(reduced[0]) >= STILL_ADVANCE
        if side == 0 or away or (side < 0 and here >= low) or (side > 0 and here <= high):
            self.first_stop = (phase, 0)
            return reduced
        kept = np.array(reduced, dtype=float, copy=True)
        kept[-1] = min(max(float(kept[-1]), low), high)
        return kept

    def _demonstrated_stop(self, view: ObservationLayout, phase: int | None) -> float | None:
        """Where the demonstrations of a line drive stop, in the anchor's x (m): the
        phase's demonstrated stop (``anchor_stop``), else the far end of its x envelope in
        the direction its motion began; None when neither is known."""
        if view.anchor_stop is not None:
            return view.anchor_stop
        if view.anchor_x_range is not None and self.heading is not None and \
                self.heading[0] == phase:
            return view.anchor_x_range[1] if self.heading[1] > 0 else view.anchor_x_range[0]
        return None

    def _approach_line(self, view: ObservationLayout, frames, phase: int | None,
                       reach: float) -> tuple[float, float] | None:
        """The line ``(y_A, heading_A)`` (m, rad) a line drive keeps over its final
        approach (``decode``'s ``hold_near_stop``), or None. Taken, once the phase's motion
        is under way and the controlled frame is within ``reach`` (m) of where the
        demonstrations stop (:meth:`_demonstrated_stop`), from the target sent last
        (:func:`~bop_core.skills.anchored.held_line`); kept while it stays within reach.
        A forklift's insertion stands on its line once the tines are in the pockets; the
        learned policies asked for 3-7 cm more side shift 5-20 cm before the end of some
        insertions, and the tines struck the pallet's blocks (1275-1594 N)."""
        stop = self._demonstrated_stop(view, phase)
        here = float(anchored_pose(view, frames.ee, frames.anchor, frames.held)[0])
        if stop is None or abs(stop - here) > reach:
            self.approach = None
            return None
        if self.approach is not None and self.approach[0] == phase:
            return self.approach[1]
        begun = self.standing[0] == phase and self.standing[1] >= 0
        if not begun or self.last_target is None:
            return None
        self.approach = (phase, held_line(view, self.last_target, frames.ee, frames.anchor,
                                          frames.held))
        return self.approach[1]

    def _rest_target(self, view: ObservationLayout, frames, phase: int | None,
                     reach: float) -> np.ndarray | None:
        """The anchor-frame target ``(x, y, heading)`` of the controlled frame (before the
        advance) for a line drive that came to rest where its demonstrations stop
        (``decode``), or None. Taken at the first step standing still within ``reach`` (m)
        of the phase's demonstrated stop (``anchor_stop``), else of the far end of its x
        envelope in the direction it moved, else of the median of its recent stop-line
        predictions: :func:`~bop_core.skills.anchored.rest_target` of the target last
        sent. Kept, shifted by how far the frame has moved along the anchor's x since,
        until that is more than ``reach`` (a jittering advance does not release it; a
        carried anchor rides along, so a back-out with the pallet keeps it) or the phase
        ends. A pause to align before driving in keeps the policy's line, and so does a
        stop the policy wrongly predicts metres short when the demonstrations tell where
        they stopped (a line held there would freeze the observation, and the drive)."""
        here = float(anchored_pose(view, frames.ee, frames.anchor, frames.held)[0])
        if self.rest_line is not None and self.rest_line[0] == phase:
            x_rest, target = self.rest_line[1]
            if abs(here - x_rest) <= reach:
                return target + np.array([here - x_rest, 0.0, 0.0])
        self.rest_line = None
        if self.standing[0] != phase or self.standing[1] <= 0 or self.last_target is None:
            return None
        stop = self._demonstrated_stop(view, phase)
        if stop is None:
            stop = float(np.median(self.stops[1]))
        if abs(stop - here) > reach:
            return None
        target = rest_target(view, self.last_target, frames.ee, frames.anchor, frames.held)
        self.rest_line = (phase, (here, target))
        return target.copy()

    def sent(self, view: ObservationLayout, sent: np.ndarray, frames, phase: int | None
             ) -> bool:
        """Record the reference ``sent``; whether the phase's motion is still under way
        (the advance goes the way the phase's first advance went, by ``STILL_ADVANCE``)."""
        self.last_target = sent_target(view, sent, frames.ee)
        advance = anchored_advance(view, self.last_target, frames.ee, frames.anchor,
                                   frames.held)
        if (self.heading is None or self.heading[0] != phase) and \
                abs(advance) >= STILL_ADVANCE:
            self.heading = (phase, math.copysign(1.0, advance))
        moving = self.heading is not None and self.heading[0] == phase and \
            advance * self.heading[1] >= STILL_ADVANCE
        self.still = (phase, 0 if moving else self.resting(phase) + 1)
        begun = self.standing[0] == phase and self.standing[1] >= 0
        if abs(advance) >= STILL_ADVANCE:
            self.standing = (phase, 0)
        elif begun:
            self.standing = (phase, self.standing[1] + 1)
        return moving


@dataclass
class OperatorSkill:
    """What the executor needs per operator: a SkillPolicy and its oracle layout.

    ``threshold`` is tau for policies that are not skill automata (an automaton knows
    when it is done). ``entity_view`` is how the skill sees the entities it is bound to:
    ``(entity, T_W_entity) -> T_W_entity'``, applied to each grounded entity's perceived
    pose before the oracle observation and the anchored decoding (``None``: as
    perceived). A skill trained before an entity existed can see it where its
    demonstrations had such entities, e.g. a truck slot 1.7 m up at the ground height of
    every zone the navigation skill was shown.
    """

    policy: Any
    layout: ObservationLayout
    threshold: float = 0.5
    entity_view: Callable[[str, Pose], Pose] | None = None


class ExecutorConfig(BaseModel):
    """Limits and switches of one execution (steps are control periods)."""

    model_config = ConfigDict(extra="forbid")

    max_replans: int = Field(3, ge=0)
    operator_step_limit: int = Field(2000, ge=1)
    operator_time_limit_s: float | None = Field(None, gt=0)
    check_states: bool = True
    clamp_actions: bool = True
    history_length: int = Field(512, ge=1)
    planner_time_limit_s: float = Field(30.0, gt=0)
    world_frame: str = "world"
    ee_channel: str = "ee_pose"
    log_observations: bool = True
    #: the goal is a full training snapshot: success needs the state to equal it, not
    #: only to contain it (a learned domain's goal atoms may also hold mid-task)
    exact_goal: bool = False
    #: a skill's final termination counts only once the operator's effects hold in the
    #: observed state (or, when the evaluator recognises no state, only if it would not
    #: recognise the expected one either: ``knows_state``); until then a policy that can
    #: ``resume()`` (a skill automaton) keeps running its last phase, within the
    #: operator's step limit (a load whose predictor fired before the pallet was lifted
    #: goes on lifting instead of driving off without it)
    confirm_effects: bool = True
    #: an anchored phase hands over to the next one only once the motion it began has
    #: ended: a firing waits while the advance along the anchor's x axis still goes the
    #: way the phase's first advance of at least ``STILL_ADVANCE`` went, by at least that
    #: much (a forklift's place phase that fired while the pallet still travelled 3 cm per
    #: period set it down 10 cm short); standing still or moving back hands over, even
    #: when the predictor no longer fires then. A firing waits at most
    #: ``handover_wait_steps`` steps (a policy that never comes to rest, e.g. one trained
    #: on a single demonstration, still hands over). At rest means for
    #: ``handover_rest_steps`` consecutive steps: a decelerating policy's advance dips
    #: below ``STILL_ADVANCE`` for single steps well before its stop (a forklift's place
    #: phase handed over 10-20 cm short of its stop line on one such step)
    handover_at_rest: bool = False
    handover_wait_steps: int = Field(20, ge=0)
    handover_rest_steps: int = Field(1, ge=1)
    #: while a firing is held back, an anchored line drive with a stop line goes on at
    #: least this fast (m per control period) to the median of its recent stop-line
    #: predictions instead of creeping to a halt short of it (a forklift's place phase
    #: came to rest 13-22 cm short of its predicted stop and set the pallet down there);
    #: None: the policy's own advance
    handover_finish_advance: float | None = Field(None, gt=0)
    #: an anchored line drive (a phase with a stop line) whose motion began and now stands
    #: still (an advance below ``STILL_ADVANCE`` either way) within this distance (m) of
    #: where the demonstrations stop (the phase's demonstrated stop, else the far end of
    #: its x envelope, else the median of its recent stop-line predictions) keeps its
    #: target where it stands, as far to the side as the target it last sent and with its
    #: own heading, until it has moved on by more than that distance: only the advance
    #: and the other dims (a lift) act. A forklift policy that asked for 1-2 degrees of
    #: heading and a few centimetres of side shift at standstill after an insertion swung
    #: the articulated front body, and the tines hit the pallet's centre block while
    #: lifting. None: off
    hold_line_at_rest: float | None = Field(None, gt=0)
    #: an anchored line drive with a stop line that follows the policy's lateral and
    #: heading (no demonstrated or held line) keeps, once its motion is under way within
    #: this distance (m) of where the demonstrations stop (the phase's demonstrated stop,
    #: else the far end of its x envelope in the direction it moved), the lateral and
    #: heading, in the anchor frame, of the target it sent last, as long as it stays that
    #: near: a forklift policy asked for 3-7 cm more side shift 5-20 cm before the end of
    #: some insertions and the tines struck the pallet's blocks. None: off
    hold_line_near_stop: float | None = Field(None, gt=0)


class OperatorOutcome(BaseModel):
    """How one operator went: ``status`` ``completed`` (last phase terminated),
    ``timed_out`` (a phase or the operator ran out of steps or time) or ``aborted``
    (an error; ``reason`` says which)."""

    index: int
    operator: str
    args: list[str]
    status: Literal["completed", "timed_out", "aborted"]
    steps: int
    seconds: float
    phases_completed: int = 0
    effects_confirmed: bool | None = None
    reason: str = ""


class ExecutionOutcome(BaseModel):
    """The result of :meth:`Executor.run`; ``failed_module`` attributes a failure."""

    success: bool
    failed_module: FailedModule | None = None
    reason: str = ""
    plans: list[list[str]] = []
    operators: list[OperatorOutcome] = []
    replans: int = 0
    steps: int = 0
    seconds: float = 0.0
    final_state: list[str] = []
    log_file: str | None = None


class ExecutionLog:
    """JSON lines in ``<run_dir>/execution.jsonl.partial``, renamed on :meth:`close`."""

    def __init__(self, run_dir: Path | None):
        self.path: Path | None = None
        self._handle = None
        if run_dir is not None:
            run_dir.mkdir(parents=True, exist_ok=True)
            self.path = run_dir / LOG_FILE
            self._partial = run_dir / (LOG_FILE + ".partial")
            self._handle = open(self._partial, "w", encoding="utf-8")

    def write(self, kind: str, **fields: Any) -> None:
        if self._handle is None:
            return
        record = {"kind": kind, **{k: _jsonable(v) for k, v in fields.items()}}
        self._handle.write(json.dumps(record, allow_nan=False) + "\n")

    def close(self) -> str | None:
        if self._handle is None or self.path is None:
            return None
        self._handle.close()
        self._handle = None
        os.replace(self._partial, self.path)
        return str(self.path)


def _jsonable(value: Any) -> Any:
    """JSON data for the log; non-finite numbers become ``null`` (strict JSON)."""
    if isinstance(value, np.ndarray):
        return [_jsonable(v) for v in value.tolist()] if value.ndim else _jsonable(value.item())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if isinstance(value, frozenset | set):
        return sorted(str(v) for v in value)
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


class _OperatorFailure(Exception):
    """Internal: an operator could not run; carries the module to blame."""

    def __init__(self, module: FailedModule, reason: str, outcome: OperatorOutcome | None = None):
        super().__init__(reason)
        self.module = module
        self.reason = reason
        self.outcome = outcome


def _layout_levels(layout: ObservationLayout) -> set[str | None]:
    """The reference levels a layout's actions are at (its phases' where they differ)."""
    return {layout.reference_level} | {p.reference_level for p in layout.phase_anchors}


class _Poses(NamedTuple):
    """The end effector's world pose (4, 4), the perceived poses by track id and the track
    id of every layout entity, at one step."""

    ee: np.ndarray
    poses: Mapping[str, Pose]
    keys: Mapping[str, str]

    def frames(self, layout: ObservationLayout) -> _Frames:
        """The frames ``layout`` (one phase's view) decodes its actions with."""
        def pose(entity: str | None) -> np.ndarray | None:
            return None if entity is None else self.poses[self.keys[entity]].as_matrix()

        if layout.action_anchor is None:
            return _Frames(self.ee, None, None, None)
        return _Frames(self.ee, pose(layout.action_anchor), pose(layout.height_anchor),
                       pose(layout.held_entity))


class _Frames(NamedTuple):
    """World poses ``(4, 4)`` of the end effector and of the layout's action anchor, height
    anchor and held entity (``None`` where the layout has none) at the observation's time."""

    ee: np.ndarray
    anchor: np.ndarray | None
    height_anchor: np.ndarray | None = None
    held: np.ndarray | None = None


def _pose_from_row(row: np.ndarray, channel: str) -> Pose:
    values = np.asarray(row, dtype=float).reshape(-1)
    if values.shape != (7,):
        raise PerceptionError(f"observation channel {channel!r} must be (7,) position + "
                              f"quaternion, got shape {values.shape}")
    if not np.isfinite(values).all():
        raise PerceptionError(f"observation channel {channel!r} has NaN/inf: "
                              f"{values.tolist()}; the end-effector pose is unusable")
    return Pose(position=tuple(values[:3]), quaternion=tuple(values[3:]))


class Executor:
    """Runs tasks on ``platform`` with one skill per operator of ``domain`` (Algorithm 1).

    ``skills`` maps every operator name of ``domain`` to an :class:`OperatorSkill`;
    ``entity_labels`` gives the perception label of every object of the tasks (entity
    name -> label). ``state_evaluator`` defaults to the platform when it has
    ``evaluate_state``. ``relation_evaluators`` / ``anchors`` are passed to the grounding
    (learned predicate -> callable over poses). Construction checks every skill against
    the domain and the platform and raises before anything is sent to the robot.
    """

    def __init__(self, platform: Any, domain: Domain, skills: Mapping[str, OperatorSkill],
                 entity_labels: Mapping[str, str], *, planner: Any = None,
                 state_evaluator: StateEvaluator | None = None,
                 relation_evaluators: Mapping[str, Callable[..., Any]] | None = None,
                 anchors: Mapping[str, Any] | None = None,
                 config: ExecutorConfig | None = None, run_dir: str | Path | None = None):
        self.platform = platform
        self.domain = domain
        self.skills = dict(skills)
        self.entity_labels = dict(entity_labels)
        self.config = config or ExecutorConfig()
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.relation_evaluators = dict(relation_evaluators or {})
        self.anchors = dict(anchors or {})
        if state_evaluator is None and isinstance(platform, StateEvaluator):
            state_evaluator = platform
        self.state_evaluator = state_evaluator
        if planner is None:
            from bop_core.planning.fast_downward import FastDownwardPlanner

            planner = FastDownwardPlanner()
        self.planner = planner
        self.limits = self._action_limits()
        self._check_skills()
        self.level_limits = {level: self._action_limits(level) for level in
                             {lv for s in self.skills.values()
                              for lv in _layout_levels(s.layout)} - {None}}

    @classmethod
    def from_library(cls, platform: Any, library: Any, **kwargs: Any) -> Executor:
        """An executor over a trained :class:`~bop_core.training.SkillLibrary`: every
        automaton is loaded (and checked against its layout) now."""
        skills = {name: OperatorSkill(policy=library.automaton(name),
                                      layout=library.layout(name))
                  for name in library.manifest.operators}
        return cls(platform, library.domain, skills, library.manifest.entity_labels, **kwargs)

    # -- checks before anything moves ---------------------------------------------------
    def _action_limits(self, level: str | None = None
                       ) -> tuple[np.ndarray, np.ndarray] | None:
        getter = getattr(self.platform, "action_limits", None)
        if getter is None:
            return None
        if not callable(getter):
            bounds = getter
        else:
            bounds = getter() if level is None else getter(level)
        low, high = (np.asarray(v, dtype=float) for v in bounds)
        if low.shape != high.shape or low.ndim != 1 or not (low <= high).all():
            raise ExecutionError(f"platform {getattr(self.platform, 'name', '?')!r}: "
                                 f"action_limits() must be two (m,) arrays with low <= high")
        return low, high

    def _check_skills(self) -> None:
        from bop_core.oracle import operator_entities

        missing = sorted({a.name for a in self.domain.actions} - set(self.skills))
        if missing:
            raise ExecutionError(f"no skill for operators {missing} of domain "
                                 f"{self.domain.name!r}; train them (bop train) or pass them")
        for name, skill in self.skills.items():
            action = self.domain.action(name)
            entities = tuple(operator_entities(action))
            if skill.layout.entities != entities or skill.layout.operator != name:
                raise OracleError(
                    f"operator {name!r}: the skill's observation layout is for operator "
                    f"{skill.layout.operator!r} with entities {skill.layout.entities}, the "
                    f"domain's operator uses {entities}; retrain the skill for this domain")
            if self.limits is not None and len(self.limits[0]) != skill.layout.action_size:
                raise OracleError(
                    f"operator {name!r}: the skill commands {skill.layout.action_size} action "
                    f"dims but platform {getattr(self.platform, 'name', '?')!r} takes "
                    f"{len(self.limits[0])}")
            offered = tuple(getattr(self.platform, "reference_levels", ()) or ())
            unknown = sorted(_layout_levels(skill.layout) - {None} - set(offered))
            if unknown:
                raise OracleError(
                    f"operator {name!r}: the skill's actions are at reference level "
                    f"{unknown[0]!r} but platform {getattr(self.platform, 'name', '?')!r} "
                    f"offers {list(offered) or 'only its default control reference'}")
            for method in ("reset", "select_action", "termination"):
                if not callable(getattr(skill.policy, method, None)):
                    raise PolicyError(f"operator {name!r}: the policy has no {method}(); it "
                                      "must follow the SkillPolicy protocol")

    def _check_task(self, state: frozenset[Atom], goal: frozenset[Atom]) -> list[str]:
        objects = sorted(self.entity_labels)
        check_state(self.domain, objects, state, "initial state")
        check_state(self.domain, objects, goal, "goal")
        return objects

    # -- the run ------------------------------------------------------------------------
    def run(self, goal: Iterable[Atom | str], initial_state: Iterable[Atom | str] | None = None,
            *, name: str = "task") -> ExecutionOutcome:
        """Execute the task ``(initial_state, goal)``; atoms use entity names.

        Without ``initial_state`` the state evaluator supplies it. Malformed atoms raise
        :class:`~bop_core.errors.PDDLError` and a missing initial state
        :class:`ExecutionError`, both before any command. Everything that goes wrong
        while running is reported in the returned outcome; the platform is stopped at the
        end of every run (also on Ctrl-C, which is re-raised).
        """
        from bop_core.planning.problems import atoms_from_text

        try:
            goal_atoms = atoms_from_text(goal, "goal")
            if initial_state is not None:
                state = atoms_from_text(initial_state, "initial state")
            else:
                observed = self._evaluate()
                if observed is None:
                    raise ExecutionError("no initial state given and the state evaluator "
                                         "cannot recognise the scene; pass initial_state")
                state = observed
            objects = self._check_task(state, goal_atoms)
        except BopError:
            self.platform.stop()  # refused before the first command: still leave it safe
            raise
        started = time.perf_counter()
        log = ExecutionLog(self.run_dir)
        outcome = ExecutionOutcome(success=False, reason="not finished")
        log.write("start", task=name, initial_state=state, goal=goal_atoms, objects=objects,
                  config=self.config)
        try:
            outcome = self._execute(state, goal_atoms, objects, log, name)
        except KeyboardInterrupt:
            outcome.reason = "interrupted by the user"
            raise
        finally:
            self._stop(log)
            outcome.seconds = round(time.perf_counter() - started, 3)
            log.write("outcome", **outcome.model_dump(mode="json"))
            outcome.log_file = log.close()
            if self.run_dir is not None:
                from bop_core.graph.io import atomic_write_text

                atomic_write_text(self.run_dir / OUTCOME_FILE,
                                  outcome.model_dump_json(indent=2) + "\n")
        return outcome

    def _stop(self, log: ExecutionLog) -> None:
        try:
            self.platform.stop()
        except BopError as exc:  # pragma: no cover - a platform that cannot stop
            log.write("stop_failed", error=str(exc))

    def _effects_unconfirmed(self, policy: Any, effects: BoundEffects | None,
                             expected: frozenset[Atom]) -> bool:
        """Whether a policy that just terminated should keep running
        (:attr:`ExecutorConfig.confirm_effects`): it can ``resume()``, and the operator's
        effects do not hold in the observed state, or the evaluator recognises no state
        although it knows the ``expected`` one."""
        if not self.config.confirm_effects or effects is None or \
                self.state_evaluator is None or not self.config.check_states or \
                not callable(getattr(policy, "resume", None)):
            return False
        try:
            observed = self._evaluate()
        except BopError:
            return False  # the check before the next operator reports the evaluator
        if observed is None:
            knows = getattr(self.state_evaluator, "knows_state", None)
            return bool(knows(expected)) if callable(knows) else False
        return not effects_hold(*effects, observed)

    def _evaluate(self) -> frozenset[Atom] | None:
        if self.state_evaluator is None or not self.config.check_states:
            return None
        return self.state_evaluator.evaluate_state()

    def _plan(self, state: frozenset[Atom], goal: frozenset[Atom], objects: list[str],
              name: str, log: ExecutionLog, outcome: ExecutionOutcome) -> list[GroundAction]:
        problem = problem_from_atoms(self.domain, objects, state, goal, name=name)
        plan: Plan = self.planner.plan(self.domain, problem, self.config.planner_time_limit_s)
        steps = [str(s) for s in plan.steps]
        outcome.plans.append(steps)
        log.write("plan", state=state, goal=goal, steps=steps, planner=plan.planner)
        return list(plan.steps)

    def _execute(self, state: frozenset[Atom], goal: frozenset[Atom], objects: list[str],
                 log: ExecutionLog, name: str) -> ExecutionOutcome:
        outcome = ExecutionOutcome(success=False)
        try:
            queue = self._plan(state, goal, objects, name, log, outcome)
        except BopError as exc:  # the planner's own errors and a state it cannot express
            return self._fail(outcome, "planning", str(exc), state)
        #: bound (add, delete) effects and objects of the operator that ran last, until checked
        pending_effects: BoundEffects | None = None
        blame_skill = False
        index = 0
        while True:
            try:
                observed = self._evaluate()
            except BopError as exc:
                return self._fail(outcome, "perception", f"the state evaluator failed: {exc}",
                                  state)
            if observed is not None and pending_effects is not None:
                confirmed = effects_hold(*pending_effects, observed)
                outcome.operators[-1].effects_confirmed = confirmed
                blame_skill = not confirmed
                pending_effects = None
            if observed is not None and observed != state:
                log.write("check", expected=state, observed=observed, mismatch=True)
                if outcome.replans >= self.config.max_replans:
                    module: FailedModule = "skill" if blame_skill else "planning"
                    return self._fail(
                        outcome, module, f"the observed state {sorted(map(str, observed))} "
                        f"differs from the expected {sorted(map(str, state))} and all "
                        f"{outcome.replans} replans are used up", observed)
                outcome.replans += 1
                state = observed
                try:
                    queue = self._plan(state, goal, objects, name, log, outcome)
                except BopError as exc:  # the planner's own errors and a state it cannot express
                    return self._fail(outcome, "planning", str(exc), state)
                continue
            if observed is not None:
                log.write("check", expected=state, observed=observed, mismatch=False)
            if (state == goal) if self.config.exact_goal else (goal <= state):
                if observed is None and self.state_evaluator is not None and \
                        self.config.check_states and outcome.operators:
                    # the evaluator can tell states apart but does not recognise this one:
                    # the skills ended somewhere no training snapshot shows
                    return self._fail(outcome, "skill", "the final state is not recognised "
                                      "by the state evaluator; the goal is not confirmed",
                                      state)
                outcome.success = True
                outcome.final_state = sorted(str(a) for a in state)
                return outcome
            if not queue:
                return self._fail(outcome, "planning", "the plan ended without reaching the "
                                  "goal", state)
            step = queue.pop(0)
            action = self.domain.action(step.name)
            binding = dict(zip(action.parameters, step.args, strict=True))
            successor = action.apply(state, binding)
            if successor is None:
                return self._fail(outcome, "planning", f"{step} is not applicable in the "
                                  f"expected state {sorted(map(str, state))}", state)
            effects = (bind_atoms(action.add_effects, binding),
                       bind_atoms(action.del_effects, binding), frozenset(binding.values()))
            try:
                record = self._run_operator(index, step, binding, state, log, effects,
                                            successor)
            except _OperatorFailure as failure:
                if failure.outcome is not None:
                    outcome.operators.append(failure.outcome)
                    outcome.steps += failure.outcome.steps
                return self._fail(outcome, failure.module, failure.reason, state)
            outcome.operators.append(record)
            outcome.steps += record.steps
            index += 1
            pending_effects = effects
            state = successor

    def _fail(self, outcome: ExecutionOutcome, module: FailedModule, reason: str,
              state: frozenset[Atom]) -> ExecutionOutcome:
        outcome.success = False
        outcome.failed_module = module
        outcome.reason = reason
        outcome.final_state = sorted(str(a) for a in state)
        return outcome

    # -- one operator ---------------------------------------------------------------------
    def _ground(self, layout: ObservationLayout, binding: Mapping[str, str],
                state: frozenset[Atom]) -> tuple[Grounding, list[PoseEstimate]]:
        detections = self._detections()
        entities = [binding.get(e, e) for e in layout.entities]
        unknown = [e for e in entities if e not in self.entity_labels]
        if unknown:
            raise GroundingError(f"entities {unknown} have no perception label; known: "
                                 f"{sorted(self.entity_labels)}")
        # a track reported under an entity's own name (a static map's place) is that entity
        tracks = {d.track_id for d in detections}
        pinned = {e: e for e in entities if e in tracks}
        grounding = ground_entities(
            detections, {e: self.entity_labels[e] for e in entities}, state,
            self.relation_evaluators, anchors=self.anchors or None, allow_extra_detections=True,
            pinned=pinned)
        return grounding, detections

    def _detections(self) -> list[PoseEstimate]:
        estimates = list(self.platform.perception.observe())
        for estimate in estimates:
            if estimate.frame != self.config.world_frame:
                raise PerceptionError(
                    f"track {estimate.track_id!r} is in frame {estimate.frame!r}; the executor "
                    f"needs poses in {self.config.world_frame!r} (transform them first)")
        return estimates

    def _observation(self, layout: ObservationLayout, binding: Mapping[str, str],
                     grounding: Grounding, view: Callable[[str, Pose], Pose] | None = None
                     ) -> tuple[np.ndarray, dict[str, Any], _Poses]:
        """The oracle observation, the raw platform channels and the poses an anchored
        layout decodes its actions with (each grounded entity's seen through ``view``,
        :attr:`OperatorSkill.entity_view`)."""
        raw = self.platform.observe()
        if self.config.ee_channel not in raw:
            raise PerceptionError(f"the platform's observation has no channel "
                                  f"{self.config.ee_channel!r} (has {sorted(raw)})")
        ee = _pose_from_row(raw[self.config.ee_channel], self.config.ee_channel)
        poses = {e.track_id: e.pose for e in self._detections()}
        if view is not None:
            poses = {track: view(grounding.mapping[track], pose)
                     if track in grounding.mapping else pose for track, pose in poses.items()}
        obs = build_observation(layout, poses, ee, binding, grounding=grounding)
        if not np.isfinite(obs).all():
            raise PerceptionError(f"oracle observation has NaN/inf: {obs.tolist()}")
        keys = entity_keys(layout, binding, grounding) if layout.action_anchor else {}
        return obs, raw, _Poses(ee.as_matrix(), poses, keys)

    def _clamp(self, action: np.ndarray, level: str | None = None
               ) -> tuple[np.ndarray, bool]:
        if not np.isfinite(action).all():
            raise PolicyError(f"the policy returned a non-finite action {action.tolist()}")
        limits = self.limits if level is None else self.level_limits.get(level)
        if limits is None or not self.config.clamp_actions:
            return action, False
        low, high = limits
        clamped = np.clip(action, low, high)
        return clamped, bool(np.any(clamped != action))

    def _run_operator(self, index: int, step: GroundAction, binding: dict[str, str],
                      state: frozenset[Atom], log: ExecutionLog,
                      effects: BoundEffects | None = None,
                      expected: frozenset[Atom] = frozenset()) -> OperatorOutcome:
        skill = self.skills[step.name]
        layout = skill.layout
        policy = skill.policy
        started = time.perf_counter()
        steps = 0

        def result(status: Literal["completed", "timed_out", "aborted"], reason: str = ""
                   ) -> OperatorOutcome:
            finished = int(status == "completed")
            phases = int(getattr(policy, "phase", 0)) + finished if hasattr(policy, "phase") \
                else finished
            return OperatorOutcome(index=index, operator=step.name, args=list(step.args),
                                   status=status, steps=steps,
                                   seconds=round(time.perf_counter() - started, 3),
                                   phases_completed=phases, reason=reason)

        try:
            grounding, _ = self._ground(layout, binding, state)
        except GroundingError as exc:
            raise _OperatorFailure("grounding", str(exc), result("aborted", str(exc))) from exc
        except BopError as exc:
            raise _OperatorFailure("perception", str(exc), result("aborted", str(exc))) from exc
        log.write("grounding", operator=str(step), rho=grounding.mapping, score=grounding.score,
                  ambiguous=grounding.ambiguous)
        policy.reset()
        history: deque[np.ndarray] = deque(maxlen=self.config.history_length)
        try:
            obs, raw, scene = self._observation(layout, binding, grounding,
                                                skill.entity_view)
        except BopError as exc:  # sensors, malformed poses, an observation the oracle refuses
            raise _OperatorFailure("perception", str(exc), result("aborted", str(exc))) from exc
        history.append(obs)
        limit_s = self.config.operator_time_limit_s
        motion = _AnchoredMotion()
        while True:
            if steps >= self.config.operator_step_limit or (
                    limit_s is not None and time.perf_counter() - started > limit_s):
                reason = (f"{step} did not terminate within {steps} steps"
                          + (f" / {limit_s} s" if limit_s is not None else ""))
                raise _OperatorFailure("skill", reason, result("timed_out", reason))
            phase = getattr(policy, "phase", None)
            phase_name = getattr(policy, "phase_name", None)
            try:
                reduced = np.asarray(policy.select_action(obs), dtype=float)
                view = layout.for_phase(phase)
                if view.action_anchor is None:
                    full = expand_action(view, reduced)
                else:
                    frames = scene.frames(view)
                    full = motion.decode(view, reduced, frames, phase,
                                         self.config.handover_finish_advance,
                                         self.config.hold_line_at_rest,
                                         self.config.hold_line_near_stop)
                sent, clamped = self._clamp(full, view.reference_level)
                tracked = view.action_anchor is not None and view.reference_level is None
                moving = tracked and motion.sent(view, sent, frames, phase)
                if hasattr(policy, "handover_blocked"):
                    resting = not moving and (not tracked or motion.resting(phase) >=
                                              self.config.handover_rest_steps)
                    policy.handover_blocked = self.config.handover_at_rest and \
                        not resting and motion.waited(phase) < self.config.handover_wait_steps
            except BopError as exc:
                raise _OperatorFailure("skill", str(exc), result("aborted", str(exc))) from exc
            try:
                if view.reference_level is None:
                    self.platform.apply(sent)
                else:
                    self.platform.apply(sent, level=view.reference_level)
            except BopError as exc:
                raise _OperatorFailure("platform", str(exc), result("aborted", str(exc))) from exc
            steps += 1
            try:
                next_obs, raw, scene = self._observation(layout, binding, grounding,
                                                         skill.entity_view)
            except BopError as exc:
                raise _OperatorFailure("perception", str(exc), result("aborted", str(exc))) \
                    from exc
            history.append(next_obs)
            try:
                probability = float(policy.termination(np.stack(history)))
            except BopError as exc:
                raise _OperatorFailure("skill", str(exc), result("aborted", str(exc))) from exc
            info = getattr(policy, "last_info", None)
            event = info.event if info is not None else None
            if event == "held":
                motion.wait(phase)
            log.write("step", operator=str(step), operator_index=index, step=steps,
                      time=float(np.asarray(raw.get("time", math.nan))), phase=phase,
                      phase_name=phase_name, event=event, termination=probability,
                      observation=obs if self.config.log_observations else None,
                      action_policy=reduced, action_sent=sent, clamped=clamped)
            obs = next_obs
            if getattr(policy, "timed_out", False):
                reason = f"{step}: phase {phase_name} reached its step limit without terminating"
                raise _OperatorFailure("skill", reason, result("timed_out", reason))
            done = getattr(policy, "done", None)
            if (done if done is not None else probability >= skill.threshold):
                if self._effects_unconfirmed(policy, effects, expected):
                    policy.resume()
                    if getattr(policy, "timed_out", False):
                        reason = (f"{step}: phase {phase_name} reached its step limit before "
                                  "the operator's effects were observed")
                        raise _OperatorFailure("skill", reason, result("timed_out", reason))
                    if not getattr(policy, "done", False):
                        continue
                record = result("completed")
                log.write("operator_end", **record.model_dump(mode="json"))
                return record
