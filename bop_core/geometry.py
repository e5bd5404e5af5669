"""Rigid transforms in SE(3) and 6-DoF pose estimates.

A :class:`Pose` ``T_a_b`` maps coordinates expressed in frame ``b`` to frame ``a``:
``p_a = R p_b + t`` with ``t`` in metres and ``R`` stored as a unit quaternion in
scalar-last order ``(x, y, z, w)`` (the scipy convention). Composition follows the
matrix product, ``T_a_c = T_a_b @ T_b_c``. Rotations go through
:class:`scipy.spatial.transform.Rotation`; interpolation uses scipy's ``Slerp``.

Poses are frozen pydantic records, so they serialise to and from JSON
(``pose.model_dump_json()`` / ``Pose.model_validate_json(text)``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from scipy.spatial.transform import Rotation, Slerp

from bop_core.errors import GeometryError

#: A quaternion whose norm is further than this from 1 is rejected rather than normalised.
QUATERNION_NORM_TOLERANCE = 1e-3
#: Largest deviation from orthonormality accepted in :meth:`Pose.from_matrix`.
ROTATION_MATRIX_TOLERANCE = 1e-6


def _finite_vector(value: object, length: int, field: str) -> tuple[float, ...]:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{field} must be {length} numbers, got {value!r}") from exc
    if array.shape != (length,):
        raise GeometryError(f"{field} must have shape ({length},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise GeometryError(f"{field} must be finite, got {array.tolist()}")
    return tuple(float(x) for x in array)


class Pose(BaseModel):
    """An SE(3) transform: ``position`` (3,) in metres, ``quaternion`` (x, y, z, w) unit.

    The quaternion is normalised on construction when its norm is within
    :data:`QUATERNION_NORM_TOLERANCE` of 1; otherwise :class:`GeometryError` is raised.
    ``q`` and ``-q`` are the same rotation; the sign given is kept.
    """

    model_config = ConfigDict(frozen=True)
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quaternion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    @field_validator("position", mode="before")
    @classmethod
    def _check_position(cls, value: object) -> tuple[float, ...]:
        return _finite_vector(value, 3, "position")

    @field_validator("quaternion", mode="before")
    @classmethod
    def _check_quaternion(cls, value: object) -> tuple[float, ...]:
        quat = np.asarray(_finite_vector(value, 4, "quaternion (x, y, z, w)"))
        norm = float(np.linalg.norm(quat))
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise GeometryError(f"quaternion (x, y, z, w) {quat.tolist()} has norm {norm:.6g}; "
                                "expected a unit quaternion (scalar last)")
        if abs(norm - 1.0) <= 4 * np.finfo(float).eps:
            return tuple(float(x) for x in quat)  # already unit: keep bits (exact JSON round trip)
        return tuple(float(x) for x in quat / norm)

    # --- construction -------------------------------------------------------------------
    @classmethod
    def identity(cls) -> Pose:
        """The identity transform."""
        return cls()

    @classmethod
    def from_rotation(cls, rotation: Rotation, translation: Sequence[float] | np.ndarray = (0, 0, 0)
                      ) -> Pose:
        """A pose from a single scipy ``Rotation`` and a translation (3,) in metres."""
        if not rotation.single:
            raise GeometryError(f"expected a single rotation, got a stack of {len(rotation)}")
        return cls(position=tuple(np.asarray(translation, dtype=float)),
                   quaternion=tuple(rotation.as_quat()))

    @classmethod
    def from_matrix(cls, matrix: np.ndarray | Sequence[Sequence[float]]) -> Pose:
        """A pose from a homogeneous (4, 4) matrix ``[[R, t], [0, 0, 0, 1]]``.

        Raises :class:`GeometryError` when the shape is wrong, an entry is not finite, the
        last row is not ``[0, 0, 0, 1]`` or ``R`` is not a proper rotation (orthonormal,
        determinant +1, within :data:`ROTATION_MATRIX_TOLERANCE`).
        """
        m = np.asarray(matrix, dtype=float)
        if m.shape != (4, 4):
            raise GeometryError(f"homogeneous matrix must have shape (4, 4), got {m.shape}")
        if not np.all(np.isfinite(m)):
            raise GeometryError("homogeneous matrix has non-finite entries")
        if not np.allclose(m[3], (0.0, 0.0, 0.0, 1.0), atol=ROTATION_MATRIX_TOLERANCE):
            raise GeometryError(f"last row of a homogeneous matrix must be [0, 0, 0, 1], "
                                f"got {m[3].tolist()}")
        rot = m[:3, :3]
        error = float(np.max(np.abs(rot @ rot.T - np.eye(3))))
        if error > ROTATION_MATRIX_TOLERANCE or np.linalg.det(rot) <= 0:
            raise GeometryError(f"upper-left 3x3 block is not a rotation "
                                f"(|R R^T - I| = {error:.3g}, det = {np.linalg.det(rot):.6g})")
        return cls.from_rotation(Rotation.from_matrix(rot), m[:3, 3])

    # --- views --------------------------------------------------------------------------
    @property
    def translation(self) -> np.ndarray:
        """The translation (3,) in metres, a fresh array."""
        return np.array(self.position, dtype=float)

    @property
    def rotation(self) -> Rotation:
        """The rotation as a scipy ``Rotation``."""
        return Rotation.from_quat(self.quaternion)

    def as_matrix(self) -> np.ndarray:
        """The homogeneous (4, 4) matrix of this transform."""
        m = np.eye(4)
        m[:3, :3] = self.rotation.as_matrix()
        m[:3, 3] = self.position
        return m

    # --- algebra ------------------------------------------------------------------------
    def __matmul__(self, other: Pose) -> Pose:
        """Composition ``self @ other``: apply ``other`` first, then ``self``."""
        if not isinstance(other, Pose):
            return NotImplemented
        rot = self.rotation
        return Pose.from_rotation(rot * other.rotation,
                                  rot.apply(other.translation) + self.translation)

    def inverse(self) -> Pose:
        """The inverse transform: ``T @ T.inverse()`` is the identity."""
        inv = self.rotation.inv()
        return Pose.from_rotation(inv, -inv.apply(self.translation))

    def relative_to(self, other: Pose) -> Pose:
        """This pose expressed in ``other``'s frame: ``other.inverse() @ self``.

        Both poses must be given in the same parent frame; then
        ``other @ self.relative_to(other) == self``.
        """
        return other.inverse() @ self

    def transform_points(self, points: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
        """Map points (N, 3) or (3,) from this pose's child frame into its parent frame."""
        pts = np.asarray(points, dtype=float)
        if pts.shape[-1:] != (3,) or pts.ndim > 2:
            raise GeometryError(f"points must have shape (3,) or (N, 3), got {pts.shape}")
        return self.rotation.apply(pts) + self.translation

    def distance_to(self, other: Pose) -> tuple[float, float]:
        """``(translation distance in metres, rotation angle in radians)`` between two poses."""
        metres = float(np.linalg.norm(self.translation - other.translation))
        radians = float((self.rotation.inv() * other.rotation).magnitude())
        return metres, radians

    def is_close(self, other: Pose, atol_m: float = 1e-9, atol_rad: float = 1e-9) -> bool:
        """True when both the translation and the rotation differences are within tolerance."""
        metres, radians = self.distance_to(other)
        return metres <= atol_m and radians <= atol_rad

    def slerp(self, other: Pose, t: float) -> Pose:
        """Interpolate toward ``other``: position linearly, rotation by Slerp; ``t`` in [0, 1].

        ``t = 0`` gives ``self`` and ``t = 1`` gives ``other``.
        """
        return slerp_poses(self, other, [t])[0]


def slerp_poses(start: Pose, end: Pose, fractions: Sequence[float] | np.ndarray) -> list[Pose]:
    """Poses at the given ``fractions`` (each in [0, 1]) of the way from ``start`` to ``end``.

    Positions are interpolated linearly (metres), rotations along the SO(3) geodesic
    (scipy ``Slerp``). Raises :class:`GeometryError` for fractions outside [0, 1] or
    non-finite ones.
    """
    ts = np.asarray(fractions, dtype=float).reshape(-1)
    if not np.all(np.isfinite(ts)) or np.any(ts < 0.0) or np.any(ts > 1.0):
        raise GeometryError(f"interpolation fractions must lie in [0, 1], got {ts.tolist()}")
    keys = Rotation.from_quat(np.stack([start.quaternion, end.quaternion]))
    rotations = Slerp([0.0, 1.0], keys)(ts)
    positions = (1.0 - ts)[:, None] * start.translation + ts[:, None] * end.translation
    return [Pose.from_rotation(rotations[i], positions[i]) for i in range(len(ts))]


class PoseEstimate(BaseModel):
    """One perceived entity: a 6-DoF pose in a named frame, with identity and uncertainty.

    - ``pose``: ``T_frame_entity``, the entity's pose expressed in ``frame`` (for a
      :class:`~bop_core.protocols.Perception` this is the sensor frame).
    - ``frame``: name of the frame the pose is expressed in, e.g. ``"camera_color"``.
    - ``track_id``: the tracker's identity for this entity, stable across time steps.
    - ``label``: semantic class, e.g. ``"pallet"`` or ``"red_cube"``.
    - ``covariance``: (6, 6) covariance of the pose error, rows/columns ordered as position
      x, y, z (m^2) then rotation vector x, y, z (rad^2); symmetric positive semi-definite.
      All zeros means exact (simulator ground truth).
    - ``timestamp``: acquisition time in seconds (the platform's clock).
    """

    model_config = ConfigDict(frozen=True)
    pose: Pose
    frame: str = Field(min_length=1)
    track_id: str = Field(min_length=1)
    label: str = ""
    covariance: tuple[tuple[float, ...], ...] = tuple((0.0,) * 6 for _ in range(6))
    timestamp: float

    @field_validator("covariance", mode="before")
    @classmethod
    def _check_covariance(cls, value: object) -> tuple[tuple[float, ...], ...]:
        try:
            cov = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise GeometryError(f"covariance must be a (6, 6) array of numbers: {exc}") from exc
        if cov.shape != (6, 6):
            raise GeometryError(f"covariance must have shape (6, 6), got {cov.shape}")
        if not np.all(np.isfinite(cov)):
            raise GeometryError("covariance has non-finite entries")
        scale = max(1.0, float(np.max(np.abs(cov))))
        if not np.allclose(cov, cov.T, atol=1e-9 * scale):
            raise GeometryError("covariance must be symmetric")
        smallest = float(np.min(np.linalg.eigvalsh(cov)))
        if smallest < -1e-9 * scale:
            raise GeometryError(f"covariance must be positive semi-definite "
                                f"(smallest eigenvalue {smallest:.3g})")
        return tuple(tuple(float(x) for x in row) for row in cov)

    @field_validator("timestamp")
    @classmethod
    def _finite_timestamp(cls, value: float) -> float:
        if not np.isfinite(value):
            raise GeometryError(f"timestamp must be finite seconds, got {value}")
        return value

    @model_validator(mode="after")
    def _strip_names(self) -> PoseEstimate:
        if not self.frame.strip() or not self.track_id.strip():
            raise GeometryError("frame and track_id must not be blank")
        return self

    @property
    def covariance_matrix(self) -> np.ndarray:
        """The (6, 6) covariance as a fresh array (m^2 for position, rad^2 for rotation)."""
        return np.array(self.covariance, dtype=float)

    @classmethod
    def with_standard_deviations(cls, pose: Pose, frame: str, track_id: str, timestamp: float,
                                 position_std_m: float, rotation_std_rad: float,
                                 label: str = "") -> PoseEstimate:
        """An estimate with a diagonal covariance from per-axis standard deviations."""
        if position_std_m < 0 or rotation_std_rad < 0:
            raise GeometryError("standard deviations must be non-negative")
        diagonal = [position_std_m**2] * 3 + [rotation_std_rad**2] * 3
        return cls(pose=pose, frame=frame, track_id=track_id, label=label,
                   covariance=np.diag(diagonal), timestamp=timestamp)
