"""A deterministic Annotator that answers from simulator ground truth, with a seeded error
model.

Simulators store the task-level state of each boundary snapshot in
``Snapshot.ground_truth["state"]`` and the demonstrated skill in
``SkillClip.ground_truth["skill"]`` (copied from ``Demonstration.ground_truth``). The
:class:`ReferenceAnnotator` answers ``same_state`` by comparing the two states and
``classify_skill`` by returning the recorded skill. Its :class:`AnnotatorErrorModel` flips
a given fraction of the answers (separately for node matching and edge labelling, e.g. the
paper's Table 1: 85 % / 98 % accuracy for Gemini 3 Flash) and reports a confidence drawn
from one interval for correct answers and another for flipped ones, so a confidence
threshold catches some errors and lets others through.

Every answer is a pure function of the seed and the content of the query (image bytes,
time, metadata and ground truth of the snapshots; the clip's demonstration id and
trajectory summary), never of the order of the calls, so a rebuilt graph sees the same
answers. ``same_state(a, b)`` and ``same_state(b, a)`` agree.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

import numpy as np
from pydantic import BaseModel, Field, ValidationError, model_validator

from bop_core.data.annotation import Judgement, Label, SkillVocabulary
from bop_core.data.demonstration import SkillClip, Snapshot
from bop_core.errors import AnnotationError

_SAME_STATE, _CLASSIFY = 1, 2


class AnnotatorErrorModel(BaseModel):
    """How often the reference annotator is wrong, and how confident it says it is.

    ``node_error`` / ``edge_error``: probability in [0, 1] that a ``same_state`` /
    ``classify_skill`` answer is flipped. Confidences are drawn uniformly from
    ``correct_confidence`` for correct answers and ``flipped_confidence`` for flipped ones
    (each a closed interval ``(low, high)`` inside [0, 1]).
    """

    node_error: float = Field(default=0.0, ge=0.0, le=1.0)
    edge_error: float = Field(default=0.0, ge=0.0, le=1.0)
    correct_confidence: tuple[float, float] = (0.8, 1.0)
    flipped_confidence: tuple[float, float] = (0.3, 0.7)
    seed: int = 0

    @model_validator(mode="after")
    def _check_intervals(self) -> AnnotatorErrorModel:
        for name in ("correct_confidence", "flipped_confidence"):
            low, high = getattr(self, name)
            if not 0.0 <= low <= high <= 1.0:
                raise ValueError(f"{name} must satisfy 0 <= low <= high <= 1, got {(low, high)}")
        return self

    @classmethod
    def paper_gemini_3_flash(cls, seed: int = 0) -> AnnotatorErrorModel:
        """The error rates of paper Table 1: 85 % node matching, 98 % edge labelling."""
        return cls(node_error=0.15, edge_error=0.02, seed=seed)


def _feed(hasher: Any, value: Any) -> None:
    """Feed a canonical byte form of ``value`` (JSON-like data and numpy arrays)."""
    if isinstance(value, np.ndarray):
        hasher.update(f"nd{value.dtype.str}{value.shape}".encode())
        hasher.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, dict):
        hasher.update(b"{")
        for key in sorted(value, key=repr):
            _feed(hasher, key)
            _feed(hasher, value[key])
        hasher.update(b"}")
    elif isinstance(value, list | tuple):
        hasher.update(b"[")
        for item in value:
            _feed(hasher, item)
        hasher.update(b"]")
    elif isinstance(value, set | frozenset):
        _feed(hasher, sorted(value, key=repr))
    else:
        hasher.update(json.dumps(value, default=repr).encode())


def snapshot_digest(snapshot: Snapshot) -> bytes:
    """A SHA-256 digest of a snapshot's image, time, metadata and ground truth."""
    hasher = hashlib.sha256()
    _feed(hasher, [snapshot.image if snapshot.image is not None else None, snapshot.time,
                   snapshot.metadata, snapshot.ground_truth])
    return hasher.digest()


class ReferenceAnnotator:
    """An Annotator backed by ground truth; see the module docstring.

    Build it with an :class:`AnnotatorErrorModel` or with that model's fields as keyword
    arguments (``ReferenceAnnotator(node_error=0.15, edge_error=0.02, seed=3)``, which is
    how ``load_backend("annotator", "reference", ...)`` calls it). Raises
    :class:`~bop_core.errors.AnnotationError` when a snapshot has no
    ``ground_truth['state']`` or a clip no ``ground_truth['skill']`` (use a VLM annotator
    for real recordings), or when the recorded skill is not in the vocabulary.
    """

    name = "reference"

    def __init__(self, error_model: AnnotatorErrorModel | None = None, *,
                 node_error: float = 0.0, edge_error: float = 0.0, seed: int = 0,
                 correct_confidence: tuple[float, float] = (0.8, 1.0),
                 flipped_confidence: tuple[float, float] = (0.3, 0.7)):
        if error_model is None:
            try:
                error_model = AnnotatorErrorModel(
                    node_error=node_error, edge_error=edge_error, seed=seed,
                    correct_confidence=correct_confidence, flipped_confidence=flipped_confidence)
            except ValidationError as exc:
                first = exc.errors()[0]
                field = ".".join(str(part) for part in first["loc"]) or "error model"
                raise AnnotationError(f"reference annotator: {field}: {first['msg']}") from exc
        self.error_model = error_model
        self._digests: dict[int, tuple[Snapshot, bytes]] = {}

    def _digest(self, snapshot: Snapshot) -> bytes:
        cached = self._digests.get(id(snapshot))
        if cached is None or cached[0] is not snapshot:
            cached = (snapshot, snapshot_digest(snapshot))
            self._digests[id(snapshot)] = cached
        return cached[1]

    def _rng(self, kind: int, digest: bytes) -> np.random.Generator:
        return np.random.default_rng([self.error_model.seed, kind,
                                      int.from_bytes(digest[:8], "little")])

    def _confidence(self, rng: np.random.Generator, flipped: bool) -> float:
        low, high = (self.error_model.flipped_confidence if flipped
                     else self.error_model.correct_confidence)
        return float(rng.uniform(low, high))

    @staticmethod
    def _state(snapshot: Snapshot, which: str) -> Any:
        if "state" not in snapshot.ground_truth:
            origin = snapshot.metadata.get("demonstration", "unknown demonstration")
            raise AnnotationError(
                f"snapshot {which} (from {origin}, time {snapshot.time} s) has no "
                "ground_truth['state']; the reference annotator only works on simulator "
                "recordings; choose a VLM annotator for real data")
        return snapshot.ground_truth["state"]

    def same_state(self, a: Snapshot, b: Snapshot, hints: str = "") -> Judgement:
        """Whether ``a`` and ``b`` show the same task-level state (``hints`` is unused)."""
        truth = self._state(a, "A") == self._state(b, "B")
        pair = b"".join(sorted((self._digest(a), self._digest(b))))
        rng = self._rng(_SAME_STATE, hashlib.sha256(pair).digest())
        flipped = bool(rng.random() < self.error_model.node_error)
        confidence = self._confidence(rng, flipped)
        note = ", flipped by the error model" if flipped else ""
        return Judgement(same=truth != flipped, confidence=confidence,
                         rationale=f"ground truth says {'same' if truth else 'different'}{note}")

    def classify_skill(self, clip: SkillClip, vocabulary: SkillVocabulary) -> Label:
        """The recorded skill of ``clip`` (or, when flipped, another vocabulary name)."""
        truth = clip.ground_truth.get("skill")
        if truth is None:
            raise AnnotationError(
                f"demonstration {clip.demonstration_id!r} has no ground_truth['skill']; the "
                "reference annotator only works on simulator recordings")
        if truth not in vocabulary.skills:
            raise AnnotationError(
                f"demonstration {clip.demonstration_id!r}: ground_truth['skill'] {truth!r} is "
                f"not in the vocabulary {vocabulary.skills}; add it to the vocabulary file")
        hasher = hashlib.sha256()
        _feed(hasher, [clip.demonstration_id, clip.trajectory_summary])
        rng = self._rng(_CLASSIFY, hasher.digest())
        others = [s for s in vocabulary.skills if s != truth]
        flipped = bool(rng.random() < self.error_model.edge_error) and bool(others)
        confidence = self._confidence(rng, flipped)
        if flipped:
            answer = others[int(rng.integers(len(others)))]
            return Label(name=answer, confidence=confidence,
                         rationale=f"ground truth {truth!r}, flipped by the error model")
        return Label(name=truth, confidence=confidence, rationale="ground truth")
