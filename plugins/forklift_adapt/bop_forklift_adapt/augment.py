"""Augmentation projection for the forklift (paper 4.2.2): new complete trajectories.

- ``navigate`` (K = 2): the demonstration's start and goal vehicle poses are remapped
  from the place it drove to onto another place with
  :func:`bop_core.augmentation.navigation_endpoints`; the Hybrid A* planner connects them
  and the base controller drives it (when the remapped start is not drivable the
  vehicle starts where the source started).
- ``load_pallet`` / ``unload_pallet``: the waypoint skeleton is the fork tip ``T_W_F`` at
  the start of every recorded phase and at the end; it is projected onto another pallet
  or drop-off target with :func:`bop_core.augmentation.project_waypoints` (object poses
  include the support height, so a projection onto a truck slot is lifted with it), the
  control prior's :meth:`~bop_forklift_adapt.control.prior.ForkliftControlPrior.plan_reference`
  replans feasible references through it.

Every projection is then *executed* on a simulator holding the source's scene at the
skill start (a carried pallet stays on the forks at the same offset) and recorded like a
demonstration, so the result feeds both the graph and policy training. Metadata records
the source id, both entities and the execution outcome.
"""

from __future__ import annotations

import numpy as np

from bop_core.augmentation import navigation_endpoints, project_waypoints
from bop_core.data.demonstration import Demonstration
from bop_core.errors import ControlError, PlatformError
from bop_core.geometry import Pose
from bop_forklift_adapt.control.prior import ForkliftControlPrior
from bop_forklift_adapt.demonstrations import SkillRecorder, pallet_channel
from bop_forklift_adapt.navigation.navigator import navigate
from bop_forklift_adapt.platform import scene_places
from bop_forklift_adapt.sim.actuators import ForkState, carriage_matrix, vehicle_pose_for_tip
from bop_forklift_adapt.sim.contact import inverse_matrix
from bop_forklift_adapt.sim.planar import Planar, planar_of_matrix, pose_of_planar, se3_matrix
from bop_forklift_adapt.sim.simulator import ForkliftSimulator, SimulatorConfig
from bop_forklift_adapt.world import SceneSpec


def _scene(demo: Demonstration) -> SceneSpec:
    if "scene" not in demo.metadata:
        raise PlatformError(f"demonstration {demo.id!r} has no metadata['scene']; record it "
                            "with bop_forklift_adapt.demonstrations")
    return SceneSpec.model_validate(demo.metadata["scene"])


def _config(demo: Demonstration, config: SimulatorConfig | None) -> SimulatorConfig:
    if config is not None:
        return config
    return SimulatorConfig.model_validate(demo.metadata.get("simulator_config", {}))


def _row(demo: Demonstration, channel: str, index: int) -> np.ndarray:
    if channel not in demo.observations:
        raise PlatformError(f"demonstration {demo.id!r} has no observation {channel!r}; "
                            f"it has {sorted(demo.observations)}")
    return np.asarray(demo.observations[channel][index], dtype=float)


def replay_simulator(demo: Demonstration, config: SimulatorConfig, start: Planar,
                     lift: float) -> ForkliftSimulator:
    """A simulator with the source's pallets as at the skill start, the vehicle at
    ``start`` with the forks at ``lift``; a pallet carried in the source is put on the
    forks at its recorded carriage offset."""
    scene = _scene(demo)
    sim = ForkliftSimulator(scene, config)
    sim.reset(seed=0, start=start, forks=ForkState(lift=max(lift, 0.0)))
    forks0 = _row(demo, "forks", 0)
    vehicle0 = _row(demo, "vehicle", 0)
    source_carriage = carriage_matrix(tuple(vehicle0[:3]), ForkState(
        shift=forks0[0], lift=forks0[1], tilt=forks0[2]), config.forks)
    carriage = carriage_matrix(sim.truth().vehicle.pose, sim.truth().forks, config.forks)
    for body in sim.pallets:
        x, y, theta, z = _row(demo, pallet_channel(body.id), 0)
        pose = se3_matrix(x, y, theta, z)
        if body.id in demo.metadata.get("carried", []) or \
                (demo.ground_truth.get("skill") == "unload_pallet"
                 and body.id == demo.metadata.get("pallet")):
            body.held = inverse_matrix(source_carriage) @ pose
            body.pose = carriage @ body.held
            body.support = None
        else:
            body.pose = pose
    sim.contacts.reset()
    return sim


def _finish(recorder: SkillRecorder, source: Demonstration, target: str, source_entity: str,
            extra: dict) -> Demonstration:
    meta = {k: v for k, v in source.metadata.items() if k != "phases"}
    meta.update({"augmented_from": source.id, "source_entity": source_entity,
                 "target_entity": target, **extra})
    truth = {k: v for k, v in source.ground_truth.items() if k not in ("outcome", "place")}
    return recorder.finish(f"{source.id}+{target}", meta, truth)


def project_navigation(demo: Demonstration, target_place: str,
                       config: SimulatorConfig | None = None) -> Demonstration:
    """K = 2 projection of a navigate demonstration onto ``target_place``."""
    cfg = _config(demo, config)
    places = scene_places(_scene(demo))
    source_place = demo.metadata.get("place")
    if source_place not in places or target_place not in places:
        raise PlatformError(f"navigation projection {demo.id!r}: places must be among "
                            f"{sorted(places)}; got {source_place!r} -> {target_place!r}")
    start = tuple(demo.metadata["start_vehicle"])
    goal = tuple(demo.metadata["goal_vehicle"])
    src_obj = pose_of_planar(places[source_place].tuple)
    tgt_obj = pose_of_planar(places[target_place].tuple)
    lift = float(demo.metadata.get("lift", 0.0))
    ignore = tuple(demo.metadata.get("carried", []))
    ignore += tuple(p for p in (target_place.removeprefix("site_"),) if
                    target_place.startswith("site_"))
    remapped, goal_pose = navigation_endpoints(pose_of_planar(start), pose_of_planar(goal),
                                               src_obj, tgt_obj)
    goal_planar = planar_of_matrix(goal_pose.as_matrix())
    last_error: ControlError | None = None
    for begin in (planar_of_matrix(remapped.as_matrix()), start):
        sim = replay_simulator(demo, cfg, begin, float(_row(demo, "forks", 0)[1]))
        recorder = SkillRecorder(sim, "navigate")
        try:
            result = navigate(sim, goal_planar, ignore=ignore, lift=lift,
                              on_period=recorder.record_navigation, tolerance=(0.25, 0.12))
        except ControlError as exc:
            last_error = exc
            continue
        if result.reached:
            return _finish(recorder, demo, target_place, source_place,
                           {"place": target_place, "start_vehicle": list(begin),
                            "goal_vehicle": list(goal_planar)})
        last_error = ControlError(f"navigation ended {result.error} off the goal")
    raise ControlError(f"projecting {demo.id!r} onto {target_place!r}: {last_error}")


def _object_pose(scene: SceneSpec, demo: Demonstration, entity: str) -> Pose:
    """``T_W_object`` of a pallet (at the skill start) or a drop-off target."""
    if pallet_channel(entity) in demo.observations:
        x, y, theta, z = _row(demo, pallet_channel(entity), 0)
        return pose_of_planar((x, y, theta), z)
    target, height = scene.target_pose(entity)
    return pose_of_planar(target.tuple, height)


def project_manipulation(demo: Demonstration, source_entity: str, target_entity: str,
                         config: SimulatorConfig | None = None) -> Demonstration:
    """Projection of a load/unload demonstration from ``source_entity`` (pallet for
    load, drop-off target for unload) onto ``target_entity``, executed and recorded."""
    cfg = _config(demo, config)
    scene = _scene(demo)
    skill = demo.ground_truth.get("skill")
    starts = [int(index) for _, index in demo.metadata.get("phases", [])]
    indices = sorted({0, *[i for i in starts if 0 < i < len(demo.actions)],
                      len(demo.actions) - 1})
    tips = [_row(demo, "fork_tip", i) for i in indices]
    skeleton = [pose_of_planar((t[0], t[1], t[2]), t[3]) for t in tips]
    projected = project_waypoints(skeleton, _object_pose(scene, demo, source_entity),
                                  _object_pose(scene, demo, target_entity))
    # drop consecutive waypoints that coincide (phases that did not move the fork tip)
    waypoints = [projected[0]]
    for pose in projected[1:]:
        if float(np.linalg.norm(pose.translation - waypoints[-1].translation)) > 0.02:
            waypoints.append(pose)
    if len(waypoints) < 2:
        raise ControlError(f"projecting {demo.id!r}: the fork tip never moved")
    first = planar_of_matrix(waypoints[0].as_matrix())
    lift0 = float(waypoints[0].translation[2])
    start = vehicle_pose_for_tip(first, cfg.forks)
    planner_sim = ForkliftSimulator(scene, cfg)
    planner_sim.reset(seed=0, start=start)
    references = ForkliftControlPrior(planner_sim).plan_reference(waypoints)
    pallet = demo.metadata.get("pallet")
    sim = replay_simulator(demo, cfg, start, lift0)
    if skill == "load_pallet":
        pallet = target_entity
    recorder = SkillRecorder(sim, str(skill))
    for reference in references:
        sim.step(reference)
        recorder.record(reference, "projected")
    if skill == "load_pallet":
        outcome = sim.load_outcome(target_entity)
        extra = {"pallet": target_entity, "entity": target_entity}
    else:
        outcome = sim.unload_outcome(str(pallet), target_entity)
        extra = {"entity": target_entity}
    return _finish(recorder, demo, target_entity, source_entity,
                   {**extra, "outcome": outcome.model_dump()})


def project_demonstration(demo: Demonstration, source_entity: str, target_entity: str,
                          config: SimulatorConfig | None = None) -> Demonstration:
    """The platform's ``project``: dispatch on ``demo.ground_truth['skill']``."""
    skill = demo.ground_truth.get("skill")
    if skill == "navigate":
        return project_navigation(demo, target_entity, config)
    if skill in ("load_pallet", "unload_pallet"):
        return project_manipulation(demo, source_entity, target_entity, config)
    raise PlatformError(f"demonstration {demo.id!r}: cannot project skill {skill!r}; "
                        "expected navigate, load_pallet or unload_pallet")


def augment_demonstrations(demos: list[Demonstration], include_truck: bool = False,
                           config: SimulatorConfig | None = None
                           ) -> tuple[list[Demonstration], list[str]]:
    """Project every demonstration onto every other pallet / place / drop-off target.

    Navigation goes to every other place of the same kind (pallet sites when the forks
    are empty, drop-off targets when loaded); loads onto every other pallet; unloads
    onto every other ground location (and truck slots with ``include_truck``). Only
    projections whose execution succeeds (navigation reached, strong load/unload) are
    kept. Returns the new demonstrations and one line per dropped projection.
    """
    kept: list[Demonstration] = []
    dropped: list[str] = []
    for demo in demos:
        scene = _scene(demo)
        skill = demo.ground_truth.get("skill")
        drop_offs = [loc.id for loc in scene.locations]
        if include_truck:
            drop_offs += [s for t in scene.trucks for s in t.slot_ids()]
        if skill == "navigate":
            loaded = bool(demo.metadata.get("carried"))
            options = drop_offs if loaded else [f"site_{p.id}" for p in scene.pallets]
            source = str(demo.metadata.get("place"))
        elif skill == "load_pallet":
            options = [p.id for p in scene.pallets]
            source = str(demo.metadata.get("pallet"))
        else:
            options = drop_offs
            source = str(demo.metadata.get("entity"))
        for target in options:
            if target == source:
                continue
            try:
                new = project_demonstration(demo, source, target, config)
            except (ControlError, PlatformError) as exc:
                dropped.append(f"{demo.id} -> {target}: {exc}")
                continue
            outcome = new.metadata.get("outcome")
            if outcome is not None and not outcome["strong"]:
                dropped.append(f"{demo.id} -> {target}: execution failed: "
                               f"{'; '.join(outcome['reasons'])}")
                continue
            kept.append(new)
    return kept, dropped
