"""Protocol conformance checks and the abstraction solver's records."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from bop_core.abstraction.types import Abstraction, AbstractionBounds
from bop_core.errors import AbstractionError
from bop_core.planning.model import Action, Atom, Domain, Predicate
from bop_core.protocols import (
    PROTOCOL_BY_KIND,
    ControlPrior,
    Perception,
    Platform,
    SkillPolicy,
    missing_members,
)


class ZeroPolicy:
    def reset(self) -> None:
        self.steps = 0

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros(3)

    def termination(self, history: np.ndarray) -> float:
        return float(len(history) >= 10)


class HalfPlatform:
    """Has the methods of a Platform but neither perception nor control prior."""

    name = "half"
    reset = observe = apply = stop = project = staticmethod(lambda *a, **k: None)


def test_missing_members_names_what_is_absent() -> None:
    assert missing_members(ZeroPolicy(), SkillPolicy) == []
    assert isinstance(ZeroPolicy(), SkillPolicy)
    assert missing_members(HalfPlatform(), Platform) == ["control_prior", "perception"]
    assert not isinstance(HalfPlatform(), Platform)
    platform = HalfPlatform()
    platform.perception = object()
    platform.control_prior = object()
    assert missing_members(platform, Platform) == []


def test_a_non_callable_method_counts_as_missing() -> None:
    class Broken:
        observe = "not a method"

    assert missing_members(Broken(), Perception) == ["observe"]
    assert missing_members(object(), ControlPrior) == ["plan_reference", "track"]


def test_every_kind_has_a_protocol() -> None:
    from bop_core.hookspecs import HOOK_BY_KIND

    assert set(PROTOCOL_BY_KIND) == set(HOOK_BY_KIND)


def small_domain() -> Domain:
    return Domain(name="blocks", predicates=(Predicate(name="on", arity=2),
                                             Predicate(name="free", arity=0)),
                  actions=(Action(name="stack", parameters=("?a", "?b"),
                                  add_effects=(Atom("on", ("?a", "?b")),),
                                  del_effects=(Atom("free"),)),))


def test_abstraction_round_trips_through_json_with_sorted_atoms() -> None:
    states = {"g": {1: frozenset({Atom("on", ("o2", "o1")), Atom("on", ("o1", "o2"))}),
                    0: frozenset({Atom("free")})}}
    model = Abstraction(domain=small_domain(), objects=["o1", "o2"], node_states=states,
                        stats={"seconds": 0.5}, report_lines=["found at 2 predicates"])
    text = model.model_dump_json()
    assert text.index('["on",["o1","o2"]]') < text.index('["on",["o2","o1"]]')
    back = Abstraction.model_validate_json(text)
    assert back == model
    assert back.state("g", 1) == states["g"][1]
    with pytest.raises(AbstractionError, match="no state for node 5 of graph 'g'"):
        back.state("g", 5)


@pytest.mark.parametrize(("atom", "message"), [
    (Atom("under", ("o1", "o2")), "predicate 'under' is not in domain"),
    (Atom("on", ("o1",)), "has arity 2, got 1"),
    (Atom("on", ("o1", "o9")), r"unknown objects \['o9'\]"),
])
def test_abstraction_rejects_atoms_outside_the_domain(atom: Atom, message: str) -> None:
    with pytest.raises(AbstractionError, match=message):
        Abstraction(domain=small_domain(), objects=["o1", "o2"],
                    node_states={"g": {0: frozenset({atom})}})


def test_bounds_validate_their_fields() -> None:
    assert AbstractionBounds().max_predicate_arity == 2
    with pytest.raises(ValidationError):
        AbstractionBounds(max_predicates=0)
    with pytest.raises(ValidationError, match="exceeds max_predicates"):
        AbstractionBounds(max_predicates=2, max_static_predicates=3)
    with pytest.raises(ValidationError):
        AbstractionBounds(max_objects=3)  # a typo is an error, not silently ignored
