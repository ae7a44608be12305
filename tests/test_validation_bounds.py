"""InputBounds refuses a bound that is not a finite number: a NaN bound fails every comparison, so it
would reject every input (and every plan) without saying why."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aquawam_edge.layout import FULL
from aquawam_edge.validation import InputBounds, InputCheck


@pytest.mark.parametrize("overrides, named", [
    (dict(velocity_m_s=math.nan), "velocity_m_s: expected a finite number, found nan"),
    (dict(accel_m_s2=math.inf), "accel_m_s2: expected a finite number, found inf"),
    (dict(command_tol=math.nan), "command_tol: expected a finite number"),
    (dict(joint_vel=True), "joint_vel: expected a finite number, found True"),
    (dict(depth_m=(math.nan, 10.0)), r"depth_m: expected \(low, high\), two finite numbers, found \(nan, 10.0\)"),
    (dict(altitude_m=(0.0, math.inf)), r"altitude_m: expected \(low, high\), two finite numbers"),
    (dict(depth_m=(0.0, 1.0, 2.0)), r"depth_m: expected \(low, high\)"),
])
def test_a_bound_that_is_not_a_finite_number_is_refused(overrides, named):
    with pytest.raises(ValueError, match=named):
        InputBounds(**overrides)


def test_the_default_bounds_still_accept_a_resting_state():
    check = InputCheck(InputBounds())
    state = np.zeros(FULL.dim, np.float32)
    state[FULL.depth] = 5.0
    state[FULL.altitude] = 3.0
    assert check.state(state, dvl_valid=True, object_visible=True)


def test_an_ordered_pair_is_still_required():
    with pytest.raises(ValueError, match="invalid input bounds"):
        InputBounds(depth_m=(10.0, 0.0))
