"""Independent check that a learned STRIPS domain regenerates the graph it explains.

The verifier shares no code with the abstraction solver: it grounds the learned domain
over the learned objects with the plain STRIPS semantics of
:mod:`bop_core.planning.state_space` and compares transition systems.

Full mode (``partial=False``, the graph is the complete state space): starting from node
0's valuation, the model's reachable transition system must be isomorphic to the graph,
preserving edge labels, and the isomorphism must send every node that has a valuation in
``node_states`` to exactly that state. When every node has a valuation the mapping is fixed
by the valuations and checked directly (linear time); otherwise a label-preserving VF2
search (networkx) fills in the nodes without one.

Partial mode (``partial=True``, the graph is what demonstrations happened to show): every
node needs a valuation, valuations must be distinct, and every observed edge ``n -L-> m``
must be some grounding of action ``L`` applicable in ``node_states[n]`` whose result is
exactly ``node_states[m]``. The model may allow transitions that were never observed;
their number is reported, not counted against the model.

Graph labels are matched to action names exactly, or else case-insensitively
(``"MOVE"`` -> ``move``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence

from pydantic import BaseModel

from bop_core.errors import BopError, VerificationError
from bop_core.graph.model import TransitionGraph
from bop_core.planning.model import Atom, Domain, State
from bop_core.planning.state_space import (
    ground_operators,
    reachable_state_graph,
    successor_states,
)

__all__ = ["VerificationResult", "label_isomorphism", "match_labels", "verify_abstraction"]

#: How many individual problems a result lists before it only counts them.
MAX_LISTED_PROBLEMS = 20


class VerificationResult(BaseModel):
    """Outcome of :func:`verify_abstraction`.

    ``mapping`` sends graph node ids to node ids of the model's reachable transition
    system (numbered breadth-first from node 0's valuation, as by
    :func:`~bop_core.planning.state_space.reachable_state_graph`; in partial mode only the
    nodes whose valuation is reachable from node 0 are mapped); ``valuations`` gives the
    model state of every mapped graph node (filling in nodes that had none). Both are empty
    when the check fails.
    ``reachable_states`` is the number of states the model reaches from node 0 (capped at
    the search bound, see ``counts["state_bound_hit"]``). ``problems`` lists the first
    discrepancies found; ``reason`` is a one-paragraph summary.
    """

    ok: bool
    partial: bool
    reason: str
    mapping: dict[int, int] = {}
    valuations: dict[int, frozenset[Atom]] = {}
    reachable_states: int = 0
    counts: dict[str, int] = {}
    problems: list[str] = []

    def raise_if_failed(self) -> None:
        """Raise :class:`VerificationError` with the reason unless ``ok``."""
        if not self.ok:
            raise VerificationError(self.reason)


def match_labels(labels: Sequence[str], domain: Domain) -> tuple[dict[str, str], list[str]]:
    """Map graph labels to action names (exact, else case-insensitive).

    Returns ``(mapping, problems)``; a label with no action or with several
    case-insensitive matches is reported in ``problems``.
    """
    names = [a.name for a in domain.actions]
    mapping: dict[str, str] = {}
    problems: list[str] = []
    for label in labels:
        if label in names:
            mapping[label] = label
            continue
        folded = [n for n in names if n.lower() == label.lower()]
        if len(folded) == 1:
            mapping[label] = folded[0]
        elif folded:
            problems.append(f"graph label {label!r} matches several actions {folded}")
        else:
            problems.append(f"graph label {label!r} has no action in domain {domain.name!r} "
                            f"(actions: {names})")
    return mapping, problems


def _labelled_digraph(graph: TransitionGraph, rename: Mapping[str, str] | None = None):
    """``networkx.DiGraph`` with edge attribute ``labels`` (a frozenset of the labels
    between the two nodes)."""
    import networkx as nx

    pairs: dict[tuple[int, int], set[str]] = {}
    for e in graph.edges:
        label = rename.get(e.label, e.label) if rename else e.label
        pairs.setdefault((e.source, e.target), set()).add(label)
    g = nx.DiGraph()
    g.add_nodes_from(graph.nodes)
    for (s, t), labels in pairs.items():
        g.add_edge(s, t, labels=tuple(sorted(labels)))
    return g


def _refine_colours(graphs: Sequence, rounds: int) -> list[dict[int, int]]:
    """Colour refinement (1-dimensional Weisfeiler-Leman) over labelled edges, run on all
    ``graphs`` with one shared palette so colours are comparable across them.

    Isomorphic nodes always get equal colours, so colours prune the isomorphism search and
    differing colour histograms prove that no isomorphism exists.
    """
    colours = [{n: 0 for n in g.nodes} for g in graphs]
    classes = 1
    for _ in range(rounds):
        palette: dict[tuple, int] = {}
        new = []
        for g, col in zip(graphs, colours, strict=True):
            step = {}
            for n in g.nodes:
                out = sorted((d["labels"], col[m]) for _, m, d in g.out_edges(n, data=True))
                inn = sorted((d["labels"], col[m]) for m, _, d in g.in_edges(n, data=True))
                step[n] = palette.setdefault((col[n], tuple(out), tuple(inn)), len(palette))
            new.append(step)
        colours = new
        if len(palette) == classes:
            break
        classes = len(palette)
    return colours


def label_isomorphism(first: TransitionGraph, second: TransitionGraph, *,
                      rename_first: Mapping[str, str] | None = None,
                      fixed: Mapping[int, int] | None = None) -> dict[int, int] | None:
    """A label-preserving isomorphism ``first`` -> ``second`` as a node map, or None.

    ``rename_first`` renames ``first``'s labels before comparing; ``fixed`` pins some nodes
    of ``first`` to nodes of ``second``. Sizes and colour-refinement histograms are compared
    before the VF2 search (networkx), whose candidate pairs must have equal colours.
    """
    from networkx.algorithms.isomorphism import DiGraphMatcher

    g1 = _labelled_digraph(first, rename_first)
    g2 = _labelled_digraph(second)
    if g1.number_of_nodes() != g2.number_of_nodes() or g1.number_of_edges() != g2.number_of_edges():
        return None
    c1, c2 = _refine_colours([g1, g2], rounds=g1.number_of_nodes())
    if Counter(c1.values()) != Counter(c2.values()):
        return None
    pins = dict(fixed or {})
    for n, target in pins.items():
        if n not in c1 or target not in c2 or c1[n] != c2[target]:
            return None
    pinned_targets = set(pins.values())
    for n in g1.nodes:
        g1.nodes[n].update(colour=c1[n], pin=pins.get(n), id=n)
    for n in g2.nodes:
        g2.nodes[n].update(colour=c2[n], pin=None, id=n)

    def node_ok(a: dict, b: dict) -> bool:
        if a["colour"] != b["colour"]:
            return False
        if a["pin"] is not None:
            return a["pin"] == b["id"]
        return b["id"] not in pinned_targets

    matcher = DiGraphMatcher(g1, g2, node_match=node_ok,
                             edge_match=lambda a, b: a["labels"] == b["labels"])
    if matcher.is_isomorphic():
        return dict(matcher.mapping)
    return None


def _listed(problems: list[str]) -> list[str]:
    if len(problems) > MAX_LISTED_PROBLEMS:
        extra = len(problems) - MAX_LISTED_PROBLEMS
        return problems[:MAX_LISTED_PROBLEMS] + [f"... and {extra} more"]
    return problems


def _summary(head: str, problems: list[str]) -> str:
    if not problems:
        return head
    shown = "; ".join(problems[:3])
    more = f" (+{len(problems) - 3} more)" if len(problems) > 3 else ""
    return f"{head}: {shown}{more}"


def _precheck(graph: TransitionGraph, domain: Domain, objects: Sequence[str],
              node_states: Mapping[int, State], partial: bool
              ) -> tuple[dict[str, str], list[str]]:
    problems: list[str] = []
    if 0 not in graph.nodes:
        problems.append("the graph has no node 0 (the initial state)")
    if 0 not in node_states:
        problems.append("node_states gives no valuation of node 0 (the initial state)")
    extra = sorted(set(node_states) - set(graph.nodes))
    if extra:
        problems.append(f"node_states has valuations of nodes {extra[:10]} that are not in the "
                        "graph")
    if partial:
        missing = sorted(set(graph.nodes) - set(node_states))
        if missing:
            problems.append(f"partial mode needs a valuation of every node; missing for "
                            f"{missing[:10]}")
    owner: dict[State, int] = {}
    for n in sorted(node_states):
        state = frozenset(node_states[n])
        if state in owner:
            problems.append(f"nodes {owner[state]} and {n} have the same valuation "
                            f"{sorted(map(str, state))}")
        owner.setdefault(state, n)
    known = set(objects)
    predicates = {p.name: p.arity for p in domain.predicates}
    for n in sorted(node_states):
        for atom in node_states[n]:
            if atom.predicate not in predicates or len(atom.args) != predicates[atom.predicate]:
                problems.append(f"node {n}: atom {atom} does not fit the domain's predicates")
            elif not set(atom.args) <= known:
                problems.append(f"node {n}: atom {atom} uses objects outside {list(objects)}")
    rename, label_problems = match_labels(sorted({e.label for e in graph.edges}), domain)
    return rename, problems + label_problems


def _show(state: State) -> str:
    return "{" + " ".join(sorted(map(str, state))) + "}"


def verify_abstraction(graph: TransitionGraph, domain: Domain, objects: Sequence[str],
                       node_states: Mapping[int, State], partial: bool = False, *,
                       max_states: int = 100_000) -> VerificationResult:
    """Check that ``domain`` over ``objects`` explains ``graph`` (see the module docstring).

    Never raises for a wrong model: the verdict and its reasons are in the result. Only
    unusable input to the search itself (e.g. a state space above ``max_states``) is
    reported the same way, with ``counts["state_bound_hit"] = 1``.
    """
    node_states = {n: frozenset(s) for n, s in node_states.items()}
    rename, problems = _precheck(graph, domain, objects, node_states, partial)
    counts = {"graph_nodes": len(graph.nodes), "graph_edges": len(graph.edges),
              "valued_nodes": len(node_states), "state_bound_hit": 0}
    if problems:
        return VerificationResult(ok=False, partial=partial, counts=counts,
                                  problems=_listed(problems),
                                  reason=_summary("input is not verifiable", problems))
    if partial:
        return _verify_partial(graph, domain, objects, node_states, rename, counts, max_states)
    return _verify_full(graph, domain, objects, node_states, rename, counts, max_states)


def _explore(domain: Domain, objects: Sequence[str], init: State, max_states: int,
             self_loops: bool, counts: dict[str, int]):
    try:
        return reachable_state_graph(domain, objects, init, max_states=max_states,
                                     name="model", keep_self_loops=self_loops)
    except BopError:
        counts["state_bound_hit"] = 1
        return None


def _verify_full(graph: TransitionGraph, domain: Domain, objects: Sequence[str],
                 node_states: dict[int, State], rename: dict[str, str], counts: dict[str, int],
                 max_states: int) -> VerificationResult:
    self_loops = any(e.source == e.target for e in graph.edges)
    explored = _explore(domain, objects, node_states[0], max_states, self_loops, counts)
    if explored is None:
        reason = (f"the model reaches more than {max_states} states from node 0's valuation; "
                  f"the graph has {len(graph.nodes)}")
        return VerificationResult(ok=False, partial=False, reason=reason, counts=counts,
                                  reachable_states=max_states, problems=[reason])
    model, model_states = explored
    counts.update(model_states=len(model_states), model_edges=len(model.edges))
    index = {s: i for i, s in model_states.items()}
    problems: list[str] = []
    if len(model_states) != len(graph.nodes):
        problems.append(f"the model reaches {len(model_states)} states from node 0's valuation, "
                        f"the graph has {len(graph.nodes)} nodes")
    graph_per_label = Counter(rename[e.label] for e in graph.edges)
    model_per_label = Counter(e.label for e in model.edges)
    for label in sorted(set(graph_per_label) | set(model_per_label)):
        if graph_per_label[label] != model_per_label[label]:
            problems.append(f"action {label!r}: {model_per_label[label]} transitions in the "
                            f"model, {graph_per_label[label]} in the graph")

    if len(node_states) == len(graph.nodes):
        mapping, direct = _direct_mapping(graph, node_states, index, model, rename)
        problems.extend(direct)
    else:
        mapping = None
        if not problems:
            pins: dict[int, int] = {}
            for n, s in node_states.items():
                if s not in index:
                    problems.append(f"node {n}'s valuation {_show(s)} is not reachable in the "
                                    "model from node 0's valuation")
                else:
                    pins[n] = index[s]
            if not problems:
                mapping = label_isomorphism(graph, model, rename_first=rename, fixed=pins)
                if mapping is None:
                    problems.append("no label-preserving isomorphism between the graph and the "
                                    "model agrees with the given node valuations")
    if problems and len(model_states) == len(graph.nodes) and len(node_states) == len(graph.nodes):
        if label_isomorphism(graph, model, rename_first=rename) is not None:
            problems.insert(0, "the model's transition system is isomorphic to the graph, "
                               "but only under a node mapping that contradicts node_states")
    ok = not problems
    valuations = ({n: model_states[m] for n, m in mapping.items()} if mapping and ok else {})
    reason = (f"the model regenerates the graph: {len(model_states)} states and "
              f"{len(model.edges)} labelled transitions, isomorphic and consistent with "
              "node_states" if ok else _summary("the model does not regenerate the graph",
                                                problems))
    return VerificationResult(ok=ok, partial=False, reason=reason,
                              mapping=mapping if ok and mapping else {},
                              valuations=valuations, reachable_states=len(model_states),
                              counts=counts, problems=_listed(problems))


def _direct_mapping(graph: TransitionGraph, node_states: dict[int, State],
                    index: dict[State, int], model: TransitionGraph, rename: dict[str, str]
                    ) -> tuple[dict[int, int], list[str]]:
    """Check the mapping fixed by the valuations: same transitions, both ways."""
    problems: list[str] = []
    mapping: dict[int, int] = {}
    for n in sorted(graph.nodes):
        s = node_states[n]
        if s not in index:
            problems.append(f"node {n}'s valuation {_show(s)} is not reachable in the model "
                            "from node 0's valuation")
        else:
            mapping[n] = index[s]
    back = {m: n for n, m in mapping.items()}
    graph_edges = {(mapping.get(e.source), rename[e.label], mapping.get(e.target))
                   for e in graph.edges}
    model_edges = model.transitions()
    for e in graph.edges:
        key = (mapping.get(e.source), rename[e.label], mapping.get(e.target))
        if None not in (key[0], key[2]) and key not in model_edges:
            problems.append(f"graph edge {e.source} -{e.label}-> {e.target} is not a "
                            "transition of the model between their valuations")
    for s, label, t in sorted(model_edges - graph_edges):
        if s in back and t in back:
            problems.append(f"the model has a transition {back[s]} -{label}-> {back[t]} that "
                            "the graph lacks")
        elif s in back:
            problems.append(f"the model leaves node {back[s]} by {label!r} to a state no node "
                            "has")
    return mapping, problems


def _verify_partial(graph: TransitionGraph, domain: Domain, objects: Sequence[str],
                    node_states: dict[int, State], rename: dict[str, str],
                    counts: dict[str, int], max_states: int) -> VerificationResult:
    observed_atoms = frozenset().union(*node_states.values())
    operators = ground_operators(domain, objects, observed_atoms)
    owner = {s: n for n, s in node_states.items()}
    model_moves: dict[int, set[tuple[str, State]]] = {}
    for n, s in node_states.items():
        model_moves[n] = {(op.action.name, nxt) for op, nxt in successor_states(operators, s)}
    problems: list[str] = []
    observed: set[tuple[int, str, int]] = set()
    for e in graph.edges:
        action = rename[e.label]
        observed.add((e.source, action, e.target))
        if (action, node_states[e.target]) not in model_moves[e.source]:
            problems.append(f"graph edge {e.source} -{e.label}-> {e.target}: no grounding of "
                            f"{action!r} applicable in {_show(node_states[e.source])} leads to "
                            f"{_show(node_states[e.target])}")
    unobserved = 0
    to_new_states = 0
    for n, moves in model_moves.items():
        for action, nxt in moves:
            if nxt == node_states[n]:
                continue
            target = owner.get(nxt)
            if target is None:
                unobserved += 1
                to_new_states += 1
            elif (n, action, target) not in observed:
                unobserved += 1
    explored = _explore(domain, objects, node_states[0], max_states, False, counts)
    reachable = len(explored[1]) if explored is not None else max_states
    mapping: dict[int, int] = {}
    if explored is not None:
        index = {state: i for i, state in explored[1].items()}
        mapping = {n: index[s] for n, s in node_states.items() if s in index}
    counts.update(unobserved_transitions=unobserved, transitions_to_unobserved_states=to_new_states,
                  unrealised_edges=len(problems), model_states=reachable)
    ok = not problems
    reason = (f"every observed edge ({len(graph.edges)}) is realised by the model; it adds "
              f"{unobserved} unobserved transitions ({to_new_states} to states no node has) "
              f"and reaches {reachable}{'+' if explored is None else ''} states from node 0"
              if ok else _summary("the model does not explain the partial graph", problems))
    return VerificationResult(ok=ok, partial=True, reason=reason, reachable_states=reachable,
                              mapping=mapping if ok else {},
                              valuations=dict(node_states) if ok else {},
                              counts=counts, problems=_listed(problems))
