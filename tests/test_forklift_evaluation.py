"""Reset distribution, classical baseline evaluation, Fig. 7 plot."""

from __future__ import annotations

import math

import numpy as np
from bop_forklift_adapt.evaluation import (
    ResetDistribution,
    classical_load,
    evaluate_skill,
    pallet_disturbance,
    plot_reset_poses,
)
from bop_forklift_adapt.sim.actuators import vehicle_pose_for_tip
from bop_forklift_adapt.sim.planar import compose
from bop_forklift_adapt.sim.simulator import ForkliftSimulator
from bop_forklift_adapt.world import default_scene
from PIL import Image


def test_reset_offsets_are_truncated_gaussian_and_seeded():
    dist = ResetDistribution()
    offsets = dist.sample_offsets(4000, seed=1)
    assert np.all(np.abs(offsets[:, 0]) <= dist.half_extent_x)
    assert np.all(np.abs(offsets[:, 2]) <= dist.max_heading)
    # truncation at 2 sigma shrinks the std to about 0.88 sigma
    assert 0.8 * dist.sigma_xy < offsets[:, 1].std() < 0.95 * dist.sigma_xy
    assert abs(offsets[:, 2].std() - 0.82 * math.radians(15)) < math.radians(1.5)
    np.testing.assert_array_equal(offsets[:5], dist.sample_offsets(5, seed=1))


def test_classical_baseline_succeeds_and_a_broken_skill_fails(tmp_path):
    summary = evaluate_skill(classical_load, 2, seed=3)
    assert all(t.reached for t in summary.trials)
    assert summary.strong_rate == 1.0 and summary.soft_rate == 1.0

    def do_nothing(sim, pallet_id):
        return sim.load_outcome(pallet_id)

    broken = evaluate_skill(do_nothing, 2, seed=3)
    assert broken.strong_rate == 0.0
    path = plot_reset_poses(summary, tmp_path / "fig7.png", default_scene())
    image = np.asarray(Image.open(path).convert("RGB")).astype(int)
    blue = ((image[..., 2] > 150) & (image[..., 0] < 80)).sum()
    assert blue > 20 and list(tmp_path.iterdir()) == [path]


def test_the_drive_to_the_reset_pose_leaves_the_pallet_untouched():
    """Seed 14's first reset pose needs a manoeuvre next to the pallet; planning around the
    pallet keeps it in place (the skill starts from an undisturbed pallet)."""

    def do_nothing(sim, pallet_id):
        return sim.load_outcome(pallet_id)

    trial = evaluate_skill(do_nothing, 1, seed=14).trials[0]
    assert trial.reached, trial.failure
    assert trial.outcome.displacement_m == 0.0 and trial.outcome.max_force_n == 0.0


def test_a_drive_that_pushes_the_pallet_is_reported():
    scene = default_scene()
    sim = ForkliftSimulator(scene)
    pallet = scene.pallet("pallet_a").pose.tuple
    sim.reset(seed=0, start=vehicle_pose_for_tip(compose(pallet, (-0.2, 0.0, 0.0)),
                                                 sim.config.forks))
    assert pallet_disturbance(sim, "pallet_a") == ""
    for _ in range(20):  # tines on the ground, straight into the bottom boards
        sim.drive(0.3, 0.0, 0.0, 0.0)
    assert "touched pallet 'pallet_a'" in pallet_disturbance(sim, "pallet_a")


def test_the_long_horizon_starts_at_no_pallet_site_so_all_eight_operators_are_needed():
    """Paper 5.2.2: from a snapshot with the forklift at a pallet's site the first navigate
    is already done (7 operators); the task starts where the forklift is at neither site."""
    from types import SimpleNamespace

    from bop_forklift_adapt.experiments import long_horizon_truths

    from bop_core.graph.model import GraphEdge, GraphNode, TransitionGraph

    sites = ["(at pallet_a site_pallet_a)", "(at pallet_b site_pallet_b)"]
    truths = {0: [*sites, "(forklift_at site_pallet_b)"],
              1: [*sites, "(forklift_at zone_2)"],
              2: ["(at pallet_a zone_1)", "(at pallet_b zone_2)", "(forklift_at zone_2)"]}
    graph = TransitionGraph(
        name="forklift", labels=["navigate"],
        nodes={k: GraphNode(id=k, metadata={"ground_truth_state": v}) for k, v in truths.items()},
        edges=[GraphEdge(source=0, target=2, label="navigate"),
               GraphEdge(source=1, target=2, label="navigate")])
    learned = SimpleNamespace(asp_graph=graph, scene=default_scene())
    start, goal = long_horizon_truths(learned)
    assert start == frozenset(truths[1])
    assert goal == frozenset(truths[2])
