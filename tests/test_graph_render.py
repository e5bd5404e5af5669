"""DOT text and PNG pictures of transition graphs."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from PIL import Image

from bop_core.graph.bisimulation import minimal_bisimulation
from bop_core.graph.io import read_graph_lp
from bop_core.graph.model import TransitionGraph
from bop_core.graph.render import label_colour, render_png, to_dot

SHARED = Path("/work/shared/graphs")
EDGE_LINE = re.compile(r'^\s*(\d+) -> (\d+) \[label="((?:[^"\\]|\\.)*)", color="(#[0-9a-f]{6})"',
                       re.MULTILINE)


def hex_rgb(colour: str) -> np.ndarray:
    return np.array([int(colour[i:i + 2], 16) for i in (1, 3, 5)])


def test_dot_lists_every_edge_with_its_label_and_one_colour_per_label():
    graph = read_graph_lp(SHARED / "gripper3ops_2x0.lp")
    text = to_dot(graph)
    found = {(int(s), label, int(t)) for s, t, label, _ in EDGE_LINE.findall(text)}
    assert found == graph.transitions()
    colours: dict[str, set[str]] = {}
    for _, _, label, colour in EDGE_LINE.findall(text):
        colours.setdefault(label, set()).add(colour)
    assert all(len(c) == 1 for c in colours.values())
    assert len({next(iter(c)) for c in colours.values()}) == len(graph.labels)
    assert text.startswith('digraph "gripper3ops_2x0" {') and text.rstrip().endswith("}")
    assert all(f"  {n} [" in text for n in graph.nodes)


def test_dot_escapes_quotes_and_shows_snapshot_counts():
    graph = TransitionGraph(name='say "x"', labels=['pick "up"'])
    graph.add_node(0, snapshots=["d0:start", "d1:start"], metadata={"representative": "d0:start"})
    graph.add_node(1)
    graph.add_edge(0, 'pick "up"', 1)
    text = to_dot(graph)
    assert 'digraph "say \\"x\\"" {' in text
    assert 'label="pick \\"up\\""' in text
    assert 'label="0\\n(2 snapshots)"' in text and 'tooltip="d0:start"' in text


def colour_pixels(path: Path, colour: str, tolerance: int = 12) -> int:
    pixels = np.asarray(Image.open(path).convert("RGB")).astype(int)
    return int((np.abs(pixels - hex_rgb(colour)).max(axis=2) <= tolerance).sum())


def test_png_shows_used_label_colours_only(tmp_path: Path):
    graph = read_graph_lp(SHARED / "blocks3ops_3.lp")
    graph.labels.append("UNUSED")
    path = tmp_path / "g.png"
    renderer = render_png(graph, path, use_graphviz=False)
    assert renderer == "matplotlib"
    with Image.open(path) as image:
        assert image.format == "PNG" and min(image.size) >= 400
    for label in ["NEWTOWER", "STACK", "MOVE"]:
        assert colour_pixels(path, label_colour(graph, label)) > 200, label
    assert colour_pixels(path, label_colour(graph, "UNUSED")) == 0
    assert [p.name for p in tmp_path.iterdir()] == ["g.png"]


def test_png_of_large_graph_and_of_a_quotient_with_self_loop(tmp_path: Path):
    big = read_graph_lp(SHARED / "gripper3ops_3x0.lp")  # 88 nodes, 280 edges
    render_png(big, tmp_path / "big.png", use_graphviz=False)
    with Image.open(tmp_path / "big.png") as image:
        assert min(image.size) >= 1000  # scaled up for many nodes
    quotient, _ = minimal_bisimulation(read_graph_lp(SHARED / "hanoi1op_3x2.lp"))
    render_png(quotient, tmp_path / "loop.png", use_graphviz=False)
    assert colour_pixels(tmp_path / "loop.png", label_colour(quotient, "MOVE")) > 50
