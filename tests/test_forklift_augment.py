"""Augmentation: projected load/unload/navigate executed and recorded onto other entities."""

from __future__ import annotations

import numpy as np
from bop_forklift_adapt.augment import augment_demonstrations
from bop_forklift_adapt.demonstrations import (
    OperatorVariability,
    jittered_scene,
    random_start,
    record_episode,
)
from bop_forklift_adapt.sim.simulator import ForkliftSimulator
from bop_forklift_adapt.world import default_scene


def test_each_skill_is_projected_onto_the_other_entity_and_succeeds():
    rng = np.random.default_rng(0)
    v = OperatorVariability()
    sim = ForkliftSimulator(jittered_scene(default_scene(), rng, v))
    sim.reset(seed=int(rng.integers(2**31)), start=random_start(rng, v))
    demos = record_episode(sim, rng, 0, "pallet_a", "zone_1", v)
    kept, dropped = augment_demonstrations(demos)
    assert dropped == []
    by_id = {d.id: d for d in kept}
    load = by_id["load_pallet_e000+pallet_b"]
    assert "(loaded_pallet pallet_b)" in load.end.ground_truth["state"]
    assert load.metadata["outcome"]["strong"] and load.metadata["augmented_from"] == \
        "load_pallet_e000"
    unload = by_id["unload_pallet_e000+zone_2"]
    assert "(at pallet_a zone_2)" in unload.end.ground_truth["state"]
    nav = by_id["navigate_e000a+site_pallet_b"]
    assert "(forklift_at site_pallet_b)" in nav.end.ground_truth["state"]
    # the projection is a different trajectory, not a copy of the source
    assert not np.allclose(nav.observations["fork_tip"][-1], demos[0].observations["fork_tip"][-1])
