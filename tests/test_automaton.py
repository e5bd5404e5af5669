"""Skill automaton (eq. 2): phase order, termination, step limits, logging, files."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from bop_core.errors import PolicyError, PolicyFileError
from bop_core.skills.automaton import SkillAutomaton, SkillPhase


class ConstantPolicy:
    """A SkillPolicy that always commands the same displacement and counts resets."""

    def __init__(self, action):
        self.action = np.asarray(action, dtype=float)
        self.resets = 0
        self.observations = []

    def reset(self):
        self.resets += 1

    def select_action(self, obs):
        self.observations.append(np.array(obs))
        return self.action.copy()

    def termination(self, history):
        return 0.0


class RecordingTermination:
    """beta = 1 once the phase has run ``after`` steps; records the histories it saw."""

    def __init__(self, after: int, threshold: float | None = None):
        self.after = after
        self.seen: list[np.ndarray] = []
        if threshold is not None:
            self.threshold = threshold

    def __call__(self, history):
        self.seen.append(np.array(history))
        return 0.9 if len(history) >= self.after else 0.1


def run(automaton: SkillAutomaton, steps: int, use_history: bool = True) -> list[np.ndarray]:
    actions, history = [], []
    obs = np.zeros(2)
    for t in range(steps):
        if automaton.done:
            break
        obs = obs + 1.0
        history.append(obs.copy())
        actions.append(automaton.select_action(obs))
        automaton.termination(np.array(history) if use_history else None)
        del t
    return actions


def test_phases_run_in_order_and_the_last_termination_finishes_the_operator():
    first, second = ConstantPolicy([1.0, 0.0]), ConstantPolicy([0.0, 1.0])
    beta1, beta2 = RecordingTermination(3), RecordingTermination(2)
    automaton = SkillAutomaton([SkillPhase(first, beta1, name="approach"),
                                SkillPhase(second, beta2, name="insert")])
    assert automaton.phase == 0 and automaton.phase_name == "approach"
    actions = run(automaton, 20)
    assert [a.tolist() for a in actions] == [[1, 0]] * 3 + [[0, 1]] * 2
    assert automaton.done and not automaton.timed_out and automaton.phase == 1
    # each phase's termination saw only that phase's rows of the operator history
    assert [len(h) for h in beta1.seen] == [1, 2, 3]
    assert [len(h) for h in beta2.seen] == [1, 2]
    np.testing.assert_array_equal(beta2.seen[0], [[4.0, 4.0]])
    assert first.resets == 1 and second.resets == 1, "a phase is reset when entered"
    events = [(i.phase_name, i.phase_step, i.event) for i in automaton.step_log]
    assert events == [("approach", 1, "running"), ("approach", 2, "running"),
                      ("approach", 3, "advanced"), ("insert", 1, "running"),
                      ("insert", 2, "done")]
    assert automaton.step_log[2].probability == 0.9
    assert automaton.termination(np.zeros((1, 2))) == 0.9, "done: the last probability"


def test_termination_reaches_the_threshold_only_when_the_whole_operator_is_complete():
    automaton = SkillAutomaton([SkillPhase(ConstantPolicy([1.0]), RecordingTermination(2)),
                                SkillPhase(ConstantPolicy([2.0]), RecordingTermination(3))])
    returned = []
    history = []
    while not automaton.done:
        history.append(np.array([float(len(history))]))
        automaton.select_action(history[-1])
        returned.append(automaton.termination(np.array(history)))
    # phase 0 fires at its 2nd step: the value handed to the executor is the new phase's 0.0
    assert returned == [0.1, 0.0, 0.1, 0.1, 0.9]
    assert [i.probability for i in automaton.step_log] == [0.1, 0.9, 0.1, 0.1, 0.9]
    assert [v >= 0.5 for v in returned].index(True) == len(returned) - 1
    with pytest.raises(PolicyError, match="reset"):
        automaton.select_action(np.zeros(2))


def test_resume_keeps_the_last_phase_running_but_not_a_timed_out_one():
    second = ConstantPolicy([0.0, 1.0])
    automaton = SkillAutomaton([SkillPhase(ConstantPolicy([1.0, 0.0]), RecordingTermination(1)),
                                SkillPhase(second, RecordingTermination(2), max_steps=5)])
    run(automaton, 20)
    assert automaton.done and automaton.phase == 1
    automaton.resume()
    assert not automaton.done and automaton.step_log[-1].event == "resumed"
    assert automaton.select_action(np.ones(2)).tolist() == [0.0, 1.0]
    assert automaton.termination() >= 0.5 and automaton.done, "it may fire again"
    assert second.resets == 1, "resuming does not restart the phase"
    while not automaton.timed_out:  # resumed until the phase's steps are used up
        automaton.resume()
        if not automaton.done:
            automaton.select_action(np.ones(2))
            automaton.termination()
    assert automaton.done and automaton.phase_step == 5
    automaton.resume()
    assert automaton.done, "a time-out is not resumed"


def test_a_phase_that_fires_while_still_moving_hands_over_once_at_rest():
    """``handover_blocked`` (the executor: the advance under way is not yet at rest) holds
    an earlier phase's firing; the last phase is not affected (effects decide there)."""
    automaton = SkillAutomaton([SkillPhase(ConstantPolicy([1.0]), RecordingTermination(2)),
                                SkillPhase(ConstantPolicy([2.0]), RecordingTermination(1))])
    moving = [False, True, True, False, True]  # it fires from step 2 on, at rest at step 4
    for still_moving in moving:
        automaton.select_action(np.zeros(1))
        automaton.handover_blocked = still_moving
        automaton.termination()
    events = [(i.phase, i.event) for i in automaton.step_log]
    assert events == [(0, "running"), (0, "held"), (0, "held"), (0, "advanced"), (1, "done")]
    assert automaton.done, "the last phase finishes even while blocked"


def test_a_held_firing_hands_over_at_rest_even_if_the_predictor_no_longer_fires():
    class Once:  # fires at the 2nd step of its phase only
        threshold = 0.5

        def __call__(self, history):
            return 0.9 if len(history) == 2 else 0.1

    automaton = SkillAutomaton([SkillPhase(ConstantPolicy([1.0]), Once()),
                                SkillPhase(ConstantPolicy([2.0]), RecordingTermination(9))])
    for still_moving in (False, True, True, False):
        automaton.select_action(np.zeros(1))
        automaton.handover_blocked = still_moving
        automaton.termination()
    assert [(i.phase, i.event) for i in automaton.step_log] == [
        (0, "running"), (0, "held"), (0, "held"), (0, "advanced")]


def test_without_a_history_the_automaton_uses_its_own_record():
    beta = RecordingTermination(2)
    automaton = SkillAutomaton([SkillPhase(ConstantPolicy([1.0, 1.0]), beta)])
    run(automaton, 10, use_history=False)
    assert automaton.done
    np.testing.assert_array_equal(beta.seen[-1], [[1.0, 1.0], [2.0, 2.0]])


def test_thresholds_come_from_the_phase_or_the_predictor():
    # the predictor's own threshold (0.95) is above its 0.9: never fires, times out
    automaton = SkillAutomaton([SkillPhase(ConstantPolicy([1.0]), RecordingTermination(1, 0.95),
                                           max_steps=4)])
    run(automaton, 20)
    assert automaton.done and automaton.timed_out
    # an explicit phase threshold wins
    automaton = SkillAutomaton([SkillPhase(ConstantPolicy([1.0]), RecordingTermination(1, 0.95),
                                           threshold=0.85, max_steps=4)])
    run(automaton, 20)
    assert automaton.done and not automaton.timed_out


def test_a_phase_step_limit_stops_the_operator_as_timed_out():
    automaton = SkillAutomaton([
        SkillPhase(ConstantPolicy([1.0]), RecordingTermination(100), max_steps=5, name="a"),
        SkillPhase(ConstantPolicy([2.0]), RecordingTermination(1), name="b")])
    actions = run(automaton, 50)
    assert len(actions) == 5 and automaton.done and automaton.timed_out
    assert automaton.phase == 0
    assert automaton.last_info.event == "timed_out"
    # the limit also holds when the executor never calls termination()
    automaton = SkillAutomaton([SkillPhase(ConstantPolicy([1.0]), max_steps=3)])
    for _ in range(3):
        automaton.select_action(np.zeros(1))
    with pytest.raises(PolicyError, match="timed out"):
        automaton.select_action(np.zeros(1))
    automaton.reset()
    assert not automaton.done and not automaton.timed_out and automaton.step_log == []
    automaton.select_action(np.zeros(1))


def test_invalid_phases_and_probabilities_are_rejected():
    with pytest.raises(PolicyError, match="at least one phase"):
        SkillAutomaton([])
    with pytest.raises(PolicyError, match="max_steps"):
        SkillAutomaton([SkillPhase(ConstantPolicy([1.0]), max_steps=0)])
    with pytest.raises(PolicyError, match="threshold"):
        SkillAutomaton([SkillPhase(ConstantPolicy([1.0]), threshold=1.5)])
    with pytest.raises(PolicyError, match="SkillPolicy"):
        SkillAutomaton([SkillPhase(object())])  # type: ignore[arg-type]
    automaton = SkillAutomaton([SkillPhase(ConstantPolicy([1.0]),
                                           termination=lambda h: float("nan"))])
    assert automaton.termination(np.zeros((1, 1))) == 0.0, "no step taken in the phase yet"
    automaton.select_action(np.zeros(1))
    with pytest.raises(PolicyError, match="probability"):
        automaton.termination(np.zeros((1, 1)))
    with pytest.raises(PolicyError, match="NaN"):
        automaton.select_action(np.array([np.nan]))


def test_importing_the_automaton_does_not_import_torch():
    code = ("import sys, bop_core.skills, bop_core.skills.automaton; "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_save_and_load_a_trained_two_phase_automaton(tmp_path):
    torch = pytest.importorskip("torch")
    from bop_core.skills.diffusion import DiffusionPolicyConfig, DiffusionSubPolicy
    from bop_core.skills.lerobot_adapter import LeRobotPolicyAdapter
    from bop_core.skills.termination import (
        TerminationConfig,
        TerminationPredictor,
        termination_labels,
    )

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    layout = {"entities": ["cup"], "fields": ["dx", "dy"]}
    phases = []
    for j in range(2):
        obs = rng.uniform(-1, 1, (60, 2))
        policy = DiffusionSubPolicy(DiffusionPolicyConfig(
            hidden_dim=16, n_blocks=1, step_embedding_dim=8, layout=layout, sampling_seed=j))
        policy.fit(obs, obs * (j + 1), epochs=2, seed=j)
        predictor = TerminationPredictor(TerminationConfig(
            window=6, hidden_dim=8, layers=1, heads=2, layout=layout, threshold=0.6))
        predictor.fit([(obs[:30], termination_labels(30, [20], 4))], epochs=1, seed=j)
        phases.append(SkillPhase(policy, predictor, max_steps=7 + j, name=f"step{j}"))
    automaton = SkillAutomaton(phases)
    automaton.save(tmp_path / "skill")
    manifest = json.loads((tmp_path / "skill" / "automaton.json").read_text())
    assert [(p["name"], p["max_steps"], p["threshold"]) for p in manifest["phases"]] == [
        ("step0", 7, 0.6), ("step1", 8, 0.6)]
    assert (tmp_path / "skill" / "phase_01" / "termination" / "model.safetensors").is_file()

    loaded = SkillAutomaton.load(tmp_path / "skill", expected_layout=layout)
    assert [p.name for p in loaded.phases] == ["step0", "step1"]
    observations = rng.uniform(-1, 1, (5, 2))
    for j in range(2):
        a, b = automaton.phases[j], loaded.phases[j]
        np.testing.assert_array_equal(a.policy.sample(observations, generator=1),
                                      b.policy.sample(observations, generator=1))
        assert a.termination.probability(observations) == pytest.approx(
            b.termination.probability(observations))
    with pytest.raises(PolicyFileError, match="layout mismatch"):
        SkillAutomaton.load(tmp_path / "skill", expected_layout={"entities": ["plate"]})

    manifest["phases"][1]["directory"] = "../elsewhere"
    (tmp_path / "skill" / "automaton.json").write_text(json.dumps(manifest))
    with pytest.raises(PolicyFileError, match="plain sub-directory"):
        SkillAutomaton.load(tmp_path / "skill")
    with pytest.raises(PolicyFileError, match="automaton.json is missing"):
        SkillAutomaton.load(tmp_path / "skill" / "phase_00")

    class Module(torch.nn.Module):
        def reset(self):
            pass

        def select_action(self, batch):
            return batch["observation.state"]

    with_vla = SkillAutomaton([SkillPhase(LeRobotPolicyAdapter(Module()))])
    with pytest.raises(PolicyError, match="only DiffusionSubPolicy"):
        with_vla.save(tmp_path / "vla")
    assert not (tmp_path / "vla").exists()
