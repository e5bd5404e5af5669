"""LeRobot-style policy adapter: the SkillPolicy swap point for a VLA."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from bop_core.errors import PolicyError  # noqa: E402
from bop_core.skills.automaton import SkillAutomaton, SkillPhase  # noqa: E402
from bop_core.skills.diffusion import DiffusionPolicyConfig, DiffusionSubPolicy  # noqa: E402
from bop_core.skills.lerobot_adapter import LeRobotPolicyAdapter  # noqa: E402


class TinyLeRobotPolicy(torch.nn.Module):
    """A LeRobot-shaped policy: reset() and select_action(batch) -> (1, m) tensor.

    It moves a fixed fraction of the way to the target given as the relative position in
    ``observation.state`` and records what it was given.
    """

    def __init__(self, key: str = "observation.state", gain: float = 0.2):
        super().__init__()
        self.key = key
        self.gain = torch.nn.Parameter(torch.tensor(gain), requires_grad=False)
        self.resets = 0
        self.batches: list[dict] = []

    def reset(self) -> None:
        self.resets += 1

    def select_action(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        self.batches.append(batch)
        state = batch[self.key]
        assert state.dtype == torch.float32 and state.ndim == 2 and state.shape[0] == 1
        return self.gain * state


def test_adapter_turns_observations_into_batches_and_actions_back():
    module = TinyLeRobotPolicy(key="observation.environment_state")
    adapter = LeRobotPolicyAdapter(module, observation_key="observation.environment_state",
                                   extra_inputs={"task": ["insert the forks"]})
    action = adapter.select_action(np.array([1.0, -2.0, 0.5]))
    assert action.dtype == np.float64 and action.shape == (3,)
    np.testing.assert_allclose(action, [0.2, -0.4, 0.1], rtol=1e-6)
    assert module.batches[-1]["task"] == ["insert the forks"]
    adapter.reset()
    assert module.resets == 1
    assert not module.training, "the wrapped module runs in eval mode"
    assert adapter.termination(np.zeros((4, 3))) == 0.0


def test_adapter_termination_comes_from_the_callable_and_is_checked():
    seen = []

    def beta(history):
        seen.append(history.shape)
        return float(history[-1, 0] > 0.5)

    adapter = LeRobotPolicyAdapter(TinyLeRobotPolicy(), termination=beta)
    assert adapter.termination(np.array([[0.0], [0.9]])) == 1.0
    assert seen == [(2, 1)]
    with pytest.raises(PolicyError, match="probability"):
        LeRobotPolicyAdapter(TinyLeRobotPolicy(), termination=lambda h: 3.0).termination(
            np.zeros((1, 1)))


class BrokenPolicy:
    def __init__(self, result):
        self.result = result

    def reset(self):
        pass

    def select_action(self, batch):
        return self.result


@pytest.mark.parametrize(("result", "message"), [
    (np.zeros(3), "expected a torch.Tensor"),
    (torch.zeros(2, 3), r"shape \(1, m\)"),
    (torch.tensor([[float("nan"), 0.0]]), "non-finite"),
])
def test_adapter_rejects_bad_policy_outputs(result, message):
    with pytest.raises(PolicyError, match=message):
        LeRobotPolicyAdapter(BrokenPolicy(result)).select_action(np.zeros(2))


def test_adapter_rejects_objects_that_are_not_lerobot_policies_and_bad_observations():
    with pytest.raises(PolicyError, match=r"no reset\(\) method"):
        LeRobotPolicyAdapter(object())
    adapter = LeRobotPolicyAdapter(TinyLeRobotPolicy())
    with pytest.raises(PolicyError, match="NaN"):
        adapter.select_action(np.array([np.nan, 1.0]))
    adapter.select_action(np.zeros(2))
    with pytest.raises(PolicyError, match="changed"):
        adapter.select_action(np.zeros(3))


def run_operator(policy, start: np.ndarray, max_steps: int = 200) -> tuple[np.ndarray, int]:
    """The executor's loop (Algorithm 1) for one operator, written only against the
    SkillPolicy calls: observe -> select_action -> apply -> termination(H_t)."""
    relative = start.copy()
    history = [relative]
    policy.reset()
    for step in range(1, max_steps + 1):
        relative = relative - policy.select_action(relative)
        history.append(relative)
        policy.termination(np.array(history))
        if getattr(policy, "done", False):
            return relative, step
    return relative, max_steps


def arrived(history: np.ndarray) -> float:
    return float(np.linalg.norm(history[-1]) < 0.05)


def test_a_vla_swaps_in_for_a_diffusion_phase_without_other_changes():
    rng = np.random.default_rng(0)
    # A diffusion sub-policy trained to imitate the same proportional approach.
    obs = rng.uniform(-1, 1, (400, 2))
    diffusion = DiffusionSubPolicy(DiffusionPolicyConfig(hidden_dim=32, n_blocks=2,
                                                         step_embedding_dim=16))
    diffusion.fit(obs, 0.2 * obs, epochs=40, seed=0)
    module = TinyLeRobotPolicy()
    start = np.array([0.8, -0.6])

    results = {}
    for name, policy in [("diffusion", diffusion), ("vla", LeRobotPolicyAdapter(module))]:
        automaton = SkillAutomaton([SkillPhase(policy=policy, termination=arrived,
                                               max_steps=100, name="approach")])
        final, steps = run_operator(automaton, start)
        assert automaton.done and not automaton.timed_out, name
        results[name] = (final, steps)
    # The adapter's actions are the module's: exact geometric decay 0.8^n.
    final, steps = results["vla"]
    np.testing.assert_allclose(final, start * 0.8 ** steps, rtol=1e-5)
    assert len(module.batches) == steps
    # Both reached the target through the very same automaton and executor loop.
    assert np.linalg.norm(results["diffusion"][0]) < 0.05
    # Mixed automaton: the VLA as phase 1 after a diffusion phase.
    automaton = SkillAutomaton([
        SkillPhase(policy=diffusion, termination=lambda h: float(np.linalg.norm(h[-1]) < 0.5),
                   max_steps=100, name="coarse"),
        SkillPhase(policy=LeRobotPolicyAdapter(module), termination=arrived, max_steps=100,
                   name="fine")])
    run_operator(automaton, start)
    assert automaton.done and automaton.phase == 1
    assert {info.phase_name for info in automaton.step_log} == {"coarse", "fine"}
