"""benchmarks.blind_drift: a blind leg's drift split into the estimator's part and the carried
current's, on traces whose parts are known; the command refuses a setting that is not one."""

import numpy as np
import pytest

from benchmarks.blind_drift import _overrides, drift, main, summary


def _trace(yaw_rad, est_err_body, carried_world, water_world, steps: int = 101) -> dict:
    """A hull at 0.2 m/s through the water for 10 s, heading ``yaw_rad`` (one value, or one per
    step), its planned velocity off by est_err_body (the estimator's part, in the body frame) plus
    the carried current's error, as the planner makes it."""
    n = steps
    yaw = np.broadcast_to(np.asarray(yaw_rad, float), (n,))
    rot = np.zeros((n, 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = \
        np.cos(yaw), -np.sin(yaw), np.sin(yaw), np.cos(yaw), 1.0
    water_body = np.einsum("nji,j->ni", rot, np.asarray(water_world, float))
    carried_body = np.einsum("nji,j->ni", rot, np.asarray(carried_world, float))
    through = np.array([0.2, 0.0, 0.0])
    v_true = through + water_body
    v_plan = through + np.asarray(est_err_body, float) + carried_body
    return {"task": "goto charge station", "trial": 0, "success": False, "details": {"end_error_m": 1.5},
            "t_s": (8.0 + 0.1 * np.arange(n)).tolist(), "position_error_m": np.linspace(0, 1, n).tolist(),
            "velocity_true_m_s": v_true.tolist(), "velocity_plan_m_s": v_plan.tolist(),
            "current_body_m_s": water_body.tolist(), "world_from_body": rot.tolist(),
            "current_carried_world_steps_m_s": [list(carried_world)] * n}


def test_the_drift_splits_into_the_estimators_part_and_the_currents():
    # 10 s blind: 1 cm/s of estimator error sideways, 2 cm/s of current error north
    r = drift(_trace(np.pi / 2, (0.0, 0.01, 0.0), (0.02, 0.05, 0.0), (0.0, 0.05, 0.0)))
    assert r["blind_s"] == pytest.approx(10.0)
    assert r["from_estimator_m"] == pytest.approx(0.10, abs=1e-9)
    assert r["from_current_m"] == pytest.approx(0.20, abs=1e-9)
    assert r["sideways_through_water_m_s"] == pytest.approx(0.0, abs=1e-12)
    assert r["pose_error_m"] == 1.0 and r["end_error_m"] == 1.5
    # errors that cancel: the estimator reads the water's push that the carried current misses
    r = drift(_trace(0.0, (0.0, 0.02, 0.0), (0.0, 0.03, 0.0), (0.0, 0.05, 0.0)))
    assert r["from_estimator_m"] == pytest.approx(0.2) and r["from_current_m"] == pytest.approx(0.2)
    # a hull turning through π with a body-fixed error: the world-frame integral is 2/π of its length
    r_turn = drift(_trace(np.linspace(0.0, np.pi, 101), (0.0, 0.01, 0.0), (0.05, 0.0, 0.0), (0.05, 0.0, 0.0)))
    assert r_turn["from_estimator_m"] == pytest.approx(0.1 * 2 / np.pi, rel=0.01) and r_turn["from_current_m"] == 0.0
    s = summary([r, drift(dict(_trace(0.0, (0, 0, 0), (0, 0, 0), (0, 0, 0)), t_s=[], success=True))])
    assert s["trials"] == 2 and s["blind"] == 1 and s["successes"] == 1 and s["pose_within_1m"] == 0


def test_a_setting_that_is_not_one_is_refused_before_any_trial():
    assert _overrides(["blind_face_water_m_s=0", "blind_keep_pace=false"]) == {"blind_face_water_m_s": 0.0,
                                                                             "blind_keep_pace": False}
    for bad in (["no_such_field=1"], ["blind_face_water_m_s"], ["blind_face_water_m_s=fast"],
                ["blind_face_water_m_s=-1"], ["blind_keep_pace=maybe"], ["cruise=1"], ["close_window_m=2"]):
        with pytest.raises(SystemExit, match="blind_drift"):
            _overrides(bad)
    with pytest.raises(SystemExit, match="unknown task"):
        main(["--tasks", "goto the moon"])


class _Estimator:
    """The real estimator's interface: (v̂, σ) from a history; here a fixed answer."""

    def __init__(self, through_water: bool) -> None:
        self.through_water = through_water

    def estimate(self, history):
        return np.array([9.0, 9.0, 9.0], np.float32), np.array([0.01, 0.02, 0.03], np.float32)


class _Planner:
    def __init__(self) -> None:
        self._current_h = np.zeros((16, 32), np.float32)


def test_the_oracle_estimator_answers_with_the_truth_of_when_its_history_was_read():
    from benchmarks.blind_trace import OracleEstimator

    planner = _Planner()
    oracle = OracleEstimator(_Estimator(through_water=True), planner)
    assert oracle.through_water
    yaw = np.pi / 2  # heading east: the body's x is the world's y
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    with pytest.raises(RuntimeError, match="no truth"):
        oracle.estimate(np.zeros((16, 32), np.float32))
    # over ground 0.3 m/s ahead in water flowing east at 0.1 m/s: 0.2 m/s ahead through the water
    oracle.now = oracle.truth((0.3, 0.0, 0.0), (0.0, 0.1, 0.0), rot)
    np.testing.assert_allclose(oracle.now, (0.2, 0.0, 0.0), atol=1e-12)
    oracle.at_decision = np.array([0.1, 0.0, 0.0])
    v, sigma = oracle.estimate(np.zeros((16, 32), np.float32))  # this decision's history: now
    np.testing.assert_allclose(v, (0.2, 0.0, 0.0), atol=1e-7)
    np.testing.assert_array_equal(sigma, np.array([0.01, 0.02, 0.03], np.float32))  # the real estimator's spread
    v, _ = oracle.estimate(planner._current_h)  # the current's sample: the last DVL decision's history
    np.testing.assert_allclose(v, (0.1, 0.0, 0.0), atol=1e-7)
    ground = OracleEstimator(_Estimator(through_water=False), planner)
    assert not ground.through_water
    np.testing.assert_allclose(ground.truth((0.3, 0.0, 0.0), (0.0, 0.1, 0.0), rot), (0.3, 0.0, 0.0))
