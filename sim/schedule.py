"""The periodic schedule the SITL's streams share (the emulator's telemetry, the DVL's reports)."""

from __future__ import annotations


def next_due(due_s: float, period_s: float, now_s: float) -> float:
    """When a periodic message sent at ``now_s`` (it was due at ``due_s``) is due next.

    On its schedule while that lies ahead; after a stall of a period or more, a whole period from
    now. Never ``now_s`` itself: that would send the message twice in a row, the stall's catch-up
    and then the schedule's own slot one poll later.
    """
    nxt = due_s + period_s
    return nxt if nxt > now_s else now_s + period_s
