"""vlm-local annotator on a tiny randomly initialised LLaVA built here (no download).

The model directory is written with ``save_pretrained`` and loaded back through the
plugin's own loading code by path. Answer quality cannot be tested on random weights, so
the tests check the machinery: scores against a straightforward recomputation, and
confidences against output layers whose probabilities are known in closed form.
"""

from __future__ import annotations

import math
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("transformers")
torch = pytest.importorskip("torch")
try:
    import bop_vlm_local  # noqa: F401
except ImportError:  # not pip-installed (e.g. CI installs only the core): use the source tree
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "plugins" / "vlm_local"))

from bop_vlm_local.annotator import LocalVLMAnnotator  # noqa: E402
from bop_vlm_local.chat import answer_framing, render_prompt  # noqa: E402
from bop_vlm_local.templates import load_prompt_template  # noqa: E402

from bop_core.data.annotation import SkillVocabulary  # noqa: E402
from bop_core.data.demonstration import SkillClip, Snapshot  # noqa: E402
from bop_core.errors import AnnotationError  # noqa: E402

SKILLS = ["navigate", "load_pallet", "unload_pallet"]
VOCABULARY = SkillVocabulary(skills=SKILLS, hints="Count the pallets and where the forklift is.")
SPECIALS = ["<pad>", "<s>", "</s>", "<image>", "<|user|>", "<|assistant|>", "<|end|>"]
CHAT_TEMPLATE = (
    "{% for m in messages %}<|{{ m['role'] }}|>{% if m['content'] is string %}"
    "{{ m['content'] }}{% else %}{% for c in m['content'] %}{% if c['type'] == 'image' %}"
    "<image>{% else %}{{ c['text'] }}{% endif %}{% endfor %}{% endif %}<|end|>{% endfor %}"
    "{% if add_generation_prompt %}<|assistant|>{% endif %}")


def _tiny_tokenizer():
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    corpus = [load_prompt_template(name).text for name in ("same_state", "classify_skill")]
    corpus += ["yes no " + " ".join(SKILLS), VOCABULARY.hints]
    backend = Tokenizer(models.BPE())
    backend.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    backend.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=400, special_tokens=SPECIALS,
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet())
    backend.train_from_iterator(corpus * 3, trainer)
    tokenizer = PreTrainedTokenizerFast(tokenizer_object=backend, pad_token="<pad>",
                                        bos_token="<s>", eos_token="</s>",
                                        extra_special_tokens={"image_token": "<image>"})
    tokenizer.add_tokens(["yes", "no", *SKILLS])  # one token each: closed-form tests below
    return tokenizer


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from transformers import (
        CLIPImageProcessor,
        CLIPVisionConfig,
        LlamaConfig,
        LlavaConfig,
        LlavaForConditionalGeneration,
        LlavaProcessor,
    )

    tokenizer = _tiny_tokenizer()
    processor = LlavaProcessor(
        image_processor=CLIPImageProcessor(size={"shortest_edge": 16},
                                           crop_size={"height": 16, "width": 16}),
        tokenizer=tokenizer, patch_size=8, vision_feature_select_strategy="default",
        num_additional_image_tokens=1, chat_template=CHAT_TEMPLATE)
    config = LlavaConfig(
        vision_config=CLIPVisionConfig(hidden_size=16, intermediate_size=32, num_hidden_layers=1,
                                       num_attention_heads=2, image_size=16, patch_size=8),
        text_config=LlamaConfig(vocab_size=len(tokenizer), hidden_size=32, intermediate_size=64,
                                num_hidden_layers=2, num_attention_heads=2,
                                num_key_value_heads=2, max_position_embeddings=2048,
                                pad_token_id=tokenizer.pad_token_id,
                                bos_token_id=tokenizer.bos_token_id,
                                eos_token_id=tokenizer.eos_token_id),
        image_token_id=tokenizer.convert_tokens_to_ids("<image>"),
        vision_feature_select_strategy="default", vision_feature_layer=-1)
    torch.manual_seed(0)
    model = LlavaForConditionalGeneration(config).eval()
    directory = tmp_path_factory.mktemp("tiny_llava")
    model.save_pretrained(directory)
    processor.save_pretrained(directory)
    return directory


def _image(seed: int, height: int = 24, width: int = 30) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


def _clip(frames: int = 12) -> SkillClip:
    return SkillClip(demonstration_id="demo_07", frames=[_image(i) for i in range(frames)],
                     trajectory_summary="40 steps over 8.0 s; dx: net +2.000, lift: net +0.300")


class _SpyProcessor:
    """Delegates to the real processor and records what each call was given."""

    def __init__(self, real: object) -> None:
        self.real = real
        self.calls: list[dict] = []

    def __call__(self, **kwargs: object) -> object:
        self.calls.append(kwargs)
        return self.real(**kwargs)

    def __getattr__(self, name: str) -> object:
        return getattr(self.real, name)


class _ConstantHead(torch.nn.Module):
    """An output layer whose logits are ``bias`` at every position (known probabilities)."""

    def __init__(self, bias: torch.Tensor) -> None:
        super().__init__()
        self.bias = bias

    def forward(self, hidden: torch.Tensor) -> torch.Tensor:
        return self.bias.to(hidden.dtype).expand(*hidden.shape[:-1], -1).clone()


class _ScriptedHead(torch.nn.Module):
    """Call k returns ``biases[min(k, last)]`` at every position (one call per decode step)."""

    def __init__(self, biases: list[torch.Tensor]) -> None:
        super().__init__()
        self.biases = biases
        self.calls = 0

    def forward(self, hidden: torch.Tensor) -> torch.Tensor:
        bias = self.biases[min(self.calls, len(self.biases) - 1)]
        self.calls += 1
        return bias.to(hidden.dtype).expand(*hidden.shape[:-1], -1).clone()


def _bias(annotator: LocalVLMAnnotator, logits: dict[str, float]) -> torch.Tensor:
    tokenizer = annotator.load().tokenizer
    bias = torch.zeros(len(tokenizer))
    for token, value in logits.items():
        ids = tokenizer(token, add_special_tokens=False)["input_ids"]
        assert len(ids) == 1, f"test precondition: {token!r} must be one token, got {ids}"
        bias[ids[0]] = value
    return bias


def _softmax_at(bias: torch.Tensor, tokenizer: object, token: str) -> float:
    index = tokenizer(token, add_special_tokens=False)["input_ids"][0]
    return float(torch.softmax(bias.double(), dim=0)[index])


# --- real scoring against a plain recomputation ---------------------------------------------

def test_classification_scores_equal_a_direct_recomputation(model_dir: Path) -> None:
    annotator = LocalVLMAnnotator(str(model_dir), device="cpu", option_batch_size=2)
    vlm = annotator.load()
    spy = _SpyProcessor(vlm.processor)
    vlm.processor = spy
    label = annotator.classify_skill(_clip(frames=12), VOCABULARY)

    assert label.name in SKILLS and 0.0 <= label.confidence <= 1.0
    (call,) = spy.calls
    prompt, images = call["text"][0], call["images"]
    assert len(images) == 10  # 12 frames, at most max_frames=10 sent
    assert prompt.count("<image>") == 10 and prompt.endswith("<|assistant|>")
    assert "navigate, load_pallet, unload_pallet? Respond with the skill name only." in prompt
    assert "dx: net +2.000" in prompt

    # Recompute each option's likelihood from prompt + answer text in one plain forward pass.
    real = spy.real
    prompt_length = real(text=[prompt], images=images, return_tensors="pt")["input_ids"].shape[1]
    log_likelihoods = []
    for skill in SKILLS:
        encoded = real(text=[prompt + skill + "<|end|>"], images=images, return_tensors="pt")
        with torch.no_grad():
            logits = vlm.model(**encoded).logits[0].double()
        targets = encoded["input_ids"][0, prompt_length:]
        steps = torch.log_softmax(logits[prompt_length - 1:-1], dim=-1)
        log_likelihoods.append(float(steps.gather(1, targets[:, None]).sum()))
    posterior = np.exp(np.array(log_likelihoods) - max(log_likelihoods))
    posterior /= posterior.sum()
    assert label.name == SKILLS[int(np.argmax(posterior))]
    assert label.confidence == pytest.approx(float(posterior.max()), abs=1e-4)
    assert f"{label.name}={label.confidence:.3f}" in label.rationale

    vlm.accepts_logits_to_keep = False  # the full-logits path gives the same answer
    again = annotator.classify_skill(_clip(frames=12), VOCABULARY)
    assert again.name == label.name
    assert again.confidence == pytest.approx(label.confidence, abs=1e-5)


def test_same_state_prompt_carries_the_paper_wording_and_both_images(model_dir: Path) -> None:
    annotator = LocalVLMAnnotator(str(model_dir), device="cpu")
    vlm = annotator.load()
    spy = _SpyProcessor(vlm.processor)
    vlm.processor = spy
    a = Snapshot(image=_image(1), metadata={"video_id": "load_pallet_03"})
    b = Snapshot(image=_image(2, 40, 20), metadata={"demonstration_id": "navigate_01"})
    judgement = annotator.same_state(a, b, "The number of pallets in the scene.")

    assert 0.0 <= judgement.confidence <= 1.0 and judgement.confidence >= 0.5
    (call,) = spy.calls
    prompt = call["text"][0]
    assert len(call["images"]) == 2 and prompt.count("<image>") == 2
    assert "(video: load_pallet_03). Image B" in prompt and "(video: navigate_01)" in prompt
    assert "Focus on: The number of pallets in the scene, ignore everything else." in prompt
    assert "Minor pixel-level differences are acceptable — judge at the TASK level." in prompt
    assert prompt.index("Image A: <image>") < prompt.index("Image B: <image>")


def test_a_clip_without_frames_is_classified_from_its_summary_alone(model_dir: Path) -> None:
    annotator = LocalVLMAnnotator(str(model_dir), device="cpu")
    vlm = annotator.load()
    spy = _SpyProcessor(vlm.processor)
    vlm.processor = spy
    label = annotator.classify_skill(_clip(frames=0), VOCABULARY)
    assert label.name in SKILLS and 1 / 3 <= label.confidence <= 1.0
    (call,) = spy.calls
    assert not call["images"] and "<image>" not in call["text"][0]
    assert "You are given: 0 video frames" in call["text"][0]


# --- confidences against output layers with known probabilities ----------------------------

def test_score_mode_confidence_is_the_option_posterior(model_dir: Path) -> None:
    annotator = LocalVLMAnnotator(str(model_dir), device="cpu")
    bias = _bias(annotator, {"navigate": math.log(1.0), "load_pallet": math.log(2.0),
                             "unload_pallet": math.log(5.0), "yes": 2.0, "no": 0.0})
    annotator.load().model.lm_head = _ConstantHead(bias)

    label = annotator.classify_skill(_clip(frames=3), VOCABULARY)
    assert label.name == "unload_pallet"
    assert label.confidence == pytest.approx(5.0 / 8.0, abs=1e-5)

    pair = (Snapshot(image=_image(5)), Snapshot(image=_image(6)))
    judgement = annotator.same_state(*pair, VOCABULARY.hints)
    assert judgement.same is True
    assert judgement.confidence == pytest.approx(math.exp(2) / (math.exp(2) + 1), abs=1e-5)

    flipped = _bias(annotator, {"yes": -1.0, "no": 0.5})
    annotator.load().model.lm_head = _ConstantHead(flipped)
    judgement = annotator.same_state(*pair, VOCABULARY.hints)
    assert judgement.same is False
    assert judgement.confidence == pytest.approx(1 / (1 + math.exp(-1.5)), abs=1e-5)


def test_non_finite_scores_become_a_zero_confidence_answer(model_dir: Path) -> None:
    annotator = LocalVLMAnnotator(str(model_dir), device="cpu")
    vlm = annotator.load()
    vlm.model.lm_head = _ConstantHead(torch.full((len(vlm.tokenizer),), float("nan")))
    label = annotator.classify_skill(_clip(frames=2), VOCABULARY)
    assert label.confidence == 0.0 and label.name in SKILLS and "non-finite" in label.rationale
    judgement = annotator.same_state(Snapshot(image=_image(1)), Snapshot(image=_image(2)), "")
    assert judgement.confidence == 0.0


def test_generate_mode_confidence_is_the_joint_token_probability(model_dir: Path) -> None:
    annotator = LocalVLMAnnotator(str(model_dir), device="cpu", answer_mode="generate")
    tokenizer = annotator.load().tokenizer
    first = _bias(annotator, {"navigate": 4.0, "load_pallet": 1.0})
    second = _bias(annotator, {"<|end|>": 6.0})
    head = _ScriptedHead([first, second])
    annotator.load().model.lm_head = head

    label = annotator.classify_skill(_clip(frames=4), VOCABULARY)
    expected = _softmax_at(first, tokenizer, "navigate") * _softmax_at(second, tokenizer,
                                                                        "<|end|>")
    assert label.name == "navigate"
    assert label.confidence == pytest.approx(expected, rel=1e-4)
    assert head.calls == 2  # stopped at the end-of-turn token read off the chat template


@pytest.mark.parametrize("script", [["yes", "yes"], ["<|end|>"], ["navigate", "unload_pallet"]])
def test_generate_mode_malformed_replies_get_zero_confidence(model_dir: Path,
                                                             script: list[str]) -> None:
    annotator = LocalVLMAnnotator(str(model_dir), device="cpu", answer_mode="generate",
                                  max_new_tokens=3)
    annotator.load().model.lm_head = _ScriptedHead([_bias(annotator, {t: 9.0}) for t in script])
    label = annotator.classify_skill(_clip(frames=2), VOCABULARY)
    assert label.confidence == 0.0
    assert label.name not in SKILLS and "off-vocabulary" in label.rationale


def test_generate_mode_same_state_reads_yes_and_rejects_gibberish(model_dir: Path) -> None:
    annotator = LocalVLMAnnotator(str(model_dir), device="cpu", answer_mode="generate")
    tokenizer = annotator.load().tokenizer
    pair = (Snapshot(image=_image(3)), Snapshot(image=_image(4)))
    no, end = _bias(annotator, {"no": 5.0}), _bias(annotator, {"<|end|>": 5.0})
    annotator.load().model.lm_head = _ScriptedHead([no, end])
    judgement = annotator.same_state(*pair, "")
    assert judgement.same is False
    assert judgement.confidence == pytest.approx(
        _softmax_at(no, tokenizer, "no") * _softmax_at(end, tokenizer, "<|end|>"), rel=1e-4)

    annotator.load().model.lm_head = _ScriptedHead([_bias(annotator, {"navigate": 5.0}), end])
    judgement = annotator.same_state(*pair, "")
    assert judgement.confidence == 0.0 and "unparseable" in judgement.rationale


# --- chat framing, loading, plugin discovery -------------------------------------------------

def test_answer_framing_is_read_off_the_chat_template(model_dir: Path) -> None:
    plain = LocalVLMAnnotator(str(model_dir), device="cpu").load()
    messages = [{"role": "user", "content": [{"type": "text", "text": "Q?"}]}]
    framing = answer_framing(plain, messages, render_prompt(plain, messages))
    assert framing.before == ""
    assert framing.end_token_id == plain.tokenizer.convert_tokens_to_ids("<|end|>")

    spaced = ("{% for m in messages %}{% if m['role'] == 'user' %}"
              "USER: {{ m['content'][0]['text'] }}"
              "{% else %}ASSISTANT: {{ m['content'][0]['text'] }}</s>{% endif %}{% endfor %}"
              "{% if add_generation_prompt %}ASSISTANT:{% endif %}")
    custom = LocalVLMAnnotator(str(model_dir), device="cpu", chat_template=spaced).load()
    prompt = render_prompt(custom, messages)
    framing = answer_framing(custom, messages, prompt)
    assert prompt == "USER: Q?ASSISTANT:"
    assert framing.before == " "
    assert framing.end_token_id == custom.tokenizer.eos_token_id


def test_loading_errors_name_the_model_and_what_to_do(tmp_path: Path, model_dir: Path) -> None:
    with pytest.raises(AnnotationError, match="does not exist"):
        LocalVLMAnnotator(str(tmp_path / "missing"), device="cpu").load()
    (tmp_path / "empty").mkdir()
    with pytest.raises(AnnotationError, match="no config.json"):
        LocalVLMAnnotator(str(tmp_path / "empty"), device="cpu").load()
    with pytest.raises(AnnotationError, match="device"):
        LocalVLMAnnotator(str(model_dir), device="gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(AnnotationError, match="no CUDA GPU"):
            LocalVLMAnnotator(str(model_dir), device="cuda").load()


def test_found_through_the_bop_entry_point_group(model_dir: Path) -> None:
    try:
        metadata.distribution("bop-vlm-local")
    except metadata.PackageNotFoundError:
        pytest.skip("bop-vlm-local is not installed (pip install -e plugins/vlm_local)")
    from bop_core.plugins import list_backends, load_backend

    names = {info.name: info for info in list_backends("annotator")}
    assert names["vlm-local"].distribution == "bop-vlm-local"
    annotator = load_backend("annotator", "vlm-local", model=str(model_dir), device="cpu")
    assert isinstance(annotator, LocalVLMAnnotator)
    assert annotator.name == f"vlm-local:{model_dir.name}"


def test_builds_a_graph_from_simulated_demonstrations(model_dir: Path) -> None:
    from bop_core.graph.construction import GraphBuilder
    from bop_core.scenarios.forklift_symbolic import generate_demonstrations, vocabulary

    annotator = LocalVLMAnnotator(str(model_dir), device="cpu")
    builder = GraphBuilder(annotator, vocabulary(), confidence_threshold=0.6)
    for demo in generate_demonstrations(per_skill=1, seed=3):
        builder.add_demonstration(demo)
    records = builder.annotation_log.records.values()
    assert {r.kind for r in records} == {"same_state", "classify_skill"}
    assert all(0.0 <= r.confidence <= 1.0 for r in records)
    assert all(r.answer in vocabulary().skills for r in records if r.kind == "classify_skill")
    for edge in builder.graph.edges:
        assert edge.label in vocabulary().skills
