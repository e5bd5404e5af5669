"""Free answers: greedy generation of a short reply, with each token's probability."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from bop_core.errors import AnnotationError
from bop_vlm_local.loading import LoadedVLM


@dataclass(frozen=True)
class GeneratedAnswer:
    """A greedy reply: its tokens (the stop token included when one was produced), the
    natural-log probability of each under the model, the decoded text (special tokens
    removed) and whether it ended with a stop token rather than at the length limit."""

    token_ids: tuple[int, ...]
    log_probs: tuple[float, ...]
    text: str
    stopped: bool

    @property
    def probability(self) -> float:
        """Joint probability of the generated tokens (0 when none or not finite)."""
        total = sum(self.log_probs)
        return math.exp(total) if self.log_probs and math.isfinite(total) else 0.0


def generate_answer(vlm: LoadedVLM, inputs: dict[str, Any], stop_token_ids: list[int],
                    max_new_tokens: int) -> GeneratedAnswer:
    """Greedy-decode at most ``max_new_tokens`` tokens after the prompt ``inputs``.

    Generation stops at the first of ``stop_token_ids``. The probabilities come from the
    model's raw logits (no sampling, no logits processors). Raises
    :class:`AnnotationError` when generation fails.
    """
    import torch
    from transformers import GenerationConfig

    pad = getattr(vlm.tokenizer, "pad_token_id", None)
    config = GenerationConfig(max_new_tokens=max_new_tokens, do_sample=False,
                              eos_token_id=list(stop_token_ids) or None,
                              pad_token_id=pad if pad is not None else
                              (stop_token_ids[0] if stop_token_ids else None),
                              output_logits=True, return_dict_in_generate=True)
    try:
        with torch.inference_mode():
            output = vlm.model.generate(**inputs, generation_config=config)
    except Exception as exc:  # CUDA OOM, model-specific generation errors, ...
        raise AnnotationError(f"vlm-local: generation with {vlm.source!r} failed: "
                              f"{type(exc).__name__}: {exc}; try fewer max_frames or "
                              "device='cpu'") from exc
    prompt_length = inputs["input_ids"].shape[1]
    new_ids = [int(t) for t in output.sequences[0, prompt_length:].tolist()]
    log_probs: list[float] = []
    kept: list[int] = []
    stopped = False
    for token, step_logits in zip(new_ids, output.logits, strict=False):
        distribution = torch.log_softmax(step_logits[0].float(), dim=-1)
        kept.append(token)
        log_probs.append(float(distribution[token]))
        if token in stop_token_ids:
            stopped = True
            break
    content = kept[:-1] if stopped else kept
    text = vlm.tokenizer.decode(content, skip_special_tokens=True)
    return GeneratedAnswer(token_ids=tuple(kept), log_probs=tuple(log_probs), text=text,
                           stopped=stopped)
