"""The loss study: E9 turns the current in the body frame against the predicted yaw, E12 is told the truth, and the DVL floors."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from aquawam_edge import layout as L  # noqa: E402
from export.loss_study import CurrentKinematics  # noqa: E402
from export.models import PredictorConfig  # noqa: E402

S = L.VEHICLE.dim
YAW_RATE = L.StateLayout.angular_rate.stop - 1


def _constant_turn(rate: float, current_xy: tuple[float, float]) -> CurrentKinematics:
    """Both MLPs output a constant offset: each call adds ``rate`` to the yaw rate (every other
    channel stays); the current head outputs ``current_xy`` m/s whatever the token."""
    m = CurrentKinematics(PredictorConfig(state_dim=S, width=8, token_dim=4)).eval()
    with torch.no_grad():
        for mlp in (m.f_nom, m.f_res):
            mlp[8].weight.zero_()
            mlp[8].bias.zero_()
        bias = m.f_nom[8].bias.view(L.K, S)
        bias[:, YAW_RATE] = rate / float(m.delta_std[YAW_RATE])
        m.current_head.bias.copy_(torch.tensor(current_xy) / 0.1)
    return m


def test_the_current_turns_against_the_yaw_over_the_whole_horizon():
    rate, c = 0.3, np.array([0.1, 0.0])
    m = _constant_turn(rate, tuple(c))
    state = torch.zeros(1, S)
    pred = m.imagine(state, torch.zeros(1, L.HISTORY, S + L.COMMAND_DIM), torch.zeros(2, L.H, L.COMMAND_DIM))
    v = pred[0, :, :2].detach().numpy()
    # Every call restarts from the last step, whose yaw rate is ``rate``: its offset adds it again.
    yaw_rates = np.array([rate * (i + 1) for i in range(L.H // L.K) for _ in range(L.K)])
    psi = np.cumsum(yaw_rates) * L.DT_S
    # FRD: a world-fixed vector seen from a hull that turned by ψ is R_z(ψ)ᵀ c.
    turned = np.stack([np.cos(psi) * c[0] + np.sin(psi) * c[1], -np.sin(psi) * c[0] + np.cos(psi) * c[1]], 1)
    np.testing.assert_allclose(v, turned - c, atol=1e-6)
    assert v[-1, 1] < -0.01  # turning to starboard (ψ > 0), a current along +x swings to port: v_y < 0


def test_no_turn_or_no_residual_means_no_term():
    m = _constant_turn(0.0, (0.1, 0.05))
    args = (torch.zeros(1, S), torch.zeros(1, L.HISTORY, S + L.COMMAND_DIM), torch.zeros(3, L.H, L.COMMAND_DIM))
    assert torch.allclose(m.imagine(*args)[..., :2], torch.zeros(3, L.H, 2), atol=1e-7)
    m = _constant_turn(0.3, (0.1, 0.05))
    assert torch.allclose(m.imagine(*args, residual=False)[..., :2], torch.zeros(3, L.H, 2), atol=1e-7)


def test_a_longer_history_variant_is_scored_on_the_same_rows_as_the_16_step_reference():
    from export.dataset import make_windows, synthetic_episodes
    from export.loss_study import same_rows

    es = synthetic_episodes(n=3, steps=120, seed=1)
    long = make_windows(es, history=48)
    short = same_rows(long, L.HISTORY)
    assert np.array_equal(short.rows, long.rows) and len(short) == len(long)
    # the 16-step history is the last 16 steps of the 48-step one; state, actions, future are the same
    np.testing.assert_array_equal(short.history, long.history[:, -L.HISTORY:])
    np.testing.assert_array_equal(short.future, long.future)
    np.testing.assert_array_equal(short.actions, long.actions)
    # every such row is also a row of the 16-step windows, which start earlier in each episode
    assert set(long.rows) < set(make_windows(es).rows)
    with pytest.raises(ValueError, match="48 history steps"):
        same_rows(short, 48)


def test_same_rows_keeps_the_truth_columns_a_taught_reference_reads():
    """E21/E22 (E19 on 48 / 96 steps) are scored beside E19 on the same rows: its 16-step history
    must still carry the truth columns, or AuxToken would cut the history's own columns instead."""
    from export.dataset import synthetic_episodes
    from export.loss_study import ORACLE_DIM, OracleWindows, same_rows

    es = synthetic_episodes(n=3, steps=120, seed=1)
    long = make_oracle_windows(es, 48)
    short = same_rows(long, L.HISTORY)
    assert isinstance(short, OracleWindows)
    assert short.history.shape[-1] == S + L.COMMAND_DIM + ORACLE_DIM
    np.testing.assert_array_equal(short.history, long.history[:, -L.HISTORY:])
    np.testing.assert_array_equal(short.take(np.arange(5)).history[..., -ORACLE_DIM:],
                                  long.take(np.arange(5)).history[:, -L.HISTORY:, -ORACLE_DIM:])


def make_oracle_windows(es, history):
    """OracleWindows over synthetic episodes, with a made-up truth that varies by row."""
    from export.dataset import make_windows
    from export.loss_study import ORACLE_DIM, OracleWindows

    w = make_windows(es, history=history)
    truth = np.arange(len(w._s) * ORACLE_DIM, dtype=np.float32).reshape(len(w._s), ORACLE_DIM)
    return OracleWindows(w.rows, w._s, w._a, history, w.horizon, truth)


def test_a_reference_must_match_the_windows_truth_columns(tmp_path):
    from export.dataset import make_windows, synthetic_episodes
    from export.loss_study import _reference_report

    es = synthetic_episodes(n=3, steps=120, seed=1)
    plain, told = make_windows(es, history=48), make_oracle_windows(es, 48)
    with pytest.raises(ValueError, match="truth columns"):
        _reference_report(tmp_path / "E19.pt", plain, plain, "E19")
    with pytest.raises(ValueError, match="truth columns"):
        _reference_report(tmp_path / "E0.pt", told, told, "E0")
    with pytest.raises(ValueError, match="48 steps, not 16"):
        _reference_report(tmp_path / "E21.pt", told, told, "E21")


def test_dvl_reads_its_mount_point_not_the_centre_of_mass():
    """The floors' reference (dvl_expected_reading) is what the SITL's DVL reads without noise: v + ω × r
    at sim.model.dvl_offset_m, on a hull that rolls, pitches and yaws."""
    from dataclasses import replace

    from export.loss_study import dvl_expected_reading, dvl_offset
    from sim.env import AquaEnv, EnvConfig, EpisodeSpec
    from sim.identify import body_command
    from sim.params import SensorParams, VehicleParams

    quiet = replace(SensorParams(), dvl_velocity_std_m_s=0.0, gyro_std_rad_s=0.0, gyro_bias_std_rad_s=0.0)
    env = AquaEnv(EnvConfig(vehicle=VehicleParams(sensors=quiet)))
    env.reset(seed=3, options={"episode": EpisodeSpec(current_world_m_s=(0.0, 0.0, 0.0))})
    off_com, off_mount = [], []
    for k in range(20):
        obs, *_, info = env.step(body_command(0.3, 0.0, 0.0, 0.8 * (-1) ** (k // 4), 0.8 * (-1) ** (k // 3), 0.6))
        s = obs["state"]
        v, w = info["truth"].velocity_body_m_s, s[L.StateLayout.angular_rate]
        off_com.append(np.abs(s[L.StateLayout.velocity] - v).max())
        off_mount.append(np.abs(s[L.StateLayout.velocity] - dvl_expected_reading(v, w, dvl_offset())).max())
    # MuJoCo's sensors read before a step's last physics substep moves the hull: that lag (0.6 mm/s
    # in this hard turn) is all that is left once ω × r is taken off; ω × r itself is 4 cm/s here
    assert max(off_mount) < 1e-3 and max(off_com) > 20 * max(off_mount)


def test_dvl_floors_count_only_the_noise():
    """Readings = v + ω × r + white noise σ: the floors recover σ (not σ plus the lever arm), and a
    predictor that outputs the noise-free reading scores σ against the measured future."""
    from export.dataset import Windows
    from export.loss_study import dvl_expected_reading, dvl_floors

    rng = np.random.default_rng(0)
    n, sigma, r = 4000, 0.003, np.array([0.0, 0.0, 0.125])
    t = np.arange(n) * L.DT_S
    v = np.stack([0.1 * np.sin(0.3 * t), 0.05 * np.cos(0.2 * t), 0.01 * np.sin(t)], 1)
    w = np.stack([0.2 * np.sin(2.0 * t), 0.2 * np.cos(1.5 * t), 0.1 * np.ones(n)], 1)
    s = np.zeros((n, S), np.float32)
    s[:, L.StateLayout.angular_rate] = w
    s[:, L.StateLayout.velocity] = dvl_expected_reading(v, w, r) + rng.normal(0.0, sigma, (n, 3))
    hw = Windows(np.arange(L.HISTORY, n - L.H - 1), s, np.zeros((n, L.COMMAND_DIM), np.float32), L.HISTORY, L.H)
    clean = dvl_expected_reading(v, w, r)[hw._span(1, hw.horizon + 1)].astype(np.float32)
    f = dvl_floors(hw, v, clean, clean, np.ones(len(hw), bool), r)
    assert f["dvl_noise_rms_m_s"] == pytest.approx(sigma, rel=0.05)
    assert f["dvl_minus_com_velocity_rms_m_s"] > 2 * sigma  # the lever arm is most of that difference
    assert f["clean_future_vs_measured"]["rmse"] == pytest.approx(sigma, rel=0.05)
    assert f["oracle_from_measured_vt"]["rmse"] == pytest.approx(np.sqrt(2) * sigma, rel=0.05)
    assert f["predictor_vs_clean"]["rmse"] == pytest.approx(0.0, abs=1e-6)
    # the hull's own damping from the measured v_t: the noise decays with each axis's glide time
    # constant, so that floor lies between the future's own noise and the noise carried whole
    tau = np.asarray(f["glide_time_constants_s"])
    decay = np.exp(-2 * np.arange(1, L.H + 1)[:, None] * L.DT_S / tau).mean()
    assert f["damped_from_measured_vt"]["rmse"] == pytest.approx(sigma * np.sqrt(1 + decay), rel=0.05)
    assert f["clean_future_vs_measured"]["rmse"] < f["damped_from_measured_vt"]["rmse"] < f["oracle_from_measured_vt"]["rmse"]
    # the start noise: a predictor that outputs the clean future carries none of v_t's noise; perfect
    # dynamics from the measured v_t carry all of it, and taking it off leaves the future's own noise
    carried = hw.state[:, None, L.StateLayout.velocity] + (clean - dvl_expected_reading(v, w, r)[hw.rows][:, None])
    g = dvl_floors(hw, v, carried, clean, np.ones(len(hw), bool), r)["start_noise"]
    assert f["start_noise"]["rms_m_s"] == pytest.approx(sigma, rel=0.05)
    assert g["slope_predictor"] == pytest.approx([1.0] * 4, abs=1e-4)
    assert g["slope_nominal"] == pytest.approx([0.0] * 4, abs=1e-4)
    assert g["predictor_noise_removed"]["rmse"] == pytest.approx(f["clean_future_vs_measured"]["rmse"], rel=1e-4)


def test_the_oracle_reads_each_rows_truth_and_turns_the_true_current():
    """E12: the history carries each row's truth (the episodes' recorded body-frame current and thruster
    efficiencies, in make_windows' order); the rotation term turns that current, not an estimate."""
    from dataclasses import replace

    from export.dataset import EpisodeSet, make_windows, synthetic_episodes
    from export.loss_study import ORACLE_DIM, OracleKinematics, oracle_windows

    es = synthetic_episodes(n=2, steps=80, seed=2)
    rng = np.random.default_rng(0)
    truth, eps = {}, []
    for e in es.episodes:
        c = rng.uniform(-0.1, 0.1, (len(e.states), 3)).astype(np.float32)
        eff = rng.uniform(0.4, 1.0, 8).astype(np.float32)
        eps.append(replace(e, disturbance=np.concatenate([c, np.tile(eff, (len(c), 1))], axis=1)))
        truth[e.name] = (c, eff)
    es = EpisodeSet(eps, es.settings)
    w, plain = oracle_windows(es), make_windows(es)
    np.testing.assert_array_equal(w.rows, plain.rows)
    b = w.take(slice(len(w) - 3, len(w)))  # the second episode's last windows
    assert b.history.shape == (3, L.HISTORY, S + L.COMMAND_DIM + ORACLE_DIM)
    np.testing.assert_array_equal(b.history[..., : S + L.COMMAND_DIM], plain.take(slice(len(w) - 3, len(w))).history)
    c, eff = truth[es.episodes[1].name]
    t = b.rows[-1] - len(es.episodes[0].states)  # the row in its episode
    np.testing.assert_allclose(b.history[-1, -1, -ORACLE_DIM:], np.concatenate([c[t - 1] / 0.1, eff - 1.0]), rtol=1e-6)

    m = OracleKinematics(PredictorConfig(state_dim=S, width=8, token_dim=4)).eval()
    with torch.no_grad():
        for mlp in (m.f_nom, m.f_res):
            mlp[8].weight.zero_()
            mlp[8].bias.zero_()
        m.f_nom[8].bias.view(L.K, S)[:, YAW_RATE] = 0.3 / float(m.delta_std[YAW_RATE])
        m.current_head.bias.fill_(5.0)  # the head's estimate is not what turns
    hist = torch.zeros(1, L.HISTORY, S + L.COMMAND_DIM + ORACLE_DIM)
    hist[0, -1, -ORACLE_DIM:-ORACLE_DIM + 2] = torch.tensor([1.0, 0.0])  # 0.1 m/s along body x
    v = m.imagine(torch.zeros(1, S), hist, torch.zeros(2, L.H, L.COMMAND_DIM))[0, :, :2].detach().numpy()
    want = _constant_turn(0.3, (0.1, 0.0)).imagine(torch.zeros(1, S), hist[..., :-ORACLE_DIM],
                                                   torch.zeros(2, L.H, L.COMMAND_DIM))[0, :, :2].detach().numpy()
    np.testing.assert_allclose(v, want, atol=1e-6)
    assert v[-1, 1] < -0.01
    with torch.no_grad():  # the nominal network alone is told nothing
        nominal = m.imagine(torch.zeros(1, S), hist, torch.zeros(2, L.H, L.COMMAND_DIM), residual=False)
    assert torch.allclose(nominal[..., :2], torch.zeros(2, L.H, 2), atol=1e-7)


def test_a_split_oracle_is_told_only_its_part():
    """E15 is told the current alone, E16 the efficiencies alone: the other part's columns change
    nothing it predicts, and without the current there is no rotation term."""
    from export.loss_study import ORACLE, ORACLE_DIM, OracleKinematics, variant_model

    cfg = PredictorConfig(state_dim=S, width=8, token_dim=4)
    with pytest.raises(ValueError, match="the parts are"):
        OracleKinematics(cfg, ("heading",))
    assert ORACLE["E12"] == ("current", "efficiency")
    torch.manual_seed(0)
    state, actions = torch.zeros(1, S), torch.randn(3, L.H, L.COMMAND_DIM) * 0.3
    hist = torch.randn(1, L.HISTORY, S + L.COMMAND_DIM + ORACLE_DIM) * 0.1
    cur, eff = hist.clone(), hist.clone()
    cur[0, -1, -ORACLE_DIM:-ORACLE_DIM + 3] += 1.0  # another current
    eff[0, -1, -ORACLE_DIM + 3:] -= 0.3  # other efficiencies

    def run(name, h):
        m = variant_model(name, cfg).eval()
        torch.manual_seed(1)
        for p in m.parameters():  # the oracle head starts at zero: give every weight a value
            torch.nn.init.normal_(p, std=0.2)
        with torch.no_grad():
            return m.imagine(state, h, actions)

    for name, same, differs in (("E15", eff, cur), ("E16", cur, eff), ("E12", None, cur)):
        base = run(name, hist)
        if same is not None:
            torch.testing.assert_close(run(name, same), base, rtol=0, atol=0)
        assert not torch.allclose(run(name, differs), base, atol=1e-4), name
    e16 = variant_model("E16", cfg)
    assert torch.equal(e16.current_b(hist, torch.zeros(1, 4)), torch.zeros(1, 2))
    assert "told_mask" not in e16.state_dict()  # an E12 checkpoint from before the split still loads


def test_the_taught_token_reads_only_the_history_and_regresses_the_truth():
    """E13/E14: the network sees the history's own columns (the truth columns change nothing it
    predicts); its auxiliary loss is the head's error against the last row's truth."""
    from export.loss_study import ORACLE_DIM, AuxToken
    from export.models import Predictor

    torch.manual_seed(0)
    cfg = PredictorConfig(state_dim=S, width=8, token_dim=4)
    m, plain = AuxToken(cfg).eval(), Predictor(cfg).eval()
    plain.load_state_dict({k: v for k, v in m.state_dict().items() if not k.startswith(("aux_head", "current_head"))})
    hist = torch.randn(3, L.HISTORY, S + L.COMMAND_DIM + ORACLE_DIM)
    args = (torch.randn(3, S), torch.randn(3, L.H, L.COMMAND_DIM))
    with torch.no_grad():
        a = m.imagine(args[0], hist, args[1])
        hist2 = hist.clone()
        hist2[..., -ORACLE_DIM:] = 7.0  # other truth: the same prediction
        assert torch.equal(m.imagine(args[0], hist2, args[1]), a)
        torch.testing.assert_close(a, plain.imagine(args[0], hist[..., :-ORACLE_DIM], args[1]))
        m.aux_head.weight.zero_()
        m.aux_head.bias.zero_()
        want = (hist[:, -1, -ORACLE_DIM:] ** 2).mean()
        torch.testing.assert_close(m.aux_loss(hist), want)


def test_taught_truth_scores_a_head_that_knows_nothing_and_one_that_knows_it_all():
    """taught_truth_scores: a head that says "no current, nominal thrusters" scores the current's own
    RMS and R² ≤ 0; a head that reads the truth back scores 0 error, 0° and R² 1."""
    from dataclasses import replace

    from export.dataset import EpisodeSet, synthetic_episodes
    from export.loss_study import ORACLE_DIM, AuxToken, oracle_windows, taught_truth_scores

    es = synthetic_episodes(n=3, steps=60, seed=4)
    rng = np.random.default_rng(1)
    eps = []
    for e in es.episodes:
        c = np.tile(rng.uniform(-0.12, 0.12, 3), (len(e.states), 1)).astype(np.float32)
        eff = rng.uniform(0.5, 1.0, 8).astype(np.float32)
        eps.append(replace(e, disturbance=np.concatenate([c, np.tile(eff, (len(c), 1))], axis=1)))
    w = oracle_windows(EpisodeSet(eps, es.settings))
    m = AuxToken(PredictorConfig(state_dim=S, width=8, token_dim=ORACLE_DIM)).eval()
    with torch.no_grad():
        m.aux_head.weight.zero_()
        m.aux_head.bias.zero_()
    blind = taught_truth_scores(m, w)
    assert blind["current_rmse_m_s"] == pytest.approx(blind["current_rms_m_s"], rel=1e-6)
    assert all(r <= 1e-6 for r in blind["efficiency_r2"])
    m.encode = lambda history: history[:, -1, -ORACLE_DIM:]  # the truth itself, through an identity head
    with torch.no_grad():
        m.aux_head.weight.copy_(torch.eye(ORACLE_DIM))
    seer = taught_truth_scores(m, w)
    assert seer["current_rmse_m_s"] < 1e-7 and seer["direction_error_median_deg"] < 0.1
    assert seer["strong_windows"] > 0 and all(r > 0.999999 for r in seer["efficiency_r2"])


def _silent_mlps(m) -> None:
    """Both MLPs output zero: every predicted step is the state the call starts from."""
    with torch.no_grad():
        for mlp in (m.f_nom, m.f_res):
            mlp[8].weight.zero_()
            mlp[8].bias.zero_()


def test_the_anchored_predictor_is_e19_until_its_filter_learns_and_then_shifts_the_whole_chain():
    """E23 (AnchoredAux): with its filter at zero it predicts what the taught token's network does;
    a correction c moves the first call's velocity by c and every later call starts from there; the
    nominal network alone is never corrected; the filter reads the history's own columns only."""
    from export.loss_study import ORACLE_DIM, AnchoredAux, AuxToken

    torch.manual_seed(0)
    cfg = PredictorConfig(state_dim=S, width=8, token_dim=4)
    m, e19 = AnchoredAux(cfg).eval(), AuxToken(cfg).eval()
    e19.load_state_dict({k: v for k, v in m.state_dict().items() if not k.startswith("anchor")})
    hist = torch.randn(3, L.HISTORY, S + L.COMMAND_DIM + ORACLE_DIM)
    state, actions = torch.randn(3, S), torch.randn(3, L.H, L.COMMAND_DIM)
    with torch.no_grad():
        torch.testing.assert_close(m.imagine(state, hist, actions), e19.imagine(state, hist, actions))
        _silent_mlps(m)
        c = torch.tensor([0.004, -0.002, 0.001])
        m.anchor.bias.copy_(c)
        pred, nom = m.imagine(state, hist, actions), m.imagine(state, hist, actions, residual=False)
        vel = L.StateLayout.velocity
        torch.testing.assert_close(pred[..., vel], (state[:, vel] + c)[:, None].expand(-1, L.H, -1))
        torch.testing.assert_close(nom[..., vel], state[:, None, vel].expand(-1, L.H, -1))
        m.anchor.weight.normal_()
        hist2 = hist.clone()
        hist2[..., -ORACLE_DIM:] = 7.0  # other truth: the same correction
        torch.testing.assert_close(m.velocity_correction(state, hist2), m.velocity_correction(state, hist))
        hist2[:, 3, 0] += 1.0  # a past velocity: another correction
        assert not torch.allclose(m.velocity_correction(state, hist2), m.velocity_correction(state, hist))
        # one history for a batch of candidates, as a decision has it: one correction for all of them
        one = m.imagine(state[:1], hist[:1], actions)
        torch.testing.assert_close(one[1:, :, vel] - one[:1, :, vel], torch.zeros(2, L.H, 3))
    # the filter is set from fit_start_noise_filter's map to the noise (c_t is minus the noise) and stays fixed
    theta = np.random.default_rng(2).normal(size=((L.HISTORY + 1) * 9 + 1, 3))
    m.set_filter(theta)
    rows = torch.cat([hist[..., :9], state[:, None, :9]], dim=1).flatten(1).double().numpy()
    want = -(rows @ theta[:-1] + theta[-1])
    np.testing.assert_allclose(m.velocity_correction(state, hist).detach().numpy(), want, rtol=1e-4, atol=1e-4)
    assert not any(q.requires_grad for q in m.anchor.parameters())


def test_the_linear_start_noise_filter_takes_out_what_the_history_knows():
    """start_noise_filter: a smooth velocity read with white noise, the IMU's acceleration exact: a
    filter of 17 rows averages the noise out of the present reading (to about 1/√17 of it)."""
    from export.dataset import Windows
    from export.loss_study import dvl_expected_reading, start_noise_filter

    def windows(seed: int, n: int = 3000, sigma: float = 0.003):
        rng = np.random.default_rng(seed)
        t = np.arange(n) * L.DT_S
        v = np.stack([0.1 * np.sin(0.3 * t + seed), 0.05 * np.cos(0.2 * t), 0.02 * np.sin(0.5 * t)], 1)
        s = np.zeros((n, S), np.float32)
        s[:, L.StateLayout.velocity] = dvl_expected_reading(v, s[:, L.StateLayout.angular_rate], np.zeros(3))
        s[:, L.StateLayout.velocity] += rng.normal(0.0, sigma, (n, 3))
        s[:, L.StateLayout.accel] = np.gradient(v, L.DT_S, axis=0)
        return Windows(np.arange(L.HISTORY, n - L.H - 1), s, np.zeros((n, L.COMMAND_DIM), np.float32),
                       L.HISTORY, L.H), v

    (tw, tv), (hw, hv) = windows(0), windows(1)
    f, theta = start_noise_filter(tw, tv, hw, hv, offset_m=np.zeros(3))
    assert theta.shape == ((L.HISTORY + 1) * 9 + 1, 3)
    assert f["rms_m_s"] == pytest.approx(0.003, rel=0.05)
    assert f["after_linear_filter_rms_m_s"] < 0.4 * f["rms_m_s"]
    assert f["train_windows"] == len(tw) and f["held_windows"] == len(hw)


def test_past_commands_are_the_history_s_for_the_first_call_and_the_candidate_s_after():
    """E24/E25 (PastCommands): call i, starting at t + iK, reads a_{t+iK-4 … t+iK-2}, the commands
    before the one its start state holds; E25's nominal network alone never reads them, E24's does."""
    from export.loss_study import ORACLE_DIM, PastCommands

    torch.manual_seed(0)
    cfg = PredictorConfig(state_dim=S, width=8, token_dim=4)
    hist = torch.randn(3, L.HISTORY, S + L.COMMAND_DIM + ORACLE_DIM)
    state, actions = torch.randn(3, S), torch.randn(3, L.H, L.COMMAND_DIM)
    th = slice(S, S + L.N_THRUSTERS)
    for nominal_reads in (True, False):
        m = PastCommands(cfg, nominal_reads).eval()
        with torch.no_grad():
            for i in range(L.H // L.K):
                raw = m._past(hist[..., :-ORACLE_DIM], actions, i).view(3, 3, L.N_THRUSTERS)
                raw = raw * m.command_std[: L.N_THRUSTERS] + m.command_mean[: L.N_THRUSTERS]
                want = hist[:, -4:-1, th] if i == 0 else actions[:, i * L.K - 4 : i * L.K - 1, : L.N_THRUSTERS]
                torch.testing.assert_close(raw, want)
            other = hist.clone()
            other[:, -4:-1, th] += 0.5  # other past commands
            nom = m.imagine(state, hist, actions, residual=False)
            assert torch.equal(nom, m.imagine(state, other, actions, residual=False)) != nominal_reads
            assert not torch.equal(m.imagine(state, hist, actions), m.imagine(state, other, actions))


def test_filtered_velocity_windows_change_only_the_rows_velocity():
    """with_filtered_velocity: v_t − rows·theta at every window row, in the state and the later
    histories; a zero map changes nothing; rows that are no window's stay as read."""
    from export.dataset import make_windows, synthetic_episodes
    from export.loss_study import _filter_rows, with_filtered_velocity

    w = make_windows(synthetic_episodes(n=2, steps=80, seed=5).at_scale(S))
    theta = np.random.default_rng(3).normal(scale=1e-3, size=((L.HISTORY + 1) * 9 + 1, 3))
    np.testing.assert_array_equal(with_filtered_velocity(w, np.zeros_like(theta)).state, w.state)
    f = with_filtered_velocity(w, theta)
    np.testing.assert_allclose(f.state[:, :3], w.state[:, :3] - _filter_rows(w) @ theta, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(f.state[:, 3:], w.state[:, 3:])
    assert not np.array_equal(f.history, w.history) and np.array_equal(f.history[..., 3:], w.history[..., 3:])
    keep = ~np.isin(np.arange(len(w._s)), w.rows)
    np.testing.assert_array_equal(f._s[keep], w._s[keep])


def test_train_takes_the_batch_size_and_learning_rate_it_is_given(tmp_path, monkeypatch):
    """``train --batch-size B --lr X``: the variant trains with them and its JSON says so."""
    import json

    import export.loss_study as LS
    from export.dataset import synthetic_episodes

    data = tmp_path / "data"
    data.mkdir()
    for e in synthetic_episodes(n=6, steps=80, seed=7).episodes:
        np.savez(data / f"{e.name}.npz", states=e.states, commands=e.commands, kind=e.kind)
    monkeypatch.setattr(LS, "DATA", data)
    monkeypatch.setattr(LS, "OUT", tmp_path)
    LS.cmd_train("E0", 2, batch_size=8, lr=5e-4)
    got = json.loads((tmp_path / "E0.json").read_text())
    assert (got["batch_size"], got["lr"], got["steps"]) == (8, 5e-4, 2)
    LS.cmd_train("E7", 2)  # the variant's own learning rate, the recipe's batch
    got = json.loads((tmp_path / "E7.json").read_text())
    assert (got["batch_size"], got["lr"]) == (64, 2e-3)


def test_body_kinematics_turns_a_gliding_velocity_with_the_predicted_yaw():
    """E26/E27: with no velocity offset, a call's predicted velocity is the start one fixed in the world:
    turned by the yaw integrated (trapezoidally) from the rates, its speed kept; heave untouched."""
    from export.loss_study import variant_model

    m = variant_model("E27", PredictorConfig(state_dim=S, width=8, token_dim=4)).eval()
    s = torch.zeros(1, S)
    s[0, :3] = torch.tensor([0.3, -0.1, 0.05])
    s[0, L.StateLayout.angular_rate.stop - 1] = 0.2
    chunk = s[:, None].repeat(1, L.K, 1)
    chunk[..., L.StateLayout.angular_rate.stop - 1] = torch.linspace(0.25, 0.45, L.K)
    out = m.turned_chunk(s, chunk)[0]
    rates = np.concatenate([[0.2], np.linspace(0.25, 0.45, L.K)])
    psi = np.cumsum(0.5 * (rates[1:] + rates[:-1])) * L.DT_S
    c, sn = np.cos(psi), np.sin(psi)
    np.testing.assert_allclose(out[:, 0], c * 0.3 + sn * -0.1, atol=1e-6)
    np.testing.assert_allclose(out[:, 1], -sn * 0.3 + c * -0.1, atol=1e-6)
    np.testing.assert_allclose(out[:, 2], 0.05, atol=1e-7)
    np.testing.assert_array_equal(out[:, 3:], chunk[0, :, 3:])

