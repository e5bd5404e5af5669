"""Models from the paper used as test data by several test modules."""

from bop_core.planning.model import Action, Atom, Domain, Predicate

# The paper's raw ASP output for the full forklift graph (appendix "Gross ASP Outputs"):
# p1 = free_forklift, p2 = free_location, p3 = forklift_at, p4 = loaded_pallet, p5 = at.
PAPER_RAW_FORKLIFT = Domain(
    name="learned",
    predicates=(Predicate(name="p1", arity=0), Predicate(name="p2", arity=1),
                Predicate(name="p3", arity=1), Predicate(name="p4", arity=1),
                Predicate(name="p5", arity=2)),
    actions=(
        Action(name="MOVE", parameters=("?x1", "?x2"),
               preconditions=(Atom("p2", ("?x1",)), Atom("p3", ("?x2",))),
               add_effects=(Atom("p3", ("?x1",)), Atom("p2", ("?x2",))),
               del_effects=(Atom("p2", ("?x1",)), Atom("p3", ("?x2",))),
               inequalities=(("?x1", "?x2"),)),
        Action(name="UNLOAD", parameters=("?x1", "?x2"),
               preconditions=(Atom("p3", ("?x2",)), Atom("p4", ("?x1",))),
               add_effects=(Atom("p1"), Atom("p5", ("?x1", "?x2"))),
               del_effects=(Atom("p4", ("?x1",)),)),
        Action(name="LOAD", parameters=("?x1", "?x2"),
               preconditions=(Atom("p1"), Atom("p3", ("?x2",)), Atom("p5", ("?x1", "?x2"))),
               add_effects=(Atom("p4", ("?x1",)),),
               del_effects=(Atom("p1"), Atom("p5", ("?x1", "?x2")))),
    ),
)
