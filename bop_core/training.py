"""Train every operator's skill automaton from the demonstrations and the learned domain.

Paper section 4.4 (Training Controls, Termination Condition Learning). For each operator
``o_i`` of the learned domain:

1. its demonstrations are the ones supporting an edge labelled ``o_i`` in the graph the
   domain was learned from; the solver's edge groundings
   (``abstraction.stats["edge_groundings"]``) name the objects bound to ``o_i``'s
   parameters on that edge, and each demonstration names the physical entities it acted on
   (``metadata["entities"]``). Together they give the map rho from learned objects to the
   entities of the training scene (:func:`object_entity_map`) and each demonstration's
   binding ``parameter -> entity``;
2. the oracle fixes the observation/action layout (eqs. 21-22, action pruning);
3. change points split every demonstration into the same number of phases ``J_i``;
4. phase ``j`` trains one diffusion sub-policy ``pi_{i,j}`` on its observation-action pairs
   (eq. 15) and one Transformer termination predictor ``beta_{i,j}`` on the phase's
   sequences labelled 1 in the ``delta``-window around the phase end (eqs. 16-20).

Demonstration channels (world frame ``W``): ``observations[ee_channel]`` and
``observations[pose_prefix + entity]`` are ``(T, 7)`` rows ``x, y, z`` (m) and the unit
quaternion ``qx, qy, qz, qw`` of ``T_W_ee`` and ``T_W_entity`` at each step;
``actions`` are the control references (platform units).

Files (``out_dir``)::

    skills.json                  SkillLibraryManifest: domain, rho, operators (written last)
    domain.pddl                  the learned domain the skills were trained for
    <operator>/layout.json       the oracle layout (ObservationLayout)
    <operator>/segmentation.json breakpoints of every demonstration
    <operator>/automaton/        SkillAutomaton.load() reads it
        phase_XX/policy/         DiffusionSubPolicy (config.json + model.safetensors)
        phase_XX/termination/    TerminationPredictor
        phase_XX/complete.json   marker: this phase is trained (with its fingerprint)
        automaton.json           written when every phase is complete

Training is seeded (every part derives its seed from ``TrainingConfig.seed``, the operator
and the phase) and resumable: a part whose marker carries the fingerprint of the same
config, layout and data is skipped, so an interrupted run continues where it stopped.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from bop_core.abstraction.asp_program import pddl_identifier
from bop_core.abstraction.types import Abstraction
from bop_core.data.demonstration import Demonstration, validate_demonstration
from bop_core.errors import BopError, DemonstrationError, InputFormatError, PolicyFileError
from bop_core.graph.model import TransitionGraph
from bop_core.oracle import (
    ObservationLayout,
    RotationEncoding,
    build_layout,
    build_observation_sequence,
    operator_entities,
    reduce_action,
)
from bop_core.planning.model import Action, Domain
from bop_core.segmentation import SegmentationConfig, SkillSegmentation, segment_skill
from bop_core.skills.anchored import AnchoredActions
from bop_core.skills.corrective import CorrectiveAugmentation

LIBRARY_FORMAT = "bop.skill_library"
LIBRARY_FORMAT_VERSION = 1
LIBRARY_FILE = "skills.json"
MARKER_FILE = "complete.json"
Progress = Callable[[str], None]
#: ``project(demonstration, source_entity, target_entity) -> Demonstration`` (Platform.project)
Projection = Callable[[Demonstration, str, str], Demonstration]


class TrainingError(BopError):
    """The demonstrations and the learned domain do not fit together for skill training."""


class TrainingConfig(BaseModel):
    """How skills are trained. Defaults are the paper's sizes and run on a CPU.

    ``diffusion`` / ``termination`` are the per-phase model configs (their ``layout`` is
    filled in per operator). ``n_phases`` fixes ``J_i`` per operator name (otherwise the
    segmentation decides). Each phase may run ``phase_step_margin`` times its longest
    demonstrated duration plus ``phase_step_extra`` steps before it times out.
    ``offset_axes`` / ``rotation_encoding`` / ``relative_transform`` / ``relative_axes`` /
    ``rotation_axes`` shape the oracle observation (:func:`~bop_core.oracle.build_layout`);
    ``axes_by_label`` overrides both position axes (offset and relative translation) for
    the entities with that perception label (``Demonstration.metadata["entity_labels"]``),
    e.g. ``{"pallet": ("x", "y")}`` when a pallet's height is only perception noise.
    ``corrective`` adds displaced copies of every demonstration with relabelled actions
    (:mod:`bop_core.skills.corrective`; none by default). ``trim_leading_phases`` names
    recorded phases (``Demonstration.metadata["phases"]``, ``[name, first sample]`` pairs)
    that are not part of the skill: each demonstration is trained on from the sample after
    the last one recorded in such a phase (:func:`trim_leading_phases`).
    ``anchored_actions`` re-expresses the planar action target in the frame of the entity
    the skill acts on (:mod:`bop_core.skills.anchored`; off by default).
    ``termination_thresholds`` sets the firing threshold ``tau_{i,j}`` of single phases
    (operator name -> phase index -> threshold; the others keep the termination model's
    ``threshold``): a phase whose handover must not come early, such as an unload's place
    phase that sets the pallet down where it ends, can ask for a surer predictor.
    ``threads`` sets
    torch's intra-op threads while training (``None`` keeps torch's setting; 1 is fastest
    on a small shared CPU).
    """

    model_config = ConfigDict(extra="forbid")

    seed: int = 0
    segmentation: SegmentationConfig = SegmentationConfig()
    n_phases: dict[str, int] = {}
    diffusion: dict[str, Any] = {}
    termination: dict[str, Any] = {}
    rotation_encoding: RotationEncoding = "6d"
    offset_axes: tuple[str, ...] = ("x", "y", "z")
    relative_transform: Literal["unary", "all"] = "unary"
    relative_axes: tuple[str, ...] = ("x", "y", "z")
    rotation_axes: tuple[str, ...] | None = None
    axes_by_label: dict[str, tuple[str, ...]] = {}
    corrective: CorrectiveAugmentation = CorrectiveAugmentation()
    anchored_actions: AnchoredActions = AnchoredActions()
    termination_thresholds: dict[str, dict[int, float]] = {}
    trim_leading_phases: tuple[str, ...] = ()
    phase_step_margin: float = Field(3.0, ge=1.0)
    phase_step_extra: int = Field(20, ge=0)
    phase_min_fraction: float = Field(0.5, ge=0.0, le=1.0)
    phase_overlap: int = Field(0, ge=0)
    ee_channel: str = "ee_pose"
    pose_prefix: str = "pose."
    device: str = "cpu"
    threads: int | None = Field(None, ge=1)

    @field_validator("termination_thresholds")
    @classmethod
    def _thresholds_are_probabilities(cls, value: dict[str, dict[int, float]]
                                      ) -> dict[str, dict[int, float]]:
        for operator, phases in value.items():
            for phase, threshold in phases.items():
                if not 0.0 < threshold <= 1.0 or phase < 0:
                    raise ValueError(f"termination_thresholds[{operator!r}][{phase}] = "
                                     f"{threshold}: a phase index >= 0 needs a threshold "
                                     "in (0, 1]")
        return value

    @classmethod
    def small(cls, seed: int = 0, **overrides: Any) -> TrainingConfig:
        """Tiny networks and short training, for tests and CI on a shared CPU (not the
        paper's configuration)."""
        base: dict[str, Any] = dict(
            seed=seed, threads=1,
            diffusion=dict(hidden_dim=64, n_blocks=2, step_embedding_dim=32,
                           training_steps=1200, batch_size=128, learning_rate=2e-3),
            termination=dict(window=16, hidden_dim=32, layers=1, heads=2, delta=4,
                             training_steps=600, batch_size=128, learning_rate=2e-3))
        base.update(overrides)
        return cls(**base)

    def diffusion_config(self, layout: ObservationLayout, sampling_seed: int) -> Any:
        from bop_core.skills.diffusion import DiffusionPolicyConfig

        return DiffusionPolicyConfig(**{**self.diffusion, "layout": layout,
                                        "sampling_seed": sampling_seed})

    def termination_config(self, layout: ObservationLayout) -> Any:
        from bop_core.skills.termination import TerminationConfig

        return TerminationConfig(**{**self.termination, "layout": layout})


class OperatorRecord(BaseModel):
    """One operator of a skill library (paths relative to the library directory)."""

    name: str
    parameters: tuple[str, ...]
    entities: tuple[str, ...]
    layout: str
    automaton: str
    phases: int
    phase_min_steps: list[int] = []
    demonstrations: list[str]
    fingerprint: str


class SkillLibraryManifest(BaseModel):
    """``skills.json``: what was trained, for which domain and training scene.

    ``object_entities`` is rho of the training scene (learned object -> entity name),
    ``entity_labels`` the perception label of every entity.
    """

    model_config = ConfigDict(extra="forbid")

    format: str = LIBRARY_FORMAT
    format_version: int = LIBRARY_FORMAT_VERSION
    domain_file: str = "domain.pddl"
    object_entities: dict[str, str]
    entity_labels: dict[str, str]
    operators: dict[str, OperatorRecord]
    config: TrainingConfig
    seconds: float = 0.0


class DemonstrationBinding(BaseModel):
    """A demonstration of an operator with its parameter -> entity binding."""

    model_config = ConfigDict(frozen=True)
    demonstration: str
    operator: str
    edge: str
    binding: dict[str, str]


# --- rho of the training scene ------------------------------------------------------------
def _demo_entities(demo: Demonstration) -> list[str]:
    entities = demo.metadata.get("entities")
    if not isinstance(entities, list | tuple) or not entities or \
            not all(isinstance(e, str) and e for e in entities):
        raise DemonstrationError(
            f"demonstration {demo.id!r}: metadata field 'entities' must list the names of the "
            f"entities the skill acted on (got {entities!r}); the platform records them",
            demo.id)
    return list(entities)


def _edge_support(graph: TransitionGraph, groundings: Mapping[str, Sequence[str]],
                  domain: Domain) -> list[tuple[str, Action, list[str], list[str]]]:
    """``(edge key, action, objects bound to its parameters, supporting demo ids)``."""
    rows = []
    for edge in graph.edges:
        key = f"{edge.source} {edge.label} {edge.target}"
        if key not in groundings:
            raise TrainingError(f"the abstraction has no grounding for edge {key!r} of graph "
                                f"{graph.name!r}; was it learned from this graph?")
        action = domain.action(pddl_identifier(edge.label))
        objects = list(groundings[key])
        if len(objects) != len(action.parameters):
            raise TrainingError(f"edge {key!r}: {len(objects)} grounded objects for the "
                                f"{len(action.parameters)} parameters of {action.name!r}")
        rows.append((key, action, objects, list(edge.demonstrations)))
    return rows


def object_entity_map(abstraction: Abstraction, graph: TransitionGraph,
                      demonstrations: Sequence[Demonstration]) -> dict[str, str]:
    """rho of the training scene: learned object -> physical entity, a bijection.

    An object bound to a used parameter on an edge must be one of the entities named by
    every demonstration supporting that edge; the unique assignment consistent with all
    edges is returned. Raises :class:`TrainingError` when the solver used a different
    number of objects than there are entities (pass ``AbstractionBounds(num_objects=...)``),
    when no assignment is consistent or when several are (the demonstrations do not tell
    the objects apart).
    """
    groundings = abstraction.stats.get("edge_groundings", {}).get(graph.name)
    if groundings is None:
        raise TrainingError(f"abstraction.stats['edge_groundings'] has no entry for graph "
                            f"{graph.name!r}; learn the domain from this graph")
    by_id = {d.id: d for d in demonstrations}
    objects = list(abstraction.stats.get("graph_objects", {}).get(graph.name,
                                                                  abstraction.objects))
    entities = sorted({e for d in demonstrations for e in _demo_entities(d)})
    if len(objects) != len(entities):
        raise TrainingError(
            f"the learned model of graph {graph.name!r} has {len(objects)} objects {objects} "
            f"but the demonstrations act on {len(entities)} entities {entities}; relearn with "
            f"AbstractionBounds(num_objects={len(entities)}) so rho can be a bijection")
    candidates = {o: set(entities) for o in objects}
    for key, action, bound, demo_ids in _edge_support(graph, groundings, abstraction.domain):
        used = set(operator_entities(action))
        for parameter, obj in zip(action.parameters, bound, strict=True):
            if parameter not in used:
                continue
            for demo_id in demo_ids:
                if demo_id not in by_id:
                    raise TrainingError(f"edge {key!r} is supported by demonstration "
                                        f"{demo_id!r}, which was not given")
                candidates[obj] &= set(_demo_entities(by_id[demo_id]))
    solutions: list[dict[str, str]] = []

    def search(index: int, chosen: dict[str, str]) -> None:
        if len(solutions) > 1:
            return
        if index == len(objects):
            solutions.append(dict(chosen))
            return
        obj = objects[index]
        for entity in sorted(candidates[obj] - set(chosen.values())):
            chosen[obj] = entity
            search(index + 1, chosen)
            del chosen[obj]

    search(0, {})
    if not solutions:
        raise TrainingError(f"no bijection between the learned objects and the entities fits "
                            f"the demonstrations (candidates: "
                            f"{ {o: sorted(c) for o, c in candidates.items()} }); check the "
                            "demonstrations' metadata['entities']")
    if len(solutions) > 1:
        raise TrainingError(f"the demonstrations do not determine rho: both {solutions[0]} and "
                            f"{solutions[1]} fit; add demonstrations that act on the "
                            "undetermined entities")
    return solutions[0]


def operator_bindings(abstraction: Abstraction, graph: TransitionGraph,
                      demonstrations: Sequence[Demonstration],
                      rho: Mapping[str, str]) -> dict[str, list[DemonstrationBinding]]:
    """Operator name -> its demonstrations, each with its ``parameter -> entity`` binding."""
    groundings = abstraction.stats["edge_groundings"][graph.name]
    out: dict[str, list[DemonstrationBinding]] = {a.name: [] for a in abstraction.domain.actions}
    for key, action, bound, demo_ids in _edge_support(graph, groundings, abstraction.domain):
        binding = {p: rho[o] for p, o in zip(action.parameters, bound, strict=True)}
        for demo_id in demo_ids:
            out[action.name].append(DemonstrationBinding(demonstration=demo_id,
                                                         operator=action.name, edge=key,
                                                         binding=binding))
    return out


# --- per-demonstration arrays -------------------------------------------------------------
def _pose_stack(demo: Demonstration, channel: str) -> np.ndarray:
    """``(T, 4, 4)`` world poses from a ``(T, 7)`` channel; errors name demo and channel."""
    from scipy.spatial.transform import Rotation

    if channel not in demo.observations:
        raise DemonstrationError(f"demonstration {demo.id!r} has no observation channel "
                                 f"{channel!r} (channels: {sorted(demo.observations)})", demo.id)
    rows = np.asarray(demo.observations[channel], dtype=float)
    if rows.ndim != 2 or rows.shape[1] != 7:
        raise DemonstrationError(f"demonstration {demo.id!r}: channel {channel!r} must be "
                                 f"(T, 7) position + quaternion, got {rows.shape}", demo.id)
    norms = np.linalg.norm(rows[:, 3:], axis=1)
    if np.any(np.abs(norms - 1.0) > 1e-3):
        bad = int(np.argmax(np.abs(norms - 1.0) > 1e-3))
        raise DemonstrationError(f"demonstration {demo.id!r}: channel {channel!r} row {bad} "
                                 f"has a quaternion of norm {norms[bad]:.4f}", demo.id)
    stack = np.tile(np.eye(4), (len(rows), 1, 1))
    stack[:, :3, :3] = Rotation.from_quat(rows[:, 3:] / norms[:, None]).as_matrix()
    stack[:, :3, 3] = rows[:, :3]
    return stack


def demonstration_poses(demo: Demonstration, layout: ObservationLayout,
                        binding: Mapping[str, str], config: TrainingConfig,
                        offset: tuple[float, float, float] | None = None
                        ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """World pose stacks ``(T, 4, 4)`` of the end effector and of every layout entity
    (keyed by entity name under ``binding``) of one demonstration; with ``offset`` those
    of its corrective copy with the end effector displaced by it
    (:mod:`bop_core.skills.corrective`)."""
    ee = _pose_stack(demo, config.ee_channel)
    poses = {}
    for entity in layout.entities:
        name = binding.get(entity, entity)
        poses[name] = _pose_stack(demo, config.pose_prefix + name)
    if offset is not None:
        from bop_core.skills.corrective import displaced_poses

        corrective = config.corrective
        ee, poses = displaced_poses(ee, poses, offset, corrective.carried_motion,
                                    corrective.carried_window)
    return ee, poses


def demonstration_observations(demo: Demonstration, layout: ObservationLayout,
                               binding: Mapping[str, str], config: TrainingConfig,
                               offset: tuple[float, float, float] | None = None) -> np.ndarray:
    """The oracle observations ``(T, d)`` of one demonstration under ``binding``; with
    ``offset`` those of its corrective copy (:func:`demonstration_poses`)."""
    ee, poses = demonstration_poses(demo, layout, binding, config, offset)
    return build_observation_sequence(layout, poses, ee, binding)


def policy_actions(demo: Demonstration, actions: np.ndarray, layout: ObservationLayout,
                   binding: Mapping[str, str], config: TrainingConfig,
                   offset: tuple[float, float, float] | None = None) -> np.ndarray:
    """The policy's training targets for control references ``actions (T, m)`` of ``demo``
    (or of its corrective copy at ``offset``): the active dims, or with an anchored layout
    the target in the anchor's frame (:func:`bop_core.skills.anchored.policy_targets`)."""
    if layout.action_anchor is None:
        return reduce_action(layout, actions)
    from bop_core.skills.anchored import policy_targets

    ee, poses = demonstration_poses(demo, layout, binding, config, offset)
    anchor = binding.get(layout.action_anchor, layout.action_anchor)
    height = held = None
    if layout.height_anchor is not None:
        height = poses[binding.get(layout.height_anchor, layout.height_anchor)]
    if layout.held_entity is not None:
        held = poses[binding.get(layout.held_entity, layout.held_entity)]
    return policy_targets(layout, actions, ee, poses[anchor], height, held)


def reference_level(operator: str, demos: Sequence[Demonstration]) -> str | None:
    """The platform reference level of ``operator``'s demonstrations
    (``metadata["reference_level"]``, ``None`` for the default control reference); raises
    :class:`TrainingError` naming two demonstrations that disagree."""
    levels = {d.id: d.metadata.get("reference_level") for d in demos}
    distinct = sorted(set(levels.values()), key=str)
    if len(distinct) > 1:
        first = {level: demo for demo, level in reversed(list(levels.items()))}
        raise TrainingError(
            f"operator {operator!r}: its demonstrations are at different reference levels "
            + ", ".join(f"{first[level]!r} at {level!r}" for level in distinct)
            + "; record every demonstration of a skill at the same level")
    return distinct[0] if distinct else None


def _entity_stacks(layout: ObservationLayout, demos: Sequence[Demonstration],
                   bindings: Sequence[DemonstrationBinding], config: TrainingConfig
                   ) -> list[tuple[np.ndarray, dict[str, np.ndarray]]]:
    """Per demonstration, the end effector's world poses ``(T, 4, 4)`` and every layout
    entity's (by parameter name)."""
    stacks = []
    for demo, b in zip(demos, bindings, strict=True):
        ee, poses = demonstration_poses(demo, layout, b.binding, config)
        stacks.append((ee, {e: poses[b.binding.get(e, e)] for e in layout.entities}))
    return stacks


def anchor_layout(layout: ObservationLayout, demos: Sequence[Demonstration],
                  bindings: Sequence[DemonstrationBinding], config: TrainingConfig
                  ) -> ObservationLayout:
    """``layout`` with the anchor of its actions (:func:`~bop_core.skills.anchored.
    choose_anchor`) when ``config.anchored_actions`` is enabled for its operator, else
    unchanged."""
    anchored = config.anchored_actions
    if not anchored.enabled or layout.operator in anchored.skip:
        return layout
    from bop_core.skills.anchored import (
        carried_at_start,
        check_pose_dims,
        choose_anchor,
        choose_height_anchor,
    )

    check_pose_dims(layout.operator, layout.active_action_dims, anchored.pose_dims)
    stacks = _entity_stacks(layout, demos, bindings, config)
    anchor = choose_anchor(layout.operator, layout.entities, stacks, anchored)
    update: dict[str, Any] = {"action_anchor": anchor,
                              "anchor_pose_dims": tuple(anchored.pose_dims),
                              "anchor_x_absolute": layout.reference_level
                              in anchored.goal_levels,
                              "anchor_stop_line": anchored.stop_line and
                              layout.reference_level not in anchored.goal_levels}
    if anchored.height_dim is not None and anchored.height_dim in layout.active_action_dims:
        update["anchor_height_dim"] = anchored.height_dim
        update["height_anchor"] = choose_height_anchor(
            layout.operator, layout.entities, stacks, anchor, anchored.carried_tolerance)
    held = [e for e in layout.entities
            if all(carried_at_start(ee, entity_stacks[e], anchored.carried_travel)
                   for ee, entity_stacks in stacks)]
    if held and anchored.steer_held:
        update["held_entity"] = held[0]
    anchored_layout = ObservationLayout.model_validate({**layout.model_dump(), **update})
    if anchored.x_envelope and not anchored_layout.anchor_x_absolute:
        from bop_core.skills.anchored import x_range

        anchored_layout = anchored_layout.model_copy(
            update={"anchor_x_range": x_range(anchored_layout, stacks)})
    return anchored_layout


def anchor_phases(layout: ObservationLayout, demos: Sequence[Demonstration],
                  bindings: Sequence[DemonstrationBinding], segmentations: Sequence[Any],
                  config: TrainingConfig, phase_levels: Sequence[str | None] = ()
                  ) -> ObservationLayout:
    """``layout`` with one :class:`~bop_core.oracle.PhaseAnchor` per automaton phase when
    the phases act differently, else unchanged: each phase's reference level
    (``phase_levels``, :func:`~bop_core.reference_levels.segment_by_levels`) and, with
    ``config.anchored_actions.per_phase``, its own anchors
    (:func:`~bop_core.skills.anchored.choose_phase_anchors`: an unload's place phase steers
    the carried pallet onto the drop-off, its retract backs out of the pallet it has set
    down). ``segmentations`` are those of ``demos``, in order."""
    from bop_core.oracle import PhaseAnchor

    anchored = config.anchored_actions
    count = segmentations[0].n_phases if segmentations else 1
    levels = list(phase_levels) or [layout.reference_level] * count
    shared = PhaseAnchor(action_anchor=layout.action_anchor, held_entity=layout.held_entity,
                         height_anchor=layout.height_anchor,
                         anchor_x_range=layout.anchor_x_range)
    phases = [shared] * count
    if layout.action_anchor is not None and anchored.per_phase and count > 1:
        from bop_core.skills.anchored import choose_phase_anchors

        stacks = _entity_stacks(layout, demos, bindings, config)
        goals = [j for j, level in enumerate(levels) if level in anchored.goal_levels]
        phases = choose_phase_anchors(layout, stacks, [seg.phases() for seg in segmentations],
                                      anchored, [np.asarray(d.actions) for d in demos], goals)
    anchored_layout = layout.action_anchor is not None
    phases = [p.model_copy(update={"reference_level": level,
                                   "anchor_x_absolute": anchored_layout and (
                                       level in anchored.goal_levels
                                       if level is not None else layout.anchor_x_absolute)})
              for p, level in zip(phases, levels, strict=True)]
    as_layout = shared.model_copy(update={"reference_level": layout.reference_level,
                                          "anchor_x_absolute": layout.anchor_x_absolute})
    if all(p == as_layout for p in phases):
        return layout
    return ObservationLayout.model_validate({**layout.model_dump(),
                                             "phase_anchors": [p.model_dump() for p in phases]})


# --- fingerprints and markers ---------------------------------------------------------------
def _digest(*parts: Any) -> str:
    hasher = hashlib.sha256()
    for part in parts:
        if isinstance(part, np.ndarray):
            hasher.update(str(part.shape).encode())
            hasher.update(np.ascontiguousarray(part, dtype=np.float64).tobytes())
        else:
            hasher.update(json.dumps(part, sort_keys=True, default=str).encode())
    return hasher.hexdigest()


def part_seed(seed: int, operator: str, phase: int, kind: str) -> int:
    """The seed of one part: a stable hash of the run seed, operator, phase and kind."""
    return int(_digest(seed, operator, phase, kind)[:8], 16) % (2 ** 31)


class PhaseMarker(BaseModel):
    """``phase_XX/complete.json``: the part is trained; ``fingerprint`` says for what."""

    fingerprint: str
    seed: int
    samples: int
    seconds: float
    diffusion_final_loss: float
    termination_final_loss: float


def _read_marker(path: Path) -> PhaseMarker | None:
    try:
        return PhaseMarker.model_validate_json(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, ValidationError):
        return None


def _write_json_atomic(path: Path, data: BaseModel | Mapping[str, Any]) -> None:
    from bop_core.graph.io import atomic_write_text

    text = (data.model_dump_json(indent=2) if isinstance(data, BaseModel)
            else json.dumps(data, indent=2, sort_keys=True))
    atomic_write_text(path, text + "\n")


# --- training -----------------------------------------------------------------------------
class PhaseData(BaseModel):
    """The training arrays of one phase (kept out of the saved records)."""

    model_config = ConfigDict(arbitrary_types_allowed=True)
    observations: list[np.ndarray]
    actions: list[np.ndarray]
    lagged: list[np.ndarray]
    termination: list[tuple[np.ndarray, np.ndarray]]
    longest: int
    shortest: int


def _phase_data(observations: Sequence[np.ndarray], actions: Sequence[np.ndarray],
                breakpoints: Sequence[Sequence[int]], phase: int, delta: int,
                overlap: int = 0, motion_lag: int = 0) -> PhaseData:
    """The phase's slices of every demonstration; ``lagged`` are the observations
    ``motion_lag`` steps earlier, taken over the whole demonstration (a phase continues
    the motion of the one before, as the automaton hands it over)."""
    from bop_core.skills.diffusion import lagged_observations
    from bop_core.skills.termination import phase_termination_sequence

    obs_parts, act_parts, lag_parts, term, lengths = [], [], [], [], []
    for obs, act, bps in zip(observations, actions, breakpoints, strict=True):
        bounds = [0, *bps, len(obs)]
        start, end = bounds[phase], bounds[phase + 1]
        first = max(0, start - overlap)
        obs_parts.append(obs[first:end])
        act_parts.append(act[first:end])
        lag_parts.append(lagged_observations(obs, motion_lag)[first:end])
        lengths.append(end - start)
        term.append(phase_termination_sequence(obs, list(bps), phase, delta))
    return PhaseData(observations=obs_parts, actions=act_parts, lagged=lag_parts,
                     termination=term, longest=max(lengths), shortest=min(lengths))


def _train_phase(data: PhaseData, layout: ObservationLayout, config: TrainingConfig,
                 operator: str, phase: int, directory: Path, fingerprint: str,
                 progress: bool) -> PhaseMarker:
    from bop_core.skills.diffusion import DiffusionSubPolicy, chunk_episodes
    from bop_core.skills.termination import TerminationPredictor

    started = time.perf_counter()
    seed = part_seed(config.seed, operator, phase, "diffusion")
    policy = DiffusionSubPolicy(config.diffusion_config(layout, seed), device=config.device)
    if policy.config.horizon > 1:
        obs, act = chunk_episodes(data.observations, data.actions, policy.config.horizon)
    else:
        obs, act = np.concatenate(data.observations), np.concatenate(data.actions)
    lagged = np.concatenate(data.lagged) if policy.config.motion_lag else None
    diffusion = policy.fit(obs, act, seed=seed, progress=progress, lagged=lagged)
    predictor = TerminationPredictor(config.termination_config(layout), device=config.device)
    termination = predictor.fit(data.termination, progress=progress,
                                seed=part_seed(config.seed, operator, phase, "termination"))
    policy.save(directory / "policy")
    predictor.save(directory / "termination")
    marker = PhaseMarker(fingerprint=fingerprint, seed=seed, samples=len(obs),
                         seconds=round(time.perf_counter() - started, 3),
                         diffusion_final_loss=diffusion.final_loss,
                         termination_final_loss=termination.final_loss)
    _write_json_atomic(directory / MARKER_FILE, marker)
    return marker


def trim_leading_phases(demo: Demonstration, names: Sequence[str]) -> Demonstration:
    """``demo`` from the first sample after the last one recorded in a phase named in
    ``names`` (``demo.metadata["phases"]``: ``[name, first sample]`` pairs in order), e.g.
    dropping the approach a forklift controller re-planned with its navigation module
    before the manipulation proper; unchanged when no such phase is recorded. Times are
    shifted to start at 0; the snapshots and frames are kept. Raises
    :class:`~bop_core.errors.DemonstrationError` when nothing would be left.
    """
    phases = demo.metadata.get("phases") or []
    if not names or not phases:
        return demo
    try:
        starts = [(str(name), int(first)) for name, first in phases]
    except (TypeError, ValueError) as exc:
        raise DemonstrationError(f"demonstration {demo.id!r}: metadata field 'phases' must be "
                                 f"[name, first sample] pairs, got {phases!r}", demo.id) from exc
    cut = 0
    for k, (name, _) in enumerate(starts):
        if name in names:
            cut = starts[k + 1][1] if k + 1 < len(starts) else len(demo.actions)
    if cut == 0:
        return demo
    if cut >= len(demo.actions):
        raise DemonstrationError(f"demonstration {demo.id!r}: trimming the phases {list(names)} "
                                 "leaves no sample; the skill is all in those phases", demo.id)
    times = np.asarray(demo.times, dtype=float)
    return demo.model_copy(update={
        "times": times[cut:] - times[cut], "actions": np.asarray(demo.actions)[cut:],
        "observations": {k: np.asarray(v)[cut:] for k, v in demo.observations.items()},
        "metadata": {**demo.metadata, "trimmed_samples": cut,
                     "phases": [[n, f - cut] for n, f in starts if f >= cut]}})


def _operator_demos(bindings: Sequence[DemonstrationBinding],
                    by_id: Mapping[str, Demonstration]) -> list[Demonstration]:
    demos = [by_id[b.demonstration] for b in bindings]
    for demo in demos:
        validate_demonstration(demo, source=demo.id)
    return demos


def augment_operator(bindings: Sequence[DemonstrationBinding],
                     demonstrations: Mapping[str, Demonstration], entities: Sequence[str],
                     project: Projection, say: Progress | None = None
                     ) -> tuple[list[Demonstration], list[DemonstrationBinding]]:
    """Projected demonstrations of one operator (paper 4.2: data augmentation).

    Each demonstration is projected (``project``, the platform's motion planner) from the
    entity bound to each of ``entities`` (the operator's parameters) onto every other
    entity that fills that parameter in some demonstration of the operator; the projected
    demonstration gets the binding with that entity substituted. A projection the platform
    refuses (:class:`~bop_core.errors.BopError`) is skipped and reported through ``say``.
    """
    tell = say or (lambda _m: None)
    roles = {p: sorted({b.binding[p] for b in bindings}) for p in entities if p.startswith("?")}
    demos: list[Demonstration] = []
    out: list[DemonstrationBinding] = []
    for binding in bindings:
        demo = demonstrations[binding.demonstration]
        for parameter, candidates in roles.items():
            source = binding.binding[parameter]
            for target in candidates:
                if target == source or target in binding.binding.values():
                    continue
                try:
                    projected = project(demo, source, target)
                    validate_demonstration(projected, source=projected.id)
                except BopError as exc:
                    tell(f"{binding.operator}: projecting {demo.id} onto {target} failed ({exc});"
                         " skipped")
                    continue
                demos.append(projected)
                out.append(binding.model_copy(update={
                    "demonstration": projected.id,
                    "binding": {**binding.binding, parameter: target}}))
    return demos, out


def _position_axes(action: Action, bindings: Sequence[DemonstrationBinding],
                   demos: Sequence[Demonstration], config: TrainingConfig
                   ) -> tuple[Any, Any]:
    """``(offset axes, relative-translation axes)`` for :func:`build_layout`: the config's
    axes, per entity replaced by ``config.axes_by_label`` of the entity's perception label
    (the same for every demonstration, else :class:`TrainingError`)."""
    if not config.axes_by_label:
        return config.offset_axes, config.relative_axes
    offset: dict[str, tuple[str, ...]] = {}
    relative: dict[str, tuple[str, ...]] = {}
    for entity in operator_entities(action):
        labels = set()
        for binding, demo in zip(bindings, demos, strict=True):
            name = binding.binding.get(entity, entity)
            label = dict(demo.metadata.get("entity_labels") or {}).get(name)
            if label is not None:
                labels.add(str(label))
        if len(labels) > 1:
            raise TrainingError(f"operator {action.name!r}: parameter {entity!r} is bound to "
                                f"entities with different labels {sorted(labels)}; "
                                "axes_by_label needs one label per parameter")
        label = next(iter(labels), None)
        offset[entity] = config.axes_by_label.get(label, config.offset_axes)
        relative[entity] = config.axes_by_label.get(label, config.relative_axes)
    return offset, relative


class PreparedOperator(BaseModel):
    """Everything one operator's training needs, computed (and checked) before any training:
    its layout, the demonstrations (recorded and projected) as oracle observations and
    pruned actions, their segmentation, and the fingerprint of all of it."""

    model_config = ConfigDict(arbitrary_types_allowed=True)
    action: Action
    layout: ObservationLayout
    demonstrations: list[str]
    observations: list[np.ndarray]
    actions: list[np.ndarray]
    segmentation: SkillSegmentation
    fingerprint: str
    #: Per phase, the actions encoded as that phase acts (a layout with ``phase_anchors``);
    #: empty when every phase shares ``actions``.
    phase_actions: list[list[np.ndarray]] = []


def prepare_operator(action: Action, bindings: Sequence[DemonstrationBinding],
                     demonstrations: Mapping[str, Demonstration], config: TrainingConfig, *,
                     say: Progress | None = None, augment: Projection | None = None
                     ) -> PreparedOperator:
    """The layout, observations, actions and segmentation of one operator.

    With ``augment`` the operator's demonstrations are extended by their projections onto
    the other entities (:func:`augment_operator`); the layout (and its action pruning)
    comes from the recorded demonstrations alone. Raises
    :class:`~bop_core.errors.DemonstrationError` / :class:`TrainingError` naming the
    demonstration and field for input that cannot be trained on.
    """
    tell = say or (lambda _m: None)
    if not bindings:
        raise TrainingError(f"operator {action.name!r} has no demonstrations in the graph; "
                            "every operator of the domain needs at least one")
    demos = [trim_leading_phases(d, config.trim_leading_phases)
             for d in _operator_demos(bindings, demonstrations)]
    names = demos[0].metadata.get("action_names") or ()
    offset_axes, relative_axes = _position_axes(action, bindings, demos, config)
    layout = build_layout(action, action_demonstrations=[d.actions for d in demos],
                          action_names=list(names), rotation_encoding=config.rotation_encoding,
                          offset_axes=offset_axes, relative_transform=config.relative_transform,
                          relative_axes=relative_axes, rotation_axes=config.rotation_axes)
    bindings = list(bindings)
    level = reference_level(action.name, demos)
    if level is not None:
        layout = layout.model_copy(update={"reference_level": level})
    layout = anchor_layout(layout, demos, bindings, config)
    recorded = len(demos)
    if augment is not None:
        extra, extra_bindings = augment_operator(bindings, demonstrations, layout.entities,
                                                 augment, tell)
        tell(f"{action.name}: {len(extra)} projected demonstrations added to {len(demos)}")
        extra = [trim_leading_phases(d, config.trim_leading_phases) for d in extra]
        demos, bindings = demos + extra, bindings + extra_bindings
    from bop_core.reference_levels import segment_by_levels

    segmentation, phase_levels = segment_by_levels(
        demos, config.n_phases.get(action.name),
        lambda parts, n: segment_skill(parts, config.segmentation, n_phases=n))
    layout = anchor_phases(layout, demos[:recorded], bindings[:recorded],
                           segmentation.segmentations[:recorded], config, phase_levels)
    views = [layout.for_phase(j) for j in range(segmentation.n_phases)] \
        if layout.phase_anchors else [layout]
    observations = [demonstration_observations(d, layout, b.binding, config)
                    for d, b in zip(demos, bindings, strict=True)]
    phase_actions = [[policy_actions(d, d.actions, view, b.binding, config)
                      for d, b in zip(demos, bindings, strict=True)] for view in views]
    ids = [d.id for d in demos]
    if config.corrective.copies:
        extra = _corrective_copies(action.name, demos, bindings, views, segmentation, config)
        observations += extra[0]
        for actions_of_view, more in zip(phase_actions, extra[1], strict=True):
            actions_of_view += more
        ids += extra[2]
        segmentation = segmentation.model_copy(
            update={"segmentations": [*segmentation.segmentations, *extra[3]]})
        tell(f"{action.name}: {len(extra[2])} corrective copies added")
    breakpoints = [list(s.breakpoints) for s in segmentation.segmentations]
    settings = config.model_dump(mode="json", exclude={"n_phases", "threads"})
    fingerprint = _digest(settings, layout.fingerprint, ids, *observations,
                          *[a for actions_of_view in phase_actions for a in actions_of_view],
                          breakpoints)
    actions = phase_actions[0]
    return PreparedOperator(action=action, layout=layout, demonstrations=ids,
                            observations=observations, actions=actions,
                            segmentation=segmentation, fingerprint=fingerprint,
                            phase_actions=phase_actions if len(phase_actions) > 1 else [])


def _corrective_copies(operator: str, demos: Sequence[Demonstration],
                       bindings: Sequence[DemonstrationBinding],
                       views: Sequence[ObservationLayout], segmentation: SkillSegmentation,
                       config: TrainingConfig
                       ) -> tuple[list[np.ndarray], list[list[np.ndarray]], list[str],
                                  list[Any]]:
    """Observations, policy actions (one list per layout view: per phase of a layout with
    phase anchors), ids and segmentations of the corrective copies
    (:mod:`bop_core.skills.corrective`) of every demonstration, seeded by the run seed,
    the operator and the demonstration."""
    layout = views[0]
    from bop_core.skills.corrective import draw_offsets, relabel_planar_actions

    corrective = config.corrective
    if max(corrective.pose_action_dims) >= layout.action_size:
        raise TrainingError(f"operator {operator!r}: corrective.pose_action_dims "
                            f"{corrective.pose_action_dims} do not fit its "
                            f"{layout.action_size} action dims")
    observations, ids, segmentations = [], [], []
    actions: list[list[np.ndarray]] = [[] for _ in views]
    for demo, binding, seg in zip(demos, bindings, segmentation.segmentations, strict=True):
        rng = np.random.default_rng(part_seed(config.seed, operator, 0, f"corrective {demo.id}"))
        for k, offset in enumerate(draw_offsets(corrective, rng)):
            observations.append(demonstration_observations(demo, layout, binding.binding,
                                                           config, offset))
            full = relabel_planar_actions(demo.actions, offset, corrective.pose_action_dims)
            for view, out in zip(views, actions, strict=True):
                out.append(policy_actions(demo, full, view, binding.binding, config, offset))
            ids.append(f"{demo.id}~corrective{k}")
            segmentations.append(seg.model_copy(update={"demonstration_id": ids[-1]}))
    return observations, actions, ids, segmentations


def train_operator(prepared: PreparedOperator, out_dir: Path, config: TrainingConfig, *,
                   progress: bool = True, say: Progress | None = None) -> OperatorRecord:
    """Train (or resume) the automaton of one prepared operator under
    ``out_dir / <operator>``; parts whose marker has the same fingerprint are skipped."""
    from bop_core.skills.automaton import (
        AUTOMATON_FORMAT,
        MANIFEST_FILE,
        AutomatonManifest,
        PhaseManifest,
    )
    from bop_core.skills.serialization import write_json

    tell = say or (lambda _m: None)
    action, layout, segmentation = prepared.action, prepared.layout, prepared.segmentation
    breakpoints = [list(s.breakpoints) for s in segmentation.segmentations]
    op_dir = out_dir / action.name
    automaton_dir = op_dir / "automaton"
    automaton_dir.mkdir(parents=True, exist_ok=True)
    layout.save(op_dir / "layout.json")
    _write_json_atomic(op_dir / "segmentation.json", segmentation)
    delta = config.termination_config(layout).delta
    manifest_path = automaton_dir / MANIFEST_FILE
    record = OperatorRecord(
        name=action.name, parameters=tuple(action.parameters), entities=layout.entities,
        layout=f"{action.name}/layout.json", automaton=f"{action.name}/automaton",
        phases=segmentation.n_phases, demonstrations=prepared.demonstrations,
        fingerprint=prepared.fingerprint)
    done = _read_json(op_dir / MARKER_FILE)
    if manifest_path.is_file() and done.get("fingerprint") == prepared.fingerprint:
        try:
            record = OperatorRecord.model_validate(done.get("record"))
            tell(f"{action.name}: already trained, skipped")
            return record
        except ValidationError:
            pass  # an unreadable marker: check the phases (their own markers still hold)
    manifest_path.unlink(missing_ok=True)
    entries = []
    min_steps = []
    for j in range(segmentation.n_phases):
        actions = prepared.phase_actions[j] if prepared.phase_actions else prepared.actions
        phases = layout.phase_anchors
        overlap = 0 if j > 0 and phases and \
            phases[j].reference_level != phases[j - 1].reference_level else config.phase_overlap
        data = _phase_data(prepared.observations, actions, breakpoints, j, delta,
                           overlap, int(config.diffusion.get("motion_lag", 0)))
        phase_dir = automaton_dir / f"phase_{j:02d}"
        fingerprint = _digest(prepared.fingerprint, j)
        marker = _read_marker(phase_dir / MARKER_FILE)
        if marker is not None and marker.fingerprint == fingerprint:
            tell(f"{action.name} phase {j}: already trained, skipped")
        else:
            tell(f"{action.name} phase {j}/{segmentation.n_phases}: training on "
                 f"{sum(len(o) for o in data.observations)} samples")
            marker = _train_phase(data, layout, config, action.name, j, phase_dir,
                                  fingerprint, progress)
        max_steps = math.ceil(config.phase_step_margin * data.longest) + config.phase_step_extra
        threshold = config.termination_thresholds.get(action.name, {}).get(
            j, config.termination_config(layout).threshold)
        min_steps.append(int(config.phase_min_fraction * data.shortest))
        level = layout.for_phase(j if phases else None).reference_level
        goal = level is not None and level in config.anchored_actions.goal_levels
        entries.append(PhaseManifest(name=f"phase_{j}", directory=f"phase_{j:02d}",
                                     max_steps=max_steps, threshold=threshold,
                                     termination="goal" if goal else "predictor"))
    for stale in sorted(automaton_dir.glob("phase_*")):
        if stale.is_dir() and stale.name not in {e.directory for e in entries}:
            shutil.rmtree(stale)
    write_json(manifest_path, AutomatonManifest(format=AUTOMATON_FORMAT, phases=entries))
    record = record.model_copy(update={"phase_min_steps": min_steps})
    _write_json_atomic(op_dir / MARKER_FILE, {"fingerprint": prepared.fingerprint,
                                              "record": record.model_dump(mode="json")})
    return record


@contextmanager
def _torch_threads(threads: int | None) -> Iterator[None]:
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


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def train_skills(demonstrations: Sequence[Demonstration], abstraction: Abstraction,
                 graph: TransitionGraph, out_dir: str | Path,
                 config: TrainingConfig | None = None, *, progress: bool = True,
                 say: Progress | None = None, augment: Projection | None = None
                 ) -> SkillLibraryManifest:
    """Train every operator of ``abstraction.domain`` and write the skill library.

    ``graph`` is the graph the abstraction was learned from (its edges name their
    supporting demonstrations). ``augment`` (a platform's ``project``) adds projected
    demonstrations per operator. Re-running with the same inputs skips finished parts; an
    interrupted run (Ctrl-C) leaves the finished parts and resumes from them. Raises
    :class:`TrainingError` / :class:`~bop_core.errors.DemonstrationError` naming the
    demonstration, operator or field when inputs do not fit, before any training.
    """
    from bop_core.planning.pddl_io import write_domain

    config = config or TrainingConfig()
    tell = say or (lambda _m: None)
    started = time.perf_counter()
    if not demonstrations:
        raise DemonstrationError("no demonstrations given; skills need at least one per "
                                 "operator")
    by_id: dict[str, Demonstration] = {}
    for demo in demonstrations:
        if demo.id in by_id:
            raise DemonstrationError(f"duplicate demonstration id {demo.id!r}", demo.id)
        validate_demonstration(demo, source=demo.id)
        by_id[demo.id] = demo
    rho = object_entity_map(abstraction, graph, demonstrations)
    bindings = operator_bindings(abstraction, graph, demonstrations, rho)
    missing = sorted(name for name, rows in bindings.items() if not rows)
    if missing:
        raise TrainingError(f"operators {missing} have no demonstration in graph "
                            f"{graph.name!r}; demonstrate them or relearn the domain")
    labels = _entity_labels(demonstrations)
    prepared = [prepare_operator(action, bindings[action.name], by_id, config, say=tell,
                                 augment=augment) for action in abstraction.domain.actions]
    from bop_core.graph.io import atomic_write_text

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # the library is only loadable again once every operator is trained
    (out / LIBRARY_FILE).unlink(missing_ok=True)
    atomic_write_text(out / "domain.pddl", write_domain(abstraction.domain))
    records: dict[str, OperatorRecord] = {}
    iterator: Any = prepared
    if progress:
        try:
            from tqdm.auto import tqdm

            iterator = tqdm(prepared, desc="operators", unit="operator")
        except ImportError:
            iterator = prepared
    with _torch_threads(config.threads):
        for item in iterator:
            records[item.action.name] = train_operator(item, out, config, progress=progress,
                                                       say=tell)
    manifest = SkillLibraryManifest(object_entities=rho, entity_labels=labels, operators=records,
                                    config=config,
                                    seconds=round(time.perf_counter() - started, 3))
    _write_json_atomic(out / LIBRARY_FILE, manifest)
    return manifest


def _entity_labels(demonstrations: Sequence[Demonstration]) -> dict[str, str]:
    labels: dict[str, str] = {}
    for demo in demonstrations:
        for entity, label in dict(demo.metadata.get("entity_labels") or {}).items():
            if labels.setdefault(str(entity), str(label)) != str(label):
                raise DemonstrationError(f"demonstration {demo.id!r}: entity {entity!r} has label "
                                         f"{label!r} here and {labels[entity]!r} elsewhere",
                                         demo.id)
    for demo in demonstrations:
        for entity in _demo_entities(demo):
            if entity not in labels:
                raise DemonstrationError(
                    f"demonstration {demo.id!r}: entity {entity!r} has no perception label; "
                    "record metadata['entity_labels'] = {entity: label}", demo.id)
    return labels


# --- loading --------------------------------------------------------------------------------
class MinimumDurationTermination:
    """A phase termination that reports 0.0 until the phase has run ``min_steps`` steps.

    ``inner`` maps the phase history ``(t, d)`` to a probability; its ``threshold`` is
    passed through so the automaton keeps using the predictor's tau.
    """

    def __init__(self, inner: Callable[[np.ndarray], float], min_steps: int):
        self.inner = inner
        self.min_steps = int(min_steps)
        own = getattr(inner, "threshold", None)
        if isinstance(own, int | float):
            self.threshold = float(own)

    def __call__(self, history: np.ndarray) -> float:
        if len(history) < self.min_steps:
            return 0.0
        return float(self.inner(history))


class SkillLibrary(BaseModel):
    """A loaded skill library: the manifest, its domain and the directory it lives in."""

    model_config = ConfigDict(arbitrary_types_allowed=True, frozen=True)
    directory: Path
    manifest: SkillLibraryManifest
    domain: Domain

    def layout(self, operator: str) -> ObservationLayout:
        """The saved oracle layout of ``operator``."""
        return ObservationLayout.load(self.directory / self._record(operator).layout)

    def automaton(self, operator: str, device: str = "cpu") -> Any:
        """The operator's :class:`~bop_core.skills.automaton.SkillAutomaton`, checked
        against its saved layout and the domain's operator."""
        from bop_core.skills.automaton import SkillAutomaton

        layout = self.layout(operator)
        expected = operator_entities(self.domain.action(operator))
        if tuple(expected) != layout.entities:
            raise PolicyFileError(
                f"layout of operator {operator!r} covers entities {layout.entities} but the "
                f"domain's operator uses {tuple(expected)}; the skills were trained for "
                "another domain, retrain them",
                source=self.directory / self._record(operator).layout)
        record = self._record(operator)
        automaton = SkillAutomaton.load(self.directory / record.automaton,
                                        expected_layout=layout, device=device)
        if record.phase_min_steps and len(record.phase_min_steps) != len(automaton.phases):
            raise PolicyFileError(f"operator {operator!r}: {len(record.phase_min_steps)} phase "
                                  f"step minimums for {len(automaton.phases)} phases",
                                  source=self.directory / LIBRARY_FILE)
        for phase, minimum in zip(automaton.phases, record.phase_min_steps, strict=False):
            if phase.termination is not None and minimum > 0:
                phase.termination = MinimumDurationTermination(phase.termination, minimum)
        return automaton

    def _record(self, operator: str) -> OperatorRecord:
        if operator not in self.manifest.operators:
            raise PolicyFileError(f"no skill was trained for operator {operator!r}; trained: "
                                  f"{sorted(self.manifest.operators)}",
                                  source=self.directory / LIBRARY_FILE)
        return self.manifest.operators[operator]


def load_skill_library(directory: str | Path) -> SkillLibrary:
    """Read ``skills.json`` and ``domain.pddl``; errors name the file and field."""
    from bop_core.planning.pddl_io import read_domain

    root = Path(directory)
    path = root / LIBRARY_FILE
    if not path.is_file():
        raise PolicyFileError(f"{LIBRARY_FILE} is missing: not a skill library (train one with "
                              "`bop train`) or training did not finish", source=path)
    try:
        manifest = SkillLibraryManifest.model_validate_json(path.read_text(encoding="utf-8"))
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"]) or "skills.json"
        raise PolicyFileError(f"field {field!r}: {first['msg']}", source=path) from exc
    if manifest.format != LIBRARY_FORMAT or manifest.format_version != LIBRARY_FORMAT_VERSION:
        raise PolicyFileError(f"format {manifest.format!r} version {manifest.format_version}; "
                              f"this build reads {LIBRARY_FORMAT!r} version "
                              f"{LIBRARY_FORMAT_VERSION}", source=path)
    try:
        domain = read_domain(root / manifest.domain_file)
    except InputFormatError as exc:
        raise PolicyFileError(f"the library's domain cannot be read: {exc}",
                              source=root / manifest.domain_file) from exc
    unknown = sorted(set(manifest.operators) - {a.name for a in domain.actions})
    if unknown:
        raise PolicyFileError(f"operators {unknown} are not actions of the library's domain",
                              source=path)
    return SkillLibrary(directory=root, manifest=manifest, domain=domain)
