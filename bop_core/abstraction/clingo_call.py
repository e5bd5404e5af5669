"""One grounded clingo program that can be solved several times (multi-shot resumption).

The abstraction search (``solver.py``) runs iterative deepening over tiers of bounds: a
tier that ran out of time is tried again later with a longer limit. Grounding such a tier
again costs seconds and throws away what the solver learnt; :class:`GroundedProgram`
keeps the ``clingo.Control`` instead, so a later :meth:`GroundedProgram.solve` resumes
with the learnt nogoods (clasp keeps them between solve calls). All times are wall-clock
seconds measured with ``time.perf_counter``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import clingo

from bop_core.abstraction.asp_program import DecodedModel, decode_model


@dataclass
class CallOutcome:
    """Result of one clingo solve call."""

    status: str  # "sat", "unsat" or "unknown" (time limit)
    model: DecodedModel | None = None
    first_model_s: float | None = None
    best_model_s: float | None = None
    optimum_proven: bool = False
    seconds: float = 0.0
    ground_s: float = 0.0
    drops: list[tuple[int, int, int, int]] = field(default_factory=list)
    conflicts: int = 0  # clasp conflicts of this call (0: not counted)


class GroundedProgram:
    """Load ``files`` plus ``programs`` (ASP text), ground once; solve on demand.

    ``threads``: clingo threads (``--parallel-mode``); ``BOP_CLINGO_OPTIONS`` (environment,
    space-separated clingo options, e.g. ``--opt-strategy=usc``) is appended for
    experiments with the solver's configuration. ``ground_s`` is the grounding time.
    """

    def __init__(self, programs: list[str], files: Sequence[str], threads: int):
        extra = os.environ.get("BOP_CLINGO_OPTIONS", "").split()
        options = ["--opt-mode=opt"] + ([f"--parallel-mode={threads}"] if threads > 1 else [])
        self.control = clingo.Control(options + extra)
        for path in files:
            self.control.load(path)
        self.control.add("base", [], "\n".join(programs))
        start = time.perf_counter()
        self.control.ground([("base", [])])
        self.ground_s = time.perf_counter() - start
        self.solved_s = 0.0  # solving time spent on this program so far, all calls
        self.conflicts = 0  # clasp conflicts of this program so far, all calls

    def solve(self, labels: Sequence[str], call_time_s: float, optimize_time_s: float,
              domain_name: str, total_s: float | None = None,
              conflicts: int | None = None,
              optimize_conflicts: int | None = None) -> CallOutcome:
        """Solve for up to ``call_time_s`` to a first model, then optimise for up to
        ``optimize_time_s`` after it, and in any case stop ``total_s`` after this call
        began (when given). A call that ends "unknown" can be repeated: it resumes.

        ``conflicts``: also stop after that many clasp conflicts, which ends the call at
        the same point of the search on a fast host and a slow one (with one thread);
        a model found within them is then optimised by a second solve of up to
        ``optimize_conflicts`` conflicts (its better models replace the first call's).
        The second solve restarts the optimisation, with everything learnt kept."""
        outcome = CallOutcome(status="unknown", ground_s=self.ground_s)
        best: dict = {}
        t0 = time.perf_counter()
        before = self.conflicts

        def on_model(model: clingo.Model) -> None:
            cost = list(model.cost)
            if best and cost >= best["cost"]:  # (the second solve finds worse ones first)
                return
            now = time.perf_counter() - t0
            if outcome.first_model_s is None:
                outcome.first_model_s = now
            best["symbols"] = model.symbols(shown=True)
            best["cost"] = cost
            outcome.best_model_s = now

        def first_phase_limit() -> float:
            if outcome.first_model_s is None:
                return t0 + call_time_s
            return min(t0 + call_time_s + optimize_time_s,
                       t0 + outcome.first_model_s + optimize_time_s)

        result = self._solve_until(on_model, first_phase_limit, t0, total_s, conflicts)
        exhausted = bool(result.exhausted)
        if best and conflicts is not None and optimize_conflicts and not exhausted:
            start = time.perf_counter()
            again = self._solve_until(on_model, lambda: start + optimize_time_s, t0, total_s,
                                      optimize_conflicts)
            exhausted = bool(again.exhausted)
        outcome.seconds = time.perf_counter() - t0
        outcome.conflicts = self.conflicts - before
        self.solved_s += outcome.seconds
        if best:
            outcome.status = "sat"
            outcome.optimum_proven = exhausted
            outcome.model = decode_model(best["symbols"], labels, domain_name)
            outcome.model.cost = best["cost"]
            outcome.drops = [tuple(a.number for a in s.arguments)
                             for s in best["symbols"] if s.name == "drop"]
        elif result.unsatisfiable:
            outcome.status = "unsat"
        return outcome

    def _solve_until(self, on_model, limit, t0: float, total_s: float | None,
                     conflicts: int | None) -> clingo.SolveResult:
        """One solve that stops at the wall-clock time ``limit()`` (re-read while it runs),
        ``t0 + total_s``, or after ``conflicts`` clasp conflicts."""
        self.control.configuration.solve.solve_limit = \
            "umax" if conflicts is None else str(max(int(conflicts), 1))
        with self.control.solve(on_model=on_model, async_=True) as handle:
            finished = False
            while not finished:
                now = time.perf_counter()
                until = limit() if total_s is None else min(limit(), t0 + total_s)
                if now >= until:
                    break
                finished = handle.wait(min(0.05, until - now))
            if not finished:
                handle.cancel()
            result = handle.get()
        self.conflicts += int(self.control.statistics["solving"]["solvers"]["conflicts"])
        return result


def run_clingo(programs: list[str], files: Sequence[str], labels: Sequence[str],
               call_time_s: float, optimize_time_s: float, threads: int,
               domain_name: str, total_s: float | None = None) -> CallOutcome:
    """Ground and solve once (see :meth:`GroundedProgram.solve` for the time limits)."""
    program = GroundedProgram(programs, files, threads)
    return program.solve(labels, call_time_s, optimize_time_s, domain_name, total_s)
