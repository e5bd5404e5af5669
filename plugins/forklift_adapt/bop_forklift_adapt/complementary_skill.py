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

**What the residual does: the lead-in** (:func:`lead_in_end`). The base skill is
expressed relative to its entities (the unload's targets are poses and heights above
the drop-off place), so once the uncovered offsets are back where the base
demonstrations start (the forks as high above the bed as they are above the ground when
a ground unload begins) the base skill sees its own kind of observation and does the
rest unchanged: drive in, lower onto the bed, back out. What the base has never seen is
the start: forks 1.6 m below the place. The residual skill is that lead-in, the first
stretch of the new demonstration in which the residual dims move and come to rest (for
the truck: the standstill raise to the bed height plus clearance), ended once they stand
still for ``min_still`` samples.

**Training** (:func:`train_residual`). A one-phase skill automaton on the residual
layout from the lead-in of the single demonstration: a diffusion sub-policy
``residual obs -> residual action`` and a termination predictor, written by
:func:`bop_core.training.train_operator`.

**Combination at run time** (:class:`ComplementarySkill`). Phase 0 is the residual
lead-in: the residual sub-policy sets the residual dims from the residual slice of the
full observation and every other action dim is held at zero (plain control references:
the executor layout's phase 0 is a plain phase, :attr:`bop_core.oracle.PhaseAnchor.
is_plain`). When its termination fires, the base automaton runs all its phases as it
was trained, on the full observation, and the skill is done when the base is: phase
``j + 1`` of the skill is phase ``j`` of the base, with the base's phase anchors
(height anchors included: the base lowers onto the bed by its own height target).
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
    PhaseAnchor,
    expand_action,
    reduce_action,
    residual_layout,
)
from bop_core.planning.model import Action
from bop_core.skills.automaton import AutomatonStepInfo, SkillAutomaton
from bop_core.training import TrainingConfig

SPEC_FILE = "complementary.json"
EXECUTOR_LAYOUT_FILE = "executor_layout.json"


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


def covered_values(base: Sequence[tuple[Demonstration, Mapping[str, str]]],
                   uncovered: Mapping[str, tuple[str, ...]],
                   parameter_map: Mapping[str, str], *, prefix: str = "pose.",
                   ) -> dict[str, dict[str, float]]:
    """New parameter -> uncovered world axis -> the value (m) the base demonstrations
    held it at (their mean; they never varied it): where the skills trained before see
    an entity of the new kind (for the truck slot: the ground height of every zone)."""
    out: dict[str, dict[str, float]] = {}
    for parameter, axes in uncovered.items():
        base_parameter = parameter_map[parameter]
        values = np.concatenate([_entity_positions(d, b[base_parameter], prefix)
                                 for d, b in base if base_parameter in b])
        out[parameter] = {a: float(values[:, POSITION_AXES.index(a)].mean()) for a in axes}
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
                 parameter_map: Mapping[str, str], base_phases: int = 1) -> ResidualPlan:
    """The residual layout, the executor's layout and the index maps (module docstring).

    The executor's layout is the base layout under the new operator's name with the
    residual action dims active too; an anchored base gets a plain lead-in phase in
    front of its ``base_phases`` phases (its own phase anchors, or its layout-level
    anchoring once per phase).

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
    phases = {}
    if base_layout.action_anchor is not None:
        # a layout anchored once for all its phases: its own fields, once per phase
        own = list(base_layout.phase_anchors) or [PhaseAnchor.model_validate(
            {k: getattr(base_layout, k) for k in PhaseAnchor.model_fields})] * base_phases
        if len(own) != base_phases:
            raise OracleError(f"{base_layout.operator!r} has {len(own)} anchored phases, "
                              f"its automaton {base_phases}")
        lead_in = PhaseAnchor(reference_level=base_layout.reference_level)
        phases = {"phase_anchors": tuple(a.model_dump() for a in (lead_in, *own))}
    executor = ObservationLayout.model_validate({
        **base_layout.model_dump(), "operator": new_layout.operator,
        "active_action_dims": active, "complementary_to": base_layout.operator,
        "base_fingerprint": base_layout.fingerprint, **phases})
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
    demonstration: str
    #: Samples of the demonstration's lead-in (the residual automaton's training data).
    lead_in_samples: int = Field(ge=1)
    #: The residual observation at the lead-in's end (what the base takes over from).
    handover_observation: tuple[float, ...] = ()
    #: :func:`covered_values`: where the skills trained before see the new entity.
    covered: dict[str, dict[str, float]] = {}


def lead_in_end(actions: np.ndarray, act_tolerance: float = 0.02, min_still: int = 5) -> int:
    """The sample that ends the lead-in of ``actions`` (T, k), the residual dims of a
    demonstration: the first one after they have moved (some ``|a| > act_tolerance``)
    from which they stay still for ``min_still`` samples. Raises
    :class:`~bop_core.oracle.OracleError` when they never move or never come to rest."""
    moving = (np.abs(np.asarray(actions, dtype=float)) > act_tolerance).any(axis=1)
    if not moving.any():
        raise OracleError("the residual dims never move in the new demonstration: nothing "
                          f"for a residual skill to learn (|a| <= {act_tolerance})")
    first = int(np.argmax(moving))
    for t in range(first + 1, len(moving) - min_still + 1):
        if not moving[t:t + min_still].any():
            return t
    raise OracleError(f"the residual dims move from sample {first} on and never stand "
                      f"still for {min_still} samples: the demonstration has no lead-in "
                      "for the base skill to take over from")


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
                   binding: Mapping[str, str], base_layout: ObservationLayout,
                   config: TrainingConfig, out_dir: str | Path, *, say=None,
                   act_tolerance: float = 0.02,
                   covered: Mapping[str, Mapping[str, float]] | None = None
                   ) -> ComplementarySpec:
    """Train the one-phase residual automaton of ``action`` on the lead-in of the single
    ``demo`` (:func:`lead_in_end`) under ``out_dir/<operator>/`` and write
    :data:`SPEC_FILE` and the executor's layout there. Re-running with the same inputs
    skips the training."""
    from bop_core.segmentation import Segmentation, SkillSegmentation
    from bop_core.training import PreparedOperator, demonstration_observations, train_operator

    observations = demonstration_observations(demo, plan.layout, binding, config)
    actions = reduce_action(plan.layout, demo.actions)
    end = lead_in_end(actions, act_tolerance, config.segmentation.min_size)
    lead_in = Segmentation(demonstration_id=demo.id, n_samples=end, signal="residual lead-in")
    segmentation = SkillSegmentation(n_phases=1, detected_phases={demo.id: 1},
                                     segmentations=[lead_in])
    prepared = PreparedOperator(
        action=action, layout=plan.layout, demonstrations=[demo.id],
        observations=[observations[:end]], actions=[actions[:end]], segmentation=segmentation,
        fingerprint=_digest(config.model_dump(mode="json", exclude={"threads"}),
                            plan.layout.fingerprint, demo.id, observations[:end],
                            actions[:end]))
    root = Path(out_dir)
    with _torch_threads(config.threads):
        record = train_operator(prepared, root, config, progress=False, say=say)
    spec = ComplementarySpec(
        operator=action.name, base_operator=base_layout.operator,
        base_fingerprint=base_layout.fingerprint, uncovered=plan.uncovered,
        observation_indices=plan.observation_indices, action_dims=plan.action_dims,
        demonstration=demo.id, lead_in_samples=end,
        handover_observation=tuple(float(v) for v in observations[end]),
        covered={p: dict(v) for p, v in (covered or {}).items()})
    op_dir = root / action.name
    plan.executor_layout.save(op_dir / EXECUTOR_LAYOUT_FILE)
    from bop_core.graph.io import atomic_write_text

    atomic_write_text(op_dir / SPEC_FILE, spec.model_dump_json(indent=2) + "\n")
    atomic_write_text(op_dir / "record.json", record.model_dump_json(indent=2) + "\n")
    return spec


class ComplementarySkill:
    """The residual lead-in, then the base automaton, as one SkillPolicy (module
    docstring).

    Exposes what the executor reads from an automaton: ``phase`` (0 the lead-in, ``j + 1``
    the base's phase ``j``), ``phase_name``, ``done``, ``timed_out``, ``last_info``,
    ``handover_blocked`` and ``resume()``.
    """

    def __init__(self, base: SkillAutomaton, residual: SkillAutomaton,
                 base_layout: ObservationLayout, residual_layout_: ObservationLayout,
                 executor_layout: ObservationLayout, spec: ComplementarySpec):
        if len(residual.phases) != 1:
            raise PolicyError(f"{spec.operator}: the residual automaton has "
                              f"{len(residual.phases)} phases; its lead-in is one")
        if executor_layout.phase_anchors and \
                len(executor_layout.phase_anchors) != len(base.phases) + 1:
            raise PolicyError(f"{spec.operator}: the executor layout has "
                              f"{len(executor_layout.phase_anchors)} phases, the lead-in and "
                              f"the base automaton {1 + len(base.phases)}")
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
        return 0 if self._lead_in else self.base.phase + 1

    @property
    def phase_name(self) -> str:
        return "lead_in(residual)" if self._lead_in else f"{self.base.phase_name}(base)"

    @property
    def done(self) -> bool:
        return not self._lead_in and self.base.done

    @property
    def timed_out(self) -> bool:
        return self.residual.timed_out if self._lead_in else self.base.timed_out

    @property
    def last_info(self) -> AutomatonStepInfo | None:
        return (self.residual if self._lead_in else self.base).last_info

    @property
    def handover_blocked(self) -> bool:
        return self.base.handover_blocked

    @handover_blocked.setter
    def handover_blocked(self, value: bool) -> None:
        # the lead-in ends by its own termination; the base's phases hand over as trained
        self.base.handover_blocked = bool(value) and not self._lead_in

    # -- SkillPolicy ------------------------------------------------------------------
    def reset(self) -> None:
        self._lead_in = True
        self.residual.reset()
        self.base.reset()

    def resume(self) -> None:
        """Keep running the base's last phase (the executor's effect check)."""
        self.base.resume()

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        """Reduced action (the executor layout's active dims, as phase ``phase`` acts)
        for the full observation."""
        obs = np.asarray(obs, dtype=float)
        if self._lead_in:
            residual = expand_action(self.residual_layout, np.asarray(
                self.residual.select_action(obs[self._obs_index])))
            full = np.zeros(self.layout.action_size)
            full[self._dims] = residual[self._dims]  # everything else holds still
            return reduce_action(self.layout, full)
        base_vector = np.asarray(self.base.select_action(obs))
        if self.layout.action_anchor is not None:
            return _widen_anchored(self.base_layout, self.layout, base_vector)
        return reduce_action(self.layout, expand_action(self.base_layout, base_vector))

    def termination(self, history: np.ndarray) -> float:
        """The lead-in's termination on the residual view; once it fires, the base
        automaton's on the full observation (the base's phase history starts then)."""
        if not self._lead_in:
            return float(self.base.termination(history))
        rows = np.asarray(history, dtype=float)[:, self._obs_index]
        probability = float(self.residual.termination(rows))
        if self.residual.done and not self.residual.timed_out:
            self._lead_in = False
            return 0.0
        return probability


def load_complementary(directory: str | Path, operator: str, base: SkillAutomaton,
                       base_layout: ObservationLayout) -> ComplementarySkill:
    """The :class:`ComplementarySkill` trained by :func:`train_residual` under
    ``directory/<operator>``; errors name the missing or inconsistent file."""
    from pydantic import ValidationError

    from bop_core.training import MinimumDurationTermination, OperatorRecord

    op_dir = Path(directory) / operator
    spec_path = op_dir / SPEC_FILE
    if not spec_path.is_file():
        raise PolicyFileError(f"{SPEC_FILE} is missing: no residual skill was trained for "
                              f"{operator!r} (train_residual)", source=spec_path)
    try:
        spec = ComplementarySpec.model_validate_json(spec_path.read_text(encoding="utf-8"))
    except ValidationError as exc:
        raise PolicyFileError(f"not a residual skill spec of this version ({exc.error_count()} "
                              "errors); retrain the residual (train_residual)",
                              source=spec_path) from exc
    layout = ObservationLayout.load(op_dir / "layout.json")
    record = OperatorRecord.model_validate_json((op_dir / "record.json").read_text("utf-8"))
    residual = SkillAutomaton.load(op_dir / "automaton", expected_layout=layout)
    for phase, minimum in zip(residual.phases, record.phase_min_steps, strict=False):
        if phase.termination is not None and minimum > 0:
            phase.termination = MinimumDurationTermination(phase.termination, minimum)
    executor_layout = ObservationLayout.load(op_dir / EXECUTOR_LAYOUT_FILE)
    return ComplementarySkill(base, residual, base_layout, layout, executor_layout, spec)
