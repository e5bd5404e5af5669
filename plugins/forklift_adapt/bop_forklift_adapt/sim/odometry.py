"""Wheel odometry with drift, and RTK-GNSS (paper 4.1.1, "joint localization").

Odometry integrates eq. 7 with the measured rear-axle speed and articulation in its own
frame ``O`` (which coincides with the world frame at reset): the speed has a per-episode
scale error ``N(0, scale_std)`` and white noise, the articulation encoder a per-episode
bias and white noise, so the pose drifts slowly (about 1 % of the distance travelled).

RTK-GNSS measures the world position of the antenna (above the rear axle, z =
``antenna_height``) with ``horizontal_std`` / ``vertical_std`` metres of white noise when
it has a fix; each update loses the fix with probability ``dropout``.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict

from bop_forklift_adapt.sim.planar import Planar
from bop_forklift_adapt.sim.vehicle import VehicleParams, integrate


class OdometryParams(BaseModel):
    """Noise of the wheel-speed and articulation encoders."""

    model_config = ConfigDict(frozen=True)
    scale_std: float = 0.01
    speed_noise_std: float = 0.01
    gamma_bias_std: float = 0.003
    gamma_noise_std: float = 0.002


class WheelOdometry:
    """Dead reckoning through eq. 7 from noisy encoder readings."""

    def __init__(self, vehicle: VehicleParams, params: OdometryParams,
                 rng: np.random.Generator, start: Planar = (0.0, 0.0, 0.0)):
        self.vehicle = vehicle
        self.params = params
        self.rng = rng
        self.scale = 1.0 + rng.normal(0.0, params.scale_std)
        self.gamma_bias = rng.normal(0.0, params.gamma_bias_std)
        self.pose: Planar = start
        self.speed = 0.0
        self.gamma = 0.0

    def update(self, true_speed: float, true_gamma: float, true_gamma_rate: float,
               dt: float) -> None:
        """Integrate one physics step of ``dt`` seconds from the true encoder values."""
        self.speed = true_speed * self.scale + self.rng.normal(0.0, self.params.speed_noise_std)
        self.gamma = true_gamma + self.gamma_bias + self.rng.normal(0.0,
                                                                    self.params.gamma_noise_std)
        self.pose, _ = integrate(self.pose, self.gamma, self.speed, true_gamma_rate, dt,
                                 self.vehicle)


class GnssParams(BaseModel):
    """RTK-GNSS accuracy (m) and fix dropout probability per update."""

    model_config = ConfigDict(frozen=True)
    horizontal_std: float = 0.015
    vertical_std: float = 0.03
    antenna_height: float = 2.4
    dropout: float = 0.02


class RtkGnss:
    """Position fixes of the antenna in the world frame."""

    def __init__(self, params: GnssParams, rng: np.random.Generator):
        self.params = params
        self.rng = rng

    def measure(self, vehicle_pose: Planar) -> tuple[np.ndarray, np.ndarray] | None:
        """``(position (3,), covariance (3, 3))`` in the world, or ``None`` without a fix."""
        p = self.params
        if self.rng.random() < p.dropout:
            return None
        std = np.array([p.horizontal_std, p.horizontal_std, p.vertical_std])
        truth = np.array([vehicle_pose[0], vehicle_pose[1], p.antenna_height])
        return truth + self.rng.normal(0.0, 1.0, 3) * std, np.diag(std**2)
