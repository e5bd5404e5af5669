"""``bop review RUN``: answer the pending review items of a ``bop graph`` run at the prompt.

For each pending item of ``RUN/review.json`` (paper 4.3.1: judgements below the
confidence threshold, self-loops and off-vocabulary labels) the command writes a
composite PNG under ``RUN/review_images/`` and prints its path with the question:

- ``same_state``: the two snapshots side by side (A = the snapshot being placed, B = the
  representative of the node it was compared with);
- ``classify_skill``: the start and end snapshots, then the clip frames as a contact
  sheet, with the trajectory summary.

The reviewer confirms the annotator's answer (Enter), picks another choice (its number or
name), skips (``s``) or stops (``q``). Each decision is saved to ``review.json``
atomically at once, with who (``--reviewer``) and when (UTC), so an interruption (Ctrl-C,
end of input) loses nothing. The graph is rebuilt from the decisions
(:func:`bop_core.graph.construction.apply_review_decisions`, through the same code as
``bop graph --apply-review``) before asking - so decisions saved by an interrupted
session, or typed into the file, are applied first - and after each round; a rebuild may
raise new questions, which are asked in the next round. ``--threshold`` raises (or
lowers) the run's confidence threshold, stored in ``graph_run.json``, to send more (or
fewer) judgements to review.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from pathlib import Path

import click
import numpy as np

from bop_core.cli.review_prompt import reviewer_name
from bop_core.errors import InputFormatError

REVIEW_IMAGE_DIR = "review_images"
#: Smallest panel height in pixels (small schematic snapshots are enlarged to it).
PANEL_HEIGHT = 240
FRAME_HEIGHT = 120
SHEET_COLUMNS = 5
_CAPTION = 18
_MARGIN = 8


def review_image_path(item_id: str) -> str:
    """Where the composite of review item ``item_id`` goes, relative to the run directory."""
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", item_id).strip("_.")[:80]
    digest = hashlib.sha1(item_id.encode("utf-8")).hexdigest()[:8]
    return f"{REVIEW_IMAGE_DIR}/{safe}-{digest}.png"


def _rgb(image: np.ndarray):
    from PIL import Image

    array = np.asarray(image)
    picture = Image.fromarray(np.ascontiguousarray(array))
    return picture.convert("RGB")


def _panel(image: np.ndarray | None, caption: str, height: int):
    """``image`` under a caption band: enlarged by a whole factor (nearest neighbour, so
    pixels stay crisp) when shorter than ``height`` px, shrunk to ``height`` px when more
    than twice as tall, else as is."""
    from PIL import Image, ImageDraw

    if image is None:
        picture = Image.new("RGB", (height, height), (90, 90, 90))
        ImageDraw.Draw(picture).text((8, height // 2), "no image", fill=(255, 255, 255))
    else:
        picture = _rgb(image)
        if picture.height < height:
            factor = -(-height // picture.height)
            picture = picture.resize((picture.width * factor, picture.height * factor),
                                     Image.Resampling.NEAREST)
        elif picture.height > 2 * height:
            width = max(1, round(picture.width * height / picture.height))
            picture = picture.resize((width, height), Image.Resampling.LANCZOS)
    panel = Image.new("RGB", (picture.width, picture.height + _CAPTION), (255, 255, 255))
    panel.paste(picture, (0, _CAPTION))
    ImageDraw.Draw(panel).text((2, 3), caption, fill=(0, 0, 0))
    return panel


def _row(panels: Sequence, background=(255, 255, 255)):
    from PIL import Image

    width = sum(p.width for p in panels) + _MARGIN * (len(panels) + 1)
    height = max(p.height for p in panels) + 2 * _MARGIN
    row = Image.new("RGB", (width, height), background)
    x = _MARGIN
    for panel in panels:
        row.paste(panel, (x, _MARGIN))
        x += panel.width + _MARGIN
    return row


def _stack(rows: Sequence, lines: Sequence[str]):
    from PIL import Image, ImageDraw

    text_height = _CAPTION * len(lines) + _MARGIN
    width = max([r.width for r in rows] + [8 * max((len(t) for t in lines), default=0)])
    height = sum(r.height for r in rows) + text_height
    sheet = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for index, line in enumerate(lines):
        draw.text((_MARGIN, _MARGIN // 2 + index * _CAPTION), line, fill=(0, 0, 0))
    y = text_height
    for row in rows:
        sheet.paste(row, (0, y))
        y += row.height
    return sheet


def _snapshot_image(ref: str, demos_by_id: dict) -> np.ndarray | None:
    demo_id, _, boundary = ref.rpartition(":")
    demo = demos_by_id.get(demo_id)
    if demo is None or boundary not in ("start", "end"):
        raise InputFormatError(f"review item names snapshot {ref!r}, but no demonstration "
                               f"{demo_id!r} exists in the run's demonstrations folder")
    return getattr(demo, boundary).image


def compose_review_image(item, demos_by_id: dict):
    """The composite picture (a PIL image) that shows review ``item`` to a human."""
    if item.kind == "same_state":
        a = _panel(_snapshot_image(item.snapshot, demos_by_id), f"A: {item.snapshot}",
                   PANEL_HEIGHT)
        b = _panel(_snapshot_image(item.other_snapshot, demos_by_id),
                   f"B: {item.other_snapshot} (node {item.node})", PANEL_HEIGHT)
        lines = ["Do A and B show the SAME task-level state?",
                 f"annotator: {item.answer} (confidence {item.confidence:.2f})"]
        return _stack([_row([a, b])], lines)
    demo = demos_by_id.get(item.demonstration)
    if demo is None:
        raise InputFormatError(f"review item {item.id!r} names demonstration "
                               f"{item.demonstration!r}, which is not in the run's "
                               "demonstrations folder")
    rows = [_row([_panel(demo.start.image, "start", PANEL_HEIGHT),
                  _panel(demo.end.image, "end", PANEL_HEIGHT)])]
    frames = [_panel(frame, f"frame {i}", FRAME_HEIGHT) for i, frame in enumerate(demo.frames)]
    for first in range(0, len(frames), SHEET_COLUMNS):
        rows.append(_row(frames[first:first + SHEET_COLUMNS]))
    lines = [f"Which skill does demonstration {item.demonstration} show?",
             f"trajectory: {item.trajectory_summary}"[:160],
             f"annotator: {item.answer} (confidence {item.confidence:.2f})"]
    return _stack(rows, lines)


def write_review_image(item, run_dir: Path, demos_by_id: dict) -> Path:
    """Write the composite of ``item`` under ``run_dir`` atomically; returns its path."""
    import io

    from bop_core.graph.io import atomic_write_bytes

    buffer = io.BytesIO()
    compose_review_image(item, demos_by_id).save(buffer, format="PNG")
    path = run_dir / review_image_path(item.id)
    atomic_write_bytes(path, buffer.getvalue())
    return path


def _has_real_answer(item) -> bool:
    """False for an answer the annotator could not give (unusable or off-vocabulary)."""
    return item.answer in item.choices and item.confidence > 0.0


def make_prompt(run_dir: Path, demos_by_id: dict):
    """The :data:`~bop_core.graph.review.ReviewPrompt` of this command (module docstring)."""
    from bop_core.cli.review_prompt import ask_choice
    from bop_core.graph.review import describe_item

    def ask(item):
        picture = write_review_image(item, run_dir, demos_by_id)
        click.echo("")
        click.echo(describe_item(item, run_dir))
        click.echo(f"picture: {picture}")
        default = item.answer if _has_real_answer(item) else None
        return ask_choice(item, default, " (the annotator gave no usable answer)")

    return ask


@click.command("review")
@click.argument("run_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--reviewer", default=None,
              help="Who decides (recorded with each decision); default: the login name.")
@click.option("--threshold", type=click.FloatRange(0.0, 1.0), default=None,
              help="New confidence threshold for the run (saved in graph_run.json); a "
                   "higher one sends more judgements to review.")
def review(run_dir: Path, reviewer: str | None, threshold: float | None) -> None:
    """Review the flagged judgements of the `bop graph` run RUN_DIR and rebuild its graph."""
    from bop_core.cli.graph_cmd import (
        ANNOTATIONS_FILE,
        REVIEW_FILE,
        SETTINGS_FILE,
        _build,
        _load_settings,
        _prepare,
        _summary,
    )
    from bop_core.graph.io import atomic_write_text, write_snapshot_images
    from bop_core.graph.review import AnnotationLog, ReviewQueue, review_interactively

    settings = _load_settings(run_dir)
    review_path = run_dir / REVIEW_FILE
    if not review_path.is_file():
        raise InputFormatError(f"no {REVIEW_FILE}: the run was never built; run `bop graph "
                               f"--apply-review {run_dir}` first", run_dir)
    queue = ReviewQueue.load(review_path)
    log_path = run_dir / ANNOTATIONS_FILE
    log = AnnotationLog.load(log_path) if log_path.exists() else AnnotationLog(
        annotator=settings.annotator)
    demos, annotator = _prepare(settings)
    if threshold is not None and threshold != settings.threshold:
        settings = settings.model_copy(update={"threshold": threshold})
        atomic_write_text(run_dir / SETTINGS_FILE, settings.model_dump_json(indent=2) + "\n")
        click.echo(f"confidence threshold of {run_dir} set to {threshold:g}")
    demos_by_id = {demo.id: demo for demo in demos}
    who = reviewer or reviewer_name()
    write_snapshot_images(demos, run_dir)
    outcome = _build(settings, run_dir, demos, annotator, log, queue)
    ask = make_prompt(run_dir, demos_by_id)
    total = 0
    while outcome.queue.pending():
        asked = len(outcome.queue.pending())
        click.echo(f"{asked} item(s) to review in {review_path}")
        try:
            decided = review_interactively(outcome.queue, review_path, ask, decided_by=who)
        except click.exceptions.Abort:
            click.echo(f"\ninterrupted: every decision so far is saved in {review_path}; run "
                       f"`bop review {run_dir}` again to continue (decisions are applied "
                       "first)", err=True)
            raise
        total += decided
        if decided == 0:
            break
        outcome = _build(settings, run_dir, demos, annotator, log, outcome.queue)
        if decided < asked:
            break  # the reviewer skipped or stopped: report instead of asking again
    click.echo(f"decided {total} item(s) as {who!r}; graph rebuilt from the decisions")
    _summary(run_dir, outcome)
