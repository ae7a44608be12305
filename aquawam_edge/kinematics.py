"""Where a resting object will be in the gripper frame, from the hull's imagined motion.

Within reach the planner needs the object's offset from the gripper to a few millimetres over 2 s.
The full-state predictor learns the hull's own velocity well (≈ 1 cm/s RMSE over 2 s), but its
object channels are a second, much harder output: on recorded approaches within 10 cm they put
the object 4.4 cm (median) from where it is after 2 s, against 1.1 cm for this module on the same
network's predicted motion (``python -m benchmarks.object_track``). An object that rests on the seabed does not move in the world, so its pose in the
gripper frame is a rigid-body function of the hull's motion alone: in the body frame
ṗ = −v − ω × p, ṙ_rel = −ω (rotation of the hull under a fixed object). :func:`track_static_object`
integrates exactly that along every candidate's predicted velocities and rates — the learned
dynamics decide how the hull moves, kinematics says where that leaves the object.

Vectorised over the candidate batch and the horizon, in component-major arrays (3, H, B): on the
planner's (101, 20) batches numpy's cost is in the number of calls and in strided reads, so each
component is one contiguous array, sums over the horizon are one product with a triangular matrix
(numpy's cumsum on such short rows is several times slower), and the positions are computed in the
predictions' own float32 (within 0.2 µm of the same track in float64, tests/test_runtime_reach.py).
Writes into caller-owned arrays.
"""

from __future__ import annotations

import functools

import numpy as np

from .layout import DT_S


#: Added to every rotation angle, so that sin(θ/2)/θ comes out ½ at θ = 0 without a branch. It is a
#: normal float32, and its square underflows to zero, so cos θ = 1 − 2 sin²(θ/2) stays exactly 1.
_TINY_ANGLE = 1e-30


def _rotate_components(rv: np.ndarray, u: np.ndarray, inverse: bool = False) -> np.ndarray:
    """R u (or Rᵀ u) for rotation vectors rv and vectors u given component first, (3, ...), by
    Rodrigues in the rotation vector itself without forming R (θ = ‖rv‖):
    R u = cos θ u + (sin θ / θ) rv × u + ((1 − cos θ) / θ²)(rv · u) rv, from the half angle;
    Rᵀ turns by −θ. In the arrays' own precision."""
    x, y, z = rv[0], rv[1], rv[2]
    u0, u1, u2 = u[0], u[1], u[2]
    theta = np.sqrt(x * x + y * y + z * z)
    theta += _TINY_ANGLE
    theta *= 0.5
    sh, ch = np.sin(theta), np.cos(theta)
    theta *= 2.0
    k = sh / theta
    a = k * ch
    a *= -2.0 if inverse else 2.0  # sin θ / θ = 2 sin(θ/2) cos(θ/2) / θ
    b = k * k
    b *= 2.0  # (1 − cos θ) / θ² = 2 sin²(θ/2) / θ²
    c = sh * sh
    c *= -2.0
    c += 1.0  # cos θ
    bd = b * (x * u0 + y * u1 + z * u2)
    out = np.empty(np.broadcast_shapes(rv.shape, u.shape), np.result_type(rv, u))
    out[0] = c * u0 + a * (y * u2 - z * u1) + bd * x
    out[1] = c * u1 + a * (z * u0 - x * u2) + bd * y
    out[2] = c * u2 + a * (x * u1 - y * u0) + bd * z
    return out


def rotate(rv: np.ndarray, u: np.ndarray, inverse: bool = False) -> np.ndarray:
    """R u (or Rᵀ u) for rotation vectors rv and vectors u (..., 3), without forming R."""
    rv, u = np.asarray(rv), np.asarray(u)
    return np.moveaxis(_rotate_components(np.moveaxis(rv, -1, 0), np.moveaxis(u, -1, 0), inverse), 0, -1)


def _step_means(now: np.ndarray, ahead: np.ndarray, scale: float) -> np.ndarray:
    """(3, H, B): scale × each step's mean of its start and end value, from ahead (B, H, 3), the
    first step starting at now (3,); float32 or float64 as ahead is."""
    a = np.asarray(ahead).transpose(2, 1, 0)  # (3, H, B), a view
    m = np.empty(a.shape, np.result_type(a.dtype, np.float32))
    np.add(a[:, 1:], a[:, :-1], out=m[:, 1:])
    np.add(a[:, 0], np.asarray(now, m.dtype)[:, None], out=m[:, 0])
    m *= 0.5 * scale
    return m


@functools.lru_cache(maxsize=8)
def _lower_ones(n: int, dtype: np.dtype) -> np.ndarray:
    """The (n, n) lower triangle of ones, made once per size and precision (read-only)."""
    tri = np.tri(n, dtype=dtype)
    tri.setflags(write=False)
    return tri


def _running_sum(x: np.ndarray) -> np.ndarray:
    """(3, H, B) → Σ_{j ≤ k} x[:, j] at every step k (a product with the lower triangle of ones)."""
    return np.matmul(_lower_ones(x.shape[1], x.dtype), x)


def _hull_turn(rate_body_rad_s: np.ndarray, rates: np.ndarray, dt_s: float = DT_S) -> tuple[np.ndarray, np.ndarray]:
    """(θ_k, the turn of each step), each (3, H, B): θ_k = Σ ω̄ dt, the hull's attitude relative to
    now as a rotation vector (exact for turns about one axis), from the rate now (3,) and the
    predicted rates (B, H, 3)."""
    w_m = _step_means(rate_body_rad_s, rates, dt_s)
    return _running_sum(w_m), w_m


def _quaternion(rv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The unit quaternions (w, v) of rotation vectors given component first, (3, ...)."""
    ang = np.sqrt(np.sum(rv * rv, axis=0)) + _TINY_ANGLE
    return np.cos(0.5 * ang), rv * (np.sin(0.5 * ang) / ang)


def _compose_turns(turn: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """exp([turn_k]×) R(rotvec) as rotation vectors (3, ...) with angles in [0, π], by unit
    quaternions (float64): turn (3, ...), rotvec (3,)."""
    pw, pv = _quaternion(turn)
    qw, qv = _quaternion(rotvec)
    w = pw * qw - (qv[0] * pv[0] + qv[1] * pv[1] + qv[2] * pv[2])
    v = pv * qw
    v += pw[None] * qv.reshape((3,) + (1,) * pw.ndim)
    x, y, z = pv[0], pv[1], pv[2]
    v[0] += y * qv[2] - z * qv[1]
    v[1] += z * qv[0] - x * qv[2]
    v[2] += x * qv[1] - y * qv[0]
    n = np.sqrt(np.sum(v * v, axis=0))
    s = np.where(w < 0.0, -1.0, 1.0)  # q and −q are one rotation: the one with w ≥ 0 turns by ≤ π
    return v * (2.0 * np.arctan2(n, w * s) * s / (n + _TINY_ANGLE))


def track_static_object(position_gripper_m: np.ndarray, rotvec_gripper_rad: np.ndarray,
                        velocity_body_m_s: np.ndarray, rate_body_rad_s: np.ndarray,
                        velocities: np.ndarray, rates: np.ndarray, gripper_in_body_m: np.ndarray,
                        gripper_to_body: np.ndarray, out_position: np.ndarray | None, out_rotvec: np.ndarray | None = None,
                        dt_s: float = DT_S) -> None:
    """The pose of a world-fixed object in the gripper frame along B imagined futures.

    position_gripper_m, rotvec_gripper_rad (3,): the object now, in the gripper frame;
    velocity_body_m_s, rate_body_rad_s (3,): the hull's velocity over ground and rate now;
    velocities, rates (B, H, 3): predicted ŝ_{t+1..t+H} velocity and angular-rate channels;
    gripper_in_body_m (3,): the gripper point in the body frame (the arm holds its pose);
    gripper_to_body (3, 3): R_bg. Writes out_position (B, H, 3) and out_rotvec (B, H, 3), each if
    given (the rotation depends on the rates alone, so the planner tracks every candidate's position
    and only the chosen one's rotation).

    Rigid-body kinematics, vectorised over candidates and steps: the hull's attitude relative to
    now is R_k = exp([θ_k]×) with θ_k = Σ ω̄ dt (exact for turns about one axis, the grasp-scale
    case: the hull is held level and turns only in yaw), its displacement x_k = Σ R(θ̄) v̄ dt in
    today's body frame with each step's mean velocity and rate at its midpoint attitude, and the
    object sits at R_kᵀ (p_0 − x_k) in the body frame. Positions in the velocities' precision
    (float32 from the predictor), the rotation in float64.
    """
    r_bg = np.asarray(gripper_to_body, np.float64)
    theta, w_m = _hull_turn(rate_body_rad_s, rates, dt_s)
    if out_position is not None:
        dtype = theta.dtype
        lever = np.asarray(gripper_in_body_m, np.float64)
        v_m = _step_means(velocity_body_m_s, velocities, dt_s)  # each step's displacement
        w_m *= -0.5
        w_m += theta  # the midpoint attitude θ_k − ½ (the step's turn)
        x = _running_sum(_rotate_components(w_m, v_m))  # x_k = Σ R(θ̄) v̄ dt
        p0 = r_bg @ np.asarray(position_gripper_m, np.float64) + lever
        np.subtract(p0.astype(dtype)[:, None, None], x, out=x)
        p_b = _rotate_components(theta, x, inverse=True)  # R_kᵀ (p_0 − x_k)
        p_b -= lever.astype(dtype)[:, None, None]
        p_g = (r_bg.T.astype(dtype) @ p_b.reshape(3, -1)).reshape(p_b.shape)  # R_bgᵀ (p − lever)
        out_position[:] = p_g.transpose(2, 1, 0)
    if out_rotvec is not None:
        # R_obj_in_gripper(t+k) = R_bgᵀ R_kᵀ R_bg R_rel(t) = exp([−R_bgᵀ θ_k]×) R_rel(t): the hull
        # turned by R_k under it, seen in the gripper frame.
        turn = -(r_bg.T @ theta.reshape(3, -1).astype(np.float64)).reshape(theta.shape)
        rel = _compose_turns(turn, np.asarray(rotvec_gripper_rad, np.float64))
        out_rotvec[:] = rel.transpose(2, 1, 0)
