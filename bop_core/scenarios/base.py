"""What ``bop demo`` hands a scenario and what it gets back.

A scenario (backend kind ``"scenario"``, :class:`bop_core.protocols.Scenario`) runs the
method end to end on one platform or data source and writes a run directory with
``report.html``. Plugins register theirs with the ``scenarios`` hook; ``bop demo NAME``
runs one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

Progress = Callable[[str], None]


class ScenarioOptions(BaseModel):
    """The options every scenario understands (``None``: the scenario's default).

    - ``quick``: CI size (a few minutes at most), same code path.
    - ``seed``: every random draw of the run derives from it.
    - ``annotator`` / ``annotator_options``: the Annotator backend by name and its
      keyword arguments (e.g. the reference annotator's ``node_error``).
    - ``demos_per_skill``: demonstrations recorded per skill.
    - ``time_limit_s``: seconds for the ASP search.
    - ``trials``: evaluation trials.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")
    quick: bool = False
    seed: int = 0
    annotator: str = "reference"
    annotator_options: dict[str, Any] = {}
    demos_per_skill: int | None = Field(default=None, ge=1)
    time_limit_s: float | None = Field(default=None, gt=0)
    trials: int | None = Field(default=None, ge=1)


class ScenarioResult(BaseModel):
    """``ok`` only when every stage the scenario promises succeeded; ``failure`` says
    which did not. ``summary`` is the scenario's JSON-able record of the run."""

    report: str
    ok: bool
    failure: str = ""
    summary: dict[str, Any] = {}
