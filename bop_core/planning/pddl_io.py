"""PDDL text for untyped STRIPS domains and problems: writer, parser, node-state files.

What is supported (exactly what :mod:`bop_core.planning.model` can represent):

- requirements ``:strips``, ``:equality`` and ``:negative-preconditions`` (the last only
  as written by other tools; negative literals other than inequalities are rejected);
- predicates of any arity, 0-ary included (``(free_forklift)``);
- actions with untyped ``:parameters``, a conjunction of positive atoms and parameter
  inequalities ``(not (= ?a ?b))`` as ``:precondition``, and a conjunction of atoms and
  negated atoms as ``:effect``;
- problems with untyped ``:objects``, a ground ``:init`` and a conjunctive positive
  ``:goal``.

Anything else (typing, constants, numeric fluents, conditional or quantified effects,
disjunctions, negative goals, ...) raises :class:`~bop_core.errors.PDDLError` naming the
feature, the file and the line. PDDL is case-insensitive: keywords are matched in any case,
and a name used in a different case from its declaration is mapped to the declared spelling,
so ``parse_domain(write_domain(d)) == d`` and ``parse_problem(write_problem(p), d) == p``.

The parser is a small s-expression reader of its own that keeps the line of every token.

Node-state files (``node_states.json``) store the valuation of every graph node that the
abstraction solver learned::

    {"objects": ["o1", "o2"], "nodes": {"0": ["(at o1 o2)", "(free)"], "1": [...]}}

Node ids are non-negative integers written as strings (JSON keys), atoms are PDDL text.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from bop_core.errors import PDDLError
from bop_core.fileio import atomic_write_text
from bop_core.planning.model import Action, Atom, Domain, Predicate, Problem, State

__all__ = [
    "SExpr",
    "Symbol",
    "check_domain",
    "check_state",
    "node_states_from_json",
    "node_states_to_json",
    "parse_ground_atom",
    "parse_domain",
    "parse_problem",
    "parse_sexpr",
    "read_domain",
    "read_node_states",
    "read_problem",
    "save_domain",
    "save_problem",
    "to_pddl_name",
    "write_domain",
    "write_node_states",
    "write_problem",
]

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]*$")
_VARIABLE = re.compile(r"^\?[A-Za-z][A-Za-z0-9_\-]*$")
#: Requirements this module understands; any other is named in an "unsupported" error.
SUPPORTED_REQUIREMENTS = (":strips", ":equality", ":negative-preconditions")
_UNSUPPORTED_SECTIONS = {
    ":types": "typing (':types')",
    ":constants": "domain constants (':constants')",
    ":functions": "numeric fluents (':functions')",
    ":derived": "derived predicates (':derived')",
    ":durative-action": "durative actions (':durative-action')",
    ":constraints": "trajectory constraints (':constraints')",
    ":metric": "plan metrics (':metric')",
    ":timed-initial-literals": "timed initial literals",
}
_UNSUPPORTED_CONNECTIVES = {
    "or": "disjunctive conditions ('or')",
    "imply": "implications ('imply')",
    "exists": "existential conditions ('exists')",
    "forall": "universal quantification ('forall')",
    "when": "conditional effects ('when')",
    "increase": "numeric effects ('increase')",
    "decrease": "numeric effects ('decrease')",
    "assign": "numeric effects ('assign')",
    "scale-up": "numeric effects ('scale-up')",
    "scale-down": "numeric effects ('scale-down')",
    ">": "numeric comparisons ('>')",
    "<": "numeric comparisons ('<')",
    ">=": "numeric comparisons ('>=')",
    "<=": "numeric comparisons ('<=')",
}


# --- s-expressions ----------------------------------------------------------------------


@dataclass(frozen=True)
class Symbol:
    """A bare token (name, ``?variable``, ``:keyword``, ``-`` or ``=``) and its 1-based line."""

    text: str
    line: int

    @property
    def key(self) -> str:
        """The token lower-cased, for case-insensitive keyword matching."""
        return self.text.lower()


@dataclass(frozen=True)
class SExpr:
    """A parenthesised list; ``line`` is the line of its opening parenthesis."""

    items: tuple[SExpr | Symbol, ...]
    line: int

    def head(self) -> str | None:
        """The first item lower-cased if it is a symbol, else None."""
        if self.items and isinstance(self.items[0], Symbol):
            return self.items[0].key
        return None


def _tokenize(text: str) -> list[tuple[str, int]]:
    tokens: list[tuple[str, int]] = []
    for line_no, raw in enumerate(text.splitlines(), start=1):
        line = raw.split(";", 1)[0]
        for piece in line.replace("(", " ( ").replace(")", " ) ").split():
            tokens.append((piece, line_no))
    return tokens


def parse_sexpr(text: str, source: str = "<string>") -> SExpr:
    """Parse exactly one parenthesised expression (``;`` starts a comment).

    Raises :class:`PDDLError` with the line on unbalanced parentheses, an empty input or
    anything after the expression.
    """
    stack: list[tuple[list[SExpr | Symbol], int]] = []
    result: SExpr | None = None
    closed_on = 0
    for token, line in _tokenize(text):
        if result is not None:
            raise PDDLError(f"unexpected {token!r} after the end of the top-level expression, "
                            f"which was closed on line {closed_on} (unbalanced parentheses: "
                            "too many ')' there, or two definitions in one file?)",
                            source, line)
        if token == "(":
            stack.append(([], line))
        elif token == ")":
            if not stack:
                raise PDDLError("unbalanced parentheses: ')' without a matching '('", source, line)
            items, opened = stack.pop()
            expr = SExpr(tuple(items), opened)
            if stack:
                stack[-1][0].append(expr)
            else:
                result = expr
                closed_on = line
        else:
            if not stack:
                raise PDDLError(f"unexpected {token!r} outside parentheses; a PDDL file is one "
                                "'(define ...)' expression", source, line)
            stack[-1][0].append(Symbol(token, line))
    if stack:
        raise PDDLError("unbalanced parentheses: '(' opened here is never closed",
                        source, stack[-1][1])
    if result is None:
        raise PDDLError("empty input: expected '(define ...)'", source, 1)
    return result


# --- helpers shared by the domain and problem parsers -------------------------------------


def _expect_symbol(item: SExpr | Symbol, what: str, source: str) -> Symbol:
    if not isinstance(item, Symbol):
        raise PDDLError(f"expected {what}, found a parenthesised list", source, item.line)
    return item


def _expect_list(item: SExpr | Symbol, what: str, source: str) -> SExpr:
    if not isinstance(item, SExpr):
        raise PDDLError(f"expected {what} in parentheses, found {item.text!r}", source, item.line)
    return item


def _check_name(sym: Symbol, what: str, source: str) -> str:
    if not _NAME.match(sym.text):
        raise PDDLError(f"invalid {what} name {sym.text!r}: a PDDL name starts with a letter and "
                        "has only letters, digits, '-' and '_'", source, sym.line)
    return sym.text


def _reject_feature(feature: str, source: str, line: int) -> PDDLError:
    return PDDLError(f"unsupported PDDL feature: {feature}; only untyped STRIPS with "
                     "parameter inequalities is supported", source, line)


def _untyped_list(expr: SExpr, what: str, source: str, variables: bool) -> list[Symbol]:
    """Names of an untyped list; ``-`` (typing) is rejected."""
    names: list[Symbol] = []
    for item in expr.items:
        sym = _expect_symbol(item, what, source)
        if sym.text == "-":
            raise _reject_feature(f"typing ('- TYPE' in a {what} list)", source, sym.line)
        if variables:
            if not _VARIABLE.match(sym.text):
                raise PDDLError(f"invalid {what} {sym.text!r}: expected a variable like '?x'",
                                source, sym.line)
        else:
            _check_name(sym, what, source)
        names.append(sym)
    return names


def _define_header(expr: SExpr, kind: str, source: str) -> tuple[str, list[SExpr | Symbol]]:
    """Check ``(define (KIND NAME) ...)`` and return ``NAME`` and the sections."""
    if expr.head() != "define":
        raise PDDLError("expected '(define ...)' at the top level", source, expr.line)
    if len(expr.items) < 2:
        raise PDDLError(f"'(define ...)' lacks its '({kind} NAME)' header", source, expr.line)
    header = expr.items[1]
    if not isinstance(header, SExpr) or header.head() != kind or len(header.items) != 2:
        other = "problem" if kind == "domain" else "domain"
        if isinstance(header, SExpr) and header.head() == other:
            raise PDDLError(f"this is a {other} file, but a {kind} was expected", source,
                            header.line)
        raise PDDLError(f"expected '({kind} NAME)' after 'define'", source, header.line)
    name = _check_name(_expect_symbol(header.items[1], f"{kind} name", source), kind, source)
    return name, list(expr.items[2:])


def _section(item: SExpr | Symbol, source: str) -> tuple[str, SExpr]:
    sec = _expect_list(item, "a section like '(:predicates ...)'", source)
    head = sec.head()
    if head is None or not head.startswith(":"):
        raise PDDLError("expected a section like '(:predicates ...)' or '(:action ...)'",
                        source, sec.line)
    return head, sec


def _requirements(sec: SExpr, source: str) -> None:
    for item in sec.items[1:]:
        sym = _expect_symbol(item, "a requirement", source)
        if sym.key not in SUPPORTED_REQUIREMENTS:
            raise _reject_feature(f"requirement {sym.text!r} (supported: "
                                  f"{', '.join(SUPPORTED_REQUIREMENTS)})", source, sym.line)


class _Names:
    """Case-insensitive lookup that returns the declared spelling."""

    def __init__(self, what: str):
        self.what = what
        self._by_key: dict[str, str] = {}

    def declare(self, name: str, source: str, line: int) -> None:
        key = name.lower()
        if key in self._by_key:
            raise PDDLError(f"{self.what} {name!r} is declared twice (PDDL names are "
                            "case-insensitive)", source, line)
        self._by_key[key] = name

    def get(self, name: str) -> str | None:
        return self._by_key.get(name.lower())

    def __contains__(self, name: str) -> bool:
        return name.lower() in self._by_key

    def declared(self) -> list[str]:
        return list(self._by_key.values())


# --- domain parser ----------------------------------------------------------------------


def _atom(expr: SExpr, predicates: dict[str, Predicate], pred_names: _Names,
          resolve_arg, source: str, context: str) -> Atom:
    head = _expect_symbol(expr.items[0], "a predicate name", source) if expr.items else None
    if head is None:
        raise PDDLError(f"empty atom '()' in {context}", source, expr.line)
    name = pred_names.get(head.text)
    if name is None:
        raise PDDLError(f"unknown predicate {head.text!r} in {context}; declared predicates: "
                        f"{pred_names.declared() or 'none'}", source, head.line)
    args = [_expect_symbol(a, "an argument", source) for a in expr.items[1:]]
    arity = predicates[name].arity
    if len(args) != arity:
        raise PDDLError(f"wrong arity: ({head.text} ...) has {len(args)} argument(s) in "
                        f"{context}, but predicate {name!r} takes {arity}", source, expr.line)
    return Atom(name, tuple(resolve_arg(a) for a in args))


def _conjuncts(expr: SExpr | Symbol, source: str, what: str) -> list[SExpr]:
    """Flatten ``(and ...)`` (nested allowed) into its literals; ``()`` is empty."""
    item = _expect_list(expr, what, source)
    if not item.items:
        return []
    if item.head() == "and":
        out: list[SExpr] = []
        for sub in item.items[1:]:
            out.extend(_conjuncts(sub, source, what))
        return out
    return [item]


def _connective_check(lit: SExpr, source: str) -> None:
    head = lit.head()
    if head in _UNSUPPORTED_CONNECTIVES:
        raise _reject_feature(_UNSUPPORTED_CONNECTIVES[head], source, lit.line)


def _parse_action(sec: SExpr, predicates: dict[str, Predicate], pred_names: _Names,
                  source: str) -> Action:
    if len(sec.items) < 2:
        raise PDDLError("'(:action' lacks the action name", source, sec.line)
    name = _check_name(_expect_symbol(sec.items[1], "an action name", source), "action", source)
    fields: dict[str, SExpr | Symbol] = {}
    rest = list(sec.items[2:])
    if len(rest) % 2:
        raise PDDLError(f"action {name!r}: expected ':keyword value' pairs (':parameters', "
                        "':precondition', ':effect')", source, sec.line)
    for key_item, value in zip(rest[::2], rest[1::2], strict=True):
        key = _expect_symbol(key_item, "':parameters', ':precondition' or ':effect'", source)
        if key.key not in (":parameters", ":precondition", ":effect"):
            raise PDDLError(f"action {name!r}: unknown field {key.text!r}; expected "
                            "':parameters', ':precondition' or ':effect'", source, key.line)
        if key.key in fields:
            raise PDDLError(f"action {name!r}: field {key.text!r} given twice", source, key.line)
        fields[key.key] = value

    params = _Names("parameter")
    param_list: list[str] = []
    if ":parameters" in fields:
        plist = _expect_list(fields[":parameters"], "the parameter list", source)
        for sym in _untyped_list(plist, "parameter", source, variables=True):
            params.declare(sym.text, source, sym.line)
            param_list.append(sym.text)

    def resolve(sym: Symbol) -> str:
        declared = params.get(sym.text)
        if declared is not None:
            return declared
        if sym.text.startswith("?"):
            raise PDDLError(f"undeclared parameter {sym.text!r} in action {name!r}; its "
                            f":parameters are {param_list or '()'}", source, sym.line)
        raise _reject_feature(f"constant {sym.text!r} in the schema of action {name!r} "
                              "(use a parameter instead)", source, sym.line)

    preconditions: list[Atom] = []
    inequalities: list[tuple[str, str]] = []
    if ":precondition" in fields:
        context = f"the precondition of action {name!r}"
        for lit in _conjuncts(fields[":precondition"], source, "a precondition"):
            _connective_check(lit, source)
            head = lit.head()
            if head == "not":
                if len(lit.items) != 2 or not isinstance(lit.items[1], SExpr):
                    raise PDDLError(f"malformed '(not ...)' in {context}", source, lit.line)
                inner = lit.items[1]
                if inner.head() == "=":
                    if len(inner.items) != 3:
                        raise PDDLError(f"'(= a b)' takes two arguments in {context}",
                                        source, inner.line)
                    a, b = (resolve(_expect_symbol(x, "a parameter", source))
                            for x in inner.items[1:])
                    inequalities.append((a, b))
                    continue
                raise _reject_feature(f"negative preconditions ('(not {_show(inner)})' in "
                                      f"action {name!r})", source, lit.line)
            if head == "=":
                raise _reject_feature(f"equality preconditions ('(= ...)' in action {name!r}; "
                                      "only inequalities '(not (= ?a ?b))' are supported)",
                                      source, lit.line)
            preconditions.append(_atom(lit, predicates, pred_names, resolve, source, context))

    adds: list[Atom] = []
    dels: list[Atom] = []
    if ":effect" in fields:
        context = f"the effect of action {name!r}"
        for lit in _conjuncts(fields[":effect"], source, "an effect"):
            _connective_check(lit, source)
            if lit.head() == "not":
                if len(lit.items) != 2 or not isinstance(lit.items[1], SExpr):
                    raise PDDLError(f"malformed '(not ...)' in {context}", source, lit.line)
                inner = lit.items[1]
                _connective_check(inner, source)
                dels.append(_atom(inner, predicates, pred_names, resolve, source, context))
            else:
                adds.append(_atom(lit, predicates, pred_names, resolve, source, context))
    return Action(name=name, parameters=tuple(param_list), preconditions=tuple(preconditions),
                  add_effects=tuple(adds), del_effects=tuple(dels),
                  inequalities=tuple(inequalities))


def _show(expr: SExpr | Symbol) -> str:
    if isinstance(expr, Symbol):
        return expr.text
    return "(" + " ".join(_show(i) for i in expr.items) + ")"


def parse_domain(text: str, source: str = "<string>") -> Domain:
    """Parse an untyped STRIPS domain; errors name ``source`` and the line."""
    source = str(source)
    name, sections = _define_header(parse_sexpr(text, source), "domain", source)
    predicates: dict[str, Predicate] = {}
    pred_names = _Names("predicate")
    actions: list[Action] = []
    action_names = _Names("action")
    seen_predicates = False
    for item in sections:
        head, sec = _section(item, source)
        if head == ":requirements":
            _requirements(sec, source)
        elif head == ":predicates":
            if seen_predicates:
                raise PDDLError("a second ':predicates' section", source, sec.line)
            seen_predicates = True
            for decl in sec.items[1:]:
                d = _expect_list(decl, "a predicate declaration like '(at ?x ?y)'", source)
                if not d.items:
                    raise PDDLError("empty predicate declaration '()'", source, d.line)
                pname = _check_name(_expect_symbol(d.items[0], "a predicate name", source),
                                    "predicate", source)
                args = _untyped_list(SExpr(d.items[1:], d.line), "predicate parameter", source,
                                     variables=True)
                pred_names.declare(pname, source, d.line)
                predicates[pname] = Predicate(name=pname, arity=len(args))
        elif head == ":action":
            action = _parse_action(sec, predicates, pred_names, source)
            action_names.declare(action.name, source, sec.line)
            actions.append(action)
        elif head in _UNSUPPORTED_SECTIONS:
            raise _reject_feature(_UNSUPPORTED_SECTIONS[head], source, sec.line)
        else:
            raise PDDLError(f"unknown domain section {head!r}; expected ':requirements', "
                            "':predicates' or ':action'", source, sec.line)
    return Domain(name=name, predicates=tuple(predicates.values()), actions=tuple(actions))


# --- problem parser ---------------------------------------------------------------------


def parse_problem(text: str, domain: Domain | None = None, source: str = "<string>") -> Problem:
    """Parse a problem; with ``domain`` also check predicates, arities and the domain name.

    Without a domain, predicate arities are only checked for consistency within the file.
    """
    source = str(source)
    name, sections = _define_header(parse_sexpr(text, source), "problem", source)
    predicates: dict[str, Predicate] = {}
    pred_names = _Names("predicate")
    if domain is not None:
        for p in domain.predicates:
            pred_names.declare(p.name, source, 0)
            predicates[p.name] = p
    objects = _Names("object")
    object_list: list[str] = []
    domain_name: str | None = None
    init: list[Atom] = []
    goal: list[Atom] = []
    seen: set[str] = set()

    def resolve(sym: Symbol) -> str:
        declared = objects.get(sym.text)
        if declared is None:
            if sym.text.startswith("?"):
                raise PDDLError(f"variable {sym.text!r} in a ground atom", source, sym.line)
            raise PDDLError(f"undeclared object {sym.text!r}; ':objects' are "
                            f"{object_list or 'none'}", source, sym.line)
        return declared

    def ground_atom(lit: SExpr, context: str) -> Atom:
        if domain is None and lit.items and isinstance(lit.items[0], Symbol):
            head = lit.items[0]
            if _NAME.match(head.text) and head.text not in pred_names:
                pred_names.declare(head.text, source, lit.line)
                predicates[head.text] = Predicate(name=head.text, arity=len(lit.items) - 1)
        return _atom(lit, predicates, pred_names, resolve, source, context)

    parsed = [_section(item, source) for item in sections]
    # declarations first, so ':init' and ':goal' may precede ':objects' in the file
    parsed.sort(key=lambda hs: hs[0] in (":init", ":goal"))
    for head, sec in parsed:
        if head in seen and head != ":requirements":
            raise PDDLError(f"section {head!r} given twice", source, sec.line)
        seen.add(head)
        if head == ":domain":
            if len(sec.items) != 2:
                raise PDDLError("expected '(:domain NAME)'", source, sec.line)
            dsym = _expect_symbol(sec.items[1], "the domain name", source)
            domain_name = _check_name(dsym, "domain", source)
            if domain is not None and domain_name.lower() != domain.name.lower():
                raise PDDLError(f"problem is for domain {domain_name!r} but the given domain is "
                                f"{domain.name!r}; pass the matching domain file", source,
                                dsym.line)
        elif head == ":requirements":
            _requirements(sec, source)
        elif head == ":objects":
            for sym in _untyped_list(SExpr(sec.items[1:], sec.line), "object", source,
                                     variables=False):
                objects.declare(sym.text, source, sym.line)
                object_list.append(sym.text)
        elif head == ":init":
            for lit_item in sec.items[1:]:
                lit = _expect_list(lit_item, "an initial atom like '(at o1 o2)'", source)
                if lit.head() == "not":
                    raise PDDLError("negated atom in ':init': the initial state is closed-world; "
                                    "list only the atoms that hold", source, lit.line)
                if lit.head() == "=":
                    raise _reject_feature("numeric fluents ('(= ...)' in ':init')", source,
                                          lit.line)
                init.append(ground_atom(lit, "the initial state"))
        elif head == ":goal":
            if len(sec.items) != 2:
                raise PDDLError("expected '(:goal CONDITION)' with one condition", source,
                                sec.line)
            for lit in _conjuncts(sec.items[1], source, "a goal"):
                _connective_check(lit, source)
                if lit.head() == "not":
                    raise _reject_feature("negative goals ('(not ...)' in ':goal')", source,
                                          lit.line)
                goal.append(ground_atom(lit, "the goal"))
        elif head in _UNSUPPORTED_SECTIONS:
            raise _reject_feature(_UNSUPPORTED_SECTIONS[head], source, sec.line)
        else:
            raise PDDLError(f"unknown problem section {head!r}; expected ':domain', "
                            "':objects', ':init' or ':goal'", source, sec.line)
    if domain_name is None:
        raise PDDLError("problem lacks '(:domain NAME)'", source, 1)
    if ":goal" not in seen:
        raise PDDLError("problem lacks '(:goal ...)'", source, 1)
    return Problem(name=name, domain_name=domain.name if domain is not None else domain_name,
                   objects=tuple(object_list), init=frozenset(init), goal=frozenset(goal))


def _read_text(path: str | Path) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise PDDLError("file not found; check the path", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PDDLError(f"cannot read the file: {exc}", path) from None


def read_domain(path: str | Path) -> Domain:
    """Read and parse a domain file (errors name the file and line)."""
    return parse_domain(_read_text(path), source=str(path))


def read_problem(path: str | Path, domain: Domain | None = None) -> Problem:
    """Read and parse a problem file, checked against ``domain`` when given."""
    return parse_problem(_read_text(path), domain=domain, source=str(path))


# --- validation and writing -------------------------------------------------------------


def to_pddl_name(text: str) -> str:
    """A valid PDDL name for a free-form label: ``"load pallet"`` -> ``"load_pallet"``.

    Characters other than letters, digits, ``-`` and ``_`` become ``_``; a leading
    non-letter gets the prefix ``a_``. Raises :class:`PDDLError` for an empty label.
    """
    cleaned = re.sub(r"[^A-Za-z0-9_\-]", "_", text.strip())
    if not cleaned:
        raise PDDLError(f"cannot make a PDDL name from the empty label {text!r}")
    if not cleaned[0].isalpha():
        cleaned = "a_" + cleaned
    return cleaned


def _check_unique(names: Iterable[str], what: str, where: str) -> None:
    seen: dict[str, str] = {}
    for n in names:
        if not _NAME.match(n):
            raise PDDLError(f"{where}: invalid {what} name {n!r}; a PDDL name starts with a "
                            "letter and has only letters, digits, '-' and '_' "
                            "(see to_pddl_name)")
        if n.lower() in seen:
            raise PDDLError(f"{where}: {what} names {seen[n.lower()]!r} and {n!r} collide "
                            "(PDDL names are case-insensitive); rename one")
        seen[n.lower()] = n


def check_domain(domain: Domain) -> None:
    """Raise :class:`PDDLError` if ``domain`` cannot be written as valid untyped STRIPS.

    Checks names, unknown predicates, arities and that schema atoms and inequalities use
    only the action's own parameters. The error names the action and the field.
    """
    where = f"domain {domain.name!r}"
    _check_unique([domain.name], "domain", where)
    _check_unique([p.name for p in domain.predicates], "predicate", where)
    _check_unique([a.name for a in domain.actions], "action", where)
    arity = {p.name: p.arity for p in domain.predicates}
    for action in domain.actions:
        for p in action.parameters:
            if not _VARIABLE.match(p):
                raise PDDLError(f"{where}, action {action.name!r}: invalid parameter {p!r}; "
                                "expected '?name'")
        params = set(action.parameters)
        for field in ("preconditions", "add_effects", "del_effects"):
            for atom in getattr(action, field):
                if atom.predicate not in arity:
                    raise PDDLError(f"{where}, action {action.name!r}, {field}: unknown predicate "
                                    f"{atom.predicate!r} in {atom}; declared: {sorted(arity)}")
                if len(atom.args) != arity[atom.predicate]:
                    raise PDDLError(f"{where}, action {action.name!r}, {field}: {atom} has "
                                    f"{len(atom.args)} argument(s), predicate "
                                    f"{atom.predicate!r} takes {arity[atom.predicate]}")
                for arg in atom.args:
                    if arg not in params:
                        raise PDDLError(f"{where}, action {action.name!r}, {field}: {atom} "
                                        f"uses {arg!r}, which is not one of its parameters "
                                        f"{list(action.parameters)}")
        for a, b in action.inequalities:
            for arg in (a, b):
                if arg not in params:
                    raise PDDLError(f"{where}, action {action.name!r}, inequalities: {arg!r} "
                                    f"is not one of its parameters {list(action.parameters)}")


def check_state(domain: Domain, objects: Sequence[str], atoms: Iterable[Atom],
                where: str) -> None:
    """Raise :class:`PDDLError` unless every atom uses a domain predicate with its arity
    and declared objects; ``where`` names the state in the message (e.g. ``"node 3"``)."""
    arity = {p.name: p.arity for p in domain.predicates}
    known = set(objects)
    for atom in atoms:
        if atom.predicate not in arity:
            raise PDDLError(f"{where}: unknown predicate {atom.predicate!r} in {atom}; domain "
                            f"{domain.name!r} declares {sorted(arity)}")
        if len(atom.args) != arity[atom.predicate]:
            raise PDDLError(f"{where}: {atom} has {len(atom.args)} argument(s), predicate "
                            f"{atom.predicate!r} takes {arity[atom.predicate]}")
        for arg in atom.args:
            if arg not in known:
                raise PDDLError(f"{where}: {atom} uses unknown object {arg!r}; objects are "
                                f"{list(objects)}")


def _conjunction(literals: list[str]) -> str:
    return "(and " + " ".join(literals) + ")" if literals else "(and)"


def write_domain(domain: Domain) -> str:
    """PDDL text of ``domain``, readable by Fast Downward and other STRIPS planners.

    ``:equality`` is required only when some action has inequalities.
    Raises :class:`PDDLError` (see :func:`check_domain`) for a domain PDDL cannot express.
    """
    check_domain(domain)
    reqs = [":strips"]
    if any(a.inequalities for a in domain.actions):
        reqs.append(":equality")
    lines = [f"(define (domain {domain.name})", f"  (:requirements {' '.join(reqs)})"]
    preds = [f"({' '.join((p.name, *(f'?x{i + 1}' for i in range(p.arity))))})"
             for p in domain.predicates]
    lines.append("  (:predicates" + "".join(f"\n    {p}" for p in preds) + ")")
    for a in domain.actions:
        pre = [str(x) for x in a.preconditions]
        pre += [f"(not (= {x} {y}))" for x, y in a.inequalities]
        eff = [str(x) for x in a.add_effects] + [f"(not {x})" for x in a.del_effects]
        lines.append(f"  (:action {a.name}")
        lines.append(f"    :parameters ({' '.join(a.parameters)})")
        lines.append(f"    :precondition {_conjunction(pre)}")
        lines.append(f"    :effect {_conjunction(eff)})")
    lines.append(")")
    return "\n".join(lines) + "\n"


def write_problem(problem: Problem, domain: Domain | None = None) -> str:
    """PDDL text of ``problem`` (atoms sorted, so equal problems give equal text).

    With ``domain`` the initial state and goal are checked against it first.
    """
    where = f"problem {problem.name!r}"
    _check_unique([problem.name], "problem", where)
    _check_unique([problem.domain_name], "domain", where)
    _check_unique(problem.objects, "object", where)
    if domain is not None:
        check_state(domain, problem.objects, problem.init, f"{where}, init")
        check_state(domain, problem.objects, problem.goal, f"{where}, goal")
    else:
        known = set(problem.objects)
        for field in ("init", "goal"):
            for atom in getattr(problem, field):
                bad = [x for x in atom.args if x not in known]
                if bad:
                    raise PDDLError(f"{where}, {field}: {atom} uses undeclared object(s) {bad}; "
                                    f"objects are {list(problem.objects)}")
    lines = [f"(define (problem {problem.name})", f"  (:domain {problem.domain_name})",
             "  (:objects" + "".join(f" {o}" for o in problem.objects) + ")"]
    lines.append("  (:init" + "".join(f"\n    {x}" for x in sorted(problem.init)) + ")")
    lines.append("  (:goal (and" + "".join(f"\n    {x}" for x in sorted(problem.goal)) + "))")
    lines.append(")")
    return "\n".join(lines) + "\n"


def save_domain(domain: Domain, path: str | Path) -> None:
    """Write ``domain`` as PDDL to ``path`` atomically (temporary file, then rename)."""
    atomic_write_text(path, write_domain(domain))


def save_problem(problem: Problem, path: str | Path, domain: Domain | None = None) -> None:
    """Write ``problem`` as PDDL to ``path`` atomically (temporary file, then rename)."""
    atomic_write_text(path, write_problem(problem, domain))


# --- node_states.json -------------------------------------------------------------------


def node_states_to_json(objects: Sequence[str], node_states: Mapping[int, Iterable[Atom]]) -> str:
    """JSON text of a node valuation file (nodes in id order, atoms sorted)."""
    _check_unique(objects, "object", "node states")
    known = set(objects)
    nodes: dict[str, list[str]] = {}
    for node in sorted(node_states):
        atoms = sorted(node_states[node])
        for atom in atoms:
            bad = [x for x in atom.args if x not in known]
            if bad:
                raise PDDLError(f"node states, node {node}: {atom} uses unknown object(s) {bad}; "
                                f"objects are {list(objects)}")
        nodes[str(node)] = [str(a) for a in atoms]
    return json.dumps({"objects": list(objects), "nodes": nodes}, indent=2) + "\n"


def write_node_states(path: str | Path, objects: Sequence[str],
                      node_states: Mapping[int, Iterable[Atom]]) -> None:
    """Write a ``node_states.json`` file atomically."""
    atomic_write_text(path, node_states_to_json(objects, node_states))


def node_states_from_json(text: str, source: str = "<string>", domain: Domain | None = None
                          ) -> tuple[list[str], dict[int, State]]:
    """Parse node valuations; returns ``(objects, {node id: state})``.

    Errors name ``source``, the JSON line (syntax errors) or the field, e.g.
    ``nodes["3"][1]``. With ``domain`` every atom is also checked against its predicates.
    """
    source = str(source)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PDDLError(f"invalid JSON: {exc.msg} (column {exc.colno})", source,
                        exc.lineno) from None
    if not isinstance(data, dict) or set(data) != {"objects", "nodes"}:
        raise PDDLError('expected an object with exactly the keys "objects" and "nodes", e.g. '
                        '{"objects": ["o1"], "nodes": {"0": ["(at o1)"]}}', source)
    objects = data["objects"]
    if not isinstance(objects, list) or not all(isinstance(o, str) for o in objects):
        raise PDDLError('field "objects" must be a list of object names', source)
    try:
        _check_unique(objects, "object", 'field "objects"')
    except PDDLError as exc:
        raise PDDLError(str(exc), source) from None
    nodes = data["nodes"]
    if not isinstance(nodes, dict) or not nodes:
        raise PDDLError('field "nodes" must be a non-empty object {"<node id>": [atoms]}', source)
    known = set(objects)
    result: dict[int, State] = {}
    for key, atoms in nodes.items():
        if not key.isdigit():
            raise PDDLError(f'field nodes["{key}"]: node ids must be non-negative integers',
                            source)
        if not isinstance(atoms, list):
            raise PDDLError(f'field nodes["{key}"] must be a list of atoms like "(at o1 o2)"',
                            source)
        state: set[Atom] = set()
        for i, text_atom in enumerate(atoms):
            field = f'nodes["{key}"][{i}]'
            if not isinstance(text_atom, str):
                raise PDDLError(f"field {field} must be a string like \"(at o1 o2)\"", source)
            try:
                atom = parse_ground_atom(text_atom)
            except PDDLError as exc:
                raise PDDLError(f"field {field}: {exc}", source) from None
            bad = [x for x in atom.args if x not in known]
            if bad:
                raise PDDLError(f"field {field}: {atom} uses unknown object(s) {bad}; "
                                f'"objects" are {objects}', source)
            state.add(atom)
        node = int(key)
        if node in result:
            raise PDDLError(f'field nodes["{key}"]: node {node} is given twice', source)
        result[node] = frozenset(state)
        if domain is not None:
            try:
                check_state(domain, objects, result[node], f'field nodes["{key}"]')
            except PDDLError as exc:
                raise PDDLError(str(exc), source) from None
    return list(objects), result


def parse_ground_atom(text: str) -> Atom:
    """Parse one ground atom ``"(at o1 o2)"``, keeping the case of its names (unlike
    :meth:`Atom.parse`); raises :class:`PDDLError` on anything else."""
    body = text.strip()
    if not (body.startswith("(") and body.endswith(")")):
        raise PDDLError(f"not a ground atom: {text!r}; expected e.g. '(at o1 o2)'")
    parts = body[1:-1].split()
    if not parts or "(" in body[1:-1] or ")" in body[1:-1]:
        raise PDDLError(f"not a ground atom: {text!r}; expected e.g. '(at o1 o2)'")
    for part in parts:
        if not _NAME.match(part):
            raise PDDLError(f"invalid name {part!r} in {text!r}")
    return Atom(parts[0], tuple(parts[1:]))


def read_node_states(path: str | Path, domain: Domain | None = None
                     ) -> tuple[list[str], dict[int, State]]:
    """Read a ``node_states.json`` file (see :func:`node_states_from_json`)."""
    return node_states_from_json(_read_text(path), source=str(path), domain=domain)

