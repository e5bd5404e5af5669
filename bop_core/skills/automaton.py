"""The skill automaton ``pi_i = <pi_{i,1}, beta_{i,1}, ..., pi_{i,J}, beta_{i,J}>`` (eq. 2).

Sub-policies run in order; phase ``j`` is active until its termination condition
``beta_{i,j}(H_t) >= tau_j`` (or its step limit is reached); the operator is complete
when the last phase terminates. The automaton is itself a SkillPolicy:

- ``select_action(obs)`` returns the active phase's control-reference displacement and
  records ``obs`` in the phase history;
- ``termination(history)`` evaluates the active phase's ``beta`` on the rows of the
  phase (the last ``phase_step`` rows of ``history``, or the automaton's own record when
  ``history`` is ``None``) and moves on to the next phase when it reaches the phase's
  threshold. It returns the probability of the phase that is current after that step:
  when a non-final phase fires, the freshly entered phase has not acted yet and 0.0 is
  returned; when the final phase fires, its probability (``>= tau``) is returned and
  :attr:`SkillAutomaton.done` is set. So ``termination >= tau`` means "the operator is
  complete", as for any other SkillPolicy, and one executor loop drives all of them
  (Algorithm 1): ``obs -> select_action -> apply -> termination(H_t)``. The firing
  probability of every phase is kept in :attr:`SkillAutomaton.step_log`.

:attr:`SkillAutomaton.timed_out` says a phase used up its step limit without its
termination firing; the automaton then stops (``done``) so the executor can recover or
replan (check ``done`` / ``timed_out``; further ``select_action`` calls raise). Each phase
history starts empty and is left-padded by the predictor.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_core.errors import PolicyError, PolicyFileError
from bop_core.skills.serialization import (
    atomic_directory,
    check_finite_array,
    read_manifest,
    write_json,
)

AUTOMATON_FORMAT = "bop.skill_automaton"
AUTOMATON_FORMAT_VERSION = 1
MANIFEST_FILE = "automaton.json"
DEFAULT_THRESHOLD = 0.5


@runtime_checkable
class PhasePolicy(Protocol):
    """Structurally the SkillPolicy of ``bop_core.protocols`` (LeRobot calling convention)."""

    def reset(self) -> None: ...

    def select_action(self, obs: np.ndarray) -> np.ndarray: ...

    def termination(self, history: np.ndarray) -> float: ...


@dataclass
class SkillPhase:
    """One action step: sub-policy ``policy`` with termination ``beta`` and limits.

    ``termination`` maps a phase history ``(t, d)`` to ``[0, 1]`` (a
    :class:`~bop_core.skills.termination.TerminationPredictor` or any callable); ``None``
    uses ``policy.termination``. ``threshold`` is tau; ``None`` takes the predictor's own
    ``threshold`` (0.5 for plain callables). ``max_steps`` is the most ``select_action``
    calls the phase may take before the automaton stops as timed out.
    """

    policy: PhasePolicy
    termination: Callable[[np.ndarray], float] | None = None
    threshold: float | None = None
    max_steps: int = 1000
    name: str = ""

    def resolved_threshold(self) -> float:
        if self.threshold is not None:
            return float(self.threshold)
        own = getattr(self.termination, "threshold", None)
        return float(own) if isinstance(own, int | float) else DEFAULT_THRESHOLD

    def probability(self, history: np.ndarray) -> float:
        if self.termination is not None:
            return float(self.termination(history))
        return float(self.policy.termination(history))


class GoalExecuted:
    """The termination of a phase whose actions are goals the platform executes to
    completion (a goal reference level, :mod:`bop_core.reference_levels`): the phase is
    done once it has acted (``automaton.json``: ``termination = "goal"``); a goal the
    platform cannot reach raises there instead."""

    threshold = 0.5

    def __call__(self, history: np.ndarray) -> float:
        return 1.0 if len(history) else 0.0


class AutomatonStepInfo(BaseModel):
    """What happened at one step, for logging: ``event`` is ``running`` (no termination
    evaluated yet or below threshold), ``advanced`` (moved to the next phase), ``done``
    (last phase terminated), ``resumed`` (it fired, but :meth:`SkillAutomaton.resume`
    kept it running), ``held`` (an earlier phase fired while the motion under way had not
    come to rest: ``handover_blocked``) or ``timed_out`` (a phase reached ``max_steps``)."""

    step: int
    phase: int
    phase_name: str
    phase_step: int
    probability: float | None = None
    threshold: float
    event: Literal["running", "advanced", "done", "resumed", "held",
                   "timed_out"] = "running"


class PhaseManifest(BaseModel):
    """One phase of ``automaton.json``: its sub-directory and limits."""

    model_config = ConfigDict(extra="forbid")

    name: str
    directory: str
    max_steps: int = Field(ge=1)
    threshold: float = Field(gt=0.0, le=1.0)
    termination: Literal["predictor", "policy", "goal"]


class AutomatonManifest(BaseModel):
    """``automaton.json``: phase order and limits."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["bop.skill_automaton"] = AUTOMATON_FORMAT
    format_version: int = AUTOMATON_FORMAT_VERSION
    phases: list[PhaseManifest] = Field(min_length=1)


class SkillAutomaton:
    """Sequential sub-policies with termination conditions (eq. 2); a SkillPolicy."""

    def __init__(self, phases: Sequence[SkillPhase]):
        if not phases:
            raise PolicyError("SkillAutomaton: needs at least one phase")
        for j, phase in enumerate(phases):
            if not isinstance(phase, SkillPhase):
                raise PolicyError(f"SkillAutomaton: phase {j} is {type(phase).__name__}, "
                                  "expected a SkillPhase")
            if phase.max_steps < 1:
                raise PolicyError(f"SkillAutomaton: phase {j} max_steps must be >= 1, got "
                                  f"{phase.max_steps}")
            tau = phase.resolved_threshold()
            if not 0.0 < tau <= 1.0:
                raise PolicyError(f"SkillAutomaton: phase {j} threshold must be in (0, 1], got "
                                  f"{tau}")
            if not isinstance(phase.policy, PhasePolicy):
                raise PolicyError(f"SkillAutomaton: phase {j} policy "
                                  f"{type(phase.policy).__name__} lacks reset/select_action/"
                                  "termination (the SkillPolicy protocol)")
        self.phases = list(phases)
        self.step_log: list[AutomatonStepInfo] = []
        #: set by the executor before each ``termination``: a phase that fires then is
        #: ``held`` instead of handing over (it still moves; ``ExecutorConfig.
        #: handover_at_rest``); the last phase is not affected
        self.handover_blocked = False
        self.reset()

    # -- state -------------------------------------------------------------------------
    @property
    def phase(self) -> int:
        """Index of the active phase (the last one once ``done``)."""
        return self._phase

    @property
    def phase_name(self) -> str:
        return self.phases[self._phase].name or f"phase_{self._phase}"

    @property
    def phase_step(self) -> int:
        """``select_action`` calls made in the active phase."""
        return len(self._phase_history)

    @property
    def done(self) -> bool:
        return self._done

    @property
    def timed_out(self) -> bool:
        return self._timed_out

    @property
    def last_info(self) -> AutomatonStepInfo | None:
        return self.step_log[-1] if self.step_log else None

    # -- SkillPolicy -------------------------------------------------------------------
    def reset(self) -> None:
        """Start again at phase 0 with empty histories and log."""
        self._phase = 0
        self._phase_history: list[np.ndarray] = []
        self._pending = False  # an earlier phase fired while blocked: hand over at rest
        self._done = False
        self._timed_out = False
        self._steps = 0
        self._last_probability = 0.0
        self.step_log = []
        self.phases[0].policy.reset()

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        """The active sub-policy's action ``(m,)`` for ``obs (d,)``.

        Raises :class:`PolicyError` once the automaton is ``done`` (call ``reset``).
        """
        if not self._done and self.phase_step >= self.phases[self._phase].max_steps:
            self._time_out()
        if self._done:
            why = " (timed out)" if self._timed_out else ""
            raise PolicyError(f"SkillAutomaton.select_action: the automaton is done{why} in "
                              f"{self.phase_name}; call reset() before running it again")
        observation = check_finite_array("observation", obs, 1, "SkillAutomaton.select_action")
        action = np.asarray(self.phases[self._phase].policy.select_action(observation))
        self._phase_history.append(observation)
        self._steps += 1
        self.step_log.append(AutomatonStepInfo(
            step=self._steps, phase=self._phase, phase_name=self.phase_name,
            phase_step=self.phase_step, threshold=self.phases[self._phase].resolved_threshold()))
        return action

    def termination(self, history: np.ndarray | None = None) -> float:
        """``beta_j`` of the active phase on its history; advances / finishes on firing.

        ``history`` is the operator history ``(t, d)`` (the most recent rows, oldest first,
        possibly one newer observation than the last ``select_action``); its last
        ``phase_step`` rows are the phase history. Returns the current phase's probability
        after the transition (see the module doc): 0.0 right after moving to a new phase
        and before the phase acted, the final phase's probability once ``done``.
        """
        if self._done:
            return self._last_probability
        steps = self.phase_step
        if steps == 0:
            return 0.0
        if history is None:
            rows = np.stack(self._phase_history)
        else:
            full = check_finite_array("history", history, 2, "SkillAutomaton.termination")
            rows = full[-steps:]
        phase = self.phases[self._phase]
        probability = phase.probability(rows)
        if not (math.isfinite(probability) and 0.0 <= probability <= 1.0):
            raise PolicyError(f"SkillAutomaton.termination: {self.phase_name} termination "
                              f"returned {probability}, expected a probability in [0, 1]")
        self._last_probability = probability
        info = self.step_log[-1]
        info.probability = probability
        last = self._phase == len(self.phases) - 1
        if probability >= phase.resolved_threshold() or (self._pending and not last):
            if last:
                self._done = True
                info.event = "done"
            elif self.handover_blocked:
                # fired while still moving: hand over once at rest, even if it no longer
                # fires then
                info.event = "held"
                self._pending = True
                if steps >= phase.max_steps:
                    self._time_out()
            else:
                info.event = "advanced"
                self._enter(self._phase + 1)
                self._last_probability = 0.0
                return 0.0
        elif steps >= phase.max_steps:
            self._time_out()
        return probability

    def _enter(self, phase: int) -> None:
        previous = self._phase_history
        self._pending = False
        self._phase = phase
        self._phase_history = []
        policy = self.phases[phase].policy
        policy.reset()
        prime = getattr(policy, "prime", None)
        if callable(prime) and previous:  # hand the motion so far to the next sub-policy
            prime(np.stack(previous))

    def resume(self) -> None:
        """Take back the final phase's firing: the last phase keeps running, e.g. because
        the executor does not yet observe the operator's effects. No-op unless the
        automaton is done by its last phase's termination (a time-out stays done); a
        phase without steps left times out instead."""
        if not self._done or self._timed_out or self._phase != len(self.phases) - 1:
            return
        if self.phase_step >= self.phases[self._phase].max_steps:
            self._time_out()  # no steps left to resume with
            return
        self._done = False
        if self.step_log:
            self.step_log[-1].event = "resumed"

    def _time_out(self) -> None:
        self._done = True
        self._timed_out = True
        if self.step_log:
            self.step_log[-1].event = "timed_out"

    # -- files -------------------------------------------------------------------------
    def save(self, directory: str | Path) -> Path:
        """``automaton.json`` plus ``phase_XX/policy`` (and ``phase_XX/termination``).

        Only diffusion sub-policies and Transformer termination predictors can be saved;
        other phases raise :class:`PolicyError` (save them with their own tooling).
        """
        from bop_core.skills.diffusion import DiffusionSubPolicy
        from bop_core.skills.termination import TerminationPredictor

        entries: list[PhaseManifest] = []
        for j, phase in enumerate(self.phases):
            if not isinstance(phase.policy, DiffusionSubPolicy):
                raise PolicyError(f"SkillAutomaton.save: phase {j} ({self.phases[j].name or j}) "
                                  f"holds a {type(phase.policy).__name__}; only "
                                  "DiffusionSubPolicy phases are saved here")
            if phase.termination is not None and \
                    not isinstance(phase.termination, TerminationPredictor | GoalExecuted):
                raise PolicyError(f"SkillAutomaton.save: phase {j} termination is a "
                                  f"{type(phase.termination).__name__}; only "
                                  "TerminationPredictor, GoalExecuted (or None) can be "
                                  "saved")
            entries.append(PhaseManifest(
                name=phase.name, directory=f"phase_{j:02d}", max_steps=phase.max_steps,
                threshold=phase.resolved_threshold(),
                termination="goal" if isinstance(phase.termination, GoalExecuted) else
                "predictor" if phase.termination is not None else "policy"))
        directory = Path(directory)
        with atomic_directory(directory) as tmp:
            for phase, entry in zip(self.phases, entries, strict=True):
                phase.policy.save(tmp / entry.directory / "policy")  # type: ignore[attr-defined]
                if isinstance(phase.termination, TerminationPredictor):
                    phase.termination.save(  # type: ignore[attr-defined]
                        tmp / entry.directory / "termination")
            write_json(tmp / MANIFEST_FILE, AutomatonManifest(phases=entries))
        return directory

    @classmethod
    def load(cls, directory: str | Path, *, expected_layout: Any = None,
             device: str = "cpu") -> SkillAutomaton:
        """Load an automaton written by :meth:`save`; every phase checks ``expected_layout``."""
        from bop_core.skills.diffusion import DiffusionSubPolicy
        from bop_core.skills.termination import TerminationPredictor

        directory = Path(directory)
        if not directory.is_dir():
            raise PolicyFileError("skill automaton directory does not exist", source=directory)
        manifest_path = directory / MANIFEST_FILE
        manifest = read_manifest(manifest_path, AutomatonManifest, AUTOMATON_FORMAT,
                                 AUTOMATON_FORMAT_VERSION)
        phases: list[SkillPhase] = []
        for j, entry in enumerate(manifest.phases):
            sub = Path(entry.directory)
            if sub.is_absolute() or ".." in sub.parts or not entry.directory:
                raise PolicyFileError(f"field 'phases.{j}.directory' ({entry.directory!r}) "
                                      "must be a plain sub-directory name",
                                      source=manifest_path)
            policy = DiffusionSubPolicy.load(directory / sub / "policy",
                                             expected_layout=expected_layout, device=device)
            termination = (TerminationPredictor.load(directory / sub / "termination",
                                                     expected_layout=expected_layout,
                                                     device=device)
                           if entry.termination == "predictor" else
                           GoalExecuted() if entry.termination == "goal" else None)
            phases.append(SkillPhase(policy=policy, termination=termination,
                                     threshold=entry.threshold, max_steps=entry.max_steps,
                                     name=entry.name))
        return cls(phases)
