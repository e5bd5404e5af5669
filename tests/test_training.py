"""Skill training: rho of the training scene, library files, seeding, resuming, bad input.

Tiny networks and a few optimizer steps: these tests check what is trained and written,
not how well (that is ``test_end_to_end.py``).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from click.testing import CliRunner
from platforms.operator_model import demonstration_set, vocabulary
from platforms.slider_panel import SliderPanel
from safetensors.numpy import load_file

from bop_core import training
from bop_core.abstraction.solver import ASPAbstractionSolver
from bop_core.abstraction.types import AbstractionBounds
from bop_core.cli import cli
from bop_core.data.demonstration import save_demonstrations
from bop_core.errors import DemonstrationError, PolicyFileError
from bop_core.executor import Executor
from bop_core.graph.construction import build_graph
from bop_core.graph.io import write_graph
from bop_core.graph.reference_annotator import ReferenceAnnotator
from bop_core.oracle import ObservationLayout, build_layout
from bop_core.segmentation import SegmentationConfig
from bop_core.training import (
    TrainingConfig,
    TrainingError,
    augment_operator,
    load_skill_library,
    object_entity_map,
    operator_bindings,
    train_skills,
)

SEGMENTATION = SegmentationConfig(min_size=5, min_variance_fraction=0.05)


def tiny_config(seed: int = 0) -> TrainingConfig:
    config = TrainingConfig.small(seed=seed, segmentation=SEGMENTATION,
                                  termination_thresholds={"switch_on": {1: 0.8}})
    config.diffusion.update(training_steps=30)
    config.termination.update(training_steps=15)
    return config


@pytest.fixture(scope="module")
def learned():
    demos = demonstration_set(repeats=1, seed=3)
    graph, _ = build_graph(demos, ReferenceAnnotator(), vocabulary(), name="panel")
    abstraction = ASPAbstractionSolver(threads=1).solve(
        [graph], AbstractionBounds(num_objects=3), time_limit_s=60)
    return demos, graph, abstraction


@pytest.fixture(scope="module")
def library_dir(learned, tmp_path_factory):
    demos, graph, abstraction = learned
    out = tmp_path_factory.mktemp("skills")
    train_skills(demos, abstraction, graph, out, tiny_config(), progress=False)
    return out


def test_rho_maps_learned_objects_to_the_entities_the_demonstrations_acted_on(learned):
    demos, graph, abstraction = learned
    rho = object_entity_map(abstraction, graph, demos)
    assert sorted(rho.values()) == ["slider_a", "slider_b", "slider_c"]
    assert sorted(rho) == sorted(abstraction.stats["graph_objects"]["panel"])
    by_id = {d.id: d for d in demos}
    bindings = operator_bindings(abstraction, graph, demos, rho)
    assert sorted(bindings) == ["switch_off", "switch_on"]
    for rows in bindings.values():
        assert len(rows) == 3
        for row in rows:  # every binding names the slider that demonstration moved
            assert list(row.binding.values()) == by_id[row.demonstration].metadata["entities"]


def test_a_phase_threshold_outside_0_1_is_rejected_naming_it():
    with pytest.raises(ValueError, match=r"termination_thresholds\['load'\]\[0\]"):
        TrainingConfig(termination_thresholds={"load": {0: 1.5}})


def test_rho_errors_name_the_cause(learned):
    demos, graph, abstraction = learned
    vague = [d.model_copy(update={"metadata": {**d.metadata,
                                               "entities": ["slider_a", "slider_b", "slider_c"]}})
             for d in demos]
    with pytest.raises(TrainingError, match="do not determine rho"):
        object_entity_map(abstraction, graph, vague)
    stats = {**abstraction.stats, "graph_objects": {"panel": ["o1", "o2"]}}
    with pytest.raises(TrainingError, match="num_objects=3"):
        object_entity_map(abstraction.model_copy(update={"stats": stats}), graph, demos)
    unnamed = [d.model_copy(update={"metadata": {k: v for k, v in d.metadata.items()
                                                 if k != "entities"}}) for d in demos]
    with pytest.raises(DemonstrationError, match="'entities'"):
        object_entity_map(abstraction, graph, unnamed)


def test_the_library_holds_one_checked_automaton_per_operator(library_dir, learned):
    demos, graph, abstraction = learned
    library = load_skill_library(library_dir)
    assert library.manifest.object_entities == object_entity_map(abstraction, graph, demos)
    assert set(library.manifest.entity_labels) == {"slider_a", "slider_b", "slider_c"}
    for name in ("switch_on", "switch_off"):
        record = library.manifest.operators[name]
        layout = library.layout(name)
        assert layout.entities == ("?x1",) and layout.unary
        assert [f.component for f in layout.fields] == ["offset", "relative_translation",
                                                         "relative_rotation"]
        assert layout.active_action_dims == (0, 1, 2), "the unused wrist yaw is pruned"
        segmentation = json.loads((library_dir / name / "segmentation.json").read_text())
        assert record.phases == segmentation["n_phases"] == 4
        automaton = library.automaton(name)
        assert len(automaton.phases) == 4 == len(record.phase_min_steps)
        thresholds = [p.resolved_threshold() for p in automaton.phases]
        assert thresholds == ([0.5, 0.8, 0.5, 0.5] if name == "switch_on" else [0.5] * 4)
        for j in range(4):
            phase_dir = library_dir / name / "automaton" / f"phase_{j:02d}"
            assert (phase_dir / "complete.json").is_file()
            assert (phase_dir / "policy" / "model.safetensors").is_file()
            assert (phase_dir / "termination" / "model.safetensors").is_file()
        observation = np.zeros(layout.observation_size)
        assert automaton.select_action(observation).shape == (3,)


def _weights(directory) -> dict[str, np.ndarray]:
    tensors = {}
    for path in sorted(directory.rglob("model.safetensors")):
        for key, value in load_file(str(path)).items():
            tensors[f"{path.relative_to(directory)}:{key}"] = value
    return tensors


def test_training_is_seeded_and_reproducible(learned, library_dir, tmp_path):
    demos, graph, abstraction = learned
    train_skills(demos, abstraction, graph, tmp_path / "same", tiny_config(0), progress=False)
    train_skills(demos, abstraction, graph, tmp_path / "other", tiny_config(1), progress=False)
    reference, same, other = (_weights(d) for d in (library_dir, tmp_path / "same",
                                                    tmp_path / "other"))
    assert reference.keys() == same.keys() == other.keys()
    assert all(np.array_equal(reference[k], same[k]) for k in reference)
    assert not all(np.array_equal(reference[k], other[k]) for k in reference)


def test_an_interrupted_run_resumes_from_the_finished_parts(learned, tmp_path, monkeypatch):
    demos, graph, abstraction = learned
    real = training._train_phase
    calls: list[tuple[str, int]] = []

    def flaky(data, layout, config, operator, phase, *args, **kwargs):
        if len(calls) == 3:
            raise KeyboardInterrupt
        calls.append((operator, phase))
        return real(data, layout, config, operator, phase, *args, **kwargs)

    monkeypatch.setattr(training, "_train_phase", flaky)
    with pytest.raises(KeyboardInterrupt):
        train_skills(demos, abstraction, graph, tmp_path, tiny_config(), progress=False)
    assert not (tmp_path / "skills.json").exists()
    first = calls[:]
    assert len(first) == 3
    calls.clear()
    messages: list[str] = []
    monkeypatch.setattr(training, "_train_phase",
                        lambda *a, **k: (calls.append((a[3], a[4])), real(*a, **k))[1])
    train_skills(demos, abstraction, graph, tmp_path, tiny_config(), progress=False,
                 say=messages.append)
    assert not set(first) & set(calls), "finished parts are not trained again"
    assert len(first) + len(calls) == 8
    assert sum("already trained" in m for m in messages) == 3
    calls.clear()
    train_skills(demos, abstraction, graph, tmp_path, tiny_config(), progress=False)
    assert calls == [] and load_skill_library(tmp_path).manifest.operators
    # a changed setting invalidates the parts it affects
    changed = tiny_config()
    changed.termination.update(delta=6)
    train_skills(demos, abstraction, graph, tmp_path, changed, progress=False)
    assert len(calls) == 8


@pytest.mark.parametrize("defect", ["nan", "empty_list", "no_steps", "no_channel"])
def test_bad_demonstrations_fail_before_anything_is_trained(learned, tmp_path, defect):
    demos, graph, abstraction = learned
    demos = [d.model_copy(deep=True) for d in demos]
    if defect == "nan":
        demos[2].actions[5, 1] = np.nan
    elif defect == "no_steps":
        demos[1] = demos[1].model_copy(update={"times": np.zeros(0),
                                               "actions": np.zeros((0, 4)),
                                               "observations": {}})
    elif defect == "no_channel":
        del demos[0].observations["ee_pose"]
    else:
        demos = []
    match = {"nan": "NaN", "empty_list": "no demonstrations", "no_steps": "empty",
             "no_channel": "ee_pose"}[defect]
    with pytest.raises(DemonstrationError, match=match):
        train_skills(demos, abstraction, graph, tmp_path, tiny_config(), progress=False)
    assert not (tmp_path / "skills.json").exists()
    assert not list(tmp_path.rglob("model.safetensors"))


@pytest.mark.parametrize("damage", ["missing_weights", "other_layout", "no_manifest"])
def test_a_damaged_library_is_rejected_before_any_command(library_dir, tmp_path, damage):
    broken = tmp_path / "lib"
    shutil.copytree(library_dir, broken)
    if damage == "missing_weights":
        (broken / "switch_on/automaton/phase_02/policy/model.safetensors").unlink()
        match = "weights file is missing"
    elif damage == "other_layout":
        library = load_skill_library(broken)
        action = library.domain.action("switch_off")
        build_layout(action, action_size=4, offset_axes=("x", "y")).save(
            broken / "switch_off" / "layout.json")
        match = "observation layout mismatch"
    else:
        (broken / "skills.json").unlink()
        match = "skills.json is missing"
    platform = SliderPanel()
    platform.reset(1, on="slider_a")
    with pytest.raises(PolicyFileError, match=match):
        Executor.from_library(platform, load_skill_library(broken))
    assert platform.commands == []
    assert isinstance(ObservationLayout.load(library_dir / "switch_off" / "layout.json"),
                      ObservationLayout)


def test_augmentation_projects_demonstrations_onto_the_other_entities(learned):
    demos, graph, abstraction = learned
    rho = object_entity_map(abstraction, graph, demos)
    rows = operator_bindings(abstraction, graph, demos, rho)["switch_on"]
    by_id = {d.id: d for d in demos}
    projected, bindings = augment_operator(rows, by_id, ("?x1",), SliderPanel().project)
    assert len(projected) == len(bindings) == 2 * len(rows)
    for demo, row in zip(projected, bindings, strict=True):
        target = row.binding["?x1"]
        source = by_id[demo.metadata["projected_from"]]
        assert target != source.metadata["entities"][0] and demo.metadata["entities"] == [target]
        # the projected run really switches the target on, in the source's scene
        assert demo.end.ground_truth["state"] == (f"(on {target})",)
        assert demo.start.ground_truth["state"] == ()


def test_the_train_command_writes_and_resumes_a_library(learned, tmp_path):
    demos, graph, abstraction = learned
    save_demonstrations(demos, tmp_path / "demos")
    write_graph(graph, tmp_path / "graph.json")
    (tmp_path / "abstraction.json").write_text(abstraction.model_dump_json())
    config = tiny_config().model_dump(mode="json")
    (tmp_path / "config.json").write_text(json.dumps(config))
    args = ["train", str(tmp_path / "demos"), "--graph", str(tmp_path / "graph.json"),
            "--abstraction", str(tmp_path / "abstraction.json"), "--out",
            str(tmp_path / "skills"), "--config", str(tmp_path / "config.json")]
    result = CliRunner().invoke(cli, [*args, "--quiet"])
    assert result.exit_code == 0, result.output
    assert "switch_on: 4 phases from 3 demonstrations" in result.output
    assert load_skill_library(tmp_path / "skills").manifest.operators.keys() == {
        "switch_on", "switch_off"}
    again = CliRunner().invoke(cli, args)
    assert again.exit_code == 0 and "already trained, skipped" in again.output
    (tmp_path / "config.json").write_text('{"seed": "x"}')
    bad = CliRunner().invoke(cli, args)
    assert bad.exit_code != 0 and "seed" in str(bad.exception)
