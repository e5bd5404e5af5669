"""Chat-template rendering: the prompt text, and how the model's answer turn is framed.

An answer is scored or generated as the continuation of the prompt rendered with the
generation prompt (``add_generation_prompt=True``). What the model is trained to emit
there is read off the chat template itself: the conversation is rendered once more with
an assistant turn holding a placeholder answer, and the text around the placeholder is
what comes before the answer (e.g. a space after ``ASSISTANT:``) and after it (the
end-of-turn token that closes the answer).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from bop_core.errors import AnnotationError
from bop_vlm_local.loading import LoadedVLM

#: A placeholder assistant answer that no chat template alters.
ANSWER_PLACEHOLDER = "BOPANSWERPLACEHOLDER"


@dataclass(frozen=True)
class AnswerFraming:
    """``before``: text between the generation prompt and the answer (often empty);
    ``end_token_id``: the first token after the answer (end of turn, else the tokenizer's
    EOS), ``None`` when the template and tokenizer define neither."""

    before: str
    end_token_id: int | None

    def answer_token_ids(self, tokenizer: Any, answer: str) -> list[int]:
        """The tokens the model emits for ``answer``, the end-of-answer token included."""
        ids = list(tokenizer(self.before + answer, add_special_tokens=False)["input_ids"])
        if self.end_token_id is not None:
            ids.append(int(self.end_token_id))
        return ids


def _render(vlm: LoadedVLM, messages: list[dict[str, Any]], generation_prompt: bool) -> str:
    kwargs: dict[str, Any] = {"add_generation_prompt": generation_prompt, "tokenize": False}
    if vlm.chat_template is not None:
        kwargs["chat_template"] = vlm.chat_template
    text = vlm.processor.apply_chat_template(messages, **kwargs)
    if not isinstance(text, str):
        raise AnnotationError(f"vlm-local: the chat template of {vlm.source!r} returned "
                              f"{type(text).__name__}, not text")
    return text


def render_prompt(vlm: LoadedVLM, messages: list[dict[str, Any]]) -> str:
    """The prompt text with the generation prompt appended (images as the processor's
    image placeholder tokens). Raises :class:`AnnotationError` when the template fails."""
    try:
        return _render(vlm, messages, generation_prompt=True)
    except AnnotationError:
        raise
    except Exception as exc:  # jinja2 errors and template-raised exceptions
        raise AnnotationError(f"vlm-local: the chat template of {vlm.source!r} cannot render "
                              f"the prompt: {type(exc).__name__}: {exc}; pass a working "
                              "chat_template") from exc


def _eos_id(tokenizer: Any) -> int | None:
    eos = getattr(tokenizer, "eos_token_id", None)
    if isinstance(eos, list):
        eos = eos[0] if eos else None
    return int(eos) if eos is not None else None


def answer_framing(vlm: LoadedVLM, messages: list[dict[str, Any]], prompt: str) -> AnswerFraming:
    """How an answer follows ``prompt`` (the rendering of ``messages`` by
    :func:`render_prompt`) in this model's chat format.

    Falls back to no prefix and the tokenizer's EOS when the template cannot render an
    assistant turn or renders it in a way that does not extend the generation prompt.
    """
    answer_turn = {"role": "assistant",
                   "content": [{"type": "text", "text": ANSWER_PLACEHOLDER}]}
    fallback = AnswerFraming(before="", end_token_id=_eos_id(vlm.tokenizer))
    try:
        full = _render(vlm, [*messages, answer_turn], generation_prompt=False)
    except Exception:  # a template may refuse assistant turns; the fallback still works
        return fallback
    if not full.startswith(prompt) or ANSWER_PLACEHOLDER not in full[len(prompt):]:
        return fallback
    before, after = full[len(prompt):].split(ANSWER_PLACEHOLDER, 1)
    after_ids = list(vlm.tokenizer(after, add_special_tokens=False)["input_ids"]) if after else []
    end = int(after_ids[0]) if after_ids else fallback.end_token_id
    return AnswerFraming(before=before, end_token_id=end)
