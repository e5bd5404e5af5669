"""The navigation module as a control prior: a goal reference, driven to until reached.

Paper 4.2.2 handles navigation-based skills by their end points (K = 2): the motion
planner connects start and goal. At this reference level
(:data:`~bop_forklift_adapt.control.reference.NAVIGATION_LEVEL`) a navigate skill's action
is the *goal*: the goal fork tip ``(dx, dy, dtheta)`` in the current fork-tip frame ``F``
and the lift change ``dz`` (m), as the operator's navigations are recorded
(:meth:`~bop_forklift_adapt.demonstrations.SkillRecorder.navigation_recorder`).

:meth:`NavigationGoalPrior.apply` is what a navigation action server does with a goal:

- a goal further than ``replan_within`` (m, rad) from the goal it last reached (or the
  first goal of a skill) is driven to at once, Hybrid A* to the run-in pose and the
  straight run-in (:func:`~bop_forklift_adapt.navigation.run_in.navigate_with_run_in`),
  closed-loop on the vehicle state, with ``on_period`` after every period (the mapper's
  update); the carried pallets are not obstacles;
- a goal within ``replan_within`` of the last one holds the vehicle still for one control
  period (the policy keeps asking for where it already is while its termination
  predictor decides that the skill is done);
- a goal the module cannot reach raises :class:`~bop_core.errors.ControlError` naming
  the goal and the residual error, so the executor reports the platform as the failing
  module instead of waiting for the step limit.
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


class NavigationGoalPrior:
    """Drives a :class:`ForkliftSimulator` to navigation goals (module docstring).

    ``replan_within`` = (m, rad): a new goal this close to the reached one is not driven
    to again (about the stable range of the load/unload line drives, so what remains is
    theirs to correct)."""

    def __init__(self, simulator: ForkliftSimulator,
                 replan_within: tuple[float, float] = (0.25, math.radians(8.0))):
        self.sim = simulator
        self.replan_within = replan_within
        self.goal: Planar | None = None
        self.drives = 0

    def reset(self) -> None:
        """Forget the last goal (a new skill starts)."""
        self.goal = None

    def apply(self, reference: np.ndarray, tip: Planar,
              on_period: Callable[[np.ndarray], None] | None = None) -> None:
        """Execute the goal ``reference`` (5,) given relative to the fork tip ``tip``
        (world ``(x, y, theta)`` as the robot knows it)."""
        ref = np.asarray(reference, dtype=float)
        goal_tip = compose(tip, (float(ref[0]), float(ref[1]), float(ref[2])))
        if self.goal is not None and self._close(goal_tip, self.goal):
            forks = self.sim.truth().forks
            self.sim.drive(0.0, 0.0, forks.shift, forks.lift, forks.tilt)
            if on_period is not None:
                on_period(np.zeros(5))
            return
        lift = max(0.0, self.sim.truth().forks.lift + float(ref[3]))
        carried = tuple(b.id for b in self.sim.pallets if b.carried)
        goal = vehicle_pose_for_tip(goal_tip, self.sim.config.forks)
        result = navigate_with_run_in(self.sim, goal, ignore=carried, lift=lift,
                                      on_period=on_period)
        self.drives += 1
        if not result.reached:
            raise ControlError(
                f"navigation module: goal fork tip ({goal_tip[0]:.2f} m, {goal_tip[1]:.2f} m, "
                f"{math.degrees(goal_tip[2]):.0f} deg) not reached, rear-axle error "
                f"{tuple(round(float(e), 3) for e in result.error)} (m, m, rad)")
        self.goal = goal_tip

    def _close(self, a: Planar, b: Planar) -> bool:
        offset = relative(b, a)
        return math.hypot(offset[0], offset[1]) <= self.replan_within[0] and \
            abs(offset[2]) <= self.replan_within[1]
