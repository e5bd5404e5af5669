"""GNSS-aided wheel odometry: the vehicle pose the classical controller works with.

Wheel odometry drifts (scale and articulation bias, so its heading wanders); RTK-GNSS
gives centimetre positions of an antenna above the rear axle but no heading. The
estimate is a small complementary filter in the world frame (m, rad):

- position: each period the odometry's displacement (from its own frame, rotated by the
  heading correction ``delta``) is added to the estimate, which then follows the GNSS
  residual with gain ``gain`` per fix (time constant about ``period / gain``);
- heading: ``theta = theta_odometry + delta``. ``delta`` is learned from the course over
  ground: once the vehicle has moved ``baseline`` metres (rotated odometry) since the
  last anchor fix, the angle between the GNSS chord and the odometry chord over that
  stretch is the heading error of the odometry, and ``delta`` moves toward it with gain
  ``heading_gain``. Any path shape and both driving directions work, since both chords
  join the same two rear-axle positions.

Without the heading correction a 3 deg odometry drift puts a map target (a drop-off
location) 0.1 m off at the fork tips' lever of about 2 m. Each correction step rotates
the estimate, though, which moves everything fused in its frame earlier (a pallet pose
from detections) relative to the vehicle by up to a centimetre or two; a controller
working relative to such estimates (inserting the tines) sets ``learn_heading`` to
False, which keeps ``delta`` where it is. This is deliberately simple:
it is what the classical baseline needs to find map targets; the joint iSAM2 estimator
is the full localization of the platform.
"""

from __future__ import annotations

import math

import numpy as np

from bop_forklift_adapt.sim.planar import Planar, wrap_angle
from bop_forklift_adapt.sim.simulator import ForkliftObservation
from bop_forklift_adapt.sim.vehicle import VehicleState


class GnssAidedOdometry:
    """World pose estimate from odometry, GNSS position fixes and GNSS course (above)."""

    def __init__(self, gain: float = 0.1, heading_gain: float = 0.3, baseline: float = 1.5):
        self.gain = gain
        self.heading_gain = heading_gain
        self.baseline = baseline
        self.heading_correction = 0.0
        #: Whether the course updates ``heading_correction`` (see the module docstring).
        self.learn_heading = True
        self._position: np.ndarray | None = None  # estimated rear-axle position (world)
        self._odometry: np.ndarray | None = None  # odometry position at the last update
        self._chord = np.zeros(2)  # rotated odometry displacement since the anchor fix
        self._anchor: np.ndarray | None = None  # GNSS fix at the anchor
        self._last_time: float | None = None

    @property
    def correction(self) -> np.ndarray:
        """Estimated minus odometry position (m), the translation part of the correction."""
        if self._position is None or self._odometry is None:
            return np.zeros(2)
        return self._position - self._odometry

    def update(self, observation: ForkliftObservation) -> None:
        """Fold in one observation (each control period's at most once)."""
        if self._last_time == observation.time:
            return
        self._last_time = observation.time
        odometry = np.asarray(observation.odometry[:2], dtype=float)
        if self._position is None or self._odometry is None:
            self._position, self._odometry = odometry.copy(), odometry
        else:
            c, s = math.cos(self.heading_correction), math.sin(self.heading_correction)
            step = odometry - self._odometry
            rotated = np.array([c * step[0] - s * step[1], s * step[0] + c * step[1]])
            self._position = self._position + rotated
            self._chord = self._chord + rotated
            self._odometry = odometry
        if observation.gnss is None:
            return
        fix = np.asarray(observation.gnss[0][:2], dtype=float)
        self._position = self._position + self.gain * (fix - self._position)
        self._course(fix)

    def _course(self, fix: np.ndarray) -> None:
        """Heading correction from the GNSS chord against the odometry chord."""
        if self._anchor is None or not self.learn_heading:
            self._anchor, self._chord = fix, np.zeros(2)
            return
        travelled = float(np.hypot(*self._chord))
        if travelled < self.baseline:
            return
        course = fix - self._anchor
        if float(np.hypot(*course)) > 0.5 * travelled:  # not a GNSS outlier
            error = wrap_angle(math.atan2(course[1], course[0])
                               - math.atan2(self._chord[1], self._chord[0]))
            self.heading_correction = wrap_angle(self.heading_correction
                                                 + self.heading_gain * error)
        self._anchor, self._chord = fix, np.zeros(2)

    def pose(self, observation: ForkliftObservation) -> Planar:
        """The corrected rear-axle pose ``(x, y, theta)`` in the world."""
        self.update(observation)
        position = self._position if self._position is not None else self.correction
        return (float(position[0]), float(position[1]),
                wrap_angle(observation.odometry[2] + self.heading_correction))

    def state(self, observation: ForkliftObservation) -> VehicleState:
        """The corrected pose with the measured speed and articulation."""
        x, y, theta = self.pose(observation)
        return VehicleState(x=x, y=y, theta=theta, gamma=observation.articulation,
                            speed=observation.speed)
