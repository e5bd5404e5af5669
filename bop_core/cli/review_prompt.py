"""The terminal prompt shared by ``bop graph --interactive`` and ``bop review``."""

from __future__ import annotations

import getpass

import click


def ask_choice(item, default: str | None, no_default_note: str = ""):
    """Ask for one review decision: a choice (by number or name), ``s`` skip, ``q`` quit.

    ``default`` (the annotator's answer, if usable) is taken on Enter; ``no_default_note``
    is appended to the retry message when there is none.
    """
    from bop_core.graph.review import ReviewAction

    numbered = "  ".join(f"{i}) {c}" for i, c in enumerate(item.choices, 1))
    hint = f"Enter = {default!r}, " if default else ""
    while True:
        reply = click.prompt(f"{numbered}  [{hint}s = skip, q = quit]", default="",
                             show_default=False).strip()
        if reply == "" and default:
            return default
        if reply == "s":
            return ReviewAction.SKIP
        if reply == "q":
            return ReviewAction.STOP
        if reply.isdigit() and 1 <= int(reply) <= len(item.choices):
            return item.choices[int(reply) - 1]
        if reply in item.choices:
            return reply
        click.echo(f"please answer a number 1-{len(item.choices)}, a choice, s or q"
                   + ("" if default else no_default_note))


def reviewer_name(fallback: str = "reviewer") -> str:
    """The login name of the person at the terminal (``fallback`` when unknown)."""
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return fallback
