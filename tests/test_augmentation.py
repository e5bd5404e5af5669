"""Trajectory projection (paper eqs. 4-6): properties and hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from bop_core.augmentation import (
    AugmentationError,
    arc_length_fractions,
    navigation_endpoints,
    project_waypoints,
    se3_matrix,
    waypoints_at_breakpoints,
)
from bop_core.errors import GeometryError
from bop_core.geometry import Pose

coordinate = st.floats(-5.0, 5.0, allow_nan=False)
quaternion = st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False)] * 4).filter(
    lambda q: np.linalg.norm(q) > 0.2)


@st.composite
def poses(draw) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3] = Rotation.from_quat(np.array(draw(quaternion))).as_matrix()
    matrix[:3, 3] = [draw(coordinate) for _ in range(3)]
    return matrix


waypoint_stacks = st.lists(poses(), min_size=2, max_size=7).map(np.stack)


def inverse(m: np.ndarray) -> np.ndarray:
    return np.linalg.inv(m)


def assert_pose_close(a: np.ndarray, b: np.ndarray, atol: float = 1e-8) -> None:
    np.testing.assert_allclose(a[:3, 3], b[:3, 3], atol=atol)
    angle = (Rotation.from_matrix(a[:3, :3]).inv() * Rotation.from_matrix(b[:3, :3])).magnitude()
    assert angle < atol


SETTINGS = settings(max_examples=60, deadline=None)


@SETTINGS
@given(waypoint_stacks, poses(), poses(), poses())
def test_projected_end_equals_the_target_end_pose(waypoints, source, target, end):
    projected = project_waypoints(waypoints, source, target, target_end_pose=end)
    assert_pose_close(projected[-1], end)


@SETTINGS
@given(waypoint_stacks, poses(), poses(), poses())
def test_start_keeps_its_pose_relative_to_the_object(waypoints, source, target, end):
    projected = project_waypoints(waypoints, source, target, target_end_pose=end)
    assert_pose_close(inverse(target) @ projected[0], inverse(source) @ waypoints[0])


@SETTINGS
@given(waypoint_stacks, poses(), poses())
def test_without_residual_the_projection_is_rigid(waypoints, source, target):
    projected = project_waypoints(waypoints, source, target)
    for k in range(len(waypoints)):
        assert_pose_close(inverse(target) @ projected[k], inverse(source) @ waypoints[k])


@SETTINGS
@given(waypoint_stacks, poses())
def test_source_equal_to_target_is_the_identity(waypoints, obj):
    np.testing.assert_allclose(project_waypoints(waypoints, obj, obj), waypoints, atol=1e-9)
    same_end = project_waypoints(waypoints, obj, obj, target_end_pose=waypoints[-1])
    np.testing.assert_allclose(same_end, waypoints, atol=1e-9)


@SETTINGS
@given(waypoint_stacks, poses(), poses(), poses(), poses())
def test_start_pose_and_end_pose_are_both_met(waypoints, source, target, start, end):
    projected = project_waypoints(waypoints, source, target, target_end_pose=end,
                                  start_pose=start)
    assert_pose_close(projected[0], start)
    assert_pose_close(projected[-1], end)


@SETTINGS
@given(waypoint_stacks, poses(), poses(), poses(), poses())
def test_end_derived_from_object_end_poses(waypoints, source, target, source_end, target_end):
    projected = project_waypoints(waypoints, source, target, source_object_end_pose=source_end,
                                  target_object_end_pose=target_end)
    # the last waypoint keeps its pose relative to the object at the end of the segment
    assert_pose_close(inverse(target_end) @ projected[-1], inverse(source_end) @ waypoints[-1])


@SETTINGS
@given(poses(), st.lists(quaternion, min_size=2, max_size=6), poses(), poses(), poses())
def test_zero_length_paths_stay_finite(base, quats, source, target, end):
    waypoints = np.stack([base] * len(quats))
    waypoints[:, :3, :3] = Rotation.from_quat(np.array(quats)).as_matrix()
    projected = project_waypoints(waypoints, source, target, target_end_pose=end)
    assert np.isfinite(projected).all()
    assert_pose_close(projected[-1], end)
    alpha = arc_length_fractions(waypoints)
    assert alpha[0] == 0.0 and alpha[-1] == 1.0 and np.all(np.diff(alpha) >= 0)


def test_coincident_waypoints_use_the_index_fraction():
    same = np.stack([np.eye(4)] * 5)
    np.testing.assert_allclose(arc_length_fractions(same), [0, 0.25, 0.5, 0.75, 1.0])
    end = np.eye(4)
    end[:3, 3] = [4.0, 0.0, 0.0]
    projected = project_waypoints(same, np.eye(4), np.eye(4), target_end_pose=end)
    np.testing.assert_allclose(projected[:, 0, 3], [0, 1, 2, 3, 4], atol=1e-12)


def test_repeated_waypoint_does_not_divide_by_zero():
    waypoints = np.stack([np.eye(4)] * 4)
    waypoints[:, :3, 3] = [[0, 0, 0], [1, 0, 0], [1, 0, 0], [2, 0, 0]]
    np.testing.assert_allclose(arc_length_fractions(waypoints), [0, 0.5, 0.5, 1.0])


def test_residual_is_spread_along_arc_length_by_hand():
    # straight path along x with arc lengths 0, 1, 3: alpha = 0, 1/3, 1
    waypoints = np.stack([np.eye(4)] * 3)
    waypoints[:, :3, 3] = [[0, 0, 0], [1, 0, 0], [3, 0, 0]]
    end = np.eye(4)
    end[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    end[:3, 3] = [3.0, 0.0, 3.0]
    projected = project_waypoints(waypoints, np.eye(4), np.eye(4), target_end_pose=end)
    np.testing.assert_allclose(projected[:, :3, 3], [[0, 0, 0], [1, 0, 1], [3, 0, 3]],
                               atol=1e-12)
    yaw = Rotation.from_matrix(projected[:, :3, :3]).as_euler("xyz", degrees=True)[:, 2]
    np.testing.assert_allclose(yaw, [0.0, 30.0, 90.0], atol=1e-9)


def test_rebasing_by_hand():
    # object moved 2 m along y and turned 90 deg: a waypoint 1 m in front (+x) of the
    # source object ends up 1 m in front of the target object, i.e. at +y of it
    source, target = np.eye(4), np.eye(4)
    target[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    target[:3, 3] = [0.0, 2.0, 0.0]
    waypoints = np.stack([np.eye(4)] * 2)
    waypoints[:, :3, 3] = [[1.0, 0.0, 0.5], [0.2, 0.0, 0.5]]
    projected = project_waypoints(waypoints, source, target)
    np.testing.assert_allclose(projected[:, :3, 3], [[0, 3, 0.5], [0, 2.2, 0.5]], atol=1e-12)


def test_input_forms_come_back_in_kind():
    rng = np.random.default_rng(0)
    positions = rng.normal(size=(4, 3))
    quats = Rotation.random(4, random_state=1).as_quat()
    target = (np.array([1.0, 2.0, 0.0]), Rotation.from_euler("z", 0.3))
    out_positions, out_quats = project_waypoints((positions, quats), Pose(), target)
    assert out_positions.shape == (4, 3) and out_quats.shape == (4, 4)
    pose_list = [Pose(position=p, quaternion=q) for p, q in zip(positions, quats, strict=True)]
    out_poses = project_waypoints(pose_list, Pose(), target)
    assert all(isinstance(p, Pose) for p in out_poses)
    np.testing.assert_allclose([p.translation for p in out_poses], out_positions, atol=1e-12)
    np.testing.assert_allclose(out_poses[2].as_matrix(), se3_matrix((out_positions[2],
                                                                     out_quats[2])), atol=1e-12)


def test_navigation_endpoints_planar():
    # the target pallet is detected slightly tilted and 0.3 m high; the vehicle goal must
    # stay on the ground and upright, in front of the pallet as in the source demo
    source_pallet = Pose(position=(10.0, 0.0, 0.0))
    tilt = Rotation.from_euler("xyz", [0.05, -0.04, np.pi / 2])
    target_pallet = Pose.from_rotation(tilt, (0.0, 10.0, 0.3))
    source_start = Pose()
    source_goal = Pose(position=(8.0, 0.0, 0.0))  # 2 m before the pallet, facing it
    robot = Pose(position=(1.0, 1.0, 0.0))
    start, goal = navigation_endpoints(source_start, source_goal, source_pallet,
                                       target_pallet, robot_start=robot)
    assert start.is_close(robot, atol_m=1e-9, atol_rad=1e-9)
    np.testing.assert_allclose(goal.translation, [0.0, 8.0, 0.0], atol=1e-9)
    yaw = goal.rotation.as_euler("xyz")
    np.testing.assert_allclose(yaw, [0.0, 0.0, np.pi / 2], atol=1e-9)
    _, tilted_goal = navigation_endpoints(source_start, source_goal, source_pallet,
                                          target_pallet, planar=False)
    assert abs(tilted_goal.translation[2]) > 1e-3  # what planar=True avoids


def test_errors_are_clear():
    with pytest.raises(GeometryError, match="at least 2 waypoints"):
        project_waypoints(np.eye(4)[None], np.eye(4), np.eye(4))
    skew = np.eye(4)
    skew[0, 1] = 0.5
    with pytest.raises(GeometryError, match="source object pose"):
        project_waypoints(np.stack([np.eye(4)] * 2), skew, np.eye(4))
    with pytest.raises(AugmentationError, match="not both"):
        project_waypoints(np.stack([np.eye(4)] * 2), np.eye(4), np.eye(4),
                          target_end_pose=np.eye(4), source_object_end_pose=np.eye(4),
                          target_object_end_pose=np.eye(4))
    with pytest.raises(AugmentationError, match="together"):
        project_waypoints(np.stack([np.eye(4)] * 2), np.eye(4), np.eye(4),
                          source_object_end_pose=np.eye(4))
    with pytest.raises(GeometryError, match="norm"):
        se3_matrix(((0, 0, 0), (0, 0, 0, 2.0)), "x")


def test_waypoints_at_breakpoints():
    poses_ = np.tile(np.eye(4), (10, 1, 1))
    poses_[:, 0, 3] = np.arange(10)
    skeleton = waypoints_at_breakpoints(poses_, [3, 7])
    np.testing.assert_allclose(skeleton[:, 0, 3], [0, 3, 7, 9])
    with pytest.raises(GeometryError, match="strictly increasing"):
        waypoints_at_breakpoints(poses_, [7, 3])
