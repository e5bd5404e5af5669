"""Driving the fork tip along a straight line through the control prior.

Each period the carrot sits on the line a speed-dependent step beyond the tip's
projection (``v = min(speed, sqrt(2 a |remaining|))``, at least ``min_speed``) and the
reference asks for the line's heading, the given fork height and, because the line is
straight, zero articulation (when reversing, the mirrored controller then places the
front-axle goal on the line). Works forward and reversing.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from bop_core.errors import ControlError
from bop_forklift_adapt.control.reference import reference_between
from bop_forklift_adapt.sim.planar import Planar, compose, relative


def drive_line(tip: Callable[[], tuple[float, float, float, float]],
               speed_now: Callable[[], float],
               apply: Callable[[np.ndarray], object], line: Planar, end: float, speed: float,
               lift: float, period: float, deceleration: float = 0.3,
               update: Callable[[], Planar] | None = None, max_periods: int = 1500,
               tolerance: float = 0.003, min_speed: float = 0.03) -> int:
    """Drive until the tip's along-line coordinate (m, in the ``line`` frame) is ``end``.

    ``tip``/``speed_now`` read the fork-tip pose ``(x, y, theta, z)`` and the speed;
    ``apply`` executes one reference; ``update`` may refine the line every period (e.g.
    from detections). Returns the periods used. Raises :class:`ControlError` after
    ``max_periods``.
    """
    periods = 0
    while True:
        if update is not None:
            line = update()
        now = tip()
        along = relative(now[:3], line)[0]
        remaining = end - along
        if abs(remaining) <= tolerance:
            break
        direction = 1.0 if remaining > 0 else -1.0
        v = min(speed, math.sqrt(2 * deceleration * abs(remaining)))
        step = direction * min(max(v, min_speed) * period, abs(remaining))
        carrot = compose(line, (along + step, 0.0, 0.0))
        apply(reference_between(now, (carrot[0], carrot[1], carrot[2], lift), 0.0))
        periods += 1
        if periods >= max_periods:
            raise ControlError(f"line drive did not reach {end:+.3f} m along the line within "
                               f"{max_periods} periods ({remaining:+.3f} m left)")
    for _ in range(50):  # come to rest
        if abs(speed_now()) < 0.02:
            break
        apply(np.zeros(5))
        periods += 1
    return periods


def settle_lift(lift_now: Callable[[], float], apply: Callable[[np.ndarray], object],
                lift: float, tolerance: float = 0.005, max_periods: int = 200,
                shift_now: Callable[[], float] | None = None) -> int:
    """Hold the vehicle and move the forks to ``lift`` (m); returns the periods used.

    The reference's ``dy`` is the side-shift position (eq. 11), so without ``shift_now``
    the shift is centred while the forks move; with it (a reader of the current shift, m)
    the shift is held where it is, as it must be while the tines are inside a pallet."""
    for periods in range(max_periods):
        current = lift_now()
        if abs(current - lift) <= tolerance:
            return periods
        dy = 0.0 if shift_now is None else shift_now()
        apply(np.array([0.0, dy, 0.0, lift - current, 0.0]))
    raise ControlError(f"fork lift did not reach {lift:.3f} m within {max_periods} periods")
