"""The review queue file: user edits, validation, interactive answers, interruption."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bop_core.errors import InputFormatError
from bop_core.graph.review import (
    ReviewAction,
    ReviewItem,
    ReviewQueue,
    describe_item,
    review_interactively,
)

SKILLS = ["navigate", "load", "unload"]


def sample_queue() -> ReviewQueue:
    return ReviewQueue(items=[
        ReviewItem(id="same_state d1:start vs d0:end", kind="same_state",
                   reason="low_confidence", demonstration="d1", snapshot="d1:start",
                   other_snapshot="d0:end", node=1,
                   images=["snapshots/d1_start.png", "snapshots/d0_end.png"],
                   choices=["same", "different"], answer="same", confidence=0.41),
        ReviewItem(id="classify_skill d2", kind="classify_skill", reason="low_confidence",
                   demonstration="d2", trajectory_summary="5 steps over 2.0 s",
                   choices=SKILLS, answer="load", confidence=0.3),
        ReviewItem(id="classify_skill d3", kind="classify_skill", reason="unknown_label",
                   demonstration="d3", choices=SKILLS, answer="fly", confidence=0.9),
    ])


def test_save_load_round_trip(tmp_path: Path):
    path = tmp_path / "review.json"
    queue = sample_queue()
    queue.save(path)
    assert ReviewQueue.load(path) == queue
    assert [p.name for p in tmp_path.iterdir()] == ["review.json"]


def test_user_edits_of_the_file_are_honoured(tmp_path: Path):
    path = tmp_path / "review.json"
    sample_queue().save(path)
    raw = json.loads(path.read_text())
    raw["items"][0]["status"] = "overridden"
    raw["items"][0]["decision"] = "different"
    raw["items"][1]["status"] = "confirmed"
    path.write_text(json.dumps(raw, indent=2))
    queue = ReviewQueue.load(path)
    assert queue.items[0].resolved() == "different"
    assert queue.items[1].resolved() == "load"
    assert queue.items[2].resolved() is None
    assert [i.id for i in queue.pending()] == ["classify_skill d3"]


@pytest.mark.parametrize("edit, fragment", [
    ({"decision": "different"}, "set status to 'overridden'"),
    ({"status": "overridden"}, "has no decision"),
    ({"status": "overridden", "decision": "maybe"}, "is not one of"),
    ({"status": "confirmed", "decision": "different"}, "differs from the answer"),
    ({"status": "done"}, "items.0.status"),
    ({"confidence": 3}, "items.0.confidence"),
    ({"colour": "red"}, "items.0.colour"),
])
def test_bad_edits_are_rejected_with_the_field(tmp_path: Path, edit: dict, fragment: str):
    path = tmp_path / "review.json"
    sample_queue().save(path)
    raw = json.loads(path.read_text())
    raw["items"][0].update(edit)
    path.write_text(json.dumps(raw))
    with pytest.raises(InputFormatError, match=fragment) as info:
        ReviewQueue.load(path)
    assert info.value.source == str(path)


def test_broken_json_and_duplicate_ids(tmp_path: Path):
    path = tmp_path / "review.json"
    path.write_text('{"items": [\n  {"id": "x",\n')
    with pytest.raises(InputFormatError) as info:
        ReviewQueue.load(path)
    assert info.value.line is not None
    queue = sample_queue()
    queue.items.append(queue.items[0].model_copy())
    queue.save(path)
    with pytest.raises(InputFormatError, match="duplicate item id"):
        ReviewQueue.load(path)


def test_decide_records_who_and_when_and_rejects_other_values():
    item = sample_queue().items[1]
    item.decide("load", decided_by="ana")
    assert (item.status, item.decision, item.decided_by) == ("confirmed", None, "ana")
    assert item.decided_at is not None and item.decided_at.tzinfo is not None
    item.decide("unload", decided_by="ben")
    assert (item.status, item.decision, item.resolved()) == ("overridden", "unload", "unload")
    with pytest.raises(InputFormatError, match="not one of"):
        item.decide("fly", decided_by="ana")


def test_interactive_review_saves_after_each_decision_and_survives_interruption(tmp_path: Path):
    path = tmp_path / "review.json"
    queue = sample_queue()
    queue.save(path)
    answers = iter(["different"])

    def ask(item: ReviewItem) -> str:
        answer = next(answers, None)
        if answer is None:
            raise KeyboardInterrupt
        return answer

    with pytest.raises(KeyboardInterrupt):
        review_interactively(queue, path, ask, decided_by="ana")
    on_disk = ReviewQueue.load(path)
    assert on_disk.items[0].status == "overridden" and on_disk.items[0].decided_by == "ana"
    assert [i.id for i in on_disk.pending()] == ["classify_skill d2", "classify_skill d3"]

    # resume from disk: skip one, answer the other
    replies = {"classify_skill d2": ReviewAction.SKIP, "classify_skill d3": "navigate"}
    decided = review_interactively(on_disk, path, lambda item: replies[item.id], decided_by="ben")
    assert decided == 1
    final = ReviewQueue.load(path)
    assert [i.id for i in final.pending()] == ["classify_skill d2"]
    assert final.get("classify_skill d3").resolved() == "navigate"


def test_stop_leaves_the_rest_pending(tmp_path: Path):
    path = tmp_path / "review.json"
    queue = sample_queue()
    assert review_interactively(queue, path, lambda item: ReviewAction.STOP, "ana") == 0
    assert not path.exists()  # nothing decided, nothing written
    assert len(queue.pending()) == 3


def test_description_names_images_answer_and_choices(tmp_path: Path):
    item, classify, _ = sample_queue().items
    text = describe_item(item, tmp_path)
    assert str(tmp_path / "snapshots/d1_start.png") in text
    assert "d0:end" in text and "0.41" in text and "same, different" in text
    assert "5 steps over 2.0 s" in describe_item(classify)
