"""The SITL's A50 over TCP: JSON reports from the env's DVL, invalid after a scheduled dropout, and
the same loss on MAVLink (DISTANCE_SENSOR out of range, no LOCAL_POSITION_NED estimate)."""

from __future__ import annotations

import math
from dataclasses import replace

from firmware_bridge.telemetry import DvlClient, DvlPositionReading, DvlVelocityReading
from sim.env import EpisodeSpec
from tests.fakes.lockstep import Lockstep
from tests.fakes.sitl_world import make_bridge, make_sitl

DROPOUT_S = 1.0


def test_dvl_json_reads_invalid_after_a_scheduled_dropout():
    episode = EpisodeSpec(current_world_m_s=(0.05, 0.0, 0.0), current_wander=False,
                          dvl_dropouts=((DROPOUT_S, math.inf),))
    with make_sitl(episode=episode) as sitl:
        client = DvlClient(*sitl.dvl.address, clock=sitl.clock)
        try:
            readings = []
            for _ in range(200):  # 2 s in 10 ms ticks
                sitl.advance(0.01)
                readings += client.poll()
            vel = [r for r in readings if isinstance(r, DvlVelocityReading)]
            pos = [r for r in readings if isinstance(r, DvlPositionReading)]
            assert len(vel) >= 18 and len(pos) >= 8 and client.malformed == 0
            # the env's step clock sums 0.1 s steps (0.999…9 at step 10): the boundary ping may go either way
            sim_us = lambda r: r.time_of_validity_us - sitl.dvl_epoch_us  # noqa: E731 (Unix µs → sim µs)
            before = [r for r in vel if sim_us(r) < (DROPOUT_S - 0.05) * 1e6]
            after = [r for r in vel if sim_us(r) > (DROPOUT_S + 0.05) * 1e6]
            assert before and after
            assert all(r.valid and r.altitude_m > 0 and r.fom_m_s < 0.1 for r in before)
            assert all(not r.valid and r.altitude_m == -1.0 for r in after)
            assert any(abs(r.velocity_body_m_s[0]) > 0.0 for r in before)  # drifting with the current
            assert all(p.status == 1 for p in pos if p.t_s >= DROPOUT_S + 0.1)
        finally:
            client.close()


def test_bridge_state_loses_dvl_velocity_altitude_and_position_with_lock():
    episode = EpisodeSpec(current_world_m_s=(0.0, 0.0, 0.0), current_wander=False, dvl_dropouts=((1.5, math.inf),))
    with make_sitl(episode=episode) as sitl:
        bridge = make_bridge(sitl, lambda inp: None)
        try:
            ls = Lockstep(sitl, bridge)
            ls.call(lambda: bridge.prepare())
            ls.run(1.0)
            s = bridge.state()
            assert s.dvl_valid and s.altitude_m > 0 and math.isfinite(s.position_ned_m[0])
            ls.run(1.5)
            s = bridge.state()
            assert not s.dvl_valid and math.isnan(s.velocity_body_m_s[0]) and math.isnan(s.altitude_m)
            assert math.isnan(s.position_ned_m[0]) and math.isfinite(s.depth_m)
        finally:
            bridge.close()


def test_a_dvl_reporting_at_its_slowest_2_hz_stays_valid_between_reports():
    """An A50 high above the bottom reports at 2 Hz: a reading is up to 0.5 s old before the next,
    so the DVL's window (dvl_max_age_s, 0.75 s) outlasts a period with its jitter, and the runtime
    does not drop into blind flight between two reports; a DVL silent longer is invalid."""
    with make_sitl() as sitl:
        bridge = make_bridge(sitl, lambda inp: None)
        try:
            ls = Lockstep(sitl, bridge)
            ls.call(lambda: bridge.prepare())
            ls.run(1.5)  # connected well before the oldest reading below
            last = bridge.store.latest(DvlVelocityReading)
            assert last is not None and last.valid
            for age, valid in ((0.55, True), (0.7, True), (0.8, False)):
                bridge.store.put(replace(last, t_s=sitl.clock() - age))
                assert bridge.state().dvl_valid is valid, age
        finally:
            bridge.close()
