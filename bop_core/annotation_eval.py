"""The annotation accuracy harness: paper Table 1 (section 6.1.1) for any annotator.

Given demonstrations with simulator ground truth (``Snapshot.ground_truth['state']`` at
both boundaries, ``Demonstration.ground_truth['skill']``) and an annotator,
:func:`evaluate_annotation` builds the transition graph exactly as ``bop graph`` does
(:func:`bop_core.graph.construction.build_graph`) and measures:

- **node matching accuracy**: the fraction of the annotator's ``same_state`` answers
  (every pair construction asked about) that agree with the ground truth;
- **edge labelling accuracy**: the fraction of ``classify_skill`` answers that name the
  demonstrated skill;
- **fraction flagged**: the fraction of demonstrations held back for human review;
- the graph's node/edge counts before and after minimal bisimulation, and how it compares
  with the truth: nodes whose merged snapshots share one true state, true states split
  over several nodes, edges whose label is the demonstrated skill, and whether the graph
  equals the true graph of the demonstrations;
- the downstream effect: does the ASP abstraction solver still learn a domain from the
  annotated graph (its bisimulation quotient, or the graph itself when the quotient has
  self-loops, as the pipeline does; demonstrations show a partial graph) that the
  independent verifier accepts, within a time limit.

With ``review_oracle=True`` every flagged item is then decided from the ground truth (a
perfect human), the graph is rebuilt from the decisions until nothing is pending, and the
same graph and ASP measures are reported again - showing how much review recovers and
what a confident wrong answer (above the threshold, never flagged) still costs.
Accuracies are those of the annotator's answers in the first build.
"""

from __future__ import annotations

import inspect
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from typing import Any

from pydantic import BaseModel

from bop_core.data.annotation import SkillVocabulary
from bop_core.data.demonstration import Demonstration
from bop_core.errors import AbstractionError, DemonstrationError, InputFormatError
from bop_core.graph.bisimulation import minimal_bisimulation
from bop_core.graph.construction import (
    GraphAnnotator,
    apply_review_decisions,
    build_graph,
    jsonable,
)
from bop_core.graph.model import TransitionGraph
from bop_core.graph.review import SAME, AnnotationLog, ReviewItem, ReviewQueue

Progress = Callable[[str], None]
ORACLE_REVIEWER = "review-oracle (ground truth)"
_SAME_PREFIX, _CLASSIFY_PREFIX = "same_state ", "classify_skill "


class GroundTruth:
    """The true state of every boundary snapshot and the true skill of every demonstration.

    States are compared in their JSON form, so a tuple and the list it was saved as agree.
    Raises :class:`DemonstrationError` naming the demonstration and field when a
    demonstration lacks ground truth (only simulator recordings have it).
    """

    def __init__(self, demonstrations: Sequence[Demonstration]):
        self.states: dict[str, Any] = {}
        self.skills: dict[str, str] = {}
        for demo in demonstrations:
            if "skill" not in demo.ground_truth:
                raise DemonstrationError(
                    f"demonstration {demo.id!r} has no ground_truth['skill']; the accuracy "
                    "harness needs simulator recordings with ground truth",
                    demo.metadata.get("path"))
            self.skills[demo.id] = str(demo.ground_truth["skill"])
            for boundary in ("start", "end"):
                snapshot = getattr(demo, boundary)
                if "state" not in snapshot.ground_truth:
                    raise DemonstrationError(
                        f"demonstration {demo.id!r}: field '{boundary}.ground_truth' has no "
                        "'state'; the accuracy harness needs simulator recordings",
                        demo.metadata.get("path"))
                self.states[f"{demo.id}:{boundary}"] = jsonable(snapshot.ground_truth["state"])

    def state_key(self, ref: str) -> str:
        """A hashable form of the true state of snapshot ``ref``."""
        return repr(self.states[ref])

    def same(self, ref_a: str, ref_b: str) -> bool:
        return self.states[ref_a] == self.states[ref_b]

    def split_same_state_id(self, item_id: str) -> tuple[str, str] | None:
        """The two snapshot references of a ``same_state`` question id (None if unknown)."""
        if not item_id.startswith(_SAME_PREFIX):
            return None
        body = item_id[len(_SAME_PREFIX):]
        start = 0
        while (cut := body.find(" vs ", start)) >= 0:
            left, right = body[:cut], body[cut + 4:]
            if left in self.states and right in self.states:
                return left, right
            start = cut + 1
        return None

    def answer(self, item: ReviewItem) -> str:
        """What a perfect human answers to review ``item``."""
        if item.kind == "same_state":
            if item.snapshot not in self.states or item.other_snapshot not in self.states:
                raise InputFormatError(f"review item {item.id!r} names snapshots that are not "
                                       "among the evaluated demonstrations")
            return SAME if self.same(item.snapshot, item.other_snapshot) else "different"
        if item.demonstration not in self.skills:
            raise InputFormatError(f"review item {item.id!r} names demonstration "
                                   f"{item.demonstration!r}, which is not evaluated")
        return self.skills[item.demonstration]


class AspOutcome(BaseModel):
    """Whether the ASP solver learned a verified domain from a graph.

    ``learned_from`` says which graph it was given; ``seconds`` the wall-clock time of the
    solve; ``predicates`` / ``actions`` (name -> parameter count) describe the domain.
    """

    attempted: bool
    verified: bool
    learned_from: str = ""
    predicates: int | None = None
    actions: dict[str, int] = {}
    seconds: float = 0.0
    reason: str = ""


class GraphReport(BaseModel):
    """One annotated graph measured against the ground truth (module docstring)."""

    nodes: int
    edges: int
    bisim_nodes: int
    bisim_edges: int
    demonstrations_added: int
    held_for_review: int
    no_state_change: int
    pending_items: int
    flagged_demonstrations: int
    flagged_fraction: float
    pure_nodes: int
    split_states: int
    true_states: int
    correct_edges: int
    matches_truth: bool
    asp: AspOutcome


class AnnotationEvaluation(BaseModel):
    """Table 1 for one annotator, before and (optionally) after oracle review."""

    annotator: str
    annotator_options: dict[str, Any] = {}
    threshold: float
    demonstrations: int
    node_queries: int
    node_correct: int
    edge_queries: int
    edge_correct: int
    annotated: GraphReport
    reviewed: GraphReport | None = None
    human_decisions: int = 0
    review_rounds: int = 0

    @property
    def node_accuracy(self) -> float | None:
        return self.node_correct / self.node_queries if self.node_queries else None

    @property
    def edge_accuracy(self) -> float | None:
        return self.edge_correct / self.edge_queries if self.edge_queries else None


def answer_accuracy(log: AnnotationLog, truth: GroundTruth) -> tuple[int, int, int, int]:
    """``(node_queries, node_correct, edge_queries, edge_correct)`` of the answers in ``log``.

    Raises :class:`InputFormatError` for a question about a snapshot or demonstration the
    ground truth does not know (the log belongs to other demonstrations).
    """
    node_queries = node_correct = edge_queries = edge_correct = 0
    for item_id, record in log.records.items():
        if record.kind == "same_state":
            refs = truth.split_same_state_id(item_id)
            if refs is None:
                raise InputFormatError(f"annotation log question {item_id!r} names snapshots "
                                       "that are not among the evaluated demonstrations")
            node_queries += 1
            node_correct += (record.answer == SAME) == truth.same(*refs)
        else:
            demo_id = item_id[len(_CLASSIFY_PREFIX):]
            if demo_id not in truth.skills:
                raise InputFormatError(f"annotation log question {item_id!r} names an unknown "
                                       "demonstration")
            edge_queries += 1
            edge_correct += record.answer == truth.skills[demo_id]
    return node_queries, node_correct, edge_queries, edge_correct


def _supports_keyword(function: Callable[..., Any], name: str) -> bool:
    try:
        return name in inspect.signature(function).parameters
    except (TypeError, ValueError):
        return False


def learn_verified_domain(graph: TransitionGraph, solver: Any, time_limit_s: float,
                          progress: Progress | None = None) -> AspOutcome:
    """Run ``solver`` (an :class:`~bop_core.protocols.AbstractionSolver`) on ``graph``'s
    bisimulation quotient (or ``graph`` when the quotient has self-loops) and check the
    result with the independent verifier. Never raises for a failed search: the outcome
    says why."""
    from bop_core.abstraction.verify import verify_abstraction

    if not graph.edges:
        return AspOutcome(attempted=False, verified=False,
                          reason="the graph has no edges (every demonstration was held back)")
    quotient, _ = minimal_bisimulation(graph, name=f"{graph.name}_bisim")
    loops = any(edge.source == edge.target for edge in quotient.edges)
    target = graph if loops else quotient
    learned_from = ("the annotated graph (its quotient has self-loops)" if loops
                    else "the bisimulation quotient")
    extra = {"assume_complete": False} if _supports_keyword(solver.solve, "assume_complete") \
        else {}
    started = time.perf_counter()
    try:
        result = solver.solve([target], None, time_limit_s, progress, **extra)
    except AbstractionError as exc:
        return AspOutcome(attempted=True, verified=False, learned_from=learned_from,
                          seconds=round(time.perf_counter() - started, 3),
                          reason=f"no model: {str(exc).splitlines()[0][:300]}")
    seconds = round(time.perf_counter() - started, 3)
    objects = result.stats.get("graph_objects", {}).get(target.name, result.objects)
    partial = not result.stats.get("complete", True)
    verdict = verify_abstraction(target, result.domain, objects,
                                 result.node_states[target.name], partial=partial)
    return AspOutcome(attempted=True, verified=verdict.ok, learned_from=learned_from,
                      predicates=len(result.domain.predicates),
                      actions={a.name: len(a.parameters) for a in result.domain.actions},
                      seconds=seconds, reason=verdict.reason)


def graph_report(graph: TransitionGraph, queue: ReviewQueue, results: Sequence[Any],
                 demonstrations: Sequence[Demonstration], truth: GroundTruth, solver: Any,
                 time_limit_s: float, progress: Progress | None = None) -> GraphReport:
    """Measure ``graph`` (built from ``demonstrations``, with ``results`` the builder's
    per-demonstration :class:`~bop_core.graph.construction.AddResult`) against ``truth``.
    ``solver`` None skips the ASP step."""
    quotient, _ = minimal_bisimulation(graph)
    pending = queue.pending()
    held = {item.demonstration for item in pending}
    nodes_of_state: dict[str, set[int]] = defaultdict(set)
    pure = 0
    node_state: dict[int, str | None] = {}
    for node_id, node in graph.nodes.items():
        keys = {truth.state_key(ref) for ref in node.snapshots}
        for key in keys:
            nodes_of_state[key].add(node_id)
        pure += len(keys) == 1
        node_state[node_id] = next(iter(keys)) if len(keys) == 1 else None
    correct_edges = sum(all(truth.skills[d] == edge.label for d in edge.demonstrations)
                        for edge in graph.edges)
    shown = {(node_state[e.source], e.label, node_state[e.target]) for e in graph.edges}
    expected = {(truth.state_key(f"{d.id}:start"), truth.skills[d.id],
                 truth.state_key(f"{d.id}:end")) for d in demonstrations}
    true_states = {truth.state_key(ref) for ref in truth.states}
    split = sum(len(nodes) > 1 for nodes in nodes_of_state.values())
    matches = (pure == len(graph.nodes) and split == 0 and shown == expected
               and len(nodes_of_state) == len(true_states))
    counts = defaultdict(int)
    for result in results:
        counts[result.status] += 1
    asp = (learn_verified_domain(graph, solver, time_limit_s, progress) if solver is not None
           else AspOutcome(attempted=False, verified=False, reason="skipped (--no-asp)"))
    return GraphReport(
        nodes=len(graph.nodes), edges=len(graph.edges), bisim_nodes=len(quotient.nodes),
        bisim_edges=len(quotient.edges), demonstrations_added=counts["added"],
        held_for_review=counts["held_for_review"], no_state_change=counts["no_state_change"],
        pending_items=len(pending), flagged_demonstrations=len(held),
        flagged_fraction=len(held) / len(demonstrations) if demonstrations else 0.0,
        pure_nodes=pure, split_states=split, true_states=len(true_states),
        correct_edges=correct_edges, matches_truth=matches, asp=asp)


def evaluate_annotation(demonstrations: Sequence[Demonstration], annotator: GraphAnnotator,
                        vocabulary: SkillVocabulary, *, threshold: float = 0.6,
                        review_oracle: bool = False, learn_domain: bool = True,
                        asp_time_limit_s: float = 60.0, solver: Any = None,
                        max_review_rounds: int = 50,
                        annotator_options: dict[str, Any] | None = None,
                        progress: Progress | None = None) -> AnnotationEvaluation:
    """Table 1 for ``annotator`` on ``demonstrations`` (module docstring).

    ``solver`` defaults to :class:`~bop_core.abstraction.solver.ASPAbstractionSolver`;
    ``asp_time_limit_s`` bounds each solve (seconds); ``learn_domain=False`` skips the
    ASP step (annotation measures only). Raises :class:`DemonstrationError`
    when ground truth is missing, and the annotator's own errors
    (:class:`~bop_core.errors.AnnotationError`).
    """
    say = progress or (lambda _message: None)
    demos = list(demonstrations)
    if not demos:
        raise DemonstrationError("no demonstrations to evaluate")
    truth = GroundTruth(demos)
    if solver is None and learn_domain:
        from bop_core.abstraction.solver import ASPAbstractionSolver

        solver = ASPAbstractionSolver()
    name = getattr(annotator, "name", type(annotator).__name__)
    say(f"annotating {len(demos)} demonstrations with {name}")
    log = AnnotationLog(annotator=name)
    results: list[Any] = []
    graph, queue = build_graph(demos, annotator, vocabulary, threshold, annotation_log=log,
                               on_result=results.append)
    node_queries, node_correct, edge_queries, edge_correct = answer_accuracy(log, truth)
    if learn_domain:
        say(f"learning a domain from the annotated graph ({len(graph.nodes)} nodes)")
    else:
        solver = None
    annotated = graph_report(graph, queue, results, demos, truth, solver, asp_time_limit_s,
                             progress)
    evaluation = AnnotationEvaluation(
        annotator=name, annotator_options=dict(annotator_options or {}), threshold=threshold,
        demonstrations=len(demos), node_queries=node_queries, node_correct=node_correct,
        edge_queries=edge_queries, edge_correct=edge_correct, annotated=annotated)
    if not review_oracle:
        return evaluation
    decisions = rounds = 0
    while queue.pending():
        if rounds == max_review_rounds:
            raise InputFormatError(f"review did not settle after {max_review_rounds} rounds; "
                                   "raise max_review_rounds")
        for item in queue.pending():
            item.decide(truth.answer(item), decided_by=ORACLE_REVIEWER)
            decisions += 1
        rounds += 1
        results = []
        graph, queue = apply_review_decisions(demos, annotator, vocabulary, queue, threshold,
                                              annotation_log=log, on_result=results.append)
    say(f"review oracle: {decisions} decisions in {rounds} round(s)")
    if rounds == 0:
        reviewed = annotated
    else:
        reviewed = graph_report(graph, queue, results, demos, truth, solver, asp_time_limit_s,
                                progress)
    return evaluation.model_copy(update={"reviewed": reviewed, "human_decisions": decisions,
                                         "review_rounds": rounds})


def _percent(part: int, whole: int) -> str:
    return f"{100.0 * part / whole:.1f} % ({part}/{whole})" if whole else "n/a (0 asked)"


def _asp_cell(asp: AspOutcome) -> str:
    if not asp.attempted:
        return "not run: " + asp.reason
    if asp.verified:
        return f"yes ({asp.predicates} predicates, {asp.seconds:.1f} s)"
    return f"no ({asp.seconds:.1f} s)"


def table_rows(evaluation: AnnotationEvaluation) -> list[tuple[str, str, str]]:
    """The rows of the printed table: (measure, annotator, after review)."""
    a, r = evaluation.annotated, evaluation.reviewed

    def both(cell: Callable[[GraphReport], str]) -> tuple[str, str]:
        return cell(a), cell(r) if r is not None else ""

    demos = evaluation.demonstrations
    rows = [
        ("Node matching (state equivalence, boolean)",
         _percent(evaluation.node_correct, evaluation.node_queries), ""),
        ("Edge annotation (skill label, one word)",
         _percent(evaluation.edge_correct, evaluation.edge_queries), ""),
        ("Fraction flagged (demonstrations held)",
         *both(lambda g: _percent(g.flagged_demonstrations, demos))),
        ("Graph nodes / edges", *both(lambda g: f"{g.nodes} / {g.edges}")),
        ("After bisimulation nodes / edges", *both(lambda g: f"{g.bisim_nodes} / "
                                                             f"{g.bisim_edges}")),
        ("Demonstrations in the graph", *both(lambda g: f"{g.demonstrations_added}/{demos}")),
        ("Nodes with one true state", *both(lambda g: f"{g.pure_nodes}/{g.nodes}")),
        ("True states split over nodes", *both(lambda g: f"{g.split_states}/{g.true_states}")),
        ("Edges with the demonstrated skill", *both(lambda g: f"{g.correct_edges}/{g.edges}")),
        ("Graph equals the true graph", *both(lambda g: "yes" if g.matches_truth else "no")),
        ("ASP: verified domain", *both(lambda g: _asp_cell(g.asp))),
    ]
    if r is not None:
        rows.append(("Human decisions (review oracle)", "-",
                     f"{evaluation.human_decisions} in {evaluation.review_rounds} round(s)"))
    return rows


def format_table(evaluation: AnnotationEvaluation) -> str:
    """Table 1 (and its downstream effect) as aligned plain text."""
    options = ", ".join(f"{k}={v}" for k, v in evaluation.annotator_options.items())
    title = (f"Annotation accuracy: {evaluation.annotator}"
             + (f" ({options})" if options else "")
             + f", threshold {evaluation.threshold:g}, {evaluation.demonstrations} "
               "demonstrations")
    rows = table_rows(evaluation)
    header = ("", "annotator", "after review" if evaluation.reviewed is not None else "")
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(3)]
    lines = [title, ""]
    for row in [header, *rows]:
        lines.append("  ".join(cell.ljust(widths[i]) for i, cell in enumerate(row)).rstrip())
    for label, report in (("annotator", evaluation.annotated),
                          ("after review", evaluation.reviewed)):
        if report is not None and report.asp.attempted and not report.asp.verified:
            lines.append(f"ASP ({label}): {report.asp.reason}")
    return "\n".join(lines)
