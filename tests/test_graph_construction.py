"""Incremental graph construction, human review routing and rebuilds from decisions."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from bop_core.data.annotation import Judgement, Label, SkillVocabulary
from bop_core.data.demonstration import Demonstration, SkillClip, Snapshot
from bop_core.errors import AnnotationError, DemonstrationError
from bop_core.graph.construction import GraphBuilder, apply_review_decisions, build_graph
from bop_core.graph.reference_annotator import AnnotatorErrorModel, ReferenceAnnotator
from bop_core.graph.review import AnnotationLog, ReviewItem, ReviewQueue

SKILLS = ["navigate", "load", "unload"]
VOCABULARY = SkillVocabulary(skills=SKILLS, hints="pallets loaded, delivered, location")


def forklift_transitions() -> set[tuple[tuple, str, tuple]]:
    """Ground truth: (location, loaded, delivered) with two pallets, reachable from start."""
    def successors(state):
        location, loaded, delivered = state
        yield "navigate", ("dock" if location == "bay" else "bay", loaded, delivered)
        if location == "bay" and not loaded and delivered < 2:
            yield "load", (location, 1, delivered)
        if location == "dock" and loaded:
            yield "unload", (location, 0, delivered + 1)

    start = ("bay", 0, 0)
    seen, queue, transitions = {start}, deque([start]), set()
    while queue:
        state = queue.popleft()
        for skill, nxt in successors(state):
            transitions.add((state, skill, nxt))
            if nxt not in seen:
                seen.add(nxt)
                queue.append(nxt)
    return transitions


def state_image(state: tuple, rng: np.random.Generator) -> np.ndarray:
    location, loaded, delivered = state
    base = np.array([200 if location == "bay" else 40, 120 * loaded + 60, 80 * delivered + 30])
    noise = rng.integers(-15, 16, size=(6, 6, 3))
    return np.clip(base + noise, 0, 255).astype(np.uint8)


def forklift_demonstrations(per_transition: int = 2, seed: int = 0) -> list[Demonstration]:
    """Demonstrations of every true transition, in a seeded shuffled order."""
    rng = np.random.default_rng(seed)
    demos = []
    for index, (state, skill, nxt) in enumerate(sorted(forklift_transitions())):
        for repeat in range(per_transition):
            demo_id = f"demo_{index:02d}_{repeat}"
            demos.append(Demonstration(
                id=demo_id, times=np.linspace(0.0, 2.0, 5), actions=rng.normal(size=(5, 2)),
                start=Snapshot(image=state_image(state, rng), time=0.0,
                               metadata={"demonstration": demo_id},
                               ground_truth={"state": state}),
                end=Snapshot(image=state_image(nxt, rng), time=2.0,
                             metadata={"demonstration": demo_id}, ground_truth={"state": nxt}),
                ground_truth={"skill": skill}))
    order = rng.permutation(len(demos))
    return [demos[i] for i in order]


def truth_of(demos: list[Demonstration]):
    states = {}
    for demo in demos:
        states[f"{demo.id}:start"] = demo.start.ground_truth["state"]
        states[f"{demo.id}:end"] = demo.end.ground_truth["state"]
    skills = {demo.id: demo.ground_truth["skill"] for demo in demos}
    return states, skills


def oracle_answer(item: ReviewItem, demos: list[Demonstration]) -> str:
    """What a careful human answers, from the ground truth."""
    states, skills = truth_of(demos)
    if item.kind == "same_state":
        return "same" if states[item.snapshot] == states[item.other_snapshot] else "different"
    return skills[item.demonstration]


def state_level_transitions(graph) -> set[tuple]:
    state = {n: tuple(node.metadata["ground_truth_state"]) for n, node in graph.nodes.items()}
    return {(state[e.source], e.label, state[e.target]) for e in graph.edges}


def review_until_done(demos, annotator, threshold, max_rounds=20):
    log = AnnotationLog()
    graph, queue = build_graph(demos, annotator, VOCABULARY, threshold, annotation_log=log)
    rounds = 0
    while queue.pending():
        rounds += 1
        assert rounds <= max_rounds
        for item in queue.pending():
            item.decide(oracle_answer(item, demos), decided_by="oracle")
        graph, queue = apply_review_decisions(demos, annotator, VOCABULARY, queue, threshold,
                                              annotation_log=log)
    return graph, queue, rounds


class CountingAnnotator:
    """Wraps an annotator; counts calls and lets a test script particular answers."""

    name = "counting"

    def __init__(self, inner, same_overrides=None, label_overrides=None):
        self.inner = inner
        self.calls = 0
        self.same_overrides = same_overrides or {}  # (id_a, id_b) -> Judgement
        self.label_overrides = label_overrides or {}  # demo id -> Label

    def same_state(self, a: Snapshot, b: Snapshot, hints: str) -> Judgement:
        self.calls += 1
        key = (a.metadata.get("ref"), b.metadata.get("ref"))
        return self.same_overrides.get(key) or self.inner.same_state(a, b, hints)

    def classify_skill(self, clip: SkillClip, vocabulary: SkillVocabulary) -> Label:
        self.calls += 1
        return (self.label_overrides.get(clip.demonstration_id)
                or self.inner.classify_skill(clip, vocabulary))


def chain_demos() -> list[Demonstration]:
    """Three demos along s0 -load-> s1 -navigate-> s2 -unload-> s3, refs in metadata."""
    steps = [(("bay", 0, 0), "load", ("bay", 1, 0)), (("bay", 1, 0), "navigate", ("dock", 1, 0)),
             (("dock", 1, 0), "unload", ("dock", 0, 1))]
    demos = []
    for i, (state, skill, nxt) in enumerate(steps):
        demos.append(Demonstration(
            id=f"d{i}", times=np.arange(3.0), actions=np.zeros((3, 1)),
            start=Snapshot(metadata={"ref": f"d{i}:start"}, ground_truth={"state": state}),
            end=Snapshot(metadata={"ref": f"d{i}:end"}, ground_truth={"state": nxt}),
            ground_truth={"skill": skill}))
    return demos


# --- correct annotator ------------------------------------------------------------------

def test_perfect_annotator_recovers_the_true_graph():
    demos = forklift_demonstrations(per_transition=2)
    graph, queue = build_graph(demos, ReferenceAnnotator(), VOCABULARY)
    truth = forklift_transitions()
    true_states = {s for s, _, _ in truth} | {t for _, _, t in truth}
    assert len(graph.nodes) == len(true_states)
    assert len(graph.edges) == len(truth)
    assert state_level_transitions(graph) == truth
    assert queue.items == []
    assert graph.labels == SKILLS
    # every snapshot was merged into the node of its state, and every demo supports its edge
    states, skills = truth_of(demos)
    for node in graph.nodes.values():
        assert {tuple(states[ref]) for ref in node.snapshots} == {
            tuple(node.metadata["ground_truth_state"])}
    assert sum(len(node.snapshots) for node in graph.nodes.values()) == 2 * len(demos)
    for edge in graph.edges:
        assert len(edge.demonstrations) == 2
        assert all(skills[d] == edge.label for d in edge.demonstrations)


def test_node_metadata_records_members_images_and_representative():
    demos = forklift_demonstrations(per_transition=1)
    builder = GraphBuilder(ReferenceAnnotator(), VOCABULARY)
    first = builder.add_demonstration(demos[0])
    assert first.status == "added" and first.new_nodes == [0, 1]
    node = builder.graph.nodes[0]
    assert node.metadata["representative"] == f"{demos[0].id}:start"
    assert node.metadata["image"].startswith("snapshots/") and node.metadata["image"].endswith(
        "_start.png")
    assert node.metadata["members"][0]["demonstration"] == demos[0].id
    assert node.metadata["ground_truth_state"] == list(demos[0].start.ground_truth["state"])


def test_duplicate_demonstration_id_is_rejected():
    demos = forklift_demonstrations(per_transition=1)
    builder = GraphBuilder(ReferenceAnnotator(), VOCABULARY)
    builder.add_demonstration(demos[0])
    with pytest.raises(DemonstrationError, match="added twice"):
        builder.add_demonstration(demos[0])


def test_missing_ground_truth_names_the_demonstration():
    demo = chain_demos()[0]
    demo.end.ground_truth = {}
    builder = GraphBuilder(ReferenceAnnotator(), VOCABULARY)
    builder.add_demonstration(chain_demos()[1])
    with pytest.raises(AnnotationError, match="d0.*end snapshot"):
        builder.add_demonstration(demo)


# --- routing to review --------------------------------------------------------------------

def test_low_confidence_label_holds_demo_until_decided():
    demos = chain_demos()
    annotator = CountingAnnotator(ReferenceAnnotator(), label_overrides={
        "d1": Label(name="unload", confidence=0.3)})
    graph, queue = build_graph(demos, annotator, VOCABULARY, 0.6)
    assert [i.id for i in queue.pending()] == ["classify_skill d1"]
    item = queue.pending()[0]
    assert (item.answer, item.reason, item.choices) == ("unload", "low_confidence", SKILLS)
    # d1 is held: only d0's edge; d2's start is a new node (d1's end was never placed)
    assert {e.label for e in graph.edges} == {"load", "unload"}
    assert all("d1" not in e.demonstrations for e in graph.edges)
    assert not any(ref.startswith("d1:") for n in graph.nodes.values() for ref in n.snapshots)

    item.decide("navigate", decided_by="tester")
    assert item.status == "overridden"
    graph, queue = apply_review_decisions(demos, annotator, VOCABULARY, queue, 0.6)
    assert queue.pending() == []
    assert state_level_transitions(graph) == {
        (("bay", 0, 0), "load", ("bay", 1, 0)), (("bay", 1, 0), "navigate", ("dock", 1, 0)),
        (("dock", 1, 0), "unload", ("dock", 0, 1))}
    navigate = next(e for e in graph.edges if e.label == "navigate")
    assert navigate.confidence == 1.0 and navigate.demonstrations == ["d1"]
    assert queue.get("classify_skill d1").decided_by == "tester"


def test_low_confidence_match_is_not_asked_when_a_confident_match_exists():
    demos = chain_demos()
    # d1:start vs node of d0:start (different state) is uncertain; d0:end matches confidently
    annotator = CountingAnnotator(ReferenceAnnotator(), same_overrides={
        ("d1:start", "d0:start"): Judgement(same=True, confidence=0.4)})
    graph, queue = build_graph(demos, annotator, VOCABULARY, 0.6)
    assert queue.items == []
    assert len(graph.nodes) == 4 and len(graph.edges) == 3


def test_low_confidence_without_a_match_goes_to_review_then_merges():
    demos = chain_demos()
    annotator = CountingAnnotator(ReferenceAnnotator(), same_overrides={
        ("d1:start", "d0:end"): Judgement(same=True, confidence=0.5)})
    graph, queue = build_graph(demos, annotator, VOCABULARY, 0.6)
    pending = queue.pending()
    assert [i.id for i in pending] == ["same_state d1:start vs d0:end"]
    assert pending[0].node == 1 and pending[0].other_snapshot == "d0:end"
    assert len(graph.edges) == 2  # d1 held
    pending[0].decide("same", decided_by="tester")
    assert pending[0].status == "confirmed"
    graph, queue = apply_review_decisions(demos, annotator, VOCABULARY, queue, 0.6)
    assert len(graph.nodes) == 4 and len(graph.edges) == 3 and not queue.pending()


def test_self_loop_goes_to_review_and_both_decisions_work():
    demos = chain_demos()
    annotator = CountingAnnotator(ReferenceAnnotator(), same_overrides={
        ("d1:end", "d0:end"): Judgement(same=True, confidence=0.95)})
    graph, queue = build_graph(demos, annotator, VOCABULARY, 0.6)
    item = queue.get("same_state d1:end vs d0:end")
    assert item is not None and item.reason == "self_loop" and item.status == "pending"
    assert not any(e.source == e.target for e in graph.edges)

    said_same = queue.model_copy(deep=True)
    said_same.get(item.id).decide("same", decided_by="tester")
    builder = GraphBuilder(annotator, VOCABULARY, 0.6, decisions=said_same)
    results = [builder.add_demonstration(d) for d in demos]
    assert results[1].status == "no_state_change"
    assert not any("d1" in e.demonstrations for e in builder.graph.edges)

    queue.get(item.id).decide("different", decided_by="tester")
    graph, queue = apply_review_decisions(demos, annotator, VOCABULARY, queue, 0.6)
    assert not queue.pending() and len(graph.edges) == 3
    assert queue.get(item.id).status == "overridden"


def test_label_outside_vocabulary_goes_to_review_even_when_confident():
    demos = chain_demos()
    annotator = CountingAnnotator(ReferenceAnnotator(), label_overrides={
        "d2": Label(name="fly", confidence=0.99)})
    _, queue = build_graph(demos, annotator, VOCABULARY, 0.6)
    item = queue.get("classify_skill d2")
    assert item.reason == "unknown_label" and item.status == "pending"


def test_rebuild_reuses_logged_answers_and_keeps_unused_decisions():
    demos = forklift_demonstrations(per_transition=1)
    annotator = CountingAnnotator(ReferenceAnnotator())
    log = AnnotationLog()
    graph, _ = build_graph(demos, annotator, VOCABULARY, annotation_log=log)
    first_calls = annotator.calls
    assert first_calls == len(log.records) > len(demos)
    stale = ReviewItem(id="classify_skill gone", kind="classify_skill", reason="low_confidence",
                       demonstration="gone", choices=SKILLS, answer="load", confidence=0.2,
                       status="confirmed", decided_by="someone")
    again, queue = apply_review_decisions(demos, annotator, VOCABULARY,
                                          ReviewQueue(items=[stale]), annotation_log=log)
    assert annotator.calls == first_calls  # nothing asked twice
    assert again.transitions() == graph.transitions()
    kept = queue.get("classify_skill gone")
    assert kept is not None and kept.active is False and kept.decided_by == "someone"


# --- with the paper's error rates --------------------------------------------------------

def test_errors_below_threshold_are_caught_and_review_restores_the_true_graph():
    demos = forklift_demonstrations(per_transition=2, seed=1)
    model = AnnotatorErrorModel(node_error=0.15, edge_error=0.05, seed=4,
                                correct_confidence=(0.7, 1.0), flipped_confidence=(0.2, 0.55))
    annotator = ReferenceAnnotator(model)
    graph, queue = build_graph(demos, annotator, VOCABULARY, 0.6)
    assert queue.pending(), "with 15 % node errors some judgements must be flagged"
    held = {item.demonstration for item in queue.pending()}
    assert all(not set(e.demonstrations) & held for e in graph.edges)
    final, queue, rounds = review_until_done(demos, annotator, 0.6)
    assert rounds >= 1
    assert state_level_transitions(final) == forklift_transitions()
    assert all(item.decided for item in queue.items)


def test_confident_errors_get_into_the_graph():
    demos = forklift_demonstrations(per_transition=2, seed=1)
    model = AnnotatorErrorModel(node_error=0.15, edge_error=0.1, seed=4,
                                correct_confidence=(0.7, 1.0), flipped_confidence=(0.7, 1.0))
    graph, queue = build_graph(demos, ReferenceAnnotator(model), VOCABULARY, 0.6)
    truth = forklift_transitions()
    states, _ = truth_of(demos)
    impure = [n for n in graph.nodes.values() if len({states[r] for r in n.snapshots}) > 1]
    wrong_edges = state_level_transitions(graph) - truth
    assert impure or wrong_edges, "confident flips must corrupt the graph"
