"""Versioned prompt templates (paper section 4.3.1), shipped as package data.

Each template is a UTF-8 text file under ``bop_vlm_gemini/prompts/``: header lines
``# key: value`` (``name``, ``version`` and ``placeholders``, a space-separated list),
a line ``---``, then the body with ``${placeholder}`` fields (:class:`string.Template`
syntax; ``$$`` is a literal dollar). Loading checks that the body uses exactly the
declared placeholders, so a template edited without updating its header fails loudly
instead of sending a broken prompt. :attr:`PromptTemplate.prompt_id` (``name@version``)
and :attr:`PromptTemplate.digest` (SHA-256 of the body) both enter the response-cache
key, so a changed prompt never reuses answers to the old one.
"""

from __future__ import annotations

import hashlib
import string
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from bop_vlm_gemini.errors import PromptTemplateError

STATE_EQUIVALENCE = "state_equivalence"
SKILL_CLASSIFICATION = "skill_classification"
_SEPARATOR = "---"
_REQUIRED_HEADER = ("name", "version", "placeholders")


@dataclass(frozen=True)
class PromptTemplate:
    """One prompt: its name, version string, declared placeholders and body text."""

    name: str
    version: str
    placeholders: frozenset[str]
    body: str
    source: str

    @property
    def prompt_id(self) -> str:
        """``"<name>@<version>"``, e.g. ``"state_equivalence@1"``."""
        return f"{self.name}@{self.version}"

    @property
    def digest(self) -> str:
        """SHA-256 (hex) of the template body."""
        return hashlib.sha256(self.body.encode("utf-8")).hexdigest()

    def render(self, **values: str) -> str:
        """The prompt text with every placeholder filled.

        Raises :class:`PromptTemplateError` naming the template file when a declared
        placeholder has no value or an undeclared one is given.
        """
        given = set(values)
        missing = sorted(self.placeholders - given)
        extra = sorted(given - self.placeholders)
        if missing or extra:
            raise PromptTemplateError(
                f"{self.source}: template {self.prompt_id} needs placeholders "
                f"{sorted(self.placeholders)}; missing {missing}, unexpected {extra}")
        return string.Template(self.body).substitute(values)


def parse_template(text: str, source: str) -> PromptTemplate:
    """Parse the text of a template file; errors name ``source`` and the line."""
    lines = text.splitlines()
    header: dict[str, str] = {}
    for number, line in enumerate(lines, start=1):
        if line.strip() == _SEPARATOR:
            body = "\n".join(lines[number:]).strip("\n") + "\n"
            break
        if not line.startswith("#"):
            raise PromptTemplateError(f"{source}:{number}: header lines start with '#'; end "
                                      f"the header with a line '{_SEPARATOR}'")
        key, colon, value = line[1:].partition(":")
        if colon and key.strip() in _REQUIRED_HEADER:
            header[key.strip()] = value.strip()
    else:
        raise PromptTemplateError(f"{source}: no '{_SEPARATOR}' line between header and body")
    missing = [key for key in _REQUIRED_HEADER if not header.get(key) and key != "placeholders"]
    if missing or "placeholders" not in header:
        raise PromptTemplateError(f"{source}: header lacks {missing or ['placeholders']}; "
                                  "give '# name:', '# version:' and '# placeholders:'")
    declared = frozenset(header["placeholders"].split())
    used: set[str] = set()
    for match in string.Template.pattern.finditer(body):
        if match.group("invalid") is not None:
            raise PromptTemplateError(f"{source}: a '$' that is not a placeholder; write '$$' "
                                      "for a literal dollar")
        if match.group("escaped") is None:
            used.add(match.group("named") or match.group("braced"))
    if used != declared:
        raise PromptTemplateError(
            f"{source}: the body uses placeholders {sorted(used)} but the header declares "
            f"{sorted(declared)}; make them agree (and bump '# version:' when the prompt "
            "changes)")
    return PromptTemplate(name=header["name"], version=header["version"],
                          placeholders=declared, body=body, source=source)


def load_template(name: str, directory: str | Path | None = None) -> PromptTemplate:
    """The template ``name`` from ``directory`` (default: the package's ``prompts/``).

    Raises :class:`PromptTemplateError` when the file is missing or malformed, or when
    its declared name differs from ``name``.
    """
    file_name = f"{name}.txt"
    if directory is None:
        resource = resources.files("bop_vlm_gemini").joinpath("prompts", file_name)
        source = f"bop_vlm_gemini/prompts/{file_name}"
        try:
            text = resource.read_text(encoding="utf-8")
        except (FileNotFoundError, OSError) as exc:
            raise PromptTemplateError(f"{source}: prompt template missing from the package "
                                      f"({exc}); reinstall bop-vlm-gemini") from exc
    else:
        path = Path(directory) / file_name
        source = str(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise PromptTemplateError(f"{source}: cannot read prompt template ({exc})") from exc
    template = parse_template(text, source)
    if template.name != name:
        raise PromptTemplateError(f"{source}: header says name {template.name!r}, expected "
                                  f"{name!r}")
    return template
