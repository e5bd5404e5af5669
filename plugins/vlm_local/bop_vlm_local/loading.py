"""Loading a transformers image-text-to-text model and its processor onto a device."""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bop_core.errors import AnnotationError
from bop_vlm_local.config import LocalVLMConfig


@dataclass
class LoadedVLM:
    """A model ready to query.

    ``model`` is an ``AutoModelForImageTextToText`` in eval mode on ``device`` with weights
    in ``dtype``; ``processor`` turns (text, images) into model inputs and ``tokenizer`` is
    its text tokenizer. ``chat_template`` is the override from the configuration (``None``:
    the processor's own). ``source`` is the model id or resolved directory.
    """

    model: Any
    processor: Any
    tokenizer: Any
    device: Any  # torch.device
    dtype: Any  # torch.dtype
    source: str
    chat_template: str | None
    accepts_logits_to_keep: bool


def resolve_device(name: str) -> Any:
    """The ``torch.device`` for a configured device name (see :class:`LocalVLMConfig`).

    Raises :class:`AnnotationError` when the requested accelerator is not available.
    """
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise AnnotationError(f"vlm-local: device {name!r} requested but torch sees no "
                                  "CUDA GPU; use device='cpu' (or 'auto')")
        index = int(name.split(":")[1]) if ":" in name else 0
        if index >= torch.cuda.device_count():
            raise AnnotationError(f"vlm-local: device {name!r} does not exist; torch sees "
                                  f"{torch.cuda.device_count()} GPU(s)")
    if name == "mps" and not torch.backends.mps.is_available():
        raise AnnotationError("vlm-local: device 'mps' requested but it is not available; use "
                              "device='cpu'")
    return torch.device(name)


def resolve_dtype(name: str, device: Any) -> Any:
    """The ``torch.dtype`` for a configured dtype name on ``device``."""
    import torch

    if name == "auto":
        if device.type == "cuda":
            return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        return torch.float32
    return {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}[name]


def resolve_source(model: str) -> str:
    """A local directory (resolved) or the hub model id, unchanged.

    A name that exists on disk must be a directory with a ``config.json``; a name that
    starts like a path (``/``, ``.``, ``~``) but does not exist raises
    :class:`AnnotationError` instead of being looked up on the hub.
    """
    path = Path(model).expanduser()
    if path.exists():
        if not path.is_dir() or not (path / "config.json").is_file():
            raise AnnotationError(f"vlm-local: {str(path)!r} is not a model directory (no "
                                  "config.json); give a directory written by save_pretrained "
                                  "or a hub model id")
        return str(path.resolve())
    if model.startswith(("/", ".", "~")):
        raise AnnotationError(f"vlm-local: model directory {model!r} does not exist")
    return model


def _read_chat_template(value: str | None) -> str | None:
    if value is None:
        return None
    path = Path(value).expanduser()
    if "{" not in value and path.suffix in (".jinja", ".j2", ".txt"):
        if not path.is_file():
            raise AnnotationError(f"vlm-local: chat_template file {value!r} does not exist")
        return path.read_text(encoding="utf-8")
    return value


def load_vlm(config: LocalVLMConfig) -> LoadedVLM:
    """Load ``config.model`` with ``AutoProcessor`` and ``AutoModelForImageTextToText``.

    Raises :class:`AnnotationError` (naming the model and what to do) when the directory or
    id cannot be loaded, the checkpoint is not an image-text-to-text model, its processor
    has no tokenizer, or there is no chat template (neither shipped nor configured).
    """
    from transformers import AutoModelForImageTextToText, AutoProcessor

    source = resolve_source(config.model)
    device = resolve_device(config.device)
    dtype = resolve_dtype(config.dtype, device)
    common: dict[str, Any] = {"local_files_only": config.local_files_only,
                              "trust_remote_code": config.trust_remote_code}
    if config.revision is not None:
        common["revision"] = config.revision
    hint = ("check the id or directory; offline, pass a directory written by save_pretrained "
            "or set local_files_only=True with a cached id")
    try:
        processor = AutoProcessor.from_pretrained(source, **common)
    except Exception as exc:  # transformers raises OSError, ValueError, KeyError, ...
        raise AnnotationError(f"vlm-local: cannot load the processor of {source!r}: "
                              f"{type(exc).__name__}: {exc}; {hint}") from exc
    tokenizer = getattr(processor, "tokenizer", None)
    if tokenizer is None:
        raise AnnotationError(f"vlm-local: the processor of {source!r} "
                              f"({type(processor).__name__}) has no tokenizer; an "
                              "image-text-to-text checkpoint is needed")
    chat_template = _read_chat_template(config.chat_template)
    if chat_template is None and not getattr(processor, "chat_template", None):
        raise AnnotationError(f"vlm-local: {source!r} ships no chat template; pass "
                              "chat_template=<Jinja text or .jinja file>")
    try:
        model = AutoModelForImageTextToText.from_pretrained(source, dtype=dtype, **common)
    except Exception as exc:
        raise AnnotationError(f"vlm-local: cannot load {source!r} as an image-text-to-text "
                              f"model: {type(exc).__name__}: {exc}; {hint}") from exc
    try:
        model = model.to(device)
    except RuntimeError as exc:
        raise AnnotationError(f"vlm-local: cannot move {source!r} to {device}: {exc}; try a "
                              "smaller dtype or device='cpu'") from exc
    model.eval()
    accepts = "logits_to_keep" in inspect.signature(model.forward).parameters
    return LoadedVLM(model=model, processor=processor, tokenizer=tokenizer, device=device,
                     dtype=dtype, source=source, chat_template=chat_template,
                     accepts_logits_to_keep=accepts)
