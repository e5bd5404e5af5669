"""Round 7 of the abstraction search on the learner-strips graphs (../shared/graphs).

A ball of a refuting graph knows the whole graph's out-degrees of its boundary nodes
(fulldeg/4); the successor constraints ground per edge over the grounding's parameter
bindings; after a refutation the refuted model's tier is retried first and tiers that
only add predicates over the refuted parameters are deferred; the call time grows only
with passes in which a tier ran out of time.
"""

from __future__ import annotations

from pathlib import Path

import clingo
import pytest
from fake_tiers import FakeTiers, model_found, timed_out  # tests/ is on sys.path
from test_abstraction_benchmarks_round4 import LABELS, _blocks3_domain

from bop_core.abstraction import solver as solver_module
from bop_core.abstraction.asp_program import (
    GraphFacts,
    bound_facts,
    encoding_path,
    fixed_model_facts,
    graph_facts,
)
from bop_core.abstraction.clingo_call import CallOutcome, GroundedProgram
from bop_core.abstraction.solver import (
    ASPAbstractionSolver,
    SearchConfig,
    ball_subgraph,
    boundary_degrees,
)
from bop_core.abstraction.types import AbstractionBounds
from bop_core.abstraction.verify import verify_abstraction
from bop_core.graph.io import read_graph
from bop_core.graph.model import TransitionGraph

GRAPHS = Path(__file__).resolve().parents[1].parent / "shared" / "graphs"
needs_graphs = pytest.mark.skipif(not GRAPHS.is_dir(), reason=f"no benchmark graphs in {GRAPHS}")


@needs_graphs
def test_boundary_degrees_are_the_whole_graphs_out_degrees_of_open_nodes():
    graph = read_graph(GRAPHS / "blocks3ops_4.lp")
    ball, interior = ball_subgraph(graph, 1)
    degrees = boundary_degrees(graph, ball, interior)
    open_nodes = set(ball.nodes) - interior
    assert open_nodes and {n for n, _ in degrees} == open_nodes
    for n in open_nodes:
        for lab in graph.labels:
            assert degrees[(n, lab)] == sum(1 for e in graph.edges
                                            if e.source == n and e.label == lab)
    # some boundary node has edges leaving the ball (else the constraint would be void)
    assert any(degrees[(n, lab)] > sum(1 for e in ball.edges if e.source == n and e.label == lab)
               for n, lab in degrees)


def _fixed_solve(ball: TransitionGraph, interior: set[int], degrees, objects: int) -> bool:
    ids = {lab: k for k, lab in enumerate(LABELS, start=1)}
    programs = bound_facts(LABELS, 3, 2, 3)
    programs += graph_facts(GraphFacts(ball, 1, interior, (objects, objects), degrees), ids)
    programs += fixed_model_facts(_blocks3_domain(), LABELS)
    ctl = clingo.Control(["--opt-mode=ignore"])
    ctl.load(encoding_path("strips.lp"))
    ctl.load(encoding_path("fixed_model.lp"))
    ctl.add("base", [], "\n".join(programs))
    ctl.ground([("base", [])])
    return bool(ctl.solve().satisfiable)


@needs_graphs
def test_the_boundary_out_degrees_keep_the_right_model_and_bind_it():
    graph = read_graph(GRAPHS / "blocks3ops_4.lp")
    ball, interior = ball_subgraph(graph, 1)
    degrees = boundary_degrees(graph, ball, interior)
    # the blocks model explains the ball with its true boundary degrees (4 blocks) ...
    assert _fixed_solve(ball, interior, degrees, 4)
    # ... and no longer once a boundary node is said to have one more MOVE edge: the
    # applicable groundings of an open node are counted as in a complete node
    node = min(n for n, _ in degrees)
    wrong = dict(degrees)
    wrong[(node, "MOVE")] += 1
    assert not _fixed_solve(ball, interior, wrong, 4)
    # without degrees the open node is unconstrained
    assert _fixed_solve(ball, interior, {}, 4)


@needs_graphs
def test_the_right_blocks3ops_tier_with_the_wider_ball_gives_a_model_of_four_blocks():
    # learning set of the search after two refutations: blocks3ops_3 and the 49-node
    # ball of blocks3ops_4 (one object more); the model must explain the whole graph
    small, large = (read_graph(GRAPHS / f"blocks3ops_{n}.lp") for n in (3, 4))
    ball, interior = ball_subgraph(large, 2)
    ids = {lab: k for k, lab in enumerate(LABELS, start=1)}
    programs = bound_facts(LABELS, 3, 2, 3, (3, 2, 2))
    programs += graph_facts(GraphFacts(small, 1, None, (1, 3)), ids)
    programs += graph_facts(GraphFacts(ball, 2, interior, (1, 4),
                                       boundary_degrees(large, ball, interior)), ids)
    out = GroundedProgram(programs, [encoding_path("strips.lp")], threads=1).solve(
        LABELS, 40.0, 2.0, "blocks")
    assert out.status == "sat"
    assert [len(a.parameters) for a in out.model.domain.actions] == [3, 2, 2]
    found = ASPAbstractionSolver().find_valuation(out.model.domain, LABELS, large,
                                                  max_objects=6)
    assert found is not None
    states, objects = found
    assert verify_abstraction(large, out.model.domain, objects, states).ok


@needs_graphs
def test_tiers_within_the_refuted_shape_come_after_those_with_more_parameters():
    graph = read_graph(GRAPHS / "blocks3ops_3.lp")
    solver = ASPAbstractionSolver()

    def rank(shape) -> list[SearchConfig]:
        return [c for c, _ in solver._configs(graph, AbstractionBounds(), [], labels=LABELS,
                                              object_cap=3, refuted_shape=shape)]

    plain, shaped = rank(None), rank((3, (2, 2, 2)))
    right = SearchConfig(3, 3, 3, (3, 2, 2))
    more_predicates = [SearchConfig(3, 4, 2), SearchConfig(3, 7, 2)]
    assert all(plain.index(c) < plain.index(right) for c in more_predicates[:1])
    assert all(shaped.index(c) > shaped.index(right) for c in more_predicates)
    assert sorted(map(str, plain)) == sorted(map(str, shaped))  # deferred, not dropped
    # a tier with more objects than the refuted model is not within its shape
    assert not solver_module._within_shape(SearchConfig(4, 3, 2), (3, (2, 2, 2)))
    assert solver_module._within_shape(SearchConfig(2, 5, 2), (3, (2, 2, 2)))


def _answer(predicates: int, call_time_s: float) -> CallOutcome:
    """Tiers with one predicate are unsatisfiable at once, the one with three has a model,
    the others run out of time."""
    if predicates == 1:
        return CallOutcome(status="unsat", seconds=0.01)
    return model_found() if predicates == 3 else timed_out(call_time_s)


def test_the_refuted_models_tier_is_retried_first_with_a_long_slice(monkeypatch):
    solver = ASPAbstractionSolver(call_time_s=4.0)
    cheap, retried = SearchConfig(1, 1, 1), SearchConfig(2, 3, 2)
    configs = [(cheap, 1.0), (SearchConfig(2, 2, 2), 2.0), (retried, 1000.0)]
    tiers = FakeTiers(_answer)
    model, stats = tiers.search(monkeypatch, solver, configs, retry=retried)
    assert model is not None and stats["config"]["predicates"] == 3
    # first call: the retried tier (cost far above the first budget), one slice of twice
    # call_time_s
    assert tiers.calls[0] == (3, 8.0)
    assert solver._retry == {}  # only once
    # without a retry the cheap tiers come first
    model, _ = tiers.search(monkeypatch, solver, configs)
    assert tiers.calls[0] == (1, 1.0)


def test_call_time_grows_only_with_passes_that_ran_out_of_time(monkeypatch):
    # five cheap unsatisfiable passes, then a pass with a hard tier and, a pass later, the
    # tier with a model: the hard tier's first pass allows call_time_s / 4 as in the
    # first pass, not call_time_s * 2 ** 3
    solver = ASPAbstractionSolver(call_time_s=4.0)
    configs = [(SearchConfig(1, 1, k), 4.0 ** k) for k in range(5)]
    configs += [(SearchConfig(2, 2, 1), 4.0 ** 5), (SearchConfig(2, 3, 1), 4.0 ** 6)]
    tiers = FakeTiers(_answer)
    model, _ = tiers.search(monkeypatch, solver, configs)
    assert model is not None
    hard = [limit for p, limit in tiers.calls if p == 2]
    assert hard and hard[0] == 1.0 and max(hard) <= 2.0


@needs_graphs
def test_a_whole_refuting_graph_leads_with_its_objects_capped_one_above_the_refuted():
    small, large = (read_graph(GRAPHS / f"blocks4ops_{n}.lp") for n in (2, 3))
    solver = ASPAbstractionSolver()
    assert solver._object_cap(large) is None
    solver._object_floor = {large.name: 3}  # a 2-object model was refuted on blocks4ops_2
    assert solver._object_cap(large) == 3  # 2 + extra_objects
    assert ASPAbstractionSolver(extra_objects=2)._object_cap(large) is None
    wide = ASPAbstractionSolver(extra_objects=2)
    wide._object_floor = {large.name: 3}
    assert wide._object_cap(large) == 4
    labels = sorted({e.label for e in large.edges})
    ranked = [c for c, _ in solver._configs(large, AbstractionBounds(), [], labels=labels,
                                            object_cap=3, object_floor=3)]
    # the easy 3-object tier with spare predicates comes before the 4..14-object tiers
    easy = SearchConfig(3, 7, 2)
    assert all(ranked.index(easy) < ranked.index(SearchConfig(n, 2, 2))
               for n in range(4, 12) if SearchConfig(n, 2, 2) in ranked)


@needs_graphs
def test_applicability_grounds_over_parameter_pairs_and_means_the_same():
    # the former rule: one notapp/4 rule per node, grounding and schema atom
    former = ("notapp(I,N,L,T) :- node(I,N), tup(I,L,T), pre(L,P,X,Y), targ(T,X,O1), "
              "targ(T,Y,O2), not val(I,N,P,O1,O2).")
    text = Path(encoding_path("strips.lp")).read_text()
    start = text.index("pfail(I,N,L,X,Y,O1,O2) :-")
    end = text.index("\n", text.index("notapp(I,N,L,T) :- pfail")) + 1
    variants = {"pairs": text, "atoms": text[:start] + former + "\n" + text[end:]}
    graph = read_graph(GRAPHS / "gripper3ops_2x0.lp")
    labels = sorted(graph.labels)
    ids = {lab: k for k, lab in enumerate(labels, start=1)}
    facts = bound_facts(labels, 4, 2, 3, (3, 2, 3)) + graph_facts(
        GraphFacts(graph, 1, None, (1, 5)), ids)
    rules = {}

    class Count:
        def __init__(self):
            self.rules = 0

        def rule(self, choice, head, body):
            self.rules += 1

    for name, encoding in variants.items():
        ctl, count = clingo.Control(), Count()
        ctl.register_observer(count)
        ctl.add("base", [], encoding + "\n" + "\n".join(facts))
        ctl.ground([("base", [])])
        rules[name] = count.rules
    assert rules["pairs"] < 0.8 * rules["atoms"]
    # the same models: the right blocks3ops tier still gives a verified model
    small = read_graph(GRAPHS / "blocks3ops_3.lp")
    facts = bound_facts(LABELS, 3, 2, 3, (3, 2, 2)) + graph_facts(
        GraphFacts(small, 1, None, (1, 3)), {lab: k for k, lab in enumerate(LABELS, 1)})
    out = GroundedProgram(facts, [encoding_path("strips.lp")], threads=1).solve(
        LABELS, 20.0, 0.5, "blocks")
    assert out.status == "sat"
    states = {n: out.model.node_states[1].get(n, frozenset()) for n in small.nodes}
    assert verify_abstraction(small, out.model.domain, out.model.objects[1], states).ok


def test_a_refuted_tier_above_the_object_cap_is_not_retried_first(monkeypatch):
    solver = ASPAbstractionSolver(call_time_s=4.0)
    monkeypatch.setattr(solver, "_object_cap", lambda leading: 1)
    cheap, retried = SearchConfig(1, 1, 1), SearchConfig(2, 3, 2)
    configs = [(cheap, 1.0), (SearchConfig(2, 2, 2), 2.0), (retried, 1000.0)]
    tiers = FakeTiers(_answer)
    model, _ = tiers.search(monkeypatch, solver, configs, retry=retried)
    assert model is not None
    assert tiers.calls[0] == (1, 1.0)  # the cheap tier first, as without a retry
