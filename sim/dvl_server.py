"""A Water Linked A50 as the companion sees it: newline-delimited JSON on TCP (default 16171).

Two report types (A50 JSON protocol, ``format: json_v3.1``): ``velocity`` (body-frame vx, vy, vz in
m/s, fom, covariance, altitude, velocity_valid, status, time, transducers, time_of_validity and
time_of_transmission in Unix-epoch µs) and ``position_local`` (dead-reckoned x, y, z in m, std,
roll/pitch/yaw in degrees). Readings come from callables the physics side provides; with no bottom
lock, or a non-finite reading, a report says ``velocity_valid: false``. Clients' command lines
(``get_config``, ``set_config``, ``reset_dead_reckoning``, ``calibrate_gyro``) get a ``response``.
"""

from __future__ import annotations

import json
import math
import socket
import time
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Callable

import numpy as np

from firmware_bridge.ardusub import DVL_TCP_PORT
from sim.schedule import next_due

BEAM_TILT_RAD = math.radians(22.5)  #: A50 transducers point 22.5° off the vertical
BEAM_AZIMUTHS_RAD = tuple(math.radians(a) for a in (45.0, 135.0, 225.0, 315.0))
FORMAT = "json_v3.1"
#: a lock-step clock's whole ticks stay on schedule (0.1 + 0.1 + 0.1 > 0.3 in floating point)
_DUE_TOLERANCE_S = 1e-6
MAX_CLIENTS = 8  #: connections served at once; one more is closed as soon as it is accepted
MAX_ACCEPTS_PER_UPDATE = 16  #: a connect storm cannot hold one tick
MAX_COMMAND_LINE_BYTES = 1024  #: an A50 command is under 200 bytes; a longer line drops the client
MAX_RX_BYTES_PER_UPDATE = 8192  #: more from one client in one tick is a flood: dropped
MAX_COMMANDS_PER_UPDATE = 16  #: likewise in commands (each gets a response line back)


@dataclass(frozen=True)
class DvlConfig:
    """What ``get_config`` reports and ``set_config`` changes (A50 names, defaults and units:
    ``speed_of_sound`` m/s, ``mounting_rotation_offset`` degrees). Stored and echoed only: the
    simulated pings do not depend on them."""

    speed_of_sound: float = 1475.0
    acoustic_enabled: bool = True
    dark_mode_enabled: bool = False
    mounting_rotation_offset: float = 0.0
    range_mode: str = "auto"
    periodic_cycling_enabled: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type == "bool" and not isinstance(v, bool):
                raise ValueError(f"{f.name} must be true or false, found {v!r}")
            if f.type == "float" and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
                raise ValueError(f"{f.name} must be a finite number, found {v!r}")
        if not 1000.0 <= self.speed_of_sound <= 2000.0:  # water is ~1400-1600 m/s
            raise ValueError(f"speed_of_sound must be in [1000, 2000] m/s, found {self.speed_of_sound}")
        if not -360.0 <= self.mounting_rotation_offset <= 360.0:
            raise ValueError(f"mounting_rotation_offset must be in [-360, 360] degrees, found "
                             f"{self.mounting_rotation_offset}")
        if not isinstance(self.range_mode, str) or not 0 < len(self.range_mode) <= 32:
            raise ValueError(f"range_mode must be a short string ('auto' or a range), found {self.range_mode!r}")


@dataclass(frozen=True)
class DvlVelocitySample:
    """One velocity ping. ``velocity_body_m_s`` (3,) FRD or None without bottom lock;
    ``time_of_validity_us``: the ping's time in Unix-epoch µs (the base of the server's
    ``epoch_us``), None: unknown, the report's time of transmission stands in."""

    velocity_body_m_s: tuple[float, float, float] | None
    altitude_m: float | None
    fom_m_s: float = 0.002
    time_of_validity_us: int | None = None
    status: int = 0  #: 0 normal, 1 operational issue (A50 meaning)


@dataclass(frozen=True)
class DvlPositionSample:
    """Dead-reckoned position (m, DVL frame at reset) and orientation (rad)."""

    position_m: tuple[float, float, float]
    std_m: float
    attitude_rad: tuple[float, float, float]
    ts_s: float
    status: int = 0


def _beam_units() -> np.ndarray:
    s, c = math.sin(BEAM_TILT_RAD), math.cos(BEAM_TILT_RAD)
    return np.array([[s * math.cos(a), s * math.sin(a), c] for a in BEAM_AZIMUTHS_RAD])


_BEAMS = _beam_units()


def _finite(*values: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def velocity_report(sample: DvlVelocitySample, dt_ms: float, now_us: int) -> dict:
    """A50 ``velocity`` report as a dict (``dt_ms``: time since the previous velocity report;
    ``now_us``: time of transmission, Unix-epoch µs). A non-finite velocity, altitude or figure of
    merit is no measurement: reported invalid, as an A50 does, never as JSON's non-standard NaN."""
    valid = (sample.velocity_body_m_s is not None and sample.altitude_m is not None
             and _finite(*sample.velocity_body_m_s, sample.altitude_m, sample.fom_m_s))
    v = np.array(sample.velocity_body_m_s if valid else (0.0, 0.0, 0.0), dtype=float)
    alt = float(sample.altitude_m) if valid else -1.0
    var = sample.fom_m_s**2 if valid else 0.0
    transducers = [
        {
            "id": i,
            "velocity": float(_BEAMS[i] @ v) if valid else 0.0,
            "distance": alt / math.cos(BEAM_TILT_RAD) if valid else -1.0,
            "rssi": -40.0 if valid else -100.0,
            "nsd": -90.0,
            "beam_valid": bool(valid),
        }
        for i in range(4)
    ]
    return {
        "time": float(dt_ms),
        "vx": float(v[0]),
        "vy": float(v[1]),
        "vz": float(v[2]),
        "fom": float(sample.fom_m_s) if valid else 10.0,
        "covariance": [[var if r == c else 0.0 for c in range(3)] for r in range(3)],
        "altitude": alt,
        "transducers": transducers,
        "velocity_valid": bool(valid),
        "status": int(sample.status),
        "time_of_validity": int(now_us if sample.time_of_validity_us is None else sample.time_of_validity_us),
        "time_of_transmission": int(now_us),
        "format": FORMAT,
        "type": "velocity",
    }


def position_report(sample: DvlPositionSample) -> dict:
    """A50 ``position_local`` report as a dict (angles in degrees, as the A50 sends them)."""
    x, y, z = (float(a) for a in sample.position_m)
    roll, pitch, yaw = (math.degrees(a) for a in sample.attitude_rad)
    return {
        "ts": float(sample.ts_s),
        "x": x,
        "y": y,
        "z": z,
        "std": float(sample.std_m),
        "roll": roll,
        "pitch": pitch,
        "yaw": yaw,
        "type": "position_local",
        "status": int(sample.status),
        "format": FORMAT,
    }


def encode_report(report: dict) -> bytes:
    """One report → one line (UTF-8 JSON + ``\\n``). Raises ValueError for a NaN or infinity, which
    strict JSON parsers refuse."""
    return (json.dumps(report, separators=(",", ":"), allow_nan=False) + "\n").encode()


def response(command: Any, success: bool, error_message: str = "", result: Any = None) -> dict:
    """An A50 ``response`` line (the answer to one command) as a dict."""
    return {"response_to": command, "success": bool(success), "error_message": error_message,
            "result": result, "format": FORMAT, "type": "response"}


class DvlServer:
    """TCP server that streams A50 reports to every connected client and answers its commands.

    Call :meth:`update` from the SITL loop; it accepts clients (at most :data:`MAX_CLIENTS`), reads
    and answers their command lines, and sends what is due. A client whose socket fails, that
    closes, floods or falls behind is dropped, never waited for; an ``accept`` the OS refuses (out
    of descriptors, a connection aborted) is counted in :attr:`accept_errors` and retried next
    tick. :meth:`stop` / :meth:`start` are an A50 reboot (connections closed, then refused until it
    is back on the same port); :meth:`drop_clients` closes the connections but keeps listening.

    Times on the wire are Unix-epoch µs, as an A50's: ``epoch_us`` is the Unix time of the clock's
    value at construction (default: the wall clock now), so a lock-step SITL's reports carry
    ``epoch_us`` + sim time, as do its samples' ``time_of_validity_us``. Time of validity never
    goes backwards and time of transmission is never before it.
    """

    def __init__(
        self,
        velocity: Callable[[], DvlVelocitySample],
        position: Callable[[], DvlPositionSample] | None = None,
        host: str = "127.0.0.1",
        port: int = DVL_TCP_PORT,
        velocity_rate_hz: float = 8.0,
        position_rate_hz: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
        epoch_us: int | None = None,
    ) -> None:
        for name, rate in (("velocity_rate_hz", velocity_rate_hz), ("position_rate_hz", position_rate_hz)):
            if not (math.isfinite(rate) and rate > 0):  # NaN would never come due, inf every poll
                raise ValueError(f"{name} must be finite and > 0, found {rate}")
        self._velocity, self._position, self._clock = velocity, position, clock
        self._sock: socket.socket | None = None
        self._clients: list[socket.socket] = []
        self._rx: dict[socket.socket, bytearray] = {}
        self._bind = (host, port)
        self.config = DvlConfig()
        self.accept_errors = 0  #: accept() calls the OS refused (EMFILE, ENFILE, ECONNABORTED, ...)
        self.refused_clients = 0  #: connections closed at once: MAX_CLIENTS were connected
        self.dropped_clients = 0  #: clients dropped (closed, failed, flooding, too slow, over-long line)
        self.commands = 0  #: command lines answered
        self.bad_samples = 0  #: position samples not sent: a non-finite value
        self._dr_origin = (0.0, 0.0, 0.0)  #: dead-reckoning position at the last reset_dead_reckoning
        self.start()
        self._v_period, self._p_period = 1.0 / velocity_rate_hz, 1.0 / position_rate_hz
        self._t0 = clock()
        self.epoch_us = time.time_ns() // 1000 if epoch_us is None else int(epoch_us)
        self._next_v = self._next_p = self._t0
        self._last_v: float | None = None
        self._last_validity_us = -1

    def start(self) -> None:
        """Listen (again) on the same address: the first start fixes an ephemeral port."""
        if self._sock is not None:
            return
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        # TCP: lets a restart rebind while old connections sit in TIME_WAIT; a live listener
        # still holds the port (EADDRINUSE), unlike SO_REUSEADDR on UDP
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(self._bind)
            sock.listen(4)
        except BaseException:
            sock.close()
            raise
        sock.setblocking(False)
        self._sock, self._bind = sock, sock.getsockname()

    def stop(self) -> None:
        """Close every connection and stop listening (connections are refused until :meth:`start`)."""
        self.drop_clients()
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def drop_clients(self) -> None:
        for c in self._clients:
            c.close()
        self._clients.clear()
        self._rx.clear()

    @property
    def running(self) -> bool:
        return self._sock is not None

    @property
    def address(self) -> tuple[str, int]:
        return self._bind

    @property
    def n_clients(self) -> int:
        return len(self._clients)

    def time_us(self, now_s: float) -> int:
        """The clock's ``now_s`` in Unix-epoch µs (the base of every time on the wire)."""
        return self.epoch_us + int(round((now_s - self._t0) * 1e6))

    def _drop(self, c: socket.socket) -> None:
        if c in self._clients:
            self._clients.remove(c)
            self.dropped_clients += 1
        self._rx.pop(c, None)
        c.close()

    def _accept(self) -> None:
        for _ in range(MAX_ACCEPTS_PER_UPDATE):
            if self._sock is None:
                return
            try:
                conn, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # EMFILE, ENFILE, ECONNABORTED...: the SITL goes on; retried next tick
                self.accept_errors += 1
                return
            if len(self._clients) >= MAX_CLIENTS:
                self.refused_clients += 1
                conn.close()
                continue
            try:
                conn.setblocking(False)
                # Nagle would hold a report until the previous one is ACKed (delayed ACK: ~40 ms)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:  # reset between accept and here
                conn.close()
                continue
            self._clients.append(conn)
            self._rx[conn] = bytearray()

    def _send(self, c: socket.socket, line: bytes) -> bool:
        """One whole line to ``c``, or ``c`` is dropped (a partial line would corrupt the stream)."""
        try:
            sent = c.send(line)
        except OSError:  # BlockingIOError included: a full send buffer is a client too slow
            sent = -1
        if sent != len(line):
            self._drop(c)
            return False
        return True

    def broadcast(self, line: bytes) -> int:
        """Send one line to every client; returns how many received it whole."""
        return sum(self._send(c, line) for c in list(self._clients))

    # --- commands ---------------------------------------------------------------------------------
    def _read_commands(self) -> None:
        """Answer the complete command lines each client has sent (never blocks)."""
        for c in list(self._clients):
            try:
                data = c.recv(MAX_RX_BYTES_PER_UPDATE + 1)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                self._drop(c)
                continue
            if not data or len(data) > MAX_RX_BYTES_PER_UPDATE:  # closed by the client, or a flood
                self._drop(c)
                continue
            buf = self._rx[c]
            buf.extend(data)
            lines = buf.split(b"\n")
            buf[:] = lines.pop()  # the unfinished line
            if len(buf) > MAX_COMMAND_LINE_BYTES or len(lines) > MAX_COMMANDS_PER_UPDATE or any(
                    len(line) > MAX_COMMAND_LINE_BYTES for line in lines):
                self._drop(c)
                continue
            for line in lines:
                if line.strip() and not self._send(c, encode_report(self.answer(bytes(line)))):
                    break

    def answer(self, line: bytes) -> dict:
        """The ``response`` to one command line (A50 TCP JSON commands)."""
        self.commands += 1
        try:
            d = json.loads(line)
        except (UnicodeDecodeError, ValueError, RecursionError):
            return response(None, False, "command is not JSON")
        name = d.get("command") if isinstance(d, dict) else None
        if not isinstance(name, str):
            return response(None, False, 'expected {"command": NAME, ...}')
        if name == "get_config":
            return response(name, True, result=asdict(self.config))
        if name == "set_config":
            params = d.get("parameters")
            if not isinstance(params, dict) or not params:
                return response(name, False, 'set_config needs "parameters": {NAME: VALUE, ...}')
            unknown = sorted(str(k)[:40] for k in params if k not in {f.name for f in fields(DvlConfig)})
            if unknown:
                return response(name, False, f"unknown parameter {', '.join(unknown)}")
            try:
                self.config = replace(self.config, **params)
            except ValueError as exc:
                return response(name, False, str(exc))
            return response(name, True, result={k: getattr(self.config, k) for k in params})
        if name == "reset_dead_reckoning":
            if self._position is not None:
                origin = tuple(float(a) for a in self._position().position_m)
                if not _finite(*origin):
                    return response(name, False, "no dead-reckoning position to reset from")
                self._dr_origin = origin
            return response(name, True)
        if name == "calibrate_gyro":
            return response(name, True)
        return response(name[:40], False, f"unknown command {name[:40]!r}")

    # --- reports ----------------------------------------------------------------------------------
    def _velocity_line(self, now: float, dt_ms: float) -> bytes:
        sample = self._velocity()
        now_us = self.time_us(now)
        tov = now_us if sample.time_of_validity_us is None else int(sample.time_of_validity_us)
        tov = max(tov, self._last_validity_us)  # an A50's pings are in order
        self._last_validity_us = tov
        return encode_report(velocity_report(replace(sample, time_of_validity_us=tov), dt_ms, max(now_us, tov)))

    def _position_line(self) -> bytes | None:
        sample = self._position()  # type: ignore[misc]
        rel = tuple(float(a) - o for a, o in zip(sample.position_m, self._dr_origin))
        try:
            return encode_report(position_report(replace(sample, position_m=rel)))  # type: ignore[arg-type]
        except ValueError:  # NaN or infinity: no JSON an A50 would send
            self.bad_samples += 1
            return None

    def update(self) -> int:
        """Accept clients, answer their commands and send due reports; returns how many reports
        reached a client (the schedule runs on while nobody listens or the server is stopped, so
        nothing bursts later)."""
        self._accept()
        self._read_commands()
        now, n = self._clock(), 0
        if now >= self._next_v - _DUE_TOLERANCE_S:
            dt_ms = 0.0 if self._last_v is None else (now - self._last_v) * 1000.0
            if self._clients:
                n += self.broadcast(self._velocity_line(now, dt_ms)) > 0
            self._last_v, self._next_v = now, next_due(self._next_v, self._v_period, now)
        if self._position is not None and now >= self._next_p - _DUE_TOLERANCE_S:
            if self._clients:
                line = self._position_line()
                n += line is not None and self.broadcast(line) > 0
            self._next_p = next_due(self._next_p, self._p_period, now)
        return n

    def close(self) -> None:
        self.stop()
