"""Pictures of a transition graph: DOT text and PNG.

Each label gets one colour (by its position in ``graph.labels``, so the same label has the
same colour in a graph and in its bisimulation quotient). :func:`render_png` uses the
Graphviz ``dot`` program when it is on ``PATH`` and otherwise draws with matplotlib on a
networkx Kamada-Kawai layout (seeded, deterministic), which stays legible for 16-90 nodes: edge
labels are written on the edges up to :data:`MAX_EDGE_TEXTS` edges, beyond which the
colour legend carries the labels.
"""

from __future__ import annotations

import io
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np

from bop_core.graph.io import atomic_write_bytes
from bop_core.graph.model import TransitionGraph

#: Colours for labels 1, 2, ... (Tableau 10 then darker variants); cycled beyond 20.
LABEL_COLOURS = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf", "#0b3c5d", "#a04000", "#145a32", "#7b241c", "#4a235a", "#4d3227",
    "#880e4f", "#3b3b3b", "#5d5f0f", "#0e6655",
]
#: Above this many edges the PNG shows labels only through colour and legend.
MAX_EDGE_TEXTS = 150


def label_colour(graph: TransitionGraph, label: str) -> str:
    """The hex colour of ``label`` in pictures of ``graph``."""
    return LABEL_COLOURS[(graph.label_id(label) - 1) % len(LABEL_COLOURS)]


def _dot_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def _node_caption(graph: TransitionGraph, node_id: int) -> str:
    count = len(graph.nodes[node_id].snapshots)
    return f"{node_id}\n({count} snapshot{'s' if count != 1 else ''})" if count else str(node_id)


def to_dot(graph: TransitionGraph) -> str:
    """The graph in Graphviz DOT: one ``a -> b`` line per labelled edge, coloured by label.

    A node's tooltip names its representative snapshot and image when it has them.
    """
    lines = [f"digraph {_dot_string(graph.name)} {{",
             '  graph [rankdir=LR, fontname="Helvetica", overlap=false];',
             '  node [shape=ellipse, style=filled, fillcolor="#f2f2f2", fontname="Helvetica"];',
             '  edge [fontname="Helvetica", fontsize=10];']
    for node_id in sorted(graph.nodes):
        metadata = graph.nodes[node_id].metadata
        tooltip = " ".join(str(metadata[k]) for k in ("representative", "image")
                           if metadata.get(k))
        attrs = f"label={_dot_string(_node_caption(graph, node_id))}"
        if tooltip:
            attrs += f", tooltip={_dot_string(tooltip)}"
        lines.append(f"  {node_id} [{attrs}];")
    for edge in graph.edges:
        colour = label_colour(graph, edge.label)
        lines.append(f"  {edge.source} -> {edge.target} [label={_dot_string(edge.label)}, "
                     f'color="{colour}", fontcolor="{colour}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"


def _layout(graph: TransitionGraph) -> dict[int, np.ndarray]:
    """Kamada-Kawai positions started from a seeded spring layout (deterministic);
    unreachable pairs count as one more than the diameter so components sit side by side
    instead of far apart."""
    import networkx as nx

    undirected = nx.Graph()
    undirected.add_nodes_from(sorted(graph.nodes))
    undirected.add_edges_from((e.source, e.target) for e in graph.edges if e.source != e.target)
    if len(undirected) <= 2:
        return {n: np.array([float(i), 0.0]) for i, n in enumerate(sorted(graph.nodes))}
    lengths = dict(nx.shortest_path_length(undirected))
    far = 1 + max((d for row in lengths.values() for d in row.values()), default=0)
    dist = {a: {b: lengths[a].get(b, far) for b in undirected} for a in undirected}
    start = nx.spring_layout(undirected, seed=0)  # a good start makes Kamada-Kawai fast
    return nx.kamada_kawai_layout(undirected, dist=dist, pos=start)


def _draw_matplotlib(graph: TransitionGraph) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, FancyArrowPatch

    n = max(len(graph.nodes), 1)
    side = min(22.0, 5.0 + 1.5 * math.sqrt(n))
    figure = Figure(figsize=(side, side), dpi=100)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    axes.set_aspect("equal")
    axes.axis("off")
    positions = _layout(graph)
    xy = np.array(list(positions.values())) if positions else np.zeros((1, 2))
    span = float(np.ptp(xy, axis=0).max()) or 1.0
    radius = 0.5 * span / (math.sqrt(n) * 2.6 + 1.0)
    node_font = max(6.0, 12.0 - n / 15.0)
    edge_font = max(5.0, 9.0 - n / 20.0)
    show_text = len(graph.edges) <= MAX_EDGE_TEXTS
    pair_count: dict[tuple[int, int], int] = {}
    pairs = {(e.source, e.target) for e in graph.edges}
    for edge in graph.edges:
        colour = label_colour(graph, edge.label)
        start, end = positions[edge.source], positions[edge.target]
        if edge.source == edge.target:
            k = pair_count.get((edge.source, edge.source), 0)
            pair_count[(edge.source, edge.source)] = k + 1
            loop_r = radius * (0.6 + 0.3 * k)
            centre = start + np.array([0.0, radius + loop_r])
            axes.add_patch(Circle(tuple(centre), loop_r, fill=False, color=colour, lw=1.6))
            if show_text:
                axes.text(centre[0], centre[1] + loop_r, edge.label, color=colour,
                          fontsize=edge_font, ha="center", va="bottom")
            continue
        k = pair_count.get((edge.source, edge.target), 0)
        pair_count[(edge.source, edge.target)] = k + 1
        bend = (0.12 if (edge.target, edge.source) in pairs else 0.0) + 0.12 * k
        axes.add_patch(FancyArrowPatch(tuple(start), tuple(end), arrowstyle="-|>",
                                       mutation_scale=12, color=colour, lw=1.6,
                                       connectionstyle=f"arc3,rad={bend}",
                                       shrinkA=0, shrinkB=0,
                                       patchA=Circle(tuple(start), radius),
                                       patchB=Circle(tuple(end), radius)))
        if show_text:
            d = end - start
            middle = (start + end) / 2 + 0.5 * bend * np.array([d[1], -d[0]])
            axes.text(middle[0], middle[1], edge.label, color=colour, fontsize=edge_font,
                      ha="center", va="center",
                      bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none",
                            "alpha": 0.75})
    for node_id, (x, y) in positions.items():
        axes.add_patch(Circle((x, y), radius, facecolor="#f2f2f2", edgecolor="#333333",
                              lw=1.0, zorder=3))
        axes.text(x, y, str(node_id), fontsize=node_font, ha="center", va="center", zorder=4)
    margin = 3 * radius
    axes.set_xlim(xy[:, 0].min() - margin, xy[:, 0].max() + margin)
    axes.set_ylim(xy[:, 1].min() - margin, xy[:, 1].max() + margin)
    used = [label for label in graph.labels if any(e.label == label for e in graph.edges)]
    if used:
        axes.legend(handles=[Line2D([0], [0], color=label_colour(graph, label), lw=3,
                                    label=label) for label in used],
                    loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=10, frameon=False)
    axes.set_title(f"{graph.name}: {len(graph.nodes)} nodes, {len(graph.edges)} edges")
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", bbox_inches="tight")
    return buffer.getvalue()


def _draw_graphviz(graph: TransitionGraph, dot_program: str) -> bytes | None:
    try:
        done = subprocess.run([dot_program, "-Tpng"], input=to_dot(graph).encode(),
                              capture_output=True, timeout=120, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout if done.returncode == 0 and done.stdout else None


def render_png(graph: TransitionGraph, path: str | Path, use_graphviz: bool = True) -> str:
    """Draw ``graph`` as a PNG at ``path`` (atomic write); returns the renderer used,
    ``"graphviz"`` or ``"matplotlib"``."""
    dot_program = shutil.which("dot") if use_graphviz else None
    data = _draw_graphviz(graph, dot_program) if dot_program else None
    renderer = "graphviz"
    if data is None:
        data, renderer = _draw_matplotlib(graph), "matplotlib"
    atomic_write_bytes(path, data)
    return renderer
