"""Transformer termination predictor ``beta_{i,j}: H_t -> [0, 1]`` (paper eqs. 16-20).

The input is the history window ``H_t = (s~_{t-W+1}, ..., s~_t)`` (``(W, d)``) of the
last ``W`` oracle observations (units and frames of the saved observation layout),
min-max normalized to ``[-1, 1]`` with statistics fitted on the training sequences.

- eq. 16: ``H0 = X W_in + P`` — a bias-free linear projection to ``d_h`` plus a learned
  positional matrix ``P`` (``(W, d_h)``);
- eq. 17: ``L`` Transformer encoder layers with ``N_h`` heads and feed-forward ``4 d_h``
  (pre-layer-norm, ReLU, causal attention mask so token ``w`` sees only ``<= w``; the
  last token sees the whole window), followed by a final layer norm;
- eq. 18: ``beta = sigmoid(W2 ReLU(W1 h_W + b1) + b2)`` on the last token;
- eq. 19: binary cross-entropy over every time step of every training sequence;
- eq. 20: positive-class weight ``gamma = T / (2 |T^| delta)`` with ``T`` the total number
  of training time steps, ``|T^|`` the number of breakpoints (contiguous positive runs of
  the labels) and ``delta`` the label window (``TerminationConfig.delta``).

Histories shorter than ``W`` (the first steps of a phase) are left-padded by repeating
their first observation, so the predictor runs from step 1 and training sees the same
padding. Termination triggers when ``beta >= tau_beta`` (``TerminationConfig.threshold``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from torch import nn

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

TERMINATION_FORMAT = "bop.termination_predictor"
TERMINATION_FORMAT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"


class TerminationConfig(BaseModel):
    """Hyperparameters of the termination predictor (defaults: the paper's values).

    ``window`` W, ``hidden_dim`` d_h, ``layers`` L, ``heads`` N_h, feed-forward
    ``ff_multiplier * hidden_dim``, ``head_hidden_dim`` the width of the MLP head (``None``
    -> ``hidden_dim``). ``delta`` is the label window in steps (used for gamma, eq. 20),
    ``threshold`` is tau_beta. Training length: ``epochs`` when set, else about
    ``training_steps`` optimizer steps of ``batch_size`` windows (AdamW, cosine decay to
    5 % of ``learning_rate``). ``observation_min_half_range`` (observation units) is the
    smallest half range of the input normalization (0: plain min-max).
    ``inference_threads`` is torch's intra-op thread count while predicting (``None``:
    torch's setting). ``layout`` is the
    oracle observation layout (opaque JSON; its fingerprint is checked on load).
    """

    model_config = ConfigDict(extra="forbid")

    window: int = Field(50, ge=1)
    hidden_dim: int = Field(128, ge=1)
    layers: int = Field(3, ge=1)
    heads: int = Field(4, ge=1)
    ff_multiplier: int = Field(4, ge=1)
    head_hidden_dim: int | None = Field(None, ge=1)
    dropout: float = Field(0.0, ge=0.0, lt=1.0)
    delta: int = Field(10, ge=1)
    threshold: float = Field(0.5, gt=0.0, lt=1.0)
    epochs: int | None = Field(None, ge=1)
    training_steps: int = Field(300, ge=1)
    batch_size: int = Field(64, ge=1)
    learning_rate: float = Field(1e-3, gt=0)
    weight_decay: float = Field(1e-4, ge=0)
    observation_min_half_range: float = Field(0.0, ge=0)
    inference_threads: int | None = Field(None, ge=1)
    layout: dict[str, Any] = {}

    @field_validator("layout", mode="before")
    @classmethod
    def _layout_json(cls, value: Any) -> dict[str, Any]:
        return layout_as_dict(value)

    @model_validator(mode="after")
    def _heads_divide(self) -> TerminationConfig:
        if self.hidden_dim % self.heads:
            raise ValueError(f"hidden_dim ({self.hidden_dim}) must be divisible by heads "
                             f"({self.heads})")
        return self


class TerminationManifest(BaseModel):
    """``config.json`` of a saved :class:`TerminationPredictor`."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["bop.termination_predictor"] = TERMINATION_FORMAT
    format_version: int = TERMINATION_FORMAT_VERSION
    config: TerminationConfig
    observation_dim: int = Field(ge=1)
    positive_weight: float
    layout_fingerprint: str
    training: TrainingHistory | None = None


class TerminationTransformer(nn.Module):
    """Eqs. 16-18: ``forward(windows (B, W, d)) -> logits (B,)`` (sigmoid gives beta)."""

    def __init__(self, observation_dim: int, config: TerminationConfig):
        super().__init__()
        d_h = config.hidden_dim
        self.input_projection = nn.Linear(observation_dim, d_h, bias=False)
        self.positional = nn.Parameter(torch.randn(config.window, d_h) * 0.02)
        layer = nn.TransformerEncoderLayer(
            d_h, config.heads, config.ff_multiplier * d_h, dropout=config.dropout,
            activation="relu", batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, config.layers, norm=nn.LayerNorm(d_h),
                                             enable_nested_tensor=False)
        head = config.head_hidden_dim or d_h
        self.head = nn.Sequential(nn.Linear(d_h, head), nn.ReLU(), nn.Linear(head, 1))
        self.register_buffer("causal_mask",
                             nn.Transformer.generate_square_subsequent_mask(config.window),
                             persistent=False)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        h = self.input_projection(windows) + self.positional
        h = self.encoder(h, mask=self.causal_mask, is_causal=True)
        return self.head(h[:, -1, :]).squeeze(-1)


def termination_labels(length: int, breakpoints: Sequence[int], delta: int) -> np.ndarray:
    """``y_t`` (``(length,)`` float 0/1): 1 within the ``delta``-step window centred on
    each breakpoint, i.e. ``t`` in ``[b - delta // 2, b - delta // 2 + delta)``, shifted
    inwards where it would leave the sequence so every window holds ``min(delta, length)``
    steps (the convention of ``bop_core.segmentation``)."""
    if length < 1 or delta < 1:
        raise PolicyError(f"termination_labels: need length >= 1 and delta >= 1, got "
                          f"{length} and {delta}")
    labels = np.zeros(length, dtype=np.float64)
    width = min(delta, length)
    for b in breakpoints:
        lo = min(max(int(b) - delta // 2, 0), length - width)
        labels[lo:lo + width] = 1.0
    return labels


def phase_termination_sequence(observations: np.ndarray, breakpoints: Sequence[int],
                               phase: int, delta: int) -> tuple[np.ndarray, np.ndarray]:
    """Training sequence ``(obs, labels)`` of phase ``phase`` of one demonstration.

    ``breakpoints`` are the interior change points ``0 < t_1 < ... < t_{J-1} < T`` (the
    first sample of each new phase, as ``bop_core.segmentation`` gives them) that split
    the demonstration ``observations (T, d)`` into half-open phases ``[t_j, t_{j+1})``
    with ``t_0 = 0`` and ``t_J = T``. The sequence starts at the phase start (the automaton
    feeds each phase its own history) and runs ``delta - delta // 2`` steps past the phase
    end, where the demonstration allows, so the whole label window is seen; the labels
    mark the ``delta``-window centred on the phase end.
    """
    obs = np.asarray(observations, dtype=np.float64)
    bounds = [int(b) for b in breakpoints]
    if obs.ndim != 2 or len(obs) == 0:
        raise PolicyError(f"phase_termination_sequence: observations must be non-empty (T, d), "
                          f"got shape {obs.shape}")
    if any(b <= 0 or b >= len(obs) for b in bounds) or bounds != sorted(set(bounds)):
        raise PolicyError(f"phase_termination_sequence: breakpoints {bounds} must be strictly "
                          f"increasing and inside (0, {len(obs)})")
    if not 0 <= phase <= len(bounds):
        raise PolicyError(f"phase_termination_sequence: phase {phase} does not exist; the "
                          f"breakpoints give {len(bounds) + 1} phases")
    start = 0 if phase == 0 else bounds[phase - 1]
    end = bounds[phase] if phase < len(bounds) else len(obs)
    stop = min(len(obs), end + delta - delta // 2)
    segment = obs[start:stop]
    return segment, termination_labels(len(segment), [end - start], delta)


def _count_events(labels: np.ndarray) -> int:
    """Number of contiguous runs of positive labels."""
    positive = labels > 0.5
    return int(positive[0]) + int(np.count_nonzero(positive[1:] & ~positive[:-1]))


class TerminationPredictor:
    """The learned termination condition of one sub-policy (eqs. 16-20).

    ``probability(history)`` is ``beta(H_t)``; ``terminated(history)`` is
    ``beta >= threshold``. Calling the predictor is ``probability``.
    """

    def __init__(self, config: TerminationConfig | None = None, *, device: str = "cpu"):
        self.config = config or TerminationConfig()
        self.device = torch.device(device)
        self.network: TerminationTransformer | None = None
        self.normalizer: MinMaxNormalizer | None = None
        self.positive_weight: float | None = None
        self.training_history: TrainingHistory | None = None
        self.source: Path | None = None

    @property
    def observation_dim(self) -> int | None:
        return self.normalizer.dim if self.normalizer else None

    @property
    def threshold(self) -> float:
        return self.config.threshold

    def _where(self) -> str:
        return f" (predictor loaded from {self.source})" if self.source else ""

    # -- training ----------------------------------------------------------------------
    def fit(self, sequences: Sequence[tuple[np.ndarray, np.ndarray]], *,
            epochs: int | None = None, seed: int = 0, progress: bool = False,
            positive_weight: float | None = None) -> TrainingHistory:
        """Train on ``(observations (T, d), labels (T,))`` sequences (labels 0/1, e.g. from
        :func:`phase_termination_sequence`).

        Every time step of every sequence is one training window (left-padded at the
        start). ``positive_weight`` overrides eq. 20's gamma. Same ``seed`` and data give
        the same weights. Raises :class:`PolicyError` on empty, non-finite or mismatched
        input, or when no label is positive.
        """
        where = "TerminationPredictor.fit"
        if not sequences:
            raise PolicyError(f"{where}: no training sequences given")
        obs_list: list[np.ndarray] = []
        label_list: list[np.ndarray] = []
        for i, item in enumerate(sequences):
            if not isinstance(item, tuple | list) or len(item) != 2:
                raise PolicyError(f"{where}: sequence {i} must be an (observations, labels) "
                                  "pair")
            obs = check_finite_array(f"sequences[{i}].observations", item[0], 2, where)
            labels = check_finite_array(f"sequences[{i}].labels", item[1], 1, where)
            if len(labels) != len(obs):
                raise PolicyError(f"{where}: sequence {i} has {len(obs)} observations but "
                                  f"{len(labels)} labels")
            if not np.isin(labels, (0.0, 1.0)).all():
                raise PolicyError(f"{where}: sequence {i} labels must be 0 or 1")
            if obs_list and obs.shape[1] != obs_list[0].shape[1]:
                raise PolicyError(f"{where}: sequence {i} has observation size {obs.shape[1]}, "
                                  f"sequence 0 has {obs_list[0].shape[1]}")
            obs_list.append(obs)
            label_list.append(labels)
        all_labels = np.concatenate(label_list)
        events = sum(_count_events(lab) for lab in label_list)
        if events == 0:
            raise PolicyError(f"{where}: no positive label in any sequence; mark the delta-"
                              "window around each phase end (termination_labels)")
        total_steps_t = len(all_labels)
        gamma = (positive_weight if positive_weight is not None
                 else total_steps_t / (2.0 * events * self.config.delta))
        if not gamma > 0:
            raise PolicyError(f"{where}: positive_weight must be > 0, got {gamma}")

        normalizer = MinMaxNormalizer.fit(np.concatenate(obs_list),
                                          self.config.observation_min_half_range)
        window = self.config.window
        padded, starts = [], []
        offset = 0
        for obs in obs_list:
            norm = normalizer.normalize(obs)
            padded.append(np.concatenate([np.repeat(norm[:1], window - 1, axis=0), norm]))
            starts.append(offset + np.arange(len(obs)))
            offset += len(obs) + window - 1
        data = torch.as_tensor(np.concatenate(padded), dtype=torch.float32, device=self.device)
        window_starts = torch.as_tensor(np.concatenate(starts), device=self.device)
        targets = torch.as_tensor(all_labels, dtype=torch.float32, device=self.device)
        offsets = torch.arange(window, device=self.device)

        cfg = self.config
        batches = math.ceil(total_steps_t / cfg.batch_size)
        if epochs is None:
            epochs = cfg.epochs or max(1, math.ceil(cfg.training_steps / batches))
        if epochs < 1:
            raise PolicyError(f"{where}: epochs must be >= 1, got {epochs}")
        losses: list[float] = []
        start = time.perf_counter()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            generator = torch.Generator().manual_seed(seed)
            network = TerminationTransformer(data.shape[1], cfg).to(self.device)
            optimizer = torch.optim.AdamW(network.parameters(), lr=cfg.learning_rate,
                                          weight_decay=cfg.weight_decay)
            scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(
                optimizer, T_max=epochs * batches, eta_min=cfg.learning_rate * 0.05)
            loss_fn = nn.BCEWithLogitsLoss(
                pos_weight=torch.tensor(gamma, dtype=torch.float32, device=self.device))
            network.train()
            epoch_iter = training_progress(range(epochs), progress, "termination predictor")
            for _ in epoch_iter:
                order = torch.randperm(total_steps_t, generator=generator).to(self.device)
                total = 0.0
                for b in range(batches):
                    idx = order[b * cfg.batch_size:(b + 1) * cfg.batch_size]
                    windows = data[window_starts[idx, None] + offsets[None, :]]
                    loss = loss_fn(network(windows), targets[idx])
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    optimizer.step()
                    scheduler.step()
                    total += float(loss.detach()) * len(idx)
                losses.append(total / total_steps_t)
                if hasattr(epoch_iter, "set_postfix"):
                    epoch_iter.set_postfix(loss=f"{losses[-1]:.4f}")
        network.eval()
        self.network, self.normalizer, self.positive_weight = network, normalizer, float(gamma)
        self.training_history = TrainingHistory(
            epoch_losses=losses, steps=epochs * batches, samples=total_steps_t,
            seconds=time.perf_counter() - start, seed=seed)
        return self.training_history

    # -- inference ---------------------------------------------------------------------
    def _require_fitted(self) -> tuple[TerminationTransformer, MinMaxNormalizer]:
        if self.network is None or self.normalizer is None:
            raise PolicyError("TerminationPredictor: not trained; call fit() or "
                              "TerminationPredictor.load()")
        return self.network, self.normalizer

    def _check_history(self, history: Any, where: str) -> np.ndarray:
        _, normalizer = self._require_fitted()
        hist = check_finite_array("history", history, 2, where)
        if hist.shape[1] != normalizer.dim:
            raise PolicyError(
                f"{where}: history rows have {hist.shape[1]} values but the predictor was "
                f"trained on {normalizer.dim}{self._where()}; build observations with the "
                "oracle layout the predictor was saved with")
        return hist

    def probabilities(self, sequence: np.ndarray) -> np.ndarray:
        """``beta(H_t)`` for every ``t`` of ``sequence (T, d)`` (``(T,)``), as if the
        sequence were fed one step at a time from its start."""
        network, normalizer = self._require_fitted()
        seq = self._check_history(sequence, "TerminationPredictor.probabilities")
        window = self.config.window
        norm = normalizer.normalize(seq)
        padded = torch.as_tensor(np.concatenate([np.repeat(norm[:1], window - 1, 0), norm]),
                                 dtype=torch.float32, device=self.device)
        index = torch.arange(len(seq))[:, None] + torch.arange(window)[None, :]
        out = []
        with torch_threads(self.config.inference_threads), torch.inference_mode():
            for chunk in torch.split(index.to(self.device), 512):
                out.append(torch.sigmoid(network(padded[chunk])).cpu())
        return torch.cat(out).numpy().astype(np.float64)

    def probability(self, history: np.ndarray) -> float:
        """``beta(H_t)`` for a history ``(t, d)`` (rows oldest first; the last ``W`` are
        used, shorter histories are left-padded with their first row)."""
        network, normalizer = self._require_fitted()
        hist = self._check_history(history, "TerminationPredictor.probability")
        window = self.config.window
        hist = hist[-window:]
        if len(hist) < window:
            hist = np.concatenate([np.repeat(hist[:1], window - len(hist), 0), hist])
        x = torch.as_tensor(normalizer.normalize(hist)[None], dtype=torch.float32,
                            device=self.device)
        with torch_threads(self.config.inference_threads), torch.inference_mode():
            return float(torch.sigmoid(network(x))[0])

    def __call__(self, history: np.ndarray) -> float:
        return self.probability(history)

    def terminated(self, history: np.ndarray) -> bool:
        """``beta(H_t) >= tau_beta``."""
        return self.probability(history) >= self.config.threshold

    # -- files -------------------------------------------------------------------------
    def save(self, directory: str | Path) -> Path:
        """Write ``config.json`` and ``model.safetensors`` to ``directory`` (atomically)."""
        network, normalizer = self._require_fitted()
        manifest = TerminationManifest(
            config=self.config, observation_dim=normalizer.dim,
            positive_weight=float(self.positive_weight or 1.0),
            layout_fingerprint=layout_fingerprint(self.config.layout),
            training=self.training_history)
        tensors: dict[str, Any] = {f"network.{k}": v for k, v in network.state_dict().items()}
        tensors.update(normalizer.to_tensors("normalizer.observation"))
        directory = Path(directory)
        with atomic_directory(directory) as tmp:
            save_tensors(tmp / WEIGHTS_FILE, tensors, {"format": TERMINATION_FORMAT})
            write_json(tmp / CONFIG_FILE, manifest)
        return directory

    @classmethod
    def load(cls, directory: str | Path, *, expected_layout: Any = None,
             device: str = "cpu") -> TerminationPredictor:
        """Load a predictor written by :meth:`save` (errors as for the diffusion policy)."""
        directory = Path(directory)
        if not directory.is_dir():
            raise PolicyFileError("termination predictor directory does not exist",
                                  source=directory)
        config_path = directory / CONFIG_FILE
        manifest = read_manifest(config_path, TerminationManifest, TERMINATION_FORMAT,
                                 TERMINATION_FORMAT_VERSION, remedy="re-save the predictor")
        check_layout(manifest.config.layout, manifest.layout_fingerprint, expected_layout,
                     config_path)
        weights_path = directory / WEIGHTS_FILE
        tensors = load_tensors(weights_path)
        predictor = cls(manifest.config, device=device)
        network = TerminationTransformer(manifest.observation_dim, manifest.config)
        load_state(network, split_prefixed(tensors, "network"), weights_path)
        normalizer = MinMaxNormalizer.from_tensors(tensors, "normalizer.observation",
                                                   weights_path)
        if normalizer.dim != manifest.observation_dim:
            raise PolicyFileError(
                f"normalization statistics have size {normalizer.dim} but config.json says "
                f"observation_dim={manifest.observation_dim}; re-save the predictor",
                source=weights_path)
        predictor.network = network.to(predictor.device).eval()
        predictor.normalizer = normalizer
        predictor.positive_weight = manifest.positive_weight
        predictor.training_history = manifest.training
        predictor.source = directory
        return predictor


class TerminationEvaluation(BaseModel):
    """Event-level precision / recall of a termination predictor within a delta-window.

    ``detections[i]`` are the steps where the predictor crossed ``threshold`` upwards in
    held-out sequence ``i``.
    """

    precision: float
    recall: float
    true_positives: int
    false_positives: int
    false_negatives: int
    breakpoints: int
    delta: int
    threshold: float
    detections: list[list[int]]


def evaluate_termination(predictor: TerminationPredictor,
                         held_out_sequences: Sequence[np.ndarray],
                         breakpoints: Sequence[Sequence[int]], delta: int) -> TerminationEvaluation:
    """Precision and recall of termination events on held-out sequences.

    Each sequence is fed step by step from its start (``probabilities``). A detection is
    an upward crossing of ``tau_beta`` (``beta_{t-1} < tau <= beta_t``, or ``beta_0 >= tau``).
    A breakpoint ``b`` is detected by the first detection with ``|t - b| <= delta``; a
    detection matching no undetected breakpoint is a false positive unless it lies within
    ``delta`` of an already detected one (a repeat of the same event, which the automaton
    never sees because it has moved on). Precision is 0 when there are breakpoints but no
    detections; recall is 1 when there are no breakpoints.
    """
    if len(held_out_sequences) != len(breakpoints):
        raise PolicyError(f"evaluate_termination: {len(held_out_sequences)} sequences but "
                          f"{len(breakpoints)} breakpoint lists")
    if delta < 0:
        raise PolicyError(f"evaluate_termination: delta must be >= 0, got {delta}")
    tau = predictor.threshold
    tp = fp = n_breaks = 0
    all_detections: list[list[int]] = []
    for seq, bps in zip(held_out_sequences, breakpoints, strict=True):
        probs = predictor.probabilities(seq)
        above = probs >= tau
        rising = np.flatnonzero(above & ~np.concatenate([[False], above[:-1]]))
        detections = [int(t) for t in rising]
        all_detections.append(detections)
        truth = sorted(int(b) for b in bps)
        n_breaks += len(truth)
        detected: set[int] = set()
        for t in detections:
            open_matches = [b for b in truth if b not in detected and abs(t - b) <= delta]
            if open_matches:
                detected.add(min(open_matches, key=lambda b: abs(t - b)))
                tp += 1
            elif not any(abs(t - b) <= delta for b in detected):
                fp += 1
    fn = n_breaks - tp
    precision = tp / (tp + fp) if tp + fp else (1.0 if n_breaks == 0 else 0.0)
    recall = tp / n_breaks if n_breaks else 1.0
    return TerminationEvaluation(precision=precision, recall=recall, true_positives=tp,
                                 false_positives=fp, false_negatives=fn, breakpoints=n_breaks,
                                 delta=delta, threshold=tau, detections=all_detections)

