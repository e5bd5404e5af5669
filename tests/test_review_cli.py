"""`bop review RUN`: composite pictures, decisions with who/when, rebuilds, interruptions."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from bop_core.cli import cli, main
from bop_core.cli.review_cmd import compose_review_image
from bop_core.data.demonstration import load_demonstrations, save_demonstrations
from bop_core.graph.construction import apply_review_decisions
from bop_core.graph.io import read_graph
from bop_core.graph.reference_annotator import ReferenceAnnotator
from bop_core.graph.review import AnnotationLog, ReviewItem, ReviewQueue
from bop_core.scenarios.forklift_symbolic import generate_demonstrations, vocabulary

#: flipped answers get confidence in [0.3, 0.7], correct ones [0.8, 1]: 0.75 flags every flip
ERRORS = ["--node-error", "0.3", "--edge-error", "0.25", "--seed", "2", "--threshold", "0.75"]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> tuple[Path, Path, list]:
    root = tmp_path_factory.mktemp("review_cli")
    demos = generate_demonstrations(2, seed=1)
    save_demonstrations(demos, root / "demos")
    vocab = root / "vocabulary.json"
    vocab.write_text(vocabulary().model_dump_json())
    return root / "demos", vocab, demos


def build_run(workspace, run: Path, extra: list[str] = ERRORS) -> None:
    demos_dir, vocab, _ = workspace
    assert main(["graph", str(demos_dir), "--vocabulary", str(vocab), "--out", str(run),
                 *extra]) == 0


def oracle(item: ReviewItem, demos) -> str:
    """What a careful human answers, from the simulator's ground truth."""
    by_id = {d.id: d for d in demos}

    def state(ref: str):
        demo_id, boundary = ref.rsplit(":", 1)
        return getattr(by_id[demo_id], boundary).ground_truth["state"]

    if item.kind == "same_state":
        return "same" if state(item.snapshot) == state(item.other_snapshot) else "different"
    return by_id[item.demonstration].ground_truth["skill"]


def true_transitions(demos) -> set:
    return {(d.start.ground_truth["state"], d.ground_truth["skill"], d.end.ground_truth["state"])
            for d in demos}


def graph_transitions(graph) -> set:
    def state(node: int) -> tuple:
        return tuple(graph.nodes[node].metadata["ground_truth_state"])

    return {(state(e.source), e.label, state(e.target)) for e in graph.edges}


def find_block(haystack: np.ndarray, needle: np.ndarray) -> tuple[int, int] | None:
    """Top-left (row, column) of an exact copy of ``needle`` inside ``haystack``."""
    rows, cols = needle.shape[:2]
    first = needle[0, 0]
    for r, c in np.argwhere(np.all(haystack == first, axis=-1)):
        block = haystack[r:r + rows, c:c + cols]
        if block.shape == needle.shape and np.array_equal(block, needle):
            return int(r), int(c)
    return None


def find_enlarged(haystack: np.ndarray, image: np.ndarray) -> tuple[int, int] | None:
    for factor in range(1, 9):
        found = find_block(haystack, np.repeat(np.repeat(image, factor, 0), factor, 1))
        if found is not None:
            return found
    return None


def test_same_state_picture_shows_both_snapshots_side_by_side(workspace):
    _, _, demos = workspace
    a, b = demos[0], demos[1]
    item = ReviewItem(id=f"same_state {a.id}:end vs {b.id}:start", kind="same_state",
                      reason="low_confidence", demonstration=a.id, snapshot=f"{a.id}:end",
                      other_snapshot=f"{b.id}:start", node=3, choices=["same", "different"],
                      answer="same", confidence=0.4)
    picture = np.array(compose_review_image(item, {d.id: d for d in demos}))
    where_a = find_enlarged(picture, a.end.image)
    where_b = find_enlarged(picture, b.start.image)
    assert where_a is not None and where_b is not None
    assert where_a[1] + a.end.image.shape[1] <= where_b[1]  # A left of B, not overlapping
    assert abs(where_a[0] - where_b[0]) < 5  # on one row


def test_classification_picture_is_a_contact_sheet_of_the_clip(workspace):
    _, _, demos = workspace
    demo = demos[2]
    item = ReviewItem(id=f"classify_skill {demo.id}", kind="classify_skill",
                      reason="low_confidence", demonstration=demo.id,
                      trajectory_summary=demo.trajectory_summary(),
                      choices=vocabulary().skills, answer=vocabulary().skills[0],
                      confidence=0.5)
    picture = np.array(compose_review_image(item, {d.id: d for d in demos}))
    spots = [find_enlarged(picture, frame) for frame in demo.frames]
    assert all(spot is not None for spot in spots)
    assert len({spot[0] for spot in spots}) >= 2  # more than one row of frames
    start, end = find_enlarged(picture, demo.start.image), find_enlarged(picture, demo.end.image)
    assert start is not None and end is not None and start[0] < min(s[0] for s in spots)


def test_reviewing_with_oracle_answers_restores_the_true_graph(workspace, tmp_path):
    _, _, demos = workspace
    run = tmp_path / "run"
    build_run(workspace, run)
    first = ReviewQueue.load(run / "review.json")
    assert first.pending(), "the error model should have flagged judgements"
    assert graph_transitions(read_graph(run / "graph.json")) != true_transitions(demos)
    before = datetime.now(UTC)
    for _ in range(10):
        pending = ReviewQueue.load(run / "review.json").pending()
        if not pending:
            break
        answers = [str(item.choices.index(oracle(item, demos)) + 1) for item in pending]
        result = CliRunner().invoke(cli, ["review", str(run), "--reviewer", "alice"],
                                    input="\n".join(answers) + "\nq\n")
        assert result.exit_code == 0, result.output
        pictures = [line.split("picture: ", 1)[1] for line in result.output.splitlines()
                    if line.startswith("picture: ")]
        assert len(pictures) >= len(pending)
        assert all(Image.open(p).format == "PNG" for p in pictures)
    queue = ReviewQueue.load(run / "review.json")
    assert not queue.pending()
    decided = queue.decided()
    assert decided and all(item.decided_by == "alice" for item in decided)
    assert all(before <= item.decided_at <= datetime.now(UTC) for item in decided)
    assert all(item.resolved() == oracle(item, demos) for item in decided)
    assert any(item.status == "overridden" for item in decided)  # flips were corrected
    graph = read_graph(run / "graph.json")
    assert graph_transitions(graph) == true_transitions(demos)
    states = [tuple(n.metadata["ground_truth_state"]) for n in graph.nodes.values()]
    assert len(states) == len(set(states))


def test_interrupted_review_keeps_decisions_and_the_next_run_applies_them(workspace, tmp_path):
    _, _, demos = workspace
    run = tmp_path / "run"
    build_run(workspace, run)
    pending = ReviewQueue.load(run / "review.json").pending()
    assert len(pending) >= 2
    graph_before = (run / "graph.json").read_text()
    answer = str(pending[0].choices.index(oracle(pending[0], demos)) + 1)
    result = CliRunner().invoke(cli, ["review", str(run), "--reviewer", "bob"],
                                input=answer + "\n")  # then the input ends (like Ctrl-D)
    assert result.exit_code != 0
    assert "every decision so far is saved" in result.output
    queue = ReviewQueue.load(run / "review.json")
    [decided] = queue.decided()
    assert decided.id == pending[0].id and decided.decided_by == "bob"
    assert decided.resolved() == oracle(pending[0], demos)
    assert (run / "graph.json").read_text() == graph_before  # not rebuilt yet
    # the next session applies the saved decision before asking anything
    result = CliRunner().invoke(cli, ["review", str(run)], input="q\n")
    assert result.exit_code == 0, result.output
    queue = ReviewQueue.load(run / "review.json")
    assert queue.get(pending[0].id).decided_by == "bob"
    assert pending[0].id not in {item.id for item in queue.pending()}
    # ... exactly as a rebuild with that decision gives it
    decisions = ReviewQueue(items=[decided])
    annotator = ReferenceAnnotator(node_error=0.3, edge_error=0.25, seed=2)
    in_run_order = load_demonstrations(workspace[0])  # `bop graph` reads them sorted by name
    expected_graph, expected_queue = apply_review_decisions(in_run_order, annotator,
                                                            vocabulary(), decisions, 0.75)
    assert read_graph(run / "graph.json").transitions() == expected_graph.transitions()
    assert [i.id for i in queue.pending()] == [i.id for i in expected_queue.pending()]


def test_unusable_answer_has_no_default_and_higher_threshold_flags_more(workspace, tmp_path):
    run = tmp_path / "run"
    build_run(workspace, run, ["--threshold", "0.6"])  # no errors: nothing flagged
    assert ReviewQueue.load(run / "review.json").items == []
    result = CliRunner().invoke(cli, ["review", str(run), "--threshold", "0.9"],
                                input="q\n")
    assert result.exit_code == 0, result.output
    assert json.loads((run / "graph_run.json").read_text())["threshold"] == 0.9
    flagged = ReviewQueue.load(run / "review.json").pending()
    # correct answers have confidence in [0.8, 1]: about half fall below 0.9
    assert flagged and all(item.confidence < 0.9 for item in flagged)
    # an answer the annotator could not give offers no default: Enter is refused
    # (as a VLM's unusable answer is stored: confidence 0 in the annotation log)
    item = ReviewQueue.load(run / "review.json").pending()[0]
    log = AnnotationLog.load(run / "annotations.json")
    log.records[item.id].confidence = 0.0
    log.save(run / "annotations.json")
    result = CliRunner().invoke(cli, ["review", str(run)], input="\nq\n")
    assert "the annotator gave no usable answer" in result.output
    assert ReviewQueue.load(run / "review.json").get(item.id).status == "pending"


def test_review_of_a_directory_without_a_run_fails_clearly(tmp_path, capsys):
    assert main(["review", str(tmp_path)]) == 2
    assert "not a graph run directory" in capsys.readouterr().err
