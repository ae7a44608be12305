"""The learned networks of paper §3.1, §3.5 and Appendix A, in torch, taking SI units.

Every network carries its per-channel normalisation as buffers, so an exported graph is fed
the runtime's SI readings directly (DESIGN.md §8). Conventions shared with the dataset:

- ``history`` rows are (s_τ, a_τ) for τ = t-16 … t-1: the commands already issued;
  the present state s_t is a separate input and a_t is what the planner chooses.
- ``actions[:, j]`` is a_{t+j}, applied during [t+j, t+j+1); ``states[:, j]`` is ŝ_{t+j+1}.
- The last-thruster-command channels of the state (``layout.thrusters``) are not learned: the
  command applied just before step t+j+1 is known, so ŝ_{t+j+1}[thrusters] := a_{t+j}[:8],
  in every call of the chain. The next call therefore starts from a state whose last command
  is the candidate's own, exactly as the vehicle would report it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from aquawam_edge import layout as L
from aquawam_edge.bundle import VELOCITY_FRAMES

_THR = L.StateLayout.thrusters
_VEL = L.StateLayout.velocity


@dataclass(frozen=True)
class PredictorConfig:
    """The predictor ŝ_{t+1:t+K} = s_t + f_nom(s_t, a) + f_res(s_t, a, d_t) (Eq. 2).

    state_dim: S, 19 (vehicle) or 35 (full). width: hidden width of E_φ's GRU and of both MLPs
    (paper 384). token_dim: size of d_t (paper 96). dropout: MLP dropout (paper 0.1).
    encoder_dropout: dropout before E_φ's last linear. k: K steps per call; horizon: H, a
    multiple of K; history: steps in H_t. use_token: False is the "w/o disturbance token"
    ablation (f_res never sees d_t; the graph still takes ``history``).
    """

    state_dim: int = L.VEHICLE.dim
    width: int = 384
    token_dim: int = 96
    dropout: float = 0.1
    encoder_dropout: float = 0.1
    k: int = L.K
    horizon: int = L.H
    history: int = L.HISTORY
    use_token: bool = True

    def __post_init__(self) -> None:
        L.layout_for(self.state_dim)  # raises for a width that is neither scale
        if self.width < 1 or self.token_dim < 1:
            raise ValueError(f"width and token_dim must be positive, got {self.width}, {self.token_dim}")
        if not (0.0 <= self.dropout < 1.0 and 0.0 <= self.encoder_dropout < 1.0):
            raise ValueError(f"dropouts must be in [0, 1), got {self.dropout}, {self.encoder_dropout}")
        if self.k < 1 or self.horizon % self.k:
            raise ValueError(f"horizon H={self.horizon} must be a positive multiple of K={self.k}")

    @property
    def calls(self) -> int:
        """Chained calls per imagine(): H / K (4 in the paper)."""
        return self.horizon // self.k

    @property
    def history_width(self) -> int:
        return self.state_dim + L.COMMAND_DIM


def mlp(n_in: int, width: int, n_out: int, dropout: float) -> nn.Sequential:
    """Three linear layers, the hidden two followed by LayerNorm, GELU and dropout (App. A)."""
    return nn.Sequential(
        nn.Linear(n_in, width), nn.LayerNorm(width), nn.GELU(), nn.Dropout(dropout),
        nn.Linear(width, width), nn.LayerNorm(width), nn.GELU(), nn.Dropout(dropout),
        nn.Linear(width, n_out),
    )


def _buffer(module: nn.Module, name: str, n: int, fill: float) -> None:
    module.register_buffer(name, torch.full((n,), fill, dtype=torch.float32))


def _assign(buf: torch.Tensor, value, name: str) -> None:
    v = torch.as_tensor(np.asarray(value, np.float32))
    if v.shape != buf.shape:
        raise ValueError(f"normalisation {name}: expected shape {tuple(buf.shape)}, got {tuple(v.shape)}")
    if name.endswith("std") and not bool(torch.all(v > 0)):
        raise ValueError(f"normalisation {name} must be positive everywhere")
    buf.copy_(v)


class HistoryEncoder(nn.Module):
    """E_φ: normalised history [B, 16, S+13] → disturbance token d_t [B, token_dim] (App. A)."""

    def __init__(self, n_in: int, width: int, token_dim: int, dropout: float) -> None:
        super().__init__()
        self.embed = nn.Sequential(nn.Linear(n_in, width), nn.GELU())
        self.gru = nn.GRU(width, width, num_layers=1, batch_first=True)
        self.head = nn.Sequential(nn.LayerNorm(width), nn.Dropout(dropout), nn.Linear(width, token_dim))

    def forward(self, history_norm: torch.Tensor) -> torch.Tensor:
        _, h_last = self.gru(self.embed(history_norm))
        return self.head(h_last[-1])


class Normalised(nn.Module):
    """Per-channel statistics of the state, the command and the K-step offset, as buffers."""

    def __init__(self, state_dim: int) -> None:
        super().__init__()
        _buffer(self, "state_mean", state_dim, 0.0)
        _buffer(self, "state_std", state_dim, 1.0)
        _buffer(self, "command_mean", L.COMMAND_DIM, 0.0)
        _buffer(self, "command_std", L.COMMAND_DIM, 1.0)
        _buffer(self, "delta_std", state_dim, 1.0)

    def set_normalization(self, stats) -> None:
        """Copy a dataset's statistics (``export.dataset.NormStats``, SI units) into the buffers."""
        with torch.no_grad():
            for name in ("state_mean", "state_std", "command_mean", "command_std", "delta_std"):
                _assign(getattr(self, name), getattr(stats, name), name)

    def norm_state(self, s: torch.Tensor) -> torch.Tensor:
        return (s - self.state_mean) / self.state_std

    def norm_command(self, a: torch.Tensor) -> torch.Tensor:
        return (a - self.command_mean) / self.command_std

    def norm_history(self, history: torch.Tensor) -> torch.Tensor:
        mean = torch.cat([self.state_mean, self.command_mean])
        std = torch.cat([self.state_std, self.command_std])
        return (history - mean) / std


class Predictor(Normalised):
    """imagine(s_t, H_t, a) ↦ ŝ_{t+1:t+H} (Eqs. 2 and 5), the same code at S = 19 and 35."""

    def __init__(self, config: PredictorConfig) -> None:
        super().__init__(config.state_dim)
        self.config = config
        c, S = config, config.state_dim
        n_in = S + c.k * L.COMMAND_DIM
        self.encoder = (
            HistoryEncoder(c.history_width, c.width, c.token_dim, c.encoder_dropout) if c.use_token else None
        )
        self.f_nom = mlp(n_in, c.width, c.k * S, c.dropout)
        self.f_res = mlp(n_in + (c.token_dim if c.use_token else 0), c.width, c.k * S, c.dropout)

    def encode(self, history: torch.Tensor) -> torch.Tensor:
        """d_t = E_φ(H_t). history [B, 16, S+13] SI → [B, token_dim]; [B, 0] without a token."""
        if self.encoder is None:  # a zero-width slice, so the exported graph keeps its history input
            return history[:, 0, :0]
        return self.encoder(self.norm_history(history))

    def step(self, s: torch.Tensor, a: torch.Tensor, d: torch.Tensor, residual: bool = True) -> torch.Tensor:
        """One call of Eq. 2. s [B, S] SI, a [B, K, 13] SI, d [B, token] → ŝ_{t+1:t+K} [B, K, S] SI.

        ``residual=False`` drops f_res: the "nominal network alone" baseline.
        """
        x = self.call_inputs(s, a)
        dtype = self.f_nom[0].weight.dtype  # float16 in the fp16 export variant, else a no-op
        offset = self.f_nom(x.to(dtype))
        if residual:
            offset = offset + self.f_res(torch.cat([x, d], dim=1).to(dtype))
        return self.from_offset(s, a, offset)

    def call_inputs(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """What both MLPs of a call read (f_res after it the token): [normalised s, normalised a flattened] [B, S + 13K]."""
        return torch.cat([self.norm_state(s), self.norm_command(a).reshape(a.shape[0], self.config.k * L.COMMAND_DIM)], dim=1)

    def from_offset(self, s: torch.Tensor, a: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
        """A call's predicted states [B, K, S] SI from its MLPs' summed output [B, K·S] (in delta_std units)."""
        B, S, k = a.shape[0], self.config.state_dim, self.config.k
        pred = s.unsqueeze(1) + offset.float().reshape(B, k, S) * self.delta_std
        # The last-command channels are the commands themselves (module docstring).
        return torch.cat([pred[..., : _THR.start], a[..., : L.N_THRUSTERS], pred[..., _THR.stop :]], dim=-1)

    def imagine(
        self, state: torch.Tensor, history: torch.Tensor, actions: torch.Tensor, residual: bool = True,
        token: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Eq. 2 chained H/K times. state [1|B, S], history [1|B, 16, S+13], actions [B, H, 13]
        (SI) → states [B, H, S] (SI). The token is computed once, from the history as given, unless
        the caller computed it already (``token`` = encode(history): training's teaching loss)."""
        B, k = actions.shape[0], self.config.k
        d = (self.encode(history) if token is None else token).expand(B, -1)
        s = state.expand(B, -1)
        out = []
        for i in range(self.config.calls):
            chunk = self.step(s, actions[:, i * k : (i + 1) * k], d, residual)
            out.append(chunk)
            s = chunk[:, -1]
        return torch.cat(out, dim=1)

    def forward(self, state: torch.Tensor, history: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.imagine(state, history, actions)


#: What a velocity estimator's heads may estimate (EstimatorConfig.target): the frames the runtime
#: knows, which the exported graph records (aquawam_edge.bundle.VELOCITY_FRAMES).
ESTIMATOR_TARGETS = VELOCITY_FRAMES


@dataclass(frozen=True)
class EstimatorConfig:
    """estimate(H^v_t) ↦ v̂_t, σ_t (Eq. 5, §3.5), on the 19-dim vehicle history.

    width/token_dim/dropout as in the predictor (so E_φ can be copied into it); n_heads: the
    velocity heads (paper 3); head_width: their hidden width; masked: the state channels of the
    history that are masked. The paper masks the velocity; the altitude is masked too, because it
    comes from the same DVL and is gone with it when bottom lock is lost.

    target: what the heads estimate. "over_ground" (the paper's, and every bundle before
    2026-12-24): the body velocity the DVL measures. "through_water": that velocity less the water's
    current (the recorded truth_current_body_m_s), the part the masked history can show. A steady
    current moves the water and the hull together, so no IMU reading or command reveals it; the
    runtime measures it while the DVL has bottom lock and carries it through the loss
    (aquawam_edge.planner, "the current carried"). The graph records it (``velocity_frame``).
    """

    width: int = 384
    token_dim: int = 96
    dropout: float = 0.1
    n_heads: int = 3
    head_width: int = 128
    masked: tuple[int, ...] = (*range(_VEL.start, _VEL.stop), L.StateLayout.altitude)
    target: str = "over_ground"

    def __post_init__(self) -> None:
        if self.target not in ESTIMATOR_TARGETS:
            raise ValueError(f"estimator target must be one of {ESTIMATOR_TARGETS}, got {self.target!r}")
        if self.n_heads < 2:
            raise ValueError(f"the spread σ_t needs at least 2 heads, got {self.n_heads}")
        if min(self.width, self.token_dim, self.head_width) < 1 or not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"bad sizes/dropout: {self}")
        if not self.masked or not all(0 <= i < L.VEHICLE.dim for i in self.masked):
            raise ValueError(f"masked channels must index the 19-dim state, got {self.masked}")


class VelocityEstimator(Normalised):
    """history [B, 16, 32] SI (masked DVL channels ignored, may be NaN) → velocity, σ [B, 3] m/s."""

    def __init__(self, config: EstimatorConfig) -> None:
        super().__init__(L.VEHICLE.dim)
        self.config = config
        n_in = L.VEHICLE.dim + L.COMMAND_DIM
        mask = torch.zeros(n_in, dtype=torch.bool)
        mask[list(config.masked)] = True
        self.register_buffer("mask", mask)
        self.encoder = HistoryEncoder(n_in, config.width, config.token_dim, config.dropout)
        self.heads = nn.ModuleList(
            mlp(config.token_dim + n_in, config.head_width, 3, config.dropout) for _ in range(config.n_heads)
        )

    def load_encoder_from(self, predictor: Predictor) -> None:
        """Start from the 19-dim predictor's E_φ ("two readings of the same network", §3.5)."""
        if predictor.encoder is None or predictor.config.state_dim != L.VEHICLE.dim:
            raise ValueError("needs a 19-dim predictor that has a history encoder")
        self.encoder.load_state_dict(predictor.encoder.state_dict())

    def masked_history(self, history: torch.Tensor) -> torch.Tensor:
        """H^v_t, normalised: masked channels set to 0 by selection, so NaN there never leaks."""
        return torch.where(self.mask, torch.zeros_like(history), self.norm_history(history))

    def heads_out(self, history: torch.Tensor) -> torch.Tensor:
        """Every head's estimate [n_heads, B, 3], normalised velocity units."""
        h = self.masked_history(history)
        x = torch.cat([self.encoder(h), h[:, -1]], dim=1)
        return torch.stack([head(x) for head in self.heads])

    def forward(self, history: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        v = self.heads_out(history) * self.state_std[_VEL] + self.state_mean[_VEL]
        return v.mean(dim=0), v.std(dim=0, unbiased=False)


@dataclass(frozen=True)
class OutcomeConfig:
    """p(firm hold | ŝ at closure), on the 35-dim state (§3.3); the runtime closes at p ≥ 0.7."""

    width: int = 128
    dropout: float = 0.1

    def __post_init__(self) -> None:
        if self.width < 1 or not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"bad width/dropout: {self}")


class OutcomeHead(Normalised):
    """state [B, 35] SI → p_hold [B]."""

    def __init__(self, config: OutcomeConfig) -> None:
        super().__init__(L.FULL.dim)
        self.config = config
        self.net = mlp(L.FULL.dim, config.width, 1, config.dropout)

    def logits(self, state: torch.Tensor) -> torch.Tensor:
        return self.net(self.norm_state(state)).squeeze(-1)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(state))


@dataclass(frozen=True)
class AmortizedConfig:
    """The "w/o imagination" ablation: one forward pass (s_t, H_t, g) → a_{t:t+K}.

    goal_dim: the goal g, by default the body-frame goal velocity v_g (m/s, 3).
    """

    state_dim: int = L.VEHICLE.dim
    width: int = 384
    token_dim: int = 96
    dropout: float = 0.1
    k: int = L.K
    goal_dim: int = 3

    def __post_init__(self) -> None:
        L.layout_for(self.state_dim)
        if min(self.width, self.token_dim, self.k, self.goal_dim) < 1 or not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"bad sizes/dropout: {self}")


class AmortizedPolicy(Normalised):
    """state [B, S], history [B, 16, S+13], goal [B, 3] (SI) → commands [B, K, 13] within bounds."""

    def __init__(self, config: AmortizedConfig) -> None:
        super().__init__(config.state_dim)
        self.config = config
        n_hist = config.state_dim + L.COMMAND_DIM
        self.encoder = HistoryEncoder(n_hist, config.width, config.token_dim, config.dropout)
        n_in = config.state_dim + config.token_dim + 2 * config.goal_dim
        self.net = mlp(n_in, config.width, config.k * L.COMMAND_DIM, config.dropout)
        self.register_buffer("low", torch.as_tensor(L.COMMAND_LOW))
        self.register_buffer("high", torch.as_tensor(L.COMMAND_HIGH))

    def forward(self, state: torch.Tensor, history: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        d = self.encoder(self.norm_history(history))
        # The goal in the velocity's own units, and as the error to the present velocity: raw m/s beside
        # normalised channels and the history's commands (which predict the next ones well), the head
        # learned to ignore it (its commands did not change with the goal).
        v = L.StateLayout.velocity
        sv = self.state_std[v]
        x = torch.cat([self.norm_state(state), d, goal / sv, (goal - state[:, v]) / sv], dim=1)
        u = torch.tanh(self.net(x)).reshape(-1, self.config.k, L.COMMAND_DIM)
        return self.low + (u + 1.0) * 0.5 * (self.high - self.low)


def count_parameters(module: nn.Module) -> int:
    """Trainable parameters (buffers such as the normalisation excluded)."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
