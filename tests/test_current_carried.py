"""The current carried through a DVL loss (aquawam_edge.planner, PlannerConfig.current_tau_s): an
estimator whose velocity is through the water gets back, blind, the current the DVL measured; the
estimator's frame is recorded in its graph and the manifest, and a bundle where they differ is refused;
training a through-water estimator needs the recorded current and learns the velocity less it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from aquawam_edge import bundle as B
from aquawam_edge.errors import BundleMismatchError
from aquawam_edge.layout import FULL
from aquawam_edge.planner import Planner, PlannerConfig
from fakes.runtime_fakes import FakeEstimator, FakeOutcome, ToyPredictor, ToyWorld, object_world, play_library
from tests.fakes.tiny_bundle import TINY, copy_bundle, read_manifest, write_manifest, write_tiny_bundle


class WaterEstimator:
    """The velocity through the water, read from the history it is given as the real estimator
    reads its own: the toy plant stepped once from the history's last row, less the plant's current
    (and less ``offset(k)`` at the k-th call, where given)."""

    through_water = True

    def __init__(self, current, offset=None) -> None:
        self.toy = ToyPredictor(19)
        self.toy.current = np.asarray(current, np.float64)
        self.offset, self.calls = offset, 0

    def estimate(self, history_vehicle: np.ndarray):
        assert np.isfinite(history_vehicle).all()
        row = history_vehicle[-1]
        v = self.toy.roll(row[:19], row[None, None, 19:])[0, 0, :3].astype(np.float64)
        off = self.offset(self.calls) if self.offset is not None else 0.0
        self.calls += 1
        return v - self.toy.current - off, np.full(3, 0.01)


def _fly(estimator_cls, decisions_with_dvl: int = 10, blind: int = 3, **cfg):
    w = ToyWorld(current_std=0.08, seed=3)
    current = w.plant.current.copy()
    est = (WaterEstimator(current) if estimator_cls is WaterEstimator
           else estimator_cls(lambda: w.state[FULL.velocity] - current))
    p = Planner(ToyPredictor(19), ToyPredictor(35), play_library(), estimator=est, outcome=FakeOutcome(),
                config=PlannerConfig(**cfg))
    for _ in range(decisions_with_dvl):
        w.execute(p.decide(w.observe((0.1, 0.0, 0.0))).commands)
    planned = []
    for _ in range(blind):
        obs = w.observe((0.1, 0.0, 0.0), dvl_valid=False)
        obs.state[FULL.velocity] = np.nan
        d = p.decide(obs)
        assert d.blind and d.mode == "cruise"
        planned.append((p.velocity_body_m_s.copy(), w.state[FULL.velocity].astype(np.float64).copy()))
        w.execute(d.commands)
    return p, current, planned


def test_blind_a_through_water_estimate_gets_the_current_measured_with_the_dvl_back():
    p, current, planned = _fly(WaterEstimator)
    assert abs(current[:2]).max() > 0.03  # a current the estimate would otherwise miss
    np.testing.assert_allclose(p.current_world_m_s[:2], current[:2], atol=1e-5)
    assert p.current_world_m_s[2] == 0.0  # the water drifts horizontally
    for plan_v, true_v in planned:  # level hull: body = world, so v̂ + c is the truth horizontally
        np.testing.assert_allclose(plan_v[:2], true_v[:2], atol=1e-5)


def test_an_over_ground_estimator_is_used_as_it_is_and_not_asked_while_the_dvl_has_lock():
    p, current, planned = _fly(FakeEstimator)
    assert p.current_samples == 0 and p.estimator.calls == 3  # the three blind decisions only
    for plan_v, true_v in planned:
        np.testing.assert_allclose(plan_v[:2], true_v[:2] - current[:2], atol=1e-5)


def test_the_current_is_sampled_only_once_the_history_is_the_runs_own():
    # decisions 0.5 s apart: the first at 0 s, so with a 2 s settle the fifth (2.0 s) is the first sampled
    p, _, _ = _fly(WaterEstimator, decisions_with_dvl=4, blind=0)
    assert p.current_samples == 0
    p, _, _ = _fly(WaterEstimator, decisions_with_dvl=5, blind=1)
    assert p.current_samples == 1
    p, _, _ = _fly(WaterEstimator, decisions_with_dvl=5, blind=1, current_settle_s=0.0)
    assert p.current_samples == 5


def test_prepare_takes_the_current_sample_and_changes_no_decision():
    runs = []
    for prepare in (False, True):
        w = ToyWorld(current_std=0.08, seed=3)
        current = w.plant.current.copy()
        est = WaterEstimator(current)
        p = Planner(ToyPredictor(19), ToyPredictor(35), play_library(), estimator=est, outcome=FakeOutcome())
        cmds = []
        for i in range(10):
            blind = i >= 7
            obs = w.observe((0.1, -0.05, 0.0), dvl_valid=not blind)
            if blind:
                obs.state[FULL.velocity] = np.nan
            d = p.decide(obs)
            if prepare:
                calls = est.calls
                p.prepare()
                if not blind and i >= 4:  # a sample was left by this DVL decision: prepare took it
                    assert est.calls == calls + 1 and not p._current_next
            w.execute(d.commands)
            cmds.append(d.commands)
        runs.append((np.stack(cmds), p.current_world_m_s.copy()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_the_mean_forgets_over_current_tau_s():
    """Every sample alike at first (a plain mean), then an average over current_tau_s."""
    w = ToyWorld()
    est = WaterEstimator(np.zeros(3), offset=lambda k: np.array([0.1 * k, 0.0, 0.0]))  # k-th sample 0.1 k
    p = Planner(ToyPredictor(19), ToyPredictor(35), play_library(), estimator=est, outcome=FakeOutcome(),
                config=PlannerConfig(current_settle_s=0.0, current_tau_s=1.0))
    for _ in range(6):
        w.execute(p.decide(w.observe((0.0, 0.0, 0.0))).commands)
    p.prepare()
    assert p.current_samples == 6
    # weights max(1/n, dt/τ) = max(1/n, 0.5): samples 0, .1, ... .5 → 0, .05, .125, .2125, ...
    want = 0.0
    for n, s in enumerate(0.1 * np.arange(6), start=1):
        want += max(1.0 / n, 0.5) * (s - want)
    assert p.current_world_m_s[0] == pytest.approx(want, abs=1e-6)
    with pytest.raises(ValueError):
        PlannerConfig(current_tau_s=0.0)
    with pytest.raises(ValueError):
        PlannerConfig(current_settle_s=-1.0)


def _blind_leg(goal, current=(0.0, -0.08, 0.0), blind: int = 25, with_dvl: int = 12, yaw_rad: float = 0.0,
               over_ground: bool = False, world=None, seen: bool = False, **obs_kw):
    """``with_dvl`` DVL decisions 0.5 s apart, then ``blind`` blind ones toward ``goal`` (body m/s)
    in ``current`` (body m/s: the toy world's physics is in the body frame, and the IMU reports a
    fixed heading ``yaw_rad``, which only the planner's frames see); with ``over_ground`` the
    estimator gives the velocity over ground, so no current is carried; ``seen``: the object is in
    view throughout. The planner (with the DVL
    decisions' commands as ``with_dvl``), the blind decisions and the hull's speed at the end."""
    w = ToyWorld() if world is None else world
    w.plant.current = np.asarray(current, np.float64)
    est = FakeEstimator(lambda: w.state[FULL.velocity]) if over_ground else WaterEstimator(current)
    p = Planner(ToyPredictor(19), ToyPredictor(35), play_library(), estimator=est,
                outcome=FakeOutcome(), config=obs_kw.pop("config", PlannerConfig()))
    attitude = np.array([0.0, 0.0, yaw_rad])
    dvl = []
    for _ in range(with_dvl):
        dvl.append(p.decide(replace(w.observe(goal, object_visible=seen), attitude_rad=attitude)).commands)
        w.execute(dvl[-1])
    decisions = []
    for _ in range(blind):
        obs = replace(w.observe(goal, dvl_valid=False, object_visible=seen, **obs_kw), attitude_rad=attitude)
        obs.state[FULL.velocity] = np.nan
        decisions.append(p.decide(obs))
        w.execute(decisions[-1].commands)
    p.with_dvl = np.stack(dvl) if dvl else np.zeros((0, 5, 13))
    return p, decisions, float(np.linalg.norm(w.state[FULL.velocity]))


def _commands(decisions) -> np.ndarray:
    return np.stack([d.commands for d in decisions])


def _yaw_rate(decisions) -> float:
    """The mean yaw rate the chosen futures predict (rad/s)."""
    return float(np.mean([d.future[:, 5].mean() for d in decisions]))


def test_blind_without_a_heading_the_hull_faces_its_velocity_through_the_water():
    """PlannerConfig.blind_face_water_m_s: straight ahead over ground in water flowing to port, the
    hull's way through the water is ahead and to starboard, and it turns to starboard; in water
    flowing to starboard, to port. With the rule off, or a heading of its own to keep, it does not
    turn (the toy world's velocity does not turn with the hull, so it keeps turning); with the DVL
    the rule changes no command."""
    ahead = (0.1, 0.0, 0.0)
    p, starboard, _ = _blind_leg(ahead, (0.0, -0.08, 0.0), blind=4)
    _, port, _ = _blind_leg(ahead, (0.0, 0.08, 0.0), blind=4)
    p_off, off, _ = _blind_leg(ahead, (0.0, -0.08, 0.0), blind=4, config=PlannerConfig(blind_face_water_m_s=0.0))
    np.testing.assert_array_equal(p.with_dvl, p_off.with_dvl)  # with the DVL the rule changes nothing
    _, held, _ = _blind_leg(ahead, (0.0, -0.08, 0.0), blind=4, goal_yaw_error_rad=0.0)
    assert _yaw_rate(starboard) > 0.03 and _yaw_rate(port) < -0.03  # 0.052, -0.053 rad/s
    # heading east: the current is carried in the world frame and turned back into the body
    _, east, _ = _blind_leg(ahead, (0.0, -0.08, 0.0), blind=4, yaw_rad=np.pi / 2)
    assert _yaw_rate(east) > 0.03
    assert abs(_yaw_rate(off)) < 0.01 and abs(_yaw_rate(held)) < 0.01


def test_with_the_current_carried_the_hull_keeps_the_tasks_pace_and_otherwise_brakes():
    """PlannerConfig.blind_keep_pace: it flies in the regime its current was measured in, facing the
    water or keeping a heading of its own; with the rule off it brakes into blind_speed_max_m_s,
    as a hull whose estimator is over ground always does (test_runtime_planner)."""
    p, _, faced = _blind_leg((0.25, 0.0, 0.0), (0.0, 0.0, 0.0))
    _, _, held = _blind_leg((0.25, 0.0, 0.0), (0.0, 0.0, 0.0), goal_yaw_error_rad=0.0)
    _, _, off = _blind_leg((0.25, 0.0, 0.0), (0.0, 0.0, 0.0), config=PlannerConfig(blind_keep_pace=False))
    cap = p.config.blind_speed_max_m_s
    assert faced > 0.22 and held > 0.22 and off <= cap + 0.01
    with pytest.raises(ValueError):
        PlannerConfig(blind_face_water_m_s=-0.01)


def test_the_rules_need_a_carried_current_a_fixed_goal_and_a_cruise():
    """Neither rule acts for an estimator over ground, before any current was carried (the DVL lost
    within current_settle_s), toward a moving goal (facing) or within reach of the object: the
    blind commands are those of the rules switched off, and the fixed goals brake."""
    off = PlannerConfig(blind_face_water_m_s=0.0, blind_keep_pace=False)
    ahead, cap = (0.2, 0.1, 0.0), PlannerConfig().blind_speed_max_m_s  # ahead and to starboard
    for current in ((0.0, 0.0, 0.0), (0.0, -0.08, 0.0)):
        for kw in (dict(over_ground=True), dict(with_dvl=3)):  # 3 decisions: 1.0 s, no sample yet
            p, on, speed = _blind_leg(ahead, current, **kw)
            _, rules_off, _ = _blind_leg(ahead, current, config=off, **kw)
            assert p.current_samples == 0
            assert speed <= cap + 0.01 or current[1]  # over ground in a cross-current: the estimate's frame
            np.testing.assert_array_equal(_commands(on), _commands(rules_off))
    no_face = PlannerConfig(blind_face_water_m_s=0.0)
    _, on, _ = _blind_leg((0.1, 0.0, 0.0), blind=4, goal_moving=True)
    _, rules_off, _ = _blind_leg((0.1, 0.0, 0.0), blind=4, goal_moving=True, config=no_face)
    np.testing.assert_array_equal(_commands(on), _commands(rules_off))
    # within reach a goal to starboard would have the hull face it (|v_g − ĉ| = 0.1 m/s)
    reach = dict(current=(0.0, 0.0, 0.0), blind=2, with_dvl=5, seen=True)  # a sample at 2.0 s
    p, on, _ = _blind_leg((0.0, 0.1, 0.0), world=object_world((0.09, 0.0, 0.0)), **reach)
    _, rules_off, _ = _blind_leg((0.0, 0.1, 0.0), world=object_world((0.09, 0.0, 0.0)), config=no_face, **reach)
    assert p.current_samples > 0 and all(d.mode == "pulse" for d in on)
    np.testing.assert_array_equal(_commands(on), _commands(rules_off))


# --- the bundle records the estimator's frame -----------------------------------------------------

@pytest.fixture(scope="module")
def tiny_bundle(tmp_path_factory):
    pytest.importorskip("torch")
    return write_tiny_bundle(tmp_path_factory.mktemp("bundles") / "tiny")


def test_the_frame_is_the_estimator_graphs_own(tiny_bundle, tmp_path):
    m = read_manifest(tiny_bundle)
    assert m["estimator_velocity_frame"] == "over_ground"
    assert B.read_onnx_header((tiny_bundle / "estimator.onnx").read_bytes())[1]["velocity_frame"] == "over_ground"
    copy = copy_bundle(tiny_bundle, tmp_path)
    for frame, want in (("through_water", "estimator_velocity_frame: expected the estimator's 'over_ground' "
                                          "(estimator.onnx), found 'through_water'"),
                        ("sideways", "estimator_velocity_frame: expected one of ['over_ground', 'through_water'], "
                                     "found 'sideways'")):
        write_manifest(copy, {**m, "estimator_velocity_frame": frame})
        with pytest.raises(BundleMismatchError) as info:
            B.load_bundle(copy, open_sessions=False)
        assert want in str(info.value)
    del m["estimator_velocity_frame"]  # a bundle from before the frame was recorded: over ground
    write_manifest(copy, m)
    B.load_bundle(copy, open_sessions=False)
    assert B.velocity_frame(m) == "over_ground"


def test_a_through_water_bundle_is_exported_and_flown_as_one(tmp_path):
    pytest.importorskip("torch")
    import subprocess
    import sys

    import torch

    from aquawam_edge import layout as L
    from export.models import EstimatorConfig, OutcomeConfig, OutcomeHead, Predictor, PredictorConfig, VelocityEstimator
    from export.onnx_export import write_bundle

    torch.manual_seed(0)
    preds = {S: Predictor(PredictorConfig(state_dim=S, **TINY)) for S in (L.VEHICLE.dim, L.FULL.dim)}
    est = VelocityEstimator(EstimatorConfig(head_width=8, target="through_water", **TINY))
    out = tmp_path / "water"
    write_bundle(out, preds, est, OutcomeHead(OutcomeConfig(width=8)), n_candidates=8)
    assert read_manifest(out)["estimator_velocity_frame"] == "through_water"
    # the runtime in a fresh interpreter (its global onnxruntime pool must not meet other tests' sessions)
    code = ("import sys; from aquawam_edge.bundle import load_bundle; "
            "from aquawam_edge.imagination import networks_from_bundle; "
            "n = networks_from_bundle(load_bundle(sys.argv[1])); "
            "print(n.estimator.through_water, n.planner()._carry)")
    r = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["True", "True"]


# --- training -------------------------------------------------------------------------------------

def _with_current(es, c):
    from export.dataset import DISTURBANCE_DIM, EpisodeSet

    def z(e):
        d = np.zeros((len(e.states), DISTURBANCE_DIM), np.float32)
        d[:, :3] = c
        d[:, 3:] = 1.0
        return d

    return EpisodeSet([replace(e, disturbance=z(e)) for e in es.episodes], es.settings)


def test_through_water_training_needs_the_recorded_current():
    pytest.importorskip("torch")
    from export.dataset import synthetic_episodes
    from export.train import TrainConfig, train_estimator

    cfg = TrainConfig(steps=2, estimator_target="through_water", progress=False, **TINY)
    with pytest.raises(ValueError, match="synthetic_000 has none"):
        train_estimator(synthetic_episodes(2, 60), cfg)
    with pytest.raises(ValueError, match="estimator_target"):
        TrainConfig(estimator_target="sideways")


def test_a_through_water_estimator_learns_the_velocity_less_the_current():
    pytest.importorskip("torch")
    import torch

    from export.dataset import make_windows, synthetic_episodes
    from export.train import TrainConfig, estimator_report, train_estimator

    es = _with_current(synthetic_episodes(4, 120), (0.05, -0.04, 0.0))
    means = {}
    for target in ("over_ground", "through_water"):
        cfg = TrainConfig(steps=300, lr=3e-3, estimator_target=target, progress=False, **TINY)
        model, losses = train_estimator(es, cfg)
        assert model.config.target == target and losses[-1] < losses[0]
        w = make_windows(es.at_scale(19), nan_ok=model.config.masked)
        with torch.no_grad():
            means[target] = model(torch.from_numpy(w.history))[0].numpy().mean(axis=0)
        if target == "through_water":  # scored over ground with the recorded current added back
            rep = estimator_report(model, es, seconds=(5,))
            assert rep["5s"]["current"] == "recorded" and rep["5s"]["estimator_rmse_m_s"] > 0
    shift = means["over_ground"] - means["through_water"]
    np.testing.assert_allclose(shift[:2], (0.05, -0.04), atol=0.02)
