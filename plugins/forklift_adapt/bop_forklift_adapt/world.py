"""The forklift's world: EUR pallets, ground storage locations, a truck bed, obstacles.

Frames (all right-handed, metres and radians):

- world ``W``: x forward/east, y left/north, z up; the ground is the plane z = 0.
- pallet ``P``: origin at the centre of the *entry face* (the 0.8 m face the forks enter),
  at the pallet's bottom; x points into the pallet along its 1.2 m length, y to the left,
  z up. A pallet standing on the ground has z = 0 and is level.
- storage location: its ``pose`` is the pallet frame ``P`` of a pallet stored exactly in
  the location (the entry face on the aisle side), so the deposit error of a pallet is its
  pose relative to the location's pose.
- truck ``K``: origin on the ground below the centre of the loading edge, x pointing into
  the bed (away from a forklift that unloads onto it), y along the edge, z up; the bed top
  is at z = ``bed_height``. Slot targets are pallet frames ``P`` standing on the bed.

Scene records are frozen pydantic models so that a scene can be written to and read from
JSON; the simulator keeps its mutable state (pallet poses as they move) separately.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from bop_core.errors import PlatformError
from bop_forklift_adapt.sim.planar import Planar, compose


class PlanarPose(BaseModel):
    """A pose on the ground plane: position ``(x, y)`` in metres, heading ``theta`` (rad)."""

    model_config = ConfigDict(frozen=True)
    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0

    @property
    def tuple(self) -> Planar:
        """``(x, y, theta)`` as plain floats."""
        return (self.x, self.y, self.theta)

    @classmethod
    def of(cls, pose: Planar) -> PlanarPose:
        """A record from an ``(x, y, theta)`` tuple."""
        return cls(x=float(pose[0]), y=float(pose[1]), theta=float(pose[2]))


class PalletGeometry(BaseModel):
    """A EUR pallet (EN 13698-1) entered from its 0.8 m side, in the pallet frame ``P``.

    Along y the entry face is: outer block 0.1 m, pocket 0.2275 m, centre block 0.145 m,
    pocket 0.2275 m, outer block 0.1 m. Vertically: bottom boards 0.022 m, pocket
    (block height) 0.100 m, top deck 0.022 m; 0.144 m in all.
    """

    model_config = ConfigDict(frozen=True)
    length: float = 1.2
    width: float = 0.8
    height: float = 0.144
    outer_block_width: float = 0.1
    centre_block_width: float = 0.145
    bottom_board_thickness: float = 0.022
    deck_thickness: float = 0.022

    @property
    def pocket_width(self) -> float:
        """Width (m) of each fork pocket."""
        return (self.width - 2 * self.outer_block_width - self.centre_block_width) / 2

    @property
    def pocket_centres_y(self) -> tuple[float, float]:
        """Lateral centres (m, pallet frame) of the right and left pocket."""
        offset = self.centre_block_width / 2 + self.pocket_width / 2
        return (-offset, offset)

    @property
    def pocket_bottom(self) -> float:
        """Height (m) of a pocket's floor above the pallet's bottom."""
        return self.bottom_board_thickness

    @property
    def pocket_top(self) -> float:
        """Height (m) of the deck's underside above the pallet's bottom."""
        return self.height - self.deck_thickness

    def entry_height(self, tine_thickness: float) -> float:
        """Fork height (tine underside, m above the pallet bottom) centring tines in a pocket."""
        return self.pocket_bottom + (self.pocket_top - self.pocket_bottom - tine_thickness) / 2

    def solid_boxes(self) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
        """The pallet's solid parts as axis-aligned boxes ``(min xyz, max xyz)`` in ``P``.

        Three block rows (stringers) run the full length; the bottom boards and the deck
        close the pockets below and above.
        """
        half = self.width / 2
        inner = self.centre_block_width / 2
        rows = [(-half, -half + self.outer_block_width), (-inner, inner),
                (half - self.outer_block_width, half)]
        boxes = [((0.0, y0, 0.0), (self.length, y1, self.height)) for y0, y1 in rows]
        boxes.append(((0.0, -half, 0.0), (self.length, half, self.bottom_board_thickness)))
        boxes.append(((0.0, -half, self.pocket_top), (self.length, half, self.height)))
        return boxes


EUR_PALLET = PalletGeometry()


class PalletSpec(BaseModel):
    """A pallet at the start of an episode: ``pose`` of its frame ``P`` on its support.

    ``support`` is ``"ground"`` (z = 0) or the id of the truck it stands on (z = bed
    height). ``load_kg`` is the goods on it (the empty EUR pallet weighs 25 kg).
    """

    model_config = ConfigDict(frozen=True)
    id: str = Field(min_length=1)
    pose: PlanarPose
    support: str = "ground"
    load_kg: float = Field(default=300.0, ge=0.0)
    geometry: PalletGeometry = EUR_PALLET

    @property
    def mass_kg(self) -> float:
        """Pallet plus load (kg)."""
        return 25.0 + self.load_kg


class StorageLocation(BaseModel):
    """A ground storage bay; ``pose`` is the pallet frame of a pallet stored in it."""

    model_config = ConfigDict(frozen=True)
    id: str = Field(min_length=1)
    pose: PlanarPose
    kind: Literal["ground"] = "ground"


class TruckSpec(BaseModel):
    """A truck with a flat bed: ``edge_pose`` is the truck frame ``K`` on the ground plane.

    The bed is ``bed_length`` deep (along K's x) and ``bed_width`` wide, its top at
    ``bed_height`` (m); the bed slab is ``bed_thickness`` thick and the space under the
    first ``underrun_depth`` metres of the bed is open (the forklift's mast can never go
    there, but its forks and a carried pallet pass above). ``slot_offsets_y`` are the
    lateral positions of the slots in K; ``slot_inset`` how far behind the loading edge a
    slotted pallet's entry face stands.
    """

    model_config = ConfigDict(frozen=True)
    id: str = "truck"
    edge_pose: PlanarPose
    bed_height: float = Field(default=1.7, gt=0.5, lt=2.2)
    bed_length: float = 6.0
    bed_width: float = 2.45
    bed_thickness: float = 0.3
    underrun_depth: float = 0.8
    cab_length: float = 2.0
    slot_offsets_y: tuple[float, ...] = (-0.6, 0.6)
    slot_inset: float = 0.15

    def slot_pose(self, index: int) -> PlanarPose:
        """Pallet frame (world, on the bed top) of slot ``index``."""
        if not 0 <= index < len(self.slot_offsets_y):
            raise PlatformError(f"truck {self.id!r} has slots 0..{len(self.slot_offsets_y) - 1};"
                                f" got slot {index}")
        local = (self.slot_inset, self.slot_offsets_y[index], 0.0)
        return PlanarPose.of(compose(self.edge_pose.tuple, local))

    def slot_ids(self) -> list[str]:
        """Names of the slots, ``<truck id>_slot<k>``."""
        return [f"{self.id}_slot{k}" for k in range(len(self.slot_offsets_y))]


class RectangleObstacle(BaseModel):
    """A static obstacle: a rectangle ``length`` x ``width`` (m) centred at ``pose``,
    ``height`` m tall, standing on the ground."""

    model_config = ConfigDict(frozen=True)
    id: str = Field(min_length=1)
    pose: PlanarPose
    length: float = Field(gt=0)
    width: float = Field(gt=0)
    height: float = Field(default=2.0, gt=0)


class SceneSpec(BaseModel):
    """Everything static or initial about one episode's world.

    ``bounds`` is the drivable area ``(x_min, y_min, x_max, y_max)`` in metres.
    """

    model_config = ConfigDict(frozen=True)
    bounds: tuple[float, float, float, float] = (-4.0, -10.0, 26.0, 10.0)
    pallets: tuple[PalletSpec, ...] = ()
    locations: tuple[StorageLocation, ...] = ()
    trucks: tuple[TruckSpec, ...] = ()
    obstacles: tuple[RectangleObstacle, ...] = ()

    @model_validator(mode="after")
    def _unique_ids(self) -> SceneSpec:
        ids = [p.id for p in self.pallets] + [loc.id for loc in self.locations] + \
            [t.id for t in self.trucks] + [o.id for o in self.obstacles]
        duplicates = sorted({i for i in ids if ids.count(i) > 1})
        if duplicates:
            raise PlatformError(f"scene ids must be unique; repeated: {duplicates}")
        truck_ids = {t.id for t in self.trucks}
        for pallet in self.pallets:
            if pallet.support != "ground" and pallet.support not in truck_ids:
                raise PlatformError(f"pallet {pallet.id!r}: support {pallet.support!r} is "
                                    f"neither 'ground' nor a truck id {sorted(truck_ids)}")
        x0, y0, x1, y1 = self.bounds
        if not (x1 > x0 and y1 > y0):
            raise PlatformError(f"scene bounds {self.bounds} must be (x_min, y_min, x_max, "
                                "y_max) with max > min")
        return self

    def pallet(self, pallet_id: str) -> PalletSpec:
        """The pallet named ``pallet_id``; :class:`PlatformError` lists the known ids."""
        for pallet in self.pallets:
            if pallet.id == pallet_id:
                return pallet
        raise PlatformError(f"unknown pallet {pallet_id!r}; the scene has "
                            f"{[p.id for p in self.pallets]}")

    def truck(self, truck_id: str) -> TruckSpec:
        """The truck named ``truck_id``."""
        for truck in self.trucks:
            if truck.id == truck_id:
                return truck
        raise PlatformError(f"unknown truck {truck_id!r}; the scene has "
                            f"{[t.id for t in self.trucks]}")

    def target_pose(self, target_id: str) -> tuple[PlanarPose, float]:
        """Pallet frame and support height (m) of a storage location or a truck slot id."""
        for location in self.locations:
            if location.id == target_id:
                return location.pose, 0.0
        for truck in self.trucks:
            if target_id in truck.slot_ids():
                return truck.slot_pose(truck.slot_ids().index(target_id)), truck.bed_height
        known = [loc.id for loc in self.locations] + [s for t in self.trucks for s in t.slot_ids()]
        raise PlatformError(f"unknown drop-off target {target_id!r}; known: {known}")


def default_scene(with_truck: bool = True) -> SceneSpec:
    """The paper's yard (sections 5.2.1-5.2.3): two pallets, two ground drop-off zones
    and, optionally, a truck whose bed edge faces the yard.

    Pallets and locations face +x (entry faces toward -x, where the forklift comes from).
    """
    pallets = (PalletSpec(id="pallet_a", pose=PlanarPose(x=10.0, y=3.0, theta=0.0)),
               PalletSpec(id="pallet_b", pose=PlanarPose(x=10.0, y=-3.0, theta=0.0)))
    locations = (StorageLocation(id="zone_1", pose=PlanarPose(x=18.0, y=6.0, theta=0.0)),
                 StorageLocation(id="zone_2", pose=PlanarPose(x=18.0, y=-6.0, theta=0.0)))
    trucks = (TruckSpec(id="truck", edge_pose=PlanarPose(x=19.0, y=0.0, theta=0.0)),) \
        if with_truck else ()
    return SceneSpec(pallets=pallets, locations=locations, trucks=trucks)


def approach_pose(pallet_pose: PlanarPose, standoff: float) -> Planar:
    """The fork-tip pose ``standoff`` metres in front of an entry face, facing into it."""
    return compose(pallet_pose.tuple, (-standoff, 0.0, 0.0))


def heading_difference(a: float, b: float) -> float:
    """``a - b`` in radians wrapped to ``(-pi, pi]``."""
    return math.atan2(math.sin(a - b), math.cos(a - b))
