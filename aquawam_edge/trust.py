"""The trust statistic of a blind velocity estimate (paper Eq. 6, §3.5) and its calibration.

z_t = ‖v̂_t − v_0‖ / ‖σ_t + σ_0‖,  S_t = max(0, γ S_{t−1} + z_t − κ),  α_t = min(1, S_t / η).
α_t bounds how far a blind decision may depart from the last one made with the DVL.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass(frozen=True)
class TrustConfig:
    """Eq. 6 parameters. gamma: forgetting factor γ in (0, 1]; kappa: slack κ ≥ 0; eta: level η > 0;
    sigma0: noise floor σ_0 = 0.05 (App. B), in units of the normalised velocity;
    velocity_scale_m_s: the per-axis normalisation (3,), v_norm = v / scale: the training data's
    velocity std, which bundles record as the manifest's ``velocity_std_m_s``."""

    gamma: float = 0.9
    kappa: float = 1.0
    eta: float = 5.0
    sigma0: float = 0.05
    velocity_scale_m_s: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        scale = tuple(self.velocity_scale_m_s)
        if not 0 < self.gamma <= 1 or self.kappa < 0 or self.eta <= 0 or self.sigma0 <= 0 \
                or len(scale) != 3 or min(scale) <= 0:
            raise ValueError(f"need 0 < gamma <= 1, kappa >= 0, eta > 0, sigma0 > 0, 3 scales > 0; got {self}")


def z_statistic(v_hat: np.ndarray, v0: np.ndarray, sigma: np.ndarray, sigma0: float,
                scale: np.ndarray | float = 1.0) -> np.ndarray:
    """z_t of Eq. 6 for v̂ (..., 3), v_0 (3,), σ (..., 3) in m/s, normalised by scale (3,) → (...,)."""
    scale = np.asarray(scale, np.float64)
    num = np.linalg.norm((np.asarray(v_hat) - np.asarray(v0)) / scale, axis=-1)
    return num / np.linalg.norm(np.asarray(sigma) / scale + sigma0, axis=-1)


def cusum(z: np.ndarray, gamma: float, kappa: float) -> np.ndarray:
    """S_t of Eq. 6 along the last axis of z (..., T), starting at S_0 = 0."""
    z = np.asarray(z, np.float64)
    s = np.zeros_like(z)
    prev = np.zeros(z.shape[:-1])
    for t in range(z.shape[-1]):
        prev = np.maximum(0.0, gamma * prev + z[..., t] - kappa)
        s[..., t] = prev
    return s


class Trust:
    """The running statistic: ``reset(v0)`` at the loss of bottom lock, ``update`` once per decision."""

    def __init__(self, config: TrustConfig = TrustConfig()) -> None:
        self.config = config
        self._scale = np.asarray(config.velocity_scale_m_s, np.float64)
        self.v0 = np.zeros(3)
        self.S = 0.0
        self.alpha = 1.0
        self.z = 0.0

    def reset(self, v0_m_s: np.ndarray) -> None:
        """Start a blind window at the last DVL velocity v_0 (3,): S = 0, α = 0."""
        self.v0 = np.array(v0_m_s, np.float64).reshape(3)
        self.S, self.alpha, self.z = 0.0, 0.0, 0.0

    def update(self, v_hat_m_s: np.ndarray, sigma_m_s: np.ndarray) -> float:
        """One step of Eq. 6 with the estimate v̂ (3,) and spread σ (3,); returns α_t."""
        c = self.config
        self.z = float(z_statistic(v_hat_m_s, self.v0, sigma_m_s, c.sigma0, self._scale))
        self.S = max(0.0, c.gamma * self.S + self.z - c.kappa)
        self.alpha = min(1.0, self.S / c.eta)
        return self.alpha

    def goal_changed(self) -> float:
        """A known change of goal makes trust immediate: α = 1 (and S = η)."""
        self.S = self.config.eta
        self.alpha = 1.0
        return self.alpha


@dataclass(frozen=True)
class Calibration:
    """kappa, eta: the calibrated κ, η; false_alarm_rate: the fraction of null windows in which S
    reached η; detection_delay_steps: mean steps to reach η on the change windows (NaN if none)."""

    kappa: float
    eta: float
    false_alarm_rate: float
    detection_delay_steps: float


#: calibrate's least η (η = 0 would divide by zero); a κ whose η comes out here gives a switch.
ETA_FLOOR = 1e-6


def calibrate(null_windows: Sequence[np.ndarray], false_alarm_rate: float = 0.05, gamma: float = 0.9,
              change_windows: Sequence[np.ndarray] | None = None,
              kappa_quantiles: Sequence[float] = (0.5, 0.75, 0.9, 0.95)) -> Calibration:
    """κ and η from held-out blind windows (paper §3.5) at a stated false-alarm rate.

    null_windows: z sequences (T_i,) from blind windows where the velocity did not change (an alarm,
    S_t ≥ η, is false there). For each κ among quantiles of the pooled null z, η is the (1 − rate)
    quantile of the per-window max S, so at most that fraction of null windows alarm. With
    change_windows (z sequences where it did change) the κ with the shortest mean detection delay is
    kept (a window that never alarms counts its full length); without them the 0.9 quantile is used.

    A κ that more than the stated fraction of null windows never exceed leaves η at its floor: trust
    then turns full the first time z_t passes κ, a switch instead of a grade, which can win on the
    mean delay. Such a κ is kept only when every candidate is one (the switch cost 32 of 480 grasps
    under DVL dropout against the graded choice of the same windows: README "What a perfect
    estimator would give").
    """
    if not 0 < false_alarm_rate < 1:
        raise ValueError(f"false_alarm_rate must be in (0, 1), got {false_alarm_rate}")
    nulls = [np.asarray(w, np.float64).ravel() for w in null_windows]
    if not nulls or any(w.size == 0 or not np.isfinite(w).all() for w in nulls):
        raise ValueError("calibrate needs at least one non-empty, finite null window")
    changes = None if change_windows is None else [np.asarray(w, np.float64).ravel() for w in change_windows]
    if changes is not None and any(w.size == 0 or not np.isfinite(w).all() for w in changes):
        raise ValueError("calibrate's change windows must each be non-empty and finite")
    pooled = np.concatenate(nulls)
    quantiles = tuple(kappa_quantiles) if changes else (0.9,)
    best: Calibration | None = None
    best_graded = False
    for q in quantiles:
        kappa = float(np.quantile(pooled, q))
        peaks = np.array([cusum(w, gamma, kappa).max() for w in nulls])
        # 'higher' keeps the achieved rate at or below the stated one; a floor avoids η = 0.
        level = float(np.quantile(peaks, 1.0 - false_alarm_rate, method="higher"))
        graded = level >= ETA_FLOOR
        eta = float(np.nextafter(max(level, ETA_FLOOR), np.inf))
        far = float(np.mean(peaks >= eta))
        delay = float("nan")
        if changes:
            delays = []
            for w in changes:
                s = cusum(w, gamma, kappa)
                hit = np.flatnonzero(s >= eta)
                delays.append(hit[0] + 1 if hit.size else s.size)
            delay = float(np.mean(delays))
        cand = Calibration(kappa, eta, far, delay)
        if best is None or (graded and not best_graded) or \
                (graded == best_graded and changes and cand.detection_delay_steps < best.detection_delay_steps):
            best, best_graded = cand, graded
    assert best is not None
    return best
