"""Bad input through the Executor on the simulated forklift: an unreachable goal, a pallet
moved after it was mapped, the detector dropping out mid-skill.

The skill is a replay SkillPolicy (a recorded load demonstration's control references),
so the runs are deterministic and need no training; what is tested is the platform side:
which module the outcome blames, that nothing (or nothing more) is sent, and that the
platform is stopped. The robot's own view is used: no simulator truth as state
evaluator (``check_states=False``), so only perception can notice the faults.
"""

from __future__ import annotations

import numpy as np
import pytest
from bop_forklift_adapt.bad_input import (
    CommandCounter,
    disable_detector,
    inject_after,
    move_pallet,
    relaxed_reachable,
    run_scenario,
    table,
    unreachable_goal,
)
from bop_forklift_adapt.control.reference import REFERENCE_NAMES
from bop_forklift_adapt.perception_watchdog import PerceptionWatchdog, WatchdogConfig
from bop_forklift_adapt.platform import ForkliftExecutionPlatform
from bop_forklift_adapt.sim.actuators import ForkState
from bop_forklift_adapt.sim.vehicle import VehicleState
from bop_forklift_adapt.world import SceneSpec
from platforms.forklift_replay import DOMAIN, ReplaySkill, record_load_demo

from bop_core.errors import BopError
from bop_core.executor import Executor, ExecutorConfig, OperatorSkill
from bop_core.oracle import build_layout, reduce_action
from bop_core.planning.model import Atom


@pytest.fixture(scope="module")
def load_demo():
    return record_load_demo()


def _setup(load_demo, watchdog: bool = True):
    """Platform at the load demo's start with the map built, executor with the replay."""
    platform = ForkliftExecutionPlatform(scene=SceneSpec.model_validate(
        load_demo.metadata["scene"]))
    truth = load_demo.start.metadata["truth"]
    platform.reset(seed=2, start=VehicleState(**truth["vehicle"]),
                   forks=ForkState(**truth["forks"]))
    platform.settle(3)
    if watchdog:
        PerceptionWatchdog.install(platform, WatchdogConfig())
    layout = build_layout(DOMAIN.action("load_pallet"), action_demonstrations=[
        load_demo.actions], action_names=REFERENCE_NAMES)
    skill = ReplaySkill(reduce_action(layout, load_demo.actions))
    executor = Executor(platform, DOMAIN, {"load_pallet": OperatorSkill(skill, layout)},
                        load_demo.metadata["entity_labels"],
                        relation_evaluators=platform.relation_evaluators(),
                        config=ExecutorConfig(check_states=False, log_observations=False))
    state = platform.evaluate_state()  # what the map shows: taken before any fault
    return platform, executor, state


def test_unreachable_goal_fails_in_planning_and_sends_nothing(load_demo):
    platform, executor, state = _setup(load_demo)
    # the domain can load a pallet but never set one down: no plan reaches this goal
    row = run_scenario("unreachable goal", executor, ["(at pallet_a zone_1)"],
                       initial_state=state)
    assert row.failed_module == "planning" and not row.success
    assert "plan" in row.reason.lower() or "unsolvable" in row.reason.lower()
    assert row.commands == 0 and row.stopped and platform.stop_calls == 1


def test_the_replay_loads_when_nothing_is_wrong(load_demo):
    platform, executor, state = _setup(load_demo)
    row = run_scenario("nominal", executor, ["(loaded_pallet pallet_a)"], initial_state=state)
    assert row.success, row.reason
    assert platform.simulator.pallet("pallet_a").carried and row.stopped
    assert not platform.perception.events, "no false alarm on a normal load"


def test_moved_pallet_is_caught_by_the_watchdog(load_demo):
    platform, executor, state = _setup(load_demo)
    move_pallet(platform.simulator, "pallet_a", 0.0, 1.5)
    row = run_scenario("pallet moved", executor, ["(loaded_pallet pallet_a)"],
                       initial_state=state)
    assert row.failed_module == "perception" and not row.success
    assert "stale map" in row.reason and row.stopped
    assert 0 < row.commands < len(load_demo.actions)
    assert not platform.simulator.pallet("pallet_a").carried


def test_moved_pallet_without_watchdog_is_a_silent_failure(load_demo):
    """Why the watchdog exists: the map keeps the old pose and the open-loop run
    'succeeds' while the forks miss the pallet."""
    platform, executor, state = _setup(load_demo, watchdog=False)
    move_pallet(platform.simulator, "pallet_a", 0.0, 1.5)
    row = run_scenario("pallet moved", executor, ["(loaded_pallet pallet_a)"],
                       initial_state=state)
    assert row.success and not platform.simulator.pallet("pallet_a").carried


def test_detector_dropout_mid_skill_stops_the_run(load_demo):
    platform, executor, state = _setup(load_demo)
    # after 5 periods of the approach, while the pallet is in the camera's view
    counter = inject_after(platform, 5, disable_detector)
    row = run_scenario("detector dropout", executor, ["(loaded_pallet pallet_a)"],
                       initial_state=state, counter=counter)
    assert counter.fault_time is not None
    assert row.failed_module == "perception" and "dropout" in row.reason
    assert row.stopped and 5 < row.commands <= 5 + WatchdogConfig().dropout_periods + 1
    text = table([row])
    assert "detector dropout" in text and "perception" in text


def test_command_counter_restores_apply(load_demo):
    platform, _, _ = _setup(load_demo, watchdog=False)
    counter = CommandCounter(platform)
    platform.apply(np.zeros(5))
    # a goal phase's reference goes to the navigation module (the load's approach)
    from bop_forklift_adapt.control.reference import NAVIGATION_LEVEL
    platform.apply(np.zeros(5), level=NAVIGATION_LEVEL)
    counter.remove()
    platform.apply(np.zeros(5))
    assert counter.count == 2


def test_unreachable_goal_is_built_from_relaxed_reachability(load_demo):
    state = frozenset({Atom("forklift_at", ("site_pallet_a",)),
                       Atom("at", ("pallet_a", "site_pallet_a"))})
    objects = ["pallet_a", "site_pallet_a"]
    reached = relaxed_reachable(DOMAIN, objects, state)
    assert Atom("loaded_pallet", ("pallet_a",)) in reached
    goal = unreachable_goal(DOMAIN, objects, state, {Atom("loaded_pallet", ("pallet_a",))})
    extra = goal - {Atom("loaded_pallet", ("pallet_a",))}
    assert len(extra) == 1 and not extra <= reached
    platform, executor, start = _setup(load_demo, watchdog=False)
    row = run_scenario("unreachable goal", executor, goal, initial_state=start)
    assert row.failed_module == "planning" and row.commands == 0 and row.stopped


def test_a_platform_reset_reaches_the_perception_the_watchdog_wraps(load_demo):
    """The platform resets only its own perception, the watchdog; the wrapped yard
    perception must forget the pallet picked up in the previous episode too (it kept
    hiding that pallet at its site: every later scenario found no pallet)."""
    platform, _, _ = _setup(load_demo, watchdog=False)
    yard = platform.perception
    PerceptionWatchdog.install(platform, WatchdogConfig())
    yard._picked_landmarks["L0"] = np.zeros(2)  # the last episode picked this one up
    truth = load_demo.start.metadata["truth"]
    platform.reset(seed=2, start=VehicleState(**truth["vehicle"]),
                   forks=ForkState(**truth["forks"]))
    assert yard._picked_landmarks == {}


def test_with_every_atom_reachable_the_unreachable_goal_is_an_exclusive_pair():
    """A learned domain may make every atom reachable (the forklift can be anywhere);
    the forklift at two places at once is still unreachable, and the planner proves it."""
    from bop_forklift_adapt.bad_input import exclusive_pair

    from bop_core.errors import UnsolvableTaskError
    from bop_core.planning.fast_downward import FastDownwardPlanner
    from bop_core.planning.model import Problem
    from bop_core.planning.pddl_io import parse_domain

    domain = parse_domain("""(define (domain drive) (:requirements :strips)
      (:predicates (at ?l) (seen ?l))
      (:action go :parameters (?a ?b) :precondition (and (at ?a))
        :effect (and (at ?b) (seen ?b) (not (at ?a)))))""")
    objects = ["l1", "l2"]
    state = frozenset({Atom("at", ("l1",)), Atom("seen", ("l1",))})
    assert relaxed_reachable(domain, objects, state) >= {Atom("at", ("l2",)),
                                                          Atom("seen", ("l2",))}
    assert exclusive_pair(domain, objects, state) == (Atom("at", ("l1",)), Atom("at", ("l2",)))
    goal = unreachable_goal(domain, objects, state, {Atom("seen", ("l2",))})
    assert goal == {Atom("seen", ("l2",)), Atom("at", ("l1",)), Atom("at", ("l2",))}
    with pytest.raises(UnsolvableTaskError):
        FastDownwardPlanner().plan(domain, Problem(name="twice", domain_name="drive",
                                                   objects=tuple(objects), init=state,
                                                   goal=frozenset(goal)))
    # a single place: nothing is exclusive, nothing unreachable
    with pytest.raises(BopError, match="no unreachable goal"):
        unreachable_goal(domain, ["l1"], state)
