"""Operator demonstrations: control-reference level, snapshots, ground truth, round trip."""

from __future__ import annotations

import numpy as np
import pytest
from bop_forklift_adapt.demonstrations import (
    OperatorVariability,
    jittered_scene,
    random_start,
    record_episode,
    vocabulary,
)
from bop_forklift_adapt.sim.simulator import ForkliftSimulator
from bop_forklift_adapt.world import default_scene

from bop_core.data.demonstration import load_demonstrations, save_demonstrations


@pytest.fixture(scope="module")
def episode():
    rng = np.random.default_rng(0)
    v = OperatorVariability()
    sim = ForkliftSimulator(jittered_scene(default_scene(), rng, v))
    sim.reset(seed=int(rng.integers(2**31)), start=random_start(rng, v))
    return record_episode(sim, rng, 0, "pallet_a", "zone_1", v)


def test_an_episode_demonstrates_each_skill_with_chained_states(episode):
    assert [d.ground_truth["skill"] for d in episode] == \
        ["navigate", "load_pallet", "navigate", "unload_pallet"]
    for before, after in zip(episode[:-1], episode[1:], strict=True):
        assert before.end.ground_truth["state"] == after.start.ground_truth["state"]
    assert "(loaded_pallet pallet_a)" in episode[1].end.ground_truth["state"]
    assert "(at pallet_a zone_1)" in episode[3].end.ground_truth["state"]
    assert set(vocabulary().skills) == {d.ground_truth["skill"] for d in episode}


def test_actions_are_control_references_that_replay_the_skill(episode):
    nav = episode[0]
    assert nav.actions.shape[1] == 5 and len(nav.frames) == 10
    assert nav.metadata["action_names"] == ["dx", "dy", "dtheta", "dz", "dgamma"]
    sim = ForkliftSimulator(default_scene())
    start = nav.observations["vehicle"][0]
    sim.reset(seed=0, start=tuple(start[:3]))
    for row in nav.actions:
        sim.step(row)
    end = np.array(sim.fork_tip()[:2])
    goal = np.array(nav.metadata["place_pose"][:2])
    assert np.linalg.norm(end - goal) < 0.4


def test_demonstrations_round_trip_on_disk(episode, tmp_path):
    save_demonstrations(episode, tmp_path)
    loaded = {d.id: d for d in load_demonstrations(tmp_path)}
    for demo in episode:
        back = loaded[demo.id]
        np.testing.assert_allclose(back.actions, demo.actions)
        assert tuple(back.end.ground_truth["state"]) == tuple(demo.end.ground_truth["state"])
