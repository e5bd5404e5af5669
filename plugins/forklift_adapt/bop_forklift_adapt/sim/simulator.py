"""The forklift yard simulator: one articulated forklift, pallets, locations and a truck.

Time advances in control periods of ``control_period`` seconds (default 0.1 s, 10 Hz),
each split into ``physics_substeps`` physics steps. :meth:`ForkliftSimulator.step` takes a
control reference (:mod:`bop_forklift_adapt.control.reference`: ``[dx, dy, dtheta, dz,
gamma]``, the fork-tip target in the fork-tip frame) and tracks it with the control prior (eqs.
8-11) for one period; :meth:`ForkliftSimulator.drive` applies raw actuator commands
instead. After each period the sensors are sampled: :meth:`observe` returns what the
robot knows (odometry, fork encoders, GNSS, pallet detections), :meth:`truth` what really
is (vehicle, forks, pallets, contacts), :meth:`snapshot` a top-view image and
:meth:`lidar_scan` a LiDAR point cloud.

The same seed (with the same scene, start and commands) gives the same episode: all
randomness (sensor noise, misses, odometry drift) comes from one generator seeded in
:meth:`reset`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_core.errors import PlatformError
from bop_core.geometry import Pose, PoseEstimate
from bop_forklift_adapt.control.base import BaseControlGains
from bop_forklift_adapt.control.reference import PeriodTracker, validate_reference
from bop_forklift_adapt.sim.actuators import (
    ForkActuators,
    ForkParams,
    ForkState,
    carriage_matrix,
    fork_tip_matrix,
    fork_tip_pose,
)
from bop_forklift_adapt.sim.contact import (
    backrest_points,
    inverse_matrix,
    rectangle_perimeter_points,
    tine_surface_points,
    transform,
)
from bop_forklift_adapt.sim.detector import DetectorParams, PalletDetector
from bop_forklift_adapt.sim.handling import (
    ContactMonitor,
    ContactParams,
    MovingBodies,
    PalletBody,
    truck_matrix,
    truck_solids,
    update_pallets,
)
from bop_forklift_adapt.sim.lidar import LidarParams, TruckLidar
from bop_forklift_adapt.sim.odometry import GnssParams, OdometryParams, RtkGnss, WheelOdometry
from bop_forklift_adapt.sim.planar import Planar, compose, planar_of_matrix, pose_of_matrix
from bop_forklift_adapt.sim.render import (
    FRONT_BODY,
    LOCATION,
    OBSTACLE,
    OUTLINE,
    REAR_BODY,
    TINE,
    TRUCK_BED,
    TRUCK_CAB,
    TopViewCanvas,
)
from bop_forklift_adapt.sim.success import SuccessCriteria, TaskOutcome, judge
from bop_forklift_adapt.sim.vehicle import VehicleParams, VehicleState, body_rectangles, integrate
from bop_forklift_adapt.world import PlanarPose, SceneSpec, default_scene


class SimulatorConfig(BaseModel):
    """All parameters of the simulator and its control prior."""

    model_config = ConfigDict(frozen=True)
    vehicle: VehicleParams = VehicleParams()
    forks: ForkParams = ForkParams()
    gains: BaseControlGains = BaseControlGains()
    detector: DetectorParams = DetectorParams()
    odometry: OdometryParams = OdometryParams()
    gnss: GnssParams = GnssParams()
    lidar: LidarParams = LidarParams()
    contact: ContactParams = ContactParams()
    criteria: SuccessCriteria = SuccessCriteria()
    control_period: float = Field(default=0.1, gt=0)
    physics_substeps: int = Field(default=5, ge=1)
    render_resolution: float = Field(default=0.1, gt=0, description="m per pixel")


class ForkliftObservation(BaseModel):
    """What the robot senses after a control period.

    - ``time`` (s); ``odometry`` the dead-reckoned rear-axle pose ``(x, y, theta)`` in the
      odometry frame (= world at reset, drifting), with measured ``speed`` (m/s) and
      ``articulation`` (rad);
    - ``forks``: shift (m), lift (m), tilt (rad) from the axis encoders;
    - ``gnss``: antenna position (3,) in the world and its (3, 3) covariance, or ``None``;
    - ``detections``: pallet poses ``T_cam_P`` in the camera optical frame
      (:mod:`bop_forklift_adapt.sim.detector`).
    """

    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True)
    time: float
    odometry: tuple[float, float, float]
    speed: float
    articulation: float
    forks: ForkState
    gnss: tuple[np.ndarray, np.ndarray] | None
    detections: tuple[PoseEstimate, ...]

    def as_arrays(self) -> dict[str, np.ndarray]:
        """Channel name -> array, as a Platform's ``observe`` returns (detections excluded:
        they are entities, see :class:`~bop_core.protocols.Perception`)."""
        arrays = {"time": np.array(self.time), "odometry": np.array(self.odometry),
                  "speed": np.array(self.speed), "articulation": np.array(self.articulation),
                  "forks": np.array([self.forks.shift, self.forks.lift, self.forks.tilt])}
        if self.gnss is not None:
            arrays["gnss"] = self.gnss[0].copy()
        return arrays


class PalletTruth(BaseModel):
    """Where a pallet really is: ``pose`` ``T_W_P``; ``support`` (None while carried)."""

    model_config = ConfigDict(frozen=True)
    pose: Pose
    carried: bool
    support: str | None
    tipped: bool


class ForkliftTruth(BaseModel):
    """The simulator's ground truth after a control period."""

    model_config = ConfigDict(frozen=True)
    time: float
    vehicle: VehicleState
    forks: ForkState
    fork_tip: tuple[float, float, float, float]
    pallets: dict[str, PalletTruth]
    max_contact_force: float


def _vehicle_state(value: VehicleState | PlanarPose | Planar | None) -> VehicleState:
    if value is None:
        return VehicleState()
    if isinstance(value, VehicleState):
        return value
    if isinstance(value, PlanarPose):
        return VehicleState(x=value.x, y=value.y, theta=value.theta)
    return VehicleState(x=float(value[0]), y=float(value[1]), theta=float(value[2]))


class ForkliftSimulator:
    """The forklift yard (module docstring). Call :meth:`reset` before anything else."""

    def __init__(self, scene: SceneSpec | None = None, config: SimulatorConfig | None = None):
        self.scene = scene or default_scene()
        self.config = config or SimulatorConfig()
        c = self.config
        self.contacts = ContactMonitor()
        self.detector = PalletDetector(c.detector)
        self.lidar = TruckLidar(c.lidar)
        self.tracker = PeriodTracker(c.vehicle, c.forks, c.gains, c.control_period)
        self._tine_points = tine_surface_points(c.forks)
        self._backrest_points = backrest_points(c.forks)
        rear_length = c.vehicle.rear_body_front + c.vehicle.l_rear
        front_length = c.vehicle.l_front + c.vehicle.front_body_overhang
        self._body_points = [
            rectangle_perimeter_points(rear_length, c.vehicle.body_width, (0.15, 0.6, 1.0)),
            rectangle_perimeter_points(front_length, c.vehicle.body_width, (0.15, 0.6, 1.5))]
        self._ready = False

    # --- episode ----------------------------------------------------------------------
    def reset(self, seed: int | None = None,
              start: VehicleState | PlanarPose | Planar | None = None,
              forks: ForkState | None = None, scene: SceneSpec | None = None
              ) -> ForkliftObservation:
        """Start an episode: the vehicle at ``start`` (rear axle, world; default origin),
        forks at ``forks`` (default all zero), pallets as in ``scene`` (default: the
        scene given at construction). ``seed`` seeds every random draw of the episode."""
        if scene is not None:
            self.scene = scene
        self.rng = np.random.default_rng(seed)
        self.time = 0.0
        self.state = _vehicle_state(start)
        self.gamma_rate = 0.0
        self.forks = ForkActuators(self.config.forks, forks)
        self.odometry = WheelOdometry(self.config.vehicle, self.config.odometry, self.rng,
                                      self.state.pose)
        self.gnss = RtkGnss(self.config.gnss, self.rng)
        self.pallets = []
        for spec in self.scene.pallets:
            height = 0.0 if spec.support == "ground" else self.scene.truck(spec.support).bed_height
            self.pallets.append(PalletBody.from_spec(spec, height))
        self.contacts.reset()
        self.tracker.reset()
        self._ready = True
        self._observation = self._sense()
        return self._observation

    def _require_ready(self, what: str) -> None:
        if not self._ready:
            raise PlatformError(f"ForkliftSimulator.{what}() called before reset(); call "
                                "reset(seed) first")

    # --- stepping ---------------------------------------------------------------------
    def step(self, reference: np.ndarray | list[float]) -> ForkliftObservation:
        """Track one control reference ``[dx, dy, dtheta, dz, gamma]`` for one period.

        Raises :class:`~bop_core.errors.ControlError` for a malformed reference."""
        self._require_ready("step")
        ref = validate_reference(reference)
        self.tracker.begin(ref, self.state, self.forks.state)
        dt = self.config.control_period / self.config.physics_substeps
        for _ in range(self.config.physics_substeps):
            command = self.tracker.command(self.state, self.forks.state, dt)
            self._physics_step(command[0], command[1], command[2], command[3], command[4], dt)
        self._observation = self._sense()
        return self._observation

    def drive(self, v: float, gamma_rate: float, shift: float, lift: float, tilt: float = 0.0
              ) -> ForkliftObservation:
        """Apply raw commands for one control period: drive speed ``v`` (m/s, reached with
        the acceleration limit), articulation rate (rad/s) and fork-axis references."""
        self._require_ready("drive")
        values = np.array([v, gamma_rate, shift, lift, tilt], dtype=float)
        if not np.all(np.isfinite(values)):
            raise PlatformError(f"drive() commands must be finite, got {values.tolist()}")
        dt = self.config.control_period / self.config.physics_substeps
        for _ in range(self.config.physics_substeps):
            self._physics_step(v, gamma_rate, shift, lift, tilt, dt)
        self._observation = self._sense()
        return self._observation

    def _physics_step(self, v_cmd: float, gamma_rate_cmd: float, shift: float, lift: float,
                      tilt: float, dt: float) -> None:
        p = self.config.vehicle
        s = self.state
        v_cmd = float(np.clip(v_cmd, -p.max_speed, p.max_speed))
        speed = s.speed + float(np.clip(v_cmd - s.speed, -p.max_acceleration * dt,
                                        p.max_acceleration * dt))
        rate = float(np.clip(gamma_rate_cmd, -p.max_articulation_rate, p.max_articulation_rate))
        gamma_next = float(np.clip(s.gamma + rate * dt, -p.max_articulation, p.max_articulation))
        rate = (gamma_next - s.gamma) / dt
        pose, gamma = integrate(s.pose, s.gamma, speed, rate, dt, p)
        self.state = VehicleState(x=pose[0], y=pose[1], theta=pose[2], gamma=gamma_next
                                  if abs(gamma - gamma_next) < 1e-9 else gamma, speed=speed)
        self.gamma_rate = rate
        self.forks.set_references(shift, lift, tilt)
        self.forks.step(dt)
        self.odometry.update(speed, self.state.gamma, rate, dt)
        self.time += dt
        update_pallets(self.pallets, self._moving_bodies(), list(self.scene.trucks),
                       self.config.contact, self.contacts, self.time)

    def _moving_bodies(self) -> MovingBodies:
        carriage = carriage_matrix(self.state.pose, self.forks.state, self.config.forks)
        bodies = []
        for (centre, _, _), local in zip(body_rectangles(self.state.pose, self.state.gamma,
                                                         self.config.vehicle),
                                         self._body_points, strict=True):
            c, s = math.cos(centre[2]), math.sin(centre[2])
            world = local.copy()
            world[:, 0] = centre[0] + c * local[:, 0] - s * local[:, 1]
            world[:, 1] = centre[1] + s * local[:, 0] + c * local[:, 1]
            bodies.append(world)
        return MovingBodies(carriage=carriage, tines=transform(carriage, self._tine_points),
                            backrest=transform(carriage, self._backrest_points),
                            bodies=np.vstack(bodies))

    # --- sensing ----------------------------------------------------------------------
    def _sense(self) -> ForkliftObservation:
        pallets = [(b.id, b.pose, b.carried) for b in self.pallets]
        detections = self.detector.detect(self.state.pose, pallets, self.rng, self.time)
        fork_state = self.forks.state
        return ForkliftObservation(
            time=self.time, odometry=self.odometry.pose, speed=self.odometry.speed,
            articulation=self.odometry.gamma, forks=fork_state,
            gnss=self.gnss.measure(self.state.pose), detections=tuple(detections))

    def observe(self) -> ForkliftObservation:
        """The sensor readings of the latest control period."""
        self._require_ready("observe")
        return self._observation

    def lidar_scan(self) -> tuple[np.ndarray, np.ndarray]:
        """A LiDAR sweep: points (N, 3) in the sensor frame and the true ``T_W_L`` (4, 4)."""
        self._require_ready("lidar_scan")
        solids = [(truck_matrix(t), truck_solids(t)) for t in self.scene.trucks]
        solids += [(b.pose, [b.outer_box("pallet")]) for b in self.pallets]
        points = self.lidar.scan(self.state.pose, solids, self.rng)
        return points, self.lidar.sensor_matrix(self.state.pose)

    # --- ground truth -----------------------------------------------------------------
    def truth(self) -> ForkliftTruth:
        """Where everything really is after the latest control period."""
        self._require_ready("truth")
        pallets = {b.id: PalletTruth(pose=pose_of_matrix(b.pose), carried=b.carried,
                                     support=b.support, tipped=b.tipped) for b in self.pallets}
        return ForkliftTruth(time=self.time, vehicle=self.state, forks=self.forks.state,
                             fork_tip=self.fork_tip(), pallets=pallets,
                             max_contact_force=self.contacts.max_force)

    def fork_tip(self) -> tuple[float, float, float, float]:
        """The true fork-tip pose ``q_T = (x, y, theta, z)`` in the world."""
        return fork_tip_pose(self.state.pose, self.forks.state, self.config.forks)

    def fork_tip_matrix(self) -> np.ndarray:
        """The true ``T_W_F`` (4, 4)."""
        return fork_tip_matrix(self.state.pose, self.forks.state, self.config.forks)

    def pallet(self, pallet_id: str) -> PalletBody:
        """The live body of pallet ``pallet_id``."""
        self._require_ready("pallet")
        for body in self.pallets:
            if body.id == pallet_id:
                return body
        raise PlatformError(f"unknown pallet {pallet_id!r}; the scene has "
                            f"{[b.id for b in self.pallets]}")

    # --- success criteria -------------------------------------------------------------
    def load_outcome(self, pallet_id: str) -> TaskOutcome:
        """Strong/soft verdict on loading ``pallet_id`` since the last ``contacts.reset()``:
        done when the forks carry it; displacement = how far contacts pushed it first."""
        body = self.pallet(pallet_id)
        extra = ("pallet tipped over the fork tips",) if body.tipped else ()
        return judge(body.carried, self.contacts.max_force, float(np.linalg.norm(body.push)),
                     self.config.criteria, extra)

    def unload_outcome(self, pallet_id: str, target_id: str) -> TaskOutcome:
        """Strong/soft verdict on unloading ``pallet_id`` at ``target_id`` (a storage
        location or truck slot): done when it rests on the target's support and the tines
        have left its footprint; displacement = its distance from the target's pose."""
        body = self.pallet(pallet_id)
        target, height = self.scene.target_pose(target_id)
        x, y, _ = planar_of_matrix(body.pose)
        displacement = math.hypot(x - target.x, y - target.y)
        tines = transform(inverse_matrix(body.pose), self._moving_bodies().tines)
        g = body.geometry
        engaged = bool(np.any((tines[:, 0] > 0) & (tines[:, 0] < g.length)
                              & (np.abs(tines[:, 1]) < g.width / 2)))
        resting = not body.carried and abs(body.pose[2, 3] - height) < 1e-3
        extra = ("pallet tipped over the fork tips",) if body.tipped else ()
        if engaged:
            extra = (*extra, "forks still inside the pallet")
        return judge(resting and not engaged, self.contacts.max_force, displacement,
                     self.config.criteria, extra)

    # --- rendering --------------------------------------------------------------------
    def snapshot(self, resolution: float | None = None) -> np.ndarray:
        """A schematic top view (H, W, 3) uint8 (:mod:`bop_forklift_adapt.sim.render`)."""
        self._require_ready("snapshot")
        canvas = TopViewCanvas(self.scene.bounds, resolution or self.config.render_resolution)
        g = self.scene.pallets[0].geometry if self.scene.pallets else None
        for location in self.scene.locations:
            length, width = (g.length, g.width) if g else (1.2, 0.8)
            canvas.rectangle(compose(location.pose.tuple, (length / 2, 0.0, 0.0)),
                             length + 0.4, width + 0.4, LOCATION)
        for truck in self.scene.trucks:
            edge = truck.edge_pose.tuple
            canvas.rectangle(compose(edge, (truck.bed_length / 2, 0.0, 0.0)), truck.bed_length,
                             truck.bed_width, TRUCK_BED)
            canvas.rectangle(compose(edge, (truck.bed_length + truck.cab_length / 2, 0.0, 0.0)),
                             truck.cab_length, truck.bed_width, TRUCK_CAB)
        for obstacle in self.scene.obstacles:
            canvas.rectangle(obstacle.pose.tuple, obstacle.length, obstacle.width, OBSTACLE)
        for body in self.pallets:
            if not body.carried:
                canvas.pallet(planar_of_matrix(body.pose), body.geometry.length,
                              body.geometry.width, body.geometry.outer_block_width)
        rectangles = body_rectangles(self.state.pose, self.state.gamma, self.config.vehicle)
        canvas.rectangle(*rectangles[1], FRONT_BODY)
        canvas.rectangle(*rectangles[0], REAR_BODY)
        carriage = planar_of_matrix(carriage_matrix(self.state.pose, self.forks.state,
                                                    self.config.forks))
        f = self.config.forks
        for side in (-1.0, 1.0):
            canvas.rectangle(compose(carriage, (f.tine_length / 2, side * f.tine_spacing / 2,
                                                0.0)), f.tine_length, f.tine_width, TINE)
        for body in self.pallets:
            if body.carried:
                canvas.pallet(planar_of_matrix(body.pose), body.geometry.length,
                              body.geometry.width, body.geometry.outer_block_width, OUTLINE)
        canvas.lift_bar(self.forks.state.lift, f.lift.high)
        return canvas.image

    def describe(self) -> dict[str, Any]:
        """A JSON-ready summary of the episode's truth (for metadata and reports)."""
        truth = self.truth()
        return {"time": truth.time, "vehicle": truth.vehicle.model_dump(),
                "forks": truth.forks.model_dump(),
                "pallets": {k: {"pose": list(v.pose.position) + list(v.pose.quaternion),
                                "carried": v.carried, "support": v.support}
                            for k, v in truth.pallets.items()},
                "max_contact_force": truth.max_contact_force}
