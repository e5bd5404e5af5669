"""Kinematics of the ADAPT articulated chassis (paper eq. 7).

Frames. The vehicle frame ``V`` sits at the centre of the rear axle on the ground, x along
the rear body toward the forks (the direction of travel for v > 0: the forklift drives
forks first), y to the left, z up. The articulation joint lies ``l_R`` metres behind the
rear axle (at x = -l_R in ``V``) and the front axle a further ``l_F`` metres behind the
joint along the front body. ``gamma`` is the articulation angle ``theta_R - theta_F``
between the rear and the front body headings. With this convention eq. 7,

    x_R' = v cos(theta_R),   y_R' = v sin(theta_R),
    theta_R' = (v sin(gamma) + l_F gamma') / (l_R cos(gamma) + l_F),   gamma' = gamma',

is exactly the no-side-slip condition of both axles (``v`` is the rear-axle speed).

Chosen parameters (ADAPT-like, stated because the paper gives none): l_F = 1.15 m,
l_R = 0.95 m, |gamma| <= 0.70 rad (40 deg), |gamma'| <= 0.35 rad/s, |v| <= 1.5 m/s and
|v'| <= 1.0 m/s^2. The smallest rear-axle turning radius is
(l_R cos(gamma_max) + l_F) / sin(gamma_max) = 2.92 m.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_forklift_adapt.sim.planar import Planar, compose, wrap_angle


class VehicleParams(BaseModel):
    """Chassis geometry (m) and actuation limits (rad, s) of the articulated vehicle."""

    model_config = ConfigDict(frozen=True)
    l_front: float = Field(default=1.15, gt=0, description="joint to front axle, l_F (m)")
    l_rear: float = Field(default=0.95, gt=0, description="joint to rear axle, l_R (m)")
    max_articulation: float = Field(default=0.70, gt=0, lt=1.4)
    max_articulation_rate: float = Field(default=0.35, gt=0)
    max_speed: float = Field(default=1.5, gt=0)
    max_acceleration: float = Field(default=1.0, gt=0)
    body_width: float = Field(default=1.6, gt=0)
    rear_body_front: float = Field(default=0.55, description="rear body's front face, x in V")
    front_body_overhang: float = Field(default=0.65, description="behind the front axle (m)")
    rear_body_height: float = 1.1
    front_body_height: float = 2.3

    @property
    def wheelbase(self) -> float:
        """``l_F + l_R`` (m)."""
        return self.l_front + self.l_rear

    def min_turning_radius(self) -> float:
        """Smallest rear-axle turning radius (m) at the articulation limit."""
        g = self.max_articulation
        return (self.l_rear * math.cos(g) + self.l_front) / math.sin(g)


class VehicleState(BaseModel):
    """Rear body pose ``(x, y, theta)`` in the world (m, rad), articulation ``gamma`` (rad)
    and the rear-axle speed ``speed`` (m/s, positive forks first)."""

    model_config = ConfigDict(frozen=True)
    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    gamma: float = 0.0
    speed: float = 0.0

    @property
    def pose(self) -> Planar:
        """Rear-axle pose ``(x, y, theta)``."""
        return (self.x, self.y, self.theta)


def state_rates(theta: float, gamma: float, v: float, gamma_rate: float,
                params: VehicleParams) -> tuple[float, float, float]:
    """``(x', y', theta')`` of eq. 7 for inputs ``v`` (m/s) and ``gamma_rate`` (rad/s)."""
    denominator = params.l_rear * math.cos(gamma) + params.l_front
    return (v * math.cos(theta), v * math.sin(theta),
            (v * math.sin(gamma) + params.l_front * gamma_rate) / denominator)


def integrate(pose: Planar, gamma: float, v: float, gamma_rate: float, dt: float,
              params: VehicleParams) -> tuple[Planar, float]:
    """Advance eq. 7 by ``dt`` seconds with constant inputs (classical RK4).

    Returns the new rear-axle pose and articulation angle; ``gamma`` moves linearly, so the
    caller is responsible for keeping it within the articulation limit.
    """
    x, y, th = pose

    def rates(t_offset: float, th_k: float) -> tuple[float, float, float]:
        return state_rates(th_k, gamma + gamma_rate * t_offset, v, gamma_rate, params)

    k1 = rates(0.0, th)
    k2 = rates(dt / 2, th + dt / 2 * k1[2])
    k3 = rates(dt / 2, th + dt / 2 * k2[2])
    k4 = rates(dt, th + dt * k3[2])
    x += dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
    y += dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    th += dt / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
    return (x, y, wrap_angle(th)), gamma + gamma_rate * dt


def joint_position(pose: Planar, params: VehicleParams) -> tuple[float, float]:
    """World position of the articulation joint (m)."""
    jx, jy, _ = compose(pose, (-params.l_rear, 0.0, 0.0))
    return jx, jy


def front_axle_pose(pose: Planar, gamma: float, params: VehicleParams) -> Planar:
    """World pose of the front axle centre; its heading is ``theta_F = theta_R - gamma``."""
    jx, jy = joint_position(pose, params)
    theta_front = wrap_angle(pose[2] - gamma)
    return (jx - params.l_front * math.cos(theta_front),
            jy - params.l_front * math.sin(theta_front), theta_front)


def rear_pose_for_front(front: Planar, gamma: float, params: VehicleParams) -> Planar:
    """The rear-axle pose whose front axle is at ``front`` with articulation ``gamma``
    (the inverse of :func:`front_axle_pose`)."""
    jx = front[0] + params.l_front * math.cos(front[2])
    jy = front[1] + params.l_front * math.sin(front[2])
    theta = wrap_angle(front[2] + gamma)
    return (jx + params.l_rear * math.cos(theta), jy + params.l_rear * math.sin(theta), theta)


def body_rectangles(pose: Planar, gamma: float, params: VehicleParams
                    ) -> list[tuple[Planar, float, float]]:
    """The two bodies as ``(centre pose, length, width)`` rectangles in the world.

    The rear body spans from the joint to ``rear_body_front`` along the rear heading; the
    front body from the joint back past the front axle by ``front_body_overhang``.
    """
    rear_length = params.rear_body_front + params.l_rear
    rear_centre = compose(pose, (params.rear_body_front - rear_length / 2, 0.0, 0.0))
    jx, jy = joint_position(pose, params)
    theta_front = wrap_angle(pose[2] - gamma)
    front_length = params.l_front + params.front_body_overhang
    front_centre = (jx - front_length / 2 * math.cos(theta_front),
                    jy - front_length / 2 * math.sin(theta_front), theta_front)
    return [(rear_centre, rear_length, params.body_width),
            (front_centre, front_length, params.body_width)]


def rectangle_corners(centre: Planar, length: float, width: float) -> np.ndarray:
    """Corners (4, 2) of a rectangle, counter-clockwise, in the world."""
    c, s = math.cos(centre[2]), math.sin(centre[2])
    local = np.array([[length / 2, width / 2], [-length / 2, width / 2],
                      [-length / 2, -width / 2], [length / 2, -width / 2]])
    return np.column_stack((centre[0] + c * local[:, 0] - s * local[:, 1],
                            centre[1] + s * local[:, 0] + c * local[:, 1]))
