"""A stand-in for the solver's grounded tiers in tests of the abstraction tier schedule.

:class:`FakeTiers` replaces ``clingo_call.GroundedProgram`` where the search's tiers are
built (``tier_pool.py``, in this process with one worker): every
tier is told apart by its predicate bound (the ``pslot(1..p)`` fact), each solve call is
recorded as ``(predicates, call_time_s)`` and answered by a function of the two, so a
test can say which tiers are unsatisfiable, hard (time out) or have a model, and then
check the order and the time limits the schedule gave them.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from types import SimpleNamespace

from bop_core.abstraction import tier_pool
from bop_core.abstraction.clingo_call import CallOutcome
from bop_core.abstraction.solver import ASPAbstractionSolver, SearchConfig
from bop_core.abstraction.types import AbstractionBounds
from bop_core.graph.model import TransitionGraph


def model_found() -> CallOutcome:
    """A satisfiable call with a minimal decoded model, found after 0.1 s."""
    model = SimpleNamespace(cost=[1], unobserved=0, objects={}, node_states={},
                            edge_groundings={})
    return CallOutcome(status="sat", model=model, seconds=0.1, first_model_s=0.1,
                       best_model_s=0.1)


def timed_out(call_time_s: float) -> CallOutcome:
    """A call that used its whole limit without an answer."""
    return CallOutcome(status="unknown", seconds=call_time_s)


class FakeTiers:
    """Tiers answered by ``answer(predicates, call_time_s)``; ``calls`` lists every solve
    call of the last :meth:`search` as ``(predicates, call_time_s)``."""

    def __init__(self, answer: Callable[[int, float], CallOutcome]):
        self.answer = answer
        self.calls: list[tuple[int, float]] = []

    def search(self, monkeypatch, solver: ASPAbstractionSolver,
               configs: Sequence[tuple[SearchConfig, float]],
               retry: SearchConfig | None = None):
        """Run ``solver._search`` on a two-node, one-edge graph ``g`` whose tiers (with
        their costs) are ``configs``; ``retry``: the tier of a model a larger graph
        refuted, which the search tries first. Returns ``(model, stats)``."""
        fake = self

        class Program:
            def __init__(self, programs, files, threads):
                text = "\n".join(programs)
                self.predicates = int(re.search(r"pslot\(1\.\.(\d+)\)", text).group(1))
                self.ground_s = 0.0

            def solve(self, labels, call_time_s, optimize_time_s, domain_name,
                      total_s=None, conflicts=None, optimize_conflicts=None):
                fake.calls.append((self.predicates, call_time_s))
                return fake.answer(self.predicates, call_time_s)

        monkeypatch.setattr(solver, "_configs", lambda *a, **k: list(configs))
        monkeypatch.setattr(tier_pool, "GroundedProgram", Program)
        self.calls = []
        solver._balls, solver._refuted, solver._hints = {}, {}, {}
        graph = TransitionGraph(name="g", labels=["a"])
        graph.add_node(0)
        graph.add_node(1)
        graph.add_edge(0, "a", 1)
        if retry is not None:
            solver._retry = {"g": retry}
        return solver._search([graph], ["a"], AbstractionBounds(), True, None,
                              lambda _m: None, [])
