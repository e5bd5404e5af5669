"""Round 5 of the abstraction search on the learner-strips graphs (../shared/graphs).

Tiers whose actions have at most one parameter ground unary predicates only (a binary
schema atom needs two distinct parameters); inside a pass every tier first gets a short
slice and timed-out tiers are resumed with doubling slices, so a hard tier ranked cheap
does not hold up an easy one for a whole call time.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from fake_tiers import FakeTiers, model_found, timed_out  # tests/ is on sys.path

from bop_core.abstraction.asp_program import GraphFacts, bound_facts, encoding_path, graph_facts
from bop_core.abstraction.clingo_call import GroundedProgram
from bop_core.abstraction.solver import ASPAbstractionSolver, SearchConfig
from bop_core.graph.io import read_graph

GRAPHS = Path(__file__).resolve().parents[1].parent / "shared" / "graphs"
needs_graphs = pytest.mark.skipif(not GRAPHS.is_dir(), reason=f"no benchmark graphs in {GRAPHS}")


def test_predicate_arity_is_capped_by_the_widest_action():
    assert SearchConfig(5, 3, 1).predicate_arity(2) == 1
    assert SearchConfig(5, 3, 0).predicate_arity(2) == 0
    assert SearchConfig(5, 3, 2).predicate_arity(2) == 2
    assert SearchConfig(5, 3, 3).predicate_arity(1) == 1
    assert SearchConfig(5, 3, 3, (1, 1, 1)).predicate_arity(2) == 1
    assert SearchConfig(5, 3, 3, (3, 1, 1)).predicate_arity(2) == 2


@needs_graphs
def test_unary_actions_ground_less_with_unary_predicates_and_reach_the_same_verdict():
    graph = read_graph(GRAPHS / "blocks4ops_3.lp")
    labels = sorted(graph.labels)
    ids = {lab: k for k, lab in enumerate(labels, start=1)}
    facts = graph_facts(GraphFacts(graph, 1, None, (1, 8)), ids)
    outcomes, sizes = [], []
    for arity in (2, 1):
        program = GroundedProgram(bound_facts(labels, 4, arity, 1) + facts,
                                  [encoding_path("strips.lp")], threads=1)
        sizes.append(sum(1 for _ in program.control.symbolic_atoms))
        outcomes.append(program.solve(labels, 20.0, 0.5, "blocks").status)
    assert outcomes == ["unsat", "unsat"]  # no blocks model moves one block at a time
    assert sizes[1] < 0.7 * sizes[0]


def test_a_hard_tier_ranked_first_gets_one_short_slice_before_an_easy_tier_runs(monkeypatch):
    hard, easy = SearchConfig(3, 1, 3), SearchConfig(2, 4, 2)
    solver = ASPAbstractionSolver(call_time_s=4.0)
    # the easy tier enters in the fourth pass (cost 4**3 times the hard one's), where a
    # pass allows call_time_s * 2 = 8 s per tier; the one-predicate tier is the hard one
    tiers = FakeTiers(lambda p, limit: timed_out(limit) if p == 1 else model_found())
    model, stats = tiers.search(monkeypatch, solver, [(hard, 1.0), (easy, 64.0)])
    assert model is not None and stats["config"]["predicates"] == 4
    first_easy = next(i for i, (p, _) in enumerate(tiers.calls) if p == 4)
    # in the easy tier's pass the hard one had one short slice, then the easy one ran
    assert tiers.calls[first_easy] == (4, 1.0)
    assert tiers.calls[first_easy - 1] == (1, 1.0)
    # earlier passes resumed the hard tier in doubling slices up to the pass's call time
    limits = [limit for _, limit in tiers.calls[:first_easy]]
    assert limits == [1.0, 1.0, 1.0, 1.0, 2.0, 1.0, 1.0]
