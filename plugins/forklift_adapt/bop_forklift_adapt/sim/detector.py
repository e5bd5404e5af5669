"""A forward stereo-camera-like pallet detector (paper 4.1.1, "pallet detection").

The camera is fixed to the rear body at ``(camera_x, 0, camera_height)`` in ``V``, looking
along +x and pitched down by ``pitch``. Its optical frame follows the camera convention:
z along the optical axis, x to the right in the image, y down. A pallet is seen when the
centre of its entry face is between ``min_range`` and ``max_range`` metres away, inside the
horizontal and vertical field of view, the entry face turns toward the camera (its normal
within ``max_face_angle`` of the line of sight), and the forks do not carry it.

Each detection is the 6-DoF pose ``T_cam_P`` of the pallet frame ``P`` with Gaussian
errors whose standard deviations grow linearly with range ``r`` (m):
``sigma_pos = pos_std_0 + pos_std_per_m r`` per axis (m) and
``sigma_rot = rot_std_0 + rot_std_per_m r`` per axis (rad). The covariance handed out is
the diagonal of those variances (position first, then rotation vector), which is what the
factor graph needs (range-dependent diagonal noise). Detections are missed with
probability ``miss_0 + miss_per_m r``. Detections carry no identity: ``track_id`` is
``det<k>`` within one frame; associating them with pallets is the mapper's job.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial.transform import Rotation

from bop_core.geometry import PoseEstimate
from bop_forklift_adapt.sim.contact import inverse_matrix
from bop_forklift_adapt.sim.planar import Planar, pose_of_matrix, se3_matrix

#: Rotation from the optical frame (z forward, x right, y down) to a body-like frame
#: (x forward, y left, z up): columns are the optical axes expressed in the body frame.
OPTICAL_IN_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
CAMERA_FRAME = "stereo_camera_optical"


class DetectorParams(BaseModel):
    """Mounting (m, rad), field of view (rad), range (m), noise and miss model."""

    model_config = ConfigDict(frozen=True)
    camera_x: float = 0.55
    camera_height: float = 0.9
    pitch: float = Field(default=0.17, description="down-pitch of the optical axis (rad)")
    horizontal_fov: float = math.radians(90.0)
    vertical_fov: float = math.radians(70.0)
    min_range: float = 0.8
    max_range: float = 9.0
    max_face_angle: float = math.radians(75.0)
    pos_std_0: float = 0.004
    pos_std_per_m: float = 0.006
    rot_std_0: float = math.radians(0.2)
    rot_std_per_m: float = math.radians(0.3)
    miss_0: float = 0.03
    miss_per_m: float = 0.01


def camera_matrix(vehicle_pose: Planar, params: DetectorParams) -> np.ndarray:
    """``T_W_cam`` (4, 4) of the optical frame for a rear-axle pose."""
    c, s = math.cos(vehicle_pose[2]), math.sin(vehicle_pose[2])
    body = se3_matrix(vehicle_pose[0] + c * params.camera_x, vehicle_pose[1] + s * params.camera_x,
                      vehicle_pose[2], params.camera_height, params.pitch)
    optical = np.eye(4)
    optical[:3, :3] = OPTICAL_IN_BODY
    return body @ optical


def visible(t_cam_p: np.ndarray, params: DetectorParams) -> bool:
    """Whether a pallet at ``T_cam_P`` passes the range, field-of-view and facing tests."""
    p = t_cam_p[:3, 3]
    distance = float(np.linalg.norm(p))
    if not params.min_range <= distance <= params.max_range or p[2] <= 0.0:
        return False
    if abs(math.atan2(p[0], p[2])) > params.horizontal_fov / 2:
        return False
    if abs(math.atan2(p[1], p[2])) > params.vertical_fov / 2:
        return False
    entry_normal = -t_cam_p[:3, 0]  # the face looks out along -x of P
    cos_angle = float(np.dot(entry_normal, -p / distance))
    return cos_angle >= math.cos(params.max_face_angle)


class PalletDetector:
    """Noisy 6-DoF pallet detections in the camera optical frame."""

    def __init__(self, params: DetectorParams | None = None):
        self.params = params or DetectorParams()

    def detect(self, vehicle_pose: Planar, pallets: list[tuple[str, np.ndarray, bool]],
               rng: np.random.Generator, timestamp: float) -> list[PoseEstimate]:
        """Detections for ``pallets`` as ``(id, T_W_P, carried)``; ids are not revealed."""
        p = self.params
        t_cam_w = inverse_matrix(camera_matrix(vehicle_pose, p))
        estimates = []
        for _, pose, carried in pallets:
            if carried:
                continue
            t_cam_p = t_cam_w @ pose
            if not visible(t_cam_p, p):
                continue
            distance = float(np.linalg.norm(t_cam_p[:3, 3]))
            if rng.random() < p.miss_0 + p.miss_per_m * distance:
                continue
            pos_std = p.pos_std_0 + p.pos_std_per_m * distance
            rot_std = p.rot_std_0 + p.rot_std_per_m * distance
            noisy = t_cam_p.copy()
            noisy[:3, 3] += rng.normal(0.0, pos_std, 3)
            noisy[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, rot_std, 3)).as_matrix() \
                @ t_cam_p[:3, :3]
            estimates.append(PoseEstimate.with_standard_deviations(
                pose_of_matrix(noisy), CAMERA_FRAME, f"det{len(estimates)}", timestamp,
                pos_std, rot_std, label="pallet"))
        return estimates
