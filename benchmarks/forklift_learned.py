"""Paper 5.2.1 / 5.2.2 with learned skills: success rate vs demonstrations per skill.

Usage::

    .venv/bin/python benchmarks/forklift_learned.py                  # n = 1 5 10 30, 50 trials
    .venv/bin/python benchmarks/forklift_learned.py --n 5 10 --trials 20
    .venv/bin/python benchmarks/forklift_learned.py --quick          # n = 3, 3 trials, tiny nets
    .venv/bin/python benchmarks/forklift_learned.py --long-horizon 20   # + 5.2.2 at each n
    .venv/bin/python benchmarks/forklift_learned.py --no-module      # skip the module variant

For each n the whole learning pipeline runs from scratch (record n operator demonstrations
per skill -> augment -> reference annotator -> graph -> bisimulation -> ASP with entity
hints -> oracle -> diffusion sub-policies and termination predictors), then the learned
load -> navigate -> unload cycle is run from ``--trials`` reset poses (truncated Gaussian,
sigma 0.4 m / 15 deg, reached by the navigation module). The classical hand-engineered
baseline runs on the same reset poses in the same invocation. Printed per n: strong and
soft success, the ratio to the baseline's strong rate, learning and evaluation seconds,
and the learned load and unload alone (navigate executed by the navigation module towards
the demonstrated goal, ``evaluate_cycle(..., navigation="module")``);
with ``--long-horizon K`` also the two-pallet, two-zone task (operators, plan seconds,
successes of K; an n whose training snapshots do not show the task's start or goal says
so instead). Then one line per trial that lost strong success, with its reason. Run
directories stay under ``--out`` (reset-pose plots: ``<out>/n<k>/reset_poses.png``).
``--reuse`` evaluates the skills a finished earlier run left in ``<out>/n<k>`` instead
of learning again (an executor change needs no retraining; the learn column then says
``reused``).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, nargs="+", default=[1, 5, 10, 30])
    parser.add_argument("--trials", type=int, default=50)
    parser.add_argument("--long-horizon", type=int, default=0, metavar="K")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--no-module", action="store_true",
                        help="skip the load/unload run with the navigation module")
    parser.add_argument("--out", type=Path, default=Path("runs/bench_forklift_learned"))
    parser.add_argument("--reuse", action="store_true",
                        help="evaluate the learned runs already under --out (no learning)")
    args = parser.parse_args(argv)

    from bop_forklift_adapt.evaluation import evaluate_skill, plot_reset_poses
    from bop_forklift_adapt.experiments import classical_cycle, evaluate_cycle, run_long_horizon
    from bop_forklift_adapt.pipeline import ForkliftRunConfig, learn, load_learned

    from bop_core.errors import BopError

    if args.quick:
        args.n, args.trials = [3], min(args.trials, 3)
    scene = None
    rows, failed = [], []
    for n in args.n:
        run_dir = args.out / f"n{n}"
        config = (ForkliftRunConfig.quick(args.seed, demos_per_skill=n) if args.quick
                  else ForkliftRunConfig(seed=args.seed, demos_per_skill=n))
        t0 = time.perf_counter()
        try:
            if args.reuse:
                learned = load_learned(run_dir)
                if learned.library is None:
                    raise BopError(f"{run_dir} holds no trained skills; run without --reuse")
            else:
                shutil.rmtree(run_dir, ignore_errors=True)
                learned = learn(config, run_dir,
                                lambda m, n=n: print(f"  [n={n}] {m}", file=sys.stderr))
        except BopError as exc:  # one n that learns no domain does not stop the others
            print(f"  [n={n}] learning failed: {exc}", file=sys.stderr, flush=True)
            failed.append((n, str(exc)))
            continue
        learn_s = None if args.reuse else time.perf_counter() - t0
        scene = learned.scene
        t0 = time.perf_counter()
        summary, _ = evaluate_cycle(learned, args.trials, args.seed,
                                    step_limit=config.operator_step_limit)
        eval_s = time.perf_counter() - t0
        moduled = None if args.no_module else evaluate_cycle(
            learned, args.trials, args.seed, step_limit=config.operator_step_limit,
            navigation="module")[0]
        plot_reset_poses(summary, run_dir / "reset_poses.png", scene, "pallet_a",
                         title=f"n = {n}")
        long = None
        if args.long_horizon:
            try:
                long = run_long_horizon(learned, args.long_horizon, args.seed,
                                        step_limit=config.operator_step_limit)
            except BopError as exc:  # e.g. no snapshot of the task's goal at n = 1
                long = str(exc)
        rows.append((n, summary, learn_s, eval_s, long, moduled))
        print(f"  [n={n}] strong {summary.strong_rate:.0%} soft {summary.soft_rate:.0%}"
              + ("" if long is None or isinstance(long, str) else
                 f", long horizon {sum(long.successes)}/{len(long.successes)}"),
              file=sys.stderr, flush=True)
    if not rows:
        print("no n learned a domain: " + "; ".join(f"n={n}: {r[:200]}" for n, r in failed))
        return 1
    t0 = time.perf_counter()
    baseline = evaluate_skill(classical_cycle("zone_1"), args.trials, args.seed, "pallet_a",
                              scene)
    base_s = time.perf_counter() - t0
    print(f"\nforklift load-navigate-unload, {args.trials} trials per row (seed {args.seed})")
    print(f"{'demos/skill':>11} {'strong':>7} {'soft':>6} {'/baseline':>9} {'learn s':>8} "
          f"{'eval s':>7}  long horizon | load/unload with module navigate: strong soft")
    for n, summary, learn_s, eval_s, long, moduled in rows:
        ratio = summary.strong_rate / baseline.strong_rate if baseline.strong_rate else 0.0
        if long is None:
            horizon = "-"
        elif isinstance(long, str):
            horizon = "not run (see below)"
        else:
            horizon = (f"{len(long.plan)} operators, plan {long.plan_s:.2f} s, "
                       f"{sum(long.successes)}/{len(long.successes)}")
        learned_in = "reused" if learn_s is None else f"{learn_s:.0f}"
        print(f"{n:>11} {summary.strong_rate:>7.0%} {summary.soft_rate:>6.0%} {ratio:>9.2f} "
              f"{learned_in:>8} {eval_s:>7.0f}  {horizon} | "
              + ("-" if moduled is None else f"{moduled.strong_rate:.0%} "
                 f"{moduled.soft_rate:.0%}"))
    print(f"{'classical':>11} {baseline.strong_rate:>7.0%} {baseline.soft_rate:>6.0%} "
          f"{1.0:>9.2f} {'-':>8} {base_s:>7.0f}")
    for n, reason in failed:
        print(f"{n:>11} learning failed: {reason[:200]}")
    for n, _, _, _, long, _ in rows:
        if isinstance(long, str):
            print(f"{n:>11} long horizon not run: {long[:300]}")
    for n, summary, *_ in rows:
        print_losses(f"n = {n}", summary)
    print_losses("classical", baseline)
    return 0


def print_losses(name: str, summary) -> None:
    """One line per trial of ``summary`` that lost strong success: its index, soft or
    failed, and the start of its failure text (the judge's and the executor's reasons)."""
    lost = [t for t in summary.trials if not t.strong]
    if not lost:
        return
    print(f"\n{name}: {len(lost)} trial(s) without strong success")
    for t in lost:
        verdict = "soft" if t.soft else "failed"
        print(f"  trial {t.index:>3} {verdict:<6} {t.failure[:160]}")


if __name__ == "__main__":
    raise SystemExit(main())
