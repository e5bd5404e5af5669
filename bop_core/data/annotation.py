"""What an Annotator answers, and the vocabulary it answers in."""

from __future__ import annotations

from pydantic import BaseModel, Field, field_validator


class SkillVocabulary(BaseModel):
    """The user's skill names (Lambda in the paper) and one or two sentences of domain hints.

    Skill names are not assigned to demonstrations; the annotator picks one per clip.
    """

    skills: list[str] = Field(min_length=1)
    hints: str = ""

    @field_validator("skills")
    @classmethod
    def _unique_names(cls, value: list[str]) -> list[str]:
        cleaned = [s.strip() for s in value]
        if any(not s for s in cleaned):
            raise ValueError("skill names must be non-empty")
        if len(set(cleaned)) != len(cleaned):
            raise ValueError(f"skill names must be unique, got {cleaned}")
        return cleaned


class Label(BaseModel):
    """A skill classification of one clip: a vocabulary name and a confidence in [0, 1]."""

    name: str
    confidence: float = Field(ge=0.0, le=1.0)
    rationale: str = ""


class Judgement(BaseModel):
    """A state-equivalence judgement of two snapshots: same task-level state or not."""

    same: bool
    confidence: float = Field(ge=0.0, le=1.0)
    rationale: str = ""
