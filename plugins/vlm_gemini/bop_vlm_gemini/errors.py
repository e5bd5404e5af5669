"""The errors of the Gemini annotator; all are :class:`bop_core.errors.AnnotationError`.

Transport-level failures (no key, budget spent, service unreachable, a request the
service rejects) raise and stop a graph build; ``bop graph`` keeps every answer received
so far in ``annotations.json``, so a re-run resumes. Content-level failures (a refused,
truncated, malformed or off-vocabulary answer) never raise: they become a confidence-0
judgement that construction routes to human review (:mod:`bop_vlm_gemini.answers`).
No message ever contains the API key.
"""

from __future__ import annotations

from bop_core.errors import AnnotationError


class GeminiError(AnnotationError):
    """Base class of the Gemini annotator's errors."""


class GeminiConfigError(GeminiError):
    """The annotator is misconfigured: no API key, unreadable config file, bad option."""


class GeminiBudgetError(GeminiError):
    """The per-run request budget (``max_requests``) is spent."""


class GeminiUnavailableError(GeminiError):
    """The service did not answer usably within the retries (timeouts, 429, 5xx)."""


class GeminiRequestError(GeminiError):
    """The service rejected the request (4xx other than 429): bad key, model or body.

    ``status`` is the HTTP status code.
    """

    def __init__(self, message: str, status: int):
        self.status = status
        super().__init__(message)


class PromptTemplateError(GeminiError):
    """A prompt template file is malformed (header, version or placeholders)."""
