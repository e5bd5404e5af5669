"""A symbolic forklift scenario: skill demonstrations drawn from the paper's forklift task.

The ground truth is the shipped PDDL task ``forklift_2p2l`` (2 pallets, 2 locations, paper
6.1.2). Each demonstration is one skill execution between two true states: the start and
end snapshots are schematic top-view renderings of the state (96 x 64 RGB: locations as
grey bays, pallets as brown squares, the forklift as a yellow block, a carried pallet on
its forks) carrying the true state as ground truth for the reference annotator; the
control trajectory is a schematic control-reference profile for the skill (metres for
``dx``/``dy``, metres for the fork ``lift``). It exercises graph construction, the ASP
abstraction and planning; the physical forklift simulator is a separate platform plugin.
"""

from __future__ import annotations

import numpy as np

from bop_core.data.annotation import SkillVocabulary
from bop_core.data.demonstration import Demonstration, Snapshot
from bop_core.planning.domains import load_task
from bop_core.planning.model import State
from bop_core.planning.state_space import state_space

#: true action name -> the user's skill name
SKILL_OF_ACTION = {"move": "navigate", "load": "load_pallet", "unload": "unload_pallet"}
HINTS = ("The definition of a state is primarily set by the number of pallets in the scene, "
         "the agent location and whether a pallet is currently loaded.")


def vocabulary() -> SkillVocabulary:
    return SkillVocabulary(skills=sorted(SKILL_OF_ACTION.values()), hints=HINTS)


def render_state(state: State, locations: list[str], pallets: list[str],
                 rng: np.random.Generator | None = None) -> np.ndarray:
    """Schematic top view of ``state`` (uint8, 64 x 96 x 3) with slight pixel noise."""
    img = np.full((64, 96, 3), 235, np.uint8)
    at_forklift = next(a.args[0] for a in state if a.predicate == "forklift_at")
    for k, loc in enumerate(locations):
        x0 = 8 + k * 48
        img[8:40, x0:x0 + 32] = (180, 180, 180)
        stacked = [a.args[0] for a in state if a.predicate == "at" and a.args[1] == loc]
        for j, pallet in enumerate(sorted(stacked)):
            shade = 120 + 40 * pallets.index(pallet)
            img[12 + j * 12:20 + j * 12, x0 + 4:x0 + 14] = (shade, 80, 30)
        if loc == at_forklift:
            img[44:58, x0 + 8:x0 + 24] = (240, 200, 20)
            loaded = [a.args[0] for a in state if a.predicate == "loaded_pallet"]
            if loaded:
                shade = 120 + 40 * pallets.index(loaded[0])
                img[40:46, x0 + 10:x0 + 22] = (shade, 80, 30)
    if rng is not None:
        noise = rng.integers(-6, 7, size=img.shape)
        img = np.clip(img.astype(int) + noise, 0, 255).astype(np.uint8)
    return img


def _trajectory(skill: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    steps = int(rng.integers(18, 26))
    times = np.arange(steps) * 0.1
    actions = np.zeros((steps, 3))
    if skill == "navigate":
        direction = rng.choice([-1.0, 1.0])
        actions[:, 0] = direction * (0.25 + 0.05 * rng.standard_normal(steps))
        actions[:, 1] = 0.02 * rng.standard_normal(steps)
    else:
        sign = 1.0 if skill == "load_pallet" else -1.0
        half = steps // 2
        actions[:half, 0] = 0.1
        actions[half:, 2] = sign * 0.05
    return times, actions


def generate_demonstrations(per_skill: int, seed: int = 0, task: str = "forklift_2p2l"
                            ) -> list[Demonstration]:
    """``per_skill`` demonstrations of each skill from distinct true transitions where it can.

    Transitions are drawn without replacement per skill until all are covered, then with
    replacement (an operator repeating a skill from a state already shown).
    """
    rng = np.random.default_rng(seed)
    domain, problem = load_task(task)
    graph, truth = state_space(domain, problem)
    locations = sorted({a.args[0] for s in truth.values() for a in s
                        if a.predicate in ("forklift_at", "free_location")})
    pallets = sorted({a.args[0] for s in truth.values() for a in s
                      if a.predicate in ("at", "loaded_pallet")})
    demos: list[Demonstration] = []
    for action, skill in SKILL_OF_ACTION.items():
        edges = [e for e in graph.edges if e.label == action]
        order = list(rng.permutation(len(edges)))
        while len(order) < per_skill:
            order.append(int(rng.integers(len(edges))))
        for k, index in enumerate(order[:per_skill]):
            edge = edges[index]
            times, actions = _trajectory(skill, rng)
            start, end = truth[edge.source], truth[edge.target]

            def snap(state, t):
                return Snapshot(image=render_state(state, locations, pallets, rng), time=t,
                                ground_truth={"state": tuple(sorted(map(str, state)))})

            frames = [render_state(start if i < 5 else end, locations, pallets, rng)
                      for i in range(10)]
            demos.append(Demonstration(
                id=f"{skill}_{k:02d}", times=times, actions=actions,
                observations={"forklift_xy": np.cumsum(actions[:, :2], axis=0)},
                start=snap(start, 0.0), end=snap(end, float(times[-1])), frames=frames,
                metadata={"action_names": ["dx", "dy", "lift"], "units": "m",
                          "scenario": "forklift-symbolic"},
                ground_truth={"skill": skill, "source_node": edge.source,
                              "target_node": edge.target}))
    order = rng.permutation(len(demos))
    return [demos[i] for i in order]


class ForkliftSymbolicScenario:
    """``bop demo forklift-symbolic``: the symbolic lane on schematic forklift demos.

    Demonstrations of the paper's forklift task (2 pallets, 2 locations) with schematic
    snapshots -> annotator (the reference annotator optionally with the paper's measured
    VLM error rates) -> graph -> bisimulation -> ASP domain -> verification -> plans,
    including the 8-operator two-pallet, two-zone task of paper 5.2.2 on a larger
    instance that no demonstration shows.
    """

    name = "forklift-symbolic"
    description = "Schematic forklift demos (2 pallets, 2 locations): graph, ASP, plans"

    def run(self, out_dir, options, progress):
        from bop_core.data.demonstration import save_demonstrations
        from bop_core.pipeline import run_symbolic_pipeline
        from bop_core.planning.state_space import state_space
        from bop_core.plugins import load_backend
        from bop_core.scenarios.base import ScenarioResult

        time_limit = options.time_limit_s or 180.0
        if options.quick:
            time_limit = min(time_limit, 90.0)
        demos = generate_demonstrations(options.demos_per_skill or 16, seed=options.seed)
        save_demonstrations(demos, out_dir / "demonstrations")
        kwargs = dict(options.annotator_options)
        if options.annotator == "reference":
            kwargs.setdefault("seed", options.seed)
        backend = load_backend("annotator", options.annotator, **kwargs)

        true_domain, long_task = load_task("forklift_long_horizon")
        big_graph, big_truth = state_space(true_domain, long_task)
        # the larger task's transitions carry the user's skill names, as the graph does
        for edge in big_graph.edges:
            edge.label = SKILL_OF_ACTION[edge.label]
        big_graph.labels = [SKILL_OF_ACTION[lab] for lab in big_graph.labels]
        wanted = {str(a) for a in long_task.goal} | {"(forklift_at zone2)"}
        goal = next(n for n, s in sorted(big_truth.items()) if wanted <= {str(a) for a in s})

        def snapshot_with(*atoms: str):
            """Pick the graph node whose snapshot shows ``atoms`` (the user's choice)."""
            def pick(graph) -> int:
                return next(n for n, node in sorted(graph.nodes.items())
                            if set(atoms) <= set(node.metadata.get("ground_truth_state", ())))
            return pick

        # swap the two pallets (forklift starts at o3 with pallet o1, o2 at o4)
        swap = ("swap_pallets", None,
                snapshot_with("(at o1 o3)", "(at o2 o4)", "(forklift_at o3)",
                              "(free_forklift)"),
                snapshot_with("(at o1 o4)", "(at o2 o3)", "(forklift_at o3)",
                              "(free_forklift)"))
        tasks = [swap, ("long_horizon_two_pallets_two_zones", big_graph, 0, goal)]
        summary = run_symbolic_pipeline(demos, vocabulary(), backend, out_dir,
                                        time_limit_s=time_limit, tasks=tasks,
                                        progress=progress)
        return ScenarioResult(report=str(out_dir / "report.html"), ok=summary.verified,
                              failure="" if summary.verified else
                              "the learned domain did not pass verification",
                              summary=summary.model_dump(mode="json"))
