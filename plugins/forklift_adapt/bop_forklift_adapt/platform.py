"""The forklift as a :class:`~bop_core.protocols.Platform`: simulator, perception, prior.

- :class:`MappedPalletPerception` (the platform's Perception): every control period it
  feeds the simulator's wheel odometry, RTK-GNSS fix and stereo pallet detections into the
  iSAM2 :class:`~bop_forklift_adapt.localization.PalletMapper`, and reports each mapped
  pallet as ``T_vehicle_pallet`` in the rear-axle vehicle frame ``base_link`` (x forward,
  y left, z up, on the ground), with the mapper's landmark id as ``track_id``. Pallets
  that left the camera's view stay reported (object permanence).
- :class:`ForkliftPlatform`: ``reset`` / ``observe`` / ``apply`` / ``stop`` over a
  :class:`~bop_forklift_adapt.sim.simulator.ForkliftSimulator`, its control prior
  (eqs. 8-11), the augmentation projection (:mod:`bop_forklift_adapt.augment`) and
  :meth:`ForkliftPlatform.evaluate_state`, the true task-level state for execution checks.

Task-level state (:func:`symbolic_state`): a sorted tuple of atoms as text over the
*places* of the scene: every storage location, every truck slot and the start site of
every pallet (``site_<pallet id>``). Atoms are ``(forklift_at <place>)`` when the fork tip
is within ``at_radius_m`` of the place's entry face and heads toward it within
``at_heading_rad``, ``(loaded_pallet <pallet>)`` while the forks carry it,
``(at <pallet> <place>)`` when it rests within ``place_radius_m`` of the place's pallet
frame, and ``(misplaced <pallet>)`` when it rests anywhere else.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_core.data.demonstration import Demonstration
from bop_core.errors import PerceptionError, PlatformError
from bop_core.geometry import Pose, PoseEstimate
from bop_forklift_adapt.control.prior import ForkliftControlPrior
from bop_forklift_adapt.localization.mapper import PalletMapper, PalletMapperConfig
from bop_forklift_adapt.localization.measurements import (
    GnssFix,
    OdometryIncrement,
    PalletDetection,
)
from bop_forklift_adapt.sim.detector import camera_matrix
from bop_forklift_adapt.sim.planar import Planar, planar_of_matrix, pose_of_matrix, relative
from bop_forklift_adapt.sim.simulator import ForkliftObservation, ForkliftSimulator
from bop_forklift_adapt.sim.vehicle import VehicleState
from bop_forklift_adapt.world import PlanarPose, SceneSpec, heading_difference

PLATFORM_NAME = "forklift-adapt"
VEHICLE_FRAME = "base_link"


class StateThresholds(BaseModel):
    """Distances (m) and angles (rad) that decide the task-level atoms."""

    model_config = ConfigDict(frozen=True)
    at_radius_m: float = Field(default=3.5, gt=0)
    at_heading_rad: float = Field(default=math.radians(50.0), gt=0)
    place_radius_m: float = Field(default=0.5, gt=0)


def scene_places(scene: SceneSpec) -> dict[str, PlanarPose]:
    """Place id -> the pallet frame of a pallet standing there (world, ground plane)."""
    places = {f"site_{p.id}": p.pose for p in scene.pallets}
    places.update({loc.id: loc.pose for loc in scene.locations})
    for truck in scene.trucks:
        for index, slot in enumerate(truck.slot_ids()):
            places[slot] = truck.slot_pose(index)
    return places


def nearest_place(places: dict[str, PlanarPose], x: float, y: float) -> tuple[str, float]:
    """The place whose pallet frame is closest to ``(x, y)`` and the distance (m)."""
    best = min(places, key=lambda k: math.hypot(places[k].x - x, places[k].y - y))
    return best, math.hypot(places[best].x - x, places[best].y - y)


def forklift_place(simulator: ForkliftSimulator, places: dict[str, PlanarPose],
                   thresholds: StateThresholds) -> str | None:
    """The place the forklift stands at (module docstring), or None."""
    tip = simulator.fork_tip()
    candidates = []
    for name, pose in places.items():
        in_face = relative(tip[:3], pose.tuple)  # fork tip in the place's pallet frame
        distance = math.hypot(in_face[0], in_face[1])
        if in_face[0] < 1.3 and distance <= thresholds.at_radius_m and \
                abs(heading_difference(tip[2], pose.theta)) <= thresholds.at_heading_rad:
            candidates.append((distance, name))
    return min(candidates)[1] if candidates else None


def symbolic_state(simulator: ForkliftSimulator, thresholds: StateThresholds | None = None
                   ) -> tuple[str, ...]:
    """The true task-level state of the simulator (module docstring), sorted atoms."""
    limits = thresholds or StateThresholds()
    places = scene_places(simulator.scene)
    atoms = []
    at = forklift_place(simulator, places, limits)
    if at is not None:
        atoms.append(f"(forklift_at {at})")
    for body in simulator.pallets:
        if body.carried:
            atoms.append(f"(loaded_pallet {body.id})")
            continue
        x, y, _ = planar_of_matrix(body.pose)
        place, distance = nearest_place(places, x, y)
        atoms.append(f"(at {body.id} {place})" if distance <= limits.place_radius_m
                     else f"(misplaced {body.id})")
    return tuple(sorted(atoms))


def _planar_odometry_covariance(distance: float, turn: float) -> np.ndarray:
    """Per-increment odometry covariance (x m, y m, yaw rad): 2 % of the distance plus a
    floor, yaw 1 % of distance and turn (the encoders' scale and bias errors)."""
    position = 0.002 + 0.02 * distance
    yaw = 0.002 + 0.01 * (distance + abs(turn))
    return np.diag([position**2, position**2, yaw**2])


class MappedPalletPerception:
    """Perception over the stereo detector and the iSAM2 pallet mapper (module docstring).

    Call :meth:`restart` after the simulator's ``reset`` and :meth:`update` after every
    control period (the platform does both).
    """

    def __init__(self, simulator: ForkliftSimulator | None = None,
                 config: PalletMapperConfig | None = None):
        self.sim = simulator or ForkliftSimulator()
        self.config = config or PalletMapperConfig()
        extrinsic = camera_matrix((0.0, 0.0, 0.0), self.sim.config.detector)
        self.camera_extrinsic = pose_of_matrix(extrinsic)  # T_vehicle_camera
        self.mapper: PalletMapper | None = None
        self._last: ForkliftObservation | None = None

    def restart(self) -> None:
        """Start a new map at the simulator's current odometry pose (world at reset)."""
        observation = self.sim.observe()
        x, y, theta = observation.odometry
        initial = pose_of_matrix(_planar_matrix((x, y, theta)))
        covariance = np.diag([0.05**2, 0.05**2, 1e-4, 1e-4, 1e-4, math.radians(2.0)**2])
        self.mapper = PalletMapper(initial, covariance, observation.time, self.config)
        self._last = observation
        self._add_frame(observation)

    def update(self) -> None:
        """Add the latest control period's odometry, GNSS fix and detections."""
        if self.mapper is None or self._last is None:
            raise PerceptionError("MappedPalletPerception.update() before restart(); the "
                                  "platform restarts it in reset()")
        observation = self.sim.observe()
        if observation.time <= self._last.time:
            return
        increment = relative(observation.odometry, self._last.odometry)
        distance = math.hypot(increment[0], increment[1])
        self.mapper.advance(OdometryIncrement.from_planar(
            self._last.time, observation.time, increment[0], increment[1], increment[2],
            _planar_odometry_covariance(distance, increment[2])))
        self._last = observation
        self._add_frame(observation)

    def _add_frame(self, observation: ForkliftObservation) -> None:
        assert self.mapper is not None
        gnss = None
        if observation.gnss is not None:
            position, covariance = observation.gnss
            gnss = GnssFix(timestamp=observation.time, position=tuple(position),
                           covariance=covariance,
                           antenna_offset=(0.0, 0.0, self.sim.config.gnss.antenna_height))
        detections = [PalletDetection.from_pose_estimate(d, self.camera_extrinsic)
                      for d in observation.detections]
        self.mapper.observe(gnss, detections)

    def vehicle_pose(self) -> Pose:
        """The current iSAM2 estimate of ``T_world_vehicle``."""
        if self.mapper is None:
            raise PerceptionError("no map yet: reset the platform first")
        return self.mapper.current_pose()

    def observe(self) -> list[PoseEstimate]:
        """Confirmed mapped pallets as ``T_base_link_pallet`` (Perception protocol)."""
        if self.mapper is None or self._last is None:
            raise PerceptionError("MappedPalletPerception.observe() before the platform was "
                                  "reset; call platform.reset(seed) first")
        vehicle_inverse = self.mapper.current_pose().inverse()
        estimates = []
        for pallet in self.mapper.pallet_map(confirmed_only=True):
            estimates.append(PoseEstimate(
                pose=vehicle_inverse @ pallet.pose, frame=VEHICLE_FRAME,
                track_id=pallet.landmark_id, label=pallet.label,
                covariance=pallet.covariance, timestamp=self._last.time))
        return estimates


def _planar_matrix(pose: Planar) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    matrix = np.eye(4)
    matrix[:2, :2] = [[c, -s], [s, c]]
    matrix[:2, 3] = pose[:2]
    return matrix


class ForkliftPlatform:
    """The simulated ADAPT forklift (module docstring).

    ``start`` is the rear-axle pose ``(x, y, theta)`` the vehicle is reset to (world);
    ``perception_enabled=False`` skips the iSAM2 mapper (faster rollouts, ``perception``
    then raises on ``observe``).
    """

    name = PLATFORM_NAME

    def __init__(self, scene: SceneSpec | None = None, start: Planar = (4.0, 0.0, 0.0),
                 simulator: ForkliftSimulator | None = None,
                 mapper_config: PalletMapperConfig | None = None,
                 perception_enabled: bool = True,
                 thresholds: StateThresholds | None = None):
        self.simulator = simulator or ForkliftSimulator(scene)
        self.start = start
        self.perception = MappedPalletPerception(self.simulator, mapper_config)
        self.control_prior = ForkliftControlPrior(self.simulator)
        self.perception_enabled = perception_enabled
        self.thresholds = thresholds or StateThresholds()
        self._ready = False
        self._stopped = False

    def reset(self, seed: int | None = None, start: Planar | VehicleState | None = None
              ) -> None:
        """Reset the simulator (vehicle at ``start`` or the platform's start, forks down)."""
        self.simulator.reset(seed=seed, start=start if start is not None else self.start)
        if self.perception_enabled:
            self.perception.restart()
        self._ready = True
        self._stopped = False

    def _require_ready(self, what: str) -> None:
        if not self._ready:
            raise PlatformError(f"ForkliftPlatform.{what}() before reset(); call "
                                "platform.reset(seed) first")

    def observe(self) -> dict[str, np.ndarray]:
        """Sensor channels (``time`` s, ``odometry`` (3,) m/rad, ``speed`` m/s,
        ``articulation`` rad, ``forks`` (3,) shift/lift m, tilt rad, ``gnss`` (3,) m when a
        fix exists), ``vehicle_estimate`` (3,) the iSAM2 rear-axle pose when perception
        is on, and ``image`` (H, W, 3) uint8, the schematic top view."""
        self._require_ready("observe")
        arrays = self.simulator.observe().as_arrays()
        if self.perception_enabled:
            arrays["vehicle_estimate"] = np.array(
                planar_of_matrix(self.perception.vehicle_pose().as_matrix()))
        arrays["image"] = self.simulator.snapshot()
        return arrays

    def apply(self, action: np.ndarray) -> None:
        """Track one control reference ``[dx, dy, dtheta, dz, dgamma]`` for one period."""
        self._require_ready("apply")
        if self._stopped:
            raise PlatformError("ForkliftPlatform.apply() after stop(); reset() to continue")
        self.control_prior.track(np.asarray(action, dtype=float))
        if self.perception_enabled:
            self.perception.update()

    def stop(self, max_periods: int = 50) -> None:
        """Brake to standstill with the forks held where they are (idempotent)."""
        if not self._ready or self._stopped:
            self._stopped = True
            return
        forks = self.simulator.truth().forks
        for _ in range(max_periods):
            self.simulator.drive(0.0, 0.0, forks.shift, forks.lift, forks.tilt)
            if abs(self.simulator.truth().vehicle.speed) < 1e-6:
                break
        self._stopped = True

    def project(self, demonstration: Demonstration, source_entity: str, target_entity: str
                ) -> Demonstration:
        """Augmentation projection (paper 4.2) of a recorded forklift demonstration."""
        from bop_forklift_adapt.augment import project_demonstration

        return project_demonstration(demonstration, source_entity, target_entity,
                                     self.simulator.config)

    def evaluate_state(self) -> tuple[str, ...]:
        """The true task-level state now (:func:`symbolic_state`)."""
        self._require_ready("evaluate_state")
        return symbolic_state(self.simulator, self.thresholds)
