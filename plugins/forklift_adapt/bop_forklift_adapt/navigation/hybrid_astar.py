"""Hybrid A* for the articulated forklift, forward and reverse (paper 5.1.1, navigation).

Search space: rear-axle pose ``(x, y, theta)`` and articulation ``gamma``, hashed into
cells of ``xy_resolution`` metres, ``heading_bins`` headings and the discrete
articulation set ``gamma_levels``. Motion primitives integrate eq. 7 over ``step_length``
metres (forward or reverse) while the articulation moves linearly from one level to the
same or a neighbouring level, so that ``|gamma'| <= (level spacing) v / step_length``
respects the articulation-rate limit at the planning speed; every primitive is sampled
and collision-checked (:mod:`bop_forklift_adapt.navigation.collision`).

Costs: arc length, times ``reverse_penalty`` when reversing, plus ``switch_penalty`` per
change of direction and ``steer_penalty`` per radian of articulation change. Heuristic
(weighted by ``heuristic_weight``, so the search is greedy-leaning): the largest of the
Euclidean distance, a Dijkstra distance on the free grid (knows obstacles, not heading)
and the turning bound ``R_min |heading error|`` (no path can turn faster than its
smallest turning radius allows).

Goal connection ("analytic expansion"): from nodes near the goal the planner simulates
the base controller (eqs. 8-10) driving onto the goal line, forward or reverse; when
that rollout is collision-free and ends within ``goal_tolerance`` (m, rad) of the goal it
completes the path, which therefore ends at the goal pose itself, not just in its cell.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from bop_core.errors import ControlError
from bop_forklift_adapt.control.base import BaseControlGains, base_control, body_frame_error
from bop_forklift_adapt.navigation.collision import CollisionChecker
from bop_forklift_adapt.navigation.path import VehiclePath
from bop_forklift_adapt.sim.planar import Planar, wrap_angle
from bop_forklift_adapt.sim.vehicle import VehicleParams, integrate


class PlannerParams(BaseModel):
    """Discretisation, primitives and costs of the search (m, rad)."""

    model_config = ConfigDict(frozen=True)
    xy_resolution: float = Field(default=0.5, gt=0)
    heading_bins: int = Field(default=48, ge=8)
    gamma_levels: tuple[float, ...] = (-0.6, -0.3, 0.0, 0.3, 0.6)
    step_length: float = Field(default=1.0, gt=0)
    samples_per_step: int = Field(default=6, ge=2)
    planning_speed: float = Field(default=0.8, gt=0)
    reverse_penalty: float = Field(default=1.4, ge=1)
    switch_penalty: float = Field(default=4.0, ge=0)
    steer_penalty: float = Field(default=0.5, ge=0)
    goal_tolerance: tuple[float, float] = (0.05, math.radians(2.0))
    shot_radius: float = Field(default=9.0, gt=0)
    max_expansions: int = Field(default=20000, ge=1)
    heuristic_weight: float = Field(default=1.5, ge=1)
    gains: BaseControlGains = BaseControlGains(k1=3.0, k2=2.0)


class NoPathError(ControlError):
    """The search exhausted its node budget without connecting to the goal."""


@dataclass(frozen=True)
class Primitive:
    """One motion primitive in the start's frame: samples (S, 3), gammas (S,)."""

    start_level: int
    end_level: int
    direction: int
    samples: np.ndarray
    gammas: np.ndarray
    cost: float


def build_primitives(params: PlannerParams, vehicle: VehicleParams) -> list[Primitive]:
    """All primitives: per start level, to each neighbouring level, forward and reverse."""
    levels = params.gamma_levels
    duration = params.step_length / params.planning_speed
    dt = duration / params.samples_per_step
    primitives = []
    for i, g0 in enumerate(levels):
        for j in (i - 1, i, i + 1):
            if not 0 <= j < len(levels):
                continue
            rate = (levels[j] - g0) / duration
            if abs(rate) > vehicle.max_articulation_rate + 1e-9:
                raise ControlError(f"gamma levels {levels} are too far apart for the "
                                   f"articulation-rate limit at step {params.step_length} m")
            for direction in (1, -1):
                pose: Planar = (0.0, 0.0, 0.0)
                gamma = g0
                samples, gammas = [], []
                for _ in range(params.samples_per_step):
                    pose, gamma = integrate(pose, gamma, direction * params.planning_speed,
                                            rate, dt, vehicle)
                    samples.append(pose)
                    gammas.append(gamma)
                cost = params.step_length * (1.0 if direction > 0 else params.reverse_penalty)
                cost += params.steer_penalty * abs(levels[j] - g0)
                primitives.append(Primitive(i, j, direction, np.array(samples),
                                            np.array(gammas), cost))
    return primitives


@dataclass
class _Node:
    pose: Planar
    level: int
    direction: int
    cost: float
    parent: _Node | None
    samples: np.ndarray | None
    gammas: np.ndarray | None


class HybridAStar:
    """Plans :class:`VehiclePath` s from a start configuration to a goal pose."""

    def __init__(self, checker: CollisionChecker, vehicle: VehicleParams,
                 params: PlannerParams | None = None):
        self.checker = checker
        self.vehicle = vehicle
        self.params = params or PlannerParams()
        self.primitives = build_primitives(self.params, vehicle)
        self._by_level: dict[int, list[Primitive]] = {}
        for primitive in self.primitives:
            self._by_level.setdefault(primitive.start_level, []).append(primitive)
        self._local_samples = {level: np.vstack([q.samples for q in items])
                               for level, items in self._by_level.items()}
        self._local_gammas = {level: np.concatenate([q.gammas for q in items])
                              for level, items in self._by_level.items()}

    # --- heuristic --------------------------------------------------------------------
    def _grid_distance(self, goal: Planar) -> tuple[np.ndarray, float, tuple[float, float]]:
        obstacles = self.checker.obstacles
        cell = self.params.xy_resolution
        stride = max(1, int(round(cell / obstacles.resolution)))
        free = obstacles.distance[::stride, ::stride] > self.vehicle.body_width / 2
        nx, ny = free.shape
        index = np.arange(nx * ny).reshape(nx, ny)
        rows, cols, weights = [], [], []
        for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
            a = index[max(0, -dx):nx - max(0, dx), max(0, -dy):ny - max(0, dy)]
            b = index[max(0, dx):nx - max(0, -dx) or None, max(0, dy):ny - max(0, -dy) or None]
            both = free.ravel()[a.ravel()] & free.ravel()[b.ravel()]
            rows += [a.ravel()[both], b.ravel()[both]]
            cols += [b.ravel()[both], a.ravel()[both]]
            weights += [np.full(int(both.sum()) * 2, math.hypot(dx, dy) * cell * stride
                                * obstacles.resolution / cell)]
        graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows),
                                                      np.concatenate(cols))),
                           shape=(nx * ny, nx * ny)).tocsr()
        step = stride * obstacles.resolution
        gi = int(np.clip((goal[0] - obstacles.origin[0]) / step, 0, nx - 1))
        gj = int(np.clip((goal[1] - obstacles.origin[1]) / step, 0, ny - 1))
        distances = dijkstra(graph, indices=index[gi, gj])
        return distances.reshape(nx, ny), step, obstacles.origin

    # --- search -----------------------------------------------------------------------
    def plan(self, start: Planar, start_gamma: float, goal: Planar) -> VehiclePath:
        """A collision-free path from ``start`` (rear axle, articulation ``start_gamma``) to
        ``goal`` (rear axle), ending within the goal tolerance.

        Raises :class:`ControlError` when the start or goal is in collision, or no path is
        found within ``max_expansions`` node expansions (unreachable goal)."""
        p = self.params
        if not self.checker.pose_free(start, start_gamma):
            raise ControlError(f"navigation start {tuple(round(v, 3) for v in start)} is in "
                               "collision with an obstacle; move the vehicle clear first")
        if not self.checker.pose_free(goal, 0.0):
            raise ControlError(f"navigation goal {tuple(round(v, 3) for v in goal)} is in "
                               "collision (obstacle, pallet or outside the area); choose a "
                               "free goal pose")
        grid, step, origin = self._grid_distance(goal)

        turning_radius = self._turning_radius()

        def heuristic(pose: Planar) -> float:
            i = int(np.clip((pose[0] - origin[0]) / step, 0, grid.shape[0] - 1))
            j = int(np.clip((pose[1] - origin[1]) / step, 0, grid.shape[1] - 1))
            turning = turning_radius * abs(wrap_angle(goal[2] - pose[2]))
            return p.heuristic_weight * max(math.hypot(goal[0] - pose[0], goal[1] - pose[1]),
                                            float(grid[i, j]), turning)

        if not np.isfinite(heuristic(start)):
            raise ControlError(f"navigation goal {tuple(round(v, 3) for v in goal)} is not "
                               "reachable: no free corridor leads there from the start")
        level = int(np.argmin([abs(g - start_gamma) for g in p.gamma_levels]))
        root = _Node(start, level, 0, 0.0, None, None, None)
        shot = self._shot(root, goal)
        if shot is not None:
            return self._assemble(root, shot)
        frontier: list[tuple[float, int, _Node]] = []
        counter = 0
        heapq.heappush(frontier, (heuristic(start), counter, root))
        closed: set[tuple[int, int, int, int]] = set()
        best_h = math.inf
        for _ in range(p.max_expansions):
            if not frontier:
                break
            _, _, node = heapq.heappop(frontier)
            key = self._key(node.pose, node.level)
            if key in closed:
                continue
            closed.add(key)
            h = heuristic(node.pose)
            if h < p.shot_radius and (h < best_h - 0.25 or len(closed) % 2 == 0):
                best_h = min(best_h, h)
                shot = self._shot(node, goal)
                if shot is not None:
                    return self._assemble(node, shot)
            for child in self._expand(node):
                if self._key(child.pose, child.level) in closed:
                    continue
                counter += 1
                heapq.heappush(frontier, (child.cost + heuristic(child.pose), counter, child))
        raise NoPathError(f"no collision-free path to goal {tuple(round(v, 3) for v in goal)} "
                           f"within {p.max_expansions} expansions; the goal is unreachable "
                           "for the articulated vehicle (blocked, or too tight to turn)")

    def _turning_radius(self) -> float:
        """Smallest rear-axle turning radius (m) at the largest articulation level."""
        gamma = max(abs(g) for g in self.params.gamma_levels)
        return (self.vehicle.l_rear * math.cos(gamma) + self.vehicle.l_front) / math.sin(gamma)

    def _key(self, pose: Planar, level: int) -> tuple[int, int, int, int]:
        p = self.params
        heading = int(round((pose[2] % (2 * math.pi)) / (2 * math.pi) * p.heading_bins))
        return (int(math.floor(pose[0] / p.xy_resolution)),
                int(math.floor(pose[1] / p.xy_resolution)), heading % p.heading_bins, level)

    def _expand(self, node: _Node) -> list[_Node]:
        primitives = self._by_level[node.level]
        local = self._local_samples[node.level]
        gammas = self._local_gammas[node.level]
        c, s = math.cos(node.pose[2]), math.sin(node.pose[2])
        world = np.column_stack((node.pose[0] + c * local[:, 0] - s * local[:, 1],
                                 node.pose[1] + s * local[:, 0] + c * local[:, 1],
                                 node.pose[2] + local[:, 2]))
        free = self.checker.free(world, gammas).reshape(len(primitives), -1).all(axis=1)
        count = self.params.samples_per_step
        children = []
        for k, primitive in enumerate(primitives):
            if not free[k]:
                continue
            cost = node.cost + primitive.cost
            if node.direction != 0 and primitive.direction != node.direction:
                cost += self.params.switch_penalty
            samples = world[k * count:(k + 1) * count]
            end = (float(samples[-1, 0]), float(samples[-1, 1]),
                   wrap_angle(float(samples[-1, 2])))
            children.append(_Node(end, primitive.end_level, primitive.direction, cost, node,
                                  samples, primitive.gammas))
        return children

    def _shot(self, node: _Node, goal: Planar) -> tuple[np.ndarray, np.ndarray, int] | None:
        """Roll the base controller from ``node`` onto the goal line (module docstring)."""
        p = self.params
        e_x, _, e_theta = body_frame_error(node.pose, goal)
        if abs(e_theta) > math.radians(60.0) or math.hypot(*(np.subtract(goal[:2],
                                                                         node.pose[:2]))) > 9.0:
            return None
        direction = -1 if e_x > 0 else 1
        pose, gamma = node.pose, p.gamma_levels[node.level]
        speed = 0.0
        dt = 0.1
        samples, gammas = [], []
        for _ in range(int(12.0 / (p.planning_speed * dt))):
            e_x, e_y, e_theta = body_frame_error(pose, goal)
            remaining = -e_x * direction
            if remaining <= 0.005:
                break
            v_ref = direction * min(p.planning_speed, max(remaining / dt, 0.05))
            v, rate = base_control(pose, gamma, speed, goal, v_ref, self.vehicle, p.gains)
            rate = float(np.clip(rate, -self.vehicle.max_articulation_rate,
                                 self.vehicle.max_articulation_rate))
            if abs(gamma + rate * dt) > self.vehicle.max_articulation:
                rate = 0.0
            speed = v
            pose, gamma = integrate(pose, gamma, v, rate, dt, self.vehicle)
            samples.append(pose)
            gammas.append(gamma)
        if not samples:
            return None
        e_x, e_y, e_theta = body_frame_error(pose, goal)
        if math.hypot(e_x, e_y) > p.goal_tolerance[0] or abs(e_theta) > p.goal_tolerance[1]:
            return None
        samples_array, gammas_array = np.array(samples), np.array(gammas)
        if not np.all(self.checker.free(samples_array, gammas_array)):
            return None
        return samples_array, gammas_array, direction

    def _assemble(self, node: _Node, shot: tuple[np.ndarray, np.ndarray, int]) -> VehiclePath:
        chain = []
        current: _Node | None = node
        while current is not None and current.samples is not None:
            chain.append(current)
            current = current.parent
        root = current if current is not None else node
        poses = [np.array([root.pose])]
        gammas = [np.array([self.params.gamma_levels[root.level]])]
        directions = []
        for item in reversed(chain):
            poses.append(item.samples)
            gammas.append(item.gammas)
            directions.append(np.full(len(item.samples), item.direction))
        poses.append(shot[0])
        gammas.append(shot[1])
        directions.append(np.full(len(shot[0]), shot[2]))
        directions_all = np.concatenate(directions)
        directions_all = np.concatenate(([directions_all[0]], directions_all))
        return VehiclePath(poses=np.vstack(poses), gammas=np.concatenate(gammas),
                           directions=directions_all)
