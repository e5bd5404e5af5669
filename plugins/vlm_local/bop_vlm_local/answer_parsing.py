"""Reading a free-text model reply as one of the allowed answers (generate mode)."""

from __future__ import annotations

import re

_SEPARATORS = re.compile(r"[\s_\-]+")
_EDGE_PUNCTUATION = " \t\r\n\"'`*.,;:!?()[]{}<>"
_YES = {"yes", "true", "same"}
_NO = {"no", "false", "different", "not"}


def normalize_answer(text: str) -> str:
    """Lower case, ``_`` / ``-`` / runs of whitespace as one space, no surrounding quotes,
    markdown emphasis or punctuation: ``" **Load_Pallet.** "`` -> ``"load pallet"``."""
    return _SEPARATORS.sub(" ", text.strip(_EDGE_PUNCTUATION).lower()).strip(_EDGE_PUNCTUATION)


def match_option(text: str, options: list[str]) -> tuple[str | None, bool]:
    """The option ``text`` names, and whether it is the whole reply.

    The reply matches an option exactly after :func:`normalize_answer`; otherwise, when
    exactly one option occurs in it as a whole-word phrase (or one found option contains
    every other found one, e.g. "load pallet" over "pallet"), that option with ``False``.
    ``(None, False)`` when no option or several unrelated options occur (off-vocabulary or
    ambiguous replies, refusals, empty text).
    """
    reply = normalize_answer(text)
    table = {normalize_answer(option): option for option in options}
    if reply in table:
        return table[reply], True
    found = [norm for norm in table
             if norm and re.search(rf"(?<![a-z0-9]){re.escape(norm)}(?![a-z0-9])", reply)]
    covering = [norm for norm in found if all(other in norm for other in found)]
    if len(covering) == 1:
        return table[covering[0]], False
    return None, False


def parse_yes_no(text: str) -> bool | None:
    """``True`` for a reply starting with yes / true / same, ``False`` for no / false /
    different / not, ``None`` for anything else (including an empty reply)."""
    words = re.findall(r"[a-z0-9]+", normalize_answer(text))
    if words and words[0] in _YES:
        return True
    if words and words[0] in _NO:
        return False
    return None
