"""The networks of §3.1/§3.5 and their training: shapes, contracts, loss falls, dataset guards."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)  # the machine is shared; tiny models gain nothing from more

from aquawam_edge import layout as L  # noqa: E402
from export import train as T  # noqa: E402
from export.dataset import (DatasetChangedError, EpisodeSet, NormStats, make_windows,  # noqa: E402
                            synthetic_episodes)
from export.models import (AmortizedConfig, AmortizedPolicy, EstimatorConfig, OutcomeConfig,  # noqa: E402
                           OutcomeHead, Predictor, PredictorConfig, VelocityEstimator, count_parameters)

TINY = dict(width=16, token_dim=4)
THR = L.StateLayout.thrusters


def _predictor(S: int = 19, **over) -> Predictor:
    torch.manual_seed(0)
    m = Predictor(PredictorConfig(state_dim=S, **{**TINY, **over}))
    m.set_normalization(NormStats.from_episodes(synthetic_episodes(2, 60, S)))
    return m.eval()


def _cfg(**over) -> T.TrainConfig:
    return T.TrainConfig(**{**dict(steps=40, batch_size=16, lr=3e-3, progress=False, **TINY), **over})


def test_full_size_parameter_counts_are_reported():
    # Golden numbers of this implementation (paper: 2.4M / 2.6M, see the export report).
    assert count_parameters(Predictor(PredictorConfig(state_dim=19))) == 1_411_486
    assert count_parameters(Predictor(PredictorConfig(state_dim=35))) == 1_491_518
    assert count_parameters(VelocityEstimator(EstimatorConfig())) == 1_039_209


@pytest.mark.parametrize("S", [L.VEHICLE.dim, L.FULL.dim])
def test_imagine_shapes_and_last_command_channels(S):
    m = _predictor(S)
    rng = np.random.default_rng(0)
    a = torch.from_numpy(rng.uniform(-1, 1, (7, L.H, L.COMMAND_DIM)).astype(np.float32))
    out = m.imagine(torch.zeros(1, S), torch.zeros(1, L.HISTORY, S + L.COMMAND_DIM), a)
    assert out.shape == (7, L.H, S) and torch.isfinite(out).all()
    assert torch.equal(out[..., THR], a[..., : L.N_THRUSTERS])  # ŝ_{t+j+1}[thrusters] = a_{t+j}


def test_chain_feeds_the_last_predicted_state_and_token_once():
    m = _predictor(19)
    rng = np.random.default_rng(1)
    s = torch.from_numpy(rng.normal(size=(1, 19)).astype(np.float32))
    h = torch.from_numpy(rng.normal(size=(1, L.HISTORY, 32)).astype(np.float32))
    a = torch.from_numpy(rng.uniform(-1, 1, (3, L.H, 13)).astype(np.float32))
    with torch.no_grad():
        out = m.imagine(s, h, a)
        d = m.encode(h).expand(3, -1)
        first = m.step(s.expand(3, -1), a[:, : L.K], d)
        second = m.step(first[:, -1], a[:, L.K : 2 * L.K], d)
        one_by_one = torch.cat([m.imagine(s, h, a[i : i + 1]) for i in range(3)])
    assert torch.allclose(out[:, : L.K], first) and torch.allclose(out[:, L.K : 2 * L.K], second, atol=1e-6)
    assert torch.allclose(out, one_by_one, atol=1e-5)


def test_without_token_the_history_is_ignored():
    m = _predictor(19, use_token=False)
    a = torch.zeros(2, L.H, 13)
    h1, h2 = torch.zeros(1, L.HISTORY, 32), torch.ones(1, L.HISTORY, 32)
    assert torch.equal(m.imagine(torch.zeros(1, 19), h1, a), m.imagine(torch.zeros(1, 19), h2, a))


def test_estimator_ignores_masked_velocity_even_nan():
    torch.manual_seed(0)
    est = VelocityEstimator(EstimatorConfig(head_width=8, **TINY)).eval()
    h = torch.randn(4, L.HISTORY, 32)
    v0, s0 = est(h)
    h_nan = h.clone()
    h_nan[..., L.StateLayout.velocity] = float("nan")
    v1, s1 = est(h_nan)
    assert v0.shape == (4, 3) and s0.shape == (4, 3) and bool((s0 >= 0).all())
    assert torch.isfinite(v1).all() and torch.allclose(v0, v1) and torch.allclose(s0, s1)


def test_estimator_starts_from_the_predictor_encoder():
    p = _predictor(19)
    est = VelocityEstimator(EstimatorConfig(head_width=8, **TINY))
    est.load_encoder_from(p)
    assert torch.equal(est.encoder.gru.weight_hh_l0, p.encoder.gru.weight_hh_l0)
    with pytest.raises(ValueError):
        est.load_encoder_from(_predictor(35))


def test_outcome_and_amortized_heads_bounds():
    torch.manual_seed(0)
    p = OutcomeHead(OutcomeConfig(width=8)).eval()(torch.randn(5, 35) * 10)
    assert p.shape == (5,) and bool(((p >= 0) & (p <= 1)).all())
    amo = AmortizedPolicy(AmortizedConfig(**TINY)).eval()
    a = amo(torch.randn(3, 19) * 100, torch.randn(3, L.HISTORY, 32) * 100, torch.randn(3, 3))
    assert a.shape == (3, L.K, 13)
    assert bool((a >= torch.from_numpy(L.COMMAND_LOW)).all() and (a <= torch.from_numpy(L.COMMAND_HIGH)).all())


def test_the_amortized_head_reads_its_goal_in_the_velocitys_units():
    """Velocity in other units (its std, mean, the state's and history's velocity and the goal all
    scaled by c): the same commands. With the goal raw, as before, the head saw c·g and learned to
    ignore a goal that lived on another scale than every other input."""
    torch.manual_seed(0)
    a = AmortizedPolicy(AmortizedConfig(**TINY)).eval()
    with torch.no_grad():
        a.state_std.uniform_(0.5, 2.0)
        a.state_mean.normal_()
    b = AmortizedPolicy(AmortizedConfig(**TINY)).eval()
    b.load_state_dict(a.state_dict())
    c, v = 7.0, L.StateLayout.velocity
    with torch.no_grad():
        b.state_std[v] *= c
        b.state_mean[v] *= c
    state, hist, goal = torch.randn(4, 19), torch.randn(4, L.HISTORY, 32), 0.1 * torch.randn(4, 3)
    state2, hist2 = state.clone(), hist.clone()
    state2[:, v] *= c
    hist2[:, :, v] *= c
    with torch.no_grad():
        want, got = a(state, hist, goal), b(state2, hist2, c * goal)
        other = a(state, hist, -goal)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
    assert float((other - want).abs().max()) > 1e-3  # and the goal does enter


@pytest.mark.parametrize("bad", [dict(state_dim=20), dict(width=0), dict(dropout=1.0), dict(horizon=21)])
def test_config_validation(bad):
    with pytest.raises(ValueError):
        PredictorConfig(**bad)


def test_normalisation_shape_is_checked():
    stats = NormStats.from_episodes(synthetic_episodes(2, 60, 35))
    with pytest.raises(ValueError, match="expected shape"):
        Predictor(PredictorConfig(state_dim=19, **TINY)).set_normalization(stats)


def test_windows_align_history_state_actions_future():
    es = synthetic_episodes(1, 60, 19)
    e, w = es.episodes[0], make_windows(es)
    t = L.HISTORY  # the first window
    assert len(w) == 60 - L.HISTORY - L.H
    assert np.array_equal(w.state[0], e.states[t]) and np.array_equal(w.future[0, 0], e.states[t + 1])
    assert np.array_equal(w.history[0, -1], np.concatenate([e.states[t - 1], e.commands[t - 1]]))
    assert np.array_equal(w.actions[0, 0], e.commands[t])
    assert np.array_equal(e.states[t + 1, THR], e.commands[t, : L.N_THRUSTERS])  # the convention


def test_predictor_training_loss_falls_and_is_seeded():
    train = synthetic_episodes(4, 80, 19, seed=3)
    _, losses = T.train_predictor(train, 19, _cfg(nominal_warmup=0.0))
    _, again = T.train_predictor(train, 19, _cfg(nominal_warmup=0.0))
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:5])
    assert losses == again


def test_estimator_outcome_and_amortized_losses_fall():
    train = synthetic_episodes(4, 150, 35, seed=4)
    for fn in (lambda: T.train_estimator(train, _cfg()), lambda: T.train_outcome(train, _cfg()),
               lambda: T.train_amortized(train, 19, _cfg())):
        _, losses = fn()
        assert np.mean(losses[-5:]) < np.mean(losses[:5])


def test_no_play_ablation_drops_play_episodes():
    es = synthetic_episodes(4, 60, 19)
    kept = es.select(lambda e: e.kind == "demo")
    assert 0 < len(kept.episodes) < len(es.episodes) and kept.fingerprint != es.fingerprint


def _save(es: EpisodeSet, folder) -> None:
    folder.mkdir(exist_ok=True)
    for e in es.episodes:
        np.savez(folder / f"{e.name}.npz", states=e.states, commands=e.commands, kind=e.kind,
                 closure_steps=e.closure_steps, closure_held=e.closure_held)
    (folder / "generator.json").write_text(json.dumps(es.settings))


def test_fingerprint_round_trips_through_files_and_detects_change(tmp_path):
    es = synthetic_episodes(3, 60, 19)
    _save(es, tmp_path / "d")
    loaded = EpisodeSet.load(tmp_path / "d")
    assert loaded.fingerprint == es.fingerprint
    loaded.verify()  # unchanged: passes
    e = es.episodes[0]
    np.savez(tmp_path / "d" / f"{e.name}.npz", states=e.states * 1.01, commands=e.commands, kind=e.kind)
    with pytest.raises(DatasetChangedError, match="changed during the run"):
        loaded.verify()


def test_the_digest_covers_where_a_blind_flight_lost_its_dvl():
    """Training and the trust calibration read withheld_from_step: two blind flights that differ
    only there are different data. Unset (-1) it is not hashed, so a play or demonstration episode
    keeps its digest (a collection of those keeps its fingerprint: models/README.md)."""
    from dataclasses import replace

    e = synthetic_episodes(1, 60, 19).episodes[0]
    blind = replace(e, kind="blind", withheld_from_step=30)
    assert replace(blind, withheld_from_step=31).digest != blind.digest
    assert replace(blind, withheld_from_step=-1).digest == replace(e, kind="blind").digest


def test_training_stops_when_the_dataset_changes_mid_run(tmp_path):
    _save(synthetic_episodes(3, 60, 19), tmp_path / "d")
    es = EpisodeSet.load(tmp_path / "d")
    calls = []

    def check():
        calls.append(1)
        if len(calls) == 2:  # a collector adds an episode between checks
            _save(synthetic_episodes(1, 60, 19, seed=9), tmp_path / "d2")
            (tmp_path / "d2" / "synthetic_000.npz").rename(tmp_path / "d" / "late_000.npz")
        es.verify()

    with pytest.raises(DatasetChangedError):
        T.train_predictor(es, 19, _cfg(verify_every=5), check)


def test_fossen_baseline_recovers_a_linear_system():
    es = synthetic_episodes(3, 200, 19, seed=5)
    w = make_windows(es)
    v = T.FossenLinear().fit(w).velocity(w)
    assert T.rmse(v, w.future[..., :3]) < 0.5 * T.rmse(T.constant_velocity(w), w.future[..., :3])


def test_auc_and_end_position_error():
    assert T.auc(np.array([0.9, 0.8, 0.1, 0.2]), np.array([1, 1, 0, 0])) == 1.0
    assert T.auc(np.array([0.5, 0.5]), np.array([1, 0])) == 0.5
    dv = np.zeros((1, L.H, 3))
    dv[0, :, 1] = 0.01  # 1 cm/s sideways error for 2 s → 2 cm
    assert T.end_position_error(dv, np.zeros_like(dv))[0] == pytest.approx(0.02)


def test_eq4_pulses_are_a_held_body_command_then_a_coast():
    """Only windows whose thrusters hold one translational body command of 0.12–0.40 for 1 … K − 1
    steps and then all coast are Eq. 4's pulses."""
    from aquawam_edge.mixer import mix
    from export.dataset import Windows

    def window(body, steps, after=None):
        a = np.tile(L.neutral_command(), (L.H, 1)).astype(np.float32)
        a[:steps, L.THRUSTERS] = mix(np.asarray(body, float))
        if after is not None:
            a[steps:, L.THRUSTERS] = mix(np.asarray(after, float))
        return a

    cases = [  # (commands, is a pulse)
        (window((0.25, 0, 0, 0, 0, 0), 1), True),
        (window((0.0, -0.4, 0, 0, 0, 0), 4), True),
        (window(np.array([0.1, 0.1, 0.1, 0, 0, 0]) / np.sqrt(0.03) * 0.12, 2), True),  # δ/‖δ‖ at 0.12
        (window((0.25, 0, 0, 0, 0, 0), 5), False),  # 0.5 s: the last executed step must coast
        (window((0.5, 0, 0, 0, 0, 0), 2), False),  # beyond the largest magnitude
        (window((0.08, 0, 0, 0, 0, 0), 2), False),  # in the dead band
        (window((0.25, 0, 0, 0, 0.1, 0), 2), False),  # a pitch part: not a translation
        (window((0.25, 0, 0, 0, 0, 0), 2, after=(0.05, 0, 0, 0, 0, 0)), False),  # no coast after it
        (window((0, 0, 0, 0, 0, 0), 3), False),  # a coast alone (the hold), no pulse
    ]
    acts = np.concatenate([c for c, _ in cases])
    n, S = len(acts), L.VEHICLE.dim
    states = np.zeros((n + L.H + 1, S), np.float32)
    commands = np.zeros((n + L.H + 1, L.COMMAND_DIM), np.float32)
    commands[:n] = acts
    w = Windows(np.arange(len(cases)) * L.H, states, commands, 0, L.H)
    assert T.eq4_pulses(w).tolist() == [p for _, p in cases]


def test_train_all_report_names_every_baseline():
    cfg = _cfg(steps=10, held_out_fraction=0.34)
    models, rep = T.train_all(synthetic_episodes(3, 400, 35, seed=6), cfg)
    assert {"predictor_19", "predictor_35", "estimator", "outcome"} <= set(models)
    for S in (19, 35):
        assert {"predictor", "constant_velocity", "nominal_only", "fossen_linear"} <= set(rep[f"predictor_{S}"]["all"])
        assert {"n", "median", "nominal_only_median"} <= set(rep[f"predictor_{S}"]["eq4_pulse_end_position_error_m"])
        p = rep[f"predictor_{S}"]  # the small commands split into coasts and dead-band thrust
        assert p["coasting"]["n"] + p["dead_band"]["n"] == p["small_commands"]["n"]
    assert {"10s", "30s", "60s"} <= set(rep["estimator"]["blind"]) and "auc" in rep["outcome"]


def test_the_no_play_predictors_fossen_baseline_is_fitted_on_what_it_trained_on(monkeypatch):
    """Without play data the predictor learns from the demonstrations alone; its Fossen baseline
    used to be fitted on every training window, play included."""
    base = synthetic_episodes(6, 200, 19, seed=8)
    es = EpisodeSet([replace(e, kind="play_ou" if i % 2 else "demo") for i, e in enumerate(base.episodes)],
                    base.settings)
    fitted = []
    real = T.FossenLinear.fit
    monkeypatch.setattr(T.FossenLinear, "fit", lambda self, w: fitted.append(len(w)) or real(self, w))
    sizes = {}
    for no_play in (False, True):
        fitted.clear()
        cfg = _cfg(steps=3, held_out_fraction=0.34, no_play=no_play, estimator_steps=1, outcome_steps=1)
        train, _ = es.split(cfg.held_out_fraction, cfg.seed)
        T.train_all(es, cfg, scales=(19,))
        sizes[no_play] = (fitted[0], len(make_windows(T.predictor_episodes(train, 19, cfg))))
    assert sizes[True][0] == sizes[True][1] < sizes[False][0] == sizes[False][1]


def _with_dvl_dropout(es: EpisodeSet, start: int, stop: int) -> EpisodeSet:
    eps = []
    for e in es.episodes:
        s = e.states.copy()
        s[start:stop, L.StateLayout.velocity] = np.nan
        s[start:stop, L.StateLayout.altitude] = np.nan
        eps.append(type(e)(e.name, s, e.commands, e.kind, e.closure_steps, e.closure_held))
    return EpisodeSet(eps, es.settings)


def test_windows_skip_nan_but_the_estimator_trains_through_dvl_dropout():
    es = _with_dvl_dropout(synthetic_episodes(2, 120, 19, seed=7), 60, 70)
    full, blind_ok = make_windows(synthetic_episodes(2, 120, 19, seed=7)), make_windows(es)
    assert len(blind_ok) < len(full) and np.isfinite(blind_ok.history).all() and np.isfinite(blind_ok.future).all()
    stats = NormStats.from_episodes(es)
    assert np.isfinite(stats.state_mean).all() and (stats.state_std > 0).all()
    est, losses = T.train_estimator(es, _cfg(steps=20))
    assert np.isfinite(losses).all()
    masked = make_windows(es, nan_ok=est.config.masked)
    assert len(masked) > len(blind_ok) and np.isnan(masked.history).any()


def test_windows_never_cross_episodes_and_take_is_lazy():
    es = synthetic_episodes(2, 50, 19, seed=8)
    w = make_windows(es)
    per = 50 - L.HISTORY - L.H
    assert len(w) == 2 * per
    second, e = w.take(np.array([per])), es.episodes[1]
    assert np.array_equal(second.history[0, :, :19], e.states[: L.HISTORY])
    assert np.array_equal(second.future[0], e.states[L.HISTORY + 1 : L.HISTORY + 1 + L.H])
    assert np.array_equal(second.next_state, second.future[:, 0]) and np.array_equal(second.first_action, second.actions[:, 0])


def test_train_all_lanes_in_two_processes_give_the_same_networks():
    """workers=2 trains the 19- and 35-dim lanes in spawned processes; every network seeds itself,
    so the weights and the report equal the one-process run's."""
    es = synthetic_episodes(3, 300, 35, seed=7)
    cfg = _cfg(steps=6, held_out_fraction=0.34)
    one, rep1 = T.train_all(es, cfg)
    two, rep2 = T.train_all(es, cfg, workers=2)
    assert list(one) == list(two) and list(rep1) == list(rep2)
    for name in one:
        a, b = one[name].state_dict(), two[name].state_dict()
        assert all(torch.allclose(a[k], b[k], atol=1e-6) for k in a), name
    assert rep2["predictor_35"]["loss_last"] == pytest.approx(rep1["predictor_35"]["loss_last"], rel=1e-5)


def _with_disturbance(es: EpisodeSet, seed: int = 0) -> EpisodeSet:
    """``es`` with a recorded disturbance: a constant body-frame current and efficiencies per episode."""
    from dataclasses import replace

    from export.dataset import DISTURBANCE_DIM

    rng = np.random.default_rng(seed)
    eps = []
    for e in es.episodes:
        z = np.concatenate([rng.uniform(-0.15, 0.15, 3), rng.uniform(0.4, 1.0, DISTURBANCE_DIM - 3)])
        eps.append(replace(e, disturbance=np.tile(z, (len(e.states), 1)).astype(np.float32)))
    return EpisodeSet(eps, es.settings)


def test_teaching_the_token_trains_beside_the_predictor_and_leaves_the_network_as_shipped():
    plain = synthetic_episodes(4, 80, 19, seed=3)
    taught_es = _with_disturbance(plain)
    assert taught_es.fingerprint == plain.fingerprint  # the truth is outside the digest
    assert plain.truth_fingerprint is None and taught_es.truth_fingerprint is not None  # and has its own
    # Off (teach_token 0), a recorded disturbance changes nothing.
    _, a = T.train_predictor(plain, 19, _cfg(nominal_warmup=0.0))
    _, b = T.train_predictor(taught_es, 19, _cfg(nominal_warmup=0.0))
    assert a == b
    model, losses = T.train_predictor(taught_es, 19, _cfg(teach_token=1.0))
    _, again = T.train_predictor(taught_es, 19, _cfg(teach_token=1.0))
    assert losses == again and losses != b
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:5])
    fresh = Predictor(model.config)
    fresh.load_state_dict(model.state_dict())  # no teacher weights in it: the graph and the runtime are unchanged
    w = make_windows(taught_es)
    z = T.TokenTeacher.target(w.disturbance[:3])
    np.testing.assert_allclose(z[:, :3].numpy(), w.disturbance[:3, :3] / 0.1, rtol=1e-6)
    np.testing.assert_allclose(z[:, 3:].numpy(), w.disturbance[:3, 3:] - 1.0, rtol=1e-6)
    e0 = taught_es.episodes[0]
    np.testing.assert_array_equal(w.disturbance[0], e0.disturbance[w.rows[0] - 1])


def test_a_taught_training_reports_the_truth_it_read():
    taught_es = _with_disturbance(synthetic_episodes(4, 80, 19, seed=3))
    _, report = T.train_all(taught_es, _cfg(teach_token=1.0), scales=(19,))
    assert report["truth_fingerprint"] == taught_es.truth_fingerprint
    assert report["dataset_fingerprint"] == taught_es.fingerprint
    _, untaught = T.train_all(taught_es, _cfg(), scales=(19,))
    assert "truth_fingerprint" not in untaught


def test_teaching_the_token_needs_every_episodes_disturbance():
    es = synthetic_episodes(3, 60, 19, seed=1)
    mixed = EpisodeSet(_with_disturbance(es).episodes[:2] + es.episodes[2:], es.settings)
    assert make_windows(mixed).disturbance is None
    with pytest.raises(ValueError, match="teach_token needs every episode's recorded disturbance"):
        T.train_predictor(mixed, 19, _cfg(teach_token=1.0))
    with pytest.raises(ValueError, match="use_token is off"):
        T.train_predictor(_with_disturbance(es), 19, _cfg(teach_token=1.0, use_token=False))


def test_a_recorded_disturbance_is_read_with_the_episode(tmp_path):
    e = synthetic_episodes(1, 60, 19, seed=2).episodes[0]
    cur = np.random.default_rng(0).uniform(-0.1, 0.1, (len(e.states), 3)).astype(np.float32)
    eff = np.linspace(0.5, 1.0, L.N_THRUSTERS).astype(np.float32)
    np.savez(tmp_path / "a.npz", states=e.states, commands=e.commands, kind="demo",
             truth_current_body_m_s=cur, thruster_efficiency=eff)
    np.savez(tmp_path / "b.npz", states=e.states, commands=e.commands, kind="demo")
    got = {x.name: x for x in EpisodeSet.load(tmp_path).episodes}
    np.testing.assert_array_equal(got["a"].disturbance, np.concatenate([cur, np.tile(eff, (len(cur), 1))], 1))
    assert got["b"].disturbance is None
    assert got["a"].digest == got["b"].digest


def _with_grasp_scale_episode(es: EpisodeSet) -> EpisodeSet:
    """es with its first episode's thruster commands scaled into ±0.3 (the state's last-command
    channels following them, as the convention has it), so it holds grasp-scale windows."""
    e = es.episodes[0]
    cmd = e.commands.copy()
    cmd[:, : L.N_THRUSTERS] *= 0.3 / np.abs(cmd[:, : L.N_THRUSTERS]).max()
    st = e.states.copy()
    st[1:, THR] = cmd[:-1, : L.N_THRUSTERS]
    return EpisodeSet([replace(e, commands=cmd, states=st), *es.episodes[1:]], es.settings)


def test_a_grasp_share_draws_the_grasp_scale_windows_that_often():
    """TrainConfig.grasp_share: the predictor's minibatches draw the grasp-scale windows (every thruster
    within ±0.4 over the horizon) with that probability; seeded like the rest; 0 trains as before."""
    es = synthetic_episodes(4, 80, 19, seed=3)
    with pytest.raises(ValueError, match="grasp scale"):  # synthetic play commands reach beyond ±0.4 everywhere
        T.train_predictor(es, 19, _cfg(grasp_share=0.5))
    small = _with_grasp_scale_episode(es)
    w = make_windows(small)
    g = np.abs(w.actions[:, :, L.THRUSTERS]).max(axis=(1, 2)) <= T.GRASP_SCALE
    assert 0 < g.mean() < 0.3
    for share in (1 / 3, 0.5, 0.8):
        pool = T.grasp_pool(w, share)
        assert set(pool.tolist()) == set(range(len(w)))  # every window is still drawn
        assert g[pool].mean() == pytest.approx(share, abs=0.03)
    for bad in (0.0, 1.0):  # a share needs both kinds of window
        with pytest.raises(ValueError, match="the share must be in"):
            T.grasp_pool(w, bad)
    _, plain = T.train_predictor(small, 19, _cfg(nominal_warmup=0.0))
    _, off = T.train_predictor(small, 19, _cfg(nominal_warmup=0.0, grasp_share=0.0))
    _, shared = T.train_predictor(small, 19, _cfg(nominal_warmup=0.0, grasp_share=0.5))
    _, again = T.train_predictor(small, 19, _cfg(nominal_warmup=0.0, grasp_share=0.5))
    assert off == plain and shared == again and shared != plain
    assert np.mean(shared[-5:]) < 0.7 * np.mean(shared[:5])
    for bad in (-0.1, 1.0):
        with pytest.raises(ValueError, match="grasp_share"):
            _cfg(grasp_share=bad)


def test_the_full_states_velocity_weight_weighs_its_velocity_channels_alone():
    """TrainConfig.full_velocity_weight: the 35-dim predictor's loss weighs its velocity channels' squared
    errors so; the 19-dim predictor trains as before; the weight must be a positive number."""
    m = _predictor(35)
    w = make_windows(synthetic_episodes(2, 60, 35, seed=5)).take(slice(0, 8))
    with torch.no_grad():
        err = (m.imagine(T._t(w.state), T._t(w.history), T._t(w.actions)) - T._t(w.future)) / m.delta_std
        sq = err[..., T._learned_channels(35)] ** 2
        by_hand = (sq.sum() + 2.0 * sq[..., :3].sum()) / sq.numel()
        assert float(T.multistep_loss(m, w, velocity_weight=3.0)) == pytest.approx(float(by_hand), rel=1e-6)
        assert float(T.multistep_loss(m, w, velocity_weight=1.0)) == pytest.approx(float(sq.mean()), rel=1e-7)
    cfg = _cfg(full_velocity_weight=3.0)
    assert cfg.velocity_weight_for(35) == 3.0 and cfg.velocity_weight_for(19) == 1.0
    es = synthetic_episodes(4, 80, 35, seed=3)
    assert T.train_predictor(es, 19, cfg)[1] == T.train_predictor(es, 19, _cfg())[1]
    weighted, plain = T.train_predictor(es, 35, cfg)[1], T.train_predictor(es, 35, _cfg())[1]
    assert weighted != plain and np.mean(weighted[-5:]) < 0.7 * np.mean(weighted[:5])
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="full_velocity_weight"):
            _cfg(full_velocity_weight=bad)


def test_a_vehicle_only_token_reads_neither_the_arm_nor_the_object():
    """TrainConfig.full_token_reads "vehicle": the 35-dim predictor's E_φ keeps the first layer's arm
    and object columns at zero through training, so its token is the same whatever those channels of
    the history hold, and the rest of the network still learns; the 19-dim predictor, and "all", train
    as before; other values are refused."""
    es = synthetic_episodes(4, 80, 35, seed=3)
    cfg = _cfg(full_token_reads="vehicle")
    m, losses = T.train_predictor(es, 35, cfg)
    weight = m.encoder.embed[0].weight.detach()
    assert float(weight[:, L.VEHICLE.dim : L.FULL.dim].abs().max()) == 0.0
    assert float(weight[:, : L.VEHICLE.dim].abs().min()) > 0.0 and float(weight[:, L.FULL.dim :].abs().max()) > 0.0
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:5])
    w = make_windows(es).take(slice(0, 6))
    h = T._t(w.history)
    other = h.clone()
    other[..., L.VEHICLE.dim : L.FULL.dim] = torch.randn(other[..., L.VEHICLE.dim : L.FULL.dim].shape)
    with torch.no_grad():
        torch.testing.assert_close(m.encode(other), m.encode(h), rtol=0, atol=0)
        changed = h.clone()
        changed[..., 0] += 1.0  # a vehicle channel still moves it
        assert not torch.equal(m.encode(changed), m.encode(h))
    full, _ = T.train_predictor(es, 35, _cfg())
    assert float(full.encoder.embed[0].weight.detach()[:, L.VEHICLE.dim : L.FULL.dim].abs().max()) > 0.0
    assert T.train_predictor(es, 35, _cfg(full_token_reads="all"))[1] == T.train_predictor(es, 35, _cfg())[1]
    assert T.train_predictor(es, 19, cfg)[1] == T.train_predictor(es, 19, _cfg())[1]
    with pytest.raises(ValueError, match="full_token_reads"):
        _cfg(full_token_reads="arm")


def test_a_bfloat16_training_learns_and_leaves_float32_networks():
    """TrainConfig.precision "bfloat16": the forward passes run under torch's CPU autocast. The loss
    falls, every weight stays float32 (the exported graphs' type), and the network differs from the
    float32 training's; "float32" trains as before, bit for bit; other values are refused."""
    es = synthetic_episodes(4, 80, 19, seed=3)
    m, losses = T.train_predictor(es, 19, _cfg(precision="bfloat16"))
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:5])
    assert {p.dtype for p in m.parameters()} == {torch.float32}
    plain, plain_losses = T.train_predictor(es, 19, _cfg())
    assert losses != plain_losses
    assert T.train_predictor(es, 19, _cfg(precision="float32"))[1] == plain_losses
    with T.forward_precision("bfloat16"):
        assert torch.get_autocast_dtype("cpu") == torch.bfloat16 and torch.is_autocast_enabled("cpu")
    with T.forward_precision("float32"):
        assert not torch.is_autocast_enabled("cpu")
    with pytest.raises(ValueError, match="precision"):
        _cfg(precision="float16")
