"""The MAVLink 2 connection to ArduSub: open by URL, wait for the vehicle, request rates, command.

URLs are pymavlink's: ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, or a serial
device (``/dev/ttyACM0`` with ``baud``). MAVLink 2 and the ardupilotmega dialect are forced.
Arming, disarming and mode changes happen only when a caller asks. With a signing key, every
frame sent is signed and unsigned, wrong-key and replayed frames are rejected; the key is never
logged or put in an error.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before mavutil is imported: pymavlink defaults to MAVLink 1

import logging  # noqa: E402
import select  # noqa: E402
import socket  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from typing import Any, Callable  # noqa: E402

from pymavlink import mavutil  # noqa: E402

from firmware_bridge import ardusub as A  # noqa: E402
from firmware_bridge.frames import FrameParser, FrameStats  # noqa: E402
from firmware_bridge.signing import load_signing_key  # noqa: E402,F401
from firmware_bridge.errors import (  # noqa: E402
    CommandRejectedError,
    LinkError,
    LinkTimeoutError,
    ProtocolError,
)

mavutil.set_dialect("ardupilotmega")
mavlink = mavutil.mavlink
if mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # pragma: no cover - depends on import order
    raise ImportError("firmware_bridge.link needs pymavlink's MAVLink 2 dialect; set MAVLINK20=1 first")

log = logging.getLogger(__name__)
MAX_DATAGRAMS_PER_POLL = 256  #: bound on work per poll: a flood cannot starve the caller's loop


@dataclass(frozen=True)
class LinkConfig:
    """How to reach the autopilot. ``source_system`` must equal ArduSub's SYSID_MYGCS for pilot
    input to be accepted; ``datagram`` treats every read as a whole datagram (UDP)."""

    url: str
    source_system: int = A.GCS_SYSID
    source_component: int = A.COMPANION_COMPID
    target_system: int = A.VEHICLE_SYSID
    target_component: int = A.VEHICLE_COMPID
    baud: int = 115200
    heartbeat_timeout_s: float = 10.0
    command_timeout_s: float = 1.5
    command_retries: int = 2
    signing_key_path: str | None = None
    signing_link_id: int = 0
    allow_unsigned_ids: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not 1 <= self.source_system <= 255 or not 1 <= self.target_system <= 255:
            raise ValueError(f"system ids must be 1..255, found {self.source_system}, {self.target_system}")
        if self.heartbeat_timeout_s <= 0 or self.command_timeout_s <= 0:
            raise ValueError(f"timeouts must be > 0, found {self.heartbeat_timeout_s}, {self.command_timeout_s}")
        kind, _, rest = self.url.partition(":")
        if kind in ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin") and ":" in rest:  # HOST:PORT
            port = rest.rpartition(":")[2]
            if not (port.isdigit() and 0 <= int(port) <= 65535) or (int(port) == 0 and kind not in ("udpin", "tcpin")):
                raise ValueError(f"{self.url!r}: port must be 1–65535 (0 only to listen), found {port!r}")

    @property
    def datagram(self) -> bool:
        return self.url.startswith(("udpin:", "udpout:", "udp:", "udpbcast:"))


@dataclass
class LinkStats(FrameStats):
    """The shared inbound counters plus what this side sent."""

    sent: int = 0


class Link:
    """One open connection. Not thread-safe: one loop owns it."""

    def __init__(self, config: LinkConfig, conn: Any | None = None, clock: Callable[[], float] = time.monotonic):
        self.config = config
        self._clock = clock
        self._text_id = 0  #: the last chunked STATUSTEXT's id
        try:
            self.conn = conn or mavutil.mavlink_connection(
                config.url, baud=config.baud, source_system=config.source_system,
                source_component=config.source_component, dialect="ardupilotmega", autoreconnect=False,
            )
        except ImportError as exc:  # a serial device without pyserial (the `bridge` extra installs it)
            raise LinkError(f"cannot open {config.url!r}: {exc}", "Link.__init__",
                            "a serial link needs pyserial: pip install pyserial") from None
        except (OSError, ValueError, OverflowError) as exc:
            raise LinkError(f"cannot open {config.url!r}: {exc}", "Link.__init__",
                            "check the URL form (udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, /dev/tty…)") from None
        self.parser = FrameParser(self.conn.mav, datagram=config.datagram, stats=LinkStats())
        self.vehicle_heartbeat: Any | None = None
        #: called with every good message ``poll`` returns (e.g. a TelemetryStore's ``ingest``),
        #: so nothing is lost while a command waits for its ACK
        self.listeners: list[Callable[[Any], object]] = []
        if config.signing_key_path is not None:
            key = load_signing_key(config.signing_key_path)
            allowed = frozenset(config.allow_unsigned_ids)
            self.conn.setup_signing(key, sign_outgoing=True, link_id=config.signing_link_id,
                                    allow_unsigned_callback=lambda _mav, msg_id: msg_id in allowed)
            log.info("MAVLink 2 signing on (link id %d)", config.signing_link_id)  # never the key

    @property
    def stats(self) -> LinkStats:
        return self.parser.stats

    @property
    def mav(self) -> Any:
        return self.conn.mav

    # --- receive ------------------------------------------------------------------------------
    def poll(self, timeout_s: float = 0.0) -> list:
        """Good messages that have arrived; waits up to ``timeout_s`` for the first byte."""
        if timeout_s > 0:
            self.conn.select(timeout_s)
        out: list = []
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:  # UDP: one datagram per recv; streams: up to 4 kB (pymavlink reads 1 frame's need by default)
                data = self.conn.recv(None if self.config.datagram else 4096)
            except OSError:
                break
            if not data:
                if self.config.datagram and self._readable():
                    continue  # a zero-length datagram, not the end of what is waiting
                break
            if isinstance(data, str):
                data = data.encode("latin-1")
            out.extend(self.parser.feed(bytes(data)))
        for m in out:
            for listener in self.listeners:
                listener(m)
            if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == self.config.target_system and m.type == A.MAV_TYPE_SUBMARINE:
                self.vehicle_heartbeat = m
        return out

    def _readable(self) -> bool:
        """Whether the UDP socket still holds a datagram (pymavlink returns b"" both for a
        zero-length datagram and for "nothing waiting")."""
        sock = getattr(self.conn, "port", None)
        if not isinstance(sock, socket.socket):
            return False
        try:
            return bool(select.select([sock], [], [], 0)[0])
        except (OSError, ValueError):
            return False

    def wait_for(self, predicate: Callable[[Any], bool], timeout_s: float, what: str, announce: bool = False) -> Any:
        """First message satisfying ``predicate`` within ``timeout_s`` (monotonic), else LinkTimeoutError.

        ``announce`` sends the companion's HEARTBEAT at 1 Hz meanwhile (a udpout peer only learns
        where to send once it has heard from us).
        """
        deadline = self._clock() + timeout_s
        next_beat = self._clock()
        while True:
            now = self._clock()
            if announce and now >= next_beat:
                self.send_heartbeat()
                next_beat = now + 1.0
            remaining = deadline - now
            if remaining <= 0:
                raise LinkTimeoutError(f"no {what}", self.config.url,
                                       "is the autopilot (or `aquawam sitl`) running and the URL/port right?",
                                       timeout_s)
            for m in self.poll(min(remaining, 0.05)):
                if predicate(m):
                    return m

    def wait_heartbeat(self, timeout_s: float | None = None) -> Any:
        """Wait for ArduSub's HEARTBEAT from the target system and component; checks it is a submarine.

        Other components of the vehicle's system (BlueOS's camera manager, a gimbal) send their own
        heartbeats with their own types: only the autopilot's component is the vehicle."""
        t = self.config.heartbeat_timeout_s if timeout_s is None else timeout_s

        def from_vehicle(m: Any) -> bool:
            return (m.get_type() == "HEARTBEAT" and m.get_srcSystem() == self.config.target_system
                    and m.get_srcComponent() == self.config.target_component)

        hb = self.wait_for(from_vehicle, t, f"HEARTBEAT from system {self.config.target_system}", announce=True)
        if hb.type != A.MAV_TYPE_SUBMARINE or hb.autopilot != A.MAV_AUTOPILOT_ARDUPILOTMEGA:
            raise ProtocolError(
                f"expected an ArduSub heartbeat (type {A.MAV_TYPE_SUBMARINE}, autopilot {A.MAV_AUTOPILOT_ARDUPILOTMEGA}), "
                f"found type {hb.type}, autopilot {hb.autopilot}", self.config.url, "is this an ArduSub vehicle?")
        if hb.get_msgbuf()[0] != 0xFD:
            raise ProtocolError("expected MAVLink 2 frames, found MAVLink 1", self.config.url,
                                "enable MAVLink 2 on the autopilot's serial port (SERIALn_PROTOCOL=2)")
        self.vehicle_heartbeat = hb
        return hb

    # --- send ---------------------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        self.conn.mav.send(msg)
        self.stats.sent += 1

    def send_heartbeat(self) -> None:
        """The companion's own HEARTBEAT (as a GCS: MAV_TYPE_GCS, no autopilot)."""
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                    mavlink.MAV_STATE_ACTIVE, 3))

    def send_statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """STATUSTEXT; a text longer than the field's 50 bytes goes as MAVLink 2 chunks (one ``id``,
        ``chunk_seq`` 0, 1, ..., the last chunk shorter than 50 bytes: an empty one after a text of a
        multiple of 50), which ground stations put back together, rather than cut at 50 bytes."""
        raw = text.encode("ascii", "replace")
        if len(raw) <= A.STATUSTEXT_BYTES:
            self.send(mavlink.MAVLink_statustext_message(severity, raw))
            return
        self._text_id = self._text_id % 65535 + 1  # 0 is "the only chunk"
        chunks = [raw[i: i + A.STATUSTEXT_BYTES] for i in range(0, len(raw), A.STATUSTEXT_BYTES)]
        if len(chunks[-1]) == A.STATUSTEXT_BYTES:
            chunks.append(b"")
        for seq, chunk in enumerate(chunks[:256]):  # chunk_seq is a uint8
            self.send(mavlink.MAVLink_statustext_message(severity, chunk, self._text_id, seq))

    def command_long(self, command: int, params: tuple[float, ...], name: str) -> Any:
        """Send a COMMAND_LONG and wait for its ACK (with retries); raises unless ACCEPTED."""
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        for attempt in range(self.config.command_retries + 1):
            self.send(mavlink.MAVLink_command_long_message(
                self.config.target_system, self.config.target_component, command, attempt, *p))
            try:
                ack = self.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command,
                                    self.config.command_timeout_s, f"COMMAND_ACK for {name}")
            except LinkTimeoutError:
                if attempt == self.config.command_retries:
                    raise
                continue
            if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                res = mavlink.enums["MAV_RESULT"].get(ack.result)
                raise CommandRejectedError(name, ack.result, res.name if res else "?", self.config.url)
            return ack
        raise AssertionError("unreachable")

    def request_message_interval(self, msg_id: int, rate_hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``rate_hz`` > 0 sets, 0 restores the default, < 0 stops."""
        interval_us = -1.0 if rate_hz < 0 else (0.0 if rate_hz == 0 else 1e6 / rate_hz)
        self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us),
                          f"SET_MESSAGE_INTERVAL({msg_id}, {rate_hz:g} Hz)")

    def arm(self) -> None:
        self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,), "arm")

    def disarm(self) -> None:
        self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0,), "disarm")

    def set_mode(self, mode: str) -> None:
        """Switch to an ArduSub mode by name (a key of ``ardusub.MODES``) with MAV_CMD_DO_SET_MODE."""
        if mode not in A.MODES:
            raise ValueError(f"unknown ArduSub mode {mode!r}; expected one of {sorted(A.MODES)}")
        self.command_long(mavlink.MAV_CMD_DO_SET_MODE, (A.MODE_FLAG_CUSTOM_MODE_ENABLED, A.MODES[mode]),
                          f"set mode {mode}")

    def close(self) -> None:
        self.conn.close()
