"""What a learned skill component saves beside its weights, and how it is written.

Shared by the diffusion sub-policy, the termination predictor and the skill automaton:

- :func:`layout_fingerprint` — a stable hash of the observation layout (an opaque,
  JSON-able record from the oracle) saved with every policy and checked on load;
- :class:`MinMaxNormalizer` — per-dimension min-max statistics fitted on training data
  that map values to ``[-1, 1]`` (saved as tensors in the same safetensors file);
- :class:`TrainingHistory` — the loss curve and timing of one ``fit`` call;
- :func:`atomic_directory`, :func:`write_json`, :func:`read_manifest`,
  :func:`save_tensors`, :func:`load_tensors` — writes go to a temporary sibling and are
  renamed into place, so an interrupted save never leaves a half-written policy; reads
  turn every kind of damage into a :class:`~bop_core.errors.PolicyFileError` that names
  the file and what to do;
- :func:`training_progress` — the optional tqdm bar of a ``fit`` call.

Nothing here uses pickle: configs are JSON, tensors are safetensors.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from pydantic import BaseModel, ValidationError

from bop_core.errors import PolicyError, PolicyFileError

ManifestT = TypeVar("ManifestT", bound=BaseModel)

#: Files whose presence marks a directory as a saved skill component (safe to replace).
SAVED_MARKERS = ("config.json", "automaton.json")


def layout_as_dict(layout: Mapping[str, Any] | BaseModel | None) -> dict[str, Any]:
    """The observation layout as a plain JSON-able dict (pydantic records are dumped; the
    fields :func:`~bop_core.oracle.canonical_layout_data` leaves out at their defaults are
    left out, so layouts saved before those fields existed match).

    Raises :class:`PolicyError` when the layout holds something JSON cannot represent.
    """
    if layout is None:
        return {}
    if isinstance(layout, BaseModel):
        data: Any = layout.model_dump(mode="json")
    else:
        data = dict(layout)
    from bop_core.oracle import canonical_layout_data

    data = canonical_layout_data(data)
    try:
        json.dumps(data, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise PolicyError(
            f"observation layout is not JSON-serializable ({exc}); pass plain lists, numbers "
            "and strings (e.g. layout.model_dump(mode='json'))"
        ) from exc
    return data


def layout_fingerprint(layout: Mapping[str, Any] | BaseModel | None) -> str:
    """SHA-256 (hex) of the canonical JSON of ``layout`` (sorted keys, no whitespace)."""
    canonical = json.dumps(layout_as_dict(layout), sort_keys=True, separators=(",", ":"),
                           allow_nan=False)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def check_layout(saved_layout: dict[str, Any], saved_fingerprint: str,
                 expected_layout: Mapping[str, Any] | BaseModel | None, source: Path) -> None:
    """Check a loaded layout against its stored fingerprint and, if given, the caller's.

    Raises :class:`PolicyFileError` when ``config.json`` was edited by hand (fingerprint
    of the stored layout differs from the stored fingerprint) or when the policy was
    trained for another observation layout than ``expected_layout``.
    """
    if layout_fingerprint(saved_layout) != saved_fingerprint:
        raise PolicyFileError(
            "field 'layout' does not match field 'layout_fingerprint' (the file was edited "
            "or damaged); re-save the policy from its training run", source=source)
    if expected_layout is None:
        return
    expected = layout_fingerprint(expected_layout)
    if expected != saved_fingerprint:
        raise PolicyFileError(
            f"observation layout mismatch: the policy was trained for layout "
            f"{saved_fingerprint[:12]} but the caller's layout is {expected[:12]}; "
            f"saved layout: {json.dumps(saved_layout, sort_keys=True)[:300]}. Retrain the "
            "policy for this operator's oracle layout or load the policy that matches it",
            source=source)


def check_finite_array(name: str, array: Any, ndim: int | tuple[int, ...],
                       where: str) -> np.ndarray:
    """``array`` as float64 with the given number of dimensions, all finite, non-empty.

    ``where`` names the step (e.g. ``"DiffusionSubPolicy.fit"``). Raises
    :class:`PolicyError` naming the array, the first offending row and what to do.
    """
    try:
        arr = np.asarray(array, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PolicyError(f"{where}: '{name}' is not a numeric array ({exc})") from exc
    allowed = (ndim,) if isinstance(ndim, int) else ndim
    if arr.ndim not in allowed:
        raise PolicyError(
            f"{where}: '{name}' must have {' or '.join(map(str, allowed))} dimensions, "
            f"got shape {arr.shape}")
    if arr.size == 0:
        raise PolicyError(f"{where}: '{name}' is empty (shape {arr.shape}); give at least one "
                          "sample (an empty demonstration cannot be learned from)")
    finite = np.isfinite(arr)
    if not finite.all():
        bad = np.argwhere(~finite)[0]
        raise PolicyError(
            f"{where}: '{name}' holds NaN or infinite values (first at index "
            f"{tuple(int(i) for i in bad)}); clean or drop those samples before training")
    return arr


class MinMaxNormalizer(BaseModel):
    """Per-dimension affine map of ``[minimum, maximum]`` onto ``[-1, 1]``.

    ``normalize(x) = (x - center) / half_range`` with ``center = (max + min) / 2`` and
    ``half_range = (max - min) / 2``; a dimension whose range is below ``1e-8`` (constant
    in the training data) gets ``half_range = 1`` so it maps to ``x - center`` (0 on the
    training data) instead of dividing by zero. Units are those of the data.
    """

    minimum: list[float]
    maximum: list[float]

    @classmethod
    def fit(cls, data: np.ndarray, min_half_range: float = 0.0) -> MinMaxNormalizer:
        """Statistics over all but the last axis of ``data`` (``(..., dim)``).

        ``min_half_range`` (data units) widens every dimension whose half range is smaller
        to ``[center - min_half_range, center + min_half_range]``: a dimension that barely
        varies in the training data (a pallet's height on the ground) is then not blown up
        to ``[-1, 1]``, so sensor noise of that size at run time stays a small input instead
        of a far out-of-distribution one. 0 keeps the plain min-max statistics.
        """
        if not min_half_range >= 0.0:
            raise PolicyError(f"MinMaxNormalizer.fit: min_half_range must be >= 0, got "
                              f"{min_half_range}")
        flat = np.asarray(data, dtype=np.float64).reshape(-1, data.shape[-1])
        lo, hi = flat.min(axis=0), flat.max(axis=0)
        if min_half_range > 0.0:
            center = (hi + lo) / 2.0
            half = np.maximum((hi - lo) / 2.0, min_half_range)
            lo, hi = center - half, center + half
        return cls(minimum=lo.tolist(), maximum=hi.tolist())

    @property
    def dim(self) -> int:
        return len(self.minimum)

    def center_and_half_range(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.asarray(self.minimum, dtype=np.float64)
        hi = np.asarray(self.maximum, dtype=np.float64)
        half = (hi - lo) / 2.0
        half = np.where(half < 1e-8, 1.0, half)
        return (hi + lo) / 2.0, half

    def normalize(self, x: np.ndarray) -> np.ndarray:
        center, half = self.center_and_half_range()
        return (np.asarray(x, dtype=np.float64) - center) / half

    def unnormalize(self, y: np.ndarray) -> np.ndarray:
        center, half = self.center_and_half_range()
        return np.asarray(y, dtype=np.float64) * half + center

    def to_tensors(self, prefix: str) -> dict[str, np.ndarray]:
        """``{prefix.minimum, prefix.maximum}`` as float64 arrays for safetensors."""
        return {f"{prefix}.minimum": np.asarray(self.minimum, dtype=np.float64),
                f"{prefix}.maximum": np.asarray(self.maximum, dtype=np.float64)}

    @classmethod
    def from_tensors(cls, tensors: Mapping[str, np.ndarray], prefix: str,
                     source: Path) -> MinMaxNormalizer:
        try:
            lo = np.asarray(tensors[f"{prefix}.minimum"], dtype=np.float64)
            hi = np.asarray(tensors[f"{prefix}.maximum"], dtype=np.float64)
        except KeyError as exc:
            raise PolicyFileError(f"tensor {exc} (normalization statistics) is missing; "
                                  "re-save the policy", source=source) from exc
        if lo.shape != hi.shape or lo.ndim != 1 or not (np.isfinite(lo).all()
                                                          and np.isfinite(hi).all()):
            raise PolicyFileError(f"normalization statistics '{prefix}' are malformed",
                                  source=source)
        return cls(minimum=lo.tolist(), maximum=hi.tolist())


class TrainingHistory(BaseModel):
    """What one ``fit`` call did: mean loss per epoch, optimizer steps, wall seconds."""

    epoch_losses: list[float]
    steps: int
    samples: int
    seconds: float
    seed: int

    @property
    def final_loss(self) -> float:
        return self.epoch_losses[-1] if self.epoch_losses else math.nan


@contextmanager
def atomic_directory(target: str | Path) -> Iterator[Path]:
    """Yield a fresh temporary sibling of ``target``; on success it replaces ``target``.

    On an exception (or Ctrl-C) the temporary directory is removed and ``target`` is left
    untouched. An existing ``target`` is only replaced when it is empty or is itself a
    saved skill component (holds ``config.json`` or ``automaton.json``); anything else
    raises :class:`PolicyFileError` so a user's directory is never deleted by mistake.
    """
    target = Path(target)
    if target.exists():
        if not target.is_dir():
            raise PolicyFileError("save target exists and is not a directory; choose another "
                                  "path", source=target)
        if any(target.iterdir()) and not any((target / m).exists() for m in SAVED_MARKERS):
            raise PolicyFileError(
                "save target is a non-empty directory that is not a saved policy; refusing "
                "to replace it, choose an empty or new directory", source=target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    backup: Path | None = None
    if target.exists():
        backup = target.parent / f".{target.name}.{uuid.uuid4().hex[:8]}.old"
        target.rename(backup)
    os.replace(tmp, target)
    if backup is not None:
        shutil.rmtree(backup, ignore_errors=True)


def write_json(path: Path, data: BaseModel | Mapping[str, Any]) -> None:
    """Write JSON to ``path`` through a temporary file and an atomic rename."""
    text = (data.model_dump_json(indent=2) if isinstance(data, BaseModel)
            else json.dumps(data, indent=2, sort_keys=True, allow_nan=False))
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    tmp.write_text(text + "\n", encoding="utf-8")
    os.replace(tmp, path)


def read_manifest(path: Path, model: type[ManifestT], expected_format: str,
                  expected_version: int | None = None, remedy: str = "") -> ManifestT:
    """Parse ``path`` (JSON) into ``model`` whose ``format`` field must be ``expected_format``
    and, when given, whose ``format_version`` must be ``expected_version``.

    Raises :class:`PolicyFileError` with the file, the line (for JSON syntax errors) or
    the offending field; ``remedy`` (e.g. "re-save the policy") ends a version message.
    """
    if not path.is_file():
        raise PolicyFileError(f"{path.name} is missing; is this a directory written by "
                              f"{expected_format}.save()?", source=path)
    text = path.read_text(encoding="utf-8")
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PolicyFileError(f"invalid JSON: {exc.msg}", source=path, line=exc.lineno) from exc
    if not isinstance(raw, dict) or raw.get("format") != expected_format:
        found = raw.get("format") if isinstance(raw, dict) else type(raw).__name__
        raise PolicyFileError(f"field 'format' is {found!r}, expected {expected_format!r}; "
                              "this file was written by another component", source=path)
    try:
        manifest = model.model_validate(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"])
        raise PolicyFileError(f"field '{field}': {first['msg']}", source=path) from exc
    if expected_version is not None and manifest.format_version != expected_version:
        raise PolicyFileError(
            f"field 'format_version' is {manifest.format_version}, this version reads "
            f"{expected_version}" + (f"; {remedy}" if remedy else ""), source=path)
    return manifest


def save_tensors(path: Path, tensors: Mapping[str, Any], metadata: dict[str, str]) -> None:
    """Write ``tensors`` (torch tensors or numpy arrays) as safetensors, atomically."""
    import torch
    from safetensors.torch import save_file

    prepared = {name: (value.detach().cpu().contiguous() if isinstance(value, torch.Tensor)
                       else torch.from_numpy(np.ascontiguousarray(value)))
                for name, value in tensors.items()}
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    save_file(prepared, str(tmp), metadata=metadata)
    os.replace(tmp, path)


def load_tensors(path: Path) -> dict[str, Any]:
    """Read a safetensors file into CPU torch tensors; damage -> :class:`PolicyFileError`."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    if not path.is_file():
        raise PolicyFileError("weights file is missing; the policy directory is incomplete, "
                              "re-save it from its training run", source=path)
    try:
        return load_file(str(path), device="cpu")
    except (SafetensorError, OSError, ValueError) as exc:
        raise PolicyFileError(f"weights file is unreadable or corrupt ({exc}); re-save it",
                              source=path) from exc


def split_prefixed(tensors: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """The entries of ``tensors`` under ``prefix.``, with the prefix removed."""
    head = prefix + "."
    return {k[len(head):]: v for k, v in tensors.items() if k.startswith(head)}


def load_state(module: Any, state: Mapping[str, Any], source: Path) -> None:
    """``module.load_state_dict(state, strict=True)``; mismatch -> :class:`PolicyFileError`."""
    try:
        module.load_state_dict(dict(state), strict=True)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        detail = " ".join(line.strip() for line in first[:3])
        raise PolicyFileError(f"weights do not match the architecture in config.json "
                              f"({detail[:400]}); re-save the policy", source=source) from exc


def training_progress(epochs: range, enabled: bool, description: str) -> Any:
    """``tqdm`` over ``epochs`` when ``enabled`` (and tqdm is installed), else ``epochs``."""
    if not enabled:
        return epochs
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return epochs
    return tqdm(epochs, desc=description, unit="epoch")


@contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Run the block with torch's intra-op thread count set to ``threads`` (restored
    afterwards; ``None`` leaves it alone).

    Batch-1 inference of the small skill networks is several times faster on one thread
    than on a busy multi-core CPU, where the threads mostly wait for each other.
    """
    if threads is None:
        yield
        return
    import torch

    previous = torch.get_num_threads()
    if previous == threads:
        yield
        return
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
