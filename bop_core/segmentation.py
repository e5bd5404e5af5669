"""Change-point segmentation of a demonstration's motion signal (paper sections 3.2, 4.4.1).

A skill demonstration is split into the phases of its skill automaton (approach, contact,
retract, ...) at the change points of the control reference's motion. The same breakpoints
give the termination labels of the sub-policies: a window of ``delta`` samples centred on
each breakpoint (and on the end of the demonstration) is the positive class.

Signal. ``Demonstration.actions[t]`` is the control-reference displacement commanded at
``times[t]`` (platform units, e.g. metres and radians per step). Its velocity is the
displacement divided by the sample period (units per second); with
``SegmentationConfig.reference="position"`` the actions are read as absolute references
and differentiated in time instead. The acceleration is the time derivative of the
(optionally smoothed) velocity. Each channel is normalised by a robust estimate of its noise
level so the penalty is in units of noise variance and does not depend on the platform's
units.

Detection uses the ``ruptures`` library: exact PELT / optimal partitioning through its C
kernel implementation for the ``l2`` and ``rbf`` costs, and its Python PELT / dynamic
programming for ``l1`` and ``normal``.

Indices. A breakpoint ``b`` is the index of the first sample of a new phase; phases are
half-open sample ranges ``[start, end)`` that tile ``[0, T)``.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.ndimage import uniform_filter1d

from bop_core.data.demonstration import Demonstration
from bop_core.errors import DemonstrationError

#: 1 / Phi^-1(3/4): converts a median absolute deviation into a Gaussian standard deviation.
_MAD_TO_SIGMA = 1.4826


class SegmentationConfig(BaseModel):
    """How breakpoints are detected.

    ``penalty`` is the cost of one breakpoint in units of (normalised) noise variance; None
    uses :func:`default_penalty` (BIC-style, and each breakpoint must explain at least
    ``min_variance_fraction`` of the signal's variance). Larger values give fewer phases.
    ``min_size`` is the shortest phase in samples. ``model`` is the ruptures cost: ``l2``
    (changes of mean velocity, the usual choice), ``rbf`` (changes of distribution), ``l1``
    (robust mean) or ``normal`` (mean and covariance). ``signal`` picks the motion signal;
    ``smoothing`` is the width in samples of a centred moving average applied to the
    velocity before anything else (1 = none). ``noise_floor`` bounds the per-channel noise
    estimate below by this fraction of the channel's standard deviation, so nearly
    noise-free smooth signals are not cut at every small bend. ``jump`` is the breakpoint
    grid (samples) of the Python searches used for ``l1`` and ``normal``. ``channels``
    names the action entries (columns of ``Demonstration.actions``) the change points are
    detected on; None uses all. A platform whose phases are set by a few entries can name
    them (e.g. a forklift's drive ``dx`` and lift ``dz``), so that steering corrections
    inside a phase (a side shift re-centring half-way through a retract) cannot cut it.
    """

    model_config = ConfigDict(frozen=True)
    penalty: float | None = Field(default=None, gt=0.0)
    min_size: int = Field(default=5, ge=1)
    model: Literal["l2", "rbf", "l1", "normal"] = "l2"
    signal: Literal["velocity", "acceleration", "both"] = "velocity"
    smoothing: int = Field(default=1, ge=1)
    reference: Literal["displacement", "position"] = "displacement"
    noise_floor: float = Field(default=0.05, ge=0.0)
    min_variance_fraction: float = Field(default=0.01, ge=0.0, lt=1.0)
    jump: int = Field(default=1, ge=1)
    channels: tuple[int, ...] | None = None

    @model_validator(mode="after")
    def _channels_are_distinct(self) -> SegmentationConfig:
        if self.channels is not None and (
                not self.channels or len(set(self.channels)) != len(self.channels)
                or min(self.channels) < 0):
            raise ValueError(f"SegmentationConfig.channels must be distinct non-negative "
                             f"action indices, got {self.channels}")
        return self


class Segmentation(BaseModel):
    """The breakpoints of one demonstration and what is derived from them.

    ``breakpoints`` are sample indices in ``(0, n_samples)``, strictly increasing;
    ``breakpoint_times`` the matching ``Demonstration.times`` values (seconds).
    ``penalty`` is the penalty that produced them, or None when the number of breakpoints
    was imposed (``segment_skill``).
    """

    model_config = ConfigDict(frozen=True)
    demonstration_id: str
    n_samples: int = Field(ge=1)
    breakpoints: tuple[int, ...] = ()
    breakpoint_times: tuple[float, ...] = ()
    penalty: float | None = None
    signal: str = "velocity"

    @model_validator(mode="after")
    def _check_breakpoints(self) -> Segmentation:
        previous = 0
        for b in self.breakpoints:
            if not previous < b < self.n_samples:
                raise ValueError(
                    f"breakpoints {self.breakpoints} of demonstration {self.demonstration_id!r} "
                    f"must be strictly increasing and inside (0, {self.n_samples})")
            previous = b
        if self.breakpoint_times and len(self.breakpoint_times) != len(self.breakpoints):
            raise ValueError("breakpoint_times must have one entry per breakpoint")
        return self

    @property
    def n_phases(self) -> int:
        """Number of phases (breakpoints + 1)."""
        return len(self.breakpoints) + 1

    def phases(self) -> list[tuple[int, int]]:
        """Half-open sample ranges ``[start, end)`` of the phases, in order."""
        bounds = (0, *self.breakpoints, self.n_samples)
        return list(zip(bounds[:-1], bounds[1:], strict=True))

    def phase_index(self) -> np.ndarray:
        """``(T,)`` int array: the phase each sample belongs to (0-based)."""
        index = np.zeros(self.n_samples, dtype=int)
        for b in self.breakpoints:
            index[b:] += 1
        return index

    def _window(self, boundary: int, delta: int) -> tuple[int, int]:
        """A window of ``delta`` samples centred on ``boundary``, shifted inside [0, T)."""
        width = min(delta, self.n_samples)
        start = boundary - delta // 2
        start = min(max(start, 0), self.n_samples - width)
        return start, start + width

    def termination_labels(self, delta: int) -> np.ndarray:
        """``(T,)`` 0/1 labels: 1 within a ``delta``-sample window around every breakpoint.

        The end of the demonstration counts as a breakpoint (the last sub-policy terminates
        there). Windows are centred on the boundary (samples ``b - delta//2`` to
        ``b - delta//2 + delta - 1``) and shifted inwards where they would leave the
        demonstration, so each window holds exactly ``min(delta, T)`` samples.
        """
        delta = _check_delta(delta)
        labels = np.zeros(self.n_samples, dtype=np.int8)
        for boundary in (*self.breakpoints, self.n_samples):
            start, end = self._window(boundary, delta)
            labels[start:end] = 1
        return labels

    def phase_termination_labels(self, phase: int, delta: int) -> np.ndarray:
        """``(T,)`` 0/1 labels for sub-policy ``phase`` only: the window around its end."""
        delta = _check_delta(delta)
        if not 0 <= phase < self.n_phases:
            raise DemonstrationError(
                f"demonstration {self.demonstration_id!r} has {self.n_phases} phases; "
                f"phase {phase} does not exist (use 0..{self.n_phases - 1})")
        labels = np.zeros(self.n_samples, dtype=np.int8)
        start, end = self._window(self.phases()[phase][1], delta)
        labels[start:end] = 1
        return labels


class SkillSegmentation(BaseModel):
    """A common number of phases for all demonstrations of one skill.

    ``detected_phases`` is the count each demonstration got from the penalty alone (by
    demonstration id); ``segmentations`` are the final ones, each with ``n_phases`` phases.
    """

    model_config = ConfigDict(frozen=True)
    n_phases: int = Field(ge=1)
    detected_phases: dict[str, int] = {}
    segmentations: list[Segmentation] = []


def _check_delta(delta: int) -> int:
    if int(delta) != delta or delta < 1:
        raise DemonstrationError(f"termination window delta must be a positive integer of "
                                 f"samples, got {delta!r}")
    return int(delta)


def _validated_arrays(demo: Demonstration) -> tuple[np.ndarray, np.ndarray]:
    """Times (T,) and actions (T, m) as float arrays, or a DemonstrationError naming the flaw."""
    where = f"demonstration {demo.id!r}"
    times = np.asarray(demo.times, dtype=float)
    actions = np.asarray(demo.actions, dtype=float)
    if actions.ndim == 1:
        actions = actions[:, None]
    if times.ndim != 1 or actions.ndim != 2:
        raise DemonstrationError(f"{where}: times must be (T,) and actions (T, m); got shapes "
                                 f"{times.shape} and {np.shape(demo.actions)}")
    if times.size == 0 or actions.size == 0:
        raise DemonstrationError(f"{where} is empty (no samples); re-record or drop it")
    if len(times) != len(actions):
        raise DemonstrationError(f"{where}: {len(times)} times but {len(actions)} actions; "
                                 "they must have one row per sample")
    for name, array in (("times", times), ("actions", actions)):
        bad = ~np.isfinite(array)
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            raise DemonstrationError(f"{where}: {name} has NaN/inf values (first at sample "
                                     f"{row}); clean or interpolate the recording")
    steps = np.diff(times)
    if (steps <= 0).any():
        row = int(np.argmax(steps <= 0)) + 1
        raise DemonstrationError(f"{where}: times must be strictly increasing (sample {row} "
                                 f"at {times[row]:.6g} s follows {times[row - 1]:.6g} s)")
    return times, actions


def motion_velocity(demo: Demonstration, config: SegmentationConfig) -> np.ndarray:
    """``(T, m)`` velocity of the control reference in action units per second.

    For ``reference="displacement"`` sample ``t`` is ``actions[t] / (times[t] - times[t-1])``
    (the first sample uses the first period); for ``"position"`` it is the central time
    derivative of the actions. The result is smoothed by ``config.smoothing``. Only the
    entries ``config.channels`` are kept when given (``(T, len(channels))``).
    """
    times, actions = _validated_arrays(demo)
    if config.channels is not None:
        if max(config.channels) >= actions.shape[1]:
            raise DemonstrationError(
                f"demonstration {demo.id!r} has {actions.shape[1]} action entries; "
                f"SegmentationConfig.channels {list(config.channels)} names entry "
                f"{max(config.channels)}")
        actions = actions[:, list(config.channels)]
    if len(times) < 3:
        raise DemonstrationError(f"demonstration {demo.id!r} has {len(times)} samples; at "
                                 "least 3 are needed to estimate velocity and acceleration")
    if config.reference == "displacement":
        periods = np.diff(times, prepend=times[0] - (times[1] - times[0]))
        velocity = actions / periods[:, None]
    else:
        velocity = np.gradient(actions, times, axis=0)
    if config.smoothing > 1:
        velocity = uniform_filter1d(velocity, size=config.smoothing, axis=0, mode="nearest")
    return velocity


def motion_signal(demo: Demonstration, config: SegmentationConfig) -> np.ndarray:
    """The ``(T, d)`` signal that change points are detected on, before normalisation.

    Velocity (``d = m``), acceleration (``d = m``, units per second squared) or both side
    by side (``d = 2m``), following ``config.signal``.
    """
    velocity = motion_velocity(demo, config)
    if config.signal == "velocity":
        return velocity
    times = np.asarray(demo.times, dtype=float)
    acceleration = np.gradient(velocity, times, axis=0)
    if config.signal == "acceleration":
        return acceleration
    return np.hstack([velocity, acceleration])


def normalised_signal(signal: np.ndarray, noise_floor: float) -> np.ndarray:
    """Each channel divided by its noise level; channels that never change are dropped.

    The noise level is the median absolute deviation of first differences divided by
    sqrt(2) (robust to the steps being detected), bounded below by ``noise_floor`` times the
    channel's standard deviation. The result has shape ``(T, d')`` with ``d' <= d``.
    """
    spread = signal.std(axis=0)
    keep = spread > 1e-12 * np.maximum(1.0, np.abs(signal).max(axis=0))
    signal = signal[:, keep]
    if signal.shape[1] == 0:
        return signal
    diffs = np.diff(signal, axis=0)
    mad = np.median(np.abs(diffs - np.median(diffs, axis=0)), axis=0)
    noise = _MAD_TO_SIGMA * mad / math.sqrt(2.0)
    noise = np.maximum(noise, noise_floor * spread[keep])
    noise = np.where(noise > 0, noise, spread[keep])
    return (signal - signal.mean(axis=0)) / noise


def _detect(signal: np.ndarray, config: SegmentationConfig, *, penalty: float | None,
            n_bkps: int | None) -> list[int]:
    """Interior breakpoints (sorted sample indices) found by ruptures."""
    import warnings

    import ruptures as rpt
    from ruptures.exceptions import BadSegmentationParameters

    if signal.shape[1] == 0 or n_bkps == 0:
        return []
    try:
        with warnings.catch_warnings():
            # the "normal" cost warns about its covariance regularisation (ruptures >= 1.1.5)
            warnings.simplefilter("ignore", UserWarning)
            if config.model in ("l2", "rbf"):
                kernel = "linear" if config.model == "l2" else "rbf"
                algo = rpt.KernelCPD(kernel=kernel, min_size=config.min_size)
            elif n_bkps is not None:
                algo = rpt.Dynp(model=config.model, min_size=config.min_size, jump=config.jump)
            else:
                algo = rpt.Pelt(model=config.model, min_size=config.min_size, jump=config.jump)
            algo.fit(signal)
            if n_bkps is not None:
                ends = algo.predict(n_bkps=n_bkps)
            else:
                ends = algo.predict(pen=penalty)
    except BadSegmentationParameters as exc:
        raise DemonstrationError(
            f"cannot place {n_bkps} breakpoints in {len(signal)} samples with min_size "
            f"{config.min_size}; lower min_size or the number of phases") from exc
    return [int(e) for e in ends if 0 < int(e) < len(signal)]


def default_penalty(normalised: np.ndarray, config: SegmentationConfig) -> float:
    """The penalty used when ``config.penalty`` is None, for a normalised ``(T, d)`` signal.

    ``max(3 * d * ln(T), config.min_variance_fraction * C)`` where ``C`` is the cost of the
    whole signal as one segment under ``config.model``: the first term is BIC-style (it
    rejects breakpoints in pure noise), the second makes every breakpoint explain at least
    that fraction of the signal's total cost (it rejects the one-sample transitions of
    nearly noise-free signals). For ``normal``, whose cost can be negative, only the first
    term applies.
    """
    import warnings

    import ruptures as rpt

    n_samples, n_channels = normalised.shape
    bic = 3.0 * max(n_channels, 1) * math.log(max(n_samples, 2))
    if n_channels == 0 or config.model == "normal":
        return bic
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        cost = rpt.costs.cost_factory(config.model).fit(normalised)
        total = float(cost.error(0, n_samples))
    return max(bic, config.min_variance_fraction * total)


def segment_demonstration(demo: Demonstration, config: SegmentationConfig | None = None, *,
                          n_phases: int | None = None) -> Segmentation:
    """Breakpoints of one demonstration's motion signal.

    With ``n_phases`` the number of breakpoints is imposed (``n_phases - 1``, optimal
    placement); otherwise the penalty decides. Raises :class:`DemonstrationError` for an
    empty demonstration, NaN/inf values, non-increasing times, fewer than 3 samples or
    fewer than ``config.min_size`` samples, or when ``n_phases`` phases of ``min_size``
    samples do not fit.
    """
    config = config or SegmentationConfig()
    signal = motion_signal(demo, config)
    n_samples = len(signal)
    if n_samples < config.min_size:
        raise DemonstrationError(
            f"demonstration {demo.id!r} has {n_samples} samples, fewer than min_size "
            f"{config.min_size}; lower min_size or drop the demonstration")
    if n_phases is not None:
        if n_phases < 1:
            raise DemonstrationError(f"n_phases must be >= 1, got {n_phases}")
        if n_phases * config.min_size > n_samples:
            raise DemonstrationError(
                f"demonstration {demo.id!r} has {n_samples} samples: too short for "
                f"{n_phases} phases of at least {config.min_size} samples; lower min_size "
                "or the number of phases")
    normalised = normalised_signal(signal, config.noise_floor)
    penalty = None
    if n_phases is None:
        penalty = config.penalty or default_penalty(normalised, config)
        breakpoints = _detect(normalised, config, penalty=penalty, n_bkps=None)
    elif normalised.shape[1] == 0 and n_phases > 1:
        raise DemonstrationError(
            f"demonstration {demo.id!r} has a constant motion signal; it cannot be split "
            f"into {n_phases} phases")
    else:
        breakpoints = _detect(normalised, config, penalty=None, n_bkps=n_phases - 1)
    times = np.asarray(demo.times, dtype=float)
    return Segmentation(demonstration_id=demo.id, n_samples=n_samples,
                        breakpoints=tuple(breakpoints),
                        breakpoint_times=tuple(float(times[b]) for b in breakpoints),
                        penalty=penalty, signal=config.signal)


def segment_skill(demos: Sequence[Demonstration], config: SegmentationConfig | None = None,
                  n_phases: int | None = None) -> SkillSegmentation:
    """Segment all demonstrations of one skill into the same number of phases.

    Each demonstration is first segmented with the penalty; the common count is
    ``n_phases`` when given, else the lower median of the detected counts (robust to one
    over- or under-segmented demonstration). Every demonstration is then re-segmented with
    exactly that many phases (optimal breakpoint placement for the count).
    """
    config = config or SegmentationConfig()
    if not demos:
        raise DemonstrationError("segment_skill needs at least one demonstration")
    detected = {d.id: segment_demonstration(d, config) for d in demos}
    if len(detected) != len(demos):
        raise DemonstrationError("demonstration ids must be unique within a skill; got "
                                 f"{[d.id for d in demos]}")
    counts = {k: s.n_phases for k, s in detected.items()}
    if n_phases is None:
        ordered = sorted(counts.values())
        n_phases = ordered[(len(ordered) - 1) // 2]
    final = [detected[d.id] if detected[d.id].n_phases == n_phases
             else segment_demonstration(d, config, n_phases=n_phases) for d in demos]
    return SkillSegmentation(n_phases=n_phases, detected_phases=counts, segmentations=final)


def plot_segmentation(demo: Demonstration, segmentation: Segmentation, path: str | Path,
                      config: SegmentationConfig | None = None) -> Path:
    """Plot the velocity channels of ``demo`` with shaded phases and breakpoint lines.

    Writes a PNG to ``path`` (via a temporary file in the same folder, then renamed) and
    returns the path. Uses matplotlib's Agg canvas directly, so no display is needed.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    config = config or SegmentationConfig()
    if segmentation.n_samples != len(demo.times):
        raise DemonstrationError(
            f"segmentation of {segmentation.demonstration_id!r} has {segmentation.n_samples} "
            f"samples but demonstration {demo.id!r} has {len(demo.times)}")
    velocity = motion_velocity(demo, config)
    times = np.asarray(demo.times, dtype=float)
    columns = list(config.channels) if config.channels is not None else \
        list(range(velocity.shape[1]))
    names = demo.metadata.get("action_names") or []
    names = [str(names[c]) if c < len(names) else f"a{c}" for c in columns]
    figure = Figure(figsize=(9, 3.5), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    for j, (start, end) in enumerate(segmentation.phases()):
        if j % 2:
            axes.axvspan(times[start], times[end - 1], color="0.9", zorder=0)
    for i in range(velocity.shape[1]):
        axes.plot(times, velocity[:, i], label=names[i])
    for b in segmentation.breakpoints:
        axes.axvline(times[b], color="k", linestyle="--", linewidth=1)
    axes.set_xlabel("time [s]")
    axes.set_ylabel("control-reference velocity [units/s]")
    axes.set_title(f"{demo.id}: {segmentation.n_phases} phases")
    axes.legend(loc="upper right", fontsize="small")
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".png", dir=target.parent)
    os.close(handle)
    try:
        figure.savefig(tmp, format="png", dpi=100)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target
