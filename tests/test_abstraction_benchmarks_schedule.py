"""The abstraction search's tier schedule on the learner-strips graphs (../shared/graphs).

Tiers of bounds (objects, predicates, action arity) vary independently and are ordered by
an estimated cost; each pass runs only the maximal tiers within a growing budget. A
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
    solver = ASPAbstractionSolver()
    solver._cover_labels(learning, pending, labels, tried, lambda _m: None)
    # the middle graph shows every label: it leads, the small one is verified first
    assert [g.name for g in learning] == [middle.name]
    assert pending == [small, large] and "MOVE" in tried[0]


def _solve(name: str, bounds: tuple[int, int, int], objects: tuple[int, int], *,
           threads: int, limit: float, optimize: float):
    """The graph ``name`` of ../shared/graphs and one solve of the STRIPS encoding on it
    with ``bounds`` (predicates, predicate arity, action arity) and an object range: up to
    ``limit`` s to a first model, then ``optimize`` s of optimisation. The limits below
    are several times what a quiet 2-core machine needs (a loaded one ran the 30 s one
    out): they bound a hung solve, the times themselves are benchmarks/abstraction.py's."""
    graph = read_graph(GRAPHS / name)
    labels = sorted(graph.labels)
    ids = {lab: k for k, lab in enumerate(labels, start=1)}
    programs = bound_facts(labels, *bounds) + graph_facts(GraphFacts(graph, 1, None, objects),
                                                          ids)
    out = GroundedProgram(programs, [encoding_path("strips.lp")], threads=threads).solve(
        labels, limit, optimize, name.split("_")[0])
    return graph, out


def test_grid_model_with_two_predicates_is_found_and_verified():
    # the 3x4 grid has a 2-predicate model over 6 or 7 objects (at/1 over rows and
    # columns, static adjacency); with one grounding per edge it is found in seconds
    graph, out = _solve("grid1ops_3x4.lp", (2, 2, 2), (1, 7), threads=1, limit=60.0,
                        optimize=1.0)
    assert out.status == "sat"
    states = {n: out.model.node_states[1].get(n, frozenset()) for n in graph.nodes}
    verdict = verify_abstraction(graph, out.model.domain, out.model.objects[1], states)
    assert verdict.ok, verdict.reason


def _first_use(domain, predicate: str) -> int:
    """The encoding's first-use key 16*L + 4*X + Y (labels and parameters 1-based)."""
    keys = []
    for lab, action in enumerate(domain.actions, start=1):
        index = {p: k for k, p in enumerate(action.parameters, start=1)}
        for atom in (*action.preconditions, *action.add_effects):
            if atom.predicate == predicate:
                xs = [index[v] for v in atom.args] + [0, 0]
                keys.append(16 * lab + 4 * xs[0] + xs[1])
    return min(keys)


def test_same_arity_predicates_are_numbered_in_order_of_first_use():
    # predicate symmetry breaking: slots of one arity appear in order of first use
    graph, out = _solve("blocks4ops_3.lp", (5, 2, 2), (3, 3), threads=2, limit=120.0,
                        optimize=0.5)
    assert out.status == "sat"
    preds = out.model.domain.predicates
    assert len({p.arity for p in preds}) < len(preds)  # some arity is shared
    for a, b in zip(preds[:-1], preds[1:], strict=True):
        assert a.arity <= b.arity
        if a.arity == b.arity:
            assert _first_use(out.model.domain, a.name) <= _first_use(out.model.domain, b.name)
    states = {n: out.model.node_states[1].get(n, frozenset()) for n in graph.nodes}
    verdict = verify_abstraction(graph, out.model.domain, out.model.objects[1], states)
    assert verdict.ok, verdict.reason


def test_refutations_double_the_ball_then_the_whole_graph_leads():
    small, large = (read_graph(GRAPHS / f"blocks4ops_{n}.lp") for n in (2, 3))
    solver = ASPAbstractionSolver()
    solver._balls = {}
    learning, pending, tried = [small], [large], []
    radii = []
    while large in pending:
        solver._learn_from_refutation(large, learning, pending, tried, lambda _m: None)
        radii += [r for r, _ in solver._balls.values()]
    assert all(b == 2 * a for a, b in zip(radii[:-1], radii[1:], strict=True))
    assert radii[0] == 1 and len(radii) <= 3  # 22 nodes: radius 1, 2 (4 covers it)
    # the whole refuting graph leads; the smaller one is verified first
    assert learning == [large] and pending == [small]
    assert "verifying on ['blocks4ops_2']" in tried[-1]
