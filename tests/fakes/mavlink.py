"""Message helpers: give a message a real header by packing it as some system and decoding it."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from firmware_bridge import ardusub as A


def as_from(msg: mavlink2.MAVLink_message, sysid: int = A.GCS_SYSID, compid: int = 190) -> mavlink2.MAVLink_message:
    """``msg`` as the receiver sees it when system ``sysid`` sent it (header set by a real decode)."""
    tx = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    rx = mavlink2.MAVLink(None)
    out = rx.parse_char(msg.pack(tx))
    assert out is not None and out.get_type() == msg.get_type()
    return out


def command(cmd: int, *params: float, target: int = A.VEHICLE_SYSID) -> mavlink2.MAVLink_message:
    p = list(params) + [0.0] * (7 - len(params))
    return mavlink2.MAVLink_command_long_message(target, 1, cmd, 0, *p)


def arm(value: float = 1.0) -> mavlink2.MAVLink_message:
    return command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, value)


def gcs_heartbeat() -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)


def manual_control(x: int = 0, y: int = 0, z: int = 500, r: int = 0, target: int = A.VEHICLE_SYSID):
    return mavlink2.MAVLink_manual_control_message(target, x, y, z, r, 0)


def rc_override(values: dict[int, int], default_low: int = A.OVERRIDE_IGNORE, target: int = A.VEHICLE_SYSID):
    """RC_CHANNELS_OVERRIDE with channels from ``values``; others ignore (65535 on 1..8, 0 on 9..18)."""
    ch = [values.get(i, default_low) for i in range(1, 9)] + [values.get(i, 0) for i in range(9, 19)]
    return mavlink2.MAVLink_rc_channels_override_message(target, 1, *ch)


def random_frames(rng: np.random.Generator, good: list[bytes], n: int) -> list[bytes]:
    """``n`` malformed datagrams: random bytes, truncated, bad CRC, zero length, unknown id,
    v1 frames, bad flags, and good frames glued to garbage (mixed v1/v2)."""
    v1 = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
    out: list[bytes] = []
    for i in range(n):
        kind = i % 9
        g = bytearray(good[int(rng.integers(len(good)))])
        if kind == 0:
            out.append(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
        elif kind == 1:
            out.append(bytes(g[: int(rng.integers(1, max(len(g) - 1, 2)))]))
        elif kind == 2:
            g[-1] ^= 0xFF
            out.append(bytes(g))
        elif kind == 3:
            out.append(b"")
        elif kind == 4:  # a v2 frame of an id no dialect has (CRC can't be checked: UNKNOWN)
            out.append(bytes([0xFD, 2, 0, 0, 1, 7, 1, 0xF0, 0xFF, 0x7F, 0, 0, 0x12, 0x34]))
        elif kind == 5:  # v1 framing of a heartbeat
            out.append(bytes(gcs_heartbeat().pack(v1, force_mavlink1=True)))
        elif kind == 6:  # unknown incompat flag
            g[2] |= 0x80
            out.append(bytes(g))
        elif kind == 7:  # random byte flips
            for _ in range(int(rng.integers(1, 4))):
                g[int(rng.integers(len(g)))] = int(rng.integers(256))
            out.append(bytes(g))
        else:  # garbage around a good frame, zero-length payload header
            pre = rng.integers(0, 256, int(rng.integers(0, 20)), dtype=np.uint8).tobytes()
            out.append(pre + bytes(g) + bytes([0xFD, 0, 0, 0, 0, 1, 1, 0, 0, 0]))
    return out


def recv_until(conn, kind: str, predicate=lambda m: True, timeout_s: float = 3.0):
    """The first ``kind`` message on a pymavlink connection that satisfies ``predicate``, or None
    after ``timeout_s`` (polling in 0.2 s waits, as a ground station reads)."""
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.2)
        if m is not None and predicate(m):
            return m
    return None
