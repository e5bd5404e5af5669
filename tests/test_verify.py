"""The independent verifier: full and partial graphs, right and wrong models."""

from __future__ import annotations

import random
import re
import time
from pathlib import Path

import networkx as nx
import pytest

from bop_core.errors import VerificationError
from bop_core.graph.io import read_graph
from bop_core.graph.model import GraphEdge, GraphNode, TransitionGraph
from bop_core.planning.domains import load_domain, load_task
from bop_core.planning.model import Atom, State
from bop_core.planning.state_space import forklift_state_graph, state_space

OBJECTS = ["o1", "o2", "o3", "o4"]
GRAPHS = Path(__file__).resolve().parents[2] / "shared" / "graphs"
if not GRAPHS.is_dir():
    GRAPHS = Path("/work/shared/graphs")

from paper_models import PAPER_RAW_FORKLIFT as RAW  # noqa: E402

RENAME = {"free_forklift": "p1", "free_location": "p2", "forklift_at": "p3",
          "loaded_pallet": "p4", "at": "p5"}


def _raw_states(states: dict[int, State]) -> dict[int, State]:
    return {n: frozenset(Atom(RENAME[a.predicate], a.args) for a in s) for n, s in states.items()}


def _graph(nodes, edges, labels=None) -> TransitionGraph:
    edges = list(edges)
    return TransitionGraph(name="g", labels=labels or sorted({label for _, label, _ in edges}),
                           nodes={n: GraphNode(id=n) for n in nodes},
                           edges=[GraphEdge(source=s, target=t, label=label)
                                  for s, label, t in edges])


@pytest.fixture(scope="module")
def forklift():
    graph, states = forklift_state_graph()
    return load_domain("forklift"), graph, states


def _verify(*args, **kwargs):
    from bop_core.abstraction.verify import verify_abstraction

    return verify_abstraction(*args, **kwargs)


# --- full graphs ------------------------------------------------------------------------


def test_the_true_domain_verifies_with_a_mapping_that_respects_valuations(forklift):
    domain, graph, states = forklift
    result = _verify(graph, domain, OBJECTS, states)
    assert result.ok, result.reason
    assert result.reachable_states == 16 and result.counts["model_edges"] == 32
    assert result.valuations == states
    assert sorted(result.mapping) == sorted(graph.nodes)


def test_the_papers_raw_asp_model_verifies_on_upper_case_labels(forklift):
    _, graph, states = forklift
    upper = _graph(graph.nodes, [(e.source, e.label.upper(), e.target) for e in graph.edges])
    assert _verify(upper, RAW, OBJECTS, _raw_states(states)).ok
    assert _verify(graph, RAW, OBJECTS, _raw_states(states)).ok  # 'move' -> MOVE


def test_node_ids_need_not_follow_search_order(forklift):
    domain, graph, states = forklift
    rng = random.Random(7)
    others = [n for n in graph.nodes if n != 0]
    perm = dict(zip(others, rng.sample(others, len(others)), strict=True)) | {0: 0}
    shuffled = _graph([perm[n] for n in graph.nodes],
                      [(perm[e.source], e.label, perm[e.target]) for e in graph.edges])
    moved = {perm[n]: s for n, s in states.items()}
    result = _verify(shuffled, domain, OBJECTS, moved)
    assert result.ok, result.reason
    assert result.valuations == moved


def test_swapped_valuations_fail_and_say_the_structure_matches(forklift):
    domain, graph, states = forklift
    swapped = dict(states)
    swapped[3], swapped[9] = states[9], states[3]
    result = _verify(graph, domain, OBJECTS, swapped)
    assert not result.ok
    assert "only under a node mapping that contradicts node_states" in result.reason
    wrong_edges = [re.match(r"graph edge (\d+) -\w+-> (\d+) ", p) for p in result.problems]
    touched = [{int(m.group(1)), int(m.group(2))} for m in wrong_edges if m]
    assert touched and all(pair & {3, 9} for pair in touched)
    with pytest.raises(VerificationError):
        result.raise_if_failed()


def test_a_model_with_a_missing_delete_effect_fails(forklift):
    _, graph, states = forklift
    load = RAW.actions[2].model_copy(update={"del_effects": (Atom("p5", ("?x1", "?x2")),)})
    wrong = RAW.model_copy(update={"actions": (*RAW.actions[:2], load)})
    result = _verify(graph, wrong, OBJECTS, _raw_states(states))
    assert not result.ok
    assert "does not regenerate" in result.reason
    assert result.reachable_states != 16 or result.problems


def test_a_graph_missing_a_node_fails_in_full_mode(forklift):
    domain, graph, states = forklift
    drop = 15
    smaller = _graph([n for n in graph.nodes if n != drop],
                     [(e.source, e.label, e.target) for e in graph.edges
                      if drop not in (e.source, e.target)])
    result = _verify(smaller, domain, OBJECTS, {n: s for n, s in states.items() if n != drop})
    assert not result.ok
    assert "the model reaches 16 states from node 0's valuation, the graph has 15 nodes" in (
        result.problems)


def test_only_node_0_valued_is_completed_by_isomorphism(forklift):
    domain, graph, states = forklift
    result = _verify(graph, domain, OBJECTS, {0: states[0]})
    assert result.ok, result.reason
    assert result.valuations[0] == states[0] and len(result.valuations) == 16
    assert len(set(result.valuations.values())) == 16
    node_of = {state: n for n, state in states.items()}
    transitions = graph.transitions()
    for e in graph.edges:  # the completed valuations explain every edge
        source, target = result.valuations[e.source], result.valuations[e.target]
        assert (node_of[source], e.label, node_of[target]) in transitions


def test_bad_inputs_are_reported_not_raised(forklift):
    domain, graph, states = forklift
    dup = dict(states)
    dup[5] = states[4]
    assert "same valuation" in _verify(graph, domain, OBJECTS, dup).reason
    no_zero = {n: s for n, s in states.items() if n != 0}
    assert "no valuation of node 0" in _verify(graph, domain, OBJECTS, no_zero).reason
    odd = dict(states)
    odd[2] = states[2] | {Atom("lifted", ("o1",))}
    assert "does not fit" in _verify(graph, domain, OBJECTS, odd).reason
    relabelled = _graph(graph.nodes, [(e.source, "drive" if e.label == "move" else e.label,
                                       e.target) for e in graph.edges])
    assert "graph label 'drive' has no action" in _verify(relabelled, domain, OBJECTS,
                                                          states).reason


def test_state_bound_is_reported(forklift):
    domain, graph, states = forklift
    result = _verify(graph, domain, OBJECTS, states, max_states=5)
    assert not result.ok and result.counts["state_bound_hit"] == 1


@pytest.mark.skipif(not GRAPHS.is_dir(), reason="benchmark graphs (shared/graphs) not present")
@pytest.mark.parametrize(("problem_name", "graph_file"), [("gripper_3", "gripper3ops_3x0"),
                                                          ("blocks3ops_3", "blocks3ops_3")])
def test_benchmark_graphs_verify_fast_and_a_crippled_domain_does_not(problem_name, graph_file):
    domain, problem = load_task(problem_name)
    ours, states = state_space(domain, problem)
    bench = read_graph(GRAPHS / f"{graph_file}.lp")

    def digraph(g, lower):
        d = nx.DiGraph()
        d.add_nodes_from(g.nodes)
        for e in g.edges:
            d.add_edge(e.source, e.target, label=e.label.lower() if lower else e.label)
        return d

    matcher = nx.algorithms.isomorphism.DiGraphMatcher(
        digraph(bench, True), digraph(ours, False),
        edge_match=lambda a, b: a["label"] == b["label"])
    assert matcher.is_isomorphic()
    valuations = {n: states[m] for n, m in matcher.mapping.items()}
    started = time.perf_counter()
    full = _verify(bench, domain, problem.objects, valuations)
    only_start = _verify(bench, domain, problem.objects, {0: valuations[0]})
    elapsed = time.perf_counter() - started
    assert full.ok, full.reason
    assert only_start.ok, only_start.reason
    assert elapsed < 1.0, elapsed
    crippled = domain.model_copy(update={"actions": domain.actions[:-1]})
    assert not _verify(bench, crippled, problem.objects, valuations).ok


# --- partial graphs ---------------------------------------------------------------------


def _partial(graph: TransitionGraph, states, seed: int, drop_node: int, keep: float):
    rng = random.Random(seed)
    kept_nodes = [n for n in graph.nodes if n != drop_node]
    kept_edges = [(e.source, e.label, e.target) for e in graph.edges
                  if drop_node not in (e.source, e.target) and rng.random() < keep]
    return (_graph(kept_nodes, kept_edges, labels=list(graph.labels)),
            {n: states[n] for n in kept_nodes})


def test_partial_graph_is_explained_and_unobserved_transitions_counted(forklift):
    domain, graph, states = forklift
    part, valued = _partial(graph, states, seed=3, drop_node=11, keep=0.7)
    result = _verify(part, RAW, OBJECTS, _raw_states(valued), partial=True)
    assert result.ok, result.reason
    from_kept = [e for e in graph.edges if e.source != 11]
    assert result.counts["unobserved_transitions"] == len(from_kept) - len(part.edges)
    assert result.counts["transitions_to_unobserved_states"] == sum(
        1 for e in from_kept if e.target == 11)
    assert result.reachable_states == 16
    # the same partial graph is not a full state space
    assert not _verify(part, RAW, OBJECTS, _raw_states(valued)).ok


def test_partial_graph_with_an_unexplained_edge_fails(forklift):
    domain, graph, states = forklift
    part, valued = _partial(graph, states, seed=5, drop_node=7, keep=1.0)
    source, _, target = next((e.source, e.label, e.target) for e in part.edges
                             if e.label == "move")
    wrong = _graph(part.nodes, [(e.source, e.label, e.target) for e in part.edges]
                   + [(source, "load", target)])
    result = _verify(wrong, domain, OBJECTS, valued, partial=True)
    assert not result.ok
    assert f"graph edge {source} -load-> {target}" in result.reason
    assert result.counts["unrealised_edges"] == 1


def test_partial_mode_needs_every_valuation(forklift):
    domain, graph, states = forklift
    part, valued = _partial(graph, states, seed=1, drop_node=4, keep=1.0)
    del valued[2]
    result = _verify(part, domain, OBJECTS, valued, partial=True)
    assert not result.ok and "missing for [2]" in result.reason
