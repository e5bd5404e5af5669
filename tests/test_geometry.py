"""SE(3) poses and pose estimates: algebra checked against plain 4x4 matrix arithmetic."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from bop_core.errors import GeometryError
from bop_core.geometry import Pose, PoseEstimate, slerp_poses

coordinates = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False, allow_infinity=False)
components = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False, allow_infinity=False)
quaternions = (st.tuples(components, components, components, components)
               .filter(lambda q: float(np.linalg.norm(q)) > 0.2)
               .map(lambda q: tuple(np.asarray(q) / np.linalg.norm(q))))
poses = st.builds(lambda p, q: Pose(position=p, quaternion=q),
                  st.tuples(coordinates, coordinates, coordinates), quaternions)
fractions = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)


def assert_same_transform(a: Pose, b: Pose, atol: float = 1e-9) -> None:
    np.testing.assert_allclose(a.as_matrix(), b.as_matrix(), atol=atol)


@settings(max_examples=60, deadline=None)
@given(poses)
def test_inverse_composition_is_identity(pose: Pose) -> None:
    np.testing.assert_allclose((pose @ pose.inverse()).as_matrix(), np.eye(4), atol=1e-9)
    np.testing.assert_allclose((pose.inverse() @ pose).as_matrix(), np.eye(4), atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(poses, poses)
def test_composition_is_the_matrix_product(a: Pose, b: Pose) -> None:
    np.testing.assert_allclose((a @ b).as_matrix(), a.as_matrix() @ b.as_matrix(), atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(poses, poses)
def test_relative_transform_is_consistent(pose: Pose, frame: Pose) -> None:
    relative = pose.relative_to(frame)
    assert_same_transform(frame @ relative, pose, atol=1e-8)
    expected = np.linalg.inv(frame.as_matrix()) @ pose.as_matrix()
    np.testing.assert_allclose(relative.as_matrix(), expected, atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(poses, poses, poses)
def test_relative_transform_does_not_depend_on_the_world_frame(a: Pose, b: Pose, world: Pose
                                                               ) -> None:
    # Re-expressing both poses in another world frame leaves a-relative-to-b unchanged.
    assert_same_transform((world @ a).relative_to(world @ b), a.relative_to(b), atol=1e-7)


@settings(max_examples=60, deadline=None)
@given(poses)
def test_matrix_round_trip(pose: Pose) -> None:
    back = Pose.from_matrix(pose.as_matrix())
    assert_same_transform(back, pose)
    np.testing.assert_allclose(back.position, pose.position, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(poses)
def test_json_round_trip_is_exact(pose: Pose) -> None:
    assert Pose.model_validate_json(pose.model_dump_json()) == pose


@settings(max_examples=60, deadline=None)
@given(poses, poses)
def test_slerp_endpoints(a: Pose, b: Pose) -> None:
    assert_same_transform(a.slerp(b, 0.0), a, atol=1e-9)
    assert_same_transform(a.slerp(b, 1.0), b, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(poses, poses, fractions)
def test_slerp_travels_the_geodesic_at_constant_rate(a: Pose, b: Pose, t: float) -> None:
    total = (a.rotation.inv() * b.rotation).magnitude()
    mid = a.slerp(b, t)
    travelled = (a.rotation.inv() * mid.rotation).magnitude()
    remaining = (mid.rotation.inv() * b.rotation).magnitude()
    assert travelled == pytest.approx(t * total, abs=1e-7)
    assert remaining == pytest.approx((1 - t) * total, abs=1e-7)
    np.testing.assert_allclose(mid.translation, (1 - t) * a.translation + t * b.translation,
                               atol=1e-9)


def test_quarter_turn_about_z_maps_x_to_y() -> None:
    half = math.sqrt(0.5)
    turn = Pose(position=(1.0, 2.0, 3.0), quaternion=(0.0, 0.0, half, half))
    np.testing.assert_allclose(turn.transform_points([1.0, 0.0, 0.0]), [1.0, 3.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(turn.inverse().position, [-2.0, 1.0, -3.0], atol=1e-12)


def test_slerp_poses_between_identity_and_half_turn() -> None:
    half_turn = Pose.from_rotation(Rotation.from_rotvec([0.0, 0.0, math.pi]), (2.0, 0.0, 0.0))
    path = slerp_poses(Pose.identity(), half_turn, [0.0, 0.25, 0.5, 1.0])
    angles = [p.rotation.magnitude() for p in path]
    assert angles == pytest.approx([0.0, math.pi / 4, math.pi / 2, math.pi], abs=1e-9)
    assert [p.position[0] for p in path] == pytest.approx([0.0, 0.5, 1.0, 2.0])


@pytest.mark.parametrize("quaternion", [(0, 0, 0, 0), (0, 0, 0, 2.0), (0, 0, float("nan"), 1)])
def test_bad_quaternions_are_refused(quaternion) -> None:
    with pytest.raises(GeometryError, match="quaternion"):
        Pose(quaternion=quaternion)


def test_nearly_unit_quaternion_is_normalised() -> None:
    pose = Pose(quaternion=(0.0, 0.0, 0.0, 1.0005))
    assert pose.quaternion == (0.0, 0.0, 0.0, 1.0)


def test_bad_positions_are_refused() -> None:
    with pytest.raises(GeometryError, match="position"):
        Pose(position=(0.0, 1.0))
    with pytest.raises(GeometryError, match="finite"):
        Pose(position=(0.0, float("inf"), 1.0))
    with pytest.raises(GeometryError, match="position"):
        Pose(position=("a", "b", "c"))


def test_from_matrix_rejects_non_rigid_matrices() -> None:
    scaled = np.eye(4)
    scaled[:3, :3] *= 2.0
    with pytest.raises(GeometryError, match="not a rotation"):
        Pose.from_matrix(scaled)
    mirrored = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(GeometryError, match="det"):
        Pose.from_matrix(mirrored)
    projective = np.eye(4)
    projective[3, 0] = 0.1
    with pytest.raises(GeometryError, match="last row"):
        Pose.from_matrix(projective)
    with pytest.raises(GeometryError, match=r"\(4, 4\)"):
        Pose.from_matrix(np.eye(3))


def test_slerp_refuses_fractions_outside_the_unit_interval() -> None:
    with pytest.raises(GeometryError, match=r"\[0, 1\]"):
        Pose().slerp(Pose(position=(1, 0, 0)), 1.5)


def test_pose_estimate_round_trip_and_covariance() -> None:
    pose = Pose(position=(0.4, -0.1, 1.2))
    estimate = PoseEstimate.with_standard_deviations(pose, frame="camera", track_id="pallet_3",
                                                     timestamp=12.5, position_std_m=0.02,
                                                     rotation_std_rad=0.1, label="pallet")
    np.testing.assert_allclose(np.diag(estimate.covariance_matrix),
                               [4e-4, 4e-4, 4e-4, 1e-2, 1e-2, 1e-2])
    assert PoseEstimate.model_validate_json(estimate.model_dump_json()) == estimate
    exact = PoseEstimate(pose=pose, frame="camera", track_id="t", timestamp=0.0)
    assert not exact.covariance_matrix.any()


def test_pose_estimate_rejects_invalid_covariances() -> None:
    asymmetric = np.eye(6)
    asymmetric[0, 1] = 0.5
    with pytest.raises(GeometryError, match="symmetric"):
        PoseEstimate(pose=Pose(), frame="cam", track_id="t", timestamp=0.0, covariance=asymmetric)
    with pytest.raises(GeometryError, match="positive semi-definite"):
        PoseEstimate(pose=Pose(), frame="cam", track_id="t", timestamp=0.0,
                     covariance=-np.eye(6))
    with pytest.raises(GeometryError, match=r"\(6, 6\)"):
        PoseEstimate(pose=Pose(), frame="cam", track_id="t", timestamp=0.0, covariance=np.eye(3))
    with pytest.raises(GeometryError, match="timestamp"):
        PoseEstimate(pose=Pose(), frame="cam", track_id="t", timestamp=float("nan"))
