"""Navigation that ends with a straight run-in onto the goal, as an operator parks.

:func:`navigate` ends wherever the Hybrid A* path's last segment comes from, often still
turning. An operator parking in front of a place lines the truck up first and rolls the
last metre straight. :func:`navigate_with_run_in` does that: it navigates to the pose
``run_in`` metres behind the goal along the goal's heading (rear axle), then drives the
fork tip straight onto the goal's line with the line drive of the classical controller
(:func:`~bop_forklift_adapt.control.line_drive.drive_line`). Every demonstration of a
navigation then ends the same way (on the place's approach line, heading along it),
which is what a learned navigation skill and its termination predictor can imitate.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from bop_core.errors import ControlError
from bop_forklift_adapt.control.base import body_frame_error
from bop_forklift_adapt.control.line_drive import drive_line
from bop_forklift_adapt.navigation.navigator import NavigationResult, navigate
from bop_forklift_adapt.sim.planar import Planar, compose
from bop_forklift_adapt.sim.simulator import ForkliftSimulator

#: Straight run-in (m) before the goal.
RUN_IN_M = 1.5
#: Speed (m/s) of the run-in.
RUN_IN_SPEED = 0.35


def navigate_with_run_in(simulator: ForkliftSimulator, goal: Planar, *,
                         run_in: float = RUN_IN_M, speed: float = RUN_IN_SPEED,
                         lift: float | None = None,
                         on_period: Callable[[np.ndarray], None] | None = None,
                         tolerance: tuple[float, float] = (0.10, 0.05),
                         **navigate_options: Any) -> NavigationResult:
    """Drive to rear-axle ``goal`` (world ``(x, y, theta)``) ending with a straight run-in
    (module docstring). ``lift`` (m, default: keep) holds the forks; ``on_period`` gets
    every reference; other options go to :func:`navigate`. ``reached`` is judged at the
    end of the run-in against ``tolerance`` (m, rad)."""
    pre_goal = compose(goal, (-run_in, 0.0, 0.0))
    try:
        first = navigate(simulator, pre_goal, lift=lift, on_period=on_period,
                         tolerance=tolerance, **navigate_options)
    except ControlError:  # no room for the run-in: park the plain way
        return navigate(simulator, goal, lift=lift, on_period=on_period, tolerance=tolerance,
                        **navigate_options)
    references = [first.references] if first.periods else []
    if not first.reached:
        return first
    hold = simulator.truth().forks.lift if lift is None else lift
    recorded: list[np.ndarray] = []

    def apply(reference: np.ndarray) -> None:
        simulator.step(reference)
        recorded.append(np.asarray(reference, dtype=float))
        if on_period is not None:
            on_period(reference)

    tip_x = simulator.config.forks.tip_x
    tip_line = compose(goal, (tip_x, 0.0, 0.0))
    drive_line(simulator.fork_tip, lambda: simulator.truth().vehicle.speed, apply, tip_line,
               0.0, speed, hold, simulator.config.control_period)
    error = body_frame_error(simulator.truth().vehicle.pose, goal)
    reached = math.hypot(error[0], error[1]) <= tolerance[0] and abs(error[2]) <= tolerance[1]
    if recorded:
        references.append(np.array(recorded))
    return first.model_copy(update={
        "reached": reached, "error": tuple(float(e) for e in error),
        "periods": first.periods + len(recorded),
        "references": np.concatenate(references) if references else first.references})
