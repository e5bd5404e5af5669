"""Truck loading edge, truck frame and pallet slot targets from a LiDAR cloud (paper 4.1.1).

Input: a LiDAR point cloud (N, 3) in metres in the ``map`` frame (x east, y north, z up,
ground at z = 0), typically aggregated over time. Steps:

1. **Height filter**: keep points with ``z`` inside ``height_band_m`` (drops the ground
   and the cab roof), then voxel-downsample to an even density.
2. **Local PCA normals** (``scipy.spatial.cKDTree``): each point's normal is the least
   eigenvector of its neighbourhood's covariance; planar neighbourhoods are labelled
   *horizontal surface* (normal near vertical) or *vertical surface* (normal near
   ground-parallel).
3. **Edge candidates**: points whose neighbourhood holds enough of both labels.
4. **RANSAC line fit** (sequential, seeded) of near-horizontal lines through the
   candidates, each cut to its longest gap-free segment.
5. **Loading-edge test** per line: long enough, at bed height, a horizontal surface (the
   bed) on one side at the line's height and a vertical surface (the front face) below
   it; a concave crease (bed meets cab wall) has no face below and is rejected. With a
   ``viewpoint`` (the sensor or the forklift position) the edge must face it and the
   nearest one wins; without, the longest.
6. **Truck frame** ``T_map_truck``: origin on the edge (middle of the bed's extent along
   it) at the bed-top height and in the front-face plane, x horizontal into the bed,
   z up, y = z x x along the edge. :func:`slot_targets` derives configurable pallet
   slots from it.

Failures raise :class:`TruckEdgeNotFoundError` saying which step found nothing and which
setting to look at.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from bop_core.errors import PerceptionError
from bop_core.geometry import Pose


class TruckEdgeNotFoundError(PerceptionError):
    """No truck loading edge could be extracted from the cloud; the message says why."""


class TruckSlotError(PerceptionError):
    """A configured pallet slot does not fit on the detected loading edge."""


class TruckEdgeConfigError(PerceptionError):
    """A :class:`TruckEdgeConfig` setting is inconsistent (e.g. an empty height range)."""


class TruckEdgeConfig(BaseModel):
    """Settings of :func:`detect_truck_loading_edge` (metres, degrees, counts).

    ``height_band_m``: z range of points kept; ``bed_height_range_m``: z range the edge
    must lie in; ``voxel_size_m``: downsampling grid; ``normal_radius_m`` /
    ``normal_neighbours``: neighbourhood of a normal; ``planarity_max``: largest ratio of
    the least to the middle eigenvalue for a neighbourhood to count as a surface;
    ``surface_tolerance_deg``: angle between a normal and the vertical (horizontal
    surface) or the ground plane (vertical surface); ``edge_radius_m`` /
    ``edge_neighbours`` / ``edge_min_fraction``: neighbourhood of the edge-candidate test
    and the fraction of each surface label it needs; ``ransac_*``: line fit; ``max_gap_m``:
    a gap along a line that splits it; ``min_edge_length_m``: shortest accepted edge;
    ``support_width_m``: how far beside the line bed and face points are looked for;
    ``face_depth_m``: how far below the edge the front face is looked for;
    ``min_support_points``: bed and face points each needed; ``min_support_coverage``:
    fraction of the edge's length (0.1 m bins) the bed top and the face right below the
    edge (within 0.15 m) must each cover; ``seed``: RANSAC seed.
    """

    model_config = ConfigDict(frozen=True)
    height_band_m: tuple[float, float] = (1.0, 2.6)
    bed_height_range_m: tuple[float, float] = (1.2, 2.2)
    voxel_size_m: float = Field(default=0.05, gt=0.0)
    normal_radius_m: float = Field(default=0.15, gt=0.0)
    normal_neighbours: int = Field(default=24, ge=5)
    planarity_max: float = Field(default=0.4, gt=0.0)
    surface_tolerance_deg: float = Field(default=20.0, gt=0.0, lt=45.0)
    edge_radius_m: float = Field(default=0.15, gt=0.0)
    edge_neighbours: int = Field(default=30, ge=5)
    edge_min_fraction: float = Field(default=0.15, gt=0.0, lt=0.5)
    ransac_iterations: int = Field(default=400, ge=10)
    ransac_inlier_distance_m: float = Field(default=0.06, gt=0.0)
    max_line_tilt_deg: float = Field(default=5.0, ge=0.0)
    max_lines: int = Field(default=6, ge=1)
    min_line_inliers: int = Field(default=15, ge=2)
    max_gap_m: float = Field(default=0.3, gt=0.0)
    min_edge_length_m: float = Field(default=1.5, gt=0.0)
    support_width_m: float = Field(default=0.5, gt=0.0)
    face_depth_m: float = Field(default=0.5, gt=0.0)
    min_support_points: int = Field(default=20, ge=1)
    min_support_coverage: float = Field(default=0.6, gt=0.0, le=1.0)
    seed: int = 0

    @model_validator(mode="after")
    def _check_ranges(self) -> TruckEdgeConfig:
        for name in ("height_band_m", "bed_height_range_m"):
            low, high = getattr(self, name)
            if not low < high:
                raise TruckEdgeConfigError(f"TruckEdgeConfig.{name} must be (low, high) with "
                                           f"low < high, got {(low, high)}")
        return self


class TruckLoadingEdge(BaseModel):
    """The detected loading edge and the truck frame it defines (``map`` frame, metres).

    ``frame`` is ``T_map_truck``; ``edge_start`` / ``edge_end`` are the edge's ends (along
    truck -y to +y); ``bed_height_m`` the bed-top z; ``line_inliers``, ``bed_points``,
    ``face_points`` the support counts; ``line_rms_m`` the RMS distance of the line's
    inliers from it.
    """

    model_config = ConfigDict(frozen=True)
    frame: Pose
    edge_start: tuple[float, float, float]
    edge_end: tuple[float, float, float]
    length_m: float
    bed_height_m: float
    line_inliers: int
    bed_points: int
    face_points: int
    line_rms_m: float


class SlotLayout(BaseModel):
    """Pallet slots on the truck bed, in the truck frame (metres, radians).

    Slot ``k`` of ``count`` sits ``depth_from_edge_m`` into the bed (truck x), at lateral
    position ``lateral_offset_m + (k - (count - 1) / 2) * spacing_m`` (truck y), with its
    reference point ``height_offset_m`` above the bed top (0.072 m: a pallet frame at
    the centre of a 0.144 m EUR pallet) and yawed by ``yaw_rad`` about z (pi: the pallet's
    front face, its x axis, looks back over the loading edge toward the forklift).
    ``pallet_width_m`` (along the edge) is used to check that every slot fits on the
    detected edge, with ``edge_margin_m`` of overhang tolerated.
    """

    model_config = ConfigDict(frozen=True)
    count: int = Field(default=3, ge=1)
    spacing_m: float = Field(default=0.85, ge=0.0)
    depth_from_edge_m: float = Field(default=0.7, gt=0.0)
    lateral_offset_m: float = 0.0
    height_offset_m: float = 0.072
    yaw_rad: float = float(np.pi)
    pallet_width_m: float = Field(default=0.8, gt=0.0)
    edge_margin_m: float = Field(default=0.05, ge=0.0)


def slot_targets(edge: TruckLoadingEdge, layout: SlotLayout | None = None) -> list[Pose]:
    """The slot poses ``T_map_slot_k`` for ``layout`` on ``edge`` (left to right along +y).

    Raises :class:`TruckSlotError` when a slot would hang over an end of the edge.
    """
    layout = layout or SlotLayout()
    half_length = edge.length_m / 2
    targets = []
    for k in range(layout.count):
        lateral = layout.lateral_offset_m + (k - (layout.count - 1) / 2) * layout.spacing_m
        if abs(lateral) + layout.pallet_width_m / 2 > half_length + layout.edge_margin_m:
            raise TruckSlotError(
                f"slot {k} at lateral {lateral:+.2f} m does not fit on the {edge.length_m:.2f} m "
                f"loading edge with a {layout.pallet_width_m} m pallet; reduce SlotLayout.count, "
                "spacing_m or lateral_offset_m")
        in_truck = Pose.from_rotation(Rotation.from_euler("z", layout.yaw_rad),
                                      (layout.depth_from_edge_m, lateral, layout.height_offset_m))
        targets.append(edge.frame @ in_truck)
    return targets


# --- the pipeline ------------------------------------------------------------------------
def detect_truck_loading_edge(points: np.ndarray | Sequence[Sequence[float]],
                              config: TruckEdgeConfig | None = None,
                              viewpoint: Sequence[float] | np.ndarray | None = None
                              ) -> TruckLoadingEdge:
    """Find the truck loading edge in ``points`` (N, 3), map frame, metres.

    ``viewpoint`` (3,), optional: where the cloud was seen from (the LiDAR or the
    forklift's approach position); the chosen edge faces it and is the nearest such.
    Raises :class:`TruckEdgeNotFoundError` when a step finds nothing.
    """
    config = config or TruckEdgeConfig()
    cloud = _filtered_cloud(points, config)
    normals = _local_normals(cloud, config)
    horizontal, vertical = _surface_labels(normals, config)
    candidates = _edge_candidates(cloud, horizontal, vertical, config)
    lines = _ransac_lines(cloud[candidates], config)
    if not lines:
        raise TruckEdgeNotFoundError(
            f"RANSAC found no near-horizontal line with at least {config.min_line_inliers} "
            f"of the {int(candidates.sum())} edge candidates (inlier distance "
            f"{config.ransac_inlier_distance_m} m); check the cloud covers the loading edge")
    view = None
    if viewpoint is not None:
        view = np.asarray(viewpoint, dtype=float)
        if view.shape != (3,) or not np.all(np.isfinite(view)):
            raise TruckEdgeConfigError(f"viewpoint must be 3 finite map coordinates (m), got "
                                       f"{viewpoint!r}")
    accepted: list[tuple[float, TruckLoadingEdge]] = []
    reasons: list[str] = []
    for line in lines:
        edge, reason = _loading_edge_from_line(line, cloud, horizontal, vertical, config)
        if edge is None:
            reasons.append(reason)
            continue
        if view is not None:
            outward = -edge.frame.rotation.as_matrix()[:, 0]
            middle = edge.frame.translation
            if float((view - middle) @ outward) <= 0.0:
                reasons.append(f"edge at {np.round(middle, 2).tolist()} faces away from the "
                               "viewpoint")
                continue
            accepted.append((float(np.linalg.norm(view - middle)), edge))
        else:
            accepted.append((-edge.length_m, edge))
    if not accepted:
        raise TruckEdgeNotFoundError(
            f"none of the {len(lines)} fitted lines is a loading edge: " + "; ".join(reasons))
    return min(accepted, key=lambda item: item[0])[1]


def _filtered_cloud(points: np.ndarray | Sequence[Sequence[float]],
                    config: TruckEdgeConfig) -> np.ndarray:
    """Height-filtered, voxel-downsampled (centroid per voxel) copy of the cloud (M, 3)."""
    try:
        cloud = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TruckEdgeNotFoundError(f"points must be an (N, 3) array of numbers: {exc}"
                                     ) from exc
    if cloud.ndim != 2 or cloud.shape[1] != 3:
        raise TruckEdgeNotFoundError(f"points must have shape (N, 3), got {cloud.shape}")
    cloud = cloud[np.all(np.isfinite(cloud), axis=1)]
    low, high = config.height_band_m
    cloud = cloud[(cloud[:, 2] >= low) & (cloud[:, 2] <= high)]
    if len(cloud) < config.min_support_points:
        raise TruckEdgeNotFoundError(
            f"only {len(cloud)} points lie in the height band {low}..{high} m (map z, ground "
            "at 0); the cloud has no truck bed, or height_band_m does not match the truck")
    voxels = np.floor(cloud / config.voxel_size_m).astype(np.int64)
    _, inverse, counts = np.unique(voxels, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, cloud)
    return sums / counts[:, None]


def _neighbourhoods(cloud: np.ndarray, k: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices (M, k) of the k nearest neighbours within ``radius`` and their validity mask."""
    k = min(k, len(cloud))
    _, index = cKDTree(cloud).query(cloud, k=k, distance_upper_bound=radius)
    index = index.reshape(len(cloud), k)
    valid = index < len(cloud)
    return np.where(valid, index, 0), valid


def _local_normals(cloud: np.ndarray, config: TruckEdgeConfig) -> np.ndarray:
    """Unit normals (M, 3) by local PCA; NaN where the neighbourhood is small or not planar."""
    index, valid = _neighbourhoods(cloud, config.normal_neighbours, config.normal_radius_m)
    weights = valid.astype(float)
    count = weights.sum(axis=1)
    neighbours = cloud[index]
    mean = (neighbours * weights[..., None]).sum(axis=1) / np.maximum(count, 1)[:, None]
    centred = (neighbours - mean[:, None, :]) * weights[..., None]
    covariance = np.einsum("mki,mkj->mij", centred, centred) / np.maximum(count, 1)[:, None, None]
    eigenvalues, eigenvectors = np.linalg.eigh(covariance)
    normals = eigenvectors[:, :, 0]
    planar = eigenvalues[:, 0] <= config.planarity_max * np.maximum(eigenvalues[:, 1], 1e-12)
    usable = (count >= 5) & planar
    normals[~usable] = np.nan
    return normals


def _surface_labels(normals: np.ndarray, config: TruckEdgeConfig
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Masks of points on a horizontal surface (vertical normal) and on a vertical surface."""
    tolerance = np.radians(config.surface_tolerance_deg)
    vertical_part = np.abs(np.nan_to_num(normals[:, 2], nan=0.5))
    defined = ~np.isnan(normals[:, 0])
    horizontal = defined & (vertical_part >= np.cos(tolerance))
    vertical = defined & (vertical_part <= np.sin(tolerance))
    return horizontal, vertical


def _edge_candidates(cloud: np.ndarray, horizontal: np.ndarray, vertical: np.ndarray,
                     config: TruckEdgeConfig) -> np.ndarray:
    """Mask of points whose neighbourhood has both horizontal- and vertical-surface points."""
    index, valid = _neighbourhoods(cloud, config.edge_neighbours, config.edge_radius_m)
    count = np.maximum(valid.sum(axis=1), 1)
    horizontal_share = (horizontal[index] & valid).sum(axis=1) / count
    vertical_share = (vertical[index] & valid).sum(axis=1) / count
    candidates = ((horizontal_share >= config.edge_min_fraction)
                  & (vertical_share >= config.edge_min_fraction))
    if candidates.sum() < config.min_line_inliers:
        raise TruckEdgeNotFoundError(
            f"only {int(candidates.sum())} points have both a vertical and a ground-parallel "
            f"normal within {config.edge_radius_m} m ({int(horizontal.sum())} horizontal- and "
            f"{int(vertical.sum())} vertical-surface points in the height band); no truck "
            "edge is in the cloud, or edge_radius_m / surface_tolerance_deg are too tight")
    return candidates


@dataclass(frozen=True)
class _Line:
    """A fitted line segment: ``point`` on it, unit ``direction``, extent and inliers."""

    point: np.ndarray
    direction: np.ndarray
    start: float
    end: float
    inliers: np.ndarray  # (K, 3) inlier points of the kept segment
    rms: float


def _ransac_lines(points: np.ndarray, config: TruckEdgeConfig) -> list[_Line]:
    """Sequential RANSAC: up to ``max_lines`` near-horizontal segments, strongest first."""
    rng = np.random.default_rng(config.seed)
    remaining = points
    lines: list[_Line] = []
    max_tilt = np.sin(np.radians(config.max_line_tilt_deg))
    while len(lines) < config.max_lines and len(remaining) >= config.min_line_inliers:
        pairs = rng.integers(0, len(remaining), size=(config.ransac_iterations, 2))
        first, second = remaining[pairs[:, 0]], remaining[pairs[:, 1]]
        span = second - first
        norm = np.linalg.norm(span, axis=1)
        directions = span / np.maximum(norm, 1e-12)[:, None]
        usable = (norm > 2 * config.ransac_inlier_distance_m) & (np.abs(directions[:, 2])
                                                                  <= max_tilt + 0.05)
        if not usable.any():
            break
        first, directions = first[usable], directions[usable]
        # Squared distance of every point to every hypothesis, as |o|^2 - (o.d)^2 with
        # o = p - f, without forming the (hypotheses, points, 3) offsets.
        along = directions @ remaining.T - np.sum(first * directions, axis=1)[:, None]
        squared = (np.sum(remaining**2, axis=1)[None, :] - 2 * first @ remaining.T
                   + np.sum(first**2, axis=1)[:, None])
        inside = squared - along**2 < config.ransac_inlier_distance_m**2
        scores = inside.sum(axis=1)
        best = int(np.argmax(scores))
        if scores[best] < config.min_line_inliers:
            break
        inlier_mask = inside[best]
        line = _refined_segment(remaining[inlier_mask], config)
        remaining = remaining[~inlier_mask]
        if line is not None and abs(line.direction[2]) <= max_tilt:
            lines.append(line)
    return lines


def _refined_segment(inliers: np.ndarray, config: TruckEdgeConfig) -> _Line | None:
    """Least-squares line through ``inliers``, cut to its longest gap-free run."""
    centre = inliers.mean(axis=0)
    direction = np.linalg.svd(inliers - centre, full_matrices=False)[2][0]
    if direction[0] < 0 or (direction[0] == 0 and direction[1] < 0):
        direction = -direction
    along = (inliers - centre) @ direction
    order = np.argsort(along)
    breaks = np.flatnonzero(np.diff(along[order]) > config.max_gap_m)
    runs = np.split(order, breaks + 1)
    run = max(runs, key=len)
    if len(run) < config.min_line_inliers:
        return None
    kept = inliers[run]
    centre = kept.mean(axis=0)
    direction = np.linalg.svd(kept - centre, full_matrices=False)[2][0]
    along = (kept - centre) @ direction
    residual = kept - centre - along[:, None] * direction
    return _Line(point=centre, direction=direction, start=float(along.min()),
                 end=float(along.max()), inliers=kept,
                 rms=float(np.sqrt(np.mean(np.sum(residual**2, axis=1)))))


def _loading_edge_from_line(line: _Line, cloud: np.ndarray, horizontal: np.ndarray,
                            vertical: np.ndarray, config: TruckEdgeConfig
                            ) -> tuple[TruckLoadingEdge | None, str]:
    """The truck frame if ``line`` is a loading edge (bed beside, face below), else a reason."""
    where = f"line at {np.round(line.point, 2).tolist()}"
    direction = line.direction.copy()
    direction[2] = 0.0
    direction /= np.linalg.norm(direction)
    side = np.cross([0.0, 0.0, 1.0], direction)
    height = float(line.point[2])
    low, high = config.bed_height_range_m
    if not low <= height <= high:
        return None, f"{where}: height {height:.2f} m outside bed_height_range_m {low}..{high}"
    relative = cloud - line.point
    along = relative @ direction
    lateral = relative @ side
    rise = relative[:, 2]
    within = (along >= line.start) & (along <= line.end)
    bed = (within & horizontal & (np.abs(rise) < 0.1) & (np.abs(lateral) > 0.05)
           & (np.abs(lateral) < config.support_width_m))
    inner = (along >= line.start + 0.15) & (along <= line.end - 0.15)  # clear of corners
    face = (inner & vertical & (rise < -0.03) & (rise > -config.face_depth_m)
            & (np.abs(lateral) < config.support_width_m / 2))
    if bed.sum() < config.min_support_points:
        return None, f"{where}: only {int(bed.sum())} bed-top points beside it"
    if face.sum() < config.min_support_points:
        return None, (f"{where}: only {int(face.sum())} front-face points below it (a crease "
                      "or a wall top, not a loading edge)")
    bed_cover = _coverage(along[bed], line.start, line.end)
    face_cover = _coverage(along[face & (rise > -0.15)], line.start + 0.15, line.end - 0.15)
    if min(bed_cover, face_cover) < config.min_support_coverage:
        return None, (f"{where}: the bed top covers {bed_cover:.0%} and a front face right "
                      f"below it {face_cover:.0%} of its length (min_support_coverage "
                      f"{config.min_support_coverage:.0%}); front-face points below it are "
                      "missing, so it is a crease or a wall top, not a loading edge")
    bed_sign = 1.0 if (lateral[bed] > 0).sum() >= (lateral[bed] < 0).sum() else -1.0
    one_sided = float(np.mean(np.sign(lateral[bed]) == bed_sign))
    if one_sided < 0.8:
        return None, f"{where}: horizontal surface on both sides ({one_sided:.0%} on one)"
    inward = _face_inward_normal(cloud[face], bed_sign * side)
    bed_height = float(np.median(cloud[bed, 2]))
    face_offset = float(np.median((cloud[face] - line.point) @ inward))
    edge_direction = np.cross([0.0, 0.0, 1.0], inward)  # truck +y
    first, last = _bed_extent(cloud, line, inward, edge_direction, bed_height, config)
    length = last - first
    if length < config.min_edge_length_m:
        return None, f"{where}: {length:.2f} m long, shorter than min_edge_length_m"
    base = line.point + face_offset * inward
    base[2] = bed_height
    start = base + first * edge_direction
    end = base + last * edge_direction
    rotation = Rotation.from_matrix(np.column_stack([inward, edge_direction, [0.0, 0.0, 1.0]]))
    frame = Pose.from_rotation(rotation, 0.5 * (start + end))
    return TruckLoadingEdge(
        frame=frame, edge_start=tuple(start), edge_end=tuple(end), length_m=length,
        bed_height_m=bed_height, line_inliers=len(line.inliers), bed_points=int(bed.sum()),
        face_points=int(face.sum()), line_rms_m=line.rms), ""


def _bed_extent(cloud: np.ndarray, line: _Line, inward: np.ndarray, edge_direction: np.ndarray,
                bed_height: float, config: TruckEdgeConfig) -> tuple[float, float]:
    """Where the bed top beside the edge begins and ends, along ``edge_direction`` (m).

    Edge candidates are sparse (and the fitted segment may be a fragment), and normals are
    undefined near the corners, so this takes every point at bed-top height in a strip
    beside the edge and keeps the gap-free run that overlaps the fitted segment.
    """
    relative = cloud - line.point
    inset = relative @ inward
    strip = (np.abs(cloud[:, 2] - bed_height) < 0.04) & (inset > 0.02) & (inset < 0.3)
    along = np.sort(relative[strip] @ edge_direction)
    alignment = float(line.direction @ edge_direction)
    segment = sorted(t * alignment for t in (line.start, line.end))
    runs = np.split(along, np.flatnonzero(np.diff(along) > config.max_gap_m) + 1)
    overlapping = [r for r in runs if len(r) and r[0] <= segment[1] and r[-1] >= segment[0]]
    if not overlapping:
        return segment[0], segment[1]
    run = max(overlapping, key=len)
    first, last = (float(v) for v in np.percentile(run, [0.5, 99.5]))
    return first, last


def _coverage(positions: np.ndarray, start: float, end: float, bin_m: float = 0.1) -> float:
    """Fraction of ``bin_m`` bins over ``[start, end]`` that hold at least one position."""
    if end <= start:
        return 0.0
    bins = max(1, int(np.ceil((end - start) / bin_m)))
    index = np.floor((positions - start) / bin_m).astype(int)
    index = index[(index >= 0) & (index < bins)]
    return len(np.unique(index)) / bins


def _face_inward_normal(face_points: np.ndarray, inward_guess: np.ndarray) -> np.ndarray:
    """Horizontal unit normal of the front-face plane, pointing into the bed."""
    centred = face_points - face_points.mean(axis=0)
    normal = np.linalg.svd(centred, full_matrices=False)[2][-1]
    normal[2] = 0.0
    norm = np.linalg.norm(normal)
    if norm < 0.5:  # degenerate face fit: keep the line's own perpendicular
        return inward_guess
    normal /= norm
    return normal if normal @ inward_guess >= 0 else -normal
