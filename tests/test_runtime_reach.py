"""Within reach: the object tracked by kinematics along imagined motion, the station-keeping trim,
closing at rest, and cruising on the full state while an object is held."""

from __future__ import annotations

import numpy as np
import pytest

from aquawam_edge.kinematics import rotate, track_static_object
from aquawam_edge.layout import DT_S, FULL, GRIPPER_CLOSED_M, JOINT_TARGETS, H
from aquawam_edge.planner import Planner, PlannerConfig
from aquawam_edge.candidates import PulseConfig
from fakes.runtime_fakes import AheadPredictor, FakeEstimator, FakeOutcome, ToyPredictor, ToyWorld, play_library, rest_state

LEVER = np.array([0.364, 0.0, 0.362])


def rotvec_to_matrix(rv: np.ndarray) -> np.ndarray:
    """The reference: rotation vectors (..., 3) → matrices (..., 3, 3) by Rodrigues' formula with the
    matrix, R = c I + (1 − c) k kᵀ + s [k]×."""
    rv = np.asarray(rv, np.float64)
    theta = np.linalg.norm(rv, axis=-1)
    k = rv / np.where(theta < 1e-12, 1.0, theta)[..., None]
    c, s = np.cos(theta)[..., None, None], np.sin(theta)[..., None, None]
    cross = np.zeros(rv.shape + (3,))
    cross[..., 0, 1], cross[..., 0, 2], cross[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    cross = cross - np.swapaxes(cross, -1, -2)
    return c * np.eye(3) + (1.0 - c) * k[..., :, None] * k[..., None, :] + s * cross


def _yaw(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_a_resting_object_follows_the_hulls_motion_exactly():
    """Constant body velocity and yaw rate: the exact rigid-body answer vs the integration."""
    v, r = np.array([0.03, -0.02, 0.01]), 0.08  # m/s body, rad/s yaw
    p0 = np.array([0.02, -0.01, 0.015])  # object in the gripper frame (= body axes here)
    obj_world = LEVER + p0  # the body starts at the origin with zero yaw
    vel = np.tile(v, (1, H, 1))
    rate = np.tile([0.0, 0.0, r], (1, H, 1))
    pos, rot = np.zeros((1, H, 3)), np.zeros((1, H, 3))
    track_static_object(p0, np.zeros(3), v, np.array([0.0, 0.0, r]), vel, rate, LEVER, np.eye(3), pos, rot)
    for k in (4, 9, 19):
        t = (k + 1) * DT_S
        yaw = r * t
        # body position: ∫ R(yaw) v dt in closed form for a constant body velocity and yaw rate
        vx, vy = v[0], v[1]
        px = (vx * np.sin(yaw) + vy * (np.cos(yaw) - 1.0)) / r
        py = (vx * (1.0 - np.cos(yaw)) + vy * np.sin(yaw)) / r
        body = np.array([px, py, v[2] * t])
        expect = _yaw(yaw).T @ (obj_world - body) - LEVER
        np.testing.assert_allclose(pos[0, k], expect, atol=2e-4)
        np.testing.assert_allclose(rot[0, k], [0.0, 0.0, -yaw], atol=1e-9)


def test_the_position_and_the_rotation_of_the_object_can_be_tracked_alone():
    """The planner tracks every candidate's object position and only the chosen one's rotation."""
    rng = np.random.default_rng(4)
    args = (rng.normal(0, 0.05, 3), rng.normal(0, 0.3, 3), rng.normal(0, 0.05, 3), rng.normal(0, 0.3, 3),
            rng.normal(0, 0.05, (7, H, 3)), rng.normal(0, 0.3, (7, H, 3)), LEVER, rotvec_to_matrix(rng.normal(0, 1, 3)))
    pos, rot = np.zeros((7, H, 3)), np.zeros((7, H, 3))
    track_static_object(*args, pos, rot)
    pos_alone, rot_alone = np.full((7, H, 3), np.nan), np.full((7, H, 3), np.nan)
    track_static_object(*args, pos_alone)
    track_static_object(*args, None, rot_alone)
    np.testing.assert_array_equal(pos_alone, pos)
    np.testing.assert_array_equal(rot_alone, rot)
    assert np.abs(rot).max() > 0.1 and np.abs(pos).max() > 0.05


def test_the_float32_track_of_the_planners_batch_matches_float64():
    """The planner tracks in the predictions' float32: on a pulse decision's batch (101 candidates,
    turning at up to a few rad/s) the positions agree with the float64 track to 0.2 µm."""
    rng = np.random.default_rng(3)
    vel, rate = rng.normal(0.0, 0.05, (101, H, 3)), rng.normal(0.0, 1.0, (101, H, 3))
    now = (rng.normal(0.0, 0.05, 3), np.zeros(3), rng.normal(0.0, 0.05, 3), rng.normal(0.0, 0.5, 3))
    r_bg = rotvec_to_matrix(rng.normal(0.0, 1.0, 3))
    pos64, pos32 = np.zeros((101, H, 3)), np.zeros((101, H, 3), np.float32)
    track_static_object(*now, vel, rate, LEVER, r_bg, pos64)
    track_static_object(*now, vel.astype(np.float32), rate.astype(np.float32), LEVER, r_bg, pos32)
    assert np.abs(pos64).max() > 0.05
    np.testing.assert_allclose(pos32, pos64, rtol=0, atol=2e-7)


def test_the_objects_rotation_is_the_hulls_turn_composed_with_the_present_one():
    """R_bgᵀ R_kᵀ R_bg R_rel(t), against the matrices, for every kind of turn: none, small, fast,
    and an object already turned by nearly and exactly a half turn (angles stay in [0, π])."""
    rng = np.random.default_rng(0)
    worst = 0.0
    for trial in range(120):
        rates = rng.normal(0.0, (0.01, 0.3, 2.0)[trial % 3], (3, H, 3))
        if trial % 7 == 0:
            rates[:] = 0.0
        r_bg = rotvec_to_matrix(rng.normal(0.0, 1.0, 3))
        r0 = rng.normal(0.0, 1.0, 3)
        if trial % 5 == 0:
            r0 *= (np.pi - 1e-5, np.pi)[trial % 2] / np.linalg.norm(r0)
        if trial % 11 == 0:
            r0[:] = 0.0
        w0 = rng.normal(0.0, 0.3, 3)
        rot = np.zeros((3, H, 3))
        track_static_object(np.zeros(3), r0, np.zeros(3), w0, rates, rates, LEVER, r_bg, None, rot)
        w_m = 0.5 * (rates + np.concatenate([np.broadcast_to(w0, (3, 1, 3)), rates[:, :-1]], axis=1))
        theta = np.cumsum(w_m * DT_S, axis=1)
        truth = r_bg.T @ np.swapaxes(rotvec_to_matrix(theta), -1, -2) @ r_bg @ rotvec_to_matrix(r0)
        worst = max(worst, float(np.abs(rotvec_to_matrix(rot) - truth).max()))
        assert np.linalg.norm(rot, axis=-1).max() <= np.pi + 1e-12
    assert worst < 1e-12


def test_rotate_applies_the_rotation_and_its_inverse_without_the_matrix():
    rng = np.random.default_rng(1)
    rv = rng.normal(0.0, 0.8, (50, 4, 3))
    rv[0, 0] = 0.0  # no turn
    u = rng.normal(size=(50, 4, 3))
    r = rotvec_to_matrix(rv)
    np.testing.assert_allclose(rotate(rv, u), (r @ u[..., None])[..., 0], atol=1e-12)
    np.testing.assert_allclose(rotate(rv, u, inverse=True), (np.swapaxes(r, -1, -2) @ u[..., None])[..., 0],
                               atol=1e-12)
    np.testing.assert_array_equal(rotate(rv, u)[0, 0], u[0, 0])
    np.testing.assert_allclose(rotate(rv, rotate(rv, u), inverse=True), u, atol=1e-12)


def test_the_planners_lever_arm_is_the_simulated_gripper_point():
    pytest.importorskip("mujoco")
    from aquawam_edge.layout import neutral_command
    from sim.env import AquaEnv
    from sim.scenes import env_config_for, episode_for
    from sim.tasks.worlds import trial_spec

    spec = trial_spec("pick red shallow", 0)
    env = AquaEnv(env_config_for(spec))
    env.reset(seed=0, options={"episode": episode_for(spec)})
    env.step(neutral_command())
    veh = env.vehicle
    tcp, r_tcp = veh.tcp_pose()
    in_body = veh.rotation().T @ (tcp - veh.position_ned_m())
    np.testing.assert_allclose(PlannerConfig().gripper_in_body_m, in_body, atol=3e-3)
    np.testing.assert_allclose(veh.rotation().T @ r_tcp, PlannerConfig().pulse_score.r_bg, atol=1e-3)


def _planner(world: ToyWorld, current=None, **cfg) -> Planner:
    veh, full = ToyPredictor(19), ToyPredictor(35)
    if current is not None:  # the predictor knows the current, as the disturbance token would
        veh.current = full.current = world.plant.current = np.asarray(current, float)
    return Planner(veh, full, play_library(), FakeEstimator(lambda: world.state[FULL.velocity]), FakeOutcome(),
                   PlannerConfig(**cfg))


def _at_target(current_x: float, trims: bool) -> tuple[np.ndarray, Planner]:
    s = rest_state()
    s[FULL.object_pos] = (0.0, 0.0, 0.012)  # the gripper on its target point, at rest
    w = ToyWorld(s)
    p = _planner(w, (current_x, 0.0, 0.0), grasp_p=1.0, pulse=PulseConfig() if trims else PulseConfig(trim_steps=()))
    for _ in range(16):
        w.execute(p.decide(w.observe(object_visible=True)).commands)
    return w.state[FULL.object_pos] - np.array([0.0, 0.0, 0.012]), p


def test_the_trim_holds_station_in_a_current_that_pulses_alone_cannot():
    # 15 cm/s on the toy needs 0.29 of thrust past the dead band; a ≤ 0.4, ≤ 0.4-s pulse per 0.5 s
    # gives at most 0.8 × (0.4 − 0.12) = 0.22.
    e_plain, _ = _at_target(0.15, trims=False)
    e_trim, p = _at_target(0.15, trims=True)
    assert abs(e_plain[0]) > 0.03, e_plain
    assert abs(e_trim[0]) < 0.02 and abs(e_trim[1]) < 0.007, e_trim
    assert p.trim_body[0] < -0.2, "the trim pushes against the current"


def test_with_no_current_the_trim_stays_small():
    e, p = _at_target(0.0, trims=True)
    assert np.abs(e).max() < 0.01 and np.abs(p.trim_body).max() <= 0.15


def test_the_gripper_does_not_close_while_the_hull_is_predicted_moving():
    s = rest_state()
    s[FULL.object_pos] = (0.0, 0.0, 0.012)
    s[FULL.velocity] = (0.0, 0.015, 0.0)  # inside the window, but sliding sideways at 1.5 cm/s
    w = ToyWorld(s)
    p = _planner(w, close_rest_m_s=0.005)
    d = p.decide(w.observe(object_visible=True))
    assert d.mode == "pulse" and not d.close_gripper
    p = _planner(ToyWorld(rest_state()), close_rest_m_s=0.01)
    w = ToyWorld(np.where(np.arange(FULL.dim) < 0, 0, rest_state()))
    w.state[FULL.object_pos] = (0.0, 0.0, 0.012)
    closed = False
    for _ in range(6):
        d = p.decide(w.observe(object_visible=True))
        w.execute(d.commands)
        closed |= d.close_gripper
    assert closed, "at rest on the target it does close"


def test_holding_an_object_cruises_on_the_full_state_predictor():
    s = rest_state()
    s[FULL.object_pos] = (0.0, 0.0, 0.012)
    w = ToyWorld(s)
    p = _planner(w)
    row = w.history()[-1].copy()
    row[35 + JOINT_TARGETS.start] = GRIPPER_CLOSED_M
    w.rows.append(row)
    veh0, full0 = p.vehicle.calls, p.full.calls
    d = p.decide(w.observe((0.0, 0.0, -0.15), object_visible=True))
    assert d.mode == "cruise" and d.future.shape == (H, 35)
    assert (p.vehicle.calls, p.full.calls) == (veh0, full0 + 2)
    assert (d.plan[:, JOINT_TARGETS.start] == GRIPPER_CLOSED_M).all()


def test_a_heading_goal_turns_the_cruise_and_zero_is_the_papers_spin_term():
    from aquawam_edge.scores import J, ScoreConfig

    rng = np.random.default_rng(1)
    x = rng.normal(0, 0.05, (6, H, 19)).astype(np.float32)
    a = rng.uniform(-0.3, 0.3, (6, H, 13)).astype(np.float32)
    vg = np.array([0.1, 0.0, 0.0])
    np.testing.assert_array_equal(J(x, a, vg), J(x, a, vg, goal_yaw_rate_rad_s=0.0))
    turning, still = x.copy(), x.copy()
    turning[:, :, 5], still[:, :, 5] = 0.2, 0.0
    assert (J(turning, a, vg, goal_yaw_rate_rad_s=0.2) < J(still, a, vg, goal_yaw_rate_rad_s=0.2)).all()
    assert (J(turning, a, vg) > J(still, a, vg)).all()
    assert ScoreConfig().goal_yaw_rate(3.0) == pytest.approx(0.3) and ScoreConfig().goal_yaw_rate(-0.2) == pytest.approx(-0.1)


def test_within_reach_the_pulses_hold_the_heading_and_closing_waits_for_alignment():
    s = rest_state()
    s[FULL.object_pos] = (0.0, 0.0, 0.012)  # on the target, at rest, but turned 0.5 rad off the jaws' heading
    w = ToyWorld(s)
    p = _planner(w)
    d = p.decide(w.observe(object_visible=True, goal_yaw_error_rad=0.5))
    assert d.mode == "pulse" and not d.close_gripper
    from aquawam_edge.mixer import unmix
    assert (unmix(d.plan[:, :8])[:, 5] > 0.1).all(), "every step turns toward the heading"
    d = p.decide(w.observe(object_visible=True, goal_yaw_error_rad=0.05))
    assert d.close_gripper


def test_a_non_finite_heading_error_is_rejected():
    w = ToyWorld()
    d = _planner(w).decide(w.observe((0.1, 0.0, 0.0), goal_yaw_error_rad=float("nan")))
    assert d.mode == "rejected" and "heading" in d.reason


class _Pinned(ToyPredictor):
    """The hull pinned (jaws resting on the object): no candidate moves it, whatever the push."""

    def imagine(self, state, history, actions):
        out = super().imagine(state, history, actions)
        out[..., FULL.velocity] = 0.0
        out[..., FULL.angular_rate] = 0.0
        return out


def test_in_contact_the_trim_does_not_walk_into_a_harder_push():
    s = rest_state()
    s[FULL.object_pos] = (0.0, 0.0, 0.02)
    w = ToyWorld(s)
    p = Planner(ToyPredictor(19), _Pinned(35), play_library(), FakeEstimator(lambda: w.state[FULL.velocity]),
                FakeOutcome(), PlannerConfig(grasp_p=1.0))
    p.trim_body[:] = (0.0, 0.0, 0.3)
    for _ in range(3):
        p.decide(w.observe(object_visible=True))
    assert abs(p.trim_body[2]) <= 0.15 and np.abs(p.trim_body[:2]).max() == 0.0


class _PushFavoured(ToyPredictor):
    """Contact as a learned model may see it: the harder the downward push, the stiller the hull."""

    def imagine(self, state, history, actions):
        from aquawam_edge.mixer import unmix

        out = super().imagine(state, history, actions)
        heave = np.array([unmix(a[0, :8])[2] for a in actions])
        out[..., FULL.velocity] = 0.0
        out[..., FULL.velocity.start] = (0.05 * np.clip(0.6 - heave, 0.0, None))[:, None]
        out[..., FULL.angular_rate] = 0.0
        return out


@pytest.mark.parametrize("pitch, lighter", [(0.05, False), (0.25, True)])
def test_pressed_jaws_tilting_the_hull_only_lighten_the_downward_trim(pitch, lighter):
    """PulseConfig.press_tilt_rad: level, the push that keeps the hull stillest wins; tilted past
    the limit, only a lighter downward push may (the outcome head refuses closures at that tilt)."""
    from dataclasses import replace

    s = rest_state()
    s[FULL.object_pos] = (0.0, 0.0, 0.02)
    w = ToyWorld(s)
    p = Planner(ToyPredictor(19), _PushFavoured(35), play_library(), FakeEstimator(lambda: w.state[FULL.velocity]),
                FakeOutcome(), PlannerConfig(grasp_p=1.0))
    assert p.config.pulse.press_tilt_rad == pytest.approx(0.15)
    p.trim_body[:] = (0.0, 0.0, 0.3)
    heaves = []
    for _ in range(2):
        obs = w.observe(object_visible=True)
        p.decide(replace(obs, attitude_rad=np.array([0.0, pitch, 0.0])))
        heaves.append(float(p.trim_body[2]))
    assert (heaves[1] < heaves[0] < 0.3) if lighter else (heaves[1] > heaves[0] > 0.3), heaves


def test_press_tilt_must_be_positive():
    with pytest.raises(ValueError, match="press_tilt_rad"):
        PulseConfig(press_tilt_rad=0.0)


class _Batches(ToyPredictor):
    """The toy, keeping each imagine's batch size and the state it started from."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.batches: list[tuple[int, np.ndarray]] = []

    def imagine(self, state, history, actions):
        self.batches.append((actions.shape[0], np.array(state)))
        return super().imagine(state, history, actions)


class _AheadBatches(AheadPredictor, _Batches):
    """_Batches that keeps what prepare_history was given (OnnxPredictor.prepare_history)."""


def _near_object(full: ToyPredictor) -> tuple[Planner, ToyWorld]:
    """A planner whose full-state predictor is ``full``, 3 cm from an object (pulse decisions)."""
    s = rest_state()
    s[FULL.object_pos] = (0.03, 0.01, 0.03)
    w = ToyWorld(s)
    return Planner(ToyPredictor(19), full, play_library(), FakeEstimator(lambda: w.state[FULL.velocity]), FakeOutcome(),
                   PlannerConfig(grasp_p=1.0)), w


def _grasp_run(prepare: bool, current_x: float = 0.1, n: int = 6, pieces: int | None = None):
    """pieces: prepare() stopped before its (pieces + 1)-th piece (a request come meanwhile)."""
    full = _AheadBatches(35)
    p, w = _near_object(full)
    w.plant.current = full.current = np.array([current_x, 0.0, 0.0])  # the token would know it
    plans, trims = [], []
    for _ in range(n):
        d = p.decide(w.observe(object_visible=True))
        assert d.mode == "pulse"
        trims.append(p.trim_body.copy())
        if prepare:
            asked = iter(range(10))
            done = p.prepare(None if pieces is None else lambda: next(asked) >= pieces)
            assert done == (pieces is None)
        w.execute(d.commands)
        plans.append(d.plan)
    return np.stack(plans), np.stack(trims), full, p


def test_the_next_trim_is_searched_between_decisions_from_the_predicted_state_with_or_without_prepare():
    """Only the first pulse decision searches its trim itself; each later one uses the trim searched
    after the last (in prepare(), or first thing in decide() when nobody prepared: the same plans),
    from the state the last chosen future reaches K steps on, brought to rest."""
    n_trims = PulseConfig().n_trims
    a_plans, a_trims, a_full, a = _grasp_run(prepare=True)
    b_plans, b_trims, b_full, _ = _grasp_run(prepare=False)
    np.testing.assert_array_equal(a_plans, b_plans)
    np.testing.assert_array_equal(a_trims, b_trims)
    assert np.abs(a_trims[-1]).max() > 0, "the trim moved against the current"
    sizes = [b for b, _ in a_full.batches]
    assert sizes[0] == n_trims and sizes[1] != n_trims  # the first decision searched its own
    assert sizes.count(n_trims) == 1 + 6  # and each prepare() the next one's
    # After a decision and its prepare(): the last imagine was the trim search, from the future at step K.
    from aquawam_edge.layout import K
    b, start = a_full.batches[-1]
    assert b == n_trims
    want = a._future[K - 1].copy()
    want[FULL.velocity], want[FULL.angular_rate] = 0.0, 0.0
    np.testing.assert_array_equal(start, want)


@pytest.mark.parametrize("pieces", [0, 1, 2])
def test_a_prepare_stopped_by_a_request_leaves_the_rest_to_the_decision(pieces):
    """The bridge's worker stops prepare() when a request comes: before the draws (0), before the
    trim search (1) or before the rows for the next token (2). The decision then does what was left
    itself: the same plans and trims. (This toy ignores prepared rows; that a token from them equals
    the whole one is tests/test_runtime_graph_split.py's.)"""
    a_plans, a_trims, a_full, _ = _grasp_run(prepare=True)
    c_plans, c_trims, c_full, _ = _grasp_run(prepare=True, pieces=pieces)
    np.testing.assert_array_equal(a_plans, c_plans)
    np.testing.assert_array_equal(a_trims, c_trims)
    searched_ahead = 6 if pieces == 2 else 5  # by prepare(), or else first thing in the next decide()
    assert [b for b, _ in c_full.batches].count(PulseConfig().n_trims) == 1 + searched_ahead
    assert len(a_full.prepared) == 6 and not c_full.prepared


class _NaNTrims(_Batches):
    """Non-finite futures for trim searches after the first (13 candidates)."""

    def imagine(self, state, history, actions):
        out = super().imagine(state, history, actions)
        if actions.shape[0] == PulseConfig().n_trims and len(self.batches) > 1:
            out[:] = np.nan
        return out


def test_a_failed_trim_search_between_decisions_leaves_the_next_decision_to_search_itself():
    full = _NaNTrims(35)
    p, w = _near_object(full)
    assert p.decide(w.observe(object_visible=True)).mode == "pulse"
    p.prepare()  # the search for the next decision fails
    d = p.decide(w.observe(object_visible=True))  # searches itself, and fails too: rejected as before
    assert d.mode == "rejected" and p.events["rejected_output"] == 1
    sizes = [b for b, _ in full.batches]
    assert sizes.count(PulseConfig().n_trims) == 3


def test_after_a_rejected_decision_the_next_pulse_decision_searches_its_own_trim():
    """A rejected decision executes neutral, not its plan: the trim searched a decision ahead is
    dropped, and the next pulse decision searches from its own state."""
    full = _Batches(35)
    p, w = _near_object(full)
    n_trims = PulseConfig().n_trims
    assert p.decide(w.observe(object_visible=True)).mode == "pulse"
    p.prepare()  # the next decision's trim, from the predicted state
    bad = w.observe(object_visible=True)
    bad.state[6] = np.nan
    assert p.decide(bad).mode == "rejected"
    p.prepare()  # nothing to search for
    before = len(full.batches)
    obs = w.observe(object_visible=True)
    assert p.decide(obs).mode == "pulse"
    size, start = full.batches[before]
    assert size == n_trims  # its own search first, from its own state at rest
    want = obs.state.copy()
    want[FULL.velocity], want[FULL.angular_rate] = 0.0, 0.0
    np.testing.assert_array_equal(start, want)
