"""Operator demonstrations: starts at places, randomized yards, training channels, entities."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from bop_forklift_adapt.control.reference import NAVIGATION_LEVEL
from bop_forklift_adapt.demonstrations import (
    SKILLS,
    OperatorVariability,
    episode_plans,
    jittered_scene,
    random_start,
    record_demonstrations,
    record_episode,
    vocabulary,
    yard_arrangements,
)
from bop_forklift_adapt.platform import ForkliftPlatform
from bop_forklift_adapt.sim.planar import compose
from bop_forklift_adapt.sim.simulator import ForkliftSimulator
from bop_forklift_adapt.skill_io import place_matrices, pose_row
from bop_forklift_adapt.world import SceneSpec, default_scene
from scipy.spatial.transform import Rotation

from bop_core.data.demonstration import load_demonstrations, save_demonstrations
from bop_core.errors import DemonstrationError
from bop_core.oracle import build_layout
from bop_core.planning.pddl_io import parse_domain
from bop_core.training import TrainingConfig, demonstration_observations

SEED = 0
PALLETS = ("pallet_a", "pallet_b")
PLACES = ("site_pallet_a", "site_pallet_b", "truck_slot0", "truck_slot1", "zone_1", "zone_2")
#: a two-parameter operator per skill, parameters in the order of metadata["entities"]
DOMAIN = parse_domain("""(define (domain forklift) (:requirements :strips)
  (:predicates (forklift_at ?l) (at ?p ?l) (loaded_pallet ?p))
  (:action navigate :parameters (?to ?from) :precondition (and (forklift_at ?from))
    :effect (and (forklift_at ?to) (not (forklift_at ?from))))
  (:action load_pallet :parameters (?p ?l) :precondition (and (forklift_at ?l) (at ?p ?l))
    :effect (and (loaded_pallet ?p) (not (at ?p ?l))))
  (:action unload_pallet :parameters (?p ?l) :precondition (and (forklift_at ?l)
    (loaded_pallet ?p)) :effect (and (at ?p ?l) (not (loaded_pallet ?p)))))""")


def facts(state) -> tuple[str | None, dict[str, str], set[str]]:
    """(place of forklift_at, pallet -> place, loaded pallets) of a state as text."""
    at, standing, loaded = None, {}, set()
    for text in state:
        parts = text.strip("()").split()
        if parts[0] == "forklift_at":
            at = parts[1]
        elif parts[0] == "at":
            standing[parts[1]] = parts[2]
        elif parts[0] == "loaded_pallet":
            loaded.add(parts[1])
    return at, standing, loaded


@pytest.fixture(scope="module")
def demos():
    return record_demonstrations(2, seed=SEED)


def test_every_demonstration_starts_at_a_place_and_names_its_entities(demos):
    assert sorted({d.ground_truth["skill"] for d in demos}) == sorted(SKILLS)
    assert [d.ground_truth["skill"] for d in demos].count("load_pallet") == 2
    for demo in demos:
        start_at, standing, loaded = facts(demo.start.ground_truth["state"])
        end_at, end_standing, end_loaded = facts(demo.end.ground_truth["state"])
        assert start_at is not None, f"{demo.id} starts at no place"
        entities = demo.metadata["entities"]
        skill = demo.ground_truth["skill"]
        if skill == "navigate":  # [target place, source place]
            assert entities == [end_at, start_at] and end_at != start_at
        elif skill == "load_pallet":  # [pallet, the place it stood at]
            assert standing[entities[0]] == entities[1] == start_at
            assert entities[0] in end_loaded
        else:  # [pallet, the place it was set down at]
            assert entities[0] in loaded and end_standing[entities[0]] == entities[1]
        assert demo.metadata["entity_labels"] == {**dict.fromkeys(PALLETS, "pallet"),
                                                  **dict.fromkeys(PLACES, "place")}
        assert demo.metadata["action_names"] == ["dx", "dy", "dtheta", "dz", "gamma"]


def test_training_channels_are_world_poses_with_unit_quaternions(demos):
    for demo in demos:
        steps = len(demo.actions)
        for channel in ["ee_pose", *[f"pose.{e}" for e in PALLETS + PLACES]]:
            rows = demo.observations[channel]
            assert rows.shape == (steps, 7), (demo.id, channel)
            np.testing.assert_allclose(np.linalg.norm(rows[:, 3:], axis=1), 1.0, atol=1e-9)
        ee, tip = demo.observations["ee_pose"], demo.observations["fork_tip"]
        np.testing.assert_allclose(ee[:, [0, 1, 2]], tip[:, [0, 1, 3]], atol=1e-9)
        yaw = Rotation.from_quat(ee[:, 3:]).as_euler("ZYX")[:, 0]
        np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - tip[:, 2]))), 0.0, atol=1e-6)
        for pallet in PALLETS:
            pose, planar = demo.observations[f"pose.{pallet}"], demo.observations[
                f"pallet.{pallet}"]
            np.testing.assert_allclose(pose[:, :3], planar[:, [0, 1, 3]], atol=1e-9)
        scene = SceneSpec.model_validate(demo.metadata["scene"])
        for place, matrix in place_matrices(scene).items():
            np.testing.assert_allclose(demo.observations[f"pose.{place}"],
                                       np.tile(pose_row(matrix), (steps, 1)), atol=1e-12)
    # a truck slot is a pallet frame on the bed top
    assert demos[0].observations["pose.truck_slot0"][0, 2] == pytest.approx(1.7)


def test_demonstrations_build_oracle_observations_for_training(demos):
    config = TrainingConfig()
    for demo in demos:
        action = DOMAIN.action(demo.ground_truth["skill"])
        layout = build_layout(action, action_demonstrations=[demo.actions],
                              action_names=demo.metadata["action_names"])
        binding = dict(zip(action.parameters, demo.metadata["entities"], strict=True))
        obs = demonstration_observations(demo, layout, binding, config)
        assert obs.shape == (len(demo.actions), layout.observation_size)
        assert np.isfinite(obs).all()
        # the first block is p_entity - p_ee of the first entity (eq. 22)
        first = demo.observations[f"pose.{binding[action.parameters[0]]}"][:, :3]
        np.testing.assert_allclose(obs[:, :3], first - demo.observations["ee_pose"][:, :3],
                                   atol=1e-9)


def test_an_episode_chains_its_states_and_follows_its_plan(demos):
    by_id = {d.id: d for d in demos}
    episode = min(int(d.id[-3:]) for d in demos if d.ground_truth["skill"] == "load_pallet")
    chain = [by_id[f"navigate_e{episode:03d}a"], by_id[f"load_pallet_e{episode:03d}"],
             by_id[f"navigate_e{episode:03d}b"], by_id[f"unload_pallet_e{episode:03d}"]]
    for before, after in zip(chain[:-1], chain[1:], strict=True):
        assert before.end.ground_truth["state"] == after.start.ground_truth["state"]
    plan = next(itertools.islice(episode_plans(default_scene(), SEED), episode, None))
    assert chain[0].metadata["episode_plan"] == plan.model_dump()
    _, standing, _ = facts(chain[0].start.ground_truth["state"])
    assert standing == plan.arrangement
    assert chain[3].metadata["entities"] == [plan.pallet, plan.target]
    assert set(vocabulary().skills) == {d.ground_truth["skill"] for d in chain}


def test_six_episodes_of_a_seed_cover_several_yard_states():
    scene = default_scene()
    arrangements = yard_arrangements(scene)
    assert len(arrangements) == 7  # each pallet at its site or a zone, one pallet per place
    plans = list(itertools.islice(episode_plans(scene, SEED), 6))
    assert len({tuple(sorted(p.arrangement.items())) for p in plans}) > 1
    states = [p.arrangement for p in plans] + [{**p.arrangement, p.pallet: p.target}
                                               for p in plans]
    assert any(all(place.startswith("zone") for place in s.values()) for s in states)
    for plan in plans:
        assert plan.start != plan.arrangement[plan.pallet]
        assert plan.target not in plan.arrangement.values()
    fixed = list(itertools.islice(episode_plans(scene, SEED, randomize_yard=False), 4))
    assert [(p.pallet, p.target) for p in fixed] == [
        ("pallet_a", "zone_1"), ("pallet_b", "zone_2"), ("pallet_a", "zone_1"),
        ("pallet_b", "zone_2")]
    assert all(p.arrangement == {"pallet_a": "site_pallet_a", "pallet_b": "site_pallet_b"}
               for p in fixed)


def test_an_episode_must_start_at_a_place():
    rng = np.random.default_rng(1)
    v = OperatorVariability()
    sim = ForkliftSimulator(jittered_scene(default_scene(), rng, v))
    sim.reset(seed=1, start=random_start(rng, v))
    with pytest.raises(DemonstrationError, match="starts at no place"):
        record_episode(sim, rng, 0, "pallet_a", "zone_1", v)


def test_navigation_actions_are_the_goal_the_navigation_module_drives_to(demos):
    nav = next(d for d in demos if d.ground_truth["skill"] == "navigate")
    assert nav.actions.shape[1] == 5 and len(nav.frames) == 10
    assert nav.metadata["reference_level"] == NAVIGATION_LEVEL
    # every period asks for the same world goal: the fork tip where the operator parks
    tips = nav.observations["fork_tip"]
    goals = np.array([compose(tuple(t[:3]), tuple(a[:3])) for t, a in zip(tips, nav.actions,
                                                                          strict=True)])
    assert np.ptp(goals, axis=0).max() < 1e-6
    assert np.linalg.norm(goals[0, :2] - nav.metadata["place_pose"][:2]) < 0.4
    assert np.linalg.norm(tips[-1, :2] - goals[0, :2]) < 0.15
    platform = ForkliftPlatform(SceneSpec.model_validate(nav.metadata["scene"]),
                                perception_enabled=False)
    platform.reset(seed=0, start=tuple(nav.observations["vehicle"][0][:3]))
    platform.apply(nav.actions[0], level=NAVIGATION_LEVEL)
    end = platform.simulator.fork_tip()
    assert np.linalg.norm(np.array(end[:2]) - goals[0, :2]) < 0.15


def test_demonstrations_round_trip_on_disk(demos, tmp_path):
    save_demonstrations(demos[:3], tmp_path)
    loaded = {d.id: d for d in load_demonstrations(tmp_path)}
    for demo in demos[:3]:
        back = loaded[demo.id]
        np.testing.assert_allclose(back.actions, demo.actions)
        np.testing.assert_allclose(back.observations["ee_pose"], demo.observations["ee_pose"])
        assert back.metadata["entities"] == demo.metadata["entities"]
        assert tuple(back.end.ground_truth["state"]) == tuple(demo.end.ground_truth["state"])


def test_a_chained_session_is_one_walk_through_the_yard():
    from bop_forklift_adapt.demonstrations import record_demonstrations
    from bop_forklift_adapt.world import default_scene

    demos = record_demonstrations(2, seed=3, scene=default_scene(with_truck=False),
                                  chained=True)
    skills = [d.ground_truth["skill"] for d in demos]
    assert skills.count("navigate") == 4 and skills.count("load_pallet") == 2
    by_id = {d.id: d for d in demos}
    chain = [by_id[f"{name}_e{k:03d}{suffix}"] for k in range(2)
             for name, suffix in (("navigate", "a"), ("load_pallet", ""), ("navigate", "b"),
                                  ("unload_pallet", ""))]
    for before, after in zip(chain, chain[1:], strict=False):
        assert before.end.ground_truth["state"] == after.start.ground_truth["state"], (
            before.id, after.id)
    # the canonical session: pallet_a to zone_1, then pallet_b to zone_2
    assert "(at pallet_a zone_1)" in chain[-1].end.ground_truth["state"]
    assert "(at pallet_b zone_2)" in chain[-1].end.ground_truth["state"]


def test_an_approach_recorded_as_a_goal_is_a_navigation_level_phase():
    from bop_forklift_adapt.augment import project_demonstration
    from bop_forklift_adapt.demonstrations import (
        OperatorVariability,
        start_pose_at,
        yard_scene,
    )
    from bop_forklift_adapt.skill_io import scene_places

    from bop_core.reference_levels import level_segments

    rng = np.random.default_rng(6)
    v = OperatorVariability(approach_as_goal=True)
    scene = yard_scene(default_scene(), {"pallet_a": "site_pallet_a", "pallet_b": "zone_2"},
                       rng, v)
    sim = ForkliftSimulator(scene)
    sim.reset(seed=1, start=start_pose_at(scene_places(scene)["site_pallet_b"], rng, v,
                                          sim.config.forks))
    load = next(d for d in record_episode(sim, rng, 0, "pallet_a", "zone_1", v)
                if d.ground_truth["skill"] == "load_pallet")
    segments = level_segments(load)
    assert [level for _, level in segments] == [NAVIGATION_LEVEL, None]
    assert load.metadata["phases"][0][0] == "approach_goal"
    # the goal is the pre-insertion pose: on the pallet's centre line, facing it
    tip = load.observations["fork_tip"][0]
    goal = compose(tuple(tip[:3]), tuple(load.actions[0][:3]))
    pallet = sim.scene.pallet("pallet_a").pose
    rel = compose((0.0, 0.0, -pallet.theta), (goal[0] - pallet.x, goal[1] - pallet.y, 0.0))
    assert abs(rel[1]) < 0.15 and -2.6 < rel[0] < -1.9
    projected = project_demonstration(load, "pallet_a", "pallet_b")
    assert [level for _, level in level_segments(projected)] == [NAVIGATION_LEVEL, None]
