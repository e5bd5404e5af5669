"""Statistical evaluation of pallet handling (paper 5.2.1) and the reset-pose plot (Fig. 7).

Reset poses: the fork-tip pose is drawn from a Gaussian around the nominal approach pose
(``standoff`` m in front of the pallet's entry face, facing it) with
``sigma_x = sigma_y = 0.4`` m and ``sigma_theta = 15`` deg in the approach frame, truncated
to the feasibility rectangle ``|x| <= half_extent_x``, ``|y| <= half_extent_y``,
``|theta| <= max_heading`` (rejection sampling, seeded). Each trial starts the vehicle at
a staging pose ``staging_back`` m behind the nominal approach, *drives* to the sampled
reset pose with the navigation module, resets the contact log, and runs the skill under
test. Strong and soft success follow :mod:`bop_forklift_adapt.sim.success`.

The drive to the reset pose plans around the pallet under test (it is an obstacle like
any other: the reset poses keep the fork tips at least ``standoff - half_extent_x`` m from
its face), so that the skill starts from an undisturbed pallet. A trial whose drive
touches or moves the pallet anyway counts as not reaching its reset pose (the skill's
verdict would otherwise include a push it did not cause).
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_core.errors import ControlError, PlatformError
from bop_forklift_adapt.control.classical import ClassicalLoadUnloadController
from bop_forklift_adapt.navigation.navigator import navigate
from bop_forklift_adapt.sim.actuators import vehicle_pose_for_tip
from bop_forklift_adapt.sim.planar import Planar, compose
from bop_forklift_adapt.sim.simulator import ForkliftSimulator
from bop_forklift_adapt.sim.success import TaskOutcome
from bop_forklift_adapt.world import SceneSpec, default_scene

#: A skill under test: runs on the simulator standing at the reset pose, returns the verdict.
SkillRunner = Callable[[ForkliftSimulator, str], TaskOutcome]


class ResetDistribution(BaseModel):
    """Truncated Gaussian of fork-tip reset poses in the approach frame (m, rad)."""

    model_config = ConfigDict(frozen=True)
    sigma_xy: float = Field(default=0.4, gt=0)
    sigma_theta: float = Field(default=math.radians(15.0), gt=0)
    half_extent_x: float = Field(default=0.8, gt=0)
    half_extent_y: float = Field(default=0.8, gt=0)
    max_heading: float = Field(default=math.radians(25.0), gt=0)
    standoff: float = Field(default=2.6, gt=0)
    staging_back: float = Field(default=3.0, gt=0)

    def sample_offsets(self, count: int, seed: int) -> np.ndarray:
        """``count`` offsets ``(dx, dy, dtheta)`` in the approach frame, inside the rectangle."""
        rng = np.random.default_rng(seed)
        out: list[np.ndarray] = []
        limits = np.array([self.half_extent_x, self.half_extent_y, self.max_heading])
        sigmas = np.array([self.sigma_xy, self.sigma_xy, self.sigma_theta])
        while len(out) < count:
            draw = rng.normal(0.0, sigmas)
            if np.all(np.abs(draw) <= limits):
                out.append(draw)
        return np.array(out).reshape(count, 3)

    def nominal_tip(self, scene: SceneSpec, pallet_id: str) -> Planar:
        """The nominal approach pose of the fork tip for ``pallet_id``."""
        return compose(scene.pallet(pallet_id).pose.tuple, (-self.standoff, 0.0, 0.0))


class TrialResult(BaseModel):
    """One trial: the sampled and reached fork-tip reset pose (world), the verdict, times."""

    model_config = ConfigDict(frozen=True)
    index: int
    reset_tip: tuple[float, float, float]
    reached: bool
    outcome: TaskOutcome | None
    failure: str = ""
    navigation_s: float
    skill_s: float
    replans: int = Field(default=0, description="replans of the drive to the reset pose")

    @property
    def strong(self) -> bool:
        return self.outcome is not None and self.outcome.strong

    @property
    def soft(self) -> bool:
        return self.outcome is not None and self.outcome.soft


class EvaluationSummary(BaseModel):
    """Success rates over all trials (a trial whose reset pose was not reached fails)."""

    model_config = ConfigDict(frozen=True)
    trials: tuple[TrialResult, ...]

    @property
    def strong_rate(self) -> float:
        return sum(t.strong for t in self.trials) / max(1, len(self.trials))

    @property
    def soft_rate(self) -> float:
        return sum(t.soft for t in self.trials) / max(1, len(self.trials))


def classical_load(sim: ForkliftSimulator, pallet_id: str) -> TaskOutcome:
    """The classical baseline's load from wherever the vehicle stands."""
    return ClassicalLoadUnloadController(sim).load(pallet_id).outcome


def evaluate_skill(run_skill: SkillRunner, trials: int, seed: int = 0,
                   pallet_id: str = "pallet_a", scene: SceneSpec | None = None,
                   distribution: ResetDistribution | None = None) -> EvaluationSummary:
    """Run ``trials`` trials of ``run_skill`` from sampled reset poses (module docstring)."""
    dist = distribution or ResetDistribution()
    base = scene or default_scene()
    nominal = dist.nominal_tip(base, pallet_id)
    staging = compose(nominal, (-dist.staging_back, 0.0, 0.0))
    results = []
    for index, offset in enumerate(dist.sample_offsets(trials, seed)):
        tip = compose(nominal, tuple(float(v) for v in offset))
        sim = ForkliftSimulator(base)
        sim.reset(seed=seed * 1000 + index, start=vehicle_pose_for_tip(staging, sim.config.forks))
        began = time.perf_counter()
        failure = "reset pose not reached"
        replans = 0
        try:
            nav = navigate(sim, vehicle_pose_for_tip(tip, sim.config.forks),
                           tolerance=(0.15, math.radians(5.0)))
            reached, replans = nav.reached, nav.replans
            if not reached:
                failure = (f"reset pose not reached: ended {nav.error[0]:+.3f} m / "
                           f"{nav.error[1]:+.3f} m / {nav.error[2]:+.3f} rad off")
            disturbance = pallet_disturbance(sim, pallet_id)
            if disturbance:
                reached, failure = False, f"reset navigation {disturbance}"
        except ControlError as exc:
            reached, failure = False, f"navigation: {exc}"
        navigation_s = time.perf_counter() - began
        outcome = None
        began = time.perf_counter()
        if reached:
            sim.contacts.reset()
            try:
                outcome = run_skill(sim, pallet_id)
                failure = "; ".join(outcome.reasons)
            except (ControlError, PlatformError) as exc:
                failure = f"skill: {exc}"
        results.append(TrialResult(index=index, reset_tip=tip, reached=reached,
                                   outcome=outcome, failure=failure,
                                   navigation_s=navigation_s,
                                   skill_s=time.perf_counter() - began, replans=replans))
    return EvaluationSummary(trials=tuple(results))


def pallet_disturbance(sim: ForkliftSimulator, pallet_id: str) -> str:
    """What the drive so far did to ``pallet_id`` in words ("" when nothing)."""
    push = float(np.linalg.norm(sim.pallet(pallet_id).push))
    touches = [e for e in sim.contacts.events if pallet_id in e.bodies]
    if push <= 1e-6 and not touches:
        return ""
    peak = max((e.peak_force for e in touches), default=0.0)
    return f"touched pallet {pallet_id!r} ({peak:.0f} N, pushed {push:.3f} m)"


def plot_reset_poses(summary: EvaluationSummary, path: str | os.PathLike[str],
                     scene: SceneSpec | None = None, pallet_id: str = "pallet_a",
                     title: str = "reset poses") -> Path:
    """Fig. 7: one arrow per trial at its fork-tip reset pose, blue strong success, red
    failure, with the pallet outline; PNG written atomically. Returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    figure, axes = plt.subplots(figsize=(6, 5))
    for trial in summary.trials:
        x, y, theta = trial.reset_tip
        axes.arrow(x, y, 0.3 * math.cos(theta), 0.3 * math.sin(theta), width=0.02,
                   color="tab:blue" if trial.strong else "tab:red", length_includes_head=True)
    if scene is not None:
        pose = scene.pallet(pallet_id)
        g = pose.geometry
        corners = np.array([[0, -g.width / 2], [g.length, -g.width / 2],
                            [g.length, g.width / 2], [0, g.width / 2], [0, -g.width / 2]])
        c, s = math.cos(pose.pose.theta), math.sin(pose.pose.theta)
        world = corners @ np.array([[c, s], [-s, c]]) + [pose.pose.x, pose.pose.y]
        axes.plot(world[:, 0], world[:, 1], color="saddlebrown")
    axes.set_aspect("equal")
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    axes.set_title(f"{title}: strong {summary.strong_rate:.0%} of {len(summary.trials)}")
    handle, temp = tempfile.mkstemp(suffix=".png", dir=target.parent, prefix=".plot-")
    os.close(handle)
    try:
        figure.savefig(temp, dpi=100)
        os.replace(temp, target)
    finally:
        plt.close(figure)
        if os.path.exists(temp):
            os.unlink(temp)
    return target
