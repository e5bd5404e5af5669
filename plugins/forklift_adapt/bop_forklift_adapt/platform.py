"""The forklift as a :class:`~bop_core.protocols.Platform`: simulator, perception, prior.

- :class:`MappedPalletPerception`: every control period it feeds the simulator's wheel
  odometry, RTK-GNSS fix and stereo pallet detections into the iSAM2
  :class:`~bop_forklift_adapt.localization.PalletMapper`, and reports each mapped pallet
  as ``T_vehicle_pallet`` in the rear-axle vehicle frame ``base_link`` (x forward, y left,
  z up, on the ground), with the mapper's landmark id as ``track_id``. Pallets that left
  the camera's view stay reported (object permanence).
- :class:`YardPerception`: what the :class:`~bop_core.executor.Executor` grounds entities
  on, every pose in the world frame ``"world"`` (:data:`~bop_forklift_adapt.skill_io.WORLD_FRAME`,
  the executor's default ``world_frame``): the mapped pallets as ``T_world_pallet``
  (label ``"pallet"``, the mapper's landmark ids as track ids; the simulator's truth,
  track ids ``true_<k>``, when perception is off) and every place of the known site map
  (label ``"place"``, the place name as track id, exact).
- :class:`ForkliftPlatform`: ``reset`` / ``observe`` / ``apply`` / ``stop`` over a
  :class:`~bop_forklift_adapt.sim.simulator.ForkliftSimulator`, its control prior
  (eqs. 8-11), the augmentation projection (:mod:`bop_forklift_adapt.augment`),
  :meth:`~ForkliftPlatform.action_limits`, :meth:`~ForkliftPlatform.evaluate_state` (the
  true task-level state, the executor's ``StateEvaluator``) and
  :meth:`~ForkliftPlatform.relation_evaluators` for grounding. Its ``perception`` is the
  :class:`MappedPalletPerception` (``base_link``).
- :class:`ForkliftExecutionPlatform`: the same platform with :class:`YardPerception` as
  ``perception``, ready for the executor.

End-effector pose. ``observe()["ee_pose"]`` (7,) is the fork-tip frame ``F`` in the world
(``x, y, z`` m, quaternion ``qx, qy, qz, qw``; yaw and mast tilt), the same frame the
demonstrations record: with perception on it is the iSAM2 estimate of the rear-axle pose
(its planar part) composed with the fork encoders; with perception off it is the truth.

Task-level state (:func:`symbolic_state`): a sorted tuple of atoms as text over the
*places* of the scene (:func:`~bop_forklift_adapt.skill_io.scene_places`): every storage
location, every truck slot and the site of every pallet (``site_<pallet id>``). Atoms are
``(forklift_at <place>)`` when the fork tip is within ``at_radius_m`` of the place's
entry face, less than 1.3 m past it, and heads toward it within ``at_heading_rad``,
``(loaded_pallet <pallet>)`` while the forks carry it, ``(at <pallet> <place>)`` when it
rests within ``place_radius_m`` of the place's pallet frame, and ``(misplaced <pallet>)``
when it rests anywhere else.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_core.data.demonstration import Demonstration
from bop_core.errors import PerceptionError, PlatformError
from bop_core.geometry import Pose, PoseEstimate
from bop_core.planning.model import Atom
from bop_forklift_adapt.control.prior import ForkliftControlPrior
from bop_forklift_adapt.control.reference import (
    NAVIGATION_LEVEL,
    NAVIGATION_LIMITS,
    REFERENCE_LIMITS,
    validate_navigation_goal,
)
from bop_forklift_adapt.localization.mapper import PalletMapper, PalletMapperConfig
from bop_forklift_adapt.localization.measurements import (
    GnssFix,
    OdometryIncrement,
    PalletDetection,
)
from bop_forklift_adapt.navigation.goal_prior import NavigationGoalPrior
from bop_forklift_adapt.sim.actuators import ForkState, fork_tip_matrix
from bop_forklift_adapt.sim.detector import camera_matrix
from bop_forklift_adapt.sim.planar import Planar, planar_of_matrix, pose_of_matrix, relative
from bop_forklift_adapt.sim.simulator import ForkliftObservation, ForkliftSimulator
from bop_forklift_adapt.sim.vehicle import VehicleState
from bop_forklift_adapt.skill_io import (
    PALLET_LABEL,
    PLACE_LABEL,
    WORLD_FRAME,
    place_matrices,
    pose_row,
    scene_places,
)
from bop_forklift_adapt.world import PlanarPose, SceneSpec, heading_difference

PLATFORM_NAME = "forklift-adapt"
VEHICLE_FRAME = "base_link"


class StateThresholds(BaseModel):
    """Distances (m) and angles (rad) that decide the task-level atoms."""

    model_config = ConfigDict(frozen=True)
    at_radius_m: float = Field(default=3.5, gt=0)
    at_heading_rad: float = Field(default=math.radians(50.0), gt=0)
    place_radius_m: float = Field(default=0.5, gt=0)


def nearest_place(places: dict[str, PlanarPose], x: float, y: float) -> tuple[str, float]:
    """The place whose pallet frame is closest to ``(x, y)`` and the distance (m)."""
    best = min(places, key=lambda k: math.hypot(places[k].x - x, places[k].y - y))
    return best, math.hypot(places[best].x - x, places[best].y - y)


def tip_at_place(tip: Planar, place: Planar, thresholds: StateThresholds) -> float | None:
    """Distance (m) of fork-tip pose ``tip`` from the place's pallet frame when the
    forklift counts as at the place (module docstring), else None."""
    in_face = relative(tip, place)  # fork tip in the place's pallet frame
    distance = math.hypot(in_face[0], in_face[1])
    if in_face[0] < 1.3 and distance <= thresholds.at_radius_m and \
            abs(heading_difference(tip[2], place[2])) <= thresholds.at_heading_rad:
        return distance
    return None


def forklift_place(simulator: ForkliftSimulator, places: dict[str, PlanarPose],
                   thresholds: StateThresholds) -> str | None:
    """The place the forklift stands at (module docstring), or None."""
    tip = simulator.fork_tip()
    candidates = []
    for name, pose in places.items():
        distance = tip_at_place(tip[:3], pose.tuple, thresholds)
        if distance is not None:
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


def state_atoms(simulator: ForkliftSimulator, thresholds: StateThresholds | None = None
                ) -> frozenset[Atom]:
    """:func:`symbolic_state` as :class:`~bop_core.planning.model.Atom` records."""
    return frozenset(Atom.parse(text) for text in symbolic_state(simulator, thresholds))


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


RelationEvaluator = Callable[..., float]


class ForkliftPlatform:
    """The simulated ADAPT forklift (module docstring).

    ``start`` is the rear-axle pose ``(x, y, theta)`` the vehicle is reset to (world);
    ``perception_enabled=False`` skips the iSAM2 mapper (faster rollouts; the
    :class:`MappedPalletPerception` then raises on ``observe`` and ``ee_pose`` is the
    truth). ``observe_images=False`` leaves the rendered top view out of :meth:`observe`
    (about 3 ms per call).
    """

    name = PLATFORM_NAME
    #: Reference levels :meth:`apply` takes besides the per-period control reference.
    reference_levels = (NAVIGATION_LEVEL,)

    def __init__(self, scene: SceneSpec | None = None, start: Planar = (4.0, 0.0, 0.0),
                 simulator: ForkliftSimulator | None = None,
                 mapper_config: PalletMapperConfig | None = None,
                 perception_enabled: bool = True,
                 thresholds: StateThresholds | None = None, observe_images: bool = True):
        self.simulator = simulator or ForkliftSimulator(scene)
        self.start = start
        self.pallet_perception = MappedPalletPerception(self.simulator, mapper_config)
        self.perception: MappedPalletPerception | YardPerception = self.pallet_perception
        self.control_prior = ForkliftControlPrior(self.simulator)
        self.navigation_prior = NavigationGoalPrior(self.simulator)
        self.perception_enabled = perception_enabled
        self.thresholds = thresholds or StateThresholds()
        self.observe_images = observe_images
        self.stop_calls = 0
        self._ready = False
        self._stopped = False

    def reset(self, seed: int | None = None, start: Planar | VehicleState | None = None,
              forks: ForkState | None = None, scene: SceneSpec | None = None) -> None:
        """Reset the simulator: the vehicle at ``start`` (rear axle, world; default the
        platform's start), the forks at ``forks`` (default all zero), the pallets as in
        ``scene`` (default the simulator's scene); the map restarts at the new pose."""
        self.simulator.reset(seed=seed, start=start if start is not None else self.start,
                             forks=forks, scene=scene)
        if self.perception_enabled:
            self.pallet_perception.restart()
        if self.perception is not self.pallet_perception and \
                callable(getattr(self.perception, "reset", None)):
            self.perception.reset()
        self._ready = True
        self._stopped = False

    def _require_ready(self, what: str) -> None:
        if not self._ready:
            raise PlatformError(f"ForkliftPlatform.{what}() before reset(); call "
                                "platform.reset(seed) first")

    def fork_tip_estimate(self) -> np.ndarray:
        """``T_W_F`` (4, 4) as the robot knows it (module docstring, "End-effector pose")."""
        self._require_ready("fork_tip_estimate")
        if not self.perception_enabled:
            return self.simulator.fork_tip_matrix()
        return self._tip_from(self._vehicle_estimate())

    def _vehicle_estimate(self) -> Planar:
        """The iSAM2 rear-axle pose ``(x, y, theta)`` (its planar part)."""
        return planar_of_matrix(self.pallet_perception.vehicle_pose().as_matrix())

    def _tip_from(self, vehicle: Planar) -> np.ndarray:
        """``T_W_F`` for a rear-axle pose and the fork encoders' readings."""
        return fork_tip_matrix(vehicle, self.simulator.observe().forks,
                               self.simulator.config.forks)

    def observe(self) -> dict[str, np.ndarray]:
        """Sensor channels (``time`` s, ``odometry`` (3,) m/rad, ``speed`` m/s,
        ``articulation`` rad, ``forks`` (3,) shift/lift m, tilt rad, ``gnss`` (3,) m when a
        fix exists), ``ee_pose`` (7,) the fork-tip frame in the world (module docstring),
        ``vehicle_estimate`` (3,) the iSAM2 rear-axle pose when perception is on, and
        ``image`` (H, W, 3) uint8, the schematic top view (unless ``observe_images`` is
        off)."""
        self._require_ready("observe")
        arrays = self.simulator.observe().as_arrays()
        if self.perception_enabled:
            vehicle = self._vehicle_estimate()
            arrays["vehicle_estimate"] = np.array(vehicle)
            arrays["ee_pose"] = pose_row(self._tip_from(vehicle))
        else:
            arrays["ee_pose"] = pose_row(self.simulator.fork_tip_matrix())
        if self.observe_images:
            arrays["image"] = self.simulator.snapshot()
        return arrays

    def apply(self, action: np.ndarray, level: str | None = None) -> None:
        """Track one control reference ``[dx, dy, dtheta, dz, gamma]`` for one period, or
        at ``level`` :data:`~bop_forklift_adapt.control.reference.NAVIGATION_LEVEL` drive
        to the goal it gives (:class:`~bop_forklift_adapt.navigation.goal_prior.
        NavigationGoalPrior`, relative to the estimated fork tip)."""
        self._require_ready("apply")
        if self._stopped:
            raise PlatformError("ForkliftPlatform.apply() after stop(); reset() to continue")
        if level is None:
            self.control_prior.track(np.asarray(action, dtype=float))
            self._update_map()
            return
        if level != NAVIGATION_LEVEL:
            raise PlatformError(f"ForkliftPlatform.apply(): unknown reference level {level!r}; "
                                f"it offers {list(self.reference_levels)} and the default")
        tip = planar_of_matrix(self.fork_tip_estimate())
        self.navigation_prior.apply(validate_navigation_goal(action), tip,
                                    on_period=lambda _reference: self._update_map())

    def _update_map(self) -> None:
        if self.perception_enabled:
            self.pallet_perception.update()

    def stop(self, max_periods: int = 50) -> None:
        """Brake to standstill with the forks held where they are (idempotent); counts
        the calls in ``stop_calls``."""
        self.stop_calls += 1
        if not self._ready or self._stopped:
            self._stopped = True
            return
        forks = self.simulator.truth().forks
        for _ in range(max_periods):
            self.simulator.drive(0.0, 0.0, forks.shift, forks.lift, forks.tilt)
            if abs(self.simulator.truth().vehicle.speed) < 1e-6:
                break
        self._stopped = True

    @property
    def stopped(self) -> bool:
        """True after :meth:`stop` until the next :meth:`reset`."""
        return self._stopped

    def action_limits(self, level: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Per-period bounds ``(low, high)`` (5,) of the control reference ``[dx, dy,
        dtheta, dz, gamma]`` (m, m, rad, m, rad); the prior saturates beyond them. At the
        navigation level: the bounds of a goal."""
        limits = NAVIGATION_LIMITS if level == NAVIGATION_LEVEL else REFERENCE_LIMITS
        return -limits.copy(), limits.copy()

    def project(self, demonstration: Demonstration, source_entity: str, target_entity: str
                ) -> Demonstration:
        """Augmentation projection (paper 4.2) of a recorded forklift demonstration
        (:func:`bop_forklift_adapt.augment.project_demonstration`)."""
        from bop_forklift_adapt.augment import project_demonstration

        return project_demonstration(demonstration, source_entity, target_entity,
                                     self.simulator.config)

    def places(self) -> dict[str, np.ndarray]:
        """The known site map: place name -> ``T_W_place`` (4, 4)."""
        return place_matrices(self.simulator.scene)

    def evaluate_state(self) -> frozenset[Atom]:
        """The true task-level state now (:func:`symbolic_state`) as atoms: the
        executor's ``StateEvaluator``. The predicates are the platform's own
        (``forklift_at``, ``at``, ``loaded_pallet``, ``misplaced``); a learned domain
        with other predicate names needs another evaluator or ``check_states=False``."""
        self._require_ready("evaluate_state")
        return state_atoms(self.simulator, self.thresholds)

    def relation_evaluators(self) -> dict[str, RelationEvaluator]:
        """Grounding relations over world poses (:func:`bop_core.grounding.ground_entities`)
        in the platform's predicate vocabulary, each returning 0.0 or 1.0:

        - ``at(pallet, place)``: the pallet's origin within ``place_radius_m`` of the place;
        - ``forklift_at(place)``: the estimated fork tip (:meth:`fork_tip_estimate`) is at
          the place (module docstring);
        - ``loaded_pallet(pallet)``: the pallet frame lies on the tines of the estimated
          fork tip (entry face between the tine tips and the heel, within 0.3 m
          laterally). The map keeps a carried pallet where it was last seen, so this only
          holds for poses that follow the forks (the truth when perception is off).
        """
        limits = self.thresholds
        tine_length = self.simulator.config.forks.tine_length

        def at(pallet: Pose, place: Pose) -> float:
            gap = pallet.translation[:2] - place.translation[:2]
            return float(np.hypot(*gap) <= limits.place_radius_m)

        def forklift_at(place: Pose) -> float:
            tip = planar_of_matrix(self.fork_tip_estimate())
            return float(tip_at_place(tip, planar_of_matrix(place.as_matrix()),
                                      limits) is not None)

        def loaded_pallet(pallet: Pose) -> float:
            tip = planar_of_matrix(self.fork_tip_estimate())
            local = relative(planar_of_matrix(pallet.as_matrix()), tip)
            return float(-tine_length - 0.1 <= local[0] <= 0.1 and abs(local[1]) <= 0.3)

        return {"at": at, "forklift_at": forklift_at, "loaded_pallet": loaded_pallet}


#: Distance (m) within which a mapped pallet's ID label is read (it is the pallet there).
ID_READ_RANGE_M = 1.0
#: Longest time (s) a pallet just set down is reported at its last pose on the forks while
#: the map has not confirmed it yet.
RELEASE_HOLD_S = 30.0


class YardPerception:
    """World-frame pallets and places for the executor (module docstring).

    ``platform`` supplies the simulator, the :class:`MappedPalletPerception` and whether
    perception is on; the mapper is restarted and updated by the platform. Mapped pallets
    are reported once confirmed (``min_observations_to_confirm``), so call
    :meth:`ForkliftExecutionPlatform.settle` after a reset before grounding.
    """

    def __init__(self, platform: ForkliftPlatform, release_hold_s: float = RELEASE_HOLD_S):
        self.platform = platform
        self.release_hold_s = release_hold_s
        self.reset()

    def reset(self) -> None:
        """Forget what the forks held and picked up (the platform calls it on reset)."""
        self._on_forks: dict[str, PoseEstimate] = {}
        self._released: dict[str, tuple[PoseEstimate, float]] = {}
        self._picked_landmarks: dict[str, np.ndarray] = {}  # landmark -> its xy at pickup
        self._landmark_names: dict[str, str] = {}

    def pallets(self) -> list[PoseEstimate]:
        """The pallets as ``T_world_pallet``, track id = the pallet's id.

        Poses: the confirmed iSAM2 map (or the truth when perception is off); a pallet on
        the forks is reported where the forks hold it (the vehicle pose estimate composed
        with the pallet's pose on the forks), since the map keeps it where it was last
        seen on the ground. Identity: each mapped pallet is named by the ID label the
        camera reads on it (in the simulator: the pallet nearest the mapped pose, within
        ``ID_READ_RANGE_M``); an unreadable one keeps its landmark id.

        Object permanence around the forks: a pallet just set down is reported at its last
        pose on the forks until the map confirms it under its name (at most
        ``release_hold_s`` seconds; the camera sees it late, or from too close), and the
        landmark a pallet was mapped as before the forks picked it up is dropped (the
        robot took it away; the map would keep it where it stood).
        """
        sim = self.platform.simulator
        carried = {b.id: b for b in sim.pallets if b.carried}
        if not self.platform.perception_enabled:
            return [PoseEstimate(pose=pose_of_matrix(body.pose), frame=WORLD_FRAME,
                                 track_id=body.id, label=PALLET_LABEL, timestamp=sim.time)
                    for body in sim.pallets]
        mapper = self.platform.pallet_perception.mapper
        if mapper is None:
            raise PerceptionError("YardPerception.observe() before the platform was reset; "
                                  "call platform.reset(seed) first")
        estimate = self.platform.pallet_perception.vehicle_pose().as_matrix()
        truth_vehicle = _planar_matrix(sim.truth().vehicle.pose)
        out: dict[str, PoseEstimate] = {}
        for body in carried.values():
            on_forks = np.linalg.inv(truth_vehicle) @ body.pose
            out[body.id] = PoseEstimate(pose=pose_of_matrix(estimate @ on_forks),
                                        frame=WORLD_FRAME, track_id=body.id,
                                        label=PALLET_LABEL, timestamp=sim.time)
        for pallet in mapper.pallet_map(confirmed_only=True):
            position = pallet.pose.as_matrix()[:2, 3]
            picked_at = self._picked_landmarks.get(pallet.landmark_id)
            if picked_at is not None:
                if float(np.linalg.norm(position - picked_at)) < ID_READ_RANGE_M / 2:
                    continue  # still where the pallet was picked up from
                del self._picked_landmarks[pallet.landmark_id]  # re-observed elsewhere
            nearest = min(sim.pallets, key=lambda b: float(np.linalg.norm(b.pose[:2, 3]
                                                                          - position)))
            readable = float(np.linalg.norm(nearest.pose[:2, 3] - position)) <= \
                ID_READ_RANGE_M
            if readable and nearest.id in carried:
                self._picked_landmarks[pallet.landmark_id] = position
                continue
            if readable:
                self._landmark_names[pallet.landmark_id] = nearest.id
            elif self._landmark_names.get(pallet.landmark_id) in carried:
                self._picked_landmarks[pallet.landmark_id] = position
                continue
            name = nearest.id if readable else pallet.landmark_id
            if name in out:
                continue  # a duplicate landmark of one pallet
            out[name] = PoseEstimate(pose=pallet.pose, frame=WORLD_FRAME, track_id=name,
                                     label=pallet.label, covariance=pallet.covariance,
                                     timestamp=sim.time)
        return list(self._with_released(out, set(carried)).values())

    def _with_released(self, out: dict[str, PoseEstimate], carried: set[str]
                       ) -> dict[str, PoseEstimate]:
        """``out`` plus the pallets set down since the map last confirmed them."""
        time = self.platform.simulator.time
        for pallet, estimate in self._on_forks.items():
            if pallet not in carried:
                self._released[pallet] = (estimate, time + self.release_hold_s)
        self._on_forks = {name: out[name] for name in carried if name in out}
        for pallet, (estimate, until) in list(self._released.items()):
            if pallet in out or pallet in carried or time > until:
                del self._released[pallet]
                continue
            out[pallet] = estimate.model_copy(update={"timestamp": time})
        return out

    def places(self) -> list[PoseEstimate]:
        """Every place of the site map as ``T_world_place`` (exact, track id = name)."""
        time = self.platform.simulator.time
        return [PoseEstimate(pose=pose_of_matrix(matrix), frame=WORLD_FRAME, track_id=name,
                             label=PLACE_LABEL, timestamp=time)
                for name, matrix in self.platform.places().items()]

    def observe(self) -> list[PoseEstimate]:
        """Pallets then places, all in :data:`~bop_forklift_adapt.skill_io.WORLD_FRAME`."""
        self.platform._require_ready("perception.observe")
        return self.pallets() + self.places()


class ForkliftExecutionPlatform(ForkliftPlatform):
    """:class:`ForkliftPlatform` with :class:`YardPerception` as ``perception`` and no
    images in :meth:`observe` by default: what :class:`~bop_core.executor.Executor` needs
    (``observe()["ee_pose"]``, ``perception.observe()`` in ``"world"``, ``apply``,
    ``stop``, ``action_limits``, ``evaluate_state``)."""

    def __init__(self, scene: SceneSpec | None = None, start: Planar = (4.0, 0.0, 0.0),
                 simulator: ForkliftSimulator | None = None,
                 mapper_config: PalletMapperConfig | None = None,
                 perception_enabled: bool = True,
                 thresholds: StateThresholds | None = None, observe_images: bool = False):
        super().__init__(scene, start, simulator, mapper_config, perception_enabled,
                         thresholds, observe_images)
        self.perception = YardPerception(self)

    def settle(self, periods: int = 5) -> None:
        """Stand still for ``periods`` control periods (forks held) so the map confirms
        the pallets in view; time advances, nothing moves."""
        self._require_ready("settle")
        if self._stopped:
            raise PlatformError("ForkliftPlatform.settle() after stop(); reset() first")
        forks = self.simulator.truth().forks
        for _ in range(periods):
            self.simulator.drive(0.0, 0.0, forks.shift, forks.lift, forks.tilt)
            if self.perception_enabled:
                self.pallet_perception.update()
