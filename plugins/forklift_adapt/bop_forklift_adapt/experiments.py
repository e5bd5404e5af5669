"""The paper's forklift experiments with *learned* skills (5.2.1, 5.2.2).

- :func:`evaluate_cycle`: the statistical evaluation of the load -> navigate -> unload
  cycle. Each trial resets the forklift at a staging pose, drives it autonomously with the
  navigation module to a reset pose drawn from the truncated Gaussian of
  :class:`~bop_forklift_adapt.evaluation.ResetDistribution` (sigma 0.4 m, 15 deg), then
  the :class:`~bop_core.executor.Executor` plans with the learned domain from the
  recognised state to the goal snapshot "pallet in the target zone" and runs the learned
  skill automata closed loop. Strong / soft success as in
  :mod:`~bop_forklift_adapt.sim.success` (the unload's deposit displacement, the largest
  contact force of the whole cycle); a cycle the executor did not finish fails with its
  failed module as the reason.
- :func:`run_long_horizon`: the two-pallet, two-zone task (eight operators) that no
  demonstration shows, planned from the learned domain between two training snapshots.

State recognition during execution (:class:`TrueStateEvaluator`): the simulator's true
task-level state is looked up among the training graph's nodes and answered with that
node's learned valuation, i.e. a perfect annotator over the training snapshots; a state
no training snapshot shows is "not recognised".
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Literal

from pydantic import BaseModel, ConfigDict

from bop_core.errors import BopError, ControlError
from bop_core.executor import Executor, ExecutorConfig, OperatorSkill
from bop_core.planning.model import Atom
from bop_forklift_adapt.control.base import BaseControlGains
from bop_forklift_adapt.evaluation import EvaluationSummary, ResetDistribution, TrialResult
from bop_forklift_adapt.pipeline import LearnedForklift, node_truths
from bop_forklift_adapt.sim.actuators import vehicle_pose_for_tip
from bop_forklift_adapt.sim.planar import compose
from bop_forklift_adapt.sim.simulator import SimulatorConfig
from bop_forklift_adapt.sim.success import judge

#: The vocabulary's navigation skill (the learned domain's operator of that name).
NAVIGATE = "navigate"


class TrueStateEvaluator:
    """Executor state evaluator: true state -> the learned valuation of its training node."""

    def __init__(self, platform, learned: LearnedForklift):
        from bop_forklift_adapt.platform import symbolic_state

        self._platform = platform
        self._truth = symbolic_state
        self._table = learned.valuation_table()
        self._known = set(self._table.values())
        self.last_truth: frozenset[str] | None = None

    def evaluate_state(self) -> frozenset[Atom] | None:
        truth = frozenset(self._truth(self._platform.simulator, self._platform.thresholds))
        self.last_truth = truth
        return self._table.get(truth)

    def knows_state(self, state: frozenset[Atom]) -> bool:
        """Whether ``state`` is the learned valuation of a training node (the executor
        then expects to recognise it)."""
        return state in self._known



def _skills(learned: LearnedForklift) -> dict[str, OperatorSkill]:
    library = learned.library
    if library is None:
        raise BopError("the run has no trained skills; train them first (learn(train=True))")
    return {name: OperatorSkill(policy=library.automaton(name), layout=library.layout(name))
            for name in library.manifest.operators}


def _module_navigation(learned: LearnedForklift, platform) -> OperatorSkill:
    from bop_forklift_adapt.module_navigation import ModuleNavigationSkill, demonstrated_goal

    layout = learned.library.layout(NAVIGATE)
    goals = (demonstrated_goal(learned.recorded, carrying=False),
             demonstrated_goal(learned.recorded, carrying=True))
    return OperatorSkill(policy=ModuleNavigationSkill(platform, layout, goals), layout=layout)


def cycle_truths(learned: LearnedForklift, pallet: str, target: str
                 ) -> tuple[frozenset[str], frozenset[str]]:
    """True start and goal state of the cycle: every pallet at its site and the forklift
    at ``pallet``'s site; then ``pallet`` at ``target`` with the forklift there."""
    others = [p.id for p in learned.scene.pallets if p.id != pallet]
    start = {f"(at {p.id} site_{p.id})" for p in learned.scene.pallets}
    start.add(f"(forklift_at site_{pallet})")
    goal = {f"(at {p} site_{p})" for p in others} | {f"(at {pallet} {target})",
                                                     f"(forklift_at {target})"}
    return frozenset(start), frozenset(goal)


class CycleTrial(BaseModel):
    """One learned cycle: the trial and what the executor said."""

    model_config = ConfigDict(frozen=True)
    trial: TrialResult
    plan: list[str] = []
    failed_module: str | None = None


#: Consecutive control periods a phase's motion must have been at rest before a firing
#: hands over (``ExecutorConfig.handover_rest_steps``), and how long a firing waits at most.
HANDOVER_REST_STEPS = 3
HANDOVER_WAIT_STEPS = 80
#: The advance (m per control period) a held firing's line drive keeps to its stop line
#: (``ExecutorConfig.handover_finish_advance``): the base controller's slowest speed
#: ``v_min`` (eq. 10) over one control period, the pace of an operator's final approach.
HANDOVER_FINISH_ADVANCE = BaseControlGains().v_min * SimulatorConfig().control_period

#: How near (m) where the demonstrations stop (the load's deepest insertion, the unload's
#: mean set-down) a line drive at standstill keeps its side shift and heading
#: (``ExecutorConfig.hold_line_at_rest``): learned insertions came to rest 1-11 cm short
#: of the deepest demonstration, and the tines struck the centre block when the policy
#: then asked for a degree of heading (the articulated front body swings) or a few
#: centimetres of side shift while lifting.
HOLD_LINE_REACH = 0.15
#: How near (m) where the demonstrations stop a line drive under way keeps its line
#: (``ExecutorConfig.hold_line_near_stop``): the tines are in the pockets over the last
#: 1.13 m of an insertion, where every operator kept its line to 1-2 cm; on the
#: 10-demonstration run the policy asked for 3-7 cm more side shift 5-20 cm before the
#: stop in three of 50 loads (1275-1594 N).
APPROACH_LINE_REACH = 0.5


def executor_config(step_limit: int, **overrides) -> ExecutorConfig:
    """The forklift's executor settings: ``step_limit`` control periods per operator, two
    replans, and phases that hand over only at rest (``handover_at_rest``: the unload's
    place phase ends once the pallet has stopped moving, not while it still travels, and
    a held firing drives on to the predicted stop line: on the 10-demonstration run,
    50 trials, 82 % -> 90 % strong with both)."""
    return ExecutorConfig(**{"operator_step_limit": step_limit, "max_replans": 2,
                             "log_observations": False, "handover_at_rest": True,
                             "handover_rest_steps": HANDOVER_REST_STEPS,
                             "handover_wait_steps": HANDOVER_WAIT_STEPS,
                             "handover_finish_advance": HANDOVER_FINISH_ADVANCE,
                             "hold_line_at_rest": HOLD_LINE_REACH,
                             "hold_line_near_stop": APPROACH_LINE_REACH, **overrides})


def _executor(platform, learned: LearnedForklift, skills, step_limit: int) -> Executor:
    return Executor(platform, learned.library.domain, skills,
                    learned.library.manifest.entity_labels,
                    state_evaluator=TrueStateEvaluator(platform, learned),
                    relation_evaluators=platform.relation_evaluators()
                    if hasattr(platform, "relation_evaluators") else None,
                    config=executor_config(step_limit, exact_goal=True))


def evaluate_cycle(learned: LearnedForklift, trials: int, seed: int = 0, *,
                   pallet: str = "pallet_a", target: str = "zone_1",
                   distribution: ResetDistribution | None = None, step_limit: int = 2500,
                   progress=None, navigation: Literal["learned", "module"] = "learned"
                   ) -> tuple[EvaluationSummary, list[CycleTrial]]:
    """``trials`` learned load -> navigate -> unload cycles (module docstring).

    ``navigation="module"`` executes the navigate operator with the platform's navigation
    module towards the demonstrated goal
    (:class:`~bop_forklift_adapt.module_navigation.ModuleNavigationSkill`), which measures
    the learned load and unload skills on their own."""
    from bop_forklift_adapt.platform import ForkliftExecutionPlatform

    _, goal_truth = cycle_truths(learned, pallet, target)
    goal = learned.node_state(goal_truth)
    if goal is None:
        raise BopError(f"no training snapshot shows the goal state {sorted(goal_truth)}; "
                       "record more demonstrations (the user picks the goal among them)")
    skills = _skills(learned)
    platform = ForkliftExecutionPlatform(learned.scene)
    if navigation == "module":
        skills = {**skills, NAVIGATE: _module_navigation(learned, platform)}
    executor = _executor(platform, learned, skills, step_limit)
    return run_cycle_trials(executor, goal, trials, seed, pallet=pallet, target=target,
                            distribution=distribution, progress=progress)


def run_cycle_trials(executor: Executor, goal, trials: int, seed: int = 0, *,
                     pallet: str = "pallet_a", target: str = "zone_1",
                     distribution: ResetDistribution | None = None, progress=None,
                     before_trial=None) -> tuple[EvaluationSummary, list[CycleTrial]]:
    """The trial loop of :func:`evaluate_cycle` for any executor over a
    :class:`~bop_forklift_adapt.platform.ForkliftExecutionPlatform` (``executor.
    platform``) whose scene has ``pallet`` and ``target`` (a zone or a truck slot):
    reset at the staging pose, navigate with the navigation module to a reset pose drawn
    from ``distribution`` around ``pallet``'s load approach, run the executor to
    ``goal`` and judge the unload at ``target``. ``before_trial()`` runs after each
    reset (e.g. to clear a perception wrapper's memory)."""
    from bop_forklift_adapt.navigation.navigator import navigate

    say = progress or (lambda _m: None)
    dist = distribution or ResetDistribution()
    platform = executor.platform
    scene = platform.simulator.scene
    nominal = dist.nominal_tip(scene, pallet)
    staging = compose(nominal, (-dist.staging_back, 0.0, 0.0))
    rows: list[CycleTrial] = []
    for index, offset in enumerate(dist.sample_offsets(trials, seed)):
        tip = compose(nominal, tuple(float(v) for v in offset))
        sim = platform.simulator
        platform.reset(seed=seed * 1000 + index,
                       start=vehicle_pose_for_tip(staging, sim.config.forks))
        if before_trial is not None:
            before_trial()
        began = time.perf_counter()
        reached, failure = False, "reset pose not reached"
        try:
            # the demonstrations start loading with the forks at the pallet's entry height
            entry = sim.scene.pallet(pallet).geometry.entry_height(
                sim.config.forks.tine_thickness)
            reached = navigate(sim, vehicle_pose_for_tip(tip, sim.config.forks), ignore=(),
                               lift=entry,
                               tolerance=(0.15, math.radians(5.0))).reached
        except ControlError as exc:
            failure = f"navigation to the reset pose: {exc}"
        navigation_s = time.perf_counter() - began
        began = time.perf_counter()
        outcome, plan, module = None, [], None
        if reached:
            if platform.perception_enabled:
                platform.pallet_perception.restart()
            platform.settle()
            sim.contacts.reset()
            try:
                result = executor.run(goal, name=f"cycle_{index}")
                plan = result.plans[0] if result.plans else []
                module = result.failed_module
                reasons = () if result.success else (
                    f"{result.failed_module or 'execution'}: {result.reason}",)
                success = result.success
            except BopError as exc:  # nothing was sent: e.g. the start state is unknown
                module, reasons, success = "perception", (f"perception: {exc}",), False
            unload = sim.unload_outcome(pallet, target)
            load_push = float(sum(v * v for v in sim.pallet(pallet).push) ** 0.5)
            outcome = judge(unload.done and success, sim.contacts.max_force,
                            max(unload.displacement_m, load_push), extra_reasons=reasons)
            failure = "; ".join(outcome.reasons)
        rows.append(CycleTrial(trial=TrialResult(
            index=index, reset_tip=tip, reached=reached, outcome=outcome, failure=failure,
            navigation_s=navigation_s, skill_s=time.perf_counter() - began),
            plan=plan, failed_module=module))
        say(f"cycle trial {index + 1}/{trials}: "
            + ("strong" if rows[-1].trial.strong else "soft" if rows[-1].trial.soft
               else f"failed ({failure[:120]})"))
    return EvaluationSummary(trials=tuple(r.trial for r in rows)), rows


class LongHorizonResult(BaseModel):
    """The two-pallet, two-zone task: plans, per-trial success, plan times (s)."""

    plan: list[str]
    plan_s: float
    successes: list[bool]
    reasons: list[str]

    @property
    def rate(self) -> float:
        return sum(self.successes) / max(1, len(self.successes))


def long_horizon_truths(learned: LearnedForklift, targets: Sequence[str] = ("zone_1", "zone_2")
                        ) -> tuple[frozenset[str], frozenset[str]]:
    """Start: every pallet at its site and the forklift at another place (the training
    snapshot the user picks; a place that is no pallet's site when one was observed, so
    the task needs all eight operators of paper 5.2.2: from a site the first navigate is
    already done); goal: the k-th pallet at ``targets[k]``, the forklift at the last
    target."""
    import networkx as nx

    graph = learned.asp_graph
    pallets = [p.id for p in learned.scene.pallets]
    sites = {f"(at {p} site_{p})" for p in pallets}
    goal = {f"(at {p} {t})" for p, t in zip(pallets, targets, strict=False)}
    goal.add(f"(forklift_at {targets[min(len(pallets), len(targets)) - 1]})")
    walks = nx.DiGraph()
    walks.add_nodes_from(graph.nodes)
    walks.add_edges_from((e.source, e.target) for e in graph.edges)
    goal_nodes = {n for n in graph.nodes if frozenset(goal) in node_truths(graph, n)}
    reaching = set().union(*(nx.ancestors(walks, n) for n in goal_nodes)) if goal_nodes \
        else set()
    starts = []
    for n in sorted(graph.nodes):
        for truth in node_truths(graph, n):
            if sites <= truth and len(truth) == len(sites) + 1 and \
                    any(a.startswith("(forklift_at ") for a in truth):
                # prefer snapshots the demonstrations connect to the goal, then the forklift
                # at no pallet's site (all eight operators needed)
                away = not any(f"(forklift_at site_{p})" in truth for p in pallets)
                starts.append((n not in reaching, not away, sorted(truth), truth))
    start = min(starts)[3] if starts else frozenset(
        sites | {f"(forklift_at site_{pallets[0]})"})
    return frozenset(start), frozenset(goal)


def _forklift_place(truth: frozenset[str]) -> str:
    return next(a.strip("()").split()[1] for a in truth if a.startswith("(forklift_at "))


def run_long_horizon(learned: LearnedForklift, trials: int, seed: int = 0, *,
                     step_limit: int = 2500, progress=None) -> LongHorizonResult:
    """Plan and execute the long-horizon task ``trials`` times (module docstring)."""
    from bop_core.planning.fast_downward import FastDownwardPlanner
    from bop_core.planning.problems import problem_from_atoms
    from bop_forklift_adapt.platform import ForkliftExecutionPlatform

    say = progress or (lambda _m: None)
    start_truth, goal_truth = long_horizon_truths(learned)
    start, goal = learned.node_state(start_truth), learned.node_state(goal_truth)
    missing = [name for name, s in (("start", start), ("goal", goal)) if s is None]
    if missing:
        raise BopError(f"no training snapshot shows the long-horizon {' and '.join(missing)} "
                       f"state ({sorted(start_truth)} -> {sorted(goal_truth)}); record more "
                       "demonstrations")
    domain = learned.abstraction.domain
    objects = sorted(learned.hints.entities)
    began = time.perf_counter()
    plan = FastDownwardPlanner().plan(domain, problem_from_atoms(domain, objects, start, goal,
                                                                 name="long_horizon"))
    plan_s = time.perf_counter() - began
    steps = [str(s) for s in plan.steps]
    say(f"long horizon: {len(steps)} operators planned in {plan_s:.2f} s")
    successes, reasons = [], []
    if learned.library is None:
        return LongHorizonResult(plan=steps, plan_s=plan_s, successes=[], reasons=[])
    skills = _skills(learned)
    platform = ForkliftExecutionPlatform(learned.scene)
    executor = _executor(platform, learned, skills, step_limit)
    from bop_forklift_adapt.platform import scene_places

    place = scene_places(learned.scene)[_forklift_place(start_truth)]
    nominal = compose(place.tuple, (-ResetDistribution().standoff, 0.0, 0.0))
    offsets = ResetDistribution(sigma_xy=0.2, sigma_theta=math.radians(5.0)).sample_offsets(
        trials, seed + 77)
    for index, offset in enumerate(offsets):
        tip = compose(nominal, tuple(float(v) for v in offset))
        platform.reset(seed=seed * 1000 + 500 + index,
                       start=vehicle_pose_for_tip(tip, platform.simulator.config.forks))
        platform.settle()
        try:
            result = executor.run(goal, name=f"long_horizon_{index}")
            reason = f"{result.failed_module}: {result.reason}"
            success = result.success
        except BopError as exc:
            reason, success = f"perception: {exc}", False
        truth = frozenset(TrueStateEvaluator(platform, learned).evaluate_state() or ())
        ok = success and truth == goal
        successes.append(ok)
        reasons.append("" if ok else reason)
        say(f"long-horizon trial {index + 1}/{trials}: {'success' if ok else reasons[-1][:120]}")
    return LongHorizonResult(plan=steps, plan_s=plan_s, successes=successes, reasons=reasons)


def classical_cycle(target: str = "zone_1"):
    """The classical baseline of the same cycle, as a runner for
    :func:`~bop_forklift_adapt.evaluation.evaluate_skill`: the hand-engineered load, the
    navigation module to the drop-off approach, the hand-engineered unload."""
    from bop_forklift_adapt.control.classical import ClassicalLoadUnloadController
    from bop_forklift_adapt.demonstrations import unload_approach_tip
    from bop_forklift_adapt.navigation.navigator import navigate

    def run(sim, pallet_id: str):
        controller = ClassicalLoadUnloadController(sim)
        load = controller.load(pallet_id).outcome
        if not load.done:
            return load
        pose, support = sim.scene.target_pose(target)
        geometry = sim.scene.pallet(pallet_id).geometry
        lift = max(sim.truth().forks.lift, support + controller.params.drop_clearance
                   + geometry.pocket_top - sim.config.forks.tine_thickness)
        goal = vehicle_pose_for_tip(unload_approach_tip(pose, controller.params),
                                    sim.config.forks)
        if not navigate(sim, goal, ignore=(pallet_id,), lift=lift).reached:
            return judge(False, sim.contacts.max_force, 0.0,
                         extra_reasons=("navigation to the drop-off did not arrive",))
        force = sim.contacts.max_force
        unload = controller.unload(pallet_id, target).outcome
        displacement = max(unload.displacement_m, load.displacement_m)
        return judge(unload.done, max(force, unload.max_force_n, load.max_force_n),
                     displacement)

    return run
