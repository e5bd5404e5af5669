"""A spinning multi-beam LiDAR on the forklift: point clouds of the truck and its surroundings.

The sensor frame ``L`` sits at ``(mount_x, 0, mount_height)`` in the vehicle frame ``V``
with V's axes (x forward, y left, z up). Beams: ``channels`` elevation angles spread evenly
over ``[min_elevation, max_elevation]`` and azimuths every ``azimuth_step`` over
``[-azimuth_span / 2, azimuth_span / 2]`` around +x. Each ray returns its first hit on the
ground plane, a truck part (bed slab, chassis, cab) or a pallet's outer box within
``max_range``, with Gaussian range noise ``range_std``. Points come back in ``L``
(N, 3 metres); :meth:`TruckLidar.sensor_matrix` gives ``T_W_L`` for ground truth.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict

from bop_forklift_adapt.sim.contact import SolidBox, inverse_matrix, transform
from bop_forklift_adapt.sim.planar import Planar, se3_matrix


class LidarParams(BaseModel):
    """Mounting (m), beam pattern (rad) and noise (m)."""

    model_config = ConfigDict(frozen=True)
    mount_x: float = 0.2
    mount_height: float = 2.5
    channels: int = 32
    min_elevation: float = math.radians(-25.0)
    max_elevation: float = math.radians(10.0)
    azimuth_step: float = math.radians(0.4)
    azimuth_span: float = math.radians(180.0)
    max_range: float = 40.0
    range_std: float = 0.01


def ray_box_distances(origin: np.ndarray, directions: np.ndarray, box: SolidBox) -> np.ndarray:
    """Distance (m) along each unit ray (N, 3) from ``origin`` (3,) to an axis-aligned box;
    ``inf`` for rays that miss it (slab method, in the box's frame)."""
    low, high = np.asarray(box.low), np.asarray(box.high)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / directions
        t0 = (low - origin) * inv
        t1 = (high - origin) * inv
    t_near = np.nanmax(np.minimum(t0, t1), axis=1)
    t_far = np.nanmin(np.maximum(t0, t1), axis=1)
    hit = (t_far >= np.maximum(t_near, 0.0)) & (t_near > 0.0)
    return np.where(hit, t_near, np.inf)


class TruckLidar:
    """Ray-cast point clouds of the truck, pallets and the ground."""

    def __init__(self, params: LidarParams | None = None):
        self.params = params or LidarParams()
        p = self.params
        elevations = np.linspace(p.min_elevation, p.max_elevation, p.channels)
        count = int(round(p.azimuth_span / p.azimuth_step)) + 1
        azimuths = np.linspace(-p.azimuth_span / 2, p.azimuth_span / 2, count)
        el, az = np.meshgrid(elevations, azimuths, indexing="ij")
        self.directions = np.column_stack((np.cos(el).ravel() * np.cos(az).ravel(),
                                           np.cos(el).ravel() * np.sin(az).ravel(),
                                           np.sin(el).ravel()))

    def sensor_matrix(self, vehicle_pose: Planar) -> np.ndarray:
        """``T_W_L`` (4, 4)."""
        c, s = math.cos(vehicle_pose[2]), math.sin(vehicle_pose[2])
        p = self.params
        return se3_matrix(vehicle_pose[0] + c * p.mount_x, vehicle_pose[1] + s * p.mount_x,
                          vehicle_pose[2], p.mount_height)

    def scan(self, vehicle_pose: Planar, solids: list[tuple[np.ndarray, list[SolidBox]]],
             rng: np.random.Generator) -> np.ndarray:
        """Points (N, 3) in ``L`` hit by the beams. ``solids``: ``(T_W_body, boxes)`` pairs."""
        t_w_l = self.sensor_matrix(vehicle_pose)
        dirs_w = self.directions @ t_w_l[:3, :3].T
        origin_w = t_w_l[:3, 3]
        with np.errstate(divide="ignore"):
            best = np.where(dirs_w[:, 2] < 0.0, -origin_w[2] / dirs_w[:, 2], np.inf)
        for body, boxes in solids:
            to_body = inverse_matrix(body)
            origin_b = transform(to_body, origin_w[None, :])[0]
            dirs_b = dirs_w @ to_body[:3, :3].T
            for box in boxes:
                best = np.minimum(best, ray_box_distances(origin_b, dirs_b, box))
        keep = best <= self.params.max_range
        ranges = best[keep] + rng.normal(0.0, self.params.range_std, int(keep.sum()))
        return self.directions[keep] * ranges[:, None]
