"""Response schemas of the two queries and the parsing of Gemini's replies.

Both queries ask for JSON (``generationConfig.responseMimeType = "application/json"``)
in a ``responseSchema`` (the OpenAPI subset Gemini accepts): ``{"same": bool,
"confidence": number, "rationale": string}`` for state equivalence and ``{"skill": one of
the vocabulary, "confidence": number, "rationale": string}`` for skill classification.

A reply is *usable* when it has a candidate that finished normally (``finishReason``
``STOP``), whose text is a JSON object matching the schema with ``confidence`` in [0, 1]
and, for skills, a vocabulary name (compared after case folding and treating spaces,
``-`` and ``_`` alike: ``"Load pallet"`` is ``load_pallet``). Anything else - a blocked
prompt (``promptFeedback.blockReason``), no candidates, a ``SAFETY``/``RECITATION``/
``MAX_TOKENS`` finish, truncated or malformed JSON, an off-vocabulary skill - becomes an
answer with confidence 0 (a classification without any name gets :data:`NO_ANSWER`)
whose rationale says what was wrong, so graph construction routes it to human review
and it never enters the graph.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Any

from bop_core.data.annotation import Judgement, Label, SkillVocabulary
from pydantic import BaseModel, ConfigDict, Field, StrictBool, ValidationError

_NORMAL_FINISH = {"STOP", "FINISH_REASON_UNSPECIFIED"}
#: The label name of a classification without a usable answer (never a vocabulary name,
#: so a reviewer has to choose one explicitly).
NO_ANSWER = "<no answer>"


def same_state_schema() -> dict[str, Any]:
    """``responseSchema`` of the state-equivalence query."""
    return {"type": "OBJECT",
            "properties": {
                "same": {"type": "BOOLEAN",
                         "description": "true when both images show the same high-level state"},
                "confidence": {"type": "NUMBER",
                               "description": "confidence in the answer, from 0 to 1"},
                "rationale": {"type": "STRING", "description": "one short sentence"}},
            "required": ["same", "confidence"],
            "propertyOrdering": ["same", "confidence", "rationale"]}


def skill_schema(vocabulary: SkillVocabulary) -> dict[str, Any]:
    """``responseSchema`` of the skill-classification query (skill constrained to an enum)."""
    return {"type": "OBJECT",
            "properties": {
                "skill": {"type": "STRING", "enum": list(vocabulary.skills),
                          "description": "the skill name only"},
                "confidence": {"type": "NUMBER",
                               "description": "confidence in the label, from 0 to 1"},
                "rationale": {"type": "STRING", "description": "one short sentence"}},
            "required": ["skill", "confidence"],
            "propertyOrdering": ["skill", "confidence", "rationale"]}


class _SameStateAnswer(BaseModel):
    model_config = ConfigDict(extra="ignore")
    same: StrictBool
    confidence: float = Field(ge=0.0, le=1.0)
    rationale: str = ""


class _SkillAnswer(BaseModel):
    model_config = ConfigDict(extra="ignore")
    skill: str
    confidence: float = Field(ge=0.0, le=1.0)
    rationale: str = ""


@dataclass(frozen=True)
class ModelReply:
    """The part of a ``GenerateContentResponse`` that matters here.

    ``text`` is the first candidate's text (non-thought parts joined), ``finish_reason``
    its ``finishReason``; ``refusal`` says why there is no usable candidate (blocked
    prompt, no candidates, abnormal finish), else None.
    """

    text: str
    finish_reason: str | None
    refusal: str | None


def extract_reply(envelope: dict[str, Any]) -> ModelReply:
    """Read the first candidate of a ``generateContent`` reply."""
    candidates = envelope.get("candidates")
    if not isinstance(candidates, list) or not candidates:
        feedback = envelope.get("promptFeedback")
        block = feedback.get("blockReason") if isinstance(feedback, dict) else None
        why = f"prompt blocked ({block})" if block else "no candidates in the reply"
        return ModelReply(text="", finish_reason=None, refusal=why)
    first = candidates[0] if isinstance(candidates[0], dict) else {}
    finish = first.get("finishReason")
    content = first.get("content") if isinstance(first.get("content"), dict) else {}
    parts = content.get("parts") if isinstance(content.get("parts"), list) else []
    text = "".join(str(p.get("text", "")) for p in parts
                   if isinstance(p, dict) and not p.get("thought"))
    refusal = None
    if finish is not None and finish not in _NORMAL_FINISH:
        refusal = f"answer cut off (finishReason {finish})"
    elif not text.strip():
        refusal = "empty answer"
    return ModelReply(text=text, finish_reason=finish, refusal=refusal)


def _decode_json(reply: ModelReply) -> tuple[dict[str, Any] | None, str]:
    if reply.refusal is not None:
        return None, reply.refusal
    text = reply.text.strip()
    fenced = re.fullmatch(r"```(?:json)?\s*(.*?)\s*```", text, flags=re.DOTALL)
    if fenced:
        text = fenced.group(1)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        return None, f"not valid JSON ({exc.msg} at character {exc.pos}): {text[:80]!r}"
    if not isinstance(data, dict):
        return None, f"JSON is a {type(data).__name__}, expected an object: {text[:80]!r}"
    return data, ""


def _schema_problem(exc: ValidationError) -> str:
    first = exc.errors()[0]
    field = ".".join(str(p) for p in first["loc"]) or "<root>"
    return f"field {field!r}: {first['msg']}"


def unusable(reason: str) -> str:
    """The rationale of a confidence-0 answer."""
    return f"unusable Gemini answer, needs a human: {reason}"


def parse_same_state(reply: ModelReply) -> tuple[Judgement, bool]:
    """The judgement in ``reply`` and whether it is usable (module docstring)."""
    data, problem = _decode_json(reply)
    if data is not None:
        try:
            answer = _SameStateAnswer.model_validate(data)
        except ValidationError as exc:
            problem = _schema_problem(exc)
        else:
            return Judgement(same=answer.same, confidence=answer.confidence,
                             rationale=answer.rationale), True
    return Judgement(same=False, confidence=0.0, rationale=unusable(problem)), False


def _normalise(name: str) -> str:
    return re.sub(r"[\s_\-]+", "_", name.strip().casefold())


def parse_skill(reply: ModelReply, vocabulary: SkillVocabulary) -> tuple[Label, bool]:
    """The label in ``reply`` and whether it is usable (module docstring).

    An off-vocabulary name is returned as is with confidence 0, so the review queue shows
    what the model said (construction files it as ``unknown_label``).
    """
    data, problem = _decode_json(reply)
    if data is not None:
        try:
            answer = _SkillAnswer.model_validate(data)
        except ValidationError as exc:
            problem = _schema_problem(exc)
        else:
            by_key = {_normalise(s): s for s in vocabulary.skills}
            name = by_key.get(_normalise(answer.skill))
            if name is not None:
                return Label(name=name, confidence=answer.confidence,
                             rationale=answer.rationale), True
            return Label(name=answer.skill.strip() or "<empty>", confidence=0.0,
                         rationale=unusable(f"{answer.skill!r} is not in the vocabulary "
                                            f"{vocabulary.skills}")), False
    return Label(name=NO_ANSWER, confidence=0.0, rationale=unusable(problem)), False
