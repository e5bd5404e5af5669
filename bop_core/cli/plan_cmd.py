"""``bop plan``: plan with a PDDL domain and problem, or between two learned graph nodes.

Two forms:

- ``bop plan DOMAIN.pddl PROBLEM.pddl`` parses both files (errors name file and line),
  plans and prints the plan and the search statistics;
- ``bop plan RUN --from N --to M`` (or ``--goal ATOM ...`` instead of ``--to``) reads the
  abstraction output directory RUN (``domain.pddl`` and ``node_states.json``), builds the
  task from node N's valuation to node M's, plans, and writes ``problem.pddl`` and
  ``plan.txt`` into RUN (atomically, and only when a plan was found; ``--no-write`` to
  skip).

Exit status: 0 with a plan, 1 if the task is unsolvable, 2 for any other framework error.
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from bop_core.errors import UnsolvableTaskError
from bop_core.planning.model import Domain, Plan, Problem


class NoPlanFound(click.ClickException):
    """The task is unsolvable: printed as ``Error: no plan: ...``, exit status 1."""

    exit_code = 1

    def __init__(self, message: str):
        super().__init__(f"no plan: {message}")


def _make_planner(name: str, search: str, time_limit_s: float | None):
    if name == "fast-downward":
        from bop_core.planning.fast_downward import FastDownwardPlanner

        return FastDownwardPlanner(search=search, time_limit_s=time_limit_s)
    from bop_core.plugins import load_backend

    return load_backend("planner", name)


def _echo_plan(plan: Plan, problem: Problem, as_json: bool) -> None:
    if as_json:
        payload = {"problem": problem.name, "planner": plan.planner, "cost": plan.cost,
                   "steps": [str(s) for s in plan.steps], "stats": plan.stats}
        click.echo(json.dumps(payload, indent=2))
        return
    click.echo(f"plan for {problem.name!r} ({len(plan)} steps, cost {plan.cost:g}, "
               f"{plan.planner}):")
    width = len(str(len(plan)))
    for i, step in enumerate(plan.steps, start=1):
        click.echo(f"  {i:>{width}}. {step}")
    if not plan.steps:
        click.echo("  (empty: the goal already holds in the initial state)")
    click.echo("statistics:")
    for key in sorted(plan.stats):
        click.echo(f"  {key}: {plan.stats[key]}")


def _run_task(run: Path, start: int | None, target: int | None, goal_atoms: tuple[str, ...]
              ) -> tuple[Domain, Problem]:
    from bop_core.planning.pddl_io import read_domain, read_node_states
    from bop_core.planning.problems import problem_from_atoms, problem_from_nodes

    domain_path, states_path = run / "domain.pddl", run / "node_states.json"
    for needed in (domain_path, states_path):
        if not needed.is_file():
            raise click.UsageError(f"{run} is not an abstraction output directory: "
                                   f"{needed.name} is missing (run `bop abstract` first)")
    if start is None:
        raise click.UsageError("planning in a run directory needs --from NODE")
    if (target is None) == (not goal_atoms):
        raise click.UsageError("give exactly one of --to NODE or --goal ATOM")
    domain = read_domain(domain_path)
    objects, node_states = read_node_states(states_path, domain)
    if target is not None:
        return domain, problem_from_nodes(domain, objects, node_states, start, target)
    if start not in node_states:
        raise click.UsageError(f"node {start} has no valuation in {states_path}; nodes: "
                               f"{sorted(node_states)}")
    return domain, problem_from_atoms(domain, objects, node_states[start], goal_atoms,
                                      name=f"node{start}_to_goal")


@click.command("plan")
@click.argument("first", type=click.Path(exists=True, path_type=Path), metavar="DOMAIN|RUN")
@click.argument("second", type=click.Path(exists=True, dir_okay=False, path_type=Path),
                required=False, metavar="[PROBLEM]")
@click.option("--from", "start", type=click.IntRange(min=0), default=None, metavar="NODE",
              help="Start node (its valuation is the initial state); with RUN.")
@click.option("--to", "target", type=click.IntRange(min=0), default=None, metavar="NODE",
              help="Goal node (all its atoms must hold); with RUN.")
@click.option("--goal", "goal_atoms", multiple=True, metavar="ATOM",
              help="A goal atom such as '(at o1 o4)' instead of --to; repeatable.")
@click.option("--no-write", is_flag=True, help="Do not write problem.pddl and plan.txt to RUN.")
@click.option("--planner", "planner_name", default="fast-downward", show_default=True,
              help="Planner backend name (see `bop plugins --kind planner`).")
@click.option("--search", default="optimal", show_default=True,
              help="Fast Downward search: optimal (A* + LM-cut), fast (greedy FF), blind, "
                   "or a search string such as 'astar(lmcut())'.")
@click.option("--time-limit", "time_limit_s", type=click.FloatRange(min=0.01), default=60.0,
              show_default=True, help="Wall-clock limit in seconds.")
@click.option("--json", "as_json", is_flag=True, help="Print the plan as JSON.")
def plan(first: Path, second: Path | None, start: int | None,
         target: int | None, goal_atoms: tuple[str, ...], no_write: bool, planner_name: str,
         search: str, time_limit_s: float, as_json: bool) -> None:
    """Plan for DOMAIN PROBLEM, or in RUN from node --from to node --to."""
    if second is not None:
        if start is not None or target is not None or goal_atoms:
            raise click.UsageError("--from/--to/--goal go with a RUN directory, not with "
                                   "DOMAIN PROBLEM files")
        from bop_core.planning.pddl_io import read_domain, read_problem

        domain = read_domain(first)
        problem = read_problem(second, domain)
        run_dir = None
    else:
        if not first.is_dir():
            raise click.UsageError("give DOMAIN PROBLEM files, or a RUN directory with --from "
                                   "and --to")
        domain, problem = _run_task(first, start, target, goal_atoms)
        run_dir = first

    planner = _make_planner(planner_name, search, time_limit_s)
    try:
        result = planner.plan(domain, problem, time_limit_s)
    except UnsolvableTaskError as exc:
        raise NoPlanFound(str(exc)) from None
    if run_dir is not None and not no_write:
        from bop_core.graph.io import atomic_write_text
        from bop_core.planning.pddl_io import save_problem

        save_problem(problem, run_dir / "problem.pddl", domain)
        atomic_write_text(run_dir / "plan.txt", result.to_text())
    _echo_plan(result, problem, as_json)
    if run_dir is not None and not no_write and not as_json:
        click.echo(f"wrote {run_dir / 'problem.pddl'} and {run_dir / 'plan.txt'}")
