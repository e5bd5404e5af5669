"""Typed records for STRIPS/PDDL domains, problems and plans.

Conventions:

- An :class:`Atom` is a predicate name with a tuple of arguments. In an action schema the
  arguments are parameter names (``"?x1"``); in a state they are object names (``"o1"``).
  ``str(atom)`` is PDDL syntax, ``"(at o1 o2)"``; ``"(free)"`` for arity 0.
- A state is a ``frozenset[Atom]`` of the ground atoms that hold (closed-world).
- Actions are untyped STRIPS with positive preconditions, add and delete effects and
  pairwise parameter inequalities (``(not (= ?x1 ?x2))`` in PDDL).
  When an atom is both deleted and added, the add wins (PDDL semantics).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator
from typing import NamedTuple

from pydantic import BaseModel, ConfigDict, Field, field_validator

from bop_core.errors import PDDLError


class Atom(NamedTuple):
    """A predicate applied to arguments; hashable, cheap, ordered."""

    predicate: str
    args: tuple[str, ...] = ()

    def __str__(self) -> str:
        return "(" + " ".join((self.predicate, *self.args)) + ")"

    @classmethod
    def parse(cls, text: str) -> Atom:
        """Parse ``"(at o1 o2)"`` (PDDL syntax, parentheses optional)."""
        body = text.strip()
        if body.startswith("(") and body.endswith(")"):
            body = body[1:-1]
        parts = body.split()
        if not parts or "(" in body or ")" in body:
            raise PDDLError(f"not a ground atom: {text!r}; expected e.g. '(at o1 o2)'")
        return cls(parts[0].lower(), tuple(p.lower() for p in parts[1:]))


State = frozenset[Atom]


class Predicate(BaseModel):
    """A predicate symbol with its arity (0, 1 or 2 for learned domains)."""

    model_config = ConfigDict(frozen=True)
    name: str
    arity: int = Field(ge=0)


class GroundAction(NamedTuple):
    """An action name bound to objects, e.g. ``move(o1, o2)``."""

    name: str
    args: tuple[str, ...] = ()

    def __str__(self) -> str:
        return "(" + " ".join((self.name, *self.args)) + ")"


class Action(BaseModel):
    """A lifted STRIPS action schema."""

    model_config = ConfigDict(frozen=True)
    name: str
    parameters: tuple[str, ...] = ()
    preconditions: tuple[Atom, ...] = ()
    add_effects: tuple[Atom, ...] = ()
    del_effects: tuple[Atom, ...] = ()
    inequalities: tuple[tuple[str, str], ...] = ()

    @field_validator("parameters")
    @classmethod
    def _params_are_variables(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for p in value:
            if not p.startswith("?"):
                raise ValueError(f"parameter {p!r} must start with '?'")
        if len(set(value)) != len(value):
            raise ValueError(f"duplicate parameters in {value}")
        return value

    def groundings(self, objects: Iterable[str]) -> Iterator[tuple[tuple[str, ...], dict]]:
        """Yield ``(args, binding)`` for every assignment respecting the inequalities."""
        objs = list(objects)
        for args in itertools.product(objs, repeat=len(self.parameters)):
            binding = dict(zip(self.parameters, args, strict=True))
            if all(binding[a] != binding[b] for a, b in self.inequalities):
                yield args, binding

    @staticmethod
    def _bind(atoms: Iterable[Atom], binding: dict) -> frozenset[Atom]:
        return frozenset(Atom(a.predicate, tuple(binding.get(x, x) for x in a.args)) for a in atoms)

    def apply(self, state: State, binding: dict) -> State | None:
        """Successor of ``state`` under this action bound by ``binding``; None if inapplicable."""
        if not self._bind(self.preconditions, binding) <= state:
            return None
        removed = self._bind(self.del_effects, binding)
        return (state - removed) | self._bind(self.add_effects, binding)


class Domain(BaseModel):
    """A lifted, untyped STRIPS domain."""

    model_config = ConfigDict(frozen=True)
    name: str = "learned"
    predicates: tuple[Predicate, ...] = ()
    actions: tuple[Action, ...] = ()

    def action(self, name: str) -> Action:
        for a in self.actions:
            if a.name == name:
                return a
        raise PDDLError(f"domain {self.name!r} has no action {name!r}; "
                        f"it has {[a.name for a in self.actions]}")

    def successors(self, state: State, objects: Iterable[str]
                   ) -> Iterator[tuple[GroundAction, State]]:
        """Every applicable ground action in ``state`` with its successor state."""
        objs = list(objects)
        for action in self.actions:
            for args, binding in action.groundings(objs):
                nxt = action.apply(state, binding)
                if nxt is not None:
                    yield GroundAction(action.name, args), nxt


class Problem(BaseModel):
    """A planning task over a domain: objects, initial state and a conjunctive goal."""

    model_config = ConfigDict(frozen=True)
    name: str = "task"
    domain_name: str = "learned"
    objects: tuple[str, ...] = ()
    init: frozenset[Atom] = frozenset()
    goal: frozenset[Atom] = frozenset()


class Plan(BaseModel):
    """A sequence of ground actions plus the planner's search statistics."""

    steps: list[GroundAction] = []
    cost: float = 0.0
    planner: str = ""
    stats: dict[str, float | int | str] = {}

    def __len__(self) -> int:
        return len(self.steps)

    def to_text(self) -> str:
        """The plan in the IPC plan-file format, one ``(action args)`` per line."""
        lines = [str(s) for s in self.steps]
        lines.append(f"; cost = {self.cost:g} ({self.planner or 'unknown planner'})")
        return "\n".join(lines) + "\n"
