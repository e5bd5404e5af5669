"""The labelled state-transition graph G = <V, E, L> of paper section 4.3.1.

Nodes are abstract states, each backed by the snapshots (images plus annotator metadata)
that were merged into it. Edges ``source -label-> target`` carry the skill label, the
annotator's confidence and the ids of the demonstrations that support them. Between two
nodes there is at most one edge per label; further supporting demonstrations are appended.
"""

from __future__ import annotations

from collections.abc import Iterator

from pydantic import BaseModel, Field

from bop_core.errors import GraphFormatError


class GraphNode(BaseModel):
    """An abstract state. ``snapshots`` are paths (relative to the run directory) or ids."""

    id: int = Field(ge=0)
    snapshots: list[str] = []
    metadata: dict = {}


class GraphEdge(BaseModel):
    """A labelled transition with its support."""

    source: int
    target: int
    label: str
    confidence: float = Field(default=1.0, ge=0.0, le=1.0)
    demonstrations: list[str] = []

    @property
    def key(self) -> tuple[int, str, int]:
        return (self.source, self.label, self.target)


class TransitionGraph(BaseModel):
    """A labelled directed graph; ``labels`` fixes the order (and clingo ids, 1-based)."""

    name: str = "graph"
    labels: list[str] = []
    nodes: dict[int, GraphNode] = {}
    edges: list[GraphEdge] = []

    # --- construction -------------------------------------------------------------------
    def add_node(self, node_id: int | None = None, **fields) -> GraphNode:
        """Add a node (next free id when ``node_id`` is None) and return it."""
        if node_id is None:
            node_id = max(self.nodes, default=-1) + 1
        if node_id in self.nodes:
            raise GraphFormatError(f"node {node_id} already exists in graph {self.name!r}")
        node = GraphNode(id=node_id, **fields)
        self.nodes[node_id] = node
        return node

    def add_edge(self, source: int, label: str, target: int, confidence: float = 1.0,
                 demonstrations: list[str] | None = None) -> GraphEdge:
        """Add ``source -label-> target`` or, if present, append its supporting demos.

        The stored confidence is the maximum over supporting judgements.
        """
        for endpoint in (source, target):
            if endpoint not in self.nodes:
                raise GraphFormatError(f"edge {source}-{label}->{target}: node {endpoint} "
                                       f"does not exist in graph {self.name!r}")
        if label not in self.labels:
            self.labels.append(label)
        for edge in self.edges:
            if edge.key == (source, label, target):
                edge.demonstrations.extend(demonstrations or [])
                edge.confidence = max(edge.confidence, confidence)
                return edge
        edge = GraphEdge(source=source, target=target, label=label, confidence=confidence,
                         demonstrations=list(demonstrations or []))
        self.edges.append(edge)
        return edge

    # --- queries ------------------------------------------------------------------------
    def out_edges(self, node_id: int) -> Iterator[GraphEdge]:
        return (e for e in self.edges if e.source == node_id)

    def transitions(self) -> set[tuple[int, str, int]]:
        """The set of ``(source, label, target)`` triples."""
        return {e.key for e in self.edges}

    def label_id(self, label: str) -> int:
        """1-based label index as used by the clingo facts format."""
        return self.labels.index(label) + 1

    def to_networkx(self):
        """A ``networkx.MultiDiGraph`` with edge attribute ``label``."""
        import networkx as nx

        g = nx.MultiDiGraph(name=self.name)
        g.add_nodes_from(self.nodes)
        for e in self.edges:
            g.add_edge(e.source, e.target, key=e.label, label=e.label)
        return g

    def __repr__(self) -> str:
        return (f"TransitionGraph({self.name!r}, {len(self.nodes)} nodes, {len(self.edges)} edges, "
                f"labels={self.labels})")
