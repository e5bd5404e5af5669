"""Round 9 of the abstraction search on the learner-strips graphs (../shared/graphs).

- :class:`~bop_core.abstraction.cegar.CegarProgram` searches a tier by proposing schemas on
  a ball of the leading graph and checking them on the whole graph under assumptions;
  the checker's unsatisfiable cores become nogoods of the proposer.
- ``strips.lp``'s parameter symmetry breaking (the ``param_symmetry`` fact) keeps, of the
  parameter orders of a model, exactly those whose keys do not increase.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import clingo
import pytest

from bop_core.abstraction.asp_program import (
    GraphFacts,
    bound_facts,
    encoding_path,
    graph_facts,
)
from bop_core.abstraction.cegar import CegarProgram
from bop_core.abstraction.solver import ASPAbstractionSolver, SearchConfig
from bop_core.abstraction.types import AbstractionBounds
from bop_core.abstraction.verify import verify_abstraction
from bop_core.graph.io import read_graph

GRAPHS = Path(__file__).resolve().parents[1].parent / "shared" / "graphs"
needs_graphs = pytest.mark.skipif(not GRAPHS.is_dir(), reason=f"no benchmark graphs in {GRAPHS}")


def _cegar_tier(graph, config: SearchConfig) -> CegarProgram:
    labels = sorted(graph.labels)
    ids = {lab: k for k, lab in enumerate(labels, start=1)}
    solver = ASPAbstractionSolver(threads=1)
    solver._balls = {}
    checker = bound_facts(labels, config.predicates, config.predicate_arity(2),
                          config.action_arity, config.label_arities)
    checker += graph_facts(GraphFacts(graph, 1, None, (1, config.objects)), ids)
    proposer = solver._proposer_programs(config, graph, labels, AbstractionBounds(), ids)
    return CegarProgram(proposer, checker, threads=1)


@needs_graphs
def test_cegar_tier_model_regenerates_the_graph():
    # blocks3ops_3's tier with a 3-parameter MOVE: the model the checker completes is a
    # model of the whole graph (the verifier regenerates it from the decoded valuations)
    graph = read_graph(GRAPHS / "blocks3ops_3.lp")
    labels = sorted(graph.labels)
    program = _cegar_tier(graph, SearchConfig(3, 3, 3, (3, 2, 2)))
    out = program.solve(labels, 60.0, 0.0, "blocks")
    assert out.status == "sat"
    assert program.refutations > 0  # the ball alone proposed schemas the graph refutes
    states = {n: out.model.node_states[1].get(n, frozenset()) for n in graph.nodes}
    result = verify_abstraction(graph, out.model.domain, out.model.objects[1], states)
    assert result.ok, result.reason


@needs_graphs
def test_cegar_refutes_a_tier_the_graph_rules_out():
    # hanoi1op_3x2 has no model with 4 objects, one predicate and arity 3: the proposer
    # runs out of schemas once the cores exclude them (an empty core would say the same)
    graph = read_graph(GRAPHS / "hanoi1op_3x2.lp")
    program = _cegar_tier(graph, SearchConfig(4, 1, 3))
    out = program.solve(["MOVE"], 60.0, 0.0, "hanoi")
    assert out.status == "unsat"
    # a call that runs out of time says so and can be resumed
    slow = _cegar_tier(graph, SearchConfig(4, 1, 3))
    first = slow.solve(["MOVE"], 0.0, 0.0, "hanoi")
    assert first.status == "unknown"
    assert slow.solve(["MOVE"], 60.0, 0.0, "hanoi").status == "unsat"


# hanoi's move(disc, from, to) (KR 2021): p1 clear/1, p2 on/2, p3 smaller/2 (static)
_HANOI = {
    "pre": [(1, 1, 0), (1, 3, 0), (2, 1, 2), (3, 1, 3)],
    "add": [(2, 1, 3), (1, 2, 0)],
    "del": [(2, 1, 2), (1, 3, 0)],
}
_WEIGHTS = {("pre", 1, 1): 1, ("pre", 2, 1): 3, ("pre", 2, 2): 9,
            ("add", 1, 1): 27, ("add", 2, 1): 81, ("add", 2, 2): 243,
            ("del", 1, 1): 729, ("del", 2, 1): 2187, ("del", 2, 2): 6561}
_ARITY = {1: 1, 2: 2, 3: 2}


def _permuted(perm: tuple[int, ...], swap: bool) -> dict[str, list[tuple[int, int, int]]]:
    """The hanoi schema with parameter X renamed perm[X-1]; ``swap``: p2 and p3 trade
    slots (both binary: the predicate symmetry may ask for either numbering)."""
    rename = {0: 0, **{x: perm[x - 1] for x in (1, 2, 3)}}
    slot = {1: 1, 2: 3, 3: 2} if swap else {1: 1, 2: 2, 3: 3}
    return {kind: [(slot[p], rename[x], rename[y]) for p, x, y in atoms]
            for kind, atoms in _HANOI.items()}


def _keys_descend(schema) -> bool:
    key = {1: 0, 2: 0, 3: 0}
    for kind, atoms in schema.items():
        for p, x, y in atoms:
            key[x] += _WEIGHTS[(kind, _ARITY[p], 1)]
            if y:
                key[y] += _WEIGHTS[(kind, 2, 2)]
    return key[1] >= key[2] >= key[3]


def _pinned_model_exists(graph, schema, symmetry: bool) -> bool:
    """Whether strips.lp has a model of ``graph`` with exactly ``schema`` (5 objects, 3
    predicates, all parameters distinct), with or without parameter symmetry breaking."""
    labels = ["MOVE"]
    facts = bound_facts(labels, 3, 2, 3) + graph_facts(GraphFacts(graph, 1, None, (5, 5)),
                                                       {"MOVE": 1})
    facts += ["pred(1..3).", "parity(1,1).", "parity(2,2).", "parity(3,2).", "aarity(1,3).",
              "gneq(1,1,2). gneq(1,1,3). gneq(1,2,3).",
              ":- neq(L,X,Y), not gneq(L,X,Y).", ":- gneq(L,X,Y), not neq(L,X,Y)."]
    for kind, atoms in schema.items():
        facts += [f"g{kind}(1,{p},{x},{y})." for p, x, y in atoms]
        facts += [f":- {kind}(L,P,X,Y), not g{kind}(L,P,X,Y).",
                  f":- g{kind}(L,P,X,Y), not {kind}(L,P,X,Y)."]
        facts.append(f"#defined g{kind}/4.")
    if symmetry:
        facts.append("param_symmetry.")
    ctl = clingo.Control(["--opt-mode=ignore"])
    ctl.load(encoding_path("strips.lp"))
    ctl.add("base", [], "\n".join(facts))
    ctl.ground([("base", [])])
    return bool(ctl.solve().satisfiable)


@needs_graphs
def test_parameter_symmetry_keeps_exactly_the_descending_orders():
    graph = read_graph(GRAPHS / "hanoi1op_3x2.lp")
    kept, descending = set(), set()
    for perm in itertools.permutations((1, 2, 3)):
        schemas = [_permuted(perm, swap) for swap in (False, True)]
        # every parameter order is a model without symmetry breaking ...
        assert any(_pinned_model_exists(graph, s, False) for s in schemas), perm
        if any(_pinned_model_exists(graph, s, True) for s in schemas):
            kept.add(perm)
        if _keys_descend(schemas[0]):
            descending.add(perm)
    # ... and with it exactly those whose parameter keys do not increase (at least one)
    assert kept == descending
    assert kept
