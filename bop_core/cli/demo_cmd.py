"""``bop demo [SCENARIO]``: run the method end to end and write ``RUN/report.html``.

Scenarios are backends of kind ``scenario`` (``bop plugins`` lists them): the core ships
``forklift-symbolic`` (schematic demos, symbolic lane only); the forklift plugin ships
``forklift`` (the whole method on the simulated ADAPT forklift: record, segment, augment,
annotate, graph, bisimulation, ASP, oracle, train, evaluate).
"""

from __future__ import annotations

import json
from pathlib import Path

import click

DEFAULT_SCENARIO = "forklift"


@click.command("demo")
@click.argument("scenario", default=DEFAULT_SCENARIO)
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("runs/demo"), show_default=True, help="Run directory (new or empty).")
@click.option("--quick", is_flag=True, help="CI size: a few minutes, same code path.")
@click.option("--demos-per-skill", type=click.IntRange(min=1), default=None,
              help="Demonstrations per skill (default: the scenario's).")
@click.option("--trials", type=click.IntRange(min=1), default=None,
              help="Evaluation trials (default: the scenario's).")
@click.option("--annotator", default="reference", show_default=True,
              help="Annotator backend name (see `bop plugins`).")
@click.option("--node-error", type=click.FloatRange(0.0, 1.0), default=0.0, show_default=True,
              help="Reference annotator: fraction of wrong state judgements (paper: 0.15).")
@click.option("--edge-error", type=click.FloatRange(0.0, 1.0), default=0.0, show_default=True,
              help="Reference annotator: fraction of wrong skill labels (paper: 0.02).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--time-limit", type=click.FloatRange(min=1.0), default=None,
              help="Seconds for the ASP search (default: the scenario's).")
def demo(scenario, out_dir, quick, demos_per_skill, trials, annotator, node_error, edge_error,
         seed, time_limit):
    """Run the whole method on SCENARIO (default: forklift) and write RUN/report.html."""
    from bop_core.plugins import list_backends, load_backend
    from bop_core.scenarios.base import ScenarioOptions

    names = sorted(b.name for b in list_backends("scenario"))
    if scenario not in names:
        raise click.BadParameter(f"unknown scenario {scenario!r}; installed: {names} "
                                 "(the forklift plugin provides 'forklift': pip install "
                                 "plugins/forklift_adapt)", param_hint="SCENARIO")
    if out_dir.exists() and any(out_dir.iterdir()):
        raise click.ClickException(f"{out_dir} is not empty; choose a new --out directory")
    out_dir.mkdir(parents=True, exist_ok=True)
    annotator_options = {"node_error": node_error, "edge_error": edge_error} \
        if annotator == "reference" else {}
    options = ScenarioOptions(quick=quick, seed=seed, annotator=annotator,
                              annotator_options=annotator_options,
                              demos_per_skill=demos_per_skill, time_limit_s=time_limit,
                              trials=trials)

    def say(message: str) -> None:
        click.echo(f"  {message}", err=True)

    result = load_backend("scenario", scenario).run(out_dir, options, say)
    click.echo(json.dumps(result.summary, indent=2, default=str))
    click.echo(f"report: {result.report}")
    if not result.ok:
        raise click.ClickException(result.failure or f"scenario {scenario!r} did not succeed")
