"""Learning a STRIPS/PDDL domain from a transition graph, and checking it.

This package is import-light: importing it loads neither the ASP solver (clingo) nor
networkx. Import what you need from its modules, e.g.
``from bop_core.abstraction.verify import verify_abstraction``; the verifier's two public
names are also available here and load on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["VerificationResult", "verify_abstraction"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        return getattr(importlib.import_module("bop_core.abstraction.verify"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
