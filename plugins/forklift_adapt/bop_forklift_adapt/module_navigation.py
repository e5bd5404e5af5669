"""The navigate operator executed by the platform's navigation module (an evaluation variant).

Paper 4.2.2 treats navigation-based skills by their end points (K = 2: the motion planner
connects start and goal). :class:`ModuleNavigationSkill` is a SkillPolicy for the learned
``navigate`` operator that does exactly that at run time: its goal is *learned* from the
navigate demonstrations, the mean final fork-tip pose in the frame of the target place
(:func:`demonstrated_goal`), and the platform's navigation prior (Hybrid A* + path
tracking, ending with the operators' straight run-in) drives there. It is used to measure
the learned load and unload skills independently of the learned navigation policy
(``evaluate_cycle(..., navigation="module")``); it is not a learned policy.

Its action is that goal at the navigation reference level (anchored in the target place's
frame, as the learned navigate skill's): the executor hands it to the platform's
navigation prior, which drives there, and the skill terminates after that one goal.
Which entity is the target comes from the navigate layout's action anchor
(:mod:`bop_core.skills.anchored`: the place nearest where the demonstrations end).
"""

from __future__ import annotations

import math

import numpy as np

from bop_core.errors import PolicyError
from bop_core.oracle import ObservationLayout
from bop_core.skills.anchored import policy_action_size, with_plain_values
from bop_forklift_adapt.control.reference import NAVIGATION_LEVEL
from bop_forklift_adapt.sim.planar import Planar, planar_of_matrix, relative


def target_in_ee(layout: ObservationLayout, obs: np.ndarray, entity: str) -> Planar:
    """The planar pose ``(x, y, yaw)`` of ``entity`` in the end-effector frame, read from an
    observation with ``relative_translation`` (x, y) and ``relative_rotation`` (r00, r10)."""
    values: dict[tuple[str, str], float] = {}
    for f in layout.fields:
        if f.entity == entity:
            for k, axis in enumerate(f.axes):
                values[(f.component, axis)] = float(obs[f.start + k])
    try:
        return (values[("relative_translation", "x")], values[("relative_translation", "y")],
                math.atan2(values[("relative_rotation", "r10")],
                           values[("relative_rotation", "r00")]))
    except KeyError as exc:
        raise PolicyError(f"module navigation: the {layout.operator!r} layout has no planar "
                          f"relative pose of {entity!r} (missing {exc})") from exc


def demonstrated_goal(demonstrations, carrying: bool, entity_channel: str = "pose.") -> Planar:
    """Mean final fork-tip pose ``(x, y, yaw)`` in the target place's frame over the
    navigate demonstrations (target = ``metadata["entities"][0]``) that drove with a
    pallet on the forks (``carrying``) or without one: an operator stops further back
    from a drop-off (the pallet sticks out ahead of the tines) than from a pallet."""
    from bop_forklift_adapt.skill_io import EE_CHANNEL, pose_of_row

    def pose_matrix(row: np.ndarray) -> np.ndarray:
        return pose_of_row(row).as_matrix()

    offsets = []
    for demo in demonstrations:
        if demo.ground_truth.get("skill") != "navigate" or \
                bool(demo.metadata.get("carried")) != carrying:
            continue
        target = demo.metadata["entities"][0]
        ee = pose_matrix(demo.observations[EE_CHANNEL][-1])
        place = pose_matrix(demo.observations[entity_channel + target][-1])
        offsets.append(relative(planar_of_matrix(ee), planar_of_matrix(place)))
    if not offsets:
        raise PolicyError("module navigation: no navigate demonstrations "
                          f"{'with' if carrying else 'without'} a pallet on the forks to "
                          "learn a goal from")
    rows = np.array(offsets)
    return (float(rows[:, 0].mean()), float(rows[:, 1].mean()),
            math.atan2(np.sin(rows[:, 2]).mean(), np.cos(rows[:, 2]).mean()))


def _relative_height(layout: ObservationLayout, obs: np.ndarray, entity: str | None) -> float:
    """Height (m) of ``entity`` above the end effector, from its ``offset`` z (0 when the
    layout has none or no entity is given)."""
    for f in layout.fields:
        if f.entity == entity and f.component == "offset" and "z" in f.axes:
            return float(obs[f.start + f.axes.index("z")])
    return 0.0


class ModuleNavigationSkill:
    """SkillPolicy: ask the navigation module for the demonstrated goal (module docstring).
    ``platform`` is the :class:`~bop_forklift_adapt.platform.ForkliftPlatform` being
    executed on; ``goals`` the fork-tip goal in the target place's frame without and with
    a pallet on the forks (the forks' load sensor: the simulator's carried flag).
    """

    def __init__(self, platform, layout: ObservationLayout, goals: tuple[Planar, Planar]):
        if layout.action_anchor is None or not layout.anchor_x_absolute or \
                layout.reference_level != NAVIGATION_LEVEL:
            raise PolicyError("module navigation needs a navigate layout at the navigation "
                              "reference level with absolute anchored goals; retrain with "
                              "forklift_training_config()")
        self.platform = platform
        self.layout = layout
        self.goals = goals
        self.reset()

    def reset(self) -> None:
        self._vector: np.ndarray | None = None

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        if self._vector is None:
            carrying = any(b.carried for b in self.platform.simulator.pallets)
            goal = self.goals[int(carrying)]
            vector = np.zeros(policy_action_size(self.layout))
            vector[:4] = (goal[0], goal[1], math.cos(goal[2]), math.sin(goal[2]))
            if self.layout.anchor_height_dim is not None:  # hold the forks' height
                vector = with_plain_values(self.layout, vector, {
                    self.layout.anchor_height_dim: -_relative_height(
                        self.layout, obs, self.layout.height_anchor)})
            self._vector = vector
        return self._vector.copy()

    def termination(self, history: np.ndarray) -> float:
        return 1.0 if self._vector is not None else 0.0
