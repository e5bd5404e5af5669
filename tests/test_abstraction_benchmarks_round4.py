"""Round 4 of the abstraction search on the learner-strips graphs (../shared/graphs).

Fixed-model valuations are cheap (the model enters as facts) and do not depend on how the
model numbers its predicates; per-label arity tiers ground only the tuples each label may
use; a label-covering graph leads the learning set.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from bop_core.abstraction.asp_program import GraphFacts, bound_facts, encoding_path, graph_facts
from bop_core.abstraction.clingo_call import GroundedProgram
from bop_core.abstraction.solver import ASPAbstractionSolver, SearchConfig
from bop_core.abstraction.types import AbstractionBounds
from bop_core.abstraction.verify import verify_abstraction
from bop_core.errors import AbstractionError
from bop_core.graph.io import read_graph
from bop_core.planning.model import Action, Atom, Domain, Predicate

GRAPHS = Path(__file__).resolve().parents[1].parent / "shared" / "graphs"
pytestmark = pytest.mark.skipif(not GRAPHS.is_dir(), reason=f"no benchmark graphs in {GRAPHS}")
LABELS = ["MOVE", "NEWTOWER", "STACK"]  # blocks3ops, sorted


def _blocks3_domain() -> Domain:
    """Blocks with three labels over the blocks alone: p1 = ontable, p2 = clear, p3 = on.

    p1 is first used by NEWTOWER (label 2) and p2 by MOVE (label 1): the unary predicates
    are *not* numbered in order of first use, as the learning encoding would number them.
    """
    def atom(p: str, *args: str) -> Atom:
        return Atom(p, args)

    def action(name, params, pre, add, dele, neq=()):
        return Action(name=name, parameters=params, preconditions=tuple(sorted(pre)),
                      add_effects=tuple(sorted(add)), del_effects=tuple(sorted(dele)),
                      inequalities=neq)

    move = action("move", ("?x1", "?x2", "?x3"),
                  [atom("p2", "?x1"), atom("p2", "?x3"), atom("p3", "?x1", "?x2")],
                  [atom("p3", "?x1", "?x3"), atom("p2", "?x2")],
                  [atom("p3", "?x1", "?x2"), atom("p2", "?x3")], (("?x1", "?x3"),))
    newtower = action("newtower", ("?x1", "?x2"), [atom("p2", "?x1"), atom("p3", "?x1", "?x2")],
                      [atom("p1", "?x1"), atom("p2", "?x2")], [atom("p3", "?x1", "?x2")])
    stack = action("stack", ("?x1", "?x2"),
                   [atom("p2", "?x1"), atom("p2", "?x2"), atom("p1", "?x1")],
                   [atom("p3", "?x1", "?x2")], [atom("p1", "?x1"), atom("p2", "?x2")],
                   (("?x1", "?x2"),))
    return Domain(name="blocks3", predicates=(Predicate(name="p1", arity=1),
                                              Predicate(name="p2", arity=1),
                                              Predicate(name="p3", arity=2)),
                  actions=(move, newtower, stack))


def test_fixed_model_valuations_ignore_predicate_numbering_and_are_fast():
    domain = _blocks3_domain()
    solver = ASPAbstractionSolver()
    for blocks in (3, 4):
        graph = read_graph(GRAPHS / f"blocks3ops_{blocks}.lp")
        start = time.perf_counter()
        found = solver.find_valuation(domain, LABELS, graph, max_objects=6)
        assert found is not None, f"the blocks model must explain {graph.name}"
        states, objects = found
        assert len(objects) == blocks
        assert verify_abstraction(graph, domain, objects, states).ok
        assert time.perf_counter() - start < 5


def test_refuting_a_wrong_model_on_a_larger_graph_is_fast():
    # with MOVE a copy of NEWTOWER the model cannot explain 4 blocks; every object
    # count up to 10 is refuted on small balls around node 0 (this took 16-27 s before)
    domain = _blocks3_domain()
    newtower = domain.actions[1]
    move = newtower.model_copy(update={"name": "move"})  # a copy of NEWTOWER
    wrong = domain.model_copy(update={"actions": (move, *domain.actions[1:])})
    graph = read_graph(GRAPHS / "blocks3ops_4.lp")
    start = time.perf_counter()
    assert ASPAbstractionSolver().find_valuation(wrong, LABELS, graph, max_objects=10) is None
    assert time.perf_counter() - start < 10


def test_per_label_arity_tier_grounds_less_and_finds_the_model():
    graph = read_graph(GRAPHS / "blocks3ops_3.lp")
    ids = {lab: k for k, lab in enumerate(LABELS, start=1)}
    facts = graph_facts(GraphFacts(graph, 1, None, (1, 3)), ids)
    split = GroundedProgram(bound_facts(LABELS, 3, 2, 3, (3, 2, 2)) + facts,
                            [encoding_path("strips.lp")], threads=1)
    out = split.solve(LABELS, 20.0, 0.5, "blocks")
    assert out.status == "sat"
    arities = [len(a.parameters) for a in out.model.domain.actions]
    assert arities[1] <= 2 and arities[2] <= 2
    states = {n: out.model.node_states[1].get(n, frozenset()) for n in graph.nodes}
    assert verify_abstraction(graph, out.model.domain, out.model.objects[1], states).ok
    with pytest.raises(AbstractionError, match="label_arities"):
        bound_facts(LABELS, 3, 2, 3, (3, 2))


def test_tiers_with_per_label_arities_are_ordered_and_ruled_out_like_uniform_ones():
    graph = read_graph(GRAPHS / "blocks3ops_3.lp")
    solver = ASPAbstractionSolver()
    skipped: list[str] = []
    configs = solver._configs(graph, AbstractionBounds(), skipped, labels=LABELS)
    cost = dict(configs)
    split, uniform = SearchConfig(3, 3, 3, (3, 2, 2)), SearchConfig(3, 3, 3)
    assert split in cost and uniform in cost
    assert cost[split] < cost[uniform]  # fewer groundings
    assert uniform.includes(split) and not split.includes(uniform)
    assert SearchConfig(3, 3, 2).includes(SearchConfig(3, 3, 2, ()))
    assert not SearchConfig(3, 3, 2).includes(split)
    # per-label tiers only split arity >= split_from_arity (3 by default)
    assert all(max(c.label_arities) >= solver.split_from_arity
               for c in cost if c.label_arities)
    assert "label_arities<=3,2,2" in str(split)
