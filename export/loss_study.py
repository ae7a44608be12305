"""A study of the 19-dim predictor's training loss and of where its held-out error lies (issue 4).

    python -m export.loss_study train E0 [--data D] [--out O]      # -> O/E0.json, O/E0.pt (~4 min)
    python -m export.loss_study breakdown E0 [--checkpoint C]      # -> O/E0_breakdown.json
    python -m export.loss_study fit E0                             # -> O/E0_fit.json

``train`` trains one variant with the shipped recipe (1500 steps, one torch thread) changed only as
VARIANTS says (velocity-channel weight, an end-position term, dropout, learning rate, training
seed) and writes the held-out ``predictor_report``; the nominal network always gets the same loss,
so the baseline stays equally trained. ``breakdown`` splits the held-out error by episode kind,
current and thruster efficiency, and measures the floors that the DVL's noise sets (``dvl_floors``),
from the true body velocity the episodes store: a predictor with perfect dynamics started from the
measured v_t, and the DVL's noise-free future reading itself, scored against the measured future (the
reading is the velocity of the DVL's mount point, v + ω × r, not the centre of mass's v); with
``--checkpoint`` it breaks down a training checkpoint's predictor instead. It also splits the error by the yaw
turned over the horizon and the current (a current fixed in the world turns in the body frame).
E9 adds that turning as kinematics (``CurrentKinematics``); its breakdown says how well the token
knows the current (|ĉ_b| against the episode's |c|). E12 is an oracle: its token is told the true
body-frame current and thruster efficiencies (``OracleKinematics``; the collection's
``truth_current_body_m_s``), so it bounds what any disturbance token can give; E15 is told the current
alone and E16 the efficiencies alone. The floors also say how much of v_t's own noise each predicted step carries (``start_noise``)
and how much of it a linear filter of the history could take out (``start_noise_filter``); E23
starts from v_t so filtered (``AnchoredAux``). E26 and E27 turn the vehicle's own predicted velocity
with its predicted yaw (``BodyKinematics``), taught and untaught. E28–E30 draw a half, a third and
two thirds of every minibatch from the grasp-scale windows (``export.train.grasp_pool``, which
``aquawam train --grasp-share`` uses). ``fit`` compares 20,000 training
windows with 20,000 held-out ones. Defaults: data/aquawam-v1b (the shipped
bundle's), runs/loss_study.
Results of 2026-12-15: models/README.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from aquawam_edge import layout as L
from aquawam_edge.atomic import json_finite
from aquawam_edge.cli_args import positive_float, positive_int
from export.dataset import BLIND_KIND, DISTURBANCE_DIM, EpisodeSet, NormStats, Windows, make_windows
from export.models import Predictor, PredictorConfig, mlp
from export.train import (FossenLinear, TokenTeacher, TrainConfig, _fit, _learned_channels, _t, constant_velocity,
                          end_position_error, eq4_pulses, grasp_pool, load_checkpoint, median_end_position_error,
                          pooled, predicted_velocity, predictor_report, rmse)

OUT = Path("runs/loss_study")
DATA = Path("data/aquawam-v1b")
S = L.VEHICLE.dim
_VEL = L.StateLayout.velocity

# name: (velocity weight, end-position weight, MLP dropout)
VARIANTS = {"E0": (1.0, 0.0, 0.1), "E1": (4.0, 0.0, 0.1), "E2": (1.0, 1.0, 0.1), "E3": (4.0, 1.0, 0.1),
            "E4": (1.0, 0.0, 0.0), "E0s1": (1.0, 0.0, 0.1), "E4s1": (1.0, 0.0, 0.0), "E6": (1.0, 0.0, 0.0),
            "E7": (1.0, 0.0, 0.1), "E8": (1.0, 1.0, 0.1)}
LR = {"E7": 2e-3, "E8": 2e-3}
TRAIN_SEED = {"E0s1": 1, "E4s1": 1}  # training seed only (init + minibatches); the split stays seed 0
ENC_DROPOUT = {"E6": 0.0}  # E6: no dropout anywhere (MLPs and E_phi's head)
VARIANTS["E9"] = (1.0, 0.0, 0.1)
KINEMATIC_CURRENT = {"E9"}  # E9: the shipped recipe with CurrentKinematics' rotation term
VARIANTS["E10"] = VARIANTS["E11"] = (1.0, 0.0, 0.1)
HISTORY_STEPS = {"E10": 48, "E11": 96}  # E10, E11: the shipped recipe on a longer history (4.8, 9.6 s)
VARIANTS["E12"] = VARIANTS["E15"] = VARIANTS["E16"] = (1.0, 0.0, 0.1)
#: E12: told the true current and efficiencies (OracleKinematics): the token's upper bound; E15 told the
#: current alone, E16 the efficiencies alone, to split the oracle's gain between the two.
ORACLE = {"E12": ("current", "efficiency"), "E15": ("current",), "E16": ("efficiency",)}
VARIANTS["E13"] = VARIANTS["E14"] = (1.0, 0.0, 0.1)
#: E13, E14: the token taught the truth in training only (AuxToken: a head on d_t regresses it); E14
#: also turns the head's current with the yaw, as E9. The run-time inputs are the shipped ones.
VARIANTS["E17"] = VARIANTS["E18"] = VARIANTS["E19"] = VARIANTS["E20"] = (1.0, 0.0, 0.1)
#: E17–E20: E13 with the teaching weighted 4, 0.25, 16 and 64 (the shipped recipe's teach_token is
#: E13's 1).
VARIANTS["E21"] = VARIANTS["E22"] = (1.0, 0.0, 0.1)
#: E21, E22: E19 (taught at weight 16) on E10's and E11's longer histories (4.8 s, 9.6 s): does more
#: history give the taught token the rest of the current?
HISTORY_STEPS.update({"E21": 48, "E22": 96})
VARIANTS["E23"] = (1.0, 0.0, 0.1)
#: E23: E19 whose predicted velocity starts from a denoised present one (AnchoredAux): the DVL's noise
#: in v_t is carried through the whole horizon otherwise (dvl_floors' ``start_noise``).
ANCHORED = {"E23"}
VARIANTS["E24"] = VARIANTS["E25"] = (1.0, 0.0, 0.1)
#: E24, E25: E19 whose MLPs also read the thruster commands of the 3 steps before the last one (the
#: rotors lag their commands, sim.params ThrusterParams.spinup_tau_s): E24 both MLPs, E25 f_res alone
#: (PastCommands; the value: whether they read the past commands).
PAST_COMMANDS = {"E24": True, "E25": False}
VARIANTS["E26"] = VARIANTS["E27"] = (1.0, 0.0, 0.1)
#: E26: E13 (the shipped recipe: taught at weight 1) whose every call turns the vehicle's own predicted
#: velocity with the yaw it predicts (BodyKinematics), in f_nom alone too; E27: the same untaught (E0's).
BODY_KINEMATICS = {"E26", "E27"}
VARIANTS["E28"] = VARIANTS["E29"] = VARIANTS["E30"] = (1.0, 0.0, 0.1)
#: E28: E13 whose minibatches draw half their windows from the grasp-scale ones (every thruster within
#: ±0.4 over the horizon, the report's pulse windows), a seventh of the training windows otherwise: does
#: the pulse end-position error of issue 4 want more of the training's steps? E29: a third of them,
#: E30 two thirds.
GRASP_SHARE = {"E28": 0.5, "E29": 1 / 3, "E30": 2 / 3}
AUX = {"E13": False, "E14": True, "E17": False, "E18": False, "E19": False, "E20": False, "E21": False, "E22": False,
       "E23": False, "E24": False, "E25": False,
       "E26": False, "E28": False, "E29": False, "E30": False}
#: The teaching's weight beside the prediction loss; 1 for the others of AUX (E13, E14).
AUX_WEIGHT = {"E17": 4.0, "E18": 0.25, "E19": 16.0, "E20": 64.0, "E21": 16.0, "E22": 16.0, "E23": 16.0,
              "E24": 16.0, "E25": 16.0}
TRUTH_WINDOWS = set(ORACLE) | set(AUX)  # the variants whose windows carry the truth columns (OracleWindows)
_CURRENT_SCALE = 0.1  # ĉ_b's head outputs in units of 0.1 m/s: play's currents are 0–0.15 m/s
_YAW_RATE = L.StateLayout.angular_rate.stop - 1


class CurrentKinematics(Predictor):
    """E9: the Predictor plus the one effect of the water that its MLPs would have to learn as a
    product of two unknowns: the current is fixed in the world, so in the body frame it turns
    against the vehicle's yaw (FRD: c(ψ0 + Δ) = R_z(Δ)ᵀ c(ψ0)), and the velocity over ground turns
    with it. A linear head reads ĉ_b (body x, y, m/s) from d_t; every predicted step adds the
    rotation of ĉ_b by the yaw integrated from the network's own predicted rates since the call
    began (the call's offsets are from its start, which already carries the earlier turns). The
    nominal network alone (residual=False) knows no current and gets no term."""

    def __init__(self, config: PredictorConfig) -> None:
        super().__init__(config)
        self.current_head = torch.nn.Linear(config.token_dim, 2)
        torch.nn.init.zeros_(self.current_head.weight)
        torch.nn.init.zeros_(self.current_head.bias)

    def current_estimate(self, history: torch.Tensor) -> torch.Tensor:
        """ĉ_b [B, 2] m/s from the history."""
        return self.current_head(self.encode(history)) * _CURRENT_SCALE

    @staticmethod
    def _turned(c: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
        """R_z(yaw)ᵀ ĉ_b: c [B, 2], yaw [B, k] → [B, k, 2]."""
        cy, sy = torch.cos(yaw), torch.sin(yaw)
        cx_, cy_ = c[:, None, 0], c[:, None, 1]
        return torch.stack([cy * cx_ + sy * cy_, -sy * cx_ + cy * cy_], dim=-1)

    def current_b(self, history: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        """ĉ_b [B, 2] m/s that the rotation term turns: the head's estimate from d_t."""
        return self.current_head(d) * _CURRENT_SCALE

    def imagine(self, state, history, actions, residual: bool = True):
        B, k = actions.shape[0], self.config.k
        d = self.encode(history).expand(B, -1)
        c = self.current_b(history, d)
        s, psi, out = state.expand(B, -1), torch.zeros(B), []
        for i in range(self.config.calls):
            chunk = self.step(s, actions[:, i * k : (i + 1) * k], d, residual)
            if residual:
                psi_k = psi[:, None] + torch.cumsum(chunk[..., _YAW_RATE], dim=1) * L.DT_S  # [B, k]
                dv = self._turned(c, psi_k) - self._turned(c, psi[:, None])
                chunk = torch.cat([chunk[..., :2] + dv, chunk[..., 2:]], dim=-1)
                psi = psi_k[:, -1]
            out.append(chunk)
            s = chunk[:, -1]
        return torch.cat(out, dim=1)


#: E12's truth per row (export.dataset.DISTURBANCE_DIM, in TokenTeacher.target's units).
ORACLE_DIM = DISTURBANCE_DIM


class OracleWindows(Windows):
    """Windows whose history rows carry ORACLE_DIM more columns, the truth at each row (``truth``
    [rows, ORACLE_DIM], concatenated as the episodes' states are): what E12's token is told."""

    def __init__(self, rows, states, commands, history, horizon, truth: np.ndarray) -> None:
        super().__init__(rows, states, commands, history, horizon)
        self._truth = truth

    def take(self, idx) -> "OracleWindows":
        return OracleWindows(self.rows[idx], self._s, self._a, self.n_history, self.horizon, self._truth)

    @property
    def history(self) -> np.ndarray:  # noqa: D102 — Windows.history plus the truth columns
        r = self._span(-self.n_history, 0)
        return np.concatenate([self._s[r], self._a[r], self._truth[r]], axis=2)


def oracle_windows(es: EpisodeSet, history: int = L.HISTORY) -> OracleWindows:
    """The windows of ``es`` with each row's Episode.disturbance in the units the token is taught
    (export.train.TokenTeacher.target: the current / 0.1 m/s, the efficiencies − 1)."""
    w = make_windows(es, history=history)
    if w._z is None:
        raise SystemExit("E12–E16 need every episode's recorded disturbance (truth_current_body_m_s): a "
                         "collection since 2026-12-22 (aquawam collect)")
    return OracleWindows(w.rows, w._s, w._a, history, w.horizon, TokenTeacher.target(w._z).numpy())


class OracleKinematics(CurrentKinematics):
    """E12, an upper bound on what the disturbance token can give: E9's network whose token is told
    the truth (the body-frame current and every thruster's efficiency at t, the history's extra
    columns of OracleWindows, through a linear map added to d_t) and whose rotation term turns the
    true body-frame current instead of an estimate. The nominal network alone is not told: it stays
    the baseline every other variant has. ``told`` names the parts it is told ("current": the three
    current columns and the rotation term; "efficiency": the eight efficiencies): E15 and E16 are
    told one each, the columns of the other zeroed and, without the current, no rotation term."""

    PARTS = {"current": slice(0, 3), "efficiency": slice(3, ORACLE_DIM)}

    def __init__(self, config: PredictorConfig, told: tuple[str, ...] = ("current", "efficiency")) -> None:
        super().__init__(config)
        unknown = set(told) - set(self.PARTS)
        if unknown or not told:
            raise ValueError(f"OracleKinematics: told {sorted(told)}; the parts are {sorted(self.PARTS)}")
        self.told = tuple(told)
        mask = torch.zeros(ORACLE_DIM)
        for part in told:
            mask[self.PARTS[part]] = 1.0
        self.register_buffer("told_mask", mask, persistent=False)  # E12 checkpoints load as before
        self.oracle_head = torch.nn.Linear(ORACLE_DIM, config.token_dim)
        torch.nn.init.zeros_(self.oracle_head.weight)
        torch.nn.init.zeros_(self.oracle_head.bias)

    def encode(self, history: torch.Tensor) -> torch.Tensor:
        truth = history[:, -1, -ORACLE_DIM:] * self.told_mask
        return super().encode(history[..., :-ORACLE_DIM]) + self.oracle_head(truth)

    def current_b(self, history: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        c = (history[:, -1, -ORACLE_DIM:-ORACLE_DIM + 2] * _CURRENT_SCALE).expand(d.shape[0], -1)
        return c if "current" in self.told else torch.zeros_like(c)


class AuxToken(CurrentKinematics):
    """E13/E14: the shipped network (E14: with E9's rotation term) whose token is taught, in training
    only, what E12 is told: a linear head on d_t regresses the truth of OracleWindows' extra columns
    (the body-frame current / 0.1 and the thruster efficiencies − 1), weighted beside the prediction
    loss (AUX_WEIGHT: 1 for E13 and E14). The network reads only the history's own columns, so at
    run time it needs what the shipped one does; the head is not part of the prediction unless
    ``kinematic`` (its current then turns with the yaw, as E9's estimate)."""

    def __init__(self, config: PredictorConfig, kinematic: bool = False) -> None:
        super().__init__(config)
        self.kinematic = kinematic
        self.aux_head = torch.nn.Linear(config.token_dim, ORACLE_DIM)

    def encode(self, history: torch.Tensor) -> torch.Tensor:
        return super().encode(history[..., :-ORACLE_DIM])

    def current_estimate(self, history: torch.Tensor) -> torch.Tensor:
        return self.aux_head(self.encode(history))[:, :2] * _CURRENT_SCALE

    def current_b(self, history: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        c = self.aux_head(d)[:, :2] * _CURRENT_SCALE
        return c if self.kinematic else torch.zeros_like(c)

    def aux_loss(self, history: torch.Tensor) -> torch.Tensor:
        return ((self.aux_head(self.encode(history)) - history[:, -1, -ORACLE_DIM:]) ** 2).mean()


#: The channels of each row that AnchoredAux's filter reads: body velocity, angular rate, acceleration.
_ANCHOR_IN = slice(L.StateLayout.velocity.start, L.StateLayout.accel.stop)


class AnchoredAux(AuxToken):
    """E23: a taught token (AuxToken) whose predictor starts its velocity from a denoised v_t. The DVL
    reads v_t with 3 mm/s of white noise, and ŝ = s_t + offset carries that noise into every predicted
    step (slope 0.96–0.98 at the first step, dvl_floors' ``start_noise``), which no network of the
    state alone can take out. Here a linear filter of the raw SI velocity, angular rate and
    acceleration of the 16 history rows and of s_t (a fixed-gain estimator, as a steady-state Kalman
    filter of DVL and IMU is) gives a correction c_t [3] m/s; the first call's velocity is shifted by
    it, so every later call starts from the shifted chain. The filter is taught before training, by
    least squares against the truth (fit_start_noise_filter, the best such filter), and then fixed:
    at run time it reads only the history's own columns. (Learned through the prediction loss from
    zero instead, it learned no denoising and slowed the whole training: models/README.md.) The
    nominal network alone reads no history and gets no correction, as it gets no token."""

    def __init__(self, config: PredictorConfig) -> None:
        super().__init__(config)
        n = _ANCHOR_IN.stop - _ANCHOR_IN.start
        self.anchor = torch.nn.Linear((config.history + 1) * n, 3)
        torch.nn.init.zeros_(self.anchor.weight)
        torch.nn.init.zeros_(self.anchor.bias)
        self.anchor.requires_grad_(False)

    def set_filter(self, theta: np.ndarray) -> None:
        """theta [(history + 1)·9 + 1, 3]: fit_start_noise_filter's map from the rows to v_t's noise; c_t is minus that."""
        with torch.no_grad():
            self.anchor.weight.copy_(torch.as_tensor(-theta[:-1].T, dtype=torch.float32))
            self.anchor.bias.copy_(torch.as_tensor(-theta[-1], dtype=torch.float32))

    def velocity_correction(self, state: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        """c_t [B, 3] m/s from the history's own columns (not the truth) and the present state."""
        rows = torch.cat([history[..., _ANCHOR_IN], state[:, None, _ANCHOR_IN]], dim=1)  # [B, 17, 9]
        return self.anchor(rows.flatten(1))

    def imagine(self, state, history, actions, residual: bool = True):
        if not residual:
            return super().imagine(state, history, actions, residual=False)
        B, k = actions.shape[0], self.config.k
        d = self.encode(history).expand(B, -1)
        c = self.velocity_correction(state[:1] if history.shape[0] == 1 else state, history).expand(B, -1)
        s, out = state.expand(B, -1), []
        for i in range(self.config.calls):
            chunk = self.step(s, actions[:, i * k : (i + 1) * k], d, residual)
            if i == 0:
                chunk = torch.cat([chunk[..., _VEL] + c[:, None], chunk[..., _VEL.stop :]], dim=-1)
            out.append(chunk)
            s = chunk[:, -1]
        return torch.cat(out, dim=1)


class PastCommands(AuxToken):
    """E24/E25: a taught token (AuxToken) whose MLPs also read the thruster commands of the ``N_PAST``
    steps before the last one. The state holds only the last command, and each rotor follows its
    command with a lag (``spinup_tau_s`` 0.15 s, 1.5 steps), so the thrust that a call starts from
    depends on the commands before it too. For the first call they are the history's; for a later
    call, the candidate's own. E24 gives them to both MLPs (the lag is dynamics: the nominal network
    alone reads them as well); E25 to f_res alone, beside the token."""

    N_PAST = 3

    def __init__(self, config: PredictorConfig, nominal_reads: bool) -> None:
        super().__init__(config)
        self.nominal_reads = nominal_reads
        c, S_ = config, config.state_dim
        n_in, extra = S_ + c.k * L.COMMAND_DIM, self.N_PAST * L.N_THRUSTERS
        self.f_nom = mlp(n_in + (extra if nominal_reads else 0), c.width, c.k * S_, c.dropout)
        self.f_res = mlp(n_in + extra + c.token_dim, c.width, c.k * S_, c.dropout)

    def _past(self, history: torch.Tensor, actions: torch.Tensor, i: int) -> torch.Tensor:
        """The normalised thruster commands a_{τ-4}, a_{τ-3}, a_{τ-2} of call i, which starts at τ = t + iK [B, 24]."""
        B, S_ = actions.shape[0], self.config.state_dim
        th = slice(S_, S_ + L.N_THRUSTERS)
        cmds = torch.cat([history[..., th].expand(B, -1, -1), actions[..., : L.N_THRUSTERS]], dim=1)
        end = history.shape[1] + i * self.config.k - 1  # index of a_{τ-1}, the command the state holds
        past = cmds[:, end - self.N_PAST : end]
        return ((past - self.command_mean[: L.N_THRUSTERS]) / self.command_std[: L.N_THRUSTERS]).flatten(1)

    def step_with(self, s, a, d, past, residual: bool = True):
        """Predictor.step with ``past`` beside the inputs of the MLPs that read it."""
        x = self.call_inputs(s, a)
        offset = self.f_nom(torch.cat([x, past], dim=1) if self.nominal_reads else x)
        if residual:
            offset = offset + self.f_res(torch.cat([x, past, d], dim=1))
        return self.from_offset(s, a, offset)

    def imagine(self, state, history, actions, residual: bool = True):
        B, k = actions.shape[0], self.config.k
        hist = history[..., : -ORACLE_DIM]
        d = self.encode(history).expand(B, -1)
        s, out = state.expand(B, -1), []
        for i in range(self.config.calls):
            chunk = self.step_with(s, actions[:, i * k : (i + 1) * k], d, self._past(hist, actions, i), residual)
            out.append(chunk)
            s = chunk[:, -1]
        return torch.cat(out, dim=1)


class _TurnedVelocity:
    """E26/E27's call (BodyKinematicsAux, BodyKinematics): the vehicle's own velocity is fixed in the world
    while nothing pushes it, so in the body frame it turns against the yaw (−ω × v), a product of two
    predicted channels that the MLPs would otherwise have to learn. Here each call's velocity offset
    is read in the frame the call starts in, and every predicted step turns the start velocity plus
    that offset by the yaw integrated (trapezoidally, from the start's rate) from the call's own
    predicted rates: v̂_k = R_z(ψ̂_k)ᵀ (v_0 + Δ_k). The nominal network alone (residual=False) gets the
    same structure, so the baseline stays equally built. The DVL's mount offset is straight below the
    centre of mass, so the yaw rate adds nothing to its reading (ω_z ẑ × r = 0)."""

    def turned_chunk(self, s: torch.Tensor, chunk: torch.Tensor) -> torch.Tensor:
        """A call's predicted states [B, K, S] with the horizontal velocity turned by the predicted yaw."""
        rate = torch.cat([s[:, None, _YAW_RATE], chunk[..., _YAW_RATE]], dim=1)  # [B, K+1]
        psi = torch.cumsum(0.5 * (rate[:, 1:] + rate[:, :-1]), dim=1) * L.DT_S  # [B, K]
        c, sn = torch.cos(psi), torch.sin(psi)
        vx, vy = chunk[..., _VEL.start], chunk[..., _VEL.start + 1]
        turned = torch.stack([c * vx + sn * vy, -sn * vx + c * vy], dim=-1)
        return torch.cat([chunk[..., : _VEL.start], turned, chunk[..., _VEL.start + 2 :]], dim=-1)

    def step(self, s, a, d, residual: bool = True):
        """Predictor.step's call, turned (Predictor.imagine chains it)."""
        return self.turned_chunk(s, super().step(s, a, d, residual))


class BodyKinematics(_TurnedVelocity, Predictor):
    """E27: the shipped network (untaught) on the turned-velocity call."""


class BodyKinematicsAux(_TurnedVelocity, AuxToken):
    """E26: the taught token of E13 (AuxToken at weight 1) on the turned-velocity call."""


def per_window(w: Windows, fn, chunk: int = 2048) -> np.ndarray:
    """fn(history batch) → [b, …] over every window of ``w``, in chunks, without grad and without
    building the whole [N, history, columns] array at once."""
    with torch.no_grad():
        return np.concatenate([fn(torch.as_tensor(w.take(slice(i, i + chunk)).history)).numpy()
                               for i in range(0, len(w), chunk)])


def taught_truth_scores(model: AuxToken, w: OracleWindows, strong_m_s: float = 0.05) -> dict:
    """How exactly a taught token (E13/E14) knows each part of the disturbance, on windows that carry
    the truth (OracleWindows): the horizontal body-frame current as a vector (RMSE against the RMS of
    the current itself, i.e. against a head that says "no current"), its direction where the current
    is at least ``strong_m_s`` (median angle), and each thruster's efficiency (R² against the mean
    efficiency, the head that knows nothing)."""
    zz = per_window(w, lambda h: torch.cat([model.aux_head(model.encode(h)), h[:, -1, -ORACLE_DIM:]], dim=1))
    z_hat, z = zz[:, :ORACLE_DIM], zz[:, ORACLE_DIM:]
    c_hat, c = z_hat[:, :2] * _CURRENT_SCALE, z[:, :2] * _CURRENT_SCALE
    strong = np.linalg.norm(c, axis=1) >= strong_m_s
    cos = (c_hat * c).sum(1) / np.maximum(np.linalg.norm(c_hat, axis=1) * np.linalg.norm(c, axis=1), 1e-12)
    angle_deg = np.degrees(np.arccos(np.clip(cos[strong], -1, 1)))
    eff_hat, eff = z_hat[:, 3:], z[:, 3:]  # efficiency − 1, per thruster
    r2 = 1.0 - ((eff_hat - eff) ** 2).mean(0) / np.maximum(eff.var(0), 1e-12)
    return {"current_rmse_m_s": float(np.sqrt(((c_hat - c) ** 2).sum(1).mean())),
            "current_rms_m_s": float(np.sqrt((c ** 2).sum(1).mean())),
            "strong_windows": int(strong.sum()),
            "direction_error_median_deg": float(np.median(angle_deg)),
            "direction_error_p90_deg": float(np.quantile(angle_deg, 0.9)),
            "efficiency_rmse": [float(x) for x in np.sqrt(((eff_hat - eff) ** 2).mean(0))],
            "efficiency_std": [float(x) for x in eff.std(0)],
            "efficiency_r2": [float(x) for x in r2]}


def end_position_scale(w: Windows) -> np.ndarray:
    """Per-axis std over the windows of Σ_k dt (v_{t+k} − v_t): the end-position error of the
    constant-velocity guess, so the term is in the same 'spread' units as the offset loss [3]."""
    vel = w._s[:, _VEL]
    disp = L.DT_S * (vel[w._span(1, w.horizon + 1)] - vel[w.rows][:, None]).sum(axis=1)
    return np.maximum(disp.std(axis=0), 1e-4).astype(np.float32)


def make_loss(vel_weight: float, epos_weight: float, epos_scale: np.ndarray | None):
    """multistep_loss with the velocity channels weighted ×vel_weight, plus epos_weight × the mean
    squared integrated velocity error over the horizon, in units of epos_scale."""
    keep = _learned_channels(S)
    ch_w = torch.ones(S)
    ch_w[_VEL] = vel_weight
    ch_w = ch_w[keep]
    scale = None if epos_scale is None else _t(epos_scale)

    def loss(model: Predictor, w: Windows, residual: bool = True) -> torch.Tensor:
        pred = model.imagine(_t(w.state), _t(w.history), _t(w.actions), residual=residual)
        fut = _t(w.future)
        err = (pred - fut) / model.delta_std
        out = ((err[..., keep] ** 2) * ch_w).mean()
        if epos_weight:
            epos = L.DT_S * (pred[..., _VEL] - fut[..., _VEL]).sum(dim=1) / scale  # [B, 3]
            out = out + epos_weight * (epos ** 2).mean()
        return out

    return loss


def windows(name: str, es: EpisodeSet, history: int = L.HISTORY) -> Windows:
    """The variant's windows of ``es`` (19 dims): with the truth columns for an oracle variant."""
    es = es.at_scale(S)
    return oracle_windows(es, history) if name in TRUTH_WINDOWS else make_windows(es, history=history)


def variant_model(name: str, config: PredictorConfig) -> Predictor:
    if name in BODY_KINEMATICS:
        return BodyKinematicsAux(config) if name in AUX else BodyKinematics(config)
    if name in ANCHORED:
        return AnchoredAux(config)
    if name in PAST_COMMANDS:
        return PastCommands(config, PAST_COMMANDS[name])
    if name in AUX:
        return AuxToken(config, AUX[name])
    if name in ORACLE:
        return OracleKinematics(config, ORACLE[name])
    return (CurrentKinematics if name in KINEMATIC_CURRENT else Predictor)(config)


def train_variant(train_es: EpisodeSet, cfg: TrainConfig, vel_weight: float, epos_weight: float, dropout: float,
                  check=None, encoder_dropout: float = 0.1, history: int = L.HISTORY, name: str = ""):
    """train_predictor with the variant's loss, dropout and history length (same seeds, warm-up and
    nominal weight); ``name``: the variant's network and windows (variant_model, windows)."""
    torch.manual_seed(cfg.seed)
    es = train_es.at_scale(S)
    w = windows(name, es, history)
    config = PredictorConfig(state_dim=S, width=cfg.width, token_dim=cfg.token_dim, dropout=dropout,
                             encoder_dropout=encoder_dropout)
    model = variant_model(name, config)
    model.set_normalization(NormStats.from_episodes(es))
    if isinstance(model, AnchoredAux):  # its filter is taught by least squares against the truth, then fixed
        model.set_filter(fit_start_noise_filter(w, _truth_velocity(es)))
    scale = end_position_scale(w) if epos_weight else None
    ms = make_loss(vel_weight, epos_weight, scale)
    warm = int(cfg.nominal_warmup * cfg.steps)
    pool = grasp_pool(w, GRASP_SHARE[name]) if name in GRASP_SHARE else None

    def loss(idx, step):
        b = w.take(pooled(idx, pool, len(w)))
        aux = AUX_WEIGHT.get(name, 1.0) * model.aux_loss(_t(b.history)) if name in AUX else 0.0
        if step < warm:
            return ms(model, b, residual=False) + aux
        return ms(model, b) + cfg.nominal_weight * ms(model, b, residual=False) + aux

    losses = _fit(model, len(w), loss, cfg, cfg.steps, f"predictor {S}", check)
    return model, losses, scale


def load_split(cfg: TrainConfig | dict):
    """(all, train, held-out) of DATA as training splits it (cfg: a TrainConfig or a checkpoint's
    recorded config); the held-out part without blind flights, as the training report has it."""
    es = EpisodeSet.load(DATA)
    c = vars(cfg) if isinstance(cfg, TrainConfig) else {**vars(TrainConfig()), **cfg}
    train, held = es.split(c["held_out_fraction"], c["seed"])
    return es, train, held.select(lambda e: e.kind != BLIND_KIND)


def same_rows(w: Windows, history: int) -> Windows:
    """The windows at the same rows t with a different history length (≤ the one they were made with)."""
    if history > w.n_history:
        raise ValueError(f"same_rows: {history} history steps from windows made with {w.n_history}")
    out = w.take(slice(None))  # a fresh window set of w's own kind: OracleWindows keep the truth columns
    out.n_history = history
    return out


def _reference_report(path: Path, held_w: Windows, tr_w: Windows, variant: str = "E0") -> dict:
    """A 16-step predictor of ``variant``'s network saved at ``path``, on the rows of held_w with its
    own 16-step history (a taught or told variant's windows carry the truth columns it reads)."""
    if variant in HISTORY_STEPS:
        raise ValueError(f"reference variant {variant}: its history is {HISTORY_STEPS[variant]} steps, not 16")
    if (variant in TRUTH_WINDOWS) != isinstance(held_w, OracleWindows):
        raise ValueError(f"reference variant {variant} and these windows differ in the truth columns")
    ref = _build(variant)
    ref.load_state_dict(torch.load(path))
    r = predictor_report(ref.eval(), same_rows(held_w, L.HISTORY), tr_w)
    return {"path": str(path), "variant": variant, "rmse_predictor": r["all"]["predictor"]["velocity_rmse_2s_m_s"],
            "rmse_nominal_only": r["all"]["nominal_only"]["velocity_rmse_2s_m_s"],
            "ratio": r["ratio_to_best_baseline"], "pulse_median_m": r["pulse_end_position_error_m"]["median"]}


def cmd_train(name: str, steps: int, reference: Path | None = None, reference_variant: str = "E0",
              batch_size: int | None = None, lr: float | None = None) -> None:
    """reference: a 16-step predictor (the .pt of ``reference_variant``, E0 unless named) to score on
    the same held-out rows, for a variant with a longer history (whose windows start later in each
    episode). batch_size, lr: instead of the shipped recipe's (and of the variant's own lr)."""
    vw, ew, dr = VARIANTS[name]
    hist = HISTORY_STEPS.get(name, L.HISTORY)
    cfg = TrainConfig(steps=steps, progress=False)
    if batch_size is not None:
        cfg = dataclasses.replace(cfg, batch_size=batch_size)
    es, train, held = load_split(cfg)
    tcfg = dataclasses.replace(cfg, seed=TRAIN_SEED.get(name, cfg.seed), lr=lr if lr is not None else LR.get(name, cfg.lr))
    t0 = time.time()
    model, losses, scale = train_variant(train, tcfg, vw, ew, dr, es.verify, ENC_DROPOUT.get(name, 0.1), hist, name)
    secs = time.time() - t0
    torch.save(model.state_dict(), OUT / f"{name}.pt")
    tr_w, held_w = windows(name, train, hist), windows(name, held, hist)
    r = predictor_report(model, held_w, tr_w)
    a = r["all"]
    res = {"name": name, "steps": steps, "history_steps": hist, "train_windows": len(tr_w),
           "held_windows": len(held_w), "train_seed": tcfg.seed, "lr": tcfg.lr, "batch_size": tcfg.batch_size,
           "encoder_dropout": ENC_DROPOUT.get(name, 0.1), "vel_weight": vw, "epos_weight": ew, "dropout": dr,
           "epos_scale_m": None if scale is None else scale.tolist(), "train_seconds": secs,
           "loss_first": losses[0], "loss_last": float(np.mean(losses[-50:])),
           **{f"rmse_{k}": a[k]["velocity_rmse_2s_m_s"] for k in ("predictor", "nominal_only", "fossen_linear",
                                                                     "constant_velocity")},
           "ratio": r["ratio_to_best_baseline"], "pulse_median_m": r["pulse_end_position_error_m"]["median"],
           "small_rmse_predictor": r["small_commands"]["predictor"]["velocity_rmse_2s_m_s"],
           "small_rmse_nominal": r["small_commands"]["nominal_only"]["velocity_rmse_2s_m_s"],
           "report": r}
    if reference is not None:
        res["reference_same_rows"] = _reference_report(reference, held_w, tr_w, reference_variant)
    (OUT / f"{name}.json").write_text(json.dumps(json_finite(res), indent=1))
    print(json.dumps({k: v for k, v in json_finite(res).items() if k != "report"}, indent=1))


def _build(name: str) -> Predictor:
    """The variant's network, untrained, as train_variant builds it (the shipped widths)."""
    _, _, dr = VARIANTS[name]
    cfg = TrainConfig(progress=False)
    return variant_model(name, PredictorConfig(state_dim=S, width=cfg.width, token_dim=cfg.token_dim, dropout=dr,
                                               encoder_dropout=ENC_DROPOUT.get(name, 0.1)))


def _load(name: str) -> Predictor:
    model = _build(name)
    model.load_state_dict(torch.load(OUT / f"{name}.pt"))
    return model.eval()


def _stats(mask, pv, nv, fv, cv, true, grasp):
    if not mask.any():
        return {"n": 0}
    g = mask & grasp
    se = ((pv[mask] - true[mask]) ** 2).sum()
    out = {"n": int(mask.sum()), "pred": rmse(pv[mask], true[mask]), "nom": rmse(nv[mask], true[mask]),
           "fossen": rmse(fv[mask], true[mask]), "cv": rmse(cv[mask], true[mask]), "sq_err_sum": float(se),
           "n_grasp": int(g.sum())}
    out["pred/nom"] = out["pred"] / out["nom"]
    if g.any():
        out["epe_med_pred"] = float(np.median(end_position_error(pv[g], true[g])))
        out["epe_med_nom"] = float(np.median(end_position_error(nv[g], true[g])))
    return out


def dvl_offset() -> np.ndarray:
    """The DVL's mount point in the hull frame, m (sim.model.dvl_offset_m: 12.5 cm under the centre of mass)."""
    from sim.model import dvl_offset_m
    from sim.params import VehicleParams

    return dvl_offset_m(VehicleParams())


def glide_time_constants() -> np.ndarray:
    """The hull's linear-damping time constants in surge, sway and heave, s: (dry mass + that axis's
    added mass) / its linear damping (sim.params HullParams; about 1.9, 2.7 and 2.2 s). A velocity
    perturbation of a slow hull decays so; the quadratic damping, small at grasp speeds, is left out."""
    from sim.params import VehicleParams

    p = VehicleParams()
    mass = p.dry_mass_kg + np.asarray(p.hull.added_mass_kg, float)
    return mass / np.asarray(p.hull.linear_damping[:3], float)


def dvl_expected_reading(v_true: np.ndarray, angular_rate: np.ndarray, offset_m: np.ndarray) -> np.ndarray:
    """What a noise-free DVL reads, [..., 3]: the velocity of its mount point, v + ω × r. The
    episodes store the centre of mass's v; ω here is the measured rate (its noise, 2 mrad/s, moves
    the reading by 0.25 mm/s)."""
    return v_true + np.cross(angular_rate, np.broadcast_to(offset_m, angular_rate.shape))


def dvl_floors(hw: Windows, truth_v: np.ndarray, pv: np.ndarray, nv: np.ndarray, grasp: np.ndarray,
               offset_m: np.ndarray | None = None) -> dict:
    """The errors that the DVL's own noise leaves a perfect predictor, on the windows ``hw``.

    truth_v: the episodes' true (centre-of-mass) body velocity, concatenated as ``hw``'s rows index
    them. The reference is the DVL's noise-free reading (dvl_expected_reading), not the centre of
    mass's v: the two differ by ω × r, which the state's own ω predicts, so it is no noise."""
    offset_m = dvl_offset() if offset_m is None else np.asarray(offset_m, float)
    clean = dvl_expected_reading(truth_v, hw._s[:, L.StateLayout.angular_rate], offset_m)
    meas_fut = hw.future[:, :, _VEL]
    fut_c, fut_t = clean[hw._span(1, hw.horizon + 1)], truth_v[hw._span(1, hw.horizon + 1)]
    oracle = hw.state[:, None, _VEL] + (fut_c - clean[hw.rows][:, None])  # perfect dynamics from the measured v_t

    def scored(pred: np.ndarray, ref: np.ndarray) -> dict:
        return {"rmse": rmse(pred, ref), "epe_med_grasp": median_end_position_error(pred, ref, grasp)}

    n_t = hw.state[:, _VEL] - clean[hw.rows]  # the DVL's noise in the present reading v_t [N, 3]
    # The hull's own dynamics started from the measured v_t: the noise in it is a velocity
    # perturbation that the water's damping takes out as the hull glides (``oracle`` above carries it
    # whole to the horizon's end, which no hull does).
    steps, tau = np.arange(1, hw.horizon + 1)[:, None] * L.DT_S, glide_time_constants()
    damped = fut_c + n_t[:, None] * np.exp(-steps / tau)[None]

    def slopes(pred: np.ndarray) -> list[float]:  # how much of n_t each step's error carries (1: all of it)
        e = pred - fut_c
        return [float((e[:, k] * n_t).sum() / max(float((n_t ** 2).sum()), 1e-30)) for k in (0, 4, 9, hw.horizon - 1)]

    return {"dvl_offset_m": offset_m.tolist(),
            "start_noise": {"rms_m_s": rmse(n_t, np.zeros_like(n_t)), "at_steps": [1, 5, 10, hw.horizon],
                            "slope_predictor": slopes(pv), "slope_nominal": slopes(nv),
                            # the predictor with v_t's noise taken off every step: what knowing v_t exactly gives at most
                            "predictor_noise_removed": scored(pv - n_t[:, None], meas_fut)},
            "dvl_noise_rms_m_s": rmse(meas_fut, fut_c),
            "dvl_minus_com_velocity_rms_m_s": rmse(meas_fut, fut_t),
            "oracle_from_measured_vt": scored(oracle, meas_fut),
            "damped_from_measured_vt": scored(damped, meas_fut),
            "glide_time_constants_s": tau.tolist(),
            "clean_future_vs_measured": scored(fut_c, meas_fut),
            "predictor_vs_clean": scored(pv, fut_c),
            "nominal_vs_clean": scored(nv, fut_c),
            "predictor_vs_com_truth": scored(pv, fut_t)}


def _filter_rows(w: Windows) -> np.ndarray:
    """What AnchoredAux's filter reads, and a constant [N, (history + 1)·9 + 1]: the velocity,
    angular rate and acceleration of the history rows and of s_t."""
    rows = w._s[w._span(-w.n_history, 1)][..., _ANCHOR_IN].reshape(len(w), -1)
    return np.concatenate([rows, np.ones((len(w), 1))], axis=1).astype(np.float64)


def _noise_rows(w: Windows, truth_v: np.ndarray, offset_m: np.ndarray | None = None):
    """(_filter_rows, v_t's noise [N, 3]: the reading minus its noise-free value, dvl_expected_reading)."""
    offset_m = dvl_offset() if offset_m is None else np.asarray(offset_m, float)
    clean = dvl_expected_reading(truth_v, w._s[:, L.StateLayout.angular_rate], offset_m)
    return _filter_rows(w), (w.state[:, _VEL] - clean[w.rows]).astype(np.float64)


def fit_start_noise_filter(w: Windows, truth_v: np.ndarray, ridge: float = 1e-8,
                           offset_m: np.ndarray | None = None) -> np.ndarray:
    """theta [(history + 1)·9 + 1, 3]: the ridge least-squares map from _noise_rows' rows to v_t's noise, on ``w``."""
    x, y = _noise_rows(w, truth_v, offset_m)
    return np.linalg.solve(x.T @ x + ridge * len(x) * np.eye(x.shape[1]), x.T @ y)


def with_filtered_velocity(w: Windows, theta: np.ndarray) -> Windows:
    """A copy of ``w`` whose recorded velocity at every window row t is the filtered one, v_t − rows·theta
    (fit_start_noise_filter's map), in the state and in every later window's history: what a runtime
    that filtered the DVL before the network would feed it. Its futures read the filtered rows too:
    score a prediction against ``w``'s own futures, the measured ones."""
    out = w.take(slice(None))
    out._s = w._s.copy()
    out._s[w.rows, _VEL] -= (_filter_rows(w) @ theta).astype(out._s.dtype)  # every row from the raw readings
    return out


def start_noise_filter(train_w: Windows, train_truth_v: np.ndarray, held_w: Windows, held_truth_v: np.ndarray,
                       ridge: float = 1e-8, offset_m: np.ndarray | None = None) -> dict:
    """How far a linear filter can take the DVL's noise out of v_t: fit_start_noise_filter on
    ``train_w`` (with the truth), scored on ``held_w``. (Scores: the noise's RMS before and after,
    m/s; the map theta.)"""
    theta = fit_start_noise_filter(train_w, train_truth_v, ridge, offset_m)
    xh, yh = _noise_rows(held_w, held_truth_v, offset_m)
    return ({"rms_m_s": rmse(yh, np.zeros_like(yh)), "after_linear_filter_rms_m_s": rmse(yh - xh @ theta, np.zeros_like(yh)),
             "train_windows": len(train_w), "held_windows": len(held_w)}, theta)


def _truth_of(z) -> np.ndarray:
    """An episode's true body velocity [T, 3] from its open .npz."""
    return z["truth_velocity_body_m_s"].astype(np.float32)


def _truth_velocity(es: EpisodeSet) -> np.ndarray:
    """The episodes' true body velocity (their .npz's truth_velocity_body_m_s), concatenated as windows index rows."""
    out = []
    for e in es.episodes:
        with np.load(DATA / f"{e.name}.npz") as z:
            out.append(_truth_of(z))
    return np.concatenate(out)


def cmd_breakdown(name: str, checkpoint: Path | None = None) -> None:
    """checkpoint: break down that training checkpoint's 19-dim predictor (`aquawam train`'s, on the
    split its config recorded) instead of the variant's .pt; ``name`` then names the output only."""
    if checkpoint is None:
        es, train, held = load_split(TrainConfig(progress=False))
        model, source = _load(name), {"variant": name}
    else:
        models, fingerprint, extra = load_checkpoint(checkpoint)
        es, train, held = load_split(extra.get("report", {}).get("config") or {})
        model = models[f"predictor_{S}"].eval()
        source = {"checkpoint": str(checkpoint), "checkpoint_dataset_fingerprint": fingerprint}
    source.update(data=str(DATA), dataset_fingerprint=es.fingerprint)
    h19 = held.at_scale(S)
    hist = HISTORY_STEPS.get(name, L.HISTORY)
    oracle = name in TRUTH_WINDOWS and checkpoint is None
    tr_w, hw = windows(name if oracle else "", train, hist), windows(name if oracle else "", h19, hist)
    true = hw.future[:, :, _VEL]
    pv, nv = predicted_velocity(model, hw), predicted_velocity(model, hw, residual=False)
    fv, cv = FossenLinear().fit(tr_w).velocity(hw), constant_velocity(hw)
    peak = np.abs(hw.actions[:, :, L.THRUSTERS]).max(axis=(1, 2))
    grasp = peak <= 0.40

    # per-window episode metadata
    lens = np.array([len(e.states) for e in h19.episodes])
    starts = np.concatenate([[0], np.cumsum(lens)[:-1]])
    ep = np.searchsorted(starts, hw.rows, side="right") - 1
    meta, truth = [], []
    for e in h19.episodes:
        with np.load(DATA / f"{e.name}.npz") as z:
            meta.append((e.name.rsplit("_", 1)[0], float(np.linalg.norm(z["current_ned_m_s"])),
                         bool(np.all(z["thruster_efficiency"] == 1.0)), float(z["thruster_efficiency"].min())))
            truth.append(_truth_of(z))
    fam = np.array([m[0] for m in meta])[ep]
    cur = np.array([m[1] for m in meta])[ep]
    nomeff = np.array([m[2] for m in meta])[ep]
    mineff = np.array([m[3] for m in meta])[ep]
    st = (pv, nv, fv, cv, true, grasp)
    tot = ((pv - true) ** 2).sum()
    out = {"all": _stats(np.ones(len(hw), bool), *st)}
    for f in sorted(set(fam)):
        out[f"file:{f}"] = _stats(fam == f, *st)
    for lo, hi in ((0, 0.05), (0.05, 0.10), (0.10, 1.0)):
        out[f"|current| {lo:.2f}-{hi:.2f}"] = _stats((cur >= lo) & (cur < hi), *st)
    out["eff nominal"] = _stats(nomeff, *st)
    out["eff off"] = _stats(~nomeff, *st)
    out["eff off, min<0.6"] = _stats(~nomeff & (mineff < 0.6), *st)
    out["peak|a|<=0.12"] = _stats(peak <= 0.12, *st)
    out["peak|a| 0.12-0.4"] = _stats((peak > 0.12) & (peak <= 0.4), *st)
    out["peak|a|>0.4"] = _stats(peak > 0.4, *st)
    # a pulse of Eq. 4, then a coast; its end-position error on every such window, as the report has it
    out["eq4 pulses"] = _stats(eq4_pulses(hw), *st[:-1], np.ones(len(hw), bool))
    # turning in a current: the yaw over the horizon (integrated from the measured rates) by current
    dpsi = np.abs(hw.future[:, :, _YAW_RATE].sum(axis=1) * L.DT_S)
    for tlo, thi in ((0, 0.02), (0.02, 0.1), (0.1, 0.3), (0.3, 99)):
        for lo, hi in ((0, 0.05), (0.05, 0.10), (0.10, 1.0)):
            out[f"|dpsi| {tlo}-{thi}, |current| {lo:.2f}-{hi:.2f}"] = _stats(
                (dpsi >= tlo) & (dpsi < thi) & (cur >= lo) & (cur < hi), *st)
    for v in out.values():
        if "sq_err_sum" in v:
            v["share_of_pred_sq_err"] = v.pop("sq_err_sum") / float(tot)

    # the floors the DVL's noise sets, from the true velocity the episodes store (dvl_floors)
    tv = np.concatenate(truth)
    floors = dvl_floors(hw, tv, pv, nv, grasp)
    # how much of v_t's noise a linear filter of the history can take out (bounds E23's)
    lf, theta = start_noise_filter(tr_w, _truth_velocity(train.at_scale(S)), hw, tv)
    # the same network fed the filtered velocity (state and history), as a runtime could filter the DVL
    fw = with_filtered_velocity(hw, theta)
    ff = predicted_velocity(model, fw)
    lf["network_fed_filtered_v"] = {"rmse": rmse(ff, true), "epe_med_grasp": median_end_position_error(ff, true, grasp)}
    floors["start_noise"]["linear_filter"] = lf
    # the same floors' end-position medians on Eq. 4's pulse windows alone
    floors["eq4_pulses"] = {k: v["epe_med_grasp"] for k, v in dvl_floors(hw, tv, pv, nv, eq4_pulses(hw)).items()
                            if isinstance(v, dict) and "epe_med_grasp" in v}
    # error growth over the horizon
    horizon = {"rmse_at_k_pred": [rmse(pv[:, k], true[:, k]) for k in (0, 4, 9, 14, 19)],
               "rmse_at_k_nom": [rmse(nv[:, k], true[:, k]) for k in (0, 4, 9, 14, 19)]}
    res = {"name": name, **source, "breakdown": out, "floors": floors, "horizon": horizon}
    if isinstance(model, CurrentKinematics) and not isinstance(model, OracleKinematics):  # how well d_t knows the current: |ĉ_b| against |c|
        c_hat = np.linalg.norm(per_window(hw, model.current_estimate), axis=1)
        res["current_estimate"] = {"corr_abs": float(np.corrcoef(c_hat, cur)[0, 1]),
                                   "mean_abs_hat_m_s": float(c_hat.mean()), "mean_abs_true_m_s": float(cur.mean()),
                                   **{f"{what} |current| {lo:.2f}-{hi:.2f}": float(f(x[(cur >= lo) & (cur < hi)]))
                                      for lo, hi in ((0, 0.05), (0.05, 0.10), (0.10, 1.0))
                                      for what, f, x in (("median_abs_hat", np.median, c_hat),
                                                         ("mean_abs_true", np.mean, cur))}}
        print(json.dumps(res["current_estimate"], indent=1))
    if isinstance(model, AuxToken):  # what the taught head reads from d_t, against the truth it was taught
        res["taught_truth"] = taught_truth_scores(model, hw)
        print(json.dumps(res["taught_truth"], indent=1))
    (OUT / f"{name}_breakdown.json").write_text(json.dumps(json_finite(res), indent=1))
    for k, v in out.items():
        print(f"{k:22s} " + " ".join(f"{kk}={vv:.4g}" if isinstance(vv, float) else f"{kk}={vv}"
                                     for kk, vv in v.items()))
    print(json.dumps(json_finite({"floors": floors, "horizon": horizon}), indent=1))


def cmd_fit(name: str, n: int = 20000) -> None:
    """The variant on n of its own training windows and n held-out ones: under- or overfit?"""
    model = _load(name)
    _, train, held = load_split(TrainConfig(progress=False))
    res = {}
    for tag, es in (("train", train), ("held", held)):
        w = make_windows(es.at_scale(S))
        w = w.take(np.sort(np.random.default_rng(0).choice(len(w), min(n, len(w)), replace=False)))
        true = w.future[:, :, _VEL]
        pv, nv = predicted_velocity(model, w), predicted_velocity(model, w, residual=False)
        g = np.abs(w.actions[:, :, L.THRUSTERS]).max(axis=(1, 2)) <= 0.4
        res[tag] = {"pred": rmse(pv, true), "nom": rmse(nv, true), "ratio": rmse(pv, true) / rmse(nv, true),
                    "epe_med_pred": float(np.median(end_position_error(pv[g], true[g]))),
                    "epe_med_nom": float(np.median(end_position_error(nv[g], true[g])))}
    (OUT / f"{name}_fit.json").write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))


def main() -> None:
    global OUT, DATA
    torch.set_num_threads(1)
    p = argparse.ArgumentParser(prog="python -m export.loss_study", description=__doc__.splitlines()[0])
    p.add_argument("cmd", choices=("train", "breakdown", "fit"))
    p.add_argument("name", help=f"a variant ({', '.join(sorted(VARIANTS))}); with --checkpoint, any name")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--batch-size", type=positive_int, default=None, help="train: instead of the shipped recipe's 64")
    p.add_argument("--lr", type=positive_float, default=None, help="train: instead of the recipe's (or the variant's) learning rate")
    p.add_argument("--data", type=Path, default=DATA, help="episodes (default data/aquawam-v1b)")
    p.add_argument("--out", type=Path, default=OUT, help="results folder (default runs/loss_study)")
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="breakdown: a training checkpoint's 19-dim predictor instead of the variant's .pt")
    p.add_argument("--reference", type=Path, default=None,
                   help="train: a 16-step variant's .pt to score on the same held-out rows (for E10, E11, "
                        "E21, E22's longer history)")
    p.add_argument("--reference-variant", default="E0", choices=sorted(VARIANTS), metavar="VARIANT",
                   help="the variant whose network --reference holds (default E0; E19 for E21 and E22)")
    a = p.parse_args()
    if a.name not in VARIANTS and not (a.cmd == "breakdown" and a.checkpoint is not None):
        p.error(f"argument name: invalid choice: {a.name!r} (choose from {', '.join(sorted(VARIANTS))})")
    OUT, DATA = a.out, a.data
    OUT.mkdir(parents=True, exist_ok=True)
    {"train": lambda: cmd_train(a.name, a.steps, a.reference, a.reference_variant, a.batch_size, a.lr), "breakdown": lambda: cmd_breakdown(a.name, a.checkpoint),
     "fit": lambda: cmd_fit(a.name)}[a.cmd]()


if __name__ == "__main__":
    main()
