"""benchmarks.yaw_authority: why the runtime lets the boat follow turn broadside (README departure 10)."""

import numpy as np
import pytest

from aquawam_edge import layout as L
from aquawam_edge.mixer import mix
from benchmarks import yaw_authority as ya


def test_with_yaw_adds_body_yaw_and_keeps_the_rest_of_the_plan():
    plan = np.zeros((L.H, L.COMMAND_DIM), np.float32)
    plan[:, L.THRUSTERS] = mix(np.array([0.3, 0.0, 0.1, 0.0, 0.0, 0.0]))
    plan[:, L.JOINT_TARGETS] = 0.01
    out = ya.with_yaw(plan, -0.2)
    np.testing.assert_allclose(out[:, L.THRUSTERS], np.stack([mix(np.array([0.3, 0, 0.1, 0, 0, -0.2]))] * L.H), atol=1e-6)
    np.testing.assert_array_equal(out[:, L.JOINT_TARGETS], plan[:, L.JOINT_TARGETS])
    first = ya.with_yaw(plan, -0.2, steps=L.K)
    np.testing.assert_array_equal(first[:L.K], out[:L.K])
    np.testing.assert_array_equal(first[L.K:], plan[L.K:])
    noisy = plan + np.float32(0.01) * np.arange(L.H * L.COMMAND_DIM, dtype=np.float32).reshape(plan.shape) % 0.05
    np.testing.assert_array_equal(ya.with_yaw(noisy, 0.0), noisy)  # off the mixer's range, yaw 0 changes nothing
    assert ya.group_peak(mix(np.array([0.9, 0, 0, 0, 0, 0.3]))) == pytest.approx(1.0)  # scaled down to fit
    assert ya.group_peak(mix(np.array([0.3, 0, 0, 0, 0, 0.2]))) == pytest.approx(0.5)


def test_at_the_boats_pace_a_counter_yaw_costs_speed_and_loses_in_J():
    """Shipped bundle, follow boat trial 0, 1.5 s in: the hull surges toward 0.44 m/s with the mixer's
    surge/sway/yaw group full, and already turns. Yaw added against the turn stops it in the
    prediction, but slows the surge, and J prefers the plan that lets it turn. (The turn so far: 0.11
    rad/s on the bundle shipped before session 38, 0.046 on the present one; a hull held on its
    heading reads a few thousandths, as at the 6th decision.)"""
    (row,) = ya.probe("follow boat", 0, decisions=(4,), yaw_steps=(0.4,))
    assert row["mode"] == "cruise"
    assert row["group_peak"] > 0.9
    assert row["yaw_rate_rad_s"] > 0.03
    chosen, counter = row["added"]
    assert chosen["yaw"] == 0.0 and counter["yaw"] == -0.4
    assert chosen["J"] == pytest.approx(row["planner_best_J"], abs=0.02)  # yaw 0 is the plan the planner chose
    assert counter["rate_0p5_1_2_s"][-1] < 0.0 < chosen["rate_0p5_1_2_s"][-1]
    assert counter["velocity_2s_m_s"][0] < chosen["velocity_2s_m_s"][0] - 0.05
    assert counter["J"] > chosen["J"]
