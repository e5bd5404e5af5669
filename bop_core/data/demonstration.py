"""One skill demonstration and the snapshots an annotator sees.

A demonstration is a single skill execution recorded at the control-reference level:
``actions[t]`` is the control-reference displacement commanded at ``times[t]`` (seconds
from the start), ``observations[name][t]`` the named observation channels at that time
(platform frame and units are given in ``metadata['frames']`` / ``metadata['units']``
by the platform that recorded it). ``start`` and ``end`` are the scene snapshots at the
skill boundaries (the graph nodes are built from them); ``frames`` are images sampled
uniformly over the clip for skill classification. ``ground_truth`` is only filled by
simulators (e.g. ``{"skill": "load_pallet"}`` and per-snapshot abstract states) and is
used by the reference annotator and the accuracy harness, never by learning.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict


class Snapshot(BaseModel):
    """The scene at a skill boundary: an RGB image (H, W, 3 uint8) and metadata.

    ``ground_truth`` (simulators only) may hold ``{"state": <hashable task-level state>}``.
    """

    model_config = ConfigDict(arbitrary_types_allowed=True)
    image: np.ndarray | None = None
    time: float = 0.0
    metadata: dict = {}
    ground_truth: dict = {}


class SkillClip(BaseModel):
    """What the skill classifier sees: uniformly sampled frames and a trajectory summary."""

    model_config = ConfigDict(arbitrary_types_allowed=True)
    demonstration_id: str
    frames: list[np.ndarray] = []
    trajectory_summary: str = ""
    ground_truth: dict = {}


class Demonstration(BaseModel):
    """A single-skill trajectory of (observation, control-reference action) pairs."""

    model_config = ConfigDict(arbitrary_types_allowed=True)
    id: str
    times: np.ndarray  # (T,) seconds
    actions: np.ndarray  # (T, m) control-reference displacements
    observations: dict[str, np.ndarray] = {}  # name -> (T, d)
    start: Snapshot = Snapshot()
    end: Snapshot = Snapshot()
    frames: list[np.ndarray] = []  # images sampled uniformly over the clip
    metadata: dict = {}
    ground_truth: dict = {}

    def clip(self) -> SkillClip:
        """The classification input for this demonstration."""
        return SkillClip(demonstration_id=self.id, frames=list(self.frames),
                         trajectory_summary=self.trajectory_summary(),
                         ground_truth=dict(self.ground_truth))

    def trajectory_summary(self) -> str:
        """A short text summary of the control trajectory for the classification prompt."""
        acts = np.asarray(self.actions, dtype=float)
        if acts.size == 0:
            return "empty trajectory"
        total = acts.sum(axis=0)
        names = self.metadata.get("action_names") or [f"a{i}" for i in range(acts.shape[1])]
        duration = float(self.times[-1] - self.times[0]) if len(self.times) > 1 else 0.0
        parts = ", ".join(f"{n}: net {v:+.3f}" for n, v in zip(names, total, strict=False))
        return f"{len(acts)} steps over {duration:.1f} s; {parts}"
