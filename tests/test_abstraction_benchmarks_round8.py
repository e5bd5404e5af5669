"""Round 8 of the abstraction search on the learner-strips graphs (../shared/graphs).

The distinct-valuation constraint of ``strips.lp`` is grounded only for the node pairs
that the counts of applicable groundings do not already tell apart
(``asp_program.distinct_pairs``): pairs inside one block of the counting bisimulation
when every node is complete, pairs whose known out-degrees agree otherwise.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import clingo
import pytest

from bop_core.abstraction.asp_program import (
    GraphFacts,
    bound_facts,
    distinct_pairs,
    encoding_path,
    graded_blocks,
    graph_facts,
)
from bop_core.abstraction.clingo_call import GroundedProgram
from bop_core.abstraction.solver import ball_subgraph, boundary_degrees
from bop_core.abstraction.verify import verify_abstraction
from bop_core.graph.bisimulation import bisimulation_blocks
from bop_core.graph.io import read_graph
from bop_core.graph.model import TransitionGraph

GRAPHS = Path(__file__).resolve().parents[1].parent / "shared" / "graphs"
needs_graphs = pytest.mark.skipif(not GRAPHS.is_dir(), reason=f"no benchmark graphs in {GRAPHS}")


def _chain() -> TransitionGraph:
    """0 -a-> 1 -a-> 2 and 0 -a-> 3: node 0 has two a-edges, the others one or none."""
    g = TransitionGraph(name="chain", labels=["a"])
    for n in range(4):
        g.add_node(n)
    g.add_edge(0, "a", 1)
    g.add_edge(0, "a", 3)
    g.add_edge(1, "a", 2)
    g.add_edge(3, "a", 2)
    g.add_edge(2, "a", 0)
    return g


def test_graded_blocks_count_edges_where_bisimulation_only_sees_them():
    g = _chain()
    # every node has an a-edge: one block for the (set) bisimulation ...
    assert len(set(bisimulation_blocks(g).values())) == 1
    # ... but node 0 has two, so the counting bisimulation separates it
    blocks = graded_blocks(g)
    assert blocks[0] != blocks[1] and blocks[1] == blocks[3]


def test_distinct_pairs_of_a_complete_graph_are_the_pairs_inside_a_block():
    g = _chain()
    blocks = graded_blocks(g)
    pairs = distinct_pairs(g, set(g.nodes), {})
    assert pairs == [(n, m) for n, m in itertools.combinations(sorted(g.nodes), 2)
                     if blocks[n] == blocks[m]]
    assert (1, 3) in pairs and (0, 1) not in pairs


def test_distinct_pairs_keep_every_pair_with_a_node_of_unknown_degree():
    g = _chain()
    # nodes 0 and 1 complete, 2 open with known degrees, 3 open without them
    pairs = distinct_pairs(g, {0, 1}, {(2, "a"): 2})
    assert all((n, 3) in pairs for n in (0, 1, 2))
    # 0 (two a-edges) and 1 (one) differ in degree; 0 and 2 (two, from fulldeg) do not
    assert (0, 1) not in pairs and (0, 2) in pairs and (1, 2) not in pairs
    # nothing complete and no degrees (a partial graph): every pair
    assert len(distinct_pairs(g, set(), {})) == 6


@needs_graphs
def test_the_reduced_pairs_shrink_the_ground_program():
    graph = read_graph(GRAPHS / "gripper3ops_2x0.lp")
    labels = sorted(graph.labels)
    ids = {lab: k for k, lab in enumerate(labels, start=1)}

    def rules(drop_pairs: bool) -> float:
        programs = bound_facts(labels, 3, 2, 2) + graph_facts(
            GraphFacts(graph, 1, None, (1, 4)), ids)
        if drop_pairs:  # the facts of graph_facts, as without the reduction
            programs = [f for f in programs if not f.startswith(("dpair(", "dpairs("))]
        ctl = clingo.Control(["--stats"])
        ctl.load(encoding_path("strips.lp"))
        ctl.add("base", [], "\n".join(programs))
        ctl.ground([("base", [])])
        ctl.solve(on_model=lambda m: False, async_=True).cancel()
        return ctl.statistics["problem"]["lp"]["rules"]

    assert rules(False) < 0.9 * rules(True)


@needs_graphs
def test_models_under_the_reduced_pairs_still_give_distinct_valuations():
    # blocks3ops_3 with the 9-node ball of blocks3ops_4 (complete interior, boundary
    # degrees): every node of each graph gets its own valuation, and the verifier accepts
    small, large = (read_graph(GRAPHS / f"blocks3ops_{n}.lp") for n in (3, 4))
    labels = sorted(small.labels)
    ids = {lab: k for k, lab in enumerate(labels, start=1)}
    ball, interior = ball_subgraph(large, 1)
    programs = bound_facts(labels, 3, 2, 3, (3, 2, 2))
    programs += graph_facts(GraphFacts(small, 1, None, (1, 3)), ids)
    programs += graph_facts(GraphFacts(ball, 2, interior, (1, 4),
                                       boundary_degrees(large, ball, interior)), ids)
    out = GroundedProgram(programs, [encoding_path("strips.lp")], threads=1).solve(
        labels, 40.0, 1.0, "blocks")
    assert out.status == "sat"
    for instance, graph in ((1, small), (2, ball)):
        states = out.model.node_states[instance]
        valuations = [states.get(n, frozenset()) for n in sorted(graph.nodes)]
        assert len(set(valuations)) == len(valuations)
    assert verify_abstraction(small, out.model.domain, out.model.objects[1],
                              {n: out.model.node_states[1].get(n, frozenset())
                               for n in small.nodes}).ok


def _hanoi_per_state_domain():
    """The model a 9-node hanoi1op_3x2 admits with one object per state: an object is
    the current state (p1) and a static p2 lists the moves between states."""
    from bop_core.planning.model import Action, Atom, Domain, Predicate

    move = Action(name="move", parameters=("?x1", "?x2"),
                  preconditions=(Atom("p1", ("?x2",)), Atom("p2", ("?x2", "?x1"))),
                  add_effects=(Atom("p1", ("?x1",)),), del_effects=(Atom("p1", ("?x2",)),))
    return Domain(name="hanoi", predicates=(Predicate(name="p1", arity=1),
                                            Predicate(name="p2", arity=2)), actions=(move,))


@needs_graphs
def test_one_whole_graph_solve_refutes_a_range_of_object_counts():
    from bop_core.abstraction.solver import ASPAbstractionSolver

    domain = _hanoi_per_state_domain()
    solver = ASPAbstractionSolver(threads=1)
    small, large = (read_graph(GRAPHS / f"hanoi1op_3x{d}.lp") for d in (2, 3))
    # 27 states need 27 objects: no count from 1 to 12 explains hanoi1op_3x3 ...
    assert solver._no_valuation_between(domain, ["MOVE"], large, 1, 12, None)
    # ... while 9 objects explain hanoi1op_3x2, so the range 1..12 is not refuted there
    assert not solver._no_valuation_between(domain, ["MOVE"], small, 1, 12, None)
    # but fewer than 9 objects do not (the range's lower end counts too: 9..12 holds one)
    assert solver._no_valuation_between(domain, ["MOVE"], small, 1, 8, None)
    assert not solver._no_valuation_between(domain, ["MOVE"], small, 9, 12, None)
    # find_valuation uses it: the model is refuted on the larger graph, found on the smaller
    assert solver.find_valuation(domain, ["MOVE"], large, max_objects=8) is None
    found = solver.find_valuation(domain, ["MOVE"], small, max_objects=14)
    assert found is not None and len(found[1]) == 9
    states, objects = found
    assert verify_abstraction(small, domain, objects, states).ok


@needs_graphs
def test_find_valuation_skips_the_counts_a_range_solve_refuted(monkeypatch):
    # once the whole-graph range solve refutes the counts n..fit, no per-count solve runs
    # for them (the per-count fixed-model solves are the costly part); it is tried once
    from bop_core.abstraction.solver import ASPAbstractionSolver

    solver = ASPAbstractionSolver(threads=1)
    counts: list[int] = []
    ranges: list[tuple[int, int]] = []

    def refute(self, domain, labels, graph, fewest, most, deadline):
        ranges.append((fewest, most))
        return True

    original = ASPAbstractionSolver._cegar_root

    def record(self, programs, labels, graph, domain, n, max_candidates, deadline):
        counts.append(n)
        return original(self, programs, labels, graph, domain, n, max_candidates, deadline)

    monkeypatch.setattr(ASPAbstractionSolver, "_no_valuation_between", refute)
    monkeypatch.setattr(ASPAbstractionSolver, "_cegar_root", record)
    graph = read_graph(GRAPHS / "hanoi1op_3x2.lp")
    assert solver.find_valuation(_hanoi_per_state_domain(), ["MOVE"], graph,
                                 max_objects=12) is None
    assert len(ranges) == 1
    fewest, most = ranges[0]
    assert counts and all(n <= fewest or n > most for n in counts)
    assert fewest in counts  # the smaller balls were tried for that count first
