"""PDDL domains, problems and plans; problem construction; planner backends."""

from bop_core.planning.model import Action, Atom, Domain, GroundAction, Plan, Predicate, Problem

__all__ = ["Action", "Atom", "Domain", "GroundAction", "Plan", "Predicate", "Problem"]
