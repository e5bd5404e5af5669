"""``bop graph``: build the transition graph of a demonstration directory into a run
directory, route uncertain judgements to ``review.json``, and rebuild from decisions.

Run directory after ``bop graph DEMOS --vocabulary V.json --out RUN``::

    graph_run.json         the settings (demos folder, vocabulary, annotator, threshold)
    annotations.json       every annotator answer (reused by rebuilds)
    review.json            questions for a human (bop_core.graph.review)
    snapshots/*.png        the boundary snapshot images (nodes point at them)
    graph.json .lp .dot .png               the graph
    graph_bisim.json .lp .dot .png         its minimal bisimulation quotient

``.lp`` files are skipped (with a warning) when the graph cannot be written as clingo
facts (no nodes yet, or self-loops in the quotient).
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NamedTuple

import click
from pydantic import BaseModel, ValidationError

from bop_core.data.annotation import SkillVocabulary
from bop_core.errors import GraphFormatError, InputFormatError

SETTINGS_FILE = "graph_run.json"
REVIEW_FILE = "review.json"
ANNOTATIONS_FILE = "annotations.json"


class GraphRunSettings(BaseModel):
    """What ``bop graph --apply-review RUN`` needs to rebuild a run's graph."""

    demos_dir: str
    vocabulary: SkillVocabulary
    annotator: str
    annotator_options: dict[str, Any] = {}
    threshold: float
    created_at: datetime


def load_vocabulary(path: Path) -> SkillVocabulary:
    """Read ``{"skills": [...], "hints": "..."}``; errors name the file and field."""
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise InputFormatError("vocabulary file not found", path) from exc
    except json.JSONDecodeError as exc:
        raise InputFormatError(f"invalid JSON: {exc.msg}", path, exc.lineno) from exc
    try:
        return SkillVocabulary.model_validate(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"]) or "<root>"
        raise InputFormatError(f"field {field!r}: {first['msg']} (expected {{\"skills\": "
                               "[names], \"hints\": \"text\"}})", path) from exc


def _load_settings(run_dir: Path) -> GraphRunSettings:
    path = run_dir / SETTINGS_FILE
    if not path.is_file():
        raise InputFormatError(f"no {SETTINGS_FILE}: not a graph run directory (create one "
                               "with `bop graph DEMOS_DIR --vocabulary V.json --out RUN_DIR`)",
                               run_dir)
    try:
        return GraphRunSettings.model_validate_json(path.read_text(encoding="utf-8"))
    except ValidationError as exc:
        first = exc.errors()[0]
        raise InputFormatError(f"field {'.'.join(map(str, first['loc']))!r}: {first['msg']}",
                               path) from exc


def _load_annotator(name: str, options: dict[str, Any]):
    from bop_core.plugins import load_backend

    return load_backend("annotator", name, **options)


def _write_outputs(graph, run_dir: Path, stem: str) -> list[str]:
    """Write ``stem``.json/.lp/.dot/.png; returns warnings for what was skipped."""
    from bop_core.graph.io import atomic_write_text, write_graph_json, write_graph_lp
    from bop_core.graph.render import render_png, to_dot

    warnings = []
    write_graph_json(graph, run_dir / f"{stem}.json")
    try:
        write_graph_lp(graph, run_dir / f"{stem}.lp")
    except GraphFormatError as exc:
        (run_dir / f"{stem}.lp").unlink(missing_ok=True)  # never leave a stale copy
        warnings.append(f"{stem}.lp not written: {exc}")
    atomic_write_text(run_dir / f"{stem}.dot", to_dot(graph))
    render_png(graph, run_dir / f"{stem}.png")
    return warnings


class _Outcome(NamedTuple):
    graph: Any
    queue: Any
    quotient: Any
    results: list
    warnings: list[str]


def _build(settings: GraphRunSettings, run_dir: Path, demos, annotator, log,
           review) -> _Outcome:
    """One (re)build: graph, queue and every output file."""
    from rich.progress import Progress

    from bop_core.graph.bisimulation import minimal_bisimulation
    from bop_core.graph.construction import build_graph

    results = []
    with Progress(transient=True) as progress:
        task = progress.add_task("annotating demonstrations", total=len(demos))

        def on_result(result) -> None:
            results.append(result)
            if result.queries:
                log.save(run_dir / ANNOTATIONS_FILE)  # an interruption loses no answers
            progress.advance(task)

        graph, queue = build_graph(demos, annotator, settings.vocabulary, settings.threshold,
                                   decisions=review, annotation_log=log, name="graph",
                                   on_result=on_result)
    log.save(run_dir / ANNOTATIONS_FILE)
    queue.save(run_dir / REVIEW_FILE)
    quotient, _ = minimal_bisimulation(graph, name="graph_bisim")
    warnings = _write_outputs(graph, run_dir, "graph") + _write_outputs(quotient, run_dir,
                                                                        "graph_bisim")
    return _Outcome(graph, queue, quotient, results, warnings)


def _prompt(run_dir: Path):
    from bop_core.cli.review_prompt import ask_choice
    from bop_core.graph.review import ReviewItem, describe_item

    def ask(item: ReviewItem):
        click.echo("")
        click.echo(describe_item(item, run_dir))
        return ask_choice(item, item.answer if item.answer in item.choices else None)

    return ask


def _reviewer() -> str:
    from bop_core.cli.review_prompt import reviewer_name

    return f"{reviewer_name('interactive')} (interactive)"


def _summary(run_dir: Path, outcome: _Outcome) -> None:
    graph, queue, quotient, results, warnings = outcome
    counts = {status: sum(r.status == status for r in results)
              for status in ("added", "held_for_review", "no_state_change")}
    pending = queue.pending()
    click.echo(f"graph: {len(graph.nodes)} nodes, {len(graph.edges)} edges; bisimulation: "
               f"{len(quotient.nodes)} nodes, {len(quotient.edges)} edges")
    click.echo(f"demonstrations: {counts['added']} added, {counts['held_for_review']} held "
               f"for review, {counts['no_state_change']} without state change")
    click.echo(f"flagged: {len(pending)} pending review item(s), {len(queue.decided())} "
               f"decided -> {run_dir / REVIEW_FILE}")
    for warning in warnings:
        click.echo(f"warning: {warning}", err=True)
    if pending:
        click.echo(f"answer them in {REVIEW_FILE} (or with --interactive), then run: "
                   f"bop graph --apply-review {run_dir}")


def _prepare(settings: GraphRunSettings):
    """Load the demonstrations and the annotator (before anything is written)."""
    from bop_core.data.demonstration import load_demonstrations

    demos = load_demonstrations(settings.demos_dir)
    return demos, _load_annotator(settings.annotator, settings.annotator_options)


def _run(settings: GraphRunSettings, run_dir: Path, demos, annotator, interactive: bool,
         review) -> None:
    """Build, then (interactive) ask and rebuild until nothing is pending or the reviewer
    skips or stops."""
    from bop_core.graph.io import write_snapshot_images
    from bop_core.graph.review import AnnotationLog, review_interactively

    log_path = run_dir / ANNOTATIONS_FILE
    log = AnnotationLog.load(log_path) if log_path.exists() else AnnotationLog(
        annotator=settings.annotator)
    write_snapshot_images(demos, run_dir)
    outcome = _build(settings, run_dir, demos, annotator, log, review)
    while interactive and outcome.queue.pending():
        asked = len(outcome.queue.pending())
        decided = review_interactively(outcome.queue, run_dir / REVIEW_FILE, _prompt(run_dir),
                                       decided_by=_reviewer())
        if decided == 0:
            break
        outcome = _build(settings, run_dir, demos, annotator, log, outcome.queue)
        if decided < asked:
            break  # the reviewer skipped or stopped: report instead of asking again
    _summary(run_dir, outcome)


@click.command("graph")
@click.argument("demos_dir", required=False, type=click.Path(path_type=Path))
@click.option("--vocabulary", "vocabulary_path", type=click.Path(path_type=Path),
              help='Vocabulary JSON: {"skills": [...], "hints": "..."}.')
@click.option("--out", "run_dir", type=click.Path(path_type=Path),
              help="Run directory to create (must not hold a graph run yet).")
@click.option("--annotator", default="reference", show_default=True,
              help="Annotator backend name (see `bop plugins --kind annotator`).")
@click.option("--threshold", type=click.FloatRange(0.0, 1.0), default=0.6, show_default=True,
              help="Judgements with lower confidence go to human review.")
@click.option("--node-error", type=click.FloatRange(0.0, 1.0), default=0.0, show_default=True,
              help="Reference annotator only: fraction of flipped same-state judgements.")
@click.option("--edge-error", type=click.FloatRange(0.0, 1.0), default=0.0, show_default=True,
              help="Reference annotator only: fraction of wrong skill labels.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Reference annotator only: seed of its error model.")
@click.option("--interactive", is_flag=True, help="Ask about flagged judgements at the prompt.")
@click.option("--apply-review", "review_run", type=click.Path(path_type=Path), default=None,
              metavar="RUN_DIR", help="Rebuild RUN_DIR's graph from the decisions in its "
                                      "review.json (no other arguments needed).")
def graph(demos_dir: Path | None, vocabulary_path: Path | None, run_dir: Path | None,
          annotator: str, threshold: float, node_error: float, edge_error: float, seed: int,
          interactive: bool, review_run: Path | None) -> None:
    """Build a transition graph from the demonstrations in DEMOS_DIR."""
    from bop_core.graph.review import ReviewQueue

    if review_run is not None:
        if demos_dir is not None or vocabulary_path is not None or run_dir is not None:
            raise click.UsageError("--apply-review RUN_DIR takes its demonstrations, "
                                   "vocabulary and output from RUN_DIR/graph_run.json; give no "
                                   "DEMOS_DIR, --vocabulary or --out with it")
        settings = _load_settings(review_run)
        review_path = review_run / REVIEW_FILE
        review = ReviewQueue.load(review_path) if review_path.exists() else ReviewQueue()
        demos, backend = _prepare(settings)
        _run(settings, review_run, demos, backend, interactive, review)
        return
    if demos_dir is None or vocabulary_path is None or run_dir is None:
        raise click.UsageError("give DEMOS_DIR, --vocabulary and --out (or --apply-review "
                               "RUN_DIR)")
    if (run_dir / SETTINGS_FILE).exists():
        raise click.UsageError(f"{run_dir} already holds a graph run; rebuild it with "
                               f"`bop graph --apply-review {run_dir}` (keeps its decisions) or "
                               "choose another --out")
    options: dict[str, Any] = {}
    if annotator == "reference":
        options = {"node_error": node_error, "edge_error": edge_error, "seed": seed}
    elif node_error or edge_error:
        raise click.UsageError("--node-error/--edge-error only apply to --annotator reference")
    settings = GraphRunSettings(demos_dir=str(demos_dir.resolve()),
                                vocabulary=load_vocabulary(vocabulary_path),
                                annotator=annotator, annotator_options=options,
                                threshold=threshold, created_at=datetime.now(UTC))
    from bop_core.graph.io import atomic_write_text

    demos, backend = _prepare(settings)
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(run_dir / SETTINGS_FILE, settings.model_dump_json(indent=2) + "\n")
    _run(settings, run_dir, demos, backend, interactive, ReviewQueue())
