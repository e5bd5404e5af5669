"""Grounding rho (paper 4.1.2): relational matching of detections to symbolic entities."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bop_core.geometry import Pose, PoseEstimate
from bop_core.grounding import Detection, GroundingError, ground_entities
from bop_core.planning.model import Atom


def position(pose) -> np.ndarray:
    return pose.translation if isinstance(pose, Pose) else np.asarray(pose, float)


def at(obj, place) -> bool:
    """Pallet stands at a zone: horizontal distance below 1 m."""
    return bool(np.linalg.norm(position(obj)[:2] - position(place)[:2]) < 1.0)


def holding(forklift, obj) -> bool:
    """Pallet is on the forks: within 0.5 m of the point 1.2 m ahead of the forklift."""
    forks = forklift.transform_points([1.2, 0.0, 0.0])
    return bool(np.linalg.norm(forks - position(obj)) < 0.5)


ZONES = {"zone_a": Pose(position=(0.0, 0.0, 0.0)), "zone_b": Pose(position=(10.0, 0.0, 0.0))}
STATE = frozenset({Atom("at", ("pallet1", "zone_b")), Atom("at", ("pallet2", "zone_a"))})
PALLETS = {"pallet1": "pallet", "pallet2": "pallet"}


def test_mirrored_identical_pallets_are_told_apart_by_their_relations():
    # trk_0 stands at zone_a, trk_1 at zone_b; labels are identical, so only the state's
    # at(...) atoms decide, and they say pallet2 is the one at zone_a
    detections = {"trk_0": ("pallet", Pose(position=(0.2, -0.1, 0.0))),
                  "trk_1": ("pallet", Pose(position=(9.8, 0.3, 0.0)))}
    grounding = ground_entities(detections, PALLETS, STATE, {"at": at}, anchors=ZONES)
    assert grounding.mapping == {"trk_0": "pallet2", "trk_1": "pallet1"}
    assert grounding.score == 1.0 and not grounding.ambiguous
    assert grounding.track_of("pallet1") == "trk_1"
    assert grounding.entity_of("trk_0") == "pallet2"
    # swapping the state swaps rho
    swapped = frozenset({Atom("at", ("pallet1", "zone_a")), Atom("at", ("pallet2", "zone_b"))})
    assert ground_entities(detections, PALLETS, swapped, {"at": at}, anchors=ZONES
                           ).mapping == {"trk_0": "pallet1", "trk_1": "pallet2"}


def test_relation_to_the_forklift_decides():
    forklift = Pose.from_rotation(Rotation.from_euler("z", np.pi / 2), (5.0, 5.0, 0.0))
    state = frozenset({Atom("holding", ("forklift", "pallet2")),
                       Atom("at", ("pallet1", "zone_a"))})
    detections = {"a": ("pallet", Pose(position=(5.0, 6.2, 0.1))),  # on the forks (+y ahead)
                  "b": ("pallet", Pose(position=(0.1, 0.0, 0.0)))}
    grounding = ground_entities(detections, PALLETS, state, {"at": at, "holding": holding},
                                anchors={**ZONES, "forklift": forklift})
    assert grounding.mapping == {"a": "pallet2", "b": "pallet1"}
    assert grounding.score == 1.0


def test_symmetric_scene_is_reported_ambiguous():
    # both pallets at the same zone: nothing in the state distinguishes them
    state = frozenset({Atom("at", ("pallet1", "zone_a")), Atom("at", ("pallet2", "zone_a"))})
    detections = {"t1": ("pallet", Pose(position=(0.3, 0.0, 0.0))),
                  "t2": ("pallet", Pose(position=(-0.3, 0.0, 0.0)))}
    grounding = ground_entities(detections, PALLETS, state, {"at": at}, anchors=ZONES)
    assert grounding.ambiguous
    assert grounding.score == 1.0
    swapped = {t: ("pallet1" if e == "pallet2" else "pallet2")
               for t, e in grounding.mapping.items()}
    assert grounding.alternatives == [swapped]


def test_paper_cube_example():
    # on(cube1, cube2) and left-of(cube3, cube1): blue is on red, green is left of blue
    detections = {"blue_cube_0": ("blue_cube", np.array([0.0, 0.0, 0.05])),
                  "red_cube_0": ("red_cube", np.array([0.0, 0.0, 0.0])),
                  "green_cube_0": ("green_cube", np.array([-0.2, 0.0, 0.0]))}

    def on(a, b):
        a, b = np.asarray(a), np.asarray(b)
        return bool(np.linalg.norm(a[:2] - b[:2]) < 0.02 and 0.03 < a[2] - b[2] < 0.07)

    def left_of(a, b):
        return bool(np.asarray(a)[0] < np.asarray(b)[0] - 0.05)

    state = frozenset({Atom("on", ("cube1", "cube2")), Atom("left-of", ("cube3", "cube1"))})
    entities = {"cube1": None, "cube2": None, "cube3": None}
    grounding = ground_entities(detections, entities, state, {"on": on, "left-of": left_of})
    assert grounding.mapping == {"blue_cube_0": "cube1", "red_cube_0": "cube2",
                                 "green_cube_0": "cube3"}
    assert not grounding.ambiguous
    # every other bijection explains the state worse
    assert grounding.evaluated_atoms == 2 * 6


def test_result_is_the_exhaustive_optimum_under_noisy_soft_relations():
    rng = np.random.default_rng(3)
    zones = {f"z{k}": Pose(position=(4.0 * k, 0.0, 0.0)) for k in range(4)}
    entities = {f"p{k}": "pallet" for k in range(4)}
    state = frozenset({Atom("at", ("p0", "z2")), Atom("at", ("p1", "z0")),
                       Atom("at", ("p2", "z3")), Atom("at", ("p3", "z1"))})

    def soft_at(obj, place):
        return float(np.exp(-np.linalg.norm(position(obj) - position(place)) ** 2 / 4.0))

    detections = {f"t{k}": ("pallet", Pose(position=(4.0 * k + rng.normal(0, 1.2),
                                                      rng.normal(0, 1.2), 0.0)))
                  for k in range(4)}
    grounding = ground_entities(detections, entities, state, {"at": soft_at}, anchors=zones)

    def score(mapping):  # entity -> track, computed independently of the implementation
        total = 0.0
        for e, z in itertools.product(entities, zones):
            v = soft_at(detections[mapping[e]][1], zones[z])
            total += v if Atom("at", (e, z)) in state else 1.0 - v
        return total / 16

    best = max((dict(zip(entities, perm, strict=True)) for perm in
                itertools.permutations(detections)), key=score)
    assert grounding.inverse == best
    assert grounding.score == pytest.approx(score(best))


def test_appearance_similarity_breaks_relational_ties():
    state = frozenset({Atom("at", ("pallet1", "zone_a")), Atom("at", ("pallet2", "zone_a"))})
    detections = {"t1": Detection(label="pallet", pose=Pose(position=(0.3, 0.0, 0.0))),
                  "t2": Detection(label="pallet", pose=Pose(position=(-0.3, 0.0, 0.0)))}
    prior = {("t1", "pallet2"): 0.9, ("t2", "pallet1"): 0.9}

    def similarity(detection, entity):
        track = "t1" if detection.pose.position[0] > 0 else "t2"
        return prior.get((track, entity), 0.2)

    grounding = ground_entities(detections, PALLETS, state, {"at": at}, anchors=ZONES,
                                appearance_similarity=similarity)
    assert grounding.mapping == {"t1": "pallet2", "t2": "pallet1"}
    assert not grounding.ambiguous


def test_labels_constrain_the_assignment_and_pose_estimates_are_accepted():
    estimates = [PoseEstimate(pose=Pose(position=(0.0, 0.0, 0.0)), frame="map", track_id="7",
                              label="cup", timestamp=0.0),
                 PoseEstimate(pose=Pose(position=(1.0, 0.0, 0.0)), frame="map", track_id="9",
                              label="plate", timestamp=0.0)]
    grounding = ground_entities(estimates, {"plate1": "plate", "cup1": "cup"}, frozenset(), {})
    assert grounding.mapping == {"7": "cup1", "9": "plate1"}
    assert grounding.evaluated_atoms == 0 and grounding.score == 1.0


def test_clutter_is_left_unmatched_when_allowed():
    detections = {"trk_0": ("pallet", Pose(position=(0.2, 0.0, 0.0))),
                  "trk_1": ("pallet", Pose(position=(10.1, 0.0, 0.0))),
                  "trk_2": ("pallet", Pose(position=(50.0, 50.0, 0.0)))}
    with pytest.raises(GroundingError, match="3 detections but 2 entities"):
        ground_entities(detections, PALLETS, STATE, {"at": at}, anchors=ZONES)
    grounding = ground_entities(detections, PALLETS, STATE, {"at": at}, anchors=ZONES,
                                allow_extra_detections=True)
    assert grounding.mapping == {"trk_0": "pallet2", "trk_1": "pallet1"}
    assert grounding.unmatched_tracks == ["trk_2"]


def test_impossible_groundings_raise_clear_errors():
    detections = {"a": ("pallet", Pose()), "b": ("pallet", Pose()), "c": ("box", Pose())}
    entities = {"p1": "pallet", "p2": "pallet", "p3": "pallet"}
    with pytest.raises(GroundingError, match="no label-consistent.*'pallet': 3.*'pallet': 2"):
        ground_entities(detections, entities, frozenset(), {})
    with pytest.raises(GroundingError, match="1 detections but 2 entities"):
        ground_entities({"a": ("pallet", Pose())}, PALLETS, frozenset(), {})
    with pytest.raises(GroundingError, match="both anchors and entities"):
        ground_entities(detections, {"zone_a": None}, frozenset(), {}, anchors=ZONES,
                        allow_extra_detections=True)
    with pytest.raises(GroundingError, match="evaluator of 'at'.*nan"):
        ground_entities({"a": ("pallet", Pose()), "b": ("pallet", Pose())}, PALLETS, STATE,
                        {"at": lambda o, p: float("nan")}, anchors=ZONES)
    with pytest.raises(GroundingError, match="must be a Detection"):
        ground_entities({"a": 3}, {"p1": None}, frozenset(), {})


def test_unevaluated_predicates_are_reported():
    detections = {"trk_0": ("pallet", Pose(position=(0.2, 0.0, 0.0))),
                  "trk_1": ("pallet", Pose(position=(10.1, 0.0, 0.0)))}
    state = STATE | {Atom("free", ("forklift",)), Atom("at", ("pallet9", "zone_c"))}
    grounding = ground_entities(detections, PALLETS, state, {"at": at}, anchors=ZONES)
    assert grounding.unevaluated_predicates == ["at", "free"]
    assert grounding.mapping == {"trk_0": "pallet2", "trk_1": "pallet1"}


def test_search_is_bounded():
    detections = {f"t{k}": ("pallet", Pose(position=(float(k), 0.0, 0.0))) for k in range(5)}
    entities = {f"p{k}": "pallet" for k in range(5)}
    with pytest.raises(GroundingError, match="exceeded 50 nodes"):
        ground_entities(detections, entities, frozenset(), {}, max_search_nodes=50)
    # a full state with distinguishing relations prunes the same search to far fewer nodes
    zones = {f"z{k}": Pose(position=(float(k), 0.0, 0.0)) for k in range(5)}
    state = frozenset(Atom("at", (f"p{k}", f"z{(k + 2) % 5}")) for k in range(5))
    grounding = ground_entities(detections, entities, state, {"at": at}, anchors=zones,
                                max_search_nodes=100)
    assert grounding.inverse == {f"p{k}": f"t{(k + 2) % 5}" for k in range(5)}


def test_oracle_observes_the_track_that_rho_grounds():
    from bop_core.oracle import build_layout, build_observation
    from bop_core.planning.model import Action

    detections = {"trk_0": ("pallet", Pose(position=(0.2, -0.1, 0.0))),
                  "trk_1": ("pallet", Pose(position=(9.8, 0.3, 0.0)))}
    grounding = ground_entities(detections, PALLETS, STATE, {"at": at}, anchors=ZONES)
    pick = Action(name="pick", parameters=("?p",), preconditions=(Atom("clear", ("?p",)),),
                  add_effects=(Atom("held", ("?p",)),))
    layout = build_layout(pick, action_size=3)
    poses = {track: pose for track, (_, pose) in detections.items()}
    obs = build_observation(layout, poses, Pose(position=(1.0, 0.0, 0.0)), {"?p": "pallet1"},
                            grounding=grounding)
    np.testing.assert_allclose(obs[:3], [8.8, 0.3, 0.0], atol=1e-12)  # pallet1 is trk_1


def test_pinned_entities_keep_their_own_tracks():
    # two empty places share a label and no atom tells them apart: the map names them
    detections = {"zone_a": ("place", Pose(position=(0.0, 0.0, 0.0))),
                  "zone_b": ("place", Pose(position=(9.0, 0.0, 0.0)))}
    entities = {"zone_a": "place", "zone_b": "place"}
    free = ground_entities(detections, entities, frozenset(), {})
    assert free.ambiguous
    pinned = ground_entities(detections, entities, frozenset(), {},
                             pinned={"zone_a": "zone_a", "zone_b": "zone_b"})
    assert pinned.mapping == {"zone_a": "zone_a", "zone_b": "zone_b"}
    assert not pinned.ambiguous
    with pytest.raises(GroundingError, match="pinned tracks"):
        ground_entities(detections, entities, frozenset(), {}, pinned={"zone_a": "nope"})
