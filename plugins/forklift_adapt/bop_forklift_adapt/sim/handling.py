"""Pallet bodies: resting on a support, pushed by contacts, picked up and set down.

A pallet is either *resting* on a support (the ground at z = 0 or a truck bed) or
*carried* rigidly by the forks. Per physics step (:func:`update_pallets`):

1. a carried pallet follows the carriage; it is set down when its bottom reaches the
   support under its centre (ground, or a truck bed when the centre is over the bed);
2. a resting pallet is picked up when both tines are inside its two pockets, inserted at
   least ``min_insertion_fraction`` of its length, and their tops reach the deck's
   underside. Lifting with less insertion tips the pallet: a strong contact (half its
   weight on the tips) and the pallet is marked ``tipped``;
3. horizontal penetrations of tines, backrest or vehicle bodies into a resting pallet push
   it: static friction ``mu m g`` holds it until the contact spring (stiffness ``k``) exceeds
   it, then the pallet slides so that the remaining compression is ``mu m g / k``;
4. vertical penetrations (tines pressing on bottom boards or on a block's top), any
   penetration into a truck and tines below the ground are unyielding: force ``k x depth``.

Every contact force (N) goes to a :class:`ContactMonitor`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_forklift_adapt.sim.contact import (
    SolidBox,
    deepest_penetration,
    inverse_matrix,
    pallet_outline_points,
    pallet_solids,
    transform,
)
from bop_forklift_adapt.sim.planar import planar_of_matrix, se3_matrix
from bop_forklift_adapt.world import PalletGeometry, PalletSpec, TruckSpec

GRAVITY = 9.81


class ContactParams(BaseModel):
    """Contact model constants: stiffness (N/m), friction coefficient, pickup rule."""

    model_config = ConfigDict(frozen=True)
    stiffness: float = Field(default=2.0e5, gt=0)
    friction: float = Field(default=0.4, gt=0)
    min_insertion_fraction: float = Field(default=0.5, gt=0, le=1)
    reach: float = Field(default=4.5, gt=0, description="broad phase radius (m)")


@dataclass
class ContactEvent:
    """One contact between two bodies, merged over consecutive physics steps."""

    bodies: str
    start_time: float
    end_time: float
    peak_force: float


@dataclass
class ContactMonitor:
    """Collects contact forces (N) per body pair; :meth:`reset` starts a new evaluation."""

    record_threshold: float = 50.0
    events: list[ContactEvent] = field(default_factory=list)
    _open: dict[str, ContactEvent] = field(default_factory=dict)
    _touched: set[str] = field(default_factory=set)

    def reset(self) -> None:
        """Forget all contacts (start of a skill or an evaluation)."""
        self.events.clear()
        self._open.clear()
        self._touched.clear()

    def report(self, bodies: str, force: float, time: float) -> None:
        """A contact force ``force`` (N) between ``bodies`` at ``time`` (s)."""
        if force < self.record_threshold:
            return
        self._touched.add(bodies)
        event = self._open.get(bodies)
        if event is None:
            event = ContactEvent(bodies, time, time, force)
            self._open[bodies] = event
            self.events.append(event)
        event.end_time = time
        event.peak_force = max(event.peak_force, force)

    def end_step(self) -> None:
        """Close the events of body pairs that did not touch during the last step."""
        for bodies in list(self._open):
            if bodies not in self._touched:
                del self._open[bodies]
        self._touched.clear()

    @property
    def max_force(self) -> float:
        """Peak contact force (N) since the last reset (0 without contacts)."""
        return max((e.peak_force for e in self.events), default=0.0)


@dataclass
class PalletBody:
    """The mutable state of one pallet: ``pose`` ``T_W_P`` (4, 4) and how it is held."""

    id: str
    geometry: PalletGeometry
    mass_kg: float
    pose: np.ndarray
    support: str | None = "ground"
    held: np.ndarray | None = None  # T_C_P while carried
    tipped: bool = False
    push: np.ndarray = field(default_factory=lambda: np.zeros(2))
    solids: list[SolidBox] = field(default_factory=list)
    outline: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @classmethod
    def from_spec(cls, spec: PalletSpec, support_height: float) -> PalletBody:
        """A resting pallet from its scene record."""
        pose = se3_matrix(spec.pose.x, spec.pose.y, spec.pose.theta, support_height)
        return cls(id=spec.id, geometry=spec.geometry, mass_kg=spec.mass_kg, pose=pose,
                   support=spec.support, solids=pallet_solids(spec.geometry),
                   outline=pallet_outline_points(spec.geometry))

    @property
    def carried(self) -> bool:
        """Whether the forks hold it."""
        return self.held is not None

    def centre(self) -> np.ndarray:
        """World position (3,) of the pallet's footprint centre at its bottom."""
        return transform(self.pose, np.array([[self.geometry.length / 2, 0.0, 0.0]]))[0]

    def outer_box(self, name: str) -> SolidBox:
        """The pallet's bounding box as one solid (for bodies that hit it from outside)."""
        g = self.geometry
        return SolidBox(name, (0.0, -g.width / 2, 0.0), (g.length, g.width / 2, g.height))


def truck_solids(truck: TruckSpec) -> list[SolidBox]:
    """Bed slab, chassis (behind the open underrun) and cab, in the truck frame ``K``."""
    h, t = truck.bed_height, truck.bed_thickness
    half = truck.bed_width / 2
    return [SolidBox("bed", (0.0, -half, h - t), (truck.bed_length, half, h)),
            SolidBox("chassis", (truck.underrun_depth, -half + 0.2, 0.0),
                     (truck.bed_length, half - 0.2, h - t)),
            SolidBox("cab", (truck.bed_length, -half, 0.0),
                     (truck.bed_length + truck.cab_length, half, 3.0))]


def truck_matrix(truck: TruckSpec) -> np.ndarray:
    """``T_W_K`` (4, 4) of a truck."""
    return se3_matrix(truck.edge_pose.x, truck.edge_pose.y, truck.edge_pose.theta)


def support_height_at(point: np.ndarray, trucks: list[TruckSpec]) -> tuple[str, float]:
    """The support under a world point: ``(truck id, bed height)`` or ``("ground", 0)``."""
    for truck in trucks:
        local = transform(inverse_matrix(truck_matrix(truck)), point[None, :])[0]
        if 0.0 <= local[0] <= truck.bed_length and abs(local[1]) <= truck.bed_width / 2:
            return truck.id, truck.bed_height
    return "ground", 0.0


@dataclass
class MovingBodies:
    """World-frame sample points of the forklift's moving parts for one physics step."""

    carriage: np.ndarray  # T_W_C (4, 4)
    tines: np.ndarray  # (N, 3), first half right tine, second half left tine
    backrest: np.ndarray  # (M, 3)
    bodies: np.ndarray  # (K, 3) vehicle body perimeter points


def _push(pallet: PalletBody, points_p: np.ndarray, name: str, params: ContactParams,
          monitor: ContactMonitor, time: float, boxes: list[SolidBox]) -> None:
    """Resolve the deepest horizontal penetration of ``points_p`` (pallet frame) by sliding."""
    hit = deepest_penetration(points_p, boxes, axes=(True, True, False))
    if hit.depth <= 0.0:
        return
    static = params.friction * pallet.mass_kg * GRAVITY
    force = params.stiffness * hit.depth
    if force > static:
        slide = hit.depth - static / params.stiffness
        move = -pallet.pose[:3, :3] @ (hit.direction * slide)
        pallet.pose[:2, 3] += move[:2]
        pallet.push += move[:2]
        force = static
    monitor.report(f"{name}-{pallet.id}", force, time)


def _try_pickup(pallet: PalletBody, tines_p: np.ndarray, carriage: np.ndarray,
                params: ContactParams, monitor: ContactMonitor, time: float) -> None:
    g = pallet.geometry
    half_count = len(tines_p) // 2
    in_footprint = (tines_p[:, 0] > 0.0) & (tines_p[:, 0] < g.length) & \
        (np.abs(tines_p[:, 1]) < g.width / 2)
    if not in_footprint.any():
        return
    top = float(tines_p[in_footprint, 2].max())
    if top < g.pocket_top:
        return
    pockets = g.pocket_centres_y
    half_pocket = g.pocket_width / 2
    sides_ok = []
    for side, pocket_y in zip((slice(0, half_count), slice(half_count, None)), pockets,
                              strict=True):
        pts = tines_p[side][in_footprint[side]]
        sides_ok.append(len(pts) > 0 and bool(np.all(np.abs(pts[:, 1] - pocket_y)
                                                     <= half_pocket + 1e-9)))
    insertion = float(tines_p[in_footprint, 0].max())
    if all(sides_ok) and insertion >= params.min_insertion_fraction * g.length:
        lifted = pallet.pose.copy()
        lifted[:3, 3] += pallet.pose[:3, 2] * (top - g.pocket_top)
        pallet.held = inverse_matrix(carriage) @ lifted
        pallet.pose = lifted
        pallet.support = None
        return
    # Lifting on the tips (or on one tine) only: the pallet tips over the fork tips.
    pallet.tipped = True
    monitor.report(f"tines-{pallet.id}-tipping", pallet.mass_kg * GRAVITY / 2, time)


def _set_down_if_supported(pallet: PalletBody, trucks: list[TruckSpec]) -> None:
    support, height = support_height_at(pallet.centre(), trucks)
    if pallet.pose[2, 3] > height + 1e-4:
        return
    x, y, theta = planar_of_matrix(pallet.pose)
    pallet.pose = se3_matrix(x, y, theta, height)
    pallet.held = None
    pallet.support = support
    pallet.push = np.zeros(2)


def update_pallets(pallets: list[PalletBody], moving: MovingBodies, trucks: list[TruckSpec],
                   params: ContactParams, monitor: ContactMonitor, time: float) -> None:
    """One physics step of pallet handling and contacts (see the module docstring)."""
    carriage_origin = moving.carriage[:3, 3]
    for pallet in pallets:
        if pallet.carried:
            pallet.pose = moving.carriage @ pallet.held
            _set_down_if_supported(pallet, trucks)
    for pallet in pallets:
        if pallet.carried:
            continue
        near = np.linalg.norm(pallet.centre()[:2] - carriage_origin[:2]) < params.reach
        to_pallet = inverse_matrix(pallet.pose)
        if near:
            tines_p = transform(to_pallet, moving.tines)
            _try_pickup(pallet, tines_p, moving.carriage, params, monitor, time)
            if pallet.carried:
                continue
            to_pallet = inverse_matrix(pallet.pose)
            _push(pallet, tines_p, "tines", params, monitor, time, pallet.solids)
            backrest_p = transform(to_pallet, moving.backrest)
            _push(pallet, backrest_p, "backrest", params, monitor, time,
                  [pallet.outer_box("pallet")])
            vertical = deepest_penetration(tines_p, [b for b in pallet.solids
                                                     if not b.name.startswith("deck")],
                                           axes=(False, False, True))
            monitor.report(f"tines-{pallet.id}-vertical",
                           params.stiffness * vertical.depth, time)
        if np.linalg.norm(pallet.centre()[:2] - moving.bodies[:, :2].mean(axis=0)) < 6.0:
            bodies_p = transform(inverse_matrix(pallet.pose), moving.bodies)
            _push(pallet, bodies_p, "vehicle", params, monitor, time,
                  [pallet.outer_box("pallet")])
    carried = [p for p in pallets if p.carried]
    for truck in trucks:
        centre = truck_matrix(truck) @ np.array([truck.bed_length / 2, 0.0, 0.0, 1.0])
        radius = math.hypot(truck.bed_length + truck.cab_length, truck.bed_width) / 2 + 6.0
        if np.linalg.norm(centre[:2] - carriage_origin[:2]) > radius:
            continue
        to_truck = inverse_matrix(truck_matrix(truck))
        solids = truck_solids(truck)
        for name, points in (("tines", moving.tines), ("backrest", moving.backrest),
                             ("vehicle", moving.bodies)):
            hit = deepest_penetration(transform(to_truck, points), solids)
            monitor.report(f"{name}-{truck.id}", params.stiffness * hit.depth, time)
        for pallet in carried:
            outline = transform(to_truck @ pallet.pose, pallet.outline)
            hit = deepest_penetration(outline, solids)
            monitor.report(f"{pallet.id}-{truck.id}", params.stiffness * hit.depth, time)
    for pallet in carried:
        for other in pallets:
            if other.carried or other is pallet:
                continue
            if np.linalg.norm(other.centre()[:2] - pallet.centre()[:2]) > 2.0:
                continue
            points = transform(inverse_matrix(other.pose) @ pallet.pose, pallet.outline)
            _push(other, points, pallet.id, params, monitor, time, [other.outer_box("pallet")])
    ground_depth = max(0.0, -float(moving.tines[:, 2].min()))
    monitor.report("tines-ground", params.stiffness * ground_depth, time)
    monitor.end_step()


def heading_of(pose: np.ndarray) -> float:
    """Yaw (rad) of a homogeneous pose's x axis."""
    return math.atan2(pose[1, 0], pose[0, 0])
