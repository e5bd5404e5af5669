"""Reference levels of recorded actions: which control prior each demonstration step used.

A platform may execute skills through more than one control prior (the executor's module
docstring): a per-period tracker (the default level, ``None``) and, say, a navigation
module that takes a goal. A demonstration says at which level its actions are in its
metadata:

- ``metadata["reference_level"] = name``: every step at level ``name``;
- ``metadata["reference_levels"] = [[first step, name or null], ...]``: consecutive
  segments in order, the first starting at step 0 (a forklift load: the approach at the
  navigation level, then the line drive, lift and retract per period).

A skill whose demonstrations change level is trained as an automaton whose phases never
straddle a level change (:func:`segment_by_levels`): each segment at a named level is one
phase, each segment at the default level is split into ``n_phases`` phases by the
change-point segmentation; the layout's per-phase entries
(:class:`~bop_core.oracle.PhaseAnchor`) keep each phase's level for the executor.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from bop_core.data.demonstration import Demonstration
from bop_core.errors import DemonstrationError
from bop_core.segmentation import Segmentation, SkillSegmentation

Level = str | None


def level_segments(demo: Demonstration) -> list[tuple[int, Level]]:
    """``[(first step, level), ...]`` of ``demo`` (module docstring); one segment when its
    metadata names no ``reference_levels``. Raises :class:`DemonstrationError` naming the
    field for malformed segments."""
    steps = len(demo.actions)
    raw = demo.metadata.get("reference_levels")
    if raw is None:
        return [(0, demo.metadata.get("reference_level"))]
    try:
        segments = [(int(first), None if level is None else str(level)) for first, level in raw]
    except (TypeError, ValueError) as exc:
        raise DemonstrationError(f"demonstration {demo.id!r}: metadata field "
                                 f"'reference_levels' must be [first step, level] pairs, got "
                                 f"{raw!r}", demo.id) from exc
    firsts = [first for first, _ in segments]
    increasing = all(b > a for a, b in zip(firsts, firsts[1:], strict=False))
    if not segments or firsts[0] != 0 or not increasing or firsts[-1] >= steps:
        raise DemonstrationError(f"demonstration {demo.id!r}: 'reference_levels' segments "
                                 f"{raw!r} must start at step 0 and increase within its "
                                 f"{steps} steps", demo.id)
    return segments


def _slice(demo: Demonstration, start: int, end: int) -> Demonstration:
    times = np.asarray(demo.times, dtype=float)
    return demo.model_copy(update={
        "times": times[start:end] - times[start], "actions": np.asarray(demo.actions)[start:end],
        "observations": {k: np.asarray(v)[start:end] for k, v in demo.observations.items()}})


def segment_by_levels(demos: Sequence[Demonstration], n_phases: int | None,
                      segment: Callable[[Sequence[Demonstration], int | None],
                                        SkillSegmentation]
                      ) -> tuple[SkillSegmentation, tuple[Level, ...]]:
    """The phases of one skill's demonstrations and the level of each phase (module
    docstring). ``segment(demos, n_phases)`` segments default-level parts (the change-point
    segmentation). Without level changes this is ``segment(demos, n_phases)`` and no phase
    levels. Raises :class:`DemonstrationError` naming two demonstrations whose level
    sequences differ."""
    segments = {d.id: level_segments(d) for d in demos}
    sequences = {d.id: tuple(level for _, level in segments[d.id]) for d in demos}
    first = demos[0].id
    for demo in demos[1:]:
        if sequences[demo.id] != sequences[first]:
            raise DemonstrationError(
                f"demonstrations {first!r} and {demo.id!r} of one skill change reference level "
                f"differently ({list(sequences[first])} vs {list(sequences[demo.id])}); record "
                "every demonstration of a skill through the same control priors", demo.id)
    levels = sequences[first]
    if len(levels) == 1:
        return segment(demos, n_phases), ()
    bounds = {d.id: [f for f, _ in segments[d.id]] + [len(d.actions)] for d in demos}
    breakpoints: dict[str, list[int]] = {d.id: [] for d in demos}
    phase_levels: list[Level] = []
    for k, level in enumerate(levels):
        if level is None:
            parts = [_slice(d, bounds[d.id][k], bounds[d.id][k + 1]) for d in demos]
            inner = segment(parts, n_phases)
            for demo, seg in zip(demos, inner.segmentations, strict=True):
                breakpoints[demo.id] += [bounds[demo.id][k] + b for b in seg.breakpoints]
            phase_levels += [None] * inner.n_phases
        else:
            phase_levels.append(level)
        if k + 1 < len(levels):
            for demo in demos:
                breakpoints[demo.id].append(bounds[demo.id][k + 1])
    final = []
    for demo in demos:
        times = np.asarray(demo.times, dtype=float)
        points = breakpoints[demo.id]
        final.append(Segmentation(demonstration_id=demo.id, n_samples=len(demo.actions),
                                  breakpoints=tuple(points),
                                  breakpoint_times=tuple(float(times[b]) for b in points)))
    return (SkillSegmentation(n_phases=len(phase_levels),
                              detected_phases={d.id: len(phase_levels) for d in demos},
                              segmentations=final), tuple(phase_levels))
