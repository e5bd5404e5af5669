"""Grid-walk state graphs for the abstraction tests, generated from
``bop_core/planning/domains/grid.pddl``: an agent walking a ``rows`` x ``cols`` grid."""

from __future__ import annotations

from pathlib import Path

from bop_core.planning.model import Atom
from bop_core.planning.pddl_io import read_domain
from bop_core.planning.state_space import reachable_state_graph

GRID = Path(__file__).resolve().parents[1] / "bop_core" / "planning" / "domains" / "grid.pddl"


def grid_walk(rows: int, cols: int, name: str):
    """The state graph of an agent walking a ``rows`` x ``cols`` grid from cell 1-1."""
    cells = [f"c{i}-{j}" for i in range(1, rows + 1) for j in range(1, cols + 1)]
    init = [Atom("agent-at", ("c1-1",))]
    for i in range(1, rows + 1):
        for j in range(1, cols + 1):
            for di, dj in ((0, 1), (1, 0), (0, -1), (-1, 0)):
                if 1 <= i + di <= rows and 1 <= j + dj <= cols:
                    init.append(Atom("adjacent", (f"c{i}-{j}", f"c{i + di}-{j + dj}")))
    graph, _ = reachable_state_graph(read_domain(GRID), cells, init, name=name)
    return graph
