"""How the forklift's skills are trained (the oracle layout, phases, model sizes).

One place to tune skill learning for the forklift; :func:`forklift_training_config` is
what ``bop demo forklift`` and the benchmarks use.
"""

from __future__ import annotations

from typing import Any

from bop_core.segmentation import SegmentationConfig
from bop_core.training import TrainingConfig

#: Phases per skill: navigate is one motion; load is approach + align / insert / lift +
#: retract; unload is approach / place / lower + retract.
FORKLIFT_PHASES = {"navigate": 1, "load_pallet": 3, "unload_pallet": 3}


def forklift_training_config(seed: int = 0, *, small: bool = False, **overrides: Any
                             ) -> TrainingConfig:
    """Skill training for the forklift's demonstrations.

    Channels: ``ee_pose`` (the fork-tip frame) and ``pose.<entity>``; every entity is seen
    with its full relative transform to the fork tip (the vehicle steers in its own frame,
    so it must see its heading error; :func:`bop_core.oracle.build_layout`). Phases per
    skill (:data:`FORKLIFT_PHASES`) are fixed to the controller's coarse structure; the
    change points still decide where each phase ends in every demonstration. ``small``
    gives the tiny CI networks of :meth:`TrainingConfig.small`.
    """
    common: dict[str, Any] = dict(
        ee_channel="ee_pose", pose_prefix="pose.", relative_transform="all",
        rotation_encoding="6d", segmentation=SegmentationConfig(min_size=5),
        n_phases=dict(FORKLIFT_PHASES), phase_overlap=4, threads=1)
    common.update(overrides)
    if small:
        return TrainingConfig.small(seed=seed, **common)
    base: dict[str, Any] = dict(
        seed=seed,
        diffusion=dict(hidden_dim=128, n_blocks=3, step_embedding_dim=64,
                       training_steps=3000, batch_size=256, learning_rate=1e-3),
        termination=dict(window=24, hidden_dim=64, layers=2, heads=4, delta=6,
                         training_steps=1500, batch_size=256, learning_rate=1e-3))
    base.update(common)
    return TrainingConfig(**base)
