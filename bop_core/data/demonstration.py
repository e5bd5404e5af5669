"""One skill demonstration and the snapshots an annotator sees.

A demonstration is a single skill execution recorded at the control-reference level:
``actions[t]`` is the control-reference displacement commanded at ``times[t]`` (seconds
from the start), ``observations[name][t]`` the named observation channels at that time
(platform frame and units are given in ``metadata['frames']`` / ``metadata['units']``
by the platform that recorded it). ``start`` and ``end`` are the scene snapshots at the
skill boundaries (the graph nodes are built from them); ``frames`` are images sampled
uniformly over the clip for skill classification. ``ground_truth`` is only filled by
simulators (e.g. ``{"skill": "load_pallet"}`` and per-snapshot abstract states) and is
used by the reference annotator and the accuracy harness, never by learning.

On disk a demonstration is one directory (format version :data:`FORMAT_VERSION`)::

    meta.json      {"format", "format_version", "id", "num_steps", "observations" (names),
                    "metadata", "ground_truth", "start"/"end" (time, image file, metadata,
                    ground_truth), "frames" (image files)}; metadata values are tagged JSON
                    (bop_core.data.tagged_json) so tuples, sets and int keys come back as is
    arrays.npz     "times" (T,), "actions" (T, m), "observations/<name>" (T, ...)
    start.png      start snapshot image (absent when the snapshot has none)
    end.png        end snapshot image
    frames/000.png the clip frames, in order

:func:`save_demonstration` validates, writes into a hidden temporary directory next to
the target and renames it into place, so a failed save never leaves a half-written
directory and never replaces an existing one unless ``overwrite=True``.
:func:`load_demonstration` validates again and names the file and field of any problem.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import uuid
import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict

from bop_core.data.tagged_json import UnencodableValueError, decode_value, encode_value
from bop_core.errors import DemonstrationError


class Snapshot(BaseModel):
    """The scene at a skill boundary: an RGB image (H, W, 3 uint8) and metadata.

    ``ground_truth`` (simulators only) may hold ``{"state": <hashable task-level state>}``.
    """

    model_config = ConfigDict(arbitrary_types_allowed=True)
    image: np.ndarray | None = None
    time: float = 0.0
    metadata: dict = {}
    ground_truth: dict = {}


class SkillClip(BaseModel):
    """What the skill classifier sees: uniformly sampled frames and a trajectory summary."""

    model_config = ConfigDict(arbitrary_types_allowed=True)
    demonstration_id: str
    frames: list[np.ndarray] = []
    trajectory_summary: str = ""
    ground_truth: dict = {}


class Demonstration(BaseModel):
    """A single-skill trajectory of (observation, control-reference action) pairs."""

    model_config = ConfigDict(arbitrary_types_allowed=True)
    id: str
    times: np.ndarray  # (T,) seconds
    actions: np.ndarray  # (T, m) control-reference displacements
    observations: dict[str, np.ndarray] = {}  # name -> (T, d)
    start: Snapshot = Snapshot()
    end: Snapshot = Snapshot()
    frames: list[np.ndarray] = []  # images sampled uniformly over the clip
    metadata: dict = {}
    ground_truth: dict = {}

    def clip(self) -> SkillClip:
        """The classification input for this demonstration."""
        return SkillClip(demonstration_id=self.id, frames=list(self.frames),
                         trajectory_summary=self.trajectory_summary(),
                         ground_truth=dict(self.ground_truth))

    def trajectory_summary(self) -> str:
        """A short text summary of the control trajectory for the classification prompt."""
        acts = np.asarray(self.actions, dtype=float)
        if acts.size == 0:
            return "empty trajectory"
        total = acts.sum(axis=0)
        names = self.metadata.get("action_names") or [f"a{i}" for i in range(acts.shape[1])]
        duration = float(self.times[-1] - self.times[0]) if len(self.times) > 1 else 0.0
        parts = ", ".join(f"{n}: net {v:+.3f}" for n, v in zip(names, total, strict=False))
        return f"{len(acts)} steps over {duration:.1f} s; {parts}"


# --- on-disk format -------------------------------------------------------------------------

FORMAT_NAME = "bop-demonstration"
#: The on-disk format version this build writes and reads.
FORMAT_VERSION = 1
META_FILE = "meta.json"
ARRAYS_FILE = "arrays.npz"
FRAMES_DIR = "frames"
_OBSERVATION_PREFIX = "observations/"
_OBSERVATION_NAME = re.compile(r"^[A-Za-z0-9_.:+-]+$")
_DIRECTORY_ID = re.compile(r"^[A-Za-z0-9_.+-]+$")
#: PNG modes read back, with the array layout they give.
_IMAGE_MODES = {"L": 2, "RGB": 3, "RGBA": 4}


def _check_numeric(array: object, field: str, source: Path | str | None) -> np.ndarray:
    if not isinstance(array, np.ndarray):
        raise DemonstrationError(f"field {field!r} must be a numpy array, got "
                                 f"{type(array).__name__}", source)
    if not (np.issubdtype(array.dtype, np.number) or array.dtype == np.bool_) or \
            np.issubdtype(array.dtype, np.complexfloating):
        raise DemonstrationError(f"field {field!r} has dtype {array.dtype}; use a real numeric "
                                 "or bool dtype", source)
    if np.issubdtype(array.dtype, np.floating) and not np.all(np.isfinite(array)):
        bad = np.argwhere(~np.isfinite(array))[0].tolist()
        raise DemonstrationError(f"field {field!r} contains NaN or inf (first at index {bad}); "
                                 "clean or drop those samples", source)
    return array


def _check_arrays(times: object, actions: object, observations: Mapping[str, object],
                  source: Path | str | None) -> None:
    times = _check_numeric(times, "times", source)
    if times.ndim != 1:
        raise DemonstrationError(f"field 'times' must have shape (T,), got {times.shape}", source)
    if len(times) == 0:
        raise DemonstrationError("empty demonstration: field 'times' has no samples; a "
                                 "demonstration needs at least one step", source)
    if len(times) > 1 and np.any(np.diff(times) < 0):
        first = int(np.argmax(np.diff(times) < 0)) + 1
        raise DemonstrationError(f"field 'times' decreases at index {first}; times must be "
                                 "seconds from the start, non-decreasing", source)
    steps = len(times)
    actions = _check_numeric(actions, "actions", source)
    if actions.ndim != 2 or actions.shape[1] == 0:
        raise DemonstrationError(f"field 'actions' must have shape (T, m) with m >= 1, got "
                                 f"{actions.shape}", source)
    if actions.shape[0] != steps:
        raise DemonstrationError(f"length mismatch: field 'actions' has {actions.shape[0]} rows "
                                 f"but 'times' has {steps}; every array needs one row per step",
                                 source)
    for name, array in observations.items():
        field = f"observations/{name}"
        if not isinstance(name, str) or not _OBSERVATION_NAME.match(name):
            raise DemonstrationError(f"observation name {name!r} must be non-empty and use only "
                                     "letters, digits and _ . : + -", source)
        array = _check_numeric(array, field, source)
        if array.ndim == 0 or array.shape[0] != steps:
            raise DemonstrationError(f"length mismatch: field {field!r} has shape {array.shape} "
                                     f"but 'times' has {steps} steps; the first axis must be T",
                                     source)


def _check_image(image: object, field: str, source: Path | str | None) -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise DemonstrationError(f"field {field!r} must be a numpy image array, got "
                                 f"{type(image).__name__}", source)
    if image.dtype != np.uint8:
        raise DemonstrationError(f"field {field!r} has dtype {image.dtype}; images must be "
                                 "uint8 (convert with np.clip(x * 255, 0, 255).astype(np.uint8))",
                                 source)
    channels = 1 if image.ndim == 2 else (image.shape[2] if image.ndim == 3 else -1)
    if channels not in (1, 3, 4) or image.shape[0] == 0 or image.shape[1] == 0:
        raise DemonstrationError(f"field {field!r} has shape {image.shape}; expected (H, W), "
                                 "(H, W, 3) or (H, W, 4) with H, W > 0", source)
    return image


def _encode(value: Any, field: str, source: Path | str | None) -> Any:
    try:
        return encode_value(value, field)
    except UnencodableValueError as exc:
        raise DemonstrationError(f"field {exc.path}: {exc.reason}", source) from None


def validate_demonstration(demo: Demonstration, source: Path | str | None = None) -> None:
    """Check that ``demo`` can be saved and loaded back exactly.

    Raises :class:`DemonstrationError` (naming ``source`` and the field) for an empty id,
    an empty trajectory, NaN/inf or non-numeric arrays, times that go backwards, arrays
    whose first axis differs from ``len(times)``, images that are not uint8 (H, W[, 3|4]),
    non-finite snapshot times, and metadata without an exact JSON form.
    """
    if not isinstance(demo.id, str) or not demo.id.strip():
        raise DemonstrationError(f"field 'id' must be a non-empty string, got {demo.id!r}", source)
    _check_arrays(demo.times, demo.actions, demo.observations, source)
    for which, snapshot in (("start", demo.start), ("end", demo.end)):
        if snapshot.image is not None:
            _check_image(snapshot.image, f"{which}.image", source)
        if not np.isfinite(snapshot.time):
            raise DemonstrationError(f"field '{which}.time' must be finite seconds, got "
                                     f"{snapshot.time}", source)
        _encode(snapshot.metadata, f"{which}.metadata", source)
        _encode(snapshot.ground_truth, f"{which}.ground_truth", source)
    for index, frame in enumerate(demo.frames):
        _check_image(frame, f"frames[{index}]", source)
    _encode(demo.metadata, "metadata", source)
    _encode(demo.ground_truth, "ground_truth", source)


def _frame_names(count: int) -> list[str]:
    width = max(3, len(str(count - 1)))
    return [f"{FRAMES_DIR}/{i:0{width}d}.png" for i in range(count)]


def _write_png(image: np.ndarray, path: Path) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.ascontiguousarray(image)).save(path, format="PNG")


def _snapshot_meta(snapshot: Snapshot, image_name: str, source: Path) -> dict[str, Any]:
    return {"time": float(snapshot.time),
            "image": image_name if snapshot.image is not None else None,
            "metadata": _encode(snapshot.metadata, "metadata", source),
            "ground_truth": _encode(snapshot.ground_truth, "ground_truth", source)}


def save_demonstration(demo: Demonstration, directory: str | os.PathLike[str],
                       overwrite: bool = False) -> Path:
    """Write ``demo`` as the directory ``directory`` and return its path.

    The demonstration is validated first (:func:`validate_demonstration`). Files are
    written to a hidden sibling ``.<name>.partial-<hex>`` that is renamed into place;
    on any failure it is removed and an existing ``directory`` is left untouched.
    An existing ``directory`` raises :class:`DemonstrationError` unless ``overwrite``.
    """
    target = Path(directory)
    validate_demonstration(demo, source=target)
    if target.exists() and not overwrite:
        raise DemonstrationError("already exists; pass overwrite=True to replace it or choose "
                                 "another directory", target)
    if target.exists() and not target.is_dir():
        raise DemonstrationError("exists and is not a directory; remove it first", target)
    frame_names = _frame_names(len(demo.frames))
    meta = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "id": demo.id,
        "num_steps": int(len(demo.times)),
        "observations": list(demo.observations),
        "metadata": _encode(demo.metadata, "metadata", target),
        "ground_truth": _encode(demo.ground_truth, "ground_truth", target),
        "start": _snapshot_meta(demo.start, "start.png", target),
        "end": _snapshot_meta(demo.end, "end.png", target),
        "frames": frame_names,
    }
    target.parent.mkdir(parents=True, exist_ok=True)
    token = uuid.uuid4().hex[:12]
    staging = target.parent / f".{target.name}.partial-{token}"
    backup = target.parent / f".{target.name}.replaced-{token}"
    staging.mkdir()
    try:
        arrays = {"times": demo.times, "actions": demo.actions}
        arrays.update({_OBSERVATION_PREFIX + k: v for k, v in demo.observations.items()})
        with open(staging / ARRAYS_FILE, "wb") as handle:
            np.savez_compressed(handle, **arrays)  # dtypes checked: nothing to pickle
        for snapshot, name in ((demo.start, "start.png"), (demo.end, "end.png")):
            if snapshot.image is not None:
                _write_png(snapshot.image, staging / name)
        for frame, name in zip(demo.frames, frame_names, strict=True):
            _write_png(frame, staging / name)
        (staging / META_FILE).write_text(json.dumps(meta, indent=2, allow_nan=False) + "\n",
                                         encoding="utf-8")
        if target.exists():
            os.rename(target, backup)
        try:
            os.rename(staging, target)
        except BaseException:
            if backup.exists() and not target.exists():
                os.rename(backup, target)
            raise
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    shutil.rmtree(backup, ignore_errors=True)
    return target


def _member_path(directory: Path, name: object, field: str, meta_path: Path) -> Path:
    """Resolve a file named in meta.json, refusing names that leave the directory."""
    if not isinstance(name, str) or not name:
        raise DemonstrationError(f"field {field!r} must be a relative file name, got {name!r}",
                                 meta_path)
    pure = PurePosixPath(name)
    if pure.is_absolute() or ".." in pure.parts:
        raise DemonstrationError(f"field {field!r} = {name!r} must stay inside the "
                                 "demonstration directory", meta_path)
    return directory.joinpath(*pure.parts)


def _read_png(path: Path, field: str) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise DemonstrationError(f"missing image file for field {field!r}", path)
    try:
        with Image.open(path) as image:
            image.load()
            if image.format != "PNG" or image.mode not in _IMAGE_MODES:
                raise DemonstrationError(f"field {field!r}: expected an 8-bit L, RGB or RGBA "
                                         f"PNG, got {image.format} mode {image.mode}", path)
            return np.array(image)
    except (OSError, UnidentifiedImageError) as exc:
        raise DemonstrationError(f"field {field!r}: unreadable image ({exc})", path) from None


def _require(meta: dict, key: str, kind: type | tuple[type, ...], meta_path: Path,
             prefix: str = "") -> Any:
    if key not in meta:
        raise DemonstrationError(f"missing field {prefix + key!r}", meta_path)
    value = meta[key]
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise DemonstrationError(f"field {prefix + key!r} must be {names}, got "
                                 f"{type(value).__name__}", meta_path)
    return value


def _decode(data: Any, field: str, meta_path: Path) -> Any:
    try:
        return decode_value(data, field)
    except UnencodableValueError as exc:
        raise DemonstrationError(f"field {exc.path}: {exc.reason}", meta_path) from None


def _read_meta(directory: Path) -> dict:
    meta_path = directory / META_FILE
    if not meta_path.is_file():
        raise DemonstrationError(f"missing file {META_FILE}; is this a demonstration directory?",
                                 meta_path)
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise DemonstrationError(f"invalid JSON: {exc.msg}", meta_path, exc.lineno) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DemonstrationError(f"unreadable: {exc}", meta_path) from None
    if not isinstance(meta, dict):
        raise DemonstrationError("top level must be a JSON object", meta_path)
    version = meta.get("format_version")
    if version is None:
        raise DemonstrationError("missing field 'format_version'", meta_path)
    if version != FORMAT_VERSION or meta.get("format", FORMAT_NAME) != FORMAT_NAME:
        raise DemonstrationError(f"unknown format {meta.get('format')!r} version {version!r}; "
                                 f"this build reads {FORMAT_NAME!r} version {FORMAT_VERSION} "
                                 "(upgrade build-on-priors or re-export the data)", meta_path)
    return meta


def _read_arrays(directory: Path, observation_names: list[str]) -> dict[str, np.ndarray]:
    arrays_path = directory / ARRAYS_FILE
    if not arrays_path.is_file():
        raise DemonstrationError(f"missing file {ARRAYS_FILE}", arrays_path)
    try:
        with np.load(arrays_path, allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise DemonstrationError(f"unreadable array archive: {exc}", arrays_path) from None
    expected = {"times", "actions", *(_OBSERVATION_PREFIX + n for n in observation_names)}
    missing = sorted(expected - set(arrays))
    extra = sorted(set(arrays) - expected)
    if missing:
        raise DemonstrationError(f"missing fields {missing} (meta.json lists observations "
                                 f"{observation_names})", arrays_path)
    if extra:
        raise DemonstrationError(f"unexpected fields {extra}; meta.json lists observations "
                                 f"{observation_names}", arrays_path)
    return arrays


def _read_snapshot(directory: Path, meta: dict, which: str, meta_path: Path) -> Snapshot:
    entry = _require(meta, which, dict, meta_path)
    prefix = f"{which}."
    time = _require(entry, "time", (int, float), meta_path, prefix)
    image_name = entry.get("image")
    image = None
    if image_name is not None:
        path = _member_path(directory, image_name, f"{which}.image", meta_path)
        image = _read_png(path, f"{which}.image")
    return Snapshot(image=image, time=float(time),
                    metadata=_decode(_require(entry, "metadata", dict, meta_path, prefix),
                                     f"{which}.metadata", meta_path),
                    ground_truth=_decode(_require(entry, "ground_truth", dict, meta_path, prefix),
                                         f"{which}.ground_truth", meta_path))


def load_demonstration(directory: str | os.PathLike[str]) -> Demonstration:
    """Read the demonstration directory written by :func:`save_demonstration`.

    Raises :class:`DemonstrationError` naming the file (and line for JSON syntax) and the
    field for: a missing directory or file, an unknown format version, malformed
    meta.json fields, missing or unexpected arrays, NaN/inf, an empty trajectory, length
    mismatches between times, actions and observations, and unreadable images.
    """
    root = Path(directory)
    if not root.is_dir():
        raise DemonstrationError("not a demonstration directory (does not exist or is a file)",
                                 root)
    meta_path = root / META_FILE
    meta = _read_meta(root)
    demo_id = _require(meta, "id", str, meta_path)
    num_steps = _require(meta, "num_steps", int, meta_path)
    names = _require(meta, "observations", list, meta_path)
    frame_names = _require(meta, "frames", list, meta_path)
    arrays_path = root / ARRAYS_FILE
    arrays = _read_arrays(root, names)
    observations = {n: arrays[_OBSERVATION_PREFIX + n] for n in names}
    _check_arrays(arrays["times"], arrays["actions"], observations, arrays_path)
    if len(arrays["times"]) != num_steps:
        raise DemonstrationError(f"field 'num_steps' is {num_steps} but {ARRAYS_FILE} holds "
                                 f"{len(arrays['times'])} steps", meta_path)
    frames = [_read_png(_member_path(root, name, f"frames[{i}]", meta_path), f"frames[{i}]")
              for i, name in enumerate(frame_names)]
    demo = Demonstration(
        id=demo_id, times=arrays["times"], actions=arrays["actions"], observations=observations,
        start=_read_snapshot(root, meta, "start", meta_path),
        end=_read_snapshot(root, meta, "end", meta_path),
        frames=frames,
        metadata=_decode(_require(meta, "metadata", dict, meta_path), "metadata", meta_path),
        ground_truth=_decode(_require(meta, "ground_truth", dict, meta_path), "ground_truth",
                             meta_path))
    validate_demonstration(demo, source=root)
    return demo


def load_demonstrations(root: str | os.PathLike[str]) -> list[Demonstration]:
    """Every demonstration directory directly under ``root``, sorted by directory name.

    Hidden entries (names starting with ``.``, e.g. an interrupted save) are skipped; any
    other subdirectory must be a valid demonstration. Raises :class:`DemonstrationError`
    when ``root`` is not a directory, holds no demonstrations, or two directories share an
    id.
    """
    base = Path(root)
    if not base.is_dir():
        raise DemonstrationError("demonstration root is not a directory", base)
    directories = sorted(p for p in base.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not directories:
        raise DemonstrationError("no demonstration directories found (expected one "
                                 f"subdirectory per demonstration, each with {META_FILE})", base)
    demos: list[Demonstration] = []
    seen: dict[str, Path] = {}
    for path in directories:
        demo = load_demonstration(path)
        if demo.id in seen:
            raise DemonstrationError(f"demonstration id {demo.id!r} is also used by "
                                     f"{seen[demo.id]}; ids must be unique", path)
        seen[demo.id] = path
        demos.append(demo)
    return demos


def save_demonstrations(demos: Iterable[Demonstration], root: str | os.PathLike[str],
                        overwrite: bool = False) -> list[Path]:
    """Save each demonstration as ``root/<id>`` (ids must be usable as directory names).

    Each directory is written atomically; all ids are checked before anything is written.
    """
    base = Path(root)
    items = list(demos)
    ids = [d.id for d in items]
    for demo_id in ids:
        if not isinstance(demo_id, str) or not _DIRECTORY_ID.match(demo_id) or \
                demo_id.startswith("."):
            raise DemonstrationError(f"demonstration id {demo_id!r} is not usable as a directory "
                                     "name; use letters, digits and _ . + - only", base)
    duplicates = sorted({i for i in ids if ids.count(i) > 1})
    if duplicates:
        raise DemonstrationError(f"duplicate demonstration ids {duplicates}", base)
    return [save_demonstration(d, base / d.id, overwrite=overwrite) for d in items]
