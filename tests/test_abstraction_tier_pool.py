"""Tier workers (``bop_core/abstraction/tier_pool.py``): the abstraction search solves
tiers in worker processes, resumes a tier on the worker that holds its grounded program,
and reports a worker's failure with the tier named. The search with two workers learns
a model the independent verifier accepts, the same as the search in this process.
The graphs are grid walks generated from ``bop_core/planning/domains/grid.pddl``.
"""

from __future__ import annotations

import pytest
from grid_walks import grid_walk  # tests/ is on sys.path

from bop_core.abstraction.asp_program import GraphFacts, bound_facts, graph_facts
from bop_core.abstraction.solver import ASPAbstractionSolver, SearchConfig
from bop_core.abstraction.tier_pool import InlinePool, ProcessPool, SolveCall, TierRecipe
from bop_core.abstraction.verify import verify_abstraction
from bop_core.errors import AbstractionError


def _tier(graph, objects: int, predicates: int, arity: int) -> TierRecipe:
    labels = sorted({e.label for e in graph.edges})
    ids = {lab: k for k, lab in enumerate(labels, start=1)}
    facts = bound_facts(labels, predicates, 2, arity)
    facts += graph_facts(GraphFacts(graph, 1, None, (1, objects)), ids)
    return TierRecipe("joint", tuple(facts))


def _call(graph, limit: float = 30.0) -> SolveCall:
    return SolveCall(tuple(sorted({e.label for e in graph.edges})), limit, 1.0, "t")


def test_two_workers_solve_two_tiers_and_keep_their_programs():
    walk = grid_walk(2, 2, "walk4")
    with ProcessPool(2) as pool:
        assert pool.idle() == [0, 1]
        # a tier too small for the walk (refuted) and one with its model
        pool.submit(0, "small", _tier(walk, 1, 1, 1), _call(walk))
        pool.submit(1, "right", _tier(walk, 4, 2, 2), _call(walk))
        assert pool.idle() == []
        outcomes = {}
        for _ in range(2):
            worker, key, outcome = pool.collect()
            outcomes[key] = (worker, outcome.status)
        assert outcomes == {"small": (0, "unsat"), "right": (1, "sat")}
        # worker 1 still holds the grounded tier: resuming it needs no recipe
        pool.submit(1, "right", None, _call(walk))
        worker, key, outcome = pool.collect()
        assert (worker, key, outcome.status) == (1, "right", "sat")
        pool.drop(1, "right")
        # a dropped program is gone: resuming it is a worker error naming the tier
        pool.submit(1, "right", None, _call(walk))
        with pytest.raises(AbstractionError, match="tier worker 1 failed on right"):
            pool.collect()


def test_a_bad_recipe_is_reported_with_its_tier():
    walk = grid_walk(1, 2, "walk2")
    with ProcessPool(1) as pool:
        pool.submit(0, "odd", TierRecipe("nonsense", ()), _call(walk))
        with pytest.raises(AbstractionError, match="unknown tier recipe kind 'nonsense'"):
            pool.collect()
    inline = InlinePool()
    with pytest.raises(ValueError, match="unknown tier recipe kind"):
        inline.submit(0, "odd", TierRecipe("nonsense", ()), _call(walk))


def test_closing_stops_a_worker_that_is_still_solving():
    walk = grid_walk(3, 3, "walk9")
    pool = ProcessPool(1)
    # a large tier that will not finish within the test
    pool.submit(0, "big", _tier(walk, 9, 7, 3), _call(walk, limit=300.0))
    process = pool._processes[0]
    pool.close()
    assert not process.is_alive()


@pytest.mark.parametrize("workers", [1, 2])
def test_the_search_with_workers_learns_a_verified_model(workers):
    small, large = grid_walk(1, 3, "walk3"), grid_walk(2, 3, "walk6")
    solver = ASPAbstractionSolver(threads=1, workers=workers)
    lines: list[str] = []
    out = solver.solve([small], verify_graphs=[large], time_limit_s=120,
                       assume_complete=True, progress=lines.append)
    for graph in (small, large):
        objects = out.stats["graph_objects"][graph.name]
        result = verify_abstraction(graph, out.domain, objects, out.node_states[graph.name])
        assert result.ok, (graph.name, result.reason)
    # the trace names the worker of each tier only when there are several
    assert any("(worker 1)" in line for line in lines) is (workers == 2)
    config = SearchConfig(**out.stats["config"])
    assert config.objects >= 1 and config.action_arity >= 1


def test_workers_must_be_positive():
    with pytest.raises(ValueError, match="workers must be at least 1"):
        ASPAbstractionSolver(workers=0)


def test_bop_abstract_passes_workers_to_the_solver(tmp_path):
    from click.testing import CliRunner

    from bop_core.cli import cli
    from bop_core.graph.io import write_graph_json

    path = tmp_path / "walk3.json"
    write_graph_json(grid_walk(1, 3, "walk3"), path)
    runner = CliRunner()
    done = runner.invoke(cli, ["abstract", str(path), "--complete", "--workers", "2",
                               "--out", str(tmp_path / "out")])
    assert done.exit_code == 0, done.output
    assert "(worker 1)" in done.output or "(worker 0)" in done.output
    assert (tmp_path / "out" / "domain.pddl").is_file()
    refused = runner.invoke(cli, ["abstract", str(path), "--workers", "0",
                                  "--out", str(tmp_path / "bad")])
    assert refused.exit_code == 2 and "--workers" in refused.output


def test_a_conflict_budget_ends_a_call_and_the_next_call_resumes():
    from bop_core.abstraction.asp_program import encoding_path
    from bop_core.abstraction.clingo_call import GroundedProgram

    walk = grid_walk(2, 3, "walk6")
    recipe = _tier(walk, 6, 2, 2)
    program = GroundedProgram(list(recipe.programs), [encoding_path("strips.lp")], 1)
    labels = sorted({e.label for e in walk.edges})
    first = program.solve(labels, 60.0, 1.0, "t", conflicts=1)
    # (clasp checks the budget between conflicts, so a few more may be counted)
    assert first.status == "unknown" and 1 <= first.conflicts <= 10
    # resumed with no budget: it finishes (and counts its own conflicts only)
    rest = program.solve(labels, 60.0, 1.0, "t")
    assert rest.status == "sat" and program.conflicts == first.conflicts + rest.conflicts


def _without_times(lines: list[str]) -> list[str]:
    import re

    return [re.sub(r"\d+\.\d+ s|up to \d+ s", "#", line) for line in lines]


def test_conflict_budgets_make_the_search_repeatable():
    # slices of a few conflicts each (0.005 s at 1000 per second): tiers run out of their
    # slices and are resumed many times, at the same points in both runs
    small, large = grid_walk(1, 3, "walk3"), grid_walk(2, 3, "walk6")
    runs = []
    for _ in range(2):
        solver = ASPAbstractionSolver(threads=1, call_time_s=0.02, conflicts_per_s=1000)
        out = solver.solve([small], verify_graphs=[large], time_limit_s=120,
                           assume_complete=True)
        runs.append((_without_times(out.stats["tried"]), out.domain))
    # the slices did run out, many times (with wall-clock slices of 0.005 s: 3 times)
    assert sum(": unknown in" in line for line in runs[0][0]) >= 20
    assert runs[0] == runs[1]


def test_bop_abstract_passes_conflicts_per_s_to_the_solver(tmp_path):
    from click.testing import CliRunner

    from bop_core.cli import cli
    from bop_core.graph.io import write_graph_json

    path = tmp_path / "walk3.json"
    write_graph_json(grid_walk(1, 3, "walk3"), path)
    runner = CliRunner()
    reports = []
    for run in ("a", "b"):
        done = runner.invoke(cli, ["abstract", str(path), "--complete", "--conflicts-per-s",
                                   "1000", "--out", str(tmp_path / run), "--quiet"])
        assert done.exit_code == 0, done.output
        reports.append((tmp_path / run / "domain.pddl").read_text())
    assert reports[0] == reports[1]
    refused = runner.invoke(cli, ["abstract", str(path), "--conflicts-per-s", "0",
                                  "--out", str(tmp_path / "bad")])
    assert refused.exit_code == 2 and "--conflicts-per-s" in refused.output
    assert ASPAbstractionSolver(conflicts_per_s=1000).threads == 1
    assert ASPAbstractionSolver().threads == 2
