"""A second, independent client: pymavlink's mavutil as a ground station on its own port sees the
real-time SITL as an ArduSub submarine with its telemetry, arms it and drives it; the companion's
STATUSTEXT reaches it through the SITL, as through BlueOS's router."""

from __future__ import annotations

import os
import time

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

from firmware_bridge import ardusub as A  # noqa: E402
from firmware_bridge.link import Link, LinkConfig  # noqa: E402
from tests.fakes.mavlink import recv_until  # noqa: E402
from tests.fakes.sitl_world import serving  # noqa: E402


def test_ground_station_sees_a_submarine_arms_and_drives_the_realtime_sitl():
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, dialect="ardupilotmega")
    port = gcs.port.getsockname()[1]
    try:
        with serving(30.0, gcs_peer=("127.0.0.1", port)) as sitl:
            hb = gcs.wait_heartbeat(timeout=5)
            assert hb is not None and hb.get_srcSystem() == 1
            assert hb.type == mavutil.mavlink.MAV_TYPE_SUBMARINE
            assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
            assert gcs.flightmode == "MANUAL" and hb.base_mode & A.BASE_MODE_ALWAYS == A.BASE_MODE_ALWAYS
            for kind in ("ATTITUDE", "RAW_IMU", "SCALED_IMU2", "SCALED_PRESSURE2", "DISTANCE_SENSOR", "LOCAL_POSITION_NED",
                         "VFR_HUD", "SERVO_OUTPUT_RAW", "SYS_STATUS"):
                assert recv_until(gcs, kind) is not None, kind
            depth = A.pressure_hpa_to_depth_m(recv_until(gcs, "SCALED_PRESSURE2").press_abs)
            assert abs(depth - 5.0) < 0.2
            gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            gcs.arducopter_arm()
            assert recv_until(gcs, "HEARTBEAT", lambda m: m.base_mode & 0x80 and m.get_srcSystem() == 1) is not None
            t_end = time.monotonic() + 3.0
            while time.monotonic() < t_end:  # full forward stick at 10 Hz (also the GCS's heartbeat)
                gcs.mav.manual_control_send(1, 1000, 0, 500, 0, 0)
                time.sleep(0.1)
            # the stream is read in order: the first frames with the thrusters moving, then the hull
            assert recv_until(gcs, "SERVO_OUTPUT_RAW", lambda m: m.servo1_raw < 1500 < m.servo3_raw) is not None  # M1 −, M3 +
            assert recv_until(gcs, "LOCAL_POSITION_NED", lambda m: m.vx > 0.03) is not None
            assert sitl.env.truth().velocity_body_m_s[0] > 0.03 and sitl.emulator.armed
            # the companion, on its own port, says something; the ground station hears it
            host, cport = sitl.companion.address
            link = Link(LinkConfig(f"udpout:{host}:{cport}", heartbeat_timeout_s=5))
            try:
                link.wait_heartbeat()
                link.send_statustext("AQW hello from the companion")
                text = recv_until(gcs, "STATUSTEXT", lambda m: "hello" in m.text)
                assert text is not None and text.get_srcSystem() == 255 and text.get_srcComponent() == 191
                assert text.id == 0  # one chunk
                # longer than the field's 50 bytes: MAVLink 2 chunks, put back together (as QGroundControl does)
                long = "AQW plan rejected (state or history non-finite or out of range) " + "x" * 36
                assert len(long) == 100
                link.send_statustext(long)
                chunks = [recv_until(gcs, "STATUSTEXT", lambda m: m.id != 0) for _ in range(3)]
                assert [c.chunk_seq for c in chunks] == [0, 1, 2] and len({c.id for c in chunks}) == 1
                assert "".join(c.text for c in chunks) == long and chunks[-1].text == ""
                deadline = time.monotonic() + 2.0
                while time.monotonic() < deadline and long not in [t for _, t in sitl.statustexts]:
                    time.sleep(0.05)
                assert long in [t for _, t in sitl.statustexts]
            finally:
                link.close()
    finally:
        gcs.close()
