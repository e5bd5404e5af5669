"""The navigate operator by the navigation module, towards a goal in the target's frame."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bop_forklift_adapt.control.reference import NAVIGATION_LEVEL
from bop_forklift_adapt.module_navigation import ModuleNavigationSkill, target_in_ee
from bop_forklift_adapt.platform import ForkliftExecutionPlatform
from bop_forklift_adapt.skill_io import pose_of_row

from bop_core.errors import ControlError, PlatformError
from bop_core.oracle import build_layout, build_observation
from bop_core.planning.model import Action, Atom
from bop_core.skills.anchored import decode_policy_action

NAVIGATE = Action(name="navigate", parameters=("?to", "?from"),
                  preconditions=(Atom("at", ("?from",)),), add_effects=(Atom("at", ("?to",)),),
                  del_effects=(Atom("at", ("?from",)),))


def test_module_navigation_parks_at_the_goal_and_then_holds_still():
    layout = build_layout(NAVIGATE, action_demonstrations=[np.ones((3, 5))],
                          action_names=["dx", "dy", "dtheta", "dz", "gamma"],
                          relative_transform="all", rotation_axes=("r00", "r10"))
    layout = layout.model_copy(update={"action_anchor": "?to", "anchor_pose_dims": (0, 1, 2),
                                       "anchor_x_absolute": True,
                                       "reference_level": NAVIGATION_LEVEL})
    platform = ForkliftExecutionPlatform(start=(4.0, 0.0, 0.0))
    platform.reset(seed=3)
    platform.settle(3)
    places = {e.track_id: e.pose for e in platform.perception.places()}
    binding = {"?to": "zone_1", "?from": "site_pallet_b"}

    def observe() -> tuple[np.ndarray, np.ndarray]:
        ee = pose_of_row(platform.observe()["ee_pose"])
        return build_observation(layout, places, ee, binding), ee.as_matrix()

    obs, ee = observe()
    place = places["zone_1"].as_matrix()
    rel = np.linalg.inv(ee) @ place
    x, y, yaw = target_in_ee(layout, obs, "?to")
    np.testing.assert_allclose([x, y, yaw], [rel[0, 3], rel[1, 3],
                                             math.atan2(rel[1, 0], rel[0, 0])], atol=1e-9)
    goal = (-2.2, 0.0, 0.0)  # the fork tip 2.2 m before the place, facing it
    skill = ModuleNavigationSkill(platform, layout, (goal, goal))
    assert skill.termination(np.zeros((1, len(obs)))) == 0.0
    vector = skill.select_action(obs)
    assert skill.termination(np.zeros((1, len(obs)))) == 1.0
    action = decode_policy_action(layout, vector, ee, place)
    platform.apply(action, level=NAVIGATION_LEVEL)  # the navigation module drives there
    tip = platform.simulator.fork_tip_matrix()
    in_place = np.linalg.inv(place) @ tip
    assert abs(in_place[0, 3] - goal[0]) < 0.15 and abs(in_place[1, 3]) < 0.15
    assert platform.navigation_prior.drives == 1
    # asking for the same goal again holds the vehicle still
    obs, ee_now = observe()
    again = decode_policy_action(layout, skill.select_action(obs), ee_now, place)
    platform.apply(again, level=NAVIGATION_LEVEL)
    assert platform.navigation_prior.drives == 1
    moved = np.linalg.inv(tip) @ platform.simulator.fork_tip_matrix()
    assert np.linalg.norm(moved[:2, 3]) < 1e-3


def test_an_unreachable_navigation_goal_raises_naming_the_module():
    platform = ForkliftExecutionPlatform(start=(4.0, 0.0, 0.0))
    platform.reset(seed=3)
    outside = np.array([500.0, 0.0, 0.0, 0.0, 0.0])  # clipped to 60 m ahead: off the yard
    with pytest.raises(ControlError, match="navigation"):
        platform.apply(outside, level=NAVIGATION_LEVEL)
    with pytest.raises(PlatformError, match="reference level"):
        platform.apply(np.zeros(5), level="teleport")
