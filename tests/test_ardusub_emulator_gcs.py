"""A second, independent client: pymavlink's mavutil used as a ground station would use it."""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

from firmware_bridge import ardusub as A  # noqa: E402
from firmware_bridge.link import Link, LinkConfig  # noqa: E402
from tests.fakes.mavlink import recv_until  # noqa: E402
from tests.fakes.sitl import ThreadedSitl  # noqa: E402


def test_pymavlink_mode_table_agrees_with_ours():
    assert {v: k for k, v in mavutil.mode_mapping_sub.items()} == dict(A.MODES)


def test_ground_station_on_its_port_sees_a_submarine_arms_and_drives():
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, dialect="ardupilotmega")
    port = gcs.port.getsockname()[1]
    try:
        with ThreadedSitl(gcs_port=port) as sitl:
            hb = gcs.wait_heartbeat(timeout=5)
            assert hb is not None and hb.type == mavutil.mavlink.MAV_TYPE_SUBMARINE
            assert gcs.flightmode == "MANUAL" and hb.get_srcSystem() == 1
            gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            gcs.arducopter_arm()
            assert recv_until(gcs, "HEARTBEAT", lambda m: m.base_mode & 0x80 and m.get_srcSystem() == 1) is not None
            moving = None
            for _ in range(30):
                gcs.mav.manual_control_send(1, 1000, 0, 500, 0, 0)
                moving = recv_until(gcs, "SERVO_OUTPUT_RAW", lambda m: m.servo1_raw != 1500, timeout_s=0.2)
                if moving:
                    break
            assert moving is not None and sitl.emulator.body_command()[0] == 0.5
            # a companion on its own port sees the same vehicle at the same time
            link = Link(LinkConfig(sitl.url, heartbeat_timeout_s=5))
            try:
                assert link.wait_heartbeat().base_mode & 0x80
            finally:
                link.close()
    finally:
        gcs.close()
