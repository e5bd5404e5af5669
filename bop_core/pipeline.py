"""The training pipeline's symbolic half: demonstrations -> graph -> bisimulation -> ASP ->
PDDL -> plan, with every artifact written to a run directory and an HTML report.

Stages (paper Fig. 2, lane B): annotate each demonstration into the graph (Annotator,
human-review queue below the confidence threshold), compute the minimal bisimulation,
learn the domain with the AbstractionSolver, verify it independently, and plan a task
between two snapshots. The skill-learning lane (oracle, diffusion, termination) builds
on the artifacts written here.
"""

from __future__ import annotations

import base64
import html
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from pydantic import BaseModel

from bop_core.data.annotation import SkillVocabulary
from bop_core.data.demonstration import Demonstration

Progress = Callable[[str], None]


class SymbolicRun(BaseModel):
    """What the symbolic pipeline produced (paths are inside ``run_dir``)."""

    run_dir: str
    graph_nodes: int
    graph_edges: int
    bisim_nodes: int
    bisim_edges: int
    flagged: int
    asp_input: str
    predicates: int
    actions: dict[str, int]
    verified: bool
    timings_s: dict[str, float]
    plans: dict[str, list[str]] = {}


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    return f'<img src="data:image/png;base64,{data}" style="max-width:48%">'


def write_html_report(run_dir: Path, summary: SymbolicRun, domain_text: str,
                      report_md: str) -> Path:
    """``report.html``: graphs before/after bisimulation, the PDDL, plans, timings."""
    from bop_core.graph.io import atomic_write_text

    rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{v:.2f}</td></tr>"
                   for k, v in summary.timings_s.items())
    plans = "".join(f"<h3>{html.escape(name)} ({len(steps)} operators)</h3><ol>"
                    + "".join(f"<li><code>{html.escape(s)}</code></li>" for s in steps)
                    + "</ol>" for name, steps in summary.plans.items())
    body = f"""<!doctype html><html><head><meta charset="utf-8">
<title>Build on Priors run</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}}
pre{{background:#f4f4f4;padding:8px;overflow:auto}} td{{padding:2px 12px}}</style></head><body>
<h1>Build on Priors: symbolic pipeline</h1>
<p>Graph: {summary.graph_nodes} nodes, {summary.graph_edges} edges
({summary.flagged} judgements flagged for review). After bisimulation:
{summary.bisim_nodes} nodes, {summary.bisim_edges} edges. ASP input: {summary.asp_input}.
Learned domain: {summary.predicates} predicates, actions
{html.escape(", ".join(f"{a}/{k}" for a, k in summary.actions.items()))};
independently verified: <b>{"yes" if summary.verified else "NO"}</b>.</p>
<h2>State-transition graph (left) and its bisimulation (right)</h2>
{_img(run_dir / "graph.png")} {_img(run_dir / "graph_bisim.png")}
<h2>Learned PDDL domain</h2><pre>{html.escape(domain_text)}</pre>
<h2>Plans</h2>{plans or "<p>none</p>"}
<h2>Timings (s)</h2><table>{rows}</table>
<h2>Abstraction report</h2><pre>{html.escape(report_md)}</pre>
</body></html>"""
    path = run_dir / "report.html"
    atomic_write_text(path, body)
    return path


def run_symbolic_pipeline(demos: Sequence[Demonstration], vocabulary: SkillVocabulary,
                          annotator, run_dir: Path, *, threshold: float = 0.6,
                          solver=None, time_limit_s: float = 120.0,
                          tasks: Sequence[tuple[str, object, int, int]] = (),
                          progress: Progress | None = None) -> SymbolicRun:
    """Run the symbolic lane on ``demos`` and write every artifact into ``run_dir``.

    ``tasks``: ``(name, graph, start, goal)`` planning tasks to solve with the learned
    domain; ``graph`` is None for the learned graph itself or a larger graph of the same
    domain (its valuations are found with the learned model fixed); ``start`` and ``goal``
    are node ids, or callables that pick a node of the learned graph (the user choosing
    snapshots), e.g. by the ground truth stored with a node.
    """
    from bop_core.abstraction.artifacts import write_abstraction
    from bop_core.abstraction.solver import ASPAbstractionSolver
    from bop_core.graph.bisimulation import minimal_bisimulation
    from bop_core.graph.construction import build_graph
    from bop_core.graph.io import atomic_write_text, write_graph, write_snapshot_images
    from bop_core.graph.render import render_png, to_dot
    from bop_core.planning.fast_downward import FastDownwardPlanner
    from bop_core.planning.pddl_io import save_problem, write_domain
    from bop_core.planning.problems import problem_from_nodes

    say = progress or (lambda _m: None)
    run_dir.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    say(f"annotating {len(demos)} demonstrations with {getattr(annotator, 'name', annotator)}")
    write_snapshot_images(demos, run_dir)
    graph, review = build_graph(demos, annotator, vocabulary, threshold, name="demonstrations")
    review.save(run_dir / "review.json")
    write_graph(graph, run_dir / "graph.json")
    atomic_write_text(run_dir / "graph.dot", to_dot(graph))
    render_png(graph, run_dir / "graph.png")
    timings["annotate + graph"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    quotient, _blocks = minimal_bisimulation(graph, name="bisimulation")
    write_graph(quotient, run_dir / "graph_bisim.json")
    atomic_write_text(run_dir / "graph_bisim.dot", to_dot(quotient))
    render_png(quotient, run_dir / "graph_bisim.png")
    timings["bisimulation"] = time.perf_counter() - t0
    # A quotient with self-loops merged distinct states that only differ in what the labels
    # cannot see; no STRIPS action reproduces a self-loop, so learn from the graph itself.
    loops = any(e.source == e.target for e in quotient.edges)
    asp_graph = graph if loops else quotient
    asp_input = ("the annotated graph (its bisimulation quotient has self-loops)" if loops
                 else "the bisimulation quotient")

    t0 = time.perf_counter()
    say(f"learning the domain from {asp_input}")
    solver = solver or ASPAbstractionSolver()
    result = solver.solve([asp_graph], None, time_limit_s, progress)
    timings["ASP abstraction"] = time.perf_counter() - t0
    objects = result.stats["graph_objects"][asp_graph.name]
    states = result.node_states[asp_graph.name]
    written = write_abstraction(result, [asp_graph], run_dir)
    report_md = written.report_md

    plans: dict[str, list[str]] = {}
    planner = FastDownwardPlanner()
    labels = sorted({e.label for e in asp_graph.edges})
    for name, task_graph, start, goal in tasks:
        t0 = time.perf_counter()
        task_objects, task_states = objects, states
        if task_graph is not None:
            found = solver.find_valuation(result.domain, labels, task_graph)
            if found is None:
                say(f"{name}: the learned domain does not explain the task's state space")
                continue
            task_states, task_objects = found
        if callable(start):
            start = start(asp_graph)
        if callable(goal):
            goal = goal(asp_graph)
        problem = problem_from_nodes(result.domain, task_objects, task_states, start, goal,
                                     name=name)
        plan = planner.plan(result.domain, problem)
        save_problem(problem, run_dir / f"problem_{name}.pddl", result.domain)
        atomic_write_text(run_dir / f"plan_{name}.txt", plan.to_text())
        plans[name] = [str(s) for s in plan.steps]
        timings[f"plan {name}"] = time.perf_counter() - t0
        say(f"{name}: {len(plan.steps)} operators")

    summary = SymbolicRun(
        run_dir=str(run_dir), graph_nodes=len(graph.nodes), graph_edges=len(graph.edges),
        bisim_nodes=len(quotient.nodes), bisim_edges=len(quotient.edges),
        flagged=len(review.pending()), asp_input=asp_input,
        predicates=len(result.domain.predicates),
        actions={a.name: len(a.parameters) for a in result.domain.actions},
        verified=written.verified, timings_s={k: round(v, 3) for k, v in timings.items()},
        plans=plans)
    atomic_write_text(run_dir / "summary.json", summary.model_dump_json(indent=2))
    write_html_report(run_dir, summary, write_domain(result.domain), report_md)
    return summary
