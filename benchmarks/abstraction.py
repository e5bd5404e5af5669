"""Abstraction-solver benchmark: learn on small graphs, verify on larger ones.

For every graph family of ``../shared/graphs`` (and the paper's forklift domain) the
model is learned on the smallest instance and verified on the larger ones; a larger
instance that refutes the model joins the learning set. Prints one row per graph:
nodes, edges, the bounds of the model found, seconds to the first and the best model,
peak memory. Also times planning the paper's 8-operator forklift task (including process
start) with ``bop plan``.

    .venv/bin/python benchmarks/abstraction.py [--graphs DIR] [--time-limit 120]
        [--only REGEX] [--threads 1] [--workers 1] [--conflicts-per-s R]
        [--cegar-from-arity K] [--param-symmetry]
        [--check-graph-ratio R] [--effective-adds] [--bounds RECORDS.json] [--verbose]

``--bounds benchmarks/abstraction_bounds.json`` pins the bounds of the families listed
there (hanoi1op, gripper3ops: the families the automatic search misses), as
learner-strips' benchmark records pin its hyperparameters; the others keep the search.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import re
import resource
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from pydantic import ValidationError

from bop_core.abstraction.solver import ASPAbstractionSolver
from bop_core.abstraction.types import AbstractionBounds
from bop_core.graph.io import read_graph
from bop_core.planning.state_space import forklift_state_graph

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "graphs"


def families(directory: Path) -> dict[str, list]:
    out = defaultdict(list)
    for path in sorted(directory.glob("*.lp")):
        family = re.sub(r"_[^_]+$", "", path.stem)
        out[family].append(read_graph(path))
    for graphs in out.values():
        graphs.sort(key=lambda g: (len(g.nodes), len(g.edges)))
    return dict(out)


def peak_mib() -> float:
    """Peak resident memory (MiB) of the largest of this process and its finished tier
    workers (each family runs in its own process; with ``--workers N`` up to N workers
    hold programs at once, so the family's total can be up to N times this)."""
    return max(resource.getrusage(who).ru_maxrss
               for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)) / 1024


def read_bounds_records(path: Path) -> dict[str, dict]:
    """Per-family pinned bounds, as learner-strips' benchmark records: a JSON object
    ``{family: {"bounds": {AbstractionBounds fields}, "effective_adds": bool}}``.
    Raises SystemExit naming the file, the family and the field that is wrong."""
    try:
        records = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SystemExit(f"{path}: cannot read the bounds records: {exc}") from exc
    if not isinstance(records, dict):
        raise SystemExit(f"{path}: expected a JSON object of family -> record")
    out = {}
    for family, record in records.items():
        if not isinstance(record, dict) or set(record) - {"bounds", "effective_adds"}:
            raise SystemExit(f"{path}: family {family!r}: a record has the keys 'bounds' "
                             f"and 'effective_adds' only, got {record!r}")
        try:
            bounds = AbstractionBounds(**record.get("bounds", {}))
        except (TypeError, ValidationError) as exc:
            raise SystemExit(f"{path}: family {family!r}: bad bounds: {exc}") from exc
        adds = record.get("effective_adds", False)
        if not isinstance(adds, bool):
            raise SystemExit(f"{path}: family {family!r}: effective_adds must be true or "
                             f"false, got {adds!r}")
        out[family] = {"bounds": bounds, "effective_adds": adds}
    return out


def run_family(graphs: list, args: argparse.Namespace, record: dict | None) -> int:
    """Learn on the smallest graph, verify on the others; print one row per graph.
    Returns the number of failures (0 or 1)."""
    solver = ASPAbstractionSolver(threads=args.threads, workers=args.workers,
                                  conflicts_per_s=args.conflicts_per_s,
                                  cegar_from_arity=args.cegar_from_arity,
                                  param_symmetry=args.param_symmetry,
                                  effective_adds=(args.effective_adds or
                                                  bool(record and record["effective_adds"])),
                                  **({} if args.check_graph_ratio is None else
                                     {"check_graph_ratio": args.check_graph_ratio}))
    start = time.perf_counter()

    def trace(message: str) -> None:
        print(f"  [{time.perf_counter() - start:7.2f} s] {message}", flush=True)

    try:
        # the benchmark graphs are full state spaces: no partial fallback
        ab = solver.solve([graphs[0]], record["bounds"] if record else None,
                          verify_graphs=graphs[1:], time_limit_s=args.time_limit,
                          assume_complete=True, progress=trace if args.verbose else None)
    except Exception as exc:  # report and go on with the next family
        print(f"{graphs[0].name:<18}{len(graphs[0].nodes):>6}{len(graphs[0].edges):>6}  "
              f"FAILED: {str(exc)[:200]}", flush=True)
        return 1
    total = time.perf_counter() - start
    st = ab.stats
    arities = ",".join(str(len(a.parameters)) for a in ab.domain.actions)
    for g in graphs:
        role = "learn" if g.name in st["learned_on"] else "verify"
        objs = len(st["graph_objects"].get(g.name, []))
        print(f"{g.name:<18}{len(g.nodes):>6}{len(g.edges):>6}  {role:<8}{objs:>8}"
              f"{len(ab.domain.predicates):>6}{arities:>9}  {st['first_model_s']:>8.2f}"
              f"{st['best_model_s']:>8.2f}{total:>8.2f}{peak_mib():>9.0f}  yes", flush=True)
    return 0


def _child(graphs: list, args: argparse.Namespace, record: dict | None) -> None:
    sys.exit(run_family(graphs, args, record))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--graphs", type=Path, default=SHARED)
    parser.add_argument("--time-limit", type=float, default=120.0)
    parser.add_argument("--only", default=None, help="run only families matching this regex")
    parser.add_argument("--threads", type=int, default=1,
                        help="clingo threads per solve (default 1: on a shared 2-core machine "
                             "a second thread mostly competes for the same core)")
    parser.add_argument("--workers", type=int, default=1,
                        help="worker processes that solve tiers at once (tier_pool.py; "
                             "default 1: in this process)")
    parser.add_argument("--conflicts-per-s", type=float, default=None,
                        help="count the slices of joint tiers in clasp conflicts, this many "
                             "per second, so the search takes the same path on hosts of "
                             "different speeds (default: wall-clock slices)")
    parser.add_argument("--cegar-from-arity", type=int, default=None,
                        help="search tiers with a label of at least this many parameters by "
                             "proposing schemas on a ball of the leading graph and checking "
                             "them on the learning graphs (cegar.py; default: never)")
    parser.add_argument("--check-graph-ratio", type=float, default=None,
                        help="a refuting graph with at most this many times the learning "
                             "graphs' edges is checked whole in every later tier instead of "
                             "learned from in balls (0: never; default: the solver's)")
    parser.add_argument("--param-symmetry", action="store_true",
                        help="break parameter symmetry in the joint program (strips.lp)")
    parser.add_argument("--effective-adds", action="store_true",
                        help="learn only models whose ground add effects are false before "
                             "every observed transition (strips.lp; default: off)")
    parser.add_argument("--bounds", type=Path, default=None,
                        help="JSON records of pinned bounds per family (the learner-strips "
                             "practice; e.g. benchmarks/abstraction_bounds.json): those "
                             "families are solved with them instead of the automatic search")
    parser.add_argument("--verbose", action="store_true",
                        help="print the solver's search trace (tiers, grounding, solving "
                             "seconds, refutations), to see where the time goes")
    args = parser.parse_args()
    records = read_bounds_records(args.bounds) if args.bounds else {}
    fams = families(args.graphs) if args.graphs.exists() else {}
    unknown = sorted(set(records) - {"forklift", *fams})
    if unknown:
        raise SystemExit(f"{args.bounds}: families {unknown} are not among "
                         f"{['forklift', *fams]}")
    forklift, _ = forklift_state_graph()
    forklift.name = "forklift_2p2l"
    fams = {"forklift": [forklift], **fams}
    header = (f"{'graph':<18}{'nodes':>6}{'edges':>6}  {'role':<8}{'objects':>8}{'preds':>6}"
              f"{'arities':>9}  {'first s':>8}{'best s':>8}{'total s':>8}{'peak MiB':>9}  ok")
    print(header)
    print("-" * len(header), flush=True)
    failures = 0
    fork = multiprocessing.get_context("fork")
    for family, graphs in fams.items():
        if args.only and not re.search(args.only, family):
            continue
        record = records.get(family)
        if record is not None:
            print(f"  ({family}: pinned bounds {record['bounds'].model_dump(exclude_none=True)}"
                  f"{', effective adds' if record['effective_adds'] else ''}, from "
                  f"{args.bounds})", flush=True)
        # one process per family: its peak memory is its own, not the largest so far
        child = fork.Process(target=_child, args=(graphs, args, record))
        child.start()
        child.join()
        failures += child.exitcode != 0
    # planning the 8-operator task, process start included
    with tempfile.TemporaryDirectory() as tmp:
        from importlib import resources
        domains = resources.files("bop_core.planning") / "domains"
        bop = Path(sys.executable).with_name("bop")
        cmd = [str(bop), "plan", str(domains / "forklift.pddl"),
               str(domains / "forklift_long_horizon.pddl"), "--no-write"]
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            done = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp)
            best = min(best, time.perf_counter() - t0)
        steps = [ln for ln in done.stdout.splitlines() if re.match(r"\s*\d+\. \(", ln)]
        print(f"\nplan forklift_long_horizon: {len(steps)} operators, {best:.3f} s best of 3 "
              f"(process start included), exit {done.returncode}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
