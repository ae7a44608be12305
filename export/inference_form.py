"""The predictor's inference form: the function of ``models.Predictor``, rearranged for a batch of
candidates that share one state and one history (what a decision imagines, DESIGN.md §8).

Training keeps the paper's form (Eq. 2: normalise, f_nom(x) + f_res(x, d_t), scale, add s_t). The
exported graph computes the same numbers with less work per candidate; every step is exact algebra:

- the division by each channel's spread is folded into the first layers (W·((x − μ)/σ) = (W/σ)·(x − μ)),
  and the chain runs on centred states (x − μ, the mean added back once at the end), so a channel whose
  mean is large against its spread (depth, gravity in the accelerometer) loses nothing to rounding;
- the first layers of f_nom and f_res read the same (s, a), built once per call (f_res no longer
  reads the token beside them);
- f_res's first layer on the token, W_d·d_t + b, is the same for every candidate: it is computed once,
  from the history alone (so the runtime's split at the token, graph_split.py, moves it into the
  per-decision part), and enters as a bias;
- the last layers of f_nom and f_res are summed into one output, carry the offset scale (delta_std)
  and predict only the learned channels (the last-command channels of ŝ are the candidate's own
  commands, models.py);
- the state that enters the next call is the last predicted step, its last-command channels the
  candidate's command.

``export_predictor`` checks the graph of this form against the torch ``Predictor`` itself (≤ 1e-4).
A predictor without a token (the ablation) and the fp16 variant keep the paper's form.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from aquawam_edge import layout as L
from export.models import HistoryEncoder, Predictor

_THR = L.StateLayout.thrusters


def learned_channels(state_dim: int) -> list[int]:
    """The channels the network predicts: all but the last-command block (models.py)."""
    return [i for i in range(state_dim) if not _THR.start <= i < _THR.stop]


class InferencePredictor(nn.Module):
    """state [1, S], history [1, 16, S+13], actions [B, 20, 13] (SI) → states [B, 20, S] (SI).

    Parameters (names the benchmark's torch twin rebuilds it from, benchmarks/torch_eager.py):
    ``history_mean/std`` and ``encoder`` (E_φ as trained), ``state_mean`` [S] and ``command_mean``
    [13] (the centring), ``w1_nom/w1_res`` [S+K·13, W] and ``b1_nom/b1_res`` [W], ``w1_token`` [T, W],
    ``ln_nom1/ln_res1``, ``l2_nom/l2_res`` (Linear W→W), ``ln_nom2/ln_res2``, ``w3_nom/w3_res``
    [W, K·(S−8)], ``b3`` [K·(S−8)].
    """

    def __init__(self, state_dim: int, width: int, token_dim: int, k: int = L.K, horizon: int = L.H) -> None:
        super().__init__()
        L.layout_for(state_dim)
        self.state_dim, self.width, self.token_dim, self.k, self.calls = state_dim, width, token_dim, k, horizon // k
        n_learned = state_dim - L.N_THRUSTERS
        hw = state_dim + L.COMMAND_DIM
        self.register_buffer("history_mean", torch.zeros(hw))
        self.register_buffer("history_std", torch.ones(hw))
        self.register_buffer("state_mean", torch.zeros(state_dim))
        self.register_buffer("command_mean", torch.zeros(L.COMMAND_DIM))
        self.encoder = HistoryEncoder(hw, width, token_dim, 0.0)
        n_in = state_dim + k * L.COMMAND_DIM
        self.w1_nom, self.w1_res = nn.Parameter(torch.zeros(n_in, width)), nn.Parameter(torch.zeros(n_in, width))
        self.b1_nom, self.b1_res = nn.Parameter(torch.zeros(width)), nn.Parameter(torch.zeros(width))
        self.w1_token = nn.Parameter(torch.zeros(token_dim, width))
        self.ln_nom1, self.ln_res1 = nn.LayerNorm(width), nn.LayerNorm(width)
        self.l2_nom, self.l2_res = nn.Linear(width, width), nn.Linear(width, width)
        self.ln_nom2, self.ln_res2 = nn.LayerNorm(width), nn.LayerNorm(width)
        self.w3_nom = nn.Parameter(torch.zeros(width, k * n_learned))
        self.w3_res = nn.Parameter(torch.zeros(width, k * n_learned))
        self.b3 = nn.Parameter(torch.zeros(k * n_learned))

    @classmethod
    def from_predictor(cls, model: Predictor) -> "InferencePredictor":
        """The same function as ``model`` (eval mode, dropout off), weights rearranged."""
        c = model.config
        if model.encoder is None:
            raise ValueError("the inference form needs a predictor with a disturbance token")
        if not isinstance(model.f_nom[0], nn.Linear) or model.f_nom[0].weight.dtype != torch.float32:
            raise ValueError("the inference form is built from a float32 Predictor")
        S, W, k = c.state_dim, c.width, c.k
        out = cls(S, W, c.token_dim, k, c.horizon)
        d = torch.float64
        with torch.no_grad():
            sd = torch.cat([model.state_std.to(d), model.command_std.to(d).repeat(k)])
            for layer, w1, b1 in ((model.f_nom[0], out.w1_nom, out.b1_nom), (model.f_res[0], out.w1_res, out.b1_res)):
                w1.copy_((layer.weight.to(d)[:, : len(sd)] / sd).T)
                b1.copy_(layer.bias)
            out.w1_token.copy_(model.f_res[0].weight[:, S + k * L.COMMAND_DIM :].T)
            for mine, theirs in ((out.ln_nom1, model.f_nom[1]), (out.ln_res1, model.f_res[1]),
                                 (out.l2_nom, model.f_nom[4]), (out.l2_res, model.f_res[4]),
                                 (out.ln_nom2, model.f_nom[5]), (out.ln_res2, model.f_res[5])):
                mine.load_state_dict(theirs.state_dict())
            rows = torch.tensor([j * S + ch for j in range(k) for ch in learned_channels(S)])
            scale = model.delta_std.to(d)[rows % S]
            out.w3_nom.copy_((model.f_nom[8].weight.to(d)[rows] * scale[:, None]).T)
            out.w3_res.copy_((model.f_res[8].weight.to(d)[rows] * scale[:, None]).T)
            out.b3.copy_((model.f_nom[8].bias.to(d)[rows] + model.f_res[8].bias.to(d)[rows]) * scale)
            out.encoder.load_state_dict(model.encoder.state_dict())
            out.history_mean.copy_(torch.cat([model.state_mean, model.command_mean]))
            out.history_std.copy_(torch.cat([model.state_std, model.command_std]))
            out.state_mean.copy_(model.state_mean)
            out.command_mean.copy_(model.command_mean)
        return out.eval()

    def forward(self, state: torch.Tensor, history: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        B = actions.shape[0]  # read first, so the traced graph keeps the operator order it always had
        return self.rollout(state, actions, self.residual_bias(history), B)

    def residual_bias(self, history: torch.Tensor) -> torch.Tensor:
        """Per decision: f_res's first layer on the token, the residual's bias [1, W] (what the
        runtime's split at the token computes once per history, graph_split.py)."""
        token = self.encoder((history - self.history_mean) / self.history_std)
        return torch.addmm(self.b1_res, token, self.w1_token)

    def rollout(self, state: torch.Tensor, actions: torch.Tensor, bias_res: torch.Tensor, B=None) -> torch.Tensor:
        """The candidates' chain from the residual's bias (residual_bias); state [1, S], shared by every
        candidate (ValueError otherwise: a batch of states is models.Predictor's); B: actions.shape[0]."""
        if not torch.jit.is_tracing() and (state.dim() != 2 or state.shape[0] != 1):
            # not while tracing: the exported graph's state input is static [1, S] (bundle.io_contract)
            raise ValueError(f"InferencePredictor takes one state [1, {self.state_dim}] shared by the candidates, "
                             f"got shape {tuple(state.shape)}; a batch of states is models.Predictor's")
        B, k, S = actions.shape[0] if B is None else B, self.k, self.state_dim
        lo, hi = _THR.start, _THR.stop
        # Centred: the commands, the candidates' last-command channels, the present state.
        acts = (actions - self.command_mean).reshape(B, self.calls, k * L.COMMAND_DIM)
        thr = actions[..., : L.N_THRUSTERS]
        thr_c = thr - self.state_mean[lo:hi]
        mean_learned = torch.cat([self.state_mean[:lo], self.state_mean[hi:]])
        s = (state - self.state_mean).expand(B, -1)
        learned, outs = torch.cat([s[:1, :lo], s[:1, hi:]], dim=1), []
        for i in range(self.calls):
            x = torch.cat([s, acts[:, i]], dim=1)
            h_nom = F.gelu(self.ln_nom1(torch.addmm(self.b1_nom, x, self.w1_nom)))
            h_res = F.gelu(self.ln_res1(torch.addmm(bias_res, x, self.w1_res)))
            h_nom = F.gelu(self.ln_nom2(self.l2_nom(h_nom)))
            h_res = F.gelu(self.ln_res2(self.l2_res(h_res)))
            offset = torch.addmm(torch.addmm(self.b3, h_res, self.w3_res), h_nom, self.w3_nom)
            step = offset.reshape(B, k, S - L.N_THRUSTERS) + learned.unsqueeze(1)
            outs.append(step)
            learned = step[:, -1]
            parts = [learned[:, :lo], thr_c[:, (i + 1) * k - 1]] + ([learned[:, lo:]] if S > hi else [])
            s = torch.cat(parts, dim=1)
        pred = torch.cat(outs, dim=1) + mean_learned
        return torch.cat([pred[..., :lo], thr] + ([pred[..., lo:]] if S > hi else []), dim=-1)
