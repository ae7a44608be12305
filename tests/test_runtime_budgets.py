"""Latency budgets, the missed-deadline rule and the DEGRADED state (DESIGN.md §11.4)."""

from __future__ import annotations

import numpy as np
import pytest

from aquawam_edge.budgets import BudgetConfig, DecisionTimings, Health, LatencyMonitor, PlanPublisher
from aquawam_edge.layout import JOINT_TARGETS, THRUSTERS, H, K, neutral_command

FAST = DecisionTimings(1.0, 2.0, 2.0, 0.5, 5.5)
SLOW = DecisionTimings(1.0, 2.0, 9.0, 0.5, 12.5)


def _monitor(**overrides) -> LatencyMonitor:
    return LatencyMonitor(BudgetConfig(**{"warmup_decisions": 0, **overrides}))


def test_rolling_percentiles_and_stage_overruns():
    m = _monitor(window=100)
    for i in range(200):
        m.record(DecisionTimings(total_ms=float(i % 100)), missed=False, now_s=i * 0.5)
    assert m.percentile_ms("total", 50) == pytest.approx(49.5)
    assert m.percentile_ms("total", 99) == pytest.approx(98.01)
    assert m.overruns["total"] == 2 * 87  # values 13..99 exceed the 12 ms budget
    assert m.summary()["p50_ms"]["total"] == pytest.approx(49.5)


def test_warm_up_decisions_are_excluded():
    m = LatencyMonitor(BudgetConfig(warmup_decisions=3))
    for i in range(3):
        assert m.warming_up
        m.record(SLOW, missed=True, now_s=float(i))
    assert not m.warming_up and m.misses == 0 and m.decisions == 0 and m.health is Health.OK


def test_more_than_20_percent_misses_over_10_s_is_degraded_and_recovers():
    m = _monitor()
    t = 0.0
    for i in range(20):  # 10 s at 2 Hz, every 4th missed: 25 %
        m.record(FAST, missed=(i % 4 == 0), now_s=t)
        t += 0.5
    assert m.health is Health.DEGRADED
    for _ in range(20):  # the next 10 s clean: old misses leave the window
        m.record(FAST, missed=False, now_s=t)
        t += 0.5
    assert m.health is Health.OK


def test_one_miss_right_after_warm_up_or_a_pause_is_not_degraded():
    """One late decision is not "> 20 % of the last 10 s" while the window holds almost nothing:
    the fraction is judged from 5 decisions on (it was 1/1 = 100 % at the first one)."""
    m = LatencyMonitor(BudgetConfig())  # 3 warm-up decisions
    for i in range(3):
        m.record(FAST, missed=False, now_s=i * 0.5)
    assert m.record(SLOW, missed=True, now_s=1.5) is Health.OK
    for i in range(4, 24):  # clean, 10 s at 2 Hz
        m.record(FAST, missed=False, now_s=i * 0.5)
    t = 12.0 + 30.0  # a pause (disarmed): the window empties
    assert m.record(SLOW, missed=True, now_s=t) is Health.OK
    for i in range(1, 4):
        assert m.record(FAST, missed=False, now_s=t + 0.5 * i) is Health.OK
    assert m.record(SLOW, missed=True, now_s=t + 2.0) is Health.DEGRADED  # 2 of 5 = 40 %: judged now
    # ... and a runtime whose decisions are late is DEGRADED by its 5th decision after warm-up
    m = _monitor()
    assert [m.record(SLOW, missed=True, now_s=0.5 * i).value for i in range(5)] == ["ok"] * 4 + ["degraded"]


def test_degraded_needs_the_fraction_to_halve_before_it_ends():
    """A miss rate hovering at the threshold does not toggle DEGRADED (and the operator's
    STATUSTEXT) with every decision: it ends at 10 % or less."""
    m = _monitor()
    t, states = 0.0, []
    for i in range(80):  # 10 s windows of 20; misses at 5 of every 21 decisions: 19–25 %
        states.append(m.record(FAST, missed=(i % 21) in (0, 4, 8, 12, 16), now_s=t))
        t += 0.5
    changes = sum(a is not b for a, b in zip(states, states[1:]))
    assert states[-1] is Health.DEGRADED and changes == 1
    for _ in range(9):  # clean decisions push misses out: 3 in 20 (15 %) is still degraded
        m.record(FAST, missed=False, now_s=t)
        t += 0.5
    frac = sum(mi for _, mi in m._events) / len(m._events)
    assert 0.1 < frac <= 0.2 and m.health is Health.DEGRADED
    while m.health is Health.DEGRADED:
        m.record(FAST, missed=False, now_s=t)
        t += 0.5
    assert sum(mi for _, mi in m._events) / len(m._events) <= 0.1


def test_exactly_20_percent_is_not_degraded():
    m = _monitor()
    states = [m.record(FAST, missed=(i % 5 == 4), now_s=i * 0.5) for i in range(20)]
    assert states == [Health.OK] * 20


def _plan(value: float) -> np.ndarray:
    p = np.tile(neutral_command(), (H, 1))
    p[:, THRUSTERS] = value
    p[:, 0] = np.linspace(0, 0.95, H)  # a distinct value per step
    return p


def test_a_fresh_plan_is_published_and_a_late_one_never_is():
    pub = PlanPublisher(_monitor(deadline_s=0.1))
    cmds, fresh = pub.publish(_plan(0.3), started_s=0.0, timings=FAST, now_s=0.01)
    assert fresh
    np.testing.assert_array_equal(cmds, _plan(0.3)[:K])
    late, fresh = pub.publish(_plan(0.9), started_s=0.5, timings=SLOW, now_s=0.7)
    assert not fresh and pub.monitor.misses == 1
    assert not np.isclose(late[:, 1], 0.9).any(), "the stale plan must not be published"
    np.testing.assert_array_equal(late, _plan(0.3)[K:2 * K])  # the previous plan continues


def test_a_continued_plan_runs_out_into_neutral_and_holds_the_gripper():
    pub = PlanPublisher(_monitor(deadline_s=0.1))
    plan = _plan(0.3)
    plan[:, JOINT_TARGETS.start] = 0.015
    pub.publish(plan, 0.0, FAST, 0.01)
    outs = [pub.publish(_plan(0.9), 1.0, SLOW, 2.0)[0] for _ in range(4)]
    np.testing.assert_array_equal(outs[2], plan[3 * K:4 * K])
    neutral = neutral_command()
    neutral[JOINT_TARGETS.start] = 0.015
    np.testing.assert_array_equal(outs[3], np.tile(neutral, (K, 1)))


def test_a_rejected_plan_emits_neutral_and_clears_the_previous_plan():
    pub = PlanPublisher(_monitor())
    pub.publish(_plan(0.3), 0.0, FAST, 0.01)
    cmds, fresh = pub.publish(None, 0.5, FAST, 0.51)
    assert not fresh and pub.rejected == 1
    np.testing.assert_array_equal(cmds, np.tile(neutral_command(), (K, 1)))
    cmds, _ = pub.publish(_plan(0.9), 1.0, SLOW, 2.0)  # late after a rejection: still neutral
    np.testing.assert_array_equal(cmds, np.tile(neutral_command(), (K, 1)))


def test_a_continuation_holds_the_gripper_last_published_not_a_step_never_sent():
    """A plan that closes the jaws at step 7: the first late decision continues steps 5–9 with the
    gripper as published (open), and so does the second, though the plan's step 9 is closed."""
    pub = PlanPublisher(_monitor(deadline_s=0.1))
    plan = _plan(0.3)
    plan[7:, JOINT_TARGETS.start] = 0.015
    pub.publish(plan, 0.0, FAST, 0.01)
    for _ in range(3):
        late, fresh = pub.publish(_plan(0.9), 1.0, SLOW, 2.0)
        assert not fresh and not late[:, JOINT_TARGETS.start].any()


@pytest.mark.parametrize("bad", [np.nan, np.inf, "shape"])
def test_a_non_finite_or_misshapen_plan_is_rejected_never_clipped_into_thrust(bad):
    pub = PlanPublisher(_monitor())
    pub.publish(_plan(0.3), 0.0, FAST, 0.01)
    plan = _plan(0.3)
    if bad == "shape":
        plan = plan[:K]
    else:
        plan[0, 1] = bad
    cmds, fresh = pub.publish(plan, 0.5, FAST, 0.51)
    assert not fresh and pub.rejected == 1
    np.testing.assert_array_equal(cmds, np.tile(neutral_command(), (K, 1)))


def test_budget_config_validates():
    with pytest.raises(ValueError, match="stages"):
        BudgetConfig(budgets_ms=(("decode", 1.0),))
    with pytest.raises(ValueError):
        BudgetConfig(degraded_fraction=1.5)
    with pytest.raises(ValueError):
        BudgetConfig(recover_fraction=0.3)  # above the fraction that enters DEGRADED
    with pytest.raises(ValueError):
        BudgetConfig(degraded_min_decisions=0)


def test_a_slow_planner_goes_degraded_and_never_publishes_its_late_plans():
    import time

    from aquawam_edge.planner import Planner
    from fakes.runtime_fakes import ToyPredictor, ToyWorld, play_library

    class SlowToy(ToyPredictor):
        def imagine(self, state, history, actions):
            time.sleep(0.006)
            return super().imagine(state, history, actions)

    planner = Planner(SlowToy(19), ToyPredictor(35), play_library())
    pub = PlanPublisher(LatencyMonitor(BudgetConfig(deadline_s=0.01, warmup_decisions=1)))
    w = ToyWorld()
    fresh_count = 0
    for _ in range(8):
        d = planner.decide(w.observe((0.2, 0.0, 0.0)))
        cmds, fresh = pub.publish(None if d.mode == "rejected" else d.plan, d.started_s, d.timings)
        fresh_count += fresh
        assert not fresh or np.array_equal(cmds, d.plan[:K])
        w.execute(cmds)
    assert fresh_count == 0 and pub.monitor.misses == 7
    assert pub.monitor.health is Health.DEGRADED
    np.testing.assert_array_equal(cmds, np.tile(neutral_command(), (K, 1)))  # nothing was ever published
