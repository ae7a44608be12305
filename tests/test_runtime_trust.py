"""The trust statistic of Eq. 6, its calibration, and dead reckoning."""

from __future__ import annotations

import numpy as np
import pytest

from aquawam_edge.deadreckon import DeadReckoner, attitude_from_specific_force, rotation_world_from_body
from aquawam_edge.trust import Trust, TrustConfig, calibrate, cusum, z_statistic


def test_z_is_the_deviation_in_units_of_spread_plus_floor():
    z = z_statistic(np.array([0.3, 0.4, 0.0]), np.zeros(3), np.zeros(3), 0.05)
    np.testing.assert_allclose(z, 0.5 / np.linalg.norm([0.05] * 3))


def test_trust_stays_zero_while_the_estimate_agrees_with_v0():
    t = Trust(TrustConfig(gamma=0.9, kappa=1.0, eta=5.0))
    t.reset(np.array([0.2, 0.0, 0.0]))
    for _ in range(50):
        a = t.update(np.array([0.2, 0.001, 0.0]), np.full(3, 0.01))
    assert a == 0.0 and t.S == 0.0


def test_trust_grows_to_one_under_a_persistent_deviation_and_forgets():
    t = Trust(TrustConfig(gamma=0.9, kappa=1.0, eta=5.0))
    t.reset(np.zeros(3))
    alphas = [t.update(np.array([0.2, 0.0, 0.0]), np.full(3, 0.01)) for _ in range(10)]
    assert all(b >= a for a, b in zip(alphas, alphas[1:])) and alphas[-1] == 1.0
    for _ in range(40):
        t.update(np.zeros(3), np.full(3, 0.01))
    assert t.alpha == 0.0


def test_cusum_matches_the_recursion():
    z = np.array([0.5, 2.0, 3.0, 0.0, 0.0])
    s, prev = [], 0.0
    for v in z:
        prev = max(0.0, 0.8 * prev + v - 1.0)
        s.append(prev)
    np.testing.assert_allclose(cusum(z, 0.8, 1.0), s)


def test_known_goal_change_makes_trust_immediate():
    t = Trust()
    t.reset(np.zeros(3))
    assert t.alpha == 0.0
    assert t.goal_changed() == 1.0 and t.alpha == 1.0


def test_calibrate_meets_the_stated_false_alarm_rate_on_held_out_windows():
    rng = np.random.default_rng(0)
    fit = [np.abs(rng.normal(0, 1, 60)) for _ in range(400)]
    held = [np.abs(rng.normal(0, 1, 60)) for _ in range(400)]
    change = [np.abs(rng.normal(2.5, 1, 60)) for _ in range(50)]
    cal = calibrate(fit, false_alarm_rate=0.05, gamma=0.9, change_windows=change)
    assert cal.false_alarm_rate <= 0.05
    peaks = np.array([cusum(w, 0.9, cal.kappa).max() for w in held])
    assert np.mean(peaks >= cal.eta) <= 0.10  # held out: near the stated rate
    assert cal.detection_delay_steps < 15
    hits = [np.flatnonzero(cusum(w, 0.9, cal.kappa) >= cal.eta) for w in change]
    assert np.mean([h.size > 0 for h in hits]) > 0.9


def test_calibrate_without_change_windows_uses_the_0_9_quantile():
    rng = np.random.default_rng(1)
    nulls = [np.abs(rng.normal(0, 1, 30)) for _ in range(100)]
    cal = calibrate(nulls, 0.1)
    np.testing.assert_allclose(cal.kappa, np.quantile(np.concatenate(nulls), 0.9))
    assert cal.false_alarm_rate <= 0.1 and np.isnan(cal.detection_delay_steps)


def test_calibrate_keeps_a_graded_trust_over_a_switch():
    """A third of the null windows noisy, the rest quiet: at κ above the quiet windows' z most null
    windows never alarm, η would sit at its floor and trust would turn full at the first z_t > κ.
    That switch has the shortest mean delay here, and is not chosen while a graded κ exists."""
    rng = np.random.default_rng(2)
    nulls = [np.abs(rng.normal(0, 1, 20)) * (4.0 if i % 3 == 0 else 0.5) for i in range(120)]
    change = [np.abs(rng.normal(2.0, 1, 20)) for _ in range(40)]
    pooled = np.concatenate(nulls)
    switch_kappa = float(np.quantile(pooled, 0.75))
    switch_peaks = np.array([cusum(w, 0.9, switch_kappa).max() for w in nulls])
    assert np.quantile(switch_peaks, 0.5, method="higher") == 0.0  # this κ's η would be the floor
    cal = calibrate(nulls, 0.5, 0.9, change_windows=change)
    assert cal.eta > 0.1 and cal.false_alarm_rate <= 0.5
    assert cal.kappa in [float(np.quantile(pooled, q)) for q in (0.5, 0.9, 0.95)]
    # where every κ is a switch (most null windows never leave zero) the floor is what is left
    quiet = [np.zeros(10) for _ in range(8)] + [np.full(10, 5.0), np.full(10, 6.0)]
    only = calibrate(quiet, 0.5, 0.9, change_windows=[np.full(10, 9.0)])
    assert 0 < only.eta < 1e-5 and only.false_alarm_rate <= 0.5


def test_calibrate_refuses_bad_input():
    with pytest.raises(ValueError):
        calibrate([], 0.05)
    with pytest.raises(ValueError):
        calibrate([np.array([np.nan])], 0.05)
    with pytest.raises(ValueError):
        calibrate([np.ones(3)], 1.5)
    for bad in (np.array([]), np.array([1.0, np.nan])):  # a change window is checked as a null one is
        with pytest.raises(ValueError, match="change windows"):
            calibrate([np.ones(3)], 0.05, change_windows=[np.full(5, 3.0), bad])


def test_attitude_from_specific_force_recovers_roll_and_pitch():
    roll, pitch = 0.2, -0.1
    r = rotation_world_from_body(roll, pitch, 0.7)
    f_body = r.T @ np.array([0.0, 0.0, -9.81])  # specific force at rest
    np.testing.assert_allclose(attitude_from_specific_force(f_body), (roll, pitch), atol=1e-9)


def test_dead_reckoning_integrates_body_velocity_in_the_world_and_reanchors():
    dr = DeadReckoner()
    dr.reset(np.array([1.0, 2.0, 0.0]), depth_m=5.0, altitude_m=3.0)
    for _ in range(10):
        dr.step(np.array([0.2, 0.0, 0.0]), 0.0, 0.0, np.pi / 2, depth_m=5.5, dt_s=0.5)
    np.testing.assert_allclose(dr.position_ned_m, [1.0, 3.0, 5.5], atol=1e-9)  # 1 m east
    np.testing.assert_allclose(dr.altitude_m(5.5), 2.5)
    target = np.array([1.0, 4.0, 5.5])  # 1 m further east = 1 m ahead when heading east
    np.testing.assert_allclose(dr.reanchor(target, 0.0, 0.0, np.pi / 2), [1.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(dr.to_world(dr.reanchor(target, 0.1, 0.2, 0.3), 0.1, 0.2, 0.3), target, atol=1e-9)


def test_z_is_taken_in_normalised_velocity_units():
    t = Trust(TrustConfig(velocity_scale_m_s=(0.1, 0.1, 0.05)))
    t.reset(np.zeros(3))
    t.update(np.array([0.0, 0.0, 0.05]), np.zeros(3))
    np.testing.assert_allclose(t.z, 1.0 / np.linalg.norm([0.05] * 3))
    with pytest.raises(ValueError):
        TrustConfig(velocity_scale_m_s=(1.0, 0.0, 1.0))
