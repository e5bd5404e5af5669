"""Settings of the vlm-local annotator (a pydantic record, so a run configuration can hold it)."""

from __future__ import annotations

import re
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

_DEVICE = re.compile(r"^(auto|cpu|mps|cuda(:\d+)?)$")

#: How an answer is obtained from the model.
#: ``"score"``: every allowed answer (each vocabulary skill, or yes / no) is scored by its
#: token log-likelihood after the prompt; the answer is the best option and the confidence
#: its probability among the options. Always inside the vocabulary; costs one forward pass
#: (with the images) per option.
#: ``"generate"``: greedy generation of a short free answer, matched against the options;
#: the confidence is the joint probability of the generated tokens. One forward pass with
#: the images; an answer outside the options gets confidence 0.
AnswerMode = Literal["score", "generate"]
DType = Literal["auto", "float32", "float16", "bfloat16"]


class LocalVLMConfig(BaseModel):
    """How to load and query a local transformers image-text-to-text model.

    - ``model``: a Hugging Face model id or a local directory holding ``config.json``, the
      weights and the processor files (as written by ``save_pretrained``).
    - ``revision``: a branch, tag or commit of a hub model (ignored for directories).
    - ``local_files_only``: never contact the hub; a model id must already be cached.
    - ``trust_remote_code``: allow model code shipped with the checkpoint (off by default).
    - ``device``: ``"auto"`` (first CUDA GPU if there is one, else CPU), ``"cpu"``,
      ``"cuda"``, ``"cuda:N"`` or ``"mps"``.
    - ``dtype``: weight dtype; ``"auto"`` is float32 on CPU and bfloat16 (float16 where
      bfloat16 is unsupported) on a GPU.
    - ``answer_mode``: see :data:`AnswerMode`.
    - ``max_frames``: at most this many clip frames are sent (sampled uniformly; paper: 10).
    - ``length_normalized``: score mode ranks options by mean instead of total token
      log-likelihood (removes the bias towards short skill names).
    - ``option_batch_size``: score mode runs at most this many options per forward pass.
    - ``max_new_tokens``: generate mode answer length in tokens; ``None`` is the longest
      option plus 8.
    - ``expert_role``: fills "You are an expert ..." in both prompts (paper: "forklift
      operator").
    - ``prompt_version``: which ``prompt_templates/<prompt>.<version>.txt`` to use.
    - ``chat_template``: a Jinja chat template (text, or a path to a ``.jinja`` file) that
      replaces the processor's own, for checkpoints that ship none.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    model: str = Field(min_length=1)
    revision: str | None = None
    local_files_only: bool = False
    trust_remote_code: bool = False
    device: str = "auto"
    dtype: DType = "auto"
    answer_mode: AnswerMode = "score"
    max_frames: int = Field(default=10, ge=1)
    length_normalized: bool = False
    option_batch_size: int = Field(default=4, ge=1)
    max_new_tokens: int | None = Field(default=None, ge=1)
    expert_role: str = Field(default="forklift operator", min_length=1)
    prompt_version: str = Field(default="v1", pattern=r"^v\d+$")
    chat_template: str | None = None

    @field_validator("device")
    @classmethod
    def _known_device(cls, value: str) -> str:
        if not _DEVICE.match(value):
            raise ValueError(f"device {value!r} must be 'auto', 'cpu', 'mps', 'cuda' or "
                             "'cuda:N'")
        return value
