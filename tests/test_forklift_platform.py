"""ForkliftPlatform: protocol, registration, perception through the iSAM2 map, true state,
and what the executor needs (ee_pose, world-frame pallets and places, limits, relations)."""

from __future__ import annotations

import numpy as np
import pytest
from bop_forklift_adapt.platform import (
    ForkliftExecutionPlatform,
    ForkliftPlatform,
    MappedPalletPerception,
    symbolic_state,
)
from bop_forklift_adapt.sim.simulator import ForkliftSimulator

from bop_core.errors import PerceptionError, PlatformError
from bop_core.grounding import ground_entities
from bop_core.planning.model import Atom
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


def test_ee_pose_is_the_estimated_fork_tip_or_the_truth_without_perception():
    for perception in (True, False):
        platform = ForkliftPlatform(start=(4.0, 3.0, 0.0), perception_enabled=perception)
        platform.reset(seed=3)
        for _ in range(10):
            platform.apply(np.array([0.05, 0.0, 0.0, 0.02, 0.0]))
        ee = platform.observe()["ee_pose"]
        truth = platform.simulator.fork_tip_matrix()
        assert ee.shape == (7,) and np.linalg.norm(ee[3:]) == pytest.approx(1.0)
        error = np.linalg.norm(ee[:3] - truth[:3, 3])
        if perception:
            assert 0.0 < error < 0.1, "the iSAM2 estimate, close to the truth"
        else:
            assert error < 1e-9
        low, high = platform.action_limits()
        assert low.shape == high.shape == (5,) and (low < 0).all() and (high > 0).all()


def test_evaluate_state_gives_the_true_atoms():
    platform = ForkliftPlatform(start=(6.0, 3.0, 0.0), perception_enabled=False)
    platform.reset(seed=0)
    state = platform.evaluate_state()
    assert isinstance(state, frozenset) and all(isinstance(a, Atom) for a in state)
    assert state == {Atom("forklift_at", ("site_pallet_a",)),
                     Atom("at", ("pallet_a", "site_pallet_a")),
                     Atom("at", ("pallet_b", "site_pallet_b"))}
    assert {str(a) for a in state} == set(symbolic_state(platform.simulator))


def test_execution_perception_reports_pallets_and_places_in_the_world():
    platform = ForkliftExecutionPlatform(start=(6.0, 3.0, 0.0))
    assert missing_members(platform, Platform) == []
    platform.reset(seed=4)
    platform.settle(4)
    estimates = platform.perception.observe()
    assert {e.frame for e in estimates} == {"world"}
    places = {e.track_id: e for e in estimates if e.label == "place"}
    assert set(places) == {"site_pallet_a", "site_pallet_b", "zone_1", "zone_2",
                           "truck_slot0", "truck_slot1"}
    assert places["truck_slot0"].pose.position[2] == pytest.approx(1.7)
    pallets = [e for e in estimates if e.label == "pallet"]
    assert len(pallets) == 1, "only pallet_a is in view of the camera"
    truth = platform.simulator.truth().pallets["pallet_a"].pose
    assert np.linalg.norm(pallets[0].pose.translation - truth.translation) < 0.1
    assert pallets[0].track_id.startswith("pallet_")  # the mapper's landmark id
    # perception off: the truth, every pallet
    blind = ForkliftExecutionPlatform(start=(6.0, 3.0, 0.0), perception_enabled=False)
    blind.reset(seed=4)
    assert len([e for e in blind.perception.observe() if e.label == "pallet"]) == 2
    platform.stop()
    assert platform.stopped and platform.stop_calls == 1


def test_relations_ground_the_pallet_and_the_place_the_forklift_is_at():
    platform = ForkliftExecutionPlatform(start=(6.0, 3.0, 0.0), perception_enabled=False)
    platform.reset(seed=0)
    relations = platform.relation_evaluators()
    poses = {e.track_id: e.pose for e in platform.perception.observe()}
    assert relations["at"](poses["pallet_a"], poses["site_pallet_a"]) == 1.0
    assert relations["at"](poses["pallet_a"], poses["zone_1"]) == 0.0
    assert relations["forklift_at"](poses["site_pallet_a"]) == 1.0
    assert relations["forklift_at"](poses["site_pallet_b"]) == 0.0
    assert relations["loaded_pallet"](poses["pallet_a"]) == 0.0
    state = platform.evaluate_state()
    grounding = ground_entities(platform.perception.observe(),
                                {"pallet_a": "pallet", "site_pallet_a": "place"}, state,
                                relations, allow_extra_detections=True)
    assert grounding.mapping == {"pallet_a": "pallet_a", "site_pallet_a": "site_pallet_a"}
    assert not grounding.ambiguous


def test_yard_perception_keeps_a_moved_pallet_under_its_id_and_drops_its_old_landmark():
    from bop_forklift_adapt.control.classical import ClassicalLoadUnloadController

    platform = ForkliftExecutionPlatform(start=(6.0, 3.0, 0.0))
    platform.reset(seed=4)
    platform.settle(4)
    seen: list[dict[str, np.ndarray]] = []

    def sense(_reference, _phase) -> None:
        platform.pallet_perception.update()
        seen.append({e.track_id: e.pose.translation for e in platform.perception.pallets()})

    controller = ClassicalLoadUnloadController(platform.simulator, record=sense)
    assert controller.load("pallet_a").outcome.strong
    loaded = len(seen)
    assert controller.unload("pallet_a", "zone_1").outcome.strong
    truth = platform.simulator.truth().pallets["pallet_a"].pose.translation
    for frame in seen[loaded:]:  # carried, set down, backed away from: always pallet_a
        assert "pallet_a" in frame
    assert np.linalg.norm(seen[-1]["pallet_a"][:2] - truth[:2]) < 0.15
    # no phantom pallet where pallet_a stood before it was picked up
    for frame in seen[loaded:]:
        assert not [t for t in frame if t not in ("pallet_a", "pallet_b")], frame.keys()
    platform.reset(seed=4)
    assert platform.perception._released == {} and platform.perception._picked_landmarks == {}
