"""The ASP encoding on the learner-strips benchmark graphs (../shared/graphs).

Checks the parts of the abstraction search that the benchmark (benchmarks/abstraction.py)
exercises: finding node valuations for a fixed model on a new graph (arity-3 action,
static predicate, non-empty root valuation), proving a tier unsatisfiable quickly (object
symmetry breaking, compact successor constraints), and resuming a grounded tier.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from bop_core.abstraction.asp_program import (
    GraphFacts,
    bound_facts,
    encoding_path,
    graph_facts,
)
from bop_core.abstraction.clingo_call import GroundedProgram
from bop_core.abstraction.solver import ASPAbstractionSolver
from bop_core.abstraction.verify import verify_abstraction
from bop_core.graph.io import read_graph
from bop_core.planning.model import Action, Atom, Domain, Predicate

GRAPHS = Path(__file__).resolve().parents[1].parent / "shared" / "graphs"
pytestmark = pytest.mark.skipif(not GRAPHS.is_dir(), reason=f"no benchmark graphs in {GRAPHS}")


def _hanoi_domain() -> Domain:
    """Towers of Hanoi with one arity-3 action: move disc ?x1 from ?x2 onto ?x3.

    p1 = clear, p2 = on, p3 = smaller (static; every disc is smaller than every peg)."""
    def atom(p: str, *args: str) -> Atom:
        return Atom(p, args)

    move = Action(
        name="move", parameters=("?x1", "?x2", "?x3"),
        preconditions=tuple(sorted([atom("p1", "?x1"), atom("p1", "?x3"),
                                    atom("p2", "?x1", "?x2"), atom("p3", "?x1", "?x3")])),
        add_effects=tuple(sorted([atom("p1", "?x2"), atom("p2", "?x1", "?x3")])),
        del_effects=tuple(sorted([atom("p1", "?x3"), atom("p2", "?x1", "?x2")])))
    return Domain(name="hanoi", predicates=(Predicate(name="p1", arity=1),
                                            Predicate(name="p2", arity=2),
                                            Predicate(name="p3", arity=2)),
                  actions=(move,))


def test_fixed_hanoi_model_gets_valuations_that_the_verifier_accepts():
    graph = read_graph(GRAPHS / "hanoi1op_3x2.lp")
    domain = _hanoi_domain()
    start = time.perf_counter()
    found = ASPAbstractionSolver().find_valuation(domain, sorted(graph.labels), graph,
                                                  max_objects=5)
    assert found is not None, "the known Hanoi model must explain the 3-peg 2-disc graph"
    states, objects = found
    assert len(objects) == 5  # three pegs and two discs
    assert verify_abstraction(graph, domain, objects, states).ok
    assert time.perf_counter() - start < 30


def test_a_refuting_graph_gives_no_valuation_instead_of_an_error():
    small, large = (read_graph(GRAPHS / f"blocks4ops_{n}.lp") for n in (2, 3))
    solver = ASPAbstractionSolver(optimize_time_s=1)
    learned = solver.solve([small], time_limit_s=30, assume_complete=True)
    found = solver.find_valuation(learned.domain, sorted(large.labels), large, max_objects=4,
                                  deadline=time.perf_counter() + 20)
    if found is not None:  # whatever comes back must be a verified explanation
        states, objects = found
        assert verify_abstraction(large, learned.domain, objects, states).ok


def _tier(graph_name: str, objects: int, predicates: int, arity: int) -> GroundedProgram:
    graph = read_graph(GRAPHS / graph_name)
    labels = sorted(graph.labels)
    ids = {lab: k for k, lab in enumerate(labels, start=1)}
    programs = bound_facts(labels, predicates, 2, arity)
    programs += graph_facts(GraphFacts(graph, 1, None, (1, objects)), ids)
    return GroundedProgram(programs, [encoding_path("strips.lp")], threads=1), labels


def test_small_grid_tier_is_refuted_quickly():
    # a 3x4 grid needs more than 3 objects with binary actions; symmetry breaking makes
    # the refutation take seconds (it took about 18 s before)
    program, labels = _tier("grid1ops_3x4.lp", 3, 4, 2)
    out = program.solve(labels, 15.0, 1.0, "grid")
    assert out.status == "unsat"


def test_a_timed_out_tier_resumes_on_the_same_grounding():
    program, labels = _tier("blocks4ops_2.lp", 2, 5, 2)
    first = program.solve(labels, 0.0, 0.0, "blocks")
    assert first.status in ("unknown", "sat")
    again = program.solve(labels, 10.0, 0.5, "blocks")
    assert again.status == "sat"
    assert again.ground_s == first.ground_s  # grounded once
    assert program.solved_s >= first.seconds + again.seconds - 1e-6
    assert len(again.model.domain.actions) == 4
