"""Inputs a companion meets in the field that once stopped the bridge: a DVL line nested deeper
than the JSON parser's stack, another component of the vehicle's system announcing itself first,
and camera chunks that disagree with their own frame."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as m2

from firmware_bridge.camera_stream import HEADER, MAGIC, VERSION, CameraReceiver
from firmware_bridge.link import Link, LinkConfig
from firmware_bridge.telemetry import DvlLineReader
from tests.fakes.clock import FakeClock

GOOD_DVL = (b'{"type":"velocity","vx":0.1,"vy":0.0,"vz":0.0,"fom":0.002,"altitude":1.5,'
            b'"status":0,"velocity_valid":true,"time":100.0}\n')


def test_a_deeply_nested_dvl_line_is_malformed_not_a_crash():
    reader = DvlLineReader(FakeClock())
    deep = b"[" * 5000 + b"]" * 5000 + b"\n"  # 10 kB: under the line limit, over the parser's stack
    assert reader.feed(deep) == [] and reader.malformed == 1
    assert reader.feed(GOOD_DVL)[0].velocity_body_m_s == (0.1, 0.0, 0.0)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_wait_heartbeat_takes_the_autopilot_not_another_component_of_its_system():
    port = _free_udp_port()
    link = Link(LinkConfig(f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=5.0))
    camera = m2.MAVLink(None, srcSystem=1, srcComponent=100)  # BlueOS's camera manager
    autopilot = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    stop = threading.Event()

    def send():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            while not stop.is_set():  # the camera's heartbeat always first
                tx.sendto(m2.MAVLink_heartbeat_message(m2.MAV_TYPE_CAMERA, m2.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
                          .pack(camera), ("127.0.0.1", port))
                tx.sendto(m2.MAVLink_heartbeat_message(m2.MAV_TYPE_SUBMARINE, m2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0x51,
                                                       19, 3, 3).pack(autopilot), ("127.0.0.1", port))
                time.sleep(0.05)

    t = threading.Thread(target=send, daemon=True)
    t.start()
    try:
        hb = link.wait_heartbeat()
        assert hb.get_srcComponent() == 1 and hb.type == m2.MAV_TYPE_SUBMARINE
    finally:
        stop.set()
        t.join(1.0)
        link.close()


def _poll_until(rx: CameraReceiver, n_datagrams: int) -> list:
    out, deadline = [], time.monotonic() + 2.0
    while rx.malformed + rx.incomplete + len(out) < n_datagrams and time.monotonic() < deadline:
        out += rx.poll()
        time.sleep(0.005)
    return out


def test_camera_chunks_that_disagree_with_their_frame_are_malformed():
    rx = CameraReceiver(("127.0.0.1", 0))
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            # chunk 4 of 5, then chunk 0 of 2 of the same frame: once a KeyError in poll()
            tx.sendto(HEADER.pack(MAGIC, VERSION, 0, 7, 0.0, 1, 1, 4, 5) + b"abc", rx.address)
            tx.sendto(HEADER.pack(MAGIC, VERSION, 0, 7, 0.0, 1, 1, 0, 2) + b"abc", rx.address)
            assert _poll_until(rx, 1) == [] and rx.malformed == 1
            img = np.arange(12, dtype=np.uint8)  # a 2 x 2 frame in two chunks still arrives
            tx.sendto(HEADER.pack(MAGIC, VERSION, 0, 8, 1.0, 2, 2, 0, 2) + img[:6].tobytes(), rx.address)
            tx.sendto(HEADER.pack(MAGIC, VERSION, 0, 8, 1.0, 2, 2, 1, 2) + img[6:].tobytes(), rx.address)
            deadline, frames = time.monotonic() + 2.0, []
            while not frames and time.monotonic() < deadline:
                frames = rx.poll()
                time.sleep(0.005)
        assert len(frames) == 1 and frames[0].image.reshape(-1).tolist() == img.tolist()
    finally:
        rx.close()
