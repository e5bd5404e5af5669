"""``bop annotate``: label demonstrations with an annotator; ``--evaluate`` prints Table 1.

Demonstrations come from a directory (``bop_core.data.demonstration`` format) or from a
built-in scenario (``--scenario forklift-symbolic --per-skill N``, seeded by ``--seed``).

- Without ``--evaluate``: one line per demonstration with the annotator's skill label,
  its confidence and whether it falls below ``--threshold`` (would go to human review).
- With ``--evaluate`` (demonstrations with simulator ground truth): builds the graph as
  ``bop graph`` does and prints the paper's Table 1 - node-matching and edge-labelling
  accuracy, fraction flagged, node/edge counts before and after bisimulation - and
  whether the ASP solver still learns a verified domain from the annotated graph
  (``--time-limit`` seconds; ``--no-asp`` skips it). ``--review-oracle`` answers every
  flagged item from the ground truth and reports the same measures after review.
  ``--json PATH`` also writes the numbers as JSON (atomically).

``--node-error`` / ``--edge-error`` / ``--seed`` configure the reference annotator's
error model; ``--paper-error-rates`` sets the rates measured for Gemini 3 Flash in the
paper (85 % node matching, 98 % edge labelling). Other annotators take
``--annotator-option KEY=VALUE`` (VALUE parsed as JSON when it parses, else a string).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

SCENARIOS = ("forklift-symbolic",)
#: Option names never printed or written (credentials passed with --annotator-option).
_SECRET_WORDS = ("key", "secret", "token", "password")


def shown_options(options: dict[str, Any]) -> dict[str, Any]:
    """``options`` without credentials, for the printed table and the JSON file."""
    return {k: v for k, v in options.items()
            if not any(word in k.lower() for word in _SECRET_WORDS)}


def parse_options(pairs: tuple[str, ...]) -> dict[str, Any]:
    """``("k=v", ...)`` as a dict; JSON values where they parse (``max_requests=50``)."""
    options: dict[str, Any] = {}
    for pair in pairs:
        key, equals, value = pair.partition("=")
        if not equals or not key.strip():
            raise click.UsageError(f"--annotator-option {pair!r}: write KEY=VALUE")
        try:
            options[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            options[key.strip()] = value
    return options


def _demonstrations(demos_dir: Path | None, scenario: str | None, per_skill: int, seed: int):
    if (demos_dir is None) == (scenario is None):
        raise click.UsageError("give a DEMOS_DIR or --scenario (not both)")
    if scenario is not None:
        from bop_core.scenarios import forklift_symbolic

        return forklift_symbolic.generate_demonstrations(per_skill, seed=seed), \
            forklift_symbolic.vocabulary()
    from bop_core.data.demonstration import load_demonstrations

    return load_demonstrations(demos_dir), None


def _vocabulary(path: Path | None, scenario_vocabulary, demos, evaluate: bool):
    from bop_core.data.annotation import SkillVocabulary

    if path is not None:
        from bop_core.cli.graph_cmd import load_vocabulary

        return load_vocabulary(path)
    if scenario_vocabulary is not None:
        return scenario_vocabulary
    if evaluate:
        skills = sorted({str(d.ground_truth["skill"]) for d in demos if "skill" in d.ground_truth})
        if skills:
            return SkillVocabulary(skills=skills)
    raise click.UsageError('give --vocabulary V.json ({"skills": [...], "hints": "..."})')


def _label_demonstrations(demos, backend, vocabulary, threshold: float) -> None:
    width = max(len(d.id) for d in demos)
    flagged = 0
    for demo in demos:
        label = backend.classify_skill(demo.clip(), vocabulary)
        low = label.confidence < threshold or label.name not in vocabulary.skills
        flagged += low
        click.echo(f"{demo.id.ljust(width)}  {label.name:<20} {label.confidence:.2f}"
                   + ("  -> review" if low else ""))
    click.echo(f"{flagged}/{len(demos)} demonstration(s) below the threshold {threshold:g}")


@click.command("annotate")
@click.argument("demos_dir", required=False, type=click.Path(path_type=Path, file_okay=False))
@click.option("--scenario", type=click.Choice(SCENARIOS), default=None,
              help="Generate demonstrations with ground truth instead of reading DEMOS_DIR.")
@click.option("--per-skill", type=click.IntRange(1), default=5, show_default=True,
              help="Scenario only: demonstrations per skill (the paper used 5).")
@click.option("--vocabulary", "vocabulary_path", type=click.Path(path_type=Path),
              help="Vocabulary JSON (default: the scenario's, or the ground-truth skills).")
@click.option("--annotator", default="reference", show_default=True,
              help="Annotator backend name (see `bop plugins --kind annotator`).")
@click.option("--annotator-option", "raw_options", multiple=True, metavar="KEY=VALUE",
              help="Keyword argument for the annotator backend (repeatable).")
@click.option("--node-error", type=click.FloatRange(0.0, 1.0), default=None,
              help="Reference annotator: fraction of flipped state judgements.")
@click.option("--edge-error", type=click.FloatRange(0.0, 1.0), default=None,
              help="Reference annotator: fraction of wrong skill labels.")
@click.option("--paper-error-rates", is_flag=True,
              help="Reference annotator: the paper's Table 1 rates (node 0.15, edge 0.02).")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the reference annotator's error model and of the scenario.")
@click.option("--threshold", type=click.FloatRange(0.0, 1.0), default=0.6, show_default=True,
              help="Judgements with lower confidence are flagged for human review.")
@click.option("--evaluate", is_flag=True, help="Measure against the ground truth (Table 1).")
@click.option("--review-oracle", is_flag=True,
              help="With --evaluate: answer flagged items from the ground truth and report "
                   "the reviewed graph too.")
@click.option("--asp/--no-asp", "learn_domain", default=True, show_default=True,
              help="With --evaluate: run the ASP solver on the annotated graph.")
@click.option("--time-limit", type=click.FloatRange(min=1.0), default=60.0, show_default=True,
              help="Seconds for each ASP solve.")
@click.option("--json", "json_path", type=click.Path(path_type=Path, dir_okay=False),
              default=None, help="With --evaluate: also write the numbers to this JSON file.")
def annotate(demos_dir: Path | None, scenario: str | None, per_skill: int,
             vocabulary_path: Path | None, annotator: str, raw_options: tuple[str, ...],
             node_error: float | None, edge_error: float | None, paper_error_rates: bool,
             seed: int, threshold: float, evaluate: bool, review_oracle: bool,
             learn_domain: bool, time_limit: float, json_path: Path | None) -> None:
    """Label the demonstrations in DEMOS_DIR (or a --scenario); --evaluate prints Table 1."""
    from bop_core.plugins import load_backend

    if review_oracle and not evaluate:
        raise click.UsageError("--review-oracle needs --evaluate")
    if json_path is not None and not evaluate:
        raise click.UsageError("--json needs --evaluate")
    options = parse_options(raw_options)
    error_flags = node_error is not None or edge_error is not None or paper_error_rates
    if annotator == "reference":
        if paper_error_rates and (node_error is not None or edge_error is not None):
            raise click.UsageError("--paper-error-rates sets both rates; drop --node-error/"
                                   "--edge-error")
        options.setdefault("node_error", 0.15 if paper_error_rates else (node_error or 0.0))
        options.setdefault("edge_error", 0.02 if paper_error_rates else (edge_error or 0.0))
        options.setdefault("seed", seed)
    elif error_flags:
        raise click.UsageError("--node-error/--edge-error/--paper-error-rates only apply to "
                               "--annotator reference")
    demos, scenario_vocabulary = _demonstrations(demos_dir, scenario, per_skill, seed)
    vocabulary = _vocabulary(vocabulary_path, scenario_vocabulary, demos, evaluate)
    backend = load_backend("annotator", annotator, **options)
    if not evaluate:
        _label_demonstrations(demos, backend, vocabulary, threshold)
        return
    from bop_core.annotation_eval import evaluate_annotation, format_table

    def say(message: str) -> None:
        click.echo(f"  {message}", err=True)

    evaluation = evaluate_annotation(demos, backend, vocabulary, threshold=threshold,
                                     review_oracle=review_oracle, learn_domain=learn_domain,
                                     asp_time_limit_s=time_limit,
                                     annotator_options=shown_options(options), progress=say)
    click.echo(format_table(evaluation))
    if json_path is not None:
        from bop_core.graph.io import atomic_write_text

        payload = evaluation.model_dump(mode="json")
        payload["node_accuracy"] = evaluation.node_accuracy
        payload["edge_accuracy"] = evaluation.edge_accuracy
        atomic_write_text(json_path, json.dumps(payload, indent=2) + "\n")
        click.echo(f"numbers: {json_path}")
