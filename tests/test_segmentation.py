"""Change-point segmentation on synthetic piecewise-constant-velocity demonstrations."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from bop_core.data.demonstration import Demonstration
from bop_core.errors import DemonstrationError
from bop_core.segmentation import (
    Segmentation,
    SegmentationConfig,
    plot_segmentation,
    segment_demonstration,
    segment_skill,
)

DT = 0.05


def piecewise_demo(levels, lengths, noise=0.0, seed=0, demo_id="d", times=None):
    """Displacement actions of a reference moving at constant velocity per phase (units/s)."""
    rng = np.random.default_rng(seed)
    velocity = np.concatenate([np.tile(np.asarray(v, float), (n, 1))
                               for v, n in zip(levels, lengths, strict=True)])
    if times is None:
        times = np.arange(len(velocity)) * DT
    periods = np.diff(times, prepend=times[0] - (times[1] - times[0]))
    actions = (velocity + noise * rng.standard_normal(velocity.shape)) * periods[:, None]
    return Demonstration(id=demo_id, times=times, actions=actions)


def random_phases(rng, n_phases, dims=3):
    """Velocity levels whose consecutive phases differ clearly, and phase lengths."""
    levels = [rng.uniform(-0.5, 0.5, dims)]
    while len(levels) < n_phases:
        candidate = rng.uniform(-0.5, 0.5, dims)
        if np.linalg.norm(candidate - levels[-1]) > 0.3:
            levels.append(candidate)
    lengths = rng.integers(30, 90, n_phases).tolist()
    return levels, lengths


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("noise", [0.0, 0.03, 0.08])
def test_known_breakpoints_are_recovered(seed, noise):
    rng = np.random.default_rng(100 + seed)
    n_phases = int(rng.integers(2, 5))
    levels, lengths = random_phases(rng, n_phases)
    truth = np.cumsum(lengths)[:-1]
    seg = segment_demonstration(piecewise_demo(levels, lengths, noise, seed))
    assert seg.n_phases == n_phases
    assert np.max(np.abs(np.array(seg.breakpoints) - truth)) <= 2


@pytest.mark.parametrize("seed", range(10))
def test_pure_noise_gives_a_single_phase(seed):
    demo = piecewise_demo([[0.2, -0.1, 0.05]], [400], noise=0.1, seed=seed)
    assert segment_demonstration(demo).breakpoints == ()


def test_non_uniform_sampling_is_divided_out():
    rng = np.random.default_rng(3)
    times = np.cumsum(rng.uniform(0.02, 0.12, 300))
    demo = piecewise_demo([[0.3, 0.0]], [300], times=times)
    # the raw displacements vary strongly with the period; the velocity does not
    assert np.std(demo.actions[:, 0]) > 0.005
    assert segment_demonstration(demo).breakpoints == ()


def test_position_reference_gives_the_same_breakpoints():
    levels, lengths = [[0.4, 0.0], [-0.2, 0.3], [0.0, -0.3]], [50, 70, 60]
    demo = piecewise_demo(levels, lengths, noise=0.02, seed=4)
    positions = Demonstration(id="p", times=demo.times, actions=np.cumsum(demo.actions, axis=0))
    a = segment_demonstration(demo)
    b = segment_demonstration(positions, SegmentationConfig(reference="position"))
    assert a.n_phases == b.n_phases == 3
    assert np.max(np.abs(np.array(a.breakpoints) - np.array(b.breakpoints))) <= 2


def test_penalty_controls_the_number_of_breakpoints():
    demo = piecewise_demo([[0.3], [0.33], [0.6]], [80, 80, 80], noise=0.02, seed=5)
    fine = segment_demonstration(demo, SegmentationConfig(penalty=40.0))
    coarse = segment_demonstration(demo, SegmentationConfig(penalty=5e5))
    assert fine.n_phases == 3
    assert coarse.n_phases == 1


def test_min_size_is_respected():
    # a 4-sample blip: with min_size 10 no phase may be that short
    demo = piecewise_demo([[0.0], [1.0], [0.0]], [60, 4, 60], noise=0.01, seed=6)
    seg = segment_demonstration(demo, SegmentationConfig(min_size=10))
    assert all(end - start >= 10 for start, end in seg.phases())


@pytest.mark.parametrize("model", ["rbf", "l1", "normal"])
def test_other_costs_find_the_same_changes(model):
    levels, lengths = [[0.5, 0.0], [0.0, 0.4], [-0.4, 0.0]], [60, 50, 70]
    seg = segment_demonstration(piecewise_demo(levels, lengths, 0.03, 7),
                                SegmentationConfig(model=model))
    assert np.max(np.abs(np.array(seg.breakpoints) - np.array([60, 110]))) <= 3


def test_acceleration_signal_sees_a_velocity_ramp():
    # velocity: hold, ramp up linearly, hold (acceleration: 0, a, 0)
    velocity = np.concatenate([np.zeros(60), np.linspace(0, 1.2, 60), np.full(60, 1.2)])
    demo = Demonstration(id="ramp", times=np.arange(180) * DT, actions=velocity[:, None] * DT)
    seg = segment_demonstration(demo, SegmentationConfig(signal="acceleration"))
    assert seg.n_phases == 3
    assert np.max(np.abs(np.array(seg.breakpoints) - np.array([60, 120]))) <= 2


def test_phases_tile_the_demonstration_and_index_matches():
    seg = Segmentation(demonstration_id="x", n_samples=50, breakpoints=(10, 30))
    assert seg.phases() == [(0, 10), (10, 30), (30, 50)]
    index = seg.phase_index()
    assert index.tolist() == [0] * 10 + [1] * 20 + [2] * 20


def test_termination_labels_windows():
    seg = Segmentation(demonstration_id="x", n_samples=100, breakpoints=(20, 60))
    labels = seg.termination_labels(6)
    assert labels.shape == (100,)
    positives = set(np.flatnonzero(labels).tolist())
    assert positives == set(range(17, 23)) | set(range(57, 63)) | set(range(94, 100))
    assert labels.sum() == 6 * 3  # one full window per breakpoint incl. the end
    # the last sub-policy terminates at the end only
    last = seg.phase_termination_labels(2, 6)
    assert set(np.flatnonzero(last).tolist()) == set(range(94, 100))
    first = seg.phase_termination_labels(0, 4)
    assert set(np.flatnonzero(first).tolist()) == {18, 19, 20, 21}


def test_termination_window_near_the_start_is_shifted_inside():
    seg = Segmentation(demonstration_id="x", n_samples=30, breakpoints=(2,))
    labels = seg.phase_termination_labels(0, 8)
    assert labels.sum() == 8 and labels[0] == 1
    with pytest.raises(DemonstrationError, match="phase 5"):
        seg.phase_termination_labels(5, 3)
    with pytest.raises(DemonstrationError, match="delta"):
        seg.termination_labels(0)


def test_segmentation_rejects_bad_breakpoints():
    with pytest.raises(ValueError, match="strictly increasing"):
        Segmentation(demonstration_id="x", n_samples=10, breakpoints=(5, 5))
    with pytest.raises(ValueError, match="strictly increasing"):
        Segmentation(demonstration_id="x", n_samples=10, breakpoints=(10,))


def test_segment_skill_uses_a_common_phase_count():
    rng = np.random.default_rng(8)
    demos = []
    for k in range(4):
        levels, lengths = random_phases(rng, 3)
        demos.append(piecewise_demo(levels, lengths, 0.03, k, demo_id=f"ok{k}"))
    # one demonstration with an extra (fourth) phase, e.g. a hesitation
    levels, lengths = random_phases(rng, 4)
    demos.append(piecewise_demo(levels, lengths, 0.03, 9, demo_id="extra"))
    result = segment_skill(demos)
    assert result.detected_phases["extra"] == 4
    assert result.n_phases == 3
    assert [s.n_phases for s in result.segmentations] == [3] * 5
    assert [s.demonstration_id for s in result.segmentations] == [d.id for d in demos]
    forced = segment_skill(demos[:2], n_phases=5)
    assert all(s.n_phases == 5 and s.penalty is None for s in forced.segmentations)


def test_channels_keep_a_steering_correction_from_cutting_a_phase():
    # entry 0 drives forward then back (the phase change); entries 1 and 2 steer, and
    # their step half-way through the second phase wins on all entries
    levels = [[0.6, 0.0, 0.0], [-0.4, 0.0, 0.0], [-0.4, 1.5, 1.0]]
    demo = piecewise_demo(levels, [60, 50, 50], noise=0.01, seed=3)
    everything = segment_demonstration(demo, n_phases=2)
    assert abs(everything.breakpoints[0] - 110) <= 2
    drive = segment_demonstration(demo, SegmentationConfig(channels=(0,)), n_phases=2)
    assert abs(drive.breakpoints[0] - 60) <= 2


def test_channels_must_name_action_entries(tmp_path):
    demo = piecewise_demo([[0.5, 0.0], [0.0, 0.4]], [40, 40], 0.02, 1, demo_id="two")
    with pytest.raises(DemonstrationError, match="'two' has 2 action entries.*entry 5"):
        segment_demonstration(demo, SegmentationConfig(channels=(0, 5)))
    with pytest.raises(ValueError, match="distinct non-negative"):
        SegmentationConfig(channels=(1, 1))
    out = plot_segmentation(demo, segment_demonstration(demo, SegmentationConfig(channels=(1,))),
                            tmp_path / "one.png", SegmentationConfig(channels=(1,)))
    assert out.exists()


def test_segment_skill_errors():
    with pytest.raises(DemonstrationError, match="at least one"):
        segment_skill([])
    short = piecewise_demo([[0.1], [0.5]], [6, 6], demo_id="short")
    with pytest.raises(DemonstrationError, match="short.*too short for 4 phases"):
        segment_skill([short], SegmentationConfig(min_size=5), n_phases=4)


def _demo(times, actions, demo_id="bad"):
    return Demonstration(id=demo_id, times=np.asarray(times, float),
                         actions=np.asarray(actions, float))


@pytest.mark.parametrize(("times", "actions", "message"), [
    (np.zeros(0), np.zeros((0, 2)), "empty"),
    (np.arange(2.0), np.ones((2, 2)), "at least 3"),
    (np.arange(4.0), np.ones((3, 2)), "4 times but 3 actions"),
    (np.arange(10.0), np.where(np.arange(20).reshape(10, 2) == 7, np.nan, 1.0), "sample 3"),
    (np.array([0.0, 0.1, 0.1, 0.2, 0.3, 0.4]), np.ones((6, 1)), "strictly increasing"),
])
def test_bad_demonstrations_raise_clear_errors(times, actions, message):
    with pytest.raises(DemonstrationError, match=message) as info:
        segment_demonstration(_demo(times, actions))
    assert "'bad'" in str(info.value)


def test_demo_shorter_than_min_size_raises():
    with pytest.raises(DemonstrationError, match="fewer than min_size"):
        segment_demonstration(_demo(np.arange(4.0), np.ones((4, 1))),
                              SegmentationConfig(min_size=5))


def test_plot_writes_a_png_atomically(tmp_path):
    demo = piecewise_demo([[0.5, 0.0], [0.0, 0.4]], [40, 40], 0.02, 1)
    seg = segment_demonstration(demo)
    out = plot_segmentation(demo, seg, tmp_path / "plots" / "d.png")
    with Image.open(out) as image:
        assert image.format == "PNG" and image.size[0] > 100
    assert sorted(p.name for p in out.parent.iterdir()) == ["d.png"]
    other = piecewise_demo([[0.5]], [30], demo_id="other")
    with pytest.raises(DemonstrationError, match="80 samples"):
        plot_segmentation(other, seg, tmp_path / "x.png")
