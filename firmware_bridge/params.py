"""Autopilot parameters the companion borrows: read before it changes them, given back at close.

A companion owes the vehicle its own settings back: :class:`BorrowedParams` remembers the value
each parameter had before the companion set it (the stock value when it could not be read) and
gives them back, each confirmed by its PARAM_VALUE echo, within a bounded time, never raising.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from firmware_bridge.commands import CommandEncoder
from firmware_bridge.errors import LinkTimeoutError
from firmware_bridge.link import Link

log = logging.getLogger(__name__)


def param_name(msg: Any) -> str:
    """A PARAM_VALUE's param_id as text (pymavlink hands over str or NUL-padded bytes)."""
    pid = msg.param_id if isinstance(msg.param_id, str) else bytes(msg.param_id).decode("ascii", "replace")
    return pid.rstrip("\x00")


def same_value(a: float, b: float) -> bool:
    """Equal as the float32 PARAM_VALUE carries them."""
    return bool(np.float32(a) == np.float32(b))


def _value_of(name: str) -> Any:
    return lambda m: m.get_type() == "PARAM_VALUE" and param_name(m) == name


def read_param(link: Link, encoder: CommandEncoder, name: str) -> float:
    """PARAM_REQUEST_READ of ``name`` → the value of its PARAM_VALUE, waiting the link's
    ``command_timeout_s`` per try, ``command_retries`` more tries; LinkTimeoutError if none came."""
    for attempt in range(link.config.command_retries + 1):
        link.send(encoder.param_request_read(name))
        try:
            return float(link.wait_for(_value_of(name), link.config.command_timeout_s, f"PARAM_VALUE {name}").param_value)
        except LinkTimeoutError:
            if attempt == link.config.command_retries:
                raise
    raise AssertionError("unreachable")


def set_param(link: Link, encoder: CommandEncoder, name: str, value: float) -> Any:
    """PARAM_SET and the PARAM_VALUE that echoes it (within the link's ``command_timeout_s``)."""
    link.send(encoder.param_set(name, value))
    return link.wait_for(_value_of(name), link.config.command_timeout_s, f"PARAM_VALUE {name}")


class BorrowedParams:
    """The parameters this companion changed, each with the value to give back."""

    def __init__(self, link: Link, encoder: CommandEncoder) -> None:
        self.link, self.encoder = link, encoder
        self.saved: dict[str, float] = {}  #: name → value to give back, in the order they were changed
        self.unread: list[str] = []  #: present value not read: the stock value is given back instead
        self.not_restored: tuple[str, ...] = ()  #: given back without a matching echo (last give_back)

    def borrow(self, name: str, value: float, stock: float) -> None:
        """Read ``name``, then set it to ``value`` (PARAM_SET, echo awaited: LinkTimeoutError
        if none). A failed read falls back to ``stock`` (listed in ``unread``). A parameter that
        already holds ``value`` is not set again, and ``stock`` is what is given back (also listed in
        ``unread``): the value the companion borrows is no vehicle's own setting, but what a companion
        before this one left when it died without giving it back."""
        try:
            present = read_param(self.link, self.encoder, name)
        except LinkTimeoutError:
            present = stock
            self.unread.append(name)
            log.warning("%s could not be read; close() will restore the stock value %g", name, stock)
        if same_value(present, value):
            if name not in self.saved and not same_value(stock, value):
                self.saved[name] = stock
                if name not in self.unread:
                    self.unread.append(name)
                log.warning("%s already holds %g (left by an earlier companion?); close() will restore the "
                            "stock value %g", name, value, stock)
            return
        if name not in self.saved:  # borrowed twice: the first value is the vehicle's own
            self.saved[name] = present
        # remembered before the set: a set whose echo is lost may still have landed
        set_param(self.link, self.encoder, name, value)

    def give_back(self, timeout_s: float) -> tuple[str, ...]:
        """PARAM_SET every saved value back, resending the unconfirmed ones each
        ``command_timeout_s``, for at most ``timeout_s`` (time.monotonic) in all. Returns, and keeps
        in ``not_restored``, the names whose echo never carried the saved value; never raises.
        Once given back (or not), a parameter is forgotten: a second call does nothing."""
        if not self.saved:
            return self.not_restored
        pending, self.saved = dict(self.saved), {}
        deadline = time.monotonic() + timeout_s

        def confirm(m: Any) -> bool:
            if m.get_type() == "PARAM_VALUE":
                name = param_name(m)
                if name in pending and same_value(m.param_value, pending[name]):
                    del pending[name]
            return not pending

        try:
            while pending and (left := deadline - time.monotonic()) > 0:
                for name, value in list(pending.items()):
                    self.link.send(self.encoder.param_set(name, value))
                try:
                    self.link.wait_for(confirm, min(self.link.config.command_timeout_s, left), "PARAM_VALUE echoes")
                except LinkTimeoutError:
                    continue  # resend what is unconfirmed while time is left
        except Exception as exc:  # noqa: BLE001 — a link that fails outright: the rest is not restored
            log.warning("giving parameters back failed: %s: %s", type(exc).__name__, exc)
        self.not_restored = tuple(pending)
        if pending:
            log.warning("parameters not restored on the vehicle (set them by hand): %s",
                        ", ".join(f"{n}={v:g}" for n, v in pending.items()))
        return self.not_restored
