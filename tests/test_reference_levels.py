"""Reference levels: demonstrations whose steps go through different control priors."""

from __future__ import annotations

import numpy as np
import pytest

from bop_core.data.demonstration import Demonstration
from bop_core.errors import DemonstrationError
from bop_core.reference_levels import level_segments, segment_by_levels
from bop_core.segmentation import SegmentationConfig, segment_skill
from bop_core.skills.automaton import GoalExecuted, SkillAutomaton, SkillPhase


def demo(name: str, goal_steps: int, seed: int) -> Demonstration:
    """A goal-level approach of ``goal_steps`` steps, then a move, a pause and a move."""
    rng = np.random.default_rng(seed)
    moves = [np.full(20, 0.05), np.zeros(15), np.full(20, -0.04)]
    motion = np.concatenate([np.zeros(goal_steps), *moves])
    actions = np.stack([motion + 0.002 * rng.standard_normal(len(motion)),
                        np.zeros(len(motion))], axis=1)
    actions[:goal_steps] = [3.0, 0.5]  # the goal, the same at every step of the approach
    steps = len(actions)
    return Demonstration(id=name, times=np.arange(steps) * 0.1, actions=actions,
                         observations={"x": np.cumsum(actions[:, :1], axis=0)},
                         metadata={"reference_levels": [[0, "goal"], [goal_steps, None]]})


def segment(parts, n):
    return segment_skill(parts, SegmentationConfig(min_size=5), n_phases=n)


def test_phases_never_straddle_a_level_change():
    demos = [demo("a", 1, 0), demo("b", 30, 1), demo("c", 12, 2)]
    segmentation, levels = segment_by_levels(demos, 2, segment)
    assert levels == ("goal", None, None) and segmentation.n_phases == 3
    for d, seg in zip(demos, segmentation.segmentations, strict=True):
        goal_steps = level_segments(d)[1][0]
        assert seg.breakpoints[0] == goal_steps  # the goal phase is exactly the approach
        assert goal_steps < seg.breakpoints[1] < len(d.actions)
    plain = [d.model_copy(update={"metadata": {}}) for d in demos]
    segmentation, levels = segment_by_levels(plain, 2, segment)
    assert levels == () and segmentation.n_phases == 2


def test_mismatched_or_malformed_levels_are_named():
    demos = [demo("a", 5, 0), demo("b", 5, 1)]
    demos[1] = demos[1].model_copy(update={"metadata": {"reference_level": "goal"}})
    with pytest.raises(DemonstrationError, match="'a' and 'b'"):
        segment_by_levels(demos, 1, segment)
    broken = demo("c", 5, 2).model_copy(update={"metadata": {"reference_levels": [[3, "goal"]]}})
    with pytest.raises(DemonstrationError, match="start at step 0"):
        level_segments(broken)
    broken = broken.model_copy(update={"metadata": {"reference_levels": "goal"}})
    with pytest.raises(DemonstrationError, match="'reference_levels'"):
        level_segments(broken)


class Constant:
    """A sub-policy that asks for the same action and never terminates by itself."""

    def __init__(self, value: float):
        self.value = value

    def reset(self) -> None:
        pass

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        return np.array([self.value])

    def termination(self, history: np.ndarray) -> float:
        return 0.0


def test_a_goal_phase_ends_once_its_goal_was_executed():
    automaton = SkillAutomaton([SkillPhase(Constant(3.0), termination=GoalExecuted()),
                                SkillPhase(Constant(0.1), max_steps=5)])
    automaton.reset()
    obs = np.zeros(2)
    assert automaton.termination(obs[None]) == 0.0  # nothing executed yet
    assert automaton.select_action(obs)[0] == 3.0
    automaton.termination(np.stack([obs, obs]))
    assert automaton.phase == 1  # the goal phase handed over after one goal
    assert automaton.select_action(obs)[0] == 0.1
