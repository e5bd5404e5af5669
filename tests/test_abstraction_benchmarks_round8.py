"""Round 8 of the abstraction search on the learner-strips graphs (../shared/graphs).

Verification on a larger graph: once the smaller balls around node 0 leave an object
count unrefuted and the whole graph refutes it, one fixed-model solve on the whole graph
refutes every larger count that fits (the objects are a prefix ``1..n``).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bop_core.abstraction.solver import ASPAbstractionSolver
from bop_core.abstraction.verify import verify_abstraction
from bop_core.graph.io import read_graph
from bop_core.planning.model import Action, Atom, Domain, Predicate

GRAPHS = Path(__file__).resolve().parents[1].parent / "shared" / "graphs"
needs_graphs = pytest.mark.skipif(not GRAPHS.is_dir(), reason=f"no benchmark graphs in {GRAPHS}")


def _hanoi_per_state_domain():
    """The model a 9-node hanoi1op_3x2 admits with one object per state: an object is
    the current state (p1) and a static p2 lists the moves between states."""
    move = Action(name="move", parameters=("?x1", "?x2"),
                  preconditions=(Atom("p1", ("?x2",)), Atom("p2", ("?x2", "?x1"))),
                  add_effects=(Atom("p1", ("?x1",)),), del_effects=(Atom("p1", ("?x2",)),))
    return Domain(name="hanoi", predicates=(Predicate(name="p1", arity=1),
                                            Predicate(name="p2", arity=2)), actions=(move,))


@needs_graphs
def test_one_whole_graph_solve_refutes_a_range_of_object_counts():
    domain = _hanoi_per_state_domain()
    solver = ASPAbstractionSolver(threads=1)
    small, large = (read_graph(GRAPHS / f"hanoi1op_3x{d}.lp") for d in (2, 3))
    # 27 states need 27 objects: no count from 1 to 12 explains hanoi1op_3x3 ...
    assert solver._no_valuation_between(domain, ["MOVE"], large, 1, 12, None)
    # ... while 9 objects explain hanoi1op_3x2, so the range 1..12 is not refuted there
    assert not solver._no_valuation_between(domain, ["MOVE"], small, 1, 12, None)
    # but fewer than 9 objects do not (the range's lower end counts too: 9..12 holds one)
    assert solver._no_valuation_between(domain, ["MOVE"], small, 1, 8, None)
    assert not solver._no_valuation_between(domain, ["MOVE"], small, 9, 12, None)
    # find_valuation uses it: the model is refuted on the larger graph, found on the smaller
    assert solver.find_valuation(domain, ["MOVE"], large, max_objects=8) is None
    found = solver.find_valuation(domain, ["MOVE"], small, max_objects=14)
    assert found is not None and len(found[1]) == 9
    states, objects = found
    assert verify_abstraction(small, domain, objects, states).ok


@needs_graphs
def test_find_valuation_skips_the_counts_a_range_solve_refuted(monkeypatch):
    # once the whole graph refuted a count n and the range solve refutes n+1..fit, no
    # per-count solve runs for those (the per-count solves are the costly part); once
    solver = ASPAbstractionSolver(threads=1)
    counts: list[int] = []
    ranges: list[tuple[int, int]] = []

    def refute(self, domain, labels, graph, fewest, most, deadline):
        ranges.append((fewest, most))
        return True

    original = ASPAbstractionSolver._cegar_root

    def record(self, programs, labels, graph, domain, n, max_candidates, deadline):
        counts.append(n)
        return original(self, programs, labels, graph, domain, n, max_candidates, deadline)

    monkeypatch.setattr(ASPAbstractionSolver, "_no_valuation_between", refute)
    monkeypatch.setattr(ASPAbstractionSolver, "_cegar_root", record)
    graph = read_graph(GRAPHS / "hanoi1op_3x2.lp")
    assert solver.find_valuation(_hanoi_per_state_domain(), ["MOVE"], graph,
                                 max_objects=12) is None
    assert len(ranges) == 1
    fewest, most = ranges[0]
    assert counts and all(n < fewest or n > most for n in counts)
    assert fewest - 1 in counts  # the count the whole graph refuted on its own
