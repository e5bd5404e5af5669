"""iSAM2 localization and pallet mapping on a synthetic forklift drive (paper section 4.1.1).

The generator below is independent of the mapper: a vehicle drives two laps of a
stadium-shaped loop past pallets (two of them 1.0 m apart), with biased, noisy wheel
odometry, RTK-GNSS with an outage, and a forward camera detector whose noise grows with
range, with a field of view, misses and a few false positives. The true pallet of every
detection is recorded so the tests can check the data association the mapper made.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest
from bop_forklift_adapt.localization import (
    GnssFix,
    MeasurementError,
    OdometryIncrement,
    PalletDetection,
    PalletMapper,
    PalletMapperConfig,
    RangeDependentDetectionNoise,
    associate_frame,
    chi_square_gate,
    localization_error,
    mahalanobis_squared,
    pallet_map_error,
)
from bop_forklift_adapt.localization.gtsam_bridge import (
    camera_axes_covariance_to_pallet_frame,
    covariance_from_gtsam_order,
)
from scipy.spatial.transform import Rotation

from bop_core.errors import BopError
from bop_core.geometry import Pose, PoseEstimate

PALLET_HALF_HEIGHT_M = 0.072
#: T_vehicle_camera: camera 1.2 m ahead of the rear body origin, 1.5 m up, looking forward
#: (camera z = vehicle x, camera x = -vehicle y, camera y = -vehicle z).
CAMERA_EXTRINSIC = Pose.from_rotation(
    Rotation.from_matrix(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])),
    (1.2, 0.0, 1.5))
HALF_FOV_RAD = np.radians(45.0)
MAX_RANGE_M = 12.0
NOISE = RangeDependentDetectionNoise()


def planar_pose(x: float, y: float, yaw: float, z: float = 0.0) -> Pose:
    return Pose.from_rotation(Rotation.from_euler("z", yaw), (x, y, z))


def stadium_pose(s: float, straight: float = 20.0, radius: float = 6.0) -> Pose:
    """Pose at arc length ``s`` along a counter-clockwise stadium loop starting at the origin."""
    lap = 2 * straight + 2 * np.pi * radius
    s = s % lap
    if s < straight:
        return planar_pose(s, 0.0, 0.0)
    s -= straight
    arc = np.pi * radius
    if s < arc:
        angle = s / radius
        return planar_pose(straight + radius * np.sin(angle), radius - radius * np.cos(angle),
                           angle)
    s -= arc
    if s < straight:
        return planar_pose(straight - s, 2 * radius, np.pi)
    angle = (s - straight) / radius
    return planar_pose(-radius * np.sin(angle), radius + radius * np.cos(angle), np.pi + angle)


#: True pallets: outside the loop along both straights, facing the track; "near_a" and
#: "near_b" stand side by side with 1.0 m between centres (0.2 m gap for 0.8 m wide pallets).
TRUE_PALLETS = {
    "south_1": planar_pose(8.0, -3.5, np.pi / 2, PALLET_HALF_HEIGHT_M),
    "near_a": planar_pose(13.0, -3.2, np.pi / 2, PALLET_HALF_HEIGHT_M),
    "near_b": planar_pose(14.0, -3.2, np.pi / 2, PALLET_HALF_HEIGHT_M),
    "south_2": planar_pose(19.0, -4.0, np.pi / 2 + 0.2, PALLET_HALF_HEIGHT_M),
    "north_1": planar_pose(14.0, 15.5, -np.pi / 2, PALLET_HALF_HEIGHT_M),
    "north_2": planar_pose(5.0, 15.8, -np.pi / 2 - 0.15, PALLET_HALF_HEIGHT_M),
}


@dataclass
class Frame:
    odometry: OdometryIncrement
    gnss: GnssFix | None
    detections: list[PalletDetection]
    truth_names: list[str | None]  # None marks a false positive


@dataclass
class Drive:
    initial_pose: Pose
    initial_covariance: np.ndarray
    true_poses: list[Pose]
    frames: list[Frame] = field(default_factory=list)


def perturb(pose: Pose, position_std: np.ndarray, rotation_std: np.ndarray,
            rng: np.random.Generator) -> Pose:
    """Position noise along the parent axes, rotation noise about the parent axes at the origin."""
    rotation = Rotation.from_rotvec(rng.normal(0.0, rotation_std)) * pose.rotation
    return Pose.from_rotation(rotation, pose.translation + rng.normal(0.0, position_std))


def simulate_drive(seed: int, laps: float = 2.0, step_m: float = 0.5,
                   gnss_outage_m: tuple[float, float] = (60.0, 85.0)) -> Drive:
    """Drive ``laps`` laps at 1 m/s with a pose every ``step_m`` metres (and seconds).

    Odometry over-reads distance by 1 % and turns 0.002 rad per metre too far (plus white
    noise); GNSS (2 cm) comes once per metre except during the outage (arc length in
    metres); false positives appear at 40 m and 100 m.
    """
    rng = np.random.default_rng(seed)
    lap = 40.0 + 2 * np.pi * 6.0
    steps = int(laps * lap / step_m)
    truth = [stadium_pose(i * step_m) for i in range(steps + 1)]
    initial_std = np.array([0.05, 0.05, 0.01, 0.005, 0.005, 0.02])
    initial = perturb(truth[0], initial_std[:3], initial_std[3:], rng)
    drive = Drive(initial_pose=initial, initial_covariance=np.diag(initial_std**2),
                  true_poses=truth)
    # What the mapper is told about the odometry noise: white noise plus room for the bias.
    odo_std = np.array([0.03 * np.sqrt(step_m), 0.03 * np.sqrt(step_m),
                        0.006 * np.sqrt(step_m) + 0.002 * step_m])
    gnss_every = max(1, round(1.0 / step_m))
    false_positive_steps = {round(40.0 / step_m), round(100.0 / step_m)}
    for k in range(1, steps + 1):
        travelled = k * step_m
        true_increment = truth[k].relative_to(truth[k - 1])
        dx, dy, _ = true_increment.translation
        dyaw = true_increment.rotation.as_euler("zyx")[0]
        noisy = (1.01 * dx + rng.normal(0, 0.02 * np.sqrt(step_m)),
                 dy + rng.normal(0, 0.02 * np.sqrt(step_m)),
                 dyaw + 0.002 * step_m + rng.normal(0, 0.005 * np.sqrt(step_m)))
        time = k * step_m
        odometry = OdometryIncrement.from_planar(time - step_m, time, *noisy,
                                                 planar_covariance=np.diag(odo_std**2))
        gnss = None
        if k % gnss_every == 0 and not gnss_outage_m[0] <= travelled < gnss_outage_m[1]:
            gnss = GnssFix(timestamp=time, covariance=np.eye(3) * 0.02**2,
                           position=truth[k].translation + rng.normal(0, 0.02, 3))
        detections, names = [], []
        camera = truth[k] @ CAMERA_EXTRINSIC
        for name, pallet in TRUE_PALLETS.items():
            in_camera = pallet.relative_to(camera)
            depth = in_camera.translation[2]
            bearing = np.arctan2(in_camera.translation[0], depth)
            range_m = float(np.linalg.norm(in_camera.translation))
            if depth <= 0 or abs(bearing) > HALF_FOV_RAD or range_m > MAX_RANGE_M:
                continue
            if rng.random() < 0.1:  # detector miss
                continue
            std = NOISE.standard_deviations(range_m)
            detections.append(PalletDetection(timestamp=time, camera_extrinsic=CAMERA_EXTRINSIC,
                                              pose_in_camera=perturb(in_camera, std[:3], std[3:],
                                                                     rng)))
            names.append(name)
        if k in false_positive_steps:
            fake = Pose.from_rotation(Rotation.from_euler("y", rng.uniform(-1, 1)),
                                      (rng.uniform(-2, 2), 0.5, 7.0))
            detections.append(PalletDetection(timestamp=time, pose_in_camera=fake,
                                              camera_extrinsic=CAMERA_EXTRINSIC))
            names.append(None)
        drive.frames.append(Frame(odometry, gnss, detections, names))
    return drive


def dead_reckoning(drive: Drive) -> list[Pose]:
    poses = [drive.initial_pose]
    for frame in drive.frames:
        poses.append(poses[-1] @ frame.odometry.increment)
    return poses


@dataclass
class MappingRun:
    drive: Drive
    mapper: PalletMapper
    reports: list


def run_mapper(drive: Drive, config: PalletMapperConfig | None = None) -> MappingRun:
    mapper = PalletMapper(drive.initial_pose, drive.initial_covariance, 0.0, config)
    reports = [mapper.step(f.odometry, f.gnss, f.detections) for f in drive.frames]
    return MappingRun(drive, mapper, reports)


@pytest.fixture(scope="module")
def mapped() -> MappingRun:
    return run_mapper(simulate_drive(seed=7))


def truth_to_landmarks(run: MappingRun) -> dict[str | None, set[str]]:
    """Which landmark ids each true pallet's detections were associated with."""
    seen: dict[str | None, set[str]] = {}
    for frame, report in zip(run.drive.frames, run.reports, strict=True):
        for name, decision in zip(frame.truth_names, report.decisions, strict=True):
            if decision.landmark is not None:
                seen.setdefault(name, set()).add(decision.landmark)
    return seen


# --- accuracy ------------------------------------------------------------------------------
def test_isam2_trajectory_beats_dead_reckoning(mapped: MappingRun) -> None:
    truth = mapped.drive.true_poses
    smoothed = localization_error(mapped.mapper.trajectory(), truth)
    drifted = localization_error(dead_reckoning(mapped.drive), truth)
    assert drifted.ate_rmse_m > 1.0  # the biased odometry really drifts
    assert smoothed.ate_rmse_m < 0.07  # includes a 25 m GNSS outage
    assert smoothed.ate_rmse_m < drifted.ate_rmse_m / 20
    assert smoothed.max_yaw_error_rad < np.radians(2.0)


def test_pallet_map_is_centimetre_accurate_without_duplicates(mapped: MappingRun) -> None:
    estimated = {p.landmark_id: p.pose for p in mapped.mapper.pallet_map()}
    error = pallet_map_error(estimated, TRUE_PALLETS)
    assert error.missed == [] and error.spurious == []
    assert len(estimated) == len(TRUE_PALLETS)
    assert error.mean_position_error_m < 0.04
    assert error.max_position_error_m < 0.08
    assert error.max_yaw_error_rad < np.radians(1.5)


def test_map_covariance_reflects_the_error(mapped: MappingRun) -> None:
    for pallet in mapped.mapper.pallet_map():
        position_std = np.sqrt(np.diag(np.array(pallet.covariance))[:3])
        assert np.all(position_std < 0.05)
        assert np.all(position_std > 0.001)


# --- data association ----------------------------------------------------------------------
def test_each_true_pallet_keeps_one_landmark_and_nearby_pallets_stay_apart(
        mapped: MappingRun) -> None:
    seen = truth_to_landmarks(mapped)
    for name in TRUE_PALLETS:
        assert len(seen[name]) == 1, f"{name} was split into {seen[name]}"
    owners = [next(iter(seen[name])) for name in TRUE_PALLETS]
    assert len(set(owners)) == len(owners)  # no two true pallets merged
    assert seen["near_a"] != seen["near_b"]
    # Frames that saw both neighbours assigned them to different landmarks.
    both = 0
    for frame, report in zip(mapped.drive.frames, mapped.reports, strict=True):
        ids = {n: d.landmark for n, d in zip(frame.truth_names, report.decisions, strict=True)}
        if "near_a" in ids and "near_b" in ids:
            both += 1
            assert ids["near_a"] != ids["near_b"]
    assert both >= 3


def test_pallet_is_reidentified_after_leaving_the_field_of_view(mapped: MappingRun) -> None:
    landmark = next(iter(truth_to_landmarks(mapped)["south_2"]))
    observed_at = [r.timestamp for r in mapped.reports if landmark in r.landmarks_observed]
    gaps = np.diff(observed_at)
    assert gaps.max() > 50.0, "the pallet should be out of view for most of a lap (s)"
    pallet = next(p for p in mapped.mapper.pallet_map() if p.landmark_id == landmark)
    assert pallet.first_seen_s < observed_at[int(np.argmax(gaps)) + 1] <= pallet.last_seen_s
    assert pallet.observation_count == len(observed_at)


def test_out_of_view_pallets_stay_in_the_map() -> None:
    drive = simulate_drive(seed=3, laps=0.45)  # along the south straight and into the bend
    run = run_mapper(drive)
    pallets = {p.landmark_id: p for p in run.mapper.pallet_map()}
    south_1 = next(iter(truth_to_landmarks(run)["south_1"]))
    assert south_1 in pallets and not pallets[south_1].in_view
    error = pallet_map_error({south_1: pallets[south_1].pose},
                             {"south_1": TRUE_PALLETS["south_1"]})
    assert error.max_position_error_m < 0.08


def test_false_positives_stay_tentative(mapped: MappingRun) -> None:
    ghosts = truth_to_landmarks(mapped).get(None, set())
    confirmed = {p.landmark_id for p in mapped.mapper.pallet_map()}
    tentative = {p.landmark_id for p in mapped.mapper.pallet_map(confirmed_only=False)}
    assert len(ghosts) == 2, "each of the two false positives starts a tentative pallet"
    assert ghosts <= tentative - confirmed


def _mapped_single_pallet(truth: Pose) -> tuple[PalletMapper, Pose]:
    """A mapper that saw one pallet three times from a fixed, GNSS-anchored pose."""
    rng = np.random.default_rng(11)
    vehicle = planar_pose(0.0, 0.0, 0.0)
    mapper = PalletMapper(vehicle, np.diag([1e-4] * 3 + [1e-5] * 3), 0.0)
    for k in range(1, 4):
        odometry = OdometryIncrement.from_planar(k - 1.0, float(k), 0.0, 0.0, 0.0,
                                                 np.diag([1e-4, 1e-4, 1e-5]))
        in_camera = truth.relative_to(vehicle @ CAMERA_EXTRINSIC)
        std = NOISE.standard_deviations(float(np.linalg.norm(in_camera.translation)))
        detection = PalletDetection(timestamp=float(k), camera_extrinsic=CAMERA_EXTRINSIC,
                                    pose_in_camera=perturb(in_camera, std[:3], std[3:], rng))
        report = mapper.step(odometry, GnssFix(timestamp=float(k), position=(0, 0, 0),
                                               covariance=np.eye(3) * 1e-4), [detection])
        assert report.decisions[0].outcome in ("new", "matched")
    return mapper, vehicle


def _detect_at(mapper: PalletMapper, vehicle: Pose, pallet: Pose, time: float):
    mapper.advance(OdometryIncrement.from_planar(time - 1.0, time, 0.0, 0.0, 0.0,
                                                 np.diag([1e-4, 1e-4, 1e-5])))
    in_camera = pallet.relative_to(vehicle @ CAMERA_EXTRINSIC)
    return mapper.observe(None, [PalletDetection(timestamp=time, pose_in_camera=in_camera,
                                                 camera_extrinsic=CAMERA_EXTRINSIC)])


def test_mahalanobis_gate_rejects_a_wrong_association_and_keeps_the_map() -> None:
    truth = planar_pose(6.0, 0.5, np.pi, PALLET_HALF_HEIGHT_M)
    mapper, vehicle = _mapped_single_pallet(truth)
    before = mapper.pallet_map()[0]
    shifted = planar_pose(6.0, 0.85, np.pi, PALLET_HALF_HEIGHT_M)  # 0.35 m to the side
    decision = _detect_at(mapper, vehicle, shifted, 4.0).decisions[0]
    assert decision.outcome == "rejected"
    assert decision.distance_squared is not None
    assert decision.distance_squared > chi_square_gate(0.999)
    assert "not a new pallet" in decision.reason
    after = mapper.pallet_map(confirmed_only=False)
    assert len(after) == 1
    assert after[0].observation_count == before.observation_count
    assert after[0].pose.is_close(before.pose, atol_m=1e-3, atol_rad=1e-3)
    # A turned pallet at the same place is also outside the gate (6-DoF innovation).
    turned = planar_pose(6.0, 0.5, np.pi + 0.5, PALLET_HALF_HEIGHT_M)
    assert _detect_at(mapper, vehicle, turned, 5.0).decisions[0].outcome == "rejected"
    # The correct pallet still associates, and one well away starts a new pallet.
    assert _detect_at(mapper, vehicle, truth, 6.0).decisions[0].landmark == before.landmark_id
    far = planar_pose(6.0, -2.5, np.pi, PALLET_HALF_HEIGHT_M)
    assert _detect_at(mapper, vehicle, far, 7.0).decisions[0].outcome == "new"


def test_assignment_is_one_to_one_within_a_frame() -> None:
    positions = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    # Both detections prefer landmark a; the joint optimum gives b to the second one.
    d2 = np.array([[1.0, 9.0], [2.0, 3.0]])
    decisions = associate_frame(d2, positions, positions, ["a", "b"], gate=12.6,
                                min_new_separation_m=0.6)
    assert [d.landmark for d in decisions] == ["a", "b"]
    # A duplicate detection of one pallet is rejected rather than merged or started anew.
    duplicate = associate_frame(np.array([[1.0], [2.0]]), positions[[0, 0]], positions[:1],
                                ["a"], gate=12.6, min_new_separation_m=0.6)
    assert [d.outcome for d in duplicate] == ["matched", "rejected"]
    assert "duplicate" in duplicate[1].reason


def test_mahalanobis_distance_matches_the_definition() -> None:
    rng = np.random.default_rng(0)
    basis = rng.normal(size=(6, 6))
    covariance = basis @ basis.T + 0.1 * np.eye(6)
    innovation = rng.normal(size=6)
    expected = innovation @ np.linalg.inv(covariance) @ innovation
    assert mahalanobis_squared(innovation, covariance) == pytest.approx(expected, rel=1e-9)
    with pytest.raises(MeasurementError):
        mahalanobis_squared(innovation, -covariance)


# --- measurement models --------------------------------------------------------------------
def test_detection_noise_grows_linearly_with_range() -> None:
    near = NOISE.standard_deviations(2.0)
    far = NOISE.standard_deviations(10.0)
    slope = (far - near) / 8.0
    assert np.allclose(slope, NOISE.position_std_per_m + NOISE.rotation_std_per_m)
    assert np.all(far > near)


def test_detection_covariance_is_rotated_into_the_pallet_frame() -> None:
    pallet_in_camera = Pose.from_rotation(Rotation.from_euler("y", np.pi / 2), (0.0, 0.0, 8.0))
    camera_cov = NOISE.camera_covariance(pallet_in_camera)
    sigma = covariance_from_gtsam_order(
        camera_axes_covariance_to_pallet_frame(camera_cov, pallet_in_camera))
    position = sigma[:3, :3]
    assert np.allclose(np.linalg.eigvalsh(position), np.sort(np.diag(camera_cov)[:3]))
    # The camera depth axis (largest variance) is the pallet's -x axis after this rotation.
    depth_in_pallet = pallet_in_camera.rotation.inv().apply([0.0, 0.0, 1.0])
    largest = np.linalg.eigh(position)[1][:, -1]
    assert abs(abs(largest @ depth_in_pallet) - 1.0) < 1e-9


def test_planar_odometry_lifts_to_se3() -> None:
    odometry = OdometryIncrement.from_planar(0.0, 0.5, 0.4, 0.1, 0.2,
                                             np.diag([1e-4, 4e-4, 9e-4]))
    assert np.allclose(odometry.increment.translation, [0.4, 0.1, 0.0])
    assert odometry.increment.rotation.as_euler("zyx")[0] == pytest.approx(0.2)
    cov = odometry.covariance_matrix
    assert cov[0, 0] == pytest.approx(1e-4) and cov[1, 1] == pytest.approx(4e-4)
    assert cov[5, 5] == pytest.approx(9e-4) and cov[2, 2] > 0


def test_gnss_lever_arm_is_honoured() -> None:
    """A fix of an antenna 1 m behind and 2 m above the origin places the vehicle correctly."""
    truth = planar_pose(3.0, 4.0, np.pi / 2)
    lever = np.array([-1.0, 0.0, 2.0])
    mapper = PalletMapper(planar_pose(2.0, 3.0, np.pi / 2), np.diag([4.0] * 3 + [1e-4] * 3),
                          0.0)
    antenna = truth.transform_points(lever)
    mapper.observe(GnssFix(timestamp=0.0, position=antenna, covariance=np.eye(3) * 1e-4,
                           antenna_offset=lever))
    assert np.allclose(mapper.current_pose().translation, truth.translation, atol=0.02)


# --- bad input -----------------------------------------------------------------------------
def test_measurement_timestamps_must_match_the_pose() -> None:
    mapper = PalletMapper(Pose.identity(), np.eye(6) * 1e-4, 0.0)
    with pytest.raises(MeasurementError, match="gnss.timestamp"):
        mapper.observe(GnssFix(timestamp=3.0, position=(0, 0, 0), covariance=np.eye(3)))
    odometry = OdometryIncrement.from_planar(1.0, 2.0, 1.0, 0.0, 0.0, np.eye(3) * 1e-4)
    with pytest.raises(MeasurementError, match="start_time"):
        mapper.advance(odometry)
    detection = PalletDetection(timestamp=0.5, pose_in_camera=planar_pose(0, 0, 0, 5.0),
                                camera_extrinsic=CAMERA_EXTRINSIC)
    with pytest.raises(MeasurementError, match=r"detections\[0\]"):
        mapper.observe(None, [detection])


def test_malformed_covariances_are_rejected_with_bop_errors() -> None:
    with pytest.raises(MeasurementError, match="positive definite"):
        GnssFix(timestamp=0.0, position=(0, 0, 0), covariance=np.zeros((3, 3)))
    with pytest.raises(MeasurementError, match="symmetric"):
        OdometryIncrement(start_time=0, end_time=1, increment=Pose.identity(),
                          covariance=np.eye(6) + np.eye(6, k=1))
    with pytest.raises(MeasurementError, match="after"):
        OdometryIncrement(start_time=1, end_time=1, increment=Pose.identity(),
                          covariance=np.eye(6))
    with pytest.raises(BopError):
        RangeDependentDetectionNoise(position_std_at_zero_m=(0.0, 0.01, 0.01))


# --- evaluation ----------------------------------------------------------------------------
def test_localization_error_against_known_offsets() -> None:
    truth = [stadium_pose(3.0 * i) for i in range(10)]
    shifted = [Pose.from_rotation(p.rotation, p.translation + [0.3, -0.4, 0.0]) for p in truth]
    error = localization_error(shifted, truth)
    assert error.ate_rmse_m == pytest.approx(0.5)
    assert error.max_yaw_error_rad == pytest.approx(0.0, abs=1e-12)
    moved = [planar_pose(0.0, 0.0, 0.7) @ p for p in truth]
    assert localization_error(moved, truth).ate_rmse_m > 1.0
    aligned = localization_error(moved, truth, align=True)
    assert aligned.ate_rmse_m < 1e-9 and aligned.max_yaw_error_rad < 1e-9


def test_pallet_map_error_wraps_yaw_and_reports_missed_and_spurious() -> None:
    truth = {"a": planar_pose(0, 0, np.pi - 0.01), "b": planar_pose(5, 0, 0)}
    estimated = {"p0": planar_pose(0.03, 0.04, -np.pi + 0.02), "p1": planar_pose(9, 9, 0)}
    error = pallet_map_error(estimated, truth)
    assert [(p.truth_name, p.estimate_name) for p in error.pallets] == [("a", "p0")]
    assert error.pallets[0].position_error_m == pytest.approx(0.05)
    assert error.pallets[0].yaw_error_rad == pytest.approx(0.03)
    assert error.missed == ["b"] and error.spurious == ["p1"]
    flipped = pallet_map_error({"p0": planar_pose(0, 0, 0.02)}, {"a": truth["a"]},
                               yaw_period_rad=np.pi)
    assert flipped.pallets[0].yaw_error_rad == pytest.approx(0.03)


def test_detection_from_pose_estimate_uses_its_covariance_in_the_gate() -> None:
    truth = planar_pose(6.0, 0.5, np.pi, PALLET_HALF_HEIGHT_M)
    mapper, vehicle = _mapped_single_pallet(truth)
    shifted = planar_pose(6.0, 0.85, np.pi, PALLET_HALF_HEIGHT_M)
    in_camera = shifted.relative_to(vehicle @ CAMERA_EXTRINSIC)
    exact = PoseEstimate(pose=in_camera, frame="camera", track_id="t7", timestamp=4.0)
    assert PalletDetection.from_pose_estimate(exact, CAMERA_EXTRINSIC).covariance is None
    # A detector that says it is this uncertain (0.5 m) makes the shifted pallet plausible.
    vague = PoseEstimate.with_standard_deviations(in_camera, "camera", "t7", 4.0,
                                                  position_std_m=0.5, rotation_std_rad=0.1)
    detection = PalletDetection.from_pose_estimate(vague, CAMERA_EXTRINSIC)
    assert detection.covariance is not None and detection.label == "pallet"
    mapper.advance(OdometryIncrement.from_planar(3.0, 4.0, 0.0, 0.0, 0.0,
                                                 np.diag([1e-4, 1e-4, 1e-5])))
    assert mapper.observe(None, [detection]).decisions[0].outcome == "matched"
