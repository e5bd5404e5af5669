"""The forklift's control reference (the policy's action space) and how the prior tracks it.

A control reference is a vector (5,) ``[dx, dy, dtheta, dz, gamma]`` (m, m, rad, m, rad):
the fork-tip target for the next control period, given relative to the current fork-tip
frame ``F`` (:mod:`bop_forklift_adapt.sim.actuators`; unshifted, at the tine tips): the
target's planar pose in ``F`` is ``(dx, dy, dtheta)``, its height is ``z_T + dz``, and
``gamma`` is the vehicle's articulation at the target (absolute, not a change: a straight
reverse asks for 0 whatever the articulation now, so a policy that does not observe the
articulation can still ask for it; as a change, a policy's small bias fed back into the
reversing controller and turned the vehicle 10-16 degrees while the tines were still in
the pockets). Because ``F``
excludes the side shift, ``dy`` is the lateral position the forks should be at, which the
side shift takes up directly (eq. 11, ``s_d = y'_P``); ``dx`` is the distance to drive in
the period and ``dtheta`` the heading change. ``gamma`` only matters when reversing: it
places the front-axle goal of the mirrored controller (eqs. 8-10 themselves have no
articulation goal). Entries beyond
:data:`REFERENCE_LIMITS` are clipped (actuator saturation). At the navigation level
(:data:`NAVIGATION_LEVEL`) the same vector is the goal of the navigation module instead.

Tracking one period (:class:`PeriodTracker`): at the period start the target pose
``T_W_F ⊕ (dx, dy, dtheta)`` is fixed in the world. At every physics step

- the fork axes get eq. 11 references for the target (shift, lift, level tilt);
- the base gets eqs. 8-10 toward the rear-axle goal under the target (the rear-axle pose
  whose unshifted fork tip is at the target), with reference speed
  ``v_R = -e_x / period`` (clipped to the speed limit) fixed at the period start, until
  the rear axle reaches the goal line (``e_x`` changes sign), where it stops.

Direction of travel: forks first when the goal lies ahead of both axles (both axles'
eq. 8 ``e_x`` negative), reversing when it lies behind both; when the axles disagree (a
target rotated a lot relative to the vehicle) the previous direction is kept, so the
tracker has this one bit of state (``reset`` sets it to forks first). Reversing, the
mirrored form of eqs. 8-10 (:func:`~bop_forklift_adapt.control.base.base_control`)
tracks the front axle toward the goal's front axle (rear-axle goal with articulation
``gamma``), and the speed and the stop use that front-axle ``e_x``.
"""

from __future__ import annotations

import math

import numpy as np

from bop_core.errors import ControlError
from bop_forklift_adapt.control.base import BaseControlGains, base_control, body_frame_error
from bop_forklift_adapt.control.forks import fork_references
from bop_forklift_adapt.sim.actuators import (
    ForkParams,
    ForkState,
    fork_tip_pose,
    vehicle_pose_for_tip,
)
from bop_forklift_adapt.sim.planar import Planar, compose
from bop_forklift_adapt.sim.vehicle import VehicleParams, VehicleState, front_axle_pose

#: Names and units of the control reference entries (``Demonstration.metadata``).
REFERENCE_NAMES = ("dx", "dy", "dtheta", "dz", "gamma")
REFERENCE_UNITS = ("m", "m", "rad", "m", "rad")
REFERENCE_SIZE = len(REFERENCE_NAMES)
#: Largest magnitude of each entry per control period.
REFERENCE_LIMITS = np.array([1.0, 1.5, 0.8, 0.3, 1.4])
#: The reference level of the navigation module (``ForkliftPlatform.apply(reference,
#: level=NAVIGATION_LEVEL)``): the same five entries give the *goal* of a navigation, the
#: goal fork tip in the current fork-tip frame and its height change, which Hybrid A*
#: plus path tracking (ending with a straight run-in) drive to; ``gamma`` is unused.
NAVIGATION_LEVEL = "navigation"
#: Largest magnitude of each entry of a navigation goal (m, m, rad, m, rad).
NAVIGATION_LIMITS = np.array([60.0, 60.0, math.pi, 0.3, 1.4])
#: Longitudinal distances below this (m) count as reached.
ARRIVAL_TOLERANCE = 1e-3


def validate_reference(reference: np.ndarray | list[float]) -> np.ndarray:
    """The reference as a float array (5,), clipped to :data:`REFERENCE_LIMITS`.

    Raises :class:`ControlError` for a wrong shape or non-finite entries.
    """
    try:
        array = np.asarray(reference, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ControlError(f"control reference must be {REFERENCE_SIZE} numbers "
                           f"{REFERENCE_NAMES}: {exc}") from exc
    if array.shape != (REFERENCE_SIZE,):
        raise ControlError(f"control reference must have shape ({REFERENCE_SIZE},) = "
                           f"{REFERENCE_NAMES} "
                           f"({', '.join(REFERENCE_UNITS)}), got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ControlError(f"control reference has non-finite entries {array.tolist()}; "
                           "check the policy output")
    return np.clip(array, -REFERENCE_LIMITS, REFERENCE_LIMITS)


def validate_navigation_goal(reference: np.ndarray | list[float]) -> np.ndarray:
    """A navigation goal (5,) as floats, clipped to :data:`NAVIGATION_LIMITS`; raises
    :class:`ControlError` for a wrong shape or non-finite entries."""
    try:
        array = np.asarray(reference, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ControlError(f"navigation goal must be {REFERENCE_SIZE} numbers: {exc}") from exc
    if array.shape != (REFERENCE_SIZE,) or not np.all(np.isfinite(array)):
        raise ControlError(f"navigation goal must be {REFERENCE_SIZE} finite numbers "
                           f"{REFERENCE_NAMES}, got {array.tolist()}")
    return np.clip(array, -NAVIGATION_LIMITS, NAVIGATION_LIMITS)


def reference_between(tip: tuple[float, float, float, float],
                      target: tuple[float, float, float, float], gamma: float = 0.0
                      ) -> np.ndarray:
    """The (unclipped) reference (5,) that moves fork tip ``q_T`` to ``target``
    ``(x, y, theta, z)`` with the vehicle's articulation ``gamma`` (rad) there."""
    c, s = math.cos(tip[2]), math.sin(tip[2])
    dx, dy = target[0] - tip[0], target[1] - tip[1]
    dtheta = math.atan2(math.sin(target[2] - tip[2]), math.cos(target[2] - tip[2]))
    return np.array([c * dx + s * dy, -s * dx + c * dy, dtheta, target[3] - tip[3], gamma])


class LowLevelCommand(tuple):
    """``(v, gamma_rate, shift, lift, tilt)``: drive speed (m/s), articulation rate (rad/s)
    and the three fork-axis references (m, m, rad)."""

    __slots__ = ()

    def __new__(cls, v: float, gamma_rate: float, shift: float, lift: float, tilt: float
                ) -> LowLevelCommand:
        return super().__new__(cls, (v, gamma_rate, shift, lift, tilt))


class PeriodTracker:
    """Tracks one control reference over one control period (module docstring)."""

    def __init__(self, vehicle: VehicleParams, forks: ForkParams, gains: BaseControlGains,
                 period: float):
        self.vehicle = vehicle
        self.forks = forks
        self.gains = gains
        self.period = period
        self.target: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.goal: Planar = (0.0, 0.0, 0.0)
        self.direction = 1
        self.goal_gamma = 0.0
        self.reference_speed = 0.0

    def reset(self) -> None:
        """Forget the direction of travel (forks first) at the start of an episode."""
        self.direction = 1

    def begin(self, reference: np.ndarray, state: VehicleState, fork_state: ForkState) -> None:
        """Fix the period's target from a validated reference (5,)."""
        tip = fork_tip_pose(state.pose, fork_state, self.forks)
        planar = compose((tip[0], tip[1], tip[2]), (float(reference[0]), float(reference[1]),
                                                    float(reference[2])))
        self.target = (planar[0], planar[1], planar[2], tip[3] + float(reference[3]))
        self.goal = vehicle_pose_for_tip(planar, self.forks)
        self.goal_gamma = float(reference[4])
        rear_e_x = body_frame_error(state.pose, self.goal)[0]
        front_e_x = self._front_e_x(state)
        if rear_e_x < -ARRIVAL_TOLERANCE and front_e_x < -ARRIVAL_TOLERANCE:
            self.direction = 1
        elif rear_e_x > ARRIVAL_TOLERANCE and front_e_x > ARRIVAL_TOLERANCE:
            self.direction = -1
        e_x = self._tracked_e_x(state)
        speed = -e_x / self.period if abs(e_x) > ARRIVAL_TOLERANCE else 0.0
        if speed * self.direction < 0.0:
            speed = 0.0
        self.reference_speed = float(np.clip(speed, -self.vehicle.max_speed,
                                             self.vehicle.max_speed))

    def _front_e_x(self, state: VehicleState) -> float:
        """Eq. 8's ``e_x`` of the front axle w.r.t. the goal's front axle (the point the
        mirrored controller tracks when reversing)."""
        front = front_axle_pose(state.pose, state.gamma, self.vehicle)
        goal_front = front_axle_pose(self.goal, self.goal_gamma, self.vehicle)
        return body_frame_error(front, goal_front)[0]

    def _tracked_e_x(self, state: VehicleState) -> float:
        """``e_x`` of the tracked axle: the rear axle forward, the front axle reversing."""
        if self.direction > 0:
            return body_frame_error(state.pose, self.goal)[0]
        return self._front_e_x(state)

    def command(self, state: VehicleState, fork_state: ForkState, dt: float) -> LowLevelCommand:
        """The low-level command for the physics step of ``dt`` seconds starting now."""
        tip = fork_tip_pose(state.pose, fork_state, self.forks)
        refs = fork_references(tip, self.target)
        e_x = self._tracked_e_x(state)
        v_ref = self.reference_speed
        if v_ref * -e_x <= 0.0 or abs(e_x) <= ARRIVAL_TOLERANCE:
            v_ref = 0.0
        if v_ref == 0.0:
            v, gamma_rate = 0.0, base_control(state.pose, state.gamma, 0.0, self.goal, 0.0,
                                              self.vehicle, self.gains)[1]
        else:
            v, gamma_rate = base_control(state.pose, state.gamma, state.speed, self.goal, v_ref,
                                         self.vehicle, self.gains, self.goal_gamma)
            # never overshoot the goal line within one physics step
            v = math.copysign(min(abs(v), abs(e_x) / dt), v)
        return LowLevelCommand(v, gamma_rate, refs.shift, refs.lift, refs.tilt)
