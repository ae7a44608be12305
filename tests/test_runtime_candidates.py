"""Cruise and pulse candidate sets: counts, shapes, rules of Eq. 4 / App. B, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from aquawam_edge.candidates import CruiseCandidates, CruiseConfig, PulseCandidates, PulseConfig
from aquawam_edge.layout import COMMAND_DIM, JOINT_TARGETS, THRUSTERS, H, K, neutral_command
from aquawam_edge.mixer import mix, unmix
from fakes.runtime_fakes import play_library

LEVEL = np.zeros(2)


def _cruise(**overrides) -> CruiseCandidates:
    return CruiseCandidates(play_library(32), CruiseConfig(**overrides))


def test_cruise_round1_has_128_float32_candidates_with_the_structured_slots():
    c = _cruise()
    cmd = neutral_command()
    cmd[THRUSTERS] = mix(np.array([0.3, 0, 0, 0, 0, 0]))
    a = c.build_round1(cmd, np.zeros(3), np.array([0.2, 0.0, 0.0]), LEVEL)
    assert a.shape == (128, H, COMMAND_DIM) and a.dtype == np.float32
    assert c.config.n_law == 42 and c.config.n_axis == 24 and c.config.n_play == 60
    np.testing.assert_array_equal(a[c.s_repeat], np.tile(cmd, (H, 1)))
    assert not a[c.s_coast, :, THRUSTERS].any()
    surge = unmix(a[: c.config.n_law, 0, THRUSTERS])[:, 0]
    assert (surge > 0).all() and surge.max() <= 1.0 + 1e-6  # the law pushes toward v_g
    lib = {row.tobytes() for row in c.library[:, :, THRUSTERS]}
    assert all(a[i, :, THRUSTERS].tobytes() in lib for i in range(c.s_play.start, 128))
    np.testing.assert_array_equal(a[:, :, JOINT_TARGETS], np.broadcast_to(cmd[JOINT_TARGETS], (128, H, 5)))
    assert (np.abs(a[:, :, THRUSTERS]) <= 1.0).all()


def test_cruise_single_axis_moves_each_move_one_body_axis():
    c = _cruise()
    a = c.build_round1(neutral_command(), np.zeros(3), np.zeros(3), LEVEL)
    body = unmix(a[c.s_axis, 0, THRUSTERS])
    assert ((np.abs(body) > 1e-6).sum(axis=1) == 1).all()
    assert sorted(set(np.round(np.abs(body).max(axis=1), 6))) == [0.25, 0.5]


def test_cruise_round2_is_drawn_around_the_elites_and_bounded():
    c = _cruise()
    a1 = c.build_round1(neutral_command(), np.zeros(3), np.array([0.2, 0, 0]), LEVEL).copy()
    elites = np.arange(16) * 3
    a2 = c.build_round2(elites)
    assert a2.shape == (128, H, COMMAND_DIM)
    assert (np.abs(a2[:, :, THRUSTERS]) <= 1.0).all()
    parent = a1[elites[np.arange(128) % 16]]
    dev = np.abs(a2[:, :, THRUSTERS] - parent[:, :, THRUSTERS]).mean(axis=(1, 2))
    assert (dev > 0).all() and dev.max() < 0.15  # seeded noise of σ 0.08 + 0.03, clipped
    np.testing.assert_array_equal(a2[:, :, JOINT_TARGETS], parent[:, :, JOINT_TARGETS])


def test_cruise_candidates_are_deterministic_with_seed():
    runs = []
    for _ in range(2):
        c = _cruise(seed=7)
        c.build_round1(neutral_command(), np.zeros(3), np.array([0.1, 0.1, 0]), LEVEL)
        runs.append(c.build_round2(np.arange(16)).copy())
    np.testing.assert_array_equal(runs[0], runs[1])


def test_cruise_draws_prepared_between_decisions_give_the_same_candidates():
    """prepare() (the runtime calls it after publishing a decision) makes the next decision's draws
    in the order the decision would: the candidates do not depend on whether, or how often, it ran,
    also across decisions that build no cruise set (pulse decisions)."""
    rng = np.random.default_rng(1)
    plain, prepared = _cruise(seed=3), _cruise(seed=3)
    for i in range(6):
        vg, lv = rng.normal(0.0, 0.2, 3), rng.normal(0.0, 0.1, 2)
        for _ in range(i % 3):
            prepared.prepare()
        got = [c.build_round1(neutral_command(), np.zeros(3), vg, lv).copy() for c in (plain, prepared)]
        np.testing.assert_array_equal(got[0], got[1])
        elites = rng.choice(128, 16, replace=False)
        np.testing.assert_array_equal(plain.build_round2(elites), prepared.build_round2(elites))
    prepared.prepare()
    assert not np.array_equal(prepared.round1[prepared.s_play], plain.round1[plain.s_play])  # the next draw


def _draws_in_the_decisions_order(config: CruiseConfig, n_library: int, rejected: list[bool]):
    """What each decision draws, straight from the generator in the order a decision uses it: the
    play indices, then (unless its round 1 was rejected and round 2 never came) round 2's noise."""
    rng = np.random.default_rng(config.seed)
    for stop in rejected:
        idx = rng.integers(0, n_library, config.n_play)
        if stop:
            yield idx, None
            continue
        off = np.empty((config.n_candidates, 1, THRUSTERS.stop), np.float32)
        noise = np.empty((config.n_candidates, H, THRUSTERS.stop), np.float32)
        rng.standard_normal(out=off, dtype=np.float32)
        rng.standard_normal(out=noise, dtype=np.float32)
        off *= config.sigma_offset
        noise *= config.sigma_step
        noise += off
        yield idx, noise


@pytest.mark.parametrize("prepare", [False, True])
def test_cruise_draws_follow_the_decisions_order_also_after_a_rejected_round(prepare):
    """Rejected decisions (round 1 built, its predictions refused, no round 2) use only their play
    draws; prepared or not, every decision's snippets and noise are the generator's next ones in
    the order decisions use them."""
    rejected = [False, True, False, True, True, False, False]
    c = _cruise(seed=11)
    rng = np.random.default_rng(4)
    for stop, (idx, noise) in zip(rejected, _draws_in_the_decisions_order(c.config, c.library.shape[0], rejected)):
        a1 = c.build_round1(neutral_command(), np.zeros(3), rng.normal(0.0, 0.2, 3), LEVEL).copy()
        np.testing.assert_array_equal(a1[c.s_play, :, THRUSTERS], c.library[idx][:, :, THRUSTERS])
        if not stop:
            elites = rng.choice(128, 16, replace=False)
            want = a1[elites[np.arange(128) % 16]]
            want[:, :, THRUSTERS] = np.clip(want[:, :, THRUSTERS] + noise, -1.0, 1.0)
            np.testing.assert_array_equal(c.build_round2(elites), want)
        if prepare:
            c.prepare()


def test_cruise_round2_without_its_round1_is_refused():
    c = _cruise()
    with pytest.raises(RuntimeError, match="build_round1"):
        c.build_round2(np.arange(16))
    c.prepare()  # draws made, but no round 1 built on them
    with pytest.raises(RuntimeError, match="build_round1"):
        c.build_round2(np.arange(16))
    c.build_round1(neutral_command(), np.zeros(3), np.zeros(3), LEVEL)
    c.build_round2(np.arange(16))
    with pytest.raises(RuntimeError, match="build_round1"):  # its draws are spent
        c.build_round2(np.arange(16))


def test_cruise_config_rejects_a_grid_that_is_not_a_third():
    with pytest.raises(ValueError, match="third"):
        CruiseConfig(law_kp=(1.0, 2.0))


def test_cruise_rejects_a_library_of_the_wrong_shape():
    with pytest.raises(ValueError, match="play library"):
        CruiseCandidates(np.zeros((4, 10, 13), np.float32))


@pytest.mark.parametrize(
    "delta, v, n_dirs",
    [
        ((0.001, 0.002, 0.003), (0, 0, 0), 1),  # δ only: no axis beyond 4 mm, at rest
        ((0.03, 0.001, 0.0), (0, 0, 0), 2),  # + x axis
        ((0.03, -0.02, 0.01), (0, 0, 0), 4),  # + all three axes
        ((0.03, -0.02, 0.01), (0.01, 0.012, 0), 5),  # + braking (‖v‖ = 1.56 cm/s)
        ((0.001, 0.0, 0.0), (0.01, 0.01, 0), 1),  # ‖v‖ = 1.41 cm/s: no braking
        ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1),
    ],
)
def test_pulse_set_follows_the_direction_rules(delta, v, n_dirs):
    p = PulseCandidates()
    a = p.build(np.array(delta), np.array(v), LEVEL, neutral_command()[JOINT_TARGETS])
    assert a.shape == (1 + 20 * n_dirs, H, COMMAND_DIM)
    assert 21 <= a.shape[0] <= 101


def test_pulse_grid_magnitudes_durations_and_final_coast():
    p = PulseCandidates()
    delta = np.array([0.03, -0.02, 0.01])
    a = p.build(delta, np.zeros(3), LEVEL, neutral_command()[JOINT_TARGETS])
    assert not a[0, :, THRUSTERS].any()  # hold: level hull → no thrust at all
    body = unmix(a[1:21, :, THRUSTERS])  # the δ/‖δ‖ direction
    mags = np.linalg.norm(body[:, 0, :3], axis=1)
    steps_on = (np.linalg.norm(body[..., :3], axis=-1) > 1e-6).sum(axis=1)
    assert sorted(set(np.round(mags, 4))) == [0.12, 0.18, 0.25, 0.32, 0.4]
    assert sorted(set(steps_on)) == [1, 2, 3, 4]
    u = body[:, 0, :3] / mags[:, None]
    np.testing.assert_allclose(u, np.broadcast_to(delta / np.linalg.norm(delta), u.shape), atol=1e-5)
    assert not a[:, K - 1, THRUSTERS].any(), "the last executed step must be a coast"
    assert not a[:, K:, THRUSTERS].any()


def test_pulse_hold_keeps_only_the_levelling_thrust():
    p = PulseCandidates()
    level = np.array([0.1, -0.05])
    a = p.build(np.array([0.02, 0, 0]), np.zeros(3), level, neutral_command()[JOINT_TARGETS])
    body = unmix(a[0, :, THRUSTERS])
    np.testing.assert_allclose(body[:, :3], 0.0, atol=1e-6)
    np.testing.assert_allclose(body[:, 3:5], np.broadcast_to(level, (H, 2)), atol=1e-6)
    np.testing.assert_allclose(unmix(a[:, -1, THRUSTERS])[:, 3:5], np.broadcast_to(level, (a.shape[0], 2)), atol=1e-6)


def test_pulse_config_refuses_a_duration_without_a_final_coast():
    with pytest.raises(ValueError, match="coast"):
        PulseConfig(durations_s=(0.1, 0.5))


@pytest.mark.parametrize("n_elite", [0, 128, 129])
def test_round_two_needs_fewer_elites_than_candidates(n_elite):
    with pytest.raises(ValueError, match="n_elite"):
        CruiseConfig(n_elite=n_elite)
