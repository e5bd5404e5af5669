"""The ASP abstraction solver, checked by regenerating the graphs from what it learns.

The paper's forklift domain (2 pallets, 2 locations; paper 6.1.2) is the main case: its
full state graph comes from the shipped PDDL, the learned model must be accepted by the
independent verifier and be no larger than the paper's "Full Domain Graph" model; and the
paper's two partial graphs must still give executable domains.
"""

from __future__ import annotations

import json

import pytest

from bop_core.abstraction.solver import ASPAbstractionSolver, ball_subgraph, simplify_domain
from bop_core.abstraction.types import AbstractionBounds
from bop_core.abstraction.verify import verify_abstraction
from bop_core.cli import main
from bop_core.errors import AbstractionError
from bop_core.graph.model import TransitionGraph
from bop_core.planning.domains import load_task
from bop_core.planning.model import Atom
from bop_core.planning.state_space import forklift_state_graph


def _without(graph: TransitionGraph, nodes: set[int], edges: set[tuple[int, int]]
             ) -> TransitionGraph:
    """A copy of ``graph`` missing ``nodes`` (and their edges) and the listed edges."""
    out = TransitionGraph(name=f"{graph.name}-partial", labels=list(graph.labels))
    for n in sorted(graph.nodes):
        if n not in nodes:
            out.add_node(n)
    for e in graph.edges:
        if e.source in nodes or e.target in nodes or (e.source, e.target) in edges:
            continue
        out.add_edge(e.source, e.label, e.target)
    return out


@pytest.fixture(scope="module")
def forklift():
    graph, truth = forklift_state_graph()
    result = ASPAbstractionSolver().solve([graph], time_limit_s=300, assume_complete=True)
    return graph, truth, result


def test_forklift_model_is_verified_and_no_larger_than_the_papers(forklift):
    graph, _, result = forklift
    objects = result.stats["graph_objects"][graph.name]
    verdict = verify_abstraction(graph, result.domain, objects, result.node_states[graph.name])
    assert verdict.ok, verdict.reason
    assert verdict.reachable_states == len(graph.nodes) == 16
    assert len(result.domain.actions) == 3
    assert all(len(a.parameters) <= 2 for a in result.domain.actions)
    assert len(result.domain.predicates) <= 5
    # every node gets its own valuation
    states = result.node_states[graph.name]
    assert len(set(states.values())) == len(graph.nodes)


def test_simplification_drops_a_redundant_precondition_and_keeps_the_model_exact():
    graph, truth = forklift_state_graph()
    domain, task = load_task("forklift_2p2l")
    locations = sorted({a.args[0] for a in task.init if a.predicate == "free_location"}
                       | {a.args[0] for a in task.init if a.predicate == "forklift_at"})
    tagged = {n: s | {Atom("location", (loc,)) for loc in locations} for n, s in truth.items()}
    move = next(a for a in domain.actions if len(a.parameters) == 2 and
                any(p.predicate == "free_location" for p in a.preconditions))
    target = next(p.args[0] for p in move.preconditions if p.predicate == "free_location")
    padded = move.model_copy(update={"preconditions": (*move.preconditions,
                                                       Atom("location", (target,)))})
    from bop_core.planning.model import Predicate

    padded_domain = domain.model_copy(update={
        "predicates": (*domain.predicates, Predicate(name="location", arity=1)),
        "actions": tuple(padded if a is move else a for a in domain.actions)})
    objects = {graph.name: list(task.objects)}
    states = {graph.name: tagged}
    assert verify_abstraction(graph, padded_domain, task.objects, tagged).ok
    simplified = simplify_domain(padded_domain, [graph], states, objects, partial=False)
    assert verify_abstraction(graph, simplified, task.objects, tagged).ok
    new_move = simplified.action(move.name)
    assert Atom("location", (target,)) not in new_move.preconditions
    # preconditions that matter survive
    assert len(new_move.preconditions) == len(move.preconditions)


@pytest.mark.parametrize("missing_nodes, extra_edges", [
    ({8}, set()),            # one node and its two edges
    ({8, 4}, set()),         # two nodes and their six edges
])
def test_partial_forklift_graphs_give_executable_domains(missing_nodes, extra_edges):
    full, _ = forklift_state_graph()
    graph = _without(full, missing_nodes, extra_edges)
    removed = len(full.edges) - len(graph.edges)
    assert removed == (2 if len(missing_nodes) == 1 else 6)
    result = ASPAbstractionSolver().solve([graph], time_limit_s=240, assume_complete=False)
    assert result.stats["complete"] is False
    objects = result.stats["graph_objects"][graph.name]
    states = result.node_states[graph.name]
    # every observed edge is an applicable grounding leading exactly to its target
    verdict = verify_abstraction(graph, result.domain, objects, states, partial=True)
    assert verdict.ok, verdict.reason
    assert set(states) == set(graph.nodes)


def test_ball_subgraph_marks_only_interior_nodes_complete():
    graph, _ = forklift_state_graph()
    sub, complete = ball_subgraph(graph, 1)
    assert 0 in complete
    assert set(sub.nodes) == {0} | {e.target for e in graph.edges if e.source == 0} | \
        {e.source for e in graph.edges if e.target == 0}
    for n in complete:
        assert all(e.target in sub.nodes for e in graph.edges if e.source == n)
    assert complete != set(sub.nodes)


def test_no_model_names_the_bounds_tried(tmp_path):
    graph, _ = forklift_state_graph()
    solver = ASPAbstractionSolver(call_time_s=2, optimize_time_s=1)
    with pytest.raises(AbstractionError) as info:
        solver.solve([graph], AbstractionBounds(num_objects=1, max_predicates=1),
                     time_limit_s=30, assume_complete=True)
    assert info.value.tried, "the error must list the bounds tried"
    assert "objects<=1" in str(info.value)


def test_self_loops_are_rejected_naming_the_edge():
    graph = TransitionGraph(name="loopy")
    graph.add_node(0)
    graph.add_node(1)
    graph.add_edge(0, "push", 1)
    graph.add_edge(1, "push", 1)
    with pytest.raises(AbstractionError, match="self-loops") as info:
        ASPAbstractionSolver().solve([graph], time_limit_s=5)
    assert (1, "push", 1) in info.value.conflicts


def test_cli_abstract_writes_the_output_contract(tmp_path):
    from bop_core.graph.io import write_graph

    graph, _ = forklift_state_graph()
    path = tmp_path / "forklift.lp"
    write_graph(graph, path)
    out = tmp_path / "run"
    status = main(["abstract", str(path), "--out", str(out), "--verify", "--quiet"])
    assert status == 0
    assert (out / "domain.pddl").read_text().startswith("(define (domain")
    states = json.loads((out / "node_states.json").read_text())
    assert set(states["nodes"]) == {str(n) for n in graph.nodes}
    assert all(a.startswith("(") for atoms in states["nodes"].values() for a in atoms)
    report = (out / "report.md").read_text()
    assert "Bounds tried" in report and "verified" in report
    # the written artifacts plan: bop plan RUN --from 0 --to 15
    assert main(["plan", str(out), "--from", "0", "--to", "15"]) == 0
    assert (out / "plan.txt").exists()


def test_cli_abstract_exit_status_1_without_a_model(tmp_path):
    from bop_core.graph.io import write_graph

    graph, _ = forklift_state_graph()
    path = tmp_path / "forklift.lp"
    write_graph(graph, path)
    out = tmp_path / "run"
    status = main(["abstract", str(path), "--out", str(out), "--objects", "1",
                   "--max-predicates", "1", "--complete", "--time-limit", "20", "--quiet"])
    assert status == 1
    assert "No model found" in (out / "report.md").read_text()
    assert not (out / "domain.pddl").exists()
