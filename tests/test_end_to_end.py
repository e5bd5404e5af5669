"""End to end on the slider panel: learn from single-skill demonstrations, solve new tasks.

The real pipeline, no stand-ins: scripted operator demonstrations (12 per skill, each one
skill in a freshly drawn scene) -> graph through the reference annotator -> ASP domain ->
rho of the training scene from the edge groundings -> oracle layouts -> segmentation ->
diffusion sub-policies and termination predictors -> executor with state checks through
the annotator. The tasks ("slider x is on" -> "slider y is on") need two operators in an
order the interlock dictates (switch x off, then y on); no demonstration shows more than
one skill, and every episode draws new housing positions and a new start pose.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from platforms.operator_model import demonstration_set, vocabulary
from platforms.slider_panel import ENTITY_LABELS, PanelScene, SliderPanel

from bop_core.abstraction.solver import ASPAbstractionSolver
from bop_core.abstraction.types import Abstraction, AbstractionBounds
from bop_core.data.demonstration import Demonstration
from bop_core.executor import Executor, ExecutorConfig, SnapshotStateEvaluator, rename_atoms
from bop_core.graph.construction import build_graph
from bop_core.graph.model import TransitionGraph
from bop_core.graph.reference_annotator import ReferenceAnnotator
from bop_core.segmentation import SegmentationConfig
from bop_core.training import SkillLibrary, TrainingConfig, load_skill_library, train_skills

EPISODES = 20
REQUIRED_SUCCESS = 0.85
SLIDERS = list(ENTITY_LABELS)
TASKS = [(a, b) for a in SLIDERS for b in SLIDERS if a != b]


@dataclass
class LearnedSystem:
    demos: list[Demonstration]
    graph: TransitionGraph
    abstraction: Abstraction
    library: SkillLibrary
    timings: dict[str, float]


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    timings = {}
    t0 = time.perf_counter()
    demos = demonstration_set(repeats=4, seed=0)
    graph, review = build_graph(demos, ReferenceAnnotator(), vocabulary(), name="panel")
    assert not review.pending()
    timings["graph"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    abstraction = ASPAbstractionSolver(threads=1).solve(
        [graph], AbstractionBounds(num_objects=len(SLIDERS)), time_limit_s=60)
    timings["asp"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    config = TrainingConfig.small(
        segmentation=SegmentationConfig(min_size=5, min_variance_fraction=0.05),
        phase_overlap=4)
    out = tmp_path_factory.mktemp("skills")
    train_skills(demos, abstraction, graph, out, config, progress=False)
    timings["training"] = time.perf_counter() - t0
    yield LearnedSystem(demos, graph, abstraction, load_skill_library(out), timings)
    torch.set_num_threads(previous)


def node_state(system: LearnedSystem, on: str):
    """The valuation of the training node where ``on`` is switched on (the user picks a
    training snapshot as start or goal, paper 4.5.1), in entity names."""
    truth = (f"(on {on})",)
    nodes = [k for k, n in system.graph.nodes.items()
             if tuple(n.metadata["ground_truth_state"]) == truth]
    assert len(nodes) == 1
    states = system.abstraction.node_states[system.graph.name]
    return rename_atoms(states[nodes[0]], system.library.manifest.object_entities)


def test_everything_was_learned_from_single_skill_demonstrations(system):
    assert len(system.demos) == 24
    assert all(len(d.metadata["entities"]) == 1 for d in system.demos)
    assert {d.ground_truth["skill"] for d in system.demos} == {"switch_on", "switch_off"}
    assert len(system.graph.nodes) == 4 and len(system.graph.edges) == 6
    assert sorted(a.name for a in system.library.domain.actions) == ["switch_off",
                                                                     "switch_on"]
    assert sorted(system.library.manifest.object_entities.values()) == SLIDERS
    for record in system.library.manifest.operators.values():
        assert record.phases == 4 and record.entities == ("?x1",)


def test_new_tasks_from_unseen_positions_succeed(system, tmp_path):
    platform = SliderPanel()
    evaluator = SnapshotStateEvaluator(
        platform.snapshot, ReferenceAnnotator(), system.graph,
        system.abstraction.node_states[system.graph.name], system.demos,
        system.library.manifest.object_entities, hints=vocabulary().hints)
    executor = Executor.from_library(platform, system.library, state_evaluator=evaluator,
                                     config=ExecutorConfig(operator_step_limit=400))
    demo_scenes = [PanelScene.from_metadata(d.metadata["scene"]) for d in system.demos]
    results = []
    started = time.perf_counter()
    for episode in range(EPISODES):
        first, second = TASKS[episode % len(TASKS)]
        platform.reset(1000 + episode, on=first)
        scene = platform.simulator.scene
        nearest = min(max(float(np.linalg.norm(scene.sliders[s].position
                                               - demo.sliders[s].position)) for s in SLIDERS)
                      for demo in demo_scenes)
        assert nearest > 0.01, "the episode must not replay a demonstrated scene"
        outcome = executor.run(node_state(system, second), node_state(system, first),
                               name=f"episode_{episode}")
        truth = platform.simulator.scene.ground_truth_state()
        results.append(outcome.success and truth == (f"(on {second})",))
        assert outcome.plans[0] == [f"(switch_off {first})", f"(switch_on {second})"]
        assert platform.stopped
    seconds = time.perf_counter() - started
    rate = sum(results) / EPISODES
    print(f"\nslider panel, {EPISODES} episodes of new two-operator tasks from unseen "
          f"positions: success rate {rate:.0%} ({sum(results)}/{EPISODES}); timings (s): "
          + ", ".join(f"{k} {v:.1f}" for k, v in system.timings.items())
          + f", execution {seconds:.1f}")
    assert rate >= REQUIRED_SUCCESS
