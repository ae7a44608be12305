"""The trust statistic calibrated at export (export.trust_calibration) and read by the runtime."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from aquawam_edge import bundle as B  # noqa: E402
from aquawam_edge import layout as L  # noqa: E402
from aquawam_edge.errors import BundleMismatchError  # noqa: E402
from aquawam_edge.imagination import trust_from_manifest  # noqa: E402
from aquawam_edge.trust import TrustConfig  # noqa: E402
from export.dataset import Episode, EpisodeSet  # noqa: E402
from export.models import EstimatorConfig, VelocityEstimator  # noqa: E402
from export.random_bundle import random_bundle  # noqa: E402
from export.trust_calibration import blind_windows, calibrate_trust  # noqa: E402

V = L.StateLayout.velocity


def _episode(name: str, v: np.ndarray, seed: int) -> Episode:
    """A vehicle-scale recording with the velocity track v [T, 3] and noisy IMU/commands."""
    rng = np.random.default_rng(seed)
    T = len(v)
    s = np.zeros((T, L.VEHICLE.dim), np.float32)
    s[:, V] = v
    s[:, L.StateLayout.accel] = (0.0, 0.0, -9.81)
    s[:, L.StateLayout.accel] += rng.normal(0, 0.02, (T, 3))
    s[:, L.StateLayout.depth] = 2.0
    a = np.tile(L.neutral_command(), (T, 1)).astype(np.float32)
    a[:, L.THRUSTERS] = rng.uniform(-0.1, 0.1, (T, L.N_THRUSTERS))
    return Episode(name, s, a, "play_ou")


def _held() -> EpisodeSet:
    T = 400
    steady = np.full((T, 3), (0.1, 0.0, 0.0))
    ramp = np.zeros((T, 3))
    ramp[:, 0] = np.linspace(0.0, 0.5, T)
    eps = [_episode("steady_a", steady, 0), _episode("steady_b", steady * 0.5, 1), _episode("ramp", ramp, 2)]
    return EpisodeSet(eps, {"generator": "test"})


def _estimator() -> VelocityEstimator:
    torch.manual_seed(0)
    est = VelocityEstimator(EstimatorConfig(width=16, token_dim=4, head_width=8))
    est.state_std[V] = torch.tensor([0.1, 0.1, 0.1])  # a known velocity scale: 0.25 normalised = 2.5 cm/s
    return est.eval()


def test_windows_classify_steady_and_changing_flight():
    zs, change = blind_windows(_estimator(), _held(), window_s=10.0)
    n_dec = int(10.0 / (L.K * L.DT_S))
    assert all(z.shape == (n_dec,) and np.isfinite(z).all() for z in zs)
    # two steady episodes: their windows never leave v_0; the ramp's change by 1.25 normalised per window
    per_episode = len(zs) // 3
    assert np.all(change[: 2 * per_episode] < 1e-6) and np.all(change[2 * per_episode:] > 1.0)


def test_calibration_meets_the_stated_false_alarm_rate():
    trust = calibrate_trust(_estimator(), _held(), false_alarm_rate=0.2)
    assert trust["null_windows"] > 0 and trust["change_windows"] > 0
    assert trust["achieved_false_alarm_rate"] <= 0.2 and trust["kappa"] >= 0 and trust["eta"] > 0
    assert trust["detection_delay_s"] is not None and trust["detection_delay_s"] > 0
    cfg = TrustConfig(gamma=trust["gamma"], kappa=trust["kappa"], eta=trust["eta"])  # valid for the runtime
    assert cfg.sigma0 == trust["sigma0"] == 0.05


def test_no_null_window_is_a_clear_error():
    ramp = _held().select(lambda e: e.name == "ramp")
    with pytest.raises(ValueError, match="nothing to calibrate"):
        calibrate_trust(_estimator(), ramp)


def test_the_runtime_reads_the_bundles_trust_or_keeps_its_defaults():
    scale = [0.1, 0.07, 0.06]
    cfg = trust_from_manifest({"velocity_std_m_s": scale, "trust": {"gamma": 0.8, "kappa": 12.5, "eta": 1.5,
                                                                    "sigma0": 0.05, "windows": 10}})
    assert (cfg.gamma, cfg.kappa, cfg.eta, cfg.velocity_scale_m_s) == (0.8, 12.5, 1.5, tuple(scale))
    d = trust_from_manifest({"velocity_std_m_s": scale})
    assert (d.kappa, d.eta, d.velocity_scale_m_s) == (TrustConfig.kappa, TrustConfig.eta, tuple(scale))


@pytest.mark.parametrize("trust, named", [
    ({"gamma": 0.9, "kappa": 1.0, "eta": -1.0, "sigma0": 0.05}, "trust eta"),
    ({"gamma": 1.5, "kappa": 1.0, "eta": 1.0, "sigma0": 0.05}, "trust gamma"),
    ({"gamma": 0.9, "kappa": "x", "eta": 1.0, "sigma0": 0.05}, "trust kappa"),
    ([1, 2], "trust: expected an object"),
])
def test_check_bundle_names_a_bad_trust_entry(tmp_path, trust, named):
    random_bundle(tmp_path / "rb", width=16, token_dim=4, fp16=False)
    path = tmp_path / "rb" / B.MANIFEST
    manifest = json.loads(path.read_text())
    manifest["trust"] = trust
    path.write_text(json.dumps(manifest))
    with pytest.raises(BundleMismatchError, match=named):
        B.load_bundle(tmp_path / "rb", open_sessions=False)


def test_check_bundle_prints_the_calibration(tmp_path, capsys):
    from aquawam_edge import cli

    random_bundle(tmp_path / "rb", width=16, token_dim=4, fp16=False)
    assert cli.main(["check-bundle", str(tmp_path / "rb"), "--no-sessions"]) == 0
    assert "trust: not calibrated" in capsys.readouterr().out
    path = tmp_path / "rb" / B.MANIFEST
    manifest = json.loads(path.read_text())
    manifest["trust"] = calibrate_trust(_estimator(), _held(), false_alarm_rate=0.2)
    path.write_text(json.dumps(manifest))
    assert cli.main(["check-bundle", str(tmp_path / "rb"), "--no-sessions"]) == 0
    out = capsys.readouterr().out
    assert f"κ {manifest['trust']['kappa']:.3g}, η {manifest['trust']['eta']:.3g}" in out and "stated 0.2" in out


def test_a_through_water_estimator_is_calibrated_over_ground_with_the_recorded_current():
    """The runtime adds the current it carried to a through-water estimate; calibration adds the
    recorded one, so z measures the same over-ground departure from v_0. Episodes that recorded no
    current are left out (their estimate has no over-ground reading)."""
    from dataclasses import replace

    from export.dataset import DISTURBANCE_DIM

    held = _held()
    over = _estimator()
    water = VelocityEstimator(replace(over.config, target="through_water"))
    water.load_state_dict(over.state_dict())
    water.eval()
    zs, change = blind_windows(water, held, window_s=10.0)  # no episode recorded a current
    assert zs == [] and len(change) == 0
    z_none = np.zeros((400, DISTURBANCE_DIM), np.float32)
    z_cur = z_none.copy()
    z_cur[:, 0] = 0.3  # a current the estimate would otherwise miss: z grows with it
    for z, grows in ((z_none, False), (z_cur, True)):
        eps = EpisodeSet([replace(e, disturbance=z) for e in held.episodes], {"generator": "test"})
        zs_o, ch_o = blind_windows(over, eps, window_s=10.0)
        zs_w, ch_w = blind_windows(water, eps, window_s=10.0)
        np.testing.assert_array_equal(ch_o, ch_w)
        if grows:
            assert np.mean([zw.mean() - zo.mean() for zw, zo in zip(zs_w, zs_o)]) > 0.5
        else:
            for zo, zw in zip(zs_o, zs_w):
                np.testing.assert_allclose(zw, zo, rtol=1e-6)
