"""Loopback closed loop in lock-step: the bridge, driven by the stand-in goto pilot, flies the SITL
to a waypoint over MAVLink 2 (UDP) and the A50 DVL socket (TCP)."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_bridge.commands import CommandConfig
from firmware_bridge.simple_pilot import GotoPilot
from tests.fakes.lockstep import Lockstep
from tests.fakes.sitl_world import make_bridge, make_sitl

WAYPOINT = (3.0, 1.5, 5.5)


@pytest.mark.parametrize("mode", ["pilot", "thrusters"])
def test_bridge_flies_the_sitl_to_a_waypoint(mode):
    with make_sitl() as sitl:
        pilot = GotoPilot(WAYPOINT)
        bridge = make_bridge(sitl, pilot, command=CommandConfig(mode=mode))
        ls = Lockstep(sitl, bridge)
        try:
            ls.call(lambda: bridge.prepare(arm=True, mode="MANUAL"))
            assert sitl.emulator.armed

            def arrived() -> bool:
                return float(np.linalg.norm(sitl.env.truth().position_ned_m - WAYPOINT)) < 0.5

            ls.run(60.0, until=arrived)
            assert arrived(), sitl.env.truth().position_ned_m
            assert ls.sync_misses == 0 and pilot.calls > 10
            assert bridge.late_plans == 0 and bridge.busy_skips == 0
            state = bridge.state()
            assert state.dvl_valid and state.armed and state.mode == "MANUAL"
            assert abs(state.depth_m - sitl.env.truth().position_ned_m[2]) < 0.05
            moved = [r for r in sitl.trace if np.any(r.thrusters != 0)]
            assert moved and all(r.armed for r in moved)
        finally:
            ls.call(bridge.close)  # served: thrusters mode gives SERVO1..8_FUNCTION back to the mixer
        assert [sitl.emulator.param(f"SERVO{n}_FUNCTION") for n in range(1, 9)] == list(range(33, 41))
        assert bridge.params_not_restored == ()


def test_decision_input_carries_state_and_10hz_history_in_the_runtime_layout():
    seen = []
    with make_sitl() as sitl:
        bridge = make_bridge(sitl, lambda inp: seen.append(inp))
        try:
            ls = Lockstep(sitl, bridge)
            ls.call(lambda: bridge.prepare())
            ls.run(2.0)
            inp = seen[-1]
            s = inp.state.vehicle_vector()
            assert s.shape == (19,) and np.all(np.isfinite(s))
            assert abs(s[9] - 5.0) < 0.1 and abs(s[8] + 9.8) < 0.3  # depth, accel z
            assert inp.history.shape == (16, 32) and inp.history.dtype == np.float32
            np.testing.assert_allclose(inp.history[-1, :19], s, rtol=1e-6)
            np.testing.assert_array_equal(inp.history[-1, 19:], inp.state.last_command)
            assert len(seen) == 4 and not np.array_equal(inp.history[0], inp.history[-1])  # 10 Hz rows
        finally:
            bridge.close()
