"""Read and write transition graphs as JSON and as clingo facts.

Two formats:

- JSON (``.json``): the :class:`~bop_core.graph.model.TransitionGraph` record as pydantic
  dumps it, snapshots and metadata included. Lossless.
- clingo facts (``.lp``): the learner-strips benchmark format of ``/work/shared/graphs/``,
  one fact per line::

      node(N).                 a node, N a non-negative integer
      labelname(L,"NAME").     label index L (1-based, no gaps) is called NAME
      edge((N1,N2)).           a directed transition N1 -> N2
      tlabel((N1,N2),L).       the transition N1 -> N2 carries label L

  Lines starting with ``%`` are comments, as is anything after ``%`` following a fact.
  One ``edge`` fact per node pair; several ``tlabel`` facts may label the same pair with
  different labels. Only structure survives this format (no snapshots, confidences or
  supporting demonstrations).

Node snapshot images are saved as PNG under ``snapshots/`` in the run directory
(:func:`write_snapshot_images`), so a node can be opened from its metadata.

The clingo reader parses line by line so every error names the file and the line; it
rejects unknown label ids, dangling edges, self-loops, empty graphs, truncated files,
edges without a label, labels without an edge, duplicate declarations and syntax errors.
Every write goes to a temporary file in the target folder and is then renamed over the
target, so an interrupted write never leaves a half-written graph behind.
"""

from __future__ import annotations

import hashlib
import io
import json
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from bop_core.data.demonstration import Demonstration
from bop_core.errors import DemonstrationError, GraphFormatError

# atomic writes live in bop_core.fileio (light: no numpy/pydantic); re-exported here
from bop_core.fileio import atomic_write_bytes, atomic_write_text  # noqa: E402,F401
from bop_core.graph.model import TransitionGraph

# --- consistency ------------------------------------------------------------------------


def check_graph_consistency(graph: TransitionGraph, source: str | Path | None = None) -> None:
    """Raise :class:`GraphFormatError` if ``graph`` is internally inconsistent.

    Checks: node dict keys equal node ids, every edge endpoint is a node, every edge label
    is in ``graph.labels``, labels are unique, and no ``(source, label, target)`` repeats.
    """
    for key, node in graph.nodes.items():
        if key != node.id:
            raise GraphFormatError(f"nodes[{key!r}] has id {node.id}; the key must equal the id",
                                   source)
    if len(set(graph.labels)) != len(graph.labels):
        raise GraphFormatError(f"labels contain duplicates: {graph.labels}", source)
    seen: set[tuple[int, str, int]] = set()
    for index, edge in enumerate(graph.edges):
        where = f"edges[{index}] {edge.source}-{edge.label}->{edge.target}"
        for endpoint in (edge.source, edge.target):
            if endpoint not in graph.nodes:
                raise GraphFormatError(f"{where}: node {endpoint} is not declared in 'nodes'",
                                       source)
        if edge.label not in graph.labels:
            raise GraphFormatError(f"{where}: label {edge.label!r} is not in 'labels' "
                                   f"{graph.labels}", source)
        if edge.key in seen:
            raise GraphFormatError(f"{where}: duplicate edge (same source, label and target)",
                                   source)
        seen.add(edge.key)


# --- JSON -------------------------------------------------------------------------------


def graph_to_json(graph: TransitionGraph) -> str:
    """The JSON text of ``graph`` (indented, stable key order)."""
    return graph.model_dump_json(indent=2) + "\n"


def write_graph_json(graph: TransitionGraph, path: str | Path) -> None:
    """Write ``graph`` as JSON to ``path`` atomically after checking its consistency."""
    check_graph_consistency(graph)
    atomic_write_text(path, graph_to_json(graph))


def read_graph_json(path: str | Path) -> TransitionGraph:
    """Read a JSON graph; malformed JSON or fields raise :class:`GraphFormatError`."""
    path = Path(path)
    text = _read_text(path)
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise GraphFormatError(f"invalid JSON: {exc.msg} (column {exc.colno})", path,
                               exc.lineno) from exc
    try:
        graph = TransitionGraph.model_validate(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(part) for part in first["loc"]) or "<root>"
        raise GraphFormatError(f"field {field!r}: {first['msg']} "
                               f"({exc.error_count()} error(s) in total)", path) from exc
    check_graph_consistency(graph, path)
    return graph


# --- clingo facts -----------------------------------------------------------------------

_NUMBER = r"\s*(\d+)\s*"
_PAIR = rf"\(\s*\({_NUMBER},{_NUMBER}\)\s*"
_FACT_PATTERNS: dict[str, re.Pattern[str]] = {
    "node": re.compile(rf"node\({_NUMBER}\)"),
    "labelname": re.compile(rf'labelname\({_NUMBER},\s*"((?:[^"\\]|\\.)*)"\s*\)'),
    "edge": re.compile(rf"edge{_PAIR}\)"),
    "tlabel": re.compile(rf"tlabel{_PAIR},{_NUMBER}\)"),
}
_ARITIES = {"node": 1, "labelname": 2, "edge": 1, "tlabel": 2}
_PREDICATE = re.compile(r"([a-z_][A-Za-z0-9_]*)\s*(\()?")
_UNESCAPE = {"\\\\": "\\", '\\"': '"', "\\n": "\n"}


def _escape_string(text: str) -> str:
    return text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


def _unescape_string(text: str, path: Path, line: int) -> str:
    def replace(match: re.Match[str]) -> str:
        if match.group(0) not in _UNESCAPE:
            raise GraphFormatError(f"unknown escape {match.group(0)!r} in a label name; "
                                   "only \\\\, \\\" and \\n are allowed", path, line)
        return _UNESCAPE[match.group(0)]

    return re.sub(r"\\.", replace, text)


def graph_to_lp(graph: TransitionGraph) -> str:
    """The clingo facts text of ``graph``.

    Raises :class:`GraphFormatError` for what the format cannot express: self-loops (the
    abstraction solver's input has none) and a graph without nodes.
    """
    check_graph_consistency(graph)
    if not graph.nodes:
        raise GraphFormatError(f"graph {graph.name!r} has no nodes; the clingo facts format "
                               "needs at least one node")
    loops = [e for e in graph.edges if e.source == e.target]
    if loops:
        raise GraphFormatError(f"graph {graph.name!r} has self-loop(s) "
                               f"{[e.key for e in loops][:5]}, which the clingo facts format "
                               "rejects; remove them or write the graph as JSON instead")
    pairs: dict[tuple[int, int], list[str]] = {}
    for edge in graph.edges:
        pairs.setdefault((edge.source, edge.target), []).append(edge.label)
    lines = [f"% graph {graph.name!r}: nodes {len(graph.nodes)}, pairs {len(pairs)}, "
             f"edges {len(graph.edges)}"]
    lines += [f"node({node_id})." for node_id in sorted(graph.nodes)]
    lines += [f'labelname({graph.label_id(label)},"{_escape_string(label)}").'
              for label in graph.labels]
    for (source, target), labels in pairs.items():
        lines.append(f"edge(({source},{target})).")
        lines += [f"tlabel(({source},{target}),{graph.label_id(label)})." for label in labels]
    return "\n".join(lines) + "\n"


def write_graph_lp(graph: TransitionGraph, path: str | Path) -> None:
    """Write ``graph`` as clingo facts to ``path`` atomically (see :func:`graph_to_lp`)."""
    atomic_write_text(path, graph_to_lp(graph))


@dataclass(frozen=True)
class _Fact:
    predicate: str
    args: tuple
    line: int


def _parse_fact_line(text: str, path: Path, line: int, last_line: bool) -> _Fact | None:
    """Parse one line into a fact, or None for a blank or comment line."""
    stripped = text.strip()
    if not stripped or stripped.startswith("%"):
        if stripped.startswith("%*"):
            raise GraphFormatError("block comments '%* ... *%' are not supported; "
                                   "use '%' line comments", path, line)
        return None
    truncated = last_line and not stripped.split("%")[0].rstrip().endswith(".")
    hint = " (the file looks truncated: its last fact does not end with '.')" if truncated else ""
    head = _PREDICATE.match(stripped)
    if head is None or head.group(1) not in _FACT_PATTERNS:
        found = head.group(1) if head else stripped[:20]
        raise GraphFormatError(f"syntax error: unknown fact {found!r}; expected one of "
                               f"{', '.join(f'{p}/{a}' for p, a in _ARITIES.items())}{hint}",
                               path, line)
    predicate = head.group(1)
    match = _FACT_PATTERNS[predicate].match(stripped)
    if match is None:
        raise GraphFormatError(f"syntax error in {predicate}/{_ARITIES[predicate]} fact "
                               f"{stripped!r}{hint}", path, line)
    rest = stripped[match.end():].lstrip()
    if not rest.startswith("."):
        raise GraphFormatError(f"unterminated fact {stripped!r}: missing final '.'{hint}",
                               path, line)
    rest = rest[1:].strip()
    if rest and not rest.startswith("%"):
        raise GraphFormatError(f"unexpected text {rest!r} after the fact; write one fact per "
                               "line", path, line)
    groups = match.groups()
    if predicate == "labelname":
        args: tuple = (int(groups[0]), _unescape_string(groups[1], path, line))
    else:
        args = tuple(int(g) for g in groups)
    return _Fact(predicate, args, line)


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise GraphFormatError("file not found", path) from exc
    except UnicodeDecodeError as exc:
        raise GraphFormatError(f"not UTF-8 text ({exc.reason} at byte {exc.start})",
                               path) from exc


def read_graph_lp(path: str | Path, name: str | None = None) -> TransitionGraph:
    """Read a clingo facts graph (format in the module docstring), strictly.

    ``name`` defaults to the file stem. Nodes are stored in ascending id order, edges in
    the order of their ``tlabel`` facts, labels in id order (id ``L`` is ``labels[L-1]``).
    """
    path = Path(path)
    lines = _read_text(path).splitlines()
    last_content = max((i for i, t in enumerate(lines, 1) if t.strip()), default=0)
    facts = [fact for number, text in enumerate(lines, 1)
             if (fact := _parse_fact_line(text, path, number, number == last_content))]

    nodes: dict[int, int] = {}
    label_ids: dict[int, tuple[str, int]] = {}
    label_names: dict[str, int] = {}
    pairs: dict[tuple[int, int], int] = {}
    tlabels: dict[tuple[int, int, int], int] = {}
    for fact in facts:
        if fact.predicate == "node":
            _declare_once(nodes, fact.args[0], fact, f"node {fact.args[0]}", path)
        elif fact.predicate == "labelname":
            label_id, label = fact.args
            if label_id < 1:
                raise GraphFormatError(f"label id {label_id} must be >= 1", path, fact.line)
            _declare_once(label_ids, label_id, fact, f"label id {label_id}", path,
                          value=(label, fact.line))
            _declare_once(label_names, label, fact, f"label name {label!r}", path)
        elif fact.predicate == "edge":
            source, target = fact.args
            _declare_once(pairs, (source, target), fact, f"edge ({source},{target})", path)
        else:
            source, target, label_id = fact.args
            _declare_once(tlabels, fact.args, fact,
                          f"tlabel(({source},{target}),{label_id})", path)

    if not nodes:
        raise GraphFormatError("empty graph: no node/1 facts", path, max(len(lines), 1))
    for expected, label_id in enumerate(sorted(label_ids), 1):
        if label_id != expected:
            raise GraphFormatError(f"label ids must be 1..K without gaps; id {expected} is "
                                   f"missing (found {sorted(label_ids)})", path,
                                   label_ids[label_id][1])
    for (source, target), line in pairs.items():
        for endpoint in (source, target):
            if endpoint not in nodes:
                raise GraphFormatError(f"dangling edge ({source},{target}): node {endpoint} "
                                       "is not declared with node/1", path, line)
        if source == target:
            raise GraphFormatError(f"self-loop edge ({source},{target}) is not allowed", path,
                                   line)
    labelled: set[tuple[int, int]] = set()
    for (source, target, label_id), line in tlabels.items():
        if (source, target) not in pairs:
            raise GraphFormatError(f"tlabel for ({source},{target}) has no edge(({source},"
                                   f"{target})) fact", path, line)
        if label_id not in label_ids:
            raise GraphFormatError(f"unknown label id {label_id}: no labelname({label_id},"
                                   "...) fact", path, line)
        labelled.add((source, target))
    for pair, line in pairs.items():
        if pair not in labelled:
            raise GraphFormatError(f"edge ({pair[0]},{pair[1]}) has no tlabel fact", path,
                                   line)

    graph = TransitionGraph(name=name or path.stem,
                            labels=[label_ids[i][0] for i in sorted(label_ids)])
    for node_id in sorted(nodes):
        graph.add_node(node_id)
    for source, target, label_id in tlabels:
        graph.add_edge(source, graph.labels[label_id - 1], target)
    return graph


def _declare_once(table: dict, key, fact: _Fact, what: str, path: Path, value=None) -> None:
    if key in table:
        first = table[key][1] if isinstance(table[key], tuple) else table[key]
        raise GraphFormatError(f"duplicate declaration of {what} (first declared on line "
                               f"{first})", path, fact.line)
    table[key] = fact.line if value is None else value


# --- snapshot images ------------------------------------------------------------------

SNAPSHOT_DIR = "snapshots"


def snapshot_image_path(demonstration_id: str, boundary: str) -> str:
    """Where the image of a boundary snapshot is saved, relative to the run directory.

    ``boundary`` is ``"start"`` or ``"end"``. Characters outside ``[A-Za-z0-9_.-]`` in the
    id are replaced and a short hash of the id is appended, so distinct ids never collide.
    """
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", demonstration_id)
    if safe != demonstration_id or safe.startswith("."):
        safe = f"{safe}-{hashlib.sha1(demonstration_id.encode()).hexdigest()[:8]}"
    return f"{SNAPSHOT_DIR}/{safe}_{boundary}.png"


def png_bytes(image: np.ndarray, what: str) -> bytes:
    """PNG encoding of an (H, W, 3) or (H, W) uint8 image; ``what`` names it in errors."""
    from PIL import Image

    array = np.asarray(image)
    if array.dtype != np.uint8 or array.ndim not in (2, 3) or (
            array.ndim == 3 and array.shape[2] not in (3, 4)):
        raise DemonstrationError(f"{what}: image must be uint8 of shape (H, W, 3), (H, W, 4) "
                                 f"or (H, W); got {array.dtype} {array.shape}")
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return buffer.getvalue()


def write_snapshot_images(demonstrations: Iterable[Demonstration],
                          run_dir: str | Path) -> dict[str, str]:
    """Save the start/end snapshot images of ``demonstrations`` as PNG under ``run_dir``.

    Returns ``{"<id>:<boundary>": relative path}`` for the snapshots that have an image.
    """
    written: dict[str, str] = {}
    for demo in demonstrations:
        for boundary, snapshot in (("start", demo.start), ("end", demo.end)):
            if snapshot.image is None:
                continue
            relative = snapshot_image_path(demo.id, boundary)
            data = png_bytes(snapshot.image, f"demonstration {demo.id!r} {boundary} snapshot")
            atomic_write_bytes(Path(run_dir) / relative, data)
            written[f"{demo.id}:{boundary}"] = relative
    return written


# --- dispatch ---------------------------------------------------------------------------


def read_graph(path: str | Path) -> TransitionGraph:
    """Read a graph from ``.json`` or ``.lp`` (chosen by suffix)."""
    path = Path(path)
    if path.suffix == ".json":
        return read_graph_json(path)
    if path.suffix == ".lp":
        return read_graph_lp(path)
    raise GraphFormatError(f"unknown graph file suffix {path.suffix!r}; use .json or .lp", path)


def write_graph(graph: TransitionGraph, path: str | Path) -> None:
    """Write a graph as ``.json`` or ``.lp`` (chosen by suffix), atomically."""
    path = Path(path)
    if path.suffix == ".json":
        write_graph_json(graph, path)
    elif path.suffix == ".lp":
        write_graph_lp(graph, path)
    else:
        raise GraphFormatError(f"unknown graph file suffix {path.suffix!r}; use .json or .lp",
                               path)
