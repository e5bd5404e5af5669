"""PDDL writer/parser: round trips, case handling, and errors that name file and line."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from paper_models import PAPER_RAW_FORKLIFT as RAW_FORKLIFT

from bop_core.errors import InputFormatError, PDDLError
from bop_core.planning.domains import available, load_domain, load_task, packaged_path
from bop_core.planning.model import Action, Atom, Domain, Predicate, Problem
from bop_core.planning.pddl_io import (
    node_states_from_json,
    node_states_to_json,
    parse_domain,
    parse_problem,
    parse_sexpr,
    read_domain,
    read_node_states,
    read_problem,
    save_domain,
    to_pddl_name,
    write_domain,
    write_node_states,
    write_problem,
)

SMALL_DOMAIN = """\
(define (domain d)
  (:requirements :strips)
  (:predicates (p ?a) (q ?a ?b) (r))
  (:action act
    :parameters (?x ?y)
    :precondition (and (p ?x) (r))
    :effect (and (q ?x ?y) (not (p ?x)))))
"""


def _domain_with(body: str) -> str:
    """SMALL_DOMAIN with the action's precondition replaced by ``body``."""
    return SMALL_DOMAIN.replace("(and (p ?x) (r))", body)


# --- round trips ------------------------------------------------------------------------


def test_raw_asp_domain_round_trips_with_zero_ary_atoms_and_inequalities():
    text = write_domain(RAW_FORKLIFT)
    assert parse_domain(text) == RAW_FORKLIFT
    assert "(p1)" in text and "(not (= ?x1 ?x2))" in text
    assert ":equality" in text.split("(:predicates")[0]


def test_equality_requirement_only_when_inequalities_are_used():
    plain = RAW_FORKLIFT.model_copy(update={"actions": RAW_FORKLIFT.actions[1:]})
    assert ":equality" not in write_domain(plain)


@pytest.mark.parametrize("name", [n for n in available() if "_" not in n])
def test_every_packaged_domain_round_trips(name):
    domain = load_domain(name)
    assert domain.actions and domain.predicates
    assert parse_domain(write_domain(domain)) == domain


@pytest.mark.parametrize("name", [n for n in available() if "_" in n])
def test_every_packaged_problem_round_trips(name):
    domain, problem = load_task(name)
    assert problem.init and problem.goal
    assert parse_problem(write_problem(problem), domain) == problem


def test_forklift_domain_matches_paper_section_6_1_2():
    domain = load_domain("forklift")
    arity = {p.name: p.arity for p in domain.predicates}
    assert arity == {"free_location": 1, "forklift_at": 1, "loaded_pallet": 1,
                     "free_forklift": 0, "at": 2}
    load = domain.action("load")
    assert set(load.preconditions) == {Atom("free_forklift"), Atom("forklift_at", ("?x2",)),
                                       Atom("at", ("?x1", "?x2"))}
    assert set(load.del_effects) == {Atom("free_forklift"), Atom("at", ("?x1", "?x2"))}
    assert load.add_effects == (Atom("loaded_pallet", ("?x1",)),)


predicate_sets = st.lists(st.integers(min_value=0, max_value=2), min_size=1, max_size=4)


@st.composite
def random_domains(draw):
    arities = draw(predicate_sets)
    preds = tuple(Predicate(name=f"p{i + 1}", arity=a) for i, a in enumerate(arities))
    actions = []
    for k in range(draw(st.integers(min_value=1, max_value=3))):
        params = tuple(f"?x{i + 1}" for i in range(draw(st.integers(0, 3))))

        def atoms(params=params):
            usable = [p for p in preds if p.arity == 0 or params]
            if not usable:
                return []
            return draw(st.lists(st.sampled_from(usable).flatmap(
                lambda p: st.tuples(*[st.sampled_from(params)] * p.arity).map(
                    lambda args, p=p: Atom(p.name, args))), max_size=4))

        ineq = []
        if len(params) >= 2 and draw(st.booleans()):
            ineq = [(params[0], params[1])]
        actions.append(Action(name=f"a{k + 1}", parameters=params,
                              preconditions=tuple(atoms()), add_effects=tuple(atoms()),
                              del_effects=tuple(atoms()), inequalities=tuple(ineq)))
    return Domain(name="learned", predicates=preds, actions=tuple(actions))


@settings(max_examples=60, deadline=None)
@given(random_domains())
def test_parse_write_round_trip_property(domain):
    assert parse_domain(write_domain(domain)) == domain


@settings(max_examples=40, deadline=None)
@given(st.sets(st.tuples(st.sampled_from(["p2", "p3", "p4"]), st.sampled_from(["o1", "o2"])),
               max_size=6), st.booleans())
def test_problem_round_trip_property(pairs, with_zero_ary):
    init = {Atom(p, (o,)) for p, o in pairs} | ({Atom("p1")} if with_zero_ary else set())
    problem = Problem(name="t", domain_name="learned", objects=("o1", "o2"),
                      init=frozenset(init), goal=frozenset(list(init)[:2]))
    assert parse_problem(write_problem(problem, RAW_FORKLIFT), RAW_FORKLIFT) == problem


def test_keywords_and_names_are_case_insensitive_and_keep_declared_spelling():
    text = """(DEFINE (DOMAIN Lift) (:REQUIREMENTS :STRIPS)
      (:PREDICATES (At ?X) (Free))
      (:ACTION Go :PARAMETERS (?X) :PRECONDITION (AND (at ?x) (FREE)) :EFFECT (NOT (AT ?X))))"""
    domain = parse_domain(text)
    action = domain.action("Go")
    assert action.preconditions == (Atom("At", ("?X",)), Atom("Free"))
    assert action.del_effects == (Atom("At", ("?X",)),)
    problem = parse_problem("(define (problem t) (:domain LIFT) (:objects Room1)"
                            " (:init (at room1)) (:goal (FREE)))", domain)
    assert problem.init == frozenset({Atom("At", ("Room1",))})
    assert problem.domain_name == "Lift"


def test_comments_single_atom_conditions_and_empty_parts():
    text = """; a comment (with parens
    (define (domain d) ; trailing
      (:predicates (p) (q ?a))
      (:action a :parameters () :precondition (p) :effect (not (p)))
      (:action b :parameters (?z) :precondition () :effect (and)))"""
    domain = parse_domain(text)
    assert domain.action("a").preconditions == (Atom("p"),)
    assert domain.action("b").preconditions == () and domain.action("b").add_effects == ()
    assert parse_domain(write_domain(domain)) == domain


# --- errors: file, line and feature ---------------------------------------------------


def _error(text: str, kind: str = "domain", domain: Domain | None = None) -> PDDLError:
    with pytest.raises(PDDLError) as info:
        if kind == "domain":
            parse_domain(text, source="bad.pddl")
        else:
            parse_problem(text, domain, source="bad.pddl")
    return info.value


def test_unclosed_parenthesis_names_the_line_where_it_opened():
    text = SMALL_DOMAIN.replace("(q ?x ?y) (not (p ?x)))))", "(q ?x ?y) (not (p ?x))))")
    err = _error(text)
    assert err.source == "bad.pddl" and err.line == 1
    assert "never closed" in str(err)
    err = _error(SMALL_DOMAIN.replace("(r))\n  (:action", "(r)))\n  (:action"))
    assert err.line == 4 and "closed on line 3" in str(err) and "unbalanced" in str(err)
    err = _error(SMALL_DOMAIN + ")")
    assert err.line == 8 and "closed on line 7" in str(err)
    with pytest.raises(PDDLError, match="without a matching"):
        parse_sexpr("\n) (a)", "x.pddl")


def test_unknown_predicate_wrong_arity_and_undeclared_parameter_name_their_lines():
    err = _error(_domain_with("(and (p ?x)\n (s ?x))"))
    assert err.line == 7 and "unknown predicate 's'" in str(err)
    err = _error(_domain_with("(and (q ?x))"))
    assert err.line == 6 and "wrong arity" in str(err) and "takes 2" in str(err)
    err = _error(_domain_with("(and (p ?w))"))
    assert err.line == 6 and "undeclared parameter '?w'" in str(err)
    assert str(err).startswith("bad.pddl:6:")


@pytest.mark.parametrize(("body", "feature"), [
    ("(and (not (p ?x)))", "negative preconditions"),
    ("(or (p ?x) (r))", "disjunctive"),
    ("(forall (?z) (p ?z))", "forall"),
    ("(and (= ?x ?y))", "equality preconditions"),
    ("(and (p o1))", "constant 'o1'"),
])
def test_unsupported_condition_features_are_named(body, feature):
    err = _error(_domain_with(body))
    assert "unsupported PDDL feature" in str(err) and feature in str(err)
    assert err.line == 6


@pytest.mark.parametrize(("old", "new", "feature"), [
    ("(:requirements :strips)", "(:requirements :strips :typing)", "':typing'"),
    ("(:requirements :strips)", "(:types block)", "typing"),
    ("(:predicates (p ?a)", "(:predicates (p ?a - block)", "typing"),
    ("(:requirements :strips)", "(:functions (f))", "numeric fluents"),
    ("(and (q ?x ?y) (not (p ?x)))", "(when (r) (p ?x))", "conditional effects"),
])
def test_unsupported_domain_features_are_named(old, new, feature):
    err = _error(SMALL_DOMAIN.replace(old, new))
    assert feature in str(err) and err.line is not None


def test_problem_errors_name_objects_domain_and_goal_features():
    domain = parse_domain(SMALL_DOMAIN)
    good = "(define (problem t) (:domain d) (:objects o1 o2) (:init (p o1) (r)) (:goal (q o1 o2)))"
    assert parse_problem(good, domain).goal == frozenset({Atom("q", ("o1", "o2"))})
    err = _error(good.replace("(p o1)", "(p o3)"), "problem", domain)
    assert "undeclared object 'o3'" in str(err) and err.line == 1
    err = _error(good.replace("(:domain d)", "(:domain other)"), "problem", domain)
    assert "domain 'other'" in str(err)
    err = _error(good.replace("(:goal (q o1 o2))", "(:goal (not (r)))"), "problem", domain)
    assert "negative goals" in str(err)
    err = _error(good.replace("(r)", "(r o1)"), "problem", domain)
    assert "wrong arity" in str(err)
    err = _error(good.replace("(:objects o1 o2)", "(:objects o1 o2 - thing)"), "problem", domain)
    assert "typing" in str(err)
    err = _error(good, "domain")
    assert "problem file" in str(err)


def test_sexpr_rejects_trailing_content_and_empty_input():
    with pytest.raises(PDDLError, match="after the end"):
        parse_sexpr("(a)\n(b)", "x.pddl")
    with pytest.raises(PDDLError, match="empty input"):
        parse_sexpr("; nothing\n", "x.pddl")


def test_writer_rejects_what_pddl_cannot_express():
    bad_name = RAW_FORKLIFT.model_copy(update={"name": "my domain"})
    with pytest.raises(PDDLError, match="invalid domain name"):
        write_domain(bad_name)
    clash = Domain(name="d", predicates=(Predicate(name="P", arity=0),
                                         Predicate(name="p", arity=0)))
    with pytest.raises(PDDLError, match="case-insensitive"):
        write_domain(clash)
    unknown = Domain(name="d", predicates=(Predicate(name="p", arity=1),), actions=(
        Action(name="a", parameters=("?x",), preconditions=(Atom("q", ("?x",)),)),))
    with pytest.raises(PDDLError, match="action 'a', preconditions: unknown predicate 'q'"):
        write_domain(unknown)
    loose = Domain(name="d", predicates=(Predicate(name="p", arity=1),), actions=(
        Action(name="a", parameters=("?x",), add_effects=(Atom("p", ("?y",)),)),))
    with pytest.raises(PDDLError, match="not one of its parameters"):
        write_domain(loose)
    assert to_pddl_name("load pallet") == "load_pallet"
    assert to_pddl_name("3rd") == "a_3rd"


def test_files_are_read_with_their_path_in_errors(tmp_path):
    path = tmp_path / "domain.pddl"
    save_domain(RAW_FORKLIFT, path)
    assert read_domain(path) == RAW_FORKLIFT
    assert not list(tmp_path.glob("*.tmp"))
    with pytest.raises(PDDLError, match="file not found"):
        read_domain(tmp_path / "missing.pddl")
    path.write_text(write_domain(RAW_FORKLIFT).replace("(p4 ?x1)", "(p4 ?x1 ?x1)", 1))
    with pytest.raises(PDDLError) as info:
        read_domain(path)
    assert info.value.source == str(path) and info.value.line is not None
    problem = read_problem(packaged_path("forklift_2p2l"), load_domain("forklift"))
    assert problem.objects == ("o1", "o2", "o3", "o4")


# --- node_states.json -------------------------------------------------------------------


def test_node_states_round_trip_and_format(tmp_path):
    states = {0: frozenset({Atom("p1"), Atom("p5", ("o1", "o3"))}),
              12: frozenset({Atom("p4", ("o2",))})}
    path = tmp_path / "node_states.json"
    write_node_states(path, ["o1", "o2", "o3"], states)
    data = json.loads(path.read_text())
    assert data == {"objects": ["o1", "o2", "o3"],
                    "nodes": {"0": ["(p1)", "(p5 o1 o3)"], "12": ["(p4 o2)"]}}
    assert read_node_states(path, RAW_FORKLIFT) == (["o1", "o2", "o3"], states)


@pytest.mark.parametrize(("text", "fragment"), [
    ('{"objects": ["o1"], "nodes": {"0": ["(p4 o1)"]', "invalid JSON"),
    ('{"objects": ["o1"]}', 'exactly the keys'),
    ('{"objects": ["o1"], "nodes": {"x": []}}', 'nodes["x"]'),
    ('{"objects": ["o1"], "nodes": {"0": ["(p4 o9)"]}}', "unknown object(s) ['o9']"),
    ('{"objects": ["o1"], "nodes": {"0": ["p4 o1"]}}', 'nodes["0"][0]'),
    ('{"objects": ["o1"], "nodes": {"0": ["(p9 o1)"]}}', "unknown predicate 'p9'"),
    ('{"objects": ["o1"], "nodes": {"0": ["(p5 o1)"]}}', "takes 2"),
    ('{"objects": ["o1", "O1"], "nodes": {"0": []}}', "collide"),
])
def test_node_states_errors_name_the_field(text, fragment):
    with pytest.raises(InputFormatError) as info:
        node_states_from_json(text, source="node_states.json", domain=RAW_FORKLIFT)
    assert fragment in str(info.value)
    assert str(info.value).startswith("node_states.json")


def test_node_states_json_error_has_line():
    text = '{\n  "objects": ["o1"],\n  "nodes": {"0": ["(p1)"],}\n}'
    with pytest.raises(PDDLError) as info:
        node_states_from_json(text, source="n.json")
    assert info.value.line == 3


def test_node_states_writer_rejects_unknown_objects():
    with pytest.raises(PDDLError, match="unknown object"):
        node_states_to_json(["o1"], {0: frozenset({Atom("p4", ("o2",))})})
