"""Forklift skill demonstrations from an operator model (paper 5.1.1, 5.2.1).

The operator is the platform's own controllers plus operator-like variability: per
episode the classical controller's distances and speeds are drawn around their defaults
(:class:`OperatorVariability`), the pallets stand slightly off their places, and the
operator ends each navigation a little off the nominal approach pose. One episode
demonstrates the three skills of the vocabulary::

    navigate (start place -> the pallet's place)  load_pallet
    navigate (-> a free target place)  unload_pallet

Yard states (:func:`record_demonstrations`). Each episode follows a plan
(:func:`episode_plans`, a seeded stream of its own): an arrangement of the yard
(:func:`yard_arrangements`: every pallet stands at its own site or at a free storage
zone, at most one pallet per place), a pallet to move and a free target place (a zone or
a free site); the forklift starts *at* another place: the fork tip around that
place's approach pose (:func:`start_pose_at`), so every start state has
``(forklift_at <place>)``. ``randomize_yard=False`` gives the fixed episodes of earlier
versions (pallets at their sites, pallet ``k mod P`` to target ``k mod T``). The sites
are pinned as storage locations of the episode scene (:func:`yard_scene`,
:func:`~bop_forklift_adapt.skill_io.with_site_locations`), so the places stay where they
are while pallets move.

Recording. A :class:`SkillRecorder` is attached to whatever drives the simulator (the
classical controller's ``record`` callback, navigation's ``on_period``) and is called once
per control period *after* the reference was applied. It pairs each control reference
(5,) ``[dx, dy, dtheta, dz, gamma]`` (m, m, rad, m, rad; fork-tip frame ``F``) with the
observation taken *before* it, so ``observations[name][t]`` is what the policy saw when
it chose ``actions[t]``. A navigation is recorded at the navigation reference level
(``metadata["reference_level"] == "navigation"``, paper 4.2.2's K = 2): each period's
action is the operator's *goal* (the fork tip where the drive ends, in the fork-tip frame
at the period start, and the lift change), the reference the platform's navigation module
takes (:mod:`bop_forklift_adapt.navigation.goal_prior`). Observation channels (world
frame ``W``, metres / radians, truth of the simulator):

- ``ee_pose`` (T, 7): ``T_W_F`` of the fork-tip frame as ``x, y, z`` and quaternion
  ``qx, qy, qz, qw`` (yaw and mast tilt), the training layout's end effector;
- ``pose.<entity>`` (T, 7): every pallet frame ``P`` and every place (constant), same
  layout (:mod:`bop_forklift_adapt.skill_io`);
- ``fork_tip`` (T, 4): ``(x, y, theta, z)`` of the fork-tip frame ``F``;
- ``vehicle`` (T, 4): rear-axle ``(x, y, theta)`` and articulation ``gamma``;
- ``forks`` (T, 3): side shift (m), lift (m), tilt (rad);
- ``pallet.<id>`` (T, 4): ``(x, y, theta, z)`` of each pallet frame ``P``.

Snapshots at both skill boundaries carry the true task-level state
(:func:`~bop_forklift_adapt.platform.symbolic_state`) as ``ground_truth["state"]``;
``frames`` are 10 top-view images sampled uniformly over the clip;
``Demonstration.ground_truth["skill"]`` is the skill's vocabulary name. ``metadata`` holds
the scene at the episode start, ``entities`` (the entities the skill acted on, in the
order of :data:`~bop_forklift_adapt.skill_io.ENTITY_ORDER`: navigate ``[target place,
source place]``, load_pallet ``[pallet, place]``, unload_pallet ``[pallet, place]``),
``entity_labels`` (``"pallet"`` / ``"place"`` for every entity of the scene),
``action_names`` and the phase starts.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_core.data.annotation import SkillVocabulary
from bop_core.data.demonstration import Demonstration, Snapshot
from bop_core.errors import ControlError, DemonstrationError
from bop_core.scenarios.forklift_symbolic import HINTS
from bop_forklift_adapt.control.classical import ClassicalLoadUnloadController, ClassicalParams
from bop_forklift_adapt.control.reference import (
    NAVIGATION_LEVEL,
    REFERENCE_NAMES,
    REFERENCE_UNITS,
    reference_between,
)
from bop_forklift_adapt.navigation.goal_prior import REACHED_WITHIN
from bop_forklift_adapt.navigation.run_in import navigate_with_run_in
from bop_forklift_adapt.platform import symbolic_state
from bop_forklift_adapt.sim.actuators import ForkParams, fork_tip_matrix, vehicle_pose_for_tip
from bop_forklift_adapt.sim.planar import Planar, compose, planar_of_matrix
from bop_forklift_adapt.sim.simulator import ForkliftSimulator, SimulatorConfig
from bop_forklift_adapt.skill_io import (
    EE_CHANNEL,
    entity_labels,
    place_matrices,
    pose_channel,
    pose_row,
    pose_rows,
    scene_places,
    site_id,
    with_site_locations,
)
from bop_forklift_adapt.world import PalletSpec, PlanarPose, SceneSpec, default_scene

#: The skill vocabulary of the forklift experiments (paper 5.2.1).
SKILLS = ("navigate", "load_pallet", "unload_pallet")
#: The paper's domain hint for the forklift.
DOMAIN_HINT = HINTS
#: Frames sampled uniformly over a skill for the annotator.
FRAMES_PER_SKILL = 10
#: Second seed word of the random stream that draws the episode plans.
PLAN_STREAM = 1


def vocabulary() -> SkillVocabulary:
    """Skill names and the paper's domain hint."""
    return SkillVocabulary(skills=list(SKILLS), hints=DOMAIN_HINT)


def pallet_channel(pallet_id: str) -> str:
    """Observation channel name of a pallet's planar pose ``(x, y, theta, z)``."""
    return f"pallet.{pallet_id}"


class SkillRecorder:
    """Collects one skill's periods (module docstring); ``frame_every`` periods between
    stored candidate images (the 10 frames are drawn from them at the end).

    Poses are kept as (4, 4) matrices while recording and turned into ``(T, 7)`` rows in
    one batch by :meth:`finish` (recording costs well under a millisecond per period)."""

    def __init__(self, simulator: ForkliftSimulator, skill: str, frame_every: int = 4):
        self.sim = simulator
        self.skill = skill
        self.frame_every = max(1, frame_every)
        self.times: list[float] = []
        self.actions: list[np.ndarray] = []
        self.channels: dict[str, list[np.ndarray]] = {}
        self.matrices: dict[str, list[np.ndarray]] = {}
        self.phases: list[tuple[str, int]] = []
        self.levels: list[str | None] = []
        self._places = {name: pose_row(m) for name, m in place_matrices(simulator.scene).items()}
        self._images: list[np.ndarray] = [simulator.snapshot()]
        self._pending = self._capture()
        self.start = Snapshot(image=self._images[0], time=simulator.time,
                              ground_truth={"state": symbolic_state(simulator)},
                              metadata={"truth": simulator.describe()})

    def _capture(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        sim = self.sim
        v, forks = sim.state, sim.forks.state
        tip = fork_tip_matrix(v.pose, forks, sim.config.forks)
        values = {"fork_tip": np.array([tip[0, 3], tip[1, 3], math.atan2(tip[1, 0], tip[0, 0]),
                                        tip[2, 3]]),
                  "vehicle": np.array([v.x, v.y, v.theta, v.gamma]),
                  "forks": np.array([forks.shift, forks.lift, forks.tilt])}
        matrices = {EE_CHANNEL: tip}
        for body in sim.pallets:
            pose = body.pose
            values[pallet_channel(body.id)] = np.array(
                [pose[0, 3], pose[1, 3], math.atan2(pose[1, 0], pose[0, 0]), pose[2, 3]])
            matrices[pose_channel(body.id)] = pose.copy()
        return values, matrices

    def record(self, reference: np.ndarray, phase: str = "", level: str | None = None
               ) -> None:
        """One applied control period: ``reference`` (5,), the phase it belonged to and
        its reference level (``None``: the per-period control reference)."""
        self.levels.append(level)
        if not self.phases or self.phases[-1][0] != phase:
            self.phases.append((phase, len(self.actions)))
        self.times.append(self.sim.time - self.sim.config.control_period)
        self.actions.append(np.asarray(reference, dtype=float).copy())
        values, matrices = self._pending
        for name, value in values.items():
            self.channels.setdefault(name, []).append(value)
        for name, matrix in matrices.items():
            self.matrices.setdefault(name, []).append(matrix)
        self._pending = self._capture()
        if len(self.actions) % self.frame_every == 0:
            self._images.append(self.sim.snapshot())

    def record_goal(self, goal_tip: Planar, lift: float, phase: str) -> None:
        """One applied period of a navigation to fork-tip goal ``goal_tip`` (world ``(x,
        y, theta)``) with the forks at ``lift`` (m), recorded at the navigation reference
        level (:data:`~bop_forklift_adapt.control.reference.NAVIGATION_LEVEL`): the goal in
        the fork-tip frame at the period start."""
        values = self._pending[0]
        tip, forks = values["fork_tip"], values["forks"]
        goal = (*goal_tip, float(tip[3]) + lift - float(forks[1]))
        self.record(reference_between(tuple(float(v) for v in tip), goal), phase,
                    NAVIGATION_LEVEL)

    def navigation_recorder(self, goal_tip: Planar, lift: float, phase: str = "navigate"
                            ) -> Callable[[np.ndarray], None]:
        """``on_period`` callback recording a navigation to ``goal_tip`` with the forks at
        ``lift`` at the navigation level (:meth:`record_goal`)."""
        def record(_period_reference: np.ndarray) -> None:
            self.record_goal(goal_tip, lift, phase)

        return record

    def _level_metadata(self) -> dict:
        """``reference_level`` when every period is at one named level,
        ``reference_levels`` segments when the level changes, nothing otherwise."""
        segments = [[k, level] for k, level in enumerate(self.levels)
                    if k == 0 or level != self.levels[k - 1]]
        if len(segments) > 1:
            return {"reference_levels": segments}
        return {"reference_level": segments[0][1]} if segments and segments[0][1] else {}

    def observations(self) -> dict[str, np.ndarray]:
        """The recorded channels as arrays (module docstring)."""
        out = {k: np.array(v) for k, v in self.channels.items()}
        out.update({k: pose_rows(np.array(v)) for k, v in self.matrices.items()})
        steps = len(self.actions)
        out.update({pose_channel(name): np.tile(row, (steps, 1))
                    for name, row in self._places.items()})
        return out

    def finish(self, demo_id: str, metadata: dict, ground_truth: dict) -> Demonstration:
        """The recorded skill as a demonstration (times relative to its start).

        ``metadata`` must hold ``entities`` (entity names of the scene, module docstring);
        ``entity_labels`` and the recording conventions are added here."""
        if not self.actions:
            raise DemonstrationError(f"skill {self.skill!r} ({demo_id}) recorded no control "
                                     "periods; the controller did not move")
        labels = entity_labels(self.sim.scene)
        entities = metadata.get("entities")
        if not isinstance(entities, list) or not entities or \
                any(e not in labels for e in entities):
            raise DemonstrationError(f"skill {self.skill!r}: metadata['entities'] "
                                     f"must list entities of the scene {sorted(labels)}; got "
                                     f"{entities!r}", demo_id)
        self._images.append(self.sim.snapshot())
        picks = np.linspace(0, len(self._images) - 1, FRAMES_PER_SKILL).round().astype(int)
        times = np.array(self.times) - self.times[0]
        end = Snapshot(image=self._images[-1], time=float(times[-1]),
                       ground_truth={"state": symbolic_state(self.sim)},
                       metadata={"truth": self.sim.describe()})
        level = self._level_metadata()
        actions_frame = "fork-tip frame F at the period start" + (
            " (at the navigation level: the goal fork tip in F)" if level else "")
        meta = {"action_names": list(REFERENCE_NAMES), "units": list(REFERENCE_UNITS),
                "platform": "forklift-adapt", **level,
                "frames": {"actions": actions_frame,
                           "observations": "world W",
                           EE_CHANNEL: "fork-tip frame F in W: x y z (m), qx qy qz qw"},
                "phases": [list(p) for p in self.phases], **metadata,
                "entity_labels": labels}
        return Demonstration(
            id=demo_id, times=times, actions=np.array(self.actions),
            observations=self.observations(), start=self.start, end=end,
            frames=[self._images[i] for i in picks],
            metadata=meta, ground_truth={"skill": self.skill, **ground_truth})


class OperatorVariability(BaseModel):
    """How much one operator episode differs from the nominal controller.

    Uniform ranges (low, high) for the classical controller's ``standoff``, ``insertion``,
    ``retreat`` (m) and speeds (m/s; backing out of the pockets slower than approaching);
    Gaussian standard deviations for the pallets' pose on their place (m, rad) and the
    navigation end pose (m, rad). An episode starts with the fork tip ``standoff`` in
    front of a place, moved by up to ``start_offset`` (m, uniform, along and across) and
    ``start_heading_offset`` (rad). ``start_box`` /
    ``start_heading`` are the rectangle ``(x_min, y_min, x_max, y_max)`` (m) and heading
    range (rad) of :func:`random_start` (anywhere in the yard, no place).
    """

    model_config = ConfigDict(frozen=True)
    standoff: tuple[float, float] = (2.0, 2.4)
    insertion: tuple[float, float] = (1.06, 1.12)
    retreat: tuple[float, float] = (1.9, 2.3)
    approach_speed: tuple[float, float] = (0.3, 0.42)
    insert_speed: tuple[float, float] = (0.16, 0.24)
    retreat_speed: tuple[float, float] = (0.2, 0.3)
    pallet_position_std: float = Field(default=0.08, ge=0)
    pallet_heading_std: float = Field(default=math.radians(2.0), ge=0)
    stop_position_std: float = Field(default=0.06, ge=0)
    stop_heading_std: float = Field(default=math.radians(2.0), ge=0)
    start_offset: float = Field(default=0.3, ge=0, le=1.0)
    start_heading_offset: float = Field(default=math.radians(5.0), ge=0, le=math.radians(30))
    start_box: tuple[float, float, float, float] = (1.0, -1.5, 3.0, 1.5)
    start_heading: float = Field(default=math.radians(15.0), ge=0)
    arrival_tolerance: tuple[float, float] = (0.25, math.radians(7.0))
    #: The operator lines up with the line drive instead of re-planning the approach when
    #: already this close (lateral m, heading rad, along m; ClassicalParams): the
    #: navigation module's own "already there" (REACHED_WITHIN).
    skip_approach_within: tuple[float, float, float] = REACHED_WITHIN
    #: Record the load's approach as one navigation goal (phase ``approach_goal`` at the
    #: navigation reference level; the learned load then starts with a goal phase that
    #: the navigation module executes, and its line drive starts where an operator's
    #: does). Without it the learned load had to drive the evaluation's reset offsets
    #: (sigma 0.4 m / 15 deg, beyond the demonstrations' 0.25 m / 7 deg) along the
    #: pallet's line itself: at 15-22 deg its on-the-line target lay behind both axles,
    #: the vehicle reversed away from the pallet and the load never finished (14 of 15
    #: failures at n = 5, 50 trials). On the 10-demonstration cycle (50 trials):
    #: 88 % / 92 % strong / soft without, 96 % / 100 % with it.
    approach_as_goal: bool = True


def operator_params(rng: np.random.Generator, variability: OperatorVariability
                    ) -> ClassicalParams:
    """Classical-controller parameters of one operator episode."""
    v = variability
    return ClassicalParams(standoff=rng.uniform(*v.standoff),
                           insertion=rng.uniform(*v.insertion),
                           retreat=rng.uniform(*v.retreat),
                           approach_speed=rng.uniform(*v.approach_speed),
                           retreat_speed=rng.uniform(*v.retreat_speed),
                           insert_speed=rng.uniform(*v.insert_speed),
                           skip_approach_within=v.skip_approach_within)


def _jittered(pose: PlanarPose, rng: np.random.Generator,
              variability: OperatorVariability) -> PlanarPose:
    v = variability
    return PlanarPose(x=pose.x + rng.normal(0.0, v.pallet_position_std),
                      y=pose.y + rng.normal(0.0, v.pallet_position_std),
                      theta=pose.theta + rng.normal(0.0, v.pallet_heading_std))


def jittered_scene(scene: SceneSpec, rng: np.random.Generator,
                   variability: OperatorVariability) -> SceneSpec:
    """``scene`` with each pallet moved by the operator model's pallet jitter (the sites
    move with them unless the scene pins them as locations)."""
    pallets = tuple(PalletSpec(**{**p.model_dump(), "pose": _jittered(p.pose, rng, variability)})
                    for p in scene.pallets)
    return scene.model_copy(update={"pallets": pallets})


def ground_places(scene: SceneSpec) -> list[str]:
    """The sites and storage locations of ``scene`` (where pallets stand on the ground)."""
    slots = _truck_slots(scene)
    return [name for name in scene_places(with_site_locations(scene)) if name not in slots]


def _truck_slots(scene: SceneSpec) -> set[str]:
    return {slot for truck in scene.trucks for slot in truck.slot_ids()}


def _zones(scene: SceneSpec) -> list[str]:
    sites = {site_id(p.id) for p in scene.pallets}
    return [loc.id for loc in scene.locations if loc.id not in sites]


def yard_arrangements(scene: SceneSpec) -> list[dict[str, str]]:
    """Every arrangement ``pallet -> place`` with each pallet at its own site or at a
    storage zone and at most one pallet per place (sorted, so a seeded draw is stable)."""
    zones = _zones(scene)
    options = [[site_id(p.id), *zones] for p in scene.pallets]
    ids = [p.id for p in scene.pallets]
    return [dict(zip(ids, combo, strict=True)) for combo in itertools.product(*options)
            if len(set(combo)) == len(combo)]


def yard_scene(scene: SceneSpec, arrangement: dict[str, str], rng: np.random.Generator,
               variability: OperatorVariability) -> SceneSpec:
    """The episode scene: the sites of ``scene`` pinned as storage locations
    (:func:`~bop_forklift_adapt.skill_io.with_site_locations`) and each pallet standing at
    its place in ``arrangement`` (default its site) with the operator model's jitter."""
    pinned = with_site_locations(scene)
    places = scene_places(pinned)
    slots = _truck_slots(scene)
    pallets = []
    for spec in pinned.pallets:
        place = arrangement.get(spec.id, site_id(spec.id))
        if place not in places or place in slots:
            raise DemonstrationError(f"arrangement puts pallet {spec.id!r} at {place!r}, which "
                                     f"is not a ground place of the scene "
                                     f"{sorted(set(places) - slots)}")
        pallets.append(PalletSpec(**{**spec.model_dump(), "support": "ground",
                                     "pose": _jittered(places[place], rng, variability)}))
    return pinned.model_copy(update={"pallets": tuple(pallets)})


def start_pose_at(place: PlanarPose, rng: np.random.Generator,
                  variability: OperatorVariability, forks: ForkParams) -> Planar:
    """A rear-axle start pose with the fork tip around the approach pose of ``place``
    (a standoff in front of its entry face, facing it; :class:`OperatorVariability`)."""
    v = variability
    offset = (-rng.uniform(*v.standoff) + rng.uniform(-v.start_offset, v.start_offset),
              rng.uniform(-v.start_offset, v.start_offset),
              rng.uniform(-v.start_heading_offset, v.start_heading_offset))
    return vehicle_pose_for_tip(compose(place.tuple, offset), forks)


def random_start(rng: np.random.Generator, variability: OperatorVariability) -> Planar:
    """A rear-axle start pose drawn uniformly in the start box (not at a place)."""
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


def _state_facts(state: tuple[str, ...]) -> tuple[str | None, dict[str, str]]:
    """``(place of forklift_at or None, pallet -> place of its at atom)`` of a state."""
    at_place = None
    pallets: dict[str, str] = {}
    for text in state:
        parts = text.strip("()").split()
        if parts[0] == "forklift_at":
            at_place = parts[1]
        elif parts[0] == "at":
            pallets[parts[1]] = parts[2]
    return at_place, pallets


def _operator_navigate(sim: ForkliftSimulator, tip_goal: Planar, lift: float,
                       ignore: tuple[str, ...], rng: np.random.Generator,
                       variability: OperatorVariability, demo_id: str,
                       place: str, source: str) -> Demonstration:
    """One navigate demonstration from place ``source``: drive so the fork tip ends near
    ``tip_goal`` in front of place ``place``."""
    goal_tip = (tip_goal[0] + rng.normal(0.0, variability.stop_position_std),
                tip_goal[1] + rng.normal(0.0, variability.stop_position_std),
                tip_goal[2] + rng.normal(0.0, variability.stop_heading_std))
    goal = vehicle_pose_for_tip(goal_tip, sim.config.forks)
    recorder = SkillRecorder(sim, "navigate")
    start_vehicle = sim.truth().vehicle.pose
    meta = {**_scene_metadata(sim), "place": place, "source_place": source,
            "entities": [place, source], "place_pose": list(tip_goal),
            "lift": lift, "start_vehicle": list(start_vehicle), "goal_vehicle": list(goal),
            "carried": [b.id for b in sim.pallets if b.carried]}
    result = navigate_with_run_in(sim, goal, ignore=ignore, lift=lift,
                                  on_period=recorder.navigation_recorder(goal_tip, lift),
                                  tolerance=variability.arrival_tolerance)
    if not result.reached:
        raise ControlError(f"{demo_id}: operator navigation to {place} ended "
                           f"{result.error} off the goal")
    return recorder.finish(demo_id, meta, {"place": place})


def record_episode(sim: ForkliftSimulator, rng: np.random.Generator, episode: int,
                   pallet_id: str, target_id: str,
                   variability: OperatorVariability | None = None) -> list[Demonstration]:
    """One operator episode on a reset ``sim``: four demonstrations (module docstring).

    The forklift must start at a place other than the pallet's (``(forklift_at ...)`` in
    the start state), the pallet must stand at a place and ``target_id`` must be a free
    place of the scene (a site only when the scene pins sites as locations, e.g. from
    :func:`yard_scene`); otherwise :class:`DemonstrationError`. Raises
    :class:`ControlError` when a controller fails (the caller may skip the episode).
    """
    v = variability or OperatorVariability()
    start_place, standing = _state_facts(symbolic_state(sim))
    if start_place is None:
        raise DemonstrationError(f"episode {episode}: the forklift starts at no place; start "
                                 "it in front of one (start_pose_at)")
    if pallet_id not in standing:
        raise DemonstrationError(f"episode {episode}: pallet {pallet_id!r} stands at no place "
                                 f"(places taken: {standing})")
    pallet_place = standing[pallet_id]
    if start_place == pallet_place:
        raise DemonstrationError(f"episode {episode}: the forklift already starts at "
                                 f"{pallet_place!r}, the place of {pallet_id!r}; start it "
                                 "at another place")
    drop_offs = {loc.id for loc in sim.scene.locations} | _truck_slots(sim.scene)
    if target_id not in drop_offs or target_id in standing.values():
        raise DemonstrationError(f"episode {episode}: target {target_id!r} must be a free "
                                 f"drop-off place of {sorted(drop_offs)}; pallets stand at "
                                 f"{standing}")
    params = operator_params(rng, v)
    controller = ClassicalLoadUnloadController(sim, params)
    spec = sim.scene.pallet(pallet_id)
    entry = spec.geometry.entry_height(sim.config.forks.tine_thickness)
    demos = []
    approach = compose(spec.pose.tuple, (-params.standoff, 0.0, 0.0))
    # the pallet to load stays an obstacle: a path through it would push it off its place
    demos.append(_operator_navigate(sim, approach, entry, (), rng, v,
                                    f"navigate_e{episode:03d}a", pallet_place, start_place))
    if _state_facts(symbolic_state(sim))[1].get(pallet_id) != pallet_place:
        raise ControlError(f"episode {episode}: the navigation pushed {pallet_id} off "
                           f"{pallet_place}")
    recorder = SkillRecorder(sim, "load_pallet")
    meta = {**_scene_metadata(sim), "pallet": pallet_id, "entity": pallet_id,
            "place": pallet_place, "entities": [pallet_id, pallet_place],
            "operator": params.model_dump()}
    controller.record = recorder.record
    if v.approach_as_goal:  # the approach: a navigation goal
        controller.record_goal = recorder.record_goal
    run = controller.load(pallet_id)
    controller.record_goal = None
    if not run.outcome.done:
        raise ControlError(f"episode {episode}: load of {pallet_id} failed: "
                           f"{'; '.join(run.outcome.reasons)}")
    demos.append(recorder.finish(f"load_pallet_e{episode:03d}", meta,
                                 {"outcome": run.outcome.model_dump()}))
    after_load, _ = _state_facts(symbolic_state(sim))
    if after_load is None:
        raise ControlError(f"episode {episode}: after loading {pallet_id} the forklift is at "
                           "no place")
    target, support = sim.scene.target_pose(target_id)
    geometry = spec.geometry
    lift = max(sim.truth().forks.lift, support + params.drop_clearance +
               geometry.pocket_top - sim.config.forks.tine_thickness)
    demos.append(_operator_navigate(sim, unload_approach_tip(target, params), lift,
                                    (pallet_id,), rng, v, f"navigate_e{episode:03d}b",
                                    target_id, after_load))
    recorder = SkillRecorder(sim, "unload_pallet")
    meta = {**_scene_metadata(sim), "pallet": pallet_id, "entity": target_id,
            "place": target_id, "entities": [pallet_id, target_id],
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


class EpisodePlan(BaseModel):
    """What one operator episode does: the yard ``arrangement`` (pallet -> place), the
    ``pallet`` moved, the ``target`` place and the ``start`` place of the forklift."""

    model_config = ConfigDict(frozen=True)
    arrangement: dict[str, str]
    pallet: str
    target: str
    start: str


def canonical_episodes(scene: SceneSpec) -> list[tuple[dict[str, str], str, str]]:
    """The first episodes of a randomized session: the operator shows the nominal task
    first. Pallet ``k`` goes from its site to zone ``k`` with every other pallet at its
    site; then, with the earlier pallets already in their zones, the last pallet goes to
    its zone. ``(arrangement, pallet, target)`` each."""
    pallets = [p.id for p in scene.pallets]
    zones = _zones(scene)
    sites = {p: site_id(p) for p in pallets}
    out = [(dict(sites), p, zones[k]) for k, p in enumerate(pallets) if k < len(zones)]
    if 1 < len(pallets) <= len(zones):
        moved = {**sites, **{p: zones[k] for k, p in enumerate(pallets[:-1])}}
        out.append((moved, pallets[-1], zones[len(pallets) - 1]))
    return out


def plan_episode(scene: SceneSpec, rng: np.random.Generator, episode: int,
                 randomize_yard: bool = True, targets: tuple[str, ...] | None = None,
                 start_places: tuple[str, ...] | None = None) -> EpisodePlan:
    """Draw one episode (module docstring, "Yard states"). ``targets`` restricts the
    target places (default: every zone and free site when randomized, the zones in turn
    when fixed); ``start_places`` the start places (default: every ground place)."""
    pallets = [p.id for p in scene.pallets]
    places = ground_places(scene)
    canonical = canonical_episodes(scene) if randomize_yard and targets is None else []
    if episode < len(canonical):
        arrangement, pallet, target = canonical[episode]
    elif randomize_yard:
        options = []
        for arrangement in yard_arrangements(scene):
            taken = set(arrangement.values())
            for pallet in pallets:
                free = [t for t in (targets or places) if t not in taken]
                if free:
                    options.append((arrangement, pallet, sorted(free)))
        if not options:
            raise DemonstrationError(f"no yard arrangement leaves one of the targets "
                                     f"{list(targets or places)} free")
        arrangement, pallet, free = options[int(rng.integers(len(options)))]
        target = free[int(rng.integers(len(free)))]
    else:
        drop_offs = targets or tuple(_zones(scene))
        arrangement = {p: site_id(p) for p in pallets}
        pallet = pallets[episode % len(pallets)]
        target = drop_offs[episode % len(drop_offs)]
    starts = [p for p in (start_places or places) if p != arrangement[pallet]]
    if not starts:
        raise DemonstrationError(f"no start place other than {arrangement[pallet]!r} among "
                                 f"{list(start_places or places)}")
    start = sorted(starts)[int(rng.integers(len(starts)))]
    return EpisodePlan(arrangement=arrangement, pallet=pallet, target=target, start=start)


def episode_plans(scene: SceneSpec, seed: int = 0, randomize_yard: bool = True,
                  targets: tuple[str, ...] | None = None,
                  start_places: tuple[str, ...] | None = None) -> Iterator[EpisodePlan]:
    """The endless sequence of episode plans :func:`record_demonstrations` follows for
    ``seed`` (their own random stream: a failed episode skips its plan, it does not
    shift the later ones)."""
    rng = np.random.default_rng([seed, PLAN_STREAM])
    for episode in itertools.count():
        yield plan_episode(scene, rng, episode, randomize_yard, targets, start_places)


def _continued_scene(sim: ForkliftSimulator) -> SceneSpec:
    """The scene as it stands now: every pallet at its current pose (on the ground)."""
    pallets = []
    for spec in sim.scene.pallets:
        x, y, theta = planar_of_matrix(sim.pallet(spec.id).pose)
        pallets.append(spec.model_copy(update={"pose": PlanarPose(x=x, y=y, theta=theta),
                                               "support": "ground"}))
    return sim.scene.model_copy(update={"pallets": tuple(pallets)})


def session_moves(scene: SceneSpec) -> list[tuple[str, str]]:
    """The canonical start of a chained session, ``(pallet, target)`` each: pallet ``k``
    to zone ``k`` in turn (the nominal task, ending with every pallet in its zone), then
    each back to its site."""
    pallets = [p.id for p in scene.pallets]
    zones = _zones(scene)
    there = [(p, zones[k]) for k, p in enumerate(pallets) if k < len(zones)]
    return there + [(p, site_id(p)) for p, _ in there]


def next_chained_plan(scene: SceneSpec, state: tuple[str, ...], rng: np.random.Generator,
                      episode: int, targets: tuple[str, ...] | None = None
                      ) -> EpisodePlan | None:
    """The next episode of a chained session from the true ``state``: move ``episode`` of
    :func:`session_moves` when it is possible from the yard as it stands, else a random
    pallet (not at the forklift's place) to a random free place. None when nothing can
    be moved."""
    at, standing = _state_facts(state)
    if at is None:
        return None
    moves = session_moves(scene) if targets is None else []
    if episode < len(moves):
        pallet, target = moves[episode]
        if pallet in standing and standing[pallet] != at and target not in standing.values():
            return EpisodePlan(arrangement=dict(standing), pallet=pallet, target=target,
                               start=at)
    places = ground_places(scene)
    options = [(p, t) for p in sorted(standing) if standing[p] != at
               for t in sorted(targets or places) if t not in standing.values()]
    if not options:
        return None
    pallet, target = options[int(rng.integers(len(options)))]
    return EpisodePlan(arrangement=dict(standing), pallet=pallet, target=target, start=at)


def record_demonstrations(per_skill: int, seed: int = 0, scene: SceneSpec | None = None,
                          targets: tuple[str, ...] | None = None,
                          variability: OperatorVariability | None = None,
                          config: SimulatorConfig | None = None,
                          max_failures: int = 5, randomize_yard: bool = True,
                          start_places: tuple[str, ...] | None = None,
                          chained: bool = False) -> list[Demonstration]:
    """``per_skill`` demonstrations of each of :data:`SKILLS` from operator episodes.

    Episode ``k`` follows plan ``k`` of :func:`episode_plans` (randomized yard, or the
    fixed episodes with ``randomize_yard=False``), is built by :func:`yard_scene` and
    starts at a place (:func:`start_pose_at`); its demonstrations carry the plan as
    ``metadata["episode_plan"]``. With ``chained`` the operator works one *session*:
    each episode starts where the previous one ended (same yard, same vehicle pose), the
    canonical moves first (:func:`session_moves`), then random ones
    (:func:`next_chained_plan`), so the demonstrations form one walk through the yard's
    states; a failed episode starts a new session. Chained episodes are kept whole, so
    ``navigate`` (twice per episode) gets ``2 * per_skill`` demonstrations. An episode
    whose controller fails is dropped (at most ``max_failures``, then
    :class:`DemonstrationError`). Same seed, same demonstrations.
    """
    if per_skill < 1:
        raise DemonstrationError(f"per_skill must be at least 1, got {per_skill}")
    base = scene or default_scene()
    if not base.pallets or not (targets or _zones(base)):
        raise DemonstrationError("the scene needs at least one pallet and one drop-off "
                                 f"target; it has pallets {[p.id for p in base.pallets]} and "
                                 f"zones {_zones(base)}")
    v = variability or OperatorVariability()
    rng = np.random.default_rng(seed)
    by_skill: dict[str, list[Demonstration]] = {s: [] for s in SKILLS}
    failures: list[str] = []
    plans = episode_plans(base, seed, randomize_yard, targets, start_places)
    session: ForkliftSimulator | None = None
    session_episode = 0
    for episode in itertools.count():
        if min(len(d) for d in by_skill.values()) >= per_skill:
            break
        if chained and session is not None:
            plan = next_chained_plan(base, symbolic_state(session), rng, session_episode,
                                     targets)
            if plan is None:
                session = None
        if not chained or session is None:
            plan = next(plans) if not chained else plan_episode(
                base, rng, 0, randomize_yard, targets, start_places)
            session_episode = 0
            episode_scene = yard_scene(base, plan.arrangement, rng, v)
            sim = ForkliftSimulator(episode_scene, config)
            start = start_pose_at(scene_places(episode_scene)[plan.start], rng, v,
                                  sim.config.forks)
            sim.reset(seed=int(rng.integers(2**31)), start=start)
        else:
            vehicle = session.truth().vehicle
            sim = ForkliftSimulator(_continued_scene(session), config)
            sim.reset(seed=int(rng.integers(2**31)), start=vehicle)
        try:
            demos = record_episode(sim, rng, episode, plan.pallet, plan.target, v)
        except ControlError as exc:
            failures.append(str(exc))
            session = None
            if len(failures) > max_failures:
                raise DemonstrationError(f"{len(failures)} operator episodes failed; last: "
                                         f"{exc}") from exc
            continue
        session, session_episode = sim, session_episode + 1
        for demo in demos:
            demo.metadata["episode_plan"] = plan.model_dump()
            skill = demo.ground_truth["skill"]
            if chained or len(by_skill[skill]) < per_skill:
                by_skill[skill].append(demo)
    return [d for s in SKILLS for d in by_skill[s]]
