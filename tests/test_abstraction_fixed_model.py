"""Hand-written domains and explicit bounds.

``find_valuation`` with a domain whose predicates have their own names and come in any
order of arity (the shipped gripper domain lists a unary predicate after a binary one),
checked by regenerating the graph from it; and an explicit action arity bound searched
even where it exceeds the number of objects (one object in several roles)."""

from __future__ import annotations

import pytest

from bop_core.abstraction.asp_program import predicate_slots
from bop_core.abstraction.solver import ASPAbstractionSolver
from bop_core.abstraction.types import AbstractionBounds
from bop_core.abstraction.verify import verify_abstraction
from bop_core.planning.domains import load_task
from bop_core.planning.pddl_io import parse_problem
from bop_core.planning.state_space import state_space


def test_predicate_slots_follow_arity_and_keep_the_listed_order_within_one_arity():
    domain, _ = load_task("gripper_2")
    slots = predicate_slots(domain)
    by_slot = sorted(domain.predicates, key=lambda p: slots[p.name])
    assert [p.arity for p in by_slot] == sorted(p.arity for p in domain.predicates)
    unary = [p.name for p in domain.predicates if p.arity == 1]
    assert [p.name for p in by_slot if p.arity == 1] == unary


@pytest.mark.parametrize("task", ["gripper_2", "hanoi_3x2"])
def test_a_named_domain_gets_valuations_that_regenerate_its_own_state_space(task):
    domain, problem = load_task(task)
    graph, _ = state_space(domain, problem)
    labels = sorted({e.label for e in graph.edges})
    found = ASPAbstractionSolver(threads=1).find_valuation(domain, labels, graph,
                                                           max_objects=6)
    assert found is not None
    states, objects = found
    used = {atom.predicate for state in states.values() for atom in state}
    assert used <= {p.name for p in domain.predicates}
    assert "at-robby" in used or "on" in used  # the domain's own names, not p1..pk
    verdict = verify_abstraction(graph, domain, objects, {0: states[0]})
    assert verdict.ok, verdict


def _one_ball_gripper():
    """Gripper with one ball: 8 states, and a 2-object model in which an object is a room,
    a ball and a gripper at once (PICK and DROP then repeat an object)."""
    domain, _ = load_task("gripper_2")
    problem = parse_problem(
        "(define (problem gripper_1) (:domain gripper) (:objects rooma roomb left right ball1)"
        " (:init (room rooma) (room roomb) (gripper left) (gripper right) (ball ball1)"
        "        (at-robby rooma) (free left) (free right) (at ball1 rooma))"
        " (:goal (at ball1 roomb)))", domain)
    graph, _ = state_space(domain, problem)
    return graph


def test_an_explicit_action_arity_bound_is_searched_above_the_object_count():
    graph = _one_ball_gripper()
    solver = ASPAbstractionSolver(threads=1)
    pinned = AbstractionBounds(num_objects=2, max_predicates=4, max_action_arity=3)
    arities = {c.action_arity for c, _ in solver._configs(graph, pinned, [])}
    assert arities == {1, 2, 3}
    # without the bound, more parameters than objects are left out
    free = AbstractionBounds(num_objects=2, max_predicates=4)
    assert {c.action_arity for c, _ in solver._configs(graph, free, [])} == {1, 2}
    learned = solver.solve([graph], pinned, time_limit_s=60, assume_complete=True)
    assert max(len(a.parameters) for a in learned.domain.actions) == 3
    assert len(learned.objects) == 2
    verdict = verify_abstraction(graph, learned.domain, learned.objects,
                                 {0: learned.node_states[graph.name][0]})
    assert verdict.ok, verdict
