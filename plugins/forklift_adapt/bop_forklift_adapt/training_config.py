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
#: Smallest half range (m, or unitless for rotation entries) of the observation
#: normalization: dims that barely vary in the demonstrations (a pallet's height on the
#: ground, read from the map at run time with centimetre noise) stay small inputs.
OBSERVATION_MIN_HALF_RANGE = 0.05
#: The yaw entries of the 6d relative rotation (cos, sin of the relative heading): the
#: forklift and what it handles stay level, so the other entries are constant up to the
#: pallet map's tilt noise.
PLANAR_ROTATION_AXES = ("r00", "r10")
#: Pallets are seen in the plane only: the map's pallet height is centimetre noise, the
#: fork height comes exactly from the places (their relative z is minus the tip height).
PLANAR_AXES_BY_LABEL = {"pallet": ("x", "y")}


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
    robust = dict(observation_min_half_range=OBSERVATION_MIN_HALF_RANGE, inference_threads=1)
    common: dict[str, Any] = dict(
        ee_channel="ee_pose", pose_prefix="pose.", relative_transform="all",
        rotation_encoding="6d", rotation_axes=PLANAR_ROTATION_AXES,
        axes_by_label=dict(PLANAR_AXES_BY_LABEL), segmentation=SegmentationConfig(min_size=5),
        n_phases=dict(FORKLIFT_PHASES), phase_overlap=4, threads=1)
    if small:
        base = TrainingConfig.small(seed=seed)
        common.update(diffusion={**base.diffusion, **robust},
                      termination={**base.termination, **robust})
        common.update(overrides)
        return TrainingConfig.small(seed=seed, **common)
    base_config: dict[str, Any] = dict(
        seed=seed,
        diffusion=dict(hidden_dim=128, n_blocks=3, step_embedding_dim=64,
                       training_steps=2000, batch_size=256, learning_rate=1e-3, **robust),
        termination=dict(window=16, hidden_dim=32, layers=1, heads=2, delta=6,
                         training_steps=400, batch_size=128, learning_rate=2e-3, **robust))
    base_config.update(common)
    base_config.update(overrides)
    return TrainingConfig(**base_config)
