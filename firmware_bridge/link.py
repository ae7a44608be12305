"""The MAVLink 2 connection to ArduSub: open by URL, wait for the vehicle, request rates, command.

URLs are pymavlink's: ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, or a serial
device (``/dev/ttyACM0`` with ``baud``). MAVLink 2 and the ardupilotmega dialect are forced.
Arming, disarming and mode changes happen only when a caller asks. With a signing key, every
frame sent is signed and unsigned, wrong-key and replayed frames are rejected; the key is never
logged or put in an error.

A ``udpin:`` link sends only to the address the vehicle's heartbeat came from; a stream link whose
peer goes away is lost for good (:attr:`Link.lost`), never a busy loop.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before mavutil is imported: pymavlink defaults to MAVLink 1

import errno  # noqa: E402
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
    unsent: int = 0  #: messages dropped because the link was lost (nothing left to send them on)


class Link:
    """One open connection. Not thread-safe: one loop owns it.

    ``udpin:``: pymavlink would send to every address that ever sent it a datagram (a stray tool on
    the port would get the commands too). This link sends only to :attr:`vehicle_address`, the
    address the target's HEARTBEAT (its system and component, a submarine) last came from, and to
    nobody before the first one: a vehicle on the far side of ``udpin`` streams its heartbeat
    unasked. Following the latest heartbeat, not the first, survives a router restarting on a new
    port; without signing a forged heartbeat can move it (as it could forge anything), with signing
    only the vehicle can. Datagrams from other addresses are still read.

    ``tcp:``/``tcpin:``: a peer that closes or resets the connection makes the link :attr:`lost`
    for good (logged once): :meth:`poll` then returns nothing, :meth:`send` drops (counted in
    ``stats.unsent``), :meth:`wait_for` raises LinkError. A new Link reconnects. Nothing here
    raises from :meth:`poll`, so a caller's 10 Hz loop goes on: with no vehicle heartbeat its
    failsafe goes neutral, and the autopilot's own GCS failsafe acts on its side.
    """

    def __init__(self, config: LinkConfig, conn: Any | None = None, clock: Callable[[], float] = time.monotonic):
        self.config = config
        self._clock = clock
        self._text_id = 0  #: the last chunked STATUSTEXT's id
        # the key before the socket: a bad key file must not leave a bound port behind
        key = None if config.signing_key_path is None else load_signing_key(config.signing_key_path)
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
        try:
            self.parser = FrameParser(self.conn.mav, datagram=config.datagram, stats=LinkStats())
            if key is not None:
                allowed = frozenset(config.allow_unsigned_ids)
                self.conn.setup_signing(key, sign_outgoing=True, link_id=config.signing_link_id,
                                        allow_unsigned_callback=lambda _mav, msg_id: msg_id in allowed)
                log.info("MAVLink 2 signing on (link id %d)", config.signing_link_id)  # never the key
        except BaseException:
            if conn is None:  # ours to close; a connection handed in stays the caller's
                self.conn.close()
            raise
        self.vehicle_heartbeat: Any | None = None
        #: called with every good message ``poll`` returns (e.g. a TelemetryStore's ``ingest``),
        #: so nothing is lost while a command waits for its ACK
        self.listeners: list[Callable[[Any], object]] = []
        #: why the link is down for good (a stream's peer closed or reset it); None while up
        self.lost: str | None = None
        #: udpin: where the vehicle's heartbeat last came from, the only address sent to (None: nobody yet)
        self.vehicle_address: Any | None = None
        # how to read, decided once: a udpin socket and a TCP socket are read here (pymavlink's
        # recv cannot tell "nothing waiting" from a zero-length datagram or from a closed stream,
        # and it adds every sender as a destination)
        self._udp_server = isinstance(self.conn, mavutil.mavudp) and bool(self.conn.udp_server)
        self._stream = isinstance(self.conn, (mavutil.mavtcp, mavutil.mavtcpin))
        if self._udp_server:
            self.conn.clients.clear()

    @property
    def stats(self) -> LinkStats:
        return self.parser.stats

    @property
    def mav(self) -> Any:
        return self.conn.mav

    # --- receive ------------------------------------------------------------------------------
    def poll(self, timeout_s: float = 0.0) -> list:
        """Good messages that have arrived; waits up to ``timeout_s`` for the first byte.

        Never raises for link trouble: once :attr:`lost`, it sleeps ``timeout_s`` (a caller's
        wait loop must not spin) and returns nothing."""
        if self.lost is not None:
            if timeout_s > 0:
                time.sleep(timeout_s)
            return []
        if timeout_s > 0:
            self.conn.select(timeout_s)
        out: list = []
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            got = self._read()
            if got is None:
                break
            data, sender = got
            msgs = self.parser.feed(data)
            if sender is not None:
                self._follow_vehicle(msgs, sender)
            out.extend(msgs)
        for m in out:
            for listener in self.listeners:
                listener(m)
            if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == self.config.target_system and m.type == A.MAV_TYPE_SUBMARINE:
                self.vehicle_heartbeat = m
        return out

    def _read(self) -> tuple[bytes, Any] | None:
        """One UDP datagram (maybe empty) or up to 4 kB of a stream, with its sender (udpin only, else
        None); None when nothing is waiting or the stream has just been lost."""
        if self._udp_server:
            try:
                return self.conn.port.recvfrom(mavutil.UDP_MAX_PACKET_LEN)
            except OSError:  # BlockingIOError: nothing waiting
                return None
        if self._stream and isinstance(self.conn.port, socket.socket):  # (tcpin accepts in pymavlink's recv)
            try:
                data = self.conn.port.recv(4096)
            except (BlockingIOError, InterruptedError):
                return None
            except OSError as exc:
                self._lose(f"connection {errno.errorcode.get(exc.errno, type(exc).__name__)}")
                return None
            if not data:  # readable and empty: the peer closed its end
                self._lose("closed by the vehicle end")
                return None
            return data, None
        try:  # UDP: one datagram per recv; streams: up to 4 kB (pymavlink reads 1 frame's need by default)
            data = self.conn.recv(None if self.config.datagram else 4096)
        except OSError:
            return None
        if not data:
            # pymavlink returns b"" for a zero-length datagram too, which is not the end of what is waiting
            return (b"", None) if self.config.datagram and self._readable() else None
        return (data.encode("latin-1") if isinstance(data, str) else bytes(data)), None

    def _lose(self, why: str) -> None:
        self.lost = why
        log.warning("MAVLink link %s lost: %s; nothing more is read or sent on it", self.config.url, why)

    def _follow_vehicle(self, msgs: list, sender: Any) -> None:
        """udpin: send only to where the target's own heartbeat came from (see :class:`Link`)."""
        c = self.config
        for m in msgs:
            if (m.get_type() == "HEARTBEAT" and m.get_srcSystem() == c.target_system
                    and m.get_srcComponent() == c.target_component and m.type == A.MAV_TYPE_SUBMARINE):
                if sender != self.vehicle_address:
                    log.info("vehicle heartbeat from %s: sending there only", sender)
                    self.vehicle_address = sender
                self.conn.clients = {sender}
                return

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
            if self.lost is not None:
                raise LinkError(f"link lost ({self.lost}) while waiting for {what}", self.config.url,
                                "is the autopilot (or `aquawam sitl`) still running? open a new Link to reconnect")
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
        if self.lost is not None:  # pymavlink would print "closed by peer" for every message
            self.stats.unsent += 1
            return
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
                ack = self.wait_for(self._ack_of(command), self.config.command_timeout_s, f"COMMAND_ACK for {name}")
            except LinkTimeoutError:
                if attempt == self.config.command_retries:
                    raise
                continue
            if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                res = mavlink.enums["MAV_RESULT"].get(ack.result)
                raise CommandRejectedError(name, ack.result, res.name if res else "?", self.config.url)
            return ack
        raise AssertionError("unreachable")

    def _ack_of(self, command: int) -> Callable[[Any], bool]:
        """Whether a message is the target's COMMAND_ACK of ``command`` to us. Another client on the
        same port (a ground station, MAVProxy) gets its own ACKs for the same command, from the same
        autopilot: MAVLink 2's ``target_system``/``target_component`` say whose it is. A MAVLink 1
        ACK has no target fields (pymavlink reads them as 0, as does a sender that leaves them 0):
        0 is taken as "anyone's", so only its source is checked."""
        c = self.config

        def ours(m: Any) -> bool:
            return (m.get_type() == "COMMAND_ACK" and m.command == command
                    and m.get_srcSystem() == c.target_system
                    and (c.target_component == 0 or m.get_srcComponent() == c.target_component)
                    and getattr(m, "target_system", 0) in (0, c.source_system)
                    and getattr(m, "target_component", 0) in (0, c.source_component))
        return ours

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
