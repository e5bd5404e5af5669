"""Build on Priors annotator over the Gemini ``generateContent`` REST API (paper 3.6, 4.3.1).

:class:`~bop_vlm_gemini.annotator.GeminiAnnotator` is registered as the ``annotator``
backend ``gemini`` in the entry-point group ``bop`` (see :mod:`bop_vlm_gemini.plugin`).
Heavy modules (httpx, PIL) are imported only when the annotator is created.
"""

__version__ = "0.1.0"
