"""Where the abstraction search grounds and solves its tiers: in this process, one at a
time, or in worker processes that solve several tiers at once.

The search (``solver.py``) hands a tier over as a :class:`TierRecipe` (the ASP facts of
the tier and which program to build from them) with a :class:`SolveCall` (its time
limits). A worker keeps the grounded program of a tier that ran out of time, so the
search can resume it later on the same worker (clasp keeps its learnt nogoods between
solve calls), until the search drops it. Tiers are independent, so on a machine with
``w`` cores ``w`` workers search ``w`` tiers in the time one took; each worker runs its
clingo with the recipe's own thread count. All times are wall-clock seconds.

:class:`InlinePool` (one worker, this process) keeps the search's sequential order: each
:meth:`~InlinePool.submit` solves before it returns. :class:`ProcessPool` starts
``workers`` processes (``spawn``: a clean interpreter, safe next to threads of torch or
clingo in the parent) and is closed by the search when it ends: a worker still solving
is terminated, so a found model does not wait for the other tiers' slices.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import traceback
from collections.abc import Hashable
from dataclasses import dataclass

from bop_core.abstraction.asp_program import encoding_path
from bop_core.abstraction.cegar import CegarProgram
from bop_core.abstraction.clingo_call import CallOutcome, GroundedProgram
from bop_core.errors import AbstractionError


@dataclass(frozen=True)
class TierRecipe:
    """One tier's program: ``kind`` "joint" (one :class:`GroundedProgram` over
    ``strips.lp`` and ``programs``) or "cegar" (a :class:`CegarProgram` whose proposer
    has the facts ``programs`` and whose checker has ``checker``)."""

    kind: str
    programs: tuple[str, ...]
    checker: tuple[str, ...] = ()
    threads: int = 1

    def build(self) -> GroundedProgram | CegarProgram:
        """Ground the program (seconds for large tiers)."""
        if self.kind == "joint":
            return GroundedProgram(list(self.programs), [encoding_path("strips.lp")],
                                   self.threads)
        if self.kind == "cegar":
            return CegarProgram(list(self.programs), list(self.checker), self.threads)
        raise ValueError(f"unknown tier recipe kind {self.kind!r}")


@dataclass(frozen=True)
class SolveCall:
    """The arguments of one ``solve`` of a tier's program (see
    :meth:`GroundedProgram.solve`)."""

    labels: tuple[str, ...]
    limit_s: float
    optimize_s: float
    domain_name: str
    total_s: float | None = None
    #: a clasp conflict budget for a joint program (None: wall-clock limits only; a CEGAR
    #: program, several solves per call, keeps its wall-clock limits)
    conflicts: int | None = None
    optimize_conflicts: int | None = None


def _solve(programs: dict, key: Hashable, recipe: TierRecipe | None,
           call: SolveCall) -> CallOutcome:
    if recipe is not None:
        programs[key] = (recipe.kind, recipe.build())
    kind, program = programs[key]
    if kind == "joint":
        return program.solve(list(call.labels), call.limit_s, call.optimize_s,
                             call.domain_name, total_s=call.total_s, conflicts=call.conflicts,
                             optimize_conflicts=call.optimize_conflicts)
    return program.solve(list(call.labels), call.limit_s, call.optimize_s, call.domain_name,
                         total_s=call.total_s)


class InlinePool:
    """One worker: this process. :meth:`submit` solves at once; :meth:`collect` returns
    that result."""

    size = 1

    def __init__(self) -> None:
        self._programs: dict = {}
        self._done: tuple[int, Hashable, CallOutcome] | None = None

    def idle(self) -> list[int]:
        return [] if self._done is not None else [0]

    def submit(self, worker: int, key: Hashable, recipe: TierRecipe | None,
               call: SolveCall) -> None:
        """Solve tier ``key`` (grounding ``recipe`` first; None: resume its program)."""
        self._done = (worker, key, _solve(self._programs, key, recipe, call))

    def collect(self) -> tuple[int, Hashable, CallOutcome]:
        """The worker, tier and outcome of the submitted solve."""
        done, self._done = self._done, None
        if done is None:
            raise RuntimeError("collect() without a submitted tier")
        return done

    def drop(self, worker: int, key: Hashable) -> None:
        """Free the grounded program of tier ``key``."""
        self._programs.pop(key, None)

    def close(self) -> None:
        self._programs.clear()

    def __enter__(self) -> InlinePool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _serve(conn: multiprocessing.connection.Connection) -> None:
    """A worker's loop: ("solve", key, recipe, call) answers ("ok", key, outcome) or
    ("error", key, traceback text); ("drop", key) frees a program; ("stop",) ends."""
    programs: dict = {}
    while True:
        try:
            message = conn.recv()
        except EOFError:
            return
        if message[0] == "stop":
            return
        if message[0] == "drop":
            programs.pop(message[1], None)
            continue
        _, key, recipe, call = message
        try:
            conn.send(("ok", key, _solve(programs, key, recipe, call)))
        except Exception:  # reported to the search, which raises it with the tier named
            programs.pop(key, None)
            conn.send(("error", key, traceback.format_exc()))


class ProcessPool:
    """``workers`` worker processes, each holding the grounded programs of its tiers."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        context = multiprocessing.get_context("spawn")
        self.size = workers
        self._connections: list[multiprocessing.connection.Connection] = []
        self._processes = []
        for _ in range(workers):
            ours, theirs = context.Pipe()
            process = context.Process(target=_serve, args=(theirs,), daemon=True,
                                      name="bop-tier-worker")
            process.start()
            theirs.close()
            self._connections.append(ours)
            self._processes.append(process)
        self._busy: set[int] = set()

    def idle(self) -> list[int]:
        return [w for w in range(self.size) if w not in self._busy]

    def submit(self, worker: int, key: Hashable, recipe: TierRecipe | None,
               call: SolveCall) -> None:
        if worker in self._busy:
            raise RuntimeError(f"tier worker {worker} is busy")
        self._connections[worker].send(("solve", key, recipe, call))
        self._busy.add(worker)

    def collect(self) -> tuple[int, Hashable, CallOutcome]:
        """Wait for the next worker to finish; its worker, tier and outcome."""
        if not self._busy:
            raise RuntimeError("collect() with no tier being solved")
        by_connection = {self._connections[w]: w for w in self._busy}
        ready = multiprocessing.connection.wait(list(by_connection))
        worker = by_connection[ready[0]]
        self._busy.discard(worker)
        try:
            status, key, payload = self._connections[worker].recv()
        except EOFError as exc:
            raise AbstractionError(f"tier worker {worker} (pid "
                                   f"{self._processes[worker].pid}) died; out of memory? "
                                   "Lower max_ground_size or the workers") from exc
        if status == "error":
            raise AbstractionError(f"tier worker {worker} failed on {key}:\n{payload}")
        return worker, key, payload

    def drop(self, worker: int, key: Hashable) -> None:
        self._connections[worker].send(("drop", key))

    def close(self) -> None:
        """Stop the workers; one still solving is terminated."""
        pairs = list(zip(self._connections, self._processes, strict=True))
        for worker, (connection, process) in enumerate(pairs):
            if worker in self._busy:
                process.terminate()
            else:
                try:
                    connection.send(("stop",))
                except (BrokenPipeError, OSError):
                    pass
        for connection, process in pairs:
            process.join(timeout=2)
            if process.is_alive():
                process.kill()
                process.join()
            connection.close()
        self._busy.clear()

    def __enter__(self) -> ProcessPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def tier_pool(workers: int) -> InlinePool | ProcessPool:
    """An :class:`InlinePool` for one worker, else a :class:`ProcessPool`."""
    return InlinePool() if workers == 1 else ProcessPool(workers)
