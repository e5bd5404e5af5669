"""The module named by the ``bop`` entry point: registers the ``gemini`` annotator."""

from __future__ import annotations

from bop_core.hookspecs import Backend, hookimpl


@hookimpl
def annotators() -> list[Backend]:
    return [Backend("annotator", "gemini", "bop_vlm_gemini.annotator:GeminiAnnotator",
                    "Gemini generateContent VLM (paper prompts, JSON answers, cached)")]
