"""``bop train DEMOS --graph G --abstraction A --out DIR``: train every operator's skill.

Reads the demonstrations (``DEMOS``, one directory per demonstration), the graph the
domain was learned from (``graph.json`` of ``bop graph``) and the abstraction
(``abstraction.json`` of ``bop abstract``, which carries the edge groundings), then trains
one skill automaton per operator (segmentation -> oracle layout -> one diffusion
sub-policy and termination predictor per phase) into ``DIR`` (``skills.json`` last).

Re-running the same command resumes: parts already trained with the same settings and
data are skipped; Ctrl-C keeps what is finished. ``--augment-with PLATFORM`` adds the
platform's projections of every demonstration onto the other entities (paper 4.2).
Exit status 0 on success, 2 for bad input (the message names the file and field), 130
when interrupted.
"""

from __future__ import annotations

import json
from pathlib import Path

import click


@click.command("train")
@click.argument("demos_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--graph", "graph_file", required=True,
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="The graph the domain was learned from (graph.json).")
@click.option("--abstraction", "abstraction_file", required=True,
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="abstraction.json written by `bop abstract`.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Skill library directory (created; reruns resume in it).")
@click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False,
                                                         path_type=Path),
              help="TrainingConfig as JSON (defaults: the paper's model sizes).")
@click.option("--small", is_flag=True, help="Tiny networks and short training (CI, tests).")
@click.option("--seed", type=int, default=None, help="Overrides the config's seed.")
@click.option("--augment-with", "platform_name", default=None,
              help="Platform backend whose project() augments the demonstrations.")
@click.option("--quiet", is_flag=True, help="No progress bars or messages.")
def train(demos_dir, graph_file, abstraction_file, out_dir, config_file, small, seed,
          platform_name, quiet):
    """Train the skill automata of every operator from DEMOS_DIR."""
    from pydantic import ValidationError

    from bop_core.abstraction.types import Abstraction
    from bop_core.data.demonstration import load_demonstrations
    from bop_core.errors import InputFormatError
    from bop_core.graph.io import read_graph
    from bop_core.training import TrainingConfig, train_skills

    demos = load_demonstrations(demos_dir)
    graph = read_graph(graph_file)
    try:
        abstraction = Abstraction.model_validate_json(abstraction_file.read_text("utf-8"))
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"]) or "abstraction"
        raise InputFormatError(f"field {field!r}: {first['msg']}", abstraction_file) from exc
    overrides: dict = {}
    if config_file is not None:
        try:
            overrides = json.loads(config_file.read_text("utf-8"))
        except json.JSONDecodeError as exc:
            raise InputFormatError(f"not JSON: {exc.msg}", config_file, exc.lineno) from exc
    if seed is not None:
        overrides["seed"] = seed
    try:
        config = TrainingConfig.small(**overrides) if small else TrainingConfig(**overrides)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"]) or "config"
        raise InputFormatError(f"field {field!r}: {first['msg']}",
                               config_file or "--seed") from exc
    augment = None
    if platform_name is not None:
        from bop_core.plugins import load_backend

        augment = load_backend("platform", platform_name).project

    def say(message: str) -> None:
        if not quiet:
            click.echo(f"  {message}", err=True)

    try:
        manifest = train_skills(demos, abstraction, graph, out_dir, config,
                                progress=not quiet, say=say, augment=augment)
    except KeyboardInterrupt:
        click.echo(f"interrupted; finished parts are kept in {out_dir}, rerun the same "
                   "command to resume", err=True)
        raise click.exceptions.Abort() from None
    for name, record in sorted(manifest.operators.items()):
        click.echo(f"{name}: {record.phases} phases from {len(record.demonstrations)} "
                   f"demonstrations, entities {list(record.entities)}")
    click.echo(f"wrote {out_dir / 'skills.json'} ({manifest.seconds:.1f} s)")
