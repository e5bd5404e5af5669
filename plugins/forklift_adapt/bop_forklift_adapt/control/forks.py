"""Fork positioning control of ADAPT (paper eq. 11).

The target (a pallet's entry face, or any fork-tip target) ``q_P = (x_P, y_P, theta_P,
z_P)`` is expressed in the fork-tip frame ``F`` (the unshifted tip frame of
:mod:`bop_forklift_adapt.sim.actuators`, ``q_T = (x_T, y_T, theta_T, z_T)``):

    [x'_P, y'_P] = R(e_theta) [x_P - x_T, y_P - y_T],   e_theta = theta_P - theta_T.

As in eq. 8 the differences ``(x_P - x_T, y_P - y_T)`` are taken in the pallet-aligned
frame (the world rotated by ``theta_P``), so that rotating them by ``e_theta`` expresses
them in the fork-tip frame; in world coordinates this is ``R(-theta_T) (p_P - p_T)``.
The references follow directly: side shift ``s_d = y'_P``, lift ``l_d = z_P`` and tilt
``beta_d = 0`` (forks parallel to the ground). The heading error ``e_theta`` is left to
the base controller.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict

from bop_forklift_adapt.sim.planar import wrap_angle


class ForkReferences(BaseModel):
    """Axis references: shift (m), lift (m), tilt (rad); and eq. 11's ``x'_P`` (m)."""

    model_config = ConfigDict(frozen=True)
    shift: float
    lift: float
    tilt: float
    longitudinal: float
    heading_error: float


def fork_references(tip: tuple[float, float, float, float],
                    target: tuple[float, float, float, float]) -> ForkReferences:
    """Eq. 11 for fork tip ``q_T`` and target ``q_P``, both ``(x, y, theta, z)`` (m, rad)."""
    e_theta = wrap_angle(target[2] - tip[2])
    wx, wy = target[0] - tip[0], target[1] - tip[1]
    cp, sp = math.cos(target[2]), math.sin(target[2])
    dx, dy = cp * wx + sp * wy, -sp * wx + cp * wy  # pallet-aligned frame, as in eq. 8
    c, s = math.cos(e_theta), math.sin(e_theta)
    x_p = c * dx - s * dy
    y_p = s * dx + c * dy
    return ForkReferences(shift=y_p, lift=target[3], tilt=0.0, longitudinal=x_p,
                          heading_error=e_theta)
