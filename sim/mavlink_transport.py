"""MAVLink 2 bytes <-> messages for the SITL server (in memory), and the UDP sockets that carry them.

The emulator (``sim.ardusub_emulator``) only sees decoded messages; this module owns framing,
signing, bad-frame accounting and the sockets, so the emulator is testable without a network.
"""

from __future__ import annotations

import ipaddress
import logging
import select
import socket
from dataclasses import dataclass, field
from typing import Callable, Iterable, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from firmware_bridge.frames import FrameParser, FrameStats
from firmware_bridge.signing import signing_timestamp_now

MAX_DATAGRAMS_PER_POLL = 256  #: bound on work per poll, so a flood cannot starve the heartbeat
MAX_CLIENTS = 8  #: UDP peers remembered per endpoint (most recent first)

log = logging.getLogger("aquawam.sitl")


CodecStats = FrameStats  #: the SITL side counts what the companion side counts


class SigningState:
    """The MAVLink 2 signing state of one system, shared by all its links (MAVLink signing spec).

    One key, one table of the newest timestamp seen per incoming stream (link id, system,
    component), so a frame accepted on one port is a replay on every other; and one outgoing
    timestamp, strictly increasing across the links and never behind the wall clock
    (``wall_timestamp``: 10 µs units since 2015-01-01), so a receiver's 60 s new-stream window
    closes on a captured frame in real time, not after 6 million packets.
    ``allow_unsigned_ids``: message ids accepted unsigned. The key is never printed or logged.
    """

    def __init__(self, key: bytes, allow_unsigned_ids: Iterable[int] = (), initial_timestamp: int = 0,
                 wall_timestamp: Callable[[], int] | None = None) -> None:
        if len(key) != 32:
            raise ValueError(f"signing key must be 32 bytes, found {len(key)} bytes")
        self.secret_key = bytes(key)
        self.allow_unsigned_ids = frozenset(int(i) for i in allow_unsigned_ids)
        self.stream_timestamps: dict[tuple[int, int, int], int] = {}
        self._wall = wall_timestamp or signing_timestamp_now
        self._timestamp = int(initial_timestamp)

    def __repr__(self) -> str:  # never the key
        return f"SigningState(streams={len(self.stream_timestamps)})"

    @property
    def timestamp(self) -> int:
        """The next outgoing timestamp: the newest sent or seen, or the wall clock if that is later."""
        return max(self._timestamp, int(self._wall()))

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._timestamp = max(self._timestamp, int(value))  # a clock stepped back never rewinds it

    def link(self, link_id: int) -> "_LinkSigning":
        """What one link's pymavlink object signs and checks with (``link_id`` in [0, 255])."""
        if not 0 <= link_id <= 255:
            raise ValueError(f"link_id must be in [0, 255], found {link_id}")
        return _LinkSigning(self, link_id)


class _LinkSigning:
    """pymavlink's ``MAVLinkSigning`` for one link: its own link id and counters; the key, the
    replay table and the outgoing timestamp are the shared :class:`SigningState`'s."""

    def __init__(self, state: SigningState, link_id: int) -> None:
        self._state = state
        self.link_id = link_id
        self.sign_outgoing = True
        self.allow_unsigned_callback = lambda _mav, msg_id: msg_id in state.allow_unsigned_ids
        self.sig_count = self.badsig_count = self.goodsig_count = self.unsigned_count = self.reject_count = 0

    @property
    def secret_key(self) -> bytes:
        return self._state.secret_key

    @property
    def stream_timestamps(self) -> dict[tuple[int, int, int], int]:
        return self._state.stream_timestamps

    @property
    def timestamp(self) -> int:
        return self._state.timestamp

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._state.timestamp = value


class MavlinkCodec:
    """Encode and decode MAVLink 2 (ardupilotmega) for one link, with optional signing.

    With ``signing`` (a :class:`SigningState`, shared by the links of one system) or a
    ``signing_key`` (32 bytes: a state of this link's own), everything sent is signed with
    ``link_id`` and inbound frames are rejected when unsigned, signed with another key, or
    replayed (timestamp not newer than the last one of that stream on any link of the state),
    except message ids in the state's ``allow_unsigned_ids``. The key is never printed or logged.
    """

    def __init__(
        self,
        source_system: int,
        source_component: int,
        signing_key: bytes | None = None,
        link_id: int = 0,
        initial_timestamp: int | None = None,
        allow_unsigned_ids: Iterable[int] = (),
        datagram: bool = True,
        signing: SigningState | None = None,
    ) -> None:
        self._mav = mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self._parser = FrameParser(self._mav, datagram=datagram)
        self.stats = self._parser.stats
        if signing is not None and signing_key is not None:
            raise ValueError("give a signing_key or a shared signing state, not both")
        if signing_key is not None:
            signing = SigningState(signing_key, allow_unsigned_ids, initial_timestamp or 0)
        if signing is not None:
            self._mav.signing = signing.link(link_id)

    @property
    def signing(self) -> bool:
        return self._mav.signing.secret_key is not None

    def encode(self, msg: mavlink2.MAVLink_message) -> bytes:
        """One message → one MAVLink 2 frame (signed when signing is on)."""
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return bytes(buf)

    def decode(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        """Bytes → the good messages in them; everything else is counted in :attr:`stats`.

        In datagram mode (UDP) a frame never spans datagrams, so bytes left over at the end are a
        truncated frame and are dropped rather than glued to the next datagram.
        """
        return self._parser.feed(data)


def resolve_ipv4(addr: tuple[str, int]) -> tuple[str, int]:
    """``(host, port)`` with the host as a numeric IPv4 address (``localhost`` → ``127.0.0.1``).

    Replies arrive from the numeric address, so an unresolved peer would not match them and the
    sender would be added as a second client, getting every message twice. Raises
    ``socket.gaierror`` (an ``OSError``) for a name that does not resolve.
    """
    host, port = addr
    return socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4][:2]


def is_loopback(host: str) -> bool:
    """True for a loopback address (127.0.0.0/8) or a name of one (``localhost``)."""
    try:
        return ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
    except (OSError, ValueError):  # a name that does not resolve is no loopback to keep
        return False


def local_host_for(peer_host: str, host: str = "127.0.0.1") -> str:
    """The address to bind a socket that sends to ``peer_host``.

    A socket bound to 127.0.0.1 cannot send off the machine (Linux answers EINVAL), so a peer on
    another machine needs ``host`` when it names a real interface, else every interface
    (0.0.0.0); a loopback peer keeps the socket on loopback, unreachable from the network.
    """
    if is_loopback(peer_host):
        return "127.0.0.1"
    return "0.0.0.0" if is_loopback(host) else host


@dataclass
class UdpEndpoint:
    """One UDP socket of the SITL: bound locally, sending to a fixed peer and/or to whoever wrote.

    ``peer`` set and ``bind`` ephemeral: like ArduSub streaming to a ground station on 14550 and
    taking its commands back on the same socket. ``bind`` fixed, no ``peer``: a port the companion
    writes to; replies go to the senders seen (at most :data:`MAX_CLIENTS`). The peer is resolved
    to a numeric address once, here. No SO_REUSEADDR: on UDP it would let a second SITL bind the
    same port and silently take the companion's traffic, so a taken port is an ``OSError``.
    """

    name: str
    codec: MavlinkCodec
    bind: tuple[str, int] = ("127.0.0.1", 0)
    peer: tuple[str, int] | None = None
    clients: list[tuple[str, int]] = field(default_factory=list)
    send_errors: int = field(default=0, init=False)  #: datagrams the OS refused to send

    def __post_init__(self) -> None:
        if self.peer is not None:
            self.peer = resolve_ipv4(self.peer)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(self.bind)
        except BaseException:
            self.sock.close()
            raise
        self.sock.setblocking(False)

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def receive(self, max_datagrams: int = MAX_DATAGRAMS_PER_POLL) -> list[mavlink2.MAVLink_message]:
        """Decode what is waiting (non-blocking, at most ``max_datagrams`` datagrams)."""
        out: list[mavlink2.MAVLink_message] = []
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:  # ICMP from a peer that is not listening (yet)
                continue
            msgs = self.codec.decode(data)
            if msgs and addr != self.peer:
                self._remember(addr)
            out.extend(msgs)
        return out

    def _remember(self, addr: tuple[str, int]) -> None:
        if addr in self.clients:
            self.clients.remove(addr)
        self.clients.insert(0, addr)
        del self.clients[MAX_CLIENTS:]

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        buf = self.codec.encode(msg)
        for addr in ([self.peer] if self.peer else []) + self.clients:
            self.sendto(buf, addr)

    def sendto(self, buf: bytes, addr: tuple[str, int]) -> bool:
        """Send one datagram; never raises. UDP is lossy by contract (peer gone, buffer full), but
        a refusal is counted in :attr:`send_errors` and the first one logged, so a peer the socket
        can never reach (wrong interface, no route) shows instead of looking like a quiet GCS."""
        try:
            self.sock.sendto(buf, addr)
            return True
        except OSError as exc:
            if self.send_errors == 0:
                log.warning("%s: cannot send to %s:%d (%s); counting further failures", self.name, *addr, exc)
            self.send_errors += 1
            return False

    def close(self) -> None:
        self.sock.close()


def wait_readable(endpoints: list[UdpEndpoint], timeout_s: float) -> None:
    """Block until any endpoint has data or ``timeout_s`` passes (never busy-waits)."""
    if endpoints and timeout_s > 0:
        select.select([e.sock for e in endpoints], [], [], timeout_s)


class Emulator(Protocol):
    """What the server drives (``sim.ardusub_emulator.ArduSubEmulator``)."""

    comm_errors: int

    def handle(self, msg: mavlink2.MAVLink_message) -> list[mavlink2.MAVLink_message]: ...

    def update(self) -> list[mavlink2.MAVLink_message]: ...


class MavlinkServer:
    """Pumps an emulator over UDP endpoints: replies go back on the endpoint a request came in
    on, heartbeats, streams and STATUSTEXT go out on every endpoint."""

    def __init__(self, emulator: Emulator, endpoints: list[UdpEndpoint]) -> None:
        self.emulator = emulator
        self.endpoints = endpoints

    def poll(self) -> int:
        """One non-blocking round; returns how many messages were handled."""
        handled = 0
        for ep in self.endpoints:
            for msg in ep.receive():
                handled += 1
                for reply in self.emulator.handle(msg):
                    ep.send(reply)
        self.emulator.comm_errors = sum(ep.codec.stats.rejected for ep in self.endpoints)
        for msg in self.emulator.update():
            for ep in self.endpoints:
                ep.send(msg)
        return handled

    def serve(self, should_stop: Callable[[], bool], period_s: float = 0.005) -> None:
        """Poll until ``should_stop()``; sleeps in select between rounds (bounded CPU)."""
        while not should_stop():
            self.poll()
            wait_readable(self.endpoints, period_s)

    def close(self) -> None:
        for ep in self.endpoints:
            ep.close()
