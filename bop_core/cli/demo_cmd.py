"""``bop demo``: run the method end to end on a built-in scenario.

``forklift-symbolic`` (the default): skill demonstrations of the paper's forklift task
(2 pallets, 2 locations) with schematic snapshots -> reference annotator (optionally
with the paper's measured VLM error rates) -> graph -> bisimulation -> ASP domain ->
verification -> plans, including the 8-operator two-pallet, two-zone task of paper 5.2.2
on a larger instance that no demonstration shows. Writes ``RUN/report.html``.
"""

from __future__ import annotations

import json
from pathlib import Path

import click


def _goal_node(truth: dict, goal_atoms: set[str]) -> int:
    return next(n for n, s in sorted(truth.items()) if goal_atoms <= {str(a) for a in s})


@click.command("demo")
@click.argument("scenario", default="forklift-symbolic",
                type=click.Choice(["forklift-symbolic"]))
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("runs/demo"), show_default=True, help="Run directory.")
@click.option("--demos-per-skill", type=int, default=16, show_default=True)
@click.option("--quick", is_flag=True, help="Small, fast settings for CI.")
@click.option("--node-error", type=float, default=0.0, show_default=True,
              help="Reference annotator: fraction of wrong state judgements (paper: 0.15).")
@click.option("--edge-error", type=float, default=0.0, show_default=True,
              help="Reference annotator: fraction of wrong skill labels (paper: 0.02).")
@click.option("--annotator", default="reference", show_default=True,
              help="Annotator backend name (see `bop plugins`).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--time-limit", type=float, default=180.0, show_default=True,
              help="Seconds for the ASP search.")
def demo(scenario, out_dir, demos_per_skill, quick, node_error, edge_error, annotator, seed,
         time_limit):
    """Run the whole (symbolic) method on SCENARIO and write RUN/report.html."""
    from bop_core.data.demonstration import save_demonstrations
    from bop_core.pipeline import run_symbolic_pipeline
    from bop_core.planning.domains import load_task
    from bop_core.planning.state_space import state_space
    from bop_core.plugins import load_backend
    from bop_core.scenarios import forklift_symbolic as scenario_module

    if out_dir.exists() and any(out_dir.iterdir()):
        raise click.ClickException(f"{out_dir} is not empty; choose a new --out directory")
    if quick:
        time_limit = min(time_limit, 90.0)
    demos = scenario_module.generate_demonstrations(demos_per_skill, seed=seed)
    save_demonstrations(demos, out_dir / "demonstrations")
    kwargs = {"node_error": node_error, "edge_error": edge_error, "seed": seed} \
        if annotator == "reference" else {}
    backend = load_backend("annotator", annotator, **kwargs)

    true_domain, long_task = load_task("forklift_long_horizon")
    big_graph, big_truth = state_space(true_domain, long_task)
    # the larger task's transitions carry the user's skill names, as the graph does
    skill = scenario_module.SKILL_OF_ACTION
    for edge in big_graph.edges:
        edge.label = skill[edge.label]
    big_graph.labels = [skill[lab] for lab in big_graph.labels]
    goal = _goal_node(big_truth, {str(a) for a in long_task.goal} | {"(forklift_at zone2)"})
    def snapshot_with(*atoms: str):
        """Pick the graph node whose snapshot shows ``atoms`` (the user's choice)."""
        def pick(graph) -> int:
            return next(n for n, node in sorted(graph.nodes.items())
                        if set(atoms) <= set(node.metadata.get("ground_truth_state", ())))
        return pick

    # swap the two pallets (forklift starts at o3 with pallet o1, o2 at o4)
    swap = ("swap_pallets",  None,
            snapshot_with("(at o1 o3)", "(at o2 o4)", "(forklift_at o3)", "(free_forklift)"),
            snapshot_with("(at o1 o4)", "(at o2 o3)", "(forklift_at o3)", "(free_forklift)"))
    tasks = [swap, ("long_horizon_two_pallets_two_zones", big_graph, 0, goal)]

    def say(message: str) -> None:
        click.echo(f"  {message}", err=True)

    summary = run_symbolic_pipeline(demos, scenario_module.vocabulary(), backend, out_dir,
                                    time_limit_s=time_limit, tasks=tasks, progress=say)
    click.echo(json.dumps(summary.model_dump(), indent=2))
    click.echo(f"report: {out_dir / 'report.html'}")
    if not summary.verified:
        raise click.ClickException("the learned domain did not pass verification")
