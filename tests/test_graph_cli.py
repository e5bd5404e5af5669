"""`bop graph`: build into a run directory, review through the file or the prompt, rebuild."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from test_graph_construction import (
    SKILLS,
    forklift_demonstrations,
    forklift_transitions,
    oracle_answer,
    state_level_transitions,
)

from bop_core.cli import cli, main
from bop_core.data.demonstration import save_demonstrations
from bop_core.graph.io import read_graph
from bop_core.graph.review import ReviewQueue

OUTPUTS = ["graph_run.json", "annotations.json", "review.json", "graph.json", "graph.lp",
           "graph.dot", "graph.png", "graph_bisim.json", "graph_bisim.dot", "graph_bisim.png"]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> tuple[Path, Path, list]:
    root = tmp_path_factory.mktemp("graph_cli")
    demos = forklift_demonstrations(per_transition=1, seed=2)
    save_demonstrations(demos, root / "demos")
    vocabulary = root / "vocabulary.json"
    vocabulary.write_text(json.dumps({"skills": SKILLS, "hints": "pallets and location"}))
    return root / "demos", vocabulary, demos


@pytest.fixture(scope="module")
def small_workspace(tmp_path_factory) -> tuple[Path, Path, list]:
    root = tmp_path_factory.mktemp("graph_cli_small")
    demos = forklift_demonstrations(per_transition=1, seed=2)[:7]
    save_demonstrations(demos, root / "demos")
    vocabulary = root / "vocabulary.json"
    vocabulary.write_text(json.dumps({"skills": SKILLS}))
    return root / "demos", vocabulary, demos


def test_build_writes_every_artifact_and_the_true_graph(workspace, tmp_path: Path, capsys):
    demos_dir, vocabulary, demos = workspace
    run = tmp_path / "run"
    assert main(["graph", str(demos_dir), "--vocabulary", str(vocabulary), "--out", str(run)]) == 0
    out = capsys.readouterr().out
    for name in OUTPUTS:
        assert (run / name).is_file(), name
    graph = read_graph(run / "graph.json")
    assert state_level_transitions(graph) == forklift_transitions()
    assert read_graph(run / "graph.lp").transitions() == graph.transitions()
    quotient = read_graph(run / "graph_bisim.json")
    assert len(quotient.nodes) <= len(graph.nodes)
    assert ReviewQueue.load(run / "review.json").items == []
    for node in graph.nodes.values():  # node images can be opened
        assert (run / node.metadata["image"]).is_file()
    assert f"graph: {len(graph.nodes)} nodes, {len(graph.edges)} edges" in out
    assert "flagged: 0 pending" in out
    # a second build into the same run directory would lose its decisions: refused
    assert main(["graph", str(demos_dir), "--vocabulary", str(vocabulary), "--out",
                 str(run)]) != 0


def test_file_review_then_apply_review_restores_the_true_graph(workspace, tmp_path: Path,
                                                                capsys):
    demos_dir, vocabulary, demos = workspace
    run = tmp_path / "run"
    args = ["graph", str(demos_dir), "--vocabulary", str(vocabulary), "--out", str(run),
            "--node-error", "0.15", "--edge-error", "0.05", "--seed", "3", "--threshold", "0.71"]
    # default confidences: correct in [0.8, 1], flipped in [0.3, 0.7] -> all flips caught
    assert main(args) == 0
    assert "--apply-review" in capsys.readouterr().out
    queue = ReviewQueue.load(run / "review.json")
    assert queue.pending()
    for _ in range(20):
        raw = json.loads((run / "review.json").read_text())
        pending = [item for item in raw["items"] if item["status"] == "pending"]
        if not pending:
            break
        for item in raw["items"]:  # edit the file as a user would
            if item["status"] == "pending":
                answer = oracle_answer(ReviewQueue.model_validate({"items": [item]}).items[0],
                                       demos)
                if answer == item["answer"]:
                    item["status"] = "confirmed"
                else:
                    item["status"], item["decision"] = "overridden", answer
        (run / "review.json").write_text(json.dumps(raw, indent=1))
        assert main(["graph", "--apply-review", str(run)]) == 0
    graph = read_graph(run / "graph.json")
    assert state_level_transitions(graph) == forklift_transitions()
    assert "flagged: 0 pending" in capsys.readouterr().out


def test_interactive_answers_are_saved_one_by_one(small_workspace, tmp_path: Path):
    demos_dir, vocabulary, _ = small_workspace
    run = tmp_path / "run"
    runner = CliRunner()
    result = runner.invoke(cli, ["graph", str(demos_dir), "--vocabulary", str(vocabulary),
                                 "--out", str(run), "--node-error", "0.3", "--seed", "1",
                                 "--threshold", "0.75", "--interactive"],
                           input="2\nx\nq\n")
    assert result.exit_code == 0, result.output
    assert "please answer a number" in result.output
    queue = ReviewQueue.load(run / "review.json")
    decided = queue.decided()
    assert len(decided) == 1 and decided[0].resolved() == decided[0].choices[1]
    assert decided[0].decided_by.endswith("(interactive)")
    assert queue.pending()


def test_interactive_accepting_every_answer_terminates(small_workspace, tmp_path: Path):
    demos_dir, vocabulary, _ = small_workspace
    run = tmp_path / "run"
    result = CliRunner().invoke(cli, ["graph", str(demos_dir), "--vocabulary", str(vocabulary),
                                      "--out", str(run), "--node-error", "0.2", "--seed", "5",
                                      "--threshold", "0.75", "--interactive"],
                                input="\n" * 500)
    assert result.exit_code == 0, result.output
    queue = ReviewQueue.load(run / "review.json")
    assert queue.items and not queue.pending()
    assert all(item.status == "confirmed" for item in queue.items)


def test_usage_errors(small_workspace, tmp_path: Path, capsys):
    demos_dir, vocabulary, _ = small_workspace
    assert main(["graph", str(demos_dir), "--out", str(tmp_path / "r")]) == 2
    assert main(["graph", str(demos_dir), "--apply-review", str(tmp_path)]) == 2
    assert main(["graph", "--apply-review", str(tmp_path)]) == 2
    assert "not a graph run directory" in capsys.readouterr().err
    assert main(["graph", str(demos_dir), "--vocabulary", str(vocabulary), "--out",
                 str(tmp_path / "r"), "--annotator", "no-such-vlm"]) == 2
    assert "no annotator backend named 'no-such-vlm'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()  # nothing written on a failed start
    bad = tmp_path / "bad_vocabulary.json"
    bad.write_text('{"skills": []}')
    assert main(["graph", str(demos_dir), "--vocabulary", str(bad), "--out",
                 str(tmp_path / "r")]) == 2
    assert "skills" in capsys.readouterr().err
