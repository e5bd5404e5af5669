"""A simulated slider panel operated by a point end effector: a complete test Platform.

The scene (world frame ``W``: x, y horizontal, z up, metres, radians):

- three sliders ``slider_a``, ``slider_b``, ``slider_c`` (labels ``red_slider``,
  ``green_slider``, ``blue_slider``), each a housing fixed on the table at pose
  ``T_W_slider`` (position on the table, yaw about z) with a knob that travels
  :data:`TRAVEL` along the housing's x axis. The knob coordinate ``u`` (metres, along
  the axis, 0 at the housing centre) rests in a detent at ``-TRAVEL / 2`` (off) or
  ``+TRAVEL / 2`` (on). A safety interlock keeps a slider locked in its off detent while
  another slider is on, so at most one slider is on;
- a point end effector with position ``p_ee`` and yaw ``psi`` (``T_W_ee``). The control
  reference is its displacement per control period :data:`DT`: ``(dx, dy, dz, dyaw)`` in
  world axes (metres, radians), bounded by :data:`ACTION_LIMITS`;
- the end effector engages a knob when it comes within :data:`ENGAGE_RADIUS` (horizontal)
  of the knob handle below :data:`ENGAGE_HEIGHT`; an engaged knob follows the projection of
  the end effector on the slider axis (clipped to the travel) and snaps to the nearer
  detent when the end effector leaves it.

The symbolic truth is ``on(slider)`` for every slider whose knob is on its positive side.
Perception reports the housing poses (the knob position is internal state), with stable
per-episode track ids that do not reveal which slider is which; labels do.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, Field

from bop_core.augmentation import project_waypoints
from bop_core.data.demonstration import Demonstration, Snapshot
from bop_core.errors import ControlError, PerceptionError, PlatformError
from bop_core.geometry import Pose, PoseEstimate
from bop_core.planning.model import Atom

WORLD_FRAME = "world"
DT = 0.1  # s, control period
TRAVEL = 0.12  # m, knob travel between the detents
HANDLE_HEIGHT = 0.02  # m, height of the knob handle above the table
HOVER_HEIGHT = 0.10  # m, transit height of the end effector
ENGAGE_RADIUS = 0.02  # m, horizontal capture radius of the knob handle
ENGAGE_HEIGHT = 0.045  # m, the end effector engages only below this height
ACTION_NAMES = ("dx", "dy", "dz", "dyaw")
ACTION_UNITS = ("m", "m", "m", "rad")
ACTION_LIMITS = np.array([0.02, 0.02, 0.02, 0.1])  # per control period
WORKSPACE_LOW = np.array([-0.6, -0.6, 0.0])
WORKSPACE_HIGH = np.array([0.6, 0.6, 0.3])
#: rad: housings stand at a yaw in [-YAW_RANGE, YAW_RANGE]. 0 (housings aligned with the
#: table's x axis) by default: with a dozen demonstrations per skill the learned policies
#: do not generalise over housing yaw (min-max normalisation stretches the nearly
#: constant rotation dims to [-1, 1], and the nets fit them as noise); positions vary.
YAW_RANGE = 0.0
ENTITY_LABELS: dict[str, str] = {"slider_a": "red_slider", "slider_b": "green_slider",
                                 "slider_c": "blue_slider"}
#: observation channel of the end-effector pose: x, y, z (m), qx, qy, qz, qw
EE_POSE = "ee_pose"
#: prefix of the observation channels of the entity poses (same layout)
POSE_PREFIX = "pose."


def yaw_pose(position: Sequence[float], yaw: float) -> Pose:
    """``T_W_x`` with the given position (m) and rotation ``yaw`` (rad) about world z."""
    half = 0.5 * float(yaw)
    return Pose(position=tuple(float(v) for v in position),
                quaternion=(0.0, 0.0, float(np.sin(half)), float(np.cos(half))))


def pose_row(pose: Pose) -> np.ndarray:
    """``(7,)``: position (m) then quaternion x, y, z, w."""
    return np.concatenate([pose.translation, np.asarray(pose.quaternion)])


def yaw_of(pose: Pose) -> float:
    """Rotation about world z (rad) of a pose whose rotation is a pure yaw."""
    return float(pose.rotation.as_euler("xyz")[2])


@dataclass
class SliderState:
    """One slider: housing position (m, world), yaw (rad) and knob coordinate ``u`` (m)."""

    position: np.ndarray
    yaw: float
    knob: float

    @property
    def axis(self) -> np.ndarray:
        return np.array([np.cos(self.yaw), np.sin(self.yaw), 0.0])

    @property
    def pose(self) -> Pose:
        return yaw_pose(self.position, self.yaw)

    def handle(self, knob: float | None = None) -> np.ndarray:
        """World position (m) of the knob handle at coordinate ``knob`` (default: now)."""
        u = self.knob if knob is None else knob
        return self.position + u * self.axis + np.array([0.0, 0.0, HANDLE_HEIGHT])

    @property
    def is_on(self) -> bool:
        return self.knob > 0.0


@dataclass
class PanelScene:
    """The full simulator state; ``engaged`` names the knob the end effector holds."""

    sliders: dict[str, SliderState]
    ee_position: np.ndarray
    ee_yaw: float = 0.0
    time: float = 0.0
    engaged: str | None = None

    def to_metadata(self) -> dict:
        """JSON-able description (metres, radians), as stored in demonstration metadata."""
        return {"sliders": {name: {"position": s.position.tolist(), "yaw": s.yaw,
                                   "knob": s.knob} for name, s in self.sliders.items()},
                "ee_position": self.ee_position.tolist(), "ee_yaw": self.ee_yaw,
                "time": self.time, "engaged": self.engaged}

    @classmethod
    def from_metadata(cls, data: dict) -> PanelScene:
        try:
            sliders = {name: SliderState(np.asarray(s["position"], float), float(s["yaw"]),
                                         float(s["knob"]))
                       for name, s in data["sliders"].items()}
            return cls(sliders=sliders, ee_position=np.asarray(data["ee_position"], float),
                       ee_yaw=float(data.get("ee_yaw", 0.0)), time=float(data.get("time", 0.0)),
                       engaged=data.get("engaged"))
        except (KeyError, TypeError, ValueError) as exc:
            raise PlatformError(f"slider-panel scene metadata is malformed ({exc}); it must come "
                                "from PanelScene.to_metadata()") from exc

    @property
    def ee_pose(self) -> Pose:
        return yaw_pose(self.ee_position, self.ee_yaw)

    def true_atoms(self) -> frozenset[Atom]:
        """The symbolic truth: ``on(s)`` for each slider on its positive side."""
        return frozenset(Atom("on", (name,)) for name, s in self.sliders.items() if s.is_on)

    def ground_truth_state(self) -> tuple[str, ...]:
        """The truth as sorted PDDL strings (what snapshots carry for the annotator)."""
        return tuple(sorted(str(a) for a in self.true_atoms()))


def sample_scene(rng: np.random.Generator, on: str | None = None,
                 min_separation: float = 0.22) -> PanelScene:
    """A random panel: housings on the table at least ``min_separation`` m apart, yaw in
    [-YAW_RANGE, YAW_RANGE], slider ``on`` (or none) switched on, the end effector hovering."""
    if on is not None and on not in ENTITY_LABELS:
        raise PlatformError(f"unknown slider {on!r}; sliders are {sorted(ENTITY_LABELS)}")
    positions: list[np.ndarray] = []
    while len(positions) < len(ENTITY_LABELS):
        candidate = np.array([rng.uniform(-0.35, 0.35), rng.uniform(-0.3, 0.3), 0.0])
        if all(np.linalg.norm(candidate - p) >= min_separation for p in positions):
            positions.append(candidate)
    sliders = {}
    for name, position in zip(ENTITY_LABELS, positions, strict=True):
        knob = TRAVEL / 2 if name == on else -TRAVEL / 2
        sliders[name] = SliderState(position, float(rng.uniform(-YAW_RANGE, YAW_RANGE)), knob)
    ee = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), HOVER_HEIGHT])
    return PanelScene(sliders=sliders, ee_position=ee)


class SliderPanelSimulator:
    """Kinematics of the panel: one :meth:`step` per control period."""

    def __init__(self, scene: PanelScene):
        self.scene = copy.deepcopy(scene)

    def _locked(self, name: str) -> bool:
        return any(s.is_on for other, s in self.scene.sliders.items() if other != name)

    def _near_handle(self, slider: SliderState, slack: float = 1.0) -> bool:
        offset = self.scene.ee_position - slider.handle()
        return (float(np.linalg.norm(offset[:2])) <= ENGAGE_RADIUS * slack
                and self.scene.ee_position[2] <= ENGAGE_HEIGHT)

    def step(self, action: np.ndarray) -> None:
        """Move the end effector by ``action`` (clipped to the workspace) and the knobs."""
        scene = self.scene
        scene.ee_position = np.clip(scene.ee_position + action[:3], WORKSPACE_LOW,
                                    WORKSPACE_HIGH)
        scene.ee_yaw = float(scene.ee_yaw + action[3])
        scene.time += DT
        if scene.engaged is not None:
            slider = scene.sliders[scene.engaged]
            along = float((scene.ee_position - slider.position) @ slider.axis)
            upper = -TRAVEL / 2 if self._locked(scene.engaged) else TRAVEL / 2
            slider.knob = float(np.clip(along, -TRAVEL / 2, upper))
            if not self._near_handle(slider, slack=1.5):
                slider.knob = TRAVEL / 2 if slider.knob > 0.0 else -TRAVEL / 2
                scene.engaged = None
        if scene.engaged is None:
            for name, slider in scene.sliders.items():
                if self._near_handle(slider):
                    scene.engaged = name
                    break


class SliderPanelPerception:
    """Housing poses of the sliders in the world frame, with optional noise and faults.

    ``position_std`` (m) and ``yaw_std`` (rad) perturb each estimate; ``missing`` names
    sliders that are not detected; ``failing`` makes :meth:`observe` raise
    :class:`PerceptionError` (sensor down).
    """

    def __init__(self, platform: SliderPanel):
        self._platform = platform
        self.position_std = 0.0
        self.yaw_std = 0.0
        self.missing: set[str] = set()
        self.failing = False
        self.calls = 0

    def observe(self) -> list[PoseEstimate]:
        self.calls += 1
        if self.failing:
            raise PerceptionError("slider-panel camera: no frames (sensor disconnected)")
        sim = self._platform.simulator
        rng = self._platform.noise_rng
        estimates = []
        for name, slider in sim.scene.sliders.items():
            if name in self.missing:
                continue
            position = slider.position + rng.normal(0.0, self.position_std, 3) * [1, 1, 0]
            yaw = slider.yaw + rng.normal(0.0, self.yaw_std)
            estimates.append(PoseEstimate.with_standard_deviations(
                yaw_pose(position, yaw), WORLD_FRAME, self._platform.track_ids[name],
                sim.scene.time, self.position_std, self.yaw_std, label=ENTITY_LABELS[name]))
        return sorted(estimates, key=lambda e: e.track_id)


class SliderPanelControlPrior:
    """Tracks displacement references exactly (within limits); plans straight references."""

    def __init__(self, platform: SliderPanel):
        self._platform = platform

    def track(self, reference: np.ndarray) -> None:
        action = np.asarray(reference, dtype=float)
        if action.shape != (len(ACTION_NAMES),):
            raise ControlError(f"slider-panel control reference must have shape "
                               f"({len(ACTION_NAMES)},) = {ACTION_NAMES}, got {action.shape}")
        if not np.isfinite(action).all():
            raise ControlError(f"slider-panel control reference has NaN/inf: {action.tolist()}")
        excess = np.abs(action) - ACTION_LIMITS
        if (excess > 1e-9).any():
            axis = int(np.argmax(excess))
            raise ControlError(f"slider-panel control reference {ACTION_NAMES[axis]} = "
                               f"{action[axis]:.4f} exceeds the limit {ACTION_LIMITS[axis]}; "
                               "clamp references to the platform's action limits")
        self._platform.simulator.step(action)

    def plan_reference(self, waypoints: list[Pose]) -> np.ndarray:
        """References through ``waypoints`` (``T_W_ee``): each leg is split into the fewest
        equal steps that keep every axis within :data:`ACTION_LIMITS`, so dense waypoints
        keep their timing and sparse ones are joined by straight lines at full speed."""
        if len(waypoints) < 2:
            raise ControlError(f"plan_reference needs at least 2 waypoints, got {len(waypoints)}")
        rows = []
        for start, end in zip(waypoints[:-1], waypoints[1:], strict=True):
            dyaw = float(np.angle(np.exp(1j * (yaw_of(end) - yaw_of(start)))))
            delta = np.concatenate([end.translation - start.translation, [dyaw]])
            if np.abs(delta).max() < 1e-12:
                continue
            steps = max(1, int(np.ceil(float(np.max(np.abs(delta) / ACTION_LIMITS)) - 1e-9)))
            rows.extend([delta / steps] * steps)
        if not rows:
            raise ControlError("plan_reference: all waypoints coincide; nothing to track")
        return np.array(rows)


@dataclass
class PanelFaults:
    """Injected faults: ``nan_ee_pose`` corrupts the proprioception channel;
    ``after_apply`` is called with the simulator after every command (disturbances)."""

    nan_ee_pose: bool = False
    after_apply: Callable[[SliderPanelSimulator], None] | None = None


class SliderPanel:
    """The slider panel as a :class:`~bop_core.protocols.Platform`.

    Beyond the protocol it offers :meth:`snapshot` (a scene snapshot with the symbolic
    truth for the reference annotator), :meth:`action_limits` (the bounds the executor
    clamps to) and :attr:`commands` (every control reference applied since the last
    reset, for tests that check what reached the robot).
    """

    name = "slider-panel"

    def __init__(self, seed: int = 0):
        self.perception = SliderPanelPerception(self)
        self.control_prior = SliderPanelControlPrior(self)
        self.faults = PanelFaults()
        self.commands: list[np.ndarray] = []
        self.stop_calls = 0
        self._simulator: SliderPanelSimulator | None = None
        self._stopped = False
        self.noise_rng = np.random.default_rng(seed)
        self.track_ids: dict[str, str] = {}

    # -- Platform protocol ----------------------------------------------------------------
    @property
    def simulator(self) -> SliderPanelSimulator:
        if self._simulator is None:
            raise PlatformError("slider-panel: call reset() before using the platform")
        return self._simulator

    def reset(self, seed: int | None = None, *, on: str | None = None,
              scene: PanelScene | None = None) -> None:
        """A fresh episode: ``scene`` as given, else sampled from ``seed`` with slider
        ``on`` switched on. Track ids are shuffled per episode."""
        rng = np.random.default_rng(seed)
        self._simulator = SliderPanelSimulator(scene if scene is not None
                                               else sample_scene(rng, on))
        order = rng.permutation(len(ENTITY_LABELS))
        self.track_ids = {name: f"trk_{int(k) + 3 * int(rng.integers(1, 30))}"
                          for name, k in zip(ENTITY_LABELS, order, strict=True)}
        self.noise_rng = np.random.default_rng(None if seed is None else seed + 7919)
        self.commands = []
        self.stop_calls = 0
        self._stopped = False

    def observe(self) -> dict[str, np.ndarray]:
        scene = self.simulator.scene
        ee = pose_row(scene.ee_pose)
        if self.faults.nan_ee_pose:
            ee[0] = np.nan
        knobs = np.array([s.knob for s in scene.sliders.values()])
        return {EE_POSE: ee, "knobs": knobs, "time": np.array(scene.time)}

    def apply(self, action: np.ndarray) -> None:
        if self._stopped:
            raise PlatformError("slider-panel: stopped; reset() before sending commands")
        self.control_prior.track(action)
        self.commands.append(np.array(action, dtype=float))
        if self.faults.after_apply is not None:
            self.faults.after_apply(self.simulator)

    def stop(self) -> None:
        self._stopped = True
        self.stop_calls += 1

    @property
    def stopped(self) -> bool:
        return self._stopped

    # -- capabilities the executor uses when present --------------------------------------
    def action_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-period bounds of the control reference ``(low, high)``, :data:`ACTION_NAMES`."""
        return -ACTION_LIMITS.copy(), ACTION_LIMITS.copy()

    def snapshot(self) -> Snapshot:
        """The scene now: metadata holds the scene, ground truth the symbolic state."""
        scene = self.simulator.scene
        return Snapshot(image=None, time=scene.time, metadata={"scene": scene.to_metadata()},
                        ground_truth={"state": scene.ground_truth_state()})

    # -- augmentation (paper 4.2) ---------------------------------------------------------
    def project(self, demonstration: Demonstration, source_entity: str,
                target_entity: str) -> Demonstration:
        """Re-run ``demonstration`` on ``target_entity`` (eqs. 4-6 plus the motion planner).

        Every end-effector waypoint of the demonstration is re-based from the source housing
        to the target housing (eq. 4). The approach (up to the step before the source knob
        first moves) also spreads the residual between the re-based start and where the end
        effector really starts along its arc length (the start-residual form of eq. 6), so
        it still ends on the target's handle; the rest keeps its pose relative to the
        housing. The point gripper's yaw is kept as demonstrated. The control prior's
        :meth:`~SliderPanelControlPrior.plan_reference` turns the waypoints into references,
        simulated in the demonstration's start scene with the knob states of the two sliders
        swapped (the target plays the source's part). Raises :class:`PlatformError` for
        unknown entities and :class:`ControlError` when no reference can be planned.
        """
        start = PanelScene.from_metadata(demonstration.metadata.get("scene", {}))
        for which, name in (("source", source_entity), ("target", target_entity)):
            if name not in start.sliders:
                raise PlatformError(f"project: {which} entity {name!r} is not in the scene of "
                                    f"demonstration {demonstration.id!r} "
                                    f"({sorted(start.sliders)})")
        if source_entity == target_entity:
            raise PlatformError("project: source and target are the same slider")
        scene = copy.deepcopy(start)
        src, tgt = scene.sliders[source_entity], scene.sliders[target_entity]
        src.knob, tgt.knob = tgt.knob, src.knob
        ee_rows = np.asarray(demonstration.observations[EE_POSE], dtype=float)
        positions = np.vstack([ee_rows[:, :3], ee_rows[-1, :3] + demonstration.actions[-1, :3]])
        stack = np.tile(np.eye(4), (len(positions), 1, 1))
        stack[:, :3, 3] = positions
        knob = np.asarray(demonstration.observations[f"knob.{source_entity}"], dtype=float)
        moved = np.flatnonzero(np.abs(knob - knob[0]) > 1e-9)
        contact = int(moved[0]) - 1 if len(moved) and moved[0] > 1 else len(positions) - 1
        source_pose = start.sliders[source_entity].pose
        target_pose = start.sliders[target_entity].pose
        start_pose = np.eye(4)
        start_pose[:3, 3] = start.ee_position
        approach = project_waypoints(stack[:contact + 1], source_pose, target_pose,
                                     start_pose=start_pose)
        rest = project_waypoints(stack[contact:], source_pose, target_pose)
        projected = np.concatenate([approach, rest[1:]])
        yaw = np.arctan2(ee_rows[0, 5], ee_rows[0, 6]) * 2.0
        waypoints = [yaw_pose(m[:3, 3], yaw) for m in projected]
        reference = iter(self.control_prior.plan_reference(waypoints))
        skill = demonstration.ground_truth.get("skill")
        return record_demonstration(
            scene, lambda _sim, _t: next(reference, None),
            demo_id=f"{demonstration.id}-on-{target_entity}", skill=str(skill),
            entities=[target_entity],
            extra_metadata={"projected_from": demonstration.id,
                            "source_entity": source_entity, "target_entity": target_entity})


# -- recording ----------------------------------------------------------------------------
@dataclass
class _Recorder:
    times: list[float] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    ee: list[np.ndarray] = field(default_factory=list)
    poses: dict[str, list[np.ndarray]] = field(default_factory=dict)
    knobs: list[np.ndarray] = field(default_factory=list)


class DemonstrationRecorderMeta(BaseModel):
    """What :func:`record_demonstration` writes into ``Demonstration.metadata``."""

    platform: str = "slider-panel"
    frames: str = WORLD_FRAME
    action_names: list[str] = Field(default_factory=lambda: list(ACTION_NAMES))
    units: list[str] = Field(default_factory=lambda: list(ACTION_UNITS))


def record_demonstration(scene: PanelScene,
                         controller: Callable[[SliderPanelSimulator, int], np.ndarray | None],
                         *, demo_id: str, skill: str, entities: list[str],
                         extra_metadata: dict | None = None, max_steps: int = 400
                         ) -> Demonstration:
    """Run ``controller`` (returns the next reference, or None to stop) from ``scene``.

    Channels: :data:`EE_POSE` ``(T, 7)`` and ``pose.<slider>`` ``(T, 7)`` before each
    action, ``knob.<slider>`` ``(T,)`` (m). Metadata: the start ``scene``, the acted-on
    ``entities``, ``entity_labels``, action names and units; ground truth: the skill and
    the start/end symbolic states.
    """
    sim = SliderPanelSimulator(scene)
    rec = _Recorder(poses={name: [] for name in scene.sliders})
    start_snapshot = Snapshot(time=sim.scene.time, metadata={"boundary": "start"},
                              ground_truth={"state": sim.scene.ground_truth_state()})
    for t in range(max_steps):
        action = controller(sim, t)
        if action is None:
            break
        action = np.asarray(action, dtype=float)
        rec.times.append(sim.scene.time - scene.time)
        rec.ee.append(pose_row(sim.scene.ee_pose))
        for name, slider in sim.scene.sliders.items():
            rec.poses[name].append(pose_row(slider.pose))
        rec.knobs.append(np.array([s.knob for s in sim.scene.sliders.values()]))
        rec.actions.append(action)
        sim.step(np.clip(action, -ACTION_LIMITS, ACTION_LIMITS))
    else:
        raise PlatformError(f"demonstration {demo_id!r} did not finish in {max_steps} steps")
    end_snapshot = Snapshot(time=sim.scene.time - scene.time, metadata={"boundary": "end"},
                            ground_truth={"state": sim.scene.ground_truth_state()})
    observations = {EE_POSE: np.array(rec.ee)}
    for name, rows in rec.poses.items():
        observations[POSE_PREFIX + name] = np.array(rows)
    knobs = np.array(rec.knobs)
    for k, name in enumerate(scene.sliders):
        observations[f"knob.{name}"] = knobs[:, k]
    metadata = {**DemonstrationRecorderMeta().model_dump(), "scene": scene.to_metadata(),
                "entities": list(entities), "entity_labels": dict(ENTITY_LABELS),
                **(extra_metadata or {})}
    return Demonstration(id=demo_id, times=np.array(rec.times), actions=np.array(rec.actions),
                         observations=observations, start=start_snapshot, end=end_snapshot,
                         metadata=metadata,
                         ground_truth={"skill": skill, "entities": list(entities)})
