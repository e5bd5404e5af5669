"""Build on Priors: learn long-horizon robot tasks from a handful of unlabeled skill demos.

The symbolic half (``bop_core.graph``, ``bop_core.abstraction``, ``bop_core.planning``)
imports no learning stack; heavy libraries are imported where they are used.
"""

__version__ = "0.1.0"
