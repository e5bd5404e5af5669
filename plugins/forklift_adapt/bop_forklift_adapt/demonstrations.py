"""Forklift skill demonstrations from an operator model (paper 5.1.1, 5.2.1).

The operator is the platform's own controllers plus operator-like variability: per
episode the classical controller's distances and speeds are drawn around their defaults
(:class:`OperatorVariability`), the vehicle starts from a random pose in the yard, the
pallets stand slightly off their nominal poses, and the operator ends each navigation a
little off the nominal approach pose. One episode demonstrates the three skills of the
vocabulary in order::

    navigate (start -> pallet approach)  load_pallet  navigate (-> drop-off approach)
    unload_pallet

Every skill is recorded at the control-reference level by a :class:`SkillRecorder`.

Recording. A :class:`SkillRecorder` is attached to whatever drives the simulator (the
classical controller's ``record`` callback, navigation's ``on_period``) and is called once
per control period *after* the reference was applied. It pairs each control reference
(5,) ``[dx, dy, dtheta, dz, dgamma]`` (m, m, rad, m, rad; fork-tip frame ``F``) with the
observation taken *before* it, so ``observations[name][t]`` is what the policy saw when
it chose ``actions[t]``. Observation channels (world frame ``W``, metres / radians, truth
of the simulator):

- ``fork_tip`` (T, 4): ``(x, y, theta, z)`` of the fork-tip frame ``F``;
- ``vehicle`` (T, 4): rear-axle ``(x, y, theta)`` and articulation ``gamma``;
- ``forks`` (T, 3): side shift (m), lift (m), tilt (rad);
- ``pallet.<id>`` (T, 4): ``(x, y, theta, z)`` of each pallet frame ``P``.

Snapshots at both skill boundaries carry the true task-level state
(:func:`~bop_forklift_adapt.platform.symbolic_state`) as ``ground_truth["state"]``;
``frames`` are 10 top-view images sampled uniformly over the clip;
``Demonstration.ground_truth["skill"]`` is the skill's vocabulary name. ``metadata`` holds
the scene at the skill start, the entity the skill acted on and the phase starts.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_core.data.annotation import SkillVocabulary
from bop_core.data.demonstration import Demonstration, Snapshot
from bop_core.errors import ControlError, DemonstrationError
from bop_core.scenarios.forklift_symbolic import HINTS
from bop_forklift_adapt.control.classical import ClassicalLoadUnloadController, ClassicalParams
from bop_forklift_adapt.control.reference import REFERENCE_NAMES, REFERENCE_UNITS
from bop_forklift_adapt.navigation.navigator import navigate
from bop_forklift_adapt.platform import symbolic_state
from bop_forklift_adapt.sim.actuators import vehicle_pose_for_tip
from bop_forklift_adapt.sim.planar import Planar, compose, planar_of_matrix
from bop_forklift_adapt.sim.simulator import ForkliftSimulator, SimulatorConfig
from bop_forklift_adapt.world import PalletSpec, PlanarPose, SceneSpec, default_scene

#: The skill vocabulary of the forklift experiments (paper 5.2.1).
SKILLS = ("navigate", "load_pallet", "unload_pallet")
#: The paper's domain hint for the forklift.
DOMAIN_HINT = HINTS
#: Frames sampled uniformly over a skill for the annotator.
FRAMES_PER_SKILL = 10


def vocabulary() -> SkillVocabulary:
    """Skill names and the paper's domain hint."""
    return SkillVocabulary(skills=list(SKILLS), hints=DOMAIN_HINT)


def pallet_channel(pallet_id: str) -> str:
    """Observation channel name of a pallet's pose."""
    return f"pallet.{pallet_id}"


class SkillRecorder:
    """Collects one skill's periods (module docstring); ``frame_every`` periods between
    stored candidate images (the 10 frames are drawn from them at the end)."""

    def __init__(self, simulator: ForkliftSimulator, skill: str, frame_every: int = 4):
        self.sim = simulator
        self.skill = skill
        self.frame_every = max(1, frame_every)
        self.times: list[float] = []
        self.actions: list[np.ndarray] = []
        self.channels: dict[str, list[np.ndarray]] = {}
        self.phases: list[tuple[str, int]] = []
        self._images: list[np.ndarray] = [simulator.snapshot()]
        self._pending = self._capture()
        self.start = Snapshot(image=self._images[0], time=simulator.time,
                              ground_truth={"state": symbolic_state(simulator)},
                              metadata={"truth": simulator.describe()})

    def _capture(self) -> dict[str, np.ndarray]:
        truth = self.sim.truth()
        v = truth.vehicle
        values = {"fork_tip": np.array(truth.fork_tip),
                  "vehicle": np.array([v.x, v.y, v.theta, v.gamma]),
                  "forks": np.array([truth.forks.shift, truth.forks.lift, truth.forks.tilt])}
        for body in self.sim.pallets:
            x, y, theta = planar_of_matrix(body.pose)
            values[pallet_channel(body.id)] = np.array([x, y, theta, body.pose[2, 3]])
        return values

    def record(self, reference: np.ndarray, phase: str = "") -> None:
        """One applied control period: ``reference`` (5,) and the phase it belonged to."""
        if not self.phases or self.phases[-1][0] != phase:
            self.phases.append((phase, len(self.actions)))
        self.times.append(self.sim.time - self.sim.config.control_period)
        self.actions.append(np.asarray(reference, dtype=float).copy())
        for name, value in self._pending.items():
            self.channels.setdefault(name, []).append(value)
        self._pending = self._capture()
        if len(self.actions) % self.frame_every == 0:
            self._images.append(self.sim.snapshot())

    def record_navigation(self, reference: np.ndarray) -> None:
        """``on_period`` callback of :func:`~bop_forklift_adapt.navigation.navigator.navigate`."""
        self.record(reference, "navigate")

    def finish(self, demo_id: str, metadata: dict, ground_truth: dict) -> Demonstration:
        """The recorded skill as a demonstration (times relative to its start)."""
        if not self.actions:
            raise DemonstrationError(f"skill {self.skill!r} ({demo_id}) recorded no control "
                                     "periods; the controller did not move")
        self._images.append(self.sim.snapshot())
        picks = np.linspace(0, len(self._images) - 1, FRAMES_PER_SKILL).round().astype(int)
        times = np.array(self.times) - self.times[0]
        end = Snapshot(image=self._images[-1], time=float(times[-1]),
                       ground_truth={"state": symbolic_state(self.sim)},
                       metadata={"truth": self.sim.describe()})
        meta = {"action_names": list(REFERENCE_NAMES), "units": list(REFERENCE_UNITS),
                "platform": "forklift-adapt",
                "frames": {"actions": "fork-tip frame F at the period start",
                           "observations": "world W"},
                "phases": [list(p) for p in self.phases], **metadata}
        return Demonstration(
            id=demo_id, times=times, actions=np.array(self.actions),
            observations={k: np.array(v) for k, v in self.channels.items()},
            start=self.start, end=end, frames=[self._images[i] for i in picks],
            metadata=meta, ground_truth={"skill": self.skill, **ground_truth})


class OperatorVariability(BaseModel):
    """How much one operator episode differs from the nominal controller.

    Uniform ranges (low, high) for the classical controller's ``standoff``, ``insertion``,
    ``retreat`` (m) and speeds (m/s); Gaussian standard deviations for the pallets' start
    pose (m, rad) and the navigation end pose (m, rad); ``start_box`` the rectangle
    ``(x_min, y_min, x_max, y_max)`` (m) and heading range (rad) of random starts.
    """

    model_config = ConfigDict(frozen=True)
    standoff: tuple[float, float] = (2.0, 2.4)
    insertion: tuple[float, float] = (1.06, 1.12)
    retreat: tuple[float, float] = (1.9, 2.3)
    approach_speed: tuple[float, float] = (0.3, 0.42)
    insert_speed: tuple[float, float] = (0.16, 0.24)
    pallet_position_std: float = Field(default=0.08, ge=0)
    pallet_heading_std: float = Field(default=math.radians(2.0), ge=0)
    stop_position_std: float = Field(default=0.06, ge=0)
    stop_heading_std: float = Field(default=math.radians(2.0), ge=0)
    start_box: tuple[float, float, float, float] = (1.0, -1.5, 3.0, 1.5)
    start_heading: float = Field(default=math.radians(15.0), ge=0)
    arrival_tolerance: tuple[float, float] = (0.25, math.radians(7.0))


def operator_params(rng: np.random.Generator, variability: OperatorVariability
                    ) -> ClassicalParams:
    """Classical-controller parameters of one operator episode."""
    v = variability
    return ClassicalParams(standoff=rng.uniform(*v.standoff),
                           insertion=rng.uniform(*v.insertion),
                           retreat=rng.uniform(*v.retreat),
                           approach_speed=rng.uniform(*v.approach_speed),
                           retreat_speed=rng.uniform(*v.approach_speed),
                           insert_speed=rng.uniform(*v.insert_speed))


def jittered_scene(scene: SceneSpec, rng: np.random.Generator,
                   variability: OperatorVariability) -> SceneSpec:
    """``scene`` with each pallet moved by the operator model's pallet jitter."""
    v = variability
    pallets = tuple(PalletSpec(**{**p.model_dump(), "pose": PlanarPose(
        x=p.pose.x + rng.normal(0.0, v.pallet_position_std),
        y=p.pose.y + rng.normal(0.0, v.pallet_position_std),
        theta=p.pose.theta + rng.normal(0.0, v.pallet_heading_std))}) for p in scene.pallets)
    return scene.model_copy(update={"pallets": pallets})


def random_start(rng: np.random.Generator, variability: OperatorVariability) -> Planar:
    """A rear-axle start pose drawn uniformly in the start box."""
    x0, y0, x1, y1 = variability.start_box
    return (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)),
            float(rng.uniform(-variability.start_heading, variability.start_heading)))


def unload_approach_tip(target: PlanarPose, params: ClassicalParams) -> Planar:
    """Fork-tip pose in front of a drop-off target where the unload skill starts: the
    carried pallet ``standoff`` before the target (pallet ``insertion`` on the forks)."""
    return compose(target.tuple, (params.insertion - params.standoff, 0.0, 0.0))


def _scene_metadata(sim: ForkliftSimulator) -> dict:
    return {"scene": sim.scene.model_dump(mode="json"),
            "simulator_config": sim.config.model_dump(mode="json")}


def _operator_navigate(sim: ForkliftSimulator, tip_goal: Planar, lift: float,
                       ignore: tuple[str, ...], rng: np.random.Generator,
                       variability: OperatorVariability, demo_id: str,
                       place: str) -> Demonstration:
    """One navigate demonstration: drive so the fork tip ends near ``tip_goal``."""
    goal_tip = (tip_goal[0] + rng.normal(0.0, variability.stop_position_std),
                tip_goal[1] + rng.normal(0.0, variability.stop_position_std),
                tip_goal[2] + rng.normal(0.0, variability.stop_heading_std))
    goal = vehicle_pose_for_tip(goal_tip, sim.config.forks)
    recorder = SkillRecorder(sim, "navigate")
    start_vehicle = sim.truth().vehicle.pose
    meta = {**_scene_metadata(sim), "place": place, "place_pose": list(tip_goal),
            "lift": lift, "start_vehicle": list(start_vehicle), "goal_vehicle": list(goal),
            "carried": [b.id for b in sim.pallets if b.carried]}
    result = navigate(sim, goal, ignore=ignore, lift=lift,
                      on_period=recorder.record_navigation,
                      tolerance=variability.arrival_tolerance)
    if not result.reached:
        raise ControlError(f"{demo_id}: operator navigation to {place} ended "
                           f"{result.error} off the goal")
    return recorder.finish(demo_id, meta, {"place": place})


def record_episode(sim: ForkliftSimulator, rng: np.random.Generator, episode: int,
                   pallet_id: str, target_id: str,
                   variability: OperatorVariability | None = None) -> list[Demonstration]:
    """One operator episode on a reset ``sim``: four demonstrations (module docstring).

    Raises :class:`ControlError` when a controller fails (the caller may skip the episode).
    """
    v = variability or OperatorVariability()
    params = operator_params(rng, v)
    controller = ClassicalLoadUnloadController(sim, params)
    spec = sim.scene.pallet(pallet_id)
    entry = spec.geometry.entry_height(sim.config.forks.tine_thickness)
    demos = []
    approach = compose(spec.pose.tuple, (-params.standoff, 0.0, 0.0))
    demos.append(_operator_navigate(sim, approach, entry, (pallet_id,), rng, v,
                                    f"navigate_e{episode:03d}a", f"site_{pallet_id}"))
    recorder = SkillRecorder(sim, "load_pallet")
    meta = {**_scene_metadata(sim), "pallet": pallet_id, "entity": pallet_id,
            "operator": params.model_dump()}
    controller.record = recorder.record
    run = controller.load(pallet_id)
    if not run.outcome.done:
        raise ControlError(f"episode {episode}: load of {pallet_id} failed: "
                           f"{'; '.join(run.outcome.reasons)}")
    demos.append(recorder.finish(f"load_pallet_e{episode:03d}", meta,
                                 {"outcome": run.outcome.model_dump()}))
    target, support = sim.scene.target_pose(target_id)
    geometry = spec.geometry
    lift = max(sim.truth().forks.lift, support + params.drop_clearance +
               geometry.pocket_top - sim.config.forks.tine_thickness)
    demos.append(_operator_navigate(sim, unload_approach_tip(target, params), lift,
                                    (pallet_id,), rng, v, f"navigate_e{episode:03d}b",
                                    target_id))
    recorder = SkillRecorder(sim, "unload_pallet")
    meta = {**_scene_metadata(sim), "pallet": pallet_id, "entity": target_id,
            "target_pose": list(target.tuple), "support_height": support,
            "operator": params.model_dump()}
    controller.record = recorder.record
    run = controller.unload(pallet_id, target_id)
    if not run.outcome.done:
        raise ControlError(f"episode {episode}: unload of {pallet_id} at {target_id} failed:"
                           f" {'; '.join(run.outcome.reasons)}")
    demos.append(recorder.finish(f"unload_pallet_e{episode:03d}", meta,
                                 {"outcome": run.outcome.model_dump()}))
    return demos


def record_demonstrations(per_skill: int, seed: int = 0, scene: SceneSpec | None = None,
                          targets: tuple[str, ...] | None = None,
                          variability: OperatorVariability | None = None,
                          config: SimulatorConfig | None = None,
                          max_failures: int = 5) -> list[Demonstration]:
    """``per_skill`` demonstrations of each of :data:`SKILLS` from operator episodes.

    Episode ``k`` moves pallet ``k mod P`` to target ``k mod T`` (``targets`` default: the
    ground storage locations, so in the default yard each pallet goes to the zone on its
    side); each starts from a random pose with jittered pallets. An episode
    whose controller fails is dropped (at most ``max_failures``, then
    :class:`DemonstrationError`). Same seed, same demonstrations.
    """
    if per_skill < 1:
        raise DemonstrationError(f"per_skill must be at least 1, got {per_skill}")
    base = scene or default_scene()
    drop_offs = targets or tuple(loc.id for loc in base.locations)
    if not base.pallets or not drop_offs:
        raise DemonstrationError("the scene needs at least one pallet and one drop-off "
                                 f"target; it has pallets {[p.id for p in base.pallets]} and "
                                 f"targets {list(drop_offs)}")
    v = variability or OperatorVariability()
    rng = np.random.default_rng(seed)
    by_skill: dict[str, list[Demonstration]] = {s: [] for s in SKILLS}
    failures: list[str] = []
    episode = 0
    while min(len(d) for d in by_skill.values()) < per_skill:
        pallet = base.pallets[episode % len(base.pallets)].id
        target = drop_offs[episode % len(drop_offs)]
        sim = ForkliftSimulator(jittered_scene(base, rng, v), config)
        sim.reset(seed=int(rng.integers(2**31)), start=random_start(rng, v))
        try:
            demos = record_episode(sim, rng, episode, pallet, target, v)
        except ControlError as exc:
            failures.append(str(exc))
            if len(failures) > max_failures:
                raise DemonstrationError(f"{len(failures)} operator episodes failed; last: "
                                         f"{exc}") from exc
            episode += 1
            continue
        for demo in demos:
            skill = demo.ground_truth["skill"]
            if len(by_skill[skill]) < per_skill:
                by_skill[skill].append(demo)
        episode += 1
    return [d for s in SKILLS for d in by_skill[s]]
