"""Fast Downward as the default planner backend.

The planner that ships inside the ``up-fast-downward`` wheel is used without its driver
script: the translator (package ``fast_downward.translate``, the same version the search
binary was built with) runs in this Python process, and the search binary
``up_fast_downward/downward/builds/release/bin/downward`` runs as a subprocess that reads
the translated task on standard input. That avoids two Python start-ups per call: on a
2-core machine the 8-operator forklift task plans in 15-30 ms (translation 5-12 ms, search
process 7-15 ms) once the translator is imported (~20 ms, first call only), against
~250 ms through ``fast-downward.py``. An in-process translation cannot be interrupted, so
the time limit is checked after it; use ``translate_in_process=False`` where translation
itself may be slow (large groundings).

Search configurations (``search=``):

- ``"optimal"`` (default): ``astar(lmcut())``, A* with the admissible LM-cut heuristic.
  It returns shortest plans, which is what a robot executing learned skills wants (every
  operator costs a skill execution), and learned domains are small enough that optimal
  search takes milliseconds.
- ``"fast"``: greedy best-first search with the FF heuristic and preferred operators
  (the core of LAMA's first iteration); plans quickly on large tasks, not always shortest.
- ``"blind"``: ``astar(blind())``, uniform-cost search; a reference for tests.
- any other string containing ``(`` is passed as ``--search STRING`` unchanged.

Every task is written as PDDL into a fresh temporary directory (kept with ``keep_dir``
for inspection). Exit codes 11 (proved unsolvable) and 12 (incomplete search found no
plan) raise :class:`~bop_core.errors.UnsolvableTaskError`; a translator input error raises
:class:`~bop_core.errors.PDDLError`; a crash, a bad search string or running out of time
(the subprocess is killed at ``time_limit_s``, wall clock) raises
:class:`~bop_core.errors.PlanningError`. Every returned plan is replayed on the task with
this package's own STRIPS semantics before it is returned.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from bop_core.errors import PDDLError, PlanningError, UnsolvableTaskError
from bop_core.planning.model import Domain, GroundAction, Plan, Problem, State
from bop_core.planning.pddl_io import read_domain, read_problem, write_domain, write_problem

__all__ = ["SEARCH_CONFIGS", "FastDownwardPlanner", "downward_binary", "replay_plan"]

#: Named search configurations: name -> arguments for the ``downward`` binary.
SEARCH_CONFIGS: dict[str, tuple[str, ...]] = {
    "optimal": ("--search", "astar(lmcut())"),
    "fast": ("--search", "let(hff, ff(), lazy_greedy([hff], preferred=[hff]))"),
    "blind": ("--search", "astar(blind())"),
}

# Exit codes of the search binary (Fast Downward's documented exit codes).
_SEARCH_UNSOLVABLE = 11
_SEARCH_UNSOLVED_INCOMPLETE = 12
_EXIT_MEANING = {
    1: "plan found, but the planner ran out of memory",
    2: "plan found, but the planner ran out of time",
    22: "search ran out of memory",
    23: "search ran out of time",
    24: "search ran out of memory and time",
    32: "search crashed (critical error)",
    33: "search input error (bad search configuration or SAS task)",
    34: "the search configuration is not supported for this task",
}

_TRANSLATE_LOCK = threading.Lock()

_STAT_PATTERNS: dict[str, tuple[re.Pattern[str], type]] = {
    "expanded": (re.compile(r"\] Expanded (\d+) state\(s\)\."), int),
    "generated": (re.compile(r"\] Generated (\d+) state\(s\)\."), int),
    "evaluated": (re.compile(r"\] Evaluated (\d+) state\(s\)\."), int),
    "plan_length": (re.compile(r"\] Plan length: (\d+) step"), int),
    "plan_cost": (re.compile(r"\] Plan cost: (\d+)"), int),
    "search_time_s": (re.compile(r"\] Search time: ([0-9.]+)s"), float),
    "downward_total_time_s": (re.compile(r"\] Total time: ([0-9.]+)s"), float),
}


def downward_binary() -> Path:
    """Path of the ``downward`` search binary shipped in the ``up-fast-downward`` wheel."""
    spec = importlib.util.find_spec("up_fast_downward")
    if spec is None or not spec.submodule_search_locations:
        raise PlanningError("Fast Downward is not installed: `pip install up-fast-downward` "
                            "(it ships the planner binary)")
    root = Path(next(iter(spec.submodule_search_locations)))
    binary = root / "downward" / "builds" / "release" / "bin" / "downward"
    if not binary.is_file():
        raise PlanningError(f"the up-fast-downward package has no search binary at {binary}; "
                            "reinstall it (`pip install --force-reinstall up-fast-downward`)")
    return binary


def _search_arguments(search: str | Sequence[str]) -> tuple[str, ...]:
    if not isinstance(search, str):
        return tuple(search)
    if search in SEARCH_CONFIGS:
        return SEARCH_CONFIGS[search]
    if "(" in search:
        return ("--search", search)
    raise PlanningError(f"unknown search configuration {search!r}; use one of "
                        f"{sorted(SEARCH_CONFIGS)} or a Fast Downward search string such as "
                        "'astar(lmcut())'")


def _tail(text: str, lines: int = 15) -> str:
    return "\n".join(text.strip().splitlines()[-lines:])


def replay_plan(domain: Domain, problem: Problem, steps: Sequence[GroundAction]) -> State:
    """Apply ``steps`` from the initial state with this package's STRIPS semantics.

    Returns the final state; raises :class:`PlanningError` naming the first inapplicable
    step, or if the goal does not hold at the end.
    """
    state: State = problem.init
    for i, step in enumerate(steps, start=1):
        action = domain.action(step.name)
        if len(step.args) != len(action.parameters):
            raise PlanningError(f"plan step {i} {step}: {action.name!r} takes "
                                f"{len(action.parameters)} arguments")
        binding = dict(zip(action.parameters, step.args, strict=True))
        if any(binding[a] == binding[b] for a, b in action.inequalities):
            raise PlanningError(f"plan step {i} {step} violates an inequality of {action.name!r}")
        nxt = action.apply(state, binding)
        if nxt is None:
            raise PlanningError(f"plan step {i} {step} is not applicable in the state reached")
        state = nxt
    if not problem.goal <= state:
        missing = sorted(map(str, problem.goal - state))
        raise PlanningError(f"the plan ends in a state without the goal atoms {missing}")
    return state


class FastDownwardPlanner:
    """The :class:`~bop_core.protocols.Planner` backend over Fast Downward.

    ``search``: a name in :data:`SEARCH_CONFIGS` or a Fast Downward search string.
    ``time_limit_s``: default wall-clock limit per call (seconds; None = no limit).
    ``translate_in_process``: run the translator in this process (fast, default) or as a
    ``python -m fast_downward.translate`` subprocess (isolated, also killed on timeout).
    ``keep_dir``: if set, each call's PDDL, SAS and plan files are copied there.
    """

    name = "fast-downward"

    def __init__(self, search: str | Sequence[str] = "optimal", *,
                 time_limit_s: float | None = 60.0, translate_in_process: bool = True,
                 keep_dir: str | Path | None = None, binary: str | Path | None = None):
        self.search = search
        self.search_arguments = _search_arguments(search)
        self.time_limit_s = time_limit_s
        self.translate_in_process = translate_in_process
        self.keep_dir = Path(keep_dir) if keep_dir is not None else None
        self.binary = Path(binary) if binary is not None else downward_binary()

    def __repr__(self) -> str:
        return f"FastDownwardPlanner(search={self.search!r}, time_limit_s={self.time_limit_s})"

    # --- public API ---------------------------------------------------------------------
    def plan(self, domain: Domain, problem: Problem, time_limit_s: float | None = None) -> Plan:
        """A plan for ``problem``; see the module docstring for what is raised."""
        limit = time_limit_s if time_limit_s is not None else self.time_limit_s
        started = time.perf_counter()
        domain_text = write_domain(domain)
        problem_text = write_problem(problem, domain)
        if problem.goal <= problem.init:
            # Fast Downward compiles a trivially true goal into an axiom that most search
            # configurations reject; the empty plan is the answer.
            return Plan(steps=[], cost=0.0, planner=self.name,
                        stats={"search_config": " ".join(self.search_arguments),
                               "plan_length": 0, "expanded": 0, "generated": 0,
                               "total_time_s": round(time.perf_counter() - started, 6)})
        with tempfile.TemporaryDirectory(prefix="bop-fd-") as tmp:
            work = Path(tmp)
            try:
                return self._run(domain, problem, domain_text, problem_text, work, limit,
                                 started)
            finally:
                if self.keep_dir is not None:
                    self.keep_dir.mkdir(parents=True, exist_ok=True)
                    for f in work.iterdir():
                        shutil.copy2(f, self.keep_dir / f.name)

    def plan_files(self, domain_path: str | Path, problem_path: str | Path,
                   time_limit_s: float | None = None) -> Plan:
        """Parse a domain and a problem file (with this package's checks) and plan."""
        domain = read_domain(domain_path)
        return self.plan(domain, read_problem(problem_path, domain), time_limit_s)

    # --- steps --------------------------------------------------------------------------
    def _run(self, domain: Domain, problem: Problem, domain_text: str, problem_text: str,
             work: Path, limit: float | None, started: float) -> Plan:
        domain_file, problem_file = work / "domain.pddl", work / "problem.pddl"
        sas_file, plan_file = work / "output.sas", work / "sas_plan"
        domain_file.write_text(domain_text, encoding="utf-8")
        problem_file.write_text(problem_text, encoding="utf-8")

        t0 = time.perf_counter()
        if self.translate_in_process:
            self._translate_in_process(domain_file, problem_file, sas_file)
        else:
            self._translate_subprocess(domain_file, problem_file, sas_file,
                                       self._remaining(limit, started))
        translate_s = time.perf_counter() - t0
        if limit is not None and time.perf_counter() - started > limit:
            raise PlanningError(f"Fast Downward's translation alone took {translate_s:.2f} s, "
                                f"over the time limit of {limit} s on problem {problem.name!r}")

        t1 = time.perf_counter()
        command = [str(self.binary), *self.search_arguments, "--internal-plan-file",
                   str(plan_file)]
        try:
            with sas_file.open("rb") as sas:
                done = subprocess.run(command, stdin=sas, capture_output=True, cwd=work,
                                      timeout=self._remaining(limit, started), check=False)
        except subprocess.TimeoutExpired:
            raise PlanningError(f"Fast Downward search exceeded the time limit of {limit} s "
                                f"on problem {problem.name!r}; raise time_limit_s or use "
                                "search='fast'") from None
        except OSError as exc:
            raise PlanningError(f"cannot run the Fast Downward binary {self.binary}: {exc}"
                                ) from None
        search_wall_s = time.perf_counter() - t1
        output = done.stdout.decode("utf-8", "replace")
        errors = done.stderr.decode("utf-8", "replace")
        code = done.returncode
        if code in (_SEARCH_UNSOLVABLE, _SEARCH_UNSOLVED_INCOMPLETE):
            how = ("proved that no plan exists" if code == _SEARCH_UNSOLVABLE else
                   "found no plan with an incomplete search (try search='optimal')")
            raise UnsolvableTaskError(f"problem {problem.name!r}: Fast Downward {how}; the goal "
                                      f"{sorted(map(str, problem.goal))} is not reachable from "
                                      "the initial state")
        if code not in (0, 1, 2) or not plan_file.is_file():
            meaning = _EXIT_MEANING.get(code, "unexpected failure")
            raise PlanningError(f"Fast Downward exit code {code} ({meaning}) on problem "
                                f"{problem.name!r}:\n{_tail(errors or output)}")
        steps, cost = self._read_plan(plan_file, domain, problem)
        replay_plan(domain, problem, steps)
        stats: dict[str, float | int | str] = {"search_config": " ".join(self.search_arguments)}
        for key, (pattern, kind) in _STAT_PATTERNS.items():
            found = pattern.findall(output)
            if found:
                stats[key] = kind(found[-1])
        stats.update(translate_time_s=round(translate_s, 6),
                     search_process_time_s=round(search_wall_s, 6),
                     total_time_s=round(time.perf_counter() - started, 6))
        return Plan(steps=steps, cost=cost, planner=self.name, stats=stats)

    @staticmethod
    def _remaining(limit: float | None, started: float) -> float | None:
        if limit is None:
            return None
        return max(0.01, limit - (time.perf_counter() - started))

    @staticmethod
    def _translate_in_process(domain_file: Path, problem_file: Path, sas_file: Path) -> None:
        try:
            from fast_downward.translate import main as translate_main
            from fast_downward.translate import options, pddl_parser
        except ImportError as exc:
            raise PlanningError(f"the Fast Downward translator is not importable ({exc}); "
                                "`pip install up-fast-downward`") from None
        log = io.StringIO()
        with _TRANSLATE_LOCK, contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
            try:
                options.set_options([str(domain_file), str(problem_file),
                                     "--sas-file", str(sas_file)])
                translate_main.main()
            except pddl_parser.ParseError as exc:
                raise PDDLError(f"Fast Downward's translator rejected the task: {exc}",
                                domain_file.name) from None
            except SystemExit as exc:
                raise PlanningError(f"Fast Downward's translator stopped: {exc}\n"
                                    f"{_tail(log.getvalue())}") from None
            except Exception as exc:  # the translator signals bad input with many types
                raise PlanningError(f"Fast Downward's translator failed: "
                                    f"{type(exc).__name__}: {exc}\n{_tail(log.getvalue())}"
                                    ) from None

    @staticmethod
    def _translate_subprocess(domain_file: Path, problem_file: Path, sas_file: Path,
                              timeout: float | None) -> None:
        command = [sys.executable, "-m", "fast_downward.translate", str(domain_file),
                   str(problem_file), "--sas-file", str(sas_file)]
        try:
            done = subprocess.run(command, capture_output=True, text=True, timeout=timeout,
                                  check=False)
        except subprocess.TimeoutExpired:
            raise PlanningError(f"Fast Downward's translator exceeded the time limit "
                                f"({timeout:.2f} s left)") from None
        if done.returncode == 31:
            raise PDDLError(f"Fast Downward's translator rejected the task: "
                            f"{_tail(done.stdout + done.stderr)}", domain_file.name)
        if done.returncode != 0:
            raise PlanningError(f"Fast Downward's translator failed with exit code "
                                f"{done.returncode}:\n{_tail(done.stdout + done.stderr)}")

    @staticmethod
    def _read_plan(plan_file: Path, domain: Domain, problem: Problem
                   ) -> tuple[list[GroundAction], float]:
        """Parse ``sas_plan``; Fast Downward lower-cases names, so map them back."""
        actions = {a.name.lower(): a.name for a in domain.actions}
        objects = {o.lower(): o for o in problem.objects}
        steps: list[GroundAction] = []
        cost: float | None = None
        for number, raw in enumerate(plan_file.read_text(encoding="utf-8").splitlines(), 1):
            line = raw.strip()
            if not line:
                continue
            if line.startswith(";"):
                found = re.search(r"cost\s*=\s*([0-9.]+)", line)
                if found:
                    cost = float(found.group(1))
                continue
            if not (line.startswith("(") and line.endswith(")")):
                raise PlanningError(f"cannot read Fast Downward's plan file, line {number}: "
                                    f"{line!r}")
            name, *args = line[1:-1].split()
            try:
                steps.append(GroundAction(actions[name.lower()],
                                          tuple(objects[a.lower()] for a in args)))
            except KeyError as exc:
                raise PlanningError(f"Fast Downward's plan line {number} {line!r} names "
                                    f"{exc.args[0]!r}, which the task does not have") from None
        return steps, float(len(steps)) if cost is None else cost
