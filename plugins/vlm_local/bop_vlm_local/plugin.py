"""The entry point named in ``[project.entry-points.bop]``: registers the vlm-local annotator.

The factory is a lazy ``"module:attribute"`` string, so ``bop plugins`` lists the backend
without importing torch or transformers.
"""

from __future__ import annotations

from bop_core.hookspecs import Backend, hookimpl

ANNOTATOR_NAME = "vlm-local"


@hookimpl
def annotators() -> list[Backend]:
    return [Backend("annotator", ANNOTATOR_NAME, "bop_vlm_local.annotator:LocalVLMAnnotator",
                    "Local transformers image-text-to-text VLM (answers scored over the "
                    "vocabulary; CPU or GPU)")]
