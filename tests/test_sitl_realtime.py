"""Real time, end to end (slow): the SITL serving on time.monotonic in one thread, the bridge's
10 Hz loop and the goto pilot in this one; the vehicle reaches the waypoint, the period holds."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_bridge.bridge import Bridge
from firmware_bridge.link import Link, LinkConfig
from firmware_bridge.simple_pilot import GotoPilot
from firmware_bridge.telemetry import DvlClient
from tests.fakes.sitl_world import serving

WAYPOINT = (2.0, 0.0, 5.0)


@pytest.mark.slow
def test_realtime_bridge_flies_the_realtime_sitl_to_a_waypoint():
    with serving(60.0) as sitl:
        host, port = sitl.companion.address
        bridge = Bridge(Link(LinkConfig(f"udpout:{host}:{port}", heartbeat_timeout_s=10)), GotoPilot(WAYPOINT),
                        dvl=DvlClient(*sitl.dvl.address))
        try:
            bridge.prepare(arm=True, mode="MANUAL")

            def arrived() -> bool:
                return float(np.linalg.norm(sitl.env.truth().position_ned_m - WAYPOINT)) < 0.5

            bridge.run(duration_s=40.0, should_stop=arrived)
            assert arrived(), sitl.env.truth().position_ned_m
            periods = np.diff(np.array(bridge.tick_starts))
            assert np.median(periods) == pytest.approx(0.1, abs=0.01)
            assert bridge.late_plans <= 2 and sitl.emulator.armed
        finally:
            bridge.close()


BRIDGE_SCRIPT = """
import sys
from firmware_bridge.bridge import Bridge
from firmware_bridge.link import Link, LinkConfig
from firmware_bridge.simple_pilot import GotoPilot
b = Bridge(Link(LinkConfig(sys.argv[1], heartbeat_timeout_s=10)), GotoPilot((20.0, 0.0, 5.0)))
b.prepare(arm=True, mode="MANUAL")
print("armed", flush=True)
b.run(duration_s=60.0)
"""


@pytest.mark.slow
def test_bridge_process_killed_realtime_sitl_disarms_after_its_gcs_timeout():
    import os
    import signal
    import subprocess
    import sys
    import time

    with serving(60.0) as sitl:
        host, port = sitl.companion.address
        proc = subprocess.Popen([sys.executable, "-c", BRIDGE_SCRIPT, f"udpout:{host}:{port}"], stdout=subprocess.PIPE,
                                text=True, cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        try:
            assert proc.stdout.readline().strip() == "armed"
            time.sleep(2.0)
            assert sitl.emulator.armed and np.any(sitl.emulator.thruster_outputs() != 0)
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)
            t_kill = time.monotonic()
            while sitl.emulator.armed and time.monotonic() - t_kill < 5.0:
                time.sleep(0.005)
            t_disarm = time.monotonic()
            t_last = sitl.last_rx_s["companion"]
            assert not sitl.emulator.armed and np.all(sitl.emulator.thruster_outputs() == 0)
            # real time on a shared machine: the bound is loose here; lock-step tests hold +100 ms. The
            # timeout runs from the last GCS traffic, a HEARTBEAT or an RC override (ArduSub counts both),
            # at most one of the companion's 10 Hz ticks before its last frame.
            assert 2.5 - 0.1 - 0.05 <= t_disarm - t_last <= 2.5 + 0.5
            assert "gcs" in sitl.emulator.failsafe.events
        finally:
            if proc.poll() is None:
                proc.kill()
