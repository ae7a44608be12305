"""Review 1224 of the SITL's MAVLink signing and its A50: each test fails on the code before the fix.

Signing state shared by the two ports (DESIGN.md §11.9), the DVL server's accept errors, client cap,
time base, commands and non-finite samples, and non-finite rates and IMU values.
"""

from __future__ import annotations

import errno
import json
import math
import os
import select
import socket
import struct
import time

os.environ["MAVLINK20"] = "1"

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

import sim.mavlink_transport as transport  # noqa: E402
from firmware_bridge.frames import FrameParser  # noqa: E402
from firmware_bridge.signing import signing_timestamp_now  # noqa: E402
from firmware_bridge.telemetry import DvlClient, DvlVelocityReading  # noqa: E402
from sim.ardusub_emulator import ArduSubEmulator, EmulatorConfig, scaled_imu2_message  # noqa: E402
from sim.dvl_server import (  # noqa: E402
    DvlPositionSample,
    DvlServer,
    DvlVelocitySample,
    encode_report,
    velocity_report,
)
from sim.mavlink_transport import MavlinkCodec  # noqa: E402
from sim.sitl_server import SitlConfig  # noqa: E402
from tests.fakes import mavlink as F  # noqa: E402
from tests.fakes.clock import FakeClock  # noqa: E402
from tests.fakes.sitl_world import make_sitl  # noqa: E402

KEY = bytes(range(1, 33))
LOCKED = DvlVelocitySample((0.1, 0.0, 0.0), 2.0)
NAN = float("nan")


def _signed(msg, timestamp: int) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = KEY, True, timestamp
    return bytes(msg.pack(mav))


def _frame_timestamp(frame: bytes) -> int:
    lo, hi = struct.unpack("<IH", frame[-12:-6])
    return lo + (hi << 32)


def _drain(sock: socket.socket) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(sock.recvfrom(65535)[0])
        except BlockingIOError:
            return out


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _ticks(srv, clock, n: int, dt_s: float) -> None:
    """``n`` updates of a lock-step DVL server, ``dt_s`` of its clock apart."""
    for _ in range(n):
        clock.advance(dt_s)
        srv.update()


def _until(predicate, step, timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        step()
        time.sleep(0.002)
    return predicate()


# --- 1. signing: one state for both ports -----------------------------------------------------------
def test_signed_command_replayed_on_the_other_port_is_rejected():
    gcs = _udp()
    with make_sitl(signing_key=KEY, gcs_peer=gcs.getsockname()) as sitl, _udp() as tx:
        ts = signing_timestamp_now()
        arm, disarm = _signed(F.arm(1.0), ts), _signed(F.arm(0.0), ts + 1)
        tx.sendto(arm, sitl.companion.address)
        assert _until(lambda: sitl.emulator.armed, lambda: sitl.advance(0.01))
        tx.sendto(disarm, sitl.companion.address)
        assert _until(lambda: not sitl.emulator.armed, lambda: sitl.advance(0.01))
        tx.sendto(arm, sitl.gcs.address)  # captured on the companion port, replayed on the GCS port
        assert _until(lambda: sitl.gcs.codec.stats.bad_signature == 1, lambda: sitl.advance(0.01))
        assert not sitl.emulator.armed
    gcs.close()


def test_signing_timestamp_keeps_up_with_the_wall_clock_and_never_goes_back(monkeypatch):
    wall = [10**13]
    monkeypatch.setattr(transport, "signing_timestamp_now", lambda: wall[0])
    codec = MavlinkCodec(1, 1, signing_key=KEY)
    hb = F.gcs_heartbeat()
    first = _frame_timestamp(codec.encode(hb))
    assert first >= wall[0]
    wall[0] += 3600 * 100_000  # an hour later: the 60 s new-stream window must not still admit `first`
    later = _frame_timestamp(codec.encode(hb))
    assert later >= wall[0]
    wall[0] -= 7200 * 100_000  # the wall clock stepped back two hours
    assert _frame_timestamp(codec.encode(hb)) > later


def test_the_two_ports_sign_distinct_streams_that_one_receiver_accepts_merged():
    gcs, comp = _udp(), _udp()
    with make_sitl(signing_key=KEY, gcs_peer=gcs.getsockname()) as sitl:
        comp.sendto(_signed(F.gcs_heartbeat(), signing_timestamp_now()), sitl.companion.address)
        assert _until(lambda: sitl.companion.clients, lambda: sitl.advance(0.01))
        sitl.advance(1.0)
        time.sleep(0.05)
        a, b = _drain(comp), _drain(gcs)
    gcs.close()
    comp.close()
    assert len(a) > 20 and len(b) > 20
    assert {f[-13] for f in a} != {f[-13] for f in b}  # link ids
    rx = mavlink2.MAVLink(None)
    rx.signing.secret_key = KEY
    parser = FrameParser(rx)
    for fa, fb in zip(a, b):  # a router that merges the two links
        parser.feed(fa)
        parser.feed(fb)
    assert parser.stats.bad_signature == 0 and parser.stats.messages == 2 * min(len(a), len(b))


# --- 2. DVL accept errors and the client cap -------------------------------------------------------
class _FailingListener:
    """The listening socket with an accept() the OS refuses (out of file descriptors)."""

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock

    def fileno(self) -> int:
        return self._sock.fileno()

    def accept(self):
        raise OSError(errno.EMFILE, "Too many open files")

    def close(self) -> None:
        self._sock.close()


def test_dvl_accept_error_is_counted_not_raised():
    srv = DvlServer(lambda: LOCKED, port=0, clock=FakeClock())
    try:
        with socket.create_connection(srv.address):
            real, srv._sock = srv._sock, _FailingListener(srv._sock)
            select.select([real], [], [], 1.0)  # the connection waits in the backlog
            srv.update()
            srv.update()
            assert srv.n_clients == 0 and srv.accept_errors == 2
            srv._sock = real
            assert _until(lambda: srv.n_clients == 1, srv.update)
    finally:
        srv.close()


def test_dvl_server_caps_its_clients_and_closes_the_extra_ones():
    srv = DvlServer(lambda: LOCKED, port=0, clock=FakeClock())
    clients = []
    try:
        for i in range(10):
            clients.append(socket.create_connection(srv.address))
            _until(lambda: srv.n_clients + getattr(srv, "refused_clients", 0) == i + 1, srv.update)
        assert srv.n_clients == 8 and srv.refused_clients == 2
        for extra in clients[8:]:
            extra.settimeout(1.0)
            assert extra.recv(1) == b""  # closed at once
    finally:
        for c in clients:
            c.close()
        srv.close()


# --- 3. DVL time base ------------------------------------------------------------------------------
def test_dvl_times_are_unix_epoch_with_validity_ordered_and_before_transmission():
    with make_sitl() as sitl, socket.create_connection(sitl.dvl.address) as c:
        before_us = time.time_ns() // 1000
        c.settimeout(0.5)
        for _ in range(150):
            sitl.advance(0.01)
        time.sleep(0.05)
        data = b""
        while not data.endswith(b"\n"):
            data += c.recv(1 << 20)
    reports = [d for d in map(json.loads, data.splitlines()) if d["type"] == "velocity"]
    assert len(reports) >= 10
    tov = [d["time_of_validity"] for d in reports]
    tot = [d["time_of_transmission"] for d in reports]
    day_us = 86_400 * 10**6
    assert all(abs(t - before_us) < day_us for t in tov + tot)  # Unix epoch µs, not sim or boot time
    assert tov == sorted(tov) and all(b >= a for a, b in zip(tov, tot))
    assert tov[-1] - tov[0] == pytest.approx(1.4e6, abs=0.25e6)  # sim time moves them


def test_velocity_report_keeps_a_zero_time_of_validity_and_fills_in_a_missing_one():
    assert velocity_report(DvlVelocitySample((0.1, 0, 0), 2.0, time_of_validity_us=0), 0.0, 5)["time_of_validity"] == 0
    assert velocity_report(DvlVelocitySample((0.1, 0, 0), 2.0), 0.0, 5)["time_of_validity"] == 5


def test_dvl_server_never_sends_validity_backwards_or_after_transmission():
    clock = FakeClock(0.0)
    pings = iter([5_000_000, 4_000_000, 9_000_000_000])  # in order, backwards, in the future
    srv = DvlServer(lambda: DvlVelocitySample((0.1, 0, 0), 2.0, time_of_validity_us=next(pings)),
                    port=0, velocity_rate_hz=10.0, clock=clock, epoch_us=1_000_000)
    try:
        with socket.create_connection(srv.address) as c:
            assert _until(lambda: srv.n_clients == 1, srv.update)
            _ticks(srv, clock, 2, 0.1)
            reports = _read_lines(c, 3)
        tov = [d["time_of_validity"] for d in reports]
        tot = [d["time_of_transmission"] for d in reports]
        assert tov == [5_000_000, 5_000_000, 9_000_000_000]
        assert all(b >= a for a, b in zip(tov, tot))
    finally:
        srv.close()


def test_the_bridge_client_reads_the_epoch_stamped_reports():
    with make_sitl() as sitl:
        client = DvlClient(*sitl.dvl.address, clock=sitl.clock)
        try:
            readings = []
            for _ in range(100):
                sitl.advance(0.01)
                readings += client.poll()
            vel = [r for r in readings if isinstance(r, DvlVelocityReading)]
            assert vel and all(r.valid for r in vel) and client.malformed == 0
            assert all(r.time_of_validity_us >= sitl.dvl_epoch_us for r in vel)
        finally:
            client.close()


# --- 4. DVL commands -------------------------------------------------------------------------------
def _read_lines(c: socket.socket, n: int, timeout_s: float = 2.0) -> list[dict]:
    data, deadline = b"", time.monotonic() + timeout_s
    while data.count(b"\n") < n and time.monotonic() < deadline:
        if select.select([c], [], [], 0.05)[0]:
            chunk = c.recv(65536)
            if not chunk:
                break
            data += chunk
    return [json.loads(line) for line in data.splitlines() if line]


def _command_server():
    clock = FakeClock(0.0)
    pos = DvlPositionSample((5.0, 1.0, 0.5), 0.05, (0.0, 0.0, 0.0), 0.0)
    srv = DvlServer(lambda: LOCKED, lambda: pos, port=0, clock=clock)
    return srv, clock


def _ask(srv: DvlServer, c: socket.socket, *commands: dict) -> list[dict]:
    c.sendall(b"".join((json.dumps(cmd) + "\n").encode() for cmd in commands))
    got: list[dict] = []
    deadline = time.monotonic() + 2.0
    while len(got) < len(commands) and time.monotonic() < deadline:
        srv.update()
        got += [d for d in _read_lines(c, 1, 0.02) if d["type"] == "response"]
    return got


def test_dvl_answers_get_set_reset_and_calibrate_and_refuses_the_unknown():
    srv, clock = _command_server()
    try:
        with socket.create_connection(srv.address) as c:
            assert _until(lambda: srv.n_clients == 1, srv.update)
            (cfg,) = _ask(srv, c, {"command": "get_config"})
            assert cfg["response_to"] == "get_config" and cfg["success"] is True and cfg["error_message"] == ""
            assert cfg["format"] == "json_v3.1"
            assert set(cfg["result"]) == {"speed_of_sound", "acoustic_enabled", "dark_mode_enabled",
                                          "mounting_rotation_offset", "range_mode", "periodic_cycling_enabled"}
            ok, bad, unknown_param = _ask(srv, c, {"command": "set_config", "parameters": {"speed_of_sound": 1500}},
                                          {"command": "set_config", "parameters": {"speed_of_sound": NAN}},
                                          {"command": "set_config", "parameters": {"volume": 11}})
            assert ok["success"] is True and ok["result"] == {"speed_of_sound": 1500}
            assert bad["success"] is False and "speed_of_sound" in bad["error_message"]
            assert unknown_param["success"] is False and "volume" in unknown_param["error_message"]
            (cfg,) = _ask(srv, c, {"command": "get_config"})
            assert cfg["result"]["speed_of_sound"] == 1500
            reset, gyro, nonsense = _ask(srv, c, {"command": "reset_dead_reckoning"}, {"command": "calibrate_gyro"},
                                         {"command": "self_destruct"})
            assert reset["success"] is True and gyro["success"] is True
            assert nonsense["success"] is False and nonsense["response_to"] == "self_destruct"
            assert "unknown command" in nonsense["error_message"]
            clock.advance(1.0)
            srv.update()
            pos = [d for d in _read_lines(c, 50, 0.2) if d["type"] == "position_local"]
            assert pos and (pos[-1]["x"], pos[-1]["y"], pos[-1]["z"]) == (0.0, 0.0, 0.0)
    finally:
        srv.close()


@pytest.mark.parametrize("payload", [b"x" * 5000, b'{"command": "get_config"}\n' * 2000],
                         ids=["over_long_line", "flood"])
def test_dvl_drops_a_client_that_floods_or_sends_an_over_long_line(payload):
    srv, _ = _command_server()
    try:
        with socket.create_connection(srv.address) as c:
            assert _until(lambda: srv.n_clients == 1, srv.update)
            c.sendall(payload)
            assert _until(lambda: srv.n_clients == 0, srv.update)
    finally:
        srv.close()


# --- 5. non-finite rates and periods ---------------------------------------------------------------
@pytest.mark.parametrize("rate", [NAN, math.inf, 0.0])
def test_dvl_rates_must_be_finite_and_positive(rate):
    with pytest.raises(ValueError, match="rate_hz"):
        DvlServer(lambda: LOCKED, port=0, velocity_rate_hz=rate)
    with pytest.raises(ValueError, match="rate_hz"):
        DvlServer(lambda: LOCKED, port=0, position_rate_hz=rate)
    with pytest.raises(ValueError, match="dvl_rate_hz"):
        SitlConfig(dvl_rate_hz=rate)


@pytest.mark.parametrize("name", ["heartbeat_period_s", "fs_gcs_timeout_s", "fs_pilot_timeout_s", "rc_override_time_s"])
@pytest.mark.parametrize("value", [NAN, math.inf])
def test_emulator_periods_must_be_finite(name, value):
    with pytest.raises(ValueError, match=name):
        EmulatorConfig(**{name: value})


# --- 6. non-finite readings ------------------------------------------------------------------------
class _BrokenImu:
    def attitude_rad(self):
        return np.zeros(3)

    def angular_rate_rad_s(self):
        return np.array([NAN, math.inf, 0.0])

    def imu_accel_m_s2(self):
        return np.array([NAN, 0.0, -math.inf])

    def depth_m(self):
        return 1.0

    def altitude_m(self):
        return None

    def position_ned_m(self):
        return np.zeros(3)

    def velocity_ned_m_s(self):
        return np.zeros(3)


def test_non_finite_imu_values_go_out_as_zero_not_a_crash():
    m = scaled_imu2_message(0, np.array([NAN, math.inf, 0.0]), np.array([0.0, -math.inf, NAN]))
    assert (m.xacc, m.yacc, m.xgyro, m.ygyro, m.zgyro) == (0, 0, 0, 0, 0)
    em = ArduSubEmulator(_BrokenImu(), clock=FakeClock(0.0))
    kinds = {m.get_type() for m in em.update()}
    assert {"RAW_IMU", "SCALED_IMU2", "HEARTBEAT"} <= kinds


def _strict(line: bytes) -> dict:
    def refuse(const):
        raise ValueError(f"non-standard JSON constant {const}")
    return json.loads(line, parse_constant=refuse)


def test_a_nan_velocity_sample_is_reported_invalid_in_strict_json():
    for sample in (DvlVelocitySample((NAN, 0.0, 0.0), 2.0), DvlVelocitySample((0.1, 0.0, 0.0), math.inf),
                   DvlVelocitySample((0.1, 0.0, 0.0), 2.0, fom_m_s=NAN)):
        d = _strict(encode_report(velocity_report(sample, 0.0, 1)))
        assert d["velocity_valid"] is False
    with pytest.raises(ValueError):
        encode_report({"x": NAN})


def test_a_nan_position_sample_is_not_sent_and_the_server_goes_on():
    clock = FakeClock(0.0)
    srv = DvlServer(lambda: LOCKED, lambda: DvlPositionSample((NAN, 0.0, 0.0), 0.05, (0, 0, 0), 0.0),
                    port=0, clock=clock)
    try:
        with socket.create_connection(srv.address) as c:
            assert _until(lambda: srv.n_clients == 1, srv.update)
            _ticks(srv, clock, 5, 0.2)
            data = b""
            while select.select([c], [], [], 0.1)[0]:
                data += c.recv(65536)
        lines = [_strict(line) for line in data.splitlines()]
        assert lines and all(d["type"] == "velocity" for d in lines)
        assert srv.bad_samples >= 4
    finally:
        srv.close()
