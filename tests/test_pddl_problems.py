"""Planning problems from pairs of graph nodes and from user-written atoms."""

from __future__ import annotations

import pytest

from bop_core.errors import PDDLError
from bop_core.planning.domains import load_domain
from bop_core.planning.model import Atom
from bop_core.planning.pddl_io import parse_problem, write_problem
from bop_core.planning.problems import problem_from_atoms, problem_from_nodes
from bop_core.planning.state_space import forklift_state_graph

OBJECTS = ("o1", "o2", "o3", "o4")


@pytest.fixture(scope="module")
def forklift():
    graph, states = forklift_state_graph()
    return load_domain("forklift"), graph, states


def test_problem_from_nodes_takes_every_atom_of_both_nodes(forklift):
    domain, graph, states = forklift
    loaded = next(n for n, s in states.items() if Atom("loaded_pallet", ("o2",)) in s)
    problem = problem_from_nodes(domain, OBJECTS, states, 0, loaded)
    assert problem.init == states[0]
    assert problem.goal == states[loaded]
    assert Atom("free_forklift") in problem.init  # 0-ary atoms are kept
    assert Atom("free_forklift") not in problem.goal
    assert problem.objects == OBJECTS and problem.domain_name == "forklift"
    assert parse_problem(write_problem(problem, domain), domain) == problem


def test_problem_from_nodes_zero_ary_goal_atom(forklift):
    domain, _, states = forklift
    free = next(n for n, s in states.items() if n != 0 and Atom("free_forklift") in s)
    assert Atom("free_forklift") in problem_from_nodes(domain, OBJECTS, states, 0, free).goal


def test_problem_from_nodes_unknown_node_lists_the_known_ones(forklift):
    domain, _, states = forklift
    with pytest.raises(PDDLError, match=r"goal node 99 has no valuation; nodes with one: \[0, 1"):
        problem_from_nodes(domain, OBJECTS, states, 0, 99)
    with pytest.raises(PDDLError, match="start node 42"):
        problem_from_nodes(domain, OBJECTS, states, 42, 0)


def test_problem_from_nodes_checks_valuations_against_the_domain(forklift):
    domain, _, states = forklift
    bad = dict(states)
    bad[3] = states[3] | {Atom("at", ("o1", "o9"))}
    with pytest.raises(PDDLError, match="goal node 3.*unknown object 'o9'"):
        problem_from_nodes(domain, OBJECTS, bad, 0, 3)


def test_problem_from_atoms_accepts_text_and_records_in_any_case(forklift):
    domain, _, states = forklift
    problem = problem_from_atoms(domain, OBJECTS, ["(forklift_at o3)", "(FREE_FORKLIFT)",
                                                   Atom("at", ("o1", "o4"))],
                                 ["(at O1 o3)"], name="swap task")
    assert problem.init == frozenset({Atom("forklift_at", ("o3",)), Atom("free_forklift"),
                                      Atom("at", ("o1", "o4"))})
    assert problem.goal == frozenset({Atom("at", ("o1", "o3"))})
    assert problem.name == "swap_task"


@pytest.mark.parametrize(("goal", "fragment"), [
    (["(lifted o1)"], "goal: unknown predicate 'lifted'"),
    (["(at o1)"], "has 1 argument(s), predicate 'at' takes 2"),
    (["(at o1 o7)"], "unknown object 'o7'"),
    (["at o1 o2"], "goal, item 0: not a ground atom"),
    (["(at ?x o2)"], "invalid name '?x'"),
])
def test_problem_from_atoms_reports_bad_atoms(forklift, goal, fragment):
    domain, _, _ = forklift
    with pytest.raises(PDDLError) as info:
        problem_from_atoms(domain, OBJECTS, ["(forklift_at o3)"], goal)
    assert fragment in str(info.value)


def test_problem_from_atoms_rejects_duplicate_objects(forklift):
    domain, _, _ = forklift
    with pytest.raises(PDDLError, match="duplicates"):
        problem_from_atoms(domain, ("o1", "o1"), [], [])
