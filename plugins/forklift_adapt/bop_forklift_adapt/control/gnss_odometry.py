"""GNSS-aided wheel odometry: the vehicle pose the classical controller works with.

Wheel odometry drifts (scale and articulation bias); RTK-GNSS gives centimetre positions
but no heading. The estimate is the odometry pose shifted by a translation correction
that follows the GNSS residual with gain ``gain`` per fix (a first-order complementary
filter, time constant about ``period / gain``). This is deliberately simple: it is what
the classical baseline needs to find map targets; the joint iSAM2 estimator is the full
localization of the platform.
"""

from __future__ import annotations

import numpy as np

from bop_forklift_adapt.sim.planar import Planar
from bop_forklift_adapt.sim.simulator import ForkliftObservation
from bop_forklift_adapt.sim.vehicle import VehicleState


class GnssAidedOdometry:
    """World pose estimate from odometry plus a GNSS-driven translation correction."""

    def __init__(self, gain: float = 0.1):
        self.gain = gain
        self.correction = np.zeros(2)
        self._last_time: float | None = None

    def update(self, observation: ForkliftObservation) -> None:
        """Fold in one observation (each control period's at most once)."""
        if self._last_time == observation.time:
            return
        self._last_time = observation.time
        if observation.gnss is None:
            return
        predicted = np.asarray(observation.odometry[:2]) + self.correction
        self.correction += self.gain * (observation.gnss[0][:2] - predicted)

    def pose(self, observation: ForkliftObservation) -> Planar:
        """The corrected rear-axle pose ``(x, y, theta)`` in the world."""
        self.update(observation)
        x, y, theta = observation.odometry
        return (x + float(self.correction[0]), y + float(self.correction[1]), theta)

    def state(self, observation: ForkliftObservation) -> VehicleState:
        """The corrected pose with the measured speed and articulation."""
        x, y, theta = self.pose(observation)
        return VehicleState(x=x, y=y, theta=theta, gamma=observation.articulation,
                            speed=observation.speed)
