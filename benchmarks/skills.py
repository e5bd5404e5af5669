"""Skill-learning figures on CPU: training time, action latency, termination latency, memory.

Usage::

    .venv/bin/python benchmarks/skills.py            # the full figures (a few minutes)
    .venv/bin/python benchmarks/skills.py --quick    # CI size: short training, same code

What it measures, on a synthetic reaching skill at the control-reference level (the
ego-centric observation is the target pose relative to the end effector, ``(6,)``:
metres and rotation-vector radians; the action is the end-effector displacement per step,
``(6,)``, in the same units; an expert moves with a saturated proportional law and dwells
after arrival, which is the breakpoint):

- seconds to train one diffusion sub-policy on ``--demos`` demonstrations at K = 10 and
  K = 25 with the default config;
- milliseconds per ``select_action`` at K = 10 and K = 25 (batch 1, no action chunking);
- seconds to train the termination predictor at the paper's size (W = 50, d_h = 128,
  L = 3, 4 heads) and milliseconds per ``probability`` call on a full window;
- closed-loop success of the learned one-phase skill automaton on held-out starts
  (terminated by its predictor within the distance the expert covers in the half label
  window before arrival, ``SUCCESS_RADIUS``), and termination precision / recall within
  the delta-window on held-out demonstrations;
- peak memory: ``tracemalloc`` while re-training the K = 10 sub-policy and running it
  (Python-heap allocations only; torch's tensor storage is not traced; measured in a
  separate pass because tracing slows every timing above) and ``ru_maxrss`` (the whole
  process, including torch).

By default torch uses one thread (``--threads 1``) so numbers are stable on a shared
machine; pass ``--threads N`` to use more.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import time
import tracemalloc
from dataclasses import dataclass

import numpy as np

APPROACH_GAIN = 0.3  # 1/step: fraction of the remaining offset commanded per step
MAX_STEP = 0.005  # m (or rad) per step: saturation of the expert's displacement
ARRIVAL = 0.01  # m: the approach ends when the position offset is below this
DWELL_STEPS = 20  # steps the expert holds still after arrival
DELTA = 10  # label window of the termination predictor, steps
# Success radius of the closed-loop check: the labels are centred on the arrival, so the
# predictor is taught to fire up to DELTA // 2 steps early, when the expert is still up to
# DELTA // 2 saturated steps (MAX_STEP on each of 3 axes) away from the arrival radius.
SUCCESS_RADIUS = ARRIVAL + (DELTA // 2) * MAX_STEP * 3 ** 0.5 + 0.005


@dataclass
class ReachDemonstration:
    observations: np.ndarray  # (T, 6) target pose relative to the end effector
    actions: np.ndarray  # (T, 6) end-effector displacement per step
    arrival: int  # breakpoint: first step of the dwell


def expert_action(relative: np.ndarray, rng: np.random.Generator, noise: float) -> np.ndarray:
    """Saturated proportional displacement towards the target, plus Gaussian noise."""
    return np.clip(APPROACH_GAIN * relative, -MAX_STEP, MAX_STEP) + noise * rng.standard_normal(6)


def random_start(rng: np.random.Generator) -> np.ndarray:
    position = rng.uniform(0.2, 0.5, 3) * rng.choice([-1.0, 1.0], 3)
    rotation = rng.uniform(-0.3, 0.3, 3)
    return np.concatenate([position, rotation])


def reach_demonstration(rng: np.random.Generator) -> ReachDemonstration:
    relative = random_start(rng)
    observations, actions = [], []
    while np.linalg.norm(relative[:3]) >= ARRIVAL and len(actions) < 1000:
        action = expert_action(relative, rng, noise=0.001)
        observations.append(relative.copy())
        actions.append(action)
        relative = relative - action
    arrival = len(actions)
    for _ in range(DWELL_STEPS):
        observations.append(relative.copy())
        actions.append(0.0005 * rng.standard_normal(6))
        relative = relative - actions[-1]
    return ReachDemonstration(np.array(observations), np.array(actions), arrival)


def time_calls(fn, argument, calls: int) -> float:
    """Median milliseconds per call of ``fn(argument)`` after a short warm-up."""
    for _ in range(5):
        fn(argument)
    samples = []
    for _ in range(calls):
        start = time.perf_counter()
        fn(argument)
        samples.append((time.perf_counter() - start) * 1000.0)
    return statistics.median(samples)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--demos", type=int, default=10, help="training demonstrations")
    parser.add_argument("--held-out", type=int, default=10, help="held-out starts / demos")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true",
                        help="CI size: a few training steps (figures not representative)")
    args = parser.parse_args(argv)

    import torch

    from bop_core.skills import (
        DiffusionPolicyConfig,
        DiffusionSubPolicy,
        SkillAutomaton,
        SkillPhase,
        TerminationConfig,
        TerminationPredictor,
        evaluate_termination,
        phase_termination_sequence,
    )

    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    train = [reach_demonstration(rng) for _ in range(args.demos)]
    held_out = [reach_demonstration(rng) for _ in range(args.held_out)]
    obs = np.concatenate([d.observations[:d.arrival] for d in train])
    act = np.concatenate([d.actions[:d.arrival] for d in train])
    diffusion_steps = 150 if args.quick else None
    termination_steps = 20 if args.quick else None

    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s)"
          f"{' (--quick: short training)' if args.quick else ''}")
    print(f"{args.demos} demonstrations, {len(obs)} approach samples "
          f"(observation 6, action 6)")

    rows: list[tuple[str, str]] = []
    policies: dict[int, DiffusionSubPolicy] = {}
    for k in (10, 25):
        config = DiffusionPolicyConfig(denoising_steps=k, layout={"benchmark": "reach"},
                                       **({"training_steps": diffusion_steps}
                                          if diffusion_steps else {}))
        policy = DiffusionSubPolicy(config)
        history = policy.fit(obs, act, seed=args.seed)
        policies[k] = policy
        rows.append((f"diffusion K={k}: training seconds ({history.steps} steps; target < 60)",
                     f"{history.seconds:.1f}"))
    for k, policy in policies.items():
        ms = time_calls(policy.select_action, held_out[0].observations[0], 200)
        target = "; target < 5" if k == 10 else ""
        rows.append((f"diffusion K={k}: ms per action (median{target})", f"{ms:.2f}"))

    term_config = TerminationConfig(delta=DELTA, layout={"benchmark": "reach"},
                                    **({"training_steps": termination_steps}
                                       if termination_steps else {}))
    predictor = TerminationPredictor(term_config)
    sequences = [phase_termination_sequence(d.observations, [d.arrival], 0, DELTA)
                 for d in train]
    term_history = predictor.fit(sequences, seed=args.seed)
    rows.append((f"termination (W=50, d_h=128, L=3): training seconds "
                 f"({term_history.steps} steps)", f"{term_history.seconds:.1f}"))
    window = held_out[0].observations[:50]
    rows.append(("termination: ms per call (full window, median)",
                 f"{time_calls(predictor.probability, window, 200):.2f}"))
    score = evaluate_termination(predictor, [d.observations for d in held_out],
                                 [[d.arrival] for d in held_out], DELTA)
    rows.append((f"termination: precision / recall within +-{DELTA} steps (held out)",
                 f"{score.precision:.2f} / {score.recall:.2f}"))

    automaton = SkillAutomaton([SkillPhase(policy=policies[10], termination=predictor,
                                           max_steps=400, name="approach")])
    successes, errors, fired = 0, [], 0
    eval_rng = np.random.default_rng(args.seed + 1)
    for _ in range(args.held_out):
        relative = random_start(eval_rng)
        history = [relative]
        automaton.reset()
        while not automaton.done:  # Algorithm 1: observe, act, update, check beta(H_t)
            relative = relative - automaton.select_action(relative)
            history.append(relative)
            automaton.termination(np.array(history))
        error = float(np.linalg.norm(relative[:3]))
        errors.append(error)
        fired += not automaton.timed_out
        successes += error < SUCCESS_RADIUS and not automaton.timed_out
    rows.append((f"automaton K=10 on {args.held_out} held-out starts: success "
                 f"(|offset| < {SUCCESS_RADIUS:.3f} m at termination)",
                 f"{successes}/{args.held_out}"))
    rows.append(("automaton: terminated by predictor (not by step limit)",
                 f"{fired}/{args.held_out}"))
    rows.append(("automaton: median final offset, m", f"{statistics.median(errors):.4f}"))

    tracemalloc.start()
    traced = DiffusionSubPolicy(policies[10].config)
    traced.fit(obs, act, seed=args.seed)
    for row in held_out[0].observations[:100]:
        traced.select_action(row)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rows.append(("peak memory, tracemalloc (Python heap, fit + 100 actions), MiB",
                 f"{peak / 2**20:.1f}"))
    rss_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    rows.append(("peak memory, ru_maxrss (process), MiB", f"{rss_kib / 1024:.1f}"))

    width = max(len(name) for name, _ in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
