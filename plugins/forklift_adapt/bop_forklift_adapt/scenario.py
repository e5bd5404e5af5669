"""``bop demo forklift``: the whole method on the simulated ADAPT forklift, with a report.

Learning (:func:`~bop_forklift_adapt.pipeline.learn`): record -> segment -> augment ->
annotate -> graph -> bisimulation -> ASP domain -> oracle -> train. Evaluation
(:mod:`~bop_forklift_adapt.experiments`): the learned load -> navigate -> unload cycle
from randomized reset poses next to the classical baseline on the same poses, and the
long-horizon two-pallet, two-zone task. ``RUN/report.html`` shows the graph before and
after bisimulation, the PDDL domain, the plans, the success table and plot, the reset-pose
arrow plot (paper Fig. 7: blue strong success, red failure) and the timings;
``RUN/summary.json`` has the same figures.

Default size: 10 demonstrations per skill, 20 cycle trials, 3 long-horizon trials (about
20 minutes on 2 CPU cores); ``--quick``: 3 per skill, 1 trial, the long horizon planned only.
"""

from __future__ import annotations

import base64
import html
import json
import time
from pathlib import Path
from typing import Any

from bop_core.errors import AbstractionError, BopError
from bop_core.scenarios.base import ScenarioOptions, ScenarioResult


def _img(path: Path, width: str = "48%") -> str:
    if not path.is_file():
        return f"<p><i>{html.escape(path.name)} was not produced</i></p>"
    data = base64.b64encode(path.read_bytes()).decode()
    return f'<img src="data:image/png;base64,{data}" style="max-width:{width}">'


def plot_success(rows: dict[str, tuple[float, float]], path: Path, title: str) -> Path:
    """Grouped bars of strong and soft success rate (%) per method; PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6, 3.5))
    names = list(rows)
    xs = range(len(names))
    axes.bar([x - 0.2 for x in xs], [100 * rows[n][0] for n in names], 0.4, label="strong")
    axes.bar([x + 0.2 for x in xs], [100 * rows[n][1] for n in names], 0.4, label="soft")
    axes.set_xticks(list(xs), names)
    axes.set_ylim(0, 105)
    axes.set_ylabel("success rate (%)")
    axes.set_title(title)
    axes.legend(loc="lower right")
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return path


def write_report(run_dir: Path, summary: dict[str, Any], domain_text: str,
                 report_md: str) -> Path:
    """``report.html`` (module docstring); images are embedded."""
    from bop_core.graph.io import atomic_write_text

    def table(rows: list[tuple[str, str]]) -> str:
        return "<table>" + "".join(f"<tr><td>{html.escape(a)}</td><td>{html.escape(b)}</td>"
                                   "</tr>" for a, b in rows) + "</table>"

    timings = table([(k, f"{v:.1f}") for k, v in summary.get("timings_s", {}).items()])
    rates = summary.get("success", {})
    success = table([(name, f"strong {100 * s:.0f} %, soft {100 * f:.0f} % "
                      f"({summary.get('trials', {}).get(name, '?')} trials)")
                     for name, (s, f) in rates.items()])
    plans = "".join(f"<h3>{html.escape(name)} ({len(steps)} operators)</h3><ol>"
                    + "".join(f"<li><code>{html.escape(s)}</code></li>" for s in steps)
                    + "</ol>" for name, steps in summary.get("plans", {}).items())
    failures = "".join(f"<li>{html.escape(f)}</li>" for f in summary.get("failures", []))
    notes = "".join(f"<li>{html.escape(n)}</li>" for n in summary.get("notes", []))
    segmentation = " ".join(_img(p, "32%") for p in sorted(run_dir.glob("segmentation_*.png")))
    status = "complete" if summary.get("ok") else "INCOMPLETE: " + summary.get("failure", "")
    body = f"""<!doctype html><html><head><meta charset="utf-8">
<title>Build on Priors: forklift run</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}}
pre{{background:#f4f4f4;padding:8px;overflow:auto}} td{{padding:2px 12px}}</style></head><body>
<h1>Build on Priors on the simulated ADAPT forklift</h1>
<p>Run status: <b>{html.escape(status)}</b></p>
<p>{summary.get('recorded', 0)} recorded demonstrations ({summary.get('demos_per_skill')} per
skill) and {summary.get('projected', 0)} projections. Graph: {summary.get('graph_nodes')} nodes,
{summary.get('graph_edges')} edges; after bisimulation {summary.get('bisim_nodes')} nodes,
{summary.get('bisim_edges')} edges. Learned domain: {summary.get('predicates')} predicates,
actions {html.escape(", ".join(f"{a}/{k}" for a, k in summary.get('actions', {}).items()))};
verified: <b>{"yes" if summary.get('verified') else "NO"}</b>.</p>
<h2>Success rates (load, navigate, unload from randomized reset poses)</h2>{success}
{_img(run_dir / "success.png")} {_img(run_dir / "reset_poses.png")}
<h2>Plans</h2>{plans or "<p>none</p>"}
<h2>State-transition graph (left) and its bisimulation (right)</h2>
{_img(run_dir / "graph.png")} {_img(run_dir / "graph_bisim.png")}
<h2>Segmentation (one demonstration per skill)</h2>{segmentation}
<h2>Learned PDDL domain</h2><pre>{html.escape(domain_text)}</pre>
<h2>Timings (s)</h2>{timings}
<h2>Failures</h2><ul>{failures or "<li>none</li>"}</ul>
<h2>Notes</h2><ul>{notes or "<li>none</li>"}</ul>
<h2>Abstraction report</h2><pre>{html.escape(report_md)}</pre>
</body></html>"""
    path = run_dir / "report.html"
    atomic_write_text(path, body)
    return path


class ForkliftScenario:
    """The ``forklift`` scenario of ``bop demo`` (module docstring)."""

    name = "forklift"
    description = ("Simulated ADAPT forklift: record, segment, augment, annotate, graph, "
                   "ASP, oracle, train, evaluate (paper 5.2)")

    def run(self, out_dir: Path, options: ScenarioOptions, progress) -> ScenarioResult:
        from bop_core.graph.io import atomic_write_text
        from bop_core.planning.pddl_io import write_domain
        from bop_forklift_adapt.evaluation import evaluate_skill, plot_reset_poses
        from bop_forklift_adapt.experiments import (
            classical_cycle,
            evaluate_cycle,
            run_long_horizon,
        )
        from bop_forklift_adapt.pipeline import ForkliftRunConfig, learn

        started = time.perf_counter()
        overrides: dict[str, Any] = {"annotator": options.annotator,
                                     "annotator_options": dict(options.annotator_options)}
        for key, value in (("demos_per_skill", options.demos_per_skill),
                           ("trials", options.trials),
                           ("asp_time_limit_s", options.time_limit_s)):
            if value is not None:
                overrides[key] = value
        config = (ForkliftRunConfig.quick(options.seed, **overrides) if options.quick
                  else ForkliftRunConfig(seed=options.seed, **overrides))
        atomic_write_text(out_dir / "config.json", config.model_dump_json(indent=2))
        summary: dict[str, Any] = {"demos_per_skill": config.demos_per_skill, "failures": [],
                                   "plans": {}, "success": {}, "trials": {}}
        failure = ""
        domain_text, report_md = "", ""
        try:
            learned = learn(config, out_dir, progress)
        except AbstractionError as exc:
            failure = f"ASP abstraction: {exc}"
            learned = None
        if learned is not None:
            summary.update(
                recorded=len(learned.recorded),
                projected=len(learned.demonstrations) - len(learned.recorded),
                graph_nodes=len(learned.graph.nodes), graph_edges=len(learned.graph.edges),
                bisim_nodes=len(learned.quotient.nodes),
                bisim_edges=len(learned.quotient.edges),
                predicates=len(learned.abstraction.domain.predicates),
                actions={a.name: len(a.parameters) for a in learned.abstraction.domain.actions},
                verified=learned.verified, notes=list(learned.notes))
            domain_text = write_domain(learned.abstraction.domain)
            report_md = learned.report_md
            timings = summary.setdefault("timings_s", {})
            timings.update(learned.timings_s)
            if not learned.verified:
                failure = "the learned domain did not pass the independent verifier"
            try:
                t0 = time.perf_counter()
                cycle, rows = evaluate_cycle(learned, config.trials, config.seed,
                                             step_limit=config.operator_step_limit,
                                             progress=progress)
                timings["evaluate learned cycle"] = round(time.perf_counter() - t0, 1)
                if rows and rows[0].plan:
                    summary["plans"]["cycle"] = rows[0].plan
                name = f"learned (n={config.demos_per_skill})"
                summary["success"][name] = (cycle.strong_rate, cycle.soft_rate)
                summary["trials"][name] = len(cycle.trials)
                summary["failures"] += [f"trial {t.index}: {t.failure}" for t in cycle.trials
                                        if not t.strong and t.failure]
                plot_reset_poses(cycle, out_dir / "reset_poses.png", learned.scene,
                                 "pallet_a", title=name)
                # the learned load and unload on their own: navigate by the navigation
                # module towards the demonstrated goal (not a learned policy)
                t0 = time.perf_counter()
                progress("learned load/unload with the navigation module as navigate")
                moduled, _ = evaluate_cycle(learned, config.trials, config.seed,
                                            step_limit=config.operator_step_limit,
                                            navigation="module")
                timings["evaluate load/unload (navigation module)"] = round(
                    time.perf_counter() - t0, 1)
                name = "learned load/unload, module navigate"
                summary["success"][name] = (moduled.strong_rate, moduled.soft_rate)
                summary["trials"][name] = len(moduled.trials)
                t0 = time.perf_counter()
                progress("classical baseline on the same reset poses")
                baseline = evaluate_skill(classical_cycle("zone_1"), config.trials,
                                          config.seed, "pallet_a", learned.scene)
                timings["evaluate classical baseline"] = round(time.perf_counter() - t0, 1)
                summary["success"]["classical baseline"] = (baseline.strong_rate,
                                                            baseline.soft_rate)
                summary["trials"]["classical baseline"] = len(baseline.trials)
                plot_success(summary["success"], out_dir / "success.png",
                             "load - navigate - unload")
                # the long horizon is always planned; executed long_horizon_trials times
                t0 = time.perf_counter()
                long = run_long_horizon(learned, config.long_horizon_trials, config.seed,
                                        step_limit=config.operator_step_limit,
                                        progress=progress)
                timings["long horizon"] = round(time.perf_counter() - t0, 1)
                summary["plans"]["long horizon (two pallets, two zones)"] = long.plan
                summary["long_horizon"] = {"operators": len(long.plan),
                                           "plan_s": round(long.plan_s, 3),
                                           "successes": sum(long.successes),
                                           "trials": len(long.successes)}
                summary["failures"] += [f"long horizon: {r}" for r in long.reasons if r]
            except BopError as exc:
                failure = failure or f"evaluation: {exc}"
        summary["timings_s"] = {**summary.get("timings_s", {}),
                                "total": round(time.perf_counter() - started, 1)}
        summary["ok"] = not failure
        summary["failure"] = failure
        atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=2, default=str))
        report = write_report(out_dir, summary, domain_text, report_md)
        return ScenarioResult(report=str(report), ok=not failure, failure=failure,
                              summary=summary)
