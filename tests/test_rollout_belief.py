"""The task program moves on the pose a policy believes (sim.rollout): a policy that navigates on
its own estimate (the runtime, dead reckoning once the DVL is lost) gets its goals from where it
thinks it is; the judges still read the truth."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("mujoco")

from aquawam_edge import layout  # noqa: E402
from sim.rollout import run_trial  # noqa: E402
from sim.tasks.worlds import trial_spec  # noqa: E402


class _Still:
    """Neutral commands; records each step's goal displacement and, if asked, believes an offset."""

    def __init__(self, offset=None) -> None:
        self.offset, self.seen, self.truth = offset, [], []

    def reset(self, spec, env) -> None:
        pass

    def act(self, obs, info, step):
        self.seen.append(np.array(step.displacement_ned_m))
        self.truth.append(np.array(info["truth"].position_ned_m))
        return layout.neutral_command()


class _Believer(_Still):
    def believed_position(self, obs, info):
        return None if self.offset is None else np.asarray(info["truth"].position_ned_m) + self.offset


SPEC = replace(trial_spec("goto charge station", 0), episode_s=1.0)


def test_a_policy_that_believes_it_is_elsewhere_is_sent_from_there():
    plain, believer = _Still(), _Believer(np.array([2.0, -1.0, 0.0]))
    run_trial(plain, SPEC)
    run_trial(believer, SPEC)
    # the goal seen from 2 m north, 1 m west of the truth: its displacement is that much shorter/longer
    np.testing.assert_allclose(believer.seen[0], plain.seen[0] - np.array([2.0, -1.0, 0.0]), atol=1e-9)


def test_no_belief_is_the_truth_bit_for_bit():
    plain, believer = _Still(), _Believer(None)  # believed_position returns None: the DVL is valid
    a, b = run_trial(plain, SPEC), run_trial(believer, SPEC)
    np.testing.assert_array_equal(np.array(plain.seen), np.array(believer.seen))
    np.testing.assert_array_equal(a.trajectory.position_ned_m, b.trajectory.position_ned_m)


def test_the_runtime_dead_reckons_from_the_last_fix_once_the_dvl_is_lost():
    """export.runtime_policy.RuntimePolicy.believed_position, on a stub planner and sensors."""
    from export.runtime_policy import RuntimePolicy

    from aquawam_edge.deadreckon import BlindPosition

    pol = RuntimePolicy.__new__(RuntimePolicy)
    pol._blind = BlindPosition()
    pol.planner = SimpleNamespace(velocity_body_m_s=np.array([0.2, 0.0, 0.0]))
    yaw_east = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])  # w x y z: yaw +90°, nose east
    state = np.zeros(layout.FULL.dim, np.float32)
    state[layout.FULL.depth] = 7.5

    def step(pos, valid):
        info = {"truth": SimpleNamespace(position_ned_m=np.array(pos, float)),
                "sensors": SimpleNamespace(imu=SimpleNamespace(attitude_wxyz=yaw_east))}
        return pol.believed_position({"dvl_valid": np.array([int(valid)]), "state": state}, info)

    assert step((1.0, 2.0, 7.0), True) is None  # with the DVL: the program uses the truth
    first = step((5.0, 5.0, 7.0), False)  # lost: from the last fix, not from where the truth went
    np.testing.assert_allclose(first, (1.0, 2.0, 7.5))
    second = step((9.0, 9.0, 7.0), False)  # 0.1 s at 0.2 m/s forward, facing east
    np.testing.assert_allclose(second, (1.0, 2.02, 7.5), atol=1e-9)
