"""The one exception hierarchy of the framework.

Every error says what was wrong, where (file, line, field, step) and, where it can,
what to do about it. Catch :class:`BopError` to handle any framework failure.
"""

from __future__ import annotations

from pathlib import Path


class BopError(Exception):
    """Base class of every error the framework raises on purpose."""


class InputFormatError(BopError, ValueError):
    """A file or record given by the user is malformed.

    ``source`` names the file (or stream), ``line`` the 1-based line when known.
    """

    def __init__(self, message: str, source: str | Path | None = None, line: int | None = None):
        self.source = str(source) if source is not None else None
        self.line = line
        where = ""
        if self.source is not None:
            where = self.source + (f":{line}" if line is not None else "")
        elif line is not None:
            where = f"line {line}"
        super().__init__(f"{where}: {message}" if where else message)


class GraphFormatError(InputFormatError):
    """A transition graph (JSON or clingo facts) is malformed or inconsistent."""


class PDDLError(InputFormatError):
    """A PDDL domain, problem or plan cannot be parsed or is inconsistent."""


class DemonstrationError(InputFormatError):
    """A demonstration directory or record is malformed (missing file, NaNs, empty)."""


class PluginError(BopError):
    """A plugin failed to import, registered a bad object, or a backend name is unknown."""


class AbstractionError(BopError):
    """The abstraction solver found no STRIPS model for a graph within the tried bounds.

    ``tried`` lists the bounds that were tried; ``conflicts`` the nodes/edges that could
    not be explained (when the solver could isolate them).
    """

    def __init__(self, message: str, tried: list | None = None, conflicts: list | None = None):
        self.tried = list(tried or [])
        self.conflicts = list(conflicts or [])
        super().__init__(message)


class VerificationError(BopError):
    """A learned domain does not regenerate the graph it was learned from."""


class PlanningError(BopError):
    """The planner failed: unsolvable task, malformed input or planner crash."""


class UnsolvableTaskError(PlanningError):
    """The planner proved that no plan reaches the goal from the initial state."""


class GeometryError(BopError):
    """A pose, rotation or transform is malformed (wrong shape, non-finite, not unit/orthonormal).

    Deliberately not a ``ValueError``: raised inside a pydantic validator it propagates as
    itself instead of being folded into a ``ValidationError``.
    """


class PlatformError(BopError):
    """A platform (robot or simulator) cannot do what was asked: not reset, stopped, bad action."""


class PerceptionError(PlatformError):
    """A perception stack cannot deliver pose estimates (sensor down, no calibration)."""


class ControlError(PlatformError):
    """A control prior cannot track a reference or find a feasible reference trajectory."""


class AnnotationError(BopError):
    """An annotator backend failed: service error, or an answer outside the vocabulary."""


class PolicyError(BopError):
    """A skill policy got an observation or history it cannot use (wrong shape, not reset)."""


class PolicyFileError(InputFormatError, PolicyError):
    """A saved skill policy (directory, ``config.json``, weights) is missing, corrupt or
    does not match what loads it (observation layout, format version, tensor shapes).

    ``source`` names the file or directory; the message says which field and what to do.
    """
