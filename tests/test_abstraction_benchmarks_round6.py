"""Round 6 of the abstraction search: an object cap and floor defer unlikely tiers.

While a larger graph waits for verification, a tier with as many objects as the leading
graph has states could name every state by an object (hanoi1op_3x2: 9 objects and a
static adjacency explain the 9 states and no larger instance); after a refutation, tiers
with more objects than the refuted optimum come later (blocks3ops: the right tier has the
refuted model's 3 objects). Deferred tiers keep their place among themselves and still
come, budget_growth ** defer_passes later in cost. When a whole refuting graph leads, its
tiers with no more objects than the model refuted on the smaller instance are deferred
(a larger instance has more entities; blocks4ops_3's 2-object tiers are hard to refute).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bop_core.abstraction.solver import ASPAbstractionSolver, SearchConfig
from bop_core.abstraction.types import AbstractionBounds
from bop_core.errors import AbstractionError
from bop_core.graph.io import read_graph

GRAPHS = Path(__file__).resolve().parents[1].parent / "shared" / "graphs"
pytestmark = pytest.mark.skipif(not GRAPHS.is_dir(), reason=f"no benchmark graphs in {GRAPHS}")


def _rank(solver: ASPAbstractionSolver, graph, cap: int | None) -> list[SearchConfig]:
    labels = sorted({e.label for e in graph.edges})
    return [c for c, _ in solver._configs(graph, AbstractionBounds(), [], labels=labels,
                                          object_cap=cap)]


def test_object_cap_follows_pending_graphs_and_refuted_models():
    small, large = (read_graph(GRAPHS / f"hanoi1op_{s}.lp") for s in ("3x2", "3x3"))
    solver = ASPAbstractionSolver()
    assert solver._object_cap(small) is None  # nothing to generalise to
    solver._pending = [large]
    assert solver._object_cap(small) == len(small.nodes) - 1
    assert solver._object_cap(large) is None  # the larger graph itself leads: no cap
    solver._refuted_objects = {small.name: 4}
    assert solver._object_cap(small) == 4
    solver._pending = []
    assert solver._object_cap(small) == 4


def test_tiers_above_the_cap_come_after_the_generalising_ones():
    graph = read_graph(GRAPHS / "hanoi1op_3x2.lp")
    solver = ASPAbstractionSolver()
    one_per_state, standard = SearchConfig(9, 2, 2), SearchConfig(5, 3, 3)
    plain = _rank(solver, graph, None)
    capped = _rank(solver, graph, len(graph.nodes) - 1)
    assert sorted(map(str, plain)) == sorted(map(str, capped))  # deferred, not dropped
    assert plain.index(one_per_state) < plain.index(standard)
    assert capped.index(one_per_state) > capped.index(standard)
    # below the cap the order is unchanged
    below = [c for c in capped if c.objects <= len(graph.nodes) - 1]
    assert below == [c for c in plain if c.objects <= len(graph.nodes) - 1]
    # the deferral factor is budget_growth ** defer_passes
    eager = ASPAbstractionSolver(defer_passes=0)
    assert _rank(eager, graph, len(graph.nodes) - 1) == plain


def test_refuted_model_records_its_objects_and_caps_the_next_search():
    small, large = (read_graph(GRAPHS / f"blocks4ops_{n}.lp") for n in (2, 3))
    solver = ASPAbstractionSolver(call_time_s=0.5, optimize_time_s=0.2)
    progress: list[str] = []
    # the conflict diagnosis (a large solve on blocks4ops_3) is not under test here
    solver._no_model_error = lambda *args: AbstractionError("no model (diagnosis skipped)")
    # the balls of blocks4ops_3 (with their boundary out-degrees) refute the 2-object
    # models one by one before the whole graph leads; whether the right model then comes
    # within the time limit is not under test here
    try:
        solver.solve([small], verify_graphs=[large], time_limit_s=8.0, assume_complete=True,
                     progress=progress.append)
    except AbstractionError:
        pass
    # the first model (2 objects on blocks4ops_2) was refuted by blocks4ops_3
    assert any("refuted by blocks4ops_3" in line for line in progress)
    assert solver._refuted_objects[small.name] == 2
    solver._pending = [large]
    assert solver._object_cap(small) == 2
    # blocks4ops_3 then led the learning set: its tiers need more than those 2 objects
    assert any("re-learning with all of it" in line for line in progress)
    assert solver._object_floor[large.name] == 3


def test_tiers_below_the_floor_come_after_the_larger_ones():
    graph = read_graph(GRAPHS / "blocks4ops_3.lp")
    solver = ASPAbstractionSolver()
    labels = sorted({e.label for e in graph.edges})

    def rank(floor: int) -> list[SearchConfig]:
        return [c for c, _ in solver._configs(graph, AbstractionBounds(), [], labels=labels,
                                              object_floor=floor)]

    plain, floored = rank(0), rank(3)
    right, small = SearchConfig(3, 5, 2), SearchConfig(2, 6, 2)
    assert plain.index(small) < plain.index(right)
    assert floored.index(small) > floored.index(right)
    assert sorted(map(str, plain)) == sorted(map(str, floored))
