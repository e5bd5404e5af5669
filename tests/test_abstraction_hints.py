"""Entity hints: demonstrations name the entities a skill acted on; the ASP search uses them.

The graphs are the physical forklift yard's state space (at most one pallet per place),
generated here from first principles: navigate between places, load a pallet standing at
the forklift's place, unload the carried pallet at a free place. Each edge carries the
entities of its skill, in the platform's order (navigate: [target, source]; load / unload:
[pallet, place]), exactly as forklift demonstrations record them.
"""

from __future__ import annotations

import pytest

from bop_core.abstraction.hints import EntityHints, edge_key, entity_hints
from bop_core.abstraction.solver import ASPAbstractionSolver
from bop_core.abstraction.verify import verify_abstraction
from bop_core.data.demonstration import Demonstration, Snapshot
from bop_core.errors import AbstractionError, DemonstrationError
from bop_core.graph.model import GraphEdge, GraphNode, TransitionGraph


def yard_graph(pallets: list[str], places: list[str], start: list[str], *,
               operator: bool = False) -> tuple[TransitionGraph, EntityHints]:
    """Reachable states ``(forklift place, pallet positions)``, 'F' = on the forks; the
    forklift starts at ``places[0]``. With ``operator`` only the navigations a forklift
    operator shows: with empty forks to a place where a pallet stands, loaded to any place
    (the augmented demonstrations of the forklift plugin)."""
    first = (places[0], tuple(start))
    index = {first: 0}
    edges: dict[tuple[int, str, int], tuple[str, ...]] = {}
    queue = [first]
    while queue:
        state = queue.pop(0)
        at, positions = state
        moves = [("navigate", (p, positions), (p, at)) for p in places
                 if p != at and (not operator or "F" in positions or p in positions)]
        if "F" not in positions:
            moves += [("load_pallet", (at, positions[:i] + ("F",) + positions[i + 1:]),
                       (pallets[i], at)) for i, p in enumerate(positions) if p == at]
        elif at not in positions:
            i = positions.index("F")
            moves.append(("unload_pallet", (at, positions[:i] + (at,) + positions[i + 1:]),
                          (pallets[i], at)))
        for label, nxt, entities in moves:
            if nxt not in index:
                index[nxt] = len(index)
                queue.append(nxt)
            edges[(index[state], label, index[nxt])] = entities
    graph = TransitionGraph(
        name="yard", labels=sorted({lab for _, lab, _ in edges}),
        nodes={i: GraphNode(id=i) for i in index.values()},
        edges=[GraphEdge(source=a, target=b, label=lab) for a, lab, b in sorted(edges)])
    hints = EntityHints(entities=tuple(pallets + places),
                        edges={edge_key(*k): v for k, v in edges.items()})
    return graph, hints


def test_hinted_objects_are_the_entities_and_groundings_follow_the_hints():
    graph, hints = yard_graph(["pallet"], ["site", "zone"], ["site"])
    abstraction = ASPAbstractionSolver(threads=1).solve([graph], time_limit_s=60,
                                                        hints={"yard": hints})
    assert sorted(abstraction.objects) == ["pallet", "site", "zone"]
    groundings = abstraction.stats["edge_groundings"]["yard"]
    for key, entities in hints.edges.items():
        assert tuple(groundings[key][:len(entities)]) == entities, key
    states = abstraction.node_states["yard"]
    verdict = verify_abstraction(graph, abstraction.domain, abstraction.objects, {0: states[0]})
    assert verdict.ok, verdict.reason


def test_two_pallets_three_places_are_learned_with_hints():
    """Five entities: without hints the search finds nothing in minutes (benchmarks)."""
    graph, hints = yard_graph(["a", "b"], ["sa", "sb", "z"], ["sa", "sb"])
    assert (len(graph.nodes), len(graph.edges)) == (36, 96)
    abstraction = ASPAbstractionSolver(threads=2).solve([graph], time_limit_s=90,
                                                        assume_complete=True,
                                                        hints={"yard": hints})
    verdict = verify_abstraction(graph, abstraction.domain, abstraction.objects,
                                 {0: abstraction.node_states["yard"][0]})
    assert verdict.ok, verdict.reason
    assert all(len(a.parameters) == 2 for a in abstraction.domain.actions)


def test_hints_from_demonstrations_keep_the_common_prefix_and_name_bad_metadata():
    graph = TransitionGraph(name="g", labels=["load"], nodes={0: GraphNode(id=0),
                                                             1: GraphNode(id=1)},
                            edges=[GraphEdge(source=0, target=1, label="load",
                                             demonstrations=["d1", "d2"])])

    def demo(demo_id: str, entities) -> Demonstration:
        import numpy as np

        snap = Snapshot(image=np.zeros((4, 4, 3), np.uint8), time=0.0)
        return Demonstration(id=demo_id, times=np.arange(2.0), actions=np.zeros((2, 1)),
                             observations={}, start=snap, end=snap,
                             metadata={"entities": entities})

    hints = entity_hints(graph, [demo("d1", ["p1", "l1"]), demo("d2", ["p1", "l2"])])
    assert hints.edges == {"0 load 1": ("p1",)}
    assert hints.entities == ("l1", "l2", "p1")
    with pytest.raises(DemonstrationError, match="d2.*entities"):
        entity_hints(graph, [demo("d1", ["p1"]), demo("d2", "p1")])
    with pytest.raises(DemonstrationError, match="'d2', which was not given"):
        entity_hints(graph, [demo("d1", ["p1"])])


def test_hints_must_name_known_entities_and_graphs():
    with pytest.raises(AbstractionError, match="not among the graph's entities"):
        EntityHints(entities=("a",), edges={"0 x 1": ("b",)})
    graph, hints = yard_graph(["pallet"], ["site", "zone"], ["site"])
    with pytest.raises(AbstractionError, match="not among the learning graphs"):
        ASPAbstractionSolver(threads=1).solve([graph], hints={"other": hints})


def test_partial_simplification_keeps_preconditions_that_forbid_unobserved_transitions():
    from bop_core.abstraction.solver import simplify_domain, unobserved_transitions
    from bop_core.planning.model import Action, Atom, Domain, Predicate

    mark = Action(name="mark", parameters=("?x",), preconditions=(Atom("p", ("?x",)),),
                  add_effects=(Atom("done", ("?x",)),))
    domain = Domain(name="d", predicates=(Predicate(name="p", arity=1),
                                          Predicate(name="done", arity=1)), actions=(mark,))
    graph = TransitionGraph(name="g", labels=["mark"], nodes={0: GraphNode(id=0),
                                                             1: GraphNode(id=1)},
                            edges=[GraphEdge(source=0, target=1, label="mark")])
    states = {0: frozenset({Atom("p", ("o1",))}),
              1: frozenset({Atom("p", ("o1",)), Atom("done", ("o1",))})}
    objects = ["o1", "o2"]
    bare = domain.model_copy(update={"actions": (mark.model_copy(update={"preconditions": ()}),)})
    # at node 0 mark(o1) is the observed edge; node 1 re-marks o1 (unobserved) ...
    assert unobserved_transitions(domain, graph, objects, states) == 1
    # ... and without (p ?x) mark(o2) is applicable in both nodes as well
    assert unobserved_transitions(bare, graph, objects, states) == 3
    kept = simplify_domain(domain, [graph], {"g": states}, {"g": objects}, partial=True)
    assert kept.actions[0].preconditions == (Atom("p", ("?x",)),)


def test_typed_hints_fix_parameter_types_and_learn_the_yard():
    from bop_core.abstraction.hints import parameter_types

    graph, hints = yard_graph(["a", "b"], ["sa", "sb", "z"], ["sa", "sb"])
    typed = hints.model_copy(update={"types": {"a": "pallet", "b": "pallet", "sa": "place",
                                               "sb": "place", "z": "place"}})
    ids = {lab: k for k, lab in enumerate(graph.labels, start=1)}
    assert parameter_types(typed, ids) == {
        (ids["load_pallet"], 1): "pallet", (ids["load_pallet"], 2): "place",
        (ids["navigate"], 1): "place", (ids["navigate"], 2): "place",
        (ids["unload_pallet"], 1): "pallet", (ids["unload_pallet"], 2): "place"}
    # a partial graph: only the walk pallet a -> z, then b -> sa ... is observed
    walk = graph.model_copy(update={"edges": graph.edges[::3]})
    abstraction = ASPAbstractionSolver(threads=2).solve([walk], time_limit_s=15,
                                                        assume_complete=False,
                                                        hints={"yard": typed})
    kinds = typed.types
    for atoms in abstraction.node_states["yard"].values():
        for atom in atoms:  # no predicate position mixes pallets and places
            for other in atoms:
                if atom.predicate == other.predicate:
                    assert [kinds[x] for x in atom.args] == [kinds[x] for x in other.args]
    with pytest.raises(AbstractionError, match="every entity one label"):
        EntityHints(entities=("a", "b"), types={"a": "pallet"})


def _yard_step(state: tuple[str, tuple[str, ...]], pallets: list[str], step
               ) -> tuple[str, tuple[str, ...]]:
    """One plan step in the true yard semantics (AssertionError where it does not apply)."""
    at, positions = state
    if step.name == "navigate":
        target, source = step.args
        assert source == at, step
        return target, positions
    pallet, place = step.args
    i = pallets.index(pallet)
    assert place == at, step
    if step.name == "load_pallet":
        assert positions[i] == at and "F" not in positions, f"{step}: forks hold {positions}"
        return at, positions[:i] + ("F",) + positions[i + 1:]
    assert positions[i] == "F" and at not in positions, step
    return at, positions[:i] + (at,) + positions[i + 1:]


def test_operator_walks_teach_that_the_forks_hold_one_pallet_and_plan_all_eight_steps():
    """Paper 5.2.2 from a partial graph of operator-like skills (no two-pallet task shown):
    the loaded forklift also drives up to a waiting pallet, so the learned load needs empty
    forks and the plan from zone 2 moves the pallets one after the other."""
    from bop_core.planning.fast_downward import FastDownwardPlanner
    from bop_core.planning.problems import problem_from_atoms

    pallets, places = ["a", "b"], ["z2", "sa", "sb", "z1"]
    graph, hints = yard_graph(pallets, places, ["sa", "sb"], operator=True)
    typed = hints.model_copy(update={"types": {**dict.fromkeys(pallets, "pallet"),
                                               **dict.fromkeys(places, "place")}})
    abstraction = ASPAbstractionSolver(threads=2).solve([graph], time_limit_s=60,
                                                        assume_complete=False,
                                                        hints={"yard": typed})
    states = abstraction.node_states["yard"]
    goal_node = next(e.target for e in graph.edges  # pallets in the zones, forklift at z2
                     if e.label == "unload_pallet" and hints.edges[edge_key(*e.key)][1] == "z2"
                     and _goal_reached(graph, hints, e.target))
    plan = FastDownwardPlanner().plan(abstraction.domain, problem_from_atoms(
        abstraction.domain, sorted(abstraction.objects), states[0], states[goal_node]))
    assert len(plan.steps) == 8, plan.steps
    state = ("z2", ("sa", "sb"))
    for step in plan.steps:
        state = _yard_step(state, pallets, step)
    assert state[1] == ("z1", "z2")


def _goal_reached(graph: TransitionGraph, hints: EntityHints, node: int) -> bool:
    """Whether ``node`` has pallet a in z1 and b in z2: its walk from node 0 says so."""
    import networkx as nx

    walks = nx.DiGraph()
    for e in graph.edges:
        walks.add_edge(e.source, e.target, entities=hints.edges[edge_key(*e.key)],
                       label=e.label)
    path = nx.shortest_path(walks, 0, node)
    state = ("z2", ("sa", "sb"))
    for u, v in zip(path, path[1:], strict=False):
        data = walks.edges[u, v]
        state = _yard_step(state, ["a", "b"], _Step(data["label"], data["entities"]))
    return state == ("z2", ("z1", "z2"))


class _Step:
    def __init__(self, action: str, args: tuple[str, ...]):
        self.name, self.args = action, tuple(args)

    def __repr__(self) -> str:
        return f"({self.name} {' '.join(self.args)})"
