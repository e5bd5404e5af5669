"""The ASP abstraction solver: the simplest STRIPS model whose grounding is the graph.

Paper section 4.3.2 (after Bonet & Geffner, ECAI 2020; Rodriguez et al., KR 2021).
The search runs an outer loop over small hyperparameters, cheapest first:

- ``n`` objects of the leading learning graph, ``p`` predicate slots, ``k`` largest
  action arity (for ``k >= 3`` also per-label bounds, some labels ``k - 1``), ordered by
  an estimated cost (``_configs``). Configurations that the graph alone rules out (too few
  ground atoms to tell its nodes apart, or fewer groundings than a label's out-degree)
  are skipped without a solver call; tiers proven unsatisfiable stay refuted while
  graphs join the learning set.
- Each configuration is one clingo call on ``encodings/strips.lp``: satisfiability within
  ``call_time_s``; the first model found is then optimised (fewer predicates, parameters
  and literals) for up to ``optimize_time_s``.
- Every model is checked by the independent verifier (``verify.py``) on every input
  graph; graphs given for verification only get their valuations from a multi-shot
  fixed-model solve (the model as facts, ``fixed_model.lp``) over growing balls around
  node 0 (radius 1 first, up to the whole graph) whose
  candidates are confirmed by the verifier (a refuted candidate is added as a nogood and
  the same grounding re-solved; after a few, the next wider ball is grounded).
- Iterative deepening keeps a timed-out tier's grounded program (``clingo_call.py``) and
  resumes it, learnt nogoods included, instead of grounding it again: inside a pass every
  tier first gets a short slice (``call_time_s / 4``) and the timed-out ones are resumed
  with doubling slices up to the pass's call time (solve times are heavy-tailed: a hard
  tier ranked cheap no longer holds up an easy one behind it); later passes resume them.
- Tiers whose actions have at most one parameter ground unary and nullary predicates
  only (binary schema atoms need two distinct parameters), which keeps their grounding
  small.
  When a verification graph refutes the model (the learner-strips practice of learning
  on small instances and verifying on larger ones), a graph of at most
  ``check_graph_ratio`` times the learning graphs' edges is checked whole by every later
  tier (:meth:`ASPAbstractionSolver._checking_program`: schemas from the joint program,
  checked with that graph under assumptions, cores as nogoods); a larger one joins the
  learning set, first as a ball around its node 0 whose boundary nodes keep their
  out-degrees in the whole graph (``boundary_degrees``). The refuted model's tier is then
  tried first, and tiers that add only predicates over its parameters and objects come
  later.

Partial graphs (paper 6.1.1): with ``assume_complete=False`` (or when no model makes the
observed graph complete), every observed edge must be explained but the model may add
unobserved transitions; their number is minimised first.
"""

from __future__ import annotations

import itertools
import math
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import clingo

from bop_core.abstraction.asp_program import (
    DecodedModel,
    GraphFacts,
    bound_facts,
    decode_model,
    encoding_path,
    fixed_model_facts,
    graph_facts,
    pddl_identifier,
    predicate_slots,
)
from bop_core.abstraction.clingo_call import CallOutcome, run_clingo
from bop_core.abstraction.hints import EntityHints, hint_facts
from bop_core.abstraction.tier_pool import SolveCall, TierRecipe, tier_pool
from bop_core.abstraction.types import Abstraction, AbstractionBounds
from bop_core.abstraction.verify import verify_abstraction
from bop_core.errors import AbstractionError
from bop_core.graph.model import TransitionGraph
from bop_core.planning.model import Atom, Domain

Progress = Callable[[str], None]
_run_clingo = run_clingo  # one-shot solve (kept under its former name)
__all__ = ["ASPAbstractionSolver", "CallOutcome", "SearchConfig", "ball_subgraph",
           "boundary_degrees", "check_graph", "grounding_estimate", "simplify_domain",
           "unobserved_transitions"]


@dataclass(frozen=True)
class SearchConfig:
    """One tier of upper bounds: ``objects`` (of the leading learning graph),
    ``predicates`` slots and the largest ``action_arity``. ``label_arities`` (one bound
    per label, in the solve's label order; empty: every label has ``action_arity``) lets
    some labels have fewer parameters: their groundings are then never grounded."""

    objects: int
    predicates: int
    action_arity: int
    label_arities: tuple[int, ...] = ()

    def arity_bound(self, label_index: int) -> int:
        """The parameter bound of the label at ``label_index`` (0-based)."""
        return self.label_arities[label_index] if self.label_arities else self.action_arity

    def predicate_arity(self, limit: int) -> int:
        """The largest predicate arity a model in this tier can use: a binary schema atom
        needs two distinct parameters of one action (``strips.lp``), so with at most one
        parameter per action every predicate is unary or nullary (``limit``: the bound)."""
        widest = max(self.label_arities) if self.label_arities else self.action_arity
        return min(limit, widest)

    def includes(self, other: SearchConfig) -> bool:
        """Whether every model within ``other``'s bounds is within this tier's."""
        if self.objects < other.objects or self.predicates < other.predicates:
            return False
        count = max(len(self.label_arities), len(other.label_arities))
        if count == 0:
            return self.action_arity >= other.action_arity
        return all(self.arity_bound(i) >= other.arity_bound(i) for i in range(count))

    def __str__(self) -> str:
        arity = (f"action_arity<={self.action_arity}" if not self.label_arities else
                 "label_arities<=" + ",".join(map(str, self.label_arities)))
        return f"objects<={self.objects} predicates<={self.predicates} {arity}"


def _max_out_degree(graph: TransitionGraph) -> dict[str, int]:
    degree: dict[tuple[int, str], int] = {}
    for e in graph.edges:
        degree[(e.source, e.label)] = degree.get((e.source, e.label), 0) + 1
    out: dict[str, int] = {}
    for (_, label), d in degree.items():
        out[label] = max(out.get(label, 0), d)
    return out


def _label_parameters(domain: Domain, labels: Sequence[str]) -> tuple[int, ...]:
    """The parameter count of each label's action in ``domain``, in ``labels`` order."""
    counts = {a.name: len(a.parameters) for a in domain.actions}
    return tuple(counts.get(pddl_identifier(lab), 0) for lab in labels)


def _within_shape(config: SearchConfig, shape: tuple[int, Sequence[int]] | None) -> bool:
    """Whether ``config`` has at most ``shape``'s objects and gives no label more
    parameters than ``shape``'s per-label counts (``shape`` None: False)."""
    if shape is None:
        return False
    objects, parameters = shape
    return config.objects <= objects and all(
        config.arity_bound(i) <= k for i, k in enumerate(parameters))


def grounding_estimate(edges: int, config: SearchConfig, pred_arity: int,
                       bound_parameters: int = 0, nodes: int = 0,
                       label_edges: Sequence[int] = ()) -> float:
    """Rough size of the ground successor constraints: edges x groundings x (ground atoms
    over a grounding's objects, plus the objects; see ``encodings/strips.lp``).

    With entity hints binding ``bound_parameters`` parameters of every edge, an edge has
    only ``n ** (k - bound)`` groundings; the applicability rules (``nodes`` x all
    groundings x predicates) then dominate. With per-label arities, a label's edges
    (``label_edges``, in label order; else an even share of ``edges``) have its own
    groundings.
    """
    n = max(config.objects, 1)
    arities = config.label_arities or (config.action_arity,)
    shares = list(label_edges) if len(label_edges) == len(arities) else \
        [edges / len(arities)] * len(arities)
    total = 0.0
    for k, share in zip(arities, shares, strict=True):
        free = max(k - bound_parameters, 0)
        # per (edge, grounding): the atoms over the grounding's objects, and its objects
        atoms = config.predicates * min(n, max(k, 1)) ** pred_arity + n
        total += share * n ** free * atoms
        # applicability: nodes x groundings x predicates (the labels' mean groundings)
        total += nodes * n ** k * config.predicates / len(arities)
    return total


def _reachable_from_root(graph: TransitionGraph) -> set[int]:
    out: dict[int, list[int]] = {}
    for e in graph.edges:
        out.setdefault(e.source, []).append(e.target)
    seen, stack = {0}, [0]
    while stack:
        for m in out.get(stack.pop(), []):
            if m not in seen:
                seen.add(m)
                stack.append(m)
    return seen


def check_graph(graph: TransitionGraph) -> None:
    """Reject graphs no STRIPS model can explain before any solving, naming the culprit."""
    if not graph.nodes:
        raise AbstractionError(f"graph {graph.name!r} is empty: nothing to learn from")
    if not graph.edges:
        raise AbstractionError(f"graph {graph.name!r} has no edges: no action can be learned")
    if 0 not in graph.nodes:
        raise AbstractionError(f"graph {graph.name!r} has no node 0 (the initial state)")
    loops = [e for e in graph.edges if e.source == e.target]
    if loops:
        raise AbstractionError(
            f"graph {graph.name!r} has self-loops, which no STRIPS action with effects can "
            f"produce: {[(e.source, e.label) for e in loops][:10]}; merge or drop them",
            conflicts=[e.key for e in loops])


def ball_subgraph(graph: TransitionGraph, radius: int) -> tuple[TransitionGraph, set[int]]:
    """The nodes within ``radius`` undirected steps of node 0, and those of them whose
    out-edges all stay inside (the nodes that keep the completeness constraint)."""
    neighbours: dict[int, set[int]] = {n: set() for n in graph.nodes}
    for e in graph.edges:
        neighbours[e.source].add(e.target)
        neighbours[e.target].add(e.source)
    dist = {0: 0}
    queue = deque([0])
    while queue:
        n = queue.popleft()
        if dist[n] == radius:
            continue
        for m in sorted(neighbours[n]):
            if m not in dist:
                dist[m] = dist[n] + 1
                queue.append(m)
    sub = TransitionGraph(name=f"{graph.name}[r={radius}]", labels=list(graph.labels))
    for n in sorted(dist):
        sub.add_node(n)
    inside = set(dist)
    complete = set(inside)
    for e in graph.edges:
        if e.source in inside and e.target in inside:
            sub.add_edge(e.source, e.label, e.target)
        elif e.source in inside:
            complete.discard(e.source)
    return sub, complete


def boundary_degrees(graph: TransitionGraph, sub: TransitionGraph,
                     complete: set[int]) -> dict[tuple[int, str], int]:
    """Out-degree per label in ``graph`` of the nodes of its ball ``sub`` that are not
    ``complete`` there (their edges leaving the ball are known; ``strips.lp`` fulldeg/4)."""
    open_nodes = set(sub.nodes) - complete
    degrees = {(n, lab): 0 for n in open_nodes for lab in graph.labels}
    for e in graph.edges:
        if e.source in open_nodes:
            degrees[(e.source, e.label)] += 1
    return degrees


def unobserved_transitions(domain: Domain, graph: TransitionGraph,
                           objects: Sequence[str], states: dict[int, frozenset[Atom]]) -> int:
    """Groundings applicable in a node of ``graph`` that realise none of its observed edges
    (the transitions a partial model adds; the ASP search minimises them first)."""
    from bop_core.planning.state_space import ground_operators

    operators = ground_operators(domain, objects)
    observed: dict[int, set[tuple[str, frozenset[Atom]]]] = {}
    for e in graph.edges:
        if e.target in states:
            observed.setdefault(e.source, set()).add((pddl_identifier(e.label),
                                                      states[e.target]))
    count = 0
    for node, state in states.items():
        seen = observed.get(node, set())
        for op in operators:
            if op.pre <= state and (op.action.name, (state - op.delete) | op.add) not in seen:
                count += 1
    return count


def simplify_domain(domain: Domain, graphs: Sequence[TransitionGraph],
                    states: dict[str, dict[int, frozenset[Atom]]],
                    objects: dict[str, list[str]], partial: bool,
                    partial_names: frozenset[str] | set[str] = frozenset()) -> Domain:
    """Drop preconditions and inequalities the graphs do not need.

    The optimiser may stop before the smallest model; every literal whose removal still
    lets the verifier regenerate every graph (with the same node valuations) is removed,
    one at a time, in a fixed order, so the result is deterministic. For partial graphs a
    literal also stays when dropping it would add unobserved transitions (the search's
    first objective).
    """
    open_graphs = [g for g in graphs if partial or g.name in partial_names]

    def added(candidate: Domain) -> int:
        return sum(unobserved_transitions(candidate, g, objects[g.name], states[g.name])
                   for g in open_graphs)

    baseline = added(domain) if open_graphs else 0

    def explains(candidate: Domain) -> bool:
        # a candidate that reaches more states than the graph has is wrong: stop early
        return all(verify_abstraction(g, candidate, objects[g.name], states[g.name],
                                      partial=partial or g.name in partial_names,
                                      max_states=len(g.nodes) + 1).ok
                   for g in graphs) and (not open_graphs or added(candidate) <= baseline)

    current = domain
    for index in range(len(domain.actions)):
        for field_name in ("preconditions", "inequalities"):
            position = 0
            while position < len(getattr(current.actions[index], field_name)):
                action = current.actions[index]
                items = getattr(action, field_name)
                if field_name == "preconditions" and items[position] in action.del_effects:
                    position += 1  # deletes stay preconditions (well-formed STRIPS)
                    continue
                trimmed = action.model_copy(
                    update={field_name: items[:position] + items[position + 1:]})
                actions = list(current.actions)
                actions[index] = trimmed
                candidate = current.model_copy(update={"actions": tuple(actions)})
                if explains(candidate):
                    current = candidate
                else:
                    position += 1
    return current


class ASPAbstractionSolver:
    """Learn a lifted STRIPS domain from labelled graphs with clingo (an AbstractionSolver).

    ``call_time_s``: time for one configuration to find a first model (or be refuted);
    ``optimize_time_s``: time spent improving a found model; ``threads``: clingo threads
    (default 2, or 1 per worker with several ``workers``, or 1 with ``conflicts_per_s``);
    ``workers``: processes that solve tiers at once (:mod:`~bop_core.abstraction.tier_pool`;
    1: tiers are solved one at a time in this process); ``conflicts_per_s``: slices of
    joint tiers are counted in clasp conflicts, this many per second of slice (and of
    ``optimize_time_s``), instead of wall-clock seconds, so that with ``threads=1`` the
    search takes the same path on a fast host and a slow one (the wall-clock limits stay,
    four times as long plus a second, as a guard; None, the default: wall-clock slices);
    ``max_ground_size``: tiers whose estimated ground program (edges x groundings x ground
    atoms) is larger are skipped, which keeps memory bounded (an estimate of 1.4e6 took
    about 3 GiB here); ``budget_growth``: factor by which the cost budget of the tier
    schedule grows per pass (larger: fewer, wider passes); ``max_split_labels``,
    ``split_from_arity``: with up to this many labels, tiers whose arity bound ``k`` is at
    least ``split_from_arity`` also come with per-label bounds (some labels ``k - 1``);
    ``extra_objects``: a further learning graph (a ball of a refuting graph) may have up
    to this many objects more than the leading graph's tier bound (1: a larger instance
    of the family adds an entity; each extra object multiplies the ball's groundings,
    blocks3ops' right tier took 21 s with 3 extra and 2.8 s with 1); ``defer_passes``:
    tiers above the object cap (:meth:`_object_cap`), or below the object floor (a whole
    refuting graph that leads: more objects than the model refuted on the smaller graph,
    :meth:`_learn_from_refutation`), have their cost multiplied by
    ``budget_growth ** defer_passes``, so they come that many passes later;
    ``cegar_from_arity``: tiers in which some label has at least this many parameters are
    searched by :class:`~bop_core.abstraction.cegar.CegarProgram` (schemas proposed on
    the ``cegar_radius`` ball around node 0 of the leading graph, checked on the learning
    graphs under assumptions, unsatisfiable cores as nogoods) instead of one joint
    program (None, the default: never; hanoi1op_3x2's 5-object 3-predicate arity-3 tier
    gets a model in 9-11 s instead of 20-60 s, but forklift's 2-object arity-2 tier in
    none within 30 s, against 0.5 s jointly); ``param_symmetry``: the joint program also
    breaks parameter symmetry (``strips.lp``; off by default, see there);
    ``effective_adds``: only models whose ground add effects are false before every
    observed transition (every effect is a change; ``strips.lp``, off by default, see
    there for the figures); ``check_graph_ratio``: a verification graph that refutes a
    model, with at most this many times the edges of the learning graphs together, does
    not join the learning set as growing balls; instead every later complete-mode tier is a
    :class:`~bop_core.abstraction.cegar.CegarProgram` whose proposer is the joint program
    of the learning graphs and whose checker adds all of each such graph (0: never).
    hanoi1op (78 edges against 24) gets its generalising 2-predicate model this way:
    with the tier pinned (5 objects, 2 predicates, arity 3) in 73 and 98 s against 118
    and 142 s from balls (two runs each); blocks3ops_4 (240 edges against 30) is learned
    from in balls: checked whole, the family missed 120 s.
    """

    name = "asp"

    def __init__(self, call_time_s: float = 5.0, optimize_time_s: float = 4.0,
                 threads: int | None = None, max_objects: int = 14, max_predicates: int = 7,
                 max_action_arity: int = 3, domain_name: str = "learned",
                 max_ground_size: float = 6e5, budget_growth: float = 4.0,
                 max_split_labels: int = 3, split_from_arity: int = 3,
                 extra_objects: int = 1, defer_passes: int = 2,
                 cegar_from_arity: int | None = None, cegar_radius: int = 1,
                 param_symmetry: bool = False, check_graph_ratio: float = 4.0,
                 effective_adds: bool = False, workers: int = 1,
                 conflicts_per_s: float | None = None):
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self.call_time_s = call_time_s
        self.optimize_time_s = optimize_time_s
        # (two clingo threads in this process; one per worker when there are several, and
        # one with conflict budgets: clasp's threads race, so two would not repeat a search)
        self.threads = threads if threads is not None else \
            (2 if workers == 1 and conflicts_per_s is None else 1)
        self.max_objects = max_objects
        self.max_predicates = max_predicates
        self.max_action_arity = max_action_arity
        self.domain_name = domain_name
        self.max_ground_size = max_ground_size
        self.budget_growth = budget_growth
        self.max_split_labels = max_split_labels
        self.split_from_arity = split_from_arity
        self.extra_objects = extra_objects
        self.defer_passes = defer_passes
        self.cegar_from_arity = cegar_from_arity
        self.cegar_radius = cegar_radius
        self.param_symmetry = param_symmetry
        self.check_graph_ratio = check_graph_ratio
        self.effective_adds = effective_adds
        self.workers = workers
        self.conflicts_per_s = conflicts_per_s
        self._check_graphs: list[TransitionGraph] = []
        self._pending: list[TransitionGraph] = []
        self._refuted_objects: dict[str, int] = {}
        self._refuted_shape: dict[str, tuple[int, tuple[int, ...]]] = {}
        self._retry: dict[str, SearchConfig] = {}
        self._object_floor: dict[str, int] = {}
        self._ball_degrees: dict[str, dict[tuple[int, str], int]] = {}
        self._timed_out = False

    # ------------------------------------------------------------------ public API
    def solve(self, graphs: list[TransitionGraph], bounds: AbstractionBounds | None = None,
              time_limit_s: float | None = 120.0, progress: Progress | None = None, *,
              verify_graphs: Sequence[TransitionGraph] = (),
              assume_complete: bool | None = None,
              hints: Mapping[str, EntityHints] | None = None) -> Abstraction:
        """Find and verify a model of ``graphs``; also explain ``verify_graphs``.

        ``assume_complete``: True treats every graph as the full state space; False as
        partial (cover every observed edge, may add unobserved ones); None tries complete
        first and falls back to partial. ``hints`` (graph name -> :class:`EntityHints`, see
        :mod:`~bop_core.abstraction.hints`) pin a learning graph's objects to its entities
        (named after them) and bind each edge's first parameters to the entities its
        demonstrations acted on. Raises :class:`AbstractionError` with the tried bounds
        (and, when it can isolate them, the conflicting edges) if no model is found.
        """
        say = progress or (lambda _msg: None)
        bounds = bounds or AbstractionBounds()
        self._hints = dict(hints or {})
        unknown = sorted(set(self._hints) - {g.name for g in graphs})
        if unknown:
            raise AbstractionError(f"entity hints for graphs {unknown}, which are not among the "
                                   f"learning graphs {[g.name for g in graphs]}")
        if not graphs:
            raise AbstractionError("no graphs given to learn from")
        for g in (*graphs, *verify_graphs):
            check_graph(g)
        deadline = None if time_limit_s is None else time.perf_counter() + time_limit_s
        labels = sorted({lab for g in (*graphs, *verify_graphs) for lab in g.labels
                         if any(e.label == lab for e in g.edges)})
        learning = sorted(graphs, key=lambda g: (len(g.nodes), len(g.edges)))
        # balls around node 0 of refuting graphs: name -> (radius, nodes that keep the
        # completeness constraint)
        self._balls: dict[str, tuple[int, set[int]]] = {}
        # ball name -> out-degrees in the refuting graph of its boundary nodes
        self._ball_degrees: dict[str, dict[tuple[int, str], int]] = {}
        self._refuted: dict[tuple, set[SearchConfig]] = {}
        # leading graph name -> objects of the last model it learned that a larger graph
        # refuted (the object cap of the next search, _object_cap)
        self._refuted_objects = {}
        # leading graph name -> objects and per-label parameters (label order) of that
        # refuted model (_configs' refuted_shape)
        self._refuted_shape = {}
        # leading graph name -> the tier of that refuted model (_search tries it first)
        self._retry: dict[str, SearchConfig] = {}
        # graph name -> one more than the objects of the refuted model learned on a smaller
        # graph before this one led the learning set (_configs' object_floor)
        self._object_floor = {}
        pending = sorted(verify_graphs, key=lambda g: (len(g.nodes), len(g.edges)))
        self._pending = pending  # the search reads it (mutated in place below)
        # graphs that refuted a model: every complete-mode tier then checks its models on
        # them (_learn_from_refutation, _checking_program)
        self._check_graphs: list[TransitionGraph] = []
        tried: list[str] = []
        self._timed_out = False  # whether a search stopped at the time limit (_search)
        self._cover_labels(learning, pending, labels, tried, say)
        started = time.perf_counter()
        modes = [True, False] if assume_complete is None else [assume_complete]
        unreachable = sorted({n for g in learning for n in g.nodes
                              if n not in _reachable_from_root(g)})
        if unreachable and modes != [True]:
            # a complete model reaches only what node 0 reaches: these graphs are partial
            tried.append(f"nodes {unreachable[:10]} are not reachable from node 0: the graph "
                         "is treated as partial")
            modes = [False]
        while True:
            model, search_stats = None, {}
            for complete in modes:
                mode_deadline = deadline
                if len(modes) > 1 and complete and deadline is not None:
                    # leave most of the time to the partial fallback
                    mode_deadline = time.perf_counter() + 0.4 * (deadline - time.perf_counter())
                model, search_stats = self._search(learning, labels, bounds, complete,
                                                   mode_deadline, say, tried)
                if model is not None:
                    break
            if model is None:
                raise self._no_model_error(learning, labels, bounds, tried, say)
            # every learning graph must be regenerated by the model, and so must the
            # refuting graphs its tier checked it on (the model has their valuations too:
            # simplifying it on the learning graphs alone could lose what they need)
            # (every complete-mode tier checks them, numbered after the learning graphs)
            checked = self._check_graphs if search_stats["complete"] else []
            states, objects = self._learning_states(model, [*learning, *checked])
            model.domain = simplify_domain(model.domain, [*learning, *checked], states,
                                           objects, partial=not search_stats["complete"],
                                           partial_names=set(self._balls))
            failures = self._verify_all(model.domain, [*learning, *checked], states, objects,
                                        partial=not search_stats["complete"],
                                        partial_names=set(self._balls))
            if failures and search_stats["complete"] and False in modes:
                tried.append("complete model rejected by the verifier ("
                             + "; ".join(failures)[:300] + "); trying partial")
                say(tried[-1])
                modes = [False]
                continue
            if failures:
                raise AbstractionError(
                    "the solver's model did not pass the independent verifier: "
                    + "; ".join(failures), tried=tried)
            # verification graphs: find valuations with the model fixed
            refuted = None
            for g in pending:
                if g.name in states:
                    continue  # a checked refuting graph, verified above
                say(f"verifying the model on {g.name} ({len(g.nodes)} nodes)")
                # a larger instance has more entities, but not arbitrarily many more
                most = min(self.max_objects, 2 * max(len(o) for o in objects.values()) + 4)
                found = self.find_valuation(model.domain, labels, g, deadline=deadline,
                                            max_objects=most)
                if found is None and deadline is not None and time.perf_counter() >= deadline:
                    # out of time is not a refutation: say so instead of re-learning
                    tried.append(f"time limit reached while verifying the model on {g.name}")
                    raise AbstractionError(
                        f"time limit reached while verifying the model learned on "
                        f"{[x.name for x in learning]} on {g.name} ({len(g.nodes)} nodes); "
                        "raise the time limit", tried=tried)
                if found is None:
                    refuted = g
                    self._refuted_objects[learning[0].name] = len(objects[learning[0].name])
                    self._refuted_shape[learning[0].name] = (
                        len(objects[learning[0].name]), _label_parameters(model.domain, labels))
                    self._retry[learning[0].name] = SearchConfig(**search_stats["config"])
                    break
                states[g.name], objects[g.name] = found
            if refuted is None:
                break
            self._learn_from_refutation(refuted, learning, pending, tried, say)
        total = time.perf_counter() - started
        all_objects = max(objects.values(), key=len)
        groundings = {g.name: {f"{n} {lab} {m}": objs for (n, lab, m), objs in
                               model.edge_groundings.get(i, {}).items()}
                      for i, g in enumerate(learning, start=1)}
        stats = dict(search_stats, total_s=round(total, 3), tried=tried,
                     edge_groundings=groundings,
                     graph_objects=objects, learned_on=[g.name for g in learning],
                     verified_on=[g.name for g in (*learning, *pending)],
                     static_predicates=model.static_predicates)
        return Abstraction(domain=model.domain, objects=all_objects, node_states=states,
                           stats=stats, report_lines=list(tried))

    def _cover_labels(self, learning: list, pending: list, labels: Sequence[str],
                      tried: list[str], say: Progress) -> None:
        """Move verification graphs into the learning set, smallest first, until every
        label has an edge in it: a label without edges cannot be learned (any schema that
        is never applicable fits), and the first larger graph would refute it.

        A donor that shows every label alone leads the learning set and the graphs that
        lacked labels are verified instead (before the other verification graphs): the
        tiers are sized on the leading graph, and a joint solve is slower than one on the
        larger graph. Hinted learning graphs always stay."""
        def missing(graphs: Sequence[TransitionGraph]) -> set[str]:
            seen = {e.label for g in graphs for e in g.edges}
            return set(labels) - seen
        hinted = any(self._graph_hints(g.name) is not None for g in learning)
        while missing(learning):
            gaps = missing(learning)
            donor = next((g for g in pending if any(e.label in gaps for e in g.edges)), None)
            if donor is None:
                return
            pending.remove(donor)
            if not hinted and not missing([donor]):
                pending[:0] = learning
                tried.append(f"labels {sorted(gaps)} have no edges in the learning graphs; "
                             f"learning from {donor.name}, verifying on "
                             f"{[g.name for g in learning]}")
                learning[:] = [donor]
            else:
                learning.append(donor)
                tried.append(f"labels {sorted(gaps)} have no edges in the learning graphs; "
                             f"learning from {donor.name} too")
            say(tried[-1])

    def _learn_from_refutation(self, refuted: TransitionGraph, learning: list,
                               pending: list, tried: list[str], say: Progress) -> None:
        """Add a growing ball around node 0 of ``refuted`` to the learning set, or, when
        ``refuted`` has at most ``check_graph_ratio`` times the edges of the whole learning
        graphs and no ball of it is learned from, check every later tier's schemas on all
        of it (``_check_graphs``, :meth:`_checking_program`).

        Synthesis cost grows with the nodes of every learning graph, so the refuting graph
        first contributes only its neighbourhood of node 0 (interior nodes stay complete);
        each further refutation doubles the ball's radius, until the whole graph is learned
        from; then that graph leads the learning set and smaller whole graphs move back to
        verification.
        """
        previous = next((g for g in learning if g.name.startswith(refuted.name + "[r=")), None)
        # (compared with the whole learning graphs; a graph learned from in balls stays so)
        learned_edges = sum(len(g.edges) for g in learning if g.name not in self._balls)
        if previous is None and len(refuted.edges) <= self.check_graph_ratio * learned_edges \
                and all(g.name != refuted.name for g in self._check_graphs):
            self._check_graphs.append(refuted)
            tried.append(f"model refuted by {refuted.name}; from now on the schemas a tier "
                         f"proposes are checked on the learning graphs and all of "
                         f"{refuted.name} together")
            say(tried[-1])
            return
        # the radius doubles: each refutation costs a verification, so few, wide steps
        radius = 2 * self._balls[previous.name][0] if previous is not None else 1
        ball, interior = ball_subgraph(refuted, radius)
        if previous is not None:
            learning.remove(previous)
            del self._balls[previous.name]
            self._ball_degrees.pop(previous.name, None)
        if len(ball.nodes) >= len(refuted.nodes):
            # the whole graph leads the learning set (the tiers' object count is its own);
            # smaller whole graphs go back to be verified first: a joint solve is much
            # slower than one on the larger graph, and verifying a small graph is cheap
            pending.remove(refuted)
            # a larger instance of the family has more entities than a smaller one: tiers
            # with no more objects than the model refuted on the smaller graph are
            # deferred (blocks4ops_3 after 2 objects on blocks4ops_2: the 2-object tiers
            # are hard to refute and held up the 3-object model)
            before = self._refuted_objects.get(learning[0].name)
            if before is not None:
                self._object_floor[refuted.name] = before + 1
            smaller = [g for g in learning if g.name not in self._balls
                       and (len(g.nodes), len(g.edges)) < (len(refuted.nodes), len(refuted.edges))]
            learning[:] = [refuted] + [g for g in learning if g not in smaller]
            pending[:0] = smaller
            tried.append(f"model refuted by {refuted.name}; re-learning with all of it"
                         + (f", verifying on {[g.name for g in smaller]}" if smaller else ""))
        else:
            self._balls[ball.name] = (radius, interior)
            self._ball_degrees[ball.name] = boundary_degrees(refuted, ball, interior)
            learning.append(ball)
            tried.append(f"model refuted by {refuted.name}; re-learning with its "
                         f"{len(ball.nodes)} nodes within {radius} steps of node 0")
        say(tried[-1])

    # ------------------------------------------------------------------ outer loop
    def _configs(self, graph: TransitionGraph, bounds: AbstractionBounds,
                 skipped: list[str], edges: int | None = None, bound: int = 0,
                 hinted: bool = False, labels: Sequence[str] | None = None,
                 label_edges: Sequence[int] = (),
                 others: Sequence[tuple[TransitionGraph, int]] = (),
                 object_cap: int | None = None, object_floor: int = 0,
                 refuted_shape: tuple[int, Sequence[int]] | None = None
                 ) -> list[tuple[SearchConfig, float]]:
        """Every tier of upper bounds ``(n, p, k)`` that the graph does not rule out, with
        its search cost estimate, cheapest first; inside a tier the solver minimises.

        The cost is :func:`grounding_estimate` plus the distinct-valuation rules (node
        pairs x ground atoms), times ``p`` and the labels' mean ``k**3`` (predicate slots
        and parameter tuples multiply the schema choices; arity-3 tiers are slow to
        refute). Without hints, objects, predicates and arity vary independently
        (``1..max``), and besides a uniform arity bound ``k >= split_from_arity`` every
        nonempty proper subset of the ``labels`` may keep ``k`` while the others get
        ``k - 1`` (per-label arity tiers: a label with fewer parameters grounds far fewer
        tuples, n**k grows fast); with hints
        (objects pinned) a tier has ``n + 1`` predicate slots and one arity bound.
        Tiers the graph alone rules out (too few ground atoms to tell its nodes apart,
        fewer groundings than a label's out-degree, or an estimated ground program above
        ``max_ground_size``) are listed in ``skipped`` without a solver call. Tiers with
        more objects than ``object_cap`` or fewer than ``object_floor`` are deferred (cost
        times ``budget_growth ** defer_passes``), and so are, with ``refuted_shape`` (the
        objects and per-label parameters, in ``labels`` order, of a model a larger graph
        refuted), the tiers that give no label more parameters than that model had and
        have no more objects: they differ from its tier in predicates only, and a larger
        instance rarely asks for more predicates over the same parameters (blocks3ops: a
        2-parameter MOVE explains 3 blocks; 4 blocks need MOVE's third parameter, while
        the tiers with more predicates and two parameters are slow to refute).
        """
        max_n = bounds.num_objects or self.max_objects
        max_p = bounds.max_predicates or self.max_predicates
        max_k = self.max_action_arity if bounds.max_action_arity is None \
            else bounds.max_action_arity
        arity = bounds.max_predicate_arity
        degree = _max_out_degree(graph)
        labels = list(labels) if labels is not None else sorted(degree)
        needed = [degree.get(lab, 0) for lab in labels]
        bits = math.log2(max(len(graph.nodes), 1))
        ns = [bounds.num_objects] if bounds.num_objects is not None else range(1, max_n + 1)
        split = not hinted and 1 < len(labels) <= self.max_split_labels
        out: list[tuple[SearchConfig, float]] = []
        for n in ns:
            ps = [min(max_p, n + 1)] if hinted else range(1, max_p + 1)
            for p in ps:
                # an action with more parameters than there are objects repeats an object
                # in every grounding: unless the action arity bound is given (by the
                # caller, or from entity hints in _search), such tiers are left out. This
                # loses models in which one object plays several roles: gripper3ops_2x0
                # has one with 2 objects (each a room, a ball and a gripper), 4 predicates
                # and PICK/DROP of 3 parameters (`bop abstract --objects 2
                # --max-predicates 4 --max-action-arity 3`). Letting such tiers in by
                # default was tried: forklift then learns a 2-predicate model with
                # 3-parameter actions and blocks3ops/blocks4ops miss 120 s.
                top_k = max_k if bounds.max_action_arity is not None else min(max_k, max(n, 1))
                for k in range(min(1, max_k), top_k + 1):
                    vectors: list[tuple[int, ...]] = [()]
                    if split and k >= self.split_from_arity:
                        vectors += [tuple(k if i in keep else k - 1 for i in range(len(labels)))
                                    for size in range(1, len(labels))
                                    for keep in itertools.combinations(range(len(labels)),
                                                                       size)]
                    for vector in vectors:
                        config = SearchConfig(n, p, k, vector)
                        cost = self._tier_cost(graph, config, arity, bits, needed, skipped,
                                               edges or len(graph.edges), bound, label_edges,
                                               others)
                        if cost is not None and (object_cap is not None and n > object_cap
                                                 or n < object_floor
                                                 or _within_shape(config, refuted_shape)):
                            cost *= self.budget_growth ** self.defer_passes
                        if cost is not None:
                            out.append((config, cost))
        out.sort(key=lambda item: (item[1], item[0].objects, item[0].predicates))
        return out

    def _tier_cost(self, graph: TransitionGraph, config: SearchConfig, arity: int,
                   bits: float, needed: Sequence[int], skipped: list[str], edges: int,
                   bound: int, label_edges: Sequence[int],
                   others: Sequence[tuple[TransitionGraph, int]] = ()) -> float | None:
        """The cost estimate of one tier (see :meth:`_configs`), or None (and a line in
        ``skipped``) when the graph rules it out. ``others``: the further learning
        graphs and how many objects more than the leading graph's they may have."""
        n, p = max(config.objects, 1), config.predicates
        if p * n ** arity < bits:
            skipped.append(f"{config}: ruled out without solving: too few ground "
                           f"atoms to tell {len(graph.nodes)} nodes apart")
            return None
        if any(n ** config.arity_bound(i) < d for i, d in enumerate(needed)):
            skipped.append(f"{config}: ruled out without solving: fewer groundings "
                           "than a label's out-degree")
            return None
        size = grounding_estimate(edges, config, arity, bound_parameters=bound,
                                  nodes=len(graph.nodes), label_edges=label_edges)
        if size > self.max_ground_size:
            skipped.append(f"{config}: ruled out without solving: about {size:.1e} "
                           "ground constraints exceed max_ground_size")
            return None
        if others:
            # the order follows each learning graph's own program: its edges, nodes and
            # object bound (the leading graph's n plus its offset)
            size = 0.0
            for g, offset in ((graph, 0), *others):
                own = SearchConfig(n + offset, p, config.action_arity, config.label_arities)
                size += grounding_estimate(len(g.edges), own, arity, bound_parameters=bound,
                                           nodes=len(g.nodes))
                size += len(g.nodes) * (len(g.nodes) - 1) / 2 * p * (n + offset) ** arity
        else:
            # plus the distinct-valuation rules: node pairs x ground atoms
            pairs = len(graph.nodes) * (len(graph.nodes) - 1) / 2
            size += pairs * p * n ** arity
        arities = config.label_arities or (config.action_arity,)
        schema = sum(max(k, 1) ** 3 for k in arities) / len(arities)
        return size * p * schema

    def _object_cap(self, leading: TransitionGraph) -> int | None:
        """Objects of the leading graph above which tiers are deferred, or None.

        - While a larger graph waits for verification: one less than the leading graph's
          nodes. With as many objects as states a model can name every state by an
          object (hanoi1op_3x2: 9 objects, a static adjacency); it explains the small
          graph and no larger one, and refuting it on the larger graph is slow.
        - After a larger graph refuted a model learned with this leading graph: that
          model's object count. The optimum had that many objects; what the refutation
          asks for is more predicates or parameters, and tiers with many more objects
          ground for seconds each (blocks3ops: 6 and 13 objects before the right 3).
        - When a whole refuting graph leads after a model with ``m`` objects was refuted on
          a smaller instance: ``m + extra_objects``, the entities a larger instance adds
          (as for the balls of refuting graphs; with the object floor ``m + 1`` the
          tiers with exactly that many objects come first: blocks4ops_3 after 2 objects
          on blocks4ops_2 spent a pass on tiers of 4 to 14 objects before its 3-object
          model).
        """
        caps = []
        if leading.name in self._object_floor:
            caps.append(self._object_floor[leading.name] - 1 + self.extra_objects)
        if any(len(g.nodes) > len(leading.nodes) for g in self._pending):
            caps.append(len(leading.nodes) - 1)
        if leading.name in self._refuted_objects:
            caps.append(self._refuted_objects[leading.name])
        return min(caps) if caps else None

    @staticmethod
    def _frontier(configs: list[tuple[SearchConfig, float]], budget: float,
                  refuted: set[SearchConfig]) -> list[SearchConfig]:
        """The maximal tiers (componentwise) among those of cost <= ``budget``, refuted
        ones left out: a tier's models include those of every smaller tier."""
        inside = [c for c, cost in configs if cost <= budget]
        def dominated(c: SearchConfig) -> bool:
            return any(d != c and d.includes(c) for d in inside)
        return [c for c in inside if not dominated(c) and c not in refuted]

    def _search(self, learning: list[TransitionGraph], labels: list[str],
                bounds: AbstractionBounds, complete: bool, deadline: float | None,
                say: Progress, tried: list[str]) -> tuple[DecodedModel | None, dict]:
        mode = "complete" if complete else "partial"
        label_ids = {lab: k for k, lab in enumerate(labels, start=1)}
        skipped: list[str] = []
        first_hints = self._graph_hints(learning[0].name)
        if first_hints is not None and bounds.num_objects is None:
            bounds = bounds.model_copy(update={"num_objects": len(first_hints.entities)})
        if first_hints is not None and first_hints.edges and bounds.max_action_arity is None:
            # the hinted entities are the parameters a skill needs; more only on request
            longest = max(len(v) for v in first_hints.edges.values())
            bounds = bounds.model_copy(update={"max_action_arity": max(longest, 1)})
        bound = 0
        if first_hints is not None and first_hints.edges:
            bound = min(len(v) for v in first_hints.edges.values())
        label_edges = [sum(1 for g in learning for e in g.edges if e.label == lab)
                       for lab in labels]
        object_cap = self._object_cap(learning[0])
        configs = self._configs(learning[0], bounds, skipped,
                                edges=sum(len(g.edges) for g in learning), bound=bound,
                                hinted=first_hints is not None, labels=labels,
                                label_edges=label_edges,
                                others=[(g, 0 if bounds.num_objects or self._graph_hints(g.name)
                                         else self.extra_objects) for g in learning[1:]],
                                object_cap=object_cap,
                                object_floor=self._object_floor.get(learning[0].name, 0),
                                refuted_shape=self._refuted_shape.get(learning[0].name))
        tried.extend(f"{mode}: {reason}" for reason in skipped)
        if not configs:
            return None, {}
        # tiers proven unsatisfiable stay so while graphs only join the learning set (a
        # ball of a refuting graph, or a wider one: constraints only grow); they are kept
        # per mode, leading graph and bounds (tiers count the leading graph's objects)
        key = (complete, learning[0].name, bounds.model_dump_json())
        refuted: set[SearchConfig] = self._refuted.setdefault(key, set())
        if refuted:
            tried.append(f"{mode}: {len(refuted)} tiers refuted with {learning[0].name} "
                         "leading stay refuted")
            say(tried[-1])
        # grounded tiers that ran out of time, kept for the next pass to resume (learnt
        # nogoods and all) while their estimated size fits twice max_ground_size
        # (tier -> the worker that holds its program, its estimated size)
        grounded: dict[SearchConfig, tuple[int, float]] = {}
        # iterative deepening over a cost budget: pass j tries the maximal tiers of cost
        # <= budget_j (budget growing by budget_growth per pass from the cheapest tier's,
        # so few wide passes instead of many narrow ones) plus the timed-out tiers
        # still grounded, each for up to call_time_s * 2**(h-2) seconds (h: the earlier
        # passes in which a tier ran out of time) in rounds of doubling slices, cheapest
        # first
        budget, top = configs[0][1], configs[-1][1]
        cost_of = dict(configs)
        retry = self._retry.pop(learning[0].name, None)
        first_try = None
        # (not a tier above the object cap: its count of objects is the suspect one, as
        # for hanoi1op_3x2's one object per state, which a 3-node ball does not refute)
        if retry is not None and (retry not in cost_of or retry in refuted
                                  or self._implied(retry, refuted)
                                  or object_cap is not None and retry.objects > object_cap):
            retry = None
        # the grounded programs live in the pool's workers (tier_pool.py); closing it
        # stops a worker still solving when a model is found or the time is up
        with tier_pool(self.workers) as pool:
            hard_passes = 0  # passes in which some call ran out of time
            while True:
                frontier = self._frontier(configs, budget, refuted)
                todo = sorted(set(frontier) | {c for c in grounded if c not in refuted
                                               and not self._implied(c, refuted)},
                              key=lambda c: (cost_of[c], c.objects, c.predicates))
                if retry is not None:
                    # the tier of the model refuted with this leading graph goes first, once:
                    # on the wider learning set it is refuted or gives a model that fits the
                    # refuting graph's neighbourhood too (blocks3ops: a model of the 13-node
                    # ball's tier, refuted, and then the right one with the 49-node ball)
                    todo = [retry] + [c for c in todo if c != retry]
                    first_try, retry = retry, None
                if not todo and budget >= top:
                    break
                # the call time doubles with every pass in which a tier ran out of time, not
                # with every pass: the cheap passes that refute all their tiers in fractions
                # of a second would otherwise leave a pass of hard tiers 40 s per tier
                # (blocks4ops_3 leading: its fifth pass held four hard tiers for 50 s
                # before the pass with the easy 5-predicate tier came)
                call_time = self.call_time_s * 2.0 ** (hard_passes - 2)
                hard = False
                budget *= self.budget_growth
                # rounds inside the pass: every tier first gets a short slice, then the
                # timed-out ones (still grounded) are resumed with doubling slices until each
                # had call_time; so a hard tier ranked cheap delays the others by one slice
                # per round, not by a whole call_time (solve times are heavy-tailed)
                spent: dict[SearchConfig, float] = {}
                slice_s = min(call_time, self.call_time_s / 4)
                queue = todo
                while queue:
                    again: list[SearchConfig] = []
                    # the round's tiers not yet handed to a worker, in order; a tier whose
                    # program a worker keeps goes to that worker (resumed), any other tier to
                    # the first idle one; with one worker this is the sequential order
                    waiting = list(queue)
                    running: dict[int, tuple[bool, float]] = {}  # worker -> (resumed, size)
                    while waiting or running:
                        for worker in pool.idle():
                            config = self._next_tier(waiting, worker, grounded, refuted)
                            if config is None:
                                continue
                            remaining = None if deadline is None \
                                else deadline - time.perf_counter()
                            if remaining is not None and remaining <= 0.5:
                                self._timed_out = True
                                tried.append(f"{mode}: stopped before {config} (time limit)")
                                say(tried[-1])
                                return None, {}
                            limit = min(slice_s, call_time - spent.get(config, 0.0))
                            if config == first_try:
                                # the retried tier's one long slice (blocks3ops' right tier on
                                # the 49-node ball: a first model after 2.4 to 9 s)
                                limit = 2 * self.call_time_s
                                first_try = None
                            limit = limit if remaining is None else min(limit, remaining)
                            # the optimisation of a found model ends with the time limit too
                            optimize, total = self.optimize_time_s, remaining
                            if len(configs) == 1 and remaining is not None:
                                # one tier (e.g. pinned by hints): no restarts, and the time
                                # left optimises the model (sparse partial graphs need it)
                                limit = optimize = total = remaining
                            resumed = config in grounded
                            say(f"{mode}: {'resuming' if resumed else 'trying'} {config} for up "
                                f"to {limit:.0f} s" + (f" (worker {worker})" if pool.size > 1
                                                       else ""))
                            if resumed:
                                recipe, (_, size) = None, grounded.pop(config)
                            else:
                                recipe, size = self._tier_recipe(config, learning, labels, bounds,
                                                                 complete, label_ids, label_edges,
                                                                 mode, say)
                            running[worker] = (resumed, size)
                            pool.submit(worker, config, recipe,
                                        self._solve_call(labels, limit, optimize, total))
                        if not running:
                            break  # every waiting tier was refuted meanwhile
                        worker, config, out = pool.collect()
                        resumed, size = running.pop(worker)
                        spent[config] = spent.get(config, 0.0) + self._slice_spent(out)
                        how = "(resumed)" if resumed else f"(grounding {out.ground_s:.2f} s)"
                        tried.append(f"{mode}: {config}: {out.status} in {out.seconds:.2f} s {how}")
                        say(tried[-1])
                        hard = hard or out.status == "unknown"
                        if out.status == "unknown" and not self._implied(config, refuted) and \
                                sum(v for _, v in grounded.values()) + size <= \
                                2 * self.max_ground_size:
                            grounded[config] = (worker, size)
                            if spent[config] < call_time - 0.1:
                                again.append(config)  # resumed later in this pass
                        else:
                            pool.drop(worker, config)
                        if out.status == "unsat":
                            refuted.add(config)
                            for other in [c for c in grounded if self._implied(c, refuted)]:
                                pool.drop(grounded.pop(other)[0], other)
                        elif out.status == "sat":
                            self._name_objects(out.model, learning)
                            stats = {"complete": complete, "config": config.__dict__,
                                     "first_model_s": round(out.first_model_s or 0.0, 3),
                                     "best_model_s": round(out.best_model_s or 0.0, 3),
                                     "optimum_proven": out.optimum_proven, "cost": out.model.cost,
                                     "unobserved_transitions": out.model.unobserved,
                                     "ground_s": round(out.ground_s, 3)}
                            return out.model, stats
                    queue, slice_s = again, slice_s * 2
                hard_passes += hard
            return None, {}

    def _checking_program(self, config: SearchConfig, learning: list[TransitionGraph],
                          label_ids: Mapping[str, int], programs: list[str]
                          ) -> TierRecipe:
        """A tier searched once a larger graph has refuted a model (``_check_graphs``):
        the joint program of the learning graphs proposes schemas, and a checker over the
        learning graphs and all of every refuting graph (up to ``extra_objects`` more
        objects than the tier's bound) completes them under assumptions; the core of a
        failed check is a nogood of the proposer. The refuting graphs stay whole:
        hanoi1op_3x3's balls of 5 and 11 nodes accept schemas that all of it refutes."""
        checks: list[str] = []
        for i, g in enumerate(self._check_graphs, start=len(learning) + 1):
            rng = (1, config.objects + self.extra_objects)
            checks += graph_facts(GraphFacts(g, i, None, rng), dict(label_ids))
        return TierRecipe("cegar", tuple(programs), tuple(programs + checks), self.threads)

    def _solve_call(self, labels: Sequence[str], limit: float, optimize: float,
                    total: float | None) -> SolveCall:
        """The limits of one tier slice: wall-clock seconds, or with ``conflicts_per_s``
        conflict budgets (wall-clock limits four times as long plus a second only guard
        them: a busy or slow host must not end a slice before its budget)."""
        if self.conflicts_per_s is None:
            return SolveCall(tuple(labels), limit, optimize, self.domain_name, total)
        return SolveCall(tuple(labels), 4 * limit + 1, 4 * optimize + 1, self.domain_name,
                         total, conflicts=int(limit * self.conflicts_per_s),
                         optimize_conflicts=int(optimize * self.conflicts_per_s))

    def _slice_spent(self, out: CallOutcome) -> float:
        """The seconds of slice a call used: its conflicts at ``conflicts_per_s`` when
        counted (joint tiers), else its wall-clock seconds."""
        if self.conflicts_per_s is not None and out.conflicts:
            return out.conflicts / self.conflicts_per_s
        return out.seconds

    def _next_tier(self, waiting: list[SearchConfig], worker: int,
                   grounded: Mapping[SearchConfig, tuple[int, float]],
                   refuted: set[SearchConfig]) -> SearchConfig | None:
        """Take from ``waiting`` the first tier ``worker`` can solve: not refuted (those
        are removed), and either held by ``worker`` (resumed) or held by no worker."""
        for config in list(waiting):
            if config in refuted or self._implied(config, refuted):
                waiting.remove(config)
                continue
            owner = grounded.get(config, (worker, 0.0))[0]
            if owner == worker:
                waiting.remove(config)
                return config
        return None

    def _tier_recipe(self, config: SearchConfig, learning: list[TransitionGraph],
                     labels: list[str], bounds: AbstractionBounds, complete: bool,
                     label_ids: Mapping[str, int], label_edges: Sequence[int], mode: str,
                     say: Progress) -> tuple[TierRecipe, float]:
        """The program of a tier (joint, CEGAR, or checking once a larger graph refuted a
        model) and its estimated ground size (the memory bound of kept programs)."""
        programs = bound_facts(labels, config.predicates,
                               config.predicate_arity(bounds.max_predicate_arity),
                               config.action_arity, config.label_arities)
        for i, g in enumerate(learning, start=1):
            rng = (config.objects, config.objects) if bounds.num_objects else \
                (1, config.objects + (0 if i == 1 else self.extra_objects))
            complete_nodes = (self._balls[g.name][1] if g.name in self._balls
                              else None) if complete else set()
            graph_hints = self._graph_hints(g.name)
            if graph_hints is not None:
                rng = (len(graph_hints.entities), len(graph_hints.entities))
                programs += hint_facts(i, graph_hints, label_ids)
            degrees = self._ball_degrees.get(g.name, {}) if complete else {}
            programs += graph_facts(GraphFacts(g, i, complete_nodes, rng, degrees), label_ids)
        if bounds.max_static_predicates is not None:
            programs.append(f":- #count {{ P : static(P) }} > {bounds.max_static_predicates}.")
        if self.param_symmetry:
            programs.append("param_symmetry.")
        programs += self._model_class_facts()
        if complete and self._check_graphs:
            recipe = self._checking_program(config, learning, label_ids, programs)
        elif self._use_cegar(config, learning, complete):
            proposer = self._proposer_programs(config, learning[0], labels, bounds, label_ids)
            recipe = TierRecipe("cegar", tuple(proposer), tuple(programs), self.threads)
            say(f"{mode}: {config}: schemas proposed on the {self.cegar_radius}-step ball "
                f"of {learning[0].name}, checked on the learning graphs")
        else:
            recipe = TierRecipe("joint", tuple(programs), threads=self.threads)
        arity = config.predicate_arity(bounds.max_predicate_arity)
        size = grounding_estimate(sum(len(g.edges) for g in learning), config, arity,
                                  nodes=sum(len(g.nodes) for g in learning),
                                  label_edges=label_edges)
        # a checking tier's checker grounds each refuting graph as well
        wider = SearchConfig(config.objects + self.extra_objects, config.predicates,
                             config.action_arity, config.label_arities)
        for g in self._check_graphs if complete else ():
            size += grounding_estimate(len(g.edges), wider, arity, nodes=len(g.nodes))
        return recipe, size

    def _use_cegar(self, config: SearchConfig, learning: Sequence[TransitionGraph],
                   complete: bool) -> bool:
        """Whether ``config`` is searched by :class:`CegarProgram` (schemas proposed on a
        ball of the leading graph, checked on the learning set) instead of one joint
        program: complete mode, no entity hints, some label with at least
        ``cegar_from_arity`` parameters, and a leading whole graph larger than its ball."""
        if self.cegar_from_arity is None or not complete:
            return False
        widest = max(config.label_arities) if config.label_arities else config.action_arity
        if widest < self.cegar_from_arity:
            return False
        if any(self._graph_hints(g.name) is not None for g in learning):
            return False
        leading = learning[0]
        if leading.name in self._balls:
            return False
        ball, _ = ball_subgraph(leading, self.cegar_radius)
        return len(ball.nodes) < len(leading.nodes)

    def _proposer_programs(self, config: SearchConfig, leading: TransitionGraph,
                           labels: Sequence[str], bounds: AbstractionBounds,
                           label_ids: Mapping[str, int]) -> list[str]:
        """The facts of a CEGAR tier's schema proposer: the tier's bounds and the ball of
        ``cegar_radius`` around node 0 of the leading graph (instance 1, with the leading
        graph's object range; boundary nodes keep their out-degrees)."""
        programs = bound_facts(labels, config.predicates,
                               config.predicate_arity(bounds.max_predicate_arity),
                               config.action_arity, config.label_arities)
        rng = (config.objects, config.objects) if bounds.num_objects else (1, config.objects)
        ball, interior = ball_subgraph(leading, self.cegar_radius)
        programs += graph_facts(GraphFacts(ball, 1, interior, rng,
                                           boundary_degrees(leading, ball, interior)),
                                dict(label_ids))
        if bounds.max_static_predicates is not None:
            programs.append(f":- #count {{ P : static(P) }} > {bounds.max_static_predicates}.")
        return programs + ["param_symmetry."] + self._model_class_facts()

    def _model_class_facts(self) -> list[str]:
        """Facts that restrict the class of models every learning program searches."""
        return ["effective_adds."] if self.effective_adds else []

    @staticmethod
    def _implied(config: SearchConfig, refuted: set[SearchConfig]) -> bool:
        """Whether a refuted tier includes ``config`` (so ``config`` is refuted too)."""
        return any(r.includes(config) for r in refuted)

    # ------------------------------------------------------------------ entity hints
    def _graph_hints(self, name: str) -> EntityHints | None:
        """Hints of a learning graph; a ball of a refuting graph uses the graph's hints."""
        hints = getattr(self, "_hints", {})
        return hints.get(name) or hints.get(name.split("[r=", 1)[0])

    def _name_objects(self, model: DecodedModel, learning: list[TransitionGraph]) -> None:
        """Rename the objects ``o1..on`` of hinted graphs to their entity names, in place."""
        for i, g in enumerate(learning, start=1):
            graph_hints = self._graph_hints(g.name)
            if graph_hints is None or i not in model.objects:
                continue
            rename = {f"o{k}": e for k, e in enumerate(graph_hints.entities, start=1)}
            model.objects[i] = [rename.get(o, o) for o in model.objects[i]]
            model.node_states[i] = {
                n: frozenset(Atom(a.predicate, tuple(rename.get(x, x) for x in a.args))
                             for a in atoms)
                for n, atoms in model.node_states.get(i, {}).items()}
            model.edge_groundings[i] = {
                key: [rename.get(o, o) for o in objs]
                for key, objs in model.edge_groundings.get(i, {}).items()}

    # ------------------------------------------------------------------ verification
    @staticmethod
    def _learning_states(model: DecodedModel, learning: list[TransitionGraph]):
        # a node whose valuation is empty has no shown atoms: give it the empty state
        states = {g.name: {n: model.node_states.get(i, {}).get(n, frozenset())
                           for n in sorted(g.nodes)} for i, g in enumerate(learning, 1)}
        objects = {g.name: model.objects[i] for i, g in enumerate(learning, 1)}
        return states, objects

    @staticmethod
    def _verify_all(domain: Domain, graphs, states, objects, partial: bool,
                    partial_names: set[str] = frozenset()) -> list[str]:
        failures = []
        for g in graphs:
            result = verify_abstraction(g, domain, objects[g.name], states[g.name],
                                        partial=partial or g.name in partial_names)
            if not result.ok:
                failures.append(f"{g.name}: {result.reason}")
        return failures

    def find_valuation(self, domain: Domain, labels: Sequence[str], graph: TransitionGraph,
                       *, deadline: float | None = None, radius: int = 1,
                       max_candidates: int = 12, max_objects: int | None = None,
                       ) -> tuple[dict[int, frozenset[Atom]], list[str]] | None:
        """Objects and node valuations under which ``domain`` regenerates ``graph``.

        Candidate valuations of node 0 come from a fixed-model solve on the ball of
        ``radius`` around node 0; each is confirmed by exploring the model's state space
        and checking the isomorphism. Returns None when no object count up to
        ``max_objects`` works.
        """
        label_ids = {lab: k for k, lab in enumerate(labels, start=1)}
        degree = _max_out_degree(graph)
        max_k = max((len(a.parameters) for a in domain.actions), default=0)
        bits = math.log2(max(len(graph.nodes), 1))
        fluent_atoms = sum(1 for _ in domain.predicates)
        pred_arity = max((p.arity for p in domain.predicates), default=0)
        # growing balls: a refuted candidate widens the ball (more constraints, fewer
        # wrong root valuations); on the whole graph every solution is an explanation
        balls = []
        for r in range(radius, len(graph.nodes) + 1):
            sub, complete = ball_subgraph(graph, r)
            if not balls or len(sub.nodes) > len(balls[-1][0].nodes):
                balls.append((sub, complete))
            if len(sub.nodes) == len(graph.nodes):
                break
        per_ball = max(1, max_candidates // len(balls))
        most = max_objects or self.max_objects
        # the largest object count whose whole-graph program fits max_ground_size
        fit = max((n for n in range(1, most + 1)
                   if grounding_estimate(len(graph.edges),
                                         SearchConfig(n, len(domain.predicates), max_k),
                                         pred_arity) <= self.max_ground_size), default=0)
        n, ranged = 0, False
        while n < most:
            n += 1
            if any(n ** max_k < d for d in degree.values()) or \
                    fluent_atoms * n ** pred_arity < bits:
                continue
            config = SearchConfig(n, len(domain.predicates), max_k)
            if grounding_estimate(len(balls[0][0].edges), config, pred_arity) > \
                    self.max_ground_size:
                return None  # larger object counts only grow the program
            for index, (sub, complete) in enumerate(balls):
                if deadline is not None and time.perf_counter() > deadline:
                    return None
                if index > 0 and grounding_estimate(len(sub.edges), config, pred_arity) > \
                        self.max_ground_size:
                    break
                last = index == len(balls) - 1
                programs = bound_facts(labels, len(domain.predicates), 2, max_k)
                programs += graph_facts(GraphFacts(sub, 1, complete, (n, n),
                                                   boundary_degrees(graph, sub, complete)),
                                        label_ids)
                programs += fixed_model_facts(domain, labels)
                found, status = self._cegar_root(programs, labels, graph, domain, n,
                                                 max_candidates if last else per_ball,
                                                 deadline)
                if found is not None:
                    return found
                if status == "unsat" and last and n < fit and not ranged:
                    # the smaller balls did not refute this count, the whole graph did:
                    # one more solve on it refutes every larger count that fits (a wrong
                    # model fails them all; hanoi1op_3x3 and a 9-object model: 5.6 s for
                    # the counts 1..14 one by one, 2.2 s in one solve); tried once, as a
                    # valuation it finds or a timeout would recur for the next count
                    ranged = True
                    if self._no_valuation_between(domain, labels, graph, n + 1, fit,
                                                  deadline):
                        n = fit
                if status == "unsat":
                    break  # a ball's constraints are implied by the graph's: next n
        return None

    def _no_valuation_between(self, domain: Domain, labels: Sequence[str],
                              graph: TransitionGraph, fewest: int, most: int,
                              deadline: float | None) -> bool:
        """Whether a fixed-model solve on the whole of ``graph`` proves that no object
        count from ``fewest`` to ``most`` regenerates it (the objects are a prefix
        ``1..n`` with ``fewest <= n <= most``: one unsatisfiable program covers every
        count). At most ``call_time_s`` of solving (and not past ``deadline``); False
        when it finds a valuation or runs out of time."""
        limit = self.call_time_s
        if deadline is not None:
            limit = min(limit, deadline - time.perf_counter())
        if limit <= 0:
            return False
        label_ids = {lab: k for k, lab in enumerate(labels, start=1)}
        max_k = max((len(a.parameters) for a in domain.actions), default=0)
        programs = bound_facts(labels, len(domain.predicates), 2, max_k)
        programs += graph_facts(GraphFacts(graph, 1, None, (fewest, most)), label_ids)
        programs += fixed_model_facts(domain, labels)
        ctl = clingo.Control(["--opt-mode=ignore"])
        ctl.load(encoding_path("strips.lp"))
        ctl.load(encoding_path("fixed_model.lp"))
        ctl.add("base", [], "\n".join(programs))
        ctl.ground([("base", [])])
        with ctl.solve(async_=True) as handle:
            if not handle.wait(limit):
                handle.cancel()
                return False
            return bool(handle.get().unsatisfiable)

    def _cegar_root(self, programs, labels, graph, domain, n, max_candidates, deadline):
        """Root valuations of a fixed-model solve, confirmed by the verifier on ``graph``.

        Returns ``(valuations and objects, "found")``, or ``(None, status)`` with status
        "unsat" (no root valuation left), "exhausted" (``max_candidates`` refuted) or
        "timeout"."""
        ctl = clingo.Control(["--opt-mode=ignore"])
        ctl.load(encoding_path("strips.lp"))
        ctl.load(encoding_path("fixed_model.lp"))
        ctl.add("base", [], "\n".join(programs))
        ctl.ground([("base", [])])
        objects = [f"o{k}" for k in range(1, n + 1)]
        names = {k: name for name, k in predicate_slots(domain).items()}
        for attempt in range(max_candidates):
            if deadline is not None and time.perf_counter() > deadline:
                return None, "timeout"
            root: list = []

            def on_model(model: clingo.Model, root: list = root) -> None:
                # the root valuation, and the objects and arities it is decoded over
                root[:] = [s for s in model.symbols(shown=True)
                           if (s.name == "val" and s.arguments[1].number == 0)
                           or s.name in ("obj", "parity")]

            result = ctl.solve(on_model=on_model)
            if not result.satisfiable:
                return None, "unsat"
            decoded = decode_model(root, labels, domain.name, predicate_names=names)
            s0 = decoded.node_states.get(1, {}).get(0, frozenset())
            # a wrong root valuation may reach a huge state space: stop past the graph's size
            verdict = verify_abstraction(graph, domain, objects, {0: s0},
                                         max_states=len(graph.nodes) + 1)
            if verdict.ok:
                return (dict(verdict.valuations), objects), "found"
            # exclude this root valuation and re-solve on the same grounding
            chosen = {(s.arguments[2].number, s.arguments[3].number, s.arguments[4].number)
                      for s in root if s.name == "val"}
            body = ", ".join(f"val(1,0,{p},{a},{b})" for p, a, b in sorted(chosen)) or "#true"
            part = f"cut{attempt}"
            ctl.add(part, [], f":- {body}, #count {{ P,A,B : val(1,0,P,A,B) }} = {len(chosen)}.")
            ctl.ground([(part, [])])
        return None, "exhausted"

    # ------------------------------------------------------------------ diagnosis
    def _no_model_error(self, learning, labels, bounds, tried, say) -> AbstractionError:
        """Re-solve with droppable edges to name the transitions that do not fit."""
        say("no model found; diagnosing which edges conflict")
        label_ids = {lab: k for k, lab in enumerate(labels, start=1)}
        graph = learning[0]
        p = bounds.max_predicates or self.max_predicates
        k = self.max_action_arity if bounds.max_action_arity is None else bounds.max_action_arity
        n = bounds.num_objects or min(self.max_objects, max(2, len(graph.nodes)))
        while n > 2 and grounding_estimate(len(graph.edges), SearchConfig(n, p, k),
                                           bounds.max_predicate_arity) > self.max_ground_size:
            n -= 1  # keep the diagnosis within the same memory bound as the search
        programs = bound_facts(labels, p, bounds.max_predicate_arity, k)
        programs += graph_facts(GraphFacts(graph, 1, None, (1, n)), label_ids)
        programs += self._model_class_facts()
        out = _run_clingo(programs, [encoding_path("strips.lp"), encoding_path("soft_edges.lp")],
                          labels, self.call_time_s * 2, self.optimize_time_s * 2,
                          self.threads, self.domain_name)
        conflicts = [(a, labels[lab - 1], b) for _, a, b, lab in out.drops]
        what = (f"these edges cannot be explained together with the rest: {conflicts[:20]}"
                if conflicts else "the solver could not isolate conflicting edges in time")
        hint = (" With 3-parameter actions, pinned bounds and effective_adds=True "
                "(`bop abstract --effective-adds`) are often much faster."
                if self._timed_out and not self.effective_adds else "")
        return AbstractionError(
            f"no STRIPS model found for {[g.name for g in learning]} within the bounds "
            f"tried ({len(tried)} configurations; last: {tried[-1] if tried else 'none'}); "
            f"{what}. Check these transitions (annotation errors?) or raise the bounds / "
            f"time limit.{hint}", tried=tried, conflicts=conflicts)
