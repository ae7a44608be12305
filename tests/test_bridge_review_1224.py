"""Review 1224 of the link and the telemetry: another client's COMMAND_ACK, a TCP vehicle end that
closes, a bad signing key after the socket was bound, udpin sending to strangers, an over-long DVL
line's tail, ever-new DVL line types, SERVO_OUTPUT_RAW's port and SYS_STATUS's unknown voltage.
Each test fails on the code before the fix; nothing is timed."""

from __future__ import annotations

import math
import select
import socket
import threading

import pytest
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from firmware_bridge import ardusub as A
from firmware_bridge.errors import LinkError, LinkTimeoutError, SigningKeyError
from firmware_bridge.link import Link, LinkConfig
from firmware_bridge.telemetry import (
    DVL_OTHER_TYPES,
    MAX_DVL_IGNORED_KINDS,
    MAX_DVL_LINE_BYTES,
    MAX_DVL_TYPE_CHARS,
    DvlClient,
    DvlLineReader,
    DvlReconnect,
    ServoOutputReading,
    SysStatusReading,
    TelemetryStore,
)
from tests.fakes import mavlink as F
from tests.fakes.clock import FakeClock

GOOD_DVL = (b'{"type":"velocity","vx":9.0,"vy":0.0,"vz":0.0,"fom":0.002,"altitude":1.5,'
            b'"status":0,"velocity_valid":true,"time":100.0}')
INTERVAL = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
VEHICLE_HB = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_SUBMARINE, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                0x51, 19, 3, 3)


def _frame(msg, sysid: int = 1, compid: int = 1) -> bytes:
    return bytes(msg.pack(mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)))


def _udpin(**kw) -> tuple[Link, tuple[str, int]]:
    link = Link(LinkConfig("udpin:127.0.0.1:0", command_timeout_s=0.3, command_retries=0, **kw))
    return link, link.conn.port.getsockname()


def _settled(sock: socket.socket, timeout_s: float = 1.0) -> bool:
    """Whether ``sock`` has a datagram waiting within ``timeout_s`` (loopback: at once when sent)."""
    return bool(select.select([sock], [], [], timeout_s)[0])


# --- 1. COMMAND_ACK: the target's, addressed to us ------------------------------------------------
@pytest.mark.parametrize("foreign", [
    dict(sysid=1, compid=1, target=(255, 190)),    # the autopilot answering MAVProxy on the same port
    dict(sysid=1, compid=100, target=(255, 191)),  # another component of the vehicle
    dict(sysid=2, compid=1, target=(255, 191)),    # another vehicle
    dict(sysid=1, compid=1, target=(7, 191)),      # addressed to another system
], ids=["other-client", "other-component", "other-system", "other-target-system"])
def test_command_long_ignores_acks_that_are_not_the_targets_answer_to_us(foreign):
    link, addr = _udpin()
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            denied = mavlink2.MAVLink_command_ack_message(INTERVAL, mavlink2.MAV_RESULT_DENIED, 0, 0,
                                                          *foreign["target"])
            ours = mavlink2.MAVLink_command_ack_message(INTERVAL, mavlink2.MAV_RESULT_ACCEPTED, 0, 0, 255, 191)
            tx.sendto(_frame(denied, foreign["sysid"], foreign["compid"]), addr)  # first in the queue
            tx.sendto(_frame(ours), addr)
            assert _settled(link.conn.port)
            ack = link.command_long(INTERVAL, (30, 1e5), "SET_MESSAGE_INTERVAL")
        assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    finally:
        link.close()


def test_command_long_takes_a_mavlink1_ack_without_target_fields_from_the_target():
    link, addr = _udpin()
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for result, compid in ((mavlink1.MAV_RESULT_DENIED, 100), (mavlink1.MAV_RESULT_ACCEPTED, 1)):
                v1 = mavlink1.MAVLink_command_ack_message(INTERVAL, result)  # no target fields in MAVLink 1
                tx.sendto(bytes(v1.pack(mavlink1.MAVLink(None, srcSystem=1, srcComponent=compid))), addr)
            assert _settled(link.conn.port)
            assert link.command_long(INTERVAL, (30, 1e5), "SET_MESSAGE_INTERVAL").result == 0
    finally:
        link.close()


# --- 2. a TCP vehicle end that closes -----------------------------------------------------------
def _tcp_link_whose_peer_closed() -> tuple[Link, socket.socket]:
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    t = threading.Thread(target=lambda: srv.accept()[0].close(), daemon=True)
    t.start()
    link = Link(LinkConfig(f"tcp:127.0.0.1:{srv.getsockname()[1]}"))
    t.join(5.0)
    assert _settled(link.conn.port)  # the FIN is in: readable, and recv will say b""
    return link, srv


def test_a_closed_tcp_link_is_lost_at_once_without_a_busy_loop_or_prints(capsys):
    link, srv = _tcp_link_whose_peer_closed()
    try:
        with pytest.raises(LinkError, match="link lost") as exc:
            link.wait_heartbeat(2.0)
        assert not isinstance(exc.value, LinkTimeoutError)  # said at once, not after 2 s of spinning
        assert link.lost == "closed by the vehicle end"
        assert link.poll(0.0) == [] and link.poll(0.01) == []  # poll never raises, and waits when asked
        sent = link.stats.sent
        link.send_heartbeat()
        assert link.stats.sent == sent and link.stats.unsent == 1
        assert "EOF on TCP socket" not in capsys.readouterr().out
    finally:
        link.close()
        srv.close()


def test_a_bridge_on_a_closed_tcp_link_keeps_ticking_and_goes_quiet(capsys):
    from firmware_bridge.bridge import Bridge

    link, srv = _tcp_link_whose_peer_closed()
    try:
        with Bridge(link, lambda inp: None) as bridge:
            actions = [bridge.tick().action for _ in range(3)]  # no exception out of the 10 Hz loop
        assert link.lost and len(actions) == 3
        assert "EOF on TCP socket" not in capsys.readouterr().out
    finally:
        srv.close()


def test_the_bridge_stops_running_once_its_link_is_lost():
    """Nothing can be sent on a lost link: run() ends (aquawam run then reports it and exits 1)
    instead of ticking on in silence until --duration."""
    import time as _time

    from firmware_bridge.bridge import Bridge

    link, srv = _tcp_link_whose_peer_closed()
    try:
        with Bridge(link, lambda inp: None) as bridge:
            t0 = _time.monotonic()
            bridge.run(duration_s=30.0)
            assert link.lost and _time.monotonic() - t0 < 5.0
    finally:
        srv.close()


# --- 3. a bad signing key leaves no socket behind -----------------------------------------------
def test_a_bad_signing_key_leaves_the_port_free(tmp_path):
    key = tmp_path / "short.key"
    key.write_bytes(b"short")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with pytest.raises(SigningKeyError) as exc:
        Link(LinkConfig(f"udpin:127.0.0.1:{port}", signing_key_path=str(key)))
    assert exc.value is not None  # the traceback (and any Link in it) is still alive here
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as again:  # no SO_REUSEADDR: EADDRINUSE if leaked
        again.bind(("127.0.0.1", port))


# --- udpin: sends go to the vehicle's address only ------------------------------------------------
def test_udpin_sends_only_to_where_the_vehicle_heartbeat_came_from():
    link, addr = _udpin()
    stranger, vehicle, moved = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3))
    for s in (stranger, vehicle, moved):
        s.bind(("127.0.0.1", 0))
    try:
        stranger.sendto(_frame(F.gcs_heartbeat(), 255, 190), addr)  # a tool that says hello first
        assert _settled(link.conn.port)
        link.poll(0.0)
        link.send_heartbeat()
        assert not _settled(stranger, 0.2)  # before the vehicle is heard: nobody

        vehicle.sendto(_frame(VEHICLE_HB), addr)
        stranger.sendto(_frame(VEHICLE_HB, 1, 100), addr)  # another component's heartbeat moves nothing
        stranger.sendto(_frame(F.gcs_heartbeat(), 255, 190), addr)
        assert _settled(link.conn.port)
        while link.poll(0.2):
            pass
        assert link.vehicle_address == vehicle.getsockname()
        link.send_heartbeat()
        assert _settled(vehicle) and not _settled(stranger, 0.2)

        moved.sendto(_frame(VEHICLE_HB), addr)  # the router restarted on another port
        assert _settled(link.conn.port)
        link.poll(0.0)
        link.send_heartbeat()
        assert _settled(moved) and link.vehicle_address == moved.getsockname()
    finally:
        for s in (stranger, vehicle, moved):
            s.close()
        link.close()


# --- 4, 5. the DVL reader: an over-long line's tail, ever-new line types ---------------------------
def test_the_tail_of_an_over_long_dvl_line_is_not_a_report():
    r = DvlLineReader(FakeClock())
    assert r.feed(b"#" * (MAX_DVL_LINE_BYTES + 1)) == []  # the start of one line, no newline yet
    assert r.feed(b"#" * 100) == []                        # more of it
    assert r.feed(GOOD_DVL + b"\n") == [] and r.malformed == 1  # its end: still the same line
    assert [x.velocity_body_m_s for x in r.feed(GOOD_DVL + b"\n")] == [(9.0, 0.0, 0.0)]  # the next line
    r.feed(b"#" * (MAX_DVL_LINE_BYTES + 1))
    r.reset()  # a new connection starts a new stream: its first line counts
    assert len(r.feed(GOOD_DVL + b"\n")) == 1


def test_ignored_dvl_types_are_tracked_up_to_a_bound_then_bucketed():
    r = DvlLineReader(FakeClock())
    r.feed(b"".join(b'{"type":"t%04d%s"}\n' % (i, b"x" * 200) for i in range(200)))
    assert len(r.ignored) == MAX_DVL_IGNORED_KINDS + 1 and sum(r.ignored.values()) == 200
    assert r.ignored[DVL_OTHER_TYPES] == 200 - MAX_DVL_IGNORED_KINDS
    assert all(len(k) <= MAX_DVL_TYPE_CHARS for k in r.ignored if k != DVL_OTHER_TYPES)
    r.feed(b'{"type":"t0003%s"}\n' % (b"x" * 200))  # a tracked type is still counted as itself
    assert r.ignored["t0003" + "x" * (MAX_DVL_TYPE_CHARS - 5)] == 2


def test_dvl_client_announces_each_tracked_type_once_and_the_rest_once():
    clock = FakeClock()
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    client = DvlClient(*listener.getsockname(), clock=clock, reconnect=DvlReconnect(silence_timeout_s=100.0))
    peer = listener.accept()[0]
    try:
        lines = b"".join(b'{"type":"t%04d"}\n' % i for i in range(60))
        for _ in range(2):
            peer.sendall(lines)
        for _ in range(200):  # bounded: until all lines are in, however TCP cut them
            select.select([client._sock], [], [], 0.05)
            client.poll()
            clock.advance(0.05)
            if sum(client.reader.ignored.values()) == 120:
                break
        texts = [e.text for e in client.events]
        assert len(texts) == MAX_DVL_IGNORED_KINDS + 1 and len(set(texts)) == len(texts)
        assert f"DVL: over {MAX_DVL_IGNORED_KINDS} line types ignored" in texts
        assert all(len(f"AQW {t}") <= 50 for t in texts)
    finally:
        client.close(), peer.close(), listener.close()


# --- 6, 7. SERVO_OUTPUT_RAW's port, SYS_STATUS's unknown voltage -----------------------------------
def test_servo_outputs_of_port_1_do_not_overwrite_servos_1_to_16():
    store = TelemetryStore(FakeClock())
    port0 = mavlink2.MAVLink_servo_output_raw_message(0, 0, *([1500] * 8), *([1100] * 8))
    port1 = mavlink2.MAVLink_servo_output_raw_message(0, 1, *([1900] * 8), *([1900] * 8))
    assert store.ingest(F.as_from(port0, A.VEHICLE_SYSID, 1)) is not None
    assert store.ingest(F.as_from(port1, A.VEHICLE_SYSID, 1)) is None
    assert store.latest(ServoOutputReading).pwm_us == (1500,) * 8 + (1100,) * 8


def test_unknown_battery_voltage_is_nan_not_65_volts():
    store = TelemetryStore(FakeClock())
    sensors = 0
    msg = mavlink2.MAVLink_sys_status_message(sensors, sensors, sensors, 0, 65535, -1, -1, 0, 3, 0, 0, 0, 0)
    r = store.ingest(F.as_from(msg, A.VEHICLE_SYSID, 1))
    assert isinstance(r, SysStatusReading) and math.isnan(r.voltage_v) and r.comm_errors == 3
    msg.voltage_battery = 16_000
    assert store.ingest(F.as_from(msg, A.VEHICLE_SYSID, 1)).voltage_v == pytest.approx(16.0)
