"""Planar (x, y, theta) rigid transforms on plain floats, for the simulator's inner loops.

A planar pose ``(x, y, theta)`` maps a child frame into a parent frame: a point ``p`` in the
child frame is ``R(theta) p + (x, y)`` in the parent. Metres and radians; theta is wrapped
to ``(-pi, pi]`` by :func:`wrap_angle` wherever it is returned.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from bop_core.geometry import Pose

Planar = tuple[float, float, float]


def wrap_angle(angle: float) -> float:
    """``angle`` in radians wrapped to ``(-pi, pi]``."""
    wrapped = math.atan2(math.sin(angle), math.cos(angle))
    return math.pi if wrapped == -math.pi else wrapped


def compose(a: Planar, b: Planar) -> Planar:
    """``a @ b``: the pose ``b`` (given in frame ``a``) expressed in ``a``'s parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(a[2] + b[2]))


def inverse(a: Planar) -> Planar:
    """The inverse transform of ``a``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], wrap_angle(-a[2]))


def relative(pose: Planar, frame: Planar) -> Planar:
    """``pose`` (in the parent frame) expressed in ``frame``: ``frame^-1 @ pose``."""
    return compose(inverse(frame), pose)


def transform_points(frame: Planar, points: np.ndarray) -> np.ndarray:
    """Points (N, 2) given in ``frame`` mapped into its parent frame."""
    c, s = math.cos(frame[2]), math.sin(frame[2])
    pts = np.asarray(points, dtype=float)
    return np.column_stack((frame[0] + c * pts[:, 0] - s * pts[:, 1],
                            frame[1] + s * pts[:, 0] + c * pts[:, 1]))


def se3_matrix(x: float, y: float, theta: float, z: float = 0.0, pitch: float = 0.0
               ) -> np.ndarray:
    """Homogeneous (4, 4) of a yaw ``theta`` then pitch ``pitch`` (about the new y axis,
    positive = x axis tipping down), at ``(x, y, z)``."""
    cy, sy = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(pitch), math.sin(pitch)
    m = np.eye(4)
    m[:3, :3] = np.array([[cy * cp, -sy, cy * sp], [sy * cp, cy, sy * sp], [-sp, 0.0, cp]])
    m[:3, 3] = (x, y, z)
    return m


def planar_of_matrix(matrix: np.ndarray) -> Planar:
    """``(x, y, yaw)`` of a homogeneous (4, 4): the heading of its x axis on the x-y plane."""
    return (float(matrix[0, 3]), float(matrix[1, 3]),
            float(math.atan2(matrix[1, 0], matrix[0, 0])))


def pose_of_matrix(matrix: np.ndarray) -> Pose:
    """A core :class:`~bop_core.geometry.Pose` from a proper homogeneous (4, 4)."""
    return Pose(position=tuple(matrix[:3, 3]),
                quaternion=tuple(Rotation.from_matrix(matrix[:3, :3]).as_quat()))


def pose_of_planar(pose: Planar, z: float = 0.0) -> Pose:
    """A core :class:`~bop_core.geometry.Pose` of a planar pose at height ``z`` (m)."""
    return pose_of_matrix(se3_matrix(pose[0], pose[1], pose[2], z))
