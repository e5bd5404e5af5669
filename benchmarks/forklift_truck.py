"""Paper 5.2.3: a learned forklift adapted to a truck-bed drop-off from one demonstration.

Usage::

    .venv/bin/python benchmarks/forklift_truck.py                     # 20 trials
    .venv/bin/python benchmarks/forklift_truck.py --trials 30 --run runs/demo
    .venv/bin/python benchmarks/forklift_truck.py --quick             # 3 trials, tiny nets

Starts from a finished learning run (``--run``; by default one is learned with 10
demonstrations per skill; it is copied to ``--out`` first and never written). Its skills
are trained there if it has none (the forklift runs' networks; ``--quick``: tiny ones).
Then
:func:`~bop_forklift_adapt.truck_adaptation.adapt_to_truck` records the single
``unload_pallet_on_truck`` demonstration, finds the residual dims, trains the residual
automaton and extends the learned domain with the operator and the truck slot (no ASP
run). Printed: the residual dims, the lead-in the residual skill learns and where the
base skill takes over, the planned cycle (load -> navigate -> unload on the truck)
with its planning time and whether the learned domain orders the drive before the
unload, then ``--trials`` runs of the new operator through the
executor from poses drawn around the slot's approach (strong / soft success, failures by
module), the residual check (in how many trials the forks rose above the bed: the
residual policy's part), a check with the base automaton replaced by an open-loop
replay of the demonstration after its lead-in (``--check-trials``; separates the residual
and the combination from the base skill's quality), ``--cycle-trials`` whole learned
cycles to the truck from the statistical evaluation's reset poses (load, navigate to the
slot, unload on the truck, all learned) and the seconds of each stage.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, default=None,
                        help="a finished learning run to start from (default: learn one)")
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--check-trials", type=int, default=5,
                        help="trials of the replayed-base check (0: skip)")
    parser.add_argument("--cycle-trials", type=int, default=20,
                        help="whole learned cycles to the truck from 5.2.1 reset poses: "
                             "load, navigate to the slot, unload on the truck (0: skip)")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("runs/bench_forklift_truck"))
    args = parser.parse_args(argv)

    from bop_forklift_adapt.training_config import forklift_training_config
    from bop_forklift_adapt.truck_adaptation import (
        adapt_to_truck,
        evaluate_truck_cycle,
        evaluate_truck_unload,
        learned_run_with_skills,
        replayed_base_skill,
        truck_cycle_plan,
    )
    from bop_forklift_adapt.truck_symbols import plan_is_ordered

    def say(message: str) -> None:
        print(f"  {message}", file=sys.stderr)

    if args.quick:
        args.trials, args.check_trials = min(args.trials, 3), min(args.check_trials, 2)
        args.cycle_trials = min(args.cycle_trials, 2)
        config = forklift_training_config(
            args.seed, small=True,
            diffusion=dict(hidden_dim=64, n_blocks=2, step_embedding_dim=32,
                           training_steps=300, batch_size=128, learning_rate=2e-3),
            termination=dict(window=16, hidden_dim=32, layers=1, heads=2, delta=4,
                             training_steps=150, batch_size=128, learning_rate=2e-3))
    else:  # the networks of the forklift runs: a CI-sized base skill cannot carry a pallet
        config = forklift_training_config(args.seed)
    seconds = {}
    t0 = time.perf_counter()
    learned = learned_run_with_skills(args.run, args.out / "run", config, say)
    seconds["base run + skills"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    adaptation = adapt_to_truck(learned, args.out / "truck_skills", config, seed=args.seed,
                                say=say)
    seconds["demo + residual training"] = time.perf_counter() - t0
    spec = adaptation.skill.spec
    plan, plan_s = truck_cycle_plan(adaptation, learned)
    slot = adaptation.extension.slot
    t0 = time.perf_counter()
    summary, rows = evaluate_truck_unload(adaptation, learned, args.trials, args.seed,
                                          progress=say)
    seconds["trials"] = time.perf_counter() - t0
    cycle = None
    if args.cycle_trials:
        t0 = time.perf_counter()
        cycle = evaluate_truck_cycle(adaptation, learned, args.cycle_trials, args.seed,
                                     progress=say)
        seconds["cycle trials"] = time.perf_counter() - t0
    check = None
    if args.check_trials:
        t0 = time.perf_counter()
        check = evaluate_truck_unload(adaptation, learned, args.check_trials, args.seed,
                                      progress=say, skill=replayed_base_skill(adaptation))
        seconds["replayed-base check"] = time.perf_counter() - t0

    print(f"\ntruck-bed drop-off from 1 demonstration (run {args.run}, seed {args.seed})")
    print(f"demonstration: {adaptation.demonstration.id}, {len(adaptation.demonstration.actions)}"
          f" periods; residual obs {adaptation.skill.residual_layout.dimension_names()}, "
          f"residual action dims {list(spec.action_dims)} (uncovered {spec.uncovered})")
    handover = ", ".join(f"{n} {v:+.3f}" for n, v in zip(
        adaptation.skill.residual_layout.dimension_names(), spec.handover_observation,
        strict=False))
    print(f"residual lead-in: {spec.lead_in_samples} periods, then the base "
          f"{spec.base_operator} takes over at {handover}")
    print(f"slot {slot} = twin of {adaptation.extension.zone}; planned cycle "
          f"({plan_s:.2f} s): {' '.join(plan)}")
    print(f"  drive to the slot before unloading: {plan_is_ordered(plan, slot)}")
    failures = Counter(r.failed_module or "judged" for r in rows if not r.trial.strong)
    print(f"unload on the truck, {args.trials} trials: strong {summary.strong_rate:.2f}, "
          f"soft {summary.soft_rate:.2f}; failures by module {dict(failures)}")
    bed = adaptation.scene.trucks[0].bed_height
    raised = sum(r.peak_lift_m >= bed + 0.02 for r in rows if r.trial.reached)
    print(f"  residual check: forks raised above the bed ({bed:.2f} m) in {raised}/"
          f"{sum(r.trial.reached for r in rows)} trials (peak lifts "
          f"{sorted(round(r.peak_lift_m, 2) for r in rows)})")
    reasons = Counter(r.trial.failure.split(";")[0][:90] for r in rows if not r.trial.strong)
    for reason, count in reasons.most_common(4):
        print(f"  {count} x {reason}")
    if cycle is not None:
        summary, rows = cycle
        failures = Counter(r.failed_module or "judged" for r in rows if not r.trial.strong)
        print(f"whole learned cycle to the truck from 5.2.1 reset poses (sigma 0.4 m, 15 deg), "
              f"{len(rows)} trials: strong {summary.strong_rate:.2f}, soft "
              f"{summary.soft_rate:.2f}; failures by module {dict(failures)}")
        plans = Counter(" ".join(r.plan) for r in rows if r.plan)
        for text, count in plans.most_common(2):
            print(f"  {count} x plan {text}")
        reasons = Counter(r.trial.failure.split(";")[0][:90] for r in rows if not r.trial.strong)
        for reason, count in reasons.most_common(4):
            print(f"  {count} x {reason}")
    if check is not None:
        summary, rows = check
        landed = [r for r in rows if r.trial.outcome is not None and r.trial.outcome.done]
        moved = sorted(round(r.trial.outcome.displacement_m, 2) for r in landed)
        print(f"check, base replaced by an open-loop replay of the demonstration + learned "
              f"residual, {len(rows)} trials: on the bed (resting, forks out) "
              f"{len(landed)}, strong {summary.strong_rate:.2f}, soft {summary.soft_rate:.2f}, "
              f"displacements {moved} m, peak lifts "
              f"{sorted(round(r.peak_lift_m, 2) for r in rows)}")
    print("seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in seconds.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
