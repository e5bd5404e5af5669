"""Graph I/O: clingo facts (strict reader, round trips, agreement with clingo) and JSON."""

from __future__ import annotations

from pathlib import Path

import clingo
import pytest

from bop_core.errors import GraphFormatError
from bop_core.graph.io import (
    graph_to_lp,
    read_graph,
    read_graph_json,
    read_graph_lp,
    write_graph,
    write_graph_json,
    write_graph_lp,
)
from bop_core.graph.model import TransitionGraph

SHARED = Path("/work/shared/graphs")
SHARED_FILES = sorted(SHARED.glob("*.lp"))


def clingo_atoms(path: Path) -> dict[str, set]:
    """The facts of a file as clingo itself reads them (independent of our parser)."""
    control = clingo.Control(["--warn=none"])
    control.load(str(path))
    control.ground([("base", [])])
    atoms: dict[str, set] = {"node": set(), "edge": set(), "tlabel": set(), "labelname": set()}
    for atom in control.symbolic_atoms:
        sym = atom.symbol
        args = sym.arguments
        if sym.name == "node":
            atoms["node"].add(args[0].number)
        elif sym.name == "edge":
            atoms["edge"].add(tuple(a.number for a in args[0].arguments))
        elif sym.name == "tlabel":
            atoms["tlabel"].add((*(a.number for a in args[0].arguments), args[1].number))
        elif sym.name == "labelname":
            atoms["labelname"].add((args[0].number, args[1].string))
    return atoms


def graph_atoms(graph: TransitionGraph) -> dict[str, set]:
    return {
        "node": set(graph.nodes),
        "edge": {(e.source, e.target) for e in graph.edges},
        "tlabel": {(e.source, e.target, graph.label_id(e.label)) for e in graph.edges},
        "labelname": {(graph.label_id(label), label) for label in graph.labels},
    }


def test_shared_benchmark_files_exist():
    assert len(SHARED_FILES) >= 10


@pytest.mark.parametrize("path", SHARED_FILES, ids=lambda p: p.name)
def test_reader_agrees_with_clingo(path: Path):
    assert graph_atoms(read_graph_lp(path)) == clingo_atoms(path)


@pytest.mark.parametrize("path", SHARED_FILES, ids=lambda p: p.name)
def test_lp_and_json_round_trip(path: Path, tmp_path: Path):
    original = read_graph(path)
    write_graph(original, tmp_path / "g.lp")
    write_graph(original, tmp_path / "g.json")
    for copy in (read_graph(tmp_path / "g.lp"), read_graph(tmp_path / "g.json")):
        assert set(copy.nodes) == set(original.nodes)
        assert copy.transitions() == original.transitions()
        assert copy.labels == original.labels
        assert {lab: copy.label_id(lab) for lab in copy.labels} == \
            {lab: original.label_id(lab) for lab in original.labels}
    # what we write is valid clingo and means the same facts
    assert clingo_atoms(tmp_path / "g.lp") == graph_atoms(original)


def test_header_comment_counts_match_file():
    graph = read_graph_lp(SHARED / "blocks3ops_3.lp")
    assert (len(graph.nodes), len(graph.edges)) == (13, 30)
    assert graph.labels == ["NEWTOWER", "STACK", "MOVE"]


def test_multiple_labels_on_one_pair_and_escaped_names(tmp_path: Path):
    graph = TransitionGraph(name="multi", labels=['say "hi"', "back\\slash"])
    graph.add_node(0)
    graph.add_node(1)
    graph.add_edge(0, 'say "hi"', 1, confidence=0.7, demonstrations=["d1"])
    graph.add_edge(0, "back\\slash", 1)
    graph.add_edge(1, 'say "hi"', 0)
    text = graph_to_lp(graph)
    assert text.count("edge((0,1)).") == 1 and text.count("tlabel((0,1),") == 2
    write_graph_lp(graph, tmp_path / "m.lp")
    back = read_graph_lp(tmp_path / "m.lp")
    assert back.transitions() == graph.transitions() and back.labels == graph.labels
    assert clingo_atoms(tmp_path / "m.lp") == graph_atoms(graph)
    write_graph_json(graph, tmp_path / "m.json")
    full = read_graph_json(tmp_path / "m.json")
    assert full.edges[0].confidence == 0.7 and full.edges[0].demonstrations == ["d1"]


def test_facts_in_any_order_and_trailing_comments(tmp_path: Path):
    path = tmp_path / "shuffled.lp"
    path.write_text('tlabel((1,0),1). % back\nedge((1,0)).\n\n% nodes last\nnode(1).\n'
                    'labelname(1,"go").\nnode(0).\nedge((0,1)).\ntlabel((0,1),1).')
    graph = read_graph_lp(path)
    assert graph.transitions() == {(0, "go", 1), (1, "go", 0)}


GOOD = ['node(0).', 'node(1).', 'labelname(1,"a").', 'edge((0,1)).', 'tlabel((0,1),1).']

BAD_CASES = {
    "unknown_label_id": (GOOD[:4] + ["tlabel((0,1),2)."], 5, "unknown label id 2"),
    "dangling_edge": (GOOD + ["edge((1,7)).", "tlabel((1,7),1)."], 6, "dangling edge"),
    "self_loop": (GOOD + ["edge((1,1)).", "tlabel((1,1),1)."], 6, "self-loop"),
    "truncated": (GOOD[:4] + ["tlabel((0,1),"], 5, "truncated"),
    "missing_period": (GOOD[:4] + ["tlabel((0,1),1)"], 5, "missing final '.'"),
    "missing_period_middle": (["node(0)"] + GOOD[1:], 1, "missing final '.'"),
    "edge_without_tlabel": (GOOD + ["edge((1,0))."], 6, "no tlabel"),
    "tlabel_without_edge": (GOOD + ["tlabel((1,0),1)."], 6, "no edge"),
    "duplicate_node": (GOOD + ["node(1)."], 6, "duplicate declaration of node 1"),
    "duplicate_edge": (GOOD + ["edge((0,1))."], 6, "duplicate declaration of edge"),
    "duplicate_tlabel": (GOOD + ["tlabel((0,1),1)."], 6, "duplicate declaration of tlabel"),
    "duplicate_label_id": (GOOD + ['labelname(1,"b").'], 6, "duplicate declaration of label id"),
    "duplicate_label_name": (GOOD + ['labelname(2,"a").'], 6, "label name"),
    "label_id_gap": (GOOD + ['labelname(3,"c").'], 6, "without gaps"),
    "unknown_predicate": (GOOD + ["arc((0,1))."], 6, "unknown fact 'arc'"),
    "bad_arguments": (GOOD + ["node(x)."], 6, "syntax error in node/1"),
    "negative_node": (GOOD + ["node(-1)."], 6, "syntax error"),
    "two_facts_one_line": (GOOD[:1] + ["node(1). node(2)."] + GOOD[2:], 2, "one fact per line"),
    "block_comment": (GOOD + ["%* x *%"], 6, "block comments"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_reader_rejects_garbage_naming_file_and_line(case: str, tmp_path: Path):
    lines, line, fragment = BAD_CASES[case]
    path = tmp_path / f"{case}.lp"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(GraphFormatError) as info:
        read_graph_lp(path)
    assert info.value.source == str(path)
    assert info.value.line == line, str(info.value)
    assert fragment in str(info.value)
    assert f"{path}:{line}" in str(info.value)


def test_reader_rejects_empty_graph(tmp_path: Path):
    path = tmp_path / "empty.lp"
    path.write_text("% nothing here\n\n")
    with pytest.raises(GraphFormatError, match="empty graph") as info:
        read_graph_lp(path)
    assert info.value.source == str(path) and info.value.line is not None


def test_truncated_copy_of_a_real_file_is_rejected(tmp_path: Path):
    text = (SHARED / "gripper3ops_2x0.lp").read_text()
    path = tmp_path / "cut.lp"
    path.write_text(text[: len(text) // 2 - 3])
    with pytest.raises(GraphFormatError):
        read_graph_lp(path)


def test_writer_refuses_self_loops_and_empty_graphs(tmp_path: Path):
    graph = TransitionGraph(labels=["a"])
    with pytest.raises(GraphFormatError, match="no nodes"):
        write_graph_lp(graph, tmp_path / "e.lp")
    graph.add_node(0)
    graph.add_edge(0, "a", 0)
    with pytest.raises(GraphFormatError, match="self-loop"):
        write_graph_lp(graph, tmp_path / "loop.lp")
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_json_reader_errors(tmp_path: Path):
    broken = tmp_path / "broken.json"
    broken.write_text('{"name": "g",\n "nodes": {\n')
    with pytest.raises(GraphFormatError) as info:
        read_graph_json(broken)
    assert info.value.line is not None and info.value.source == str(broken)

    wrong = tmp_path / "wrong.json"
    wrong.write_text('{"labels": ["a"], "nodes": {"0": {"id": 0}}, '
                     '"edges": [{"source": 0, "target": 3, "label": "a"}]}')
    with pytest.raises(GraphFormatError, match="node 3"):
        read_graph_json(wrong)

    mismatch = tmp_path / "mismatch.json"
    mismatch.write_text('{"nodes": {"0": {"id": 5}}}')
    with pytest.raises(GraphFormatError, match="key must equal the id"):
        read_graph_json(mismatch)

    field = tmp_path / "field.json"
    field.write_text('{"nodes": {"0": {"id": -2}}}')
    with pytest.raises(GraphFormatError, match="nodes.0.id"):
        read_graph_json(field)


def test_unknown_suffix(tmp_path: Path):
    with pytest.raises(GraphFormatError, match="suffix"):
        read_graph(tmp_path / "g.txt")


def test_atomic_write_keeps_old_file_on_failure(tmp_path: Path):
    good = read_graph_lp(SHARED / "blocks3ops_2.lp")
    target = tmp_path / "g.lp"
    write_graph_lp(good, target)
    before = target.read_text()
    bad = good.model_copy(deep=True)
    bad.add_edge(0, "STACK", 0)
    with pytest.raises(GraphFormatError):
        write_graph_lp(bad, target)
    assert target.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["g.lp"]
