"""State-transition graphs: construction from demonstrations, I/O, bisimulation."""

from bop_core.graph.model import GraphEdge, GraphNode, TransitionGraph

__all__ = ["GraphEdge", "GraphNode", "TransitionGraph"]
