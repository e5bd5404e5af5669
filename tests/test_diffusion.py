"""Diffusion sub-policy: DDPM schedule, sampler, multimodality, reproducibility, files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from bop_core.errors import BopError, PolicyError, PolicyFileError  # noqa: E402
from bop_core.skills.diffusion import (  # noqa: E402
    DDPMSchedule,
    DiffusionPolicyConfig,
    DiffusionSubPolicy,
    action_chunks,
    chunk_episodes,
    consensus_chunk,
)

TINY = {"hidden_dim": 16, "n_blocks": 1, "step_embedding_dim": 8, "batch_size": 64}


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def tiny_policy(**overrides) -> DiffusionSubPolicy:
    return DiffusionSubPolicy(DiffusionPolicyConfig(**{**TINY, **overrides}))


def linear_data(n: int = 64, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, (n, 3))
    return obs, obs[:, :2] * 0.5 + 0.01 * rng.standard_normal((n, 2))


# -- schedule ---------------------------------------------------------------------------
@pytest.mark.parametrize("steps", [10, 25])
def test_schedule_is_a_valid_ddpm_schedule(steps):
    s = DDPMSchedule(steps)
    assert s.betas.shape == (steps,)
    assert np.all((s.betas > 0) & (s.betas < 1))
    assert np.all(np.diff(s.alphas_cumprod) < 0)
    assert s.alphas_cumprod[-1] < 1e-3, "the forward process must end near N(0, I)"
    assert s.alphas_cumprod_prev[0] == 1.0
    np.testing.assert_allclose(s.alphas_cumprod_prev[1:], s.alphas_cumprod[:-1])
    # Gaussian posterior q(x_{k-1} | x_k, x_0): precisions add,
    # 1/var = 1/(1 - abar_{k-1}) + alpha_k / beta_k  (infinite at k = 1).
    precision = 1.0 / (1.0 - s.alphas_cumprod_prev[1:]) + s.alphas[1:] / s.betas[1:]
    np.testing.assert_allclose(s.posterior_variance[1:], 1.0 / precision, rtol=1e-10)
    assert s.posterior_variance[0] == 0.0
    assert np.all(s.posterior_variance <= s.betas + 1e-15)
    assert s.sigma(0, "beta") == 0.0 and s.sigma(3, "beta") == pytest.approx(
        math.sqrt(s.betas[3]))


def test_forward_process_has_the_closed_form_marginal():
    s = DDPMSchedule(10)
    gen = torch.Generator().manual_seed(0)
    clean = torch.full((20000, 1), 0.7, dtype=torch.float64)
    noise = torch.randn(clean.shape, generator=gen, dtype=torch.float64)
    index = torch.full((20000,), 4, dtype=torch.long)
    noisy = s.add_noise(clean, noise, index).numpy()
    assert noisy.mean() == pytest.approx(math.sqrt(s.alphas_cumprod[4]) * 0.7, abs=0.02)
    assert noisy.var() == pytest.approx(1.0 - s.alphas_cumprod[4], rel=0.05)


def test_eq3_and_clipped_posterior_mean_agree_when_nothing_is_clipped():
    s = DDPMSchedule(10)
    gen = torch.Generator().manual_seed(1)
    for index in range(10):
        clean = torch.rand((50, 3), generator=gen, dtype=torch.float64) - 0.5
        eps = torch.randn((50, 3), generator=gen, dtype=torch.float64)
        noisy = s.add_noise(clean, eps, torch.full((50,), index))
        a = s.reverse_step(noisy, eps, index, None, "posterior", clip_sample=True)
        b = s.reverse_step(noisy, eps, index, None, "posterior", clip_sample=False)
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("variance", ["posterior", "beta"])
def test_reverse_chain_with_the_exact_denoiser_recovers_a_point_mass(variance):
    # For data = delta_c the optimal noise prediction is (x_k - sqrt(abar) c)/sqrt(1 - abar).
    s = DDPMSchedule(10)
    gen = torch.Generator().manual_seed(2)
    c = torch.tensor([[0.3, -0.6]], dtype=torch.float64)
    x = torch.randn((100, 2), generator=gen, dtype=torch.float64)
    for index in reversed(range(10)):
        abar = s.alphas_cumprod[index]
        eps = (x - math.sqrt(abar) * c) / math.sqrt(1 - abar)
        x = s.reverse_step(x, eps, index, torch.randn(x.shape, generator=gen,
                                                      dtype=torch.float64),
                           variance, clip_sample=False)
    torch.testing.assert_close(x, c.expand_as(x), atol=1e-6, rtol=0)


def test_reverse_chain_with_the_exact_mixture_denoiser_keeps_both_modes():
    # Two equal point masses at +-m: E[x0 | x_k] = m tanh(sqrt(abar) m x_k / (1 - abar)).
    s = DDPMSchedule(10)
    gen = torch.Generator().manual_seed(3)
    m = 0.8
    x = torch.randn((4000, 1), generator=gen, dtype=torch.float64)
    for index in reversed(range(10)):
        abar = s.alphas_cumprod[index]
        mean_x0 = m * torch.tanh(math.sqrt(abar) * m * x / (1 - abar))
        eps = (x - math.sqrt(abar) * mean_x0) / math.sqrt(1 - abar)
        x = s.reverse_step(x, eps, index, torch.randn(x.shape, generator=gen,
                                                      dtype=torch.float64),
                           "posterior", clip_sample=True)
    x = x.numpy().ravel()
    assert 0.4 < np.mean(np.abs(x - m) < 0.05) < 0.6
    assert 0.4 < np.mean(np.abs(x + m) < 0.05) < 0.6


# -- learning ---------------------------------------------------------------------------
def test_diffusion_reproduces_both_modes_where_mse_regression_averages_them():
    rng = np.random.default_rng(0)
    n = 1200
    obs = rng.uniform(-1, 1, (n, 2))
    sign = rng.choice([-1.0, 1.0], n)
    # Two valid approach directions whose magnitude depends on the observation.
    actions = (sign * (0.5 + 0.3 * obs[:, 0]) + 0.03 * rng.standard_normal(n))[:, None]
    probe = np.array([0.2, -0.4])
    mode = 0.5 + 0.3 * probe[0]
    gap = 0.5 * mode

    policy = DiffusionSubPolicy(DiffusionPolicyConfig(hidden_dim=64, n_blocks=2,
                                                      step_embedding_dim=32))
    policy.fit(obs, actions, epochs=60, seed=0)
    samples = policy.sample(np.repeat(probe[None], 1000, axis=0), generator=0)[:, 0, 0]
    upper, lower = samples[samples > gap], samples[samples < -gap]
    in_gap = np.mean(np.abs(samples) <= gap)
    print(f"\ndiffusion: upper {len(upper) / 1000:.2f} lower {len(lower) / 1000:.2f} "
          f"gap {in_gap:.3f}")
    assert len(upper) > 300 and len(lower) > 300, "both modes must get a substantial share"
    assert in_gap < 0.08
    assert np.median(upper) == pytest.approx(mode, abs=0.1)
    assert np.median(lower) == pytest.approx(-mode, abs=0.1)

    # The MSE regressor of the same size, data and budget lands between the modes.
    torch.manual_seed(0)
    regressor = torch.nn.Sequential(torch.nn.Linear(2, 64), torch.nn.Mish(),
                                    torch.nn.Linear(64, 64), torch.nn.Mish(),
                                    torch.nn.Linear(64, 1))
    opt = torch.optim.Adam(regressor.parameters(), lr=1e-3)
    x = torch.tensor(obs, dtype=torch.float32)
    y = torch.tensor(actions, dtype=torch.float32)
    for _ in range(200):
        perm = torch.randperm(n)
        for b in range(0, n, 256):
            idx = perm[b:b + 256]
            loss = torch.nn.functional.mse_loss(regressor(x[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        mse_action = float(regressor(torch.tensor(probe[None], dtype=torch.float32)))
    print(f"mse regressor: {mse_action:+.3f} (modes at +-{mode:.2f})")
    assert abs(mse_action) < gap, "the MSE regressor averages the two modes"


def test_same_seed_gives_same_weights_and_samples_and_other_seed_differs():
    obs, act = linear_data()
    a, b, c = tiny_policy(), tiny_policy(), tiny_policy()
    a.fit(obs, act, epochs=3, seed=7)
    b.fit(obs, act, epochs=3, seed=7)
    c.fit(obs, act, epochs=3, seed=8)
    for (name, wa), wb in zip(a.network.state_dict().items(),
                              b.network.state_dict().values(), strict=True):
        assert torch.equal(wa, wb), name
    assert not all(torch.equal(wa, wc) for wa, wc in zip(
        a.network.state_dict().values(), c.network.state_dict().values(), strict=True))
    np.testing.assert_array_equal(a.sample(obs[:5], generator=3), b.sample(obs[:5], generator=3))
    assert not np.array_equal(a.sample(obs[:5], generator=3), a.sample(obs[:5], generator=4))
    # fit leaves the caller's global torch RNG alone
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    tiny_policy().fit(obs, act, epochs=1, seed=0)
    assert torch.equal(torch.rand(3), expected)


def test_min_max_normalization_is_fitted_on_training_data_and_inverted():
    obs, act = linear_data()
    act = act * 40.0 + 100.0  # far outside [-1, 1]
    policy = tiny_policy()
    policy.fit(obs, act, epochs=2, seed=0)
    assert policy.action_normalizer.minimum == pytest.approx(act.min(axis=0).tolist())
    normalized = policy.action_normalizer.normalize(act)
    assert normalized.min() == pytest.approx(-1.0) and normalized.max() == pytest.approx(1.0)
    samples = policy.sample(obs[:50], generator=0)
    # clipping in normalized space keeps samples inside the training range
    assert samples.min() >= act.min() - 1e-6 and samples.max() <= act.max() + 1e-6


# -- action chunks and the SkillPolicy interface ----------------------------------------
def test_action_chunks_pad_with_the_last_action_and_stay_inside_episodes():
    acts = np.arange(10, dtype=float).reshape(5, 2)
    chunks = action_chunks(acts, 3)
    assert chunks.shape == (5, 3, 2)
    np.testing.assert_array_equal(chunks[1], acts[1:4])
    np.testing.assert_array_equal(chunks[4], np.repeat(acts[4:5], 3, axis=0))
    obs, chunked = chunk_episodes([np.zeros((5, 1)), np.ones((2, 1))],
                                  [acts, acts[:2] + 100], 3)
    assert obs.shape == (7, 1) and chunked.shape == (7, 3, 2)
    assert chunked[6, 2, 0] == 102.0, "the second episode's chunks never reach the first"


def test_select_action_executes_n_action_steps_of_each_chunk():
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (64, 2))
    acts = rng.uniform(-1, 1, (64, 4, 2))
    policy = tiny_policy(horizon=4, n_action_steps=2)
    policy.fit(obs, acts, epochs=1, seed=0)
    calls = []
    original = policy.sample

    def counting_sample(o, generator=None):
        chunk = original(o, generator)
        calls.append(chunk)
        return chunk

    policy.sample = counting_sample
    first = [policy.select_action(obs[0]) for _ in range(4)]
    assert len(calls) == 2
    np.testing.assert_array_equal(first[0], calls[0][0])
    np.testing.assert_array_equal(first[1], calls[0][1])
    np.testing.assert_array_equal(first[2], calls[1][0])
    policy.select_action(obs[0])
    policy.reset()
    policy.select_action(obs[0])
    assert len(calls) == 4, "reset drops the rest of the chunk"
    assert policy.termination(np.zeros((3, 2))) == 0.0
    with pytest.raises(PolicyError, match="chunks"):
        tiny_policy(horizon=4, n_action_steps=2).fit(obs, acts[:, 0, :], epochs=1)


def test_config_rejects_more_executed_steps_than_the_horizon():
    with pytest.raises(ValueError, match="n_action_steps"):
        DiffusionPolicyConfig(horizon=2, n_action_steps=3)


# -- files ------------------------------------------------------------------------------
def test_save_load_roundtrip_gives_identical_samples_and_checks_the_layout(tmp_path):
    obs, act = linear_data()
    layout = {"entities": ["pallet"], "fields": ["dx", "dy", "yaw"]}
    policy = tiny_policy(layout=layout, denoising_steps=5)
    history = policy.fit(obs, act, epochs=2, seed=0)
    policy.save(tmp_path / "pi")
    assert sorted(p.name for p in (tmp_path / "pi").iterdir()) == ["config.json",
                                                                    "model.safetensors"]
    loaded = DiffusionSubPolicy.load(tmp_path / "pi", expected_layout=layout)
    assert loaded.config == policy.config
    assert loaded.training_history == history
    np.testing.assert_array_equal(loaded.sample(obs[:4], generator=5),
                                  policy.sample(obs[:4], generator=5))
    np.testing.assert_array_equal(loaded.select_action(obs[0]),
                                  DiffusionSubPolicy.load(tmp_path / "pi").select_action(obs[0]))
    with pytest.raises(PolicyFileError, match="layout mismatch"):
        DiffusionSubPolicy.load(tmp_path / "pi", expected_layout={**layout, "fields": ["dx"]})
    # a hand-edited layout no longer matches its fingerprint
    cfg_path = tmp_path / "pi" / "config.json"
    data = json.loads(cfg_path.read_text())
    data["config"]["layout"]["entities"] = ["truck"]
    cfg_path.write_text(json.dumps(data))
    with pytest.raises(PolicyFileError, match="layout_fingerprint"):
        DiffusionSubPolicy.load(tmp_path / "pi")


def test_saving_again_replaces_the_policy_but_never_a_foreign_directory(tmp_path):
    obs, act = linear_data()
    policy = tiny_policy()
    policy.fit(obs, act, epochs=1, seed=0)
    policy.save(tmp_path / "pi")
    policy.save(tmp_path / "pi")
    assert [p.name for p in tmp_path.iterdir()] == ["pi"], "no temporary files are left"
    foreign = tmp_path / "notes"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    with pytest.raises(PolicyFileError, match="refusing"):
        policy.save(foreign)
    assert (foreign / "keep.txt").read_text() == "mine"


def test_corrupt_or_mismatched_input_fails_with_a_clear_error(tmp_path):
    obs, act = linear_data()
    policy = tiny_policy()
    bad = obs.copy()
    bad[5, 1] = np.nan
    with pytest.raises(PolicyError, match=r"NaN.*\(5, 1\)"):
        policy.fit(bad, act, epochs=1)
    with pytest.raises(PolicyError, match="empty"):
        policy.fit(np.zeros((0, 3)), np.zeros((0, 2)), epochs=1)
    with pytest.raises(PolicyError, match="pair up"):
        policy.fit(obs, act[:-1], epochs=1)
    with pytest.raises(PolicyError, match="not trained"):
        policy.select_action(obs[0])

    policy.fit(obs, act, epochs=1, seed=0)
    policy.save(tmp_path / "pi")
    loaded = DiffusionSubPolicy.load(tmp_path / "pi")
    with pytest.raises(PolicyError, match=r"2 values but the policy was trained on 3.*pi"):
        loaded.select_action(np.zeros(2))
    with pytest.raises(PolicyError, match="NaN"):
        loaded.select_action(np.array([0.0, np.inf, 0.0]))

    weights = tmp_path / "pi" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(PolicyFileError, match="corrupt"):
        DiffusionSubPolicy.load(tmp_path / "pi")
    weights.unlink()
    with pytest.raises(PolicyFileError, match="model.safetensors.*missing"):
        DiffusionSubPolicy.load(tmp_path / "pi")
    (tmp_path / "pi" / "config.json").write_text('{"format": "bop.diffusion_sub_policy",\n x')
    with pytest.raises(PolicyFileError, match=r"config.json:2"):
        DiffusionSubPolicy.load(tmp_path / "pi")
    with pytest.raises(BopError, match="does not exist"):
        DiffusionSubPolicy.load(tmp_path / "nowhere")


def test_weights_that_do_not_fit_the_saved_architecture_are_rejected(tmp_path):
    obs, act = linear_data()
    policy = tiny_policy()
    policy.fit(obs, act, epochs=1, seed=0)
    policy.save(tmp_path / "pi")
    cfg_path = tmp_path / "pi" / "config.json"
    data = json.loads(cfg_path.read_text())
    data["config"]["hidden_dim"] = 32
    cfg_path.write_text(json.dumps(data))
    with pytest.raises(PolicyFileError, match="do not match the architecture"):
        DiffusionSubPolicy.load(tmp_path / "pi")


# -- consensus sampling -------------------------------------------------------------------
def test_consensus_chunk_averages_within_the_densest_mode_only():
    rng = np.random.default_rng(0)
    near = 1.0 + 0.05 * rng.standard_normal((9, 2, 1))
    far = -1.0 + 0.05 * rng.standard_normal((7, 2, 1))
    chunks = np.concatenate([far, near])
    chosen = consensus_chunk(chunks, neighbours=5)
    assert chosen.shape == (2, 1)
    assert np.all(chosen > 0.8), "the larger mode wins and the other is not averaged in"
    spread_one = np.std([consensus_chunk(1.0 + 0.05 * rng.standard_normal((16, 2, 1)), 1)
                         for _ in range(200)])
    spread_avg = np.std([consensus_chunk(1.0 + 0.05 * rng.standard_normal((16, 2, 1)), 8)
                         for _ in range(200)])
    assert spread_one < 0.05 * 0.6 and spread_avg < 0.05 * 0.6, "both shrink the sampler's spread"
    with pytest.raises(PolicyError, match="neighbours"):
        consensus_chunk(chunks, neighbours=17)
    with pytest.raises(ValueError, match="consensus_neighbours"):
        DiffusionPolicyConfig(consensus_samples=4, consensus_neighbours=5)


def test_select_action_with_consensus_is_steadier_than_one_sample():
    rng = np.random.default_rng(1)
    obs = rng.uniform(-1, 1, (256, 2))
    acts = (0.5 * obs[:, :1] + 0.2 * rng.standard_normal((256, 1)))[:, None, :]
    spreads = {}
    for samples, neighbours in ((1, 1), (16, 6)):
        policy = tiny_policy(consensus_samples=samples, consensus_neighbours=neighbours)
        policy.fit(obs, acts, epochs=20, seed=0)
        draws = []
        for _ in range(60):
            policy.reset()
            draws.append(policy.select_action(obs[3])[0])
        spreads[samples] = float(np.std(draws))
    print(f"\nspread of the executed action: one sample {spreads[1]:.3f}, consensus "
          f"{spreads[16]:.3f}")
    assert spreads[16] < 0.6 * spreads[1]
