"""Anchored actions: planar targets in the frame of the entity a skill acts on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bop_core.oracle import ANCHOR_FIELDS, ObservationLayout, OracleError, build_layout
from bop_core.planning.model import Action, Atom
from bop_core.skills.anchored import (
    AnchoredActions,
    choose_anchor,
    decode_policy_action,
    planar_poses,
    policy_action_size,
    policy_targets,
    with_plain_values,
)
from bop_core.skills.serialization import layout_fingerprint


def planar(x: float, y: float, yaw: float) -> np.ndarray:
    m = np.eye(4)
    m[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    m[:2, 3] = (x, y)
    return m


def layout(anchor: str | None = "?a") -> ObservationLayout:
    action = Action(name="load", parameters=("?a", "?b"),
                    preconditions=(Atom("free", ("?a", "?b")),),
                    add_effects=(Atom("held", ("?a",)),))
    base = build_layout(action, action_demonstrations=[np.ones((3, 4))],
                        action_names=["dx", "dy", "dtheta", "dz"])
    if anchor is None:
        return base
    return base.model_copy(update={"action_anchor": anchor, "anchor_pose_dims": (0, 1, 2)})


def test_targets_round_trip_and_line_drive_is_constant_in_the_anchor_frame():
    lay = layout()
    anchor = planar(10.0, 3.0, 0.3)
    rng = np.random.default_rng(0)
    rows, ees = [], []
    for _ in range(20):  # tips off the pallet line, each aiming back onto it
        along, lateral, yaw = rng.uniform(-3, -1), rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3)
        tip = anchor @ planar(along, lateral, yaw)
        target = anchor @ planar(along + 0.05, 0.0, 0.0)  # carrot on the line
        rel = planar_poses(np.linalg.inv(tip) @ target)[0]
        rows.append([*rel, 0.01])
        ees.append(tip)
    actions, ee = np.array(rows), np.stack(ees)
    targets = policy_targets(lay, actions, ee, np.repeat(anchor[None], len(ee), 0))
    assert targets.shape == (20, policy_action_size(lay)) == (20, 5)
    # in the tip frame the lateral reference varies with the offset; anchored it is zero
    assert np.ptp(actions[:, 1]) > 0.3
    np.testing.assert_allclose(targets[:, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(targets[:, 0], 0.05, atol=1e-9)  # the advance along the line
    np.testing.assert_allclose(targets[:, 2:4], [[1.0, 0.0]] * 20, atol=1e-9)
    for k in range(20):
        full = decode_policy_action(lay, targets[k], ee[k], anchor)
        np.testing.assert_allclose(full, actions[k], atol=1e-9)


def test_decode_uses_the_current_anchor_pose():
    lay = layout()
    tip = planar(0.0, 0.0, 0.0)
    vector = np.array([1.0, 0.0, 1.0, 0.0, 0.0])  # 1 m on along the anchor axis, on it
    straight = decode_policy_action(lay, vector, tip, planar(2.0, 0.0, 0.0))
    shifted = decode_policy_action(lay, vector, tip, planar(2.0, 0.5, 0.0))
    np.testing.assert_allclose(straight[:3], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(shifted[:3], [1.0, 0.5, 0.0], atol=1e-12)
    with pytest.raises(OracleError, match="expected \\(5,\\)"):
        decode_policy_action(lay, vector[:4], tip, planar(2.0, 0.0, 0.0))


def test_plain_values_replace_only_plain_dims():
    lay = layout()
    vec = with_plain_values(lay, np.zeros(5), {3: 0.2})
    assert vec[4] == pytest.approx(0.2) and not vec[:4].any()
    with pytest.raises(OracleError, match="not a plain"):
        with_plain_values(lay, np.zeros(5), {1: 0.2})


def _drive(carried: bool, steps: int = 40) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    ee = np.stack([planar(0.05 * t, 0.0, 0.0) for t in range(steps)])
    pallet = ee @ planar(1.0, 0.0, 0.0) if carried else np.repeat(planar(3.0, 0, 0)[None],
                                                                   steps, 0)
    near = np.repeat(planar(0.05 * steps, 0.2, 0.0)[None], steps, 0)
    far = np.repeat(planar(-5.0, 0.0, 0.0)[None], steps, 0)
    return ee, {"?a": pallet, "?b": far, "?c": near}


def test_choose_anchor_skips_carried_prefers_moved_then_nearest_at_the_end():
    config = AnchoredActions(enabled=True)
    carried = [_drive(carried=True)]
    # ?a rides on the end effector -> excluded; ?c is where the motion ends
    assert choose_anchor("unload", ("?a", "?b", "?c"), carried, config) == "?c"
    ee, stacks = _drive(carried=False)
    stacks["?a"] = stacks["?a"].copy()
    stacks["?a"][-5:] = planar(3.0, 0.0, 0.0) @ planar(0.0, 0.0, 0.0)
    stacks["?a"][-5:, 2, 3] = 0.1  # lifted at the end: moved, but only in z
    assert choose_anchor("load", ("?b", "?c"), [(ee, stacks)], config) == "?c"
    moved = stacks["?b"].copy()
    moved[-5:, 0, 3] += 0.5  # pushed / picked up: the skill acts on it
    assert choose_anchor("load", ("?b", "?c"), [(ee, {**stacks, "?b": moved})],
                         config) == "?b"
    assert choose_anchor("load", ("?b", "?c"), carried,
                         AnchoredActions(enabled=True, anchors={"load": "?b"})) == "?b"
    only_carried = [(ee, {"?a": ee @ planar(1.0, 0, 0)})]
    with pytest.raises(OracleError, match="none can anchor"):
        choose_anchor("carry", ("?a",), only_carried, config)


def test_unanchored_layout_keeps_its_fingerprint():
    lay = layout(anchor=None)
    data = lay.model_dump(mode="json")
    legacy = {k: v for k, v in data.items() if k not in ANCHOR_FIELDS}
    assert layout_fingerprint(lay) == layout_fingerprint(legacy)
    assert layout_fingerprint(layout()) != layout_fingerprint(lay)
    assert layout().fingerprint != lay.fingerprint
    with pytest.raises(ValueError, match="action_anchor"):
        ObservationLayout.model_validate({**data, "action_anchor": "?zzz",
                                          "anchor_pose_dims": (0, 1, 2)})


def test_anchored_height_is_a_target_above_the_height_anchor():
    lay = layout().model_copy(update={"anchor_height_dim": 3, "height_anchor": "?b"})
    place = planar(2.0, 0.0, 0.0)
    place[2, 3] = 0.5  # a support 0.5 m up
    tips = np.stack([planar(0.1 * k, 0.0, 0.0) for k in range(4)])
    tips[:, 2, 3] = [0.6, 0.6, 0.58, 0.56]
    actions = np.array([[0.1, 0, 0, 0.0], [0.1, 0, 0, -0.02], [0.1, 0, 0, -0.02],
                        [0.1, 0, 0, 0.0]])
    targets = policy_targets(lay, actions, tips, np.repeat(place[None], 4, 0), place)
    # holding, lowering, lowering, holding: target heights above the support
    np.testing.assert_allclose(targets[:, 4], [0.1, 0.08, 0.06, 0.06], atol=1e-12)
    # decoded against the current tip height: a constant target holds the height
    now = tips[3].copy()
    now[2, 3] = 0.57
    full = decode_policy_action(lay, targets[3], now, place, place)
    assert full[3] == pytest.approx(0.56 - 0.57)
    with pytest.raises(OracleError, match="pass that entity's pose"):
        decode_policy_action(lay, targets[3], now, place)


def test_held_entity_target_round_trips_and_ignores_the_offset_on_the_end_effector():
    lay = layout().model_copy(update={"action_anchor": "?b", "held_entity": "?a"})
    place = planar(5.0, 1.0, 0.2)
    rows, ees, helds = [], [], []
    for lateral in (-0.1, 0.0, 0.15):  # the pallet sits differently on the forks
        on_forks = planar(-0.9, lateral, 0.03)
        held_now = place @ planar(-1.5, 0.0, 0.0)  # the pallet on the place line
        ee = held_now @ np.linalg.inv(on_forks)
        target_held = place @ planar(-1.45, 0.0, 0.0)
        ee_target = target_held @ np.linalg.inv(on_forks)
        rows.append([*planar_poses(np.linalg.inv(ee) @ ee_target)[0], 0.0])
        ees.append(ee)
        helds.append(held_now)
    actions, ee, held = np.array(rows), np.stack(ees), np.stack(helds)
    targets = policy_targets(lay, actions, ee, np.repeat(place[None], 3, 0), held=held)
    np.testing.assert_allclose(targets[:, :4], [[0.05, 0.0, 1.0, 0.0]] * 3, atol=1e-9)
    for k in range(3):
        np.testing.assert_allclose(decode_policy_action(lay, targets[k], ee[k], place,
                                                        held=held[k]), actions[k], atol=1e-9)


def test_goal_level_layout_anchors_the_absolute_goal():
    lay = layout().model_copy(update={"anchor_x_absolute": True, "reference_level": "goal"})
    anchor = planar(10.0, 3.0, 0.3)
    goal = anchor @ planar(-2.2, 0.1, 0.05)  # where every step of the drive is headed
    rng = np.random.default_rng(1)
    ees = np.stack([anchor @ planar(rng.uniform(-9, -3), rng.uniform(-3, 3), rng.uniform(-2, 2))
                    for _ in range(12)])
    actions = np.array([[*planar_poses(np.linalg.inv(tip) @ goal)[0], 0.0] for tip in ees])
    targets = policy_targets(lay, actions, ees, np.repeat(anchor[None], len(ees), 0))
    # one constant target, the goal in the anchor's frame, whatever the robot's pose
    np.testing.assert_allclose(targets[:, :4], [[-2.2, 0.1, math.cos(0.05), math.sin(0.05)]]
                               * len(ees), atol=1e-9)
    for k in range(len(ees)):
        np.testing.assert_allclose(decode_policy_action(lay, targets[k], ees[k], anchor),
                                   actions[k], atol=1e-9)
    # the incremental layout reads the same vector as an advance from where the robot is
    assert not np.allclose(decode_policy_action(layout(), targets[0], ees[0], anchor),
                           actions[0], atol=1e-3)
    # the new fields stay out of the fingerprint at their defaults only
    assert lay.fingerprint != layout().fingerprint
    with pytest.raises(ValueError, match="anchor_x_absolute"):
        ObservationLayout.model_validate({**layout(None).model_dump(), "anchor_x_absolute": True})


def _unload(lateral: float, retract_offset: float, line: float = 0.0):
    """An unload: a line drive carrying the pallet onto the line ``line`` m left of the
    place's (from ``lateral`` m off it), then the forks backing straight out
    ``retract_offset`` m off the place line."""
    place = planar(6.0, 0.0, 0.0)
    ees, pallet, actions = [], [], []
    y = lateral
    for k in range(40):  # phase 0: aim at a carrot on the line, carrying the pallet
        ee = planar(3.0 + 0.05 * k, y, 0.0)
        carrot = planar(3.05 + 0.05 * k, line, 0.0)
        ees.append(ee)
        pallet.append(ee @ planar(1.0, 0.0, 0.0))
        actions.append([*planar_poses(np.linalg.inv(ee) @ carrot)[0], 0.0])
        y *= 0.8
    set_down = planar(6.0, retract_offset, 0.0)  # where the forks left the pallet
    for k in range(30):  # phase 1: the pallet stays, the forks back out along their line
        ees.append(planar(4.95 - 0.05 * k, retract_offset, 0.0))
        pallet.append(set_down)
        actions.append([-0.05, 0.0, 0.0, 0.0])
    stacks = {"?p": np.stack(pallet), "?l": np.repeat(place[None], 70, 0)}
    return (np.stack(ees), stacks), np.array(actions)


def _unload_set():
    """Three unloads (place, then retract 3, -4 and 1 cm off the place line), the unload
    layout (anchor the place, holding the pallet) and each one's two phase ranges."""
    demos = [_unload(0.2, 0.03), _unload(-0.15, -0.04), _unload(0.1, 0.01)]
    lay = layout().model_copy(update={"operator": "unload", "parameters": ("?p", "?l"),
                                      "entities": ("?p", "?l"), "action_anchor": "?l",
                                      "held_entity": "?p", "fields": (),
                                      "observation_size": 0})
    return demos, lay, [[(0, 40), (40, 70)]] * 3


def test_each_phase_of_an_unload_gets_its_own_anchor():
    from bop_core.skills.anchored import choose_phase_anchors

    demos, lay, ranges = _unload_set()
    phases = choose_phase_anchors(lay, [d for d, _ in demos], ranges,
                                  AnchoredActions(enabled=True), [a for _, a in demos])
    # placing steers the carried pallet onto the line (absolute: every step aims at y = 0);
    # the retract holds whatever line the forks are on (relative: no lateral change)
    assert [(p.action_anchor, p.held_entity, p.anchor_relative_pose) for p in phases] == [
        ("?l", "?p", False), ("?l", None, True)]
    anchored = lay.model_copy(update={"phase_anchors": tuple(phases)})
    assert anchored.for_phase(1).held_entity is None and anchored.for_phase(1).\
        anchor_relative_pose and anchored.for_phase(0).held_entity == "?p"
    assert anchored.fingerprint != lay.fingerprint and lay.for_phase(1) is lay
    with pytest.raises(OracleError, match="no phase 2"):
        anchored.for_phase(2)


def test_relative_pose_phase_holds_its_line_with_a_constant_target():
    lay = layout().model_copy(update={"anchor_relative_pose": True})
    anchor = planar(10.0, 3.0, 0.3)
    rng = np.random.default_rng(2)
    ees = np.stack([anchor @ planar(-1.0 - 0.05 * k, rng.uniform(-0.1, 0.1),
                                    rng.uniform(-0.1, 0.1)) for k in range(10)])
    actions = np.array([[-0.05, 0.0, 0.0, 0.0]] * 10)  # straight back along the own heading
    targets = policy_targets(lay, actions, ees, np.repeat(anchor[None], 10, 0))
    np.testing.assert_allclose(targets[:, 2:4], [[1.0, 0.0]] * 10, atol=1e-9)
    assert np.abs(targets[:, 1]).max() <= 0.05 * math.sin(0.1) + 1e-9  # own heading's drift
    absolute = policy_targets(layout(), actions, ees, np.repeat(anchor[None], 10, 0))
    assert np.ptp(absolute[:, 1]) > 0.05  # absolute, the same retract asks for many lines
    for k in range(10):
        np.testing.assert_allclose(decode_policy_action(lay, targets[k], ees[k], anchor),
                                   actions[k], atol=1e-9)


# -- stop line ----------------------------------------------------------------------------
def test_motion_stops_label_where_each_straight_motion_ends():
    from bop_core.skills.anchored import motion_stops

    along = np.array([0.0, 0.02, 0.04, 0.06, 0.06, 0.06, 0.04, 0.02])
    advance = np.array([0.02, 0.02, 0.02, 0.0, 0.001, -0.02, -0.02, -0.02])
    np.testing.assert_allclose(motion_stops(along, advance),
                               [0.06, 0.06, 0.06, 0.06, 0.06, 0.0, 0.0, 0.0])


def test_stop_line_round_trips_and_clips_an_advance_past_it():
    lay = layout().model_copy(update={"anchor_stop_line": True})
    anchor = planar(5.0, -2.0, 0.4)
    alongs = np.array([-2.0, -1.9, -1.8, -1.75, -1.75])  # a line drive that stops
    tips = np.stack([anchor @ planar(x, 0.0, 0.0) for x in alongs])
    rows = [[*planar_poses(np.linalg.inv(tips[t]) @ tips[min(t + 1, 4)])[0], 0.0]
            for t in range(5)]
    actions = np.array(rows)
    anchors = np.repeat(anchor[None], 5, 0)
    targets = policy_targets(lay, actions, tips, anchors)
    assert targets.shape == (5, policy_action_size(lay)) == (5, 6)
    np.testing.assert_allclose(targets[:3, -1], -1.75, atol=1e-9)  # one stop for the drive
    for t in range(5):  # the stop never binds on the demonstration itself
        np.testing.assert_allclose(decode_policy_action(lay, targets[t], tips[t], anchor),
                                   actions[t], atol=1e-9)
    # an advance of 20 cm from -1.8 with the stop line at -1.75 goes only to the line ...
    vec = targets[2].copy()
    vec[0] = 0.2
    assert decode_policy_action(lay, vec, tips[2], anchor)[0] == pytest.approx(0.05)
    # ... and a tip already past the line holds instead of pushing on
    assert decode_policy_action(lay, vec, anchor @ planar(-1.7, 0, 0), anchor)[0] == \
        pytest.approx(0.0, abs=1e-9)
    # a reverse motion stops at its own line behind the tip
    back = targets[2].copy()
    back[0], back[-1] = -0.2, -1.9
    assert decode_policy_action(lay, back, tips[2], anchor)[0] == pytest.approx(-0.1)
    # a goal (absolute x) is its own stop: the stop entry is ignored
    goal = lay.model_copy(update={"anchor_x_absolute": True})
    vec_goal = targets[0].copy()
    vec_goal[0] = -1.0
    assert decode_policy_action(goal, vec_goal, tips[0], anchor)[0] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="anchor_stop_line"):
        ObservationLayout.model_validate({**layout(None).model_dump(), "anchor_stop_line": True})


def test_motion_stops_with_an_anchor_that_rides_along_count_the_advances_to_come():
    from bop_core.skills.anchored import motion_stops

    along = np.full(5, 0.9)  # the pallet on the forks: the tip does not move in its frame
    advance = np.array([-0.03, -0.03, -0.03, 0.0, 0.0])
    np.testing.assert_allclose(motion_stops(along, advance), [0.81, 0.84, 0.87, 0.9, 0.9])


# -- held line ----------------------------------------------------------------------------
def test_a_retract_that_keeps_its_line_in_every_demonstration_holds_it():
    from bop_core.skills.anchored import choose_phase_anchors, held_line, sent_target

    demos, lay, ranges = _unload_set()
    config = AnchoredActions(enabled=True, hold_pose=True)
    phases = choose_phase_anchors(lay, [d for d, _ in demos], ranges, config,
                                  [a for _, a in demos])
    # placing steers (its line changes within each demonstration); the retract's line is
    # constant within each one (3, -4, 1 cm off the place line) and differs between them
    assert [p.anchor_hold_pose for p in phases] == [False, True]
    off = choose_phase_anchors(lay, [d for d, _ in demos], ranges,
                               AnchoredActions(enabled=True), [a for _, a in demos])
    assert not any(p.anchor_hold_pose for p in off)
    retract = lay.model_copy(update={"phase_anchors": tuple(phases)}).for_phase(1)
    place, ee = planar(6.0, 0.0, 0.0), planar(4.9, 0.05, 0.02)
    # the previous phase sent the forks to 5 cm left of the place line, heading 0.02 rad
    last = sent_target(retract, np.zeros(4), ee)
    hold = held_line(retract, last, ee, place)
    assert hold == pytest.approx((0.05, 0.02))
    # whatever lateral and heading the policy asks for, the held line is what is sent
    wild = np.array([-0.05, 0.3, math.cos(0.5), math.sin(0.5), 0.0])
    sent = decode_policy_action(retract, wild, ee, place, hold=hold)
    # 5 cm back along the place's x axis, on the held line: (-1.1 - 0.05, 0.05, 0.02)
    expected = planar_poses(np.linalg.inv(ee) @ place @ planar(-1.15, 0.05, 0.02))[0]
    np.testing.assert_allclose(sent, [*expected, 0.0], atol=1e-9)
    assert abs(sent[1]) < 2e-3 and abs(sent[2]) < 1e-9  # straight back where it stands
    with pytest.raises(OracleError, match="holds its line"):
        decode_policy_action(retract, wild, ee, place)
    with pytest.raises(ValueError, match="anchor_hold_pose"):
        ObservationLayout.model_validate({**layout(None).model_dump(), "anchor_hold_pose": True})


def test_a_place_phase_on_one_line_per_demonstration_steers_to_their_mean_line():
    """``AnchoredActions.mean_line``: each operator put the pallet on its own line (5, -8
    and 0 cm off the place's), constant through its place phase; the phase steers to the
    mean line (-1 cm) whatever the policy's lateral and heading entries; the retract still
    holds the line the place phase left; a phase whose line changes within its
    demonstrations (or a goal phase) gets none."""
    from bop_core.skills.anchored import choose_phase_anchors

    demos = [_unload(0.2, 0.03, 0.05), _unload(-0.15, -0.04, -0.08), _unload(0.1, 0.01, 0.0)]
    _, lay, ranges = _unload_set()
    config = AnchoredActions(enabled=True, hold_pose=True, mean_line=True)
    phases = choose_phase_anchors(lay, [d for d, _ in demos], ranges, config,
                                  [a for _, a in demos])
    assert phases[0].anchor_line == pytest.approx((-0.01, 0.0), abs=1e-9)
    assert phases[1].anchor_hold_pose and phases[1].anchor_line is None
    without = choose_phase_anchors(lay, [d for d, _ in demos], ranges,
                                   AnchoredActions(enabled=True, hold_pose=True),
                                   [a for _, a in demos])
    assert without[0].anchor_line is None
    goal = choose_phase_anchors(lay, [d for d, _ in demos], ranges, config,
                                [a for _, a in demos], goal_phases=(0,))
    assert goal[0].anchor_line is None
    place_view = lay.model_copy(update={"phase_anchors": tuple(phases)}).for_phase(0)
    place, pallet = planar(6.0, 0.0, 0.0), planar(4.0, 0.07, 0.1)
    ee = pallet @ planar(-1.0, 0.0, 0.0)
    wild = np.array([0.05, 0.3, math.cos(0.5), math.sin(0.5), 0.0])
    sent = decode_policy_action(place_view, wild, ee, place, held=pallet)
    # the carried pallet's target: 5 cm further along the place's x axis, on the mean line
    ee_target = ee @ planar(*sent[:3])
    got = planar_poses(np.linalg.inv(place) @ ee_target @ np.linalg.inv(ee) @ pallet)[0]
    assert got == pytest.approx((-2.0 + 0.05, -0.01, 0.0), abs=1e-9)
    # with the stop line, the place drive's stop (the pallet 5 cm short of the place in
    # every demonstration) replaces the policy's: the advance stops there
    lined = lay.model_copy(update={"anchor_stop_line": True})
    stopped = choose_phase_anchors(lined, [d for d, _ in demos], ranges, config,
                                   [a for _, a in demos])
    stop = stopped[0].anchor_stop
    assert stop is not None and -0.05 - 1e-9 <= stop <= 1e-9
    view = lined.model_copy(update={"phase_anchors": tuple(stopped)}).for_phase(0)
    near = place @ planar(stop - 0.02, -0.01, 0.0)  # the pallet 2 cm before that stop
    ee = near @ planar(-1.0, 0.0, 0.0)
    far_stop = np.array([0.05, 0.0, 1.0, 0.0, 0.0, 0.5])  # the policy: stop 0.5 m further
    sent = decode_policy_action(view, far_stop, ee, place, held=near)
    got = planar_poses(np.linalg.inv(place) @ ee @ planar(*sent[:3]) @ np.linalg.inv(ee)
                       @ near)[0]
    assert got == pytest.approx((stop, -0.01, 0.0), abs=1e-9)
    assert stopped[1].anchor_stop is None  # the retract holds its line, its stop is its own
    # with stop_range, the retract (no demonstrated stop) gets where its first motion
    # ended in each demonstration: backed out to 2.5 m before the place, in all three
    ranged = choose_phase_anchors(lined, [d for d, _ in demos], ranges,
                                  config.model_copy(update={"stop_range": True}),
                                  [a for _, a in demos])
    assert ranged[0].anchor_stop_range is None and stopped[1].anchor_stop_range is None
    assert ranged[1].anchor_stop_range == pytest.approx((-2.5, -2.5), abs=0.051)
    # a line where a drive changes its line within each demonstration: none
    bending = [_unload(0.2, 0.03, 0.0), _unload(-0.15, -0.04, 0.0)]
    for _, acts in bending:
        acts[:40, 1] += np.linspace(-0.1, 0.1, 40)  # the carrot sweeps across the line
    swept = choose_phase_anchors(lay, [d for d, _ in bending], ranges[:2], config,
                                 [a for _, a in bending])
    assert swept[0].anchor_line is None


def test_layouts_saved_before_the_held_line_keep_their_fingerprint():
    from bop_core.oracle import PhaseAnchor

    phased = layout().model_copy(update={"phase_anchors": (PhaseAnchor(action_anchor="?a"),)})
    data = phased.model_dump(mode="json")
    data.pop("anchor_hold_pose")
    for phase in data["phase_anchors"]:
        phase.pop("anchor_hold_pose")
    assert ObservationLayout.model_validate(data).fingerprint == phased.fingerprint
    held = phased.model_copy(update={"phase_anchors": (
        PhaseAnchor(action_anchor="?a", anchor_hold_pose=True),)})
    assert held.fingerprint != phased.fingerprint


def test_anchored_advance_is_the_decoded_motion_along_the_anchor_axis():
    from bop_core.skills.anchored import anchored_advance, sent_target

    lay = layout().model_copy(update={"anchor_stop_line": True})
    anchor = planar(5.0, -2.0, 0.4)
    tip = anchor @ planar(-1.8, 0.03, 0.05)
    vec = np.array([0.2, 0.03, math.cos(0.05), math.sin(0.05), 0.0, -1.75])
    sent = sent_target(lay, decode_policy_action(lay, vec, tip, anchor), tip)
    assert anchored_advance(lay, sent, tip, anchor) == pytest.approx(0.05)  # to the stop
    at_line = anchor @ planar(-1.75, 0.03, 0.05)
    sent = sent_target(lay, decode_policy_action(lay, vec, at_line, anchor), at_line)
    assert anchored_advance(lay, sent, at_line, anchor) == pytest.approx(0.0, abs=1e-9)


def test_a_held_entity_left_behind_stops_where_it_is_not_where_the_forks_go():
    """After the set-down the forks back out: the held pallet (the controlled frame) stays,
    its anchor (the place) stays too. Its stop is where it stands; only an anchor that
    really rides along (a lifted pallet) counts the advances to come."""
    from bop_core.skills.anchored import motion_stops

    along = np.array([-0.3, -0.2, -0.1, 0.0, 0.0, 0.0, 0.0])  # pallet x in the place frame
    advance = np.array([0.1, 0.1, 0.1, -0.05, -0.05, -0.05, -0.05])  # forks: in, then out
    static = np.zeros(7)
    np.testing.assert_allclose(motion_stops(along, advance, anchor_travel=static)[:5],
                               [0.0, 0.0, 0.0, 0.0, 0.0], atol=1e-9)
    # without the anchor's travel, the back-out counted as a ride-along: 20 cm behind
    assert motion_stops(along, advance)[3] == pytest.approx(-0.2)
    riding = np.array([0.0, 0.0, 0.0, 0.0, 0.05, 0.10, 0.15])  # the anchor moves back
    assert motion_stops(along, advance, anchor_travel=riding)[3] == pytest.approx(-0.2)


def test_the_envelope_keeps_the_controlled_frame_within_the_demonstrated_depth():
    """A stop line predicted too deep cannot push the tip past the deepest demonstration."""
    from bop_core.skills.anchored import APPROACH_FRACTION, X_RANGE_MARGIN, x_range

    anchor = planar(5.0, -2.0, 0.4)
    demos = [(np.stack([anchor @ planar(x, 0.0, 0.0) for x in np.linspace(-2.0, depth, 20)]),
              {"?a": np.repeat(anchor[None], 20, 0)}) for depth in (1.06, 1.12, 1.09)]
    lay = layout().model_copy(update={"anchor_stop_line": True})
    low, high = x_range(lay, demos)
    assert (low, high) == pytest.approx((-2.0 - X_RANGE_MARGIN, 1.12 + X_RANGE_MARGIN))
    bounded = lay.model_copy(update={"anchor_x_range": (low, high)})
    tip = anchor @ planar(1.10, 0.0, 0.0)
    deep = np.array([0.05, 0.0, 1.0, 0.0, 0.0, 1.35])  # 5 cm on, the stop line at 1.35 m
    assert decode_policy_action(lay, deep, tip, anchor)[0] == pytest.approx(0.05)
    # towards the envelope's end one advance covers only a fraction of the room left
    assert decode_policy_action(bounded, deep, tip, anchor)[0] == \
        pytest.approx(APPROACH_FRACTION * (high - 1.10))
    past = anchor @ planar(high + 0.01, 0.0, 0.0)
    assert decode_policy_action(bounded, deep, past, anchor)[0] == pytest.approx(0.0, abs=1e-9)
    back = deep.copy()
    back[0], back[-1] = -0.05, -3.0  # backing out is not limited by the depth
    assert decode_policy_action(bounded, back, tip, anchor)[0] == pytest.approx(-0.05)


def test_a_decelerating_drive_is_at_rest_only_after_consecutive_still_steps():
    """The executor's rest count (``ExecutorConfig.handover_rest_steps``): one period whose
    advance dips below ``STILL_ADVANCE`` in the middle of a drive restarts nothing, the
    count grows only while the motion stays still and falls back to 0 when it resumes."""
    from types import SimpleNamespace

    from bop_core.executor import _AnchoredMotion

    lay = layout()
    anchor = planar(5.0, -2.0, 0.4)
    motion = _AnchoredMotion()
    x, rests = -1.0, []
    for advance in (0.010, 0.008, 0.001, 0.006, 0.0, 0.0005, 0.0, 0.004):
        tip = anchor @ planar(x, 0.02, 0.0)
        vec = np.array([advance, 0.02, 1.0, 0.0, 0.0])
        sent = decode_policy_action(lay, vec, tip, anchor)
        moving = motion.sent(lay, sent, SimpleNamespace(ee=tip, anchor=anchor, held=None), 0)
        assert moving == (advance >= 2e-3)
        rests.append(motion.resting(0))
        x += advance
    assert rests == [0, 0, 1, 0, 1, 2, 3, 0]
    assert motion.resting(1) == 0  # another phase has not rested yet


def test_a_held_firing_finishes_the_line_drive_to_its_median_stop_line():
    """``ExecutorConfig.handover_finish_advance``: once a firing is held back, a policy that
    creeps to a halt short of its stop line is driven on at the finishing advance, up to
    the median of its recent stop-line predictions and not past it; before the firing (or
    without the setting) its own advance is sent."""
    from types import SimpleNamespace

    from bop_core.executor import _AnchoredMotion
    from bop_core.skills.anchored import anchored_advance, sent_target

    lay = layout().model_copy(update={"anchor_stop_line": True})
    anchor = planar(5.0, -2.0, 0.4)

    def step(motion, x, advance, stop, finish=0.008):
        tip = anchor @ planar(x, 0.0, 0.0)
        frames = SimpleNamespace(ee=tip, anchor=anchor, held=None, height_anchor=None)
        vec = np.array([advance, 0.0, 1.0, 0.0, 0.0, stop])
        sent = motion.decode(lay, vec, frames, 0, finish)
        motion.sent(lay, sent, frames, 0)
        return anchored_advance(lay, sent_target(lay, sent, tip), tip, anchor)

    motion = _AnchoredMotion()
    for stop in (-0.30, -0.02, 0.05, -0.01, 0.00):  # median of the draws: -0.01
        assert step(motion, -0.6, 0.010, stop) == pytest.approx(0.010)
    assert step(motion, -0.4, 0.001, 0.0) == pytest.approx(0.001)  # not held: its own
    motion.wait(0)
    assert step(motion, -0.4, 0.001, 0.3) == pytest.approx(0.008)  # held: finishes
    assert step(motion, -0.4, 0.020, 0.3) == pytest.approx(0.020)  # faster: its own
    # the median of the draws so far (-0.30, -0.02, 0.05, -0.01, 0, 0, 0.3, 0.3, -0.01) is 0
    assert step(motion, -0.003, 0.001, -0.01) == pytest.approx(0.003)
    # ... and with one more -0.01, -0.005: a stop already passed holds the drive
    assert step(motion, 0.0, 0.001, -0.01) == pytest.approx(0.0, abs=1e-9)
    unset = _AnchoredMotion()
    step(unset, -0.6, 0.010, 0.0, None)
    unset.wait(0)
    assert step(unset, -0.4, 0.001, 0.0, None) == pytest.approx(0.001)


def test_a_line_drive_keeps_its_line_over_the_final_approach_to_where_it_stops():
    """``ExecutorConfig.hold_line_near_stop``: a stop-line drive that follows the policy's
    line keeps, from the first step under way within the reach (15 cm) of where its
    demonstrations stop (the end of its x envelope in the direction it drives, or its
    demonstrated stop), the lateral and heading of the target it sent last, whatever the
    policy asks for then (a side shift with the tines in the pockets); the advance and
    the plain dim still act. Farther away, backed out beyond the reach, without the
    setting, or without a known stop, the policy's own line is sent."""
    from types import SimpleNamespace

    from bop_core.executor import _AnchoredMotion

    base = layout().model_copy(update={"anchor_stop_line": True})
    enveloped = base.model_copy(update={"anchor_x_range": (-2.0, 0.0)})
    anchor = planar(5.0, -2.0, 0.4)
    swing = math.radians(2.0)

    def step(motion, lay, x, advance, lateral, heading=0.0, lift=0.0, reach=0.15):
        tip = anchor @ planar(x, 0.0, 0.0)
        frames = SimpleNamespace(ee=tip, anchor=anchor, held=None, height_anchor=None)
        vec = np.array([advance, lateral, math.cos(heading), math.sin(heading), lift, 0.5])
        sent = motion.decode(lay, vec, frames, 0, None, None, reach)
        motion.sent(lay, sent, frames, 0)
        return sent

    def approach(lay, reach=0.15):
        motion = _AnchoredMotion()
        for x in (-0.9, -0.5, -0.2):  # under way, the policy's line 1-2 cm to the side
            sent = step(motion, lay, x, 0.05, 0.01 if x < -0.3 else 0.02, reach=reach)
            assert sent[1] == pytest.approx(0.01 if x < -0.3 else 0.02, abs=1e-9)
        return motion

    motion = approach(enveloped)
    for x in (-0.12, -0.06, -0.02):  # the policy asks for 4-7 cm more and a turn
        sent = step(motion, enveloped, x, 0.02, 0.06, heading=swing, lift=0.03)
        assert sent[1:3] == pytest.approx([0.02, 0.0], abs=1e-9)
        assert sent[0] == pytest.approx(0.3 * -x if 0.3 * -x < 0.02 else 0.02)
        assert sent[3] == pytest.approx(0.03)
    # backed out beyond the reach: the policy's line again
    sent = step(motion, enveloped, -0.3, -0.05, 0.06, heading=swing)
    assert sent[1] == pytest.approx(0.06, abs=1e-9) and sent[2] == pytest.approx(swing)

    # a demonstrated stop 30 cm before the envelope's end counts instead
    stopped = enveloped.model_copy(update={"anchor_stop": -0.3})
    motion = _AnchoredMotion()
    step(motion, stopped, -0.9, 0.05, 0.01)
    sent = step(motion, stopped, -0.4, 0.05, 0.05, heading=swing)
    assert sent[1:3] == pytest.approx([0.01, 0.0], abs=1e-9)

    for lay, reach in ((enveloped, None), (base, 0.15)):  # off, or no stop known
        motion = _AnchoredMotion()
        for x in (-0.9, -0.5, -0.2):
            step(motion, lay, x, 0.05, 0.02, reach=reach)
        sent = step(motion, lay, -0.06, 0.02, 0.06, heading=swing, reach=reach)
        assert sent[1] == pytest.approx(0.06, abs=1e-9) and sent[2] == pytest.approx(swing)


def test_the_first_stop_range_is_how_far_each_demonstration_went_in_its_first_direction():
    """``first_stop_range``: each demonstration's farthest stop label in the direction
    of its first moving step (advance >= 2 mm), min and max over them; a pause and a
    short move back on the way (an operator backing off the pallet's face before driving
    in) do not end the motion; one that never moves adds nothing."""
    from bop_core.skills.anchored import first_stop_range

    def rows(advances, stops):
        return np.column_stack([advances, np.zeros((len(advances), 4)), stops])

    paused = rows([0.001, 0.03, 0.0, -0.01, 0.02, 0.0, -0.03],
                  [0.0, -0.06, -0.06, -0.08, 1.10, 1.10, -1.0])
    deeper = rows([0.02, 0.02, -0.02], [1.13, 1.13, -0.8])
    standing = rows([0.0, 0.001], [0.5, 0.5])
    assert first_stop_range([paused, deeper, standing]) == (1.10, 1.13)
    backing = rows([-0.004, -0.01], [-0.9, -0.9])  # backwards first: its least stop
    assert first_stop_range([backing, deeper]) == (-0.9, 1.13)
    assert first_stop_range([standing]) is None


def test_the_first_motion_does_not_stop_short_of_the_demonstrated_first_stops():
    """``anchor_stop_range`` (1.07-1.13 m): until the controlled frame first reaches the
    range, a stop line predicted short of it (0.8 m: a learned insertion halted 16 cm
    short of every operator's) or beyond it is kept inside, so the drive goes on with
    the policy's advance (cut at the plain line, no envelope here); once there, the
    policy's own stop line drives (the back-out after a lift). A phase that starts inside
    the range keeps none; one that starts beyond it is kept inside it coming back; one
    whose policy advances away from the range is released."""
    from types import SimpleNamespace

    from bop_core.executor import _AnchoredMotion

    lay = layout().model_copy(update={"anchor_stop_line": True,
                                      "anchor_stop_range": (1.07, 1.13)})
    anchor = planar(5.0, -2.0, 0.4)

    def step(motion, x, advance, stop, lay_=lay):
        tip = anchor @ planar(x, 0.0, 0.0)
        frames = SimpleNamespace(ee=tip, anchor=anchor, held=None, height_anchor=None)
        vec = np.array([advance, 0.0, 1.0, 0.0, 0.0, stop])
        sent = motion.decode(lay_, vec, frames, 0)
        motion.sent(lay_, sent, frames, 0)
        return sent[0]

    motion = _AnchoredMotion()
    assert step(motion, -2.0, 0.05, 0.8) == pytest.approx(0.05)
    assert step(motion, 0.97, 0.02, 0.8) == pytest.approx(0.02)  # not held at 0.8
    assert step(motion, 1.05, 0.1, 1.8) == pytest.approx(0.08)  # nor past 1.13
    # ... reached: the policy's stop line from now on, also a back-out to -1.0
    assert step(motion, 1.12, -0.03, -1.0) == pytest.approx(-0.03)
    assert step(motion, 1.12, 0.02, 1.12) == pytest.approx(0.0, abs=1e-9)

    plain = lay.model_copy(update={"anchor_stop_range": None})
    assert step(_AnchoredMotion(), 0.97, 0.02, 0.8, plain) == pytest.approx(0.0, abs=1e-9)
    inside = _AnchoredMotion()  # began inside the range: nothing kept
    assert step(inside, 1.10, -0.02, -1.0) == pytest.approx(-0.02)
    above = _AnchoredMotion()  # came from beyond it: not backed out past 1.07
    assert step(above, 1.5, -0.5, 0.2) == pytest.approx(-0.43)
    # a policy that advances away from the range (backs out 2 cm before reaching it)
    # drives its own way from then on, even when it turns back
    away = _AnchoredMotion()
    assert step(away, 1.05, -0.02, -1.0) == pytest.approx(-0.02)
    assert step(away, 1.03, 0.02, 0.8) == pytest.approx(0.0, abs=1e-9)


def test_a_line_drive_at_rest_holds_its_line_while_the_other_dims_act():
    """``ExecutorConfig.hold_line_at_rest``: once a stop-line drive has begun and stands
    still at its stop line, a policy that asks for another lateral target and heading (an
    articulated vehicle swinging its front body at standstill) sends neither: the target
    keeps the lateral target last sent (the side shift stays) and the heading the tip has
    (no steering at standstill), and the plain dim (``dz``, a lift) still acts, also
    through a jittering advance. Once the drive has moved on by more than the reach
    (5 cm), before it began, while it pauses far from its stop line (aligning before
    driving in), where the policy predicts a stop the demonstrated one contradicts, and
    without the setting, the policy's own line is sent."""
    from types import SimpleNamespace

    from bop_core.executor import _AnchoredMotion

    lay = layout().model_copy(update={"anchor_stop_line": True})
    anchor = planar(5.0, -2.0, 0.4)
    swing = math.radians(2.0)

    def step(motion, x, y, advance, hold=True, lateral=0.02, heading=0.0, lift=0.0,
             stop=0.0, layout_=None):
        tip = anchor @ planar(x, y, 0.0)
        frames = SimpleNamespace(ee=tip, anchor=anchor, held=None, height_anchor=None)
        vec = np.array([advance, lateral, math.cos(heading), math.sin(heading), lift, stop])
        sent = motion.decode(lay if layout_ is None else layout_, vec, frames, 0, None,
                             0.05 if hold else None)
        motion.sent(lay if layout_ is None else layout_, sent, frames, 0)
        return sent

    motion = _AnchoredMotion()
    # not yet under way (1 mm): the policy's lateral target 2 cm from where the tip is
    sent = step(motion, -1.0, 0.0, 0.001, lateral=0.02)
    assert sent[1] == pytest.approx(0.02, abs=1e-9)
    for x in (-0.9, -0.6, -0.3):  # under way, correcting onto y = 0.01
        sent = step(motion, x, 0.0, 0.1, lateral=0.01)
        assert sent[1] == pytest.approx(0.01, abs=1e-9)
    # a pause 30 cm before the stop line: the policy turns onto its line standing still
    for _ in range(2):
        sent = step(motion, -0.3, 0.0, 0.0, lateral=0.01, heading=swing)
        assert sent[1] == pytest.approx(0.01, abs=1e-9) and sent[2] == pytest.approx(swing)
    # the stop, the tip 1 cm short of the line the side shift takes up: at rest from the
    # next step
    step(motion, 0.0, 0.0, 0.0, lateral=0.01)
    for _ in range(3):  # lifting at rest; the policy asks for 3 cm and 2 degrees more
        sent = step(motion, 0.0, 0.0, 0.0, lateral=0.04, heading=swing, lift=0.05)
        assert sent[:3] == pytest.approx([0.0, 0.01, 0.0], abs=1e-9)
        assert sent[3] == pytest.approx(0.05)
    # a jitter of 4.5 mm forward does not release the line
    sent = step(motion, 0.0, 0.0, 0.0045, lateral=0.04, heading=swing, lift=0.05, stop=0.3)
    assert sent[0] == pytest.approx(0.0045) and sent[2] == pytest.approx(0.0, abs=1e-9)
    # under way again: held until the tip is more than the reach from its rest
    sent = step(motion, 0.004, 0.0, 0.1, lateral=0.04, heading=swing, stop=0.3)
    assert sent[0] == pytest.approx(0.1) and sent[2] == pytest.approx(0.0, abs=1e-9)
    sent = step(motion, 0.1, 0.0, 0.1, lateral=0.04, heading=swing, stop=0.3)
    assert sent[1] != pytest.approx(0.0, abs=1e-3) and sent[2] == pytest.approx(swing)

    unset = _AnchoredMotion()
    for x in (-0.9, -0.6, -0.3):
        step(unset, x, 0.0, 0.1, hold=False)
    step(unset, 0.0, 0.01, 0.0, hold=False)
    sent = step(unset, 0.0, 0.01, 0.0, hold=False, lateral=0.04, heading=swing)
    assert sent[2] == pytest.approx(swing) and sent[1] != pytest.approx(0.0, abs=1e-3)

    # the demonstrations stopped at x = 0: a policy that predicts its stop 30 cm short
    # and halts there keeps its own line; at the demonstrated stop the line is held
    stopped = lay.model_copy(update={"anchor_stop": 0.0})
    short = _AnchoredMotion()
    for x in (-0.9, -0.6):
        step(short, x, 0.0, 0.1, lateral=0.01, layout_=stopped)
    for _ in range(2):
        sent = step(short, -0.3, 0.0, 0.0, lateral=0.01, heading=swing, stop=-0.3,
                    layout_=stopped)
        assert sent[2] == pytest.approx(swing)
    step(short, -0.01, 0.0, 0.0, lateral=0.01, layout_=stopped)
    sent = step(short, -0.01, 0.0, 0.0, lateral=0.04, heading=swing, layout_=stopped)
    assert sent[1:3] == pytest.approx([0.01, 0.0], abs=1e-9)
