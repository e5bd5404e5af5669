"""Diffusion sub-policy ``pi_{i,j}``: a DDPM over control-reference displacements.

Paper eqs. 3 (reverse process) and 15 (denoising objective). The policy models
``p_theta(a_t | s~_t)`` where ``s~_t`` (``(d,)``) is the oracle's ego-centric observation
(units and frames are those of the observation layout saved with the policy) and ``a_t``
(``(m,)``) is a control-reference displacement (e.g. an end-effector ``Delta p`` in the
end-effector frame: metres and radians, or the platform's own units).

Inputs and outputs are min-max normalized to ``[-1, 1]`` with statistics fitted on the
training data (saved with the weights). With ``horizon > 1`` the policy predicts an
action chunk ``(horizon, m)`` and executes its first ``n_action_steps`` actions before
sampling again (as Diffusion Policy and LeRobot do).

The noise schedule (:class:`DDPMSchedule`)
-----------------------------------------
``K`` steps, squared-cosine ``alpha_bar`` (Nichol & Dhariwal 2021, the schedule Diffusion
Policy uses): ``f(u) = cos^2(((u + 0.008) / 1.008) pi / 2)``,
``beta_k = min(1 - f(k/K) / f((k-1)/K), 0.999)``, ``alpha_k = 1 - beta_k``,
``alpha_bar_k = prod_{l<=k} alpha_l`` and ``alpha_bar_0 = 1``. The posterior variance of
``q(a^(k-1) | a^(k), a^(0))`` is ``beta~_k = beta_k (1 - alpha_bar_{k-1}) / (1 -
alpha_bar_k)`` (zero at ``k = 1``).

Paper step ``k`` in ``1..K`` is array index ``k - 1`` everywhere in this module; the
network is conditioned on ``k`` itself. Training (eq. 15) draws ``k ~ U{1..K}`` and
``epsilon ~ N(0, I)`` and regresses ``epsilon`` from
``sqrt(alpha_bar_k) a + sqrt(1 - alpha_bar_k) epsilon``. Sampling runs eq. 3 from
``k = K`` down to ``1``::

    a^(k-1) = (a^(k) - beta_k / sqrt(1 - alpha_bar_k) * eps_theta(a^(k), s~, k)) / sqrt(alpha_k)
              + sigma_k z

with ``sigma_k^2 = beta~_k`` (``variance="posterior"``, the default, as DDPM's
"fixed small" and LeRobot's diffusion policy) or ``sigma_k^2 = beta_k`` (``"beta"``, eq. 3
literally); no noise is added at ``k = 1``. With ``clip_sample`` (default) the same mean is
computed through the predicted clean action ``a^_0 = (a^(k) - sqrt(1 - alpha_bar_k) eps) /
sqrt(alpha_bar_k)`` clipped to the normalized range ``[-1, 1]``; without clipping both
forms are identical.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from torch import nn
from torch.nn import functional as F

from bop_core.errors import PolicyError, PolicyFileError
from bop_core.skills.serialization import (
    MinMaxNormalizer,
    TrainingHistory,
    atomic_directory,
    check_finite_array,
    check_layout,
    layout_as_dict,
    layout_fingerprint,
    load_state,
    load_tensors,
    read_manifest,
    save_tensors,
    split_prefixed,
    torch_threads,
    training_progress,
    write_json,
)

DIFFUSION_FORMAT = "bop.diffusion_sub_policy"
DIFFUSION_FORMAT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"


class DDPMSchedule:
    """The discrete DDPM schedule with ``steps`` = K denoising steps (see module doc).

    Arrays (float64, shape ``(K,)``, index ``k - 1``): ``betas``, ``alphas``,
    ``alphas_cumprod``, ``alphas_cumprod_prev`` (``alpha_bar_{k-1}``, 1 at ``k = 1``),
    ``posterior_variance``.
    """

    def __init__(self, steps: int, max_beta: float = 0.999):
        if steps < 1:
            raise PolicyError(f"DDPMSchedule: steps must be >= 1, got {steps}")
        self.steps = steps

        def alpha_bar(u: float) -> float:
            return math.cos((u + 0.008) / 1.008 * math.pi / 2.0) ** 2

        self.betas = np.array([min(1.0 - alpha_bar((k + 1) / steps) / alpha_bar(k / steps),
                                   max_beta) for k in range(steps)], dtype=np.float64)
        self.alphas = 1.0 - self.betas
        self.alphas_cumprod = np.cumprod(self.alphas)
        self.alphas_cumprod_prev = np.concatenate([[1.0], self.alphas_cumprod[:-1]])
        self.posterior_variance = (self.betas * (1.0 - self.alphas_cumprod_prev)
                                   / (1.0 - self.alphas_cumprod))

    def sigma(self, index: int, variance: Literal["posterior", "beta"]) -> float:
        """Standard deviation of the noise added at step ``index + 1`` (0 at index 0)."""
        if index == 0:
            return 0.0
        var = self.posterior_variance[index] if variance == "posterior" else self.betas[index]
        return float(math.sqrt(var))

    def add_noise(self, clean: torch.Tensor, noise: torch.Tensor,
                  index: torch.Tensor) -> torch.Tensor:
        """Forward process ``q(a^(k) | a^(0))`` for a batch: ``clean, noise (B, A)``,
        ``index (B,)`` long (``k - 1``)."""
        abar = torch.as_tensor(self.alphas_cumprod, dtype=clean.dtype,
                               device=clean.device)[index].unsqueeze(-1)
        return abar.sqrt() * clean + (1.0 - abar).sqrt() * noise

    def reverse_step(self, sample: torch.Tensor, predicted_noise: torch.Tensor, index: int,
                     noise: torch.Tensor | None, variance: Literal["posterior", "beta"],
                     clip_sample: bool) -> torch.Tensor:
        """One step of eq. 3 from paper step ``k = index + 1`` to ``k - 1``.

        ``noise`` is the standard normal ``z`` (ignored at index 0; may be ``None``
        there). ``clip_sample`` clips the predicted clean sample to ``[-1, 1]``.
        """
        beta = float(self.betas[index])
        alpha = float(self.alphas[index])
        abar = float(self.alphas_cumprod[index])
        abar_prev = float(self.alphas_cumprod_prev[index])
        # Fused, in-place arithmetic on fresh tensors: few kernel launches per step on CPU.
        if clip_sample:
            clean = torch.add(sample, predicted_noise, alpha=-math.sqrt(1.0 - abar))
            clean = clean.mul_(1.0 / math.sqrt(abar)).clamp_(-1.0, 1.0)
            mean = clean.mul_(math.sqrt(abar_prev) * beta / (1.0 - abar)).add_(
                sample, alpha=math.sqrt(alpha) * (1.0 - abar_prev) / (1.0 - abar))
        else:
            mean = torch.add(sample, predicted_noise, alpha=-beta / math.sqrt(1.0 - abar))
            mean = mean.mul_(1.0 / math.sqrt(alpha))
        sigma = self.sigma(index, variance)
        if sigma == 0.0 or noise is None:
            return mean
        return mean.add_(noise, alpha=sigma)


class SinusoidalStepEmbedding(nn.Module):
    """Transformer-style sinusoidal embedding of the diffusion step ``k`` (``(B,)`` float)."""

    def __init__(self, dim: int):
        super().__init__()
        half = dim // 2
        exponent = torch.arange(half, dtype=torch.float32) / max(half - 1, 1)
        self.register_buffer("frequencies", torch.exp(-math.log(10000.0) * exponent),
                             persistent=False)
        self.dim = dim

    def forward(self, step: torch.Tensor) -> torch.Tensor:
        angles = step.unsqueeze(-1) * self.frequencies
        emb = torch.cat([angles.sin(), angles.cos()], dim=-1)
        if emb.shape[-1] < self.dim:
            emb = torch.nn.functional.pad(emb, (0, self.dim - emb.shape[-1]))
        return emb


class FiLMResidualBlock(nn.Module):
    """``x + W2 Mish(FiLM(Mish(W1 LN(x))))`` with ``FiLM(h) = h * gain + shift``.

    ``gain = 1 + scale`` and ``shift`` (``(B, width)`` each) come precomputed from the
    conditioning (see :meth:`NoisePredictionNet.film_parameters`), so the denoising loop
    does not recompute them. Functional calls keep per-step overhead low on CPU.
    """

    def __init__(self, width: int):
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.linear_in = nn.Linear(width, width)
        self.linear_out = nn.Linear(width, width)

    def forward(self, x: torch.Tensor, gain: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
        h = F.layer_norm(x, self.norm.normalized_shape, self.norm.weight, self.norm.bias)
        h = F.mish(F.linear(h, self.linear_in.weight, self.linear_in.bias))
        h = torch.addcmul(shift, h, gain)
        return x + F.linear(F.mish(h), self.linear_out.weight, self.linear_out.bias)


class NoisePredictionNet(nn.Module):
    """``eps_theta(a^(k), s~, k)``: an MLP of FiLM residual blocks conditioned on the
    normalized observation and a sinusoidal embedding of ``k``.

    ``forward(noisy_action (B, A), observation (B, d), step (B,) float) -> (B, A)`` where
    ``A = horizon * action_dim`` (a flattened chunk). The conditioning (observation and
    step -> per-block FiLM scale and shift) is :meth:`film_parameters`; the denoiser given
    it is :meth:`denoise`.
    """

    def __init__(self, observation_dim: int, action_size: int, width: int, blocks: int,
                 step_embedding_dim: int):
        super().__init__()
        self.width = width
        self.step_embedding = nn.Sequential(
            SinusoidalStepEmbedding(step_embedding_dim),
            nn.Linear(step_embedding_dim, 2 * step_embedding_dim), nn.Mish(),
            nn.Linear(2 * step_embedding_dim, step_embedding_dim))
        self.condition = nn.Sequential(
            nn.Linear(observation_dim + step_embedding_dim, width), nn.Mish(),
            nn.Linear(width, width), nn.Mish())
        self.film = nn.Linear(width, blocks * 2 * width)
        self.input = nn.Linear(action_size, width)
        self.blocks = nn.ModuleList(FiLMResidualBlock(width) for _ in range(blocks))
        self.output_norm = nn.LayerNorm(width)
        self.output = nn.Linear(width, action_size)
        offset = torch.zeros(blocks, 2, width)
        offset[:, 0, :] = 1.0
        self.register_buffer("gain_offset", offset.reshape(-1), persistent=False)

    def film_parameters(self, observation: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        """``(B, blocks * 2 * width)``: ``gain = 1 + scale`` then ``shift`` of every block,
        block-major."""
        condition = self.condition(torch.cat([observation, self.step_embedding(step)], -1))
        return self.film(condition) + self.gain_offset

    def denoise(self, noisy_action: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        h = F.linear(noisy_action, self.input.weight, self.input.bias)
        parts = film.split(self.width, dim=-1)
        for i, block in enumerate(self.blocks):
            h = block(h, parts[2 * i], parts[2 * i + 1])
        h = F.layer_norm(h, self.output_norm.normalized_shape, self.output_norm.weight,
                         self.output_norm.bias)
        return F.linear(h, self.output.weight, self.output.bias)

    def forward(self, noisy_action: torch.Tensor, observation: torch.Tensor,
                step: torch.Tensor) -> torch.Tensor:
        return self.denoise(noisy_action, self.film_parameters(observation, step))


class DiffusionPolicyConfig(BaseModel):
    """Hyperparameters of one diffusion sub-policy (saved in ``config.json``).

    ``denoising_steps`` is K (10 for vehicles, 25 for arms in the paper); ``horizon`` the
    predicted chunk length and ``n_action_steps`` how many of its actions are executed
    before sampling again. Training length: ``epochs`` when set, else as many epochs as
    give about ``training_steps`` optimizer steps (so the time does not grow with the
    number of demonstrations; the defaults train 10 demonstrations in well under a minute
    on one CPU core, see ``benchmarks/skills.py``). The optimizer is AdamW with the
    learning rate decayed along a cosine to 5 % of ``learning_rate`` over the run.
    ``observation_min_half_range`` (observation units) is the smallest half range of the
    observation normalization (:meth:`MinMaxNormalizer.fit`; 0: plain min-max).
    ``inference_threads`` is torch's intra-op thread count while sampling (``None``: torch's
    setting; 1 is fastest for one observation at a time on a small CPU).
    ``motion_lag`` (steps; 0: off) conditions the policy also on the change of the
    observation over the last ``motion_lag`` steps, ``s~_t - s~_{t - motion_lag}`` (the
    ego-motion seen in the relative poses), so that a pose visited while driving forward
    and while backing up (a path with a reversal) need not map to one averaged action; see
    :func:`lagged_observations`.
    ``layout`` is the oracle's observation layout (opaque JSON); its fingerprint is saved
    and checked on load. ``sampling_seed`` seeds the policy's own sampling generator.
    ``consensus_samples`` (1: off) is how many chunks :meth:`DiffusionSubPolicy.select_action`
    draws per observation, and ``consensus_neighbours`` how many of them it averages
    (:func:`consensus_chunk`): the chunk executed is the mean of the medoid and its nearest
    samples, so the sampler's spread within one mode shrinks while a second mode is never
    averaged in.
    """

    model_config = ConfigDict(extra="forbid")

    denoising_steps: int = Field(10, ge=1, le=1000)
    variance: Literal["posterior", "beta"] = "posterior"
    clip_sample: bool = True
    horizon: int = Field(1, ge=1)
    n_action_steps: int = Field(1, ge=1)
    hidden_dim: int = Field(128, ge=4)
    n_blocks: int = Field(3, ge=1)
    step_embedding_dim: int = Field(64, ge=4)
    epochs: int | None = Field(None, ge=1)
    training_steps: int = Field(1500, ge=1)
    batch_size: int = Field(256, ge=1)
    learning_rate: float = Field(1e-3, gt=0)
    weight_decay: float = Field(1e-6, ge=0)
    observation_min_half_range: float = Field(0.0, ge=0)
    motion_lag: int = Field(0, ge=0)
    inference_threads: int | None = Field(None, ge=1)
    sampling_seed: int = 0
    consensus_samples: int = Field(1, ge=1, le=256)
    consensus_neighbours: int = Field(1, ge=1)
    layout: dict[str, Any] = {}

    @field_validator("layout", mode="before")
    @classmethod
    def _layout_json(cls, value: Any) -> dict[str, Any]:
        return layout_as_dict(value)

    @model_validator(mode="after")
    def _chunk_fits(self) -> DiffusionPolicyConfig:
        if self.n_action_steps > self.horizon:
            raise ValueError(f"n_action_steps ({self.n_action_steps}) must not exceed horizon "
                             f"({self.horizon})")
        if self.consensus_neighbours > self.consensus_samples:
            raise ValueError(f"consensus_neighbours ({self.consensus_neighbours}) must not "
                             f"exceed consensus_samples ({self.consensus_samples})")
        return self


def consensus_chunk(chunks: np.ndarray, neighbours: int = 1,
                    scale: np.ndarray | None = None) -> np.ndarray:
    """One chunk ``(horizon, m)`` that stands for samples ``chunks (N, horizon, m)``.

    The medoid (the sample with the smallest summed Euclidean distance to the others, each
    action entry divided by ``scale (m,)``, e.g. the normalizer's half ranges, so metres
    and radians weigh alike) averaged with its ``neighbours - 1`` nearest samples. Samples
    of another mode are far from the medoid and stay out of the mean, so a multi-modal
    distribution still yields one of its modes, not the average of two.
    """
    samples = np.asarray(chunks, dtype=float)
    if samples.ndim != 3 or len(samples) == 0:
        raise PolicyError(f"consensus_chunk: expected chunks (N, horizon, m), got shape "
                          f"{samples.shape}")
    if not 1 <= neighbours <= len(samples):
        raise PolicyError(f"consensus_chunk: neighbours must be in 1..{len(samples)}, got "
                          f"{neighbours}")
    unit = np.ones(samples.shape[-1]) if scale is None else np.asarray(scale, dtype=float)
    flat = (samples / np.where(unit > 0, unit, 1.0)).reshape(len(samples), -1)
    distances = np.linalg.norm(flat[:, None, :] - flat[None, :, :], axis=-1)
    medoid = int(np.argmin(distances.sum(axis=1)))
    nearest = np.argsort(distances[medoid], kind="stable")[:neighbours]
    return samples[nearest].mean(axis=0)


class DiffusionManifest(BaseModel):
    """``config.json`` of a saved :class:`DiffusionSubPolicy`."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["bop.diffusion_sub_policy"] = DIFFUSION_FORMAT
    format_version: int = DIFFUSION_FORMAT_VERSION
    config: DiffusionPolicyConfig
    observation_dim: int = Field(ge=1)
    action_dim: int = Field(ge=1)
    layout_fingerprint: str
    training: TrainingHistory | None = None


def action_chunks(actions: np.ndarray, horizon: int) -> np.ndarray:
    """``(T, m)`` actions of one episode -> ``(T, horizon, m)`` chunks ``a[t : t + horizon]``.

    Chunks running past the episode end are padded by repeating the last action (as
    LeRobot does for its action horizon).
    """
    acts = np.asarray(actions, dtype=np.float64)
    if acts.ndim != 2 or len(acts) == 0:
        raise PolicyError(f"action_chunks: actions must be a non-empty (T, m) array, got shape "
                          f"{acts.shape}")
    index = np.minimum(np.arange(len(acts))[:, None] + np.arange(horizon)[None, :],
                       len(acts) - 1)
    return acts[index]


def chunk_episodes(observations: Sequence[np.ndarray], actions: Sequence[np.ndarray],
                   horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Training pairs from several episodes: ``(sum T, d)`` observations and
    ``(sum T, horizon, m)`` chunks that never cross an episode boundary."""
    if len(observations) != len(actions) or not observations:
        raise PolicyError(f"chunk_episodes: need as many observation as action arrays (and at "
                          f"least one), got {len(observations)} and {len(actions)}")
    obs_parts, chunk_parts = [], []
    for i, (obs, act) in enumerate(zip(observations, actions, strict=True)):
        if len(obs) != len(act):
            raise PolicyError(f"chunk_episodes: episode {i} has {len(obs)} observations but "
                              f"{len(act)} actions")
        obs_parts.append(np.asarray(obs, dtype=np.float64))
        chunk_parts.append(action_chunks(act, horizon))
    return np.concatenate(obs_parts), np.concatenate(chunk_parts)


def lagged_observations(observations: np.ndarray, lag: int) -> np.ndarray:
    """``(T, d)`` rows ``s~_{max(t - lag, 0)}`` of one episode ``(T, d)``: what the policy
    compares the current observation with (the first row stands in before the episode has
    run ``lag`` steps, as at run time)."""
    obs = np.asarray(observations, dtype=np.float64)
    if obs.ndim != 2 or len(obs) == 0:
        raise PolicyError(f"lagged_observations: observations must be a non-empty (T, d) array, "
                          f"got shape {obs.shape}")
    return obs[np.maximum(np.arange(len(obs)) - lag, 0)]


def motion_features(observations: np.ndarray, lagged: np.ndarray | None) -> np.ndarray:
    """The policy's conditioning input: ``observations (..., d)``, followed by
    ``observations - lagged`` when ``lagged`` (the same shape) is given."""
    if lagged is None:
        return observations
    return np.concatenate([observations, observations - lagged], axis=-1)


class DiffusionSubPolicy:
    """A diffusion sub-policy; a SkillPolicy (``reset``, ``select_action``, ``termination``).

    The sub-policy carries no termination condition of its own: the skill automaton pairs
    it with a :class:`~bop_core.skills.termination.TerminationPredictor`, and
    :meth:`termination` returns 0.0.
    """

    def __init__(self, config: DiffusionPolicyConfig | None = None, *, device: str = "cpu"):
        self.config = config or DiffusionPolicyConfig()
        self.schedule = DDPMSchedule(self.config.denoising_steps)
        self.device = torch.device(device)
        self.network: NoisePredictionNet | None = None
        self.observation_normalizer: MinMaxNormalizer | None = None
        self.action_normalizer: MinMaxNormalizer | None = None
        self.training_history: TrainingHistory | None = None
        self.source: Path | None = None
        self._generator = torch.Generator().manual_seed(self.config.sampling_seed)
        self._queue: deque[np.ndarray] = deque()
        self._recent: deque[np.ndarray] = deque(maxlen=self.config.motion_lag + 1)

    # -- shape -------------------------------------------------------------------------
    @property
    def observation_dim(self) -> int | None:
        """Size of one observation (the conditioning holds twice as many values with
        ``motion_lag``)."""
        if not self.observation_normalizer:
            return None
        dim = self.observation_normalizer.dim
        return dim // 2 if self.config.motion_lag else dim

    @property
    def action_dim(self) -> int | None:
        return self.action_normalizer.dim if self.action_normalizer else None

    @property
    def is_fitted(self) -> bool:
        return self.network is not None

    def _where(self) -> str:
        return f" (policy loaded from {self.source})" if self.source else ""

    def _build_network(self, observation_dim: int, action_dim: int) -> NoisePredictionNet:
        cfg = self.config
        return NoisePredictionNet(observation_dim, cfg.horizon * action_dim, cfg.hidden_dim,
                                  cfg.n_blocks, cfg.step_embedding_dim).to(self.device)

    # -- training ----------------------------------------------------------------------
    def fit(self, observations: np.ndarray, actions: np.ndarray, *, epochs: int | None = None,
            seed: int = 0, progress: bool = False,
            lagged: np.ndarray | None = None) -> TrainingHistory:
        """Train on ``observations (N, d)`` and ``actions (N, m)`` (``horizon == 1``) or
        chunks ``(N, horizon, m)`` (see :func:`chunk_episodes`) with eq. 15.

        With ``motion_lag`` the rows ``lagged (N, d)`` (:func:`lagged_observations` of each
        episode) are required. Same ``seed`` and data give the same weights. Re-fitting
        starts from scratch. Raises :class:`PolicyError` on empty, non-finite or mismatched
        arrays.
        """
        where = "DiffusionSubPolicy.fit"
        obs = check_finite_array("observations", observations, 2, where)
        if self.config.motion_lag:
            if lagged is None:
                raise PolicyError(f"{where}: motion_lag is {self.config.motion_lag}, so the "
                                  "lagged observations are needed (lagged_observations())")
            lag = check_finite_array("lagged", lagged, 2, where)
            if lag.shape != obs.shape:
                raise PolicyError(f"{where}: lagged has shape {lag.shape}, observations "
                                  f"{obs.shape}; they must pair up row by row")
            obs = motion_features(obs, lag)
        act = check_finite_array("actions", actions, (2, 3), where)
        horizon = self.config.horizon
        if act.ndim == 2:
            if horizon != 1:
                raise PolicyError(f"{where}: horizon is {horizon}, so 'actions' must be chunks "
                                  f"(N, {horizon}, m); build them with chunk_episodes()")
            act = act[:, None, :]
        if act.shape[1] != horizon:
            raise PolicyError(f"{where}: action chunks have length {act.shape[1]} but the "
                              f"config's horizon is {horizon}")
        if len(obs) != len(act):
            raise PolicyError(f"{where}: {len(obs)} observations but {len(act)} actions; they "
                              "must pair up row by row")
        n_samples, obs_dim = obs.shape
        action_dim = act.shape[2]
        cfg = self.config
        batches_per_epoch = math.ceil(n_samples / cfg.batch_size)
        if epochs is None:
            epochs = cfg.epochs or max(1, math.ceil(cfg.training_steps / batches_per_epoch))
        if epochs < 1:
            raise PolicyError(f"{where}: epochs must be >= 1, got {epochs}")

        obs_norm = MinMaxNormalizer.fit(obs, cfg.observation_min_half_range)
        act_norm = MinMaxNormalizer.fit(act)
        obs_t = torch.as_tensor(obs_norm.normalize(obs), dtype=torch.float32, device=self.device)
        act_t = torch.as_tensor(act_norm.normalize(act).reshape(n_samples, -1),
                                dtype=torch.float32, device=self.device)
        total_steps = epochs * batches_per_epoch
        losses: list[float] = []
        start = time.perf_counter()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            generator = torch.Generator().manual_seed(seed)
            network = self._build_network(obs_dim, action_dim)
            optimizer = torch.optim.AdamW(network.parameters(), lr=cfg.learning_rate,
                                          weight_decay=cfg.weight_decay)
            scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(
                optimizer, T_max=total_steps, eta_min=cfg.learning_rate * 0.05)
            network.train()
            epoch_iter = training_progress(range(epochs), progress, "diffusion sub-policy")
            for _ in epoch_iter:
                order = torch.randperm(n_samples, generator=generator).to(self.device)
                total = 0.0
                for b in range(batches_per_epoch):
                    idx = order[b * cfg.batch_size:(b + 1) * cfg.batch_size]
                    clean = act_t[idx]
                    k_index = torch.randint(0, self.schedule.steps, (len(idx),),
                                            generator=generator).to(self.device)
                    noise = torch.randn(clean.shape, generator=generator).to(self.device)
                    noisy = self.schedule.add_noise(clean, noise, k_index)
                    predicted = network(noisy, obs_t[idx], (k_index + 1).float())
                    loss = torch.nn.functional.mse_loss(predicted, noise)
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    optimizer.step()
                    scheduler.step()
                    total += float(loss.detach()) * len(idx)
                losses.append(total / n_samples)
                if hasattr(epoch_iter, "set_postfix"):
                    epoch_iter.set_postfix(loss=f"{losses[-1]:.4f}")
        network.eval()
        self.network = network
        self.observation_normalizer, self.action_normalizer = obs_norm, act_norm
        self.training_history = TrainingHistory(
            epoch_losses=losses, steps=total_steps, samples=n_samples,
            seconds=time.perf_counter() - start, seed=seed)
        self.reset()
        return self.training_history

    # -- sampling ----------------------------------------------------------------------
    def sample(self, observations: np.ndarray,
               generator: torch.Generator | int | None = None,
               lagged: np.ndarray | None = None) -> np.ndarray:
        """Sample action chunks by the reverse process (eq. 3).

        ``observations`` ``(d,)`` -> ``(horizon, m)``; ``(B, d)`` -> ``(B, horizon, m)``, in
        the units of the training actions. ``generator``: a ``torch.Generator``, an int
        seed, or ``None`` for the policy's own generator (seeded by
        ``config.sampling_seed``; successive calls continue its stream). With
        ``motion_lag``, ``lagged`` (the same shape) holds the observations ``motion_lag``
        steps earlier (``None``: the policy stands still, ``lagged = observations``).
        """
        network, obs_norm, act_norm = self._require_fitted()
        where = "DiffusionSubPolicy.sample"
        obs = check_finite_array("observation", observations, (1, 2), where)
        single = obs.ndim == 1
        obs2 = obs[None, :] if single else obs
        if obs2.shape[1] != self.observation_dim:
            raise PolicyError(
                f"{where}: observation has {obs2.shape[1]} values but the policy was trained "
                f"on {self.observation_dim}{self._where()}; build the observation with the "
                "oracle layout the policy was saved with")
        if self.config.motion_lag:
            lag2 = obs2 if lagged is None else check_finite_array(
                "lagged", lagged, (1, 2), where).reshape(obs2.shape)
            obs2 = motion_features(obs2, lag2)
        if isinstance(generator, int):
            generator = torch.Generator().manual_seed(generator)
        elif generator is None:
            generator = self._generator
        batch = obs2.shape[0]
        size = self.config.horizon * act_norm.dim
        cfg = self.config
        with torch_threads(cfg.inference_threads), torch.inference_mode():
            obs_t = torch.as_tensor(obs_norm.normalize(obs2), dtype=torch.float32,
                                    device=self.device)
            steps = self.schedule.steps
            # Conditioning of every step at once: (K * B) rows, step-major.
            step_values = torch.arange(1, steps + 1, dtype=torch.float32, device=self.device)
            films = network.film_parameters(
                obs_t.unsqueeze(0).expand(steps, batch, -1).reshape(steps * batch, -1),
                step_values.unsqueeze(1).expand(steps, batch).reshape(-1),
            ).reshape(steps, batch, -1)
            sample = torch.randn((batch, size), generator=generator).to(self.device)
            for index in reversed(range(steps)):
                predicted = network.denoise(sample, films[index])
                noise = (torch.randn((batch, size), generator=generator).to(self.device)
                         if index > 0 else None)
                sample = self.schedule.reverse_step(sample, predicted, index, noise,
                                                    cfg.variance, cfg.clip_sample)
        chunks = act_norm.unnormalize(
            sample.cpu().numpy().astype(np.float64).reshape(batch, cfg.horizon, -1))
        return chunks[0] if single else chunks

    def _require_fitted(self) -> tuple[NoisePredictionNet, MinMaxNormalizer, MinMaxNormalizer]:
        if self.network is None or self.observation_normalizer is None \
                or self.action_normalizer is None:
            raise PolicyError("DiffusionSubPolicy: the policy is not trained; call fit() or "
                              "DiffusionSubPolicy.load()")
        return self.network, self.observation_normalizer, self.action_normalizer

    def seed_sampling(self, seed: int) -> None:
        """Restart the policy's own sampling generator from ``seed``."""
        self._generator = torch.Generator().manual_seed(seed)

    # -- SkillPolicy -------------------------------------------------------------------
    def reset(self) -> None:
        """Forget queued actions of the current chunk and the recent observations (call at
        the start of each phase; :meth:`prime` then hands over the motion so far)."""
        self._queue.clear()
        self._recent.clear()

    def prime(self, history: np.ndarray) -> None:
        """Take the most recent rows of ``history (t, d)`` (oldest first) as the
        observations before the next one, e.g. those of the previous phase, so the motion
        features continue across a phase change (no-op without ``motion_lag``)."""
        if not self.config.motion_lag or len(history) == 0:
            return
        rows = check_finite_array("history", history, 2, "DiffusionSubPolicy.prime")
        self._recent.clear()
        self._recent.extend(rows[-self.config.motion_lag:])

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        """The next control-reference displacement ``(m,)`` for observation ``(d,)``."""
        observation = check_finite_array("observation", obs, 1,
                                         "DiffusionSubPolicy.select_action")
        self._recent.append(observation)
        if not self._queue:
            lagged = self._recent[0] if self.config.motion_lag else None
            count = self.config.consensus_samples
            if count == 1:
                chunk = (self.sample(observation, lagged=lagged) if lagged is not None
                         else self.sample(observation))
            else:
                batch = np.repeat(observation[None, :], count, axis=0)
                chunks = (self.sample(batch, lagged=np.repeat(lagged[None, :], count, axis=0))
                          if lagged is not None else self.sample(batch))
                chunk = consensus_chunk(chunks, self.config.consensus_neighbours,
                                        self._action_half_range())
            self._queue.extend(chunk[:self.config.n_action_steps])
        return self._queue.popleft()

    def _action_half_range(self) -> np.ndarray:
        """Half the training range of each action entry (the normalizer's scale)."""
        _, _, act_norm = self._require_fitted()
        return act_norm.center_and_half_range()[1]

    def termination(self, history: np.ndarray) -> float:
        """Always 0.0: termination is learned separately (TerminationPredictor)."""
        return 0.0

    # -- files -------------------------------------------------------------------------
    def save(self, directory: str | Path) -> Path:
        """Write ``config.json`` and ``model.safetensors`` to ``directory`` (atomically)."""
        network, obs_norm, act_norm = self._require_fitted()
        manifest = DiffusionManifest(
            config=self.config, observation_dim=obs_norm.dim, action_dim=act_norm.dim,
            layout_fingerprint=layout_fingerprint(self.config.layout),
            training=self.training_history)
        tensors: dict[str, Any] = {f"network.{k}": v for k, v in network.state_dict().items()}
        tensors.update(obs_norm.to_tensors("normalizer.observation"))
        tensors.update(act_norm.to_tensors("normalizer.action"))
        directory = Path(directory)
        with atomic_directory(directory) as tmp:
            save_tensors(tmp / WEIGHTS_FILE, tensors, {"format": DIFFUSION_FORMAT})
            write_json(tmp / CONFIG_FILE, manifest)
        return directory

    @classmethod
    def load(cls, directory: str | Path, *, expected_layout: Any = None,
             device: str = "cpu") -> DiffusionSubPolicy:
        """Load a policy written by :meth:`save`.

        ``expected_layout`` (the oracle layout the caller will build observations with)
        must have the saved fingerprint. Raises :class:`PolicyFileError` for a missing or
        corrupt file, a layout mismatch or weights that do not fit the saved config.
        """
        directory = Path(directory)
        if not directory.is_dir():
            raise PolicyFileError("policy directory does not exist", source=directory)
        config_path = directory / CONFIG_FILE
        manifest = read_manifest(config_path, DiffusionManifest, DIFFUSION_FORMAT,
                                 DIFFUSION_FORMAT_VERSION, remedy="re-save the policy")
        check_layout(manifest.config.layout, manifest.layout_fingerprint, expected_layout,
                     config_path)
        weights_path = directory / WEIGHTS_FILE
        tensors = load_tensors(weights_path)
        policy = cls(manifest.config, device=device)
        network = policy._build_network(manifest.observation_dim, manifest.action_dim)
        load_state(network, split_prefixed(tensors, "network"), weights_path)
        network.eval()
        obs_norm = MinMaxNormalizer.from_tensors(tensors, "normalizer.observation",
                                                 weights_path)
        act_norm = MinMaxNormalizer.from_tensors(tensors, "normalizer.action", weights_path)
        if obs_norm.dim != manifest.observation_dim or act_norm.dim != manifest.action_dim:
            raise PolicyFileError(
                f"normalization statistics have sizes {obs_norm.dim}/{act_norm.dim} but "
                f"config.json says observation_dim={manifest.observation_dim}, action_dim="
                f"{manifest.action_dim}; re-save the policy", source=weights_path)
        policy.network = network
        policy.observation_normalizer, policy.action_normalizer = obs_norm, act_norm
        policy.training_history = manifest.training
        policy.source = directory
        return policy

