"""vlm-local pieces that need no model: templates, reply parsing, sampling, batching."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest

try:
    import bop_vlm_local  # noqa: F401
except ImportError:  # not pip-installed (e.g. CI installs only the core): use the source tree
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "plugins" / "vlm_local"))

from bop_vlm_local.annotator import LocalVLMAnnotator  # noqa: E402
from bop_vlm_local.answer_parsing import match_option, normalize_answer, parse_yes_no  # noqa: E402
from bop_vlm_local.images import to_pil_rgb, uniform_sample_indices  # noqa: E402
from bop_vlm_local.scoring import OptionScore, OptionScores  # noqa: E402
from bop_vlm_local.templates import PromptTemplate, load_prompt_template  # noqa: E402

from bop_core.data.demonstration import Snapshot  # noqa: E402
from bop_core.errors import AnnotationError  # noqa: E402

#: The paper source in the shared folder next to the repository.
PAPER = Path(__file__).resolve().parents[2] / "shared" / "seed" / "build_on_priors.tex"


def _paper_quotes() -> list[str]:
    text = PAPER.read_text(encoding="utf-8")
    quotes = re.findall(r"\\emph\{``(.*?)''\}", text, flags=re.S)
    unescaped = [q.replace("\\{", "{").replace("\\}", "}").replace("\\_", "_") for q in quotes]
    return [" ".join(q.split()) for q in unescaped]


@pytest.mark.skipif(not PAPER.exists(), reason="paper source not available")
def test_templates_render_the_papers_prompts_word_for_word() -> None:
    quotes = _paper_quotes()
    same = load_prompt_template("same_state").render(
        {"expert_role": "forklift operator", "video_a": "{node_a.video_id}",
         "video_b": "{node_b.video_id}", "hints": "{hints}"},
        {"image_a": [], "image_b": []})
    classify = load_prompt_template("classify_skill").render(
        {"expert_role": "forklift operator", "frame_count": "10", "frames": "",
         "trajectory_summary": "{action_trajectory}", "labels": "${l_1, \\ldots, l_K}$"},
        {"frames": []})
    same_text = " ".join(same.content[0]["text"].split())
    classify_text = " ".join(classify.content[0]["text"].split())
    assert any(q in same_text for q in quotes if q.startswith("You are an expert forklift "
                                                              "operator assessing"))
    assert any(q in classify_text for q in quotes if "analyzing a short manipulation" in q)


def test_template_places_images_where_the_slots_are() -> None:
    template = PromptTemplate("t", "v1", "first {image_a} middle {hint} {frames}end", "t.v1.txt")
    rendered = template.render({"hint": "H"}, {"image_a": ["A"], "frames": ["F1", "F2"]})
    assert rendered.images == ["A", "F1", "F2"]
    assert rendered.content == [{"type": "text", "text": "first "}, {"type": "image"},
                                {"type": "text", "text": " middle H "}, {"type": "image"},
                                {"type": "image"}, {"type": "text", "text": "end"}]
    assert rendered.messages()[0]["role"] == "user"


def test_template_errors_name_the_file_line_and_field() -> None:
    template = PromptTemplate("t", "v1", "line one\nuses {unknown} here", "t.v1.txt")
    with pytest.raises(AnnotationError, match=r"t\.v1\.txt:2: unknown field \{unknown\}"):
        template.render({}, {})
    with pytest.raises(AnnotationError, match="image slot"):
        PromptTemplate("t", "v1", "no images", "t.v1.txt").render({}, {"frames": ["x"]})
    with pytest.raises(AnnotationError, match="shipped"):
        load_prompt_template("same_state", "v99")
    with pytest.raises(AnnotationError, match="prompt_version"):
        LocalVLMAnnotator("some/model", prompt_version="latest")


@pytest.mark.parametrize(("reply", "expected"), [
    ("load_pallet", ("load_pallet", True)),
    (" **Load Pallet.** ", ("load_pallet", True)),
    ("'navigate'", ("navigate", True)),
    ("The skill is unload-pallet.", ("unload_pallet", False)),
    ("unload_pallet", ("unload_pallet", True)),
    ("load_pallet or navigate", (None, False)),
    ("I cannot tell from these frames.", (None, False)),
    ("reload_pallets", (None, False)),
    ("", (None, False)),
])
def test_match_option(reply: str, expected: tuple[str | None, bool]) -> None:
    assert match_option(reply, ["navigate", "load_pallet", "unload_pallet"]) == expected


def test_match_option_prefers_the_option_that_covers_the_others() -> None:
    assert match_option("put the pallet down", ["pallet", "put the pallet down"]) == \
        ("put the pallet down", True)
    assert match_option("I would put the pallet down now", ["pallet", "put the pallet down"]) == \
        ("put the pallet down", False)


@pytest.mark.parametrize(("reply", "expected"), [
    ("Yes", True), ("yes, same state", True), ("TRUE.", True), ("No.", False),
    ("not the same", False), ("different", False), ("maybe", None), ("", None),
    ("yesno", None),
])
def test_parse_yes_no(reply: str, expected: bool | None) -> None:
    assert parse_yes_no(reply) is expected


def test_normalize_answer() -> None:
    assert normalize_answer("  `Unload__Pallet`!\n") == "unload pallet"


@pytest.mark.parametrize(("count", "limit"), [(0, 10), (3, 10), (10, 10), (11, 10), (57, 10),
                                              (9, 1), (1000, 7)])
def test_uniform_sample_indices(count: int, limit: int) -> None:
    indices = uniform_sample_indices(count, limit)
    assert len(indices) == min(count, limit)
    assert all(0 <= i < count for i in indices)
    assert indices == sorted(set(indices))
    if count > limit > 1:
        assert indices[0] == 0 and indices[-1] == count - 1
        gaps = np.diff(indices)
        assert gaps.max() - gaps.min() <= 1  # uniform up to rounding


def test_image_conversion_checks_dtype_and_shape() -> None:
    grey = np.arange(12, dtype=np.uint8).reshape(3, 4)
    image = to_pil_rgb(grey, "frame")
    assert image.mode == "RGB" and image.size == (4, 3)
    assert np.array_equal(np.asarray(image)[:, :, 1], grey)
    rgba = np.zeros((2, 2, 4), dtype=np.uint8)
    rgba[..., 0] = 200
    assert np.asarray(to_pil_rgb(rgba, "frame"))[0, 0].tolist() == [200, 0, 0]
    with pytest.raises(AnnotationError, match="frames\\[3\\].*uint8"):
        to_pil_rgb(np.zeros((4, 4, 3), dtype=np.float32), "frames[3]")
    with pytest.raises(AnnotationError, match="shape"):
        to_pil_rgb(np.zeros((4, 4, 2), dtype=np.uint8), "frame")


def test_missing_snapshot_image_is_a_zero_confidence_judgement_without_a_model() -> None:
    # The model path does not exist: any attempt to load it would raise.
    annotator = LocalVLMAnnotator("/nonexistent/vlm", device="cpu")
    image = np.zeros((8, 8, 3), dtype=np.uint8)
    judgement = annotator.same_state(Snapshot(image=image), Snapshot(), "hints")
    assert judgement.same is False and judgement.confidence == 0.0
    assert "snapshot B has no image" in judgement.rationale
    with pytest.raises(AnnotationError, match="does not exist"):
        annotator.same_state(Snapshot(image=image), Snapshot(image=image), "hints")


def test_configuration_errors_name_the_setting() -> None:
    with pytest.raises(AnnotationError, match="'device'"):
        LocalVLMAnnotator("some/model", device="tpu")
    with pytest.raises(AnnotationError, match="'answer_mode'"):
        LocalVLMAnnotator("some/model", answer_mode="vote")
    with pytest.raises(AnnotationError, match="'temperature'"):
        LocalVLMAnnotator("some/model", temperature=0.3)
    assert LocalVLMAnnotator("org/some-vlm").name == "vlm-local:org/some-vlm"


def _scores(values: list[float], tokens: list[tuple[int, ...]],
            normalized: bool = False) -> OptionScores:
    return OptionScores(tuple(OptionScore(f"o{i}", t, v)
                              for i, (v, t) in enumerate(zip(values, tokens, strict=True))),
                        length_normalized=normalized)


def test_option_posterior_and_length_normalisation() -> None:
    scores = _scores([np.log(0.02), np.log(0.06)], [(1, 9), (2, 3, 4, 9)])
    assert scores.best() == "o1"
    assert scores.posterior() == pytest.approx({"o0": 0.25, "o1": 0.75})
    assert scores.option_mass() == pytest.approx(0.08)
    # A short option is likelier in total, a long one per token: normalisation flips the winner.
    tokens = [(1, 9), (2, 3, 4, 5, 9)]
    assert _scores([np.log(0.1), np.log(0.05)], tokens).best() == "o0"
    assert _scores([np.log(0.1), np.log(0.05)], tokens, normalized=True).best() == "o1"


def test_non_finite_and_indistinguishable_options_are_detected() -> None:
    broken = _scores([float("nan"), -1.0], [(1,), (2,)])
    assert not broken.finite and broken.posterior() == {"o0": 0.0, "o1": 0.0}
    twins = _scores([-1.0, -1.0, -3.0], [(5, 9), (5, 9), (6, 9)])
    assert twins.indistinguishable("o0") == ["o1"] and twins.indistinguishable("o2") == []


def test_batch_with_answers_extends_tokens_and_repeats_images() -> None:
    torch = pytest.importorskip("torch")
    from bop_vlm_local.model_inputs import batch_with_answers

    inputs = {
        "input_ids": torch.tensor([[5, 6, 7]]),
        "attention_mask": torch.ones(1, 3, dtype=torch.long),
        "token_type_ids": torch.tensor([[1, 1, 0]]),
        "cross_attention_mask": torch.tensor([[[1, 0], [1, 1], [0, 1]]]),
        "position_ids": torch.arange(3)[None],
        "pixel_values": torch.arange(2 * 3 * 2 * 2, dtype=torch.float32).reshape(2, 3, 2, 2),
        "image_grid_thw": torch.tensor([[1, 2, 2]]),
        "patches": torch.arange(8, dtype=torch.float32).reshape(4, 2),
    }
    batch = batch_with_answers(inputs, [[10, 11], [12, 13]])
    assert batch["input_ids"].tolist() == [[5, 6, 7, 10, 11], [5, 6, 7, 12, 13]]
    assert batch["attention_mask"].tolist() == [[1] * 5, [1] * 5]
    assert batch["token_type_ids"].tolist() == [[1, 1, 0, 0, 0]] * 2
    assert batch["cross_attention_mask"].tolist() == [[[1, 0], [1, 1], [0, 1], [0, 1],
                                                        [0, 1]]] * 2
    assert "position_ids" not in batch
    assert batch["pixel_values"].shape == (4, 3, 2, 2)
    assert torch.equal(batch["pixel_values"][2:], inputs["pixel_values"])
    assert batch["image_grid_thw"].tolist() == [[1, 2, 2], [1, 2, 2]]
    assert batch["patches"].shape == (8, 2)
    with pytest.raises(AnnotationError, match="equal"):
        batch_with_answers(inputs, [[1], [1, 2]])
