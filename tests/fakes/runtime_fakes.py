"""Fakes for the runtime tests: a seeded toy predictor (damped double integrator with a dead band) that
stands in for the network, a world that closes the loop on it, an estimator, an outcome head."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from aquawam_edge.layout import COMMAND_DIM, DT_S, FULL, HISTORY, READY_POSE, VEHICLE, H, neutral_command
from aquawam_edge.mixer import unmix
from aquawam_edge.planner import Observation

G = 9.81


@dataclass
class ToyPredictor:
    """ŝ_{k+1}: v += Δt (b·db(u) − (v − c)/τ); yaw rate likewise; depth/altitude integrate v_z;
    the object (gripper frame) moves by −v Δt; joints follow targets with a 0.3 s lag.

    db(u) = sign(u) max(|u| − dead_band, 0) on the unmixed body command. Deterministic given ``seed``
    (which only draws the current c when current_std > 0).
    """

    state_dim: int = VEHICLE.dim
    tau_s: float = 2.1
    gain_m_s2: float = 0.25
    dead_band: float = 0.12
    yaw_gain: float = 0.8
    yaw_tau_s: float = 0.5
    current_std: float = 0.0
    seed: int = 0
    calls: int = 0
    current: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.current = np.random.default_rng(self.seed).normal(0.0, self.current_std, 3) if self.current_std else np.zeros(3)

    def roll(self, state: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """state (S,), actions (B, T, 13) → states (B, T, S) float32."""
        b, t = actions.shape[:2]
        s = np.broadcast_to(np.asarray(state, np.float64), (b, self.state_dim)).copy()
        body = unmix(actions[..., :8])
        u = np.sign(body) * np.maximum(np.abs(body) - self.dead_band, 0.0)
        out = np.zeros((b, t, self.state_dim), np.float32)
        for k in range(t):
            v_prev = s[:, 0:3].copy()
            s[:, 0:3] += DT_S * (self.gain_m_s2 * u[:, k, 0:3] - (s[:, 0:3] - self.current) / self.tau_s)
            s[:, 3:5] *= np.exp(-DT_S / self.yaw_tau_s)
            s[:, 5] += DT_S * (self.yaw_gain * u[:, k, 5] - s[:, 5] / self.yaw_tau_s)
            s[:, 6:9] = (s[:, 0:3] - v_prev) / DT_S + (0.0, 0.0, -G)
            s[:, 9] += DT_S * s[:, 2]
            s[:, 10] -= DT_S * s[:, 2]
            s[:, 11:19] = actions[:, k, :8]
            if self.state_dim == FULL.dim:
                q_prev = s[:, 19:24].copy()
                s[:, 19:24] += DT_S * (actions[:, k, 8:13] - s[:, 19:24]) / 0.3
                s[:, 24:29] = (s[:, 19:24] - q_prev) / DT_S
                s[:, 29:32] -= DT_S * s[:, 0:3]
            out[:, k] = s
        return out

    def imagine(self, state: np.ndarray, history: np.ndarray, actions: np.ndarray) -> np.ndarray:
        self.calls += 1
        return self.roll(state, actions)


class AheadPredictor(ToyPredictor):
    """A toy predictor that keeps what prepare_history was given (OnnxPredictor.prepare_history)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.prepared: list[np.ndarray] = []

    def prepare_history(self, rows: np.ndarray) -> bool:
        self.prepared.append(np.array(rows))
        return True


class BrokenPredictor(ToyPredictor):
    """Returns NaN (or huge values) in its output to test the rejection path."""

    def __init__(self, state_dim: int, value: float = float("nan")) -> None:
        super().__init__(state_dim=state_dim)
        self.value = value

    def imagine(self, state, history, actions):
        out = super().imagine(state, history, actions)
        out[0, 3, 0] = self.value
        return out


def play_library(n: int = 64, seed: int = 0) -> np.ndarray:
    """Ornstein–Uhlenbeck thrust snippets (n, H, 13) in [−0.6, 0.6], the arm at its ready pose."""
    rng = np.random.default_rng(seed)
    lib = np.zeros((n, H, COMMAND_DIM), np.float32)
    x = rng.uniform(-0.4, 0.4, (n, 8))
    for k in range(H):
        x += -0.3 * x + 0.15 * rng.standard_normal((n, 8))
        lib[:, k, :8] = np.clip(x, -0.6, 0.6)
    lib[:, :, 8:] = READY_POSE
    return lib


class FakeEstimator:
    """The true velocity of a world plus a bias; σ fixed."""

    def __init__(self, truth, bias=(0.0, 0.0, 0.0), sigma: float = 0.01) -> None:
        self.truth, self.bias, self.sigma, self.calls = truth, np.asarray(bias, float), sigma, 0

    def estimate(self, history_vehicle: np.ndarray):
        assert history_vehicle.shape == (HISTORY, VEHICLE.dim + COMMAND_DIM)
        assert np.isfinite(history_vehicle).all()
        self.calls += 1
        return np.asarray(self.truth(), float) + self.bias, np.full(3, self.sigma)


class FakeOutcome:
    """p(hold) high when the gripper is within the closure window of the target point, at rest."""

    def p_hold(self, states: np.ndarray) -> np.ndarray:
        e = states[:, FULL.object_pos] - np.array([0.0, 0.0, 0.012], np.float32)
        ok = (np.abs(e[:, 0]) < 0.02) & (np.abs(e[:, 1]) < 0.007) & (np.abs(e[:, 2]) < 0.02)
        ok &= np.linalg.norm(states[:, FULL.velocity], axis=1) < 0.02
        return np.where(ok, 0.9, 0.05).astype(np.float32)


def rest_state() -> np.ndarray:
    """A level hull at rest at 5 m depth, 3 m altitude, arm in the ready pose, no object (35,)."""
    s = np.zeros(FULL.dim, np.float32)
    s[FULL.accel] = (0.0, 0.0, -G)
    s[FULL.depth], s[FULL.altitude] = 5.0, 3.0
    s[FULL.joint_pos] = READY_POSE
    return s


def object_world(obj) -> "ToyWorld":
    """A ToyWorld at rest with the object at ``obj`` (gripper frame, m)."""
    s = rest_state()
    s[FULL.object_pos] = obj
    return ToyWorld(s)


class ToyWorld:
    """Closes the loop: the toy dynamics (full state) as the plant, a rolling history, observations."""

    def __init__(self, state: np.ndarray | None = None, current_std: float = 0.0, seed: int = 0) -> None:
        self.plant = ToyPredictor(state_dim=FULL.dim, current_std=current_std, seed=seed)
        self.state = rest_state() if state is None else np.asarray(state, np.float32).copy()
        row = np.concatenate([self.state, neutral_command()])
        self.rows: deque[np.ndarray] = deque([row.copy() for _ in range(HISTORY)], maxlen=HISTORY)

    def history(self) -> np.ndarray:
        return np.stack(self.rows).astype(np.float32)

    def observe(self, goal_velocity=(0.0, 0.0, 0.0), **kw) -> Observation:
        return Observation(state=self.state.copy(), history=self.history(), attitude_rad=np.zeros(3),
                           goal_velocity_body_m_s=np.asarray(goal_velocity, float), **kw)

    def execute(self, commands: np.ndarray) -> None:
        """Apply commands (n, 13) one step each."""
        states = self.plant.roll(self.state, commands[None])[0]
        for k in range(commands.shape[0]):
            self.rows.append(np.concatenate([self.state, commands[k]]))
            self.state = states[k].copy()
