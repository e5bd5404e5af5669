"""The oracle (paper eqs. 21-22, section 5.2.3): entities, observations, action dims."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from bop_core.errors import InputFormatError
from bop_core.geometry import Pose
from bop_core.oracle import (
    ObservationLayout,
    OracleError,
    active_action_dimensions,
    build_layout,
    build_observation,
    build_observation_sequence,
    expand_action,
    operator_entities,
    reduce_action,
    residual_layout,
)
from bop_core.planning.model import Action, Atom

# load_pallet(?f ?p ?l): forklift ?f at ?l picks pallet ?p there; ?o is only constrained
LOAD = Action(
    name="load_pallet",
    parameters=("?o", "?f", "?p", "?l"),
    preconditions=(Atom("at", ("?p", "?l")), Atom("free", ("?f",))),
    add_effects=(Atom("holding", ("?f", "?p")),),
    del_effects=(Atom("at", ("?p", "?l")), Atom("free", ("?f",))),
    inequalities=(("?o", "?p"),),
)
PICK = Action(name="pick", parameters=("?x",), preconditions=(Atom("clear", ("?x",)),),
              add_effects=(Atom("held", ("?x",)),), del_effects=(Atom("clear", ("?x",)),))


def pose(position, euler=(0.0, 0.0, 0.0)):
    return Pose.from_rotation(Rotation.from_euler("xyz", euler), position)


def six_d_to_matrix(v):
    """Rotation from its first two columns (the 6d encoding), by Gram-Schmidt."""
    a, b = np.asarray(v[:3]), np.asarray(v[3:6])
    x = a / np.linalg.norm(a)
    y = b - x * (x @ b)
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


def test_operator_entities_are_those_in_preconditions_and_effects():
    assert operator_entities(LOAD) == ("?f", "?p", "?l")  # ?o only in an inequality
    with_constant = Action(name="dock", parameters=("?v",),
                           preconditions=(Atom("near", ("?v", "dock1")),),
                           add_effects=(Atom("docked", ("?v",)),))
    assert operator_entities(with_constant) == ("?v", "dock1")
    assert operator_entities(Action(name="noop")) == ()


def test_binary_layout_holds_one_offset_per_entity():
    layout = build_layout(LOAD, action_size=3)
    assert not layout.unary
    assert layout.observation_size == 9
    assert layout.dimension_names()[:3] == ["?f.offset.x", "?f.offset.y", "?f.offset.z"]
    assert layout.active_action_dims == (0, 1, 2)


def test_relative_transform_for_all_entities_sees_the_heading_error():
    layout = build_layout(LOAD, action_size=3, relative_transform="all",
                          rotation_encoding="rotvec")
    assert layout.observation_size == 3 * (3 + 3 + 3)
    binding = {"?f": "forklift", "?p": "pallet2", "?l": "zone_a"}
    poses = {name: pose((float(k), 1.0, 0.0)) for k, name in enumerate(binding.values())}
    straight = build_observation(layout, poses, pose((0.0, 0.0, 0.0)), binding)
    turned = build_observation(layout, poses, pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.3)),
                               binding)
    names = layout.dimension_names()
    yaw = [i for i, n in enumerate(names) if n.startswith("?p.relative_rotation")][-1]
    assert straight[yaw] == pytest.approx(0.0, abs=1e-9)
    assert turned[yaw] == pytest.approx(-0.3, abs=1e-6)  # the entity seen from the turned ee
    with pytest.raises(OracleError, match="relative_transform"):
        build_layout(LOAD, action_size=3, relative_transform="some")


def test_observation_is_entity_minus_end_effector():
    layout = build_layout(LOAD, action_size=3)
    poses = {"forklift": np.array([1.0, 2.0, 0.0]), "pallet2": np.array([5.0, -1.0, 0.2]),
             "zone_a": np.array([9.0, 9.0, 0.0]), "pallet1": np.array([7.0, 7.0, 7.0])}
    ee = np.array([1.5, 2.0, 0.4])
    binding = {"?o": "pallet1", "?f": "forklift", "?p": "pallet2", "?l": "zone_a"}
    obs = build_observation(layout, poses, ee, binding)
    expected = np.concatenate([poses[n] - ee for n in ("forklift", "pallet2", "zone_a")])
    np.testing.assert_allclose(obs, expected)


angle = st.floats(-3.0, 3.0, allow_nan=False)
coord = st.floats(-10.0, 10.0, allow_nan=False)
pose_strategy = st.builds(lambda p, e: pose(p, e), st.tuples(coord, coord, coord),
                          st.tuples(angle, angle, angle))


@settings(max_examples=40, deadline=None)
@given(pose_strategy, pose_strategy, st.tuples(coord, coord, coord), angle,
       st.sampled_from(["6d", "quaternion", "rotvec"]))
def test_unary_observation_is_the_relative_transform_and_is_ego_centric(
        ee, obj, shift, yaw, encoding):
    layout = build_layout(PICK, action_size=6, rotation_encoding=encoding)
    assert layout.unary
    obs = build_observation(layout, {"cup": obj}, ee, {"?x": "cup"})
    names = layout.dimension_names()
    translation = obs[[names.index(f"?x.relative_translation.{a}") for a in "xyz"]]
    rotation_part = obs[layout.fields[2].slice]
    if encoding == "6d":
        relative_rotation = six_d_to_matrix(rotation_part)
    elif encoding == "quaternion":
        assert rotation_part[3] >= 0
        relative_rotation = Rotation.from_quat(rotation_part).as_matrix()
    else:
        relative_rotation = Rotation.from_rotvec(rotation_part).as_matrix()
    relative = np.eye(4)
    relative[:3, :3], relative[:3, 3] = relative_rotation, translation
    # composing the end-effector pose with the relative transform gives the object back
    np.testing.assert_allclose(ee.as_matrix() @ relative, obj.as_matrix(), atol=1e-8)
    # moving and turning the whole scene leaves the relative transform unchanged and the
    # world-axis offset unchanged under pure translation (translation invariance)
    moved = pose(shift, (0.0, 0.0, yaw))
    obs_moved = build_observation(layout, {"cup": moved @ obj}, moved @ ee, {"?x": "cup"})
    np.testing.assert_allclose(obs_moved[3:], obs[3:], atol=1e-8)
    shifted = pose(shift)
    obs_shifted = build_observation(layout, {"cup": shifted @ obj}, shifted @ ee, {"?x": "cup"})
    np.testing.assert_allclose(obs_shifted, obs, atol=1e-8)


def test_grounding_resolves_entities_to_tracks():
    layout = build_layout(LOAD, action_size=2)
    tracks = {"trk_7": np.array([4.0, 0.0, 0.0]), "trk_2": np.array([0.0, 4.0, 0.0]),
              "trk_9": np.array([1.0, 1.0, 0.0]), "trk_4": np.array([2.0, 2.0, 2.0])}
    rho = {"trk_7": "pallet1", "trk_2": "pallet2", "trk_9": "forklift", "trk_4": "zone_a"}
    binding = {"?f": "forklift", "?p": "pallet2", "?l": "zone_a"}
    obs = build_observation(layout, tracks, np.zeros(3), binding, grounding=rho)
    np.testing.assert_allclose(obs, [1, 1, 0, 0, 4, 0, 2, 2, 2])
    with pytest.raises(OracleError, match="'pallet3'.*no track"):
        build_observation(layout, tracks, np.zeros(3), {**binding, "?p": "pallet3"},
                          grounding=rho)
    with pytest.raises(OracleError, match="same entity"):
        build_observation(layout, tracks, np.zeros(3), binding,
                          grounding={**rho, "trk_5": "pallet2"})


def test_clear_errors_on_missing_entities_and_mismatched_bindings():
    layout = build_layout(LOAD, action_size=2)
    poses = {"forklift": np.zeros(3), "pallet2": np.ones(3)}
    binding = {"?f": "forklift", "?p": "pallet2", "?l": "zone_a"}
    with pytest.raises(OracleError, match="no pose for 'zone_a'.*'\\?l'.*available"):
        build_observation(layout, poses, np.zeros(3), binding)
    with pytest.raises(OracleError, match="lacks parameter '\\?l'"):
        build_observation(layout, poses, np.zeros(3), {"?f": "forklift", "?p": "pallet2"})
    with pytest.raises(OracleError, match="another operator"):
        build_observation(layout, poses, np.zeros(3), {**binding, "?x": "cup"})
    unary = build_layout(PICK, action_size=3)
    with pytest.raises(OracleError, match="position only"):
        build_observation(unary, {"cup": np.ones(3)}, Pose(), {"?x": "cup"})
    with pytest.raises(OracleError, match="expects layout"):
        build_observation(layout, poses, np.zeros(3), binding,
                          expected_fingerprint=unary.fingerprint)


def test_observation_sequences_broadcast_static_entities():
    layout = build_layout(LOAD, action_size=2)
    ee = np.column_stack([np.linspace(0, 1, 5), np.zeros(5), np.zeros(5)])
    poses = {"f": ee + 0.1, "p": np.array([2.0, 0.0, 0.0]), "l": np.array([3.0, 0.0, 0.0])}
    obs = build_observation_sequence(layout, poses, ee, {"?f": "f", "?p": "p", "?l": "l"})
    assert obs.shape == (5, 9)
    np.testing.assert_allclose(obs[:, 3], 2.0 - ee[:, 0])
    np.testing.assert_allclose(obs[:, 0:3], 0.1)
    with pytest.raises(OracleError, match="time steps"):
        build_observation_sequence(layout, {**poses, "p": np.zeros((3, 3))}, ee,
                                   {"?f": "f", "?p": "p", "?l": "l"})


def test_unused_action_dims_are_dropped_and_held_at_zero():
    rng = np.random.default_rng(0)
    demos = []
    for _ in range(3):
        a = rng.normal(size=(20, 4))
        a[:, 2] = 0.0  # e.g. the fork tilt is never used by this operator
        demos.append(a)
    demos[1][5, 3] = 0.0
    assert active_action_dimensions(demos) == (0, 1, 3)
    layout = build_layout(LOAD, action_demonstrations=demos,
                          action_names=("x", "y", "tilt", "lift"))
    assert layout.action_size == 4 and layout.reduced_action_size == 3
    reduced = reduce_action(layout, demos[0])
    assert reduced.shape == (20, 3)
    full = expand_action(layout, reduced)
    np.testing.assert_array_equal(full, demos[0])
    single = expand_action(layout, np.array([1.0, 2.0, 3.0]))
    np.testing.assert_array_equal(single, [1.0, 2.0, 0.0, 3.0])
    with pytest.raises(OracleError, match="expected \\(..., 3\\)"):
        expand_action(layout, np.zeros(4))
    with pytest.raises(OracleError, match="expected \\(..., 4\\)"):
        reduce_action(layout, np.zeros((2, 3)))
    with pytest.raises(OracleError, match="every action dim is zero"):
        build_layout(LOAD, action_demonstrations=[np.zeros((5, 2))])
    with pytest.raises(OracleError, match="NaN"):
        active_action_dimensions([np.full((2, 2), np.nan)])


def test_layout_json_round_trip_and_integrity(tmp_path):
    layout = build_layout(PICK, action_size=6, action_names=("dx", "dy", "dz", "rx", "ry", "rz"))
    again = ObservationLayout.from_json(layout.to_json())
    assert again == layout and again.fingerprint == layout.fingerprint
    path = layout.save(tmp_path / "policy" / "layout.json")
    assert ObservationLayout.load(path) == layout
    assert [p.name for p in path.parent.iterdir()] == ["layout.json"]
    data = json.loads(path.read_text())
    data["fields"][0]["axes"] = ["x", "y"]
    data["fields"][0]["stop"] = 2
    path.write_text(json.dumps(data))
    with pytest.raises(InputFormatError, match="layout.json"):
        ObservationLayout.load(path)
    data = json.loads(layout.to_json())
    data["action_names"][0] = "forward"  # valid content, but not what was fingerprinted
    with pytest.raises(InputFormatError, match="fingerprint"):
        ObservationLayout.from_json(json.dumps(data), source="layout.json")
    with pytest.raises(InputFormatError, match="not JSON"):
        ObservationLayout.from_json("{", source="x.json")
    with pytest.raises(InputFormatError, match="cannot read"):
        ObservationLayout.load(tmp_path / "missing.json")


def test_fingerprint_depends_on_content_and_matches_the_policy_hash():
    from bop_core.skills.serialization import layout_fingerprint

    a = build_layout(PICK, action_size=6)
    assert a.fingerprint == build_layout(PICK, action_size=6).fingerprint
    assert a.fingerprint != build_layout(PICK, action_size=6, rotation_encoding="rotvec"
                                         ).fingerprint
    assert a.fingerprint != build_layout(PICK, action_size=5).fingerprint
    assert layout_fingerprint(a) == a.fingerprint


UNLOAD = Action(name="unload", parameters=("?p", "?l"),
                preconditions=(Atom("holding", ("?p",)),), add_effects=(Atom("at", ("?p", "?l")),),
                del_effects=(Atom("holding", ("?p",)),))
UNLOAD_TRUCK = Action(name="unload_pallet_on_truck", parameters=("?p", "?t"),
                      preconditions=(Atom("holding", ("?p",)),),
                      add_effects=(Atom("on_truck", ("?p", "?t")),),
                      del_effects=(Atom("holding", ("?p",)),))


def test_complementary_skill_keeps_only_the_residual_dims():
    # the base unload skill saw ground-level drop-off zones: their height never mattered
    base = build_layout(UNLOAD, action_size=3, offset_axes={"?l": ("x", "y")})
    new = build_layout(UNLOAD_TRUCK, action_size=3)
    residual = residual_layout(new, base)
    assert residual.dimension_names() == ["?t.offset.z"]
    assert residual.complementary_to == "unload" and residual.base_fingerprint == base.fingerprint
    obs = build_observation(residual, {"p": np.zeros(3), "truck": np.array([4.0, 1.0, 1.7])},
                            np.array([0.5, 0.0, 0.2]), {"?p": "p", "?t": "truck"})
    np.testing.assert_allclose(obs, [1.5])
    # an explicit (crossed) map changes what counts as covered
    crossed = residual_layout(new, base, parameter_map={"?p": "?l", "?t": "?p"})
    assert crossed.dimension_names() == ["?p.offset.z"]
    with pytest.raises(OracleError, match="not complementary"):
        residual_layout(build_layout(UNLOAD, action_size=3), build_layout(UNLOAD, action_size=3))
    with pytest.raises(OracleError, match="parameter_map"):
        residual_layout(new, base, parameter_map={"?q": "?p"})


def test_layout_rejects_inconsistent_records():
    with pytest.raises(ValueError, match="contiguous"):
        ObservationLayout(operator="x", entities=("?a",), observation_size=3, action_size=1,
                          active_action_dims=(0,),
                          fields=[{"name": "f", "entity": "?a", "component": "offset",
                                   "axes": ("x", "y", "z"), "start": 1, "stop": 4}])
    with pytest.raises(ValueError, match="active_action_dims"):
        ObservationLayout(operator="x", observation_size=0, action_size=2,
                          active_action_dims=(1, 0))
