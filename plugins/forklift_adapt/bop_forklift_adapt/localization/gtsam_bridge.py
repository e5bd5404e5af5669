"""Conversions between the core's records and gtsam's types.

gtsam orders a ``Pose3`` tangent vector as ``(rotation, translation)`` and perturbs on
the right, ``T * Exp(xi)``, so a covariance of a pose is expressed in that pose's own
(body) frame. The core orders covariances ``(position, rotation)``. The functions here
are the only place that permutes between the two.
"""

from __future__ import annotations

import gtsam
import numpy as np

from bop_core.geometry import Pose

#: Index permutation from the core's (position, rotation) order to gtsam's (rotation, position).
_CORE_TO_GTSAM = np.array([3, 4, 5, 0, 1, 2])


def pose_to_gtsam(pose: Pose) -> gtsam.Pose3:
    """The core ``Pose`` as a ``gtsam.Pose3`` (same transform)."""
    return gtsam.Pose3(pose.as_matrix())


def pose_from_gtsam(pose: gtsam.Pose3) -> Pose:
    """A ``gtsam.Pose3`` as the core ``Pose`` (same transform)."""
    return Pose.from_matrix(pose.matrix())


def covariance_to_gtsam_order(covariance: np.ndarray) -> np.ndarray:
    """A (6, 6) covariance from the core's (position, rotation) order to gtsam's order."""
    return np.asarray(covariance, dtype=float)[np.ix_(_CORE_TO_GTSAM, _CORE_TO_GTSAM)]


def covariance_from_gtsam_order(covariance: np.ndarray) -> np.ndarray:
    """A (6, 6) covariance from gtsam's (rotation, position) order to the core's order."""
    inverse = np.argsort(_CORE_TO_GTSAM)
    return np.asarray(covariance, dtype=float)[np.ix_(inverse, inverse)]


def camera_axes_covariance_to_pallet_frame(camera_covariance: np.ndarray,
                                           pose_in_camera: Pose) -> np.ndarray:
    """A detection covariance from camera axes to the pallet's right-perturbation frame.

    ``camera_covariance`` (6, 6), core order, describes ``p_meas = p + dp`` and
    ``R_meas = Exp(dtheta) R`` with ``dp``, ``dtheta`` along the camera axes. In gtsam's
    convention ``T_meas = T Exp(xi)`` this is ``xi = (R^T dtheta, R^T dp)``, so the result
    (gtsam order) is ``B Sigma B^T`` with ``B = diag(R^T, R^T)``, ``R = R_camera_pallet``.
    It is the covariance of the relative pose ``T_vehicle_pallet`` too, because composing
    with the fixed extrinsic on the left does not change a right perturbation.
    """
    rotation_t = pose_in_camera.rotation.as_matrix().T
    block = np.zeros((6, 6))
    block[:3, :3] = rotation_t
    block[3:, 3:] = rotation_t
    sigma = block @ covariance_to_gtsam_order(camera_covariance) @ block.T
    return 0.5 * (sigma + sigma.T)


def yaw_of(pose: Pose) -> float:
    """Heading of ``pose`` in radians: the angle of its x axis projected onto the map xy plane."""
    x_axis = pose.rotation.as_matrix()[:, 0]
    return float(np.arctan2(x_axis[1], x_axis[0]))
