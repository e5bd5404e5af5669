"""Grounding: the bijection rho from tracked detections to symbolic entities (paper 4.1.2).

Appearance (labels) alone cannot tell two identical pallets apart; their roles in the
symbolic state can. :func:`ground_entities` evaluates the state's predicates on the
detections (through platform-supplied relation evaluators, e.g. ``at(pallet, zone)`` as
"closer than 1 m") and picks the label-consistent assignment whose predicate values agree
best with the symbolic state.

Score. For every predicate with an evaluator and every tuple of distinct symbols (entities
and anchors, at least one entity) the evaluator's value ``v`` in ``[0, 1]`` on the mapped
poses is compared with the state (closed world): agreement is ``v`` when the atom holds and
``1 - v`` when it does not. ``score`` is the mean agreement over those atoms. An optional
appearance similarity (e.g. a detector's class confidence) adds
``appearance_weight * mean similarity`` to the objective.

Search. ``scipy.optimize.linear_sum_assignment`` on the appearance term checks that a
label-consistent assignment exists and gives the first incumbent; a depth-first branch and
bound over label-consistent assignments then maximises the full objective (entities per
label are few). Assignments within ``tie_tolerance`` of the best are reported as
alternatives, and the grounding is ``ambiguous`` when there are any.

Anchors are entities whose poses are known without detection (the robot itself, map
locations); they take part in relations but are not assigned.

Which atoms are compared. The learned domains are untyped, but comparing ``at(pallet1,
pallet2)`` with the closed world only adds noise. Each predicate is therefore evaluated on
the tuples whose arguments have, position by position, a kind (entity label or anchor
label) that occurs at that position in the predicate's true atoms.
"""

from __future__ import annotations

import inspect
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.optimize import linear_sum_assignment

from bop_core.errors import BopError
from bop_core.geometry import PoseEstimate
from bop_core.planning.model import Atom

RelationEvaluator = Callable[..., bool | float]


class GroundingError(BopError):
    """No bijection between detections and entities exists, or an evaluator misbehaved."""


class Detection(BaseModel):
    """One tracked object: its semantic ``label`` and its pose (any pose form the relation
    evaluators accept, e.g. a :class:`~bop_core.geometry.Pose` ``T_W_object``)."""

    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True)
    label: str
    pose: Any


class Grounding(BaseModel):
    """The chosen rho and how well it explains the symbolic state.

    ``mapping`` is track id -> entity (rho). ``score`` is the mean relational agreement in
    ``[0, 1]`` (1.0 when no atom could be evaluated), ``appearance_score`` the mean
    appearance similarity, ``objective`` what was maximised. ``alternatives`` are other
    mappings with the same objective (within the tolerance), at most ``max_alternatives``;
    ``ambiguous`` is True when there is at least one. ``unmatched_tracks`` are detections
    left out (only with ``allow_extra_detections``); ``unevaluated_predicates`` are state
    predicates that had no evaluator or mention symbols with no pose.
    """

    model_config = ConfigDict(frozen=True)
    mapping: dict[str, str]
    score: float = Field(ge=0.0, le=1.0)
    appearance_score: float = 1.0
    objective: float = 0.0
    evaluated_atoms: int = 0
    ambiguous: bool = False
    alternatives: list[dict[str, str]] = []
    unmatched_tracks: list[str] = []
    unevaluated_predicates: list[str] = []

    @property
    def inverse(self) -> dict[str, str]:
        """rho^-1: entity -> track id."""
        return {entity: track for track, entity in self.mapping.items()}

    def track_of(self, entity: str) -> str:
        """The track grounding ``entity`` (rho^-1(entity)); :class:`GroundingError` if none."""
        inverse = self.inverse
        if entity not in inverse:
            raise GroundingError(f"entity {entity!r} is not grounded; grounded entities: "
                                 f"{sorted(inverse)}")
        return inverse[entity]

    def entity_of(self, track_id: str) -> str:
        """The entity a track grounds (rho(track_id)); :class:`GroundingError` if none."""
        if track_id not in self.mapping:
            raise GroundingError(f"track {track_id!r} grounds no entity; grounded tracks: "
                                 f"{sorted(self.mapping)}")
        return self.mapping[track_id]


def _as_detections(detections: Mapping[str, Any] | Sequence[PoseEstimate]
                   ) -> dict[str, Detection]:
    if not isinstance(detections, Mapping):
        items: list[tuple[str, Any]] = []
        for estimate in detections:
            if not isinstance(estimate, PoseEstimate):
                raise GroundingError("a detection list must hold PoseEstimate records; pass a "
                                     "dict track_id -> (label, pose) otherwise")
            items.append((estimate.track_id, estimate))
        if len({k for k, _ in items}) != len(items):
            raise GroundingError("two detections share a track id")
    else:
        items = list(detections.items())
    out: dict[str, Detection] = {}
    for track, value in items:
        if isinstance(value, Detection):
            out[str(track)] = value
        elif isinstance(value, PoseEstimate):
            out[str(track)] = Detection(label=value.label, pose=value.pose)
        elif isinstance(value, Mapping) and "label" in value and "pose" in value:
            out[str(track)] = Detection(label=str(value["label"]), pose=value["pose"])
        elif isinstance(value, tuple | list) and len(value) == 2 and isinstance(value[0], str):
            out[str(track)] = Detection(label=value[0], pose=value[1])
        else:
            raise GroundingError(f"detection {track!r} must be a Detection, a PoseEstimate, a "
                                 f"(label, pose) pair or a dict with 'label' and 'pose'")
    return out


def _arity(predicate: str, evaluator: RelationEvaluator, state: frozenset[Atom],
           arities: Mapping[str, int] | None) -> int:
    if arities is not None and predicate in arities:
        return int(arities[predicate])
    seen = {len(a.args) for a in state if a.predicate == predicate}
    if len(seen) > 1:
        raise GroundingError(f"predicate {predicate!r} appears with arities {sorted(seen)} in "
                             "the symbolic state")
    if seen:
        return seen.pop()
    try:
        params = inspect.signature(evaluator).parameters.values()
    except (TypeError, ValueError) as exc:
        raise GroundingError(f"cannot tell the arity of predicate {predicate!r}: it is not in "
                             "the state and its evaluator has no signature; pass "
                             "predicate_arities") from exc
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
                  and p.default is p.empty]
    return len(positional)


def ground_entities(detections: Mapping[str, Any] | Sequence[PoseEstimate],
                    entities: Mapping[str, str | None], symbolic_state: frozenset[Atom],
                    relation_evaluators: Mapping[str, RelationEvaluator], *,
                    anchors: Mapping[str, Any] | None = None,
                    predicate_arities: Mapping[str, int] | None = None,
                    label_compatible: Callable[[str, str], bool] | None = None,
                    appearance_similarity: Callable[[Detection, str], float] | None = None,
                    appearance_weight: float = 0.1, allow_extra_detections: bool = False,
                    tie_tolerance: float = 1e-9, max_alternatives: int = 10,
                    max_search_nodes: int = 200_000,
                    pinned: Mapping[str, str] | None = None) -> Grounding:
    """The bijection rho: tracks -> entities that best explains ``symbolic_state``.

    ``detections``: track id -> ``(label, pose)`` (or :class:`Detection`, or a list of
    :class:`PoseEstimate`). ``entities``: entity name -> required detection label, or None
    for any label. ``relation_evaluators``: predicate -> callable taking one pose per
    argument (anchors' poses or detections' poses, as given) and returning a bool or a
    float in ``[0, 1]``. ``anchors``: name -> pose, or -> ``(label, pose)`` to give the
    anchor a kind (default ``"anchor"``). ``label_compatible(detection_label,
    entity_label)`` replaces exact label equality; ``appearance_similarity(detection,
    entity)`` in ``[0, 1]`` adds an appearance term. With ``allow_extra_detections``
    surplus detections (clutter) stay unmatched; otherwise the counts must be equal.
    ``pinned`` (entity -> track id) fixes entities whose track is known, e.g. places of a
    static map reported under their own names.

    Raises :class:`GroundingError` when no label-consistent bijection exists (naming the
    labels that are short of detections), when an anchor is also an entity, when an
    evaluator returns something that is not a finite value in ``[0, 1]``, or when the
    search visits more than ``max_search_nodes`` partial assignments.
    """
    dets = _as_detections(detections)
    anchor_labels, anchor_poses = _as_anchors(anchors or {})
    entity_names = list(entities)
    clash = sorted(set(anchor_poses) & set(entity_names))
    if clash:
        raise GroundingError(f"{clash} are both anchors and entities to ground; an entity's "
                             "pose is either known (anchor) or detected")
    tracks = sorted(dets)
    if len(tracks) < len(entity_names) or (len(tracks) > len(entity_names)
                                           and not allow_extra_detections):
        raise GroundingError(
            f"{len(tracks)} detections but {len(entity_names)} entities to ground; rho must be "
            "a bijection (pass allow_extra_detections=True to ignore clutter)"
            + _label_report(dets, entities))
    compatible = label_compatible or (lambda det_label, ent_label: det_label == ent_label)
    pin = dict(pinned or {})
    unknown_pins = sorted(t for t in pin.values() if t not in dets)
    if unknown_pins:
        raise GroundingError(f"pinned tracks {unknown_pins} are not among the detections "
                             f"{sorted(dets)}")
    pinned_tracks = set(pin.values())

    # appearance matrix and label consistency
    n_e, n_d = len(entity_names), len(tracks)
    allowed = np.zeros((n_e, n_d), dtype=bool)
    similarity = np.zeros((n_e, n_d))
    for i, entity in enumerate(entity_names):
        for j, track in enumerate(tracks):
            required = entities[entity]
            allowed[i, j] = required is None or bool(compatible(dets[track].label, required))
            if pin.get(entity, track) != track or (track in pinned_tracks
                                                  and pin.get(entity) != track):
                allowed[i, j] = False
            if allowed[i, j]:
                value = 1.0 if appearance_similarity is None else appearance_similarity(
                    dets[track], entity)
                similarity[i, j] = _checked_value(value, f"appearance_similarity for {entity!r}")
    if n_e:
        big = 10.0 * (n_e + 1)
        rows, cols = linear_sum_assignment(np.where(allowed, -similarity, big))
        if not allowed[rows, cols].all():
            raise GroundingError("no label-consistent assignment of detections to entities "
                                 "exists" + _label_report(dets, entities))
        incumbent = [int(c) for c in cols[np.argsort(rows)]]
    else:
        incumbent = []

    # atoms the relations can be evaluated on (well-typed tuples, see _typed_tuples)
    symbols = entity_names + sorted(anchor_poses)
    kinds = {**{e: entities[e] for e in entity_names}, **anchor_labels}
    entity_index = {e: i for i, e in enumerate(entity_names)}
    atoms: list[tuple[str, tuple[str, ...], bool]] = []
    for predicate, evaluator in relation_evaluators.items():
        arity = _arity(predicate, evaluator, symbolic_state, predicate_arities)
        for args in _typed_tuples(predicate, arity, symbols, kinds, symbolic_state):
            if any(s in entity_index for s in args):
                atoms.append((predicate, args, Atom(predicate, args) in symbolic_state))
    unevaluated = sorted({a.predicate for a in symbolic_state
                          if a.predicate not in relation_evaluators
                          or not all(s in symbols for s in a.args)})

    # search order: most constrained entities first, then those in the most atoms
    involvement = {e: sum(e in args for _, args, _ in atoms) for e in entity_names}
    order = sorted(range(n_e), key=lambda i: (int(allowed[i].sum()),
                                              -involvement[entity_names[i]], i))
    depth_of = {entity_names[i]: d for d, i in enumerate(order)}
    atoms_at_depth: list[list[tuple[str, tuple[str, ...], bool]]] = [[] for _ in range(n_e)]
    for atom in atoms:
        atoms_at_depth[max(depth_of[s] for s in atom[1] if s in depth_of)].append(atom)
    atom_norm = max(len(atoms), 1)
    app_norm = max(n_e, 1)
    best_sim = [float(similarity[i][allowed[i]].max()) for i in order]
    remaining_sim = np.concatenate([np.cumsum(best_sim[::-1])[::-1], [0.0]])
    remaining_atoms = np.concatenate(
        [np.cumsum([len(a) for a in atoms_at_depth][::-1])[::-1], [0]])

    memo: dict[tuple[str, tuple[tuple[str, str], ...]], float] = {}

    def agreement(atom: tuple[str, tuple[str, ...], bool], assigned: dict[str, str]) -> float:
        predicate, args, truth = atom
        # ("track", id) for a grounded entity, ("anchor", name) for an anchor
        keys = tuple(("track", assigned[s]) if s in entity_index else ("anchor", s)
                     for s in args)
        if (predicate, keys) not in memo:
            poses = [dets[k].pose if kind == "track" else anchor_poses[k] for kind, k in keys]
            names = tuple(k for _, k in keys)
            memo[(predicate, keys)] = _checked_value(relation_evaluators[predicate](*poses),
                                                     f"evaluator of {predicate!r} on {names}")
        value = memo[(predicate, keys)]
        return value if truth else 1.0 - value

    def objective(rel: float, app: float) -> float:
        return rel / atom_norm + appearance_weight * app / app_norm

    # the appearance-optimal assignment is the first incumbent
    start = {entity_names[i]: tracks[incumbent[i]] for i in range(n_e)}
    start_rel = sum(agreement(a, start) for a in atoms)
    start_app = sum(similarity[i, incumbent[i]] for i in range(n_e))
    best = _Incumbent(objective(start_rel, start_app), start_rel, start_app, start)
    near: list[tuple[float, dict[str, str]]] = []
    assigned: dict[str, str] = {}
    used: set[int] = set()

    visited = 0

    def search(depth: int, rel: float, app: float) -> None:
        nonlocal best, visited
        visited += 1
        if visited > max_search_nodes:
            raise GroundingError(
                f"grounding search exceeded {max_search_nodes} nodes: too many entities share "
                "a label with nothing in the state to tell them apart; give the detector more "
                "specific labels or raise max_search_nodes")
        bound = objective(rel + remaining_atoms[depth], app + remaining_sim[depth])
        if bound < best.value - tie_tolerance:
            return
        if depth == n_e:
            value = objective(rel, app)
            if value > best.value:
                best = _Incumbent(value, rel, app, dict(assigned))
            near.append((value, dict(assigned)))
            return
        i = order[depth]
        entity = entity_names[i]
        children = []
        for j in (int(j) for j in np.flatnonzero(allowed[i]) if int(j) not in used):
            assigned[entity] = tracks[j]
            gain = sum(agreement(a, assigned) for a in atoms_at_depth[depth])
            children.append((objective(gain, similarity[i, j]), j, gain))
        assigned.pop(entity, None)
        # best-first: the most promising child first, so good incumbents come early
        for _, j, gain in sorted(children, key=lambda c: (-c[0], c[1])):
            used.add(j)
            assigned[entity] = tracks[j]
            search(depth + 1, rel + gain, app + similarity[i, j])
            del assigned[entity]
            used.discard(j)

    search(0, 0.0, 0.0)
    chosen = best.mapping
    alternatives = []
    for value, mapping in sorted(near, key=lambda item: -item[0]):
        if value >= best.value - tie_tolerance and mapping != chosen:
            rho = {t: e for e, t in mapping.items()}
            if rho not in alternatives:
                alternatives.append(rho)
    rho = {track: entity for entity, track in chosen.items()}
    return Grounding(
        mapping=dict(sorted(rho.items())),
        score=min(1.0, best.relational / len(atoms)) if atoms else 1.0,
        appearance_score=best.appearance / app_norm, objective=best.value,
        evaluated_atoms=len(atoms), ambiguous=bool(alternatives),
        alternatives=alternatives[:max_alternatives],
        unmatched_tracks=sorted(set(tracks) - set(rho)), unevaluated_predicates=unevaluated)


class _Incumbent(NamedTuple):
    """The best assignment found so far: objective, its two sums, entity -> track."""

    value: float
    relational: float
    appearance: float
    mapping: dict[str, str]


def _as_anchors(anchors: Mapping[str, Any]) -> tuple[dict[str, str], dict[str, Any]]:
    """Anchor name -> label (default ``"anchor"``) and name -> pose."""
    labels: dict[str, str] = {}
    poses: dict[str, Any] = {}
    for name, value in anchors.items():
        if isinstance(value, Detection):
            labels[name], poses[name] = value.label, value.pose
        elif isinstance(value, tuple | list) and len(value) == 2 and isinstance(value[0], str):
            labels[name], poses[name] = value[0], value[1]
        else:
            labels[name], poses[name] = "anchor", value
    return labels, poses


def _typed_tuples(predicate: str, arity: int, symbols: Sequence[str],
                  kinds: Mapping[str, str | None], state: frozenset[Atom]
                  ) -> list[tuple[str, ...]]:
    """The argument tuples of ``predicate`` that are compared with the state.

    Distinct-symbol tuples whose argument at each position has a kind (entity label or
    anchor label) seen at that position in the predicate's true atoms, plus the true atoms
    themselves; an untyped entity (label None) fits any position. Without true atoms every
    tuple is used (the closed world says they are all false).
    """
    positives = [a.args for a in state if a.predicate == predicate and len(a.args) == arity
                 and all(s in kinds for s in a.args)]
    if positives:
        seen = [{kinds[args[i]] for args in positives} for i in range(arity)]
        columns = [[s for s in symbols if None in seen[i] or kinds[s] is None
                    or kinds[s] in seen[i]] for i in range(arity)]
        candidates = {t for t in itertools.product(*columns) if len(set(t)) == arity}
    else:
        candidates = set(itertools.permutations(symbols, arity))
    return sorted(candidates | set(positives))


def _checked_value(value: Any, what: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError) as exc:
        raise GroundingError(f"{what} returned {value!r}; expected a bool or a float in "
                             "[0, 1]") from exc
    if not math.isfinite(number) or not 0.0 <= number <= 1.0:
        raise GroundingError(f"{what} returned {number!r}; expected a bool or a float in [0, 1]")
    return number


def _label_report(dets: Mapping[str, Detection], entities: Mapping[str, str | None]) -> str:
    wanted: dict[str, int] = {}
    for label in entities.values():
        key = "<any>" if label is None else label
        wanted[key] = wanted.get(key, 0) + 1
    seen: dict[str, int] = {}
    for d in dets.values():
        seen[d.label] = seen.get(d.label, 0) + 1
    return (f"; entities per label: {dict(sorted(wanted.items()))}, detections per label: "
            f"{dict(sorted(seen.items()))}. Check the detector's labels or the entity list")
