"""The vlm-local Annotator: paper 4.3.1's two prompts over a local transformers VLM.

``same_state`` sends the image pair with the state-equivalence prompt and reads a yes / no
answer; ``classify_skill`` sends up to ``max_frames`` clip frames (sampled uniformly) with
the trajectory summary and the vocabulary, and reads a skill name. In the default score
mode the answer is constrained to the allowed options by scoring each one's token
log-likelihood, and the confidence is the winning option's probability among the options;
in generate mode a greedy free reply is matched against the options and its confidence is
the joint probability of the generated tokens.

An answer that cannot be used is never raised: a non-finite score, options the tokenizer
cannot tell apart, an off-vocabulary, empty or refused reply, or a snapshot without an
image all give confidence 0, which the graph builder routes to human review. A skill label
read off an off-vocabulary reply keeps the reply as its name (so the review shows it);
every other label name is a vocabulary skill. Answers are deterministic (no sampling).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import ValidationError

from bop_core.data.annotation import Judgement, Label, SkillVocabulary
from bop_core.data.demonstration import SkillClip, Snapshot
from bop_core.errors import AnnotationError
from bop_vlm_local.answer_parsing import match_option, parse_yes_no
from bop_vlm_local.chat import AnswerFraming, answer_framing, render_prompt
from bop_vlm_local.config import LocalVLMConfig
from bop_vlm_local.generation import GeneratedAnswer, generate_answer
from bop_vlm_local.images import to_pil_rgb, uniform_sample_indices
from bop_vlm_local.loading import LoadedVLM, load_vlm
from bop_vlm_local.model_inputs import encode_prompt
from bop_vlm_local.scoring import OptionScores, score_options
from bop_vlm_local.templates import (
    CLASSIFY_SKILL,
    SAME_STATE,
    RenderedPrompt,
    load_prompt_template,
)

YES, NO = "yes", "no"
#: Snapshot metadata keys that name the video a snapshot came from, in order of preference.
VIDEO_ID_KEYS = ("video_id", "demonstration_id", "demonstration", "source")
#: What "Focus on: ..." says when the user gave no domain hints.
DEFAULT_HINTS = "the task-level state of the scene"
#: Longest reply text kept as the name of an off-vocabulary label (characters).
MAX_REPLY_NAME = 80


def _video_id(snapshot: Snapshot) -> str:
    for key in VIDEO_ID_KEYS:
        value = snapshot.metadata.get(key)
        if value not in (None, ""):
            return str(value)
    return "unknown"


def _clean_hints(hints: str) -> str:
    cleaned = " ".join(hints.split()).rstrip(". ")
    return cleaned or DEFAULT_HINTS


def _config_from(model: str | LocalVLMConfig, settings: dict[str, Any]) -> LocalVLMConfig:
    try:
        if isinstance(model, LocalVLMConfig):
            return LocalVLMConfig(**{**model.model_dump(), **settings})
        return LocalVLMConfig(model=model, **settings)
    except ValidationError as exc:
        problems = "; ".join(f"setting {'.'.join(map(str, e['loc'])) or 'model'!r}: {e['msg']}"
                             for e in exc.errors())
        raise AnnotationError(f"vlm-local: invalid configuration: {problems}") from None


class LocalVLMAnnotator:
    """An :class:`~bop_core.protocols.Annotator` over a local image-text-to-text model.

    ``LocalVLMAnnotator(model, **settings)``: ``model`` is a hub id, a local directory
    or a :class:`LocalVLMConfig`; ``settings`` are :class:`LocalVLMConfig` fields
    (``device``, ``dtype``, ``answer_mode``, ...). The model is loaded on the first query
    (or by :meth:`load`). Raises :class:`AnnotationError` for invalid settings or an
    unknown ``prompt_version``.
    """

    def __init__(self, model: str | LocalVLMConfig, **settings: Any) -> None:
        self.config = _config_from(model, settings)
        self.name = f"vlm-local:{self._model_label()}"
        self.same_state_template = load_prompt_template(SAME_STATE, self.config.prompt_version)
        self.classify_template = load_prompt_template(CLASSIFY_SKILL, self.config.prompt_version)
        self._vlm: LoadedVLM | None = None

    def _model_label(self) -> str:
        path = Path(self.config.model).expanduser()
        return path.name if path.is_dir() else self.config.model

    # --- model ----------------------------------------------------------------------------
    def load(self) -> LoadedVLM:
        """The loaded model (loaded once, on first use); see
        :func:`~bop_vlm_local.loading.load_vlm` for the errors."""
        if self._vlm is None:
            self._vlm = load_vlm(self.config)
        return self._vlm

    def unload(self) -> None:
        """Drop the model (frees its memory; the next query loads it again)."""
        if self._vlm is None:
            return
        device = self._vlm.device
        self._vlm = None
        if device.type == "cuda":
            import torch

            torch.cuda.empty_cache()

    # --- Annotator protocol -----------------------------------------------------------------
    def classify_skill(self, clip: SkillClip, vocabulary: SkillVocabulary) -> Label:
        """Which vocabulary skill ``clip`` shows (see the module docstring for confidence).

        Raises :class:`AnnotationError` when a frame is not a uint8 image or the model fails
        (cannot load, processor or forward pass error).
        """
        indices = uniform_sample_indices(len(clip.frames), self.config.max_frames)
        frames = [to_pil_rgb(clip.frames[i], f"clip {clip.demonstration_id!r} frames[{i}]")
                  for i in indices]
        text = {"expert_role": self.config.expert_role, "frame_count": str(len(frames)),
                "trajectory_summary": clip.trajectory_summary.strip() or "not available",
                "labels": ", ".join(vocabulary.skills)}
        rendered = self.classify_template.render(text, {"frames": frames})
        options = list(vocabulary.skills)
        if self.config.answer_mode == "score":
            scores = self._score(rendered, options)
            return self._label_from_scores(scores)
        reply = self._generate(rendered, options)
        option, exact = match_option(reply.text, options)
        if option is None:
            return Label(name=reply.text.strip()[:MAX_REPLY_NAME], confidence=0.0,
                         rationale=f"{self.classify_template.key} generate: off-vocabulary "
                                   f"reply {reply.text!r}; allowed {options}")
        how = "exact" if exact else "found in"
        return Label(name=option, confidence=reply.probability,
                     rationale=f"{self.classify_template.key} generate: {how} reply "
                               f"{reply.text!r}, p={reply.probability:.3g}"
                               + ("" if reply.stopped else " (hit max_new_tokens)"))

    def same_state(self, a: Snapshot, b: Snapshot, hints: str) -> Judgement:
        """Whether ``a`` and ``b`` show the same task-level state (yes / no answer).

        A snapshot without an image gives ``same=False`` with confidence 0. Raises
        :class:`AnnotationError` when an image is not uint8 or the model fails.
        """
        for which, snapshot in (("A", a), ("B", b)):
            if snapshot.image is None:
                return Judgement(same=False, confidence=0.0,
                                 rationale=f"snapshot {which} has no image; decide by review")
        image_a = to_pil_rgb(a.image, "snapshot A image")
        image_b = to_pil_rgb(b.image, "snapshot B image")
        text = {"expert_role": self.config.expert_role, "video_a": _video_id(a),
                "video_b": _video_id(b), "hints": _clean_hints(hints)}
        rendered = self.same_state_template.render(text, {"image_a": [image_a],
                                                          "image_b": [image_b]})
        key = self.same_state_template.key
        if self.config.answer_mode == "score":
            scores = self._score(rendered, [YES, NO])
            label = self._label_from_scores(scores, key)
            return Judgement(same=label.name == YES, confidence=label.confidence,
                             rationale=label.rationale)
        reply = self._generate(rendered, [YES, NO])
        same = parse_yes_no(reply.text)
        if same is None:
            return Judgement(same=False, confidence=0.0,
                             rationale=f"{key} generate: unparseable reply {reply.text!r} "
                                       "(expected yes or no)")
        return Judgement(same=same, confidence=reply.probability,
                         rationale=f"{key} generate: reply {reply.text!r}, "
                                   f"p={reply.probability:.3g}")

    # --- querying ---------------------------------------------------------------------------
    def _prepare(self, rendered: RenderedPrompt) -> tuple[LoadedVLM, dict[str, Any],
                                                          AnswerFraming]:
        vlm = self.load()
        messages = rendered.messages()
        prompt = render_prompt(vlm, messages)
        framing = answer_framing(vlm, messages, prompt)
        return vlm, encode_prompt(vlm, prompt, rendered.images), framing

    def _score(self, rendered: RenderedPrompt, options: list[str]) -> OptionScores:
        vlm, inputs, framing = self._prepare(rendered)
        tokens = {option: framing.answer_token_ids(vlm.tokenizer, option) for option in options}
        return score_options(vlm, inputs, tokens, batch_size=self.config.option_batch_size,
                             length_normalized=self.config.length_normalized)

    def _label_from_scores(self, scores: OptionScores, key: str | None = None) -> Label:
        key = key or self.classify_template.key
        if not scores.finite:
            return Label(name=scores.best(), confidence=0.0,
                         rationale=f"{key} score: the model gave non-finite scores "
                                   f"{[s.log_likelihood for s in scores.scores]}; malformed "
                                   "answer, decide by review")
        posterior = scores.posterior()
        best = scores.best()
        shown = ", ".join(f"{option}={p:.3f}" for option, p in posterior.items())
        twins = scores.indistinguishable(best)
        if twins:
            return Label(name=best, confidence=0.0,
                         rationale=f"{key} score: {best!r} and {twins} have the same tokens "
                                   f"for this tokenizer, so the model cannot tell them apart; "
                                   f"rename the skills ({shown})")
        return Label(name=best, confidence=posterior[best],
                     rationale=f"{key} score: {shown}; option mass "
                               f"{scores.option_mass():.2e}")

    def _generate(self, rendered: RenderedPrompt, options: list[str]) -> GeneratedAnswer:
        vlm, inputs, framing = self._prepare(rendered)
        stop = [framing.end_token_id] if framing.end_token_id is not None else []
        eos = getattr(vlm.tokenizer, "eos_token_id", None)
        for token in eos if isinstance(eos, list) else [eos]:
            if token is not None and int(token) not in stop:
                stop.append(int(token))
        longest = max(len(framing.answer_token_ids(vlm.tokenizer, o)) for o in options)
        limit = self.config.max_new_tokens or longest + 8
        return generate_answer(vlm, inputs, stop, limit)
