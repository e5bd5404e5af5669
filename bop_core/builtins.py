"""The core's own backends, registered through the same hooks as any plugin.

Factories are lazy ``"module:attribute"`` strings, so listing them imports nothing heavy.
"""

from __future__ import annotations

from bop_core.hookspecs import Backend, hookimpl


@hookimpl
def abstraction_solvers() -> list[Backend]:
    return [Backend("abstraction_solver", "asp",
                    "bop_core.abstraction.solver:ASPAbstractionSolver",
                    "STRIPS model synthesis from transition graphs with clingo (ASP)")]


@hookimpl
def planners() -> list[Backend]:
    return [Backend("planner", "fast-downward",
                    "bop_core.planning.fast_downward:FastDownwardPlanner",
                    "Fast Downward classical planner (up-fast-downward)")]


@hookimpl
def annotators() -> list[Backend]:
    return [Backend("annotator", "reference",
                    "bop_core.graph.reference_annotator:ReferenceAnnotator",
                    "Simulator ground-truth annotator (labels and states from ground_truth)")]


@hookimpl
def scenarios() -> list[Backend]:
    return [Backend("scenario", "forklift-symbolic",
                    "bop_core.scenarios.forklift_symbolic:ForkliftSymbolicScenario",
                    "Schematic forklift demos (2 pallets, 2 locations): graph, ASP, plans")]
