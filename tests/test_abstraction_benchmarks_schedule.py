"""The abstraction search's tier schedule on the learner-strips graphs (../shared/graphs).

Tiers of bounds (objects, predicates, action arity) vary independently and are ordered by
an estimated cost; each pass runs only the maximal tiers within a doubling budget. A
learning set must give every label an edge (blocks with 2 blocks has no MOVE edge).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bop_core.abstraction.asp_program import GraphFacts, bound_facts, encoding_path, graph_facts
from bop_core.abstraction.clingo_call import GroundedProgram
from bop_core.abstraction.solver import ASPAbstractionSolver, SearchConfig
from bop_core.abstraction.types import AbstractionBounds
from bop_core.abstraction.verify import verify_abstraction
from bop_core.graph.io import read_graph

GRAPHS = Path(__file__).resolve().parents[1].parent / "shared" / "graphs"
pytestmark = pytest.mark.skipif(not GRAPHS.is_dir(), reason=f"no benchmark graphs in {GRAPHS}")


def test_frontier_keeps_only_maximal_unrefuted_tiers():
    graph = read_graph(GRAPHS / "grid1ops_3x4.lp")
    solver = ASPAbstractionSolver()
    configs = solver._configs(graph, AbstractionBounds(), [])
    costs = [cost for _, cost in configs]
    assert costs == sorted(costs)
    budget = dict(configs)[SearchConfig(6, 2, 2)]
    frontier = solver._frontier(configs, budget, set())
    assert SearchConfig(6, 2, 2) in frontier
    for c in frontier:  # no tier in the frontier includes another
        assert not any(d != c and d.objects >= c.objects and d.predicates >= c.predicates
                       and d.action_arity >= c.action_arity for d in frontier)
    refuted = {SearchConfig(6, 2, 2)}
    assert SearchConfig(6, 2, 2) not in solver._frontier(configs, budget, refuted)
    assert solver._implied(SearchConfig(5, 1, 2), refuted)
    assert not solver._implied(SearchConfig(5, 3, 2), refuted)


def test_labels_without_edges_pull_a_verification_graph_into_learning():
    small, middle, large = (read_graph(GRAPHS / f"blocks3ops_{n}.lp") for n in (2, 3, 4))
    learning, pending, tried = [small], [middle, large], []
    labels = sorted(small.labels)
    assert not any(e.label == "MOVE" for e in small.edges)
    ASPAbstractionSolver._cover_labels(learning, pending, labels, tried, lambda _m: None)
    assert [g.name for g in learning] == [small.name, middle.name]
    assert pending == [large] and "MOVE" in tried[0]


def test_grid_model_with_two_predicates_is_found_and_verified():
    # the 3x4 grid has a 2-predicate model over 6 or 7 objects (at/1 over rows and
    # columns, static adjacency); with one grounding per edge it is found in seconds
    graph = read_graph(GRAPHS / "grid1ops_3x4.lp")
    labels = sorted(graph.labels)
    ids = {lab: k for k, lab in enumerate(labels, start=1)}
    programs = bound_facts(labels, 2, 2, 2) + graph_facts(GraphFacts(graph, 1, None, (1, 7)),
                                                          ids)
    out = GroundedProgram(programs, [encoding_path("strips.lp")], threads=1).solve(
        labels, 20.0, 1.0, "grid")
    assert out.status == "sat"
    states = {n: out.model.node_states[1].get(n, frozenset()) for n in graph.nodes}
    verdict = verify_abstraction(graph, out.model.domain, out.model.objects[1], states)
    assert verdict.ok, verdict.reason
