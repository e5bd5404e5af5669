"""Minimal forward bisimulation of a labelled transition graph (paper section 4.3.2).

Two nodes are bisimilar when, for every label, each transition of one can be matched by a
transition of the other with the same label into bisimilar nodes. Nodes carry no
propositions, so the coarsest such partition is computed by signature refinement starting
from a single block: a node's signature is its current block together with the set of
``(label, block of target)`` pairs of its outgoing edges; blocks are split by signature
until the number of blocks stops growing. Each round costs O(edges); at most ``|nodes|``
rounds are needed.

Block ids are deterministic: blocks are numbered 0, 1, ... in the order of their smallest
member node id, so the result does not depend on the order of edges or node insertion.
"""

from __future__ import annotations

from bop_core.graph.model import TransitionGraph


def bisimulation_blocks(graph: TransitionGraph,
                        initial: dict[int, int] | None = None) -> dict[int, int]:
    """The coarsest forward-bisimulation partition as a map ``node id -> block id``.

    ``initial`` (node id -> class) starts the refinement from a partition instead of one
    block, so nodes of different classes are never merged (e.g. the sinks of a partial
    graph, whose futures were simply not observed).
    """
    nodes = sorted(graph.nodes)
    successors: dict[int, set[tuple[str, int]]] = {n: set() for n in nodes}
    for edge in graph.edges:
        successors[edge.source].add((edge.label, edge.target))
    start: dict[tuple, int] = {}
    block = {n: start.setdefault(("class", (initial or {}).get(n, 0)), len(start))
             for n in nodes}
    count = len(start)
    while True:
        numbering: dict[tuple, int] = {}
        refined: dict[int, int] = {}
        for node in nodes:
            signature = (block[node],
                         frozenset((label, block[target]) for label, target in successors[node]))
            refined[node] = numbering.setdefault(signature, len(numbering))
        if len(numbering) == count:
            return refined
        block, count = refined, len(numbering)


def _merge_metadata(members: list[dict]) -> dict:
    """Lists are concatenated in member order; other values come from the first member
    that has the key."""
    merged: dict = {}
    for metadata in members:
        for key, value in metadata.items():
            if key not in merged:
                merged[key] = list(value) if isinstance(value, list) else value
            elif isinstance(value, list) and isinstance(merged[key], list):
                merged[key].extend(value)
    return merged


def quotient_graph(graph: TransitionGraph, blocks: dict[int, int],
                   name: str | None = None) -> TransitionGraph:
    """The graph whose nodes are the blocks of ``blocks`` (``node id -> block id``).

    A block node keeps the union of its members' snapshots (in member id order) and
    merged metadata (see :func:`_merge_metadata`) plus ``metadata['merged_nodes']`` (the
    member ids) and, when members carry ``ground_truth_state``,
    ``metadata['ground_truth_states']`` (the distinct ones). An edge ``b -L-> c`` exists
    when some member of ``b`` has an ``L`` edge into a member of ``c``; it is supported by
    the union of those edges' demonstrations, with the largest of their confidences.
    Labels keep the original order (and so their clingo ids). Edges between two members of
    one block become self-loops of that block.
    """
    quotient = TransitionGraph(name=name or graph.name, labels=list(graph.labels))
    members: dict[int, list[int]] = {}
    for node_id in sorted(graph.nodes):
        members.setdefault(blocks[node_id], []).append(node_id)
    for block_id in sorted(members):
        nodes = [graph.nodes[n] for n in members[block_id]]
        snapshots = list(dict.fromkeys(s for node in nodes for s in node.snapshots))
        metadata = _merge_metadata([node.metadata for node in nodes])
        metadata["merged_nodes"] = list(members[block_id])
        states = [node.metadata["ground_truth_state"] for node in nodes
                  if "ground_truth_state" in node.metadata]
        if states:
            metadata["ground_truth_states"] = [s for i, s in enumerate(states)
                                               if s not in states[:i]]
        quotient.add_node(block_id, snapshots=snapshots, metadata=metadata)
    for edge in graph.edges:
        merged = quotient.add_edge(blocks[edge.source], edge.label, blocks[edge.target],
                                   confidence=edge.confidence,
                                   demonstrations=list(edge.demonstrations))
        merged.demonstrations = list(dict.fromkeys(merged.demonstrations))
    return quotient


def minimal_bisimulation(graph: TransitionGraph,
                         name: str | None = None) -> tuple[TransitionGraph, dict[int, int]]:
    """The bisimulation quotient of ``graph`` and the map ``node id -> block id``.

    The quotient is the smallest graph bisimilar to ``graph``; applying this function to
    it again returns an isomorphic graph with identity block map.
    """
    blocks = bisimulation_blocks(graph)
    return quotient_graph(graph, blocks, name=name), blocks
