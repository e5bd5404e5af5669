"""A complementary skill from one demonstration: residual observation, policy and combination.

Paper 5.2.3. A new skill (``unload_pallet_on_truck``) is declared complementary to a base
skill (``unload_pallet``). Its operator is a copy of the base schema, so its oracle
layout has the same fields as the base one. What is new is where the data lies.

**Residual dims** (:func:`residual_for`). An entity coordinate that the base
demonstrations never varied cannot have been learned by the base policy: world axis
``a`` of the entity bound to parameter ``e`` is *uncovered* when its spread over all
base demonstrations is at most ``still_m`` and the new demonstration puts it more than
``outside_m`` outside that range. For the truck this is the height of the drop-off place
(0 m at every ground zone, 1.7 m on the truck bed). The base layout minus the world-axis
``offset`` dims of the uncovered coordinates (eq. 22) is what the base covers.
:func:`bop_core.oracle.residual_layout` of the new layout against it keeps exactly those
offsets: for the truck ``?place.offset.z``, the relative height between the fork tip
and the drop-off place. The ``relative_translation`` / ``relative_rotation`` dims of
the base layout count as covered (they are what the base steers by). The residual policy
commands the action dims along the uncovered axes (``d<axis>``: ``dz``, the fork lift).

**Training** (:func:`train_residual`). One skill automaton on the residual layout from
the single demonstration, with as many phases as the base automaton: a diffusion
sub-policy ``residual obs -> residual action`` and a termination predictor per phase,
written by :func:`bop_core.training.train_operator`. The phases are cut where the
residual dims start or stop moving (:func:`activity_breakpoints`: the first ``J - 1``
such changes, ``|a| > act_tolerance``); for the truck: raise the forks to the bed |
hold them while driving in | lower and hold. The change points of the whole control
reference would cut the long lift ramp in the middle, and a policy that only sees the
relative height cannot tell "hold while driving in" from "lower" within one phase.
(Fallback when the residual dims change less often: the core's change points.)

**Combination at run time** (:class:`ComplementarySkill`). The executor builds the
full observation (the base layout's fields under the new operator's name). In phase
``j``, the base automaton's sub-policy ``j`` computes the whole control reference from
it, and the residual sub-policy ``j`` computes the residual dims from the residual
slice of it. The sent reference is the base one with the residual dims *replaced*
(not added): for the truck, the base steers, drives and shifts and the residual
policy sets ``dz``. Phases are synchronised (a barrier): both automata leave phase
``j`` together, when every *judge* of the phase has fired its termination at least once
(each latches). An automaton judges phase ``j`` when its own action dims still move in
the last ``end_window`` steps of that phase of the new demonstration (it can see the
phase end): the lift ramp's end is judged by the residual, the end of driving in and of
the retract by the base. A phase nobody judges is judged by the base. The phase step
limit is the larger of the two automata's.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_core.data.demonstration import Demonstration
from bop_core.errors import PolicyError, PolicyFileError
from bop_core.oracle import (
    POSITION_AXES,
    ObservationLayout,
    OracleError,
    expand_action,
    reduce_action,
    residual_layout,
)
from bop_core.planning.model import Action
from bop_core.skills.anchored import with_plain_values
from bop_core.skills.automaton import AutomatonStepInfo, SkillAutomaton
from bop_core.training import TrainingConfig

SPEC_FILE = "complementary.json"
EXECUTOR_LAYOUT_FILE = "executor_layout.json"
Judge = str  # "base" or "residual"


class ResidualPlan(BaseModel):
    """What the oracle decided for a complementary skill (module docstring)."""

    model_config = ConfigDict(frozen=True)
    uncovered: dict[str, tuple[str, ...]]
    layout: ObservationLayout
    executor_layout: ObservationLayout
    observation_indices: tuple[int, ...]
    action_dims: tuple[int, ...]


def _entity_positions(demo: Demonstration, entity: str, prefix: str) -> np.ndarray:
    channel = prefix + entity
    if channel not in demo.observations:
        raise OracleError(f"demonstration {demo.id!r} has no channel {channel!r}; the "
                          "complementary oracle needs every bound entity's pose")
    return np.asarray(demo.observations[channel], dtype=float)[:, :3]


def uncovered_axes(base: Sequence[tuple[Demonstration, Mapping[str, str]]],
                   new: Demonstration, new_binding: Mapping[str, str],
                   parameter_map: Mapping[str, str], *, prefix: str = "pose.",
                   still_m: float = 0.05, outside_m: float = 0.25) -> dict[str, tuple[str, ...]]:
    """New parameter -> world axes the base demonstrations never varied and the new one
    leaves (module docstring). ``base`` pairs each base demonstration with its
    ``parameter -> entity`` binding; ``parameter_map`` maps new parameters to base ones."""
    out: dict[str, tuple[str, ...]] = {}
    for parameter, base_parameter in parameter_map.items():
        seen = [_entity_positions(d, b[base_parameter], prefix) for d, b in base
                if base_parameter in b]
        if not seen:
            raise OracleError(f"no base demonstration binds {base_parameter!r}")
        values = np.concatenate(seen)
        low, high = values.min(axis=0), values.max(axis=0)
        fresh = _entity_positions(new, new_binding[parameter], prefix)
        beyond = np.maximum(low - fresh.min(axis=0), fresh.max(axis=0) - high)
        axes = tuple(a for k, a in enumerate(POSITION_AXES)
                     if high[k] - low[k] <= still_m and beyond[k] > outside_m)
        if axes:
            out[parameter] = axes
    return out


def _without_offsets(layout: ObservationLayout, drop: Mapping[str, tuple[str, ...]]
                     ) -> ObservationLayout:
    """``layout`` minus the ``offset`` axes in ``drop`` (entity -> axes), re-laid out."""
    fields, position = [], 0
    for f in layout.fields:
        axes = f.axes if f.component != "offset" else tuple(
            a for a in f.axes if a not in drop.get(f.entity, ()))
        if axes:
            fields.append(f.model_copy(update={"axes": axes, "start": position,
                                               "stop": position + len(axes)}))
            position += len(axes)
    return ObservationLayout.model_validate({**layout.model_dump(), "fields": fields,
                                             "observation_size": position})


def _widen_anchored(base_layout: ObservationLayout, layout: ObservationLayout,
                    vector: np.ndarray) -> np.ndarray:
    """An anchored policy action of ``base_layout`` as one of ``layout`` (same anchor, a
    superset of plain active dims; the added ones zero)."""
    from bop_core.skills.anchored import ANCHORED_POSE_NAMES, policy_action_size

    pose = len(ANCHORED_POSE_NAMES)
    base_plain = [d for d in base_layout.active_action_dims
                  if d not in base_layout.anchor_pose_dims]
    plain = [d for d in layout.active_action_dims if d not in layout.anchor_pose_dims]
    out = np.zeros(policy_action_size(layout))
    out[:pose] = vector[:pose]
    for k, dim in enumerate(base_plain):
        out[pose + plain.index(dim)] = vector[pose + k]
    if layout.anchor_stop_line:
        out[-1] = vector[-1]  # the stop line: both layouts come from the base's anchoring
    return out


def residual_for(base_layout: ObservationLayout, new_layout: ObservationLayout,
                 uncovered: Mapping[str, tuple[str, ...]],
                 parameter_map: Mapping[str, str]) -> ResidualPlan:
    """The residual layout, the executor's layout and the index maps (module docstring).

    Raises :class:`~bop_core.oracle.OracleError` when nothing is uncovered (the skill is
    not complementary), the two layouts differ in their fields, or an uncovered axis has
    no ``d<axis>`` action dim."""
    if not uncovered:
        raise OracleError(f"{new_layout.operator!r}: the new demonstration stays inside "
                          f"what the {base_layout.operator!r} demonstrations cover; it is "
                          "not complementary (add it to the base skill's demonstrations)")
    names = new_layout.dimension_names()
    if names != base_layout.dimension_names():
        raise OracleError(f"{new_layout.operator!r} is not a copy of {base_layout.operator!r}: "
                          f"observation dims {names} vs {base_layout.dimension_names()}")
    base_drop = {parameter_map[p]: axes for p, axes in uncovered.items()}
    covered = _without_offsets(base_layout, base_drop)
    residual = residual_layout(new_layout, covered, dict(parameter_map))
    action_names = list(new_layout.action_names)
    wanted = sorted({f"d{a}" for axes in uncovered.values() for a in axes})
    missing = [w for w in wanted if w not in action_names]
    if missing:
        raise OracleError(f"{new_layout.operator!r}: no action dims {missing} among "
                          f"{action_names} to command the residual axes")
    dims = tuple(sorted(action_names.index(w) for w in wanted))
    residual = ObservationLayout.model_validate({
        **residual.model_dump(), "active_action_dims": dims,
        "base_fingerprint": base_layout.fingerprint})
    indices = tuple(names.index(n) for n in residual.dimension_names())
    active = tuple(sorted(set(base_layout.active_action_dims) | set(dims)))
    height = {}
    if base_layout.anchor_height_dim in dims:  # the residual commands the height change
        phases = [p.model_copy(update={"height_anchor": None})
                  for p in base_layout.phase_anchors]
        height = {"anchor_height_dim": None, "height_anchor": None,
                  "phase_anchors": tuple(p.model_dump() for p in phases)}
    executor = ObservationLayout.model_validate({
        **base_layout.model_dump(), "operator": new_layout.operator,
        "active_action_dims": active, "complementary_to": base_layout.operator,
        "base_fingerprint": base_layout.fingerprint, **height})
    return ResidualPlan(uncovered={k: tuple(v) for k, v in uncovered.items()},
                        layout=residual, executor_layout=executor,
                        observation_indices=indices, action_dims=dims)


class ComplementarySpec(BaseModel):
    """``complementary.json``: how the two automata are combined (module docstring)."""

    model_config = ConfigDict(extra="forbid")
    operator: str
    base_operator: str
    base_fingerprint: str
    uncovered: dict[str, tuple[str, ...]]
    observation_indices: tuple[int, ...]
    action_dims: tuple[int, ...]
    judges: list[list[Judge]] = Field(min_length=1)
    demonstration: str


def activity_breakpoints(actions: np.ndarray, n_phases: int, act_tolerance: float = 0.02,
                         min_size: int = 5) -> list[int] | None:
    """The first ``n_phases - 1`` samples where ``actions`` (T, k) switch between moving
    (some ``|a| > act_tolerance``) and still, each phase at least ``min_size`` long;
    None when there are fewer such switches."""
    moving = (np.abs(np.asarray(actions, dtype=float)) > act_tolerance).any(axis=1)
    switches = [t for t in range(1, len(moving)) if moving[t] != moving[t - 1]]
    chosen: list[int] = []
    for t in switches:
        if t - (chosen[-1] if chosen else 0) >= min_size and len(moving) - t >= min_size:
            chosen.append(t)
        if len(chosen) == n_phases - 1:
            return chosen
    return None if n_phases > 1 else []


def phase_judges(demo: Demonstration, breakpoints: Sequence[int], residual_dims: Sequence[int],
                 base_dims: Sequence[int], act_tolerance: float = 0.02,
                 end_window: int = 10) -> list[list[Judge]]:
    """Per phase, the automata whose dims move in its last ``end_window`` steps of the
    demonstration (module docstring)."""
    bounds = [0, *breakpoints, len(demo.actions)]
    out = []
    other = [d for d in base_dims if d not in residual_dims]
    for start, end in zip(bounds[:-1], bounds[1:], strict=True):
        rows = np.abs(np.asarray(demo.actions[max(start, end - end_window):end], dtype=float))
        judges = []
        if other and (rows[:, other] > act_tolerance).any():
            judges.append("base")
        if (rows[:, list(residual_dims)] > act_tolerance).any():
            judges.append("residual")
        out.append(judges or ["base"])
    return out


def residual_segmentation(demo: Demonstration, plan: ResidualPlan, n_phases: int,
                          config: TrainingConfig, act_tolerance: float = 0.02):
    """The residual automaton's phases (module docstring) as a core SkillSegmentation."""
    from bop_core.segmentation import Segmentation, SkillSegmentation, segment_skill

    cuts = activity_breakpoints(np.asarray(demo.actions)[:, list(plan.action_dims)], n_phases,
                                act_tolerance, config.segmentation.min_size)
    if cuts is None:
        return segment_skill([demo], config.segmentation, n_phases=n_phases)
    times = np.asarray(demo.times, dtype=float)
    segmentation = Segmentation(demonstration_id=demo.id, n_samples=len(demo.actions),
                                breakpoints=tuple(cuts),
                                breakpoint_times=tuple(float(times[b]) for b in cuts),
                                signal="residual activity")
    return SkillSegmentation(n_phases=n_phases, detected_phases={demo.id: n_phases},
                             segmentations=[segmentation])


@contextmanager
def _torch_threads(threads: int | None) -> Iterator[None]:
    """torch's intra-op threads set to ``threads`` while training (None: unchanged)."""
    if threads is None:
        yield
        return
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _digest(*parts: object) -> str:
    hasher = hashlib.sha256()
    for part in parts:
        if isinstance(part, np.ndarray):
            hasher.update(np.ascontiguousarray(part, dtype=np.float64).tobytes())
        else:
            hasher.update(json.dumps(part, sort_keys=True, default=str).encode())
    return hasher.hexdigest()


def train_residual(action: Action, plan: ResidualPlan, demo: Demonstration,
                   binding: Mapping[str, str], base_layout: ObservationLayout, n_phases: int,
                   config: TrainingConfig, out_dir: str | Path, *, say=None) -> ComplementarySpec:
    """Train the residual automaton of ``action`` from the single ``demo`` under
    ``out_dir/<operator>/`` and write :data:`SPEC_FILE` and the executor's layout there.
    Re-running with the same inputs skips the trained phases."""
    from bop_core.training import PreparedOperator, demonstration_observations, train_operator

    observations = demonstration_observations(demo, plan.layout, binding, config)
    actions = reduce_action(plan.layout, demo.actions)
    segmentation = residual_segmentation(demo, plan, n_phases, config)
    breakpoints = list(segmentation.segmentations[0].breakpoints)
    prepared = PreparedOperator(
        action=action, layout=plan.layout, demonstrations=[demo.id],
        observations=[observations], actions=[actions], segmentation=segmentation,
        fingerprint=_digest(config.model_dump(mode="json", exclude={"threads"}),
                            plan.layout.fingerprint, demo.id, observations, actions,
                            breakpoints))
    root = Path(out_dir)
    with _torch_threads(config.threads):
        record = train_operator(prepared, root, config, progress=False, say=say)
    spec = ComplementarySpec(
        operator=action.name, base_operator=base_layout.operator,
        base_fingerprint=base_layout.fingerprint, uncovered=plan.uncovered,
        observation_indices=plan.observation_indices, action_dims=plan.action_dims,
        judges=phase_judges(demo, breakpoints, plan.action_dims,
                            base_layout.active_action_dims),
        demonstration=demo.id)
    op_dir = root / action.name
    plan.executor_layout.save(op_dir / EXECUTOR_LAYOUT_FILE)
    from bop_core.graph.io import atomic_write_text

    atomic_write_text(op_dir / SPEC_FILE, spec.model_dump_json(indent=2) + "\n")
    atomic_write_text(op_dir / "record.json", record.model_dump_json(indent=2) + "\n")
    return spec


class ComplementarySkill:
    """The base automaton and the residual automaton as one SkillPolicy (module docstring).

    Exposes what the executor reads from an automaton: ``phase``, ``phase_name``,
    ``done``, ``timed_out`` and ``last_info``.
    """

    def __init__(self, base: SkillAutomaton, residual: SkillAutomaton,
                 base_layout: ObservationLayout, residual_layout_: ObservationLayout,
                 executor_layout: ObservationLayout, spec: ComplementarySpec):
        if len(base.phases) != len(residual.phases) or len(spec.judges) != len(base.phases):
            raise PolicyError(f"{spec.operator}: base automaton has {len(base.phases)} "
                              f"phases, residual {len(residual.phases)}, judges "
                              f"{len(spec.judges)}; they must agree")
        if base_layout.fingerprint != spec.base_fingerprint:
            raise PolicyError(f"{spec.operator}: the residual was trained against base layout "
                              f"{spec.base_fingerprint[:12]}, the base skill now has "
                              f"{base_layout.fingerprint[:12]}; retrain the residual")
        self.base, self.residual, self.spec = base, residual, spec
        self.base_layout, self.residual_layout = base_layout, residual_layout_
        self.layout = executor_layout
        self._obs_index = np.asarray(spec.observation_indices, dtype=int)
        self._dims = list(spec.action_dims)
        self.reset()

    # -- state ------------------------------------------------------------------------
    @property
    def phase(self) -> int:
        return self._phase

    @property
    def phase_name(self) -> str:
        return f"phase_{self._phase}({'+'.join(self.spec.judges[self._phase])})"

    @property
    def done(self) -> bool:
        return self._done

    @property
    def timed_out(self) -> bool:
        return self._timed_out

    @property
    def last_info(self) -> AutomatonStepInfo | None:
        return self._info

    def _max_steps(self) -> int:
        return max(self.base.phases[self._phase].max_steps,
                   self.residual.phases[self._phase].max_steps)

    def _enter(self, phase: int) -> None:
        self._phase, self._steps, self._latched = phase, 0, set()
        self.base.phases[phase].policy.reset()
        self.residual.phases[phase].policy.reset()

    # -- SkillPolicy ------------------------------------------------------------------
    def reset(self) -> None:
        self._done = self._timed_out = False
        self._info: AutomatonStepInfo | None = None
        self._enter(0)

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        """Reduced action (executor layout's active dims) for the full observation."""
        if self._done:
            raise PolicyError(f"{self.spec.operator}: the skill is done; call reset()")
        if self._steps >= self._max_steps():
            self._done = self._timed_out = True
            raise PolicyError(f"{self.spec.operator}: {self.phase_name} used its "
                              f"{self._max_steps()} steps")
        obs = np.asarray(obs, dtype=float)
        base_vector = np.asarray(self.base.phases[self._phase].policy.select_action(obs))
        residual = expand_action(self.residual_layout, np.asarray(
            self.residual.phases[self._phase].policy.select_action(obs[self._obs_index])))
        self._steps += 1
        self._info = AutomatonStepInfo(step=self._steps, phase=self._phase,
                                       phase_name=self.phase_name, phase_step=self._steps,
                                       threshold=0.5)
        if self.layout.action_anchor is not None:
            # the base acts in its anchor's frame; the residual dims are plain ones
            return with_plain_values(self.layout, _widen_anchored(
                self.base_layout, self.layout, base_vector),
                {int(d): float(residual[d]) for d in self._dims})
        base = expand_action(self.base_layout, base_vector)
        base[self._dims] = residual[self._dims]
        return reduce_action(self.layout, base)

    def termination(self, history: np.ndarray) -> float:
        """Latch each acting automaton's termination; advance when all have fired."""
        if self._done:
            return 1.0 if not self._timed_out else 0.0
        if self._steps == 0:
            return 0.0
        rows = np.asarray(history, dtype=float)[-self._steps:]
        probabilities = []
        for judge in self.spec.judges[self._phase]:
            automaton = self.base if judge == "base" else self.residual
            phase = automaton.phases[self._phase]
            view = rows if judge == "base" else rows[:, self._obs_index]
            p = phase.probability(view)
            if p >= phase.resolved_threshold():
                self._latched.add(judge)
            probabilities.append(1.0 if judge in self._latched else p)
        probability = min(probabilities)
        assert self._info is not None
        self._info.probability = probability
        if set(self.spec.judges[self._phase]) <= self._latched:
            if self._phase == len(self.spec.judges) - 1:
                self._done = True
                self._info.event = "done"
                return 1.0
            self._info.event = "advanced"
            self._enter(self._phase + 1)
            return 0.0
        if self._steps >= self._max_steps():
            self._done = self._timed_out = True
            self._info.event = "timed_out"
        return probability


def load_complementary(directory: str | Path, operator: str, base: SkillAutomaton,
                       base_layout: ObservationLayout) -> ComplementarySkill:
    """The :class:`ComplementarySkill` trained by :func:`train_residual` under
    ``directory/<operator>``; errors name the missing or inconsistent file."""
    from bop_core.training import MinimumDurationTermination, OperatorRecord

    op_dir = Path(directory) / operator
    spec_path = op_dir / SPEC_FILE
    if not spec_path.is_file():
        raise PolicyFileError(f"{SPEC_FILE} is missing: no residual skill was trained for "
                              f"{operator!r} (train_residual)", source=spec_path)
    spec = ComplementarySpec.model_validate_json(spec_path.read_text(encoding="utf-8"))
    layout = ObservationLayout.load(op_dir / "layout.json")
    record = OperatorRecord.model_validate_json((op_dir / "record.json").read_text("utf-8"))
    residual = SkillAutomaton.load(op_dir / "automaton", expected_layout=layout)
    for phase, minimum in zip(residual.phases, record.phase_min_steps, strict=False):
        if phase.termination is not None and minimum > 0:
            phase.termination = MinimumDurationTermination(phase.termination, minimum)
    executor_layout = ObservationLayout.load(op_dir / EXECUTOR_LAYOUT_FILE)
    return ComplementarySkill(base, residual, base_layout, layout, executor_layout, spec)
