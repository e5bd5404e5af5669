"""Collision checking for navigation: an obstacle distance field and a circle footprint.

The scene's static obstacles (truck bed and cab, rectangles, pallets not being handled,
the drivable area's boundary) are rasterised at ``resolution`` metres per cell; a
Euclidean distance transform gives, per cell, the distance (m) to the nearest obstacle.
The vehicle is covered by circles (three on each body, two on the forks and a carried
pallet), each placed in its body's frame; a pose is free when every circle's centre is
further from obstacles than its radius plus ``margin``.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict
from scipy.ndimage import distance_transform_edt

from bop_forklift_adapt.sim.planar import Planar, compose
from bop_forklift_adapt.sim.vehicle import VehicleParams
from bop_forklift_adapt.world import SceneSpec


class FootprintCircles(BaseModel):
    """Circles ``(x, y, r)`` (m) covering the rear body + forks (frame ``V``) and the front
    body (front-axle frame, x toward the joint)."""

    model_config = ConfigDict(frozen=True)
    rear: tuple[tuple[float, float, float], ...]
    front: tuple[tuple[float, float, float], ...]

    @classmethod
    def for_vehicle(cls, params: VehicleParams, fork_reach: float = 1.8) -> FootprintCircles:
        """Circles for the vehicle bodies and forks reaching ``fork_reach`` m ahead of the
        rear axle (1.8 m covers the tines and a carried EUR pallet)."""
        half_width = params.body_width / 2
        rear_start, rear_end = -params.l_rear, params.rear_body_front
        step = (rear_end - rear_start) / 3
        radius = math.hypot(step / 2, half_width)
        rear = [(rear_start + step * (k + 0.5), 0.0, radius) for k in range(3)]
        fork_start = params.rear_body_front
        fork_step = (fork_reach - fork_start) / 2
        fork_radius = math.hypot(fork_step / 2, 0.42)
        rear += [(fork_start + fork_step * (k + 0.5), 0.0, fork_radius) for k in range(2)]
        front_start = -params.front_body_overhang
        front_step = (params.l_front + params.front_body_overhang) / 3
        front = [(front_start + front_step * (k + 0.5), 0.0, radius) for k in range(3)]
        return cls(rear=tuple(rear), front=tuple(front))


class ObstacleMap:
    """Distance field (m) to the nearest obstacle over the scene's bounds."""

    def __init__(self, scene: SceneSpec, resolution: float = 0.1,
                 ignore: tuple[str, ...] = (), include_pallets: bool = True):
        self.resolution = resolution
        self.origin = (scene.bounds[0], scene.bounds[1])
        width = int(math.ceil((scene.bounds[2] - scene.bounds[0]) / resolution))
        height = int(math.ceil((scene.bounds[3] - scene.bounds[1]) / resolution))
        occupied = np.zeros((width, height), dtype=bool)
        occupied[0, :] = occupied[-1, :] = occupied[:, 0] = occupied[:, -1] = True
        xs = self.origin[0] + (np.arange(width) + 0.5) * resolution
        ys = self.origin[1] + (np.arange(height) + 0.5) * resolution
        self._gx, self._gy = np.meshgrid(xs, ys, indexing="ij")
        rectangles: list[tuple[Planar, float, float]] = []
        for truck in scene.trucks:
            if truck.id in ignore:
                continue
            total = truck.bed_length + truck.cab_length
            rectangles.append((compose(truck.edge_pose.tuple, (total / 2, 0.0, 0.0)), total,
                               truck.bed_width))
        for obstacle in scene.obstacles:
            if obstacle.id not in ignore:
                rectangles.append((obstacle.pose.tuple, obstacle.length, obstacle.width))
        if include_pallets:
            for pallet in scene.pallets:
                if pallet.id in ignore or pallet.support != "ground":
                    continue
                g = pallet.geometry
                rectangles.append((compose(pallet.pose.tuple, (g.length / 2, 0.0, 0.0)),
                                   g.length, g.width))
        for centre, length, width in rectangles:
            occupied |= self._inside(centre, length, width)
        self.occupied = occupied
        self.distance = distance_transform_edt(~occupied) * resolution

    def _inside(self, centre: Planar, length: float, width: float) -> np.ndarray:
        dx, dy = self._gx - centre[0], self._gy - centre[1]
        c, s = math.cos(centre[2]), math.sin(centre[2])
        return (np.abs(c * dx + s * dy) <= length / 2) & (np.abs(-s * dx + c * dy) <= width / 2)

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) to the nearest obstacle at world points (N, 2); 0 outside the map."""
        ij = np.floor((points - np.asarray(self.origin)) / self.resolution).astype(int)
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < self.distance.shape[0]) & \
            (ij[:, 1] >= 0) & (ij[:, 1] < self.distance.shape[1])
        result = np.zeros(len(points))
        result[inside] = self.distance[ij[inside, 0], ij[inside, 1]]
        return result


class CollisionChecker:
    """Whether vehicle configurations ``(x, y, theta, gamma)`` are free of obstacles."""

    def __init__(self, obstacles: ObstacleMap, vehicle: VehicleParams,
                 circles: FootprintCircles | None = None, margin: float = 0.15):
        self.obstacles = obstacles
        self.vehicle = vehicle
        self.circles = circles or FootprintCircles.for_vehicle(vehicle)
        self.margin = margin
        self._rear = np.array(self.circles.rear)
        self._front = np.array(self.circles.front)

    def free(self, poses: np.ndarray, gammas: np.ndarray) -> np.ndarray:
        """Per configuration (poses (N, 3) rear axle, gammas (N,)): True when free."""
        poses = np.atleast_2d(poses)
        gammas = np.atleast_1d(gammas)
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        rear_x = poses[:, 0:1] + c[:, None] * self._rear[None, :, 0]
        rear_y = poses[:, 1:2] + s[:, None] * self._rear[None, :, 0]
        joint_x = poses[:, 0] - c * self.vehicle.l_rear
        joint_y = poses[:, 1] - s * self.vehicle.l_rear
        theta_f = poses[:, 2] - gammas
        cf, sf = np.cos(theta_f), np.sin(theta_f)
        axle_x = joint_x - cf * self.vehicle.l_front
        axle_y = joint_y - sf * self.vehicle.l_front
        front_x = axle_x[:, None] + cf[:, None] * self._front[None, :, 0]
        front_y = axle_y[:, None] + sf[:, None] * self._front[None, :, 0]
        xs = np.concatenate((rear_x, front_x), axis=1)
        ys = np.concatenate((rear_y, front_y), axis=1)
        radii = np.concatenate((self._rear[:, 2], self._front[:, 2]))
        clearance = self.obstacles.clearance(np.column_stack((xs.ravel(), ys.ravel())))
        return np.all(clearance.reshape(xs.shape) > radii[None, :] + self.margin, axis=1)

    def pose_free(self, pose: Planar, gamma: float) -> bool:
        """One configuration."""
        return bool(self.free(np.array([pose]), np.array([gamma]))[0])
