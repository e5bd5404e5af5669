"""Path following through the control prior: a carrot on the path, one reference a period.

Each control period the follower finds the path sample nearest the vehicle within the
current direction segment, places a carrot ``v dt`` further along the path (``v`` ramps
down as ``sqrt(2 a_stop s_left)`` toward the segment's end so the vehicle can stop at a
cusp or the goal), and emits the control reference that moves the fork tip to the
carrot's fork-tip pose (:func:`~bop_forklift_adapt.control.reference.reference_between`).
The carrot's heading is the path tangent a look-ahead ``v / K2`` further on: eq. 9 has no
curvature feed-forward, and with this look-ahead its equilibrium articulation on an arc
equals the arc's articulation (to first order), so curves are tracked without the
steady lateral offset ``gamma / (K1 (l_F + l_R))`` a tangent carrot would leave.
The prior then tracks it with eqs. 8-10, which is how the base controller tracks the
planned path.

Reversing, the prior regulates the front axle (the leading axle; mirrored eqs. 8-10 of
:mod:`bop_forklift_adapt.control.base`). The follower therefore runs its carrot (and the
look-ahead heading) along the path of the *front axle* on reverse segments and hands the
prior the configuration whose front axle sits on that carrot with the path's
articulation there (``dgamma`` of the reference).

A segment is done when the vehicle has reached its end (the along-path remainder is below
``arrival_tolerance``) and stopped; then the next segment begins.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_forklift_adapt.control.base import BaseControlGains, body_frame_error
from bop_forklift_adapt.control.reference import reference_between
from bop_forklift_adapt.navigation.path import VehiclePath
from bop_forklift_adapt.sim.actuators import ForkParams, ForkState, fork_tip_pose
from bop_forklift_adapt.sim.planar import Planar
from bop_forklift_adapt.sim.vehicle import (
    VehicleParams,
    VehicleState,
    front_axle_pose,
    rear_pose_for_front,
)


class FollowerParams(BaseModel):
    """Speeds (m/s), deceleration (m/s^2) and tolerances (m) of path following."""

    model_config = ConfigDict(frozen=True)
    cruise_speed: float = Field(default=0.8, gt=0)
    reverse_speed: float = Field(default=0.5, gt=0)
    stopping_deceleration: float = Field(default=0.35, gt=0)
    min_speed: float = Field(default=0.04, gt=0)
    arrival_tolerance: float = Field(default=0.01, gt=0)
    stopped_speed: float = Field(default=0.02, gt=0)


class PathFollower:
    """Emits control references that make the vehicle follow a :class:`VehiclePath`."""

    def __init__(self, path: VehiclePath, forks: ForkParams, period: float,
                 params: FollowerParams | None = None, lift: float | None = None,
                 gains: BaseControlGains | None = None, vehicle: VehicleParams | None = None):
        self.path = path
        self.gains_k2 = (gains or BaseControlGains()).k2
        self.forks = forks
        self.period = period
        self.params = params or FollowerParams()
        self.lift = lift
        self.segments = path.segments()
        self.segment = 0
        self._progress_arc = 0.0
        self._vehicle = vehicle or VehicleParams()
        fronts = [front_axle_pose(tuple(pose), float(g), self._vehicle)
                  for pose, g in zip(path.poses, path.gammas, strict=True)]
        self._front = np.array(fronts) if fronts else np.zeros((0, 3))
        self._arcs = {1: self._arc_of(path.poses), -1: self._arc_of(self._front)}
        self._arc = self._arcs[1]

    @property
    def finished(self) -> bool:
        """Whether every segment has been driven."""
        return self.segment >= len(self.segments)

    @staticmethod
    def _arc_of(poses: np.ndarray) -> np.ndarray:
        steps = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)
        return np.concatenate(([0.0], np.cumsum(steps)))

    def _tracked(self, state: VehicleState, direction: int) -> tuple[Planar, np.ndarray]:
        """The tracked point's pose (rear axle forward, front axle reversing) and path."""
        if direction > 0:
            return state.pose, self.path.poses
        return front_axle_pose(state.pose, state.gamma, self._vehicle), self._front

    def reference(self, state: VehicleState, forks: ForkState) -> np.ndarray:
        """The control reference (5,) for the next period; zeros once finished."""
        p = self.params
        lift_ref = forks.lift if self.lift is None else self.lift
        dz = lift_ref - forks.lift
        while not self.finished:
            first, last, direction = self.segments[self.segment]
            self._arc = self._arcs[direction]
            point, poses = self._tracked(state, direction)
            progress = self._progress(point, poses, first, last)
            e_x, _, _ = body_frame_error(point, tuple(poses[last]))
            remaining = min(self._arc[last] - progress, -e_x * direction)
            if remaining > p.arrival_tolerance:
                break
            if abs(state.speed) > p.stopped_speed:
                return np.array([0.0, 0.0, 0.0, dz, 0.0])
            self.segment += 1
            if not self.finished:
                self._progress_arc = self._arcs[self.segments[self.segment][2]][
                    self.segments[self.segment][0]]
        if self.finished:
            return np.array([0.0, 0.0, 0.0, dz, 0.0])
        first, last, direction = self.segments[self.segment]
        cruise = p.cruise_speed if direction > 0 else p.reverse_speed
        speed = min(cruise, math.sqrt(2 * p.stopping_deceleration * remaining))
        speed = max(speed, p.min_speed)
        ahead = min(speed * self.period, remaining)
        if progress + ahead >= self._arc[last] - 1e-9:
            end = tuple(float(v) for v in poses[last])
            c, s = math.cos(end[2]), math.sin(end[2])
            back = remaining - ahead  # along the end pose's line
            carrot = (end[0] - direction * c * back, end[1] - direction * s * back, end[2])
        else:
            carrot = self._at_arc(poses, progress + ahead, first, last)
            heading_arc = min(progress + max(abs(state.speed), speed) / self.gains_k2,
                              self._arc[last])
            carrot = (carrot[0], carrot[1], self._at_arc(poses, heading_arc, first, last)[2])
        dgamma = 0.0
        if direction < 0:  # the configuration whose front axle is on the carrot
            gamma_goal = float(np.interp(min(progress + ahead, self._arc[last]), self._arc,
                                         self.path.gammas))
            carrot = rear_pose_for_front(carrot, gamma_goal, self._vehicle)
            dgamma = gamma_goal - state.gamma
        tip_now = fork_tip_pose(state.pose, forks, self.forks)
        tip_goal = fork_tip_pose(carrot, forks.model_copy(update={"shift": 0.0}), self.forks)
        reference = reference_between(tip_now, (tip_goal[0], tip_goal[1], tip_goal[2],
                                                tip_now[3]), dgamma)
        reference[3] = dz
        return reference

    def _progress(self, point: Planar, poses: np.ndarray, first: int, last: int) -> float:
        """Arc length (m) of ``point``'s projection on the current segment (monotonic)."""
        start = max(first, int(np.searchsorted(self._arc, self._progress_arc, side="right")) - 1)
        stop = min(last, start + 40)
        if stop <= start:
            return self._arc[last]
        a = poses[start:stop, :2]
        b = poses[start + 1:stop + 1, :2]
        d = b - a
        lengths = np.einsum("ij,ij->i", d, d)
        xy = np.array(point[:2])
        t = np.clip(np.einsum("ij,ij->i", xy - a, d) / np.maximum(lengths, 1e-12), 0.0, 1.0)
        distances = np.linalg.norm(a + t[:, None] * d - xy, axis=1)
        k = int(np.argmin(distances))
        arc = self._arc[start + k] + t[k] * math.sqrt(lengths[k])
        self._progress_arc = max(self._progress_arc, float(arc))
        return self._progress_arc

    def _at_arc(self, poses: np.ndarray, arc: float, first: int, last: int
                ) -> tuple[float, float, float]:
        """The pose at arc length ``arc`` along ``poses[first..last]`` (linear)."""
        k = int(np.searchsorted(self._arc[first:last + 1], arc)) + first
        k = min(max(k, first + 1), last)
        a0, a1 = self._arc[k - 1], self._arc[k]
        t = 0.0 if a1 <= a0 else float(np.clip((arc - a0) / (a1 - a0), 0.0, 1.0))
        p0, p1 = poses[k - 1], poses[k]
        dtheta = math.atan2(math.sin(p1[2] - p0[2]), math.cos(p1[2] - p0[2]))
        return (float(p0[0] + t * (p1[0] - p0[0])), float(p0[1] + t * (p1[1] - p0[1])),
                float(p0[2] + t * dtheta))
