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

    def solve(self, labels: Sequence[str], call_time_s: float, optimize_time_s: float,
              domain_name: str, total_s: float | None = None) -> CallOutcome:
        """Solve for up to ``call_time_s`` to a first model, then optimise for up to
        ``optimize_time_s`` after it, and in any case stop ``total_s`` after this call
        began (when given). A call that ends "unknown" can be repeated: it resumes."""
        outcome = CallOutcome(status="unknown", ground_s=self.ground_s)
        best: dict = {}
        t0 = time.perf_counter()

        def on_model(model: clingo.Model) -> None:
            now = time.perf_counter() - t0
            if outcome.first_model_s is None:
                outcome.first_model_s = now
            best["symbols"] = model.symbols(shown=True)
            best["cost"] = list(model.cost)
            outcome.best_model_s = now

        with self.control.solve(on_model=on_model, async_=True) as handle:
            deadline = t0 + call_time_s
            finished = False
            while not finished:
                now = time.perf_counter()
                limit = deadline if outcome.first_model_s is None else min(
                    deadline + optimize_time_s, t0 + outcome.first_model_s + optimize_time_s)
                if total_s is not None:
                    limit = min(limit, t0 + total_s)
                if now >= limit:
                    break
                finished = handle.wait(min(0.05, limit - now))
            if not finished:
                handle.cancel()
            result = handle.get()
        outcome.seconds = time.perf_counter() - t0
        self.solved_s += outcome.seconds
        if best:
            outcome.status = "sat"
            outcome.optimum_proven = bool(result.exhausted)
            outcome.model = decode_model(best["symbols"], labels, domain_name)
            outcome.model.cost = best["cost"]
            outcome.drops = [tuple(a.number for a in s.arguments)
                             for s in best["symbols"] if s.name == "drop"]
        elif result.unsatisfiable:
            outcome.status = "unsat"
        return outcome


def run_clingo(programs: list[str], files: Sequence[str], labels: Sequence[str],
               call_time_s: float, optimize_time_s: float, threads: int,
               domain_name: str, total_s: float | None = None) -> CallOutcome:
    """Ground and solve once (see :meth:`GroundedProgram.solve` for the time limits)."""
    program = GroundedProgram(programs, files, threads)
    return program.solve(labels, call_time_s, optimize_time_s, domain_name, total_s)
