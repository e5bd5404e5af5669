"""Fast Downward backend and the ``bop plan`` command."""

from __future__ import annotations

import time
from collections import deque

import pytest
from click.testing import CliRunner

from bop_core.cli import cli
from bop_core.errors import PDDLError, PlanningError, UnsolvableTaskError
from bop_core.planning.domains import load_domain, load_task, packaged_path
from bop_core.planning.fast_downward import FastDownwardPlanner, replay_plan
from bop_core.planning.model import Action, Atom, Domain, GroundAction, Predicate, Problem
from bop_core.planning.pddl_io import write_domain, write_node_states
from bop_core.planning.problems import problem_from_atoms, problem_from_nodes
from bop_core.planning.state_space import forklift_state_graph, state_space


@pytest.fixture(scope="module")
def planner() -> FastDownwardPlanner:
    return FastDownwardPlanner()


def _shortest_distance(domain: Domain, problem: Problem) -> int:
    """Breadth-first distance to a goal state over the generated state graph."""
    graph, states = state_space(domain, problem)
    dist = {0: 0}
    queue = deque([0])
    while queue:
        n = queue.popleft()
        if problem.goal <= states[n]:
            return dist[n]
        for e in graph.out_edges(n):
            if e.target not in dist:
                dist[e.target] = dist[n] + 1
                queue.append(e.target)
    raise AssertionError("goal unreachable")


def test_long_horizon_forklift_plan_has_the_eight_operators_of_section_5_2_2(planner):
    domain, problem = load_task("forklift_long_horizon")
    plan = planner.plan(domain, problem)
    assert [s.name for s in plan.steps] == ["move", "load", "move", "unload"] * 2
    final = replay_plan(domain, problem, plan.steps)
    assert problem.goal <= final
    loaded = [s.args[0] for s in plan.steps if s.name == "load"]
    assert sorted(loaded) == ["pallet1", "pallet2"]
    assert plan.cost == 8 and plan.planner == "fast-downward"
    assert plan.stats["plan_length"] == 8
    assert plan.stats["expanded"] >= 1 and plan.stats["generated"] >= plan.stats["expanded"]
    assert 0 < plan.stats["search_time_s"] <= plan.stats["total_time_s"]


def test_planning_the_8_operator_task_takes_under_0_2_s(planner):
    domain, problem = load_task("forklift_long_horizon")
    planner.plan(domain, problem)  # imports the translator once
    timings = []
    for _ in range(3):
        t = time.perf_counter()
        planner.plan(domain, problem)
        timings.append(time.perf_counter() - t)
    assert min(timings) < 0.2, timings


@pytest.mark.parametrize("problem_name", ["blocks3ops_4", "gripper_3", "hanoi_3x3", "grid_3x4",
                                          "blocks4ops_3", "forklift_2p2l"])
def test_optimal_plans_are_valid_and_as_short_as_breadth_first_search(planner, problem_name):
    domain, problem = load_task(problem_name)
    plan = planner.plan(domain, problem)
    assert problem.goal <= replay_plan(domain, problem, plan.steps)
    assert len(plan) == _shortest_distance(domain, problem)


@pytest.mark.parametrize("search", ["fast", "blind", "eager_greedy([ff()])"])
def test_other_search_configurations_give_valid_plans(search):
    domain, problem = load_task("gripper_2")
    plan = FastDownwardPlanner(search=search).plan(domain, problem)
    assert problem.goal <= replay_plan(domain, problem, plan.steps)
    assert plan.stats["search_config"].endswith(search if "(" in search else ")")


def test_translator_subprocess_mode_gives_the_same_plan(planner):
    domain, problem = load_task("forklift_long_horizon")
    assert (FastDownwardPlanner(translate_in_process=False).plan(domain, problem).steps
            == planner.plan(domain, problem).steps)


def test_unsolvable_goal_raises_unsolvable_task_error(planner):
    domain, problem = load_task("forklift_2p2l")
    # both pallets carried at once: every state reachable from init has one fork
    goal = frozenset({Atom("loaded_pallet", ("o1",)), Atom("loaded_pallet", ("o2",))})
    with pytest.raises(UnsolvableTaskError, match="proved that no plan exists"):
        planner.plan(domain, problem.model_copy(update={"goal": goal}))
    # not even relaxed-reachable
    goal = frozenset({Atom("at", ("o1", "o2"))})
    with pytest.raises(UnsolvableTaskError):
        planner.plan(domain, problem.model_copy(update={"goal": goal}))


def test_goal_true_initially_gives_an_empty_plan(planner):
    domain, problem = load_task("forklift_2p2l")
    plan = planner.plan(domain, problem.model_copy(update={"goal": problem.init}))
    assert plan.steps == [] and plan.cost == 0
    # an empty goal over an empty task (Fast Downward itself would reject it: axioms)
    empty = planner.plan(Domain(name="e"), Problem(name="e", domain_name="e"))
    assert empty.steps == []


def test_plan_names_are_mapped_back_to_the_declared_case(planner):
    domain = Domain(name="Toggle", predicates=(Predicate(name="On", arity=1),
                                               Predicate(name="Off", arity=1)), actions=(
        Action(name="SwitchOn", parameters=("?x",), preconditions=(Atom("Off", ("?x",)),),
               add_effects=(Atom("On", ("?x",)),), del_effects=(Atom("Off", ("?x",)),)),))
    problem = Problem(name="P", domain_name="Toggle", objects=("LampA",),
                      init=frozenset({Atom("Off", ("LampA",))}),
                      goal=frozenset({Atom("On", ("LampA",))}))
    assert planner.plan(domain, problem).steps == [GroundAction("SwitchOn", ("LampA",))]


def test_time_limit_raises_planning_error():
    domain = load_domain("gripper")
    balls = [f"b{i}" for i in range(14)]
    problem = problem_from_atoms(
        domain, ["ra", "rb", "l", "r", *balls],
        ["(room ra)", "(room rb)", "(gripper l)", "(gripper r)", "(at-robby ra)", "(free l)",
         "(free r)"] + [f"(ball {b})" for b in balls] + [f"(at {b} ra)" for b in balls],
        [f"(at {b} rb)" for b in balls])
    started = time.perf_counter()
    with pytest.raises(PlanningError, match="time limit of 0.5 s"):
        FastDownwardPlanner(search="blind").plan(domain, problem, time_limit_s=0.5)
    assert time.perf_counter() - started < 3.0


def test_bad_search_string_and_name_raise_planning_error(planner):
    domain, problem = load_task("gripper_2")
    with pytest.raises(PlanningError, match="exit code 33"):
        FastDownwardPlanner(search="astar(no_such_heuristic())").plan(domain, problem)
    with pytest.raises(PlanningError, match="unknown search configuration 'quick'"):
        FastDownwardPlanner(search="quick")


def test_inconsistent_task_is_rejected_before_planning(planner):
    domain, problem = load_task("gripper_2")
    bad = problem.model_copy(update={"goal": frozenset({Atom("at", ("ball9", "rooma"))})})
    with pytest.raises(PDDLError, match="unknown object 'ball9'"):
        planner.plan(domain, bad)


def test_replay_plan_rejects_invalid_plans():
    domain, problem = load_task("forklift_2p2l")
    with pytest.raises(PlanningError, match="step 1 .* not applicable"):
        replay_plan(domain, problem, [GroundAction("unload", ("o1", "o3"))])
    with pytest.raises(PlanningError, match="without the goal atoms"):
        replay_plan(domain, problem, [GroundAction("load", ("o1", "o3"))])


# --- bop plan ---------------------------------------------------------------------------


@pytest.fixture()
def run_dir(tmp_path):
    graph, states = forklift_state_graph()
    (tmp_path / "domain.pddl").write_text(write_domain(load_domain("forklift")))
    write_node_states(tmp_path / "node_states.json", ["o1", "o2", "o3", "o4"], states)
    return tmp_path, states


def test_cli_plans_domain_and_problem_files():
    result = CliRunner().invoke(cli, ["plan", str(packaged_path("forklift")),
                                      str(packaged_path("forklift_long_horizon"))])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert "8 steps" in lines[0]
    assert lines[1].strip() == "1. (move pickup1 zone2)"
    assert "expanded:" in result.output and "search_time_s:" in result.output


def test_cli_plans_between_nodes_and_writes_problem_and_plan(run_dir):
    run, states = run_dir
    goal = next(n for n, s in states.items() if Atom("at", ("o1", "o4")) in s
                and Atom("at", ("o2", "o3")) in s and Atom("forklift_at", ("o3",)) in s)
    result = CliRunner().invoke(cli, ["plan", str(run), "--from", "0", "--to", str(goal)])
    assert result.exit_code == 0, result.output
    domain = load_domain("forklift")
    problem = problem_from_nodes(domain, ["o1", "o2", "o3", "o4"], states, 0, goal)
    written = (run / "problem.pddl").read_text()
    assert "(:domain forklift)" in written and "(at o1 o4)" in written.split(":goal")[1]
    steps = [line for line in (run / "plan.txt").read_text().splitlines()
             if not line.startswith(";")]
    parsed = [GroundAction(line[1:-1].split()[0], tuple(line[1:-1].split()[1:]))
              for line in steps]
    assert problem.goal <= replay_plan(domain, problem, parsed)
    assert len(parsed) == _shortest_distance(domain, problem)


def test_cli_goal_atoms_no_write_and_unsolvable_exit_status(run_dir):
    run, _ = run_dir
    runner = CliRunner()
    result = runner.invoke(cli, ["plan", str(run), "--from", "0", "--goal", "(at o1 o4)",
                                 "--no-write"])
    assert result.exit_code == 0, result.output
    assert not (run / "plan.txt").exists() and not (run / "problem.pddl").exists()
    result = runner.invoke(cli, ["plan", str(run), "--from", "0", "--goal", "(at o1 o2)"])
    assert result.exit_code == 1
    assert "no plan" in result.output
    assert not (run / "plan.txt").exists()


def test_cli_usage_errors(run_dir, tmp_path):
    run, _ = run_dir
    runner = CliRunner()
    assert runner.invoke(cli, ["plan", str(run), "--from", "0"]).exit_code == 2
    empty = tmp_path / "empty"
    empty.mkdir()
    result = runner.invoke(cli, ["plan", str(empty), "--from", "0", "--to", "1"])
    assert result.exit_code == 2 and "domain.pddl is missing" in result.output
    result = runner.invoke(cli, ["plan", str(packaged_path("forklift")),
                                 str(packaged_path("forklift_2p2l")), "--from", "0"])
    assert result.exit_code == 2
