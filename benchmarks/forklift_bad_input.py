"""Bad input on the learned forklift: who is blamed, and is the platform stopped?

Usage::

    .venv/bin/python benchmarks/forklift_bad_input.py                 # learns a run first
    .venv/bin/python benchmarks/forklift_bad_input.py --run DIR --quick

Starts from a finished learning run (``--run``, copied to ``--out`` and given small
trained skills if it has none). Each scenario resets the forklift in front of
``pallet_a`` (the nominal approach pose), lets the iSAM2 map confirm the pallets, installs
the :class:`~bop_forklift_adapt.perception_watchdog.PerceptionWatchdog` and runs the
:class:`~bop_core.executor.Executor` with the learned skills toward the cycle goal
(``pallet_a`` at ``zone_1``), with the simulator's true state read through the training
snapshots as state evaluator (as in the cycle experiment):

- ``nominal``: no fault (what the learned skills do; for comparison);
- ``unreachable goal``: the cycle goal plus a learned atom no action can make true
  (delete-relaxed reachability from the start state);
- ``two pallets, one zone``: both pallets on ``zone_1`` (union of two training
  snapshots), a physically impossible goal the learned predicates may not rule out;
- ``pallet moved``: ``pallet_a`` moved 1.5 m sideways after the map was built; the
  executor gets the state shown before the move (the truth evaluator cannot recognise
  a misplaced pallet and returns nothing, so the run relies on perception);
- ``detector dropout``: the detector's range set to zero 5 periods into the first skill.

Printed: one row per scenario (failed module, stopped, commands sent, reason) and the
seconds.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, default=None,
                        help="a finished learning run to start from (default: learn one)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="tiny networks if training")
    parser.add_argument("--step-limit", type=int, default=1500)
    parser.add_argument("--out", type=Path, default=Path("runs/bench_forklift_bad_input"))
    args = parser.parse_args(argv)

    from bop_forklift_adapt.bad_input import (
        disable_detector,
        inject_after,
        move_pallet,
        run_scenario,
        table,
        two_pallets_one_zone,
        unreachable_goal,
    )
    from bop_forklift_adapt.evaluation import ResetDistribution
    from bop_forklift_adapt.experiments import TrueStateEvaluator, cycle_truths
    from bop_forklift_adapt.perception_watchdog import PerceptionWatchdog
    from bop_forklift_adapt.platform import ForkliftExecutionPlatform
    from bop_forklift_adapt.sim.actuators import vehicle_pose_for_tip
    from bop_forklift_adapt.training_config import forklift_training_config
    from bop_forklift_adapt.truck_adaptation import learned_run_with_skills

    from bop_core.errors import BopError
    from bop_core.executor import Executor, ExecutorConfig, OperatorSkill

    began = time.perf_counter()
    config = forklift_training_config(args.seed, small=True)
    if args.quick:
        config = config.model_copy(update={
            "diffusion": {**config.diffusion, "training_steps": 300},
            "termination": {**config.termination, "training_steps": 150}})
    learned = learned_run_with_skills(args.run, args.out / "run", config,
                                      lambda m: print(f"  {m}", file=sys.stderr))
    library = learned.library
    platform = ForkliftExecutionPlatform(learned.scene)
    watchdog = PerceptionWatchdog.install(platform)
    skills = {name: OperatorSkill(policy=library.automaton(name), layout=library.layout(name))
              for name in library.manifest.operators}
    evaluator = TrueStateEvaluator(platform, learned)
    executor = Executor(platform, library.domain, skills, library.manifest.entity_labels,
                        state_evaluator=evaluator,
                        relation_evaluators=platform.relation_evaluators(),
                        config=ExecutorConfig(operator_step_limit=args.step_limit,
                                              max_replans=2, log_observations=False))
    _, goal_truth = cycle_truths(learned, "pallet_a", "zone_1")
    goal = learned.node_state(goal_truth)
    tip = ResetDistribution().nominal_tip(learned.scene, "pallet_a")

    def fresh() -> frozenset:
        platform.reset(seed=args.seed, start=vehicle_pose_for_tip(
            tip, platform.simulator.config.forks))
        platform.settle(5)
        watchdog.reset()
        state = evaluator.evaluate_state()
        if state is None:
            raise SystemExit(f"the start state {sorted(evaluator.last_truth or ())} is not a "
                             "training snapshot")
        return state

    rows = []
    state = fresh()
    rows.append(run_scenario("nominal", executor, goal, initial_state=state))
    state = fresh()
    objects = sorted(library.manifest.entity_labels)
    skipped = []
    try:
        impossible = unreachable_goal(library.domain, objects, state, goal)
    except BopError as exc:  # a learned domain in which every atom is reachable
        skipped.append(("unreachable goal", str(exc)))
    else:
        rows.append(run_scenario("unreachable goal", executor, impossible,
                                 initial_state=state))
    state = fresh()
    rows.append(run_scenario("two pallets, one zone", executor,
                             two_pallets_one_zone(learned), initial_state=state))
    state = fresh()
    move_pallet(platform.simulator, "pallet_a", 0.0, 1.5)
    rows.append(run_scenario("pallet moved", executor, goal, initial_state=state))
    state = fresh()
    counter = inject_after(platform, 5, disable_detector)
    rows.append(run_scenario("detector dropout", executor, goal, initial_state=state,
                             counter=counter))
    platform.simulator.detector.params = platform.simulator.config.detector

    print(f"\nbad input on the learned forklift (run {args.run}, seed {args.seed})")
    print(table(rows))
    for row in rows:
        print(f"  {row.scenario}: plan {row.plan}, {row.seconds:.1f} s")
    for scenario, reason in skipped:
        print(f"  {scenario}: not run ({reason[:200]})")
    print(f"seconds: {time.perf_counter() - began:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
