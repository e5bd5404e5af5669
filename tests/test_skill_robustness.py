"""Robustness of the skill observations: normalization floor, planar layouts, threads.

The learned forklift skills see pallets through a map with centimetre noise in height and
tilt; these tests pin down the knobs that keep that noise from dominating the inputs.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from platforms.operator_model import demonstration_set, vocabulary

from bop_core.abstraction.solver import ASPAbstractionSolver
from bop_core.abstraction.types import AbstractionBounds
from bop_core.errors import PolicyError
from bop_core.graph.construction import build_graph
from bop_core.graph.reference_annotator import ReferenceAnnotator
from bop_core.oracle import OracleError, build_layout
from bop_core.planning.model import Action, Atom
from bop_core.skills.diffusion import DiffusionPolicyConfig, DiffusionSubPolicy
from bop_core.skills.serialization import MinMaxNormalizer, torch_threads
from bop_core.skills.termination import TerminationConfig, TerminationPredictor
from bop_core.training import (
    TrainingConfig,
    TrainingError,
    object_entity_map,
    operator_bindings,
    prepare_operator,
)

LOAD = Action(name="load", parameters=("?p", "?l"),
              preconditions=(Atom("at", ("?p", "?l")),),
              add_effects=(Atom("held", ("?p",)),), del_effects=(Atom("at", ("?p", "?l")),))


def test_normalization_floor_keeps_a_nearly_constant_dimension_small():
    data = np.array([[0.0, -0.050], [1.0, -0.049], [2.0, -0.0495]])
    plain = MinMaxNormalizer.fit(data)
    floored = MinMaxNormalizer.fit(data, min_half_range=0.05)
    noisy = np.array([1.0, -0.0495 + 0.02])  # 2 cm of map noise on the second dim
    assert abs(plain.normalize(noisy)[1]) > 10.0  # plain min-max: far out of range
    assert abs(floored.normalize(noisy)[1]) < 0.5
    # a dimension wider than the floor keeps its min-max statistics
    assert floored.normalize(noisy)[0] == pytest.approx(plain.normalize(noisy)[0])
    assert np.allclose(floored.unnormalize(floored.normalize(data)), data)
    with pytest.raises(PolicyError, match="min_half_range"):
        MinMaxNormalizer.fit(data, min_half_range=-1.0)


def test_policy_and_predictor_fit_their_normalizers_with_the_floor():
    rng = np.random.default_rng(0)
    obs = np.c_[rng.uniform(-1, 1, 64), np.full(64, 0.3) + rng.normal(0, 1e-4, 64)]
    policy = DiffusionSubPolicy(DiffusionPolicyConfig(
        hidden_dim=8, n_blocks=1, step_embedding_dim=4, training_steps=2, batch_size=32,
        observation_min_half_range=0.1))
    policy.fit(obs, obs[:, :1])
    center, half = policy.observation_normalizer.center_and_half_range()
    assert half[1] == pytest.approx(0.1) and center[1] == pytest.approx(0.3, abs=1e-3)
    predictor = TerminationPredictor(TerminationConfig(
        window=4, hidden_dim=8, layers=1, heads=2, training_steps=2, batch_size=16,
        observation_min_half_range=0.1))
    labels = np.zeros(64)
    labels[-4:] = 1.0
    predictor.fit([(obs, labels)])
    assert predictor.normalizer.center_and_half_range()[1][1] == pytest.approx(0.1)


def test_torch_threads_sets_and_restores_the_thread_count():
    before = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with torch_threads(None):
        assert torch.get_num_threads() == before


def test_planar_layout_leaves_out_heights_and_tilts():
    layout = build_layout(LOAD, action_size=5, relative_transform="all",
                          offset_axes={"?p": ("x", "y")},
                          relative_axes={"?p": ("x", "y")}, rotation_axes=("r00", "r10"))
    names = layout.dimension_names()
    assert "?p.offset.z" not in names and "?p.relative_translation.z" not in names
    assert "?l.relative_translation.z" in names  # the place still tells the fork height
    assert [n for n in names if "rotation" in n] == [
        "?p.relative_rotation.r00", "?p.relative_rotation.r10",
        "?l.relative_rotation.r00", "?l.relative_rotation.r10"]
    assert layout.observation_size == 2 + 3 + 2 + 2 + 3 + 2
    with pytest.raises(OracleError, match="rotation axes"):
        build_layout(LOAD, action_size=5, relative_transform="all", rotation_axes=("qx",))


@pytest.fixture(scope="module")
def panel():
    demos = demonstration_set(repeats=1, seed=3)
    graph, _ = build_graph(demos, ReferenceAnnotator(), vocabulary(), name="panel")
    abstraction = ASPAbstractionSolver(threads=1).solve(
        [graph], AbstractionBounds(num_objects=3), time_limit_s=60)
    return demos, graph, abstraction


def _prepare_all(demos, graph, abstraction, config):
    rho = object_entity_map(abstraction, graph, demos)
    bindings = operator_bindings(abstraction, graph, demos, rho)
    by_id = {d.id: d for d in demos}
    return [prepare_operator(a, bindings[a.name], by_id, config)
            for a in abstraction.domain.actions if bindings[a.name]]


def test_axes_by_label_restricts_the_position_axes_of_that_label(panel):
    demos, graph, abstraction = panel
    same = copy.deepcopy(demos)
    for demo in same:  # one label for every slider, so each parameter has one label
        demo.metadata["entity_labels"] = {k: "slider" for k in demo.metadata["entity_labels"]}
    config = TrainingConfig(relative_transform="all", axes_by_label={"slider": ("x", "y")})
    for prepared in _prepare_all(same, graph, abstraction, config):
        names = prepared.layout.dimension_names()
        assert names and not [n for n in names if n.endswith(("offset.z", "translation.z"))]
        assert all(o.shape[1] == prepared.layout.observation_size
                   for o in prepared.observations)
    # sliders with different labels bound to one parameter: the label is ambiguous
    config = TrainingConfig(axes_by_label={"red_slider": ("x",)})
    with pytest.raises(TrainingError, match="different labels"):
        _prepare_all(demos, graph, abstraction, config)


def _compose(p, q):
    c, s = np.cos(p[2]), np.sin(p[2])
    return np.array([p[0] + c * q[0] - s * q[1], p[1] + s * q[0] + c * q[1], p[2] + q[2]])


def test_corrective_relabel_aims_at_the_same_world_target():
    from bop_core.skills.corrective import relabel_planar_actions

    rng = np.random.default_rng(1)
    actions = np.c_[rng.normal(0, 0.1, (20, 3)), rng.normal(0, 0.1, (20, 2))]
    tip = np.array([3.0, -1.0, 0.4])
    offset = (0.12, -0.2, 0.15)
    moved = _compose(tip, offset)
    relabelled = relabel_planar_actions(actions, offset, (0, 1, 2))
    for a, b in zip(actions, relabelled, strict=True):
        assert np.allclose(_compose(moved, b[:3]), _compose(tip, a[:3]), atol=1e-9)
    assert np.array_equal(relabelled[:, 3:], actions[:, 3:])  # lift, articulation kept
    assert np.allclose(relabel_planar_actions(actions, (0.0, 0.0, 0.0), (0, 1, 2)), actions)
    with pytest.raises(PolicyError, match="pose_action_dims"):
        relabel_planar_actions(actions[:, :2], offset, (0, 1, 2))


def test_displacing_the_end_effector_moves_only_what_it_carries():
    from bop_core.skills.corrective import displaced_poses, planar_matrix

    steps = 40
    ee = np.stack([planar_matrix(0.05 * t, 0.0, 0.0) for t in range(steps)])
    static = np.stack([planar_matrix(5.0, 1.0, 0.3)] * steps)
    carried = ee @ planar_matrix(1.0, 0.0, 0.0)  # rigidly on the end effector
    new_ee, moved = displaced_poses(ee, {"place": static, "pallet": carried},
                                    (0.0, 0.3, 0.1), motion=0.005, window=5)
    assert np.allclose(new_ee, ee @ planar_matrix(0.0, 0.3, 0.1))
    assert np.allclose(moved["place"], static)
    relative = np.linalg.inv(new_ee) @ moved["pallet"]
    assert np.allclose(relative, planar_matrix(1.0, 0.0, 0.0))  # still held the same way


def test_trim_leading_phases_drops_the_replanned_approach(panel):
    from bop_core.errors import DemonstrationError
    from bop_core.training import trim_leading_phases

    demo = copy.deepcopy(panel[0][0])
    steps = len(demo.actions)
    demo.metadata["phases"] = [["approach", 0], ["align", 4], ["retry", 6], ["insert", 9]]
    trimmed = trim_leading_phases(demo, ("approach", "retry"))
    assert len(trimmed.actions) == steps - 9  # everything up to the last retry sample
    assert np.array_equal(trimmed.actions, demo.actions[9:])
    assert all(len(v) == steps - 9 for v in trimmed.observations.values())
    assert trimmed.times[0] == 0.0 and trimmed.metadata["phases"] == [["insert", 0]]
    assert trim_leading_phases(demo, ("lift",)) is demo  # no such phase: unchanged
    demo.metadata["phases"] = [["align", 0], ["approach", 3]]
    with pytest.raises(DemonstrationError, match="leaves no sample"):
        trim_leading_phases(demo, ("approach",))
