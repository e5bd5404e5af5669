"""Registers the forklift platform and its perception with ``bop`` (entry point ``bop``)."""

from __future__ import annotations

from bop_core.plugins import Backend, hookimpl


@hookimpl
def platforms() -> list[Backend]:
    return [Backend("platform", "forklift-adapt", "bop_forklift_adapt.platform:ForkliftPlatform",
                    "Simulated ADAPT articulated forklift: eqs. 7-11 control prior, Hybrid A*, "
                    "iSAM2 pallet map")]


@hookimpl
def perceptions() -> list[Backend]:
    return [Backend("perception", "forklift-adapt-pallet-map",
                    "bop_forklift_adapt.platform:MappedPalletPerception",
                    "Stereo pallet detector fused with odometry and RTK-GNSS by iSAM2")]


@hookimpl
def scenarios() -> list[Backend]:
    return [Backend("scenario", "forklift", "bop_forklift_adapt.scenario:ForkliftScenario",
                    "Simulated ADAPT forklift: the whole method, learned skills evaluated "
                    "against the classical baseline (paper 5.2)")]
