"""``ASPAbstractionSolver(effective_adds=True)``: only models whose ground add effects are
false before every observed transition (``strips.lp``).

The graph below has a model with three nullary predicates in which label A adds an atom
that is already true (node 0 = {p, r} and node 2 = {q, r} both reach node 1 = {p, q} by
A: pre r, del r, add p and q). With nullary predicates no model without such an add
exists: A's adds would be false in nodes 0 and 2 and its deletes true in both, so both
would have the same valuation. The option must turn the first answer into the second.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from bop_core.abstraction.solver import ASPAbstractionSolver
from bop_core.abstraction.types import AbstractionBounds
from bop_core.abstraction.verify import verify_abstraction
from bop_core.cli import cli
from bop_core.errors import AbstractionError
from bop_core.graph.io import read_graph, write_graph_json
from bop_core.graph.model import TransitionGraph

NULLARY = AbstractionBounds(num_objects=1, max_predicates=3, max_predicate_arity=0,
                            max_action_arity=0)


def _two_ways_into_one() -> TransitionGraph:
    graph = TransitionGraph(name="two_ways", labels=["A", "B", "C"])
    for node in range(3):
        graph.add_node(node)
    for source, label, target in [(0, "A", 1), (2, "A", 1), (1, "B", 0), (1, "C", 2)]:
        graph.add_edge(source, label, target)
    return graph


def _redundant_adds(abstraction, graph: TransitionGraph) -> list[tuple[int, str]]:
    """(source node, atom) of every A edge whose add effect already holds in the source."""
    states = abstraction.node_states[graph.name]
    action = next(a for a in abstraction.domain.actions if a.name == "a")
    return [(e.source, str(atom)) for e in graph.edges if e.label == "A"
            for atom in action.add_effects if atom in states[e.source]]


def test_without_the_option_the_only_models_have_redundant_adds():
    graph = _two_ways_into_one()
    found = ASPAbstractionSolver(threads=1).solve([graph], NULLARY, time_limit_s=60,
                                                  assume_complete=True)
    states = found.node_states[graph.name]
    assert verify_abstraction(graph, found.domain, found.objects, states).ok
    assert _redundant_adds(found, graph)


def test_effective_adds_leaves_out_models_with_a_redundant_add():
    graph = _two_ways_into_one()
    solver = ASPAbstractionSolver(threads=1, effective_adds=True)
    with pytest.raises(AbstractionError, match="no STRIPS model"):
        solver.solve([graph], NULLARY, time_limit_s=60, assume_complete=True)


def test_bop_abstract_passes_effective_adds_to_the_solver(tmp_path):
    path = tmp_path / "two_ways.json"
    write_graph_json(_two_ways_into_one(), path)
    args = ["abstract", str(path), "--objects", "1", "--max-predicates", "3",
            "--max-predicate-arity", "0", "--max-action-arity", "0", "--complete", "--quiet"]
    runner = CliRunner()
    plain = runner.invoke(cli, [*args, "--out", str(tmp_path / "plain")])
    assert plain.exit_code == 0, plain.output
    assert (tmp_path / "plain" / "domain.pddl").exists()
    effective = runner.invoke(cli, [*args, "--effective-adds", "--out", str(tmp_path / "eff")])
    assert effective.exit_code != 0
    assert "no STRIPS model" in (tmp_path / "eff" / "report.md").read_text()


@pytest.mark.parametrize("effective_adds", [False, True])
def test_a_search_out_of_time_suggests_effective_adds_when_it_is_off(effective_adds):
    shared = Path(__file__).resolve().parents[2] / "shared" / "graphs" / "hanoi1op_3x2.lp"
    if not shared.exists():
        pytest.skip("../shared/graphs is not beside the repository")
    solver = ASPAbstractionSolver(threads=1, call_time_s=0.5, optimize_time_s=0.5,
                                  effective_adds=effective_adds)
    with pytest.raises(AbstractionError) as raised:
        solver.solve([read_graph(shared)], time_limit_s=2, assume_complete=True)
    assert "time limit" in str(raised.value)
    assert ("--effective-adds" in str(raised.value)) is not effective_adds
