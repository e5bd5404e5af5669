"""The classical load controller's strong/soft success from the paper's reset distribution.

Usage: ``.venv/bin/python benchmarks/forklift_baseline.py [--trials 50] [--seed 0]
[--plot runs/baseline_resets.png]``. Prints the rates and the mean navigation / skill
seconds per trial (paper 5.2.1: baseline 98 %).
"""

from __future__ import annotations

import argparse
import statistics
import time

from bop_forklift_adapt.evaluation import classical_load, evaluate_skill, plot_reset_poses
from bop_forklift_adapt.world import default_scene


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plot", default="")
    args = parser.parse_args()
    began = time.perf_counter()
    summary = evaluate_skill(classical_load, args.trials, seed=args.seed)
    total = time.perf_counter() - began
    print(f"classical load, {len(summary.trials)} trials (seed {args.seed})")
    print(f"  strong success {summary.strong_rate:6.1%}   soft success {summary.soft_rate:6.1%}")
    print(f"  reset reached  {sum(t.reached for t in summary.trials)}/{len(summary.trials)}"
          f"   (drives that replanned: {sum(t.replans > 0 for t in summary.trials)})")
    print(f"  mean navigation {statistics.mean(t.navigation_s for t in summary.trials):.2f} s, "
          f"mean skill {statistics.mean(t.skill_s for t in summary.trials):.2f} s, "
          f"total {total:.1f} s")
    for trial in summary.trials:
        if not trial.strong:
            print(f"  trial {trial.index}: {trial.failure}")
    if args.plot:
        print(f"  plot: {plot_reset_poses(summary, args.plot, default_scene())}")


if __name__ == "__main__":
    main()
