"""Navigation: Hybrid A* over the articulated kinematics, tracked by the base controller."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bop_forklift_adapt.control.base import BaseControlGains, body_frame_error
from bop_forklift_adapt.control.reference import PeriodTracker
from bop_forklift_adapt.navigation.collision import CollisionChecker, ObstacleMap
from bop_forklift_adapt.navigation.follower import PathFollower
from bop_forklift_adapt.navigation.hybrid_astar import HybridAStar
from bop_forklift_adapt.navigation.navigator import navigate
from bop_forklift_adapt.navigation.path import VehiclePath
from bop_forklift_adapt.sim.actuators import ForkParams, ForkState
from bop_forklift_adapt.sim.simulator import ForkliftSimulator
from bop_forklift_adapt.sim.vehicle import (
    VehicleParams,
    VehicleState,
    body_rectangles,
    integrate,
    rectangle_corners,
)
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


# --- path following: progress, segment ends, reversing, replanning ----------------------
OPEN_YARD = SceneSpec(bounds=(-15.0, -15.0, 15.0, 15.0))


def _arc_path(gamma: float, length: float, direction: int, samples: int = 120) -> VehiclePath:
    """A constant-articulation arc from the origin, driven forks first or reversing."""
    pose, poses = (0.0, 0.0, 0.0), [(0.0, 0.0, 0.0)]
    for _ in range(samples):
        pose, _ = integrate(pose, gamma, direction * length / samples, 0.0, 1.0, PARAMS)
        poses.append(pose)
    return VehiclePath(poses=np.array(poses), gammas=np.full(samples + 1, gamma),
                       directions=np.full(samples + 1, direction))


@pytest.mark.parametrize("direction", [1, -1])
def test_follower_references_always_make_progress_near_a_tight_curve(direction):
    """Off a tight arc (lateral, heading and articulation errors) every reference still
    asks the prior to move along the path, so the vehicle cannot stall beside it."""
    path = _arc_path(0.6, 8.0, direction)
    rng = np.random.default_rng(0)
    forks = ForkParams()
    for _ in range(60):
        i = int(rng.integers(10, 80))
        x, y, theta = path.poses[i]
        lateral, heading, articulation = rng.uniform([-0.3, -0.4, -0.3], [0.3, 0.4, 0.3])
        state = VehicleState(x=x - math.sin(theta) * lateral, y=y + math.cos(theta) * lateral,
                             theta=theta + heading, gamma=0.6 + articulation,
                             speed=0.5 * direction)
        follower = PathFollower(path, forks, 0.1)
        reference = follower.reference(state, ForkState())
        tracker = PeriodTracker(PARAMS, forks, BaseControlGains(), 0.1)
        tracker.direction = direction  # mid-segment: the prior already drives that way
        tracker.begin(reference, state, ForkState())
        assert tracker.reference_speed * direction > 0.01, (i, lateral, heading, articulation)


def test_follower_does_not_stop_short_when_the_path_passes_its_goal_line():
    """A U-turn starts *ahead* of its end pose's line; the follower must drive the whole
    path instead of declaring the goal reached at once."""
    straight = np.column_stack((np.linspace(-2.0, 0.0, 21), np.zeros(21), np.zeros(21)))
    arc = _arc_path(0.6, 12.0, 1, samples=240).poses
    arc = arc[np.unwrap(arc[:, 2]) <= math.pi + 1e-9]
    end = arc[-1]
    tail = np.array([[end[0] - 0.05 * k, end[1], end[2]] for k in range(1, 31)])
    poses = np.vstack((straight, arc[1:], tail))
    gammas = np.concatenate((np.zeros(21), np.full(len(arc) - 1, 0.6), np.zeros(30)))
    path = VehiclePath(poses=poses, gammas=gammas, directions=np.ones(len(poses), dtype=int))
    assert body_frame_error(tuple(poses[0]), tuple(poses[-1]))[0] > 0  # starts "past" it
    sim = ForkliftSimulator(OPEN_YARD)
    sim.reset(seed=0, start=tuple(poses[0]))
    follower = PathFollower(path, sim.config.forks, sim.config.control_period)
    for _ in range(600):
        truth = sim.truth()
        reference = follower.reference(truth.vehicle, truth.forks)
        if follower.finished:
            break
        sim.step(reference)
    assert follower.finished
    e_x, e_y, e_theta = body_frame_error(sim.truth().vehicle.pose, tuple(poses[-1]))
    assert math.hypot(e_x, e_y) < 0.1 and abs(e_theta) < 0.05


def test_a_goal_behind_the_vehicle_is_reached_reversing_without_replanning():
    sim = ForkliftSimulator(OPEN_YARD)
    sim.reset(seed=2, start=(0.0, 0.0, 0.0))
    result = navigate(sim, (-4.5, 1.5, 0.35), replans=0)
    assert (result.path.directions < 0).any()
    assert result.reached, result.error
    e_x, e_y, e_theta = result.error
    assert math.hypot(e_x, e_y) < 0.1 and abs(e_theta) < 0.05


def test_navigation_replans_when_the_vehicle_is_knocked_off_its_path():
    """A 0.6 m jump of the pose estimate mid-drive puts the vehicle off the path; the
    navigator replans from there and still reaches the goal (in the estimate's frame)."""
    def drive(replans: int):
        sim = ForkliftSimulator(OPEN_YARD)
        sim.reset(seed=3, start=(0.0, 0.0, 0.0))

        def jumped() -> VehicleState:
            truth = sim.truth().vehicle
            if sim.time < 3.0:
                return truth
            return truth.model_copy(update={"y": truth.y + 0.6})

        return navigate(sim, (8.0, 0.0, 0.0), pose_source=jumped, replans=replans)

    result = drive(replans=4)
    assert result.replans >= 1 and "off path" in result.replan_reasons
    assert result.reached, result.error
    assert not drive(replans=0).reached


def test_navigation_with_run_in_ends_straight_on_the_goal_line():
    from bop_forklift_adapt.navigation.run_in import navigate_with_run_in

    sim = ForkliftSimulator(OPEN_YARD)
    sim.reset(seed=1, start=(0.0, 0.0, 0.0))
    goal = (8.0, 3.0, math.radians(20.0))
    tips: list[tuple[float, float, float, float]] = []
    result = navigate_with_run_in(sim, goal, run_in=1.5,
                                  on_period=lambda _r: tips.append(sim.fork_tip()))
    assert result.reached, result.error
    assert result.references.shape == (result.periods, 5) == (len(tips), 5)
    e_x, e_y, e_theta = result.error
    assert math.hypot(e_x, e_y) < 0.1 and abs(e_theta) < 0.05
    # the last metre is driven straight along the goal's heading, on its line
    final = np.array(tips)
    last_metre = final[np.hypot(final[:, 0] - final[-1, 0], final[:, 1] - final[-1, 1]) < 1.0]
    assert len(last_metre) > 10
    headings = np.unwrap(last_metre[:, 2])
    assert np.abs(headings - goal[2]).max() < math.radians(3.0)
    normal = np.array([-math.sin(goal[2]), math.cos(goal[2])])
    tip_goal = np.array(goal[:2]) + sim.config.forks.tip_x * np.array(
        [math.cos(goal[2]), math.sin(goal[2])])
    assert np.abs((last_metre[:, :2] - tip_goal) @ normal).max() < 0.05
