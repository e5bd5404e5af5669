"""The Gemini annotator: the paper's two prompts over ``generateContent`` (paper 4.3.1).

``same_state(a, b, hints)`` sends the state-equivalence prompt with the image pair
(inline PNG parts, ``mimeType``/``data`` base64); ``classify_skill(clip, vocabulary)``
sends the skill-classification prompt with up to ``max_frames`` (10) frames sampled
uniformly over the clip and its trajectory summary. Both ask for structured JSON with a
confidence (:mod:`bop_vlm_gemini.answers`); an unusable answer becomes a confidence-0
judgement for human review. Usable replies are cached on disk
(:mod:`bop_vlm_gemini.cache`), so re-running the same build sends nothing.
"""

from __future__ import annotations

import base64
import io
import logging
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import httpx
import numpy as np
from bop_core.data.annotation import Judgement, Label, SkillVocabulary
from bop_core.data.demonstration import SkillClip, Snapshot

from bop_vlm_gemini.answers import (
    extract_reply,
    parse_same_state,
    parse_skill,
    same_state_schema,
    skill_schema,
    unusable,
)
from bop_vlm_gemini.cache import ResponseCache, cache_key, image_digest
from bop_vlm_gemini.client import GeminiClient
from bop_vlm_gemini.config import resolve_settings
from bop_vlm_gemini.errors import GeminiConfigError, GeminiError
from bop_vlm_gemini.prompts import SKILL_CLASSIFICATION, STATE_EQUIVALENCE, load_template

logger = logging.getLogger("bop_vlm_gemini")

SAME_STATE_KIND, CLASSIFY_KIND = "same_state", "classify_skill"


def sample_uniformly(frames: Sequence[np.ndarray], count: int) -> list[np.ndarray]:
    """``count`` frames spread evenly from the first to the last (all when fewer)."""
    if len(frames) <= count:
        return list(frames)
    indices = np.linspace(0, len(frames) - 1, count).round().astype(int)
    return [frames[i] for i in indices]


def png_base64(image: np.ndarray, max_side: int) -> str:
    """``image`` (H, W[, 3|4] uint8) as base64 PNG, downscaled to at most ``max_side`` px."""
    from PIL import Image

    array = np.asarray(image)
    if array.dtype != np.uint8:
        raise GeminiError(f"images sent to Gemini must be uint8 (H, W[, 3|4]), got "
                          f"{array.dtype} with shape {array.shape}")
    picture = Image.fromarray(np.ascontiguousarray(array))
    if max(picture.size) > max_side:
        picture.thumbnail((max_side, max_side))
    buffer = io.BytesIO()
    picture.save(buffer, format="PNG")
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def _video_id(snapshot: Snapshot) -> str:
    meta = snapshot.metadata
    source = meta.get("video_id") or meta.get("demonstration") or "unknown"
    return f"{source} at {snapshot.time:.1f} s"


class GeminiAnnotator:
    """An :class:`~bop_core.protocols.Annotator` backed by a Gemini model.

    Settings (see :mod:`bop_vlm_gemini.config` for the environment and config file):
    ``model`` (default a Gemini Flash model), ``api_key`` / ``api_key_env``,
    ``base_url`` (the API root, e.g. a loopback test server), ``timeout_s`` seconds per
    request, ``max_retries`` on 429/5xx/timeouts, ``max_requests`` per annotator instance
    (one run), ``cache_dir`` / ``use_cache`` for the response cache, ``domain_expert``
    (the prompts' "You are an expert ..." role), ``max_frames`` per classification,
    ``max_image_side`` pixels per sent image, ``temperature`` (None: the model default),
    ``prompts_dir`` (templates to use instead of the packaged ones), ``seed`` for the
    backoff jitter, ``sleep`` (the wait between retries).

    ``requests_sent`` and ``cache_hits`` count what this instance did.
    """

    def __init__(self, model: str | None = None, *, api_key: str | None = None,
                 api_key_env: str | None = None, base_url: str | None = None,
                 config_file: str | os.PathLike[str] | None = None,
                 timeout_s: float = 60.0, max_retries: int = 4,
                 backoff_initial_s: float = 1.0, backoff_max_s: float = 60.0,
                 max_requests: int | None = 1000,
                 cache_dir: str | os.PathLike[str] | None = None, use_cache: bool = True,
                 domain_expert: str = "forklift operator", max_frames: int = 10,
                 max_image_side: int = 768, temperature: float | None = 0.0,
                 prompts_dir: str | os.PathLike[str] | None = None, seed: int = 0,
                 sleep: Callable[[float], None] = time.sleep,
                 transport: httpx.BaseTransport | None = None):
        if max_frames < 1 or max_image_side < 16:
            raise GeminiConfigError(f"max_frames ({max_frames}) must be >= 1 and "
                                    f"max_image_side ({max_image_side}) >= 16")
        self.settings = resolve_settings(model=model, base_url=base_url, api_key=api_key,
                                         api_key_env=api_key_env, cache_dir=cache_dir,
                                         use_cache=use_cache, config_file=config_file)
        self.name = self.settings.model
        self.domain_expert = domain_expert
        self.max_frames = max_frames
        self.max_image_side = max_image_side
        self.temperature = temperature
        self.state_prompt = load_template(STATE_EQUIVALENCE, prompts_dir)
        self.skill_prompt = load_template(SKILL_CLASSIFICATION, prompts_dir)
        self.client = GeminiClient(self.settings.api_key, base_url=self.settings.base_url,
                                   model=self.settings.model, timeout_s=timeout_s,
                                   max_retries=max_retries,
                                   backoff_initial_s=backoff_initial_s,
                                   backoff_max_s=backoff_max_s, max_requests=max_requests,
                                   seed=seed, sleep=sleep, transport=transport)
        self.cache = (ResponseCache(self.settings.cache_dir)
                      if self.settings.cache_dir is not None else None)

    def __repr__(self) -> str:
        return f"GeminiAnnotator(model={self.settings.model!r})"

    @property
    def requests_sent(self) -> int:
        return self.client.requests_sent

    @property
    def cache_hits(self) -> int:
        return self.cache.hits if self.cache is not None else 0

    # --- request assembly -----------------------------------------------------------
    def _body(self, parts: list[dict[str, Any]], schema: dict[str, Any]) -> dict[str, Any]:
        config: dict[str, Any] = {"responseMimeType": "application/json",
                                  "responseSchema": schema, "candidateCount": 1}
        if self.temperature is not None:
            config["temperature"] = self.temperature
        return {"contents": [{"role": "user", "parts": parts}], "generationConfig": config}

    def _image_part(self, image: np.ndarray) -> dict[str, Any]:
        return {"inlineData": {"mimeType": "image/png",
                               "data": png_base64(image, self.max_image_side)}}

    def _ask(self, kind: str, what: str, prompt_id: str, prompt_digest: str, text: str,
             images: list[np.ndarray], captions: list[str] | None,
             schema: dict[str, Any]):
        """The reply to one query, from the cache or the service; returns (reply, key)."""
        key = cache_key(model=self.settings.model, prompt_id=prompt_id,
                        prompt_digest=prompt_digest, kind=kind,
                        image_digests=[image_digest(np.asarray(i)) for i in images],
                        prompt_text=text, schema=schema)
        if self.cache is not None:
            stored = self.cache.get(key)
            if stored is not None:
                envelope = {"candidates": [{"content": {"parts": [{"text": stored["text"]}]},
                                            "finishReason": stored.get("finish_reason")}]}
                return extract_reply(envelope), None
        parts: list[dict[str, Any]] = [{"text": text}]
        for index, image in enumerate(images):
            if captions is not None:
                parts.append({"text": captions[index]})
            parts.append(self._image_part(image))
        envelope = self.client.generate_content(self._body(parts, schema), what=what)
        return extract_reply(envelope), key

    def _remember(self, key: str | None, reply, prompt_id: str) -> None:
        if key is not None and self.cache is not None:
            self.cache.put(key, model=self.settings.model, prompt_id=prompt_id,
                           text=reply.text, finish_reason=reply.finish_reason)

    # --- the Annotator protocol -----------------------------------------------------
    def same_state(self, a: Snapshot, b: Snapshot, hints: str) -> Judgement:
        """Whether snapshots ``a`` and ``b`` show the same task-level state.

        A snapshot without an image cannot be judged: the answer is a confidence-0
        judgement (human review) and nothing is sent. Raises the
        :mod:`bop_vlm_gemini.errors` errors for transport failures.
        """
        missing = [n for n, s in (("A", a), ("B", b)) if s.image is None]
        if missing:
            return Judgement(same=False, confidence=0.0,
                             rationale=unusable(f"snapshot {' and '.join(missing)} has no "
                                                "image"))
        template = self.state_prompt
        text = template.render(domain_expert=self.domain_expert, video_a=_video_id(a),
                               video_b=_video_id(b),
                               hints=hints.strip() or "the task-level state of the scene")
        what = f"same_state {_video_id(a)} vs {_video_id(b)}"
        reply, key = self._ask(SAME_STATE_KIND, what, template.prompt_id, template.digest,
                               text, [a.image, b.image], ["Image A:", "Image B:"],
                               same_state_schema())
        judgement, usable = parse_same_state(reply)
        if usable:
            self._remember(key, reply, template.prompt_id)
        else:
            logger.warning("gemini %s: %s: %s", self.settings.model, what, judgement.rationale)
        return judgement

    def classify_skill(self, clip: SkillClip, vocabulary: SkillVocabulary) -> Label:
        """Which vocabulary skill ``clip`` shows (module docstring).

        An unusable or off-vocabulary answer is a confidence-0 label for human review.
        Raises the :mod:`bop_vlm_gemini.errors` errors for transport failures.
        """
        frames = sample_uniformly(clip.frames, self.max_frames)
        template = self.skill_prompt
        text = template.render(domain_expert=self.domain_expert, num_frames=str(len(frames)),
                               action_trajectory=clip.trajectory_summary or "(none given)",
                               labels=", ".join(vocabulary.skills))
        what = f"classify_skill {clip.demonstration_id}"
        reply, key = self._ask(CLASSIFY_KIND, what, template.prompt_id, template.digest, text,
                               frames, None, skill_schema(vocabulary))
        label, usable = parse_skill(reply, vocabulary)
        if usable:
            self._remember(key, reply, template.prompt_id)
        else:
            logger.warning("gemini %s: %s: %s", self.settings.model, what, label.rationale)
        return label

    def close(self) -> None:
        """Close the HTTP connection pool."""
        self.client.close()

