"""``bop demo forklift --quick``: the whole method on the simulated forklift, end to end.

One run of the real pipeline at CI size (3 operator demonstrations per skill, tiny
networks): record -> segment -> augment -> reference annotator -> graph -> entity-refined
bisimulation -> ASP with entity hints -> oracle -> training -> learned cycle vs the
classical baseline -> long horizon -> report.html. Success rates at this size say little;
the test checks that every stage ran, the learned domain was verified, plans come from it
and the artifacts a user opens are there and consistent.
"""

from __future__ import annotations

import json

import pytest
from bop_forklift_adapt.pipeline import (
    entity_refined_bisimulation,
    load_learned,
)

from bop_core.cli import main
from bop_core.planning.pddl_io import parse_domain


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("forklift") / "run"
    status = main(["demo", "forklift", "--quick", "--out", str(out)])
    return out, status


def test_every_stage_ran_and_the_report_shows_it(run):
    out, status = run
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verified"] is True, summary.get("failure")
    assert summary["recorded"] == 12 and summary["projected"] > 0  # navigate: 2 per episode
    assert summary["graph_nodes"] >= summary["bisim_nodes"] > 3
    assert set(summary["actions"]) == {"navigate", "load_pallet", "unload_pallet"}
    assert summary["plans"]["cycle"] == ["(load_pallet pallet_a site_pallet_a)",
                                         "(navigate zone_1 site_pallet_a)",
                                         "(unload_pallet pallet_a zone_1)"]
    assert len(summary["plans"]["long horizon (two pallets, two zones)"]) == 8
    assert set(summary["success"]) == {"learned (n=3)", "classical baseline",
                                       "learned load/unload, module navigate"}
    assert summary["trials"]["classical baseline"] == 1
    assert status == (0 if summary["ok"] else 1)
    page = (out / "report.html").read_text()
    for section in ("Success rates", "Plans", "bisimulation", "Learned PDDL domain",
                    "Timings", "Segmentation"):
        assert section in page
    for image in ("graph.png", "graph_bisim.png", "success.png", "reset_poses.png",
                  "segmentation_load_pallet.png"):
        assert (out / image).stat().st_size > 1000, image
    assert page.count("data:image/png;base64") >= 6


def test_the_learned_domain_and_skills_are_written_for_reuse(run):
    out, _ = run
    domain = parse_domain((out / "domain.pddl").read_text())
    assert {a.name for a in domain.actions} == {"navigate", "load_pallet", "unload_pallet"}
    learned = load_learned(out)
    assert learned.library is not None
    assert sorted(learned.library.manifest.object_entities.values()) == sorted(
        learned.hints.entities)
    # the quotient never merges states the entity hints tell apart
    quotient, blocks = entity_refined_bisimulation(learned.graph, learned.hints)
    for block in set(blocks.values()):
        members = [n for n, b in blocks.items() if b == block]
        truths = {tuple(learned.graph.nodes[n].metadata["ground_truth_state"])
                  for n in members}
        assert len(truths) == 1, truths


def test_demo_refuses_a_used_run_directory_and_an_unknown_scenario(run, capsys):
    out, _ = run
    assert main(["demo", "forklift", "--quick", "--out", str(out)]) != 0
    assert "not empty" in capsys.readouterr().err
    assert main(["demo", "no-such-scenario", "--out", str(out.parent / "x")]) != 0
    assert "forklift" in capsys.readouterr().err


def test_every_unload_is_cut_just_before_its_set_down(run):
    """The forklift's change points on the drive and lift entries
    (``SEGMENTATION_CHANNELS``) cut each unload, recorded or projected, a few samples
    before the operator began to lower the pallet, never inside the retract."""
    from bop_forklift_adapt.training_config import TRIMMED_PHASES

    from bop_core.data.demonstration import load_demonstration

    out, _ = run
    record = json.loads((out / "skills" / "unload_pallet" / "segmentation.json").read_text())
    cuts = {s["demonstration_id"]: s["breakpoints"] for s in record["segmentations"]}
    demos = sorted((out / "demonstrations").glob("unload_pallet*")) + \
        sorted((out / "projections").glob("unload_pallet*"))
    assert len(demos) >= 3
    for directory in demos:
        demo = load_demonstration(directory)
        phases = demo.metadata["phases"]
        kept = next(start for name, start in phases if name not in TRIMMED_PHASES)
        lower = dict(phases)["lower"] - kept
        (cut,) = cuts[demo.id]
        assert lower - 6 <= cut <= lower, (demo.id, phases, cut)
