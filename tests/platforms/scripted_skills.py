"""Hand-written SkillPolicies for the slider panel that see only the oracle observation.

They stand where learned skills stand (the executor cannot tell them apart) so executor
tests run without training. The observation is the unary layout of the learned domain's
operators: the housing offset ``p_housing - p_ee`` (m, world axes), the same in end-effector
axes, and the first two columns of the relative rotation (6d). From the housing pose the
policy knows where the knob handle is for its skill (off detent for ``switch_on``, on
detent for ``switch_off``).
"""

from __future__ import annotations

import numpy as np

from platforms.slider_panel import HANDLE_HEIGHT, HOVER_HEIGHT, TRAVEL

GAIN = 0.5
SPEED = 0.012
TOLERANCE = 0.003


def _capped(step: np.ndarray, limit: float) -> np.ndarray:
    norm = float(np.linalg.norm(step))
    return step * (limit / norm) if norm > limit else step


class ScriptedSliderSkill:
    """A SkillPolicy (``reset``, ``select_action``, ``termination``) for one skill.

    ``termination`` is 1.0 once the lift is finished. Actions are ``(dx, dy, dz)`` (the
    pruned layout); ``scale`` multiplies them (tests of the executor's clamping).
    """

    def __init__(self, skill: str, scale: float = 1.0):
        self.skill = skill
        self.scale = scale
        self.reset()

    def reset(self) -> None:
        self.stage = "approach"
        self.calls = 0

    def _targets(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        offset, axis = obs[:3], np.array([obs[6], obs[7], 0.0])
        start_u = -TRAVEL / 2 if self.skill == "switch_on" else TRAVEL / 2
        lift = np.array([0.0, 0.0, HANDLE_HEIGHT])
        return offset + start_u * axis + lift, offset - start_u * axis + lift

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        self.calls += 1
        handle, far_end = self._targets(np.asarray(obs, dtype=float))
        step = np.zeros(3)
        if self.stage == "approach":
            flat = handle * [1.0, 1.0, 0.0]
            if np.linalg.norm(flat) > TOLERANCE:
                step = _capped(GAIN * flat, SPEED)
            else:
                self.stage = "descend"
        if self.stage == "descend":
            if handle[2] < -TOLERANCE:
                step = np.array([GAIN * handle[0], GAIN * handle[1], max(handle[2], -0.008)])
            else:
                self.stage = "drag"
        if self.stage == "drag":
            if np.linalg.norm(far_end) > TOLERANCE:
                step = _capped(GAIN * far_end, 0.008)
            else:
                self.stage = "lift"
        if self.stage == "lift":
            height = -float(obs[2])
            if height < HOVER_HEIGHT - TOLERANCE:
                step = np.array([0.0, 0.0, min(0.008, HOVER_HEIGHT - height)])
            else:
                self.stage = "done"
        return self.scale * step

    def termination(self, history: np.ndarray) -> float:
        return 1.0 if self.stage == "done" else 0.0


class FrozenSkill:
    """Never moves and never terminates (a skill that hangs)."""

    def reset(self) -> None:
        pass

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros(3)

    def termination(self, history: np.ndarray) -> float:
        return 0.0


class ClaimsSuccessSkill:
    """Terminates after one step without doing anything (a skill whose effects fail)."""

    def reset(self) -> None:
        pass

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros(3)

    def termination(self, history: np.ndarray) -> float:
        return 1.0


class EarlyFiringSkill(ScriptedSliderSkill):
    """Fires its termination after ``fire_at`` steps, before the slider moved, like a
    predictor that fires early; after :meth:`resume` it carries on with the script and
    terminates when the script is done."""

    def __init__(self, skill: str, fire_at: int = 3):
        super().__init__(skill)
        self.fire_at = fire_at

    def reset(self) -> None:
        super().reset()
        self.steps = 0
        self.resumed = 0
        self.done = False

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        self.steps += 1
        return super().select_action(obs)

    def termination(self, history: np.ndarray) -> float:
        fired = (self.steps >= self.fire_at and not self.resumed) or \
            super().termination(history) == 1.0
        self.done = fired
        return 1.0 if fired else 0.0

    def resume(self) -> None:
        self.resumed += 1
        self.done = False
