"""Truck loading edge from a synthetic LiDAR cloud (paper section 4.1.1).

The generator samples the surfaces of a flatbed truck that face the sensor (bed top,
rear face, one side face, the cab's back wall rising from the bed: a concave crease at
bed height parallel to the loading edge) in a truck frame placed at a random pose, plus
1 cm noise, ground, clutter (a crate, a tall container whose top is out of the bed
range) and uniform outliers. Truth is the truck frame it was built from.
"""

from __future__ import annotations

import numpy as np
import pytest
from bop_forklift_adapt.localization.evaluation import wrap_angle
from bop_forklift_adapt.localization.gtsam_bridge import yaw_of
from bop_forklift_adapt.truck_edge import (
    SlotLayout,
    TruckEdgeConfig,
    TruckEdgeConfigError,
    TruckEdgeNotFoundError,
    TruckSlotError,
    detect_truck_loading_edge,
    slot_targets,
)
from scipy.spatial.transform import Rotation

from bop_core.errors import PerceptionError
from bop_core.geometry import Pose

BED_HEIGHT_M = 1.7
BED_LENGTH_M = 6.0
BED_WIDTH_M = 2.45
BED_THICKNESS_M = 0.25
POINTS_PER_M2 = 700.0


def _rectangle(rng: np.random.Generator, corner: np.ndarray, u: np.ndarray, v: np.ndarray,
               normal: np.ndarray, viewpoint: np.ndarray) -> np.ndarray:
    """Points on the rectangle ``corner + a u + b v`` (a, b in [0, 1]) if it faces ``viewpoint``."""
    centre = corner + 0.5 * (u + v)
    if float((viewpoint - centre) @ normal) <= 0:
        return np.zeros((0, 3))
    count = int(POINTS_PER_M2 * np.linalg.norm(u) * np.linalg.norm(v))
    a, b = rng.random((2, count))
    return corner + a[:, None] * u + b[:, None] * v


def _box(rng: np.random.Generator, low: np.ndarray, high: np.ndarray,
         viewpoint: np.ndarray, top: bool = True) -> np.ndarray:
    """The visible faces of an axis-aligned box (in the frame the corners are given in);
    ``top=False`` leaves out the top face (hidden under something)."""
    size = high - low
    ex, ey, ez = np.diag(size)
    faces = [(low, ey, ez, [-1, 0, 0]), (low + ex, ey, ez, [1, 0, 0]),
             (low, ex, ez, [0, -1, 0]), (low + ey, ex, ez, [0, 1, 0])]
    if top:
        faces.append((low + ez, ex, ey, [0, 0, 1]))
    return np.vstack([_rectangle(rng, np.asarray(c, float), u, v, np.asarray(n, float),
                                 viewpoint) for c, u, v, n in faces])


def truck_cloud(truck: Pose, viewpoint_in_truck: np.ndarray, seed: int,
                with_truck: bool = True, noise_m: float = 0.01,
                outliers: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """A map-frame cloud of a truck whose frame is ``truck`` (origin: middle of the rear
    loading edge on the bed top, x into the bed, z up); returns (points, viewpoint in map).
    ``noise_m`` is the per-axis Gaussian range noise, ``outliers`` the uniform clutter count."""
    rng = np.random.default_rng(seed)
    view = np.asarray(viewpoint_in_truck, dtype=float)
    parts = []
    if with_truck:
        top = BED_HEIGHT_M - truck.position[2]  # bed top in truck coordinates is z = 0
        half = BED_WIDTH_M / 2
        bed_low = np.array([0.0, -half, top - BED_THICKNESS_M])
        bed_high = np.array([BED_LENGTH_M, half, top])
        parts.append(_box(rng, bed_low, bed_high, view))
        # Cab back wall standing on the bed's front end, up to 1.7 m above the bed.
        parts.append(_rectangle(rng, np.array([BED_LENGTH_M - 0.05, -half, top]),
                                np.array([0.0, BED_WIDTH_M, 0.0]), np.array([0.0, 0.0, 1.7]),
                                np.array([-1.0, 0.0, 0.0]), view))
        # Chassis rails below the bed (their tops are hidden under it).
        for y in (-0.6, 0.45):
            parts.append(_box(rng, np.array([0.8, y, top - 0.75]),
                              np.array([BED_LENGTH_M, y + 0.15, top - BED_THICKNESS_M]), view,
                              top=False))
    body = truck.transform_points(np.vstack(parts)) if parts else np.zeros((0, 3))
    view_map = truck.transform_points(view)
    # Ground, a crate and a tall container near the truck, uniform outliers.
    centre = truck.translation
    ground = np.column_stack([centre[:2] + rng.uniform(-10, 10, (6000, 2)),
                              rng.normal(0.0, 0.01, 6000)])
    crate = _box(rng, centre + np.array([-4.0, 4.0, 0.0]) - [0, 0, centre[2]],
                 centre + np.array([-3.0, 5.0, 1.5]) - [0, 0, centre[2]], view_map)
    container = _box(rng, centre + np.array([3.0, -7.0, 0.0]) - [0, 0, centre[2]],
                     centre + np.array([7.0, -5.5, 2.45]) - [0, 0, centre[2]], view_map)
    clutter = centre - [0, 0, centre[2]] + rng.uniform([-8, -8, 0], [8, 8, 3], (outliers, 3))
    cloud = np.vstack([body, ground, crate, container, clutter])
    cloud += rng.normal(0.0, noise_m, cloud.shape)
    return rng.permutation(cloud), view_map


def random_truck(seed: int) -> Pose:
    rng = np.random.default_rng(seed)
    return Pose.from_rotation(Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)),
                              (rng.uniform(-20, 20), rng.uniform(-20, 20), BED_HEIGHT_M))


REAR_VIEW = np.array([-6.0, 1.5, 2.6])  # behind the truck, a little to its left, mast height


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_rear_loading_edge_and_frame_are_recovered(seed: int) -> None:
    truck = random_truck(seed)
    cloud, view = truck_cloud(truck, REAR_VIEW, seed)
    edge = detect_truck_loading_edge(cloud, viewpoint=view)
    offset = truck.inverse().transform_points(edge.frame.translation)
    assert abs(offset[0]) < 0.03, f"depth offset of the origin {offset[0]:.3f} m"
    assert abs(offset[1]) < 0.05, f"offset along the edge {offset[1]:.3f} m"
    assert abs(edge.bed_height_m - BED_HEIGHT_M) < 0.02
    assert abs(offset[2]) < 0.02
    assert abs(wrap_angle(yaw_of(edge.frame) - yaw_of(truck))) < np.radians(1.0)
    assert edge.frame.rotation.apply([0, 0, 1.0]) @ [0, 0, 1.0] == pytest.approx(1.0)
    assert abs(edge.length_m - BED_WIDTH_M) < 0.1
    ends = truck.inverse().transform_points(np.array([edge.edge_start, edge.edge_end]))
    assert np.allclose(ends[:, 1], [-BED_WIDTH_M / 2, BED_WIDTH_M / 2], atol=0.06)
    assert np.allclose(ends[:, 0], 0.0, atol=0.03)


def test_edge_survives_heavier_noise_and_clutter() -> None:
    truck = random_truck(8)
    cloud, view = truck_cloud(truck, REAR_VIEW, 8, noise_m=0.025, outliers=4000)
    edge = detect_truck_loading_edge(cloud, viewpoint=view)
    offset = truck.inverse().transform_points(edge.frame.translation)
    assert np.all(np.abs(offset) < [0.04, 0.08, 0.03])
    assert abs(wrap_angle(yaw_of(edge.frame) - yaw_of(truck))) < np.radians(1.5)
    assert abs(edge.length_m - BED_WIDTH_M) < 0.15


def test_side_view_finds_the_side_edge_not_the_cab_crease() -> None:
    truck = random_truck(5)
    side_view = np.array([3.0, -6.0, 2.6])  # beside the truck, right of it
    cloud, view = truck_cloud(truck, side_view, 5)
    edge = detect_truck_loading_edge(cloud, viewpoint=view)
    # Into the bed from the right side is the truck's +y axis.
    into_bed = edge.frame.rotation.apply([1.0, 0.0, 0.0])
    assert into_bed @ truck.rotation.apply([0.0, 1.0, 0.0]) > np.cos(np.radians(1.5))
    offset = truck.inverse().transform_points(edge.frame.translation)
    assert abs(offset[1] + BED_WIDTH_M / 2) < 0.03
    assert abs(edge.length_m - BED_LENGTH_M) < 0.15


def test_cab_crease_alone_is_not_a_loading_edge() -> None:
    """The front of the bed seen from straight behind: its only edge is the concave crease
    where the bed meets the cab wall, which has no front face below it."""
    truck = random_truck(6)
    cloud, view = truck_cloud(truck, np.array([-6.0, 0.0, 2.6]), 6)
    local = truck.inverse().transform_points(cloud)
    front_of_bed = cloud[(local[:, 0] > BED_LENGTH_M - 2.5) | (local[:, 2] < -1.2)]
    with pytest.raises(TruckEdgeNotFoundError, match="front-face points below it"):
        detect_truck_loading_edge(front_of_bed, viewpoint=view)
    # The full cloud from the same view does contain the rear loading edge.
    edge = detect_truck_loading_edge(cloud, viewpoint=view)
    assert abs(truck.inverse().transform_points(edge.frame.translation)[0]) < 0.03


def test_cloud_without_truck_raises_a_clear_error() -> None:
    cloud, view = truck_cloud(random_truck(4), REAR_VIEW, 4, with_truck=False)
    with pytest.raises(TruckEdgeNotFoundError) as caught:
        detect_truck_loading_edge(cloud, viewpoint=view)
    assert isinstance(caught.value, PerceptionError)
    message = str(caught.value)
    assert "loading edge" in message or "normal" in message


def test_ground_only_cloud_names_the_height_filter() -> None:
    rng = np.random.default_rng(0)
    ground = np.column_stack([rng.uniform(-10, 10, (3000, 2)), rng.normal(0, 0.02, 3000)])
    with pytest.raises(TruckEdgeNotFoundError, match="height band"):
        detect_truck_loading_edge(ground)


def test_bad_cloud_shape_is_rejected() -> None:
    with pytest.raises(TruckEdgeNotFoundError, match=r"\(N, 3\)"):
        detect_truck_loading_edge(np.zeros((10, 2)))


def test_detection_is_deterministic_for_a_seed() -> None:
    truck = random_truck(1)
    cloud, view = truck_cloud(truck, REAR_VIEW, 1)
    config = TruckEdgeConfig(seed=3)
    first = detect_truck_loading_edge(cloud, config, view)
    second = detect_truck_loading_edge(cloud, config, view)
    assert first == second


def test_slot_targets_lie_on_the_bed_behind_the_edge() -> None:
    truck = random_truck(2)
    cloud, view = truck_cloud(truck, REAR_VIEW, 2)
    edge = detect_truck_loading_edge(cloud, viewpoint=view)
    layout = SlotLayout(count=2, spacing_m=1.0, depth_from_edge_m=0.7, height_offset_m=0.072)
    slots = slot_targets(edge, layout)
    local = np.array([truck.inverse().transform_points(s.translation) for s in slots])
    assert np.allclose(local[:, 0], 0.7, atol=0.04)
    assert np.allclose(local[:, 1], [-0.5, 0.5], atol=0.06)
    assert np.allclose(local[:, 2], 0.072, atol=0.025)
    for slot in slots:  # pallet front face (x) looks back over the edge, out of the truck
        assert slot.rotation.apply([1.0, 0, 0]) @ truck.rotation.apply([1.0, 0, 0]) < -0.999
    with pytest.raises(TruckSlotError, match="slot 0"):
        slot_targets(edge, SlotLayout(count=3, spacing_m=1.0))


def test_inconsistent_settings_are_rejected() -> None:
    with pytest.raises(TruckEdgeConfigError, match="height_band_m"):
        TruckEdgeConfig(height_band_m=(2.0, 1.0))
    cloud, _ = truck_cloud(random_truck(1), REAR_VIEW, 1)
    with pytest.raises(TruckEdgeConfigError, match="viewpoint"):
        detect_truck_loading_edge(cloud, viewpoint=[1.0, 2.0])
