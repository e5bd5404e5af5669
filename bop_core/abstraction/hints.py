"""Entity hints: which physical entities a demonstrated skill acted on, for the ASP search.

A demonstration names the entities its skill acted on, in a platform-defined order
(``Demonstration.metadata["entities"]``, e.g. ``[pallet, place]`` for a forklift load).
Given to :meth:`~bop_core.abstraction.solver.ASPAbstractionSolver.solve`, the hints

- fix the objects of a graph: one object per entity, named after it (so node valuations
  and edge groundings read in entity names and rho of the training scene is the
  identity), and
- bind the first parameters of the action realising an edge to the edge's entities, in
  order (``?x1`` = first entity, ...); further parameters stay free;
- with ``types`` (the entities' perception labels, ``Demonstration.metadata
  ["entity_labels"]``), type every predicate argument and action parameter: a pallet
  and a place are never arguments of the same predicate position.

This removes the object symmetry and most grounding choices from the search, which is
what makes scenes with five or more entities tractable. An edge whose supporting
demonstrations disagree keeps the longest common prefix of their entity lists.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from pydantic import BaseModel, ConfigDict, model_validator

from bop_core.errors import AbstractionError, DemonstrationError
from bop_core.graph.model import TransitionGraph


def edge_key(source: int, label: str, target: int) -> str:
    """The text key of an edge, ``"<source> <label> <target>"`` (as in edge groundings)."""
    return f"{source} {label} {target}"


class EntityHints(BaseModel):
    """Objects of one graph and the entities bound to each edge's first parameters."""

    model_config = ConfigDict(frozen=True)
    entities: tuple[str, ...]
    edges: dict[str, tuple[str, ...]] = {}
    #: entity -> perception label (its type); empty: untyped
    types: dict[str, str] = {}

    @model_validator(mode="after")
    def _known_entities(self) -> EntityHints:
        if len(set(self.entities)) != len(self.entities) or not self.entities:
            raise AbstractionError(f"entity hints need distinct, non-empty entity names; got "
                                   f"{list(self.entities)}")
        known = set(self.entities)
        if self.types and set(self.types) != known:
            raise AbstractionError(f"entity hint types must give every entity one label; "
                                   f"missing {sorted(known - set(self.types))}, unknown "
                                   f"{sorted(set(self.types) - known)}")
        for key, names in self.edges.items():
            unknown = [n for n in names if n not in known]
            if unknown:
                raise AbstractionError(f"entity hint of edge {key!r} names {unknown}, which are "
                                       f"not among the graph's entities {list(self.entities)}")
        return self

    def object_index(self, entity: str) -> int:
        """1-based object number of ``entity`` in the ASP program."""
        return self.entities.index(entity) + 1


def _common_prefix(lists: Sequence[Sequence[str]]) -> tuple[str, ...]:
    prefix: list[str] = []
    for column in zip(*lists, strict=False):
        if any(c != column[0] for c in column):
            break
        prefix.append(column[0])
    return tuple(prefix)


def entity_hints(graph: TransitionGraph, demonstrations: Sequence, *,
                 entities: Sequence[str] | None = None, typed: bool = True) -> EntityHints:
    """Hints for ``graph`` from the demonstrations supporting its edges.

    ``entities`` fixes the graph's objects (default: every entity any supporting
    demonstration names, sorted). With ``typed`` the entities' labels
    (``metadata["entity_labels"]``) become their types when every entity has one.
    Raises :class:`DemonstrationError` naming the demonstration when its
    ``metadata["entities"]`` is missing or malformed, and when an edge cites a
    demonstration that was not given.
    """
    by_id: Mapping[str, object] = {d.id: d for d in demonstrations}
    per_edge: dict[str, tuple[str, ...]] = {}
    seen: set[str] = set()
    for edge in graph.edges:
        lists = []
        for demo_id in edge.demonstrations:
            demo = by_id.get(demo_id)
            if demo is None:
                raise DemonstrationError(f"edge {edge_key(*edge.key)!r} of graph {graph.name!r} "
                                         f"is supported by demonstration {demo_id!r}, which was "
                                         "not given", demo_id)
            names = demo.metadata.get("entities")
            if not isinstance(names, list | tuple) or not all(isinstance(n, str) and n
                                                              for n in names):
                raise DemonstrationError(f"demonstration {demo_id!r}: metadata field 'entities' "
                                         f"must list entity names, got {names!r}", demo_id)
            lists.append(tuple(names))
            seen.update(names)
        if lists:
            per_edge[edge_key(*edge.key)] = _common_prefix(lists)
    objects = tuple(entities) if entities is not None else tuple(sorted(seen))
    types: dict[str, str] = {}
    if typed:
        for demo in demonstrations:
            for name, label in dict(demo.metadata.get("entity_labels") or {}).items():
                if name in objects:
                    types.setdefault(str(name), str(label))
        if set(types) != set(objects):
            types = {}  # some entity has no label: learn untyped
    return EntityHints(entities=objects, edges=per_edge, types=types)


def hint_facts(instance: int, hints: EntityHints, label_ids: Mapping[str, int]) -> list[str]:
    """``hint(I,N,M,L,K,O)`` facts: on edge ``N -L-> M`` parameter ``K`` is object ``O``."""
    facts = []
    for key, names in hints.edges.items():
        head, _, target = key.rpartition(" ")
        source, _, label = head.partition(" ")
        if label not in label_ids:
            continue
        for k, name in enumerate(names, start=1):
            facts.append(f"hint({instance},{source},{target},{label_ids[label]},{k},"
                         f"{hints.object_index(name)}).")
    kinds = {t: k for k, t in enumerate(sorted(set(hints.types.values())), start=1)}
    for name, label in hints.types.items():
        facts.append(f"otype({instance},{hints.object_index(name)},{kinds[label]}).")
    for (label, k), kind in sorted(parameter_types(hints, label_ids).items()):
        facts.append(f"fptype({label},{k},{kinds[kind]}).")
    return facts


def parameter_types(hints: EntityHints, label_ids: Mapping[str, int]
                    ) -> dict[tuple[int, int], str]:
    """``(label id, parameter) -> type`` where every edge of the label binds that parameter
    to an entity of one type (untyped hints: empty)."""
    if not hints.types:
        return {}
    kinds: dict[tuple[int, int], set[str]] = {}
    covered: dict[tuple[int, int], int] = {}  # edges that bind the parameter
    edges: dict[int, int] = {}  # hinted edges per label
    for key, names in hints.edges.items():
        label = key.rpartition(" ")[0].partition(" ")[2]
        if label not in label_ids:
            continue
        lab = label_ids[label]
        edges[lab] = edges.get(lab, 0) + 1
        for k, name in enumerate(names, start=1):
            kinds.setdefault((lab, k), set()).add(hints.types[name])
            covered[(lab, k)] = covered.get((lab, k), 0) + 1
    return {slot: next(iter(types)) for slot, types in kinds.items()
            if len(types) == 1 and covered[slot] == edges[slot[0]]}
