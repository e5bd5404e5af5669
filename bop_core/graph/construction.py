"""Incremental construction of the transition graph from demonstrations (paper 4.3.1).

For each demonstration, in the order given:

1. its start snapshot is compared with the representative (first) snapshot of every
   existing node through ``Annotator.same_state(new, representative, hints)``; it is
   merged into the matching node with the highest confidence (ties: lowest node id) or, if
   no node matches, becomes a new node;
2. its end snapshot is placed the same way, the start's node included;
3. the clip is labelled with ``Annotator.classify_skill(clip, vocabulary)``;
4. the edge ``start node -label-> end node`` is added, supported by the demonstration,
   with the label's confidence.

A judgement whose confidence is below ``confidence_threshold`` is not used: it becomes a
pending item of the review queue (:mod:`bop_core.graph.review`) and, if it matters, the
demonstration is held back - none of its snapshots or its edge enter the graph - until a
human decides. A low-confidence ``same_state`` judgement matters only when no confident
match exists. Self-loops (end judged the same state as start) and labels outside the
vocabulary always go to review. A human decision, once recorded, overrides the annotator
for that question whatever its confidence; a confirmed self-loop adds no edge (status
``no_state_change``).

Construction is a deterministic replay: given the same answers (kept in an
:class:`~bop_core.graph.review.AnnotationLog`) and decisions, the same demonstrations give
the same graph, which is how :func:`apply_review_decisions` rebuilds it.

Node metadata: ``representative`` (snapshot reference ``"<demo id>:<start|end>"``),
``image`` (its PNG path relative to the run directory, when it has an image),
``members`` (one record per merged snapshot: ``snapshot``, ``demonstration``,
``boundary``, ``time`` in seconds, ``image``) and ``ground_truth_state`` (the
representative's ``ground_truth['state']`` as JSON data, when the recording has one).
``GraphNode.snapshots`` lists the merged snapshot references.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np
from pydantic import BaseModel

from bop_core.data.annotation import Judgement, Label, SkillVocabulary
from bop_core.data.demonstration import Demonstration, SkillClip, Snapshot
from bop_core.errors import AnnotationError, DemonstrationError, InputFormatError
from bop_core.graph.io import snapshot_image_path
from bop_core.graph.model import TransitionGraph
from bop_core.graph.review import (
    DIFFERENT,
    SAME,
    AnnotationLog,
    AnnotationRecord,
    ReviewItem,
    ReviewQueue,
    classify_item_id,
    same_state_item_id,
)


class GraphAnnotator(Protocol):
    """The two calls of :class:`bop_core.protocols.Annotator` that construction uses."""

    def same_state(self, a: Snapshot, b: Snapshot, hints: str) -> Judgement: ...

    def classify_skill(self, clip: SkillClip, vocabulary: SkillVocabulary) -> Label: ...


AddStatus = Literal["added", "held_for_review", "no_state_change"]


class AddResult(BaseModel):
    """What :meth:`GraphBuilder.add_demonstration` did with one demonstration.

    ``source`` / ``target`` / ``label`` are set when the demonstration entered the graph;
    ``pending`` lists the review item ids that hold it back; ``queries`` counts annotator
    calls made (answers found in the annotation log are not counted).
    """

    demonstration: str
    status: AddStatus
    source: int | None = None
    target: int | None = None
    label: str | None = None
    confidence: float | None = None
    new_nodes: list[int] = []
    pending: list[str] = []
    queries: int = 0


def jsonable(value: Any) -> Any:
    """``value`` as JSON data: tuples to lists, sets to sorted lists, numpy to Python."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, set | frozenset):
        return sorted((jsonable(v) for v in value), key=repr)
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    if value is None or isinstance(value, str | int | float | bool):
        return value
    return repr(value)


@dataclass
class _Candidate:
    node: int
    ref: str
    snapshot: Snapshot


@dataclass
class _Placement:
    node: int | None  # None: unresolved (waiting for review)
    new: bool = False
    via: str | None = None  # item id of the judgement that matched, None for a new node
    via_human: bool = False
    via_answer: AnnotationRecord | None = None


class GraphBuilder:
    """Builds a :class:`TransitionGraph` one demonstration at a time (module docstring).

    ``decisions``: a review queue whose decided items override the annotator.
    ``annotation_log``: answers to reuse and to extend (a fresh log when None).
    """

    def __init__(self, annotator: GraphAnnotator, vocabulary: SkillVocabulary,
                 confidence_threshold: float = 0.6, *, decisions: ReviewQueue | None = None,
                 annotation_log: AnnotationLog | None = None, name: str = "graph"):
        if not 0.0 <= confidence_threshold <= 1.0:
            raise InputFormatError(f"confidence_threshold must be in [0, 1], got "
                                   f"{confidence_threshold}")
        self.annotator = annotator
        self.vocabulary = vocabulary
        self.confidence_threshold = confidence_threshold
        self.annotation_log = annotation_log if annotation_log is not None else AnnotationLog(
            annotator=getattr(annotator, "name", type(annotator).__name__))
        self.results: list[AddResult] = []
        self._graph = TransitionGraph(name=name, labels=list(vocabulary.skills))
        self._previous = {item.id: item for item in (decisions.items if decisions else [])}
        self._items: dict[str, ReviewItem] = {}
        self._representatives: dict[int, tuple[str, Snapshot]] = {}
        self._demo_ids: set[str] = set()
        self._queries = 0

    @property
    def graph(self) -> TransitionGraph:
        return self._graph

    @property
    def review_queue(self) -> ReviewQueue:
        """Items asked or used by this build (in order), then earlier decided items that
        this build no longer needed (``active=False``)."""
        items = [item.model_copy(deep=True) for item in self._items.values()]
        for item_id, item in self._previous.items():
            if item_id not in self._items and item.decided:
                items.append(item.model_copy(update={"active": False}, deep=True))
        return ReviewQueue(items=items)

    # --- annotator answers --------------------------------------------------------------
    def _answer(self, item_id: str, ask: Callable[[], AnnotationRecord]) -> AnnotationRecord:
        record = self.annotation_log.records.get(item_id)
        if record is None:
            record = ask()
            self._queries += 1
            self.annotation_log.records[item_id] = record
        return record

    def _same_state(self, demo: Demonstration, boundary: str, item_id: str,
                    snapshot: Snapshot, other: Snapshot) -> AnnotationRecord:
        def ask() -> AnnotationRecord:
            try:
                judgement = self.annotator.same_state(snapshot, other, self.vocabulary.hints)
            except AnnotationError as exc:
                raise AnnotationError(f"demonstration {demo.id!r}, {boundary} snapshot: "
                                      f"{exc}") from exc
            return AnnotationRecord(kind="same_state", answer=SAME if judgement.same else DIFFERENT,
                                    confidence=judgement.confidence, rationale=judgement.rationale)

        return self._answer(item_id, ask)

    def _classify(self, demo: Demonstration) -> AnnotationRecord:
        def ask() -> AnnotationRecord:
            label = self.annotator.classify_skill(demo.clip(), self.vocabulary)
            return AnnotationRecord(kind="classify_skill", answer=label.name,
                                    confidence=label.confidence, rationale=label.rationale)

        return self._answer(classify_item_id(demo.id), ask)

    # --- review items -------------------------------------------------------------------
    def _decision(self, item_id: str) -> ReviewItem | None:
        item = self._previous.get(item_id)
        return item if item is not None and item.decided else None

    def _register(self, item: ReviewItem) -> None:
        """Add ``item`` to this build's queue, carrying over an earlier human decision."""
        previous = self._decision(item.id)
        if previous is not None:
            human = previous.resolved()
            if human not in item.choices:
                raise InputFormatError(f"review item {item.id!r}: decision {human!r} is not one "
                                       f"of {item.choices}; fix it in review.json")
            item.decide(human, decided_by=previous.decided_by or "review.json",
                        when=previous.decided_at)
        self._items[item.id] = item

    @staticmethod
    def _image(ref: str, snapshot: Snapshot) -> list[str]:
        demo_id, boundary = ref.rsplit(":", 1)
        return [snapshot_image_path(demo_id, boundary)] if snapshot.image is not None else []

    def _same_state_item(self, demo: Demonstration, ref: str, snapshot: Snapshot,
                         candidate: _Candidate, record: AnnotationRecord,
                         reason: str) -> ReviewItem:
        return ReviewItem(
            id=same_state_item_id(ref, candidate.ref), kind="same_state", reason=reason,
            demonstration=demo.id, snapshot=ref, other_snapshot=candidate.ref,
            node=candidate.node,
            images=self._image(ref, snapshot) + self._image(candidate.ref, candidate.snapshot),
            choices=[SAME, DIFFERENT], answer=record.answer, confidence=record.confidence,
            rationale=record.rationale)

    # --- placement ----------------------------------------------------------------------
    def _place(self, demo: Demonstration, boundary: str, snapshot: Snapshot,
               candidates: list[_Candidate], next_id: int) -> _Placement:
        ref = f"{demo.id}:{boundary}"
        matches: list[tuple[float, int, _Candidate, str, bool, AnnotationRecord]] = []
        uncertain: list[tuple[_Candidate, AnnotationRecord]] = []
        for candidate in candidates:
            item_id = same_state_item_id(ref, candidate.ref)
            record = self._same_state(demo, boundary, item_id, snapshot, candidate.snapshot)
            decision = self._decision(item_id)
            if decision is not None:
                self._register(self._same_state_item(demo, ref, snapshot, candidate, record,
                                                     decision.reason))
                if decision.resolved() == SAME:
                    matches.append((1.0, -candidate.node, candidate, item_id, True, record))
            elif record.confidence >= self.confidence_threshold:
                if record.answer == SAME:
                    matches.append((record.confidence, -candidate.node, candidate, item_id,
                                    False, record))
            else:
                uncertain.append((candidate, record))
        if matches:
            _, _, best, item_id, human, record = max(matches, key=lambda m: (m[0], m[1]))
            return _Placement(node=best.node, via=item_id, via_human=human, via_answer=record)
        if uncertain:
            for candidate, record in uncertain:
                self._register(self._same_state_item(demo, ref, snapshot, candidate, record,
                                                     "low_confidence"))
            return _Placement(node=None)
        return _Placement(node=next_id, new=True)

    def _label(self, demo: Demonstration) -> tuple[str | None, float]:
        record = self._classify(demo)
        item_id = classify_item_id(demo.id)
        decision = self._decision(item_id)
        unknown = record.answer not in self.vocabulary.skills
        if decision is None and not unknown and record.confidence >= self.confidence_threshold:
            return record.answer, record.confidence
        images = (self._image(f"{demo.id}:start", demo.start)
                  + self._image(f"{demo.id}:end", demo.end))
        reason = decision.reason if decision else ("unknown_label" if unknown
                                                   else "low_confidence")
        item = ReviewItem(id=item_id, kind="classify_skill", reason=reason,
                          demonstration=demo.id, images=images,
                          trajectory_summary=demo.trajectory_summary(),
                          choices=list(self.vocabulary.skills), answer=record.answer,
                          confidence=record.confidence, rationale=record.rationale)
        self._register(item)
        return (item.resolved(), 1.0) if item.decided else (None, record.confidence)

    # --- commit -------------------------------------------------------------------------
    def _attach(self, demo: Demonstration, boundary: str, snapshot: Snapshot,
                placement: _Placement) -> None:
        ref = f"{demo.id}:{boundary}"
        image = self._image(ref, snapshot)
        member = {"snapshot": ref, "demonstration": demo.id, "boundary": boundary,
                  "time": float(snapshot.time), "image": image[0] if image else None}
        if placement.new:
            metadata: dict[str, Any] = {"representative": ref,
                                        "image": image[0] if image else None,
                                        "members": []}
            if "state" in snapshot.ground_truth:
                metadata["ground_truth_state"] = jsonable(snapshot.ground_truth["state"])
            node = self._graph.add_node(placement.node, metadata=metadata)
            self._representatives[node.id] = (ref, snapshot)
        node = self._graph.nodes[placement.node]
        node.snapshots.append(ref)
        node.metadata["members"].append(member)

    def _candidates(self) -> list[_Candidate]:
        return [_Candidate(node_id, ref, snapshot)
                for node_id, (ref, snapshot) in sorted(self._representatives.items())]

    def add_demonstration(self, demo: Demonstration) -> AddResult:
        """Place the demonstration's snapshots, label it and add its edge (or hold it)."""
        if demo.id in self._demo_ids:
            raise DemonstrationError(f"demonstration id {demo.id!r} was added twice; ids must "
                                     "be unique", demo.metadata.get("path"))
        self._demo_ids.add(demo.id)
        queries_before = self._queries
        first_pending = len(self._items)
        next_id = max(self._graph.nodes, default=-1) + 1
        candidates = self._candidates()
        start = self._place(demo, "start", demo.start, candidates, next_id)
        if start.new:
            candidates.append(_Candidate(next_id, f"{demo.id}:start", demo.start))
            next_id += 1
        end = self._place(demo, "end", demo.end, candidates, next_id)
        label, confidence = self._label(demo)
        self_loop = start.node is not None and start.node == end.node
        if self_loop and not end.via_human:
            candidate = next(c for c in candidates if c.node == end.node)
            assert end.via_answer is not None
            self._register(self._same_state_item(demo, f"{demo.id}:end", demo.end, candidate,
                                                 end.via_answer, "self_loop"))
        pending = [item_id for item_id in list(self._items)[first_pending:]
                   if not self._items[item_id].decided]
        result = AddResult(demonstration=demo.id, status="held_for_review", pending=pending)
        if not pending and start.node is not None and end.node is not None and label is not None:
            self._attach(demo, "start", demo.start, start)
            self._attach(demo, "end", demo.end, end)
            result.new_nodes = [p.node for p in (start, end) if p.new and p.node is not None]
            result.source, result.target = start.node, end.node
            if self_loop:
                result.status = "no_state_change"
            else:
                self._graph.add_edge(start.node, label, end.node, confidence=confidence,
                                     demonstrations=[demo.id])
                result.status, result.label, result.confidence = "added", label, confidence
        result.queries = self._queries - queries_before
        self.results.append(result)
        return result


def build_graph(demonstrations: Iterable[Demonstration], annotator: GraphAnnotator,
                vocabulary: SkillVocabulary, confidence_threshold: float = 0.6, *,
                decisions: ReviewQueue | None = None,
                annotation_log: AnnotationLog | None = None, name: str = "graph",
                on_result: Callable[[AddResult], None] | None = None,
                ) -> tuple[TransitionGraph, ReviewQueue]:
    """Build the graph of ``demonstrations`` (in order) and the queue of open questions.

    ``on_result`` is called after each demonstration (e.g. to advance a progress bar).
    """
    builder = GraphBuilder(annotator, vocabulary, confidence_threshold, decisions=decisions,
                           annotation_log=annotation_log, name=name)
    for demo in demonstrations:
        result = builder.add_demonstration(demo)
        if on_result is not None:
            on_result(result)
    return builder.graph, builder.review_queue


def apply_review_decisions(demonstrations: Iterable[Demonstration], annotator: GraphAnnotator,
                           vocabulary: SkillVocabulary, review: ReviewQueue,
                           confidence_threshold: float = 0.6, *,
                           annotation_log: AnnotationLog | None = None, name: str = "graph",
                           on_result: Callable[[AddResult], None] | None = None,
                           ) -> tuple[TransitionGraph, ReviewQueue]:
    """Rebuild the graph with the human decisions recorded in ``review``.

    Answers found in ``annotation_log`` are reused; the annotator is only asked questions
    that the decisions newly raise (those become pending items of the returned queue).
    """
    return build_graph(demonstrations, annotator, vocabulary, confidence_threshold,
                       decisions=review, annotation_log=annotation_log, name=name,
                       on_result=on_result)
