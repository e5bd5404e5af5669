"""Transformer termination predictor (eqs. 16-20): labels, architecture, detection, files."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from bop_core.errors import PolicyError, PolicyFileError  # noqa: E402
from bop_core.skills.termination import (  # noqa: E402
    TerminationConfig,
    TerminationPredictor,
    evaluate_termination,
    phase_termination_sequence,
    termination_labels,
)

TINY = {"window": 8, "hidden_dim": 16, "layers": 1, "heads": 2, "batch_size": 32}
DELTA = 8


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def approach_demonstration(rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """Pallet pose relative to the forks (x, y, yaw): a constant-speed approach that stops
    at the pallet, then a dwell. The breakpoint is the arrival step."""
    arrival = int(rng.integers(40, 80))
    dwell = int(rng.integers(25, 45))
    start = np.array([rng.uniform(1, 2), rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.1)])
    final = rng.uniform(-0.01, 0.01, 3)
    progress = np.arange(arrival + 1)[:, None] / arrival
    approach = start + (final - start) * progress
    obs = np.concatenate([approach, np.repeat(final[None], dwell, axis=0)])
    return obs + 0.002 * rng.standard_normal(obs.shape), arrival


def small_predictor(**overrides) -> TerminationPredictor:
    return TerminationPredictor(TerminationConfig(**{**TINY, **overrides}))


def toy_sequences(n: int = 3, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        obs, arrival = approach_demonstration(rng)
        out.append(phase_termination_sequence(obs, [arrival], 0, DELTA))
    return out


# -- labels -----------------------------------------------------------------------------
def test_labels_mark_a_delta_window_centred_on_each_breakpoint():
    y = termination_labels(30, [10, 25], 4)
    assert np.flatnonzero(y).tolist() == [8, 9, 10, 11, 23, 24, 25, 26]
    assert termination_labels(30, [10], 5).sum() == 5
    assert np.flatnonzero(termination_labels(30, [10], 5)).tolist() == [8, 9, 10, 11, 12]
    # windows leaving the sequence are shifted inwards and keep delta steps
    assert np.flatnonzero(termination_labels(12, [11], 4)).tolist() == [8, 9, 10, 11]
    assert np.flatnonzero(termination_labels(12, [0], 4)).tolist() == [0, 1, 2, 3]
    assert termination_labels(3, [1], 4).tolist() == [1, 1, 1]


def test_phase_sequences_start_at_the_phase_and_cover_its_end_window():
    obs = np.arange(20, dtype=float)[:, None]
    seq, y = phase_termination_sequence(obs, [5, 12], 1, 4)
    assert seq[:, 0].tolist() == list(range(5, 14))
    assert (seq[y == 1, 0]).tolist() == [10, 11, 12, 13]  # around the breakpoint at 12
    seq, y = phase_termination_sequence(obs, [5, 12], 2, 4)
    assert seq[:, 0].tolist() == list(range(12, 20))  # the last phase ends at T
    assert (seq[y == 1, 0]).tolist() == [16, 17, 18, 19]
    with pytest.raises(PolicyError, match="phase 3 does not exist"):
        phase_termination_sequence(obs, [5, 12], 3, 4)
    with pytest.raises(PolicyError, match="strictly"):
        phase_termination_sequence(obs, [12, 5], 0, 4)


# -- architecture -----------------------------------------------------------------------
def test_default_architecture_is_the_papers():
    predictor = TerminationPredictor()
    assert predictor.config.window == 50 and predictor.config.threshold == 0.5
    obs = np.random.default_rng(0).uniform(-1, 1, (12, 3))
    predictor.fit([(obs, termination_labels(12, [8], 4))], epochs=1, seed=0)
    net = predictor.network
    assert net.input_projection.weight.shape == (128, 3)
    assert net.input_projection.bias is None  # eq. 16: X W_in + P
    assert tuple(net.positional.shape) == (50, 128)
    layers = net.encoder.layers
    assert len(layers) == 3
    assert layers[0].self_attn.num_heads == 4 and layers[0].self_attn.embed_dim == 128
    assert layers[0].linear1.out_features == 512
    linear = [m for m in net.head if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linear] == [(128, 128), (128, 1)]
    assert isinstance(net.head[1], torch.nn.ReLU)


def test_history_handling_window_padding_and_batched_probabilities():
    predictor = small_predictor()
    predictor.fit(toy_sequences(2), epochs=1, seed=0)
    rng = np.random.default_rng(1)
    long_history = rng.uniform(-1, 1, (20, 3))
    w = predictor.config.window
    # only the last W rows matter
    edited = long_history.copy()
    edited[:-w] = 5.0
    assert predictor.probability(edited) == pytest.approx(predictor.probability(long_history))
    # the first of the W rows does matter (the last token sees the whole window)
    edited = long_history.copy()
    edited[-w] += 0.5
    assert predictor.probability(edited) != pytest.approx(
        predictor.probability(long_history), abs=1e-7)
    # short histories are left-padded with their first row
    short = long_history[:3]
    padded = np.concatenate([np.repeat(short[:1], w - 3, axis=0), short])
    assert predictor.probability(short) == pytest.approx(predictor.probability(padded))
    # batched probabilities equal step-by-step calls
    probs = predictor.probabilities(long_history)
    for t in (0, 4, 19):
        assert probs[t] == pytest.approx(predictor.probability(long_history[:t + 1]), abs=1e-6)
    assert 0.0 <= probs.min() and probs.max() <= 1.0
    assert predictor(long_history) == predictor.probability(long_history)
    assert predictor.terminated(long_history) == (probs[-1] >= predictor.threshold)


def test_positive_weight_is_eq_20_over_all_sequences():
    sequences = toy_sequences(3)
    total = sum(len(y) for _, y in sequences)
    predictor = small_predictor(delta=DELTA)
    predictor.fit(sequences, epochs=1, seed=0)
    assert predictor.positive_weight == pytest.approx(total / (2 * 3 * DELTA))
    # two separate positive runs in one sequence count as two breakpoints
    obs = np.zeros((40, 2))
    obs[:, 0] = np.arange(40)
    labels = termination_labels(40, [10, 30], 4)
    predictor.fit([(obs, labels)], epochs=1, seed=0)
    assert predictor.positive_weight == pytest.approx(40 / (2 * 2 * predictor.config.delta))


# -- detection --------------------------------------------------------------------------
def test_detects_phase_ends_on_held_out_demonstrations():
    rng = np.random.default_rng(0)
    train = [approach_demonstration(rng) for _ in range(12)]
    held_out = [approach_demonstration(rng) for _ in range(8)]
    predictor = TerminationPredictor(TerminationConfig(
        window=16, hidden_dim=32, layers=2, heads=4, delta=DELTA, batch_size=64,
        learning_rate=2e-3))
    predictor.fit([phase_termination_sequence(o, [b], 0, DELTA) for o, b in train],
                  epochs=15, seed=0)
    score = evaluate_termination(predictor, [o for o, _ in held_out],
                                 [[b] for _, b in held_out], DELTA)
    print(f"\nheld-out termination: precision {score.precision:.2f} recall {score.recall:.2f} "
          f"(delta {DELTA}); detections {score.detections}, "
          f"truth {[b for _, b in held_out]}")
    assert score.recall >= 0.75
    assert score.precision >= 0.75
    # and it does not fire during the approach: far from the end the probability is low
    for obs, arrival in held_out:
        assert predictor.probabilities(obs[: arrival // 2]).max() < predictor.threshold


class ScriptedProbabilities:
    """A fixed beta(H_t) curve per sequence: only the event matching is under test here."""

    threshold = 0.5

    def __init__(self, curves):
        self.curves = {len(c): np.asarray(c, dtype=float) for c in curves}

    def probabilities(self, sequence):
        return self.curves[len(sequence)]


def test_evaluation_counts_first_crossings_within_delta():
    curve_a = np.zeros(60)
    curve_a[18:22] = 0.9   # detects the breakpoint at 20
    curve_a[24:26] = 0.9   # repeat of the same event: ignored
    curve_a[40] = 0.9      # nothing near: false positive
    curve_b = np.zeros(61)
    curve_b[0] = 0.8       # crossing at t = 0 counts, far from 50: false positive
    scripted = ScriptedProbabilities([curve_a, curve_b])
    score = evaluate_termination(scripted, [np.zeros((60, 1)), np.zeros((61, 1))],
                                 [[20], [50]], delta=5)
    assert score.detections == [[18, 24, 40], [0]]
    assert (score.true_positives, score.false_positives, score.false_negatives) == (1, 2, 1)
    assert score.precision == pytest.approx(1 / 3) and score.recall == pytest.approx(0.5)
    late = np.zeros(60)
    late[27] = 0.9
    assert evaluate_termination(ScriptedProbabilities([late]), [np.zeros((60, 1))], [[20]],
                                delta=5).recall == 0.0


# -- errors and files -------------------------------------------------------------------
def test_bad_training_input_fails_clearly():
    predictor = small_predictor()
    obs, labels = toy_sequences(1)[0]
    with pytest.raises(PolicyError, match="no training sequences"):
        predictor.fit([], epochs=1)
    with pytest.raises(PolicyError, match="empty"):
        predictor.fit([(np.zeros((0, 3)), np.zeros(0))], epochs=1)
    bad = obs.copy()
    bad[3, 0] = np.nan
    with pytest.raises(PolicyError, match=r"sequences\[0\].observations.*NaN"):
        predictor.fit([(bad, labels)], epochs=1)
    with pytest.raises(PolicyError, match="labels"):
        predictor.fit([(obs, labels[:-1])], epochs=1)
    with pytest.raises(PolicyError, match="0 or 1"):
        predictor.fit([(obs, labels * 0.5)], epochs=1)
    with pytest.raises(PolicyError, match="no positive label"):
        predictor.fit([(obs, np.zeros(len(obs)))], epochs=1)
    with pytest.raises(PolicyError, match="observation size 2"):
        predictor.fit([(obs, labels), (obs[:, :2], labels)], epochs=1)
    with pytest.raises(PolicyError, match="not trained"):
        predictor.probability(obs)


def test_save_load_roundtrip_and_mismatches(tmp_path):
    layout = {"entities": ["pallet"], "fields": ["x", "y", "yaw"]}
    predictor = small_predictor(layout=layout)
    sequences = toy_sequences(2)
    predictor.fit(sequences, epochs=1, seed=0)
    predictor.save(tmp_path / "beta")
    loaded = TerminationPredictor.load(tmp_path / "beta", expected_layout=layout)
    obs = sequences[0][0]
    np.testing.assert_allclose(loaded.probabilities(obs), predictor.probabilities(obs),
                               atol=1e-7)
    assert loaded.positive_weight == predictor.positive_weight
    with pytest.raises(PolicyError, match=r"4 values but the predictor was trained on 3"):
        loaded.probability(np.zeros((5, 4)))
    with pytest.raises(PolicyError, match="NaN"):
        loaded.probability(np.full((5, 3), np.nan))
    with pytest.raises(PolicyError, match="dimensions"):
        loaded.probability(np.zeros(3))
    with pytest.raises(PolicyFileError, match="layout mismatch"):
        TerminationPredictor.load(tmp_path / "beta", expected_layout={"entities": ["truck"]})
    cfg = tmp_path / "beta" / "config.json"
    data = json.loads(cfg.read_text())
    data["format"] = "bop.diffusion_sub_policy"
    cfg.write_text(json.dumps(data))
    with pytest.raises(PolicyFileError, match="another component"):
        TerminationPredictor.load(tmp_path / "beta")
    (tmp_path / "beta" / "model.safetensors").unlink()
    data["format"] = "bop.termination_predictor"
    cfg.write_text(json.dumps(data))
    with pytest.raises(PolicyFileError, match="missing"):
        TerminationPredictor.load(tmp_path / "beta")
