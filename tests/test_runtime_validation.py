"""The planner's check of every predicted state (validation.OutputCheck): finite and within bounds."""

from __future__ import annotations

import numpy as np
import pytest

from aquawam_edge.layout import FULL, VEHICLE
from aquawam_edge.validation import InputBounds, InputCheck, OutputCheck


@pytest.fixture(scope="module")
def check() -> OutputCheck:
    return OutputCheck(InputCheck(InputBounds()), 3.0)


@pytest.mark.parametrize("s", [VEHICLE.dim, FULL.dim])
def test_float32_states_are_judged_exactly_as_against_the_float64_bounds(check, s):
    """The float32 bounds (rounded inward) accept a float32 value exactly when the float64 bounds do:
    each channel set to the float32 neighbours of its bounds, one at a time."""
    inside = ((check.low[:s] + check.high[:s]) / 2).astype(np.float32)
    inside[FULL.velocity] = 0.0
    assert check(np.tile(inside, (2, 20, 1)))
    for bound in (check.low[:s], check.high[:s]):
        b32 = bound.astype(np.float32)
        for value in (np.nextafter(b32, np.float32(-np.inf)), b32, np.nextafter(b32, np.float32(np.inf))):
            for ch in range(s):
                x = np.tile(inside, (2, 20, 1))
                x[1, 7, ch] = value[ch]
                want = bool(np.logical_and(x >= check.low[:s], x <= check.high[:s]).all())
                assert check(x) == want == check(x.astype(np.float64)), (ch, float(value[ch]))


def test_non_finite_and_out_of_range_states_are_refused(check):
    x = np.zeros((4, 20, FULL.dim), np.float32)
    x[..., FULL.depth] = 5.0
    x[..., FULL.accel] = (0.0, 0.0, -9.81)
    assert check(x)
    for bad in (np.nan, np.inf, -np.inf, 4.0):  # 4 m/s: beyond the predicted-speed limit of 3
        y = x.copy()
        y[2, 19, FULL.velocity.start] = bad
        assert not check(y)
