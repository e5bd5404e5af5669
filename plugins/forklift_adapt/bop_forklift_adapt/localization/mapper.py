"""Joint vehicle localization and pallet mapping with iSAM2 (paper section 4.1.1).

One factor graph holds the vehicle pose sequence ``X_0..X_k`` (``T_map_vehicle``) and
the global pallet poses ``P_e`` (``T_map_pallet``), all ``gtsam.Pose3``:

- a prior on ``X_0`` (the initial pose and its covariance);
- a ``BetweenFactorPose3(X_{k-1}, X_k)`` per odometry increment;
- a ``GPSFactor`` (or ``GPSFactorArm`` with the antenna lever arm) per GNSS fix;
- a ``BetweenFactorPose3(X_k, P_e)`` per associated detection, measuring
  ``T_vehicle_pallet = T_vehicle_camera @ T_camera_pallet`` with the detector's
  range-dependent covariance (diagonal in camera axes, rotated into the factor frame).

Data association (:mod:`~bop_forklift_adapt.localization.association`) uses the 6-DoF
innovation ``e = Log(P_e^-1 X_k z)`` with covariance ``S = J C J^T + R``, where ``C`` is
iSAM2's joint marginal covariance of ``(X_k, P_e)``, ``J = [Ad(z^-1), -I]`` and ``R`` the
detection covariance. Pallets are never dropped when they leave the field of view
(object permanence): a pallet keeps its estimate, which later odometry and GNSS keep
consistent, and is re-identified by the same gate when it is seen again.

Times are seconds, distances metres, angles radians. Covariances returned are in the
core order (position, rotation) and in the estimated pose's own frame (gtsam's right
perturbation ``T Exp(xi)``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import gtsam
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_core.geometry import Pose
from bop_forklift_adapt.localization.association import (
    AssociationDecision,
    associate_frame,
    chi_square_gate,
    mahalanobis_squared,
)
from bop_forklift_adapt.localization.gtsam_bridge import (
    camera_axes_covariance_to_pallet_frame,
    covariance_from_gtsam_order,
    covariance_to_gtsam_order,
    pose_from_gtsam,
    pose_to_gtsam,
)
from bop_forklift_adapt.localization.measurements import (
    GnssFix,
    MeasurementError,
    OdometryIncrement,
    PalletDetection,
    RangeDependentDetectionNoise,
    checked_covariance,
)


class PalletMapperConfig(BaseModel):
    """Settings of :class:`PalletMapper`.

    - ``detection_noise``: range-dependent detector noise used when a detection carries
      no covariance of its own.
    - ``gate_probability``: a correct association passes the chi-square gate (6 degrees
      of freedom) with this probability; 0.999 gives ``d^2 <= 22.5``.
    - ``candidate_radius_m``: only pallets this close (map frame, metres) to a detection's
      predicted position are tested with the Mahalanobis gate.
    - ``min_new_separation_m``: a detection outside every gate starts a new pallet only
      if no mapped pallet is closer than this (pallet centres cannot be closer).
    - ``min_observations_to_confirm``: a pallet is reported as confirmed once this many
      detections were associated with it (single false positives stay tentative).
    - ``max_detection_range_m``: detections farther from the camera are ignored.
    - ``time_tolerance_s``: largest difference between a measurement's timestamp and
      the time of the vehicle pose it is attached to.
    - ``relinearize_threshold`` / ``relinearize_skip``: iSAM2 relinearization settings.
    """

    model_config = ConfigDict(frozen=True)
    detection_noise: RangeDependentDetectionNoise = RangeDependentDetectionNoise()
    gate_probability: float = Field(default=0.999, gt=0.0, lt=1.0)
    candidate_radius_m: float = Field(default=2.0, gt=0.0)
    min_new_separation_m: float = Field(default=0.6, gt=0.0)
    min_observations_to_confirm: int = Field(default=2, ge=1)
    max_detection_range_m: float = Field(default=15.0, gt=0.0)
    time_tolerance_s: float = Field(default=0.02, ge=0.0)
    relinearize_threshold: float = Field(default=0.01, gt=0.0)
    relinearize_skip: int = Field(default=1, ge=1)


class MappedPallet(BaseModel):
    """One pallet of the map: its estimated ``T_map_pallet`` and bookkeeping.

    ``covariance`` (6, 6) in core order, pallet frame; ``observation_count`` counts the
    associated detections; ``first_seen_s`` / ``last_seen_s`` are pose timestamps;
    ``in_view`` is True when the latest camera frame observed it (a pallet out of view
    stays in the map with ``in_view=False``: object permanence).
    """

    model_config = ConfigDict(frozen=True)
    landmark_id: str
    label: str
    pose: Pose
    covariance: tuple[tuple[float, ...], ...]
    observation_count: int
    first_seen_s: float
    last_seen_s: float
    confirmed: bool
    in_view: bool


@dataclass(frozen=True)
class FrameReport:
    """What :meth:`PalletMapper.observe` did with one frame of measurements.

    ``pose_index`` / ``timestamp`` name the vehicle pose the measurements were attached
    to; ``decisions`` has one entry per detection (``landmark`` filled in for matched and
    new pallets); ``gnss_used`` says whether a GNSS factor was added.
    """

    pose_index: int
    timestamp: float
    decisions: list[AssociationDecision] = field(default_factory=list)
    gnss_used: bool = False

    @property
    def landmarks_observed(self) -> list[str]:
        """Ids of the pallets this frame's detections were associated with or started."""
        return [d.landmark for d in self.decisions if d.landmark is not None]


@dataclass
class _PalletBook:
    key: int
    label: str
    observation_count: int
    first_seen_s: float
    last_seen_s: float


def _vehicle_key(index: int) -> int:
    return gtsam.symbol("x", index)


def _pallet_key(index: int) -> int:
    return gtsam.symbol("p", index)


class PalletMapper:
    """Incremental iSAM2 estimator of the vehicle trajectory and the pallet map.

    Start it at the first vehicle pose, then per time step call :meth:`advance` with the
    odometry increment to the new pose and :meth:`observe` with the GNSS fix and the
    detections taken there (or :meth:`step` for both). Estimates are read with
    :meth:`trajectory`, :meth:`current_pose` and :meth:`pallet_map`.
    """

    def __init__(self, initial_pose: Pose, initial_covariance: Sequence[Sequence[float]]
                 | np.ndarray, timestamp: float, config: PalletMapperConfig | None = None):
        """``initial_pose`` is ``T_map_vehicle`` at ``timestamp`` (s); ``initial_covariance``
        (6, 6, core order, vehicle frame) its uncertainty."""
        self.config = config or PalletMapperConfig()
        self._gate = chi_square_gate(self.config.gate_probability)
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.config.relinearize_threshold)
        params.relinearizeSkip = self.config.relinearize_skip
        self._isam = gtsam.ISAM2(params)
        self._pending_factors = gtsam.NonlinearFactorGraph()
        self._pending_values = gtsam.Values()
        self._timestamps: list[float] = [float(timestamp)]
        self._pallets: dict[str, _PalletBook] = {}
        self._in_view: set[str] = set()
        self._last_pose = pose_to_gtsam(initial_pose)
        cov = np.array(checked_covariance(initial_covariance, 6, "initial pose covariance"))
        self._pending_factors.add(gtsam.PriorFactorPose3(
            _vehicle_key(0), self._last_pose,
            gtsam.noiseModel.Gaussian.Covariance(covariance_to_gtsam_order(cov))))
        self._pending_values.insert(_vehicle_key(0), self._last_pose)
        self._flush()

    # --- inputs -------------------------------------------------------------------------
    def advance(self, odometry: OdometryIncrement) -> int:
        """Add the vehicle pose reached by ``odometry``; returns its index.

        ``odometry.start_time`` must equal the current pose's time (within
        ``time_tolerance_s``); the new pose's time is ``odometry.end_time``.
        """
        now = self._timestamps[-1]
        if abs(odometry.start_time - now) > self.config.time_tolerance_s:
            raise MeasurementError(
                f"odometry.start_time {odometry.start_time:.3f} s does not match the current "
                f"pose time {now:.3f} s (pose {len(self._timestamps) - 1}); give increments "
                "that chain end to start")
        index = len(self._timestamps)
        increment = pose_to_gtsam(odometry.increment)
        noise = gtsam.noiseModel.Gaussian.Covariance(
            covariance_to_gtsam_order(odometry.covariance_matrix))
        self._pending_factors.add(gtsam.BetweenFactorPose3(
            _vehicle_key(index - 1), _vehicle_key(index), increment, noise))
        guess = self._last_pose.compose(increment)
        self._pending_values.insert(_vehicle_key(index), guess)
        self._last_pose = guess
        self._timestamps.append(float(odometry.end_time))
        return index

    def observe(self, gnss: GnssFix | None = None,
                detections: Sequence[PalletDetection] | None = None) -> FrameReport:
        """Attach a GNSS fix and one camera frame of detections to the current vehicle pose.

        ``detections=None`` means no camera frame (``in_view`` flags are kept); an empty
        list is a frame in which nothing was seen (every pallet is then out of view).
        Detections are associated jointly (one-to-one within the frame) with the
        Mahalanobis gate; matched and new pallets get a binary pose factor, rejected
        detections get none. Raises :class:`MeasurementError` when a timestamp is more
        than ``time_tolerance_s`` away from the current pose time.
        """
        index = len(self._timestamps) - 1
        now = self._timestamps[-1]
        if gnss is not None:
            self._check_time(gnss.timestamp, "gnss.timestamp", now, index)
            self._add_gnss(index, gnss)
        for i, detection in enumerate(detections or ()):
            self._check_time(detection.timestamp, f"detections[{i}].timestamp", now, index)
        self._flush()
        decisions: list[AssociationDecision] = []
        if detections is not None:
            decisions = self._associate_and_add(index, now, list(detections))
        self._flush()
        return FrameReport(pose_index=index, timestamp=now, decisions=decisions,
                           gnss_used=gnss is not None)

    def step(self, odometry: OdometryIncrement, gnss: GnssFix | None = None,
             detections: Sequence[PalletDetection] | None = None) -> FrameReport:
        """:meth:`advance` with ``odometry`` then :meth:`observe` at the new pose."""
        self.advance(odometry)
        return self.observe(gnss, detections)

    # --- outputs ------------------------------------------------------------------------
    @property
    def pose_count(self) -> int:
        """Number of vehicle poses in the graph."""
        return len(self._timestamps)

    def timestamps(self) -> list[float]:
        """Times (s) of the vehicle poses, in order."""
        return list(self._timestamps)

    def current_pose(self) -> Pose:
        """The latest vehicle pose estimate ``T_map_vehicle``."""
        return self.pose_at(self.pose_count - 1)

    def pose_at(self, index: int) -> Pose:
        """The smoothed estimate of vehicle pose ``index`` (negative counts from the end)."""
        self._flush()
        resolved = self._resolve_index(index)
        return pose_from_gtsam(self._isam.calculateEstimatePose3(_vehicle_key(resolved)))

    def pose_covariance(self, index: int = -1) -> np.ndarray:
        """Marginal (6, 6) covariance of vehicle pose ``index`` (core order, vehicle frame)."""
        self._flush()
        key = _vehicle_key(self._resolve_index(index))
        return covariance_from_gtsam_order(self._isam.marginalCovariance(key))

    def trajectory(self) -> list[Pose]:
        """All smoothed vehicle poses ``T_map_vehicle``, in time order."""
        self._flush()
        estimate = self._isam.calculateEstimate()
        return [pose_from_gtsam(estimate.atPose3(_vehicle_key(i)))
                for i in range(self.pose_count)]

    def pallet_map(self, confirmed_only: bool = True) -> list[MappedPallet]:
        """The mapped pallets (all, or only confirmed ones), in order of first sighting."""
        self._flush()
        result = []
        for landmark_id, book in self._pallets.items():
            confirmed = book.observation_count >= self.config.min_observations_to_confirm
            if confirmed_only and not confirmed:
                continue
            covariance = covariance_from_gtsam_order(self._isam.marginalCovariance(book.key))
            result.append(MappedPallet(
                landmark_id=landmark_id, label=book.label,
                pose=pose_from_gtsam(self._isam.calculateEstimatePose3(book.key)),
                covariance=tuple(tuple(float(x) for x in row) for row in covariance),
                observation_count=book.observation_count, first_seen_s=book.first_seen_s,
                last_seen_s=book.last_seen_s, confirmed=confirmed,
                in_view=landmark_id in self._in_view))
        return result

    # --- internals ----------------------------------------------------------------------
    def _resolve_index(self, index: int) -> int:
        resolved = index + self.pose_count if index < 0 else index
        if not 0 <= resolved < self.pose_count:
            raise MeasurementError(f"pose index {index} is out of range: the graph has "
                                   f"{self.pose_count} vehicle poses")
        return resolved

    def _check_time(self, stamp: float, name: str, now: float, index: int) -> None:
        if abs(stamp - now) > self.config.time_tolerance_s:
            raise MeasurementError(
                f"{name} {stamp:.3f} s is not the time of the current vehicle pose {index} "
                f"({now:.3f} s, tolerance {self.config.time_tolerance_s} s); call advance() "
                "with the odometry up to that time first")

    def _add_gnss(self, index: int, gnss: GnssFix) -> None:
        noise = gtsam.noiseModel.Gaussian.Covariance(gnss.covariance_matrix)
        position = np.array(gnss.position)
        lever = np.array(gnss.antenna_offset)
        if np.any(lever != 0.0):
            factor = gtsam.GPSFactorArm(_vehicle_key(index), position, lever, noise)
        else:
            factor = gtsam.GPSFactor(_vehicle_key(index), position, noise)
        self._pending_factors.add(factor)

    def _flush(self) -> None:
        if self._pending_factors.size() == 0 and self._pending_values.size() == 0:
            return
        self._isam.update(self._pending_factors, self._pending_values)
        self._pending_factors = gtsam.NonlinearFactorGraph()
        self._pending_values = gtsam.Values()
        self._last_pose = self._isam.calculateEstimatePose3(
            _vehicle_key(len(self._timestamps) - 1))

    def _associate_and_add(self, index: int, now: float,
                           detections: list[PalletDetection]) -> list[AssociationDecision]:
        vehicle_key = _vehicle_key(index)
        vehicle = self._isam.calculateEstimatePose3(vehicle_key)
        usable = [i for i, d in enumerate(detections)
                  if d.range_m <= self.config.max_detection_range_m]
        measured = {i: pose_to_gtsam(detections[i].pose_in_vehicle) for i in usable}
        noise = {i: camera_axes_covariance_to_pallet_frame(
                     detections[i].camera_covariance(self.config.detection_noise),
                     detections[i].pose_in_camera) for i in usable}
        ids = list(self._pallets)
        estimates = {lid: self._isam.calculateEstimatePose3(self._pallets[lid].key)
                     for lid in ids}
        lm_xyz = np.array([estimates[lid].translation() for lid in ids]).reshape(-1, 3)
        world = {i: vehicle.compose(measured[i]) for i in usable}
        det_xyz = np.array([world[i].translation() for i in usable]).reshape(-1, 3)
        d2 = np.full((len(usable), len(ids)), np.inf)
        for row, i in enumerate(usable):
            for col, lid in enumerate(ids):
                if self._pallets[lid].label != detections[i].label:
                    continue
                if np.linalg.norm(lm_xyz[col] - det_xyz[row]) > self.config.candidate_radius_m:
                    continue
                d2[row, col] = self._innovation_distance(
                    vehicle_key, self._pallets[lid].key, world[i], measured[i], noise[i],
                    estimates[lid])
        frame = associate_frame(d2, det_xyz, lm_xyz, ids, self._gate,
                                self.config.min_new_separation_m)
        decisions: dict[int, AssociationDecision] = {}
        self._in_view = set()
        for row, decision in enumerate(frame):
            i = usable[row]
            decision = replace(decision, detection_index=i)
            if decision.outcome == "rejected":
                decisions[i] = decision
                continue
            landmark_id = decision.landmark or self._start_pallet(world[i], detections[i], now)
            book = self._pallets[landmark_id]
            if decision.outcome == "matched":
                book.observation_count += 1
                book.last_seen_s = now
            self._pending_factors.add(gtsam.BetweenFactorPose3(
                vehicle_key, book.key, measured[i],
                gtsam.noiseModel.Gaussian.Covariance(noise[i])))
            self._in_view.add(landmark_id)
            decisions[i] = replace(decision, landmark=landmark_id)
        for i, detection in enumerate(detections):
            if i not in decisions:
                decisions[i] = AssociationDecision(
                    i, "rejected", None, None,
                    f"range {detection.range_m:.1f} m beyond max_detection_range_m "
                    f"{self.config.max_detection_range_m} m")
        return [decisions[i] for i in range(len(detections))]

    def _innovation_distance(self, vehicle_key: int, pallet_key: int, world: gtsam.Pose3,
                             measured: gtsam.Pose3, noise: np.ndarray,
                             pallet: gtsam.Pose3) -> float:
        """Squared Mahalanobis distance of ``Log(P^-1 X z)`` under the joint marginal."""
        innovation = gtsam.Pose3.Logmap(pallet.between(world))
        joint = self._isam.jointMarginalCovariance([vehicle_key, pallet_key]).fullMatrix()
        jacobian = np.hstack([measured.inverse().AdjointMap(), -np.eye(6)])
        covariance = jacobian @ joint @ jacobian.T + noise
        return mahalanobis_squared(innovation, 0.5 * (covariance + covariance.T))

    def _start_pallet(self, world: gtsam.Pose3, detection: PalletDetection, now: float) -> str:
        landmark_id = f"pallet_{len(self._pallets)}"
        key = _pallet_key(len(self._pallets))
        self._pallets[landmark_id] = _PalletBook(key=key, label=detection.label,
                                                 observation_count=1, first_seen_s=now,
                                                 last_seen_s=now)
        self._pending_values.insert(key, world)
        return landmark_id
