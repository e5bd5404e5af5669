"""Checking a tier's schemas on the graphs that refuted earlier models.

With ``ASPAbstractionSolver(check_graph_ratio=...)``, a larger graph that refutes a model
(with at most that many times the learning graphs' edges) does not join the learning set
as a ball: every later tier proposes schemas with the joint program of the learning
graphs and checks them, under assumptions, on the learning graphs and all of each
refuting graph; the core of a failed check becomes a nogood of the proposer
(``CegarProgram``).
The graphs are grid walks generated from ``bop_core/planning/domains/grid.pddl``.
"""

from __future__ import annotations

from grid_walks import grid_walk  # tests/ is on sys.path

from bop_core.abstraction.asp_program import GraphFacts, bound_facts, graph_facts
from bop_core.abstraction.cegar import CegarProgram
from bop_core.abstraction.solver import ASPAbstractionSolver
from bop_core.abstraction.verify import verify_abstraction


def test_a_refuting_graph_is_checked_instead_of_learned_from():
    # the 2-cell walk's model does not explain the 3-cell walk; the model found next is
    # learned on the 2-cell walk alone and regenerates both
    small, large = grid_walk(1, 2, "walk2"), grid_walk(1, 3, "walk3")
    out = ASPAbstractionSolver(threads=1, check_graph_ratio=4.0).solve(
        [small], verify_graphs=[large], time_limit_s=60, assume_complete=True)
    assert out.stats["learned_on"] == ["walk2"]
    assert any("refuted by walk3; from now on" in line for line in out.stats["tried"])
    for graph in (small, large):
        objects = out.stats["graph_objects"][graph.name]
        result = verify_abstraction(graph, out.domain, objects, out.node_states[graph.name])
        assert result.ok, (graph.name, result.reason)
    # with the ratio 0, it is learned from in balls instead
    ball = ASPAbstractionSolver(threads=1, check_graph_ratio=0).solve(
        [small], verify_graphs=[large], time_limit_s=60, assume_complete=True)
    assert ball.stats["learned_on"] == ["walk2", "walk3[r=1]"]


def test_a_checker_with_a_larger_graph_turns_its_cores_into_nogoods():
    # proposer: the 2-cell walk; checker: the 2-cell and the 3-cell walk. The proposer's
    # first schemas fail on the 3-cell walk; the model the checker completes has
    # valuations of both walks that the verifier accepts
    small, large = grid_walk(1, 2, "walk2"), grid_walk(1, 3, "walk3")
    labels = sorted(small.labels)
    ids = {labels[0]: 1}
    proposer = bound_facts(labels, 2, 2, 2) + graph_facts(GraphFacts(small, 1, None, (1, 2)),
                                                          ids)
    checker = proposer + graph_facts(GraphFacts(large, 2, None, (1, 3)), ids)
    program = CegarProgram(proposer, checker, threads=1)
    out = program.solve(labels, 60.0, 0.0, "grid")
    assert out.status == "sat"
    assert program.refutations > 0
    for instance, graph in ((1, small), (2, large)):
        states = {n: out.model.node_states[instance].get(n, frozenset()) for n in graph.nodes}
        result = verify_abstraction(graph, out.model.domain, out.model.objects[instance],
                                    states)
        assert result.ok, (graph.name, result.reason)
