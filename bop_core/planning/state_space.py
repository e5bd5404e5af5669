"""The reachable state-transition graph of a STRIPS task, by breadth-first search.

The domain is grounded once over the task's objects (:func:`ground_operators`); ground
operators whose preconditions need an atom of a never-added predicate that is false
initially are dropped, since they can never fire. Breadth-first search from the initial
state then visits every reachable state. The result is a
:class:`~bop_core.graph.model.TransitionGraph` in the shape of the graphs the abstraction
is learned from: node 0 is the initial state, nodes are numbered in visiting order, edge
labels are action names, and there is one edge per distinct ``(source, action, target)``
(two groundings of one action that lead to the same state give one edge). Self-loops
(operators that do not change the state) are dropped unless asked for, as the benchmark
graphs have none.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import NamedTuple

from bop_core.errors import PlanningError
from bop_core.graph.model import GraphEdge, GraphNode, TransitionGraph
from bop_core.planning.model import Action, Atom, Domain, GroundAction, Problem, State

__all__ = [
    "GroundOperator",
    "forklift_state_graph",
    "ground_operators",
    "reachable_state_graph",
    "state_space",
    "state_space_from_files",
    "successor_states",
]

#: Default bound on the number of states a search may visit before it gives up.
DEFAULT_MAX_STATES = 200_000


class GroundOperator(NamedTuple):
    """A ground action with its precondition, add and delete sets.

    ``delete`` excludes atoms that are also added (the add wins, as in PDDL), so the
    successor of ``s`` is ``(s - delete) | add``.
    """

    action: GroundAction
    pre: frozenset[Atom]
    add: frozenset[Atom]
    delete: frozenset[Atom]


def _bind(atoms: Iterable[Atom], binding: dict[str, str]) -> frozenset[Atom]:
    return frozenset(Atom(a.predicate, tuple(binding.get(x, x) for x in a.args)) for a in atoms)


def _never_added(domain: Domain) -> set[str]:
    added = {a.predicate for action in domain.actions for a in action.add_effects}
    return {p.name for p in domain.predicates} - added


def _ground_action(action: Action, objects: Sequence[str], init: State | None,
                   fixed: set[str]) -> Iterator[GroundOperator]:
    for args, binding in action.groundings(objects):
        pre = _bind(action.preconditions, binding)
        if init is not None and any(a.predicate in fixed and a not in init for a in pre):
            continue
        add = _bind(action.add_effects, binding)
        delete = _bind(action.del_effects, binding) - add
        yield GroundOperator(GroundAction(action.name, args), pre, add, delete)


def ground_operators(domain: Domain, objects: Sequence[str],
                     init: State | None = None) -> list[GroundOperator]:
    """Every grounding of every action over ``objects`` that respects its inequalities.

    With ``init``, groundings that need a false atom of a predicate no action adds are
    dropped (they can never be applicable in a state reachable from ``init``).
    """
    fixed = _never_added(domain)
    ops: list[GroundOperator] = []
    for action in domain.actions:
        ops.extend(_ground_action(action, list(objects), init, fixed))
    return ops


def successor_states(operators: Sequence[GroundOperator], state: State
                     ) -> Iterator[tuple[GroundOperator, State]]:
    """Each operator applicable in ``state`` with the state it leads to."""
    for op in operators:
        if op.pre <= state:
            yield op, (state - op.delete) | op.add


def reachable_state_graph(domain: Domain, objects: Sequence[str], init: Iterable[Atom], *,
                          max_states: int = DEFAULT_MAX_STATES, name: str = "state-space",
                          keep_self_loops: bool = False
                          ) -> tuple[TransitionGraph, dict[int, State]]:
    """Breadth-first search of the states reachable from ``init``.

    Returns the graph (node 0 = ``init``) and the map node id -> state; with
    ``keep_self_loops`` an operator that leaves a state unchanged gives an edge. Raises
    :class:`PlanningError` if more than ``max_states`` states are reachable.
    """
    start = frozenset(init)
    operators = ground_operators(domain, objects, start)
    index: dict[State, int] = {start: 0}
    states: dict[int, State] = {0: start}
    edges: dict[tuple[int, str, int], None] = {}
    queue = deque([start])
    while queue:
        state = queue.popleft()
        source = index[state]
        for op, nxt in successor_states(operators, state):
            if nxt == state and not keep_self_loops:
                continue
            target = index.get(nxt)
            if target is None:
                if len(index) >= max_states:
                    raise PlanningError(
                        f"state space of {name!r} has more than {max_states} reachable states; "
                        "raise max_states or use fewer objects")
                target = len(index)
                index[nxt] = target
                states[target] = nxt
                queue.append(nxt)
            edges.setdefault((source, op.action.name, target), None)
    used = {label for _, label, _ in edges}
    labels = [a.name for a in domain.actions if a.name in used]
    graph = TransitionGraph(
        name=name,
        labels=labels,
        nodes={i: GraphNode(id=i) for i in states},
        edges=[GraphEdge(source=s, target=t, label=label) for s, label, t in edges],
    )
    return graph, states


def state_space(domain: Domain, problem: Problem, *, max_states: int = DEFAULT_MAX_STATES
                ) -> tuple[TransitionGraph, dict[int, State]]:
    """The reachable state graph of ``problem`` (its objects and initial state; the goal
    is ignored). The graph is named after the problem."""
    return reachable_state_graph(domain, problem.objects, problem.init,
                                 max_states=max_states, name=problem.name)


def state_space_from_files(domain_path: str | Path, problem_path: str | Path, *,
                           max_states: int = DEFAULT_MAX_STATES
                           ) -> tuple[TransitionGraph, dict[int, State]]:
    """:func:`state_space` of a domain file and a problem file."""
    from bop_core.planning.pddl_io import read_domain, read_problem

    domain = read_domain(domain_path)
    return state_space(domain, read_problem(problem_path, domain), max_states=max_states)


def forklift_state_graph() -> tuple[TransitionGraph, dict[int, State]]:
    """The 16-state graph of the shipped forklift task (2 pallets x 2 locations, paper
    section 6.1.2) with its node valuations over objects ``o1``..``o4``."""
    from bop_core.planning.domains import load_task

    domain, problem = load_task("forklift_2p2l")
    return state_space(domain, problem)
