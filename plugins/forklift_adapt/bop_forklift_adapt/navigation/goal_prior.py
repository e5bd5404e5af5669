"""The navigation module as a control prior: a goal reference, driven to until reached.

Paper 4.2.2 handles navigation-based skills by their end points (K = 2): the motion
planner connects start and goal. At this reference level
(:data:`~bop_forklift_adapt.control.reference.NAVIGATION_LEVEL`) a navigate skill's action
is the *goal*: the goal fork tip ``(dx, dy, dtheta)`` in the current fork-tip frame ``F``
and the lift change ``dz`` (m), as the operator's navigations are recorded
(:meth:`~bop_forklift_adapt.demonstrations.SkillRecorder.navigation_recorder`).

:meth:`NavigationGoalPrior.apply` is what a navigation action server does with a goal:

- a goal the fork tip already stands at (within :data:`REACHED_WITHIN`) holds the
  vehicle still for one control period;
- any other goal is driven to at once, Hybrid A* to the run-in pose and the straight
  run-in (:func:`~bop_forklift_adapt.navigation.run_in.navigate_with_run_in`),
  closed-loop on the vehicle state, with ``on_period`` after every period (the mapper's
  update); the carried pallets are not obstacles;
- a goal the module cannot reach raises :class:`~bop_core.errors.ControlError` naming
  the goal and the residual error, so the executor reports the platform as the failing
  module instead of waiting for the step limit.

:func:`execute_goal` is the same for the operator model (demonstrations) and the
augmentation, so a learned goal is executed as the demonstrated one was.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from bop_core.errors import ControlError
from bop_forklift_adapt.navigation.run_in import navigate_with_run_in
from bop_forklift_adapt.sim.actuators import vehicle_pose_for_tip
from bop_forklift_adapt.sim.planar import Planar, compose, relative
from bop_forklift_adapt.sim.simulator import ForkliftSimulator

#: A goal this close to the fork tip (lateral m, heading rad, along m, in the goal's frame)
#: is already reached: the module holds still instead of re-planning (an operator does
#: not back up and come again for a few centimetres; the line drives that follow take the
#: rest up, within their stable range).
REACHED_WITHIN = (0.25, math.radians(8.0), 0.6)


def goal_reached(tip: Planar, goal_tip: Planar,
                 within: tuple[float, float, float] = REACHED_WITHIN) -> bool:
    """Whether fork tip ``tip`` stands within ``within`` of ``goal_tip`` (both world)."""
    offset = relative(tip, goal_tip)
    return abs(offset[1]) <= within[0] and abs(offset[2]) <= within[1] and \
        abs(offset[0]) <= within[2]


def execute_goal(simulator: ForkliftSimulator, tip: Planar, goal_tip: Planar, lift: float, *,
                 ignore: tuple[str, ...] = (), within: tuple[float, float, float] =
                 REACHED_WITHIN, on_period: Callable[[np.ndarray], None] | None = None,
                 **navigate_options) -> bool:
    """Execute one navigation goal: hold still one control period when the fork tip
    ``tip`` (as the caller knows it) is within ``within`` of ``goal_tip``, else drive
    there with the run-in (forks at ``lift`` m; pallets ``ignore`` are no obstacles).
    ``on_period`` gets every applied period. Returns whether it drove; raises
    :class:`ControlError` naming the goal when the drive ends off it."""
    if goal_reached(tip, goal_tip, within):
        forks = simulator.truth().forks
        simulator.drive(0.0, 0.0, forks.shift, forks.lift, forks.tilt)
        if on_period is not None:
            on_period(np.zeros(5))
        return False
    goal = vehicle_pose_for_tip(goal_tip, simulator.config.forks)
    result = navigate_with_run_in(simulator, goal, ignore=ignore, lift=lift,
                                  on_period=on_period, **navigate_options)
    if not result.reached:
        raise ControlError(
            f"navigation module: goal fork tip ({goal_tip[0]:.2f} m, {goal_tip[1]:.2f} m, "
            f"{math.degrees(goal_tip[2]):.0f} deg) not reached, rear-axle error "
            f"{tuple(round(float(e), 3) for e in result.error)} (m, m, rad)")
    return True


class NavigationGoalPrior:
    """Drives a :class:`ForkliftSimulator` to navigation goals (module docstring).

    ``within`` (lateral m, heading rad, along m): a goal this close to the fork tip counts
    as reached (:func:`goal_reached`)."""

    def __init__(self, simulator: ForkliftSimulator,
                 within: tuple[float, float, float] = REACHED_WITHIN):
        self.sim = simulator
        self.within = within
        self.drives = 0

    def apply(self, reference: np.ndarray, tip: Planar,
              on_period: Callable[[np.ndarray], None] | None = None) -> None:
        """Execute the goal ``reference`` (5,) given relative to the fork tip ``tip``
        (world ``(x, y, theta)`` as the robot knows it)."""
        ref = np.asarray(reference, dtype=float)
        goal_tip = compose(tip, (float(ref[0]), float(ref[1]), float(ref[2])))
        lift = max(0.0, self.sim.truth().forks.lift + float(ref[3]))
        carried = tuple(b.id for b in self.sim.pallets if b.carried)
        if execute_goal(self.sim, tip, goal_tip, lift, ignore=carried, within=self.within,
                        on_period=on_period):
            self.drives += 1
