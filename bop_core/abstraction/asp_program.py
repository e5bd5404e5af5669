"""Translate transition graphs to the ASP facts of ``encodings/strips.lp`` and decode models.

Graph ``i`` of a solve is instance ``i + 1``; its labels are numbered by their position in
the solve's label list (1-based); predicates are slots ``1..P``; objects ``1..n``.
Decoded names: predicates ``p1..pk`` (or a pinned domain's own, see
:func:`predicate_slots`), objects ``o1..on``, parameters ``?x1..?xk``, and
actions named after their skill label (lower-case PDDL identifiers).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources

from clingo import SymbolType

from bop_core.errors import AbstractionError
from bop_core.graph.model import TransitionGraph
from bop_core.planning.model import Action, Atom, Domain, Predicate


def encoding_path(name: str) -> str:
    """Filesystem path of a packaged encoding (``strips.lp``, ``fixed_model.lp``, ...)."""
    return str(resources.files("bop_core.abstraction") / "encodings" / name)


def pddl_identifier(label: str) -> str:
    """A skill label as a PDDL name: lower case, ``[a-z0-9_-]``, starting with a letter."""
    name = re.sub(r"[^a-z0-9_-]+", "_", label.strip().lower()).strip("_") or "action"
    return name if name[0].isalpha() else f"a_{name}"


@dataclass
class GraphFacts:
    """How one graph enters a solve: its instance id and what is assumed about it."""

    graph: TransitionGraph
    instance: int
    complete_nodes: set[int] | None = None  # None: every node is complete
    object_range: tuple[int, int] = (1, 1)  # (min, max) objects; min == max pins the count
    #: (node, label) -> out-degree in the whole graph this one is a ball of, for nodes
    #: that are not complete here (their edges leaving the ball are known to exist)
    full_degrees: dict[tuple[int, str], int] = field(default_factory=dict)


def spanning_forest(graph: TransitionGraph) -> tuple[list[int], list[tuple[int, str, int]]]:
    """Breadth-first spanning forest over the directed edges, from node 0 first.

    Returns the roots (nodes no earlier tree reaches) and the tree edges
    ``(parent, label, child)``; edges are visited in (source, label, target) order so the
    forest does not depend on the order edges were added.
    """
    out: dict[int, list[tuple[str, int]]] = {n: [] for n in graph.nodes}
    for e in sorted(graph.edges, key=lambda e: (e.source, e.label, e.target)):
        out[e.source].append((e.label, e.target))
    seen: set[int] = set()
    roots: list[int] = []
    tree: list[tuple[int, str, int]] = []
    for start in [0, *sorted(graph.nodes)]:
        if start in seen or start not in graph.nodes:
            continue
        roots.append(start)
        seen.add(start)
        frontier = [start]
        while frontier:
            nxt = []
            for n in frontier:
                for label, m in out[n]:
                    if m not in seen:
                        seen.add(m)
                        tree.append((n, label, m))
                        nxt.append(m)
            frontier = nxt
    return roots, tree


def graph_facts(spec: GraphFacts, label_ids: dict[str, int]) -> list[str]:
    """Facts for one graph instance."""
    i = spec.instance
    facts = [f"inst({i})."]
    complete = set(spec.graph.nodes) if spec.complete_nodes is None else spec.complete_nodes
    for n in sorted(spec.graph.nodes):
        facts.append(f"node({i},{n}).")
        if n in complete:
            facts.append(f"complete({i},{n}).")
    for e in spec.graph.edges:
        facts.append(f"edge({i},{e.source},{e.target},{label_ids[e.label]}).")
    facts += [f"fulldeg({i},{n},{label_ids[lab]},{d})."
              for (n, lab), d in sorted(spec.full_degrees.items()) if n not in complete]
    roots, tree = spanning_forest(spec.graph)
    facts += [f"troot({i},{r})." for r in roots]
    facts += [f"tree({i},{a},{b},{label_ids[lab]})." for a, lab, b in tree]
    # breadth-first position of each tree edge (by its child), for symmetry breaking
    facts += [f"tord({i},{b},{t})." for t, (_, _, b) in enumerate(tree)]
    lo, hi = spec.object_range
    facts.append(f"cand({i},1..{hi}).")
    if lo == hi:
        facts.append(f"fixobj({i},{hi}).")
    elif lo > 1:
        facts.append(f":- not obj({i},{lo}).")
    return facts


def bound_facts(labels: Sequence[str], max_predicates: int, max_predicate_arity: int,
                max_action_arity: int, label_arities: Sequence[int] = ()) -> list[str]:
    """Facts of a tier's bounds; ``label_arities`` (one per label, in label order) bound
    each label's parameters on its own (``label_arity/2``), else ``max_action_arity``."""
    facts = [f"label({k})." for k in range(1, len(labels) + 1)]
    if label_arities and len(label_arities) != len(labels):
        raise AbstractionError(f"label_arities {list(label_arities)} do not match the "
                         f"{len(labels)} labels {list(labels)}")
    facts += [f"label_arity({k},{a})." for k, a in enumerate(label_arities, start=1)]
    facts.append(f"pslot(1..{max_predicates}).")
    facts.append(f"max_pred_arity({max_predicate_arity}).")
    facts.append(f"max_action_arity({max_action_arity}).")
    return facts


@dataclass
class DecodedModel:
    """A model read back from clingo symbols."""

    domain: Domain
    objects: dict[int, list[str]]  # instance -> object names
    node_states: dict[int, dict[int, frozenset[Atom]]]  # instance -> node -> atoms
    static_predicates: list[str]
    unobserved: int
    #: instance -> (source, label, target) -> object names bound to the action's parameters
    edge_groundings: dict[int, dict[tuple[int, str, int], list[str]]] = field(
        default_factory=dict)
    cost: list[int] = field(default_factory=list)


def _args(x: int, y: int, names: Sequence[str]) -> tuple[str, ...]:
    return tuple(names[v - 1] for v in (x, y) if v > 0)


def predicate_slots(domain: Domain) -> dict[str, int]:
    """The predicate slot (1-based) of each of ``domain``'s predicates in a fixed-model
    solve: slots in order of arity (stable), as ``strips.lp`` wants arities non-decreasing
    over slots (a hand-written domain may list a unary predicate after a binary one)."""
    ordered = sorted(domain.predicates, key=lambda p: p.arity)
    return {p.name: k for k, p in enumerate(ordered, start=1)}


def decode_model(symbols: Iterable, labels: Sequence[str], domain_name: str,
                 predicate_names: Mapping[int, str] | None = None) -> DecodedModel:
    """Turn the shown atoms of a model into a Domain and node valuations.

    Predicates are named ``p<slot>`` unless ``predicate_names`` (slot -> name, e.g. from
    :func:`predicate_slots` of a pinned domain) names them."""
    arity: dict[int, int] = {}
    aarity: dict[int, int] = {}
    schema: dict[str, dict[int, list[tuple[int, int, int]]]] = {"pre": {}, "add": {}, "del": {}}
    neq: dict[int, list[tuple[int, int]]] = {}
    objects: dict[int, int] = {}
    vals: dict[int, dict[int, set[tuple[int, int, int]]]] = {}
    static: list[int] = []
    unobserved = 0
    emaps: list[tuple[int, int, int, int, tuple[int, ...]]] = []
    for s in symbols:
        a = [arg.number if arg.type == SymbolType.Number else 0 for arg in s.arguments]
        if s.name == "parity":
            arity[a[0]] = a[1]
        elif s.name == "aarity":
            aarity[a[0]] = a[1]
        elif s.name in schema:
            schema[s.name].setdefault(a[0], []).append((a[1], a[2], a[3]))
        elif s.name == "neq":
            neq.setdefault(a[0], []).append((a[1], a[2]))
        elif s.name == "obj":
            objects[a[0]] = max(objects.get(a[0], 0), a[1])
        elif s.name == "val":
            vals.setdefault(a[0], {}).setdefault(a[1], set()).add((a[2], a[3], a[4]))
        elif s.name == "static":
            static.append(a[0])
        elif s.name == "unobserved":
            unobserved += 1
        elif s.name == "emap":
            emaps.append((a[0], a[1], a[3], a[2],
                          tuple(t.number for t in s.arguments[4].arguments)))
    pred_name = {p: (predicate_names or {}).get(p, f"p{p}") for p in sorted(arity)}
    predicates = tuple(Predicate(name=pred_name[p], arity=arity[p]) for p in sorted(arity))
    actions = []
    for lab_id, label in enumerate(labels, start=1):
        params = tuple(f"?x{k}" for k in range(1, aarity.get(lab_id, 0) + 1))

        def atoms(kind: str, lab_id: int = lab_id, params: tuple = params) -> tuple[Atom, ...]:
            return tuple(sorted(Atom(pred_name[p], _args(x, y, params))
                                for p, x, y in schema[kind].get(lab_id, [])))

        actions.append(Action(
            name=pddl_identifier(label), parameters=params,
            preconditions=atoms("pre"), add_effects=atoms("add"), del_effects=atoms("del"),
            inequalities=tuple(sorted((params[x - 1], params[y - 1])
                                      for x, y in neq.get(lab_id, [])))))
    domain = Domain(name=domain_name, predicates=predicates, actions=tuple(actions))
    object_names = {i: [f"o{k}" for k in range(1, n + 1)] for i, n in objects.items()}
    states: dict[int, dict[int, frozenset[Atom]]] = {}
    for i, per_node in vals.items():
        names = object_names[i]
        states[i] = {n: frozenset(Atom(pred_name[p], _args(o1, o2, names)) for p, o1, o2 in atoms)
                     for n, atoms in per_node.items()}
    groundings: dict[int, dict[tuple[int, str, int], list[str]]] = {}
    for i, n, lab_id, m, tup in emaps:
        k = aarity.get(lab_id, 0)
        groundings.setdefault(i, {})[(n, labels[lab_id - 1], m)] = [
            object_names[i][o - 1] for o in tup[:k]]
    return DecodedModel(domain=domain, objects=object_names, node_states=states,
                        static_predicates=[pred_name[p] for p in sorted(static)],
                        unobserved=unobserved, edge_groundings=groundings)


def fixed_model_facts(domain: Domain, labels: Sequence[str]) -> list[str]:
    """Facts that pin ``domain`` (learned or hand-written; predicate slots from
    :func:`predicate_slots`) for a new solve."""
    slot = predicate_slots(domain)
    facts = [f"fpred({slot[p.name]}). fparity({slot[p.name]},{p.arity})."
             for p in domain.predicates]
    for lab_id, label in enumerate(labels, start=1):
        action = domain.action(pddl_identifier(label))
        index = {p: k for k, p in enumerate(action.parameters, start=1)}
        facts.append(f"faarity({lab_id},{len(action.parameters)}).")
        for a, b in action.inequalities:
            facts.append(f"fneq({lab_id},{index[a]},{index[b]}).")
        for kind, atoms in (("fpre", action.preconditions), ("fadd", action.add_effects),
                            ("fdel", action.del_effects)):
            for atom in atoms:
                xs = [index[v] for v in atom.args] + [0, 0]
                facts.append(f"{kind}({lab_id},{slot[atom.predicate]},{xs[0]},{xs[1]}).")
    return facts
