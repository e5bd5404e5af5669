"""The state-space generator agrees with the learner-strips benchmark graphs."""

from __future__ import annotations

import itertools
from pathlib import Path

import networkx as nx
import pytest

from bop_core.errors import PlanningError
from bop_core.graph.io import read_graph
from bop_core.graph.model import TransitionGraph
from bop_core.planning.domains import load_task
from bop_core.planning.model import Action, Atom, Domain, Predicate
from bop_core.planning.state_space import (
    forklift_state_graph,
    ground_operators,
    reachable_state_graph,
    state_space,
)

# shared/ sits beside the repository checkout (in development and in CI)
GRAPHS = Path(__file__).resolve().parents[2] / "shared" / "graphs"
if not GRAPHS.is_dir():
    GRAPHS = Path("/work/shared/graphs")


def _digraph(graph: TransitionGraph, rename: dict[str, str] | None = None) -> nx.DiGraph:
    """One networkx edge per node pair, labelled with the set of (renamed) labels."""
    pairs: dict[tuple[int, int], set[str]] = {}
    for e in graph.edges:
        pairs.setdefault((e.source, e.target), set()).add((rename or {}).get(e.label, e.label))
    g = nx.DiGraph()
    g.add_nodes_from(graph.nodes)
    for (s, t), labels in pairs.items():
        g.add_edge(s, t, label=frozenset(labels))
    return g


def _isomorphic(ours: TransitionGraph, theirs: TransitionGraph) -> bool:
    rename = {label: label.lower() for label in theirs.labels}
    rename["single"] = "step"  # the grid benchmark's only label
    return nx.is_isomorphic(_digraph(ours), _digraph(theirs, rename),
                            edge_match=lambda a, b: a["label"] == b["label"])


CASES = [
    ("blocks3ops_2", "blocks3ops_2"),
    ("blocks3ops_3", "blocks3ops_3"),
    ("blocks3ops_4", "blocks3ops_4"),
    ("blocks4ops_2", "blocks4ops_2"),
    ("blocks4ops_3", "blocks4ops_3"),
    ("gripper_2", "gripper3ops_2x0"),
    ("gripper_3", "gripper3ops_3x0"),
    ("hanoi_3x2", "hanoi1op_3x2"),
    ("hanoi_3x3", "hanoi1op_3x3"),
    ("grid_3x4", "grid1ops_3x4"),
]


@pytest.mark.skipif(not GRAPHS.is_dir(), reason="benchmark graphs (shared/graphs) not present")
@pytest.mark.parametrize(("problem_name", "graph_file"), CASES)
def test_generated_graph_is_isomorphic_to_benchmark(problem_name, graph_file):
    domain, problem = load_task(problem_name)
    ours, states = state_space(domain, problem)
    theirs = read_graph(GRAPHS / f"{graph_file}.lp")
    assert len(ours.nodes) == len(theirs.nodes)
    assert len(ours.edges) == len(theirs.edges)
    assert _isomorphic(ours, theirs)
    assert len(set(states.values())) == len(states)


@pytest.mark.skipif(not GRAPHS.is_dir(), reason="benchmark graphs (shared/graphs) not present")
def test_a_wrong_domain_is_not_isomorphic():
    """Blocks without the 'move' action reach the same states but fewer transitions."""
    domain, problem = load_task("blocks3ops_3")
    crippled = domain.model_copy(update={"actions": domain.actions[:2]})
    ours, _ = state_space(crippled, problem)
    assert len(ours.nodes) == 13
    assert not _isomorphic(ours, read_graph(GRAPHS / "blocks3ops_3.lp"))


def test_forklift_graph_is_the_16_state_space_of_section_6_1_2():
    graph, states = forklift_state_graph()
    assert len(graph.nodes) == 16 and set(graph.nodes) == set(states)
    assert states[0] == frozenset({Atom("forklift_at", ("o3",)), Atom("free_location", ("o4",)),
                                   Atom("free_forklift"), Atom("at", ("o1", "o3")),
                                   Atom("at", ("o2", "o4"))})
    # Every state: the forklift at one location, the other free, each pallet on one of the
    # two locations or carried, at most one carried (and then the fork is not free).
    expected = set()
    for fork, p1, p2 in itertools.product(("o3", "o4"), ("o3", "o4", "up"), ("o3", "o4", "up")):
        if p1 == p2 == "up":
            continue
        other = "o4" if fork == "o3" else "o3"
        atoms = {Atom("forklift_at", (fork,)), Atom("free_location", (other,))}
        for pallet, where in (("o1", p1), ("o2", p2)):
            atoms.add(Atom("loaded_pallet", (pallet,)) if where == "up"
                      else Atom("at", (pallet, where)))
        if "up" not in (p1, p2):
            atoms.add(Atom("free_forklift"))
        expected.add(frozenset(atoms))
    assert set(states.values()) == expected
    moves = [e for e in graph.edges if e.label == "move"]
    assert len(moves) == 16 and {e.source for e in moves} == set(graph.nodes)
    for e in graph.edges:  # labels describe the change between the two valuations
        before, after = states[e.source], states[e.target]
        if e.label == "load":
            assert Atom("free_forklift") in before and Atom("free_forklift") not in after
        if e.label == "unload":
            assert Atom("free_forklift") in after and Atom("free_forklift") not in before


def test_edges_are_unique_per_source_label_target_and_self_loops_optional():
    # 'touch' changes nothing; 'swap' has two groundings that give the same successor.
    domain = Domain(name="d", predicates=(Predicate(name="on", arity=1),), actions=(
        Action(name="touch", parameters=("?x",), preconditions=(Atom("on", ("?x",)),)),
        Action(name="swap", parameters=("?x", "?y"), preconditions=(Atom("on", ("?x",)),),
               add_effects=(Atom("on", ("?y",)),), del_effects=(Atom("on", ("?x",)),),
               inequalities=(("?x", "?y"),)),
    ))
    init = {Atom("on", ("a",))}
    graph, states = reachable_state_graph(domain, ["a", "b"], init)
    assert graph.transitions() == {(0, "swap", 1), (1, "swap", 0)}
    assert graph.labels == ["swap"]
    graph, _ = reachable_state_graph(domain, ["a", "b", "c"], init, keep_self_loops=True)
    assert (0, "touch", 0) in graph.transitions()
    assert sum(1 for e in graph.edges if e.source == 0 and e.label == "swap") == 2


def test_state_bound_raises_planning_error():
    domain, problem = load_task("gripper_2")
    with pytest.raises(PlanningError, match="more than 10 reachable states"):
        state_space(domain, problem, max_states=10)


def test_grounding_drops_operators_that_need_false_static_atoms():
    domain, problem = load_task("gripper_2")
    all_ops = ground_operators(domain, problem.objects)
    pruned = ground_operators(domain, problem.objects, problem.init)
    assert len(pruned) < len(all_ops)
    # 2 rooms x 2 grippers x 2 balls picks and drops, 2 ordered room pairs for move
    assert len(pruned) == 8 + 8 + 2


@pytest.mark.parametrize("problem_name", ["gripper_2", "forklift_2p2l", "hanoi_3x2"])
def test_agrees_with_naive_search_over_domain_successors(problem_name):
    """Same states and transitions as a BFS over the unpruned Domain.successors."""
    domain, problem = load_task(problem_name)
    graph, states = state_space(domain, problem)
    seen, frontier, naive = {problem.init}, [problem.init], set()
    while frontier:
        state = frontier.pop()
        for ground, nxt in domain.successors(state, problem.objects):
            if nxt != state:
                naive.add((state, ground.name, nxt))
            if nxt not in seen:
                seen.add(nxt)
                frontier.append(nxt)
    assert set(states.values()) == seen
    assert {(states[s], label, states[t]) for s, label, t in graph.transitions()} == naive
