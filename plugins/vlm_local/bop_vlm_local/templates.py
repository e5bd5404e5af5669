"""The versioned prompt templates (paper section 4.3.1) and how they become a chat message.

Templates are the text files ``prompt_templates/<name>.<version>.txt`` shipped with the
package. Their fields use ``str.format`` syntax (``{hints}``); a field named as an image
slot (``{image_a}``, ``{frames}``) marks where images go in the user message, every other
field is replaced by text. Literal braces are written ``{{`` and ``}}``.
"""

from __future__ import annotations

import string
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

from bop_core.errors import AnnotationError

TEMPLATE_PACKAGE = "bop_vlm_local"
TEMPLATE_FOLDER = "prompt_templates"
SAME_STATE = "same_state"
CLASSIFY_SKILL = "classify_skill"


@dataclass(frozen=True)
class PromptTemplate:
    """One prompt: ``name`` (e.g. ``"same_state"``), ``version`` (``"v1"``), its text, and
    ``source`` (the file it was read from, for error messages)."""

    name: str
    version: str
    text: str
    source: str

    @property
    def key(self) -> str:
        """``<name>.<version>``, recorded in every answer's rationale."""
        return f"{self.name}.{self.version}"

    def fields(self) -> list[str]:
        """The field names the template uses, in order of first appearance."""
        names: list[str] = []
        for _, name, _, _ in _parse(self.text, self.source):
            if name is not None and name not in names:
                names.append(name)
        return names

    def render(self, text_fields: dict[str, str],
               image_slots: dict[str, list[Any]]) -> RenderedPrompt:
        """The user message content (chat parts) and the images in the order they appear.

        ``text_fields`` maps field name -> text; ``image_slots`` maps field name -> the
        images (PIL) placed there (an empty list places none). Raises
        :class:`AnnotationError` naming the template file and line when the template uses
        a field that is neither, uses a format spec or conversion, or leaves out an image
        slot (those images would silently not be sent).
        """
        rendered = RenderedPrompt()
        used: set[str] = set()
        for literal, name, spec, conversion in _parse(self.text, self.source):
            rendered.add_text(literal)
            if name is None:
                continue
            line = _line_of(self.text, name)
            if spec or conversion:
                raise AnnotationError(f"{self.source}:{line}: field {{{name}}} must be plain "
                                      "(no format spec or !conversion)")
            used.add(name)
            if name in image_slots:
                for image in image_slots[name]:
                    rendered.add_image(image)
            elif name in text_fields:
                rendered.add_text(text_fields[name])
            else:
                known = sorted([*text_fields, *image_slots])
                raise AnnotationError(f"{self.source}:{line}: unknown field {{{name}}}; this "
                                      f"prompt has {known} (write literal braces as {{{{ }}}})")
        missing = sorted(set(image_slots) - used)
        if missing:
            raise AnnotationError(f"{self.source}: image slot(s) {missing} are not used; add "
                                  "them where the images belong in the prompt")
        return rendered


@dataclass
class RenderedPrompt:
    """A user message: ``content`` as chat parts (``{"type": "text", "text": ...}`` and
    ``{"type": "image"}``) and ``images`` in the order of their parts."""

    content: list[dict[str, str]] = field(default_factory=list)
    images: list[Any] = field(default_factory=list)

    def add_text(self, text: str) -> None:
        if not text:
            return
        if self.content and self.content[-1]["type"] == "text":
            self.content[-1]["text"] += text
        else:
            self.content.append({"type": "text", "text": text})

    def add_image(self, image: Any) -> None:
        self.content.append({"type": "image"})
        self.images.append(image)

    def messages(self) -> list[dict[str, Any]]:
        """The conversation for ``apply_chat_template``: one user turn."""
        return [{"role": "user", "content": [dict(part) for part in self.content]}]


def _parse(text: str, source: str) -> list[tuple[str, str | None, str | None, str | None]]:
    try:
        return list(string.Formatter().parse(text))
    except ValueError as exc:
        raise AnnotationError(f"{source}: malformed template ({exc}); write literal braces "
                              "as {{ and }}") from None


def _line_of(text: str, name: str) -> int:
    index = text.find("{" + name)
    return text.count("\n", 0, index) + 1 if index >= 0 else 1


def load_prompt_template(name: str, version: str = "v1") -> PromptTemplate:
    """The shipped template ``prompt_templates/<name>.<version>.txt``.

    Raises :class:`AnnotationError` listing the shipped templates when there is none.
    """
    folder = resources.files(TEMPLATE_PACKAGE).joinpath(TEMPLATE_FOLDER)
    filename = f"{name}.{version}.txt"
    entry = folder.joinpath(filename)
    if not entry.is_file():
        shipped = sorted(p.name for p in folder.iterdir()
                         if p.name.endswith(".txt") and p.name.count(".") == 2)
        raise AnnotationError(f"no prompt template {filename!r} in {TEMPLATE_PACKAGE}/"
                              f"{TEMPLATE_FOLDER}; shipped: {shipped}")
    text = entry.read_text(encoding="utf-8")
    return PromptTemplate(name=name, version=version, text=text.rstrip("\n"),
                          source=f"{TEMPLATE_PACKAGE}/{TEMPLATE_FOLDER}/{filename}")
