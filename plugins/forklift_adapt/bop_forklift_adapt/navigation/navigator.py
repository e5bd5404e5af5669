"""Navigation on the simulator: Hybrid A* planning, then path following by the base controller.

The vehicle's pose comes from ``pose_source`` (a callable returning the rear-axle
:class:`~bop_forklift_adapt.sim.vehicle.VehicleState` in the world). The default reads
the simulator's truth; a localization module (e.g. the iSAM2 estimator) plugs in here.
Obstacles are the scene's static obstacles and ground pallets except those in
``ignore`` (the pallet on the forks, or one the forks are meant to enter).

Replanning. A planned path is only as good as its tracking. :func:`navigate` plans again
from where the vehicle stands (after bringing it to rest) when

- the follower reports the vehicle off the path (cross-track or heading error above the
  :class:`~bop_forklift_adapt.navigation.follower.FollowerParams` limits, e.g. after a cusp
  reached with the wrong articulation),
- the follower makes no progress for ``stall_periods`` control periods, or
- the path has been driven but the final error is outside ``tolerance`` (the last metre:
  the new, short path corrects the residual, possibly with a small manoeuvre),

at most ``replans`` times and within the overall ``max_periods``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pydantic import BaseModel, ConfigDict

from bop_core.errors import ControlError
from bop_forklift_adapt.control.base import body_frame_error
from bop_forklift_adapt.navigation.collision import CollisionChecker, ObstacleMap
from bop_forklift_adapt.navigation.follower import FollowerParams, PathFollower
from bop_forklift_adapt.navigation.hybrid_astar import HybridAStar, NoPathError, PlannerParams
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
    replans: int = 0
    replan_reasons: tuple[str, ...] = ()


def plan_path(simulator: ForkliftSimulator, start: VehicleState, goal: Planar,
              ignore: tuple[str, ...] = (), params: PlannerParams | None = None) -> VehiclePath:
    """A Hybrid A* path in the simulator's scene (raises ControlError when unreachable).

    The search's discretisation occasionally makes it miss a path that exists (the goal
    connection needs a node in just the right heading); when the node budget runs out,
    it searches once more on a finer grid (1.5x the heading bins, 0.7x the cell size)
    before giving up."""
    carried = tuple(b.id for b in getattr(simulator, "pallets", []) if b.carried)
    obstacles = ObstacleMap(simulator.scene, ignore=ignore + carried)
    checker = CollisionChecker(obstacles, simulator.config.vehicle)
    coarse = params or PlannerParams()
    try:
        return HybridAStar(checker, simulator.config.vehicle, coarse).plan(
            start.pose, start.gamma, goal)
    except NoPathError as exc:
        finer = coarse.model_copy(update={"heading_bins": int(coarse.heading_bins * 1.5),
                                          "xy_resolution": coarse.xy_resolution * 0.7})
        try:
            return HybridAStar(checker, simulator.config.vehicle, finer).plan(
                start.pose, start.gamma, goal)
        except NoPathError:
            raise exc from None


def navigate(simulator: ForkliftSimulator, goal: Planar, *, ignore: tuple[str, ...] = (),
             lift: float | None = None,
             pose_source: Callable[[], VehicleState] | None = None,
             planner: PlannerParams | None = None, follower: FollowerParams | None = None,
             tolerance: tuple[float, float] = (0.10, 0.05), max_periods: int = 1500,
             on_period: Callable[[np.ndarray], None] | None = None, replans: int = 4,
             stall_periods: int = 50) -> NavigationResult:
    """Drive the simulated forklift to rear-axle ``goal`` (world ``(x, y, theta)``).

    ``lift`` holds the fork height (m) during the drive (default: keep it). ``on_period``
    is called with each control reference after it is applied (for recording). Plans
    again up to ``replans`` times (module docstring). Returns whether the final error is
    within ``tolerance`` (position m, heading rad); raises :class:`ControlError` when no
    path exists from the start.
    """
    source = pose_source or (lambda: simulator.truth().vehicle)
    follower_params = follower or FollowerParams()
    path = plan_path(simulator, source(), goal, ignore, planner)
    references: list[np.ndarray] = []

    def apply(reference: np.ndarray) -> None:
        simulator.step(reference)
        references.append(reference)
        if on_period is not None:
            on_period(reference)

    reasons: list[str] = []
    while True:
        tracker = PathFollower(path, simulator.config.forks, simulator.config.control_period,
                               follower_params, lift)
        why = _follow(tracker, source, simulator, apply, max_periods - len(references),
                      stall_periods)
        error = body_frame_error(source().pose, goal)
        within = float(np.hypot(error[0], error[1])) <= tolerance[0] and \
            abs(error[2]) <= tolerance[1]
        if why == "finished" and within:
            break
        if why == "budget" or len(reasons) >= replans:
            break
        reasons.append(why if why != "finished" else "final error outside the tolerance")
        _stop(source, simulator, apply, tracker, follower_params.stopped_speed,
              max_periods - len(references))
        try:
            path = plan_path(simulator, source(), goal, ignore, planner)
        except ControlError:
            reasons.append("replanning failed")
            break
    error = body_frame_error(source().pose, goal)
    reached = tracker.finished and float(np.hypot(error[0], error[1])) <= tolerance[0] and \
        abs(error[2]) <= tolerance[1]
    periods = len(references)
    if not references:
        references.append(np.zeros(5))
    return NavigationResult(reached=reached, error=error, periods=periods, path=path,
                            references=np.array(references),
                            replans=sum(r != "replanning failed" for r in reasons),
                            replan_reasons=tuple(reasons))


def _follow(tracker: PathFollower, source: Callable[[], VehicleState],
            simulator: ForkliftSimulator, apply: Callable[[np.ndarray], None], budget: int,
            stall_periods: int) -> str:
    """Track ``tracker``'s path; returns ``finished``, ``off path``, ``stalled`` or
    ``budget`` (the period budget ran out)."""
    best = tracker.progress
    since = 0
    for _ in range(max(0, budget)):
        reference = tracker.reference(source(), simulator.truth().forks)
        if tracker.finished:
            return "finished"
        if tracker.off_path:
            return "off path"
        progress = tracker.progress
        if progress[0] > best[0] or progress[1] > best[1] + 0.02:
            best, since = progress, 0
        else:
            since += 1
            if since >= stall_periods:
                return "stalled"
        apply(reference)
    return "finished" if tracker.finished else "budget"


def _stop(source: Callable[[], VehicleState], simulator: ForkliftSimulator,
          apply: Callable[[np.ndarray], None], tracker: PathFollower, stopped_speed: float,
          budget: int, max_periods: int = 30) -> None:
    """Bring the vehicle to rest (zero motion, lift still held) before replanning."""
    for _ in range(min(max_periods, max(0, budget))):
        if abs(source().speed) <= stopped_speed:
            return
        forks = simulator.truth().forks
        lift = forks.lift if tracker.lift is None else tracker.lift
        apply(np.array([0.0, 0.0, 0.0, lift - forks.lift, 0.0]))


def require_reached(result: NavigationResult, goal: Planar) -> NavigationResult:
    """``result`` if it reached the goal, else :class:`ControlError` with the final error."""
    if not result.reached:
        raise ControlError(f"navigation to {tuple(round(v, 3) for v in goal)} ended "
                           f"{result.error[0]:+.3f} m / {result.error[1]:+.3f} m / "
                           f"{result.error[2]:+.3f} rad off (e_x, e_y, e_theta) after "
                           f"{result.periods} periods")
    return result
