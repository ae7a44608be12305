"""The decision's input checks (validation.py) give the verdicts of their rule on every
kind of bad number: their one-pass fast paths (everything finite and in range) change nothing but
their cost.

The rule (DESIGN.md §11.8), written out here as the reference: a state or history channel that must
be known (required) is finite; every finite value lies within its range; a non-finite value is
allowed only where the channel may be unknown (the DVL's without bottom lock, the object's when it
is not seen), and with the DVL a history row's missing velocity or altitude is the present one."""

from __future__ import annotations

import numpy as np
import pytest

from aquawam_edge.layout import FULL, H, neutral_command
from aquawam_edge.validation import InputBounds, InputCheck

BAD = (np.nan, np.inf, -np.inf, 1e6, -1e6)
_DVL = np.zeros(FULL.dim, bool)
_DVL[FULL.velocity] = True
_DVL[FULL.altitude] = True


def _rule(check: InputCheck, x: np.ndarray, required: np.ndarray) -> bool:
    finite = np.isfinite(x)
    with np.errstate(invalid="ignore"):
        inside = (x >= check.low) & (x <= check.high)
    return bool(finite[..., required].all() and (inside | ~finite).all())


def _state(rng) -> np.ndarray:
    s = np.zeros(FULL.dim, np.float32)
    s[FULL.depth], s[FULL.altitude] = 5.0, 3.0
    s[FULL.velocity] = rng.uniform(-0.2, 0.2, 3)
    s[FULL.object_pos] = rng.uniform(-0.1, 0.1, 3)
    return s


def _spoil(rng, x: np.ndarray, p: float) -> np.ndarray:
    """x with each value replaced by a bad one (non-finite or far out of range) with probability p."""
    x = x.copy()
    flat = x.reshape(-1)
    hit = rng.random(flat.size) < p
    flat[hit] = rng.choice(BAD, hit.sum())
    return x


@pytest.mark.parametrize("dvl_valid", [True, False])
@pytest.mark.parametrize("object_visible", [True, False])
def test_the_state_check_gives_the_rules_verdict(dvl_valid, object_visible):
    check = InputCheck(InputBounds())
    rng = np.random.default_rng(0)
    required = check.required[int(dvl_valid)][int(object_visible)]
    verdicts = []
    for i in range(3000):
        s = _spoil(rng, _state(rng), p=(0.0, 0.01, 0.05)[i % 3])
        if i % 7 == 0:  # the unknown channels left unknown, as the runtime sends them
            if not dvl_valid:
                s[_DVL] = np.nan
            if not object_visible:
                s[FULL.object_pos.start:FULL.object_rot.stop] = np.nan
        got = check.state(s, dvl_valid, object_visible)
        assert got == _rule(check, s, required), s
        verdicts.append(got)
    assert any(verdicts) and not all(verdicts)  # both verdicts were reached


@pytest.mark.parametrize("dvl_valid", [True, False])
def test_the_history_check_gives_the_rules_verdict_and_fill(dvl_valid):
    check = InputCheck(InputBounds())
    rng = np.random.default_rng(1)
    verdicts, unknown_kept = [], 0
    for i in range(2000):
        state = _state(rng)
        rows = np.tile(np.concatenate([state, neutral_command()]).astype(np.float32), (16, 1))
        rows[:, :FULL.dim] += rng.normal(0.0, 1e-3, (16, FULL.dim)).astype(np.float32)
        p = (0.0, 0.002, 0.02)[i % 3]
        rows[:, :FULL.dim] = _spoil(rng, rows[:, :FULL.dim], p)
        if i % 5 == 0:
            rows[:, FULL.dim:] = _spoil(rng, rows[:, FULL.dim:], p)
        if i % 4 == 0:  # rows whose DVL reading was lost
            lost = rng.random(16) < 0.3
            rows[np.ix_(lost, np.flatnonzero(_DVL))] = np.nan
        want_rows = rows.copy()
        cmd = want_rows[:, FULL.dim:]
        with np.errstate(invalid="ignore"):
            want = bool(np.isfinite(cmd).all() and (cmd >= check.cmd_low).all() and (cmd <= check.cmd_high).all())
        want = want and _rule(check, want_rows[:, :FULL.dim], check.hist_required)
        if want and dvl_valid:
            np.copyto(want_rows[:, :FULL.dim], state, where=_DVL & ~np.isfinite(want_rows[:, :FULL.dim]))
        unknown = not np.isfinite(rows[:, :FULL.dim]).all()
        got = check.history(rows, state, dvl_valid)
        assert got == want
        if got:
            np.testing.assert_array_equal(rows, want_rows)
            unknown_kept += unknown  # accepted with lost readings: filled (DVL) or left as they were
        verdicts.append(got)
    assert any(verdicts) and not all(verdicts) and unknown_kept
