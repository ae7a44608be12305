"""A Water Linked A50 as the companion sees it: newline-delimited JSON on TCP (default 16171).

Two report types (A50 JSON protocol, ``format: json_v3.1``): ``velocity`` (body-frame vx, vy, vz in
m/s, fom, covariance, altitude, velocity_valid, status, time, transducers) and ``position_local``
(dead-reckoned x, y, z in m, std, roll/pitch/yaw in degrees). Readings come from callables the
physics side provides; with no bottom lock a report says ``velocity_valid: false``.
"""

from __future__ import annotations

import json
import math
import select
import socket
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from firmware_bridge.ardusub import DVL_TCP_PORT
from sim.schedule import next_due

BEAM_TILT_RAD = math.radians(22.5)  #: A50 transducers point 22.5° off the vertical
BEAM_AZIMUTHS_RAD = tuple(math.radians(a) for a in (45.0, 135.0, 225.0, 315.0))
FORMAT = "json_v3.1"
#: a lock-step clock's whole ticks stay on schedule (0.1 + 0.1 + 0.1 > 0.3 in floating point)
_DUE_TOLERANCE_S = 1e-6


@dataclass(frozen=True)
class DvlVelocitySample:
    """One velocity ping. ``velocity_body_m_s`` (3,) FRD or None without bottom lock."""

    velocity_body_m_s: tuple[float, float, float] | None
    altitude_m: float | None
    fom_m_s: float = 0.002
    time_of_validity_us: int = 0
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


def velocity_report(sample: DvlVelocitySample, dt_ms: float, now_us: int) -> dict:
    """A50 ``velocity`` report as a dict (``dt_ms``: time since the previous velocity report)."""
    valid = sample.velocity_body_m_s is not None and sample.altitude_m is not None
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
        "time_of_validity": int(sample.time_of_validity_us or now_us),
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
    """One report → one line (UTF-8 JSON + ``\\n``)."""
    return (json.dumps(report, separators=(",", ":")) + "\n").encode()


class DvlServer:
    """TCP server that streams A50 reports to every connected client.

    Call :meth:`update` from the SITL loop; it accepts clients and sends what is due. A client
    whose socket fails or falls behind is dropped, never waited for. :meth:`stop` / :meth:`start`
    are an A50 reboot (connections closed, then refused until it is back on the same port);
    :meth:`drop_clients` closes the connections but keeps listening.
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
    ) -> None:
        if velocity_rate_hz <= 0 or position_rate_hz <= 0:
            raise ValueError(f"rates must be > 0, found {velocity_rate_hz}, {position_rate_hz}")
        self._velocity, self._position, self._clock = velocity, position, clock
        self._sock: socket.socket | None = None
        self._clients: list[socket.socket] = []
        self._bind = (host, port)
        self.start()
        self._v_period, self._p_period = 1.0 / velocity_rate_hz, 1.0 / position_rate_hz
        self._next_v = self._next_p = clock()
        self._last_v: float | None = None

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

    @property
    def running(self) -> bool:
        return self._sock is not None

    @property
    def address(self) -> tuple[str, int]:
        return self._bind

    @property
    def n_clients(self) -> int:
        return len(self._clients)

    def _accept(self) -> None:
        while self._sock is not None and select.select([self._sock], [], [], 0)[0]:
            try:
                conn, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            conn.setblocking(False)
            # Nagle would hold a report until the previous one is ACKed (delayed ACK: ~40 ms)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._clients.append(conn)

    def broadcast(self, line: bytes) -> int:
        """Send one line to every client; returns how many received it whole."""
        delivered = 0
        for c in list(self._clients):
            try:
                sent = c.send(line)
            except (BlockingIOError, OSError):
                sent = -1
            if sent != len(line):  # a partial line would corrupt the stream: drop the client
                self._clients.remove(c)
                c.close()
            else:
                delivered += 1
        return delivered

    def update(self) -> int:
        """Accept clients and send due reports; returns how many reports reached a client (the
        schedule runs on while nobody listens or the server is stopped, so nothing bursts later)."""
        self._accept()
        now, n = self._clock(), 0
        if now >= self._next_v - _DUE_TOLERANCE_S:
            dt_ms = 0.0 if self._last_v is None else (now - self._last_v) * 1000.0
            if self._clients:
                n += self.broadcast(encode_report(velocity_report(self._velocity(), dt_ms, int(now * 1e6)))) > 0
            self._last_v, self._next_v = now, next_due(self._next_v, self._v_period, now)
        if self._position is not None and now >= self._next_p - _DUE_TOLERANCE_S:
            if self._clients:
                n += self.broadcast(encode_report(position_report(self._position()))) > 0
            self._next_p = next_due(self._next_p, self._p_period, now)
        return n

    def close(self) -> None:
        self.stop()
