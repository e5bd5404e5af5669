"""Sensor measurements fed to the pallet mapper: odometry, GNSS fixes, pallet detections.

Frames (all right-handed, metres and radians):

- ``map``: the global mission frame, x east, y north, z up (GNSS fixes are given in it).
- ``vehicle``: the rear body frame of the forklift, x forward, y left, z up; the poses
  ``X_t`` the mapper estimates are ``T_map_vehicle``.
- ``camera``: the detector's optical frame, x right, y down, z along the optical axis
  (depth); ``camera_extrinsic`` is ``T_vehicle_camera``.
- ``pallet``: the pallet's own frame (origin at its centre, x toward its front face, z up).

Covariances use the core's order (:class:`bop_core.geometry.PoseEstimate`): position
x, y, z (m^2) first, then rotation vector x, y, z (rad^2).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, field_validator, model_validator
from scipy.spatial.transform import Rotation

from bop_core.errors import PerceptionError
from bop_core.geometry import Pose, PoseEstimate


class MeasurementError(PerceptionError):
    """A measurement record or a mapper input is malformed or inconsistent.

    Not a ``ValueError``: raised inside a pydantic validator it propagates as itself.
    """


def checked_covariance(value: object, size: int, field: str) -> tuple[tuple[float, ...], ...]:
    """``value`` as a symmetric positive-definite (size, size) matrix, or :class:`MeasurementError`.

    A covariance that enters a factor graph must be invertible, so zero variances are
    rejected (unlike simulator ground truth in the core's ``PoseEstimate``).
    """
    try:
        cov = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise MeasurementError(f"{field} must be a ({size}, {size}) array of numbers: {exc}"
                               ) from exc
    if cov.shape != (size, size):
        raise MeasurementError(f"{field} must have shape ({size}, {size}), got {cov.shape}")
    if not np.all(np.isfinite(cov)):
        raise MeasurementError(f"{field} has non-finite entries")
    scale = max(1e-12, float(np.max(np.abs(cov))))
    if not np.allclose(cov, cov.T, atol=1e-9 * scale):
        raise MeasurementError(f"{field} must be symmetric")
    smallest = float(np.min(np.linalg.eigvalsh(cov)))
    if smallest <= 0.0:
        raise MeasurementError(f"{field} must be positive definite (smallest eigenvalue "
                               f"{smallest:.3g}); give every axis a non-zero variance")
    return tuple(tuple(float(x) for x in row) for row in cov)


def _finite_vector(value: object, length: int, field: str) -> tuple[float, ...]:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise MeasurementError(f"{field} must be {length} numbers, got {value!r}") from exc
    if array.shape != (length,) or not np.all(np.isfinite(array)):
        raise MeasurementError(f"{field} must be {length} finite numbers, got {value!r}")
    return tuple(float(x) for x in array)


def _finite_time(value: object, field: str) -> float:
    try:
        seconds = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise MeasurementError(f"{field} must be seconds (a number), got {value!r}") from exc
    if not np.isfinite(seconds):
        raise MeasurementError(f"{field} must be finite seconds, got {value!r}")
    return seconds


class OdometryIncrement(BaseModel):
    """Wheel odometry between two instants: ``T_vehicle(start)_vehicle(end)``.

    ``covariance`` (6, 6) is the increment's uncertainty in the vehicle frame at the end
    of the increment (gtsam's ``BetweenFactor`` convention; for short increments start
    and end frames coincide to first order), position block in m^2, rotation in rad^2.
    Use :meth:`from_planar` for an SE(2) increment.
    """

    model_config = ConfigDict(frozen=True)
    start_time: float
    end_time: float
    increment: Pose
    covariance: tuple[tuple[float, ...], ...]

    @field_validator("start_time", "end_time", mode="before")
    @classmethod
    def _check_time(cls, value: object) -> float:
        return _finite_time(value, "odometry time")

    @field_validator("covariance", mode="before")
    @classmethod
    def _check_covariance(cls, value: object) -> tuple[tuple[float, ...], ...]:
        return checked_covariance(value, 6, "odometry covariance")

    @model_validator(mode="after")
    def _check_order(self) -> OdometryIncrement:
        if self.end_time <= self.start_time:
            raise MeasurementError(f"odometry end_time {self.end_time} s must be after "
                                   f"start_time {self.start_time} s")
        return self

    @property
    def covariance_matrix(self) -> np.ndarray:
        """The (6, 6) covariance as a fresh array."""
        return np.array(self.covariance, dtype=float)

    @classmethod
    def from_planar(cls, start_time: float, end_time: float, dx_m: float, dy_m: float,
                    dyaw_rad: float, planar_covariance: Sequence[Sequence[float]] | np.ndarray,
                    out_of_plane_std: tuple[float, float, float] = (1e-3, 1e-3, 1e-3)
                    ) -> OdometryIncrement:
        """An SE(2) increment ``(dx, dy, dyaw)`` in the start vehicle frame, lifted to SE(3).

        ``planar_covariance`` (3, 3) is over ``(x m, y m, yaw rad)``; ``out_of_plane_std``
        gives the standard deviations of z (m), roll and pitch (rad), which flat-ground
        odometry knows to be small but not exactly zero.
        """
        planar = np.array(checked_covariance(planar_covariance, 3, "planar odometry covariance"))
        z_std, roll_std, pitch_std = (float(s) for s in out_of_plane_std)
        if min(z_std, roll_std, pitch_std) <= 0:
            raise MeasurementError(f"out_of_plane_std must be positive, got {out_of_plane_std}")
        cov = np.zeros((6, 6))
        index = [0, 1, 5]  # x, y, yaw in the (x, y, z, rx, ry, rz) order
        cov[np.ix_(index, index)] = planar
        cov[2, 2], cov[3, 3], cov[4, 4] = z_std**2, roll_std**2, pitch_std**2
        pose = Pose.from_rotation(Rotation.from_euler("z", dyaw_rad), (dx_m, dy_m, 0.0))
        return cls(start_time=start_time, end_time=end_time, increment=pose, covariance=cov)


class GnssFix(BaseModel):
    """An RTK-GNSS position fix of the antenna in the ``map`` frame.

    ``position`` (3,) metres in ``map``; ``covariance`` (3, 3) m^2 in ``map``;
    ``antenna_offset`` (3,) metres, the antenna's position in the ``vehicle`` frame (lever
    arm; zero when the fix is already reduced to the vehicle origin).
    """

    model_config = ConfigDict(frozen=True)
    timestamp: float
    position: tuple[float, float, float]
    covariance: tuple[tuple[float, ...], ...]
    antenna_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @field_validator("timestamp", mode="before")
    @classmethod
    def _check_time(cls, value: object) -> float:
        return _finite_time(value, "GNSS timestamp")

    @field_validator("position", "antenna_offset", mode="before")
    @classmethod
    def _check_vector(cls, value: object) -> tuple[float, ...]:
        return _finite_vector(value, 3, "GNSS position / antenna_offset")

    @field_validator("covariance", mode="before")
    @classmethod
    def _check_covariance(cls, value: object) -> tuple[tuple[float, ...], ...]:
        return checked_covariance(value, 3, "GNSS covariance")

    @property
    def covariance_matrix(self) -> np.ndarray:
        """The (3, 3) covariance as a fresh array (m^2)."""
        return np.array(self.covariance, dtype=float)


class RangeDependentDetectionNoise(BaseModel):
    """Detector noise whose standard deviations grow linearly with range.

    At range ``r`` (metres, camera origin to pallet origin) the standard deviation of
    axis ``i`` is ``at_zero[i] + per_metre[i] * r``. Position errors are along the camera
    axes (x right, y down, z depth; metres), rotation errors are rotation-vector
    components about the camera axes applied at the pallet (radians). The covariance is
    diagonal in those camera axes (stereo depth error is the largest one).
    """

    model_config = ConfigDict(frozen=True)
    position_std_at_zero_m: tuple[float, float, float] = (0.01, 0.01, 0.015)
    position_std_per_m: tuple[float, float, float] = (0.003, 0.003, 0.006)
    rotation_std_at_zero_rad: tuple[float, float, float] = (0.01, 0.01, 0.01)
    rotation_std_per_m: tuple[float, float, float] = (0.002, 0.002, 0.002)

    @model_validator(mode="after")
    def _check_positive(self) -> RangeDependentDetectionNoise:
        at_zero = self.position_std_at_zero_m + self.rotation_std_at_zero_rad
        slopes = self.position_std_per_m + self.rotation_std_per_m
        if min(at_zero) <= 0 or min(slopes) < 0:
            raise MeasurementError("detection noise: standard deviations at zero range must "
                                   "be positive and per-metre slopes non-negative, got "
                                   f"{self.model_dump()}")
        return self

    def standard_deviations(self, range_m: float) -> np.ndarray:
        """(6,) standard deviations ``(x, y, z m, rx, ry, rz rad)``, camera axes, at ``range_m``."""
        if not np.isfinite(range_m) or range_m < 0:
            raise MeasurementError(f"range must be finite and non-negative, got {range_m}")
        at_zero = np.array(self.position_std_at_zero_m + self.rotation_std_at_zero_rad)
        slopes = np.array(self.position_std_per_m + self.rotation_std_per_m)
        return at_zero + slopes * range_m

    def camera_covariance(self, pose_in_camera: Pose) -> np.ndarray:
        """The (6, 6) diagonal covariance in camera axes of a detection at ``pose_in_camera``."""
        range_m = float(np.linalg.norm(pose_in_camera.translation))
        return np.diag(self.standard_deviations(range_m) ** 2)


class PalletDetection(BaseModel):
    """One track-free pallet detection: ``T_camera_pallet`` and the camera extrinsic.

    ``pose_in_camera`` is the pallet pose in the camera frame; ``camera_extrinsic`` is
    ``T_vehicle_camera``. ``covariance`` (6, 6), optional, is the detection's uncertainty
    in camera axes (position m^2 then rotation rad^2, see
    :class:`RangeDependentDetectionNoise`); when absent the mapper derives it from its
    range-dependent noise model. The detector gives no identity: the mapper associates.
    """

    model_config = ConfigDict(frozen=True)
    timestamp: float
    pose_in_camera: Pose
    camera_extrinsic: Pose
    label: str = "pallet"
    covariance: tuple[tuple[float, ...], ...] | None = None

    @field_validator("timestamp", mode="before")
    @classmethod
    def _check_time(cls, value: object) -> float:
        return _finite_time(value, "detection timestamp")

    @field_validator("covariance", mode="before")
    @classmethod
    def _check_covariance(cls, value: object) -> tuple[tuple[float, ...], ...] | None:
        if value is None:
            return None
        return checked_covariance(value, 6, "detection covariance")

    @classmethod
    def from_pose_estimate(cls, estimate: PoseEstimate, camera_extrinsic: Pose
                           ) -> PalletDetection:
        """A detection from a core :class:`~bop_core.geometry.PoseEstimate` in the camera frame.

        The estimate's track id is dropped (the mapper associates by itself); its
        covariance is kept when positive definite, otherwise (e.g. all zeros) the mapper's
        range-dependent model is used.
        """
        covariance = estimate.covariance_matrix
        usable = bool(np.all(np.linalg.eigvalsh(covariance) > 0.0))
        return cls(timestamp=estimate.timestamp, pose_in_camera=estimate.pose,
                   camera_extrinsic=camera_extrinsic, label=estimate.label or "pallet",
                   covariance=covariance if usable else None)

    @property
    def range_m(self) -> float:
        """Distance from the camera origin to the pallet origin, metres."""
        return float(np.linalg.norm(self.pose_in_camera.translation))

    @property
    def pose_in_vehicle(self) -> Pose:
        """``T_vehicle_pallet = T_vehicle_camera @ T_camera_pallet``."""
        return self.camera_extrinsic @ self.pose_in_camera

    def camera_covariance(self, noise: RangeDependentDetectionNoise) -> np.ndarray:
        """This detection's (6, 6) covariance in camera axes: its own, else from ``noise``."""
        if self.covariance is not None:
            return np.array(self.covariance, dtype=float)
        return noise.camera_covariance(self.pose_in_camera)
