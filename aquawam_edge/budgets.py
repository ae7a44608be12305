"""Latency budgets, the missed-deadline rule and the DEGRADED state (DESIGN.md §11.4).

THE MISSED-DEADLINE RULE. A decision is due ``deadline_s`` after it started (time.monotonic). If it
finishes later, or was rejected, its plan is stale and is never published. Instead the previous
published plan's remaining coast-safe steps continue: the commands that plan had imagined after the
steps already handed out, up to the end of its horizon (every pulse candidate ends in a coast by
construction, and a cruise plan's later steps were imagined and scored with it); once they run out,
neutral (layout.neutral_command()). The gripper target is held from the last published command, so a
stale continuation never opens or closes the gripper. Every miss is counted; misses during warm-up
are not. More than 20 % misses over the last 10 s → DEGRADED, visible as ``health``; it is judged
once the window holds at least 5 decisions (one miss just after warm-up, or after a pause that
emptied the window, is not 100 %), and it ends when the fraction falls to 10 % or less (half the
threshold: a fraction hovering at 20 % does not toggle the state, and the operator's warning, with
every decision).

Use: ``d = planner.decide(obs)``; ``commands, fresh = publisher.publish(None if d.mode == "rejected"
else d.plan, d.started_s, d.timings)``; ``publisher.monitor.health``. Over MAVLink the bridge applies
the same rule itself (firmware_bridge.bridge): the runtime's sources hand it each plan's first K
commands and its continuation ``Plan.then`` (plan[K:], none for a rejected plan), and a plan that
comes later than the bridge's wait is dropped while the continuation of the last one goes on.
"""

from __future__ import annotations

import enum
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from .layout import COMMAND_HIGH, COMMAND_LOW, H, JOINT_TARGETS, K, neutral_command

STAGES = ("estimate", "round1", "round2", "scoring", "total")


class Health(enum.Enum):
    OK = "ok"
    DEGRADED = "degraded"


@dataclass(frozen=True)
class BudgetConfig:
    """budgets_ms: per-stage budgets (an overrun is counted per stage; defaults from the issue's
    targets on the 2-core machine, p99 12 ms for a two-round decision); deadline_s: when a decision is
    stale, by default one control step (its first command is due then); window: samples kept for p50/p99; degraded_fraction and degraded_window_s: > 20 % misses
    over 10 s → DEGRADED; degraded_min_decisions: the window must hold at least this many decisions
    before its fraction is judged (fewer leave the health as it was); recover_fraction: DEGRADED ends at
    a fraction at or below it; warmup_decisions: first decisions excluded from the statistics."""

    budgets_ms: tuple[tuple[str, float], ...] = (
        ("estimate", 2.0), ("round1", 4.0), ("round2", 4.0), ("scoring", 1.0), ("total", 12.0))
    deadline_s: float = 0.1
    window: int = 1000
    degraded_fraction: float = 0.2
    degraded_window_s: float = 10.0
    degraded_min_decisions: int = 5
    recover_fraction: float = 0.1
    warmup_decisions: int = 3

    def __post_init__(self) -> None:
        unknown = [n for n, _ in self.budgets_ms if n not in STAGES]
        if unknown or any(b <= 0 for _, b in self.budgets_ms):
            raise ValueError(f"budgets_ms must name stages of {STAGES} with budgets > 0, got {self.budgets_ms}")
        if self.deadline_s <= 0 or self.window < 2 or not 0 < self.degraded_fraction < 1 \
                or self.degraded_window_s <= 0 or self.warmup_decisions < 0 or self.degraded_min_decisions < 1 \
                or not 0 <= self.recover_fraction <= self.degraded_fraction:
            raise ValueError(f"invalid budget settings: {self}")

    @property
    def budgets(self) -> dict[str, float]:
        return dict(self.budgets_ms)


@dataclass(frozen=True)
class DecisionTimings:
    """Wall time of one decision's stages in ms (time.perf_counter)."""

    estimate_ms: float = 0.0
    round1_ms: float = 0.0
    round2_ms: float = 0.0
    scoring_ms: float = 0.0
    total_ms: float = 0.0

    def get(self, stage: str) -> float:
        return getattr(self, f"{stage}_ms")


class LatencyMonitor:
    """Rolling p50/p99 per stage, per-stage overruns, deadline misses and the health state."""

    def __init__(self, config: BudgetConfig = BudgetConfig()) -> None:
        self.config = config
        self._samples = np.zeros((len(STAGES), config.window))
        self._n = 0
        self._seen = 0
        self.overruns = dict.fromkeys(STAGES, 0)
        self.misses = 0
        self.decisions = 0
        self._events: deque[tuple[float, bool]] = deque()
        self._budgets = [(i, config.budgets[s]) for i, s in enumerate(STAGES) if s in config.budgets]
        self.health = Health.OK

    @property
    def warming_up(self) -> bool:
        return self._seen < self.config.warmup_decisions

    def record(self, timings: DecisionTimings, missed: bool, now_s: float | None = None) -> Health:
        """Add one decision (timings, whether its deadline was missed) at ``now_s`` (time.monotonic)."""
        self._seen += 1
        if self._seen <= self.config.warmup_decisions:
            return self.health
        now_s = time.monotonic() if now_s is None else now_s
        col = self._n % self.config.window
        for i, s in enumerate(STAGES):
            self._samples[i, col] = timings.get(s)
        self._n += 1
        for i, budget in self._budgets:
            if self._samples[i, col] > budget:
                self.overruns[STAGES[i]] += 1
        self.decisions += 1
        self.misses += int(missed)
        self._events.append((now_s, bool(missed)))
        while self._events and self._events[0][0] < now_s - self.config.degraded_window_s:
            self._events.popleft()
        c = self.config
        if len(self._events) >= c.degraded_min_decisions:
            frac = sum(m for _, m in self._events) / len(self._events)
            if frac > c.degraded_fraction:
                self.health = Health.DEGRADED
            elif frac <= c.recover_fraction:
                self.health = Health.OK
        return self.health

    def percentile_ms(self, stage: str, q: float) -> float:
        """The q-th percentile (0–100) of a stage over the rolling window (NaN before any sample)."""
        n = min(self._n, self.config.window)
        if n == 0:
            return float("nan")
        return float(np.percentile(self._samples[STAGES.index(stage), :n], q))

    def summary(self) -> dict:
        """p50/p99 per stage, overruns, misses and health as plain data."""
        return {"health": self.health.value, "decisions": self.decisions, "misses": self.misses,
                "overruns": dict(self.overruns),
                "p50_ms": {s: self.percentile_ms(s, 50) for s in STAGES},
                "p99_ms": {s: self.percentile_ms(s, 99) for s in STAGES}}


class PlanPublisher:
    """Applies the missed-deadline rule between the planner and the command stream.

    ``publish`` takes a finished decision's plan (H, 13) and returns the K commands to execute.
    A rejected plan (bad input or output, ``plan=None``; or a plan of the wrong shape or with a
    non-finite value) is answered with neutral and clears the previous plan: there is nothing safe
    left to continue. A late decision's continuation holds the gripper target last published.
    """

    def __init__(self, monitor: LatencyMonitor | None = None) -> None:
        self.monitor = LatencyMonitor() if monitor is None else monitor
        self._neutral = neutral_command()
        self._plan = np.tile(self._neutral, (H, 1))
        self._next = H
        self._out = np.zeros((K, len(COMMAND_LOW)), np.float32)
        self._gripper = self._neutral[JOINT_TARGETS.start]  # the gripper target last published
        self.rejected = 0

    def publish(self, plan: np.ndarray | None, started_s: float, timings: DecisionTimings,
                now_s: float | None = None) -> tuple[np.ndarray, bool]:
        """(commands (K, 13), fresh): fresh is False when the plan was late or rejected.

        plan: the decision's command sequence (H, 13), None when it was rejected.
        started_s, now_s: time.monotonic at the decision's start and end.
        """
        now_s = time.monotonic() if now_s is None else now_s
        late = now_s - started_s > self.monitor.config.deadline_s
        self.monitor.record(timings, late, now_s)
        out = self._out
        if plan is not None:
            plan = np.asarray(plan, np.float32)
            if plan.shape != self._plan.shape or not np.isfinite(plan).all():
                plan = None  # a plan the runtime could not have made: rejected like a bad decision
        if plan is None:
            self.rejected += 1
            self._plan[:] = self._neutral
            self._next = H
            out[:] = self._neutral
            self._gripper = self._neutral[JOINT_TARGETS.start]
            return out.copy(), False
        if not late:
            self._plan[:] = plan
            self._next = 0
            out[:] = self._plan[:K]
        else:
            for k in range(K):
                i = self._next + k
                out[k] = self._plan[i] if i < H else self._neutral
            out[:, JOINT_TARGETS.start] = self._gripper  # a continuation never opens or closes the gripper
        self._next += K
        np.clip(out, COMMAND_LOW, COMMAND_HIGH, out=out)
        self._gripper = out[K - 1, JOINT_TARGETS.start]  # what was last published, late decisions included
        return out.copy(), not late
