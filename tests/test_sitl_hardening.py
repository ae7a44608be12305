"""The SITL against bad input and bad networks: non-finite command parameters, a ground station on
another machine or named by host name, stalls, a port that is taken, and bad CLI/config values."""

from __future__ import annotations

import argparse
import errno
import gc
import math
import signal
import socket
import time
import warnings

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from firmware_bridge import ardusub as A
from sim import sitl as sitl_cli
from sim.ardusub_emulator import ArduSubEmulator, EmulatorConfig
from sim.dvl_server import DvlServer, DvlVelocitySample
from sim.mavlink_transport import MavlinkCodec, UdpEndpoint, local_host_for
from sim.schedule import next_due
from sim.sitl_server import SitlConfig
from tests.fakes import mavlink as F
from tests.fakes.clock import FakeClock
from tests.fakes.sitl_world import make_sitl
from tests.fakes.vehicle import FakeVehicle

NAN, INF = math.nan, math.inf
ATTITUDE = mavlink2.MAVLINK_MSG_ID_ATTITUDE
#: documentation addresses (RFC 5737): never this machine, and nothing is sent to them here
REMOTE_GCS = ("203.0.113.1", 14550)


def _emulator():
    clock = FakeClock()
    return ArduSubEmulator(FakeVehicle(), EmulatorConfig(), clock), clock


def _free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _bindable(port: int) -> bool:
    """Whether a plain UDP socket (no SO_REUSEADDR) can take ``port`` on loopback now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


def _drain(sock: socket.socket, timeout_s: float = 0.2) -> list[bytes]:
    sock.settimeout(timeout_s)
    out = []
    try:
        while True:
            out.append(sock.recvfrom(65535)[0])
    except socket.timeout:
        return out


# --- 1. non-finite COMMAND_LONG parameters ------------------------------------------------------
@pytest.mark.parametrize("cmd, params", [
    (mavlink2.MAV_CMD_DO_SET_MODE, (NAN, A.MODES["MANUAL"])),
    (mavlink2.MAV_CMD_DO_SET_MODE, (1, NAN)),
    (mavlink2.MAV_CMD_DO_SET_MODE, (1, INF)),
    (mavlink2.MAV_CMD_DO_SET_MODE, (1, 1e30)),
    (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (NAN, 1e5)),
    (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (-INF, 1e5)),
    (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (ATTITUDE, NAN)),
    (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (ATTITUDE, INF)),
    (mavlink2.MAV_CMD_REQUEST_MESSAGE, (NAN,)),
    (mavlink2.MAV_CMD_REQUEST_MESSAGE, (1e30,)),
    (mavlink2.MAV_CMD_DO_SET_SERVO, (NAN, 1500)),
    (mavlink2.MAV_CMD_DO_SET_SERVO, (9, INF)),
    (mavlink2.MAV_CMD_DO_SET_SERVO, (9, NAN)),
    (mavlink2.MAV_CMD_DO_SET_SERVO, (9, -1e30)),
])
def test_non_finite_or_unrepresentable_command_params_are_denied(cmd, params):
    emu, _ = _emulator()
    before = (emu.mode, emu.servo_pwm().tolist(), emu.message_interval_s(ATTITUDE))
    replies = emu.handle(F.as_from(F.command(cmd, *params)))  # through a real pack/decode
    assert [(r.get_type(), r.command, r.result) for r in replies] == [
        ("COMMAND_ACK", cmd, mavlink2.MAV_RESULT_DENIED)]
    assert (emu.mode, emu.servo_pwm().tolist(), emu.message_interval_s(ATTITUDE)) == before


def test_nan_message_interval_is_refused_and_the_stream_keeps_its_rate():
    emu, clock = _emulator()
    emu.handle(F.as_from(F.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, ATTITUDE, NAN)))
    assert emu.message_interval_s(ATTITUDE) == pytest.approx(0.1)
    n = 0
    for _ in range(50):  # 5 s at the default 10 Hz
        n += sum(m.get_type() == "ATTITUDE" for m in emu.update())
        clock.advance(0.1)
    assert n == 50


def test_sitl_answers_a_nan_command_on_the_wire_and_keeps_serving():
    gcs = MavlinkCodec(A.GCS_SYSID, 190)
    with make_sitl() as sitl, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.sendto(gcs.encode(F.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, NAN)), sitl.companion.address)
        time.sleep(0.05)
        sitl.advance(0.1)  # raised ValueError out of pump() before
        msgs = [m for d in _drain(s) for m in gcs.decode(d)]
        acks = [m for m in msgs if m.get_type() == "COMMAND_ACK"]
        assert [(a.command, a.result) for a in acks] == [
            (mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAV_RESULT_DENIED)]
        assert any(m.get_type() == "HEARTBEAT" for m in msgs)


# --- 2. a ground station on another machine -----------------------------------------------------
def test_gcs_socket_binds_every_interface_for_a_remote_ground_station():
    with make_sitl(gcs_peer=REMOTE_GCS) as sitl:  # constructed only: nothing is sent
        assert sitl.gcs.address[0] == "0.0.0.0" and sitl.gcs.peer == REMOTE_GCS
    with make_sitl(gcs_peer=("127.0.0.1", _free_port())) as sitl:
        assert sitl.gcs.address[0] == "127.0.0.1"  # a local GCS keeps the port off the network


def test_gcs_bind_host_follows_the_peer_and_the_configured_host():
    assert local_host_for("192.168.2.1") == "0.0.0.0"
    assert local_host_for("192.168.2.1", "192.168.2.2") == "192.168.2.2"
    assert local_host_for("192.168.2.1", "0.0.0.0") == "0.0.0.0"
    assert local_host_for("192.168.2.1", "localhost") == "0.0.0.0"  # a loopback name is loopback
    assert local_host_for("127.0.0.1", "192.168.2.2") == "127.0.0.1"


def test_a_send_the_os_refuses_is_counted_and_never_raises():
    ep = UdpEndpoint("gcs", MavlinkCodec(1, 1), bind=("127.0.0.1", 0), peer=REMOTE_GCS)
    try:  # loopback source, remote destination: Linux refuses it (EINVAL) before anything leaves
        ep.send(F.gcs_heartbeat())
        ep.send(F.gcs_heartbeat())
        assert ep.send_errors == 2
    finally:
        ep.close()


def _local_interface_address() -> str | None:
    """This machine's address on its default route (connect() on UDP sends nothing), or None."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))
        except OSError:
            return None
        host = s.getsockname()[0]
    return None if host.startswith("127.") or host == "0.0.0.0" else host


def test_a_ground_station_on_a_non_loopback_address_receives_the_heartbeat():
    host = _local_interface_address()
    if host is None:
        pytest.skip("no non-loopback IPv4 interface")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as qgc:
        qgc.bind((host, 0))
        with make_sitl(gcs_peer=qgc.getsockname()) as sitl:
            sitl.advance(0.01)
            msgs = [m for d in _drain(qgc) for m in MavlinkCodec(A.GCS_SYSID, 190).decode(d)]
            assert any(m.get_type() == "HEARTBEAT" for m in msgs) and sitl.gcs.send_errors == 0


# --- 3. a ground station named by host name -----------------------------------------------------
def test_a_ground_station_named_by_host_name_gets_each_message_once():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as qgc:
        qgc.bind(("127.0.0.1", 0))
        port = qgc.getsockname()[1]
        ep = UdpEndpoint("gcs", MavlinkCodec(1, 1), peer=sitl_cli._host_port(f"localhost:{port}"))
        try:
            assert ep.peer == ("127.0.0.1", port)
            qgc.sendto(MavlinkCodec(A.GCS_SYSID, 190).encode(F.gcs_heartbeat()), ep.address)
            time.sleep(0.05)
            assert len(ep.receive()) == 1 and ep.clients == []  # the reply is the peer, not a new client
            ep.send(F.gcs_heartbeat())
            assert len(_drain(qgc)) == 1
        finally:
            ep.close()


# --- 4. streams after a stall -------------------------------------------------------------------
def test_next_due_keeps_the_schedule_and_restarts_it_after_a_stall():
    assert next_due(1.0, 0.1, 1.0) == pytest.approx(1.1)
    assert next_due(1.0, 0.1, 1.05) == pytest.approx(1.1)  # late within a period: on schedule
    assert next_due(1.0, 0.1, 2.5) == pytest.approx(2.6)  # a stall: a whole period from now


def test_emulator_streams_send_once_after_a_stall_then_keep_their_period():
    emu, clock = _emulator()

    def counts():
        out = [m.get_type() for m in emu.update()]
        return out.count("HEARTBEAT"), out.count("ATTITUDE")

    assert counts() == (1, 1)
    clock.advance(2.5)  # the loop stalled
    assert counts() == (1, 1)
    clock.advance(0.005)
    assert counts() == (0, 0)  # was (1, 1): everything twice in a row
    clock.advance(0.095)
    assert counts() == (0, 1)
    clock.advance(0.9)
    assert counts() == (1, 1)


def test_dvl_reports_send_once_after_a_stall():
    clock = FakeClock(0.0)
    srv = DvlServer(lambda: DvlVelocitySample((0.1, 0.0, 0.0), 2.0), None, "127.0.0.1", 0,
                    velocity_rate_hz=10, clock=clock)
    try:
        with socket.create_connection(srv.address):
            sent = []
            for t in (0.0, 0.1, 0.2, 0.5, 0.505, 0.51, 0.6):  # a 0.3 s stall after 0.2
                clock.now_s = t
                sent.append(srv.update())
            assert sent == [1, 1, 1, 1, 0, 0, 1]
    finally:
        srv.close()


# --- 5. a failed start ----------------------------------------------------------------------------
def test_a_failed_start_frees_the_ports_it_had_opened():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = _free_port()
        gc.collect()  # what earlier tests left behind is not this test's leak
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ResourceWarning)
            try:
                make_sitl(companion_bind=("127.0.0.1", port), gcs_peer=("127.0.0.1", _free_port()),
                          dvl_bind=busy.getsockname())
            except OSError as exc:
                assert exc.errno == errno.EADDRINUSE
            else:
                pytest.fail("the SITL started on a DVL port that is taken")
            assert _bindable(port)  # at once, not only after garbage collection
            gc.collect()
        assert not [w for w in caught if issubclass(w.category, ResourceWarning)]


# --- 6. a second SITL on the same port ----------------------------------------------------------
def test_a_second_sitl_cannot_take_the_companion_port():
    with make_sitl() as first:
        with pytest.raises(OSError) as exc:
            make_sitl(companion_bind=first.companion.address)
        assert exc.value.errno == errno.EADDRINUSE


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    sitl_cli.add_arguments(p)
    return p.parse_args(list(argv))


def test_cli_reports_a_taken_companion_port(monkeypatch, caplog):
    monkeypatch.setattr(signal, "signal", lambda *_: None)  # run() must not keep its SIGTERM handler
    holder = UdpEndpoint("companion", MavlinkCodec(1, 1), bind=("127.0.0.1", 0))
    try:
        args = _args("--gcs", "none", "--companion-port", str(holder.address[1]), "--dvl-port", "0",
                     "--duration", "0.2")  # bounded, should it start anyway
        assert sitl_cli.run(args) == 1
        assert "cannot open a port" in caplog.text
    finally:
        holder.close()


# --- 7. CLI and config errors -------------------------------------------------------------------
@pytest.mark.parametrize("gcs", ["qgc-host", "qgc-host:", "qgc-host:port", "127.0.0.1:0", "127.0.0.1:70000"])
def test_cli_gcs_without_a_usable_port_exits_2_with_one_line(gcs, monkeypatch, caplog):
    monkeypatch.setattr(signal, "signal", lambda *_: None)
    args = _args("--gcs", gcs, "--companion-port", "0", "--dvl-port", "0", "--duration", "0.2")
    assert sitl_cli.run(args) == 2
    errors = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert len(errors) == 1 and "expected HOST:PORT" in errors[0] and repr(gcs) in errors[0]


def test_cli_gcs_host_that_does_not_resolve_exits_2(monkeypatch, caplog):
    def no_such_host(*_args, **_kw):
        raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")

    monkeypatch.setattr(signal, "signal", lambda *_: None)
    monkeypatch.setattr(socket, "getaddrinfo", no_such_host)
    args = _args("--gcs", "qgc-host:14550", "--companion-port", "0", "--dvl-port", "0", "--duration", "0.2")
    assert sitl_cli.run(args) == 2
    assert "cannot resolve the ground station qgc-host:14550" in caplog.text


@pytest.mark.parametrize("tick_s", [0.0, -0.01, NAN, INF, 0.2, 0.03])
def test_sitl_config_rejects_a_tick_that_does_not_divide_the_step(tick_s):
    with pytest.raises(ValueError, match="tick_s must divide"):
        SitlConfig(tick_s=tick_s)


@pytest.mark.parametrize("field, value", [
    ("companion_bind", ("127.0.0.1", 70000)), ("dvl_bind", ("127.0.0.1", -1)), ("gcs_peer", ("127.0.0.1", 65536)),
])
def test_sitl_config_rejects_a_port_out_of_range(field, value):
    with pytest.raises(ValueError, match=f"{field} port"):
        SitlConfig(**{field: value})


def test_sitl_config_rejects_a_nan_camera_rate():
    with pytest.raises(ValueError, match="camera_hz"):
        SitlConfig(camera_hz=NAN)
