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

Vectorised over the candidate batch; writes into caller-owned arrays (the hot path allocates
nothing per step beyond numpy temporaries of (B, 3)).
"""

from __future__ import annotations

import numpy as np

from .layout import DT_S


def rotvec_to_matrix(rv: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vectors (..., 3) → matrices (..., 3, 3), R = c I + (1 − c) k kᵀ + s [k]×."""
    rv = np.asarray(rv, np.float64)
    theta = np.sqrt(np.einsum("...i,...i->...", rv, rv))
    safe = np.where(theta < 1e-12, 1.0, theta)
    k = rv / safe[..., None]
    c, s = np.cos(theta), np.sin(theta)
    out = k[..., :, None] * k[..., None, :] * (1.0 - c)[..., None, None]
    out[..., 0, 0] += c
    out[..., 1, 1] += c
    out[..., 2, 2] += c
    sk = k * s[..., None]
    out[..., 0, 1] -= sk[..., 2]
    out[..., 0, 2] += sk[..., 1]
    out[..., 1, 0] += sk[..., 2]
    out[..., 1, 2] -= sk[..., 0]
    out[..., 2, 0] -= sk[..., 1]
    out[..., 2, 1] += sk[..., 0]
    return out


def rotate(rv: np.ndarray, u: np.ndarray, inverse: bool = False) -> np.ndarray:
    """R u (or Rᵀ u) for rotation vectors rv and vectors u (..., 3), without forming R (Rodrigues in
    the rotation vector itself, θ = ‖rv‖: R u = cos θ u + (sin θ / θ) rv × u + ((1 − cos θ) / θ²)(rv · u) rv;
    Rᵀ turns by −θ). Written per component: on the planner's (B, H, 3) batches np.cross and einsum
    cost more in their own set-up than in arithmetic."""
    x, y, z = rv[..., 0], rv[..., 1], rv[..., 2]
    u0, u1, u2 = u[..., 0], u[..., 1], u[..., 2]
    t2 = x * x + y * y + z * z
    theta = np.sqrt(t2)
    tiny = theta < 1e-8
    safe = np.where(tiny, 1.0, theta)
    c = np.cos(theta)
    a = np.where(tiny, 1.0, np.sin(theta) / safe)
    b = np.where(tiny, 0.5, 2.0 * np.square(np.sin(0.5 * theta) / safe))  # 1 − cos θ = 2 sin²(θ/2)
    if inverse:
        a = -a
    bd = b * (x * u0 + y * u1 + z * u2)
    out = np.empty(np.broadcast_shapes(rv.shape, u.shape), np.result_type(rv, u, np.float64))
    out[..., 0] = c * u0 + a * (y * u2 - z * u1) + bd * x
    out[..., 1] = c * u1 + a * (z * u0 - x * u2) + bd * y
    out[..., 2] = c * u2 + a * (x * u1 - y * u0) + bd * z
    return out


def matrix_to_rotvec(m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotvec_to_matrix` for matrices (..., 3, 3) (angle in [0, π])."""
    m = np.asarray(m, np.float64)
    cos = np.clip((np.trace(m, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    axis = np.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1)
    sin = np.sin(theta)
    scale = np.where(sin > 1e-6, theta / (2.0 * np.where(sin > 1e-6, sin, 1.0)), 0.5)
    out = axis * scale[..., None]
    # Near π the antisymmetric part vanishes: the axis is the largest column of the symmetric part
    # (M + Mᵀ)/4 + I/2 ≈ k kᵀ, its sign from whatever antisymmetric part is left.
    near_pi = theta > np.pi - 1e-2
    if np.any(near_pi):
        mn = m[near_pi]
        sym = (mn + np.swapaxes(mn, -1, -2)) / 4.0 + np.eye(3) / 2.0
        col = np.argmax(np.linalg.norm(sym, axis=-2), axis=-1)
        ax = sym[np.arange(sym.shape[0]), :, col]
        ax /= np.linalg.norm(ax, axis=-1, keepdims=True)
        flip = np.sum(ax * axis[near_pi], axis=-1) < 0
        ax[flip] *= -1.0
        out[near_pi] = ax * theta[near_pi][:, None]
    return out


def _step_means(now: np.ndarray, ahead: np.ndarray) -> np.ndarray:
    """(B, H, 3) float64: each step's mean of its start and end value, the first step starting at now (3,)."""
    ahead = np.asarray(ahead, np.float64)
    m = np.empty(ahead.shape)
    np.add(ahead[:, 0], np.asarray(now, np.float64), out=m[:, 0])
    np.add(ahead[:, 1:], ahead[:, :-1], out=m[:, 1:])
    m *= 0.5
    return m


def _hull_turn(rate_body_rad_s: np.ndarray, rates: np.ndarray, dt_s: float = DT_S) -> tuple[np.ndarray, np.ndarray]:
    """(θ_k, the turn of each step) (B, H, 3): θ_k = Σ ω̄ dt, the hull's attitude relative to now as a
    rotation vector (exact for turns about one axis), from the rate now (3,) and the predicted rates."""
    w_m = _step_means(rate_body_rad_s, rates)
    w_m *= dt_s
    return np.cumsum(w_m, axis=1), w_m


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
    object sits at R_kᵀ (p_0 − x_k) in the body frame.
    """
    r_bg = np.asarray(gripper_to_body, np.float64)
    theta, w_m = _hull_turn(rate_body_rad_s, rates, dt_s)
    if out_position is not None:
        lever = np.asarray(gripper_in_body_m, np.float64)
        v_m = _step_means(velocity_body_m_s, velocities)
        w_m *= -0.5
        w_m += theta  # the midpoint attitude θ_k − ½ (the step's turn)
        x = np.cumsum(rotate(w_m, v_m), axis=1)
        x *= dt_s  # Σ R(θ̄) v̄ dt
        p0 = r_bg @ np.asarray(position_gripper_m, np.float64) + lever
        np.subtract(p0, x, out=x)
        p_b = rotate(theta, x, inverse=True)  # R_kᵀ (p_0 − x_k)
        p_b -= lever
        out_position[:] = p_b @ r_bg  # R_bgᵀ (p − lever), row-wise
    if out_rotvec is not None:
        # R_obj_in_gripper(t+k) = R_bgᵀ R_kᵀ R_bg R_rel(t): the hull turned by R_k under it.
        r_end = rotvec_to_matrix(theta)
        r_rel0 = rotvec_to_matrix(np.asarray(rotvec_gripper_rad, np.float64))
        rel = r_bg.T @ np.swapaxes(r_end, -1, -2) @ (r_bg @ r_rel0)
        out_rotvec[:] = matrix_to_rotvec(rel)
