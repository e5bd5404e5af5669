"""Corrective copies of demonstrations: the end effector displaced, the actions relabelled.

Behaviour cloning from a few demonstrations only sees states on the demonstrated paths;
a closed-loop rollout that drifts a little off them meets states it never saw. For
platforms whose action is a *pose target* of the end effector for the next control period
(the forklift's control reference ``[dx, dy, dtheta, ...]``: the target's planar pose in
the fork-tip frame ``F``), a demonstration also tells what to do slightly off its path: a
tracking controller at a displaced pose would still aim at the same world target. A
corrective copy displaces the end effector by one planar offset ``D = (x, y, yaw)`` (m,
m, rad; in the end-effector frame) for the whole demonstration, ``T_W_ee' = T_W_ee D``,
and relabels every action so that it reaches the demonstration's world target from the
displaced pose: ``(dx, dy, dtheta)' = D^-1 (dx, dy, dtheta)`` (planar composition); the
other action entries are kept. Entities the end effector carries (those that move in the
world near that time) move with it; static ones stay.

This is data augmentation for the sub-policies in the spirit of noise injection (DART,
Laskey et al. 2017) with the relabelling given by the action's meaning, not by querying a
demonstrator; it adds no information about states far from the demonstrations.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_core.errors import PolicyError


class CorrectiveAugmentation(BaseModel):
    """How many corrective copies per demonstration and how far they are displaced.

    ``sigma`` are the standard deviations of the offset ``(x, y, yaw)`` (m, m, rad, in the
    end-effector frame), drawn once per copy and truncated at ``truncate`` sigmas.
    ``pose_action_dims`` are the indices of the full action vector holding the target's
    planar pose ``(x, y, yaw)`` in the end-effector frame. An entity counts as carried at
    step ``t`` when its world position changes by more than ``carried_motion`` (m) within
    ``carried_window`` steps of ``t``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    copies: int = Field(0, ge=0)
    sigma: tuple[float, float, float] = (0.1, 0.1, math.radians(5.0))
    truncate: float = Field(2.0, gt=0)
    pose_action_dims: tuple[int, int, int] = (0, 1, 2)
    carried_motion: float = Field(0.005, gt=0)
    carried_window: int = Field(10, ge=1)


def planar_matrix(x: float, y: float, yaw: float) -> np.ndarray:
    """``(4, 4)`` rotation by ``yaw`` about z and translation ``(x, y, 0)``."""
    c, s = math.cos(yaw), math.sin(yaw)
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    out[:2, 3] = (x, y)
    return out


def relabel_planar_actions(actions: np.ndarray, offset: tuple[float, float, float],
                           dims: tuple[int, int, int]) -> np.ndarray:
    """Actions ``(T, m)`` relabelled for an end effector displaced by ``offset`` (module
    docstring): columns ``dims`` become ``offset^-1`` composed with them."""
    acts = np.array(actions, dtype=np.float64, copy=True)
    if acts.ndim != 2 or max(dims) >= acts.shape[1]:
        raise PolicyError(f"relabel_planar_actions: actions must be (T, m) with m > {max(dims)} "
                          f"(pose_action_dims {dims}), got shape {acts.shape}")
    ox, oy, oyaw = offset
    c, s = math.cos(oyaw), math.sin(oyaw)
    ix, iy, iyaw = -(c * ox + s * oy), -(-s * ox + c * oy), -oyaw  # offset^-1
    ci, si = math.cos(iyaw), math.sin(iyaw)
    x, y, yaw = (acts[:, d].copy() for d in dims)
    acts[:, dims[0]] = ix + ci * x - si * y
    acts[:, dims[1]] = iy + si * x + ci * y
    acts[:, dims[2]] = np.arctan2(np.sin(iyaw + yaw), np.cos(iyaw + yaw))
    return acts


def carried_mask(stack: np.ndarray, motion: float, window: int) -> np.ndarray:
    """``(T,)`` bool: the entity with world poses ``stack (T, 4, 4)`` moves by more than
    ``motion`` (m) within ``window`` steps of each step (it is being carried)."""
    positions = np.asarray(stack)[:, :3, 3]
    steps = len(positions)
    moved = np.zeros(steps, dtype=bool)
    for t in range(steps):
        lo, hi = max(0, t - window), min(steps, t + window + 1)
        span = positions[lo:hi]
        moved[t] = bool(np.linalg.norm(span - positions[t], axis=1).max() > motion)
    return moved


def displaced_poses(ee: np.ndarray, entities: dict[str, np.ndarray],
                    offset: tuple[float, float, float], motion: float, window: int
                    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """World pose stacks after displacing the end effector ``ee (T, 4, 4)`` by ``offset``
    (in its own frame); carried entities (:func:`carried_mask`) move rigidly with it."""
    shift = planar_matrix(*offset)
    moved_ee = ee @ shift
    carry = moved_ee @ np.linalg.inv(ee)  # T_W_ee' T_ee_W: moves what the ee holds
    out: dict[str, np.ndarray] = {}
    for name, stack in entities.items():
        mask = carried_mask(stack, motion, window)
        new = np.array(stack, copy=True)
        new[mask] = carry[mask] @ stack[mask]
        out[name] = new
    return moved_ee, out


def draw_offsets(config: CorrectiveAugmentation, rng: np.random.Generator
                 ) -> list[tuple[float, float, float]]:
    """``config.copies`` offsets ``(x, y, yaw)``, each entry truncated at ``truncate``
    sigmas."""
    sigma = np.asarray(config.sigma, dtype=np.float64)
    limit = config.truncate * sigma
    return [tuple(float(v) for v in np.clip(rng.normal(0.0, sigma), -limit, limit))
            for _ in range(config.copies)]
