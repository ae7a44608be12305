"""Companion-side failsafes (DESIGN.md §11 items 1, 3, 4, 7, 9) as a clock-driven state machine.

Rules, in order, each time :meth:`CompanionFailsafe.decide` runs (the sender loop, 10 Hz):
- the vehicle not armed, not in an allowed mode, or its HEARTBEAT stale → neutral (INHIBITED);
- no fresh plan for ``plan_timeout_s`` (1 s) → neutral (NEUTRAL); a stale plan never comes back,
  only a plan with a newer id ends this, so the last non-neutral command is never repeated;
- a further ``silence_after_s`` (1 s) → send no control at all (SILENT), so the autopilot's own
  pilot-input failsafe acts; the companion's heartbeat continues (≥ 1 Hz, :meth:`heartbeat_due`).
  Before the first plan (WAITING) the same clock runs from the first tick: a runtime that never
  answers does not hold an armed vehicle in neutral overrides for ever;
- a plan with a non-finite or out-of-range step is rejected whole (:meth:`reject`): its thrusters
  go neutral at once (the joints keep their last accepted targets, so a held object stays held)
  and none of its steps is taken again; only a plan with a newer id ends this.
Missed deadlines (item 4) are counted by the runtime; malformed frames (7) by the link's parser;
signing (9) by the link. Non-finite or out-of-range commands are refused here (item 8).
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from aquawam_edge.layout import COMMAND_DIM, COMMAND_HIGH, COMMAND_LOW, THRUSTERS, neutral_command


def commands_ok(commands: np.ndarray) -> bool:
    """Every command finite and within the command layout's bounds (float32 rounding allowed): what
    may be sent (§11 item 8). One step (13,) or a whole plan (n, 13)."""
    c = np.asarray(commands, dtype=np.float32)
    return bool(np.isfinite(c).all() and (c >= COMMAND_LOW - 1e-6).all() and (c <= COMMAND_HIGH + 1e-6).all())


class FailsafeState(str, enum.Enum):
    WAITING = "waiting"  #: no plan yet
    ACTIVE = "active"
    INHIBITED = "inhibited"
    NEUTRAL = "neutral"
    SILENT = "silent"


class Action(str, enum.Enum):
    SEND = "send"  #: send ``Decision.command``
    NEUTRAL = "neutral"  #: send the neutral command
    NOTHING = "nothing"  #: send no control message


@dataclass(frozen=True)
class FailsafeConfig:
    plan_timeout_s: float = 1.0
    silence_after_s: float = 1.0
    heartbeat_period_s: float = 0.5  #: 2 Hz, so a late sender tick still keeps ≥ 1 Hz
    vehicle_timeout_s: float = 2.5  #: vehicle HEARTBEAT older than this → treat as not armed
    allowed_modes: tuple[str, ...] = ("MANUAL",)

    def __post_init__(self) -> None:
        for name in ("plan_timeout_s", "silence_after_s", "heartbeat_period_s", "vehicle_timeout_s"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be a positive number of seconds, found {v}")
        if self.heartbeat_period_s > 1.0:
            raise ValueError(f"heartbeat_period_s must be ≤ 1 s (≥ 1 Hz), found {self.heartbeat_period_s}")


@dataclass(frozen=True)
class Decision:
    action: Action
    command: np.ndarray | None  # (13,) when action is SEND or NEUTRAL
    state: FailsafeState


class CompanionFailsafe:
    """Decides, on each sender tick, whether to send the plan's command, neutral, or nothing."""

    def __init__(self, config: FailsafeConfig = FailsafeConfig(), clock: Callable[[], float] = time.monotonic):
        self.config = config
        self._clock = clock
        self._neutral = neutral_command()
        self._command = self._neutral.copy()
        self._plan_id: int | None = None
        self._plan_t = -math.inf
        self._started_t: float | None = None  # the first tick (decide), WAITING's clock
        self._refused_id: int | None = None  # the newest plan id rejected whole
        self._armed = False
        self._mode = ""
        self._vehicle_t = -math.inf
        self._next_heartbeat_t = -math.inf
        self.state = FailsafeState.WAITING
        self.rejected_plans = 0  #: non-finite / out-of-range / stale-id plans refused
        self.events: list[tuple[float, FailsafeState, FailsafeState]] = []  #: (t, from, to)

    # --- inputs ---------------------------------------------------------------------------------
    def plan(self, command: np.ndarray, plan_id: int) -> bool:
        """Offer the current step's command (13,) of plan ``plan_id``; returns whether it is taken.

        A new (larger) id starts a fresh plan; the same id updates the step of a live plan but
        does not refresh it; an older id, the id of a plan that went stale, or that of a rejected
        plan is refused. A non-finite or out-of-range step of the live plan or of a newer one
        rejects that plan whole (:meth:`reject`).
        """
        c = np.asarray(command, dtype=np.float32).reshape(-1)
        ok = c.shape == (COMMAND_DIM,) and commands_ok(c)
        now = self._clock()
        fresh_id = self._plan_id is None or plan_id > self._plan_id
        same_live = plan_id == self._plan_id and now - self._plan_t < self.config.plan_timeout_s
        refused = self._refused_id is not None and plan_id <= self._refused_id
        if not ok and (fresh_id or same_live) and not refused:
            self.reject(plan_id)
            return False
        if not ok or refused or not (fresh_id or same_live):
            self.rejected_plans += 1
            return False
        if fresh_id:
            self._plan_id, self._plan_t = plan_id, now
        self._command = c.copy()
        return True

    def reject(self, plan_id: int) -> None:
        """Plan ``plan_id`` is bad (§11 item 8): neutral thrusters from now, none of its steps again.

        Not a fresh plan: the 1 s clock keeps running from the last plan taken, so a source that
        sends only bad plans ends in SILENT like one that sends none."""
        self.rejected_plans += 1
        self._refused_id = plan_id if self._refused_id is None else max(self._refused_id, plan_id)
        self._command[THRUSTERS] = self._neutral[THRUSTERS]

    def vehicle(self, armed: bool, mode: str) -> None:
        """The vehicle's latest HEARTBEAT (armed flag, mode name)."""
        self._armed, self._mode, self._vehicle_t = bool(armed), str(mode), self._clock()

    # --- outputs --------------------------------------------------------------------------------
    def decide(self) -> Decision:
        now = self._clock()
        if self._started_t is None:
            self._started_t = now
        age = now - (self._plan_t if self._plan_id is not None else self._started_t)
        vehicle_ok = (
            self._armed and self._mode in self.config.allowed_modes
            and now - self._vehicle_t < self.config.vehicle_timeout_s
        )
        if age >= self.config.plan_timeout_s + self.config.silence_after_s:
            state = FailsafeState.SILENT
        elif self._plan_id is None:
            state = FailsafeState.WAITING
        elif age >= self.config.plan_timeout_s:
            state = FailsafeState.NEUTRAL
        elif not vehicle_ok:
            state = FailsafeState.INHIBITED
        else:
            state = FailsafeState.ACTIVE
        if state is not self.state:
            self.events.append((now, self.state, state))
            self.state = state
        if state is FailsafeState.ACTIVE:
            return Decision(Action.SEND, self._command.copy(), state)
        if state is FailsafeState.SILENT:
            return Decision(Action.NOTHING, None, state)
        return Decision(Action.NEUTRAL, self._neutral.copy(), state)

    def heartbeat_due(self) -> bool:
        """True when the companion's own HEARTBEAT is due (period ≤ 1 s, in every state)."""
        return self._clock() >= self._next_heartbeat_t - 1e-6  # tolerance: float clock sums

    def heartbeat_sent(self) -> None:
        now = self._clock()
        # On a schedule, not "period after the last send", so tick jitter does not accumulate.
        nxt = self._next_heartbeat_t + self.config.heartbeat_period_s
        self._next_heartbeat_t = nxt if nxt > now else now + self.config.heartbeat_period_s
