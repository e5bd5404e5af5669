"""Executor (Algorithm 1): planning, closed-loop skills, checks, replanning, safety, logs.

The skills here are scripted SkillPolicies that see only the oracle observation
(``platforms.scripted_skills``), so every test runs in seconds without training; the
learned skills are exercised in ``test_end_to_end.py``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from platforms.operator_model import demonstrate
from platforms.scripted_skills import (
    ClaimsSuccessSkill,
    EarlyFiringSkill,
    FrozenSkill,
    ScriptedSliderSkill,
)
from platforms.slider_panel import ACTION_LIMITS, ACTION_NAMES, ENTITY_LABELS, SliderPanel

from bop_core.errors import PDDLError, PolicyError
from bop_core.executor import (
    ExecutionError,
    Executor,
    ExecutorConfig,
    OperatorSkill,
    SnapshotStateEvaluator,
    rename_atoms,
)
from bop_core.graph.model import TransitionGraph
from bop_core.graph.reference_annotator import ReferenceAnnotator
from bop_core.oracle import OracleError, build_layout
from bop_core.planning.model import Atom
from bop_core.planning.pddl_io import parse_domain

#: the domain the ASP solver learns from the slider-panel demonstrations (p1: no slider is
#: on, p2(x): slider x is on), written out so these tests do not depend on the solver
DOMAIN = parse_domain("""(define (domain learned) (:requirements :strips)
  (:predicates (p1) (p2 ?x1))
  (:action switch_off :parameters (?x1) :precondition (and (p2 ?x1))
    :effect (and (p1) (not (p2 ?x1))))
  (:action switch_on :parameters (?x1) :precondition (and (p1))
    :effect (and (p2 ?x1) (not (p1)))))""")
PRUNED = [np.array([[0.01, 0.01, 0.01, 0.0]])]  # the demonstrations never use the wrist yaw


def layout(operator: str):
    return build_layout(DOMAIN.action(operator), action_demonstrations=PRUNED,
                        action_names=ACTION_NAMES)


def scripted_skills(**policies) -> dict[str, OperatorSkill]:
    skills = {name: OperatorSkill(ScriptedSliderSkill(name), layout(name))
              for name in ("switch_on", "switch_off")}
    for name, policy in policies.items():
        skills[name] = OperatorSkill(policy, layout(name))
    return skills


class PanelTruth:
    """The platform capability ``evaluate_state``: the true state in the learned vocabulary."""

    def __init__(self, platform: SliderPanel):
        self.platform = platform
        self.calls = 0

    def evaluate_state(self) -> frozenset[Atom]:
        self.calls += 1
        on = [a.args[0] for a in self.platform.simulator.scene.true_atoms()]
        return frozenset(Atom("p2", (s,)) for s in on) if on else frozenset({Atom("p1")})


def on(slider: str) -> frozenset[Atom]:
    return frozenset({Atom("p2", (slider,))})


def executor(platform, tmp_path=None, *, evaluator="truth", config=None, **skills):
    state = PanelTruth(platform) if evaluator == "truth" else evaluator
    return Executor(platform, DOMAIN, scripted_skills(**skills), ENTITY_LABELS,
                    state_evaluator=state, config=config or ExecutorConfig(),
                    run_dir=tmp_path)


def read_log(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_a_task_is_planned_and_executed_closed_loop(tmp_path):
    platform = SliderPanel()
    platform.reset(11, on="slider_a")
    outcome = executor(platform, tmp_path).run(on("slider_c"), on("slider_a"), name="a_to_c")
    assert outcome.success, outcome.reason
    assert outcome.plans == [["(switch_off slider_a)", "(switch_on slider_c)"]]
    assert [(o.operator, o.args, o.status, o.effects_confirmed) for o in outcome.operators] == [
        ("switch_off", ["slider_a"], "completed", True),
        ("switch_on", ["slider_c"], "completed", True)]
    assert platform.simulator.scene.ground_truth_state() == ("(on slider_c)",)
    assert platform.stopped, "every run ends with the platform stopped"
    # every command was within the platform's limits and used only the active dims
    commands = np.array(platform.commands)
    assert len(commands) == outcome.steps > 20
    assert (np.abs(commands) <= ACTION_LIMITS + 1e-12).all() and (commands[:, 3] == 0).all()
    log = read_log(tmp_path / "execution.jsonl")
    assert not (tmp_path / "execution.jsonl.partial").exists()
    kinds = [r["kind"] for r in log]
    assert kinds[0] == "start" and kinds[-1] == "outcome" and kinds.count("plan") == 1
    steps = [r for r in log if r["kind"] == "step"]
    assert len(steps) == outcome.steps
    first = steps[0]
    for field in ("observation", "action_policy", "action_sent", "termination", "operator",
                  "phase", "clamped", "time"):
        assert field in first
    assert len(first["observation"]) == layout("switch_off").observation_size
    assert len(first["action_policy"]) == 3 and len(first["action_sent"]) == 4
    np.testing.assert_allclose([s["action_sent"] for s in steps], commands)
    groundings = [r for r in log if r["kind"] == "grounding"]
    # rho maps the per-episode track ids (which do not reveal identity) to the entities
    assert groundings[0]["rho"] == {platform.track_ids["slider_a"]: "slider_a"}
    saved = json.loads((tmp_path / "outcome.json").read_text())
    assert saved["success"] and saved["log_file"].endswith("execution.jsonl")


def test_actions_are_clamped_to_the_platform_limits(tmp_path):
    platform = SliderPanel()
    platform.reset(12, on="slider_b")
    outcome = executor(platform, tmp_path, switch_off=ScriptedSliderSkill("switch_off", 5.0),
                       config=ExecutorConfig(operator_step_limit=300)).run(
        frozenset({Atom("p1")}), on("slider_b"))
    commands = np.array(platform.commands)
    assert (np.abs(commands) <= ACTION_LIMITS + 1e-12).all()
    steps = [r for r in read_log(tmp_path / "execution.jsonl") if r["kind"] == "step"]
    clamped = [s for s in steps if s["clamped"]]
    assert clamped, "the 5x policy must have been clamped"
    assert max(np.abs(s["action_policy"]).max() for s in clamped) > ACTION_LIMITS[0]
    assert outcome.steps == len(commands)


def test_a_hanging_skill_times_out_and_the_platform_is_stopped(tmp_path):
    platform = SliderPanel()
    platform.reset(13, on="slider_a")
    outcome = executor(platform, tmp_path, switch_off=FrozenSkill(),
                       config=ExecutorConfig(operator_step_limit=25)).run(
        on("slider_c"), on("slider_a"))
    assert not outcome.success and outcome.failed_module == "skill"
    assert outcome.operators[-1].status == "timed_out"
    assert len(platform.commands) == 25 and platform.stopped
    assert "did not terminate within 25 steps" in outcome.reason
    assert read_log(tmp_path / "execution.jsonl")[-1]["failed_module"] == "skill"


def test_perception_failure_mid_run_is_attributed_and_stops_the_platform():
    platform = SliderPanel()
    platform.reset(14, on="slider_a")

    def break_camera(sim):
        if len(platform.commands) == 10:
            platform.perception.failing = True

    platform.faults.after_apply = break_camera
    outcome = executor(platform).run(on("slider_c"), on("slider_a"))
    assert not outcome.success and outcome.failed_module == "perception"
    assert "sensor disconnected" in outcome.reason
    assert len(platform.commands) == 10 and platform.stopped


@pytest.mark.parametrize("fault", ["nan_ee_pose", "missing_detection", "sensor_down"])
def test_bad_sensor_data_fails_before_any_command(fault):
    platform = SliderPanel()
    platform.reset(15, on="slider_a")
    if fault == "nan_ee_pose":
        platform.faults.nan_ee_pose = True
    elif fault == "missing_detection":
        platform.perception.missing = {"slider_a"}
    else:
        platform.perception.failing = True
    outcome = executor(platform, evaluator=None).run(on("slider_c"), on("slider_a"))
    assert not outcome.success
    assert outcome.failed_module == ("grounding" if fault == "missing_detection"
                                     else "perception")
    assert platform.commands == [], "nothing may reach the robot"
    assert platform.stopped
    if fault == "nan_ee_pose":
        assert "NaN" in outcome.reason and "ee_pose" in outcome.reason


def test_a_disturbance_is_noticed_and_the_task_replanned():
    platform = SliderPanel()
    platform.reset(16, on="slider_a")
    disturbed = []

    def someone_switches_b_on(sim):
        a = sim.scene.sliders["slider_a"]
        if not disturbed and not a.is_on and sim.scene.engaged is None:
            sim.scene.sliders["slider_b"].knob = 0.06
            disturbed.append(len(platform.commands))

    platform.faults.after_apply = someone_switches_b_on
    outcome = executor(platform).run(on("slider_c"), on("slider_a"))
    assert disturbed, "the disturbance must have happened"
    assert outcome.success, outcome.reason
    assert outcome.replans == 1
    assert outcome.plans == [["(switch_off slider_a)", "(switch_on slider_c)"],
                             ["(switch_off slider_b)", "(switch_on slider_c)"]]
    assert [o.args[0] for o in outcome.operators] == ["slider_a", "slider_b", "slider_c"]
    # slider_a's operator did its job; the change to slider_b is not blamed on it
    assert [o.effects_confirmed for o in outcome.operators] == [True, True, True]
    assert platform.simulator.scene.ground_truth_state() == ("(on slider_c)",)


def test_a_skill_that_claims_success_without_effects_is_blamed_after_bounded_replans():
    platform = SliderPanel()
    platform.reset(17, on="slider_a")
    outcome = executor(platform, switch_off=ClaimsSuccessSkill(),
                       config=ExecutorConfig(max_replans=2)).run(on("slider_c"), on("slider_a"))
    assert not outcome.success and outcome.failed_module == "skill"
    assert outcome.replans == 2 and len(outcome.plans) == 3
    assert [o.effects_confirmed for o in outcome.operators] == [False, False, False]
    assert platform.stopped


def test_a_skill_that_fires_before_its_effects_hold_keeps_running_until_they_do():
    platform = SliderPanel()
    platform.reset(19, on="slider_a")
    early = EarlyFiringSkill("switch_off")
    outcome = executor(platform, switch_off=early).run(on("slider_c"), on("slider_a"))
    assert outcome.success, outcome.reason
    assert outcome.replans == 0, "the early firing never reached the state check"
    assert early.resumed > 0 and outcome.operators[0].steps > early.fire_at
    assert [o.effects_confirmed for o in outcome.operators] == [True, True]
    # without the confirmation the early firing ends the operator at once
    platform.reset(19, on="slider_a")
    early = EarlyFiringSkill("switch_off")
    outcome = executor(platform, switch_off=early,
                       config=ExecutorConfig(confirm_effects=False)).run(
        on("slider_c"), on("slider_a"))
    assert early.resumed == 0 and outcome.operators[0].steps == early.fire_at
    assert outcome.operators[0].effects_confirmed is False


class BlindAfterStart(PanelTruth):
    """Recognises only the first state it is asked for; ``knows`` is its knows_state."""

    def __init__(self, platform, knows: bool):
        super().__init__(platform)
        self.knows = knows

    def evaluate_state(self):
        if self.calls == 0:
            return super().evaluate_state()
        self.calls += 1
        return None

    def knows_state(self, state):
        return self.knows


def test_an_unrecognised_state_holds_a_skill_only_where_a_known_state_was_expected():
    for knows in (True, False):
        platform = SliderPanel()
        platform.reset(20, on="slider_a")
        early = EarlyFiringSkill("switch_off")
        evaluator = BlindAfterStart(platform, knows)
        outcome = executor(platform, evaluator=evaluator, switch_off=early,
                           config=ExecutorConfig(operator_step_limit=60)).run(
            on("slider_c"), on("slider_a"))
        first = outcome.operators[0]
        if knows:  # the expected state would be recognised: nothing recognised is not done
            assert first.status == "timed_out" and first.steps == 60
            assert not outcome.success and outcome.failed_module == "skill"
        else:  # a state it could not recognise anyway: the skill is trusted
            assert first.status == "completed" and first.steps == early.fire_at


def test_without_state_checks_the_executor_trusts_the_skills():
    platform = SliderPanel()
    platform.reset(18, on="slider_a")
    truth = PanelTruth(platform)
    outcome = Executor(platform, DOMAIN, scripted_skills(switch_off=ClaimsSuccessSkill()),
                       ENTITY_LABELS, state_evaluator=truth,
                       config=ExecutorConfig(check_states=False)).run(
        on("slider_c"), on("slider_a"))
    # open loop (the paper's Algorithm 1): the effects are assumed, so switch_on(c) ran
    # against the interlock and the symbolic "success" is wrong; the checks exist for this
    assert outcome.success and truth.calls == 0
    assert platform.simulator.scene.ground_truth_state() == ("(on slider_a)",)


def test_an_unreachable_goal_is_a_planning_failure_without_commands():
    platform = SliderPanel()
    platform.reset(19)
    both = on("slider_a") | on("slider_c")  # the interlock allows one slider at a time
    outcome = executor(platform).run(both, frozenset({Atom("p1")}))
    assert not outcome.success and outcome.failed_module == "planning"
    assert platform.commands == [] and platform.stopped


def test_malformed_tasks_and_skills_are_rejected_before_any_command():
    platform = SliderPanel()
    platform.reset(20, on="slider_a")
    with pytest.raises(PDDLError, match="unknown predicate"):
        executor(platform).run({Atom("on", ("slider_c",))}, on("slider_a"))
    with pytest.raises(PDDLError, match="unknown object"):
        executor(platform).run(on("slider_z"), on("slider_a"))
    with pytest.raises(ExecutionError, match="switch_on"):
        Executor(platform, DOMAIN, {"switch_off": scripted_skills()["switch_off"]},
                 ENTITY_LABELS)
    wrong = scripted_skills()
    wrong["switch_on"] = OperatorSkill(ScriptedSliderSkill("switch_on"), layout("switch_off"))
    with pytest.raises(OracleError, match="layout is for operator 'switch_off'"):
        Executor(platform, DOMAIN, wrong, ENTITY_LABELS)
    platform.action_limits = lambda: (-np.ones(3), np.ones(3))  # a 3-dof robot
    with pytest.raises(OracleError, match="takes 3"):
        Executor(platform, DOMAIN, scripted_skills(), ENTITY_LABELS)
    del platform.action_limits
    with pytest.raises(PolicyError, match="SkillPolicy protocol"):
        Executor(platform, DOMAIN, scripted_skills(switch_on=object()), ENTITY_LABELS)
    assert platform.commands == []


def test_without_an_initial_state_the_evaluator_supplies_it():
    platform = SliderPanel()
    platform.reset(21, on="slider_b")
    outcome = executor(platform).run(on("slider_a"))
    assert outcome.success and outcome.plans[0][0] == "(switch_off slider_b)"
    platform.reset(21, on="slider_b")
    with pytest.raises(ExecutionError, match="initial_state"):
        executor(platform, evaluator=None).run(on("slider_a"))

    class CheckingPanel(SliderPanel):
        """A platform that offers the evaluate_state capability itself."""

        def evaluate_state(self):
            return PanelTruth(self).evaluate_state()

    checking = CheckingPanel()
    checking.reset(22, on="slider_c")
    outcome = Executor(checking, DOMAIN, scripted_skills(), ENTITY_LABELS).run(on("slider_b"))
    assert outcome.success and outcome.plans[0][0] == "(switch_off slider_c)"


def test_snapshot_state_evaluator_recognises_training_states_through_the_annotator():
    demos = [demonstrate("switch_on", "slider_a", 1, "on_a"),
             demonstrate("switch_off", "slider_a", 2, "off_a")]
    graph = TransitionGraph(name="g", labels=["switch_on", "switch_off"])
    graph.add_node(0, metadata={"representative": "on_a:start"})
    graph.add_node(1, metadata={"representative": "on_a:end"})
    rho = {"o1": "slider_a"}
    node_states = {0: frozenset({Atom("p1")}), 1: frozenset({Atom("p2", ("o1",))})}
    platform = SliderPanel()
    evaluator = SnapshotStateEvaluator(platform.snapshot, ReferenceAnnotator(), graph,
                                       node_states, demos, rho)
    platform.reset(5)
    assert evaluator.evaluate_state() == {Atom("p1")} and evaluator.last_node == 0
    platform.reset(6, on="slider_a")
    assert evaluator.evaluate_state() == {Atom("p2", ("slider_a",))}
    platform.reset(7, on="slider_b")  # never seen in training
    assert evaluator.evaluate_state() is None and evaluator.last_node is None
    assert rename_atoms(node_states[1], rho) == on("slider_a")
    graph.add_node(2, metadata={"representative": "nowhere:start"})
    with pytest.raises(ExecutionError, match="nowhere:start"):
        SnapshotStateEvaluator(platform.snapshot, ReferenceAnnotator(), graph,
                               {**node_states, 2: frozenset()}, demos, rho)


class TwoLevelPanel(SliderPanel):
    """A panel with a second control prior, ``"half"``: the same reference at half the
    step, with twice the bounds (a stand-in for a platform's navigation module)."""

    reference_levels = ("half",)

    def __init__(self):
        super().__init__()
        self.levels: list[str | None] = []

    def apply(self, action: np.ndarray, level: str | None = None) -> None:
        self.levels.append(level)
        super().apply(np.asarray(action) / 2 if level == "half" else action)

    def action_limits(self, level: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        scale = 2.0 if level == "half" else 1.0
        return -scale * ACTION_LIMITS, scale * ACTION_LIMITS


class DoubledSkill(ScriptedSliderSkill):
    """The scripted skill asking twice as much, for the ``"half"`` level."""

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        return 2.0 * np.asarray(super().select_action(obs))


def test_a_skill_at_another_reference_level_is_routed_there():
    platform = TwoLevelPanel()
    platform.reset(11, on="slider_a")
    skills = scripted_skills()
    half = layout("switch_on").model_copy(update={"reference_level": "half"})
    skills["switch_on"] = OperatorSkill(DoubledSkill("switch_on"), half)
    run = Executor(platform, DOMAIN, skills, ENTITY_LABELS, state_evaluator=PanelTruth(platform))
    outcome = run.run(on("slider_c"), on("slider_a"))
    assert outcome.success, outcome.reason
    on_steps = outcome.operators[1].steps
    assert platform.levels[-on_steps:] == ["half"] * on_steps
    assert set(platform.levels[:-on_steps]) == {None}
    # a platform without that level is refused before anything moves
    plain = SliderPanel()
    plain.reset(11, on="slider_a")
    with pytest.raises(OracleError, match="reference level 'half'"):
        Executor(plain, DOMAIN, skills, ENTITY_LABELS)
    assert plain.commands == []


def test_demonstrations_of_one_skill_must_share_their_reference_level():
    from bop_core.training import TrainingError, reference_level

    demos = [demonstrate("switch_on", "slider_a", seed, f"on_{seed}") for seed in range(3)]
    assert reference_level("switch_on", demos) is None
    demos = [d.model_copy(update={"metadata": {**d.metadata, "reference_level": "half"}})
             for d in demos]
    assert reference_level("switch_on", demos) == "half"
    demos[1] = demos[1].model_copy(update={"metadata": {**demos[1].metadata,
                                                        "reference_level": None}})
    with pytest.raises(TrainingError, match="'on_1' at None.*'on_0' at 'half'|different"):
        reference_level("switch_on", demos)


class RecordingSkill(ScriptedSliderSkill):
    """The scripted skill, keeping the observations it was given."""

    def __init__(self, name: str):
        super().__init__(name)
        self.seen: list[np.ndarray] = []

    def select_action(self, obs):
        self.seen.append(np.asarray(obs, dtype=float).copy())
        return super().select_action(obs)


def test_an_entity_view_changes_how_one_skill_sees_its_entity():
    """``OperatorSkill.entity_view`` moves the perceived pose of the grounded entity the
    skill acts on before the oracle observation; other skills see it as perceived."""
    from bop_core.geometry import Pose

    seen_entities = []

    def raised(entity: str, pose: Pose) -> Pose:
        seen_entities.append(entity)
        x, y, z = pose.position
        return pose.model_copy(update={"position": (x, y, z + 0.5)}) \
            if entity == "slider_c" else pose

    first = []
    for view in (None, raised):
        platform = SliderPanel()
        platform.reset(11, on="slider_a")
        policy = RecordingSkill("switch_on")
        skills = scripted_skills()
        skills["switch_on"] = OperatorSkill(policy, layout("switch_on"), entity_view=view)
        Executor(platform, DOMAIN, skills, ENTITY_LABELS,
                 state_evaluator=PanelTruth(platform), config=ExecutorConfig(
                     check_states=False)).run(on("slider_c"), on("slider_a"))
        first.append(policy.seen[0])
    names = layout("switch_on").dimension_names()
    shift = first[1] - first[0]
    assert shift[names.index("?x1.offset.z")] == pytest.approx(0.5)
    unmoved = [i for i, n in enumerate(names)
               if n in ("?x1.offset.x", "?x1.offset.y") or "rotation" in n]
    assert np.allclose(shift[unmoved], 0.0, atol=1e-9), "only the position was moved"
    assert np.linalg.norm(shift[[names.index(f"?x1.relative_translation.{a}")
                                 for a in "xyz"]]) == pytest.approx(0.5)
    assert "slider_c" in seen_entities and "slider_a" not in seen_entities, \
        "switch_off acts on slider_a without the view"
