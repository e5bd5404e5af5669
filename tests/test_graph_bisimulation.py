"""Minimal bisimulation: known quotients, and properties against a naive fixpoint check."""

from __future__ import annotations

import random
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from bop_core.graph.bisimulation import bisimulation_blocks, minimal_bisimulation
from bop_core.graph.io import read_graph_lp
from bop_core.graph.model import TransitionGraph

SHARED = Path("/work/shared/graphs")


def make_graph(n: int, edges: list[tuple[int, str, int]],
               labels=("a", "b", "c")) -> TransitionGraph:
    graph = TransitionGraph(name="g", labels=list(labels))
    for node in range(n):
        graph.add_node(node, snapshots=[f"s{node}"], metadata={"members": [node]})
    for source, label, target in edges:
        graph.add_edge(source, label, target, demonstrations=[f"d{source}{label}{target}"])
    return graph


def naive_bisimilarity(left: TransitionGraph, right: TransitionGraph) -> set[tuple[int, int]]:
    """Greatest bisimulation between two graphs by deleting violating pairs until stable."""
    succ_l = {n: {(e.label, e.target) for e in left.out_edges(n)} for n in left.nodes}
    succ_r = {n: {(e.label, e.target) for e in right.out_edges(n)} for n in right.nodes}
    relation = {(p, q) for p in left.nodes for q in right.nodes}
    changed = True
    while changed:
        changed = False
        for p, q in list(relation):
            forth = all(any(b == a and (p2, q2) in relation for b, q2 in succ_r[q])
                        for a, p2 in succ_l[p])
            back = all(any(a == b and (p2, q2) in relation for a, p2 in succ_l[p])
                       for b, q2 in succ_r[q])
            if not (forth and back):
                relation.discard((p, q))
                changed = True
    return relation


def test_duplicated_equivalent_nodes_collapse_to_known_quotient():
    graph = make_graph(5, [(0, "a", 1), (0, "a", 2), (1, "b", 3), (2, "b", 4)])
    quotient, blocks = minimal_bisimulation(graph)
    assert blocks == {0: 0, 1: 1, 2: 1, 3: 2, 4: 2}
    assert quotient.transitions() == {(0, "a", 1), (1, "b", 2)}
    assert quotient.nodes[1].snapshots == ["s1", "s2"]
    assert quotient.nodes[1].metadata["merged_nodes"] == [1, 2]
    assert quotient.nodes[1].metadata["members"] == [1, 2]
    merged_edge = next(e for e in quotient.edges if e.label == "b")
    assert sorted(merged_edge.demonstrations) == ["d1b3", "d2b4"]
    assert quotient.labels == graph.labels


def test_non_equivalent_nodes_stay_apart():
    graph = make_graph(5, [(0, "a", 1), (0, "a", 2), (1, "b", 3), (2, "c", 4)])
    quotient, blocks = minimal_bisimulation(graph)
    assert blocks[1] != blocks[2]
    assert blocks[3] == blocks[4]  # both are dead ends
    assert len(quotient.nodes) == 4


def test_difference_deep_in_the_future_separates():
    # chains 0->1->2->3 and 4->5->6 of "a" differ in length: no two heads are bisimilar
    graph = make_graph(7, [(0, "a", 1), (1, "a", 2), (2, "a", 3), (4, "a", 5), (5, "a", 6)])
    _, blocks = minimal_bisimulation(graph)
    assert blocks[0] != blocks[4] and blocks[1] == blocks[4] and blocks[3] == blocks[6]


def test_single_label_graph_without_dead_ends_collapses_to_one_node():
    # With one label and a successor everywhere, the universal relation is a bisimulation.
    graph = read_graph_lp(SHARED / "hanoi1op_3x3.lp")
    quotient, blocks = minimal_bisimulation(graph)
    assert set(blocks.values()) == {0}
    assert quotient.transitions() == {(0, "MOVE", 0)}


def test_benchmark_blocks_graph_merges_symmetric_states():
    graph = read_graph_lp(SHARED / "blocks3ops_2.lp")
    quotient, blocks = minimal_bisimulation(graph)
    assert blocks == {0: 0, 1: 1, 2: 1}
    assert quotient.transitions() == {(0, "STACK", 1), (1, "NEWTOWER", 0)}


def test_empty_graph():
    quotient, blocks = minimal_bisimulation(TransitionGraph())
    assert blocks == {} and not quotient.nodes


graphs = st.integers(min_value=1, max_value=7).flatmap(
    lambda n: st.tuples(
        st.just(n),
        st.lists(st.tuples(st.integers(0, n - 1), st.sampled_from(["a", "b"]),
                           st.integers(0, n - 1)), max_size=14, unique=True)))


@settings(max_examples=150, deadline=None)
@given(graphs)
def test_blocks_are_exactly_the_bisimilarity_classes(spec):
    graph = make_graph(*spec, labels=("a", "b"))
    blocks = bisimulation_blocks(graph)
    bisimilar = naive_bisimilarity(graph, graph)
    for p in graph.nodes:
        for q in graph.nodes:
            assert (blocks[p] == blocks[q]) == ((p, q) in bisimilar)


@settings(max_examples=100, deadline=None)
@given(graphs)
def test_quotient_is_bisimilar_minimal_and_idempotent(spec):
    graph = make_graph(*spec, labels=("a", "b"))
    quotient, blocks = minimal_bisimulation(graph)
    relation = naive_bisimilarity(graph, quotient)
    assert all((node, blocks[node]) in relation for node in graph.nodes)
    # minimal: distinct blocks are not bisimilar to each other
    inner = naive_bisimilarity(quotient, quotient)
    assert inner == {(b, b) for b in quotient.nodes}
    again, identity = minimal_bisimulation(quotient)
    assert identity == {b: b for b in quotient.nodes}
    assert again.transitions() == quotient.transitions()
    # block ids: numbered by smallest member, so 0..k-1 in order of first appearance
    firsts = [blocks[n] for n in sorted(graph.nodes)]
    assert sorted(set(firsts)) == list(range(len(quotient.nodes)))
    assert [b for i, b in enumerate(firsts) if b not in firsts[:i]] == sorted(set(firsts))


@settings(max_examples=50, deadline=None)
@given(graphs, st.integers(0, 2**16))
def test_blocks_do_not_depend_on_edge_order(spec, seed):
    n, edges = spec
    shuffled = list(edges)
    random.Random(seed).shuffle(shuffled)
    assert bisimulation_blocks(make_graph(n, edges)) == bisimulation_blocks(make_graph(n, shuffled))
