"""Wrap a LeRobot-style policy (e.g. a VLA) as a SkillPolicy — the swap point.

A LeRobot policy has ``reset()`` and ``select_action(batch: dict[str, Tensor]) ->
Tensor`` where the batch holds a leading batch axis of 1 (``observation.state`` is
``(1, d)``) and the result is ``(1, m)`` or ``(m,)``. :class:`LeRobotPolicyAdapter` turns
the oracle observation ``(d,)`` into that batch and the result back into a
control-reference displacement ``(m,)``; the planner, oracle, executor and skill
automaton do not change. Termination comes from a callable (for instance a
:class:`~bop_core.skills.termination.TerminationPredictor`) or is 0.0 when none is given.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch

from bop_core.errors import PolicyError
from bop_core.skills.serialization import check_finite_array


class LeRobotPolicyAdapter:
    """SkillPolicy over ``policy`` (anything with ``reset()`` and ``select_action(batch)``).

    ``observation_key`` names the batch entry for the observation; ``extra_inputs`` are
    added to every batch unchanged (e.g. ``{"task": ["pick the cup"]}`` for a VLA, or
    image tensors provided by the caller through :meth:`set_extra_inputs`).
    ``termination`` maps the history ``(t, d)`` to a probability in ``[0, 1]``.
    """

    def __init__(self, policy: Any, observation_key: str = "observation.state",
                 termination: Callable[[np.ndarray], float] | None = None, *,
                 device: str = "cpu", extra_inputs: Mapping[str, Any] | None = None):
        for method in ("reset", "select_action"):
            if not callable(getattr(policy, method, None)):
                raise PolicyError(f"LeRobotPolicyAdapter: the wrapped policy "
                                  f"{type(policy).__name__} has no {method}() method; it must "
                                  "follow the LeRobot policy interface")
        self.policy = policy
        self.observation_key = observation_key
        self.termination_fn = termination
        self.device = torch.device(device)
        self.extra_inputs: dict[str, Any] = dict(extra_inputs or {})
        self.action_dim: int | None = None
        if isinstance(policy, torch.nn.Module):
            policy.eval()

    def set_extra_inputs(self, inputs: Mapping[str, Any]) -> None:
        """Replace the extra batch entries passed with every observation."""
        self.extra_inputs = dict(inputs)

    def reset(self) -> None:
        self.policy.reset()

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        """The wrapped policy's action for ``obs (d,)`` as a float64 ``(m,)`` array."""
        where = "LeRobotPolicyAdapter.select_action"
        observation = check_finite_array("observation", obs, 1, where)
        batch: dict[str, Any] = dict(self.extra_inputs)
        batch[self.observation_key] = torch.as_tensor(
            observation[None, :], dtype=torch.float32, device=self.device)
        with torch.inference_mode():
            result = self.policy.select_action(batch)
        if not isinstance(result, torch.Tensor):
            raise PolicyError(f"{where}: {type(self.policy).__name__}.select_action returned "
                              f"{type(result).__name__}, expected a torch.Tensor")
        action = result.detach().to("cpu", torch.float64).numpy()
        if action.ndim == 2 and action.shape[0] == 1:
            action = action[0]
        if action.ndim != 1:
            raise PolicyError(f"{where}: expected an action of shape (1, m) or (m,), got "
                              f"{tuple(result.shape)}")
        if not np.isfinite(action).all():
            raise PolicyError(f"{where}: {type(self.policy).__name__} returned a non-finite "
                              "action; refusing to forward it to the controller")
        if self.action_dim is not None and action.shape[0] != self.action_dim:
            raise PolicyError(f"{where}: action size changed from {self.action_dim} to "
                              f"{action.shape[0]} between calls")
        self.action_dim = action.shape[0]
        return action

    def termination(self, history: np.ndarray) -> float:
        """The termination callable's probability for ``history (t, d)``, or 0.0."""
        if self.termination_fn is None:
            return 0.0
        value = float(self.termination_fn(np.asarray(history)))
        if not 0.0 <= value <= 1.0:
            raise PolicyError(f"LeRobotPolicyAdapter.termination: the termination callable "
                              f"returned {value}, expected a probability in [0, 1]")
        return value
