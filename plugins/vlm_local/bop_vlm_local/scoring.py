"""Constrained answers: the token log-likelihood of every allowed answer after a prompt."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from bop_core.errors import AnnotationError
from bop_vlm_local.loading import LoadedVLM
from bop_vlm_local.model_inputs import batch_with_answers


@dataclass(frozen=True)
class OptionScore:
    """One allowed answer: its text, its tokens (end-of-answer token included) and the
    natural-log likelihood of those tokens after the prompt."""

    option: str
    token_ids: tuple[int, ...]
    log_likelihood: float

    @property
    def mean_log_likelihood(self) -> float:
        return self.log_likelihood / len(self.token_ids)


@dataclass(frozen=True)
class OptionScores:
    """The scores of all allowed answers of one query, in the order they were given."""

    scores: tuple[OptionScore, ...]
    length_normalized: bool = False

    def _values(self) -> np.ndarray:
        return np.array([s.mean_log_likelihood if self.length_normalized else s.log_likelihood
                         for s in self.scores], dtype=float)

    @property
    def finite(self) -> bool:
        """Whether every score is a finite number (a NaN/inf forward pass is malformed)."""
        return bool(np.all(np.isfinite(self._values())))

    def posterior(self) -> dict[str, float]:
        """option -> probability among the options (softmax of the scores); all zero when
        a score is not finite."""
        values = self._values()
        if not np.all(np.isfinite(values)):
            return {s.option: 0.0 for s in self.scores}
        weights = np.exp(values - values.max())
        weights /= weights.sum()
        return {s.option: float(w) for s, w in zip(self.scores, weights, strict=True)}

    def best(self) -> str:
        """The highest-scoring option (the first on ties; the first option if malformed)."""
        values = self._values()
        if not np.all(np.isfinite(values)):
            return self.scores[0].option
        return self.scores[int(np.argmax(values))].option

    def indistinguishable(self, option: str) -> list[str]:
        """Other options with exactly the same tokens as ``option`` (the tokenizer cannot
        tell them apart, so neither can the model)."""
        tokens = next(s.token_ids for s in self.scores if s.option == option)
        return [s.option for s in self.scores if s.option != option and s.token_ids == tokens]

    def option_mass(self) -> float:
        """Total probability the model gives to the options among all continuations."""
        return float(sum(math.exp(s.log_likelihood) for s in self.scores
                         if math.isfinite(s.log_likelihood)))


def _forward_log_likelihoods(vlm: LoadedVLM, inputs: dict[str, Any],
                             answers: list[list[int]]) -> list[float]:
    import torch

    batch = batch_with_answers(inputs, answers)
    length = len(answers[0])
    extra: dict[str, Any] = {"logits_to_keep": length + 1} if vlm.accepts_logits_to_keep else {}
    with torch.inference_mode():
        output = vlm.model(**batch, **extra)
    logits = output.logits[:, -(length + 1):-1, :].float()
    if logits.shape[1] != length:
        raise AnnotationError(f"vlm-local: {vlm.source!r} returned logits of shape "
                              f"{tuple(output.logits.shape)}; expected at least {length + 1} "
                              "positions")
    targets = batch["input_ids"][:, -length:].to(logits.device)
    log_probs = torch.log_softmax(logits, dim=-1).gather(-1, targets.unsqueeze(-1)).squeeze(-1)
    return [float(v) for v in log_probs.sum(dim=1).cpu()]


def score_options(vlm: LoadedVLM, inputs: dict[str, Any], options: dict[str, list[int]],
                  batch_size: int = 4, length_normalized: bool = False) -> OptionScores:
    """Score each option (text -> its answer tokens) as a continuation of the prompt.

    ``inputs`` are :func:`~bop_vlm_local.model_inputs.encode_prompt` outputs. Options of
    equal token length share forward passes, at most ``batch_size`` per pass; nothing is
    padded, so every score equals that of the prompt + option run alone. Raises
    :class:`AnnotationError` when an option has no tokens or the forward pass fails.
    """
    for option, ids in options.items():
        if not ids:
            raise AnnotationError(f"vlm-local: answer option {option!r} has no tokens")
    by_length: dict[int, list[str]] = {}
    for option, ids in options.items():
        by_length.setdefault(len(ids), []).append(option)
    values: dict[str, float] = {}
    for group in by_length.values():
        for start in range(0, len(group), batch_size):
            chunk = group[start:start + batch_size]
            try:
                scores = _forward_log_likelihoods(vlm, inputs, [options[o] for o in chunk])
            except AnnotationError:
                raise
            except Exception as exc:  # CUDA OOM, shape mismatches inside the model, ...
                raise AnnotationError(f"vlm-local: forward pass of {vlm.source!r} failed while "
                                      f"scoring {chunk}: {type(exc).__name__}: {exc}; try a "
                                      "smaller option_batch_size, fewer max_frames or "
                                      "device='cpu'") from exc
            values.update(zip(chunk, scores, strict=True))
    return OptionScores(scores=tuple(OptionScore(o, tuple(options[o]), values[o])
                                     for o in options),
                        length_normalized=length_normalized)
