"""PDDL files shipped with the framework (package data).

Domain files are ``<domain>.pddl``; problem files are ``<domain>_<instance>.pddl`` and name
their domain in ``(:domain ...)``:

- ``forklift``: the forklift storage domain of paper section 6.1.2, with
  ``forklift_2p2l`` (2 pallets x 2 locations, a 16-state space) and
  ``forklift_long_horizon`` (paper section 5.2.2: an 8-operator task);
- the learner-strips benchmark domains whose state spaces are the graphs in
  ``shared/graphs``: ``blocks3ops``, ``blocks4ops``, ``gripper``, ``hanoi``, ``grid``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from bop_core.errors import PDDLError
from bop_core.planning.model import Domain, Problem
from bop_core.planning.pddl_io import parse_domain, parse_problem

__all__ = ["available", "load_domain", "load_problem", "load_task", "packaged_path"]


def _folder() -> Path:
    return Path(str(resources.files(__name__)))


def available() -> list[str]:
    """Names (file stems) of every shipped PDDL file, sorted."""
    return sorted(p.stem for p in _folder().glob("*.pddl"))


def packaged_path(name: str) -> Path:
    """Path of the shipped file ``<name>.pddl``; PDDLError lists the names if unknown."""
    path = _folder() / f"{name}.pddl"
    if not path.is_file():
        raise PDDLError(f"no packaged PDDL file {name!r}; available: {available()}")
    return path


def load_domain(name: str) -> Domain:
    """Parse the shipped domain ``<name>.pddl``."""
    path = packaged_path(name)
    return parse_domain(path.read_text(encoding="utf-8"), source=str(path))


def load_problem(name: str, domain: Domain) -> Problem:
    """Parse the shipped problem ``<name>.pddl`` against ``domain``."""
    path = packaged_path(name)
    return parse_problem(path.read_text(encoding="utf-8"), domain=domain, source=str(path))


def load_task(problem_name: str) -> tuple[Domain, Problem]:
    """The shipped problem ``<problem_name>.pddl`` with the domain file it names."""
    path = packaged_path(problem_name)
    unchecked = parse_problem(path.read_text(encoding="utf-8"), source=str(path))
    domain = load_domain(unchecked.domain_name)
    return domain, load_problem(problem_name, domain)
