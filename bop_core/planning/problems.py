"""Planning tasks ``T = <E, F, O, s0, sg>`` (paper eq. 15) from snapshots or from atoms.

Two ways to state a task over a learned domain (paper section 4.5.1):

- :func:`problem_from_nodes`: the user picks a start and a goal snapshot among the graph
  nodes seen in training. The initial state is every atom of the start node's valuation;
  the goal is the conjunction of every atom of the goal node's valuation (0-ary atoms
  included). Atoms false at the goal node are not required to be false (STRIPS goals are
  positive).
- :func:`problem_from_atoms`: the user writes the initial and goal atoms, as PDDL text
  (``"(at o1 o3)"``) or :class:`~bop_core.planning.model.Atom` records. Every atom is
  checked against the domain's predicates, their arities and the objects.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

from bop_core.errors import PDDLError
from bop_core.planning.model import Atom, Domain, Problem, State
from bop_core.planning.pddl_io import check_state, parse_ground_atom, to_pddl_name

__all__ = ["atoms_from_text", "problem_from_atoms", "problem_from_nodes"]


def atoms_from_text(items: Iterable[str | Atom], where: str) -> frozenset[Atom]:
    """Atoms from PDDL strings or records; ``where`` names the list in errors."""
    atoms: set[Atom] = set()
    for i, item in enumerate(items):
        if isinstance(item, Atom):
            atoms.add(item)
            continue
        try:
            atoms.add(parse_ground_atom(item))
        except PDDLError as exc:
            raise PDDLError(f"{where}, item {i}: {exc}") from None
    return frozenset(atoms)


def _resolve_case(atoms: frozenset[Atom], domain: Domain, objects: Sequence[str]
                  ) -> frozenset[Atom]:
    """Map names written in another case to the declared spelling (PDDL is
    case-insensitive); unknown names are left for :func:`check_state` to report."""
    predicates = {p.name.lower(): p.name for p in domain.predicates}
    objs = {o.lower(): o for o in objects}
    return frozenset(Atom(predicates.get(a.predicate.lower(), a.predicate),
                          tuple(objs.get(x.lower(), x) for x in a.args)) for a in atoms)


def problem_from_atoms(domain: Domain, objects: Sequence[str], init: Iterable[str | Atom],
                       goal: Iterable[str | Atom], name: str = "task") -> Problem:
    """A problem from explicit atoms; raises :class:`PDDLError` naming the bad atom."""
    if len(set(objects)) != len(objects):
        raise PDDLError(f"objects contain duplicates: {list(objects)}")
    init_atoms = _resolve_case(atoms_from_text(init, "initial state"), domain, objects)
    goal_atoms = _resolve_case(atoms_from_text(goal, "goal"), domain, objects)
    check_state(domain, objects, init_atoms, "initial state")
    check_state(domain, objects, goal_atoms, "goal")
    return Problem(name=to_pddl_name(name), domain_name=domain.name, objects=tuple(objects),
                   init=init_atoms, goal=goal_atoms)


def problem_from_nodes(domain: Domain, objects: Sequence[str],
                       node_states: Mapping[int, State], start: int, goal: int,
                       name: str | None = None) -> Problem:
    """The task from graph node ``start`` to graph node ``goal`` (see the module docstring).

    Raises :class:`PDDLError` if a node has no valuation (the message lists the nodes that
    have one) or a valuation does not fit the domain.
    """
    for role, node in (("start", start), ("goal", goal)):
        if node not in node_states:
            raise PDDLError(f"{role} node {node} has no valuation; nodes with one: "
                            f"{sorted(node_states)}")
    init_atoms = frozenset(node_states[start])
    goal_atoms = frozenset(node_states[goal])
    check_state(domain, objects, init_atoms, f"start node {start}")
    check_state(domain, objects, goal_atoms, f"goal node {goal}")
    return Problem(name=to_pddl_name(name or f"node{start}_to_node{goal}"),
                   domain_name=domain.name,
                   objects=tuple(objects), init=init_atoms, goal=goal_atoms)
