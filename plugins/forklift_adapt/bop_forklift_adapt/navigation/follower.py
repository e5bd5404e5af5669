"""Path following through the control prior: a carrot on the path, one reference a period.

Each control period the follower finds the path sample nearest the tracked point within
the current direction segment, places a carrot ``v dt`` further along the path (``v``
ramps down as ``sqrt(2 a_stop s_left)`` toward the segment's end so the vehicle can stop
at a cusp or the goal), and emits the control reference that moves the fork tip to the
carrot's fork-tip pose (:func:`~bop_forklift_adapt.control.reference.reference_between`).
The prior then tracks it with eqs. 8-10, which is how the base controller tracks the
planned path.

Carrot heading. The carrot's heading is the path tangent a look-ahead ``v / K2`` further
on: eq. 9 has no curvature feed-forward, and with this look-ahead its equilibrium
articulation on an arc equals the arc's articulation (to first order), so curves are
tracked without the steady lateral offset ``gamma / (K1 (l_F + l_R))`` a tangent carrot
would leave. Beyond a segment's end the tangent is extrapolated with the end curvature,
so the vehicle arrives at a cusp with the path's articulation instead of straightening
out in the last metre (which would put the other axle off the next segment).

Progress guarantee. Eqs. 8-10 steer onto the *line* through the carrot along its
heading, and the prior's speed is the tracked axle's distance to the carrot along that
line divided by the period. When the vehicle is off the path (after a disturbance, or on
a tight curve) the projection-based carrot can end up beside the vehicle, which would
stall it. The carrot is therefore slid along its own line (the line eqs. 8-10 steer onto
does not change) until both axles lie at least ``v dt`` behind it in the direction of
travel; this also keeps the prior's one bit of state (the direction of travel, decided
from both axles) consistent at cusps.

Speed profile. Besides ramping down to each segment's end, the speed respects the path's
heading rate: where the tracked axle's path turns by ``kappa`` rad per metre (Hybrid A*'s
goal connection may articulate almost in place) the speed is limited to
``max_heading_rate / kappa``, braked toward with ``stopping_deceleration``. This keeps
the vehicle on tight parts of the path, and keeps the heading look-ahead short there.

Reversing, the prior regulates the front axle (the leading axle; mirrored eqs. 8-10 of
:mod:`bop_forklift_adapt.control.base`). The follower therefore runs its carrot (and the
look-ahead heading) along the path of the *front axle* on reverse segments and hands the
prior the configuration whose front axle sits on that carrot with the path's
articulation there (the reference's ``gamma``).

Segment end. The along-path remainder is the arc length left; within ``end_zone`` metres
of the end it is the tracked axle's distance to the end pose along the end pose's line
(so that the vehicle stops on that line, also after a small overshoot). A segment is done
when that remainder is below ``arrival_tolerance`` and the vehicle has stopped.

Deviation. :attr:`PathFollower.deviation` is the tracked axle's cross-track offset (m)
and heading error (rad) with respect to its path at the current progress point;
:attr:`PathFollower.off_path` says when it exceeds ``max_cross_track`` or
``max_heading_error`` (the navigator replans then).
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_forklift_adapt.control.base import BaseControlGains, body_frame_error
from bop_forklift_adapt.control.reference import reference_between
from bop_forklift_adapt.navigation.path import VehiclePath
from bop_forklift_adapt.sim.actuators import ForkParams, ForkState, fork_tip_pose
from bop_forklift_adapt.sim.planar import Planar, compose, wrap_angle
from bop_forklift_adapt.sim.vehicle import (
    VehicleParams,
    VehicleState,
    front_axle_pose,
    rear_pose_for_front,
)


class FollowerParams(BaseModel):
    """Speeds (m/s), deceleration (m/s^2), distances (m) and limits (rad) of path following."""

    model_config = ConfigDict(frozen=True)
    cruise_speed: float = Field(default=0.8, gt=0)
    reverse_speed: float = Field(default=0.5, gt=0)
    stopping_deceleration: float = Field(default=0.35, gt=0)
    min_speed: float = Field(default=0.04, gt=0)
    arrival_tolerance: float = Field(default=0.01, gt=0)
    stopped_speed: float = Field(default=0.02, gt=0)
    end_zone: float = Field(default=0.5, gt=0, description="last metres judged on the end line")
    max_heading_rate: float = Field(default=0.35, gt=0, description="rad/s along the path")
    curvature_window: float = Field(default=0.1, gt=0, description="half-width (m)")
    max_cross_track: float = Field(default=0.35, gt=0)
    max_heading_error: float = Field(default=0.45, gt=0)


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
        self._speed_limits = self._speed_profile()
        #: Cross-track offset (m) and heading error (rad) of the tracked axle.
        self.deviation: tuple[float, float] = (0.0, 0.0)

    @property
    def finished(self) -> bool:
        """Whether every segment has been driven."""
        return self.segment >= len(self.segments)

    @property
    def progress(self) -> tuple[int, float]:
        """``(segment index, arc length reached on it (m))``, for stall detection."""
        return self.segment, self._progress_arc

    @property
    def off_path(self) -> bool:
        """Whether the vehicle has left the path by more than the deviation limits."""
        p = self.params
        return abs(self.deviation[0]) > p.max_cross_track or \
            abs(self.deviation[1]) > p.max_heading_error

    @staticmethod
    def _arc_of(poses: np.ndarray) -> np.ndarray:
        steps = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)
        return np.concatenate(([0.0], np.cumsum(steps)))

    def _tracked(self, state: VehicleState, direction: int) -> tuple[Planar, np.ndarray]:
        """The tracked point's pose (rear axle forward, front axle reversing) and path."""
        if direction > 0:
            return state.pose, self.path.poses
        return front_axle_pose(state.pose, state.gamma, self._vehicle), self._front

    def _remaining(self, point: Planar, poses: np.ndarray, progress: float, last: int,
                   direction: int) -> float:
        """Distance (m) left on the segment (module docstring, "Segment end")."""
        along_path = self._arc[last] - progress
        if along_path > self.params.end_zone:
            return along_path
        e_x, _, _ = body_frame_error(point, tuple(poses[last]))
        return -e_x * direction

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
            remaining = self._remaining(point, poses, progress, last, direction)
            if remaining > p.arrival_tolerance:
                break
            self.deviation = (0.0, 0.0)
            if abs(state.speed) > p.stopped_speed:
                return np.array([0.0, 0.0, 0.0, dz, 0.0])
            self.segment += 1
            if not self.finished:
                self._progress_arc = self._arcs[self.segments[self.segment][2]][
                    self.segments[self.segment][0]]
        if self.finished:
            return np.array([0.0, 0.0, 0.0, dz, 0.0])
        first, last, direction = self.segments[self.segment]
        self.deviation = self._deviation(point, poses, progress, first, last)
        cruise = p.cruise_speed if direction > 0 else p.reverse_speed
        speed = min(cruise, math.sqrt(2 * p.stopping_deceleration * remaining),
                    self._curvature_speed(progress, first, last))
        speed = max(speed, p.min_speed)
        ahead = min(speed * self.period, remaining)
        heading_arc = progress + max(abs(state.speed), speed) / self.gains_k2
        heading = self._heading_at(poses, heading_arc, first, last)
        if progress + ahead >= self._arc[last] - 1e-9 or ahead >= remaining:
            end = tuple(float(v) for v in poses[last])
            carrot = compose(end, (-direction * (remaining - ahead), 0.0, 0.0))
        else:
            carrot = self._at_arc(poses, progress + ahead, first, last)
        carrot = (carrot[0], carrot[1], heading)
        gamma_goal = float(np.interp(min(progress + ahead, self._arc[last]), self._arc,
                                     self.path.gammas))
        carrot = self._slide(carrot, state, direction, ahead, gamma_goal)
        if direction < 0:  # the configuration whose front axle is on the carrot
            carrot = rear_pose_for_front(carrot, gamma_goal, self._vehicle)
        else:  # forward, eqs. 8-10 have no articulation goal: keep the articulation
            gamma_goal = state.gamma
        tip_now = fork_tip_pose(state.pose, forks, self.forks)
        tip_goal = fork_tip_pose(carrot, forks.model_copy(update={"shift": 0.0}), self.forks)
        reference = reference_between(tip_now, (tip_goal[0], tip_goal[1], tip_goal[2],
                                                tip_now[3]), gamma_goal)
        reference[3] = dz
        return reference

    def _speed_profile(self) -> np.ndarray:
        """Per path sample, the speed limit (m/s) from the tracked path's heading rate
        (module docstring, "Speed profile"); inf on straight parts."""
        p = self.params
        limits = np.full(len(self.path.poses), np.inf)
        for first, last, direction in self.segments:
            arc = self._arcs[direction][first:last + 1]
            poses = self.path.poses if direction > 0 else self._front
            heading = np.unwrap(poses[first:last + 1, 2])
            if arc[-1] - arc[0] <= 1e-6:
                continue
            w = p.curvature_window
            ahead = np.interp(arc + w, arc, heading)
            behind = np.interp(arc - w, arc, heading)
            span = np.minimum(arc + w, arc[-1]) - np.maximum(arc - w, arc[0])
            curvature = np.abs(ahead - behind) / np.maximum(span, 1e-6)
            with np.errstate(divide="ignore"):
                limits[first:last + 1] = np.minimum(limits[first:last + 1],
                                                    p.max_heading_rate / curvature)
        return limits

    def _curvature_speed(self, progress: float, first: int, last: int) -> float:
        """Largest speed (m/s) from which every coming heading-rate limit on the segment can
        be met with the stopping deceleration."""
        arc = self._arc[first:last + 1]
        limits = self._speed_limits[first:last + 1]
        coming = arc >= progress - self.params.curvature_window
        if not np.any(coming):
            return math.inf
        distance = np.maximum(arc[coming] - progress, 0.0)
        return float(np.min(np.sqrt(limits[coming] ** 2 + 2 * self.params.stopping_deceleration
                                    * distance)))

    def _slide(self, carrot: Planar, state: VehicleState, direction: int, ahead: float,
               gamma_goal: float) -> Planar:
        """Move ``carrot`` (tracked-axle pose) along its own line until both axles lie at
        least ``ahead`` m behind their goals in the direction of travel (module docstring,
        "Progress guarantee")."""
        front_now = front_axle_pose(state.pose, state.gamma, self._vehicle)
        for _ in range(3):
            if direction > 0:
                rear_goal, goal_gamma = carrot, state.gamma
            else:
                rear_goal = rear_pose_for_front(carrot, gamma_goal, self._vehicle)
                goal_gamma = gamma_goal
            front_goal = front_axle_pose(rear_goal, goal_gamma, self._vehicle)
            lead = min(-body_frame_error(state.pose, rear_goal)[0] * direction,
                       -body_frame_error(front_now, front_goal)[0] * direction)
            deficit = ahead - lead
            if deficit <= 1e-4:
                break
            carrot = compose(carrot, (direction * deficit, 0.0, 0.0))
        return carrot

    def _deviation(self, point: Planar, poses: np.ndarray, progress: float, first: int,
                   last: int) -> tuple[float, float]:
        """Cross-track offset (m) and heading error (rad) of ``point`` at ``progress``."""
        here = self._at_arc(poses, progress, first, last)
        _, e_y, e_theta = body_frame_error(point, here)
        return float(e_y), float(e_theta)

    def _heading_at(self, poses: np.ndarray, arc: float, first: int, last: int) -> float:
        """Path heading (rad) at ``arc``; beyond the segment's end extrapolated with the end
        curvature (over the last ~0.3 m)."""
        end_arc = self._arc[last]
        if arc <= end_arc:
            return self._at_arc(poses, arc, first, last)[2]
        back = int(np.searchsorted(self._arc[first:last + 1], end_arc - 0.3)) + first
        back = min(max(back, first), last - 1) if last > first else first
        span = end_arc - self._arc[back]
        curvature = 0.0 if span <= 1e-6 else \
            wrap_angle(float(poses[last, 2] - poses[back, 2])) / span
        return float(poses[last, 2]) + curvature * (arc - end_arc)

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
