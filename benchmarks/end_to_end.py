"""End to end on the simulated slider panel: success rate and where the time goes.

Usage::

    .venv/bin/python benchmarks/end_to_end.py               # 4 demos per transition, 50 episodes
    .venv/bin/python benchmarks/end_to_end.py --quick       # CI size: 2 per transition, 10 episodes
    .venv/bin/python benchmarks/end_to_end.py --seeds 0 1 2 # spread over training seeds

The pipeline is the real one (``tests/platforms`` provides the platform and the scripted
operator): single-skill demonstrations -> graph (reference annotator) -> ASP domain ->
skill training (``TrainingConfig.small``, or the paper's model sizes with
``--paper-size``) -> executor with state checks. Every episode is a task that needs two
operators in an order no demonstration shows ("slider x on" -> "slider y on"), from a
freshly drawn scene. Printed per seed: success rate, replans, failures by module, seconds
for graph / ASP / training, seconds per episode and milliseconds per control step
(policy, termination, perception, oracle and simulation together). Torch runs with
``--threads`` threads (default 1: stable numbers on a shared machine).
"""

from __future__ import annotations

import argparse
import collections
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def run_seed(seed: int, repeats: int, episodes: int, paper_size: bool, root: Path) -> dict:
    from platforms.operator_model import demonstration_set, vocabulary
    from platforms.slider_panel import ENTITY_LABELS, SliderPanel

    from bop_core.abstraction.solver import ASPAbstractionSolver
    from bop_core.abstraction.types import AbstractionBounds
    from bop_core.executor import Executor, ExecutorConfig, SnapshotStateEvaluator, rename_atoms
    from bop_core.graph.construction import build_graph
    from bop_core.graph.reference_annotator import ReferenceAnnotator
    from bop_core.segmentation import SegmentationConfig
    from bop_core.training import TrainingConfig, load_skill_library, train_skills

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    demos = demonstration_set(repeats=repeats, seed=seed)
    graph, _ = build_graph(demos, ReferenceAnnotator(), vocabulary(), name="panel")
    timings["graph_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    abstraction = ASPAbstractionSolver(threads=1).solve(
        [graph], AbstractionBounds(num_objects=len(ENTITY_LABELS)), time_limit_s=120)
    timings["asp_s"] = time.perf_counter() - t0
    segmentation = SegmentationConfig(min_size=5, min_variance_fraction=0.05)
    if paper_size:
        config = TrainingConfig(seed=seed, segmentation=segmentation, phase_overlap=4,
                                termination={"delta": 4}, threads=1)
    else:
        config = TrainingConfig.small(seed=seed, segmentation=segmentation, phase_overlap=4)
    t0 = time.perf_counter()
    train_skills(demos, abstraction, graph, root / f"skills_{seed}", config, progress=False)
    timings["training_s"] = time.perf_counter() - t0
    library = load_skill_library(root / f"skills_{seed}")
    rho = library.manifest.object_entities
    states = abstraction.node_states[graph.name]
    node_of = {tuple(n.metadata["ground_truth_state"]): k for k, n in graph.nodes.items()}

    def state_with(on: str):
        return rename_atoms(states[node_of[(f"(on {on})",)]], rho)

    platform = SliderPanel()
    evaluator = SnapshotStateEvaluator(platform.snapshot, ReferenceAnnotator(), graph, states,
                                       demos, rho, hints=vocabulary().hints)
    executor = Executor.from_library(platform, library, state_evaluator=evaluator,
                                     config=ExecutorConfig(operator_step_limit=400))
    sliders = list(ENTITY_LABELS)
    tasks = [(a, b) for a in sliders for b in sliders if a != b]
    successes, replans, steps, durations = 0, 0, 0, []
    failures: collections.Counter[str] = collections.Counter()
    for episode in range(episodes):
        first, second = tasks[episode % len(tasks)]
        platform.reset(100_000 + 1000 * seed + episode, on=first)
        started = time.perf_counter()
        outcome = executor.run(state_with(second), state_with(first))
        durations.append(time.perf_counter() - started)
        ok = outcome.success and platform.simulator.scene.ground_truth_state() == (
            f"(on {second})",)
        successes += ok
        replans += outcome.replans
        steps += outcome.steps
        if not ok:
            failures[outcome.failed_module or "wrong final state"] += 1
    return {"seed": seed, "demonstrations": len(demos), "success": successes / episodes,
            "episodes": episodes, "replans": replans, "failures": dict(failures),
            "episode_s": statistics.mean(durations),
            "ms_per_step": 1000.0 * sum(durations) / max(steps, 1), **timings}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="CI size")
    parser.add_argument("--repeats", type=int, default=4,
                        help="demonstrations per symbolic transition (6 transitions)")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--paper-size", action="store_true",
                        help="the paper's model sizes (slow on a CPU)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if args.quick:
        args.repeats, args.episodes = 2, 10
    import torch

    torch.set_num_threads(args.threads)
    print(f"slider panel end to end: {args.repeats} demonstrations per transition, "
          f"{args.episodes} episodes per seed, torch threads {args.threads}, "
          f"{'paper-size' if args.paper_size else 'small'} models")
    rows = []
    with tempfile.TemporaryDirectory(prefix="bop-e2e-") as tmp:
        for seed in args.seeds:
            row = run_seed(seed, args.repeats, args.episodes, args.paper_size, Path(tmp))
            rows.append(row)
            print(f"seed {seed}: success {row['success']:.0%} over {row['episodes']} episodes "
                  f"({row['demonstrations']} demonstrations), replans {row['replans']}, "
                  f"failures {row['failures'] or 'none'}; graph {row['graph_s']:.1f} s, "
                  f"ASP {row['asp_s']:.1f} s, training {row['training_s']:.1f} s, "
                  f"{row['episode_s']:.2f} s per episode, {row['ms_per_step']:.1f} ms per "
                  "control step")
    if len(rows) > 1:
        print(f"mean success over {len(rows)} seeds: "
              f"{statistics.mean(r['success'] for r in rows):.0%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
