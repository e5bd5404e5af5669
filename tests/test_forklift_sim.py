"""Forklift simulator: eq. 7 kinematics, hydraulics, pallets, contacts, sensors, rendering."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bop_forklift_adapt.sim.actuators import (
    ForkParams,
    ForkState,
    HydraulicAxis,
    HydraulicAxisParams,
    fork_tip_pose,
    vehicle_pose_for_tip,
)
from bop_forklift_adapt.sim.detector import camera_matrix
from bop_forklift_adapt.sim.planar import compose
from bop_forklift_adapt.sim.simulator import ForkliftSimulator
from bop_forklift_adapt.sim.success import SuccessCriteria, judge
from bop_forklift_adapt.sim.vehicle import VehicleParams, front_axle_pose, integrate
from bop_forklift_adapt.world import (
    EUR_PALLET,
    PalletSpec,
    PlanarPose,
    SceneSpec,
    TruckSpec,
    default_scene,
)

from bop_core.errors import ControlError, PlatformError

PARAMS = VehicleParams()


def test_eq7_keeps_both_axles_free_of_side_slip():
    """Integrated eq. 7: the front axle moves along its own heading (no lateral velocity)."""
    rng = np.random.default_rng(0)
    pose, gamma, dt = (0.0, 0.0, 0.3), 0.1, 0.002
    previous = front_axle_pose(pose, gamma, PARAMS)
    worst = 0.0
    for _ in range(400):
        v = rng.uniform(-1.0, 1.0)
        rate = rng.uniform(-0.3, 0.3)
        for _ in range(5):
            pose, gamma = integrate(pose, gamma, v, rate, dt, PARAMS)
            front = front_axle_pose(pose, gamma, PARAMS)
            velocity = np.subtract(front[:2], previous[:2]) / dt
            lateral = -math.sin(front[2]) * velocity[0] + math.cos(front[2]) * velocity[1]
            worst = max(worst, abs(lateral))
            previous = front
    assert worst < 2e-3


def test_eq7_steady_turn_matches_geometry_of_the_articulated_bodies():
    """At constant gamma the rear axle circles with radius (l_R cos g + l_F) / sin g."""
    gamma = 0.5
    pose = (0.0, 0.0, 0.0)
    points = []
    for _ in range(600):
        pose, _ = integrate(pose, gamma, 1.0, 0.0, 0.02, PARAMS)
        points.append(pose[:2])
    points = np.array(points)
    # algebraic circle fit: x^2 + y^2 = 2 a x + 2 b y + c
    design = np.column_stack((2 * points, np.ones(len(points))))
    a, b, c = np.linalg.lstsq(design, (points**2).sum(axis=1), rcond=None)[0]
    radius = np.linalg.norm(points - (a, b), axis=1)
    assert math.sqrt(c + a * a + b * b) == pytest.approx(radius.mean(), rel=1e-3)
    expected = (PARAMS.l_rear * math.cos(gamma) + PARAMS.l_front) / math.sin(gamma)
    assert radius.std() < 1e-2 * expected
    assert radius.mean() == pytest.approx(expected, rel=0.02)


def test_hydraulic_axis_is_first_order_when_slow_and_rate_limited_when_far():
    axis = HydraulicAxis(HydraulicAxisParams(tau=0.2, rate=0.3, low=0.0, high=2.0))
    axis.set_reference(0.01)
    for _ in range(20):  # one time constant
        axis.step(0.01)
    assert axis.position == pytest.approx(0.01 * (1 - math.exp(-1)), rel=1e-6)
    axis = HydraulicAxis(HydraulicAxisParams(tau=0.2, rate=0.3, low=0.0, high=2.0))
    axis.set_reference(1.5)
    for _ in range(100):  # one second, far from the reference
        axis.step(0.01)
    assert axis.position == pytest.approx(0.3, abs=1e-9)
    axis.set_reference(5.0)  # clipped to the range
    for _ in range(2000):
        axis.step(0.01)
    assert axis.position == pytest.approx(2.0)


def test_eur_pallet_pockets_take_the_tines():
    g = EUR_PALLET
    assert (g.length, g.width, g.height) == (1.2, 0.8, 0.144)
    assert g.pocket_width == pytest.approx(0.2275)
    forks = ForkParams()
    for pocket_y, tine_y in zip(g.pocket_centres_y, (-forks.tine_spacing / 2,
                                                     forks.tine_spacing / 2), strict=True):
        assert abs(pocket_y - tine_y) + forks.tine_width / 2 < g.pocket_width / 2
    entry = g.entry_height(forks.tine_thickness)
    assert g.pocket_bottom < entry and entry + forks.tine_thickness < g.pocket_top


def test_fork_tip_frame_excludes_shift_and_inverts():
    forks = ForkParams()
    tip = fork_tip_pose((1.0, 2.0, 0.4), ForkState(shift=0.1, lift=0.3), forks)
    assert tip[:3] == pytest.approx(compose((1.0, 2.0, 0.4), (forks.tip_x, 0.0, 0.0)))
    assert tip[3] == pytest.approx(0.3)
    assert vehicle_pose_for_tip(tip[:3], forks) == pytest.approx((1.0, 2.0, 0.4))


def _scene_with(pallet_pose: tuple[float, float, float], load_kg: float = 300.0) -> SceneSpec:
    return SceneSpec(bounds=(-5, -8, 20, 8), pallets=(
        PalletSpec(id="p", pose=PlanarPose.of(pallet_pose), load_kg=load_kg),))


def _drive(sim: ForkliftSimulator, v: float, seconds: float, lift: float, shift: float = 0.0):
    for _ in range(int(round(seconds / sim.config.control_period))):
        sim.drive(v, 0.0, shift, lift)


def test_forks_entering_the_pockets_lift_the_pallet_without_contact():
    sim = ForkliftSimulator(_scene_with((4.0, 0.0, 0.0)))
    entry = EUR_PALLET.entry_height(ForkParams().tine_thickness)
    sim.reset(seed=0, start=(0.0, 0.0, 0.0), forks=ForkState(lift=entry))
    _drive(sim, 0.25, 5.0, entry)  # tip from 1.75 m to about 3.0 m inside ... then stop
    while sim.fork_tip()[0] < 4.0 + 1.05:
        sim.drive(0.15, 0.0, 0.0, entry)
    _drive(sim, 0.0, 1.5, entry)
    _drive(sim, 0.0, 2.0, entry + 0.12)
    assert sim.pallet("p").carried
    assert sim.truth().pallets["p"].pose.position[2] > 0.05
    outcome = sim.load_outcome("p")
    assert outcome.strong and outcome.soft and outcome.max_force_n < 50.0


def test_forks_too_low_hit_the_bottom_boards_and_push_the_pallet():
    sim = ForkliftSimulator(_scene_with((4.0, 0.0, 0.0)))
    sim.reset(seed=0, start=(0.0, 0.0, 0.0), forks=ForkState(lift=0.0))
    start = sim.truth().pallets["p"].pose.position
    while sim.fork_tip()[0] < 4.0 + 0.8:
        sim.drive(0.3, 0.0, 0.0, 0.0)
    moved = np.subtract(sim.truth().pallets["p"].pose.position, start)
    assert moved[0] > 0.05  # pushed ahead of the forks
    _drive(sim, 0.0, 2.0, 0.15)
    outcome = sim.load_outcome("p")
    assert not outcome.strong
    assert any("strong collision" in r or "displaced" in r for r in outcome.reasons)


def test_a_glancing_tine_is_a_minor_contact():
    """Forks 6 cm to the side scrape a block: a contact below the strong threshold."""
    sim = ForkliftSimulator(_scene_with((4.0, 0.0, 0.0)))
    entry = EUR_PALLET.entry_height(ForkParams().tine_thickness)
    sim.reset(seed=0, start=(0.0, 0.066, 0.0), forks=ForkState(lift=entry))
    while sim.fork_tip()[0] < 4.0 + 1.0:
        sim.drive(0.2, 0.0, 0.0, entry)
    force = sim.contacts.max_force
    assert 0.0 < force < SuccessCriteria().strong_force_n
    assert sim.load_outcome("p").displacement_m < 0.01


def test_success_criteria_separate_strong_from_soft():
    criteria = SuccessCriteria()
    assert judge(True, 200.0, 0.02, criteria).strong
    minor = judge(True, 1500.0, 0.05, criteria)
    assert minor.soft and not minor.strong
    assert not judge(True, 200.0, 0.12, criteria).soft
    assert not judge(True, 6000.0, 0.0, criteria).soft
    assert not judge(False, 0.0, 0.0, criteria).soft


def test_detector_noise_grows_with_range_and_respects_the_field_of_view():
    sim = ForkliftSimulator(_scene_with((6.0, 0.0, 0.0)))
    errors = {}
    for distance in (2.0, 7.0):
        samples = []
        for seed in range(60):
            start = (6.0 - distance - 0.55, 0.0, 0.0)  # camera `distance` m from the face
            obs = sim.reset(seed=seed, start=start)
            for det in obs.detections:
                t_w_p = camera_matrix(start, sim.config.detector) @ det.pose.as_matrix()
                samples.append(t_w_p[:3, 3] - (6.0, 0.0, 0.0))
                reported = math.sqrt(det.covariance_matrix[0, 0])
        errors[distance] = (np.std(np.array(samples), axis=0).mean(), reported, len(samples))
    assert errors[7.0][0] > 2.0 * errors[2.0][0]
    assert errors[7.0][1] > errors[2.0][1]
    assert 40 <= errors[7.0][2] < 60  # some misses at range
    behind = sim.reset(seed=0, start=(8.0, 0.0, 0.0))  # pallet behind the camera
    assert behind.detections == ()
    sideways = sim.reset(seed=0, start=(4.0, -4.0, math.pi / 2))  # outside the FOV
    assert sideways.detections == ()


def test_odometry_drifts_slowly_and_gnss_is_centimetre_accurate():
    sim = ForkliftSimulator(SceneSpec(bounds=(-5, -20, 40, 20)))
    sim.reset(seed=4, start=(0.0, 0.0, 0.0))
    gnss = []
    for _ in range(250):
        obs = sim.drive(1.0, 0.05, 0.0, 0.0)
        if obs.gnss is not None:
            gnss.append(obs.gnss[0][:2] - np.array(sim.truth().vehicle.pose[:2]))
    truth = sim.truth().vehicle
    travelled = 25.0
    error = math.hypot(obs.odometry[0] - truth.x, obs.odometry[1] - truth.y)
    assert 0.0 < error < 0.05 * travelled
    assert np.std(np.array(gnss)) == pytest.approx(0.015, rel=0.35)


def test_lidar_sees_the_truck_bed_edge_at_its_height():
    truck = TruckSpec(edge_pose=PlanarPose(x=8.0, y=0.0, theta=0.0))
    sim = ForkliftSimulator(SceneSpec(bounds=(-5, -10, 25, 10), trucks=(truck,)))
    sim.reset(seed=0, start=(2.0, 0.0, 0.0))
    points, t_w_l = sim.lidar_scan()
    world = points @ t_w_l[:3, :3].T + t_w_l[:3, 3]
    top = world[np.abs(world[:, 2] - truck.bed_height) < 0.03]
    face = world[(np.abs(world[:, 0] - 8.0) < 0.03) & (world[:, 2] > 1.3)]
    assert len(top) > 50 and top[:, 0].min() >= 8.0 - 0.05
    assert len(face) > 10 and face[:, 2].max() <= truck.bed_height + 0.03


def test_snapshot_draws_vehicle_and_pallets_where_they_are():
    sim = ForkliftSimulator(default_scene())
    sim.reset(seed=0, start=(2.0, 0.0, 0.0))
    image = sim.snapshot()
    assert image.dtype == np.uint8 and image.shape == (200, 300, 3)
    res, (x0, _, _, y1) = sim.config.render_resolution, sim.scene.bounds

    def pixel(x: float, y: float) -> np.ndarray:
        return image[int((y1 - y) / res), int((x - x0) / res)]

    assert tuple(pixel(2.0, 0.0)) == (240, 200, 30)  # rear body, yellow
    assert pixel(10.6, 3.0)[0] > pixel(10.6, 3.0)[2] + 40  # pallet, brown
    other = sim.snapshot()
    sim.reset(seed=0, start=(2.0, -4.0, 0.0))
    assert not np.array_equal(other, sim.snapshot())


def test_same_seed_same_episode_and_errors_before_reset():
    sim = ForkliftSimulator()
    with pytest.raises(PlatformError, match="reset"):
        sim.step(np.zeros(5))
    runs = []
    for _ in range(2):
        sim.reset(seed=11, start=(2.0, 3.0, 0.0))
        for _ in range(30):
            obs = sim.step([0.08, 0.0, 0.01, 0.0, 0.0])
        runs.append((obs.odometry, [d.pose.position for d in obs.detections]))
    assert runs[0] == runs[1]
    with pytest.raises(ControlError, match="shape"):
        sim.step(np.zeros(4))
    with pytest.raises(ControlError, match="non-finite"):
        sim.step([np.nan, 0, 0, 0, 0])
