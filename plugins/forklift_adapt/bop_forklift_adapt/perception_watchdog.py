"""A map-versus-sensor watchdog for the executor's forklift perception (bad input checks).

The iSAM2 map keeps every pallet it has seen (object permanence), so two faults stay
invisible to :class:`~bop_forklift_adapt.platform.YardPerception` and the executor:

- **stale map**: a pallet moved (by someone else) after it was mapped. The map still
  reports it at the old pose, grounding succeeds on it, and a skill drives to where it
  no longer is;
- **detector dropout**: the stereo detector stops delivering (cable, exposure, a
  zero-range configuration). The map keeps reporting the last poses, so the skills run
  blind.

:class:`PerceptionWatchdog` wraps the platform's perception (same ``observe``,
``pallets``, ``places``). Every new control period it predicts which confirmed map pallets
the camera should see: the mapped pose lies inside the camera's field of view and range
(:func:`~bop_forklift_adapt.sim.detector.visible` at the *estimated* vehicle pose, with
``margin_rad`` / ``margin_m`` kept away from the edges). A pallet on the forks and a
mapped pallet within ``handled_radius_m`` of where the forks picked one up (the map's old
pose of a pallet the forklift moved itself) are not expected. Detections are placed
in the world with the same estimated pose. Then, per period:

- no detection at all while some pallet is expected: the *dropout* count grows;
- an expected pallet with no detection within ``gate_m`` of its mapped position while
  other detections arrive: its *stale* count grows;

and :class:`~bop_core.errors.PerceptionError` is raised (the executor stops the platform
and names module ``"perception"``) once a count reaches ``dropout_periods`` /
``stale_periods``. A detection resets the counts. The detector misses at most
``miss_0 + miss_per_m * r`` of the frames (about 10 % at 6 m), so 10 consecutive misses
of a visible pallet are practically impossible without a fault.

Limits: a fault while no mapped pallet should be in view is not seen (nothing could be);
counts advance once per new simulator time, i.e. once per executor step.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_core.errors import PerceptionError
from bop_core.geometry import PoseEstimate


class WatchdogConfig(BaseModel):
    """Thresholds of :class:`PerceptionWatchdog` (periods, metres, radians)."""

    model_config = ConfigDict(frozen=True)
    dropout_periods: int = Field(10, ge=1)
    stale_periods: int = Field(10, ge=1)
    gate_m: float = Field(0.5, gt=0)
    margin_m: float = Field(0.5, ge=0)
    margin_rad: float = Field(math.radians(8.0), ge=0)
    handled_radius_m: float = Field(1.5, gt=0)


class PerceptionWatchdog:
    """The platform's perception with the checks of the module docstring.

    Install it with :meth:`install` (it replaces ``platform.perception``); ``events``
    lists what it raised, for reports.
    """

    def __init__(self, platform, config: WatchdogConfig | None = None):
        self.platform = platform
        self.inner = platform.perception
        self.config = config or WatchdogConfig()
        self.events: list[str] = []
        self.reset()

    @classmethod
    def install(cls, platform, config: WatchdogConfig | None = None) -> PerceptionWatchdog:
        """Wrap ``platform.perception`` and put the watchdog in its place."""
        watchdog = cls(platform, config)
        platform.perception = watchdog
        return watchdog

    def reset(self) -> None:
        """Forget the counts and the pick-up places (call after a platform reset; resets
        the wrapped perception too: the platform's reset reaches only the watchdog, and a
        yard perception that still held the pallet set down in the previous episode saw
        no pallet at its site)."""
        inner_reset = getattr(self.inner, "reset", None)
        if callable(inner_reset):
            inner_reset()
        self._time: float | None = None
        self._dropout = 0
        self._stale: dict[str, int] = {}
        self._pickups: list[np.ndarray] = []
        self._carried: set[str] = set()

    # -- Perception -------------------------------------------------------------------
    def pallets(self) -> list[PoseEstimate]:
        self.check()
        return self.inner.pallets()

    def places(self) -> list[PoseEstimate]:
        return self.inner.places()

    def observe(self) -> list[PoseEstimate]:
        """The wrapped perception's estimates after :meth:`check`."""
        self.check()
        return self.inner.observe()

    # -- the checks -------------------------------------------------------------------
    def _camera(self) -> np.ndarray:
        """``T_W_cam`` (4, 4) at the estimated (iSAM2) vehicle pose."""
        from bop_forklift_adapt.sim.detector import camera_matrix
        from bop_forklift_adapt.sim.planar import planar_of_matrix

        estimate = planar_of_matrix(self.platform.pallet_perception.vehicle_pose().as_matrix())
        return camera_matrix(estimate, self.platform.simulator.config.detector)

    def _expected(self, world_cam: np.ndarray, nominal) -> dict[str, np.ndarray]:
        """Mapped pallet id -> mapped world position, for those the camera should see."""
        from bop_forklift_adapt.sim.detector import visible

        c = self.config
        # the installed detector's geometry may be broken (the fault); predict with the
        # configured one, shrunk by the margins
        params = nominal.model_copy(update={
            "min_range": nominal.min_range + c.margin_m,
            "max_range": max(0.0, nominal.max_range - c.margin_m),
            "horizontal_fov": max(0.0, nominal.horizontal_fov - 2 * c.margin_rad),
            "vertical_fov": max(0.0, nominal.vertical_fov - 2 * c.margin_rad),
            "max_face_angle": max(0.0, nominal.max_face_angle - c.margin_rad)})
        mapper = self.platform.pallet_perception.mapper
        cam_world = np.linalg.inv(world_cam)
        out = {}
        for pallet in mapper.pallet_map(confirmed_only=True):
            pose = pallet.pose.as_matrix()
            position = pose[:3, 3]
            if any(np.linalg.norm(position[:2] - p[:2]) <= c.handled_radius_m
                   for p in self._pickups):
                continue
            if visible(cam_world @ pose, params):
                out[str(pallet.landmark_id)] = position
        return out

    def _note_pickups(self) -> None:
        sim = self.platform.simulator
        carried = {b.id for b in sim.pallets if b.carried}
        for body in sim.pallets:
            if body.id in carried - self._carried:
                # where it was picked up: the pallet frame when the forks took it
                self._pickups.append(np.asarray(body.pose)[:3, 3].copy())
        self._carried = carried

    def check(self) -> None:
        """Update the counts for the latest control period; raise on a fault."""
        if not self.platform.perception_enabled:
            return
        sim = self.platform.simulator
        if self._time is not None and sim.time <= self._time:
            return
        self._time = sim.time
        self._note_pickups()
        world_cam = self._camera()
        expected = self._expected(world_cam, sim.config.detector)
        if not expected:
            self._dropout, self._stale = 0, {}
            return
        detections = [world_cam @ d.pose.as_matrix() for d in sim.observe().detections]
        seen = np.array([m[:3, 3] for m in detections]).reshape(-1, 3)
        if not len(seen):
            self._dropout += 1
            if self._dropout >= self.config.dropout_periods:
                self._raise(f"detector dropout: no pallet detection for {self._dropout} "
                            f"control periods while {len(expected)} mapped pallet(s) "
                            f"{sorted(expected)} should be in view; the stereo detector "
                            "is not delivering")
            return
        self._dropout = 0
        for landmark, position in expected.items():
            gap = float(np.min(np.linalg.norm(seen[:, :2] - position[:2], axis=1)))
            if gap <= self.config.gate_m:
                self._stale.pop(landmark, None)
                continue
            self._stale[landmark] = self._stale.get(landmark, 0) + 1
            if self._stale[landmark] >= self.config.stale_periods:
                self._raise(f"stale map: mapped pallet {landmark} at ({position[0]:.2f}, "
                            f"{position[1]:.2f}) m should be in view but no detection lies "
                            f"within {self.config.gate_m} m of it for "
                            f"{self._stale[landmark]} periods (nearest {gap:.2f} m); the "
                            "pallet is not where the map says")
        for landmark in list(self._stale):
            if landmark not in expected:
                del self._stale[landmark]

    def _raise(self, message: str) -> None:
        self.events.append(message)
        raise PerceptionError(message)


class ReleasedPalletMemory:
    """Object permanence for a pallet the forks just set down.

    :class:`~bop_forklift_adapt.platform.YardPerception` reports a carried pallet where
    the forks hold it and a resting one once the map has confirmed it, so a pallet just
    released (e.g. on the truck bed, seen by the camera late or from below) has no pose
    for a few periods or longer, and the executor's oracle stops the skill in the middle
    of its last phase. This wrapper keeps reporting a released pallet at its last pose on
    the forks (world frame, the estimate the robot had when it let go) until the map
    reports it again under its name, for at most ``hold_s`` seconds. Whether the forks
    carry a pallet is read from the simulator (the load sensor of a real forklift).
    """

    def __init__(self, platform, hold_s: float = 30.0):
        self.platform = platform
        self.inner = platform.perception
        self.hold_s = hold_s
        self.reset()

    @classmethod
    def install(cls, platform, hold_s: float = 30.0) -> ReleasedPalletMemory:
        """Wrap ``platform.perception`` and put the memory in its place."""
        memory = cls(platform, hold_s)
        platform.perception = memory
        return memory

    def reset(self) -> None:
        """Forget held pallets (call after a platform reset; resets the wrapped one too)."""
        inner_reset = getattr(self.inner, "reset", None)
        if callable(inner_reset):
            inner_reset()
        self._on_forks: dict[str, PoseEstimate] = {}
        self._held: dict[str, tuple[PoseEstimate, float]] = {}

    def pallets(self) -> list[PoseEstimate]:
        sim = self.platform.simulator
        estimates = list(self.inner.pallets())
        names = {e.track_id for e in estimates}
        carried = {b.id for b in sim.pallets if b.carried}
        for pallet, estimate in self._on_forks.items():
            if pallet not in carried:
                self._held[pallet] = (estimate, sim.time + self.hold_s)
        self._on_forks = {e.track_id: e for e in estimates if e.track_id in carried}
        out = estimates
        for pallet, (estimate, until) in list(self._held.items()):
            if pallet in names or pallet in carried or sim.time > until:
                del self._held[pallet]
                continue
            out.append(estimate.model_copy(update={"timestamp": sim.time}))
        return out

    def places(self) -> list[PoseEstimate]:
        return self.inner.places()

    def observe(self) -> list[PoseEstimate]:
        """Pallets (with the held ones) then places, as the wrapped perception."""
        return self.pallets() + self.places()
