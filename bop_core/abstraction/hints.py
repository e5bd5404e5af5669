"""Entity hints: which physical entities a demonstrated skill acted on, for the ASP search.

A demonstration names the entities its skill acted on, in a platform-defined order
(``Demonstration.metadata["entities"]``, e.g. ``[pallet, place]`` for a forklift load).
Given to :meth:`~bop_core.abstraction.solver.ASPAbstractionSolver.solve`, the hints

- fix the objects of a graph: one object per entity, named after it (so node valuations
  and edge groundings read in entity names and rho of the training scene is the
  identity), and
- bind the first parameters of the action realising an edge to the edge's entities, in
  order (``?x1`` = first entity, ...); further parameters stay free.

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

    @model_validator(mode="after")
    def _known_entities(self) -> EntityHints:
        if len(set(self.entities)) != len(self.entities) or not self.entities:
            raise AbstractionError(f"entity hints need distinct, non-empty entity names; got "
                                   f"{list(self.entities)}")
        known = set(self.entities)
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
                 entities: Sequence[str] | None = None) -> EntityHints:
    """Hints for ``graph`` from the demonstrations supporting its edges.

    ``entities`` fixes the graph's objects (default: every entity any supporting
    demonstration names, sorted). Raises :class:`DemonstrationError` naming the
    demonstration when its ``metadata["entities"]`` is missing or malformed, and when an
    edge cites a demonstration that was not given.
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
    return EntityHints(entities=objects, edges=per_edge)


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
    return facts
