"""Valuations for a hand-written domain: ``find_valuation`` with a domain whose predicates
have their own names and come in any order of arity (the shipped gripper domain lists a
unary predicate after a binary one), checked by regenerating the graph from it."""

from __future__ import annotations

import pytest

from bop_core.abstraction.asp_program import predicate_slots
from bop_core.abstraction.solver import ASPAbstractionSolver
from bop_core.abstraction.verify import verify_abstraction
from bop_core.planning.domains import load_task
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
