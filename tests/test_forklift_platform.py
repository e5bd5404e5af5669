"""ForkliftPlatform: protocol, registration, perception through the iSAM2 map, true state."""

from __future__ import annotations

import numpy as np
import pytest
from bop_forklift_adapt.platform import ForkliftPlatform, MappedPalletPerception, symbolic_state
from bop_forklift_adapt.sim.simulator import ForkliftSimulator

from bop_core.errors import PerceptionError, PlatformError
from bop_core.plugins import list_backends, load_backend
from bop_core.protocols import Platform, missing_members


def test_platform_satisfies_the_protocol_and_is_registered():
    platform = ForkliftPlatform()
    assert missing_members(platform, Platform) == []
    names = {(b.kind, b.name) for b in list_backends()}
    assert ("platform", "forklift-adapt") in names
    assert ("perception", "forklift-adapt-pallet-map") in names
    loaded = load_backend("platform", "forklift-adapt")
    assert loaded.name == "forklift-adapt"


def test_methods_before_reset_and_after_stop_raise():
    platform = ForkliftPlatform()
    with pytest.raises(PlatformError, match="reset"):
        platform.observe()
    with pytest.raises(PerceptionError):
        MappedPalletPerception(ForkliftSimulator()).observe()
    platform.reset(seed=0)
    platform.stop()
    platform.stop()
    with pytest.raises(PlatformError, match="stop"):
        platform.apply(np.zeros(5))


def test_perception_maps_the_pallet_ahead_in_the_vehicle_frame():
    platform = ForkliftPlatform(start=(4.0, 3.0, 0.0))
    platform.reset(seed=3)
    for _ in range(15):
        platform.apply(np.array([0.05, 0.0, 0.0, 0.0, 0.0]))
    estimates = platform.perception.observe()
    assert len(estimates) == 1  # pallet_a straight ahead; pallet_b is outside the view
    truth = platform.simulator.truth()
    vehicle = truth.vehicle
    pallet = truth.pallets["pallet_a"].pose
    expected = np.array([pallet.position[0] - vehicle.x, pallet.position[1] - vehicle.y])
    rotation = np.array([[np.cos(vehicle.theta), np.sin(vehicle.theta)],
                         [-np.sin(vehicle.theta), np.cos(vehicle.theta)]])
    got = estimates[0].pose.translation[:2]
    assert np.linalg.norm(got - rotation @ expected) < 0.15
    assert estimates[0].frame == "base_link"
    obs = platform.observe()
    assert obs["image"].dtype == np.uint8 and obs["forks"].shape == (3,)
    assert np.linalg.norm(obs["vehicle_estimate"][:2] - [vehicle.x, vehicle.y]) < 0.1


def test_symbolic_state_follows_the_pallets():
    sim = ForkliftSimulator()
    sim.reset(seed=0, start=(0.0, 0.0, 0.0))
    assert symbolic_state(sim) == ("(at pallet_a site_pallet_a)", "(at pallet_b site_pallet_b)")
    body = sim.pallet("pallet_a")
    body.pose[:2, 3] = [18.0, 6.0]  # onto zone_1
    sim.pallet("pallet_b").pose[:2, 3] = [14.0, 0.0]  # nowhere
    state = symbolic_state(sim)
    assert "(at pallet_a zone_1)" in state and "(misplaced pallet_b)" in state
    assert not any(a.startswith("(forklift_at") for a in state)
