"""Candidate command sequences: cruise (paper §3.2, Alg. 1) and thrust pulses (Eq. 4, App. B).

Every grid is resolved at construction; a decision only writes into preallocated float32 arrays
of shape (B, H, 13). Body-thrust order (surge, sway, heave, roll, pitch, yaw), FRD, as in mixer.py.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product

import numpy as np

from .layout import COMMAND_DIM, DT_S, JOINT_TARGETS, H, K, THRUSTERS
from .mixer import mix

N_BODY = 6


def heading_command(yaw_error_rad: float, yaw_rate: float, gain: float, rate_gain: float) -> float:
    """Body yaw command that turns onto a heading: k ψ_err − k_ω r, clipped to ±1 (0 without a goal)."""
    return float(np.clip(gain * yaw_error_rad - rate_gain * yaw_rate, -1.0, 1.0))


def levelling_command(roll: float, pitch: float, roll_rate: float, pitch_rate: float,
                      gain: float, rate_gain: float) -> np.ndarray:
    """Body roll/pitch command (2,) that levels the hull: −k φ − k_ω p, −k θ − k_ω q, clipped to ±1."""
    return np.clip(np.array([-gain * roll - rate_gain * roll_rate,
                             -gain * pitch - rate_gain * pitch_rate]), -1.0, 1.0)


@dataclass(frozen=True)
class CruiseConfig:
    """The cruise candidate set 𝒜_t (paper §3.2): 128 per round, round 2 around the 16 best.

    law_kp, law_kff, law_kyaw: the gain grid of the thrust-allocation law (a third of the set),
        u_{xyz} = clip(k_ff v_g / v_ref + k_p (v_g − v)), yaw = k_yaw atan2(v_g,y, v_g,x), or
        k_yaw · (yaw error) when the sub-goal names a heading.
    v_ref_m_s: speed reached at full command (feed-forward scale).
    axis_magnitudes: body-thrust magnitudes of the single-axis moves (± on each of the 6 axes).
    The rest after the law, the repeated present command, one coast and the axis moves are play
    snippets drawn (seeded) from the bundle's library each decision.
    sigma_offset, sigma_step: round-2 noise in thruster units, per sequence and per step.
    """

    n_candidates: int = 128
    n_elite: int = 16
    law_kp: tuple[float, ...] = (0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0)
    law_kff: tuple[float, ...] = (0.0, 0.5, 1.0)
    law_kyaw: tuple[float, ...] = (0.0, 0.5)
    v_ref_m_s: float = 0.45
    axis_magnitudes: tuple[float, ...] = (0.25, 0.5)
    sigma_offset: float = 0.08
    sigma_step: float = 0.03
    level_gain: float = 0.5
    level_rate_gain: float = 0.2
    seed: int = 0

    def __post_init__(self) -> None:
        n_law = len(self.law_kp) * len(self.law_kff) * len(self.law_kyaw)
        if n_law != self.n_candidates // 3:
            raise ValueError(f"the gain grid must give a third of {self.n_candidates} candidates "
                             f"({self.n_candidates // 3}), it gives {n_law}")
        if self.n_play < 1:
            raise ValueError(f"no room left for play snippets: {self.n_candidates} candidates, "
                             f"{n_law} law, {self.n_axis} axis moves, 2 repeat/coast")
        if not 0 < self.n_elite < self.n_candidates:  # round 2 draws around the best few, not all
            raise ValueError(f"n_elite must be in (0, {self.n_candidates}), got {self.n_elite}")
        if self.v_ref_m_s <= 0 or self.sigma_offset < 0 or self.sigma_step < 0:
            raise ValueError(f"v_ref_m_s > 0 and sigmas >= 0 needed, got {self.v_ref_m_s}, "
                             f"{self.sigma_offset}, {self.sigma_step}")

    @property
    def n_law(self) -> int:
        return self.n_candidates // 3

    @property
    def n_axis(self) -> int:
        return 2 * N_BODY * len(self.axis_magnitudes)

    @property
    def n_play(self) -> int:
        return self.n_candidates - self.n_law - self.n_axis - 2


class CruiseCandidates:
    """Builds round 1 and round 2 of the cruise set into preallocated (128, H, 13) float32 arrays.

    Slots of round 1: [0, n_law) thrust law; n_law the present command repeated; n_law + 1 coast;
    then the single-axis moves; then play snippets.
    """

    def __init__(self, library: np.ndarray, config: CruiseConfig = CruiseConfig()) -> None:
        library = np.asarray(library, dtype=np.float32)
        if library.ndim != 3 or library.shape[1:] != (H, COMMAND_DIM) or library.shape[0] < 1:
            raise ValueError(f"play library must be (N >= 1, {H}, {COMMAND_DIM}), got {library.shape}")
        self.config = c = config
        self.library = np.ascontiguousarray(library)
        self.rng = np.random.default_rng(c.seed)
        grid = np.array(list(product(c.law_kp, c.law_kff, c.law_kyaw)), dtype=np.float64)
        self._kp, self._kff, self._kyaw = grid[:, 0:1], grid[:, 1:2], grid[:, 2]
        axis = np.zeros((c.n_axis, N_BODY))
        for j, (i, s, m) in enumerate(product(range(N_BODY), (1.0, -1.0), c.axis_magnitudes)):
            axis[j, i] = s * m
        self._axis_body = axis
        self._law_body = np.zeros((c.n_law, N_BODY))
        self.s_repeat = c.n_law
        self.s_coast = c.n_law + 1
        self.s_axis = slice(c.n_law + 2, c.n_law + 2 + c.n_axis)
        self.s_play = slice(self.s_axis.stop, c.n_candidates)
        self.round1 = np.zeros((c.n_candidates, H, COMMAND_DIM), np.float32)
        self.round2 = np.zeros_like(self.round1)
        self._play_idx = np.zeros(c.n_play, np.int64)
        self._elite_slot = np.arange(c.n_candidates) % c.n_elite
        self._elite_idx = np.zeros(c.n_candidates, np.int64)
        self._noise_off = np.zeros((c.n_candidates, 1, THRUSTERS.stop), np.float32)
        self._noise_step = np.zeros((c.n_candidates, H, THRUSTERS.stop), np.float32)
        # Where the draws stand: "none" (spent by round 2), "prepared" (made, not used), "round1"
        # (round 1 built on them, round 2 still to come); _after_play: the generator's state right
        # after the play indices were drawn.
        self._stage = "none"
        self._after_play: dict | None = None

    def prepare(self) -> None:
        """Make the next cruise decision's random draws now, if not yet made: its play snippets
        (into round 1's play slots) and round 2's noise, in the order build_round1 and build_round2
        draw them, so the candidates are the same whenever, and whether, this runs. None of it
        depends on the observation, so a runtime calls this after publishing a decision
        (Planner.prepare), and its 20 480 normal draws leave the decision's latency.
        build_round1 calls it itself when nobody did.

        A decision that built round 1 and then stopped (its predictions rejected) used only the play
        draws: the generator goes back to just after them before drawing anew, as if round 2's
        noise had never been drawn."""
        if self._stage == "prepared":
            return
        if self._stage == "round1":
            self.rng.bit_generator.state = self._after_play
        c = self.config
        self._play_idx[:] = self.rng.integers(0, self.library.shape[0], c.n_play)
        self._after_play = self.rng.bit_generator.state
        np.take(self.library, self._play_idx, axis=0, out=self.round1[self.s_play])
        noise, off = self._noise_step, self._noise_off
        self.rng.standard_normal(out=off, dtype=np.float32)
        self.rng.standard_normal(out=noise, dtype=np.float32)
        off *= c.sigma_offset
        noise *= c.sigma_step
        noise += off
        self._stage = "prepared"

    def build_round1(self, command: np.ndarray, velocity_body_m_s: np.ndarray,
                     goal_velocity_body_m_s: np.ndarray, level: np.ndarray,
                     yaw_error_rad: float | None = None) -> np.ndarray:
        """Round 1 (128, H, 13) from the present command (13,), v (3,), v_g (3,), levelling (2,) and
        the heading error to a sub-goal's heading (None: turn toward v_g)."""
        c, out = self.config, self.round1
        vg = np.asarray(goal_velocity_body_m_s, np.float64)
        law = self._law_body
        law[:, 0:3] = np.clip(self._kff * vg / c.v_ref_m_s + self._kp * (vg - velocity_body_m_s), -1.0, 1.0)
        law[:, 3:5] = level
        if yaw_error_rad is not None:
            heading = float(yaw_error_rad)
        else:
            heading = np.arctan2(vg[1], vg[0]) if np.hypot(vg[0], vg[1]) > 0.02 else 0.0
        law[:, 5] = np.clip(self._kyaw * heading, -1.0, 1.0)
        out[: c.n_law, :, THRUSTERS] = mix(law)[:, None, :]
        out[self.s_repeat] = command
        out[self.s_coast, :, THRUSTERS] = 0.0
        axis = self._axis_body.copy()
        axis[:, 3:5] += level
        out[self.s_axis, :, THRUSTERS] = mix(axis)[:, None, :]
        self.prepare()  # the play slots (and round 2's noise), unless drawn after the last decision
        self._stage = "round1"
        # The arm is not a cruise degree of freedom: every candidate keeps the present joint targets.
        out[:, :, JOINT_TARGETS] = command[JOINT_TARGETS]
        return out

    def build_round2(self, elites: np.ndarray) -> np.ndarray:
        """Round 2 (128, H, 13): seeded noise around the ``n_elite`` best of round 1 (indices), drawn
        with round 1's play snippets (prepare); the next decision draws anew."""
        if self._stage != "round1":  # its elites would index a round 1 that was not built on these draws
            raise RuntimeError("build_round2 needs this decision's build_round1 first")
        np.take(elites, self._elite_slot, out=self._elite_idx)
        np.take(self.round1, self._elite_idx, axis=0, out=self.round2)
        thr = self.round2[:, :, THRUSTERS]
        thr += self._noise_step
        np.clip(thr, -1.0, 1.0, out=thr)
        self._stage = "none"
        return self.round2


@dataclass(frozen=True)
class PulseConfig:
    """The pulse set 𝒜^pulse_t of Eq. 4 with the grid of Appendix B, over a station-keeping trim.

    magnitudes: m in normalised body-thrust units; durations_s: τ, at most (K − 1) steps so the last
    executed step is a coast; axis_threshold_m: an axis direction enters when |δ_i| exceeds it;
    brake_threshold_m_s: the braking direction −v/‖v‖ enters when ‖v‖ exceeds it.

    trim_steps / trim_max: the trim is the constant translational body thrust (surge, sway, heave)
    under which the hull stays at rest against the current and its own net buoyancy. The paper's
    hold issues none; against the benchmark's currents (up to 15 cm/s) a ≤ 0.4, ≤ 0.4-s pulse per
    half second does not hold this hull, so without a trim the pulses lose to the drift
    (``python -m benchmarks.pulse_trace "pick pipe0 shallow" 0 --no-trim`` never closes). Hold, coasts and pulses all sit on the trim; each decision
    first imagines the trim moved by ± each step on each axis, from the present state brought to
    rest, and keeps the variant under which the hull stays most at rest (the planner's
    ``_trim_decision``). With trim_steps = () the set is exactly the paper's.
    """

    magnitudes: tuple[float, ...] = (0.12, 0.18, 0.25, 0.32, 0.40)
    durations_s: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4)
    axis_threshold_m: float = 0.004
    brake_threshold_m_s: float = 0.015
    level_gain: float = 0.5
    level_rate_gain: float = 0.2
    trim_steps: tuple[float, ...] = (0.05, 0.15)
    trim_max: float = 0.6
    #: Tie-break toward the smaller trim, (m/s)² per unit² of trim: in contact (jaws on the object
    #: or the seabed) every heavier push "keeps the hull at rest" about equally well. It does not
    #: cure every such case (the tilted hull on a cube, see press_tilt_rad).
    trim_weight: float = 1e-4
    #: Pressed jaws: beyond this roll or pitch (rad) within reach the trim may only lessen its
    #: downward heave. Pressing the jaws onto a cube tilts the hull, and the outcome head then refuses
    #: every closure ("pick blue shallow" #6: 18° for 100 s, p ≈ 0.01); unloading lets it level.
    #: ``math.inf`` turns the rule off.
    press_tilt_rad: float = 0.15
    #: Heading hold within reach: the jaws stay aligned with the object (yaw error from the task
    #: program, folded by the object's symmetry); like levelling, attitude keeping, not positioning.
    heading_gain: float = 0.6
    heading_rate_gain: float = 0.4

    def __post_init__(self) -> None:
        steps = [round(t / DT_S) for t in self.durations_s]
        if any(s < 1 or s > K - 1 or abs(s * DT_S - t) > 1e-6 for s, t in zip(steps, self.durations_s)):
            raise ValueError(f"durations must be whole steps of {DT_S} s in [{DT_S}, {(K - 1) * DT_S}] "
                             f"(last executed step a coast), got {self.durations_s}")
        if not all(0 < m <= 1 for m in self.magnitudes):
            raise ValueError(f"magnitudes must be in (0, 1], got {self.magnitudes}")
        if not all(0 < m <= 1 for m in self.trim_steps) or not 0 <= self.trim_max <= 1:
            raise ValueError(f"trim steps must be in (0, 1] and trim_max in [0, 1], got {self.trim_steps}, "
                             f"{self.trim_max}")
        if not self.press_tilt_rad > 0:
            raise ValueError(f"press_tilt_rad must be > 0 (math.inf: off), got {self.press_tilt_rad}")

    @property
    def per_direction(self) -> int:
        return len(self.magnitudes) * len(self.durations_s)

    @property
    def max_candidates(self) -> int:
        return 1 + 5 * self.per_direction

    @property
    def n_trims(self) -> int:
        """Trim variants imagined beside the pulses: the present trim and ± each step on 3 axes."""
        return 1 + 6 * len(self.trim_steps) if self.trim_steps else 0


class PulseCandidates:
    """Hold ∪ {pulse(u, m, τ) ⊕ coast} (Eq. 4) into a preallocated (1 + 5·20, H, 13) array.

    Slot 0 is hold; direction d's pulses occupy slots 1 + d·20 + (i_m · n_τ + i_τ).
    """

    def __init__(self, config: PulseConfig = PulseConfig()) -> None:
        self.config = c = config
        pairs = list(product(c.magnitudes, c.durations_s))
        self._mags = np.array([m for m, _ in pairs])
        steps = np.array([round(t / DT_S) for _, t in pairs])
        self._on = np.arange(H)[None, :] < steps[:, None]  # (20, H): pulse on at step k
        self.out = np.zeros((c.max_candidates, H, COMMAND_DIM), np.float32)
        self._trim_out = np.zeros((c.n_trims, H, COMMAND_DIM), np.float32)
        self.directions = np.zeros((5, 3))
        self._body = np.zeros((5, c.per_direction, N_BODY))
        moves = [np.zeros(3)]
        for i, sign, m in product(range(3), (1.0, -1.0), c.trim_steps):
            step = np.zeros(3)
            step[i] = sign * m
            moves.append(step)
        self._trim_moves = np.array(moves[: c.n_trims]).reshape(-1, 3)
        self.trims = np.zeros((c.n_trims, 3))

    def select_directions(self, delta_body_m: np.ndarray, velocity_body_m_s: np.ndarray) -> int:
        """Fill ``self.directions`` with δ/‖δ‖, sign(δ_i) b_i (|δ_i| > 4 mm), −v/‖v‖ (‖v‖ > 1.5 cm/s).

        Returns their number D in 1..5. With δ = 0 the first direction is b_x, a placeholder the
        score discards (hold then wins).
        """
        c, dirs = self.config, self.directions
        delta = np.asarray(delta_body_m, np.float64)
        n = float(np.linalg.norm(delta))
        dirs[0] = delta / n if n > 1e-9 else (1.0, 0.0, 0.0)
        d = 1
        for i in range(3):
            if abs(delta[i]) > c.axis_threshold_m:
                dirs[d] = 0.0
                dirs[d, i] = np.sign(delta[i])
                d += 1
        v = np.asarray(velocity_body_m_s, np.float64)
        speed = float(np.linalg.norm(v))
        if speed > c.brake_threshold_m_s:
            dirs[d] = -v / speed
            d += 1
        return d

    def build_trims(self, trim_body: np.ndarray, level: np.ndarray, joint_targets: np.ndarray,
                    yaw: float = 0.0) -> np.ndarray:
        """The trim variants (n_trims, H, 13): the present trim (3,) and ± each step on each axis,
        held over the horizon with the levelling thrust; their values are left in ``self.trims``."""
        c = self.config
        np.clip(np.asarray(trim_body, np.float64) + self._trim_moves, -c.trim_max, c.trim_max, out=self.trims)
        tb = np.zeros((c.n_trims, N_BODY))
        tb[:, 0:3] = self.trims
        tb[:, 3:5] = level
        tb[:, 5] = yaw
        out = self._trim_out
        out[:, :, THRUSTERS] = mix(tb)[:, None, :]
        out[:, :, JOINT_TARGETS] = joint_targets
        return out

    def build(self, delta_body_m: np.ndarray, velocity_body_m_s: np.ndarray, level: np.ndarray,
              joint_targets: np.ndarray, trim_body: np.ndarray | None = None, yaw: float = 0.0) -> np.ndarray:
        """The pulse set (1 + 20 D, H, 13) for δ (3,) body, v (3,), levelling (2,), joints (5,),
        trim (3,) (surge, sway, heave; default none) and the heading-hold yaw command.

        Hold and every coast issue the attitude-keeping thrust (levelling and heading) and the
        trim (App. B plus the trim and heading, see :class:`PulseConfig`); a pulse adds m·u.
        """
        c = self.config
        trim = np.zeros(3) if trim_body is None else np.asarray(trim_body, np.float64)
        d = self.select_directions(delta_body_m, velocity_body_m_s)
        n = 1 + d * c.per_direction
        out = self.out[:n]
        base = np.array([trim[0], trim[1], trim[2], level[0], level[1], yaw])
        hold = mix(base)
        body = self._body[:d]
        body[:] = base
        body[:, :, 0:3] += self.directions[:d, None, :] * self._mags[None, :, None]
        pulse = mix(body)  # (D, 20, 8)
        out[:, :, THRUSTERS] = hold
        block = out[1:].reshape(d, c.per_direction, H, COMMAND_DIM)[..., THRUSTERS]
        np.copyto(block, pulse[:, :, None, :], where=self._on[None, :, :, None])
        out[:, :, JOINT_TARGETS] = joint_targets
        return out
