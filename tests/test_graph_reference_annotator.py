"""The ground-truth reference annotator and its seeded error model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bop_core.data.annotation import SkillVocabulary
from bop_core.data.demonstration import SkillClip, Snapshot
from bop_core.errors import AnnotationError
from bop_core.graph.reference_annotator import AnnotatorErrorModel, ReferenceAnnotator

VOCABULARY = SkillVocabulary(skills=["navigate", "load", "unload"])


def snapshots(count: int, states: int, seed: int = 0) -> list[Snapshot]:
    rng = np.random.default_rng(seed)
    return [Snapshot(image=rng.integers(0, 256, size=(4, 4, 3), dtype=np.uint8), time=float(i),
                     ground_truth={"state": ("s", i % states)}) for i in range(count)]


def clips(count: int) -> list[SkillClip]:
    return [SkillClip(demonstration_id=f"demo{i}", trajectory_summary=f"{i} steps",
                      ground_truth={"skill": VOCABULARY.skills[i % 3]}) for i in range(count)]


def within_binomial(successes: int, trials: int, p: float, sigmas: float = 4.5) -> bool:
    return abs(successes - trials * p) <= sigmas * math.sqrt(trials * p * (1 - p)) + 1


def test_without_errors_answers_are_the_ground_truth():
    annotator = ReferenceAnnotator()
    shots = snapshots(12, states=3)
    for a in shots:
        for b in shots:
            judgement = annotator.same_state(a, b, "")
            assert judgement.same == (a.ground_truth["state"] == b.ground_truth["state"])
            assert 0.8 <= judgement.confidence <= 1.0
    for clip in clips(9):
        label = annotator.classify_skill(clip, VOCABULARY)
        assert label.name == clip.ground_truth["skill"]


@pytest.mark.parametrize("rate", [0.15, 0.4])
def test_node_error_rate_and_confidences(rate: float):
    model = AnnotatorErrorModel(node_error=rate, correct_confidence=(0.75, 0.95),
                                flipped_confidence=(0.1, 0.5), seed=7)
    annotator = ReferenceAnnotator(model)
    shots = snapshots(70, states=5, seed=1)
    flips = trials = 0
    for i, a in enumerate(shots):
        for b in shots[i + 1:]:
            judgement = annotator.same_state(a, b, "hints are ignored")
            wrong = judgement.same != (a.ground_truth["state"] == b.ground_truth["state"])
            flips += wrong
            trials += 1
            low, high = model.flipped_confidence if wrong else model.correct_confidence
            assert low <= judgement.confidence <= high
    assert within_binomial(flips, trials, rate), (flips, trials)


def test_edge_error_rate_and_wrong_labels_are_other_vocabulary_names():
    annotator = ReferenceAnnotator(node_error=0.0, edge_error=0.02, seed=3)
    wrong = 0
    all_clips = clips(3000)
    for clip in all_clips:
        label = annotator.classify_skill(clip, VOCABULARY)
        assert label.name in VOCABULARY.skills
        wrong += label.name != clip.ground_truth["skill"]
    assert within_binomial(wrong, len(all_clips), 0.02)
    assert wrong > 0


def test_answers_are_deterministic_symmetric_and_order_independent():
    shots = snapshots(20, states=4, seed=2)
    pairs = [(a, b) for a in shots for b in shots]
    first = ReferenceAnnotator(node_error=0.3, seed=11)
    forward = [first.same_state(a, b, "") for a, b in pairs]
    second = ReferenceAnnotator(node_error=0.3, seed=11)
    backward = [second.same_state(a, b, "") for a, b in reversed(pairs)][::-1]
    assert forward == backward
    for (a, b), judgement in zip(pairs, forward, strict=True):
        assert second.same_state(b, a, "") == judgement
    other_seed = ReferenceAnnotator(node_error=0.3, seed=12)
    assert [other_seed.same_state(a, b, "").same for a, b in pairs] != [j.same for j in forward]


def test_copies_of_a_snapshot_get_the_same_answer():
    a, b = snapshots(2, states=2)
    annotator = ReferenceAnnotator(node_error=0.5, seed=5)
    assert annotator.same_state(a.model_copy(deep=True), b, "") == annotator.same_state(a, b, "")


def test_a_single_skill_vocabulary_cannot_be_flipped():
    vocabulary = SkillVocabulary(skills=["only"])
    annotator = ReferenceAnnotator(edge_error=1.0, seed=0)
    for i in range(20):
        clip = SkillClip(demonstration_id=f"c{i}", ground_truth={"skill": "only"})
        label = annotator.classify_skill(clip, vocabulary)
        assert label.name == "only" and label.confidence >= 0.8


def test_full_error_rate_flips_everything():
    annotator = ReferenceAnnotator(node_error=1.0, edge_error=1.0)
    a, b = snapshots(2, states=2)
    assert annotator.same_state(a, a, "").same is False
    assert annotator.same_state(a, b, "").same is True
    clip = clips(1)[0]
    assert annotator.classify_skill(clip, VOCABULARY).name != clip.ground_truth["skill"]


def test_missing_or_unknown_ground_truth_raises():
    annotator = ReferenceAnnotator()
    with pytest.raises(AnnotationError, match="ground_truth\\['state'\\]"):
        annotator.same_state(Snapshot(), snapshots(1, 1)[0], "")
    with pytest.raises(AnnotationError, match="ground_truth\\['skill'\\]"):
        annotator.classify_skill(SkillClip(demonstration_id="x"), VOCABULARY)
    with pytest.raises(AnnotationError, match="not in the vocabulary"):
        annotator.classify_skill(SkillClip(demonstration_id="x", ground_truth={"skill": "fly"}),
                                 VOCABULARY)


def test_error_model_validation_and_paper_preset():
    with pytest.raises(AnnotationError, match="node_error"):
        ReferenceAnnotator(node_error=1.5)
    with pytest.raises(AnnotationError, match="low <= high"):
        ReferenceAnnotator(flipped_confidence=(0.9, 0.2))
    preset = AnnotatorErrorModel.paper_gemini_3_flash(seed=2)
    assert (preset.node_error, preset.edge_error, preset.seed) == (0.15, 0.02, 2)


def test_loadable_as_the_builtin_reference_backend():
    from bop_core.plugins import load_backend

    annotator = load_backend("annotator", "reference", node_error=1.0, seed=4)
    a, b = snapshots(2, states=2)
    assert annotator.same_state(a, b, "").same is True  # flipped: states differ
    assert annotator.name == "reference"
