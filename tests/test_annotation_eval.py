"""The annotation accuracy harness (paper Table 1) and `bop annotate --evaluate`."""

from __future__ import annotations

import json
import re
from itertools import combinations
from pathlib import Path

import pytest

from bop_core.annotation_eval import GroundTruth, evaluate_annotation, format_table
from bop_core.cli import main
from bop_core.data.annotation import Judgement, Label
from bop_core.data.demonstration import Snapshot, save_demonstrations
from bop_core.errors import DemonstrationError
from bop_core.graph.reference_annotator import ReferenceAnnotator
from bop_core.scenarios.forklift_symbolic import generate_demonstrations, vocabulary

ASP_SECONDS = 30.0


@pytest.fixture(scope="module")
def demos():
    return generate_demonstrations(4, seed=0)


def distinct_states(demos) -> int:
    return len({snap.ground_truth["state"] for d in demos for snap in (d.start, d.end)})


class Stubborn:
    """Says every pair differs and every clip shows the first skill, confidently."""

    name = "stubborn"

    def same_state(self, a: Snapshot, b: Snapshot, hints: str) -> Judgement:
        return Judgement(same=False, confidence=0.9)

    def classify_skill(self, clip, vocab) -> Label:
        return Label(name=vocab.skills[0], confidence=0.9)


def test_error_free_annotator_scores_perfectly_and_asp_verifies(demos):
    result = evaluate_annotation(demos, ReferenceAnnotator(), vocabulary(),
                                 asp_time_limit_s=ASP_SECONDS)
    assert result.node_accuracy == 1.0 and result.edge_accuracy == 1.0
    assert result.edge_queries == len(demos)
    graph = result.annotated
    assert graph.flagged_demonstrations == 0 and graph.demonstrations_added == len(demos)
    assert graph.nodes == distinct_states(demos) == graph.pure_nodes
    assert graph.split_states == 0 and graph.correct_edges == graph.edges
    assert graph.matches_truth
    assert graph.bisim_nodes <= graph.nodes and graph.bisim_edges <= graph.edges
    assert graph.asp.attempted and graph.asp.verified and graph.asp.predicates
    assert set(graph.asp.actions) == set(vocabulary().skills)
    assert result.reviewed is None


def test_accuracies_count_answers_against_the_truth(demos):
    result = evaluate_annotation(demos, Stubborn(), vocabulary(), learn_domain=False)
    # every snapshot becomes a new node, so each one is compared with all earlier ones
    snapshots = [snap.ground_truth["state"] for d in demos for snap in (d.start, d.end)]
    pairs = list(combinations(snapshots, 2))
    assert result.node_queries == len(pairs)
    assert result.node_correct == sum(a != b for a, b in pairs)
    first_skill = vocabulary().skills[0]
    assert result.edge_correct == sum(d.ground_truth["skill"] == first_skill for d in demos)
    graph = result.annotated
    assert graph.nodes == len(snapshots) and graph.pure_nodes == graph.nodes
    assert graph.split_states == distinct_states(demos) - sum(
        snapshots.count(s) == 1 for s in set(snapshots))
    assert graph.correct_edges == result.edge_correct and not graph.matches_truth
    table = format_table(result)
    assert f"({result.node_correct}/{result.node_queries})" in table
    assert "Graph equals the true graph" in table


def test_paper_error_rates_degrade_the_graph_and_review_recovers_it(demos):
    # flipped answers get confidence in [0.3, 0.7]: a threshold of 0.71 flags every flip
    annotator = ReferenceAnnotator(node_error=0.15, edge_error=0.02, seed=1)
    result = evaluate_annotation(demos, annotator, vocabulary(), threshold=0.71,
                                 review_oracle=True, asp_time_limit_s=ASP_SECONDS)
    assert 0.7 <= result.node_accuracy < 1.0
    before, after = result.annotated, result.reviewed
    assert before.flagged_demonstrations > 0 and not before.matches_truth
    assert before.demonstrations_added < len(demos)
    assert result.human_decisions >= before.pending_items > 0 and result.review_rounds >= 1
    assert after.pending_items == 0 and after.flagged_demonstrations == 0
    assert after.demonstrations_added == len(demos)
    assert after.matches_truth and after.nodes == distinct_states(demos)
    assert after.asp.verified


def test_confident_wrong_answers_survive_review(demos):
    # every flip is confident: review only sees the self-loops that wrong merges create
    annotator = ReferenceAnnotator(node_error=0.4, seed=3, flipped_confidence=(0.9, 1.0))
    result = evaluate_annotation(demos, annotator, vocabulary(), threshold=0.6,
                                 review_oracle=True, learn_domain=False)
    assert result.node_accuracy < 0.8
    after = result.reviewed
    assert after is not None and after.pending_items == 0
    assert after.pure_nodes < after.nodes or after.split_states > 0
    assert not after.matches_truth
    assert not after.asp.attempted and "skipped" in after.asp.reason


def test_missing_ground_truth_is_named(demos):
    broken = demos[3].model_copy(update={"end": Snapshot(image=demos[3].end.image)})
    with pytest.raises(DemonstrationError, match=f"{broken.id}.*'end.ground_truth'"):
        GroundTruth([*demos[:3], broken])
    with pytest.raises(DemonstrationError, match="no demonstrations"):
        evaluate_annotation([], ReferenceAnnotator(), vocabulary())


def test_cli_prints_table_one_and_writes_json(tmp_path: Path, capsys):
    out = tmp_path / "table.json"
    assert main(["annotate", "--scenario", "forklift-symbolic", "--per-skill", "4",
                 "--paper-error-rates", "--seed", "1", "--threshold", "0.71", "--evaluate",
                 "--review-oracle", "--time-limit", str(ASP_SECONDS), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    for row in ("Node matching (state equivalence, boolean)",
                "Edge annotation (skill label, one word)", "Fraction flagged",
                "After bisimulation nodes / edges", "ASP: verified domain", "after review"):
        assert row in printed
    numbers = json.loads(out.read_text())
    assert numbers["annotator_options"] == {"node_error": 0.15, "edge_error": 0.02, "seed": 1}
    shown = re.search(r"Node matching \(state equivalence, boolean\)\s+([\d.]+) %", printed)
    assert shown and float(shown.group(1)) == pytest.approx(100 * numbers["node_accuracy"],
                                                           abs=0.05)
    assert numbers["node_accuracy"] == numbers["node_correct"] / numbers["node_queries"]
    assert numbers["reviewed"]["matches_truth"] is True


def test_cli_labels_a_demonstration_directory(tmp_path: Path, capsys, demos):
    save_demonstrations(demos[:5], tmp_path / "demos")
    vocab = tmp_path / "vocabulary.json"
    vocab.write_text(vocabulary().model_dump_json())
    assert main(["annotate", str(tmp_path / "demos"), "--vocabulary", str(vocab),
                 "--edge-error", "1.0"]) == 0
    lines = capsys.readouterr().out.splitlines()
    by_id = {d.id: d.ground_truth["skill"] for d in demos[:5]}
    labelled = {line.split()[0]: line.split()[1] for line in lines[:-1]}
    assert set(labelled) == set(by_id)
    assert all(labelled[i] != by_id[i] for i in by_id)  # every label flipped
    assert lines[-1].startswith("5/5 demonstration(s) below the threshold")


def test_cli_usage_errors(capsys):
    assert main(["annotate", "--scenario", "forklift-symbolic", "--review-oracle"]) == 2
    assert "--review-oracle needs --evaluate" in capsys.readouterr().err
    assert main(["annotate", "--scenario", "forklift-symbolic", "--annotator", "gemini",
                 "--node-error", "0.1"]) == 2
    assert main(["annotate", "--evaluate"]) == 2
