"""Forklift control priors: eqs. 8-11, reference tracking, classical load/unload, planning."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bop_forklift_adapt.control.base import BaseControlGains, base_control, body_frame_error
from bop_forklift_adapt.control.classical import ClassicalLoadUnloadController
from bop_forklift_adapt.control.forks import fork_references
from bop_forklift_adapt.control.gnss_odometry import GnssAidedOdometry
from bop_forklift_adapt.control.line_drive import drive_line, settle_lift
from bop_forklift_adapt.control.prior import ForkliftControlPrior
from bop_forklift_adapt.evaluation import ResetDistribution
from bop_forklift_adapt.navigation.navigator import navigate
from bop_forklift_adapt.sim.actuators import ForkState, vehicle_pose_for_tip
from bop_forklift_adapt.sim.planar import compose, pose_of_planar, se3_matrix
from bop_forklift_adapt.sim.simulator import ForkliftObservation, ForkliftSimulator
from bop_forklift_adapt.sim.vehicle import VehicleParams, integrate
from bop_forklift_adapt.world import EUR_PALLET, default_scene

PARAMS = VehicleParams()


def test_eq8_error_is_the_pose_in_the_goal_frame():
    pose, goal = (3.0, 1.0, 0.4), (1.0, -2.0, 1.1)
    rel = np.linalg.inv(se3_matrix(*goal)) @ se3_matrix(*pose)
    e_x, e_y, e_theta = body_frame_error(pose, goal)
    assert (e_x, e_y) == pytest.approx((rel[0, 3], rel[1, 3]))
    assert e_theta == pytest.approx(math.atan2(rel[1, 0], rel[0, 0]))


def _close_loop(start, goal, v_ref, seconds=30.0, dt=0.02):
    pose, gamma, speed = start, 0.0, 0.0
    gains = BaseControlGains()
    for _ in range(int(seconds / dt)):
        v, rate = base_control(pose, gamma, speed, goal, v_ref, PARAMS, gains)
        rate = float(np.clip(rate, -PARAMS.max_articulation_rate, PARAMS.max_articulation_rate))
        gamma_next = float(np.clip(gamma + rate * dt, -PARAMS.max_articulation,
                                   PARAMS.max_articulation))
        speed += float(np.clip(v - speed, -PARAMS.max_acceleration * dt,
                               PARAMS.max_acceleration * dt))
        pose, gamma = integrate(pose, gamma, speed, (gamma_next - gamma) / dt, dt, PARAMS)
    return body_frame_error(pose, goal), gamma


@pytest.mark.parametrize("offset", [(0.6, 0.0), (0.0, 0.3), (-0.5, -0.25)])
@pytest.mark.parametrize("v_ref", [0.8, -0.5])
def test_base_control_converges_to_the_goal_line_forward_and_reversing(offset, v_ref):
    """Eqs. 8-10 (mirrored when reversing) drive lateral and heading errors to zero."""
    goal = (0.0, 0.0, 0.3)
    start = compose(goal, (-20.0 if v_ref > 0 else 20.0, offset[0], offset[1]))
    (_, e_y, e_theta), gamma = _close_loop(start, goal, v_ref)
    assert abs(e_y) < 0.02 and abs(e_theta) < 0.01 and abs(gamma) < 0.02


def test_eq10_slows_down_with_steering_but_not_below_v_min():
    gains = BaseControlGains()
    straight, _ = base_control((-5.0, 0.0, 0.0), 0.0, 0.8, (0.0, 0.0, 0.0), 0.8, PARAMS, gains)
    turning, rate = base_control((-5.0, 0.4, 0.3), 0.0, 0.8, (0.0, 0.0, 0.0), 0.8, PARAMS,
                                 gains)
    assert straight == pytest.approx(0.8)
    assert turning == pytest.approx(max(0.8 - gains.k_v * rate**2, gains.v_min))
    assert turning < straight


def test_eq11_shift_is_the_lateral_offset_in_the_fork_tip_frame():
    tip = (2.0, 1.0, 0.5, 0.1)
    pallet_in_tip = (1.5, 0.07, 0.02)
    pallet = compose(tip[:3], pallet_in_tip)
    refs = fork_references(tip, (*pallet, 0.35))
    assert refs.shift == pytest.approx(0.07, abs=1e-3)
    assert refs.longitudinal == pytest.approx(1.5, abs=2e-3)
    assert refs.lift == 0.35 and refs.tilt == 0.0
    assert refs.heading_error == pytest.approx(0.02)


def test_reference_steps_move_the_fork_tip_and_the_shift():
    sim = ForkliftSimulator()
    sim.reset(seed=0, start=(2.0, 0.0, 0.0))
    for _ in range(40):
        sim.step([0.06, 0.0, 0.0, 0.005, 0.0])
    before = sim.fork_tip()
    sim.step([0.06, 0.0, 0.0, 0.0, 0.0])
    after = sim.fork_tip()
    assert after[0] - before[0] == pytest.approx(0.06, abs=0.01)  # steady 0.6 m/s
    # each period the first-order lift covers 1 - exp(-T / tau) of the requested 5 mm
    tau = sim.config.forks.lift.tau
    expected = 40 * 0.005 * (1 - math.exp(-sim.config.control_period / tau))
    assert sim.truth().forks.lift == pytest.approx(expected, rel=0.05)
    for _ in range(30):
        sim.step([0.0, 0.08, 0.0, 0.0, 0.0])
    assert sim.truth().forks.shift == pytest.approx(0.08, abs=0.005)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_classical_controller_loads_and_unloads_with_strong_success(seed):
    rng = np.random.default_rng(seed)
    sim = ForkliftSimulator(default_scene())
    start = (5.5 + rng.uniform(-0.3, 0.3), 3.0 + rng.uniform(-0.3, 0.3),
             rng.uniform(-0.15, 0.15))
    sim.reset(seed=seed, start=start)
    controller = ClassicalLoadUnloadController(sim)
    loaded = controller.load("pallet_a")
    assert loaded.outcome.strong, loaded.outcome.reasons
    assert sim.truth().pallets["pallet_a"].carried
    target = ("zone_1", "truck_slot0", "truck_slot1")[seed]
    unloaded = controller.unload("pallet_a", target)
    assert unloaded.outcome.strong, unloaded.outcome.reasons
    assert unloaded.outcome.displacement_m < 0.05
    assert [p for p, _ in loaded.phases][-3:] == ["insert", "lift", "retract"]
    assert loaded.references.shape[1] == 5


def test_a_crooked_insertion_is_caught_by_the_success_criteria():
    """Entering 6 degrees off the pallet axis makes a tine hit a block."""
    sim = ForkliftSimulator(default_scene())
    pallet = sim.scene.pallet("pallet_a").pose.tuple
    entry = EUR_PALLET.entry_height(sim.config.forks.tine_thickness)
    crooked = compose(pallet, (0.0, 0.0, math.radians(6.0)))
    start_tip = compose(crooked, (-1.0, 0.0, 0.0))
    sim.reset(seed=0, start=vehicle_pose_for_tip(start_tip, sim.config.forks),
              forks=ForkState(lift=entry))
    truth = sim.truth
    drive_line(sim.fork_tip, lambda: truth().vehicle.speed,
               sim.step, crooked, 1.1, 0.2, entry, sim.config.control_period)
    for _ in range(30):
        sim.step([0.0, 0.0, 0.0, 0.01, 0.0])
    outcome = sim.load_outcome("pallet_a")
    assert not outcome.strong
    assert outcome.max_force_n > sim.config.criteria.strong_force_n or \
        outcome.displacement_m > 0.1


def test_plan_reference_replays_through_the_waypoints():
    sim = ForkliftSimulator(default_scene(with_truck=False))
    prior = ForkliftControlPrior(sim)
    waypoints = [pose_of_planar((4.0, 0.0, 0.0), 0.05), pose_of_planar((6.0, 0.0, 0.0), 0.05),
                 pose_of_planar((6.0, 0.0, 0.0), 0.25),
                 pose_of_planar((12.0, -6.0, -math.pi / 2), 0.25)]
    rows = prior.plan_reference(waypoints)
    assert rows.ndim == 2 and rows.shape[1] == 5 and len(rows) > 50
    sim.reset(seed=5, start=vehicle_pose_for_tip((4.0, 0.0, 0.0), sim.config.forks),
              forks=ForkState(lift=0.05))
    for row in rows:
        prior.track(row)
    end = sim.fork_tip()
    assert math.hypot(end[0] - 12.0, end[1] + 6.0) < 0.12
    assert abs(end[2] + math.pi / 2) < math.radians(4.0) and end[3] == pytest.approx(0.25,
                                                                                       abs=0.01)


def test_classical_approach_plans_around_the_pallet_it_is_about_to_load():
    """From trial 28's reset pose of the 5.2.1 evaluation (0.5 m further back, 0.3 m to the
    side) the approach manoeuvre used to sweep the tines through the pallet (1.3 kN, a
    strong collision); planned with the pallet as an obstacle it never touches it."""
    scene = default_scene()
    dist = ResetDistribution()
    nominal = dist.nominal_tip(scene, "pallet_a")
    offset = tuple(float(v) for v in dist.sample_offsets(29, seed=0)[28])
    sim = ForkliftSimulator(scene)
    forks = sim.config.forks
    sim.reset(seed=28, start=vehicle_pose_for_tip(compose(nominal, (-dist.staging_back, 0.0,
                                                                   0.0)), forks))
    reset = navigate(sim, vehicle_pose_for_tip(compose(nominal, offset), forks),
                     tolerance=(0.15, math.radians(5.0)))
    assert reset.reached and sim.contacts.max_force == 0.0
    run = ClassicalLoadUnloadController(sim).load("pallet_a")
    assert run.outcome.strong, run.outcome.reasons
    assert run.outcome.max_force_n == 0.0


def test_gnss_aided_odometry_learns_the_odometry_heading_drift_from_the_course():
    """Odometry rotated 3 deg against the world (its heading drift): after a few metres of
    GNSS course the heading and the position agree with the truth again."""
    drift = math.radians(3.0)
    rng = np.random.default_rng(0)
    estimator = GnssAidedOdometry()
    pose, gamma = (2.0, -1.0, 0.3), 0.0
    c, s = math.cos(drift), math.sin(drift)
    for k in range(200):  # 0.5 m/s, a gentle curve and back, 10 m
        gamma = 0.25 * math.sin(k / 40.0)
        pose, _ = integrate(pose, gamma, 0.5, 0.0, 0.1, PARAMS)
        dx, dy = pose[0] - 2.0, pose[1] + 1.0
        odometry = (2.0 + c * dx - s * dy, -1.0 + s * dx + c * dy, pose[2] + drift)
        fix = np.array([pose[0], pose[1], 2.4]) + rng.normal(0.0, 0.015, 3)
        estimate = estimator.pose(ForkliftObservation(
            time=0.1 * (k + 1), odometry=odometry, speed=0.5, articulation=gamma,
            forks=ForkState(), gnss=(fix, np.eye(3) * 0.015**2), detections=()))
    assert abs(estimate[2] - pose[2]) < math.radians(0.6)
    assert math.hypot(estimate[0] - pose[0], estimate[1] - pose[1]) < 0.03
    learned = estimator.heading_correction
    estimator.learn_heading = False  # held while working relative to fused estimates
    for k in range(200, 260):
        fix = np.array([pose[0] + 0.3, pose[1], 2.4])  # a biased course would rotate it
        pose, _ = integrate(pose, 0.0, 0.5, 0.0, 0.1, PARAMS)
        estimator.update(ForkliftObservation(
            time=0.1 * (k + 1), odometry=pose, speed=0.5, articulation=0.0,
            forks=ForkState(), gnss=(fix, np.eye(3) * 0.015**2), detections=()))
    assert estimator.heading_correction == learned


def test_settle_lift_can_hold_the_side_shift_while_the_forks_move():
    """Setting a pallet down must not centre the shift (that drags the pallet sideways)."""
    sim = ForkliftSimulator(default_scene(with_truck=False))
    sim.reset(seed=0, start=(0.0, 0.0, 0.0), forks=ForkState(shift=0.08, lift=0.3))
    truth = sim.truth
    settle_lift(lambda: truth().forks.lift, sim.step, 0.05,
                shift_now=lambda: truth().forks.shift)
    assert truth().forks.lift == pytest.approx(0.05, abs=0.006)
    assert truth().forks.shift == pytest.approx(0.08, abs=0.002)
    settle_lift(lambda: truth().forks.lift, sim.step, 0.3)
    assert abs(truth().forks.shift) < 0.03  # without shift_now the shift is centred


@pytest.mark.parametrize("start_gamma", [-0.12, 0.12])
def test_a_constant_reverse_reference_straightens_the_vehicle_whatever_its_articulation(
        start_gamma):
    """The reference's last entry is the articulation at the target: a policy that does not
    observe the articulation asks for a straight reverse with one constant vector."""
    from bop_forklift_adapt.sim.vehicle import VehicleState

    sim = ForkliftSimulator(default_scene())
    sim.reset(seed=0, start=VehicleState(x=4.0, y=0.0, theta=0.0, gamma=start_gamma))
    for _ in range(60):
        sim.step([-0.03, 0.0, 0.0, 0.0, 0.0])
    vehicle = sim.truth().vehicle
    assert abs(vehicle.gamma) < 0.02, "the reverse asked for articulation 0 and got it"
    assert vehicle.x < 4.0 - 1.0, "it backed up"
    # the straightening turns the rear body by a bounded amount, not a growing swing
    assert abs(vehicle.theta) < abs(start_gamma)


@pytest.mark.parametrize(("fraction", "stops_within"), [(None, 0.006), (1.0, None)])
def test_a_line_drive_stops_at_its_envelope_end_on_the_simulated_forklift(
        monkeypatch, fraction, stops_within):
    """A learned line drive that keeps asking for an operator's insertion pace (2.5 cm per
    period) stops at the end of its demonstrated x envelope: each decoded advance covers
    only ``APPROACH_FRACTION`` of the room left. Cut only at the end (fraction 1), the
    acceleration-limited vehicle runs on past it by about v^2 / 2a."""
    from bop_core.oracle import build_layout
    from bop_core.planning.model import Action, Atom
    from bop_core.skills import anchored
    from bop_core.skills.anchored import decode_policy_action, planar_poses

    if fraction is not None:
        monkeypatch.setattr(anchored, "APPROACH_FRACTION", fraction)
    action = Action(name="load", parameters=("?p",), preconditions=(Atom("free", ("?p",)),),
                    add_effects=(Atom("held", ("?p",)),))
    end = 1.13
    layout = build_layout(action, action_demonstrations=[np.ones((3, 5))],
                          action_names=["dx", "dy", "dtheta", "dz", "gamma"]).model_copy(
        update={"action_anchor": "?p", "anchor_pose_dims": (0, 1, 2),
                "anchor_x_range": (-3.0, end)})
    sim = ForkliftSimulator()
    sim.reset(seed=0, start=(2.0, 0.0, 0.0))
    anchor = sim.fork_tip_matrix() @ se3_matrix(-0.4, 0.0, 0.0)  # the tip at x = 0.4
    policy = np.array([0.025, 0.0, 1.0, 0.0, 0.0, 0.0])  # advance, y, cos, sin, dz, gamma
    deepest = -np.inf
    for _ in range(80):
        sim.step(decode_policy_action(layout, policy, sim.fork_tip_matrix(), anchor))
        deepest = max(deepest, planar_poses(np.linalg.inv(anchor) @ sim.fork_tip_matrix())[0, 0])
    if stops_within is not None:
        assert end - 0.01 < deepest <= end + stops_within
    else:
        assert deepest > end + 0.015  # what the fraction prevents
