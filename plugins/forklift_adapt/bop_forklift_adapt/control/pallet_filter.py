"""Fusing pallet detections into one pose estimate in the vehicle's estimation frame.

Each detection ``T_cam_P`` (camera optical frame) is mapped into the frame the vehicle
pose is estimated in (odometry, or GNSS-aided odometry) through that pose and the camera mounting
(:func:`~bop_forklift_adapt.sim.detector.camera_matrix`), then fused with the earlier
ones by inverse-variance weighting of ``(x, y, z)`` and of the heading (on the unit
circle). A detection is associated with the tracked pallet when its position lies within
``gate`` metres of the current estimate (nearest first); the others are ignored.
"""

from __future__ import annotations

import math

import numpy as np

from bop_core.geometry import PoseEstimate
from bop_forklift_adapt.sim.detector import DetectorParams, camera_matrix
from bop_forklift_adapt.sim.planar import Planar


class PalletPoseFilter:
    """One pallet's pose ``(x, y, theta, z)`` in the estimation frame, from detections."""

    def __init__(self, prior: tuple[float, float, float, float], detector: DetectorParams,
                 gate: float = 0.8):
        self.detector = detector
        self.gate = gate
        self.estimate = prior
        self.count = 0
        self._weights = np.zeros(2)  # position, heading
        self._sums = np.zeros(5)  # w x, w y, w z, w cos, w sin

    def update(self, vehicle_pose: Planar, detections: tuple[PoseEstimate, ...] | list
               ) -> bool:
        """Fuse the associated detection of one frame, given the vehicle's rear-axle pose
        in the estimation frame; True when a detection was used."""
        if not detections:
            return False
        t_o_cam = camera_matrix(vehicle_pose, self.detector)
        best = None
        for detection in detections:
            t_o_p = t_o_cam @ detection.pose.as_matrix()
            distance = math.hypot(t_o_p[0, 3] - self.estimate[0], t_o_p[1, 3] - self.estimate[1])
            if distance <= self.gate and (best is None or distance < best[0]):
                best = (distance, t_o_p, detection.covariance_matrix)
        if best is None:
            return False
        _, t_o_p, covariance = best
        w_pos = 1.0 / max(float(covariance[0, 0]), 1e-8)
        w_rot = 1.0 / max(float(covariance[5, 5]), 1e-10)
        heading = math.atan2(t_o_p[1, 0], t_o_p[0, 0])
        self._weights += (w_pos, w_rot)
        self._sums += (w_pos * t_o_p[0, 3], w_pos * t_o_p[1, 3], w_pos * t_o_p[2, 3],
                       w_rot * math.cos(heading), w_rot * math.sin(heading))
        self.count += 1
        self.estimate = (self._sums[0] / self._weights[0], self._sums[1] / self._weights[0],
                         math.atan2(self._sums[4], self._sums[3]),
                         self._sums[2] / self._weights[0])
        return True

    @property
    def position_std(self) -> float:
        """Standard deviation (m) of the fused position per axis (inf before any detection)."""
        return math.inf if self._weights[0] == 0 else 1.0 / math.sqrt(self._weights[0])
