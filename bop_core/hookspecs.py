"""The hooks a ``bop`` plugin implements: one per backend kind.

A plugin is a module (or object) declared in the entry-point group ``bop`` of its
distribution, e.g. in its ``pyproject.toml``::

    [project.entry-points.bop]
    my_annotators = "my_package.bop_plugin"

and implementing any of the hooks below with :data:`hookimpl`::

    from bop_core.hookspecs import Backend, hookimpl

    @hookimpl
    def annotators() -> list[Backend]:
        return [Backend("annotator", "my-vlm", "my_package.vlm:MyAnnotator", "My VLM")]

Each hook returns a list of :class:`Backend`. ``factory`` is either a callable (called with
the keyword arguments of :func:`bop_core.plugins.load_backend`) or a lazy
``"module:attribute"`` string, imported only when the backend is loaded, so listing the
backends (``bop plugins``) never imports heavy code.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

import pluggy
from pydantic import BaseModel, ConfigDict, field_validator

#: The pluggy project name and the entry-point group plugins declare themselves in.
PROJECT_NAME = "bop"
ENTRY_POINT_GROUP = "bop"

hookspec = pluggy.HookspecMarker(PROJECT_NAME)
hookimpl = pluggy.HookimplMarker(PROJECT_NAME)

#: Backend kind -> the hook that returns backends of that kind.
HOOK_BY_KIND: dict[str, str] = {
    "annotator": "annotators",
    "abstraction_solver": "abstraction_solvers",
    "planner": "planners",
    "skill_policy": "skill_policies",
    "platform": "platforms",
    "perception": "perceptions",
    "scenario": "scenarios",
}
KIND_BY_HOOK: dict[str, str] = {hook: kind for kind, hook in HOOK_BY_KIND.items()}

_FACTORY_PATTERN = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")


class Backend(BaseModel):
    """One backend a plugin offers: ``Backend(kind, name, factory, description)``.

    - ``kind``: one of :data:`HOOK_BY_KIND` (``"annotator"``, ``"planner"``, ...); it
      must match the hook that returns it.
    - ``name``: the name users select it by (``bop ... --planner fast-downward``);
      unique within its kind across all installed plugins.
    - ``factory``: a callable returning the backend instance, or ``"module:attribute"``
      naming one (imported lazily).
    - ``description``: one line for ``bop plugins``.
    """

    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True)
    kind: str
    name: str
    factory: str | Callable[..., Any]
    description: str = ""

    def __init__(self, kind: str, name: str, factory: str | Callable[..., Any],
                 description: str = "") -> None:
        super().__init__(kind=kind, name=name, factory=factory, description=description)

    @field_validator("kind")
    @classmethod
    def _known_kind(cls, value: str) -> str:
        if value not in HOOK_BY_KIND:
            raise ValueError(f"unknown backend kind {value!r}; kinds are {sorted(HOOK_BY_KIND)}")
        return value

    @field_validator("name")
    @classmethod
    def _plain_name(cls, value: str) -> str:
        if not value.strip() or value != value.strip() or any(c.isspace() for c in value):
            raise ValueError(f"backend name {value!r} must be non-empty without whitespace")
        return value

    @field_validator("factory")
    @classmethod
    def _factory_form(cls, value: str | Callable[..., Any]) -> str | Callable[..., Any]:
        if isinstance(value, str) and not _FACTORY_PATTERN.match(value):
            raise ValueError(f"factory string {value!r} must look like 'package.module:attribute'")
        return value

    @property
    def factory_text(self) -> str:
        """The factory as ``module:qualname`` text (for listings)."""
        if isinstance(self.factory, str):
            return self.factory
        module = getattr(self.factory, "__module__", "?")
        qualname = getattr(self.factory, "__qualname__", type(self.factory).__name__)
        return f"{module}:{qualname}"


class BackendHooks:
    """Hook specifications; every hook takes no arguments and returns ``list[Backend]``."""

    @hookspec
    def annotators(self) -> list[Backend]:
        """Annotators (:class:`bop_core.protocols.Annotator`): VLM or reference labellers."""
        return []

    @hookspec
    def abstraction_solvers(self) -> list[Backend]:
        """Abstraction solvers (:class:`bop_core.protocols.AbstractionSolver`)."""
        return []

    @hookspec
    def planners(self) -> list[Backend]:
        """Classical planners (:class:`bop_core.protocols.Planner`)."""
        return []

    @hookspec
    def skill_policies(self) -> list[Backend]:
        """Skill policies (:class:`bop_core.protocols.SkillPolicy`): diffusion, VLA, ..."""
        return []

    @hookspec
    def platforms(self) -> list[Backend]:
        """Robot platforms and simulators (:class:`bop_core.protocols.Platform`)."""
        return []

    @hookspec
    def perceptions(self) -> list[Backend]:
        """Perception stacks (:class:`bop_core.protocols.Perception`)."""
        return []

    @hookspec
    def scenarios(self) -> list[Backend]:
        """End-to-end runs for ``bop demo`` (:class:`bop_core.protocols.Scenario`)."""
        return []
