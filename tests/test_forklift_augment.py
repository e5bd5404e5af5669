"""Augmentation: projections onto other entities are executed, recorded and relabelled."""

from __future__ import annotations

import numpy as np
import pytest
from bop_forklift_adapt.augment import augment_demonstrations, standing_pallets
from bop_forklift_adapt.platform import ForkliftPlatform
from platforms.forklift_replay import record_plan_episode

from bop_core.data.demonstration import validate_demonstration
from bop_core.errors import BopError, PlatformError


@pytest.fixture(scope="module")
def episode():
    """pallet_a at its site, pallet_b in zone_2; pallet_a goes to zone_1, the forklift
    starts in front of the empty site of pallet_b (``forklift_replay.PLAN``)."""
    return {d.id: d for d in record_plan_episode()}


@pytest.fixture(scope="module")
def platform():
    return ForkliftPlatform(perception_enabled=False)


def check_like_source(new, source):
    validate_demonstration(new)
    assert set(new.observations) == set(source.observations)
    assert new.metadata["entity_labels"] == source.metadata["entity_labels"]
    assert new.metadata["action_names"] == source.metadata["action_names"]
    assert new.metadata["augmented_from"] == source.id
    for channel in ("ee_pose", "pose.pallet_b", "pose.zone_2"):
        rows = new.observations[channel]
        assert rows.shape == (len(new.actions), 7)
        np.testing.assert_allclose(np.linalg.norm(rows[:, 3:], axis=1), 1.0, atol=1e-9)


def test_load_is_projected_onto_the_other_pallet_and_its_place(episode, platform):
    load = episode["load_pallet_e000"]
    assert load.metadata["entities"] == ["pallet_a", "site_pallet_a"]
    for source, target in (("pallet_a", "pallet_b"), ("site_pallet_a", "zone_2")):
        new = platform.project(load, source, target)
        check_like_source(new, load)
        assert new.metadata["entities"] == ["pallet_b", "zone_2"]
        assert new.metadata["entity_substitution"] == {"pallet_a": "pallet_b",
                                                       "site_pallet_a": "zone_2"}
        assert new.metadata["outcome"]["strong"], new.metadata["outcome"]["reasons"]
        assert "(loaded_pallet pallet_b)" in new.end.ground_truth["state"]
        assert "(at pallet_a site_pallet_a)" in new.end.ground_truth["state"]
        # a new trajectory at the other pallet, not a copy
        tip = new.observations["ee_pose"][-1, :2]
        assert np.linalg.norm(tip - load.observations["ee_pose"][-1, :2]) > 5.0


def test_unload_is_projected_onto_free_places_only(episode, platform):
    unload = episode["unload_pallet_e000"]
    assert unload.metadata["entities"] == ["pallet_a", "zone_1"]
    new = platform.project(unload, "zone_1", "site_pallet_b")
    check_like_source(new, unload)
    assert new.metadata["entities"] == ["pallet_a", "site_pallet_b"]
    assert new.metadata["outcome"]["strong"], new.metadata["outcome"]["reasons"]
    assert "(at pallet_a site_pallet_b)" in new.end.ground_truth["state"]
    with pytest.raises(PlatformError, match="already stands"):
        platform.project(unload, "zone_1", "zone_2")  # pallet_b stands there
    with pytest.raises(PlatformError, match="places only"):
        platform.project(unload, "pallet_a", "pallet_b")


def test_navigation_is_projected_at_its_target_and_at_its_source(episode, platform):
    nav = episode["navigate_e000a"]
    assert nav.metadata["entities"] == ["site_pallet_a", "site_pallet_b"]
    to_zone = platform.project(nav, "site_pallet_a", "zone_2")
    check_like_source(to_zone, nav)
    assert to_zone.metadata["entities"] == ["zone_2", "site_pallet_b"]
    assert "(forklift_at zone_2)" in to_zone.end.ground_truth["state"]
    # it starts where the source started, at a place (a re-based start would be at none)
    assert "(forklift_at site_pallet_b)" in to_zone.start.ground_truth["state"]
    from_zone = platform.project(nav, "site_pallet_b", "zone_1")
    assert from_zone.metadata["entities"] == ["site_pallet_a", "zone_1"]
    assert "(forklift_at zone_1)" in from_zone.start.ground_truth["state"]
    assert "(forklift_at site_pallet_a)" in from_zone.end.ground_truth["state"]
    assert from_zone.id != to_zone.id


def test_impossible_projections_are_refused(episode, platform):
    load = episode["load_pallet_e000"]
    assert standing_pallets(load) == {"site_pallet_a": "pallet_a", "zone_2": "pallet_b"}
    with pytest.raises(PlatformError, match="no pallet stands"):
        platform.project(load, "site_pallet_a", "zone_1")
    with pytest.raises(PlatformError, match="cannot project pallet"):
        platform.project(load, "pallet_a", "zone_1")
    with pytest.raises(PlatformError, match="none of them"):
        platform.project(load, "zone_2", "zone_1")
    loaded_nav = episode["navigate_e000b"]
    with pytest.raises(BopError, match="cannot start at 'zone_2'"):
        platform.project(loaded_nav, "site_pallet_a", "zone_2")


def test_augment_demonstrations_tries_every_entity_of_the_kind(episode):
    load = episode["load_pallet_e000"]
    kept, dropped = augment_demonstrations([load])
    assert dropped == []
    assert [d.id for d in kept] == ["load_pallet_e000+pallet_b"]


def test_a_loaded_navigation_is_also_projected_onto_a_place_where_a_pallet_stands(episode):
    """The graph must show a loaded forklift in front of a waiting pallet, or nothing tells
    the ASP that the forks hold one pallet at a time (the long-horizon plan would load
    pallet_b on top of pallet_a)."""
    loaded_nav = episode["navigate_e000b"]
    assert loaded_nav.metadata["carried"] == ["pallet_a"]
    kept, dropped = augment_demonstrations([loaded_nav])
    by_place = {d.metadata["entities"][0]: d for d in kept}
    assert "zone_2" in by_place, dropped  # pallet_b stands in zone_2
    end = by_place["zone_2"].end.ground_truth["state"]
    assert {"(forklift_at zone_2)", "(loaded_pallet pallet_a)", "(at pallet_b zone_2)"} <= set(end)
    waiting = by_place["zone_2"].observations["pose.pallet_b"]
    np.testing.assert_allclose(waiting[-1, :3], waiting[0, :3], atol=1e-3)  # not pushed
