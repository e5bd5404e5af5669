"""The scripted human operator of the slider panel: records skill demonstrations.

Two skills, each in four motion phases (what segmentation should recover):

- ``switch_on(s)``: move above the knob handle of ``s`` in its off detent (saturated
  proportional law in the horizontal plane), descend onto it, drag it along the housing
  axis by the full travel (pushing along the axis while a proportional term keeps the
  hand on the handle), lift to the hover height (and hold still for a moment before the
  recording stops);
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
    HOVER_HEIGHT,
    TRAVEL,
    SliderPanelSimulator,
    record_demonstration,
    sample_scene,
)

SKILLS = ("switch_on", "switch_off")
HINTS = ("A state is which slider of the panel is switched on (at most one can be); "
         "where the panel stands on the table does not matter.")
APPROACH_GAIN = 0.5  # 1/period
APPROACH_SPEED = 0.012  # m/period
APPROACH_TOLERANCE = 0.003  # m: the approach phase ends this close to the handle
DRAG_SPEED = 0.008  # m/period
LIFT_SPEED = 0.008  # m/period
DESCEND_SPEED = 0.008  # m/period
DWELL_STEPS = 3  # periods the operator holds still at the end


def _capped(step: np.ndarray, limit: float) -> np.ndarray:
    norm = float(np.linalg.norm(step))
    return step * (limit / norm) if norm > limit else step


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
        self.start_knob: float | None = None
        self.dwell = 0

    def __call__(self, sim: SliderPanelSimulator, _t: int) -> np.ndarray | None:
        slider = sim.scene.sliders[self.slider]
        ee = sim.scene.ee_position
        if self.start_knob is None:
            self.start_knob = slider.knob
        direction = 1.0 if self.skill == "switch_on" else -1.0
        if self.phase == "approach":
            # above the handle at the current height
            offset = slider.handle(self.start_knob) - ee
            offset[2] = 0.0
            if float(np.linalg.norm(offset)) >= APPROACH_TOLERANCE:
                return self._noisy(_capped(APPROACH_GAIN * offset, APPROACH_SPEED))
            self.phase = "descend"
        if self.phase == "descend":
            offset = slider.handle(self.start_knob) - ee
            if offset[2] < -APPROACH_TOLERANCE:
                step = APPROACH_GAIN * offset
                step[2] = max(offset[2], -DESCEND_SPEED)
                return self._noisy(step)
            self.phase = "drag"
        if self.phase == "drag":
            if direction * slider.knob < TRAVEL / 2 - 1e-9:
                # keep the hand on the knob handle and push it along the housing axis
                push = direction * DRAG_SPEED * slider.axis
                return self._noisy(_capped(push + APPROACH_GAIN * (slider.handle() - ee),
                                           APPROACH_SPEED))
            self.phase = "lift"
        if self.phase == "lift":
            if ee[2] < HOVER_HEIGHT - 1e-9:
                return self._noisy(np.array([0.0, 0.0, min(LIFT_SPEED, HOVER_HEIGHT - ee[2])]))
            self.phase, self.dwell = "dwell", DWELL_STEPS
        if self.phase == "dwell" and self.dwell > 0:
            # the operator holds still a moment before the recording stops
            self.dwell -= 1
            return self._noisy(np.zeros(3))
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
    others = [name for name in scene.sliders if name != slider]
    if rng.random() < 0.5:
        # start where the previous skill of a task would have left the hand: above a slider
        above = scene.sliders[others[int(rng.integers(len(others)))]].handle()
        scene.ee_position = np.array([above[0], above[1], HOVER_HEIGHT])
    scene.ee_position[2] = rng.uniform(HOVER_HEIGHT - 0.04, HOVER_HEIGHT + 0.01)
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
