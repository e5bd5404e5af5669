"""Vehicle base control of ADAPT (paper eqs. 8-10).

The controller tracks a goal pose ``q_d = (x_P, y_P, theta_P)`` of the rear axle
(the vehicle frame ``V`` of :mod:`bop_forklift_adapt.sim.vehicle`) in the world:

- eq. 8, the pose error in the goal's body-fixed frame:
  ``e_x = cos(theta_P)(x_R - x_P) + sin(theta_P)(y_R - y_P)``,
  ``e_y = -sin(theta_P)(x_R - x_P) + cos(theta_P)(y_R - y_P)``,
  ``e_theta = theta_R - theta_P`` (wrapped);
- eq. 9, the Lyapunov steering rate
  ``gamma'_d = -K1 v (l_F + l_R) / l_R e_y - K2 (l_F + l_R) / l_R e_theta - v / l_R gamma``;
- eq. 10, the curvature-dependent speed ``v_d = max(v_R - k_v (gamma'_d)^2, v_min)``.

Eq. 10 gives a speed magnitude; the direction of travel (forks first or reversing) is the
sign of the reference speed ``v_R``. ``v`` in eq. 9 is the measured signed speed.

Reversing. Eqs. 8-10 with the rear axle as reference point are stable for v > 0 only (the
``-v/l_R gamma`` term destabilises the articulation for v < 0). Eq. 7 is symmetric in the
two bodies: seen from the front axle, heading ``theta_F + pi`` (the direction of travel
when reversing), the vehicle is the same articulated vehicle driving forward with
``l_F`` and ``l_R`` swapped and articulation ``-gamma``. :func:`base_control` therefore
applies eqs. 8-10 unchanged to that mirrored vehicle when ``v_R < 0`` (goal: the front
axle pose that belongs to the goal), and maps the result back (``gamma' = -gamma'_m``,
rear-axle speed ``v = -v_m / cos(gamma)``).
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

from bop_forklift_adapt.sim.planar import Planar, wrap_angle
from bop_forklift_adapt.sim.vehicle import VehicleParams, front_axle_pose


class BaseControlGains(BaseModel):
    """Gains of eqs. 9-10: ``K1`` (1/m^2), ``K2`` (1/s), ``k_v`` (m s), ``v_min`` (m/s)."""

    model_config = ConfigDict(frozen=True)
    k1: float = Field(default=1.5, gt=0)
    k2: float = Field(default=1.5, gt=0)
    k_v: float = Field(default=2.0, ge=0)
    v_min: float = Field(default=0.08, ge=0)


def body_frame_error(pose: Planar, goal: Planar) -> tuple[float, float, float]:
    """Eq. 8: ``(e_x, e_y, e_theta)`` of the rear-axle ``pose`` in the ``goal`` frame."""
    c, s = math.cos(goal[2]), math.sin(goal[2])
    dx, dy = pose[0] - goal[0], pose[1] - goal[1]
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(pose[2] - goal[2])


def steering_rate(v: float, e_y: float, e_theta: float, gamma: float, params: VehicleParams,
                  gains: BaseControlGains) -> float:
    """Eq. 9: the desired articulation rate (rad/s) for signed speed ``v`` (m/s)."""
    scale = params.wheelbase / params.l_rear
    return -gains.k1 * v * scale * e_y - gains.k2 * scale * e_theta - v / params.l_rear * gamma


def desired_speed(reference_speed: float, gamma_rate: float, gains: BaseControlGains) -> float:
    """Eq. 10 with a sign: ``sign(v_R) max(|v_R| - k_v gamma'^2, v_min)`` (m/s); 0 for v_R = 0."""
    if reference_speed == 0.0:
        return 0.0
    magnitude = max(abs(reference_speed) - gains.k_v * gamma_rate**2, gains.v_min)
    return math.copysign(magnitude, reference_speed)


def mirrored_params(params: VehicleParams) -> VehicleParams:
    """The vehicle seen from its front axle: ``l_F`` and ``l_R`` swapped."""
    return params.model_copy(update={"l_front": params.l_rear, "l_rear": params.l_front})


def base_control(pose: Planar, gamma: float, speed: float, goal: Planar, reference_speed: float,
                 params: VehicleParams, gains: BaseControlGains, goal_gamma: float = 0.0
                 ) -> tuple[float, float]:
    """``(v_d, gamma'_d)`` from eqs. 8-10: steer toward the line through ``goal``.

    ``pose``/``gamma``/``speed``: the rear-axle pose (world), articulation (rad) and measured
    signed speed (m/s). ``goal``: the rear-axle goal pose ``q_d``; ``goal_gamma`` the
    articulation that belongs to it (0 on a straight line; it only matters when reversing,
    where it places the mirrored goal). ``reference_speed``: ``v_R`` (m/s), signed.
    """
    if reference_speed >= 0.0:
        _, e_y, e_theta = body_frame_error(pose, goal)
        gamma_rate = steering_rate(speed, e_y, e_theta, gamma, params, gains)
        return desired_speed(reference_speed, gamma_rate, gains), gamma_rate
    mirrored = mirrored_params(params)
    front = front_axle_pose(pose, gamma, params)
    goal_front = front_axle_pose(goal, goal_gamma, params)
    flip = math.pi
    _, e_y, e_theta = body_frame_error((front[0], front[1], wrap_angle(front[2] + flip)),
                                       (goal_front[0], goal_front[1],
                                        wrap_angle(goal_front[2] + flip)))
    cos_gamma = max(math.cos(gamma), 0.2)
    gamma_rate_m = steering_rate(-speed * cos_gamma, e_y, e_theta, -gamma, mirrored, gains)
    v_m = desired_speed(-reference_speed, gamma_rate_m, gains)
    return -v_m / cos_gamma, -gamma_rate_m
