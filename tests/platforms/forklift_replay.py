"""Forklift test helpers: a replayed load skill and the hand-written task it runs in.

``DOMAIN`` is the load operator in the platform's own predicates (what
``evaluate_state`` reports); :func:`record_plan_episode` records one seeded operator
episode of ``PLAN`` and :func:`record_load_demo` returns its ``load_pallet``
demonstration; :class:`ReplaySkill` is a SkillPolicy that replays recorded (reduced)
actions and terminates after the last.
"""

from __future__ import annotations

import numpy as np
from bop_forklift_adapt.demonstrations import (
    EpisodePlan,
    OperatorVariability,
    record_episode,
    start_pose_at,
    yard_scene,
)
from bop_forklift_adapt.sim.simulator import ForkliftSimulator
from bop_forklift_adapt.skill_io import scene_places
from bop_forklift_adapt.world import default_scene

from bop_core.data.demonstration import Demonstration
from bop_core.planning.pddl_io import parse_domain

DOMAIN = parse_domain("""(define (domain forklift) (:requirements :strips)
  (:predicates (forklift_at ?l) (at ?p ?l) (loaded_pallet ?p) (misplaced ?p))
  (:action load_pallet :parameters (?p ?l)
    :precondition (and (forklift_at ?l) (at ?p ?l))
    :effect (and (loaded_pallet ?p) (not (at ?p ?l)))))""")
PLAN = EpisodePlan(arrangement={"pallet_a": "site_pallet_a", "pallet_b": "zone_2"},
                   pallet="pallet_a", target="zone_1", start="site_pallet_b")


class ReplaySkill:
    """Replays recorded (reduced) actions (the last one again if asked for more) and
    terminates after the last; keeps the observations it was given."""

    def __init__(self, actions: np.ndarray):
        self.actions = np.asarray(actions, dtype=float)
        self.observations: list[np.ndarray] = []
        self.reset()

    def reset(self) -> None:
        self.step = 0

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        self.observations.append(np.asarray(obs, dtype=float))
        action = self.actions[min(self.step, len(self.actions) - 1)]
        self.step += 1
        return action

    def termination(self, history: np.ndarray) -> float:
        return float(self.step >= len(self.actions))


def record_plan_episode() -> list[Demonstration]:
    """The demonstrations of one seeded operator episode of ``PLAN``."""
    rng = np.random.default_rng(6)
    v = OperatorVariability()
    scene = yard_scene(default_scene(), PLAN.arrangement, rng, v)
    sim = ForkliftSimulator(scene)
    sim.reset(seed=1, start=start_pose_at(scene_places(scene)[PLAN.start], rng, v,
                                          sim.config.forks))
    return record_episode(sim, rng, 0, PLAN.pallet, PLAN.target, v)


def record_load_demo() -> Demonstration:
    """The ``load_pallet`` demonstration of :func:`record_plan_episode`."""
    return next(d for d in record_plan_episode() if d.ground_truth["skill"] == "load_pallet")
