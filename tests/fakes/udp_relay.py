"""A userspace UDP relay between the companion and the SITL that a test can cut (both directions).

The companion writes to ``relay.url``; the relay forwards from its own socket to ``upstream`` and
sends the answers back to whoever wrote last. ``cut = True`` drops everything, as a pulled tether
would. Pump it from the test loop (``pump()``, deterministic) or from a thread (``start()``).
"""

from __future__ import annotations

import select
import socket
import threading


class UdpRelay:
    def __init__(self, upstream: tuple[str, int]) -> None:
        self.upstream = upstream
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.front.setblocking(False)
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.back.setblocking(False)
        self.client: tuple[str, int] | None = None
        self.cut = False
        self.up_in = self.up_out = self.down_in = self.down_out = 0  #: datagrams per direction
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host, port = self.front.getsockname()
        return f"udpout:{host}:{port}"

    def pump(self) -> None:
        """Forward whatever is waiting, both ways (non-blocking)."""
        for data, addr in self._waiting(self.front):
            self.up_in += 1
            self.client = addr
            if not self.cut:
                self._send(self.back, data, self.upstream)
                self.up_out += 1
        for data, _ in self._waiting(self.back):
            self.down_in += 1
            if not self.cut and self.client is not None:
                self._send(self.front, data, self.client)
                self.down_out += 1

    @staticmethod
    def _waiting(sock: socket.socket):
        """Every datagram already queued on the non-blocking ``sock`` (an ICMP refusal is skipped)."""
        while True:
            try:
                yield sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                continue

    @staticmethod
    def _send(sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:
            pass

    def start(self) -> "UdpRelay":
        def loop() -> None:
            while not self._stop.is_set():
                select.select([self.front, self.back], [], [], 0.01)
                self.pump()

        self._thread = threading.Thread(target=loop, daemon=True, name="udp-relay")
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.front.close()
        self.back.close()
