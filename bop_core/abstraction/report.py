"""A learned model in plain words, for ``report.md`` and the HTML report."""

from __future__ import annotations

from bop_core.abstraction.types import Abstraction
from bop_core.planning.model import Action, Domain


def _atoms(atoms) -> str:
    return ", ".join(str(a) for a in atoms) or "nothing"


def describe_action(action: Action) -> str:
    """One paragraph: what the action needs and what it changes."""
    params = ", ".join(action.parameters)
    lines = [f"- **{action.name}({params})**"]
    lines.append(f"  - requires: {_atoms(action.preconditions)}")
    if action.inequalities:
        lines.append("  - with " + ", ".join(f"{a} != {b}" for a, b in action.inequalities))
    lines.append(f"  - makes true: {_atoms(action.add_effects)}")
    lines.append(f"  - makes false: {_atoms(action.del_effects)}")
    return "\n".join(lines)


def describe_domain(domain: Domain, static: list[str] | None = None) -> str:
    static = set(static or [])
    preds = ", ".join(f"{p.name}/{p.arity}" + (" (static)" if p.name in static else "")
                      for p in domain.predicates)
    return "\n".join([f"Predicates: {preds}", "", "Actions:",
                      *[describe_action(a) for a in domain.actions]])


def abstraction_report(abstraction: Abstraction, graph_names: list[str],
                       verification: dict[str, str]) -> str:
    """Markdown report: bounds tried, timings, the model in plain words, verification."""
    st = abstraction.stats
    lines = ["# Abstraction report", ""]
    treated = ("complete state spaces" if st.get("complete")
               else "partial (unobserved transitions allowed)")
    lines += [f"Learned from: {', '.join(st.get('learned_on', graph_names))}",
              f"Verified on: {', '.join(st.get('verified_on', graph_names))}",
              f"Graphs treated as {treated}", ""]
    lines += ["## Timings", "",
              f"- first model: {st.get('first_model_s', 0):.2f} s into its solver call",
              f"- best model: {st.get('best_model_s', 0):.2f} s into its solver call "
              f"(optimum {'proven' if st.get('optimum_proven') else 'not proven'})",
              f"- whole search incl. verification: {st.get('total_s', 0):.2f} s", ""]
    lines += ["## Bounds tried", ""] + [f"- {t}" for t in st.get("tried", [])] + [""]
    lines += ["## Model", "", describe_domain(abstraction.domain, st.get("static_predicates")), ""]
    objects = st.get("graph_objects", {})
    lines += ["Objects per graph: " + "; ".join(f"{g}: {' '.join(o)}" for g, o in objects.items()),
              "", f"Unobserved transitions added by the model: "
              f"{st.get('unobserved_transitions', 0)}", ""]
    lines += ["## Verification", ""] + [f"- {g}: {v}" for g, v in verification.items()] + [""]
    return "\n".join(lines)
