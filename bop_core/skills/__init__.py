"""Skills: diffusion sub-policies, Transformer termination predictors, skill automata.

Everything here is a SkillPolicy (``reset``, ``select_action(obs)``,
``termination(history)``), so a VLA wrapped by :class:`LeRobotPolicyAdapter` can stand in
for a diffusion sub-policy. Importing this package is cheap: torch is imported only when
one of the names below is first used (``bop_core.skills.DiffusionSubPolicy`` etc.).
Install the learning stack with ``pip install build-on-priors[learning]``.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, str] = {
    "DDPMSchedule": "bop_core.skills.diffusion",
    "DiffusionPolicyConfig": "bop_core.skills.diffusion",
    "DiffusionSubPolicy": "bop_core.skills.diffusion",
    "action_chunks": "bop_core.skills.diffusion",
    "chunk_episodes": "bop_core.skills.diffusion",
    "TerminationConfig": "bop_core.skills.termination",
    "TerminationPredictor": "bop_core.skills.termination",
    "TerminationEvaluation": "bop_core.skills.termination",
    "evaluate_termination": "bop_core.skills.termination",
    "phase_termination_sequence": "bop_core.skills.termination",
    "termination_labels": "bop_core.skills.termination",
    "SkillAutomaton": "bop_core.skills.automaton",
    "SkillPhase": "bop_core.skills.automaton",
    "AutomatonStepInfo": "bop_core.skills.automaton",
    "LeRobotPolicyAdapter": "bop_core.skills.lerobot_adapter",
    "layout_fingerprint": "bop_core.skills.serialization",
    "MinMaxNormalizer": "bop_core.skills.serialization",
    "TrainingHistory": "bop_core.skills.serialization",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'bop_core.skills' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


def __dir__() -> list[str]:
    return __all__
