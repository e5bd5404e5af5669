"""The classical hand-engineered load/unload controller (the paper's baseline ceiling).

Everything it knows comes from the robot's sensors and the site map: the vehicle pose is
wheel odometry corrected by RTK-GNSS (:class:`GnssAidedOdometry`), pallet poses are fused
from the stereo detector in that frame (:class:`PalletPoseFilter`), drop-off targets come
from the map (:meth:`~bop_forklift_adapt.world.SceneSpec.target_pose`). Every motion is a
control reference tracked by the prior (eqs. 8-11), so a run can be recorded at the
control-reference level.

Load (phases): ``approach`` Hybrid A* to the pre-insertion pose (fork tip ``standoff`` in
front of the entry face, forks at pocket height; the pallet itself is an obstacle of that
plan, so the path cannot sweep the tines through it, and is ignored only when the
pre-insertion pose is too close to it for the planner's footprint) -> ``align`` drive
along the pallet's centre line to ``face_gap`` before the face while eqs. 8-10 align the
vehicle and eq. 11 shifts the forks onto the line; if the residual lateral/heading error
exceeds ``insert_tolerance`` back off and retry -> ``insert`` to ``insertion`` metres ->
``lift`` by ``lift_clearance`` -> ``retract`` straight back by ``retreat`` along the
vehicle's own heading through the shifted tines (not the estimated pallet axis, so the
tines slide out the way they went in).

With ``record_goal`` (the operator model of the demonstrations, when
``OperatorVariability.approach_as_goal`` is on) the load's first approach is one goal for
the navigation module instead, phase ``approach_goal``
(:meth:`ClassicalLoadUnloadController._approach_goal`: held when already within
``skip_approach_within``, else Hybrid A* with the straight run-in), recorded at the
navigation reference level, so the learned load starts with the same goal-level phase.

Unload: ``approach`` to the pre-drop pose (the carried pallet ``standoff`` in front of the
target, lifted above the target support) -> ``place`` along the target line until the
pallet is over it -> ``lower`` to pocket height (the pallet is set down on the way) ->
``retract``.

Side shift. A line drive puts the *shifted* tines on its line (eq. 11 takes up the
lateral error at once, the base follows), so the place line is where the shifted tines
must be for the pallet to land on the target, and the retract line runs through them.
While the lift moves (lifting a pallet, setting it down) the shift is held: centring it
there would drag the pallet sideways on the tines or push its blocks.

Heading. The GNSS course corrects the odometry heading only while the controller drives
to a map target (the unload approach); loading works relative to the detected pallet,
so there, and from ``place`` on, the heading correction is held
(:attr:`GnssAidedOdometry.learn_heading`) and the pallet estimate stays consistent.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bop_core.errors import ControlError
from bop_forklift_adapt.control.gnss_odometry import GnssAidedOdometry
from bop_forklift_adapt.control.line_drive import drive_line, settle_lift
from bop_forklift_adapt.control.pallet_filter import PalletPoseFilter
from bop_forklift_adapt.navigation.goal_prior import execute_goal
from bop_forklift_adapt.navigation.navigator import navigate
from bop_forklift_adapt.sim.actuators import ForkState, fork_tip_pose, vehicle_pose_for_tip
from bop_forklift_adapt.sim.planar import Planar, compose, relative
from bop_forklift_adapt.sim.simulator import ForkliftObservation, ForkliftSimulator
from bop_forklift_adapt.sim.success import TaskOutcome
from bop_forklift_adapt.sim.vehicle import VehicleState


class ClassicalParams(BaseModel):
    """Distances (m), speeds (m/s) and tolerances of the classical controller."""

    model_config = ConfigDict(frozen=True)
    standoff: float = Field(default=2.2, gt=0)
    face_gap: float = Field(default=0.05, ge=0)
    insertion: float = Field(default=1.10, gt=0)
    lift_clearance: float = Field(default=0.10, gt=0)
    drop_clearance: float = Field(default=0.10, gt=0)
    retreat: float = Field(default=2.0, gt=0)
    approach_speed: float = Field(default=0.35, gt=0)
    insert_speed: float = Field(default=0.2, gt=0)
    #: Backing the tines out of the pockets: at 0.35 m/s the straightening of a vehicle
    #: that stood articulated (5.8 deg after a truck placement) swung the forks into a
    #: block; 0.25 m/s kept 24 of 24 load + unload runs strong.
    retreat_speed: float = Field(default=0.25, gt=0)
    deceleration: float = Field(default=0.3, gt=0)
    insert_tolerance: tuple[float, float] = (0.02, math.radians(1.5))
    retries: int = Field(default=2, ge=0)
    max_periods: int = Field(default=1200, ge=1)
    #: The first approach is skipped when the fork tip already stands within (lateral m,
    #: heading rad, along m from the standoff) of the approach pose: the line drive lines
    #: it up from there, as an operator does (the operator model's setting), instead of a
    #: Hybrid A* manoeuvre. Off by default: the baseline re-plans every approach (with the
    #: skip its cycle fell from 100 % to 85 % strong on 20 reset poses).
    skip_approach_within: tuple[float, float, float] = (0.0, 0.0, 0.0)


class ClassicalRun(BaseModel):
    """A finished load or unload: the verdict, the phases as ``(name, first period)``, and
    the control references applied (N, 5)."""

    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True)
    outcome: TaskOutcome
    phases: tuple[tuple[str, int], ...]
    references: np.ndarray


class ClassicalLoadUnloadController:
    """Loads and unloads pallets on a :class:`ForkliftSimulator` (module docstring)."""

    def __init__(self, simulator: ForkliftSimulator, params: ClassicalParams | None = None,
                 record: Callable[[np.ndarray, str], None] | None = None,
                 record_goal: Callable[[Planar, float, str], None] | None = None):
        self.sim = simulator
        self.params = params or ClassicalParams()
        self.record = record
        self.record_goal = record_goal
        self._references: list[np.ndarray] = []
        self._phases: list[tuple[str, int]] = []
        self._phase = ""
        self._held_offset: Planar | None = None  # pallet frame in the fork-tip frame
        self.localization = GnssAidedOdometry()

    # --- plumbing ---------------------------------------------------------------------
    def _state(self) -> VehicleState:
        return self.localization.state(self.sim.observe())

    def _forks(self) -> ForkState:
        return self.sim.observe().forks

    def _tip(self) -> tuple[float, float, float, float]:
        return fork_tip_pose(self._state().pose, self._forks(), self.sim.config.forks)

    def _begin(self, phase: str) -> None:
        self._phase = phase
        self._phases.append((phase, len(self._references)))

    def _apply(self, reference: np.ndarray) -> ForkliftObservation:
        if len(self._references) >= self.params.max_periods:
            raise ControlError(f"classical controller exceeded {self.params.max_periods} "
                               f"control periods in phase {self._phase!r}")
        observation = self.sim.step(reference)
        self._references.append(np.asarray(reference, dtype=float))
        if self.record is not None:
            self.record(np.asarray(reference, dtype=float), self._phase)
        return observation

    def _result(self, outcome: TaskOutcome) -> ClassicalRun:
        refs = np.array(self._references) if self._references else np.zeros((0, 5))
        return ClassicalRun(outcome=outcome, phases=tuple(self._phases), references=refs)

    def _reset_log(self) -> None:
        self._references = []
        self._phases = []
        self.sim.contacts.reset()

    # --- motions ----------------------------------------------------------------------
    def _navigate_tip(self, tip_goal: Planar, lift: float, ignore: tuple[str, ...],
                      fallback_ignore: tuple[str, ...] = ()) -> None:
        """Navigate the fork tip to ``tip_goal`` with the forks at ``lift`` (m), planning
        around every ground pallet but ``ignore``; when no plan exists that way, plan again
        also ignoring ``fallback_ignore``."""
        goal = vehicle_pose_for_tip(tip_goal, self.sim.config.forks)
        try:
            navigate(self.sim, goal, ignore=ignore, lift=lift, pose_source=self._state,
                     on_period=self._log_external)
        except ControlError:
            if not fallback_ignore:
                raise
            navigate(self.sim, goal, ignore=ignore + fallback_ignore, lift=lift,
                     pose_source=self._state, on_period=self._log_external)
        self._settle_lift(lift)

    def _approach_goal(self, tip_goal: Planar, lift: float, ignore: tuple[str, ...],
                       fallback_ignore: tuple[str, ...] = ()) -> None:
        """The approach as one goal for the navigation module
        (:func:`~bop_forklift_adapt.navigation.goal_prior.execute_goal`: held when the tip
        already stands within ``skip_approach_within``, else Hybrid A* with the run-in),
        every period reported to ``record_goal`` (the navigation reference level)."""
        def on_period(reference: np.ndarray) -> None:
            self._references.append(np.asarray(reference, dtype=float))
            if self.record_goal is not None:
                self.record_goal(tip_goal, lift, self._phase)

        within = self.params.skip_approach_within
        try:
            execute_goal(self.sim, self._tip()[:3], tip_goal, lift, ignore=ignore,
                         within=within, on_period=on_period, pose_source=self._state)
        except ControlError:
            if not fallback_ignore:
                raise
            execute_goal(self.sim, self._tip()[:3], tip_goal, lift,
                         ignore=ignore + fallback_ignore, within=within, on_period=on_period,
                         pose_source=self._state)

    def _log_external(self, reference: np.ndarray) -> None:
        self._references.append(np.asarray(reference, dtype=float))
        if self.record is not None:
            self.record(np.asarray(reference, dtype=float), self._phase)

    def _settle_lift(self, lift: float) -> None:
        """Move the forks to ``lift`` (m) with the vehicle at rest and the side shift held
        (the tines may be inside a pallet: lifting it, setting it down)."""
        settle_lift(lambda: self._forks().lift, self._apply, lift,
                    shift_now=lambda: self._forks().shift)

    def _drive_line(self, line: Planar, end: float, speed: float, lift: float,
                    update: Callable[[], Planar] | None = None) -> None:
        """Drive the fork tip along ``line`` until its along-line coordinate is ``end``."""
        drive_line(self._tip, lambda: self.sim.observe().speed,
                   self._apply, line, end, speed, lift, self.sim.config.control_period,
                   self.params.deceleration, update, self.params.max_periods)

    def _near_approach(self, line: Planar) -> bool:
        """Whether the fork tip stands near the approach pose ``standoff`` before
        ``line`` (:attr:`ClassicalParams.skip_approach_within`)."""
        lateral, heading, along = self.params.skip_approach_within
        offset = relative(self._tip()[:3], line)
        return (abs(offset[0] + self.params.standoff) <= along and abs(offset[1]) <= lateral
                and abs(offset[2]) <= heading)

    def _back_out(self, distance: float, lift: float) -> None:
        """Reverse ``distance`` m along the line of the current heading through the
        *shifted* tines (a line drive keeps the tines on its line, so the shift stays put
        and the tines slide out of the pockets the way they went in)."""
        tip = self._tip()
        line = compose(tip[:3], (0.0, self._forks().shift, 0.0))
        self._drive_line(line, -distance, self.params.retreat_speed, lift)

    # --- load -------------------------------------------------------------------------
    def load(self, pallet_id: str) -> ClassicalRun:
        """Pick up ``pallet_id`` (its map pose is the prior) and back away with it."""
        p = self.params
        self._reset_log()
        self.localization.learn_heading = False
        spec = self.sim.scene.pallet(pallet_id)
        support = 0.0 if spec.support == "ground" else self.sim.scene.truck(spec.support).bed_height
        tine = self.sim.config.forks.tine_thickness
        entry = support + spec.geometry.entry_height(tine)
        tracker = PalletPoseFilter((spec.pose.x, spec.pose.y, spec.pose.theta, support),
                                   self.sim.config.detector)
        def pallet_line() -> Planar:
            observation = self.sim.observe()
            tracker.update(self.localization.pose(observation), observation.detections)
            return tracker.estimate[:3]

        pallet_line()

        for attempt in range(p.retries + 1):
            line = pallet_line()
            if attempt == 0 and self.record_goal is not None:
                self._begin("approach_goal")
                self._approach_goal(compose(line, (-p.standoff, 0.0, 0.0)), entry, (),
                                    fallback_ignore=(pallet_id,))
                self._begin("settle")
                self._settle_lift(entry)
            elif attempt == 0 and self._near_approach(line):
                self._begin("settle")
                self._settle_lift(entry)
            else:
                self._begin("approach" if attempt == 0 else "retry")
                self._navigate_tip(compose(line, (-p.standoff, 0.0, 0.0)), entry, (),
                                   fallback_ignore=(pallet_id,))
            self._begin("align")
            self._drive_line(pallet_line(), -p.face_gap, p.approach_speed, entry, pallet_line)
            line = tracker.estimate[:3]
            tip = self._tip()
            offset = relative(tip[:3], line)
            residual = abs(offset[1] + self._forks().shift)
            if residual <= p.insert_tolerance[0] and abs(offset[2]) <= p.insert_tolerance[1]:
                break
            self._begin("back_off")
            self._drive_line(line, -p.standoff, p.retreat_speed, entry)
        self._begin("insert")
        line = tracker.estimate[:3]
        self._drive_line(line, p.insertion, p.insert_speed, entry)
        self._begin("lift")
        self._settle_lift(entry + p.lift_clearance)
        held = relative(line, self._tip()[:3])
        self._held_offset = (held[0], held[1] - self._forks().shift, held[2])
        self._begin("retract")
        self._back_out(p.retreat, entry + p.lift_clearance)
        return self._result(self.sim.load_outcome(pallet_id))

    # --- unload -----------------------------------------------------------------------
    def unload(self, pallet_id: str, target_id: str) -> ClassicalRun:
        """Set the carried ``pallet_id`` down at ``target_id`` and back away."""
        p = self.params
        self._reset_log()
        if self._held_offset is None:
            insertion_offset = (-p.insertion, 0.0, 0.0)
        else:
            insertion_offset = self._held_offset
        target, support = self.sim.scene.target_pose(target_id)
        geometry = self.sim.scene.pallet(pallet_id).geometry
        tine = self.sim.config.forks.tine_thickness
        carry_gap = geometry.pocket_top - tine  # pallet bottom below the tine underside
        travel_lift = max(self._forks().lift, support + p.drop_clearance + carry_gap)
        entry = support + geometry.entry_height(tine)
        # where the (shifted) tines must be to put the pallet frame on the target: a line
        # drive puts the shifted tines on its line, whatever the shift ends up at
        tip_on_target = compose(target.tuple, relative((0.0, 0.0, 0.0), insertion_offset))
        if self._near_approach(tip_on_target):
            self._begin("settle")
            self._settle_lift(travel_lift)
        else:
            self._begin("approach")
            self.localization.learn_heading = True
            self._navigate_tip(compose(tip_on_target, (-p.standoff, 0.0, 0.0)), travel_lift,
                               (pallet_id,))
            self.localization.learn_heading = False
        self._begin("place")
        self._drive_line(tip_on_target, 0.0, p.approach_speed, travel_lift)
        self._begin("lower")
        self._settle_lift(entry)
        self._begin("retract")
        self._back_out(p.retreat, entry)
        self._held_offset = None
        return self._result(self.sim.unload_outcome(pallet_id, target_id))
