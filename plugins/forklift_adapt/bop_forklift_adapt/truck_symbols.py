"""The truck slot as one more object of a learned forklift domain (paper 5.2.3, no ASP re-run).

The learned domain (objects = the training scene's pallets and places, invented
predicates) is extended without learning anything symbolic again:

- **operator**: ``unload_pallet_on_truck`` is a copy of ``unload_pallet``'s schema (same
  parameters, preconditions and effects). Two *static type atoms* keep the planner from
  mixing the two up, since otherwise both would apply to every place at equal cost:
  the copy also requires ``(truck_slot ?place)`` and the base ``unload_pallet`` also
  requires ``(ground_place ?place)``. Every place of the training scene gets
  ``(ground_place <place>)``, every added slot ``(truck_slot <slot>)``. The copy also
  adds the marker ``(on_truck_slot ?pallet ?place)``: a learned unload may express
  "the pallet is set down" only by *deleting* atoms (the n=10 forklift run does), which
  a STRIPS goal (positive atoms) cannot ask for, so without the marker a plan could
  stop after driving to the slot.
- **object**: the slot ``s`` is the *twin* of a reference ground zone ``Z`` (a storage
  zone, not a pallet's site). The rule for its atoms: in a learned valuation ``V`` taken
  while ``Z`` is free (no pallet on it, the forklift not there), every atom that mentions
  ``Z`` is copied with every occurrence of ``Z`` replaced by ``s``. These are
  the atoms of "a free zone" named ``s``; the learned predicates have no meaning to
  the adaptation, only the role ``Z`` plays in them.
- **states with the slot** (:meth:`TruckSlotExtension.valuation`): a true state in which
  the slot is used (a pallet on it, the forklift at it) is read as the state with ``Z``
  in the slot's role. ``Z`` must be free there. The training node of that renamed state
  gives ``V``; the atoms of ``V`` that mention ``Z`` go to ``s`` and ``Z`` gets its
  free-zone atoms back (those of the reference valuation). A true state with the slot
  free is ``V`` plus the slot's free-zone atoms.

Goal and planner check: :func:`slot_goal` is the lifted goal valuation of "the pallet
and the forklift at ``Z``" (so ``Z`` and the other zones stay free) plus the marker of
the pallet on the slot; :func:`plan_to_slot` runs Fast Downward on the extended task and
checks that the plan uses ``unload_pallet_on_truck``. The learned domain decides the
order of the steps: the n=10 run's ``unload_pallet`` does not depend on where the
forklift is (its place is encoded by absent atoms too), so its plan unloads before it
drives to the slot; :func:`plan_is_ordered` reports that.

The twin rule copies every atom that mentions ``Z``, including relations between ``Z``
and other objects, as they were in the reference valuation; relations between the slot
and ``Z`` themselves are not invented.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from pydantic import BaseModel, ConfigDict

from bop_core.errors import BopError, PlanningError
from bop_core.planning.model import Action, Atom, Domain, Predicate, State

SLOT_PREDICATE = "truck_slot"
GROUND_PREDICATE = "ground_place"
MARKER_PREDICATE = "on_truck_slot"
NEW_OPERATOR = "unload_pallet_on_truck"
BASE_OPERATOR = "unload_pallet"


class TruckExtensionError(BopError):
    """The learned domain or state cannot take the truck slot as planned (module docstring)."""


def mentions(atom: Atom, name: str) -> bool:
    """Whether ``name`` is one of the atom's arguments."""
    return name in atom.args


def rename(atoms: Iterable[Atom], old: str, new: str) -> frozenset[Atom]:
    """Every atom with each occurrence of object ``old`` replaced by ``new``."""
    return frozenset(Atom(a.predicate, tuple(new if x == old else x for x in a.args))
                     for a in atoms)


def twin_atoms(valuation: Iterable[Atom], zone: str, slot: str) -> frozenset[Atom]:
    """The atoms of ``valuation`` that mention ``zone``, with ``zone`` renamed ``slot``."""
    return rename((a for a in valuation if mentions(a, zone)), zone, slot)


def extend_domain(domain: Domain, pallet_parameter: str, place_parameter: str, *,
                  base: str = BASE_OPERATOR, new: str = NEW_OPERATOR) -> Domain:
    """``domain`` with operator ``new`` (a copy of ``base``'s schema), the two static
    type atoms on the place parameter and the marker effect (module docstring).

    Raises :class:`TruckExtensionError` when ``base`` is not in the domain, ``new``
    already is, or a given parameter is not one of ``base``'s.
    """
    names = [a.name for a in domain.actions]
    if base not in names:
        raise TruckExtensionError(f"the learned domain {domain.name!r} has no operator "
                                  f"{base!r} to copy; it has {names}")
    if new in names:
        raise TruckExtensionError(f"the learned domain already has an operator {new!r}")
    source = domain.action(base)
    for parameter in (pallet_parameter, place_parameter):
        if parameter not in source.parameters:
            raise TruckExtensionError(f"{parameter!r} is not a parameter of {base!r} "
                                      f"{source.parameters}")
    slot_type = Atom(SLOT_PREDICATE, (place_parameter,))
    ground_type = Atom(GROUND_PREDICATE, (place_parameter,))
    copy = Action(name=new, parameters=source.parameters,
                  preconditions=(*source.preconditions, slot_type),
                  add_effects=(*source.add_effects,
                               Atom(MARKER_PREDICATE, (pallet_parameter, place_parameter))),
                  del_effects=source.del_effects,
                  inequalities=source.inequalities)
    typed_base = source.model_copy(update={"preconditions": (*source.preconditions,
                                                             ground_type)})
    actions = tuple(typed_base if a.name == base else a for a in domain.actions) + (copy,)
    predicates = (*domain.predicates, Predicate(name=SLOT_PREDICATE, arity=1),
                  Predicate(name=GROUND_PREDICATE, arity=1),
                  Predicate(name=MARKER_PREDICATE, arity=2))
    return domain.model_copy(update={"actions": actions, "predicates": predicates})


class TruckSlotExtension(BaseModel):
    """The slot ``slot`` as the twin of zone ``zone`` (module docstring).

    ``places`` are the ground places of the training scene (they get ``ground_place``);
    ``zone_free_atoms`` are the atoms of ``zone`` in a reference valuation where it is
    free (the free-zone atoms, under ``zone``'s own name).
    """

    model_config = ConfigDict(frozen=True)
    slot: str
    zone: str
    places: tuple[str, ...]
    zone_free_atoms: frozenset[Atom]

    @classmethod
    def from_reference(cls, slot: str, zone: str, places: Iterable[str],
                       reference: Iterable[Atom]) -> TruckSlotExtension:
        """The extension whose free-zone atoms come from ``reference``, a learned
        valuation in which ``zone`` is free. None of its atoms may mention ``zone``: a
        learned domain may say "free" by the absence of atoms (its unload then asks
        nothing of the place); the slot is then free without atoms of its own."""
        atoms = frozenset(a for a in reference if mentions(a, zone))
        return cls(slot=slot, zone=zone, places=tuple(places), zone_free_atoms=atoms)

    def static_atoms(self) -> frozenset[Atom]:
        """``(ground_place p)`` for every training place and ``(truck_slot <slot>)``."""
        return frozenset({Atom(GROUND_PREDICATE, (p,)) for p in self.places}
                         | {Atom(SLOT_PREDICATE, (self.slot,))})

    def slot_free_atoms(self) -> frozenset[Atom]:
        """The slot's atoms while it is free."""
        return rename(self.zone_free_atoms, self.zone, self.slot)

    def truth_uses_slot(self, truth: Iterable[str]) -> bool:
        """Whether a true state (atoms as text) mentions the slot."""
        return any(self.slot in Atom.parse(t).args for t in truth)

    def renamed_truth(self, truth: Iterable[str]) -> frozenset[str] | None:
        """The true state with ``zone`` in the slot's role, or None when ``zone`` is
        itself used in ``truth`` (it cannot play both parts)."""
        atoms = [Atom.parse(t) for t in truth]
        if any(self.zone in a.args for a in atoms):
            return None
        return frozenset(str(a) for a in rename(atoms, self.slot, self.zone))

    def valuation(self, truth: Iterable[str], table: Mapping[frozenset[str], State]
                  ) -> State | None:
        """The learned valuation of a true state of the truck scene, or None when it is
        not recognised (module docstring, "states with the slot"). ``table`` maps true
        states of the training scene to learned valuations; a pallet standing on the slot
        adds its marker atom."""
        truth = frozenset(truth)
        if not self.truth_uses_slot(truth):
            known = table.get(truth)
            if known is None:
                return None
            return frozenset(known) | self.slot_free_atoms() | self.static_atoms()
        renamed = self.renamed_truth(truth)
        known = table.get(renamed) if renamed is not None else None
        if known is None:
            return None
        markers = {self.marker(a.args[0]) for a in map(Atom.parse, truth)
                   if a.predicate == "at" and a.args[1:] == (self.slot,)}
        return self.lift(known) | markers

    def marker(self, pallet: str) -> Atom:
        """``(on_truck_slot <pallet> <slot>)``."""
        return Atom(MARKER_PREDICATE, (pallet, self.slot))

    def lift(self, valuation: Iterable[Atom]) -> State:
        """A valuation with ``zone`` in the slot's role turned into the truck-scene one:
        ``zone``'s atoms go to the slot, ``zone`` gets its free-zone atoms back."""
        valuation = frozenset(valuation)
        rest = frozenset(a for a in valuation if not mentions(a, self.zone))
        return rest | twin_atoms(valuation, self.zone, self.slot) | self.zone_free_atoms \
            | self.static_atoms()


def slot_goal(extension: TruckSlotExtension, goal_with_zone: Iterable[Atom], pallet: str
              ) -> State:
    """The planning goal "``goal_with_zone`` (a learned valuation with the pallet and the
    forklift at the reference zone), but at the slot": its lift plus the marker of
    ``pallet`` on the slot."""
    return extension.lift(goal_with_zone) | {extension.marker(pallet)}


def plan_to_slot(domain: Domain, objects: Iterable[str], start: State, goal: State,
                 *, time_limit_s: float = 30.0) -> list[str]:
    """Fast Downward's plan (as text steps) for the extended task. Raises
    :class:`~bop_core.errors.PlanningError` when there is none or when it does not use
    :data:`NEW_OPERATOR` (the slot's atoms would not route the task). The order of the
    steps is the learned domain's: it is not checked here (see :func:`plan_is_ordered`)."""
    from bop_core.planning.fast_downward import FastDownwardPlanner
    from bop_core.planning.problems import problem_from_atoms

    problem = problem_from_atoms(domain, sorted(objects), start, goal, name="truck_cycle")
    steps = [str(s) for s in FastDownwardPlanner().plan(domain, problem, time_limit_s).steps]
    if not any(s.startswith(f"({NEW_OPERATOR} ") for s in steps):
        raise PlanningError(f"the plan {steps} does not use {NEW_OPERATOR}; the truck "
                            "slot's atoms do not route the task to it")
    return steps


def plan_is_ordered(steps: list[str], slot: str) -> bool:
    """Whether the plan drives to ``slot`` before it unloads there (a learned domain that
    does not tie the unload to the forklift's place may order them the other way)."""
    unload = next((i for i, s in enumerate(steps) if s.startswith(f"({NEW_OPERATOR} ")), None)
    drive = next((i for i, s in enumerate(steps)
                  if s.startswith("(navigate ") and f" {slot}" in s), None)
    return unload is not None and drive is not None and drive < unload
