"""An on-disk cache of usable Gemini replies, so that a re-run costs no requests.

The key is the SHA-256 of: the model name, the prompt's ``name@version`` and body digest,
the query kind, the SHA-256 of every image's pixels (dtype, shape and bytes, in prompt
order), the rendered prompt text (hints, trajectory summary, vocabulary) and the response
schema. Entries are JSON files ``<dir>/<key[:2]>/<key>.json`` written atomically (a
temporary file, then a rename), holding the model, the prompt id, the reply text and its
finish reason - never the API key or the images. Only usable replies are stored, so a
refused or malformed answer is asked again on the next run. A corrupt entry is ignored
(with a warning) and overwritten.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from bop_core.graph.io import atomic_write_text

logger = logging.getLogger("bop_vlm_gemini")

CACHE_FORMAT = "bop-vlm-gemini-cache"
CACHE_VERSION = 1


def image_digest(image: np.ndarray) -> str:
    """SHA-256 (hex) of an image's dtype, shape and pixel bytes."""
    hasher = hashlib.sha256()
    hasher.update(f"{image.dtype.str}{image.shape}".encode())
    hasher.update(np.ascontiguousarray(image).tobytes())
    return hasher.hexdigest()


def cache_key(*, model: str, prompt_id: str, prompt_digest: str, kind: str,
              image_digests: Sequence[str], prompt_text: str,
              schema: dict[str, Any]) -> str:
    """The cache key of one query (module docstring)."""
    material = json.dumps({"model": model, "prompt": prompt_id, "digest": prompt_digest,
                           "kind": kind, "images": list(image_digests), "text": prompt_text,
                           "schema": schema}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(material.encode("utf-8")).hexdigest()


class ResponseCache:
    """Usable replies by cache key under ``directory``; ``hits``/``misses`` count lookups."""

    def __init__(self, directory: str | Path):
        self.directory = Path(directory)
        self.hits = 0
        self.misses = 0

    def _path(self, key: str) -> Path:
        return self.directory / key[:2] / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        """The stored reply ``{"text", "finish_reason"}`` for ``key``, or None."""
        path = self._path(key)
        try:
            entry = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            self.misses += 1
            return None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            logger.warning("ignoring corrupt Gemini cache entry %s (%s)", path, exc)
            self.misses += 1
            return None
        reply = entry.get("reply") if isinstance(entry, dict) else None
        if (not isinstance(reply, dict) or entry.get("format") != CACHE_FORMAT
                or entry.get("version") != CACHE_VERSION or not isinstance(reply.get("text"), str)):
            logger.warning("ignoring Gemini cache entry %s with an unknown layout", path)
            self.misses += 1
            return None
        self.hits += 1
        return reply

    def put(self, key: str, *, model: str, prompt_id: str, text: str,
            finish_reason: str | None) -> None:
        """Store one usable reply atomically."""
        entry = {"format": CACHE_FORMAT, "version": CACHE_VERSION, "model": model,
                 "prompt": prompt_id, "created_at": datetime.now(UTC).isoformat(),
                 "reply": {"text": text, "finish_reason": finish_reason}}
        atomic_write_text(self._path(key), json.dumps(entry, indent=1) + "\n")
