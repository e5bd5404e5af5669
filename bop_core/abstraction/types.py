"""What an :class:`~bop_core.protocols.AbstractionSolver` is asked for and what it returns.

:class:`AbstractionBounds` limits the model search (paper section 4.3.2; the outer loop
over small hyperparameters in DESIGN.md). :class:`Abstraction` is the learned STRIPS model:
the lifted domain sigma, the objects it is grounded on, and the valuation (set of true
ground atoms) of every node of every input graph.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_serializer, model_validator

from bop_core.errors import AbstractionError
from bop_core.planning.model import Atom, Domain


class AbstractionBounds(BaseModel):
    """Upper bounds on the size of a learned model; ``None`` means "solver's choice".

    - ``max_predicates``: most predicate symbols (static ones included).
    - ``max_predicate_arity``: largest predicate arity (0, 1 or 2 in practice).
    - ``max_action_arity``: most parameters of one lifted action.
    - ``num_objects``: exact number of objects to ground on (``None``: search it).
    - ``max_static_predicates``: most predicates that no action changes.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")
    max_predicates: int | None = Field(default=None, ge=1)
    max_predicate_arity: int = Field(default=2, ge=0)
    max_action_arity: int | None = Field(default=None, ge=0)
    num_objects: int | None = Field(default=None, ge=0)
    max_static_predicates: int | None = Field(default=None, ge=0)

    @model_validator(mode="after")
    def _consistent(self) -> AbstractionBounds:
        if (self.max_static_predicates is not None and self.max_predicates is not None
                and self.max_static_predicates > self.max_predicates):
            raise ValueError(f"max_static_predicates ({self.max_static_predicates}) exceeds "
                             f"max_predicates ({self.max_predicates})")
        return self


class Abstraction(BaseModel):
    """A learned STRIPS model of one or more transition graphs.

    - ``domain``: the lifted domain (predicates and one action per skill label).
    - ``objects``: the object names the node valuations are grounded on.
    - ``node_states``: graph name -> node id -> the ground atoms true in that node.
    - ``stats``: solver statistics (times in seconds, model counts, tried bounds).
    - ``report_lines``: a human-readable account of the search, one line per entry.

    Construction checks that every atom of every node names a predicate of ``domain``
    with the right arity and only objects from ``objects`` (:class:`AbstractionError`
    otherwise). Serialise with ``model_dump_json()``; atoms are written sorted.
    """

    model_config = ConfigDict(frozen=True)
    domain: Domain
    objects: list[str]
    node_states: dict[str, dict[int, frozenset[Atom]]]
    stats: dict[str, Any] = {}
    report_lines: list[str] = []

    @model_validator(mode="after")
    def _atoms_match_domain(self) -> Abstraction:
        if len(set(self.objects)) != len(self.objects):
            raise AbstractionError(f"duplicate object names in {self.objects}")
        arity = {p.name: p.arity for p in self.domain.predicates}
        known = set(self.objects)
        for graph, states in self.node_states.items():
            for node, atoms in states.items():
                for atom in atoms:
                    where = f"graph {graph!r} node {node} atom {atom}"
                    if atom.predicate not in arity:
                        raise AbstractionError(f"{where}: predicate {atom.predicate!r} is not in "
                                               f"domain {self.domain.name!r}")
                    if len(atom.args) != arity[atom.predicate]:
                        raise AbstractionError(
                            f"{where}: predicate {atom.predicate!r} has arity "
                            f"{arity[atom.predicate]}, got {len(atom.args)} args")
                    unknown = [a for a in atom.args if a not in known]
                    if unknown:
                        raise AbstractionError(f"{where}: unknown objects {unknown}; "
                                               f"objects are {self.objects}")
        return self

    @field_serializer("node_states")
    def _sorted_states(self, value: dict[str, dict[int, frozenset[Atom]]]
                       ) -> dict[str, dict[int, list[Atom]]]:
        return {g: {n: sorted(atoms) for n, atoms in sorted(states.items())}
                for g, states in value.items()}

    def state(self, graph: str, node: int) -> frozenset[Atom]:
        """The valuation of ``node`` in ``graph``; :class:`AbstractionError` if absent."""
        try:
            return self.node_states[graph][node]
        except KeyError:
            nodes = sorted(self.node_states.get(graph, {}))
            raise AbstractionError(f"no state for node {node} of graph {graph!r}; graphs: "
                                   f"{sorted(self.node_states)}, nodes of {graph!r}: {nodes}"
                                   ) from None
