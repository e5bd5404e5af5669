"""Numpy images to what a transformers processor takes, and uniform frame sampling."""

from __future__ import annotations

from typing import Any

import numpy as np

from bop_core.errors import AnnotationError


def to_pil_rgb(image: object, field: str) -> Any:
    """A ``PIL.Image`` in RGB mode from a uint8 array (H, W), (H, W, 3) or (H, W, 4).

    Grey images are replicated to three channels; an alpha channel is dropped (not
    composited). Raises :class:`AnnotationError` naming ``field`` for anything else.
    """
    from PIL import Image

    if not isinstance(image, np.ndarray):
        raise AnnotationError(f"{field}: expected a numpy image array, got "
                              f"{type(image).__name__}")
    if image.dtype != np.uint8:
        raise AnnotationError(f"{field}: image dtype is {image.dtype}; images must be uint8 "
                              "(H, W, 3) RGB")
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4) or 0 in image.shape[:2]:
        raise AnnotationError(f"{field}: image shape is {image.shape}; expected (H, W), "
                              "(H, W, 3) or (H, W, 4) with H, W > 0")
    return Image.fromarray(np.ascontiguousarray(image[:, :, :3]))


def uniform_sample_indices(count: int, limit: int) -> list[int]:
    """At most ``limit`` indices into ``count`` items, spread uniformly, first and last kept.

    ``count <= limit`` gives every index. Indices are strictly increasing.
    """
    if limit < 1:
        raise AnnotationError(f"frame limit must be >= 1, got {limit}")
    if count <= limit:
        return list(range(count))
    if limit == 1:
        return [count // 2]
    return [round(i * (count - 1) / (limit - 1)) for i in range(limit)]
