"""Where a resting object will be in the gripper frame, from the hull's imagined motion.

Within reach the planner needs the object's offset from the gripper to a few millimetres over 2 s.
The full-state predictor learns the hull's own velocity well (≈ 1 cm/s RMSE over 2 s), but its
object channels are a second, much harder output: near the object they drift 5–20 cm in 2 s even
when the hull holds still (measured on the shipped bundle, `runs/dev/pulsedbg.py` in the notes of
issue 5). An object that rests on the seabed does not move in the world, so its pose in the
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
    """Rodrigues: rotation vectors (..., 3) → matrices (..., 3, 3)."""
    rv = np.asarray(rv, np.float64)
    theta = np.linalg.norm(rv, axis=-1, keepdims=True)
    small = theta < 1e-9
    k = np.where(small, 0.0, rv / np.where(small, 1.0, theta))
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    kmat = np.stack([np.stack([zero, -kz, ky], -1), np.stack([kz, zero, -kx], -1),
                     np.stack([-ky, kx, zero], -1)], -2)
    th = theta[..., None]
    eye = np.broadcast_to(np.eye(3), kmat.shape)
    return eye + np.sin(th) * kmat + (1.0 - np.cos(th)) * (kmat @ kmat)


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


def track_static_object(position_gripper_m: np.ndarray, rotvec_gripper_rad: np.ndarray,
                        velocity_body_m_s: np.ndarray, rate_body_rad_s: np.ndarray,
                        velocities: np.ndarray, rates: np.ndarray, gripper_in_body_m: np.ndarray,
                        gripper_to_body: np.ndarray, out_position: np.ndarray, out_rotvec: np.ndarray | None = None,
                        dt_s: float = DT_S) -> None:
    """The pose of a world-fixed object in the gripper frame along B imagined futures.

    position_gripper_m, rotvec_gripper_rad (3,): the object now, in the gripper frame;
    velocity_body_m_s, rate_body_rad_s (3,): the hull's velocity over ground and rate now;
    velocities, rates (B, H, 3): predicted ŝ_{t+1..t+H} velocity and angular-rate channels;
    gripper_in_body_m (3,): the gripper point in the body frame (the arm holds its pose);
    gripper_to_body (3, 3): R_bg. Writes out_position (B, H, 3) and, if given, out_rotvec (B, H, 3).
    Each step integrates ṗ = −v − ω × p (midpoint rule) with the mean of the step's two rates.
    """
    r_bg = np.asarray(gripper_to_body, np.float64)
    lever = np.asarray(gripper_in_body_m, np.float64)
    b, h = velocities.shape[:2]
    p = np.broadcast_to(r_bg @ np.asarray(position_gripper_m, np.float64) + lever, (b, 3)).copy()
    v_prev = np.broadcast_to(np.asarray(velocity_body_m_s, np.float64), (b, 3))
    w_prev = np.broadcast_to(np.asarray(rate_body_rad_s, np.float64), (b, 3))
    turned = np.zeros((b, 3))  # Σ ω dt: small over 2 s at grasp scale, composed exactly below
    for k in range(h):
        v_k = velocities[:, k].astype(np.float64)
        w_k = rates[:, k].astype(np.float64)
        v_m = 0.5 * (v_prev + v_k)
        w_m = 0.5 * (w_prev + w_k)
        p_mid = p - 0.5 * dt_s * (v_m + np.cross(w_m, p))  # midpoint: exact to O(dt³) per step
        p -= dt_s * (v_m + np.cross(w_m, p_mid))
        turned += dt_s * w_m
        out_position[:, k] = (p - lever) @ r_bg  # R_bgᵀ (p − lever), row-wise
        if out_rotvec is not None:
            # R_obj_in_gripper(t+k) = R_bgᵀ R_turnᵀ R_bg R_rel(t): the hull turned by Σω dt under it.
            r_turn = rotvec_to_matrix(turned)
            r_rel0 = rotvec_to_matrix(np.asarray(rotvec_gripper_rad, np.float64))
            out_rotvec[:, k] = matrix_to_rotvec(r_bg.T @ np.swapaxes(r_turn, -1, -2) @ r_bg @ r_rel0)
        v_prev, w_prev = v_k, w_k
