"""Single-demonstration adaptation of a learned forklift to a truck-bed drop-off (paper 5.2.3).

1. **Demonstration** (:func:`record_truck_demonstration`): in the yard with a truck
   (:func:`truck_scene`) the operator loads a pallet, drives it to the front of a truck
   slot with the forks at the *ground* carrying height (as the learned ``navigate`` leaves
   them), and the classical controller unloads it onto the bed, 1.7 m up: lift to the
   bed height plus clearance, drive in, lower, retract. Only the unload is recorded, as
   ``unload_pallet_on_truck`` with ``metadata["entities"] = [pallet, slot]``.
2. **Symbols** (:mod:`~bop_forklift_adapt.truck_symbols`): no ASP run. The operator is a
   copy of ``unload_pallet``'s schema and the slot is the twin of a free zone.
3. **Skill** (:mod:`~bop_forklift_adapt.complementary_skill`): the oracle finds the
   residual dims (the relative height of the slot), the residual automaton is trained
   on the demonstration's lead-in (the standstill raise to the bed), and at run time it
   raises the forks until the slot sits below them as a ground zone does at the start
   of a ground unload; then the trained base ``unload_pallet`` automaton does the rest.
4. **Evaluation** (:func:`evaluate_truck_unload`): trials of the new operator through the
   :class:`~bop_core.executor.Executor` from perturbed poses in front of the slot, and the
   plan of the whole cycle (:func:`truck_cycle_plan`).

Frames and units as in :mod:`~bop_forklift_adapt.skill_io` (world ``W``, metres, radians).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict

from bop_core.data.demonstration import Demonstration
from bop_core.errors import BopError, ControlError, DemonstrationError
from bop_core.executor import Executor, OperatorSkill
from bop_core.planning.model import Atom, Domain, State
from bop_core.training import TrainingConfig
from bop_forklift_adapt.complementary_skill import (
    ComplementarySkill,
    covered_values,
    load_complementary,
    residual_for,
    train_residual,
    uncovered_axes,
)
from bop_forklift_adapt.evaluation import EvaluationSummary, ResetDistribution, TrialResult
from bop_forklift_adapt.pipeline import LearnedForklift
from bop_forklift_adapt.sim.planar import compose
from bop_forklift_adapt.truck_symbols import (
    BASE_OPERATOR,
    NEW_OPERATOR,
    TruckSlotExtension,
    extend_domain,
    plan_to_slot,
    slot_goal,
)
from bop_forklift_adapt.world import SceneSpec, TruckSpec, default_scene

DEFAULT_SLOT = "truck_slot0"
DEFAULT_ZONE = "zone_1"


def truck_scene(scene: SceneSpec, truck: TruckSpec | None = None) -> SceneSpec:
    """``scene`` with a truck (default: the paper yard's, bed edge at x = 19 m, bed top
    1.7 m); raises :class:`~bop_core.errors.PlatformError` on clashing ids."""
    spec = truck or default_scene(with_truck=True).trucks[0]
    return SceneSpec.model_validate({**scene.model_dump(), "trucks": [spec.model_dump()]})


def _ground_carry_lift(sim, params, pallet: str) -> float:
    geometry = sim.scene.pallet(pallet).geometry
    return max(sim.truth().forks.lift, params.drop_clearance + geometry.pocket_top
               - sim.config.forks.tine_thickness)


def load_and_approach_slot(sim, pallet: str, slot: str, params=None,
                           tip_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)):
    """Classical load of ``pallet`` (from a reset ``sim``), then navigation with the forks
    at the ground carrying height until the fork tip is ``tip_offset`` (in the approach
    frame, m, m, rad) from the slot's unload approach pose. Returns the classical
    controller (it remembers how the pallet sits on the forks); raises
    :class:`~bop_core.errors.ControlError` when a controller fails."""
    from bop_forklift_adapt.control.classical import ClassicalLoadUnloadController
    from bop_forklift_adapt.demonstrations import unload_approach_tip
    from bop_forklift_adapt.navigation.navigator import navigate
    from bop_forklift_adapt.sim.actuators import vehicle_pose_for_tip

    controller = ClassicalLoadUnloadController(sim, params)
    spec = sim.scene.pallet(pallet)
    entry = spec.geometry.entry_height(sim.config.forks.tine_thickness)
    approach = compose(spec.pose.tuple, (-controller.params.standoff, 0.0, 0.0))
    if not navigate(sim, vehicle_pose_for_tip(approach, sim.config.forks), lift=entry).reached:
        raise ControlError(f"navigation to the approach of {pallet} did not arrive")
    run = controller.load(pallet)
    if not run.outcome.done:
        raise ControlError(f"classical load of {pallet} failed: {run.outcome.reasons}")
    target, _ = sim.scene.target_pose(slot)
    tip = compose(unload_approach_tip(target, controller.params), tip_offset)
    result = navigate(sim, vehicle_pose_for_tip(tip, sim.config.forks), ignore=(pallet,),
                      lift=_ground_carry_lift(sim, controller.params, pallet),
                      tolerance=(0.15, math.radians(5.0)))
    if not result.reached:
        raise ControlError(f"navigation to the front of {slot} ended {result.error} off")
    return controller


def record_truck_demonstration(scene: SceneSpec, pallet: str = "pallet_a",
                               slot: str = DEFAULT_SLOT, seed: int = 0) -> Demonstration:
    """The single ``unload_pallet_on_truck`` demonstration (module docstring, step 1).

    ``scene`` must have a truck with ``slot``; the operator's distances are drawn like
    the base demonstrations' (:func:`~bop_forklift_adapt.demonstrations.operator_params`).
    Raises :class:`~bop_core.errors.DemonstrationError` when the classical unload fails.
    """
    from bop_forklift_adapt.demonstrations import (
        OperatorVariability,
        SkillRecorder,
        operator_params,
        start_pose_at,
        yard_scene,
    )
    from bop_forklift_adapt.sim.simulator import ForkliftSimulator
    from bop_forklift_adapt.skill_io import scene_places, site_id

    rng = np.random.default_rng([seed, 53])
    variability = OperatorVariability()
    episode = yard_scene(scene, {}, rng, variability)
    if slot not in scene_places(episode):
        raise DemonstrationError(f"the scene has no truck slot {slot!r}; add a truck "
                                 "(truck_scene)")
    sim = ForkliftSimulator(episode)
    others = [p.id for p in episode.pallets if p.id != pallet]
    start_place = site_id(others[0]) if others else "zone_2"
    sim.reset(seed=int(rng.integers(2**31)), start=start_pose_at(
        scene_places(episode)[start_place], rng, variability, sim.config.forks))
    params = operator_params(rng, variability)
    controller = load_and_approach_slot(sim, pallet, slot, params)
    recorder = SkillRecorder(sim, NEW_OPERATOR)
    controller.record = recorder.record
    run = controller.unload(pallet, slot)
    if not run.outcome.done:
        raise DemonstrationError(f"the classical unload onto {slot} failed: "
                                 f"{'; '.join(run.outcome.reasons)}", "truck demonstration")
    target, support = episode.target_pose(slot)
    meta = {"scene": episode.model_dump(mode="json"), "pallet": pallet, "entity": slot,
            "place": slot, "entities": [pallet, slot], "target_pose": list(target.tuple),
            "support_height": support, "operator": params.model_dump(),
            "complementary_to": BASE_OPERATOR}
    return recorder.finish(f"{NEW_OPERATOR}_e000", meta, {"outcome": run.outcome.model_dump()})


def unload_roles(learned: LearnedForklift) -> tuple[str, str, list[tuple[Demonstration, dict]]]:
    """``(pallet parameter, place parameter, [(demo, binding)])`` of the base unload
    operator, read from the training bindings and the entities' labels."""
    from bop_core.training import object_entity_map, operator_bindings
    from bop_forklift_adapt.skill_io import PALLET_LABEL, entity_labels

    rho = object_entity_map(learned.abstraction, learned.asp_graph, learned.demonstrations)
    rows = operator_bindings(learned.abstraction, learned.asp_graph, learned.demonstrations,
                             rho)[BASE_OPERATOR]
    if not rows:
        raise BopError(f"the learned run has no {BASE_OPERATOR} demonstrations")
    labels = entity_labels(learned.scene)
    sample = rows[0].binding
    pallets = [p for p, e in sample.items() if labels.get(e) == PALLET_LABEL]
    places = [p for p, e in sample.items() if labels.get(e) not in (None, PALLET_LABEL)]
    if len(pallets) != 1 or len(places) != 1:
        raise BopError(f"{BASE_OPERATOR} binds {sample}; expected one pallet and one place")
    by_id = {d.id: d for d in learned.demonstrations}
    return pallets[0], places[0], [(by_id[r.demonstration], r.binding) for r in rows]


@dataclass
class TruckAdaptation:
    """What :func:`adapt_to_truck` produced."""

    scene: SceneSpec
    demonstration: Demonstration
    extension: TruckSlotExtension
    domain: Domain
    skill: ComplementarySkill
    pallet_parameter: str
    place_parameter: str
    train_s: float
    skill_dir: Path | None = None
    #: The new operator's parameter -> entity binding of the demonstration.
    binding: dict[str, str] | None = None


def _reference_valuation(learned: LearnedForklift, zone: str) -> State:
    """A learned valuation in which ``zone`` is free: the cycle's start snapshot."""
    from bop_forklift_adapt.experiments import cycle_truths

    start, _ = cycle_truths(learned, learned.scene.pallets[0].id, zone)
    valuation = learned.node_state(start)
    if valuation is None:
        raise BopError(f"no training snapshot shows {sorted(start)}; the reference zone "
                       f"{zone!r} needs a known free state")
    return valuation


def adapt_to_truck(learned: LearnedForklift, out_dir: str | Path, config: TrainingConfig,
                   *, slot: str = DEFAULT_SLOT, zone: str = DEFAULT_ZONE, seed: int = 0,
                   say=None) -> TruckAdaptation:
    """Steps 1-3 of the module docstring for a learned run with trained skills."""
    from bop_core.oracle import ObservationLayout, active_action_dimensions

    if learned.library is None:
        raise BopError("the learned run has no trained skills; the truck skill builds on "
                       "the base unload skill (train the skills first)")
    started = time.perf_counter()
    scene = truck_scene(learned.scene)
    demo = record_truck_demonstration(scene, seed=seed, slot=slot)
    pallet_p, place_p, base_rows = unload_roles(learned)
    domain = extend_domain(learned.library.domain, pallet_p, place_p)
    action = domain.action(NEW_OPERATOR)
    pallet = demo.metadata["entities"][0]
    binding = {pallet_p: pallet, place_p: slot}
    base_layout = learned.library.layout(BASE_OPERATOR)
    # the operator is a copy of the base schema: its oracle layout is the base layout
    # under the new name, with the action dims the new demonstration uses
    new_layout = ObservationLayout.model_validate({
        **base_layout.model_dump(), "operator": NEW_OPERATOR,
        "active_action_dims": active_action_dimensions([demo.actions])})
    identity = {p: p for p in new_layout.entities}
    uncovered = uncovered_axes(base_rows, demo, binding, identity, prefix=config.pose_prefix)
    base = learned.library.automaton(BASE_OPERATOR)
    plan = residual_for(base_layout, new_layout, uncovered, identity, len(base.phases))
    covered = covered_values(base_rows, uncovered, identity, prefix=config.pose_prefix)
    train_residual(action, plan, demo, binding, base_layout, config, out_dir, say=say,
                   covered=covered)
    skill = load_complementary(out_dir, NEW_OPERATOR, base, base_layout)
    places = [e for e in sorted(learned.hints.entities)
              if e not in {p.id for p in learned.scene.pallets}]
    extension = TruckSlotExtension.from_reference(slot, zone, places,
                                                  _reference_valuation(learned, zone))
    return TruckAdaptation(scene=scene, demonstration=demo, extension=extension, domain=domain,
                           skill=skill, pallet_parameter=pallet_p, place_parameter=place_p,
                           train_s=round(time.perf_counter() - started, 2),
                           skill_dir=Path(out_dir) / NEW_OPERATOR, binding=binding)


class _PhaseReplay:
    """Replays one phase of a demonstration (reduced actions), then holds still; its
    termination fires once the replay is used up."""

    def __init__(self, actions: np.ndarray):
        self.actions = np.asarray(actions, dtype=float)
        self.reset()

    def reset(self) -> None:
        self.step = 0

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        row = self.actions[self.step] if self.step < len(self.actions) else \
            np.zeros(self.actions.shape[1])
        self.step += 1
        return row

    def termination(self, history: np.ndarray) -> float:
        return float(self.step >= len(self.actions))


def base_spans(actions: np.ndarray, start: int, count: int, tolerance: float = 0.02
               ) -> list[tuple[int, int]]:
    """``count`` sample spans of ``actions[start:]`` for the base's phases: a new span
    begins where the drive (``dx``, column 0) reverses (the unload's place, then its
    retract). Raises :class:`~bop_core.errors.BopError` when it reverses too rarely."""
    drive = np.asarray(actions, dtype=float)[:, 0]
    cuts, sign = [], 0.0
    for t in range(start, len(drive)):
        if abs(drive[t]) > tolerance:
            if sign and math.copysign(1.0, drive[t]) != sign and len(cuts) < count - 1:
                cuts.append(t)
            sign = math.copysign(1.0, drive[t])
    if len(cuts) != count - 1:
        raise BopError(f"the demonstration's drive reverses {len(cuts)} times after its "
                       f"lead-in; the replay check needs {count - 1} for {count} base phases")
    bounds = [start, *cuts, len(drive)]
    return list(zip(bounds[:-1], bounds[1:], strict=True))


def replayed_base_skill(adaptation: TruckAdaptation) -> ComplementarySkill:
    """The truck skill with its *base* automaton replaced by an open-loop replay of the
    new demonstration after its lead-in (one replayed phase per base phase, cut where the
    drive reverses) and the trained residual lead-in unchanged: a check of the residual
    policy and of the combination that does not depend on the base skill's quality."""
    from bop_core.oracle import reduce_action
    from bop_core.skills.automaton import SkillAutomaton, SkillPhase

    skill = adaptation.skill
    demo = adaptation.demonstration
    spans = base_spans(demo.actions, skill.spec.lead_in_samples, len(skill.base.phases))
    if skill.base_layout.action_anchor is None:
        actions = [reduce_action(skill.base_layout, demo.actions)] * len(spans)
    else:  # the base acts in its (phase's) anchor frame: replay the demonstration's targets
        from bop_core.training import TrainingConfig, policy_actions

        actions = [policy_actions(demo, demo.actions, skill.base_layout.for_phase(j),
                                  adaptation.binding or {}, TrainingConfig())
                   for j in range(len(spans))]
    phases = [SkillPhase(policy=_PhaseReplay(actions[j][a:b]), max_steps=3 * (b - a) + 60,
                         name=f"replay_{j}") for j, (a, b) in enumerate(spans)]
    return ComplementarySkill(SkillAutomaton(phases), skill.residual, skill.base_layout,
                              skill.residual_layout, skill.layout, skill.spec)


class TruckStateEvaluator:
    """The executor's state evaluator in the truck scene: the simulator's true state read
    through the training snapshots and the slot rule
    (:meth:`~bop_forklift_adapt.truck_symbols.TruckSlotExtension.valuation`)."""

    def __init__(self, platform, learned: LearnedForklift, extension: TruckSlotExtension):
        from bop_forklift_adapt.platform import symbolic_state

        self._platform, self._truth, self.extension = platform, symbolic_state, extension
        self.table: dict[frozenset[str], State] = learned.valuation_table()
        self.last_truth: frozenset[str] | None = None

    def evaluate_state(self) -> frozenset[Atom] | None:
        truth = frozenset(self._truth(self._platform.simulator, self._platform.thresholds))
        self.last_truth = truth
        return self.extension.valuation(truth, self.table)


def truck_goal(adaptation: TruckAdaptation, learned: LearnedForklift, pallet: str
               ) -> State:
    """The learned goal "``pallet`` on the slot, the forklift there, the rest as at the
    start" (the cycle goal at the reference zone, lifted to the slot)."""
    from bop_forklift_adapt.experiments import cycle_truths

    _, goal_truth = cycle_truths(learned, pallet, adaptation.extension.zone)
    goal = learned.node_state(goal_truth)
    if goal is None:
        raise BopError(f"no training snapshot shows {sorted(goal_truth)}")
    return slot_goal(adaptation.extension, goal, pallet)


def truck_cycle_plan(adaptation: TruckAdaptation, learned: LearnedForklift,
                     pallet: str = "pallet_a") -> tuple[list[str], float]:
    """The planned load -> navigate -> unload-on-truck cycle from the cycle's start
    snapshot and the planning time (s)."""
    ext = adaptation.extension
    start = _reference_valuation(learned, ext.zone) | ext.slot_free_atoms() | ext.static_atoms()
    began = time.perf_counter()
    steps = plan_to_slot(adaptation.domain, [*learned.hints.entities, ext.slot], start,
                         truck_goal(adaptation, learned, pallet))
    return steps, time.perf_counter() - began


def slot_seen_as_ground(adaptation: TruckAdaptation):
    """The :attr:`~bop_core.executor.OperatorSkill.entity_view` of the skills trained
    before the truck: the slot at the values its uncovered axes had in the base
    demonstrations (:func:`~bop_forklift_adapt.complementary_skill.covered_values`: on
    the ground, where every zone the navigation skill was shown lies); other entities as
    perceived. The navigation to the slot then drives to it like to a zone, with the
    forks at the ground carrying height, and the truck skill's lead-in raises them."""
    from bop_core.geometry import Pose
    from bop_core.oracle import POSITION_AXES

    slot = adaptation.extension.slot
    place = adaptation.place_parameter
    values = adaptation.skill.spec.covered.get(place, {})

    def view(entity: str, pose: Pose) -> Pose:
        if entity != slot or not values:
            return pose
        position = list(pose.position)
        for axis, value in values.items():
            position[POSITION_AXES.index(axis)] = value
        return pose.model_copy(update={"position": tuple(position)})

    return view


def truck_executor(platform, adaptation: TruckAdaptation, learned: LearnedForklift,
                   step_limit: int = 2500, skill: ComplementarySkill | None = None
                   ) -> Executor:
    """An executor over the extended domain: the learned skills plus the truck skill
    (``skill``, default the adaptation's)."""
    from bop_forklift_adapt.skill_io import entity_labels

    library = learned.library
    assert library is not None
    view = slot_seen_as_ground(adaptation)
    skills = {name: OperatorSkill(policy=library.automaton(name), layout=library.layout(name),
                                  entity_view=view)
              for name in library.manifest.operators}
    truck = skill or adaptation.skill
    skills[NEW_OPERATOR] = OperatorSkill(policy=truck, layout=truck.layout)
    from bop_forklift_adapt.experiments import executor_config

    labels = dict(library.manifest.entity_labels)
    labels[adaptation.extension.slot] = entity_labels(adaptation.scene)[adaptation.extension.slot]
    return Executor(platform, adaptation.domain, skills, labels,
                    state_evaluator=TruckStateEvaluator(platform, learned, adaptation.extension),
                    relation_evaluators=platform.relation_evaluators(),
                    config=executor_config(step_limit))


class TruckTrial(BaseModel):
    """One trial of the truck unload: the trial record and what the executor said."""

    model_config = ConfigDict(frozen=True)
    trial: TrialResult
    plan: list[str] = []
    failed_module: str | None = None
    peak_lift_m: float = 0.0


class _LiftTracker:
    """Records the highest fork lift (m) while the executor drives (instance wrapper of
    ``platform.apply``; the residual's job on the truck is to reach the bed height)."""

    def __init__(self, platform):
        self.platform, self.peak = platform, 0.0
        self._apply = type(platform).apply.__get__(platform)
        platform.apply = self._tracked

    def _tracked(self, action, level: str | None = None) -> None:
        self._apply(action, level=level)  # a goal phase sends the navigation level
        self.peak = max(self.peak, float(self.platform.simulator.truth().forks.lift))

    def remove(self) -> None:
        self.platform.__dict__.pop("apply", None)


def _truck_run(adaptation: TruckAdaptation, learned: LearnedForklift, step_limit: int,
               skill: ComplementarySkill | None = None, keep_released: bool = True):
    """``(platform, memory, executor)`` for truck trials: a fresh execution platform on
    the adaptation's scene, its perception wrapped in
    :class:`~bop_forklift_adapt.perception_watchdog.ReleasedPalletMemory` (``None`` when
    not ``keep_released``) and :func:`truck_executor` on it."""
    from bop_forklift_adapt.perception_watchdog import ReleasedPalletMemory
    from bop_forklift_adapt.platform import ForkliftExecutionPlatform

    platform = ForkliftExecutionPlatform(adaptation.scene)
    memory = ReleasedPalletMemory.install(platform) if keep_released else None
    return platform, memory, truck_executor(platform, adaptation, learned, step_limit, skill)


def evaluate_truck_unload(adaptation: TruckAdaptation, learned: LearnedForklift, trials: int,
                          seed: int = 0, *, pallet: str = "pallet_a",
                          distribution: ResetDistribution | None = None,
                          step_limit: int = 1500, progress=None,
                          skill: ComplementarySkill | None = None, keep_released: bool = True
                          ) -> tuple[EvaluationSummary, list[TruckTrial]]:
    """``trials`` runs of the new operator: classical load, navigation to a pose drawn
    around the slot's approach (``distribution``, default sigma 0.15 m / 3 deg), then
    the executor plans from the recognised state to :func:`truck_goal` and runs the skills.
    Strong / soft as in :mod:`~bop_forklift_adapt.sim.success`. ``skill`` replaces the
    adaptation's truck skill (e.g. :func:`replayed_base_skill`). ``keep_released`` wraps
    the perception in
    :class:`~bop_forklift_adapt.perception_watchdog.ReleasedPalletMemory` (a pallet just
    set down on the bed keeps its pose until the map confirms it)."""
    from bop_forklift_adapt.sim.success import judge

    say = progress or (lambda _m: None)
    dist = distribution or ResetDistribution(sigma_xy=0.15, sigma_theta=math.radians(3.0),
                                             half_extent_x=0.3, half_extent_y=0.3,
                                             max_heading=math.radians(6.0))
    slot = adaptation.extension.slot
    goal = truck_goal(adaptation, learned, pallet)
    platform, memory, executor = _truck_run(adaptation, learned, step_limit, skill,
                                            keep_released)
    start = platform.start
    rows: list[TruckTrial] = []
    for index, offset in enumerate(dist.sample_offsets(trials, seed)):
        began = time.perf_counter()
        platform.reset(seed=seed * 1000 + index, start=start)
        if memory is not None:
            memory.reset()
        sim = platform.simulator
        tip_offset = tuple(float(v) for v in offset)
        outcome, plan, module, failure, peak = None, [], None, "", 0.0
        try:
            load_and_approach_slot(sim, pallet, slot, tip_offset=tip_offset)
            reached = True
        except ControlError as exc:
            reached, failure = False, f"setup: {exc}"
        setup_s = time.perf_counter() - began
        began = time.perf_counter()
        tip = tuple(float(v) for v in sim.fork_tip()[:3])
        if reached:
            platform.pallet_perception.restart()
            platform.settle()
            sim.contacts.reset()
            tracker = _LiftTracker(platform)
            try:
                result = executor.run(goal, name=f"truck_{index}")
                plan = result.plans[0] if result.plans else []
                module, success = result.failed_module, result.success
                reasons = () if success else (f"{module}: {result.reason}",)
            except BopError as exc:
                module, success, reasons = "perception", False, (f"perception: {exc}",)
            finally:
                tracker.remove()
                peak = tracker.peak
            unload = sim.unload_outcome(pallet, slot)
            if success and not unload.done:
                # the executor trusted its own state: the end state was not recognised
                module = "skill"
                reasons = ("skill: the executor reported success from an unrecognised end "
                           "state; the pallet is not on the slot",)
            outcome = judge(unload.done and success, sim.contacts.max_force,
                            unload.displacement_m, extra_reasons=reasons)
            failure = "; ".join(outcome.reasons)
        rows.append(TruckTrial(trial=TrialResult(
            index=index, reset_tip=tip, reached=reached, outcome=outcome, failure=failure,
            navigation_s=setup_s, skill_s=time.perf_counter() - began),
            plan=plan, failed_module=module, peak_lift_m=peak))
        trial = rows[-1].trial
        say(f"truck trial {index + 1}/{trials}: " + ("strong" if trial.strong else "soft"
            if trial.soft else f"failed ({failure[:140]})"))
    return EvaluationSummary(trials=tuple(r.trial for r in rows)), rows


def evaluate_truck_cycle(adaptation: TruckAdaptation, learned: LearnedForklift, trials: int,
                         seed: int = 0, *, pallet: str = "pallet_a",
                         distribution: ResetDistribution | None = None,
                         step_limit: int = 2500, progress=None
                         ) -> tuple[EvaluationSummary, list]:
    """``trials`` whole learned cycles to the truck, as the statistical evaluation runs
    them (:func:`~bop_forklift_adapt.experiments.run_cycle_trials`: reset poses drawn
    around ``pallet``'s load approach, sigma 0.4 m / 15 deg by default, reached by the
    navigation module): the executor plans load -> navigate to the slot -> unload on the
    truck and runs the learned skills, the new one included."""
    from bop_forklift_adapt.experiments import run_cycle_trials

    _, memory, executor = _truck_run(adaptation, learned, step_limit)
    return run_cycle_trials(executor, truck_goal(adaptation, learned, pallet), trials, seed,
                            pallet=pallet, target=adaptation.extension.slot,
                            distribution=distribution, progress=progress,
                            before_trial=memory.reset)


def learned_run_with_skills(source: str | Path | None, work_dir: str | Path,
                            config: TrainingConfig, say=None) -> LearnedForklift:
    """A learned run with trained skills in ``work_dir``: ``source`` (a finished
    :func:`~bop_forklift_adapt.pipeline.learn` run directory, read-only) is copied there
    unless ``work_dir`` already holds the run (``None``: learn one there, 10
    demonstrations per skill), and its skills are trained with ``config`` when it has
    none (:func:`bop_core.training.train_skills`, resumable)."""
    import json
    import shutil

    from bop_core.graph.io import atomic_write_text
    from bop_core.training import train_skills
    from bop_forklift_adapt.pipeline import LEARNED_FILE, load_learned

    work = Path(work_dir)
    if not (work / LEARNED_FILE).is_file():
        if source is None:
            from bop_forklift_adapt.pipeline import ForkliftRunConfig, learn

            learn(ForkliftRunConfig(demos_per_skill=10, training=config), work, say,
                  train=False)
        elif not (Path(source) / LEARNED_FILE).is_file():
            raise BopError(f"{source} is not a finished forklift learning run "
                           f"({LEARNED_FILE} is missing)")
        else:
            shutil.copytree(source, work, dirs_exist_ok=True)
    learned = load_learned(work)
    if learned.library is None:
        train_skills(learned.demonstrations, learned.abstraction, learned.asp_graph,
                     work / "skills", config, progress=False, say=say)
        meta = json.loads((work / LEARNED_FILE).read_text(encoding="utf-8"))
        meta["skills"] = True
        atomic_write_text(work / LEARNED_FILE, json.dumps(meta, indent=2))
        learned = load_learned(work)
    return learned
