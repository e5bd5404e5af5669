"""Contact geometry: sampled body surfaces against solid boxes, with penetration depths.

Moving bodies (tines, fork backrest, vehicle bodies, a carried pallet) are represented by
points sampled on their surfaces; static or pushable bodies (pallet parts, truck parts) by
axis-aligned boxes in their own frame. A point inside a box penetrates it by the distance
to the nearest face through which it may leave (each box says which of its six faces are
exits: a tine under a pallet deck can only leave downward or along x, never sideways into
a block). The contact force proxy is ``stiffness x depth``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bop_forklift_adapt.sim.actuators import ForkParams, tine_boxes
from bop_forklift_adapt.world import PalletGeometry

#: Exit directions of a box's faces, in the order -x, +x, -y, +y, -z, +z.
FACE_DIRECTIONS = np.array([[-1.0, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1],
                            [0, 0, 1]])
ALL_FACES = (True,) * 6


@dataclass(frozen=True)
class SolidBox:
    """An axis-aligned box ``[low, high]`` (m) in its body's frame, with allowed exits."""

    name: str
    low: tuple[float, float, float]
    high: tuple[float, float, float]
    exits: tuple[bool, bool, bool, bool, bool, bool] = ALL_FACES


@dataclass(frozen=True)
class Penetration:
    """The deepest penetration of a point set into a box set (body frame of the boxes).

    ``depth`` in metres (0 when nothing touches), ``direction`` the unit exit direction
    the point would have to move along, ``box`` the box's name and ``point_index`` which
    sample point it was (-1 when none).
    """

    depth: float
    direction: np.ndarray
    box: str
    point_index: int


NO_PENETRATION = Penetration(0.0, np.zeros(3), "", -1)


def deepest_penetration(points: np.ndarray, boxes: list[SolidBox],
                        axes: tuple[bool, bool, bool] = (True, True, True)) -> Penetration:
    """The point of ``points`` (N, 3) that penetrates deepest into any of ``boxes``.

    Each point leaves through its nearest allowed face; ``axes`` then keeps only the
    points whose exit is along the x, y and/or z axis (e.g. horizontal contacts only).
    Faces a box does not allow as exits are never used.
    """
    best = NO_PENETRATION
    if len(points) == 0 or not boxes:
        return best
    union_low = np.min([box.low for box in boxes], axis=0)
    union_high = np.max([box.high for box in boxes], axis=0)
    candidates = np.flatnonzero(np.all((points > union_low) & (points < union_high), axis=1))
    if len(candidates) == 0:
        return best
    points = points[candidates]
    for box in boxes:
        low, high = np.asarray(box.low), np.asarray(box.high)
        inside = np.all((points > low) & (points < high), axis=1)
        if not inside.any():
            continue
        pts = points[inside]
        depths = np.column_stack((pts[:, 0] - low[0], high[0] - pts[:, 0], pts[:, 1] - low[1],
                                  high[1] - pts[:, 1], pts[:, 2] - low[2], high[2] - pts[:, 2]))
        allowed = np.array(box.exits)
        depths[:, ~allowed] = np.inf
        face = np.argmin(depths, axis=1)
        depth = depths[np.arange(len(pts)), face]
        depth = np.where(np.repeat(np.array(axes), 2)[face], depth, 0.0)
        k = int(np.argmax(depth))
        if depth[k] > best.depth:
            best = Penetration(float(depth[k]), FACE_DIRECTIONS[face[k]].copy(), box.name,
                               int(candidates[np.flatnonzero(inside)[k]]))
    return best


def pallet_solids(geometry: PalletGeometry) -> list[SolidBox]:
    """A pallet's solid parts as non-overlapping boxes in the pallet frame ``P``.

    Block rows run the full length and height; over and under each pocket lie a deck and
    a bottom-board piece. A point in a deck piece may only leave downward (the fork is
    under the deck: the lifting contact) or along x; in a bottom-board piece only upward
    or along x.
    """
    g = geometry
    half, inner = g.width / 2, g.centre_block_width / 2
    rows = [("block_right", -half, -half + g.outer_block_width), ("block_centre", -inner, inner),
            ("block_left", half - g.outer_block_width, half)]
    boxes = [SolidBox(name, (0.0, y0, 0.0), (g.length, y1, g.height)) for name, y0, y1 in rows]
    pockets = [("right", -half + g.outer_block_width, -inner), ("left", inner,
                                                                half - g.outer_block_width)]
    for side, y0, y1 in pockets:
        boxes.append(SolidBox(f"deck_{side}", (0.0, y0, g.pocket_top), (g.length, y1, g.height),
                              (True, True, False, False, True, False)))
        boxes.append(SolidBox(f"bottom_{side}", (0.0, y0, 0.0), (g.length, y1, g.pocket_bottom),
                              (True, True, False, False, False, True)))
    return boxes


def pallet_outline_points(geometry: PalletGeometry, spacing: float = 0.1) -> np.ndarray:
    """Points (N, 3) on the pallet's outer box surface (frame ``P``), for a carried pallet."""
    g = geometry
    xs = np.linspace(0.0, g.length, max(2, int(round(g.length / spacing)) + 1))
    ys = np.linspace(-g.width / 2, g.width / 2, max(2, int(round(g.width / spacing)) + 1))
    zs = (0.0, g.height / 2, g.height)
    points = [(x, y, z) for x in xs for y in (ys[0], ys[-1]) for z in zs]
    points += [(x, y, z) for x in (xs[0], xs[-1]) for y in ys[1:-1] for z in zs]
    points += [(x, y, 0.0) for x in xs[1:-1] for y in ys[1:-1]]
    return np.array(points, dtype=float)


def tine_surface_points(params: ForkParams, spacing: float = 0.04) -> np.ndarray:
    """Points (N, 3) on both tines' surfaces in the carriage frame ``C``.

    Twelve lines along each tine (three across, at four heights: 1 mm inside the lower
    and upper faces and at the thirds) plus a 3 x 4 grid on each tip face.
    """
    points = []
    xs = np.linspace(0.0, params.tine_length, int(round(params.tine_length / spacing)) + 1)
    for low, high in tine_boxes(params):
        y0, y1, z0, z1 = low[1], high[1], low[2], high[2]
        ys = (y0, (y0 + y1) / 2, y1)
        zs = (z0 + 1e-3, z0 + (z1 - z0) / 3, z0 + 2 * (z1 - z0) / 3, z1 - 1e-3)
        for y in ys:
            for z in zs:
                points.extend((x, y, z) for x in xs)
        points.extend((params.tine_length, y, z) for y in ys for z in zs)
    return np.array(points, dtype=float)


def backrest_points(params: ForkParams, spacing: float = 0.1) -> np.ndarray:
    """Points (N, 3) on the fork backrest's front face (x = 0 in ``C``)."""
    ys = np.linspace(-params.backrest_width / 2, params.backrest_width / 2,
                     int(round(params.backrest_width / spacing)) + 1)
    zs = np.linspace(0.0, params.backrest_height, int(round(params.backrest_height / spacing)) + 1)
    return np.array([(0.0, y, z) for y in ys for z in zs], dtype=float)


def rectangle_perimeter_points(length: float, width: float, heights: tuple[float, ...],
                               spacing: float = 0.1) -> np.ndarray:
    """Points (N, 3) on the side walls of a box centred at the origin (its own frame)."""
    xs = np.linspace(-length / 2, length / 2, max(2, int(round(length / spacing)) + 1))
    ys = np.linspace(-width / 2, width / 2, max(2, int(round(width / spacing)) + 1))
    ring = [(x, y) for x in xs for y in (ys[0], ys[-1])] + \
        [(x, y) for x in (xs[0], xs[-1]) for y in ys[1:-1]]
    return np.array([(x, y, z) for x, y in ring for z in heights], dtype=float)


def transform(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (N, 3) mapped by a homogeneous (4, 4)."""
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def inverse_matrix(matrix: np.ndarray) -> np.ndarray:
    """Inverse of a rigid homogeneous (4, 4)."""
    inv = np.eye(4)
    inv[:3, :3] = matrix[:3, :3].T
    inv[:3, 3] = -matrix[:3, :3].T @ matrix[:3, 3]
    return inv
