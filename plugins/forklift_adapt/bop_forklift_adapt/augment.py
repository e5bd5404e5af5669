"""Augmentation projection for the forklift (paper 4.2.2): new complete trajectories.

:func:`project_demonstration` (the platform's ``project``) takes a source entity from
the demonstration's ``metadata["entities"]`` and a target entity of the same kind:

- ``navigate`` ``[target place, source place]`` (K = 2): projecting the *target* place
  remaps the goal vehicle pose from the place it drove to onto another place with
  :func:`bop_core.augmentation.navigation_endpoints`; the vehicle starts where the source
  started (its ``robot_start``: a start re-based with the goal lands at no place, and the
  graph would gain start states without ``forklift_at`` that no plan can reach);
  projecting the *source* place
  re-bases the start onto another place and keeps the goal (a loaded navigation can
  only start at a free place: the forklift just loaded there). The Hybrid A* planner
  connects them and the base controller drives it.
- ``load_pallet`` ``[pallet, place]``: onto another pallet (the place becomes the one it
  stands at) or onto another place (the pallet standing there is loaded; an empty place
  cannot be projected onto);
- ``unload_pallet`` ``[pallet, place]``: onto another free place (the pallet on the forks
  stays; projecting the pallet is refused).

For load/unload the waypoint skeleton is the fork tip ``T_W_F`` at the start of every
recorded phase and at the end; it is projected with
:func:`bop_core.augmentation.project_waypoints` (object poses include the support
height, so a projection onto a truck slot is lifted with it), the control prior's
:meth:`~bop_forklift_adapt.control.prior.ForkliftControlPrior.plan_reference` replans
feasible references through it.

Every projection is then *executed* on a simulator holding the source's scene at the
skill start (a carried pallet stays on the forks at the same offset; the sites are pinned
as storage locations, so a pallet can be set down at a free site) and recorded like a
demonstration: same channels (``ee_pose``, ``pose.<entity>``, ...) and metadata, with
``entities`` substituted, ``entity_substitution`` (old -> new entity, position by
position), the source id, both entities and the execution outcome. A projection that is
impossible raises :class:`~bop_core.errors.PlatformError`, one whose execution fails
:class:`~bop_core.errors.ControlError` (both :class:`~bop_core.errors.BopError`).
"""

from __future__ import annotations

import numpy as np

from bop_core.augmentation import navigation_endpoints, project_waypoints
from bop_core.data.demonstration import Demonstration
from bop_core.errors import ControlError, PlatformError
from bop_core.geometry import Pose
from bop_forklift_adapt.control.prior import ForkliftControlPrior
from bop_forklift_adapt.control.reference import NAVIGATION_LEVEL
from bop_forklift_adapt.demonstrations import SkillRecorder, pallet_channel
from bop_forklift_adapt.navigation.goal_prior import execute_goal
from bop_forklift_adapt.navigation.navigator import navigate
from bop_forklift_adapt.navigation.run_in import navigate_with_run_in
from bop_forklift_adapt.platform import StateThresholds, nearest_place
from bop_forklift_adapt.sim.actuators import ForkState, carriage_matrix, vehicle_pose_for_tip
from bop_forklift_adapt.sim.contact import inverse_matrix
from bop_forklift_adapt.sim.planar import (
    Planar,
    compose,
    planar_of_matrix,
    pose_of_planar,
    se3_matrix,
)
from bop_forklift_adapt.sim.simulator import ForkliftSimulator, SimulatorConfig
from bop_forklift_adapt.skill_io import (
    ENTITY_ORDER,
    entity_labels,
    place_matrices,
    scene_places,
    with_site_locations,
)
from bop_forklift_adapt.world import SceneSpec


def _scene(demo: Demonstration) -> SceneSpec:
    if "scene" not in demo.metadata:
        raise PlatformError(f"demonstration {demo.id!r} has no metadata['scene']; record it "
                            "with bop_forklift_adapt.demonstrations")
    return with_site_locations(SceneSpec.model_validate(demo.metadata["scene"]))


def _config(demo: Demonstration, config: SimulatorConfig | None) -> SimulatorConfig:
    if config is not None:
        return config
    return SimulatorConfig.model_validate(demo.metadata.get("simulator_config", {}))


def _row(demo: Demonstration, channel: str, index: int) -> np.ndarray:
    if channel not in demo.observations:
        raise PlatformError(f"demonstration {demo.id!r} has no observation {channel!r}; "
                            f"it has {sorted(demo.observations)}")
    return np.asarray(demo.observations[channel][index], dtype=float)


def _entities(demo: Demonstration) -> list[str]:
    entities = demo.metadata.get("entities")
    if not isinstance(entities, list) or len(entities) != 2:
        raise PlatformError(f"demonstration {demo.id!r} has no metadata['entities'] pair "
                            f"(got {entities!r}); record it with "
                            "bop_forklift_adapt.demonstrations")
    return [str(e) for e in entities]


def _carried(demo: Demonstration) -> set[str]:
    """Pallets on the forks at the skill start."""
    carried = set(demo.metadata.get("carried", []))
    if demo.ground_truth.get("skill") == "unload_pallet":
        carried.add(str(demo.metadata.get("pallet")))
    return carried


def standing_pallets(demo: Demonstration, radius: float | None = None) -> dict[str, str]:
    """Place -> the pallet resting on it at the skill start (within ``radius`` m of the
    place, default :class:`~bop_forklift_adapt.platform.StateThresholds`' place radius)."""
    limit = StateThresholds().place_radius_m if radius is None else radius
    places = scene_places(_scene(demo))
    carried = _carried(demo)
    out: dict[str, str] = {}
    for spec in _scene(demo).pallets:
        pallet = spec.id
        if pallet_channel(pallet) not in demo.observations or pallet in carried:
            continue
        x, y = _row(demo, pallet_channel(pallet), 0)[:2]
        place, distance = nearest_place(places, x, y)
        if distance <= limit:
            out[place] = pallet
    return out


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
    carried = _carried(demo)
    for body in sim.pallets:
        x, y, theta, z = _row(demo, pallet_channel(body.id), 0)
        pose = se3_matrix(x, y, theta, z)
        if body.id in carried:
            body.held = inverse_matrix(source_carriage) @ pose
            body.pose = carriage @ body.held
            body.support = None
        else:
            body.pose = pose
    sim.contacts.reset()
    return sim


def _finish(recorder: SkillRecorder, source: Demonstration, target: str, source_entity: str,
            entities: list[str], extra: dict, suffix: str | None = None) -> Demonstration:
    """The projected demonstration ``<source id>+<suffix or target>``."""
    meta = {k: v for k, v in source.metadata.items() if k not in ("phases", "entity_labels")}
    old = _entities(source)
    meta.update({"augmented_from": source.id, "source_entity": source_entity,
                 "target_entity": target, "entities": entities,
                 "entity_substitution": {a: b for a, b in zip(old, entities, strict=True)
                                         if a != b}, **extra})
    truth = {k: v for k, v in source.ground_truth.items() if k not in ("outcome", "place")}
    return recorder.finish(f"{source.id}+{suffix or target}", meta, truth)


def _drive(demo: Demonstration, cfg: SimulatorConfig, begin: Planar, goal: Planar,
           ignore: tuple[str, ...]) -> SkillRecorder:
    """Drive from vehicle pose ``begin`` to ``goal``; the recorder of the drive."""
    lift = float(demo.metadata.get("lift", 0.0))
    sim = replay_simulator(demo, cfg, begin, float(_row(demo, "forks", 0)[1]))
    recorder = SkillRecorder(sim, "navigate")
    goal_tip = compose(goal, (cfg.forks.tip_x, 0.0, 0.0))
    result = navigate_with_run_in(sim, goal, ignore=ignore, lift=lift,
                                  on_period=recorder.navigation_recorder(goal_tip, lift),
                                  tolerance=(0.25, 0.12))
    if not result.reached:
        raise ControlError(f"navigation ended {result.error} off the goal")
    return recorder


def project_navigation(demo: Demonstration, target_place: str,
                       config: SimulatorConfig | None = None) -> Demonstration:
    """K = 2 projection of a navigate demonstration's *target* place onto ``target_place``."""
    cfg = _config(demo, config)
    places = scene_places(_scene(demo))
    destination, source_place = _entities(demo)
    if target_place not in places or destination not in places:
        raise PlatformError(f"navigation projection {demo.id!r}: places must be among "
                            f"{sorted(places)}; got {destination!r} -> {target_place!r}")
    start = tuple(demo.metadata["start_vehicle"])
    goal = tuple(demo.metadata["goal_vehicle"])
    _, goal_pose = navigation_endpoints(
        pose_of_planar(start), pose_of_planar(goal), pose_of_planar(places[destination].tuple),
        pose_of_planar(places[target_place].tuple), robot_start=pose_of_planar(start))
    goal_planar = planar_of_matrix(goal_pose.as_matrix())
    try:
        recorder = _drive(demo, cfg, start, goal_planar,
                          tuple(demo.metadata.get("carried", [])))
    except ControlError as exc:
        raise ControlError(f"projecting {demo.id!r} onto {target_place!r}: {exc}") from exc
    return _finish(recorder, demo, target_place, destination, [target_place, source_place],
                   {"place": target_place, "source_place": source_place,
                    "start_vehicle": list(start), "goal_vehicle": list(goal_planar)})


def project_navigation_source(demo: Demonstration, new_source: str,
                              config: SimulatorConfig | None = None) -> Demonstration:
    """Projection of a navigate demonstration's *source* place onto ``new_source``: the
    start is re-based onto ``new_source`` (same pose relative to it), the goal is kept."""
    cfg = _config(demo, config)
    places = scene_places(_scene(demo))
    destination, source_place = _entities(demo)
    if new_source not in places or source_place not in places:
        raise PlatformError(f"navigation projection {demo.id!r}: places must be among "
                            f"{sorted(places)}; got {source_place!r} -> {new_source!r}")
    if new_source == destination:
        raise PlatformError(f"navigation projection {demo.id!r}: the new source {new_source!r}"
                            " is the destination; there is nothing to drive")
    carried = tuple(demo.metadata.get("carried", []))
    if carried and new_source in standing_pallets(demo):
        raise PlatformError(f"navigation projection {demo.id!r}: a loaded navigation cannot "
                            f"start at {new_source!r}, where "
                            f"{standing_pallets(demo)[new_source]!r} stands")
    start = tuple(demo.metadata["start_vehicle"])
    goal = tuple(demo.metadata["goal_vehicle"])
    remapped, _ = navigation_endpoints(
        pose_of_planar(start), pose_of_planar(goal), pose_of_planar(places[source_place].tuple),
        pose_of_planar(places[new_source].tuple), target_goal=pose_of_planar(goal))
    begin = planar_of_matrix(remapped.as_matrix())
    try:
        recorder = _drive(demo, cfg, begin, goal, carried)
    except ControlError as exc:
        raise ControlError(f"projecting the start of {demo.id!r} onto {new_source!r}: "
                           f"{exc}") from exc
    return _finish(recorder, demo, new_source, source_place, [destination, new_source],
                   {"place": destination, "source_place": new_source,
                    "start_vehicle": list(begin), "goal_vehicle": list(goal)},
                   suffix=f"from_{new_source}")


def _object_pose(scene: SceneSpec, demo: Demonstration, entity: str) -> Pose:
    """``T_W_object`` of a pallet (at the skill start) or a place (at its support)."""
    if pallet_channel(entity) in demo.observations:
        x, y, theta, z = _row(demo, pallet_channel(entity), 0)
        return pose_of_planar((x, y, theta), z)
    places = place_matrices(scene)
    if entity not in places:
        raise PlatformError(f"{entity!r} is neither a pallet nor a place of the scene of "
                            f"{demo.id!r}; places: {sorted(places)}")
    return Pose.from_matrix(places[entity])


def _manipulation_targets(demo: Demonstration, source_entity: str, target_entity: str
                          ) -> tuple[str, str, str, str]:
    """``(pallet, place, source object, target object)`` of a load/unload projection:
    the entities of the projected demonstration and the objects whose poses re-base the
    waypoints (module docstring); :class:`PlatformError` when impossible."""
    skill = demo.ground_truth.get("skill")
    pallet, place = _entities(demo)
    scene = _scene(demo)
    labels = entity_labels(scene)
    standing = standing_pallets(demo)
    if labels.get(target_entity) != labels.get(source_entity):
        raise PlatformError(f"{demo.id!r}: cannot project {labels.get(source_entity)} "
                            f"{source_entity!r} onto {target_entity!r} "
                            f"({labels.get(target_entity, 'not an entity of the scene')})")
    if skill == "load_pallet":
        if source_entity == pallet:
            at = {p: place_ for place_, p in standing.items()}
            if target_entity not in at:
                raise PlatformError(f"{demo.id!r}: pallet {target_entity!r} stands at no "
                                    "place; it cannot be loaded like the source")
            return target_entity, at[target_entity], pallet, target_entity
        if target_entity not in standing:
            raise PlatformError(f"{demo.id!r}: no pallet stands at {target_entity!r} to load")
        return standing[target_entity], target_entity, pallet, standing[target_entity]
    if source_entity == pallet:
        raise PlatformError(f"{demo.id!r}: an unload projects onto places only; the pallet "
                            f"{pallet!r} on the forks stays")
    if target_entity in standing:
        raise PlatformError(f"{demo.id!r}: {standing[target_entity]!r} already stands at "
                            f"{target_entity!r}; it is no drop-off")
    return pallet, target_entity, place, target_entity


#: Phases of the classical controller by how a projection re-executes them.
NAVIGATION_PHASES = ("approach", "approach_goal", "retry")
LINE_PHASES = {"align": "approach_speed", "place": "approach_speed", "insert": "insert_speed",
               "retract": "retreat_speed", "back_off": "retreat_speed"}
FORK_PHASES = ("lift", "lower", "settle")


def _phase_spans(demo: Demonstration) -> list[tuple[str, int, int]]:
    """``(phase, first period, last observation index)`` of each recorded phase; the last
    index is where the next phase starts (or the final observation)."""
    phases = [(str(name), int(index)) for name, index in demo.metadata.get("phases", [])]
    phases = [p for p in phases if 0 <= p[1] < len(demo.actions)]
    if not phases or phases[0][1] != 0:
        phases.insert(0, ("start", 0))
    ends = [index for _, index in phases[1:]] + [len(demo.actions) - 1]
    return [(name, start, end) for (name, start), end in zip(phases, ends, strict=True)
            if end > start]


def _goal_spans(demo: Demonstration, spans: list[tuple[str, int, int]]) -> set[int]:
    """Indices of the spans recorded at the navigation reference level (a goal)."""
    from bop_core.reference_levels import level_segments

    segments = level_segments(demo)
    def level_at(step: int) -> str | None:
        return [level for first, level in segments if first <= step][-1]

    return {k for k, (_, start, _) in enumerate(spans) if level_at(start) == NAVIGATION_LEVEL}


def _execute_phases(sim: ForkliftSimulator, recorder: SkillRecorder, demo: Demonstration,
                    waypoints: list[Pose], tines: list[Pose], lifts: list[float],
                    spans: list[tuple[str, int, int]], avoid: tuple[str, ...],
                    goal_spans: set[int] = frozenset()) -> None:
    """Re-execute the source's phases on ``sim`` toward the projected phase ends: the
    fork tip ``waypoints`` (frame ``F``), the same shifted by the side shift (``tines``,
    where the tines really were) and the fork heights ``lifts`` (m). Navigation phases run
    :func:`~bop_forklift_adapt.navigation.navigator.navigate` to the fork-tip waypoint
    (pallet ``avoid`` is an obstacle unless no path exists otherwise), line phases the
    prior's line drive along the tines' line (the side shift follows it, as in eq. 11),
    fork phases move the lift alone. The spans in ``goal_spans`` were one navigation goal:
    their waypoint is the projected goal, executed and recorded as a goal
    (:func:`~bop_forklift_adapt.navigation.goal_prior.execute_goal`)."""
    from bop_forklift_adapt.control.classical import ClassicalParams
    from bop_forklift_adapt.control.line_drive import drive_line, settle_lift

    operator = ClassicalParams(**demo.metadata.get("operator", {}))
    period = sim.config.control_period
    for k, ((phase, _, _), goal, line, lift) in enumerate(zip(spans, waypoints, tines, lifts,
                                                               strict=True)):
        def apply(reference: np.ndarray, phase: str = phase) -> None:
            sim.step(reference)
            recorder.record(reference, phase)

        tip = planar_of_matrix(goal.as_matrix())
        if k in goal_spans:
            def record_goal(_reference: np.ndarray, tip: Planar = tip, lift: float = lift,
                            phase: str = phase) -> None:
                recorder.record_goal(tip, lift, phase)

            try:
                execute_goal(sim, sim.fork_tip()[:3], tip, lift, on_period=record_goal)
            except ControlError:
                execute_goal(sim, sim.fork_tip()[:3], tip, lift, ignore=avoid,
                             on_period=record_goal)
        elif phase in LINE_PHASES:
            settle_lift(lambda: sim.truth().forks.lift, apply, lift)
            drive_line(sim.fork_tip, lambda: sim.truth().vehicle.speed, apply,
                       planar_of_matrix(line.as_matrix()), 0.0,
                       float(getattr(operator, LINE_PHASES[phase])), lift, period,
                       operator.deceleration)
        elif phase in FORK_PHASES:
            settle_lift(lambda: sim.truth().forks.lift, apply, lift)
        else:
            target = vehicle_pose_for_tip(tip, sim.config.forks)

            def log(reference: np.ndarray, phase: str = phase) -> None:
                recorder.record(reference, phase)

            try:
                navigate(sim, target, lift=lift, on_period=log)
            except ControlError:
                navigate(sim, target, ignore=avoid, lift=lift, on_period=log)
            settle_lift(lambda: sim.truth().forks.lift, apply, lift)


def project_manipulation(demo: Demonstration, source_entity: str, target_entity: str,
                         config: SimulatorConfig | None = None) -> Demonstration:
    """Projection of a load/unload demonstration from ``source_entity`` onto
    ``target_entity`` (module docstring), executed and recorded.

    The fork tip at the end of every recorded phase is re-based onto the target object
    (eq. 4; heights follow the support) and each phase is re-executed by the control
    prior's own motions toward it (:func:`_execute_phases`); a demonstration whose phases
    are not the classical controller's is replanned as a whole by
    :meth:`~bop_forklift_adapt.control.prior.ForkliftControlPrior.plan_reference`."""
    cfg = _config(demo, config)
    scene = _scene(demo)
    skill = str(demo.ground_truth.get("skill"))
    pallet, place, source_object, target_object = _manipulation_targets(
        demo, source_entity, target_entity)
    source_pose = _object_pose(scene, demo, source_object)
    target_pose = _object_pose(scene, demo, target_object)
    rise = float(target_pose.translation[2] - source_pose.translation[2])
    spans = _phase_spans(demo)
    indices = [0] + [end for _, _, end in spans]
    tips = [_row(demo, "fork_tip", i) for i in indices]
    shifts = [float(_row(demo, "forks", i)[0]) for i in indices]
    goal_spans = _goal_spans(demo, spans)
    for k in goal_spans:  # a goal span ends at its goal, not where the tip happened to stop
        start, end = spans[k][1], spans[k][2]
        goal = compose(tuple(_row(demo, "fork_tip", start)[:3]), tuple(demo.actions[start][:3]))
        tips[k + 1] = np.array([*goal, _row(demo, "fork_tip", end)[3]])
    skeleton = [pose_of_planar((t[0], t[1], t[2]), t[3]) for t in tips]
    shifted = [pose_of_planar(compose((t[0], t[1], t[2]), (0.0, shift, 0.0)), t[3])
               for t, shift in zip(tips, shifts, strict=True)]
    waypoints = project_waypoints(skeleton, source_pose, target_pose)
    tines = project_waypoints(shifted, source_pose, target_pose)
    lifts = [float(_row(demo, "forks", i)[1]) + rise for i in indices]
    first = planar_of_matrix(waypoints[0].as_matrix())
    start = vehicle_pose_for_tip(first, cfg.forks)
    sim = replay_simulator(demo, cfg, start, lifts[0])
    recorder = SkillRecorder(sim, skill)
    known = set(NAVIGATION_PHASES) | set(LINE_PHASES) | set(FORK_PHASES)
    if all(phase in known for phase, _, _ in spans):
        _execute_phases(sim, recorder, demo, waypoints[1:], tines[1:], lifts[1:], spans,
                        (pallet,) if skill == "load_pallet" else (), goal_spans)
    else:
        planner_sim = ForkliftSimulator(scene, cfg)
        planner_sim.reset(seed=0, start=start)
        distinct = [waypoints[0]] + [w for prev, w in zip(waypoints[:-1], waypoints[1:],
                                                           strict=True)
                                     if np.linalg.norm(w.translation - prev.translation) > 0.02]
        if len(distinct) < 2:
            raise ControlError(f"projecting {demo.id!r}: the fork tip never moved")
        for reference in ForkliftControlPrior(planner_sim).plan_reference(distinct):
            sim.step(reference)
            recorder.record(reference, "projected")
    if skill == "load_pallet":
        outcome = sim.load_outcome(pallet)
        extra = {"pallet": pallet, "entity": pallet, "place": place}
    else:
        outcome = sim.unload_outcome(pallet, place)
        target, support = scene.target_pose(place)
        extra = {"entity": place, "place": place, "target_pose": list(target.tuple),
                 "support_height": support}
    return _finish(recorder, demo, target_entity, source_entity, [pallet, place],
                   {**extra, "outcome": outcome.model_dump()})


def project_demonstration(demo: Demonstration, source_entity: str, target_entity: str,
                          config: SimulatorConfig | None = None) -> Demonstration:
    """The platform's ``project``: ``source_entity`` is one of ``metadata["entities"]``,
    ``target_entity`` another entity of the scene of the same kind (module docstring)."""
    skill = demo.ground_truth.get("skill")
    if skill not in ENTITY_ORDER:
        raise PlatformError(f"demonstration {demo.id!r}: cannot project skill {skill!r}; "
                            f"expected one of {sorted(ENTITY_ORDER)}")
    entities = _entities(demo)
    if source_entity not in entities:
        raise PlatformError(f"demonstration {demo.id!r} ({skill}) acted on {entities} "
                            f"({', '.join(ENTITY_ORDER[skill])}); {source_entity!r} is none "
                            "of them")
    if target_entity == source_entity or target_entity in entities:
        raise PlatformError(f"demonstration {demo.id!r}: target {target_entity!r} is already "
                            f"one of its entities {entities}")
    if skill == "navigate":
        if source_entity == entities[0]:
            return project_navigation(demo, target_entity, config)
        return project_navigation_source(demo, target_entity, config)
    return project_manipulation(demo, source_entity, target_entity, config)


def _projection_options(demo: Demonstration, include_truck: bool) -> tuple[str, list[str]]:
    """``(source entity, target entities)`` :func:`augment_demonstrations` tries."""
    scene = _scene(demo)
    skill = demo.ground_truth.get("skill")
    entities = _entities(demo)
    standing = standing_pallets(demo)
    slots = {s for t in scene.trucks for s in t.slot_ids()}
    ground = [p for p in scene_places(scene) if p not in slots]
    drop_offs = [p for p in ground + (sorted(slots) if include_truck else [])
                 if p not in standing]
    if skill == "navigate":
        if demo.metadata.get("carried"):
            # loaded, also up to a place where a pallet stands: the graph then shows a state
            # in which a pallet waits but cannot be loaded (the forks hold one at a time)
            options = drop_offs + sorted(p for p in ground if p in standing)
        else:
            options = sorted(standing)
        return entities[0], [p for p in options if p not in entities]
    if skill == "load_pallet":
        return entities[0], [p for p in standing.values() if p != entities[0]]
    return entities[1], [p for p in drop_offs if p != entities[1]]


def augment_demonstrations(demos: list[Demonstration], include_truck: bool = False,
                           config: SimulatorConfig | None = None
                           ) -> tuple[list[Demonstration], list[str]]:
    """Project every demonstration onto every other pallet / place of its kind.

    Navigation's target place goes to every other place it can drive up to (places with a
    pallet when the forks are empty; when loaded, free drop-offs and the ground places
    where a pallet stands: the unload approach there holds the carried pallet
    ``ClassicalParams.standoff`` before the place, clear of the pallet standing there);
    loads onto every other pallet standing at a place; unloads onto every other free
    ground place (and truck slots with ``include_truck``). Only projections whose
    execution succeeds (navigation reached, strong load/unload) are kept. Returns the new
    demonstrations and one line per dropped projection.
    """
    kept: list[Demonstration] = []
    dropped: list[str] = []
    for demo in demos:
        source, targets = _projection_options(demo, include_truck)
        for target in targets:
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
