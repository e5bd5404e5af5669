"""The forklift's :class:`~bop_core.protocols.ControlPrior`: track references, plan them.

:meth:`ForkliftControlPrior.track` executes one control reference on the simulator
(eqs. 8-11, :mod:`bop_forklift_adapt.control.reference`).

:meth:`ForkliftControlPrior.plan_reference` is the motion planner of augmentation (paper
eq. 6): given fork-tip waypoints ``T_W_F`` it rolls the control prior out on a noise-free
model of the vehicle (the scene's trucks and obstacles, no pallets: the waypoints of a
manipulation skill lead into a pallet) and returns the references it applied. Between
consecutive waypoints it drives a straight line when the next waypoint lies on the
current one's line (lateral offset below ``line_tolerance`` m, heading change below
``heading_tolerance`` rad; the lift is moved first, then the line driven) and otherwise
plans a Hybrid A* path and follows it. Replaying the rows from the first waypoint on the
real simulator (same start, no contacts) reproduces the motion, since the prior and the
model are the same code.
"""

from __future__ import annotations

import math

import numpy as np

from bop_core.errors import ControlError
from bop_core.geometry import Pose
from bop_forklift_adapt.control.line_drive import drive_line, settle_lift
from bop_forklift_adapt.navigation.follower import PathFollower
from bop_forklift_adapt.navigation.navigator import plan_path
from bop_forklift_adapt.sim.actuators import ForkState, vehicle_pose_for_tip
from bop_forklift_adapt.sim.planar import Planar, planar_of_matrix, relative
from bop_forklift_adapt.sim.simulator import ForkliftSimulator
from bop_forklift_adapt.world import SceneSpec


class ForkliftControlPrior:
    """Control prior of a :class:`ForkliftSimulator` (module docstring)."""

    def __init__(self, simulator: ForkliftSimulator, line_tolerance: float = 0.03,
                 heading_tolerance: float = math.radians(2.0),
                 tolerance: tuple[float, float] = (0.10, math.radians(3.0))):
        self.sim = simulator
        self.line_tolerance = line_tolerance
        self.heading_tolerance = heading_tolerance
        self.tolerance = tolerance

    def track(self, reference: np.ndarray) -> None:
        """Execute one control reference (5,) for one control period."""
        self.sim.step(reference)

    def plan_reference(self, waypoints: list[Pose]) -> np.ndarray:
        """References (N, 5) that take the fork tip through ``waypoints`` (``T_W_F``).

        Raises :class:`ControlError` for fewer than two waypoints, an unreachable waypoint
        or a rollout that misses the last waypoint by more than ``tolerance``."""
        if len(waypoints) < 2:
            raise ControlError(f"plan_reference needs at least 2 waypoints, got "
                               f"{len(waypoints)}")
        tips = []
        for k, pose in enumerate(waypoints):
            if not isinstance(pose, Pose):
                raise ControlError(f"waypoint {k} must be a bop_core Pose (T_W_F), got "
                                   f"{type(pose).__name__}")
            m = pose.as_matrix()
            x, y, theta = planar_of_matrix(m)
            tips.append((x, y, theta, float(m[2, 3])))
        base = self.sim.scene
        model = ForkliftSimulator(SceneSpec(bounds=base.bounds, trucks=base.trucks,
                                            obstacles=base.obstacles), self.sim.config)
        first = tips[0]
        model.reset(seed=0, start=vehicle_pose_for_tip(first[:3], self.sim.config.forks),
                    forks=ForkState(lift=max(first[3], 0.0)))
        rows: list[np.ndarray] = []

        def apply(reference: np.ndarray) -> None:
            model.step(reference)
            rows.append(np.asarray(reference, dtype=float))

        period = self.sim.config.control_period
        for index, (start, goal) in enumerate(zip(tips[:-1], tips[1:], strict=True)):
            del start
            now = model.fork_tip()
            offset = relative(goal[:3], now[:3])
            if abs(offset[1]) <= self.line_tolerance and \
                    abs(offset[2]) <= self.heading_tolerance:
                settle_lift(lambda: model.truth().forks.lift, apply, goal[3])
                drive_line(model.fork_tip, lambda: model.truth().vehicle.speed, apply,
                           goal[:3], 0.0, 0.5, goal[3], period)
                continue
            target: Planar = vehicle_pose_for_tip(goal[:3], self.sim.config.forks)
            try:
                path = plan_path(model, model.truth().vehicle, target)
            except ControlError as exc:
                raise ControlError(f"waypoint {index + 1} of {len(tips)}: {exc}") from exc
            follower = PathFollower(path, self.sim.config.forks, period, lift=goal[3])
            for _ in range(3000):
                if follower.finished:
                    break
                truth = model.truth()
                apply(follower.reference(truth.vehicle, truth.forks))
            settle_lift(lambda: model.truth().forks.lift, apply, goal[3])
        end = model.fork_tip()
        miss = relative(tips[-1][:3], end[:3])
        if math.hypot(miss[0], miss[1]) > self.tolerance[0] or \
                abs(miss[2]) > self.tolerance[1] or abs(end[3] - tips[-1][3]) > 0.02:
            raise ControlError(f"planned references end {math.hypot(miss[0], miss[1]):.3f} m "
                               f"/ {abs(miss[2]):.3f} rad / {abs(end[3] - tips[-1][3]):.3f} m "
                               "(lift) from the last waypoint; it is not reachable precisely")
        return np.array(rows) if rows else np.zeros((0, 5))
