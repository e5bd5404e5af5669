"""The whole method on the simulated forklift: from operator demonstrations to learned skills.

Stages (paper Fig. 2; every artifact lands in the run directory):

1. **record** ``n`` operator demonstrations per skill (:mod:`~bop_forklift_adapt.demonstrations`),
   saved under ``demonstrations/``;
2. **segment** each skill's demonstrations into phases (change points on the control
   reference), plotted as ``segmentation_<skill>.png``;
3. **augment**: every demonstration is projected onto the other pallets / places
   (:mod:`~bop_forklift_adapt.augment`, paper 4.2.2); projections feed both the graph and
   policy training;
4. **annotate + graph**: the Annotator (the reference annotator by default) merges start
   and end snapshots into nodes and labels the edges (``graph.json``, ``graph.png``);
5. **bisimulation** with edge labels refined by the entities the skills acted on
   (``graph_bisim.png``): states the demonstrations cannot tell apart are merged, states
   that differ only in *which* pallet sits where are not;
6. **ASP**: the domain is learned from the (quotient) graph with entity hints (objects =
   the scene's pallets and places), verified independently, written as ``domain.pddl`` /
   ``node_states.json`` / ``report.md``;
7. **oracle + train**: per operator the oracle's ego-centric layout, phases, diffusion
   sub-policies and termination predictors (``skills/``).

:func:`learn` runs these; :mod:`~bop_forklift_adapt.experiments` evaluates the result and
:mod:`~bop_forklift_adapt.scenario` is ``bop demo forklift``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from bop_core.abstraction.hints import EntityHints, edge_key, entity_hints
from bop_core.abstraction.types import Abstraction
from bop_core.data.demonstration import Demonstration
from bop_core.errors import AbstractionError
from bop_core.graph.model import TransitionGraph
from bop_core.training import SkillLibrary, TrainingConfig
from bop_forklift_adapt.training_config import forklift_training_config
from bop_forklift_adapt.world import SceneSpec, default_scene

Progress = Callable[[str], None]
LEARNED_FILE = "learned.json"
class ForkliftRunConfig(BaseModel):
    """Sizes of one forklift run (defaults: ``bop demo forklift``; :meth:`quick`: CI)."""

    model_config = ConfigDict(extra="forbid")
    seed: int = 0
    demos_per_skill: int = Field(10, ge=1)
    trials: int = Field(20, ge=1)
    long_horizon_trials: int = Field(3, ge=0)
    asp_time_limit_s: float = Field(180.0, gt=0)
    #: Seconds the ASP solver may spend improving the first model it finds (within
    #: ``asp_time_limit_s``). The graph is partial, so the first model may let operators
    #: apply where no demonstration did: on the 30-demonstration run, cut after the
    #: solver's default 4 s on a loaded machine, 189 such transitions (an unload with
    #: nothing on the forks; every cycle failed); optimised to the proven optimum in
    #: 29 s, 99, and the unload needs a loaded pallet and a free place.
    asp_optimize_s: float = Field(90.0, gt=0)
    annotator: str = "reference"
    annotator_options: dict[str, Any] = {}
    review_threshold: float = Field(0.6, ge=0.0, le=1.0)
    augment: bool = True
    training: TrainingConfig = Field(default_factory=forklift_training_config)
    operator_step_limit: int = Field(2500, ge=1)

    @classmethod
    def quick(cls, seed: int = 0, **overrides: Any) -> ForkliftRunConfig:
        """The CI size (about 3 minutes): 3 demonstrations per skill, tiny networks trained
        briefly, 1 cycle trial, the long-horizon task planned but not executed. It
        exercises every stage; its success rates say little."""
        training = forklift_training_config(
            seed, small=True,
            diffusion=dict(hidden_dim=64, n_blocks=2, step_embedding_dim=32,
                           training_steps=500, batch_size=128, learning_rate=2e-3),
            termination=dict(window=16, hidden_dim=32, layers=1, heads=2, delta=4,
                             training_steps=250, batch_size=128, learning_rate=2e-3))
        base: dict[str, Any] = dict(seed=seed, demos_per_skill=3, trials=1,
                                    long_horizon_trials=0, asp_time_limit_s=40.0,
                                    operator_step_limit=800, training=training)
        base.update(overrides)
        return cls(**base)


@dataclass
class LearnedForklift:
    """Everything the learning stages produced (see the module docstring)."""

    scene: SceneSpec
    recorded: list[Demonstration]
    demonstrations: list[Demonstration]  # recorded + projected
    graph: TransitionGraph
    asp_graph: TransitionGraph
    quotient: TransitionGraph
    hints: EntityHints
    abstraction: Abstraction
    verified: bool
    library: SkillLibrary | None
    run_dir: Path
    timings_s: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    report_md: str = ""

    def node_state(self, truth: set[str] | frozenset[str]) -> frozenset | None:
        """The learned valuation of the training node whose true state is ``truth``
        (the user picking a training snapshot, paper 4.5.1), or None."""
        return self.valuation_table().get(frozenset(truth))

    def valuation_table(self) -> dict[frozenset[str], frozenset]:
        """Every true state a training node shows (simulator atoms) -> that node's learned
        valuation: what the executor's state evaluators read the simulator through."""
        table: dict[frozenset[str], frozenset] = {}
        for node_id, state in self.abstraction.node_states[self.asp_graph.name].items():
            for truth in node_truths(self.asp_graph, node_id):
                table.setdefault(truth, state)
        return table


def node_truths(graph: TransitionGraph, node_id: int) -> set[frozenset[str]]:
    """The true states (sets of atoms) a graph node stands for (several after merging)."""
    meta = graph.nodes[node_id].metadata
    states = meta.get("ground_truth_states") or [meta.get("ground_truth_state", ())]
    return {frozenset(s) for s in states if s}


def scene_entities(scene: SceneSpec) -> list[str]:
    """Every pallet and place of ``scene`` (the objects of the learned model)."""
    from bop_forklift_adapt.platform import scene_places

    return [p.id for p in scene.pallets] + sorted(scene_places(scene))


def entity_refined_bisimulation(graph: TransitionGraph, hints: EntityHints
                                ) -> tuple[TransitionGraph, dict[int, int]]:
    """Minimal bisimulation where an edge's label includes the entities its skill acted on.

    The plain label-only quotient would merge, e.g., "pallet a in zone 1" with "pallet b
    in zone 1" (the same skills apply to both); the entity hints tell them apart, so the
    quotient only merges what neither the labels nor the entities distinguish. A demo
    graph is partial: a node without observed successors has unknown futures, so every
    such sink keeps its own block (forward bisimulation would merge all of them).
    """
    from bop_core.graph.bisimulation import bisimulation_blocks, quotient_graph

    refined = graph.model_copy(deep=True)
    for edge in refined.edges:
        entities = hints.edges.get(edge_key(*edge.key), ())
        edge.label = f"{edge.label}({','.join(entities)})"
    refined.labels = sorted({e.label for e in refined.edges})
    sources = {e.source for e in refined.edges}
    initial = {n: (0 if n in sources else 1 + n) for n in refined.nodes}
    blocks = bisimulation_blocks(refined, initial)
    return quotient_graph(graph, blocks, name=f"{graph.name}_bisim"), blocks


def _timed(timings: dict[str, float], name: str):
    class _Timer:
        def __enter__(self):
            self.t0 = time.perf_counter()

        def __exit__(self, *exc):
            timings[name] = round(time.perf_counter() - self.t0, 2)

    return _Timer()


def learn(config: ForkliftRunConfig, run_dir: Path, progress: Progress | None = None, *,
          scene: SceneSpec | None = None, train: bool = True) -> LearnedForklift:
    """Run the learning stages (module docstring) into ``run_dir``.

    Raises :class:`~bop_core.errors.AbstractionError` when no domain is found (the report
    then names the bounds tried) and the errors of recording and training, which name the
    demonstration or field at fault.
    """
    from bop_core.abstraction.artifacts import write_abstraction
    from bop_core.abstraction.solver import ASPAbstractionSolver
    from bop_core.data.demonstration import save_demonstrations
    from bop_core.graph.construction import build_graph
    from bop_core.graph.io import atomic_write_text, write_graph
    from bop_core.graph.render import render_png, to_dot
    from bop_core.plugins import load_backend
    from bop_core.segmentation import plot_segmentation, segment_skill
    from bop_core.training import load_skill_library, train_skills
    from bop_forklift_adapt.augment import augment_demonstrations
    from bop_forklift_adapt.demonstrations import SKILLS, record_demonstrations, vocabulary

    say = progress or (lambda _m: None)
    run_dir.mkdir(parents=True, exist_ok=True)
    scene = scene or default_scene(with_truck=False)
    timings: dict[str, float] = {}
    notes: list[str] = []

    with _timed(timings, "record"):
        say(f"recording {config.demos_per_skill} operator demonstrations per skill")
        recorded = record_demonstrations(config.demos_per_skill, seed=config.seed, scene=scene,
                                         chained=True)
        save_demonstrations(recorded, run_dir / "demonstrations")
    with _timed(timings, "segment"):
        for skill in SKILLS:
            demos = [d for d in recorded if d.ground_truth["skill"] == skill]
            segmentation = segment_skill(demos, config.training.segmentation,
                                         n_phases=config.training.n_phases.get(skill))
            plot_segmentation(demos[0], segmentation.segmentations[0],
                              run_dir / f"segmentation_{skill}.png",
                              config.training.segmentation)
            say(f"{skill}: {segmentation.n_phases} phases")
    with _timed(timings, "augment"):
        projected, dropped = augment_demonstrations(recorded) if config.augment else ([], [])
        save_demonstrations(projected, run_dir / "projections")
        say(f"augmentation: {len(projected)} projected demonstrations ({len(dropped)} "
            "projections dropped: their execution failed)")
        if dropped:
            notes.append(f"{len(dropped)} projections were dropped because their execution "
                         f"failed, e.g. {dropped[0]}")
        demonstrations = [*recorded, *projected]
    with _timed(timings, "annotate + graph"):
        kwargs = dict(config.annotator_options)
        if config.annotator == "reference":
            kwargs.setdefault("seed", config.seed)
        annotator = load_backend("annotator", config.annotator, **kwargs)
        say(f"annotating {len(demonstrations)} demonstrations with {config.annotator}")
        graph, review = build_graph(demonstrations, annotator, vocabulary(),
                                    config.review_threshold, name="forklift")
        review.save(run_dir / "review.json")
        if review.pending():
            notes.append(f"{len(review.pending())} judgements below the confidence threshold "
                         "wait in review.json (bop review); they are not in the graph")
        write_graph(graph, run_dir / "graph.json")
        atomic_write_text(run_dir / "graph.dot", to_dot(graph))
        render_png(graph, run_dir / "graph.png")
        say(f"graph: {len(graph.nodes)} nodes, {len(graph.edges)} edges")
    with _timed(timings, "bisimulation"):
        entities = scene_entities(scene)
        hints = entity_hints(graph, demonstrations, entities=entities)
        quotient, _ = entity_refined_bisimulation(graph, hints)
        write_graph(quotient, run_dir / "graph_bisim.json")
        render_png(quotient, run_dir / "graph_bisim.png")
        loops = any(e.source == e.target for e in quotient.edges)
        if loops or len(quotient.nodes) == len(graph.nodes):
            asp_graph = graph
            notes.append("ASP input: the annotated graph (" + (
                "its quotient has self-loops" if loops else "bisimulation merged no states")
                + ")")
        else:
            asp_graph = quotient
            notes.append(f"ASP input: the bisimulation quotient ({len(quotient.nodes)} of "
                         f"{len(graph.nodes)} nodes)")
        asp_hints = entity_hints(asp_graph, demonstrations, entities=entities)
        say(f"bisimulation: {len(quotient.nodes)} nodes, {len(quotient.edges)} edges")
    with _timed(timings, "ASP abstraction"):
        say(f"learning the domain over {len(entities)} entities (time limit "
            f"{config.asp_time_limit_s:.0f} s)")
        solver = ASPAbstractionSolver(optimize_time_s=config.asp_optimize_s)
        try:
            abstraction = solver.solve([asp_graph], None, config.asp_time_limit_s, say,
                                       assume_complete=False, hints={asp_graph.name: asp_hints})
        except AbstractionError as exc:
            atomic_write_text(run_dir / "report.md", "# No domain found\n\n" + str(exc) + "\n\n"
                              + "\n".join(f"- {t}" for t in exc.tried) + "\n")
            raise
        written = write_abstraction(abstraction, [asp_graph], run_dir)
        say(f"domain: {len(abstraction.domain.predicates)} predicates; verified: "
            f"{written.verified}")
    library = None
    if train and written.verified:
        with _timed(timings, "oracle + training"):
            say("training the skill automata (oracle layouts, diffusion sub-policies, "
                "termination predictors)")
            train_skills(demonstrations, abstraction, asp_graph, run_dir / "skills",
                         config.training, progress=False, say=say)
            library = load_skill_library(run_dir / "skills")
    atomic_write_text(run_dir / LEARNED_FILE, json.dumps({
        "scene": scene.model_dump(mode="json"),
        "asp_graph": "graph.json" if asp_graph is graph else "graph_bisim.json",
        "verified": written.verified, "timings_s": timings, "notes": notes,
        "skills": library is not None}, indent=2))
    return LearnedForklift(scene=scene, recorded=recorded, demonstrations=demonstrations,
                           graph=graph, asp_graph=asp_graph, quotient=quotient,
                           hints=asp_hints, abstraction=abstraction,
                           verified=written.verified, library=library, run_dir=run_dir,
                           timings_s=timings, notes=notes, report_md=written.report_md)


def load_learned(run_dir: str | Path) -> LearnedForklift:
    """Read back what :func:`learn` wrote into ``run_dir`` (to evaluate it again).

    Raises :class:`~bop_core.errors.InputFormatError` naming the missing file.
    """
    from bop_core.abstraction.hints import entity_hints
    from bop_core.data.demonstration import load_demonstrations
    from bop_core.errors import InputFormatError
    from bop_core.graph.io import read_graph
    from bop_core.training import load_skill_library

    root = Path(run_dir)
    for name in (LEARNED_FILE, "graph.json", "graph_bisim.json", "abstraction.json"):
        if not (root / name).is_file():
            raise InputFormatError(f"{root / name} is missing: {root} is not a finished "
                                   "forklift learning run", str(root / name))
    meta = json.loads((root / LEARNED_FILE).read_text(encoding="utf-8"))
    scene = SceneSpec.model_validate(meta["scene"])
    recorded = load_demonstrations(root / "demonstrations")
    projections = root / "projections"
    projected = load_demonstrations(projections) if projections.is_dir() else []
    demonstrations = [*recorded, *projected]
    graph = read_graph(root / "graph.json")
    quotient = read_graph(root / "graph_bisim.json")
    asp_graph = graph if meta["asp_graph"] == "graph.json" else quotient
    abstraction = Abstraction.model_validate_json(
        (root / "abstraction.json").read_text(encoding="utf-8"))
    library = load_skill_library(root / "skills") if meta.get("skills") else None
    report = root / "report.md"
    return LearnedForklift(
        scene=scene, recorded=recorded, demonstrations=demonstrations, graph=graph,
        asp_graph=asp_graph, quotient=quotient,
        hints=entity_hints(asp_graph, demonstrations, entities=scene_entities(scene)),
        abstraction=abstraction, verified=bool(meta["verified"]), library=library,
        run_dir=root, timings_s=dict(meta.get("timings_s", {})),
        notes=list(meta.get("notes", [])),
        report_md=report.read_text(encoding="utf-8") if report.is_file() else "")
