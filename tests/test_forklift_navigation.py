"""Navigation: Hybrid A* over the articulated kinematics, tracked by the base controller."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bop_forklift_adapt.navigation.collision import CollisionChecker, ObstacleMap
from bop_forklift_adapt.navigation.hybrid_astar import HybridAStar
from bop_forklift_adapt.navigation.navigator import navigate
from bop_forklift_adapt.navigation.path import VehiclePath
from bop_forklift_adapt.sim.simulator import ForkliftSimulator
from bop_forklift_adapt.sim.vehicle import VehicleParams, body_rectangles, rectangle_corners
from bop_forklift_adapt.world import PlanarPose, RectangleObstacle, SceneSpec

from bop_core.errors import ControlError

PARAMS = VehicleParams()
WALL = RectangleObstacle(id="wall", pose=PlanarPose(x=6.0, y=-1.0, theta=0.0), length=1.0,
                         width=8.0)
SCENE = SceneSpec(bounds=(-6.0, -10.0, 16.0, 10.0), obstacles=(WALL,))


def _overlaps(rect_a: np.ndarray, rect_b: np.ndarray) -> bool:
    """Separating-axis test of two convex quadrilaterals (corners (4, 2))."""
    for rect in (rect_a, rect_b):
        for k in range(4):
            edge = rect[(k + 1) % 4] - rect[k]
            axis = np.array([-edge[1], edge[0]])
            a, b = rect_a @ axis, rect_b @ axis
            if a.max() < b.min() or b.max() < a.min():
                return False
    return True


def _path_hits_wall(path: VehiclePath) -> bool:
    wall = rectangle_corners(WALL.pose.tuple, WALL.length, WALL.width)
    for pose, gamma in zip(path.poses, path.gammas, strict=True):
        for centre, length, width in body_rectangles(tuple(pose), float(gamma), PARAMS):
            if _overlaps(rectangle_corners(centre, length, width), wall):
                return True
    return False


def _planner() -> HybridAStar:
    return HybridAStar(CollisionChecker(ObstacleMap(SCENE), PARAMS), PARAMS)


def test_path_detours_around_a_wall_and_respects_the_kinematics():
    path = _planner().plan((1.0, 0.0, 0.0), 0.0, (11.0, 0.0, 0.0))
    assert not _path_hits_wall(path)
    assert path.poses[:, 1].max() > 3.0  # went around the wall's end at y = 3
    assert np.abs(path.gammas).max() <= PARAMS.max_articulation + 1e-9
    steps = np.linalg.norm(np.diff(path.poses[:, :2], axis=0), axis=1)
    assert steps.max() < 0.3  # densely sampled
    end_error = np.subtract(path.poses[-1], (11.0, 0.0, 0.0))
    assert math.hypot(*end_error[:2]) < 0.05 and abs(end_error[2]) < math.radians(2.0)


def test_turning_around_needs_reversing():
    path = _planner().plan((0.0, -6.0, 0.0), 0.0, (0.0, -6.0, math.pi))
    assert path.reversals() >= 1
    assert (path.directions < 0).any() and (path.directions > 0).any()
    assert not _path_hits_wall(path)


def test_unreachable_goal_raises_a_control_error():
    box = tuple(RectangleObstacle(id=f"b{k}", pose=PlanarPose(x=x, y=y, theta=0.0),
                                  length=ln, width=wd)
                for k, (x, y, ln, wd) in enumerate([(10, 4.5, 10.5, 0.5), (10, -4.5, 10.5, 0.5),
                                                    (5, 0, 0.5, 9.5), (15, 0, 0.5, 9.5)]))
    scene = SceneSpec(bounds=(-6.0, -10.0, 20.0, 10.0), obstacles=box)
    planner = HybridAStar(CollisionChecker(ObstacleMap(scene), PARAMS), PARAMS)
    with pytest.raises(ControlError, match="not reachable|no collision-free path"):
        planner.plan((0.0, 0.0, 0.0), 0.0, (10.0, 0.0, 0.0))
    with pytest.raises(ControlError, match="goal .* is in collision"):
        planner.plan((0.0, 0.0, 0.0), 0.0, (5.0, 0.0, 0.0))


def test_path_segments_split_at_cusps():
    poses = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [1.5, 0, 0], [1, 0, 0]], dtype=float)
    path = VehiclePath(poses=poses, gammas=np.zeros(5),
                       directions=np.array([1, 1, 1, -1, -1]))
    assert path.segments() == [(0, 2, 1), (2, 4, -1)]
    assert path.reversals() == 1 and path.length() == pytest.approx(3.0)


@pytest.mark.parametrize("start,goal", [((1.0, 0.0, 0.0), (11.0, 0.0, 0.0)),
                                        ((3.0, -6.0, 0.0), (-1.0, -6.0, 0.0))])
def test_tracked_navigation_ends_at_the_goal_without_contacts(start, goal):
    sim = ForkliftSimulator(SCENE)
    sim.reset(seed=1, start=start)
    result = navigate(sim, goal)
    assert result.reached, result.error
    e_x, e_y, e_theta = result.error
    assert math.hypot(e_x, e_y) < 0.1 and abs(e_theta) < 0.05
    assert sim.contacts.max_force == 0.0
    assert result.references.shape == (result.periods, 5)
