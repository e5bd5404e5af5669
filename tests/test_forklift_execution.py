"""The Executor (Algorithm 1) drives the forklift: grounding on the iSAM2 map and the site
map, the oracle observation from the estimated fork tip, a replayed skill, the true state.

The skill is a replay SkillPolicy: it returns a recorded load demonstration's control
references in order and terminates when they are used up, so the test checks the
platform side of execution (perception, grounding, action path, state checks, stop)
without training.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from bop_forklift_adapt.control.reference import REFERENCE_NAMES
from bop_forklift_adapt.platform import ForkliftExecutionPlatform
from bop_forklift_adapt.sim.actuators import ForkState
from bop_forklift_adapt.sim.vehicle import VehicleState
from bop_forklift_adapt.world import SceneSpec
from platforms.forklift_replay import DOMAIN, ReplaySkill, record_load_demo

from bop_core.executor import Executor, OperatorSkill
from bop_core.oracle import build_layout, reduce_action
from bop_core.planning.model import Atom


@pytest.fixture(scope="module")
def load_demo():
    return record_load_demo()


def test_executor_loads_the_pallet_with_a_replayed_skill(load_demo, tmp_path):
    platform = ForkliftExecutionPlatform(scene=SceneSpec.model_validate(
        load_demo.metadata["scene"]))
    truth = load_demo.start.metadata["truth"]
    platform.reset(seed=2, start=VehicleState(**truth["vehicle"]),
                   forks=ForkState(**truth["forks"]))
    platform.settle(3)  # let the map confirm the pallet in view
    assert platform.evaluate_state() == {Atom("forklift_at", ("site_pallet_a",)),
                                         Atom("at", ("pallet_a", "site_pallet_a")),
                                         Atom("at", ("pallet_b", "zone_2"))}
    layout = build_layout(DOMAIN.action("load_pallet"), action_demonstrations=[
        load_demo.actions], action_names=REFERENCE_NAMES)
    skill = ReplaySkill(reduce_action(layout, load_demo.actions))
    executor = Executor(platform, DOMAIN, {"load_pallet": OperatorSkill(skill, layout)},
                        load_demo.metadata["entity_labels"],
                        relation_evaluators=platform.relation_evaluators(), run_dir=tmp_path)
    outcome = executor.run(["(loaded_pallet pallet_a)"], name="load_a")
    assert outcome.success, outcome.reason
    assert outcome.plans == [["(load_pallet pallet_a site_pallet_a)"]]
    assert outcome.steps == len(load_demo.actions)
    assert outcome.operators[0].effects_confirmed
    # the true state after the run: pallet_a is on the forks, pallet_b untouched
    assert platform.evaluate_state() == {Atom("forklift_at", ("site_pallet_a",)),
                                         Atom("loaded_pallet", ("pallet_a",)),
                                         Atom("at", ("pallet_b", "zone_2"))}
    assert platform.simulator.pallet("pallet_a").carried
    assert platform.stopped and platform.stop_calls == 1
    log = [json.loads(line) for line in (tmp_path / "execution.jsonl").read_text().splitlines()]
    grounding = next(r for r in log if r["kind"] == "grounding")
    mapped = [track for track, entity in grounding["rho"].items() if entity == "pallet_a"]
    assert mapped and mapped[0].startswith("pallet_"), "pallet_a grounded on the iSAM2 map"
    assert grounding["rho"]["site_pallet_a"] == "site_pallet_a"
    # the oracle saw the pallet ahead of the estimated fork tip at the start (eq. 22)
    first = skill.observations[0]
    expected = (load_demo.observations["pose.pallet_a"][0, :3]
                - load_demo.observations["ee_pose"][0, :3])
    assert np.linalg.norm(first[:3] - expected) < 0.15
