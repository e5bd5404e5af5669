"""Single-demonstration truck adaptation (paper 5.2.3): the slot as a twin object of a
learned domain, the residual observation of the complementary skill, how the base and
residual automata are combined, and that a trained residual loads as one SkillPolicy."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from bop_forklift_adapt.complementary_skill import (
    ComplementarySkill,
    ComplementarySpec,
    covered_values,
    lead_in_end,
    load_complementary,
    residual_for,
    train_residual,
    uncovered_axes,
)
from bop_forklift_adapt.control.reference import REFERENCE_NAMES
from bop_forklift_adapt.demonstrations import (
    EpisodePlan,
    OperatorVariability,
    record_episode,
    start_pose_at,
    yard_scene,
)
from bop_forklift_adapt.perception_watchdog import ReleasedPalletMemory
from bop_forklift_adapt.sim.simulator import ForkliftSimulator
from bop_forklift_adapt.skill_io import scene_places
from bop_forklift_adapt.training_config import forklift_training_config
from bop_forklift_adapt.truck_adaptation import record_truck_demonstration, truck_scene
from bop_forklift_adapt.truck_symbols import (
    NEW_OPERATOR,
    TruckExtensionError,
    TruckSlotExtension,
    extend_domain,
    plan_is_ordered,
    plan_to_slot,
    slot_goal,
)
from bop_forklift_adapt.world import default_scene

from bop_core.geometry import Pose, PoseEstimate
from bop_core.oracle import ObservationLayout, OracleError, build_layout
from bop_core.planning.model import Atom
from bop_core.planning.pddl_io import parse_domain
from bop_core.skills.automaton import SkillAutomaton, SkillPhase

#: a learned-style domain (parameters ?x1 ?x2) whose unload sets the pallet down
DOMAIN = parse_domain("""(define (domain yard) (:requirements :strips)
  (:predicates (forklift_at ?l) (at ?p ?l) (loaded ?p) (free ?l))
  (:action navigate :parameters (?x1 ?x2) :precondition (and (forklift_at ?x2))
    :effect (and (forklift_at ?x1) (not (forklift_at ?x2))))
  (:action load_pallet :parameters (?x1 ?x2)
    :precondition (and (forklift_at ?x2) (at ?x1 ?x2))
    :effect (and (loaded ?x1) (free ?x2) (not (at ?x1 ?x2))))
  (:action unload_pallet :parameters (?x1 ?x2)
    :precondition (and (loaded ?x1) (forklift_at ?x2) (free ?x2))
    :effect (and (at ?x1 ?x2) (not (loaded ?x1)) (not (free ?x2)))))""")
OBJECTS = ["pallet_a", "site_pallet_a", "zone_1", "zone_2"]
PLACES = ("site_pallet_a", "zone_1", "zone_2")
START = frozenset(Atom.parse(t) for t in ("(at pallet_a site_pallet_a)",
                                          "(forklift_at site_pallet_a)", "(free zone_1)",
                                          "(free zone_2)"))
AT_ZONE = frozenset(Atom.parse(t) for t in ("(at pallet_a zone_1)", "(forklift_at zone_1)",
                                            "(free site_pallet_a)", "(free zone_2)"))
SLOT = "truck_slot0"


def test_extended_domain_routes_the_pallet_to_the_truck():
    domain = extend_domain(DOMAIN, "?x1", "?x2")
    ext = TruckSlotExtension.from_reference(SLOT, "zone_1", PLACES, START)
    assert ext.slot_free_atoms() == {Atom("free", (SLOT,))}
    start = START | ext.slot_free_atoms() | ext.static_atoms()
    goal = slot_goal(ext, AT_ZONE, "pallet_a")
    assert Atom("at", ("pallet_a", SLOT)) in goal and Atom("free", ("zone_1",)) in goal
    steps = plan_to_slot(domain, [*OBJECTS, SLOT], start, goal)
    assert steps == ["(load_pallet pallet_a site_pallet_a)",
                     f"(navigate {SLOT} site_pallet_a)",
                     f"(unload_pallet_on_truck pallet_a {SLOT})"]
    assert plan_is_ordered(steps, SLOT)
    # the base unload may not use the slot, the copy may not use a ground place
    binding = {"?x1": "pallet_a", "?x2": SLOT}
    loaded_there = (start - {Atom("at", ("pallet_a", "site_pallet_a")),
                             Atom("forklift_at", ("site_pallet_a",))}
                    | {Atom("loaded", ("pallet_a",)), Atom("forklift_at", (SLOT,))})
    assert domain.action("unload_pallet").apply(loaded_there, binding) is None
    after = domain.action(NEW_OPERATOR).apply(loaded_there, binding)
    assert after is not None and ext.marker("pallet_a") in after
    with pytest.raises(TruckExtensionError, match="already has"):
        extend_domain(domain, "?x1", "?x2")
    with pytest.raises(TruckExtensionError, match="not a parameter"):
        extend_domain(DOMAIN, "?x1", "?x9")


def test_true_states_with_the_slot_are_read_through_the_twin_zone():
    ext = TruckSlotExtension.from_reference(SLOT, "zone_1", PLACES, START)
    table = {frozenset({"(at pallet_a zone_1)", "(forklift_at zone_1)"}): AT_ZONE,
             frozenset({"(at pallet_a site_pallet_a)", "(forklift_at site_pallet_a)"}): START}
    on_truck = ext.valuation({f"(at pallet_a {SLOT})", f"(forklift_at {SLOT})"}, table)
    assert on_truck is not None
    assert {Atom("at", ("pallet_a", SLOT)), Atom("forklift_at", (SLOT,)),
            Atom("free", ("zone_1",)), ext.marker("pallet_a")} <= on_truck
    assert not any(a.args == ("pallet_a", "zone_1") for a in on_truck)
    free = ext.valuation({"(at pallet_a site_pallet_a)", "(forklift_at site_pallet_a)"}, table)
    assert Atom("free", (SLOT,)) in free and Atom("truck_slot", (SLOT,)) in free
    # the twin zone cannot play both parts; unknown states stay unknown
    assert ext.valuation({f"(at pallet_a {SLOT})", "(forklift_at zone_1)"}, table) is None
    assert ext.valuation({"(misplaced pallet_a)"}, table) is None


def test_a_zone_that_is_free_by_absence_gives_a_slot_without_atoms():
    """A learned domain may say "free" by the absence of atoms (the n = 10 forklift run's
    unload asks nothing of the place): the slot is then free without atoms."""
    start = frozenset(a for a in START if a.predicate != "free")
    ext = TruckSlotExtension.from_reference(SLOT, "zone_1", PLACES, start)
    assert ext.slot_free_atoms() == frozenset()
    at_zone = frozenset(a for a in AT_ZONE if a.predicate != "free")
    table = {frozenset({"(at pallet_a zone_1)", "(forklift_at zone_1)"}): at_zone}
    on_truck = ext.valuation({f"(at pallet_a {SLOT})", f"(forklift_at {SLOT})"}, table)
    assert {Atom("at", ("pallet_a", SLOT)), Atom("forklift_at", (SLOT,)),
            ext.marker("pallet_a")} <= on_truck
    assert {a for a in on_truck if "zone_1" in a.args} == {Atom("ground_place", ("zone_1",))}


@pytest.fixture(scope="module")
def demos():
    """The single truck demonstration and one ground unload (the base skill's data)."""
    truck = record_truck_demonstration(truck_scene(default_scene(with_truck=False)), seed=0)
    plan = EpisodePlan(arrangement={"pallet_a": "site_pallet_a", "pallet_b": "site_pallet_b"},
                       pallet="pallet_a", target="zone_1", start="site_pallet_b")
    rng = np.random.default_rng(3)
    v = OperatorVariability()
    scene = yard_scene(default_scene(with_truck=False), plan.arrangement, rng, v)
    sim = ForkliftSimulator(scene)
    sim.reset(seed=4, start=start_pose_at(scene_places(scene)[plan.start], rng, v,
                                          sim.config.forks))
    episode = record_episode(sim, rng, 0, plan.pallet, plan.target, v)
    ground = next(d for d in episode if d.ground_truth["skill"] == "unload_pallet")
    return truck, ground


def _layouts(truck, ground):
    domain = extend_domain(DOMAIN, "?x1", "?x2")
    base = build_layout(domain.action("unload_pallet"), action_demonstrations=[ground.actions],
                        action_names=REFERENCE_NAMES, relative_transform="all")
    new = ObservationLayout.model_validate({**base.model_dump(), "operator": NEW_OPERATOR})
    return domain, base, new


def test_residual_of_the_truck_demonstration_is_the_slot_height(demos):
    truck, ground = demos
    assert truck.metadata["entities"] == ["pallet_a", SLOT]
    assert truck.observations["forks"][:, 1].max() > 1.75, "the forks went up to the bed"
    _, base, new = _layouts(truck, ground)
    identity = {"?x1": "?x1", "?x2": "?x2"}
    # the base skill's data covers several ground places (the augmentation projects every
    # unload onto the other places); the demonstration records every place's pose
    base_rows = [(ground, {"?x1": "pallet_a", "?x2": p}) for p in PLACES]
    uncovered = uncovered_axes(base_rows, truck, {"?x1": "pallet_a", "?x2": SLOT}, identity)
    assert uncovered["?x2"] == ("z",) and "z" not in uncovered.get("?x1", ())
    # one ground unload covers the pallet's world y only by chance (the pipeline's base
    # rows are every projected unload); the slot's height is what this test is about
    plan = residual_for(base, new, {"?x2": uncovered["?x2"]}, identity)
    assert plan.layout.dimension_names() == ["?x2.offset.z"]
    assert plan.action_dims == (REFERENCE_NAMES.index("dz"),)
    assert new.dimension_names()[plan.observation_indices[0]] == "?x2.offset.z"
    assert plan.executor_layout.operator == NEW_OPERATOR
    assert plan.executor_layout.complementary_to == "unload_pallet"
    # the skills trained before see the slot where every ground place was: at z = 0
    covered = covered_values(base_rows, uncovered, identity)
    assert covered["?x2"] == {"z": pytest.approx(0.0, abs=0.01)}
    # a ground unload adds nothing to the base skill: not complementary
    same = uncovered_axes(base_rows, ground, {"?x1": "pallet_a", "?x2": "zone_1"}, identity)
    with pytest.raises(OracleError, match="not complementary"):
        residual_for(base, new, same, identity)


def test_the_lead_in_is_the_raise_to_the_bed_at_standstill(demos):
    truck, ground = demos
    dz = truck.actions[:, [REFERENCE_NAMES.index("dz")]]
    end = lead_in_end(dz)
    lift = truck.observations["forks"][:, 1]
    assert lift[end] > 1.75, "the lead-in raises the forks to the bed"
    assert lift[0] < 0.5 and lift[-1] < lift[end] - 0.05, "the base lowers them later"
    drive = np.abs(truck.actions[:end, REFERENCE_NAMES.index("dx")])
    assert drive.max() < 0.02, "the raise happens at standstill, in front of the truck"
    # the ground unload's forks start at the carrying height: no lead-in to speak of
    ground_dz = ground.actions[:, [REFERENCE_NAMES.index("dz")]]
    assert lift[end] - truck.observations["forks"][0, 1] > 1.4
    with pytest.raises(OracleError, match="never move"):
        lead_in_end(np.zeros((50, 1)))
    with pytest.raises(OracleError, match="never stand"):
        lead_in_end(np.full((50, 1), 0.1))
    assert lead_in_end(ground_dz) < len(ground_dz)


class Constant:
    """A scripted sub-policy: always the same action."""

    def __init__(self, action):
        self.action = np.asarray(action, dtype=float)
        self.resets = 0

    def reset(self):
        self.resets += 1

    def select_action(self, obs):
        return self.action

    def termination(self, history):
        return 0.0


def _automaton(actions, fire_after):
    """Phase j returns actions[j]; its termination fires once the phase has run
    fire_after[j] steps."""
    return SkillAutomaton([SkillPhase(policy=Constant(a), name=f"p{j}", max_steps=50,
                                      termination=lambda h, n=n: float(len(h) >= n))
                           for j, (a, n) in enumerate(zip(actions, fire_after, strict=True))])


def test_complementary_skill_runs_the_residual_lead_in_then_the_base(demos):
    truck, ground = demos
    _, base_layout, new = _layouts(truck, ground)
    plan = residual_for(base_layout, new, {"?x2": ("z",)}, {"?x1": "?x1", "?x2": "?x2"}, 2)
    reduced = len(base_layout.active_action_dims)
    base = _automaton([np.full(reduced, 0.1), np.full(reduced, 0.2)], [1, 3])
    residual = _automaton([[0.3]], [4])
    spec = ComplementarySpec(operator=NEW_OPERATOR, base_operator="unload_pallet",
                             base_fingerprint=base_layout.fingerprint, uncovered=plan.uncovered,
                             observation_indices=plan.observation_indices,
                             action_dims=plan.action_dims, demonstration=truck.id,
                             lead_in_samples=40)
    skill = ComplementarySkill(base, residual, base_layout, plan.layout, plan.executor_layout,
                               spec)
    obs = np.zeros(new.observation_size)
    history, phases, sent = [], [], []
    while not skill.done:
        action = skill.select_action(obs)
        history.append(obs)
        sent.append(action)
        skill.termination(np.stack(history))
        phases.append(skill.phase)
    # the lead-in until the residual fires (4 steps); then the base's two phases, its
    # phase histories starting when it takes over (phase 0 fires after 1 step, 1 after 3)
    assert phases == [0, 0, 0, 1, 2, 2, 2, 2]
    dz = list(plan.executor_layout.active_action_dims).index(3)
    others = [i for i in range(len(sent[0])) if i != dz]
    sent = np.array(sent)
    assert np.allclose(sent[:4, dz], 0.3) and np.allclose(sent[:4, others], 0.0), \
        "the lead-in sets the residual dims and holds everything else"
    assert np.allclose(sent[4], 0.1) and np.allclose(sent[5:], 0.2), "then the base acts alone"
    assert not skill.timed_out
    with pytest.raises(Exception, match="done"):
        skill.select_action(obs)
    skill.reset()
    assert skill.phase == 0 and not skill.done
    with pytest.raises(Exception, match="one"):
        ComplementarySkill(base, base, base_layout, plan.layout, plan.executor_layout, spec)


def test_a_trained_residual_loads_as_one_skill_policy(demos, tmp_path):
    truck, ground = demos
    domain, base_layout, new = _layouts(truck, ground)
    identity = {"?x1": "?x1", "?x2": "?x2"}
    plan = residual_for(base_layout, new, {"?x2": ("z",)}, identity, 2)
    config = forklift_training_config(0, small=True).model_copy(update={
        "diffusion": dict(hidden_dim=16, n_blocks=1, step_embedding_dim=8,
                          training_steps=20, batch_size=64, learning_rate=2e-3),
        "termination": dict(window=8, hidden_dim=8, layers=1, heads=1, delta=3,
                            training_steps=10, batch_size=64, learning_rate=2e-3)})
    spec = train_residual(domain.action(NEW_OPERATOR), plan, truck,
                          {"?x1": "pallet_a", "?x2": SLOT}, base_layout, config, tmp_path)
    end = lead_in_end(truck.actions[:, [REFERENCE_NAMES.index("dz")]],
                      min_still=config.segmentation.min_size)
    assert spec.lead_in_samples == end
    # the place's offset from the fork tip when the base takes over: the bed just below
    assert spec.handover_observation[0] == pytest.approx(
        1.7 - truck.observations["forks"][end, 1], abs=0.01)
    assert -0.3 < spec.handover_observation[0] < 0.0
    base = _automaton([np.zeros(len(base_layout.active_action_dims))] * 2, [1, 1])
    skill = load_complementary(tmp_path, NEW_OPERATOR, base, base_layout)
    assert skill.layout.operator == NEW_OPERATOR
    action = skill.select_action(np.zeros(new.observation_size))
    assert action.shape == (len(skill.layout.active_action_dims),)
    assert np.isfinite(action).all()


def test_a_pallet_just_set_down_keeps_its_pose_until_the_map_has_it():
    def estimate(x):
        return PoseEstimate(pose=Pose(position=(x, 0.0, 1.7)), frame="world",
                            track_id="pallet_a", label="pallet", timestamp=0.0)

    body = SimpleNamespace(id="pallet_a", carried=True)
    sim = SimpleNamespace(time=0.0, pallets=[body])
    reported = [estimate(19.5)]
    inner = SimpleNamespace(pallets=lambda: list(reported), places=lambda: [])
    platform = SimpleNamespace(simulator=sim, perception=inner)
    memory = ReleasedPalletMemory.install(platform, hold_s=1.0)
    assert platform.perception is memory
    assert [e.pose.position[0] for e in memory.observe()] == [19.5]
    body.carried, reported[:] = False, []  # set down; the map has not confirmed it yet
    sim.time = 0.5
    held = memory.observe()
    assert len(held) == 1 and held[0].pose.position[0] == 19.5 and held[0].timestamp == 0.5
    reported[:] = [estimate(19.6)]  # the map reports it again: the memory lets go
    assert [e.pose.position[0] for e in memory.observe()] == [19.6]
    reported[:] = []
    sim.time = 3.0
    assert memory.observe() == []


def test_the_executor_layout_of_an_anchored_base_puts_a_plain_lead_in_before_its_phases(demos):
    """The base unload is anchored in phases, each with the drop-off as height anchor.
    The executor's layout keeps them (the base lowers onto the bed by its own height
    target) behind a plain lead-in phase in which the residual's ``dz`` is a plain
    change and the other dims hold still."""
    from bop_core.oracle import PhaseAnchor, expand_action

    truck, ground = demos
    _, base, _ = _layouts(truck, ground)
    phases = (PhaseAnchor(action_anchor="?x2", held_entity="?x1", height_anchor="?x2",
                          anchor_line=(-0.03, -0.007), anchor_stop=-0.01),
              PhaseAnchor(action_anchor="?x2", height_anchor="?x2", anchor_hold_pose=True))
    anchored = ObservationLayout.model_validate({
        **base.model_dump(), "action_anchor": "?x2", "anchor_pose_dims": (0, 1, 2),
        "anchor_height_dim": REFERENCE_NAMES.index("dz"), "height_anchor": "?x2",
        "anchor_stop_line": True, "phase_anchors": [p.model_dump() for p in phases]})
    new = ObservationLayout.model_validate({**anchored.model_dump(), "operator": NEW_OPERATOR})
    identity = {"?x1": "?x1", "?x2": "?x2"}
    plan = residual_for(anchored, new, {"?x2": ("z",)}, identity, 2)
    executor = ObservationLayout.model_validate_json(plan.executor_layout.model_dump_json())
    assert executor.phase_anchors[0].is_plain
    assert executor.phase_anchors[1:] == phases
    lead_in = executor.for_phase(0)
    assert lead_in.action_anchor is None and lead_in.anchor_height_dim is None
    assert lead_in.active_action_dims == executor.active_action_dims
    reference = expand_action(lead_in, np.arange(len(lead_in.active_action_dims), dtype=float))
    assert reference.shape == (len(REFERENCE_NAMES),)
    assert executor.for_phase(1).height_anchor == "?x2"
    assert executor.for_phase(1).anchor_line == (-0.03, -0.007)
    assert executor.for_phase(2).anchor_hold_pose
    # a base anchored once for all its phases gets that anchoring in each of them
    single = anchored.model_copy(update={"phase_anchors": ()})
    plan = residual_for(single, new.model_copy(update={"phase_anchors": ()}),
                        {"?x2": ("z",)}, identity, 2)
    assert [p.action_anchor for p in plan.executor_layout.phase_anchors] == [None, "?x2", "?x2"]
    with pytest.raises(OracleError, match="has 2 anchored phases, its automaton 3"):
        residual_for(anchored, new, {"?x2": ("z",)}, identity, 3)
    # half a plain phase (no anchor but a height anchor) is still refused
    with pytest.raises(ValueError, match="anchored exactly when"):
        ObservationLayout.model_validate({**anchored.model_dump(), "phase_anchors": [
            PhaseAnchor(height_anchor="?x2").model_dump()]})


def test_the_executor_runs_the_lead_in_then_the_base_and_the_pallet_ends_on_the_bed(demos):
    """The combination on the simulated truck, through the Executor: the residual
    lead-in (here the demonstration's own lead-in, replayed) raises the forks at
    standstill, then the base automaton (the demonstration after its lead-in, replayed
    phase by phase) drives in, lowers onto the bed and backs out."""
    from bop_forklift_adapt.control.classical import ClassicalParams
    from bop_forklift_adapt.platform import ForkliftExecutionPlatform
    from bop_forklift_adapt.skill_io import entity_labels
    from bop_forklift_adapt.truck_adaptation import base_spans, load_and_approach_slot
    from platforms.forklift_replay import ReplaySkill

    from bop_core.executor import Executor, ExecutorConfig, OperatorSkill
    from bop_core.oracle import reduce_action

    truck, ground = demos
    domain, base_layout, new = _layouts(truck, ground)
    identity = {"?x1": "?x1", "?x2": "?x2"}
    plan = residual_for(base_layout, new, {"?x2": ("z",)}, identity, 2)
    end = lead_in_end(reduce_action(plan.layout, truck.actions))
    lead_in = SkillAutomaton([SkillPhase(policy=ReplaySkill(
        reduce_action(plan.layout, truck.actions[:end])), max_steps=3 * end)])
    spans = base_spans(truck.actions, end, 2)
    base_actions = reduce_action(base_layout, truck.actions)
    base = SkillAutomaton([SkillPhase(policy=ReplaySkill(base_actions[a:b]),
                                      max_steps=3 * (b - a), name=f"replay_{j}")
                           for j, (a, b) in enumerate(spans)])
    spec = ComplementarySpec(operator=NEW_OPERATOR, base_operator="unload_pallet",
                             base_fingerprint=base_layout.fingerprint, uncovered=plan.uncovered,
                             observation_indices=plan.observation_indices,
                             action_dims=plan.action_dims, demonstration=truck.id,
                             lead_in_samples=end)
    skill = ComplementarySkill(base, lead_in, base_layout, plan.layout, plan.executor_layout,
                               spec)
    scene = truck_scene(default_scene(with_truck=False))
    platform = ForkliftExecutionPlatform(scene)
    platform.reset(seed=5, start=platform.start)
    sim = platform.simulator
    load_and_approach_slot(sim, "pallet_a", SLOT,
                           ClassicalParams.model_validate(truck.metadata["operator"]))
    platform.pallet_perception.restart()
    platform.settle()
    sim.contacts.reset()
    phases = []
    select = skill.select_action

    def traced(obs):
        phases.append((skill.phase, float(sim.truth().forks.lift)))
        return select(obs)

    skill.select_action = traced
    only = domain.model_copy(update={"actions": (domain.action(NEW_OPERATOR),)})
    executor = Executor(platform, only, {NEW_OPERATOR: OperatorSkill(skill, skill.layout)},
                        entity_labels(scene), relation_evaluators=platform.relation_evaluators(),
                        config=ExecutorConfig(check_states=False, log_observations=False))
    start = {Atom.parse(t) for t in ("(loaded pallet_a)", f"(forklift_at {SLOT})",
                                     f"(free {SLOT})", f"(truck_slot {SLOT})")}
    outcome = executor.run([f"(on_truck_slot pallet_a {SLOT})"], start, name="truck")
    assert outcome.success, outcome.reason
    assert [p for p, _ in phases[:end]] == [0] * end and phases[end][0] == 1
    assert max(lift for p, lift in phases if p == 0) < 1.9
    assert phases[end][1] > 1.75, "the lead-in left the forks above the bed"
    assert {p for p, _ in phases} == {0, 1, 2}
    unload = sim.unload_outcome("pallet_a", SLOT)
    assert unload.done and unload.displacement_m < 0.10, unload
