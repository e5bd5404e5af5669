"""Hydraulic fork actuators (side shift, lift, tilt) and the fork geometry.

Each axis is a rate-limited first-order system: ``x' = clip((r - x) / tau, -rate, rate)``
with the position held inside ``[low, high]``; ``r`` is the axis reference. Defaults:

- side shift ``s``: tau 0.15 s, 0.20 m/s, range +-0.15 m (positive = to the left, +y of V);
- lift ``l``: tau 0.20 s, 0.30 m/s, range 0 .. 2.4 m (height of the tines' underside at
  the heel above the ground);
- tilt ``beta``: tau 0.30 s, 0.10 rad/s, range -0.10 .. 0.15 rad (positive = tips up).

Fork frames (see :mod:`bop_forklift_adapt.sim.vehicle` for ``V``):

- carriage ``C``: at the heel of the tines, ``x = heel_x`` in ``V``, shifted by ``s``, at
  height ``l``, pitched by ``-beta`` (tips up for beta > 0); the tines occupy
  ``x in [0, tine_length]``, ``y = +-tine_spacing/2 +- tine_width/2``,
  ``z in [0, tine_thickness]`` in ``C``.
- fork tip ``F`` (the paper's fork-tip pose ``q_T``): the unshifted carriage frame moved to
  the tine tips, ``T_V_F = T(heel_x, 0, l) RotY(-beta) T(tine_length, 0, 0)``. It excludes
  the side shift on purpose: eq. 11 sets the *absolute* shift reference ``s_d = y'_P`` to
  the lateral offset of the pallet measured in this frame.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_forklift_adapt.sim.planar import Planar, se3_matrix


class HydraulicAxisParams(BaseModel):
    """One axis: time constant ``tau`` (s), rate limit (unit/s) and position range."""

    model_config = ConfigDict(frozen=True)
    tau: float = Field(gt=0)
    rate: float = Field(gt=0)
    low: float
    high: float


class HydraulicAxis:
    """A rate-limited first-order hydraulic axis (position in m or rad)."""

    def __init__(self, params: HydraulicAxisParams, position: float = 0.0):
        self.params = params
        self.position = float(np.clip(position, params.low, params.high))
        self.reference = self.position

    def set_reference(self, reference: float) -> None:
        """Command a new position; clipped to the axis range."""
        self.reference = float(np.clip(reference, self.params.low, self.params.high))

    def step(self, dt: float) -> float:
        """Advance ``dt`` seconds (exact for the first-order part when not rate-limited)."""
        p = self.params
        error = self.reference - self.position
        first_order = error * (1.0 - math.exp(-dt / p.tau))
        limit = p.rate * dt
        self.position = float(np.clip(self.position + np.clip(first_order, -limit, limit),
                                      p.low, p.high))
        return self.position


class ForkParams(BaseModel):
    """Fork geometry (m) and the three hydraulic axes."""

    model_config = ConfigDict(frozen=True)
    heel_x: float = 0.60
    tine_length: float = 1.15
    tine_width: float = 0.10
    tine_thickness: float = 0.045
    tine_spacing: float = 0.3725
    backrest_height: float = 1.0
    backrest_width: float = 1.2
    camera_x: float = 0.55
    camera_height: float = 0.90
    shift: HydraulicAxisParams = HydraulicAxisParams(tau=0.15, rate=0.20, low=-0.15, high=0.15)
    lift: HydraulicAxisParams = HydraulicAxisParams(tau=0.20, rate=0.30, low=0.0, high=2.4)
    tilt: HydraulicAxisParams = HydraulicAxisParams(tau=0.30, rate=0.10, low=-0.10, high=0.15)

    @property
    def tip_x(self) -> float:
        """x of the tine tips in ``V`` at zero tilt (m)."""
        return self.heel_x + self.tine_length


class ForkState(BaseModel):
    """Positions of the three axes: shift (m), lift (m), tilt (rad)."""

    model_config = ConfigDict(frozen=True)
    shift: float = 0.0
    lift: float = 0.0
    tilt: float = 0.0


class ForkActuators:
    """The shift, lift and tilt axes together."""

    def __init__(self, params: ForkParams, state: ForkState | None = None):
        state = state or ForkState()
        self.params = params
        self.shift = HydraulicAxis(params.shift, state.shift)
        self.lift = HydraulicAxis(params.lift, state.lift)
        self.tilt = HydraulicAxis(params.tilt, state.tilt)

    def set_references(self, shift: float, lift: float, tilt: float) -> None:
        """Command all three axes (m, m, rad)."""
        self.shift.set_reference(shift)
        self.lift.set_reference(lift)
        self.tilt.set_reference(tilt)

    def step(self, dt: float) -> None:
        """Advance all axes by ``dt`` seconds."""
        self.shift.step(dt)
        self.lift.step(dt)
        self.tilt.step(dt)

    @property
    def state(self) -> ForkState:
        """The current positions."""
        return ForkState(shift=self.shift.position, lift=self.lift.position,
                         tilt=self.tilt.position)


def carriage_matrix(vehicle_pose: Planar, forks: ForkState, params: ForkParams) -> np.ndarray:
    """``T_W_C`` (4, 4): the shifted carriage frame at the heel of the tines."""
    c, s = math.cos(vehicle_pose[2]), math.sin(vehicle_pose[2])
    x = vehicle_pose[0] + c * params.heel_x - s * forks.shift
    y = vehicle_pose[1] + s * params.heel_x + c * forks.shift
    return se3_matrix(x, y, vehicle_pose[2], forks.lift, -forks.tilt)


def fork_tip_matrix(vehicle_pose: Planar, forks: ForkState, params: ForkParams) -> np.ndarray:
    """``T_W_F`` (4, 4): the unshifted fork-tip frame (the paper's ``q_T``)."""
    unshifted = carriage_matrix(vehicle_pose, forks.model_copy(update={"shift": 0.0}), params)
    tip = np.eye(4)
    tip[0, 3] = params.tine_length
    return unshifted @ tip


def fork_tip_pose(vehicle_pose: Planar, forks: ForkState, params: ForkParams
                  ) -> tuple[float, float, float, float]:
    """``q_T = (x_T, y_T, theta_T, z_T)``: the fork-tip frame's planar pose and height."""
    m = fork_tip_matrix(vehicle_pose, forks, params)
    return float(m[0, 3]), float(m[1, 3]), float(math.atan2(m[1, 0], m[0, 0])), float(m[2, 3])


def vehicle_pose_for_tip(tip: Planar, params: ForkParams) -> Planar:
    """The rear-axle pose whose level, unshifted fork tip is at planar pose ``tip``."""
    c, s = math.cos(tip[2]), math.sin(tip[2])
    return (tip[0] - c * params.tip_x, tip[1] - s * params.tip_x, tip[2])


def tine_boxes(params: ForkParams) -> list[tuple[tuple[float, float, float],
                                                 tuple[float, float, float]]]:
    """The two tines as boxes ``(min, max)`` in the carriage frame ``C`` (m)."""
    half_w = params.tine_width / 2
    boxes = []
    for centre in (-params.tine_spacing / 2, params.tine_spacing / 2):
        boxes.append(((0.0, centre - half_w, 0.0),
                      (params.tine_length, centre + half_w, params.tine_thickness)))
    return boxes
