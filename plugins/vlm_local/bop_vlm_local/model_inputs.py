"""Prompt text + images -> model input tensors, and batches that append answer tokens."""

from __future__ import annotations

from typing import Any

from bop_core.errors import AnnotationError
from bop_vlm_local.loading import LoadedVLM

#: Input names holding images (never per-token, whatever their shape).
_IMAGE_KEY_WORDS = ("pixel", "image", "grid", "video", "sizes")


def encode_prompt(vlm: LoadedVLM, prompt: str, images: list[Any]) -> dict[str, Any]:
    """The processor's inputs for one prompt (batch of 1) on the model's device.

    Floating tensors (pixel values) are cast to the model's dtype. Raises
    :class:`AnnotationError` when the processor rejects the prompt or images.
    """
    try:
        encoded = vlm.processor(text=[prompt], images=images or None, return_tensors="pt")
    except Exception as exc:  # processors raise ValueError, TypeError, IndexError, ...
        raise AnnotationError(f"vlm-local: the processor of {vlm.source!r} rejected the prompt "
                              f"with {len(images)} image(s): {type(exc).__name__}: {exc}") from exc
    inputs: dict[str, Any] = {}
    for key, value in dict(encoded).items():
        if hasattr(value, "to") and hasattr(value, "is_floating_point"):
            value = value.to(vlm.device, vlm.dtype) if value.is_floating_point() \
                else value.to(vlm.device)
        inputs[key] = value
    if "input_ids" not in inputs:
        raise AnnotationError(f"vlm-local: the processor of {vlm.source!r} returned no "
                              "input_ids")
    return inputs


def _is_per_token(key: str, value: Any, length: int) -> bool:
    """(1, P, ...) inputs aligned with ``input_ids``; image inputs never are, whatever
    their shape happens to be."""
    if any(word in key for word in _IMAGE_KEY_WORDS):
        return False
    return value.dim() >= 2 and value.shape[0] == 1 and value.shape[1] == length


def batch_with_answers(inputs: dict[str, Any], answers: list[list[int]]) -> dict[str, Any]:
    """``len(answers)`` copies of the one-prompt ``inputs``, each followed by its answer.

    All answers must have the same length (no padding is used, so the result is exactly
    what each prompt + answer would give alone). Per-token inputs (shape (1, P, ...) like
    ``input_ids``: attention mask, token types, cross-attention masks) are extended over
    the answer's positions with the value at the prompt's last position (the generation
    prompt, i.e. text); position ids are dropped so that the model derives them; every
    other tensor (pixel values, image sizes, grids) is repeated along its first axis,
    which is how transformers processors lay out the images of a batch.
    """
    import torch

    if not answers or len({len(a) for a in answers}) != 1 or not answers[0]:
        raise AnnotationError("vlm-local: answers of one batch must be non-empty and of equal "
                              "length")
    prompt_ids = inputs["input_ids"]
    batch, length = len(answers), prompt_ids.shape[1]
    answer_ids = torch.tensor(answers, dtype=prompt_ids.dtype, device=prompt_ids.device)
    width = answer_ids.shape[1]
    batched: dict[str, Any] = {"input_ids": torch.cat([prompt_ids.expand(batch, -1),
                                                       answer_ids], dim=1)}
    for key, value in inputs.items():
        if key == "input_ids" or "position" in key:
            continue
        if not isinstance(value, torch.Tensor) or value.dim() == 0:
            batched[key] = value
        elif _is_per_token(key, value, length):
            tail = value[:, -1:].expand(1, width, *value.shape[2:])
            extended = torch.cat([value, tail], dim=1)
            batched[key] = extended.expand(batch, *extended.shape[1:]).contiguous()
        else:
            batched[key] = torch.cat([value] * batch, dim=0)
    return batched
