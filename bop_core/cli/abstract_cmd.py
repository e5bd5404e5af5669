"""``bop abstract GRAPH --out DIR``: learn a PDDL domain from a transition graph.

Writes ``DIR/domain.pddl`` (the lifted domain), ``DIR/node_states.json`` (every node's
true ground atoms of the first GRAPH; further graphs get ``node_states_<name>.json``),
``DIR/abstraction.json`` (the whole result) and ``DIR/report.md`` (bounds tried, timings,
the model in plain words, verification). Exit status 0 only when a model was found and
the independent verifier accepted it on every graph; 1 when no model was found (the
report and the error name the tried bounds and conflicting edges); 2 for bad input.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from bop_core.errors import AbstractionError


class NoModelFound(click.ClickException):
    exit_code = 1


def _progress(quiet: bool):
    if quiet:
        return None

    def say(message: str) -> None:
        click.echo(f"  {message}", err=True)

    return say


@click.command("abstract")
@click.argument("graph_files", nargs=-1, required=True,
                type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Output directory (created; existing files are replaced atomically).")
@click.option("--verify-on", "verify_files", multiple=True,
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Larger graph(s) of the same domain to verify the learned model on.")
@click.option("--partial/--complete", "partial", default=None,
              help="Treat graphs as partial (model may add unobserved transitions) or as "
                   "complete state spaces. Default: complete, falling back to partial.")
@click.option("--time-limit", type=float, default=120.0, show_default=True,
              help="Seconds for the whole search.")
@click.option("--objects", type=int, default=None, help="Exact number of objects.")
@click.option("--max-predicates", type=int, default=None)
@click.option("--max-predicate-arity", type=int, default=2, show_default=True)
@click.option("--max-action-arity", type=int, default=None)
@click.option("--max-static", type=int, default=None, help="Most static predicates.")
@click.option("--effective-adds", is_flag=True,
              help="Learn only models whose ground add effects are false before every "
                   "observed transition (every effect is a change; faster on hard "
                   "arity-3 tiers, see strips.lp). Passed to the backend as "
                   "effective_adds=True.")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Worker processes that solve tiers of the bounds search at once (one "
                   "clingo thread each; about one per core). Passed to the backend as "
                   "workers=N when N > 1.")
@click.option("--conflicts-per-s", type=click.FloatRange(min=1), default=None,
              help="Count the search's time slices in clasp conflicts (this many per "
                   "second of slice) instead of wall-clock seconds: the same input gives "
                   "the same search and model on a fast host and a slow one (one clingo "
                   "thread; the --time-limit stays wall-clock). Passed to the backend as "
                   "conflicts_per_s=R.")
@click.option("--solver", default="asp", show_default=True,
              help="AbstractionSolver backend name (see `bop plugins`).")
@click.option("--verify", "verify_again", is_flag=True,
              help="Also print the independent verifier's verdict per graph.")
@click.option("--quiet", is_flag=True, help="No progress output.")
def abstract(graph_files, out_dir, verify_files, partial, time_limit, objects, max_predicates,
             max_predicate_arity, max_action_arity, max_static, effective_adds, workers,
             conflicts_per_s, solver, verify_again, quiet):
    """Learn the simplest STRIPS domain whose grounding regenerates GRAPH_FILES (.lp/.json)."""
    from bop_core.abstraction.artifacts import write_abstraction
    from bop_core.abstraction.types import AbstractionBounds
    from bop_core.graph.io import atomic_write_text, read_graph
    from bop_core.plugins import load_backend

    graphs = [read_graph(p) for p in graph_files]
    checks = [read_graph(p) for p in verify_files]
    bounds = AbstractionBounds(max_predicates=max_predicates,
                               max_predicate_arity=max_predicate_arity,
                               max_action_arity=max_action_arity, num_objects=objects,
                               max_static_predicates=max_static)
    options = {"effective_adds": True} if effective_adds else {}
    if workers > 1:
        options["workers"] = workers
    if conflicts_per_s is not None:
        options["conflicts_per_s"] = conflicts_per_s
    backend = load_backend("abstraction_solver", solver, **options)
    kwargs = {"verify_graphs": checks, "assume_complete": None if partial is None else not partial}
    try:
        result = backend.solve(graphs, bounds, time_limit, _progress(quiet), **kwargs)
    except AbstractionError as exc:
        out_dir.mkdir(parents=True, exist_ok=True)
        tried = "\n".join(f"- {t}" for t in exc.tried)
        conflicts = "\n".join(f"- {c}" for c in exc.conflicts) or "- none isolated"
        atomic_write_text(out_dir / "report.md",
                          f"# Abstraction report\n\nNo model found.\n\n{exc}\n\n## Bounds tried\n\n"
                          f"{tried}\n\n## Conflicting edges\n\n{conflicts}\n")
        raise NoModelFound(f"{exc}\n(report: {out_dir / 'report.md'})") from exc

    written = write_abstraction(result, [*graphs, *checks], out_dir)
    verdicts, failed = written.verdicts, not written.verified
    st = result.stats
    click.echo(f"model: {len(result.domain.predicates)} predicates, "
               + ", ".join(f"{a.name}/{len(a.parameters)}" for a in result.domain.actions)
               + f"; first model {st.get('first_model_s', 0):.2f} s, total "
               f"{st.get('total_s', 0):.2f} s")
    if verify_again or failed:
        for name, text in verdicts.items():
            click.echo(f"  {name}: {text}")
    click.echo(f"wrote {out_dir}/domain.pddl, node_states.json, report.md")
    if failed:
        click.echo("error: the independent verifier rejected the model", err=True)
        sys.stdout.flush()
        raise NoModelFound("model not verified")
