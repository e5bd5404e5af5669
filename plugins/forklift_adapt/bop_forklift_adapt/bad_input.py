"""Bad-input scenarios for the forklift executor: what fails, who is blamed, is it stopped.

Three faults, each injected into a :class:`~bop_forklift_adapt.platform.ForkliftExecutionPlatform`
run by a :class:`~bop_core.executor.Executor` (learned skills or scripted replays):

- ``unreachable goal`` (:func:`unreachable_goal`: the task's goal plus an atom that no
  action can make true from the start, found by delete-relaxed reachability, or, in a
  domain where every atom is reachable, two atoms no reachable state holds together): the
  planner proves there is no plan; the executor reports module ``"planning"`` and the
  platform receives no command. (:func:`two_pallets_one_zone` is the physically
  impossible goal of a learned run; whether its planner refuses it depends on how the
  learned predicates encode "on the zone".)
- ``pallet moved`` (:func:`move_pallet`): after the map was built a pallet is moved in
  the simulator. The executor is given the state the map shows; the
  :class:`~bop_forklift_adapt.perception_watchdog.PerceptionWatchdog` finds the mapped
  pallet missing where the camera should see it and stops the run (``"perception"``);
- ``detector dropout`` (:func:`disable_detector` through :func:`inject_after`): the
  detector's range is set to zero mid-skill; the watchdog stops the run
  (``"perception"``).

:func:`run_scenario` runs one of them and returns a :class:`ScenarioResult` (one row of
the table of ``benchmarks/forklift_bad_input.py``).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterable, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict

from bop_core.errors import BopError
from bop_core.executor import bind_atoms
from bop_core.planning.model import Atom, Domain, State


class ScenarioResult(BaseModel):
    """One scenario: the module the executor blamed, why, whether the platform was
    stopped, the commands it received (``platform.apply`` calls) and the run time (s)."""

    model_config = ConfigDict(frozen=True)
    scenario: str
    success: bool
    failed_module: str | None
    reason: str
    stopped: bool
    commands: int
    seconds: float
    plan: list[str] = []


class CommandCounter:
    """Counts ``platform.apply`` calls and runs ``fault(platform)`` once after
    ``fault_after`` of them (instance-level wrapper; the platform class is untouched)."""

    def __init__(self, platform, fault: Callable[[object], None] | None = None,
                 fault_after: int | None = None):
        self.platform = platform
        self.count = 0
        self.fault = fault
        self.fault_after = fault_after
        self.fault_time: float | None = None
        self._apply = type(platform).apply.__get__(platform)
        platform.apply = self._counted

    def _counted(self, action: np.ndarray, level: str | None = None) -> None:
        self._apply(action, level=level)  # a goal phase sends the navigation level
        self.count += 1
        if self.fault is not None and self.fault_time is None and \
                self.count >= (self.fault_after or 0):
            self.fault(self.platform)
            self.fault_time = self.platform.simulator.time

    def remove(self) -> None:
        """Restore the platform's own ``apply``."""
        self.platform.__dict__.pop("apply", None)


def inject_after(platform, periods: int, fault: Callable[[object], None]) -> CommandCounter:
    """Run ``fault(platform)`` once after ``periods`` commands (a fault mid-skill)."""
    return CommandCounter(platform, fault, periods)


def move_pallet(simulator, pallet: str, dx: float, dy: float) -> None:
    """Move a resting pallet by ``(dx, dy)`` m in the world (someone else moved it)."""
    body = simulator.pallet(pallet)
    if body.carried:
        raise BopError(f"pallet {pallet!r} is on the forks; move a resting one")
    body.pose[0, 3] += dx
    body.pose[1, 3] += dy


def disable_detector(platform) -> None:
    """Zero the stereo detector's range: from now on it reports nothing."""
    sim = platform.simulator
    sim.detector.params = sim.detector.params.model_copy(update={"min_range": 0.0,
                                                                 "max_range": 0.0})


def two_pallets_one_zone(learned, pallets: Iterable[str] = ("pallet_a", "pallet_b"),
                         zone: str = "zone_1") -> State:
    """The learned goal "different pallets on the same zone": the union of the valuations
    of two training snapshots that each put one of them there. Physically impossible,
    but a learned domain that expresses "on the zone" by *deleting* atoms cannot say so
    with positive goal atoms (the planner may then find a plan)."""
    parts = []
    ids = [p.id for p in learned.scene.pallets]
    for pallet in pallets:
        truth = {f"(at {p} site_{p})" for p in ids if p != pallet}
        truth |= {f"(at {pallet} {zone})", f"(forklift_at {zone})"}
        state = learned.node_state(truth)
        if state is None:
            raise BopError(f"no training snapshot shows {sorted(truth)}")
        parts.append(state)
    return frozenset().union(*parts)


def relaxed_reachable(domain: Domain, objects: Sequence[str], state: Iterable[Atom]
                      ) -> frozenset[Atom]:
    """Every atom reachable from ``state`` when deletes are ignored (an over-approximation
    of what any plan can make true)."""
    reached = set(state)
    grounded = [(action, binding) for action in domain.actions
                for _, binding in action.groundings(objects)]
    changed = True
    while changed:
        changed = False
        for action, binding in grounded:
            if bind_atoms(action.preconditions, binding) <= reached:
                new = bind_atoms(action.add_effects, binding) - reached
                if new:
                    reached |= new
                    changed = True
    return frozenset(reached)


def exclusive_pair(domain: Domain, objects: Sequence[str], state: Iterable[Atom],
                   max_states: int = 20000) -> tuple[Atom, Atom] | None:
    """Two ground atoms that each hold in some state reachable from ``state`` but never
    in the same one (the first such pair in sorted order; e.g. the forklift at two places),
    found by exploring the grounded state space (at most ``max_states`` states); ``None``
    when every pair of reachable atoms co-occurs or the space is larger."""
    from bop_core.planning.state_space import reachable_state_graph

    try:
        _, states = reachable_state_graph(domain, objects, state, max_states=max_states,
                                          name=domain.name)
    except BopError:
        return None
    atoms = sorted(set().union(*states.values()), key=str)
    together: set[tuple[Atom, Atom]] = set()
    for reached in states.values():
        ordered = sorted(reached, key=str)
        together.update(itertools.combinations(ordered, 2))
    for first, second in itertools.combinations(atoms, 2):
        if (first, second) not in together:
            return first, second
    return None


def unreachable_goal(domain: Domain, objects: Sequence[str], state: Iterable[Atom],
                     goal: Iterable[Atom] = ()) -> State:
    """``goal`` plus the first ground atom (predicates of ``domain`` over ``objects``, in
    sorted order) that no plan from ``state`` can make true (:func:`relaxed_reachable`);
    when every atom is reachable, plus two atoms no reachable state holds together
    (:func:`exclusive_pair`). Raises :class:`~bop_core.errors.BopError` when neither
    exists."""
    state = frozenset(state)
    reached = relaxed_reachable(domain, objects, state)
    for predicate in sorted(domain.predicates, key=lambda p: p.name):
        for args in itertools.product(sorted(objects), repeat=predicate.arity):
            atom = Atom(predicate.name, tuple(args))
            if atom not in reached:
                return frozenset(goal) | {atom}
    pair = exclusive_pair(domain, objects, state)
    if pair is not None:
        return frozenset(goal) | set(pair)
    raise BopError(f"every atom of domain {domain.name!r} is reachable from the state and "
                   "every pair of them holds together in some reachable state; no "
                   "unreachable goal can be built from them")


def run_scenario(name: str, executor, goal: Iterable[Atom | str], *,
                 initial_state: Iterable[Atom | str] | None = None,
                 counter: CommandCounter | None = None) -> ScenarioResult:
    """Run the executor on the prepared platform and tabulate the outcome."""
    platform = executor.platform
    own = counter or CommandCounter(platform)
    began = time.perf_counter()
    try:
        outcome = executor.run(goal, initial_state, name=name.replace(" ", "_"))
        module, reason, success = outcome.failed_module, outcome.reason, outcome.success
        plan = outcome.plans[0] if outcome.plans else []
    except BopError as exc:  # refused before any command: Executor.run does not stop then
        stopped_by_executor = bool(platform.stopped)
        platform.stop()
        module, success, plan = "task", False, []
        reason = f"refused before any command ({exc}); " + (
            "stopped" if stopped_by_executor else "the scenario runner stopped the platform")
    finally:
        own.remove()
    return ScenarioResult(scenario=name, success=success, failed_module=module, reason=reason,
                          stopped=bool(platform.stopped), commands=own.count,
                          seconds=round(time.perf_counter() - began, 2), plan=plan)


def table(rows: Iterable[ScenarioResult]) -> str:
    """The rows as a plain-text table (scenario, failed module, reason, stopped)."""
    rows = list(rows)
    lines = [f"{'scenario':<22} {'failed module':<14} {'stopped':<8} {'commands':>8}  reason"]
    for r in rows:
        module = r.failed_module or ("-" if r.success else "?")
        lines.append(f"{r.scenario:<22} {module:<14} {str(r.stopped):<8} {r.commands:>8}  "
                     f"{r.reason[:150]}")
    return "\n".join(lines)
