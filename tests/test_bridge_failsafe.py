"""The companion-side failsafe state machine on an injected clock (DESIGN.md §11 items 1, 3)."""

from __future__ import annotations

import numpy as np
import pytest

from aquawam_edge.layout import neutral_command
from firmware_bridge.failsafe import Action, CompanionFailsafe, FailsafeConfig, FailsafeState
from tests.fakes.clock import FakeClock

TICK_S = 0.1  # the bridge's 10 Hz command period


def _make(**overrides):
    clock = FakeClock()
    fs = CompanionFailsafe(FailsafeConfig(**overrides), clock)
    fs.vehicle(armed=True, mode="MANUAL")
    return fs, clock


def _cmd(value: float = 0.4) -> np.ndarray:
    c = neutral_command()
    c[:8] = value
    return c


def _tick(fs, clock):
    clock.advance(TICK_S)
    fs.vehicle(armed=True, mode="MANUAL")
    return fs.decide()


def test_fresh_plan_is_sent():
    fs, _ = _make()
    assert fs.plan(_cmd(), plan_id=1)
    d = fs.decide()
    assert d.action is Action.SEND and d.state is FailsafeState.ACTIVE
    np.testing.assert_allclose(d.command, _cmd())


def test_stale_plan_goes_neutral_within_100_ms_then_silent_after_a_further_second():
    fs, clock = _make()
    fs.plan(_cmd(), plan_id=1)
    t_plan = clock()
    first_neutral = first_silent = None
    for _ in range(40):
        d = _tick(fs, clock)
        if d.action is Action.NEUTRAL and first_neutral is None:
            first_neutral = clock() - t_plan
            np.testing.assert_allclose(d.command, neutral_command())
        if d.action is Action.NOTHING and first_silent is None:
            first_silent = clock() - t_plan
        if first_neutral is None:
            assert d.action is Action.SEND
    assert 1.0 <= first_neutral <= 1.1 + 1e-9
    assert 2.0 <= first_silent <= 2.1 + 1e-9


def test_last_non_neutral_command_is_never_repeated():
    fs, clock = _make()
    fs.plan(_cmd(0.7), plan_id=5)
    sent_after_stale = []
    for i in range(30):
        if i > 12:  # a stalled planner that wakes up and re-publishes its old plan
            assert not fs.plan(_cmd(0.7), plan_id=5)
            assert not fs.plan(_cmd(0.7), plan_id=4)
        d = _tick(fs, clock)
        if clock() - 100.0 > 1.0:
            sent_after_stale.append(d.action)
    assert Action.SEND not in sent_after_stale
    assert fs.rejected_plans == 2 * 17
    assert fs.plan(_cmd(0.2), plan_id=6) and fs.decide().action is Action.SEND  # a newer plan resumes


def test_steps_of_a_live_plan_update_without_refreshing_it():
    fs, clock = _make()
    fs.plan(_cmd(0.1), plan_id=1)
    for k in range(9):
        clock.advance(TICK_S)
        assert fs.plan(_cmd(0.1 + 0.01 * k), plan_id=1)
    clock.advance(0.2)
    assert not fs.plan(_cmd(0.3), plan_id=1)  # 1.1 s old: stale, refused
    assert fs.decide().action is Action.NEUTRAL


def test_non_neutral_only_when_armed_and_in_an_allowed_mode():
    fs, clock = _make()
    fs.plan(_cmd(), plan_id=1)
    fs.vehicle(armed=False, mode="MANUAL")
    assert fs.decide().action is Action.NEUTRAL and fs.state is FailsafeState.INHIBITED
    fs.vehicle(armed=True, mode="STABILIZE")
    assert fs.decide().action is Action.NEUTRAL
    fs.vehicle(armed=True, mode="MANUAL")
    assert fs.decide().action is Action.SEND


def test_stale_vehicle_heartbeat_inhibits():
    fs, clock = _make()
    fs.plan(_cmd(), plan_id=1)
    clock.advance(0.1)
    assert fs.decide().action is Action.SEND
    for k in range(2, 12):  # keep the plan fresh, but the vehicle goes quiet for 2.6 s
        clock.advance(0.25)
        fs.plan(_cmd(), plan_id=k)
    assert fs.decide().action is Action.NEUTRAL and fs.state is FailsafeState.INHIBITED


def test_bad_plans_are_refused():
    fs, _ = _make()
    bad = _cmd()
    bad[3] = np.nan
    assert not fs.plan(bad, 1)
    too_big = _cmd(1.5)
    assert not fs.plan(too_big, 2)
    assert not fs.plan(np.zeros(5), 3)
    assert fs.decide().action is Action.NEUTRAL and fs.state is FailsafeState.WAITING


def test_heartbeats_at_least_1_hz_in_every_state():
    fs, clock = _make()
    fs.plan(_cmd(), plan_id=1)
    sent = []
    for _ in range(50):  # through ACTIVE, NEUTRAL and SILENT
        _tick(fs, clock)
        if fs.heartbeat_due():
            fs.heartbeat_sent()
            sent.append(clock())
    assert np.max(np.diff(sent)) <= 1.0 + 1e-9 and 9 <= len(sent) <= 11  # 5 s at 2 Hz


def test_events_record_the_transitions():
    fs, clock = _make()
    fs.plan(_cmd(), plan_id=1)
    for _ in range(25):
        _tick(fs, clock)
    states = [to for _, _, to in fs.events]
    assert states == [FailsafeState.ACTIVE, FailsafeState.NEUTRAL, FailsafeState.SILENT]


def test_config_validation():
    with pytest.raises(ValueError, match="heartbeat_period_s"):
        FailsafeConfig(heartbeat_period_s=2.0)
    with pytest.raises(ValueError, match="plan_timeout_s"):
        FailsafeConfig(plan_timeout_s=0)


def test_without_any_plan_neutral_then_silent_two_seconds_after_the_first_tick():
    fs, clock = _make()
    actions = [_tick(fs, clock).action for _ in range(30)]  # 3 s of a runtime that never answers (2 s: tick 20 or, by float sums, 21)
    first_silent = actions.index(Action.NOTHING)
    assert set(actions[:first_silent]) == {Action.NEUTRAL} and fs.state is FailsafeState.SILENT
    assert 20 <= first_silent <= 21 and set(actions[first_silent:]) == {Action.NOTHING}
    assert fs.plan(_cmd(), plan_id=1) and _tick(fs, clock).action is Action.SEND  # a plan still ends it


def test_a_bad_step_rejects_its_plan_thrusters_neutral_joints_kept_none_of_it_again():
    fs, clock = _make()
    good = _cmd(0.4)
    good[8] = 0.015  # gripper closed on an object
    assert fs.plan(good, plan_id=1)
    assert _tick(fs, clock).action is Action.SEND
    bad = good.copy()
    bad[2] = np.nan
    assert not fs.plan(bad, plan_id=1)
    d = _tick(fs, clock)
    assert d.action is Action.SEND and not d.command[:8].any() and d.command[8] == pytest.approx(0.015)
    assert not fs.plan(good, plan_id=1)  # the rest of the rejected plan is refused
    assert not _tick(fs, clock).command[:8].any()
    assert not fs.plan(_cmd(2.0), plan_id=2)  # a newer plan that is itself bad: rejected too
    assert not fs.plan(good, plan_id=2)
    assert fs.plan(good, plan_id=3) and _tick(fs, clock).command[0] == pytest.approx(0.4)
    assert fs.rejected_plans == 4


def test_a_rejected_plan_does_not_refresh_the_clock():
    fs, clock = _make()
    fs.plan(_cmd(), plan_id=1)
    actions = []
    for k in range(2, 32):  # 3 s of plans that are all bad
        bad = _cmd()
        bad[0] = np.inf
        fs.plan(bad, plan_id=k)
        actions.append(_tick(fs, clock).action)
    assert actions[-1] is Action.NOTHING and fs.state is FailsafeState.SILENT
