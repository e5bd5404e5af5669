"""Where the Gemini annotator's settings and API key come from.

Precedence, highest first: keyword arguments of the annotator, environment variables,
the config file, the defaults below.

- API key: ``api_key`` argument, else the environment variable named by ``api_key_env``
  (default ``GEMINI_API_KEY``, then ``GOOGLE_API_KEY``), else ``api_key`` in the config
  file.
- Config file (TOML): ``$BOP_GEMINI_CONFIG``, else ``~/.config/bop/gemini.toml``; keys
  ``api_key``, ``model``, ``base_url``, ``cache_dir`` (all optional). A file that holds a
  key and is readable by group or others is used, with a warning.
- ``BOP_GEMINI_MODEL``, ``BOP_GEMINI_BASE_URL``, ``BOP_GEMINI_CACHE_DIR`` override the
  file's ``model``, ``base_url`` and ``cache_dir``.

The key lives only in memory: :class:`ApiKey` hides it from ``repr``/``str``, it is sent
only in the ``x-goog-api-key`` header and never written to a run directory, the cache or
a log.
"""

from __future__ import annotations

import logging
import os
import stat
import tomllib
from dataclasses import dataclass
from pathlib import Path

from bop_vlm_gemini.errors import GeminiConfigError

#: A Gemini Flash model (paper 6.1.1 used Gemini 3 Flash; override with ``model=``).
DEFAULT_MODEL = "gemini-2.5-flash"
DEFAULT_BASE_URL = "https://generativelanguage.googleapis.com/v1beta"
DEFAULT_KEY_ENVS = ("GEMINI_API_KEY", "GOOGLE_API_KEY")
CONFIG_ENV = "BOP_GEMINI_CONFIG"
_CONFIG_KEYS = {"api_key", "model", "base_url", "cache_dir"}

logger = logging.getLogger("bop_vlm_gemini")


class ApiKey:
    """An API key that never shows itself in ``repr``, ``str`` or f-strings."""

    __slots__ = ("_value",)

    def __init__(self, value: str):
        if not value or not value.strip() or any(c.isspace() for c in value.strip()):
            raise GeminiConfigError("the Gemini API key is empty or contains whitespace; "
                                    "check GEMINI_API_KEY or the config file")
        self._value = value.strip()

    def reveal(self) -> str:
        """The key itself (for the request header only)."""
        return self._value

    def redact(self, text: str) -> str:
        """``text`` with every occurrence of the key replaced by ``***``."""
        return text.replace(self._value, "***")

    def __repr__(self) -> str:
        return "ApiKey(***)"

    __str__ = __repr__


def default_config_path() -> Path:
    """``$BOP_GEMINI_CONFIG`` or ``~/.config/bop/gemini.toml`` (``$XDG_CONFIG_HOME`` honoured)."""
    explicit = os.environ.get(CONFIG_ENV)
    if explicit:
        return Path(explicit).expanduser()
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "bop" / "gemini.toml"


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/bop/gemini`` or ``~/.cache/bop/gemini``."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "bop" / "gemini"


def read_config_file(path: Path) -> dict[str, str]:
    """The settings of the TOML config file ``path`` (empty when it does not exist).

    Raises :class:`GeminiConfigError` naming the file for invalid TOML, unknown keys or
    non-string values.
    """
    if not path.is_file():
        return {}
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise GeminiConfigError(f"{path}: cannot read the Gemini config file ({exc})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise GeminiConfigError(f"{path}: invalid TOML ({exc})") from exc
    unknown = sorted(set(data) - _CONFIG_KEYS)
    if unknown:
        raise GeminiConfigError(f"{path}: unknown keys {unknown}; allowed are "
                                f"{sorted(_CONFIG_KEYS)}")
    for key, value in data.items():
        if not isinstance(value, str):
            raise GeminiConfigError(f"{path}: field {key!r} must be a string, got "
                                    f"{type(value).__name__}")
    if "api_key" in data:
        try:
            mode = path.stat().st_mode
        except OSError:
            mode = 0
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            logger.warning("%s holds a Gemini API key and is readable by other users; "
                           "run: chmod 600 %s", path, path)
    return dict(data)


@dataclass(frozen=True)
class GeminiSettings:
    """Resolved settings of one annotator (see the module docstring)."""

    model: str
    base_url: str
    api_key: ApiKey | None
    cache_dir: Path | None
    config_file: Path


def resolve_settings(*, model: str | None = None, base_url: str | None = None,
                     api_key: str | None = None, api_key_env: str | None = None,
                     cache_dir: str | os.PathLike[str] | None = None, use_cache: bool = True,
                     config_file: str | os.PathLike[str] | None = None) -> GeminiSettings:
    """Combine arguments, environment and config file (module docstring order).

    The key may be missing here (answers may all come from the cache);
    :class:`~bop_vlm_gemini.client.GeminiClient` raises :class:`GeminiConfigError`
    when it has to send a request without one.
    """
    path = Path(config_file).expanduser() if config_file is not None else default_config_path()
    file_settings = read_config_file(path)
    key_text = api_key
    if key_text is None:
        names = (api_key_env,) if api_key_env else DEFAULT_KEY_ENVS
        key_text = next((os.environ[n] for n in names if os.environ.get(n)), None)
    if key_text is None:
        key_text = file_settings.get("api_key")
    resolved_model = (model or os.environ.get("BOP_GEMINI_MODEL") or file_settings.get("model")
                      or DEFAULT_MODEL).strip()
    if resolved_model.startswith("models/"):
        resolved_model = resolved_model[len("models/"):]
    if not resolved_model or "/" in resolved_model or any(c.isspace() for c in resolved_model):
        raise GeminiConfigError(f"model name {resolved_model!r} must be a single Gemini model "
                                "id such as 'gemini-2.5-flash'")
    resolved_url = (base_url or os.environ.get("BOP_GEMINI_BASE_URL")
                    or file_settings.get("base_url") or DEFAULT_BASE_URL).rstrip("/")
    if not resolved_url.startswith(("http://", "https://")):
        raise GeminiConfigError(f"base URL {resolved_url!r} must start with http:// or https://")
    resolved_cache: Path | None = None
    if use_cache:
        chosen = (cache_dir or os.environ.get("BOP_GEMINI_CACHE_DIR")
                  or file_settings.get("cache_dir"))
        resolved_cache = Path(chosen).expanduser() if chosen else default_cache_dir()
    return GeminiSettings(model=resolved_model, base_url=resolved_url,
                          api_key=ApiKey(key_text) if key_text else None,
                          cache_dir=resolved_cache, config_file=path)
