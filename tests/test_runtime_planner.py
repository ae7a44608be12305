"""One decision (Algorithm 1) on the toy system: cruise, pulses, blind flight, rejection of bad numbers."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from aquawam_edge.layout import COMMAND_HIGH, COMMAND_LOW, FULL, GRIPPER_CLOSED_M, JOINT_TARGETS, THRUSTERS, H, K, neutral_command
from aquawam_edge.mixer import unmix
from aquawam_edge.planner import Planner, PlannerConfig
from fakes.runtime_fakes import (AheadPredictor, BrokenPredictor, FakeEstimator, FakeOutcome, ToyPredictor, ToyWorld,
                                 object_world, play_library, rest_state)

TARGET_UP = np.array([0.0, 0.0, 0.012])


def _make(world: ToyWorld | None = None, vehicle=None, full=None, estimator="truth", outcome=True, **cfg):
    world = world or ToyWorld()
    est = FakeEstimator(lambda: world.state[FULL.velocity]) if estimator == "truth" else estimator
    p = Planner(vehicle or ToyPredictor(19), full or ToyPredictor(35), play_library(), estimator=est,
                outcome=FakeOutcome() if outcome else None, config=PlannerConfig(**cfg))
    return p, world


def test_cruise_decision_returns_future_commands_and_timings():
    p, w = _make()
    d = p.decide(w.observe((0.2, 0.0, 0.0)))
    assert d.mode == "cruise" and d.future.shape == (H, 19) and d.commands.shape == (K, 13)
    assert d.plan.shape == (H, 13) and np.isfinite(d.future).all()
    t = d.timings
    assert min(t.round1_ms, t.round2_ms, t.scoring_ms) > 0 and t.estimate_ms == 0
    assert t.total_ms >= t.round1_ms + t.round2_ms + t.scoring_ms
    assert p.vehicle.calls == 2 and p.full.calls == 0  # two rounds, one batch each


def test_cruise_reaches_the_goal_velocity_on_the_toy_system():
    p, w = _make()
    goal = np.array([0.2, 0.05, 0.0])
    for _ in range(20):
        w.execute(p.decide(w.observe(goal)).commands)
    np.testing.assert_allclose(w.state[FULL.velocity], goal, atol=0.015)


def test_cruise_brakes_to_rest_with_a_zero_goal():
    s = rest_state()
    s[FULL.velocity] = (0.25, 0.0, 0.0)
    p, w = _make(ToyWorld(s))
    for _ in range(12):
        w.execute(p.decide(w.observe()).commands)
    assert np.linalg.norm(w.state[FULL.velocity]) < 0.02


def test_chosen_future_is_what_the_toy_predicts_for_the_chosen_commands():
    p, w = _make()
    d = p.decide(w.observe((0.2, 0.0, 0.0)))
    np.testing.assert_allclose(d.future, ToyPredictor(19).roll(w.state[:19], d.plan[None])[0], atol=1e-6)


def test_pulses_take_over_within_10_cm_and_cruise_beyond():
    p, w = _make(object_world((0.2, 0.0, 0.05)))
    assert p.decide(w.observe(object_visible=True)).mode == "cruise"
    p, w = _make(object_world((0.05, 0.03, 0.03)))
    d = p.decide(w.observe(object_visible=True))
    assert d.mode == "pulse" and d.future.shape == (H, 35)
    assert not d.commands[K - 1, THRUSTERS].any(), "the last executed step is a coast (level hull)"


@pytest.mark.parametrize("obj", [(0.05, 0.03, 0.03), (-0.04, -0.05, 0.0), (0.0, 0.06, 0.05)])
def test_pulses_end_inside_the_window_at_rest_on_the_toy_system(obj):
    p, w = _make(object_world(obj), outcome=False)
    for _ in range(14):
        w.execute(p.decide(w.observe(object_visible=True)).commands)
    e = w.state[FULL.object_pos] - TARGET_UP
    assert abs(e[0]) < 0.02 and abs(e[1]) < 0.007 and abs(e[2]) < 0.02, e
    assert np.linalg.norm(w.state[FULL.velocity]) < 0.01


def test_the_gripper_closes_on_the_outcome_head_and_stays_closed():
    p, w = _make(object_world((0.04, 0.02, 0.02)))
    closed_at = None
    for i in range(14):
        d = p.decide(w.observe(object_visible=True))
        w.execute(d.commands)
        if d.close_gripper and closed_at is None:
            closed_at = i
            assert d.p_hold >= 0.7
    assert closed_at is not None and p.events["grasp_closures"] == 1
    assert w.history()[-1, 35 + JOINT_TARGETS.start] == pytest.approx(GRIPPER_CLOSED_M)


class _CountingOutcome(FakeOutcome):
    def __init__(self) -> None:
        self.calls = 0

    def p_hold(self, states: np.ndarray) -> np.ndarray:
        self.calls += 1
        return super().p_hold(states)


def test_the_outcome_head_is_asked_only_when_a_step_can_close():
    far = _make(object_world((0.06, 0.04, 0.03)))[0]
    far.outcome = _CountingOutcome()
    w = object_world((0.06, 0.04, 0.03))
    d = far.decide(w.observe(object_visible=True))
    assert d.mode == "pulse" and far.outcome.calls == 0 and np.isnan(d.p_hold) and not d.close_gripper
    near, w = _make(object_world((0.0, 0.0, 0.012)))
    near.outcome = _CountingOutcome()
    d = near.decide(w.observe(object_visible=True))
    assert near.outcome.calls == 1 and d.p_hold == pytest.approx(0.9) and d.close_gripper


def test_a_tilted_hull_does_not_close_the_gripper():
    """PlannerConfig.close_tilt_rad: jaws pressed onto an object tilt the hull, and a closure at a tilt
    may not hold, so the gripper closes only with max(|roll|, |pitch|) below it (the outcome head is
    not asked beyond); level, the same decision closes."""
    for pitch, closes in ((0.0, True), (0.14, True), (0.16, False), (-0.3, False)):
        p, w = _make(object_world((0.0, 0.0, 0.012)))
        p.outcome = _CountingOutcome()
        obs = replace(w.observe(object_visible=True), attitude_rad=np.array([0.0, pitch, 0.0]))
        d = p.decide(obs)
        assert d.mode == "pulse" and d.close_gripper == closes and p.outcome.calls == int(closes), pitch
    p, w = _make(object_world((0.0, 0.0, 0.012)), close_tilt_rad=np.inf)
    d = p.decide(replace(w.observe(object_visible=True), attitude_rad=np.array([0.3, 0.0, 0.0])))
    assert d.close_gripper  # the gate off: the outcome head decides alone, as before session 39
    with pytest.raises(ValueError, match="planner settings"):
        PlannerConfig(close_tilt_rad=0.0)


def test_blind_on_a_new_goal_the_trusted_decision_becomes_the_reference():
    """A known goal change makes trust immediate; the decisions after it are bounded by that
    decision's plan (made for the new goal), not by the last DVL plan (made for the old one)."""
    p, w = _make()
    for _ in range(6):
        w.execute(p.decide(w.observe((0.12, 0.0, 0.0))).commands)
    old = p._dvl_plan.copy()

    def blind(goal, changed):
        obs = w.observe(goal, dvl_valid=False, goal_changed=changed)
        obs.state[FULL.velocity] = np.nan
        obs.state[FULL.altitude] = np.nan
        return p.decide(obs)

    d = blind((0.0, 0.12, 0.0), True)  # the goal turns: sway instead of surge
    assert d.blind and d.alpha == 1.0
    np.testing.assert_array_equal(p._dvl_plan, d.plan)
    assert not np.array_equal(p._dvl_plan, old) and p._dvl_age == 0
    w.execute(d.commands)
    ref = d.plan[np.minimum(K + np.arange(K), H - 1)]
    d2 = blind((0.0, 0.12, 0.0), False)
    assert d2.adjusted == "trust" and d2.alpha < 1.0
    beta = p.config.alpha_floor + (1.0 - p.config.alpha_floor) * d2.alpha
    assert np.abs(d2.commands[:, THRUSTERS] - ref[:, THRUSTERS]).max() <= beta * 2.0 + 1e-6


def test_a_withdrawn_plan_gives_the_trust_bound_its_reference_back():
    """A DVL decision whose plan the bridge dropped as late was never flown: withdraw() puts the
    reference it replaced back (with the age the next decision goes on from), so blind decisions
    are bounded by the plan last flown with the DVL. A blind decision sets no reference, so
    withdrawing one changes nothing."""
    p, w = _make()
    for _ in range(4):
        w.execute(p.decide(w.observe((0.12, 0.0, 0.0))).commands)
    flown, age = p._dvl_plan.copy(), p._dvl_age
    d = p.decide(w.observe((0.0, 0.12, 0.0)))  # a new goal, its plan dropped by the bridge
    assert not np.array_equal(d.plan, flown) and p._dvl_age == 0
    p.withdraw()
    np.testing.assert_array_equal(p._dvl_plan, flown)
    assert p._dvl_age == age + K and age == 0
    p.withdraw()  # a second notice for the same decision changes nothing
    np.testing.assert_array_equal(p._dvl_plan, flown)
    obs = w.observe((0.0, 0.12, 0.0), dvl_valid=False)
    obs.state[FULL.velocity] = np.nan
    obs.state[FULL.altitude] = np.nan
    d = p.decide(obs)
    assert d.blind and d.adjusted == "trust" and p._dvl_age == 2 * K
    ref = flown[np.minimum(2 * K + np.arange(H), H - 1)]
    beta = p.config.alpha_floor + (1.0 - p.config.alpha_floor) * d.alpha
    assert np.abs(d.plan[:, THRUSTERS] - ref[:, THRUSTERS]).max() <= beta * 2.0 + 1e-6
    before = p._dvl_plan.copy()
    p.withdraw()  # the blind decision replaced nothing
    np.testing.assert_array_equal(p._dvl_plan, before)


@pytest.mark.parametrize("p_hold", [np.nan, np.inf, 1.5, -0.1, "short"])
def test_a_bad_outcome_head_output_rejects_the_plan(p_hold):
    """Like the predictor's: a non-finite or out-of-range p(hold), or not K of them, rejects the decision."""
    class Bad:
        def p_hold(self, states):
            return np.full(len(states) - 1, 0.9, np.float32) if p_hold == "short" else np.full(len(states), p_hold)

    near, w = _make(object_world((0.0, 0.0, 0.012)))
    near.outcome = Bad()
    d = near.decide(w.observe(object_visible=True))
    _assert_neutral(d)
    assert d.reason == "the outcome head returned non-finite or out-of-range p(hold)"
    assert near.events["rejected_output"] == 1 and near.events["grasp_closures"] == 0


def test_after_a_grasp_the_planner_cruises_and_forgets_the_object_on_request():
    p, w = _make(object_world((0.03, 0.0, 0.02)))
    assert p.decide(w.observe(object_visible=True)).mode == "pulse"
    closed = w.history()[-1].copy()
    closed[35 + JOINT_TARGETS.start] = GRIPPER_CLOSED_M
    w.rows.append(closed)
    d = p.decide(w.observe((0.1, 0.0, 0.0), object_visible=True))
    assert d.mode == "cruise" and (d.plan[:, JOINT_TARGETS.start] == GRIPPER_CLOSED_M).all()
    p.forget_object()
    w.rows.append(w.history()[0])
    assert p.decide(w.observe()).mode == "cruise"


def _assert_neutral(d) -> None:
    assert d.mode == "rejected"
    np.testing.assert_array_equal(d.commands, np.tile(neutral_command(), (K, 1)))


@pytest.mark.parametrize("where, value", [("state", np.nan), ("state", np.inf), ("state", 1e6), ("history", np.nan),
                                          ("command", 3.0), ("attitude", np.nan), ("goal", np.inf)])
def test_bad_input_rejects_the_plan_and_emits_neutral(where, value):
    p, w = _make()
    obs = w.observe((0.2, 0.0, 0.0))
    if where == "state":
        obs.state[6] = value
    elif where == "history":
        obs.history[3, 4] = value
    elif where == "command":
        obs.history[-1, 35] = value
    elif where == "attitude":
        obs.attitude_rad[0] = value
    else:
        obs.goal_velocity_body_m_s[0] = value
    _assert_neutral(p.decide(obs))
    assert p.events["rejected_input"] == 1


@pytest.mark.parametrize("waypoint", [(1.0, 2.0), (1.0, 2.0, 3.0, 4.0), (1.0,), (np.nan, 0.0, 0.0)])
def test_a_malformed_waypoint_rejects_the_plan(waypoint):
    p, w = _make()
    obs = replace(w.observe((0.2, 0.0, 0.0)), waypoint_ned_m=np.array(waypoint))
    _assert_neutral(p.decide(obs))
    assert p.events["rejected_input"] == 1


@pytest.mark.parametrize("value", [np.nan, np.inf, 50.0])
def test_bad_network_output_rejects_the_plan(value):
    p, w = _make(vehicle=BrokenPredictor(19, value))
    _assert_neutral(p.decide(w.observe((0.2, 0.0, 0.0))))
    assert p.events["rejected_output"] == 1


def test_dvl_loss_goes_through_the_estimator_and_bounds_the_departure():
    p, w = _make()
    for _ in range(6):
        w.execute(p.decide(w.observe((0.12, 0.0, 0.0))).commands)
    last_dvl = p._dvl_plan[K:2 * K].copy()  # what the last DVL plan had planned for now
    ahead = p._dvl_plan[np.minimum(K + np.arange(H), H - 1)].copy()  # and for the whole horizon on
    obs = w.observe((0.0, 0.0, 0.0), dvl_valid=False)
    obs.state[FULL.velocity] = np.nan  # bottom lock lost
    obs.state[FULL.altitude] = np.nan
    d = p.decide(obs)
    assert d.blind and d.mode == "cruise" and p.estimator.calls == 1 and d.timings.estimate_ms > 0
    assert d.alpha == 0.0 and d.adjusted == "trust"  # the estimate equals v_0: no evidence of change yet
    beta = p.config.alpha_floor
    free = p._plan  # the plan after blending: departure from the DVL decision scaled by β
    np.testing.assert_allclose(d.commands[:, THRUSTERS], free[:K, THRUSTERS])
    dev = np.abs(d.commands[:, THRUSTERS] - last_dvl[:, THRUSTERS]).max()
    assert dev <= beta * 2.0 + 1e-6
    # the steps after K too: a late next decision's continuation (the bridge's Plan.then) sends them
    assert np.abs(d.plan[:, THRUSTERS] - ahead[:, THRUSTERS]).max() <= beta * 2.0 + 1e-6
    d = p.decide(w.observe((0.0, 0.0, 0.0), dvl_valid=False, goal_changed=True))
    assert d.alpha == 1.0


def test_blind_cruise_brakes_into_the_accurate_speed_range():
    p, w = _make()
    for _ in range(12):
        w.execute(p.decide(w.observe((0.25, 0.0, 0.0))).commands)
    assert np.linalg.norm(w.state[FULL.velocity]) > 0.22
    for _ in range(25):
        obs = w.observe((0.25, 0.0, 0.0), dvl_valid=False)
        obs.state[FULL.velocity] = np.nan
        w.execute(p.decide(obs).commands)
    speed = np.linalg.norm(w.state[FULL.velocity])
    assert speed <= p.config.blind_speed_max_m_s + 0.01 and speed > 0.08


def test_blind_cruise_keeps_pace_with_a_moving_goal():
    """Braking into the accurate range is for a fixed goal (§3.5); a vessel to follow keeps moving."""
    speeds = {}
    for moving in (False, True):
        p, w = _make()
        for _ in range(12):
            w.execute(p.decide(w.observe((0.25, 0.0, 0.0))).commands)
        for _ in range(25):
            obs = w.observe((0.25, 0.0, 0.0), dvl_valid=False, goal_moving=moving)
            obs.state[FULL.velocity] = np.nan
            w.execute(p.decide(obs).commands)
        speeds[moving] = float(np.linalg.norm(w.state[FULL.velocity]))
    assert speeds[False] <= 0.16 and speeds[True] > 0.22


def test_blind_history_rows_without_dvl_channels_are_filled_before_the_networks():
    p, w = _make()
    obs = w.observe((0.1, 0.0, 0.0), dvl_valid=False)
    obs.history[-6:, FULL.velocity] = np.nan  # the rows recorded since bottom lock was lost
    obs.history[-6:, FULL.altitude] = np.nan
    obs.state[FULL.velocity] = np.nan
    obs.state[FULL.altitude] = np.nan
    d = p.decide(obs)  # the fake estimator asserts a finite history
    assert d.mode == "cruise" and p.estimator.calls == 1
    assert np.isfinite(p._history).all() and p._state[FULL.altitude] == pytest.approx(3.0)


def test_blind_without_an_estimator_is_rejected():
    p, w = _make(estimator=None)
    _assert_neutral(p.decide(w.observe(dvl_valid=False)))
    assert p.events["rejected_estimate"] == 1


def test_attitude_guard_issues_only_levelling_thrust():
    p, w = _make()
    obs = w.observe((0.2, 0.0, 0.0))
    obs.attitude_rad[:] = (0.5, 0.0, 0.0)
    d = p.decide(obs)
    body = unmix(d.commands[:, THRUSTERS])
    np.testing.assert_allclose(body[:, [0, 1, 2, 5]], 0.0, atol=1e-6)
    assert (body[:, 3] < 0).all() and p.events["attitude_guard"] == 1 and d.adjusted == "attitude"


def test_blind_grasp_approach_reanchors_the_unseen_object():
    p, w = _make(object_world((0.06, 0.03, 0.03)), outcome=False)
    w.execute(p.decide(w.observe(object_visible=True)).commands)
    for _ in range(14):
        obs = w.observe(object_visible=False, dvl_valid=False)
        obs.state[FULL.object_pos.start:FULL.object_rot.stop] = np.nan
        obs.state[FULL.velocity] = np.nan
        d = p.decide(obs)
        assert d.mode == "pulse"
        w.execute(d.commands)
    e = w.state[FULL.object_pos] - TARGET_UP
    assert np.abs(e).max() < 0.012, e


def test_emitted_commands_are_within_bounds():
    p, w = _make()
    for g in ((0.5, 0.5, 0.5), (-0.5, 0, 0)):
        d = p.decide(w.observe(g))
        assert (d.commands >= COMMAND_LOW).all() and (d.commands <= COMMAND_HIGH).all()


def test_decisions_are_deterministic_with_seed():
    runs = []
    for _ in range(2):
        p, w = _make()
        cmds = []
        for _ in range(4):
            d = p.decide(w.observe((0.15, -0.05, 0.02)))
            w.execute(d.commands)
            cmds.append(d.commands)
        runs.append(np.stack(cmds))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_prepare_after_each_decision_changes_no_decision():
    """Planner.prepare (the bridge's decision worker calls it after handing a plan over) only moves
    the next decision's random draws out of its latency."""
    runs = []
    for prepare in (False, True):
        p, w = _make()
        cmds = []
        for _ in range(4):
            d = p.decide(w.observe((0.15, -0.05, 0.02)))
            if prepare:
                p.prepare()
            w.execute(d.commands)
            cmds.append(d.commands)
        runs.append(np.stack(cmds))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_prepare_gives_the_predictor_that_imagined_the_rows_the_next_history_shares():
    """After a decision, the predictor it imagined with gets the last 16 − K rows of the history as
    that predictor read it (the next decision, K steps on, begins with them); after a decision
    rejected for its input nothing is prepared."""
    from aquawam_edge.layout import HISTORY, VEHICLE

    S_FULL, S_VEH = FULL.dim, VEHICLE.dim

    veh, full = AheadPredictor(19), AheadPredictor(35)
    p, w = _make(vehicle=veh, full=full)
    obs = w.observe((0.2, 0.0, 0.0))
    assert p.decide(obs).mode == "cruise"
    p.prepare()
    assert len(veh.prepared) == 1 and not full.prepared
    want = np.concatenate([obs.history[K:, :S_VEH], obs.history[K:, S_FULL:]], axis=1)
    assert veh.prepared[0].shape == (HISTORY - K, S_VEH + 13)
    np.testing.assert_array_equal(veh.prepared[0], want)
    p, w = _make(object_world((0.05, 0.03, 0.03)), vehicle=veh, full=full)
    obs = w.observe(object_visible=True)
    assert p.decide(obs).mode == "pulse"
    p.prepare()
    assert len(full.prepared) == 1
    np.testing.assert_array_equal(full.prepared[0], obs.history[K:])
    bad = w.observe(object_visible=True)
    bad.state[6] = np.nan
    assert p.decide(bad).mode == "rejected"
    p.prepare()
    assert len(full.prepared) == 1 and len(veh.prepared) == 1


def test_a_prepare_stopped_by_a_request_changes_no_decision_and_prepares_no_rows():
    """prepare(stop): asked before each piece; the worker says yes when a request has come. Stopped
    before the draws or before the rows, the decisions are the same (each does what was left) and the
    predictor gets no rows; a prepare allowed to finish says so. (The toy ignores prepared rows; that
    a token from them equals the whole one is tests/test_runtime_graph_split.py's.)"""
    runs = []
    for pieces in (None, 0, 1):
        veh = AheadPredictor(19)
        p, w = _make(vehicle=veh)
        cmds = []
        for _ in range(4):
            d = p.decide(w.observe((0.15, -0.05, 0.02)))
            asked = iter(range(10))
            assert p.prepare(None if pieces is None else lambda: next(asked) >= pieces) == (pieces is None)
            w.execute(d.commands)
            cmds.append(d.commands)
        assert len(veh.prepared) == (4 if pieces is None else 0)
        runs.append(np.stack(cmds))
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_array_equal(runs[0], runs[2])


def test_a_confident_outcome_head_cannot_close_outside_the_shared_window():
    class AlwaysHold:
        def p_hold(self, states):
            return np.full(len(states), 0.99, np.float32)

    w = object_world((0.0, 0.05, 0.08))  # 5 cm lateral, 8 cm below: far outside the window
    p = Planner(ToyPredictor(19), ToyPredictor(35), play_library(), estimator=None, outcome=AlwaysHold(),
                config=PlannerConfig(reach_radius_m=0.2))
    d = p.decide(w.observe(object_visible=True))
    assert d.mode == "pulse" and not d.close_gripper and p.events["grasp_closures"] == 0


def test_an_unseen_object_is_reanchored_about_the_hull_not_the_gripper():
    """The hull turns in place (yaw 0 → 0.1 rad) with the object out of sight: the object stays where it
    was in the world, so in the gripper frame it moves as the gripper swings about the body origin."""
    from aquawam_edge.deadreckon import rotation_world_from_body

    p, w = _make(object_world((0.06, 0.0, 0.03)), outcome=False)
    p.decide(w.observe(object_visible=True))
    obs = replace(w.observe(object_visible=False, dt_s=0.0), attitude_rad=np.array([0.0, 0.0, 0.1]))
    obs.state[FULL.object_pos.start:FULL.object_rot.stop] = np.nan
    p.decide(obs)
    lever, r_bg = p._lever, p._r_bg
    world = r_bg @ np.array([0.06, 0.0, 0.03]) + lever  # dead-reckoned origin at the body, yaw 0
    expected = r_bg.T @ (rotation_world_from_body(0.0, 0.0, 0.1).T @ world - lever)
    np.testing.assert_allclose(p._state[FULL.object_pos], expected, atol=1e-6)


def test_the_trust_statistic_starts_from_the_last_velocity_the_dvl_measured():
    p, w = _make()
    p.decide(w.observe((0.0, 0.0, 0.0)))  # the DVL decision: v = 0
    obs = w.observe((0.0, 0.0, 0.0), dvl_valid=False)
    obs.history[-3:, FULL.velocity] = np.nan  # lock lost three steps ago
    obs.history[-4, FULL.velocity] = (0.12, 0.0, 0.0)  # what the DVL read last
    obs.state[FULL.velocity] = np.nan
    p.decide(obs)
    np.testing.assert_allclose(p.trust.v0, (0.12, 0.0, 0.0), atol=1e-6)


def test_an_early_decision_advances_the_last_dvl_plan_by_the_steps_that_passed():
    p, w = _make()
    p.decide(w.observe((0.2, 0.0, 0.0)))
    assert p._dvl_age == 0
    obs = w.observe((0.2, 0.0, 0.0), dvl_valid=False, dt_s=2 * 0.1)  # a goal change two steps on
    obs.state[FULL.velocity] = np.nan
    p.decide(obs)
    assert p._dvl_age == 2
    obs = w.observe((0.2, 0.0, 0.0), dvl_valid=False)  # then a whole period
    obs.state[FULL.velocity] = np.nan
    p.decide(obs)
    assert p._dvl_age == 2 + K


def test_the_feed_gives_each_decision_the_time_since_the_last_one():
    from types import SimpleNamespace

    from aquawam_edge.feed import ProgramFeed

    p, w = _make()
    feed = ProgramFeed(p, has_object=False)

    def step(index):
        return SimpleNamespace(index=index, lift=False, release=False, kind="goto", advanced=False,
                               goal_velocity_body_m_s=(0.1, 0.0, 0.0), goal_yaw_rad=None, yaw_error_rad=0.0)

    dts = []
    for t in range(12):  # the sub-goal advances at step 7: a decision two steps into a plan
        feed.observe(w.state.copy())
        if feed.plan is None or feed.k >= K or feed.goal_changed(step(int(t >= 7))):
            obs = feed.observation(step(int(t >= 7)), np.zeros(3), True)
            dts.append(round(obs.dt_s, 6))
            feed.plan, feed.k = feed.decide(step(int(t >= 7)), obs).commands, 0
        feed.k += 1
    assert dts == [0.5, 0.5, 0.2]


def test_a_rejected_decisions_interval_is_still_dead_reckoned():
    """One bad IMU sample rejects a decision; the half second it covered is integrated by the next
    decision, so the dead-reckoned pose (and the anchored object and waypoint) loses no distance."""
    s = rest_state()
    s[FULL.velocity] = (0.2, 0.0, 0.0)
    positions = []
    for glitch in (False, True):
        p, w = _make(ToyWorld(s))
        for i in range(6):
            obs = w.observe(dt_s=0.5)
            if glitch and i == 3:
                obs.state[FULL.accel.start] = np.nan
            assert p.decide(obs).mode == ("rejected" if glitch and i == 3 else "cruise")
        positions.append(p.dr.position_ned_m.copy())
    np.testing.assert_allclose(positions[0][:2], (0.6, 0.0), atol=1e-9)
    np.testing.assert_allclose(positions[1], positions[0], atol=1e-9)


@pytest.mark.parametrize("dt_s", [1e308, -1e308, 1e20, -0.5])
def test_an_absurd_but_finite_interval_is_bounded_not_an_exception(dt_s):
    p, w = _make()
    d = p.decide(w.observe((0.2, 0.0, 0.0), dt_s=dt_s))
    assert np.isfinite(d.commands).all() and np.isfinite(p.dr.position_ned_m).all()
    assert 0 <= p._dvl_age <= H


def test_each_mode_levels_the_hull_with_its_own_gains():
    """A tilted hull within reach levels with PulseConfig's gains (the coast step is the levelling
    command alone: 4× the default gains, 4× its roll and pitch), and neither set's gains reach the
    other mode."""
    from aquawam_edge.candidates import CruiseConfig, PulseConfig

    def roll_pitch(obj, **cfg):
        p, w = _make(object_world(obj), **cfg)
        d = p.decide(replace(w.observe(object_visible=True), attitude_rad=np.array([0.1, -0.08, 0.0])))
        return d.mode, unmix(d.commands[K - 1, THRUSTERS])[3:5]

    stiff = dict(level_gain=2.0, level_rate_gain=0.8)
    near, far = (0.04, 0.01, 0.03), (0.3, 0.0, 0.05)
    assert [roll_pitch(near)[0], roll_pitch(far)[0]] == ["pulse", "cruise"]
    base = roll_pitch(near)[1]
    np.testing.assert_allclose(roll_pitch(near, pulse=PulseConfig(**stiff))[1], 4 * base, rtol=1e-3)
    np.testing.assert_allclose(roll_pitch(near, cruise=CruiseConfig(**stiff))[1], base, atol=1e-6)
    base = roll_pitch(far)[1]
    np.testing.assert_allclose(roll_pitch(far, pulse=PulseConfig(**stiff))[1], base, atol=1e-6)
