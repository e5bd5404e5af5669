"""Navigation on the simulator: Hybrid A* planning, then path following by the base controller.

The vehicle's pose comes from ``pose_source`` (a callable returning the rear-axle
:class:`~bop_forklift_adapt.sim.vehicle.VehicleState` in the world). The default reads
the simulator's truth; a localization module (e.g. the iSAM2 estimator) plugs in here.
Obstacles are the scene's static obstacles and ground pallets except those in
``ignore`` (the pallet on the forks, or the one being approached).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pydantic import BaseModel, ConfigDict

from bop_core.errors import ControlError
from bop_forklift_adapt.control.base import body_frame_error
from bop_forklift_adapt.navigation.collision import CollisionChecker, ObstacleMap
from bop_forklift_adapt.navigation.follower import FollowerParams, PathFollower
from bop_forklift_adapt.navigation.hybrid_astar import HybridAStar, PlannerParams
from bop_forklift_adapt.navigation.path import VehiclePath
from bop_forklift_adapt.sim.planar import Planar
from bop_forklift_adapt.sim.simulator import ForkliftSimulator
from bop_forklift_adapt.sim.vehicle import VehicleState


class NavigationResult(BaseModel):
    """What a navigation run achieved: the final rear-axle error in the goal frame
    (``e_x``, ``e_y`` in m, ``e_theta`` in rad; eq. 8), the periods used, the path and the
    control references applied (N, 5)."""

    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True)
    reached: bool
    error: tuple[float, float, float]
    periods: int
    path: VehiclePath
    references: np.ndarray


def plan_path(simulator: ForkliftSimulator, start: VehicleState, goal: Planar,
              ignore: tuple[str, ...] = (), params: PlannerParams | None = None) -> VehiclePath:
    """A Hybrid A* path in the simulator's scene (raises ControlError when unreachable)."""
    carried = tuple(b.id for b in getattr(simulator, "pallets", []) if b.carried)
    obstacles = ObstacleMap(simulator.scene, ignore=ignore + carried)
    checker = CollisionChecker(obstacles, simulator.config.vehicle)
    planner = HybridAStar(checker, simulator.config.vehicle, params)
    return planner.plan(start.pose, start.gamma, goal)


def navigate(simulator: ForkliftSimulator, goal: Planar, *, ignore: tuple[str, ...] = (),
             lift: float | None = None,
             pose_source: Callable[[], VehicleState] | None = None,
             planner: PlannerParams | None = None, follower: FollowerParams | None = None,
             tolerance: tuple[float, float] = (0.10, 0.05), max_periods: int = 1500,
             on_period: Callable[[np.ndarray], None] | None = None) -> NavigationResult:
    """Drive the simulated forklift to rear-axle ``goal`` (world ``(x, y, theta)``).

    ``lift`` holds the fork height (m) during the drive (default: keep it). ``on_period``
    is called with each control reference after it is applied (for recording). Returns
    whether the final error is within ``tolerance`` (position m, heading rad); raises
    :class:`ControlError` when no path exists.
    """
    source = pose_source or (lambda: simulator.truth().vehicle)
    path = plan_path(simulator, source(), goal, ignore, planner)
    tracker = PathFollower(path, simulator.config.forks, simulator.config.control_period,
                           follower, lift)
    references = []
    periods = 0
    while not tracker.finished and periods < max_periods:
        reference = tracker.reference(source(), simulator.truth().forks)
        simulator.step(reference)
        references.append(reference)
        if on_period is not None:
            on_period(reference)
        periods += 1
    error = body_frame_error(source().pose, goal)
    reached = tracker.finished and float(np.hypot(error[0], error[1])) <= tolerance[0] and \
        abs(error[2]) <= tolerance[1]
    if not references:
        references.append(np.zeros(5))
    return NavigationResult(reached=reached, error=error, periods=periods, path=path,
                            references=np.array(references))


def require_reached(result: NavigationResult, goal: Planar) -> NavigationResult:
    """``result`` if it reached the goal, else :class:`ControlError` with the final error."""
    if not result.reached:
        raise ControlError(f"navigation to {tuple(round(v, 3) for v in goal)} ended "
                           f"{result.error[0]:+.3f} m / {result.error[1]:+.3f} m / "
                           f"{result.error[2]:+.3f} rad off (e_x, e_y, e_theta) after "
                           f"{result.periods} periods")
    return result
