"""A small HTTP client for the Gemini ``generateContent`` REST method.

``POST {base_url}/models/{model}:generateContent`` with the JSON request body and the API
key in the ``x-goog-api-key`` header (never in the URL, so it cannot end up in an access
log or in httpx's request log lines).

Failure handling:

- timeouts (``timeout_s`` seconds per request), connection errors, a reply body that is
  not a JSON object, HTTP 429 and 5xx are retried up to ``max_retries`` times. The wait
  before a retry is the server's ``Retry-After`` (seconds or an HTTP date) when given,
  else ``backoff_initial_s * 2**attempt`` scaled by a seeded jitter in [0.5, 1]; both are
  capped at ``backoff_max_s``. A ``Retry-After`` beyond the cap gives up at once.
- other 4xx raise :class:`~bop_vlm_gemini.errors.GeminiRequestError` at once.
- every HTTP request sent (retries included) counts against ``max_requests``, the budget
  of one annotator instance (one run); an exhausted budget raises
  :class:`~bop_vlm_gemini.errors.GeminiBudgetError` before anything is sent.
"""

from __future__ import annotations

import email.utils
import json
import logging
import random
import time
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any

import httpx

from bop_vlm_gemini.config import ApiKey
from bop_vlm_gemini.errors import (
    GeminiBudgetError,
    GeminiConfigError,
    GeminiRequestError,
    GeminiUnavailableError,
)

logger = logging.getLogger("bop_vlm_gemini")

RETRYABLE_STATUS = frozenset({429, 500, 502, 503, 504})


def parse_retry_after(value: str | None, now: datetime | None = None) -> float | None:
    """Seconds to wait from a ``Retry-After`` header (delta-seconds or HTTP date), or None."""
    if value is None or not value.strip():
        return None
    text = value.strip()
    try:
        return max(0.0, float(text))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(text)
    except (TypeError, ValueError):
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return max(0.0, (when - (now or datetime.now(UTC))).total_seconds())


def _error_message(response: httpx.Response) -> str:
    """The service's ``error.message`` (or the start of the body)."""
    try:
        data = response.json()
        message = data.get("error", {}).get("message") if isinstance(data, dict) else None
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
        message = None
    return str(message) if message else response.text[:200]


class GeminiClient:
    """Sends ``generateContent`` requests with timeouts, retries and a request budget.

    ``sleep`` is called with the seconds to wait between attempts (tests pass a recorder);
    ``seed`` fixes the backoff jitter. ``requests_sent`` counts HTTP requests so far.
    """

    def __init__(self, api_key: ApiKey | None, *, base_url: str, model: str,
                 timeout_s: float = 60.0, max_retries: int = 4, backoff_initial_s: float = 1.0,
                 backoff_max_s: float = 60.0, max_requests: int | None = 1000, seed: int = 0,
                 sleep: Callable[[float], None] = time.sleep,
                 transport: httpx.BaseTransport | None = None):
        if timeout_s <= 0 or max_retries < 0 or backoff_initial_s < 0 or backoff_max_s < 0:
            raise GeminiConfigError(
                f"timeout_s ({timeout_s}) must be > 0; max_retries ({max_retries}), "
                f"backoff_initial_s ({backoff_initial_s}) and backoff_max_s ({backoff_max_s}) "
                "must be >= 0")
        if max_requests is not None and max_requests < 0:
            raise GeminiConfigError(f"max_requests must be >= 0 or None, got {max_requests}")
        self._key = api_key
        self.base_url = base_url.rstrip("/")
        self.model = model
        self.timeout_s = timeout_s
        self.max_retries = max_retries
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.max_requests = max_requests
        self.requests_sent = 0
        self._sleep = sleep
        self._jitter = random.Random(seed)
        self._http = httpx.Client(timeout=httpx.Timeout(timeout_s), transport=transport)

    @property
    def url(self) -> str:
        return f"{self.base_url}/models/{self.model}:generateContent"

    def __repr__(self) -> str:
        return (f"GeminiClient(model={self.model!r}, base_url={self.base_url!r}, "
                f"requests_sent={self.requests_sent})")

    def close(self) -> None:
        self._http.close()

    def _redact(self, text: str) -> str:
        return self._key.redact(text) if self._key is not None else text

    def _backoff(self, attempt: int) -> float:
        delay = self.backoff_initial_s * (2 ** attempt) * self._jitter.uniform(0.5, 1.0)
        return min(delay, self.backoff_max_s)

    def _send(self, body: dict[str, Any]) -> httpx.Response:
        if self._key is None:
            raise GeminiConfigError(
                "no Gemini API key: set GEMINI_API_KEY (or GOOGLE_API_KEY), or put api_key "
                "into the config file (~/.config/bop/gemini.toml or $BOP_GEMINI_CONFIG)")
        if self.max_requests is not None and self.requests_sent >= self.max_requests:
            raise GeminiBudgetError(
                f"the request budget of this run ({self.max_requests} requests to "
                f"{self.model}) is spent; answers so far are kept (annotations.json and the "
                "response cache): raise max_requests or re-run later to continue")
        self.requests_sent += 1
        headers = {"x-goog-api-key": self._key.reveal(), "content-type": "application/json"}
        return self._http.post(self.url, content=json.dumps(body).encode("utf-8"),
                               headers=headers)

    def generate_content(self, body: dict[str, Any], what: str = "request") -> dict[str, Any]:
        """The JSON reply (``GenerateContentResponse``) to the request ``body``.

        ``what`` names the query in error messages (e.g. ``"same_state a:end vs b:start"``).
        Raises :class:`GeminiUnavailableError` when every attempt failed transiently,
        :class:`GeminiRequestError` for a rejected request, :class:`GeminiBudgetError`
        and :class:`GeminiConfigError` (no key) before sending.
        """
        problems: list[str] = []
        for attempt in range(self.max_retries + 1):
            started = time.perf_counter()
            delay: float | None = None
            try:
                response = self._send(body)
            except httpx.TimeoutException:
                problems.append(f"timed out after {self.timeout_s:g} s")
            except httpx.TransportError as exc:
                problems.append(self._redact(f"connection failed ({type(exc).__name__}: {exc})"))
            else:
                elapsed = time.perf_counter() - started
                logger.info("gemini %s: %s attempt %d -> HTTP %d in %.2f s", self.model, what,
                            attempt + 1, response.status_code, elapsed)
                if response.status_code == 200:
                    try:
                        data = response.json()
                    except (json.JSONDecodeError, UnicodeDecodeError):
                        data = None
                    if isinstance(data, dict):
                        return data
                    problems.append("HTTP 200 with a body that is not a JSON object")
                elif response.status_code in RETRYABLE_STATUS:
                    problems.append(self._redact(f"HTTP {response.status_code}: "
                                                 f"{_error_message(response)}"))
                    delay = parse_retry_after(response.headers.get("retry-after"))
                    if delay is not None and delay > self.backoff_max_s:
                        raise GeminiUnavailableError(
                            f"gemini {self.model}, {what}: the service asks to wait {delay:.0f} s "
                            f"(Retry-After), more than backoff_max_s={self.backoff_max_s:g} s; "
                            "try again later or raise backoff_max_s")
                else:
                    raise GeminiRequestError(
                        self._redact(f"gemini {self.model}, {what}: HTTP "
                                     f"{response.status_code}: {_error_message(response)}; "
                                     "check the API key, the model name and the base URL"),
                        status=response.status_code)
            if attempt == self.max_retries:
                break
            wait = delay if delay is not None else self._backoff(attempt)
            logger.info("gemini %s: %s: %s; retrying in %.2f s", self.model, what,
                        problems[-1], wait)
            self._sleep(wait)
        raise GeminiUnavailableError(
            f"gemini {self.model}, {what}: no usable reply after {len(problems)} attempt(s): "
            + "; ".join(problems) + ". Answers so far are kept; re-run to continue")
