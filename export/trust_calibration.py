"""κ and η of the trust statistic (paper Eq. 6, §3.5), calibrated on held-out blind windows.

The runtime (aquawam_edge.planner) resets the statistic at the loss of bottom lock, with v_0 the last
DVL velocity, and updates it once per decision (every K steps) with the estimator's v̂_t and σ_t:
z_t = ‖v̂_t − v_0‖ / ‖σ_t + σ_0‖ in the bundle's normalised velocity, S_t = max(0, γ S_{t−1} + z_t − κ),
α_t = min(1, S_t / η). Here the same statistic is run over windows of held-out episodes, the DVL
readings standing in for the truth:

- a window starts at a step t_0 (every half window; in a blind flight only where its runtime flew
  blind), v_0 = the DVL velocity at t_0 − 1, and runs ``window_s`` of decisions, v̂_t and σ_t from
  the estimator on the history before each decision, as the runtime would have had it (a
  through-water estimator's plus the recorded current, where the runtime adds the one it carried);
- a window is *null* when the measured velocity stayed within ``null_max_change`` of v_0 throughout
  (normalised: 0.25 is 2.5 cm/s surge at the shipped data's 0.10 m/s), so an alarm there
  (S_t ≥ η, full trust) is false; it is a *change* window when it left v_0 by ``change_min_change`` or
  more; windows in between count as neither;
- :func:`aquawam_edge.trust.calibrate` picks κ among quantiles of the null windows' z (the one with
  the shortest mean detection delay on the change windows, among those whose η is above its floor:
  a graded trust, not a switch) and η so that at most ``false_alarm_rate`` of the null windows alarm.

``aquawam export --data`` writes the result into the manifest's ``trust`` entry; the runtime reads it
(aquawam_edge.imagination.networks_from_bundle).
"""

from __future__ import annotations

import numpy as np
import torch

from aquawam_edge import layout as L
from aquawam_edge.trust import TrustConfig, calibrate, z_statistic
from export.dataset import BLIND_KIND, EpisodeSet
from export.models import VelocityEstimator

_VEL = L.StateLayout.velocity

#: The stated false-alarm rate: the fraction of null windows in which trust may become full. The two
#: errors do not cost the same. A false alarm gives a steady vehicle's estimate full trust, which costs
#: little: the estimator is then followed, as it is anyway within reach. A missed change holds the
#: vehicle to the last DVL plan's commands, which are stale after one horizon (2 s), while it is
#: pushed or its goal moves. So the rate is set high enough that a change is detected within about
#: one horizon on the shipped data (mean delay 2.0 s at 0.5, 7.4 s at 0.05; models/README.md "Trust").
FALSE_ALARM_RATE = 0.5
WINDOW_S = 10.0
NULL_MAX_CHANGE = 0.25
CHANGE_MIN_CHANGE = 1.0


def blind_windows(estimator: VelocityEstimator, held: EpisodeSet, window_s: float = WINDOW_S,
                  sigma0: float = TrustConfig.sigma0) -> tuple[list[np.ndarray], np.ndarray]:
    """(z sequences, one per window [n_decisions], and each window's largest normalised departure of
    the measured velocity from v_0) over the vehicle-scale episodes of ``held``."""
    scale = estimator.state_std[_VEL].double().numpy()
    n_dec = int(round(window_s / (L.K * L.DT_S)))
    span = n_dec * L.K
    zs, change = [], []
    water = estimator.config.target == "through_water"
    for e in held.at_scale(L.VEHICLE.dim).episodes:
        if water and e.disturbance is None:
            continue  # a through-water estimate is over ground only with the current, which it lacks
        sa = np.concatenate([e.states, e.commands], axis=1).astype(np.float32)
        first = max(L.HISTORY, e.withheld_from_step) if e.kind == BLIND_KIND else L.HISTORY
        for t0 in range(max(first, 1), len(e.states) - span + 1, max(1, span // 2)):
            v0 = e.states[t0 - 1, _VEL].astype(np.float64)
            v = e.states[t0: t0 + span, _VEL].astype(np.float64)
            steps = t0 + L.K * np.arange(n_dec)
            imu = e.states[t0 - L.HISTORY: t0 + span, : L.StateLayout.accel.stop]
            if not (np.isfinite(v0).all() and np.isfinite(v).all() and np.isfinite(imu).all()):
                continue  # the DVL (the truth here) or the IMU is missing somewhere in this window
            hist = np.stack([sa[t - L.HISTORY: t] for t in steps])
            with torch.no_grad():
                v_hat, sigma = estimator(torch.from_numpy(hist))
            v_hat = v_hat.double().numpy()
            if water:  # the runtime adds the current it carried from before the loss; here the recorded one
                v_hat = v_hat + e.disturbance[steps, :3]
            zs.append(z_statistic(v_hat, v0, sigma.double().numpy(), sigma0, scale))
            change.append(float(np.linalg.norm((v - v0) / scale, axis=1).max()))
    return zs, np.asarray(change)


def calibrate_trust(estimator: VelocityEstimator, held: EpisodeSet, false_alarm_rate: float = FALSE_ALARM_RATE,
                    window_s: float = WINDOW_S, null_max_change: float = NULL_MAX_CHANGE,
                    change_min_change: float = CHANGE_MIN_CHANGE, gamma: float = TrustConfig.gamma,
                    sigma0: float = TrustConfig.sigma0) -> dict:
    """The manifest's ``trust`` entry: γ, κ, η, σ_0 and how they were found. Raises ValueError when
    ``held`` has no null window to calibrate on."""
    zs, change = blind_windows(estimator, held, window_s, sigma0)
    nulls = [z for z, c in zip(zs, change) if c <= null_max_change]
    changes = [z for z, c in zip(zs, change) if c >= change_min_change]
    if not nulls:
        raise ValueError(f"no held-out window of {window_s:g} s whose velocity stayed within {null_max_change:g} "
                         f"(normalised) of v_0: nothing to calibrate the trust statistic on ({len(zs)} windows)")
    cal = calibrate(nulls, false_alarm_rate, gamma, change_windows=changes or None)
    delay = cal.detection_delay_steps
    return {
        "gamma": gamma, "kappa": cal.kappa, "eta": cal.eta, "sigma0": sigma0,
        "false_alarm_rate": false_alarm_rate, "achieved_false_alarm_rate": cal.false_alarm_rate,
        "detection_delay_s": None if not np.isfinite(delay) else delay * L.K * L.DT_S,
        "window_s": window_s, "windows": len(zs), "null_windows": len(nulls), "change_windows": len(changes),
        "null_max_change": null_max_change, "change_min_change": change_min_change,
        "source": "held-out episodes of the training data (export.trust_calibration)",
    }
