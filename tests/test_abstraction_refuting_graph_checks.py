"""Checking a tier's schemas on the graphs that refuted earlier models.

With ``ASPAbstractionSolver(check_refuting_graphs=True)``, a larger graph that refutes a
model does not join the learning set as a ball: every later tier proposes schemas on a
ball of the leading graph, checks them on the learning graphs (cores as nogoods) and then
on all of each refuting graph (``find_valuation``; a refuted schema is excluded whole).
The graphs are grid walks generated from ``bop_core/planning/domains/grid.pddl``.
"""

from __future__ import annotations

from pathlib import Path

from bop_core.abstraction.asp_program import GraphFacts, bound_facts, graph_facts
from bop_core.abstraction.cegar import CegarProgram
from bop_core.abstraction.solver import ASPAbstractionSolver
from bop_core.abstraction.verify import verify_abstraction
from bop_core.planning.model import Atom
from bop_core.planning.pddl_io import read_domain
from bop_core.planning.state_space import reachable_state_graph

GRID = Path(__file__).resolve().parents[1] / "bop_core" / "planning" / "domains" / "grid.pddl"


def _grid_walk(rows: int, cols: int, name: str):
    """The state graph of an agent walking a ``rows`` x ``cols`` grid from cell 1-1."""
    cells = [f"c{i}-{j}" for i in range(1, rows + 1) for j in range(1, cols + 1)]
    init = [Atom("agent-at", ("c1-1",))]
    for i in range(1, rows + 1):
        for j in range(1, cols + 1):
            for di, dj in ((0, 1), (1, 0), (0, -1), (-1, 0)):
                if 1 <= i + di <= rows and 1 <= j + dj <= cols:
                    init.append(Atom("adjacent", (f"c{i}-{j}", f"c{i + di}-{j + dj}")))
    graph, _ = reachable_state_graph(read_domain(GRID), cells, init, name=name)
    return graph


def test_a_refuting_graph_is_checked_instead_of_learned_from():
    # the 2-cell walk's model does not explain the 3-cell walk; the model found next is
    # learned on the 2-cell walk alone and regenerates both
    small, large = _grid_walk(1, 2, "walk2"), _grid_walk(1, 3, "walk3")
    out = ASPAbstractionSolver(threads=1, check_refuting_graphs=True).solve(
        [small], verify_graphs=[large], time_limit_s=60, assume_complete=True)
    assert out.stats["learned_on"] == ["walk2"]
    assert any("refuted by walk3; from now on" in line for line in out.stats["tried"])
    for graph in (small, large):
        objects = out.stats["graph_objects"][graph.name]
        result = verify_abstraction(graph, out.domain, objects, out.node_states[graph.name])
        assert result.ok, (graph.name, result.reason)
    # the default learns from a ball of the refuting graph instead
    ball = ASPAbstractionSolver(threads=1).solve(
        [small], verify_graphs=[large], time_limit_s=60, assume_complete=True)
    assert ball.stats["learned_on"] == ["walk2", "walk3[r=1]"]


def test_a_schema_the_final_check_refutes_is_not_proposed_again():
    # a final check that refutes every model: each refutation excludes one whole schema,
    # so the tier ends unsatisfiable, having seen each schema once
    graph = _grid_walk(1, 3, "walk3")
    labels = sorted(graph.labels)
    facts = bound_facts(labels, 2, 2, 2) + graph_facts(GraphFacts(graph, 1, None, (1, 3)),
                                                       {labels[0]: 1})
    seen: list[str] = []

    def refute(model, deadline):
        seen.append(str((model.domain.predicates, model.domain.actions)))
        return False

    program = CegarProgram(facts, facts, threads=1, final_check=refute)
    out = program.solve(labels, 60.0, 0.0, "grid")
    assert out.status == "unsat"
    # (the checker is the proposer's program, so it accepts every proposal itself)
    assert seen and len(seen) == len(set(seen)) == program.refutations
    # accepting instead gives the first schema as the tier's model
    accept = CegarProgram(facts, facts, threads=1, final_check=lambda model, deadline: True)
    first = accept.solve(labels, 60.0, 0.0, "grid")
    domain = first.model.domain
    assert first.status == "sat" and str((domain.predicates, domain.actions)) == seen[0]
