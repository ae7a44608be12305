"""The bridge's per-tick hook: a source's observe_tick sees every 10 Hz state, may ask for a decision at
once (the K-tick cadence then restarts from that tick), hands its context to that decision, and a hook
that raises is counted without stopping the command stream."""

from __future__ import annotations

import numpy as np

from aquawam_edge.layout import THRUSTERS, neutral_command
from aquawam_edge.mixer import mix
from firmware_bridge.bridge import Plan, TickNote
from tests.fakes.lockstep import Lockstep
from tests.fakes.sitl_world import make_bridge, make_sitl


class Hooked:
    """Asks for a decision at the ticks in ``replan_at``; every plan surges for 5 ticks."""

    def __init__(self, replan_at=(), fail_at=()) -> None:
        self.replan_at, self.fail_at = set(replan_at), set(fail_at)
        self.ticks = 0
        self.tick_times: list[float] = []
        self.decided: list[tuple[int, int]] = []  # (tick of the decision, tick named in its context)

    def observe_tick(self, state) -> TickNote:
        i, self.ticks = self.ticks, self.ticks + 1
        self.tick_times.append(state.t_s)
        if i in self.fail_at:
            raise RuntimeError("hook failure")
        return TickNote(replan=i in self.replan_at, context=i)

    def __call__(self, inp):
        self.decided.append((self.ticks - 1, inp.context))
        c = neutral_command()
        c[THRUSTERS] = mix(np.array([0.3, 0, 0, 0, 0, 0]))
        return Plan(np.tile(c, (5, 1)))


def _run(source, seconds: float):
    sitl = make_sitl()
    bridge = make_bridge(sitl, source, dvl=False)
    ls = Lockstep(sitl, bridge)
    ls.call(lambda: bridge.prepare(arm=True, mode="MANUAL"))
    ls.run(seconds)
    return sitl, bridge


def test_observe_tick_sees_every_tick_and_a_replan_restarts_the_cadence():
    source = Hooked(replan_at=(7, 8))
    sitl, bridge = _run(source, 2.0)
    try:
        assert source.ticks == 20 and np.allclose(np.diff(source.tick_times), 0.1)
        # scheduled at 0, 5; at once at 7 (8 asks again, honoured); then every 5 ticks from 8
        assert [t for t, _ in source.decided] == [0, 5, 7, 8, 13, 18]
        assert all(t == ctx for t, ctx in source.decided)  # each decision got its own tick's context
        assert bridge.replans == 2 and bridge.late_plans == 0
    finally:
        sitl.close(), bridge.close()


def test_a_failing_hook_is_counted_and_the_ticks_go_on():
    source = Hooked(fail_at=(0, 3))
    sitl, bridge = _run(source, 1.0)
    try:
        assert bridge.observe_errors == 2 and source.ticks == 10 and len(bridge.log) == 10
        assert [ctx for _, ctx in source.decided] == [None, 5]  # the failed tick decided without context
    finally:
        sitl.close(), bridge.close()


class Ahead(Hooked):
    """Hooked, with ahead(context, command): the tick before each scheduled decision."""

    def __init__(self, replan_at=()) -> None:
        super().__init__(replan_at)
        self.aheads: list[tuple[int, np.ndarray]] = []
        self.last_commands: list[np.ndarray] = []  # VehicleState.last_command at each tick

    def observe_tick(self, state) -> TickNote:
        self.last_commands.append(np.array(state.last_command))
        return super().observe_tick(state)

    def ahead(self, context, command) -> None:
        self.aheads.append((context, command))


def test_ahead_comes_the_tick_before_each_scheduled_decision_with_the_command_the_next_tick_reports():
    """The next decision's last history row pairs this tick's state with the command sent at it:
    the bridge offers it to the source's ahead() then, with the command that the next tick's state
    reports as sent; not before a decision asked at once (a replan), which no tick foresaw."""
    import time

    source = Ahead(replan_at=(7,))
    sitl, bridge = _run(source, 2.0)
    try:
        deadline = time.monotonic() + 2.0
        while len(source.aheads) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [t for t, _ in source.decided] == [0, 5, 7, 12, 17]
        assert [ctx for ctx, _ in source.aheads] == [4, 11, 16] and bridge.worker.aheads == 3
        for tick, command in source.aheads:
            np.testing.assert_array_equal(command, source.last_commands[tick + 1])
            np.testing.assert_array_equal(command, bridge.log[tick].command)
        assert np.any(source.aheads[1][1][THRUSTERS] != neutral_command()[THRUSTERS])  # a plan's surge
    finally:
        sitl.close(), bridge.close()
