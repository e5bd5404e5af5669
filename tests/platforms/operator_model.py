"""The scripted human operator of the slider panel: records skill demonstrations.

Two skills, each in three motion phases (what segmentation should recover):

- ``switch_on(s)``: approach the knob handle of ``s`` in its off detent (saturated
  proportional law), drag it along the housing axis by the full travel, lift to the
  hover height;
- ``switch_off(s)``: the same from the on detent, dragging the other way.

Expert references carry small Gaussian noise (``noise_m`` per axis, metres per period);
the wrist yaw is never used (the oracle prunes that action dimension). Every
demonstration records its start scene, the acted-on slider (``metadata['entities']``) and,
as simulator ground truth for the reference annotator, the skill and the symbolic states.
"""

from __future__ import annotations

import numpy as np

from bop_core.data.annotation import SkillVocabulary
from bop_core.data.demonstration import Demonstration
from platforms.slider_panel import (
    ENTITY_LABELS,
    HANDLE_HEIGHT,
    HOVER_HEIGHT,
    TRAVEL,
    SliderPanelSimulator,
    record_demonstration,
    sample_scene,
)

SKILLS = ("switch_on", "switch_off")
HINTS = ("A state is which slider of the panel is switched on (at most one can be); "
         "where the panel stands on the table does not matter.")
APPROACH_GAIN = 0.4  # 1/period
APPROACH_SPEED = 0.015  # m/period
APPROACH_TOLERANCE = 0.002  # m: the approach phase ends this close to the handle
DRAG_SPEED = 0.012  # m/period
LIFT_SPEED = 0.012  # m/period


def vocabulary() -> SkillVocabulary:
    return SkillVocabulary(skills=list(SKILLS), hints=HINTS)


class ScriptedOperator:
    """A closed-loop expert for one skill on one slider (call it once per period)."""

    def __init__(self, skill: str, slider: str, rng: np.random.Generator,
                 noise_m: float = 0.0007):
        if skill not in SKILLS:
            raise ValueError(f"unknown skill {skill!r}; skills are {SKILLS}")
        self.skill, self.slider, self.rng, self.noise = skill, slider, rng, noise_m
        self.phase = "approach"
        self.remaining = 0
        self.start_knob: float | None = None

    def __call__(self, sim: SliderPanelSimulator, _t: int) -> np.ndarray | None:
        slider = sim.scene.sliders[self.slider]
        ee = sim.scene.ee_position
        if self.start_knob is None:
            self.start_knob = slider.knob
        if self.phase == "approach":
            target = slider.handle(self.start_knob)
            offset = target - ee
            if float(np.linalg.norm(offset)) < APPROACH_TOLERANCE:
                self.phase, self.remaining = "drag", int(round(TRAVEL / DRAG_SPEED))
            else:
                step = APPROACH_GAIN * offset
                norm = float(np.linalg.norm(step))
                if norm > APPROACH_SPEED:
                    step *= APPROACH_SPEED / norm
                return self._noisy(step)
        if self.phase == "drag":
            if self.remaining > 0:
                self.remaining -= 1
                direction = 1.0 if self.skill == "switch_on" else -1.0
                return self._noisy(direction * DRAG_SPEED * slider.axis)
            self.phase = "lift"
            self.remaining = int(np.ceil((HOVER_HEIGHT - HANDLE_HEIGHT) / LIFT_SPEED))
        if self.phase == "lift" and self.remaining > 0:
            self.remaining -= 1
            return self._noisy(np.array([0.0, 0.0, LIFT_SPEED]))
        return None

    def _noisy(self, displacement: np.ndarray) -> np.ndarray:
        noise = self.rng.normal(0.0, self.noise, 3)
        return np.concatenate([displacement + noise, [0.0]])


def demonstrate(skill: str, slider: str, seed: int, demo_id: str) -> Demonstration:
    """One demonstration of ``skill`` on ``slider`` in a random scene from ``seed``.

    ``switch_on`` starts with every slider off; ``switch_off`` with ``slider`` on.
    """
    rng = np.random.default_rng(seed)
    scene = sample_scene(rng, on=slider if skill == "switch_off" else None)
    return record_demonstration(scene, ScriptedOperator(skill, slider, rng), demo_id=demo_id,
                                skill=skill, entities=[slider])


def demonstration_set(repeats: int = 2, seed: int = 0) -> list[Demonstration]:
    """``repeats`` demonstrations of each of the six transitions (three per skill and
    repeat), in an interleaved order that starts from the all-off state.

    Every demonstration shows a single skill, so no demonstration contains a sequence of
    operators, and every scene (housing poses, start pose) is drawn afresh.
    """
    demos = []
    for r in range(repeats):
        for slider in ENTITY_LABELS:
            for skill in SKILLS:
                demos.append(demonstrate(skill, slider, seed * 10_000 + len(demos),
                                         f"{skill}_{slider}_{r:02d}"))
    return demos
