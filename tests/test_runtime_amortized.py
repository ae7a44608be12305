"""The "w/o imagination" ablation (aquawam_edge.amortized): one forward pass of an action head where
the planner imagines, everything else the planner's."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from aquawam_edge.amortized import AmortizedPlanner
from aquawam_edge.layout import (COMMAND_DIM, DT_S, FULL, GRIPPER_CLOSED_M, JOINT_TARGETS, READY_POSE, THRUSTERS, H,
                                 K, neutral_command)
from aquawam_edge.mixer import mix
from aquawam_edge.planner import PlannerConfig
from aquawam_edge.scores import pulse_target_body
from fakes.runtime_fakes import FakeEstimator, FakeOutcome, ToyWorld, object_world, rest_state

ROOT = Path(__file__).resolve().parents[1]


class LawHead:
    """A velocity law as the head (feed-forward through the toy's dead band, plus k (g − v)), arm commands that must be
    discarded (the planner keeps the present joint targets). Records what it was asked."""

    def __init__(self, state_dim: int, gain: float = 3.0, value: float | None = None) -> None:
        self.state_dim, self.gain, self.value = state_dim, gain, value
        self.goals: list[np.ndarray] = []

    def act(self, state, history, goal):
        assert state.shape == (self.state_dim,) and history.shape == (16, self.state_dim + COMMAND_DIM)
        self.goals.append(np.array(goal, float))
        body = np.zeros(6)
        g = np.asarray(goal, float)  # the toy's steady state (v = 0.525 (u − 0.12)), plus feedback
        body[:3] = np.clip(np.sign(g) * 0.12 + g / 0.525 + self.gain * (g - state[FULL.velocity]), -1, 1)
        a = np.tile(neutral_command(), (K, 1))
        a[:, THRUSTERS] = mix(body)
        a[:, JOINT_TARGETS] = 0.123  # not the arm's present targets
        if self.value is not None:
            a[2, 0] = self.value
        return a.astype(np.float32)


def _make(world=None, heads=None, outcome=True, **cfg):
    world = world or ToyWorld()
    heads = heads or {19: LawHead(19), 35: LawHead(35)}
    p = AmortizedPlanner(heads, FakeEstimator(lambda: world.state[FULL.velocity]),
                         FakeOutcome() if outcome else None, PlannerConfig(**cfg))
    return p, world


def test_a_cruise_decision_is_one_forward_pass_toward_the_goal_velocity():
    p, w = _make()
    goal = np.array([0.2, 0.05, 0.0])
    d = p.decide(w.observe(goal))
    assert d.mode == "cruise" and d.commands.shape == (K, 13) and d.plan.shape == (H, 13)
    assert len(p.heads[19].goals) == 1 and not p.heads[35].goals
    np.testing.assert_allclose(p.heads[19].goals[0], goal)
    np.testing.assert_allclose(d.plan[:, JOINT_TARGETS], np.broadcast_to(READY_POSE, (H, 5)), atol=1e-6)
    assert not d.plan[K:, THRUSTERS].any(), "after the head's K steps the plan coasts"
    assert d.timings.round1_ms > 0 and d.timings.round2_ms == 0 and d.timings.scoring_ms == 0
    # nothing is imagined: the future is the present state, held
    np.testing.assert_allclose(d.future, np.broadcast_to(w.state[:19], (H, 19)))
    for _ in range(20):
        w.execute(p.decide(w.observe(goal)).commands)
    np.testing.assert_allclose(w.state[FULL.velocity], goal, atol=0.03)


def test_within_reach_the_full_head_is_asked_for_the_displacement_over_the_horizon():
    obj = np.array([0.05, 0.02, 0.03])
    p, w = _make(object_world(obj))
    d = p.decide(w.observe(object_visible=True))
    assert d.mode == "pulse" and len(p.heads[35].goals) == 1 and not p.heads[19].goals
    want = pulse_target_body(obj, p.config.pulse_score) / (H * DT_S)
    np.testing.assert_allclose(p.heads[35].goals[0], want, atol=1e-6)


def test_the_gripper_closes_on_the_present_state_in_the_window_and_stays_closed():
    p, w = _make(object_world((0.0, 0.0, 0.012)))
    d = p.decide(w.observe(object_visible=True))
    assert d.close_gripper and d.p_hold == pytest.approx(0.9) and p.events["grasp_closures"] == 1
    assert (d.plan[:, JOINT_TARGETS.start] == GRIPPER_CLOSED_M).all()
    w.execute(d.commands)
    d = p.decide(w.observe(object_visible=True))
    assert (d.plan[:, JOINT_TARGETS.start] == GRIPPER_CLOSED_M).all(), "a closed gripper stays closed"


def test_the_gripper_stays_open_outside_the_window_or_when_moving():
    p, w = _make(object_world((0.05, 0.02, 0.03)))
    d = p.decide(w.observe(object_visible=True))
    assert not d.close_gripper and np.isnan(d.p_hold)
    s = rest_state()
    s[FULL.object_pos] = (0.0, 0.0, 0.012)
    s[FULL.velocity] = (0.05, 0.0, 0.0)
    p, w = _make(ToyWorld(s))
    assert not p.decide(w.observe(object_visible=True)).close_gripper


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_a_non_finite_head_output_rejects_the_plan(value):
    p, w = _make(heads={19: LawHead(19, value=value), 35: LawHead(35)})
    d = p.decide(w.observe((0.2, 0.0, 0.0)))
    assert d.mode == "rejected" and p.events["rejected_output"] == 1
    assert np.array_equal(d.commands, np.tile(neutral_command(), (K, 1)))


def test_blind_decisions_keep_the_planners_trust_bound():
    p, w = _make()
    for _ in range(4):  # slower than the blind speed cap, so the planner bounds instead of braking
        w.execute(p.decide(w.observe((0.1, 0.0, 0.0))).commands)
    s = w.observe((0.0, 0.1, 0.0), dvl_valid=False)
    s.state[FULL.velocity] = np.nan
    d = p.decide(s)
    assert d.blind and d.adjusted == "trust" and p.events["blind_decisions"] == 1


def test_heads_must_cover_both_scales():
    with pytest.raises(ValueError, match="action heads"):
        AmortizedPlanner({19: LawHead(19)})
    with pytest.raises(ValueError, match="action heads"):
        AmortizedPlanner({19: LawHead(19), 35: LawHead(19)})


SCRIPT = r"""
import json, sys
from dataclasses import replace
import numpy as np
from aquawam_edge import layout
from aquawam_edge.bundle import load_bundle
from aquawam_edge.errors import BundleError
from aquawam_edge.imagination import networks_from_bundle
from export.random_bundle import random_bundle
from benchmarks.runtime_policy import RuntimePolicy
from sim.rollout import run_trial
from sim.tasks.worlds import trial_spec

random_bundle(sys.argv[1] + "/amo", width=32, token_dim=8, fp16=False, amortized=True)
random_bundle(sys.argv[1] + "/plain", width=32, token_dim=8, fp16=False)
try:
    networks_from_bundle(load_bundle(sys.argv[1] + "/plain"), shards=1).amortized_planner()
    refused = ""
except BundleError as exc:
    refused = str(exc)
spec = replace(trial_spec("pick red shallow", 0), episode_s=6.0)
pol = RuntimePolicy(sys.argv[1] + "/amo", amortized=True)
ep = run_trial(pol, spec)
c = ep.commands
print(json.dumps({"n": len(ep.trajectory), "finite": bool(np.isfinite(c).all()),
                  "in_range": bool((c >= layout.COMMAND_LOW - 1e-6).all() and (c <= layout.COMMAND_HIGH + 1e-6).all()),
                  "planner": type(pol.planner).__name__, "events": pol.planner.events,
                  "heads": sorted(pol.planner.heads), "refused": refused}))
"""


def test_the_amortized_policy_flies_a_bundles_action_heads():
    pytest.importorskip("torch")
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:  # a fresh interpreter: the runtime's global thread pool
        res = subprocess.run([sys.executable, "-c", SCRIPT, tmp], cwd=ROOT, capture_output=True, text=True,
                             timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["planner"] == "AmortizedPlanner" and out["heads"] == [19, 35]
    assert out["n"] == 61 and out["finite"] and out["in_range"]
    assert out["events"]["decisions"] == 12 and out["events"]["rejected_input"] == 0
    assert "no amortized_policy graphs" in out["refused"]
