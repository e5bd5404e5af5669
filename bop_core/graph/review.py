"""The human-review queue (``review.json``) and the log of annotator answers.

Paper section 4.3.1: an annotator judgement whose confidence is below the threshold is
routed to a human instead of the graph. Each such question becomes a :class:`ReviewItem`
in a :class:`ReviewQueue`, saved as ``review.json`` in the run directory. A user answers
it either by editing the file (set ``status`` to ``"confirmed"`` to accept the annotator's
``answer``, or to ``"overridden"`` and put one of ``choices`` into ``decision``) or through
:func:`review_interactively`, which saves the file atomically after every decision, so an
interruption loses nothing. The graph is then rebuilt from the decisions
(:func:`bop_core.graph.construction.apply_review_decisions`).

Item ids are stable across rebuilds: ``"same_state <snapshot> vs <snapshot>"`` and
``"classify_skill <demonstration>"``, where a snapshot reference is
``"<demonstration id>:start"`` or ``"<demonstration id>:end"``. For ``same_state`` items
the choices are ``"same"`` and ``"different"``; for ``classify_skill`` items the
vocabulary's skill names.

:class:`AnnotationLog` (``annotations.json``) records every annotator answer by the same
ids, so a rebuild does not ask a (slow, paid, possibly non-deterministic) VLM again.
"""

from __future__ import annotations

import enum
import json
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from bop_core.errors import InputFormatError
from bop_core.graph.io import atomic_write_text

SAME, DIFFERENT = "same", "different"

ReviewKind = Literal["same_state", "classify_skill"]
ReviewReason = Literal["low_confidence", "self_loop", "unknown_label"]
ReviewStatus = Literal["pending", "confirmed", "overridden"]

#: Why an item is in the queue, in words for the user.
REASON_TEXT: dict[str, str] = {
    "low_confidence": "the annotator's confidence is below the threshold",
    "self_loop": "the skill would end in the state it started from (a self-loop)",
    "unknown_label": "the annotator answered a name that is not in the vocabulary",
}


def same_state_item_id(snapshot: str, other: str) -> str:
    """Id of the question "does ``snapshot`` show the same state as ``other``?"."""
    return f"same_state {snapshot} vs {other}"


def classify_item_id(demonstration: str) -> str:
    """Id of the question "which skill does ``demonstration`` show?"."""
    return f"classify_skill {demonstration}"


class ReviewItem(BaseModel):
    """One question for a human.

    ``snapshot`` is the snapshot being placed and ``other_snapshot`` the representative
    (first) snapshot of the node it was compared against (``node`` is that node's id in the
    build that asked; informational). ``images`` are PNG paths relative to the run
    directory. ``answer`` / ``confidence`` / ``rationale`` are the annotator's. ``active``
    is False for a decided item the latest build no longer needed (kept, never lost).
    """

    model_config = ConfigDict(extra="forbid")

    id: str
    kind: ReviewKind
    reason: ReviewReason
    demonstration: str
    snapshot: str | None = None
    other_snapshot: str | None = None
    node: int | None = None
    images: list[str] = []
    trajectory_summary: str = ""
    choices: list[str] = Field(min_length=1)
    answer: str
    confidence: float = Field(ge=0.0, le=1.0)
    rationale: str = ""
    status: ReviewStatus = "pending"
    decision: str | None = None
    decided_by: str | None = None
    decided_at: datetime | None = None
    active: bool = True

    @model_validator(mode="after")
    def _check_decision(self) -> ReviewItem:
        if self.status == "pending" and self.decision is not None:
            raise ValueError(f"item {self.id!r} has a decision but status 'pending'; set status "
                             "to 'overridden' (or remove the decision)")
        if self.status == "overridden":
            if self.decision is None:
                raise ValueError(f"item {self.id!r} is 'overridden' but has no decision; put one "
                                 f"of {self.choices} into 'decision'")
            if self.decision not in self.choices:
                raise ValueError(f"item {self.id!r}: decision {self.decision!r} is not one of "
                                 f"{self.choices}")
        if self.status == "confirmed" and self.decision not in (None, self.answer):
            raise ValueError(f"item {self.id!r} is 'confirmed' but its decision "
                             f"{self.decision!r} differs from the answer {self.answer!r}; set "
                             "status to 'overridden' to use the decision")
        return self

    @property
    def decided(self) -> bool:
        return self.status != "pending"

    def resolved(self) -> str | None:
        """The human's answer: ``answer`` if confirmed, ``decision`` if overridden, else None."""
        if self.status == "confirmed":
            return self.answer
        if self.status == "overridden":
            return self.decision
        return None

    def decide(self, value: str, decided_by: str, when: datetime | None = None) -> None:
        """Record the human's answer ``value`` (one of ``choices``)."""
        if value not in self.choices:
            raise InputFormatError(f"review item {self.id!r}: {value!r} is not one of "
                                   f"{self.choices}")
        if value == self.answer:
            self.status, self.decision = "confirmed", None
        else:
            self.status, self.decision = "overridden", value
        self.decided_by = decided_by
        self.decided_at = when or datetime.now(UTC)


def _load_model(model: type[BaseModel], path: Path, what: str) -> BaseModel:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise InputFormatError(f"{what} file not found", path) from exc
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputFormatError(f"invalid JSON: {exc.msg} (column {exc.colno}); fix the file "
                               "or delete it to start over", path, exc.lineno) from exc
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(part) for part in first["loc"]) or "<root>"
        raise InputFormatError(f"field {field!r}: {first['msg']}", path) from exc


class ReviewQueue(BaseModel):
    """The review items of one build, in the order they were asked."""

    model_config = ConfigDict(extra="forbid")

    version: Literal[1] = 1
    items: list[ReviewItem] = []

    def get(self, item_id: str) -> ReviewItem | None:
        return next((item for item in self.items if item.id == item_id), None)

    def pending(self) -> list[ReviewItem]:
        """Items still waiting for a human, in order."""
        return [item for item in self.items if item.status == "pending"]

    def decided(self) -> list[ReviewItem]:
        return [item for item in self.items if item.decided]

    def save(self, path: str | Path) -> None:
        """Write the queue as JSON atomically."""
        atomic_write_text(path, self.model_dump_json(indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> ReviewQueue:
        """Read ``review.json``; errors name the file and the offending field."""
        queue = _load_model(cls, Path(path), "review")
        seen: set[str] = set()
        for index, item in enumerate(queue.items):
            if item.id in seen:
                raise InputFormatError(f"items[{index}]: duplicate item id {item.id!r}", path)
            seen.add(item.id)
        return queue


class AnnotationRecord(BaseModel):
    """One annotator answer: ``"same"``/``"different"`` or a skill name, and its confidence."""

    kind: ReviewKind
    answer: str
    confidence: float = Field(ge=0.0, le=1.0)
    rationale: str = ""


class AnnotationLog(BaseModel):
    """Every annotator answer of a build by question id (see the module docstring)."""

    version: Literal[1] = 1
    annotator: str = ""
    records: dict[str, AnnotationRecord] = {}

    def save(self, path: str | Path) -> None:
        atomic_write_text(path, self.model_dump_json(indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> AnnotationLog:
        return _load_model(cls, Path(path), "annotation log")


class ReviewAction(enum.Enum):
    """What a reviewer can answer instead of a choice."""

    SKIP = "skip"  # leave this item pending, go to the next
    STOP = "stop"  # leave this and all later items pending, stop asking


#: Shows one item to a human and returns one of ``item.choices`` or a :class:`ReviewAction`.
ReviewPrompt = Callable[[ReviewItem], str | ReviewAction]


def describe_item(item: ReviewItem, run_dir: str | Path | None = None) -> str:
    """A few lines that show a reviewer what is asked and which images to open."""
    root = Path(run_dir) if run_dir is not None else None
    images = [str(root / image) if root else image for image in item.images]
    lines = [f"[{item.id}]", f"why: {REASON_TEXT[item.reason]}"]
    if item.kind == "same_state":
        lines.append(f"question: do {item.snapshot} and {item.other_snapshot} (node "
                     f"{item.node}) show the SAME task-level state?")
    else:
        lines.append(f"question: which skill does demonstration {item.demonstration} show?")
        if item.trajectory_summary:
            lines.append(f"trajectory: {item.trajectory_summary}")
    if images:
        lines.append("images: " + "  ".join(images))
    lines.append(f"annotator: {item.answer!r} (confidence {item.confidence:.2f})"
                 + (f" - {item.rationale}" if item.rationale else ""))
    lines.append(f"choices: {', '.join(item.choices)}")
    return "\n".join(lines)


def review_interactively(queue: ReviewQueue, path: str | Path, ask: ReviewPrompt,
                         decided_by: str) -> int:
    """Ask ``ask`` about every pending item; save ``queue`` to ``path`` after each decision.

    Returns the number of items decided. An exception raised by ``ask`` (e.g. Ctrl-C)
    propagates; every decision made before it is already on disk.
    """
    decided = 0
    for item in queue.pending():
        answer = ask(item)
        if answer is ReviewAction.STOP:
            break
        if answer is ReviewAction.SKIP:
            continue
        item.decide(answer, decided_by=decided_by)
        queue.save(path)
        decided += 1
    return decided
