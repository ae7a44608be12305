"""Training: the multi-step loss through the chain (§3.1), the estimator (§3.5), the outcome head
and the amortized ablation head on windows of recorded episodes; then the held-out report with
its baselines (constant velocity, nominal network alone, least-squares Fossen-form model).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import multiprocessing
import pickle
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from aquawam_edge import layout as L
from aquawam_edge.atomic import atomic_write
from aquawam_edge.errors import AquawamError
from export.dataset import BLIND_KIND, DISTURBANCE_DIM, PLAY_KINDS, EpisodeSet, NormStats, Windows, make_windows
from export.models import (ESTIMATOR_TARGETS, AmortizedConfig, AmortizedPolicy, EstimatorConfig, OutcomeConfig, OutcomeHead,
                           Predictor, PredictorConfig, VelocityEstimator)

_VEL = L.StateLayout.velocity


@dataclass(frozen=True)
class TrainConfig:
    """steps: optimiser steps per predictor (estimator, outcome and amortized head: the
    ``*_steps`` fields, 0 = same as ``steps``); nominal_warmup: fraction of the predictor's steps
    that train f_nom alone (residual off); nominal_weight: weight of the nominal-only loss added
    after the warm-up, so f_nom stays a predictor in its own right and f_res the correction that
    d_t explains (this also makes "nominal network alone" an honest, equally trained baseline);
    verify_every: steps between dataset fingerprint checks; no_play / use_token / amortized:
    the ablations of Table 4; width / token_dim: network sizes (paper 384 / 96); teach_token: the
    weight of the token's teaching loss (``TokenTeacher``; 0: none; the shipped recipe,
    export.make_bundle.RECIPE, uses 1); estimator_target: the estimator's target
    (export.models.EstimatorConfig.target; "through_water" needs the recorded current);
    estimator_thrusters: the episodes the estimator trains on, "all" (the shipped recipe's) or
    "nominal" (only those whose eight thrusters all ran at full efficiency: ``train_estimator``);
    grasp_share: the share of the predictor's minibatches drawn from the grasp-scale windows (every
    thruster within ±0.4 over the horizon: the report's pulse windows, about a seventh of a
    collection's; ``grasp_pool``); 0: every window equally often; full_velocity_weight: the weight of
    the velocity channels' squared errors in the full-state (35-dim) predictor's loss, where they are
    3 of 27 learned channels against 3 of 11 in the vehicle block's (3 gives them the share they
    have there); 1: every channel alike; full_token_reads: what the 35-dim predictor's disturbance
    token reads of its history, "all" (every channel, the paper's) or "vehicle" (the vehicle block's
    19 channels and the commands: the arm's and the object's columns of E_φ's first layer held at
    zero, ``vehicle_only_token``; the graph and the contract unchanged); precision: the arithmetic
    of the training's forward passes, "float32" or "bfloat16" (torch's CPU autocast: matrix products,
    the GRU and the MLPs' layers in bfloat16 where the CPU has the instructions for it (AVX-512 BF16,
    AMX), the weights, the optimiser, the loss's reduction and every report in float32; the
    exported networks are float32 either way, ``TRAIN_PRECISIONS``)."""

    steps: int = 3000
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-5
    grad_clip: float = 1.0
    nominal_warmup: float = 0.1
    nominal_weight: float = 0.5
    held_out_fraction: float = 0.2
    verify_every: int = 100
    seed: int = 0
    no_play: bool = False
    use_token: bool = True
    amortized: bool = False
    width: int = 384
    token_dim: int = 96
    estimator_steps: int = 0
    outcome_steps: int = 0
    teach_token: float = 0.0
    estimator_target: str = "over_ground"
    estimator_thrusters: str = "all"
    grasp_share: float = 0.0
    full_velocity_weight: float = 1.0
    full_token_reads: str = "all"
    precision: str = "float32"
    progress: bool = True

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 1 or self.lr <= 0 or self.verify_every < 1:
            raise ValueError(f"steps, batch_size, lr and verify_every must be positive: {self}")
        if not 0.0 <= self.nominal_warmup < 1.0 or not 0.0 < self.held_out_fraction < 1.0:
            raise ValueError(f"nominal_warmup in [0, 1) and held_out_fraction in (0, 1): {self}")
        if self.estimator_steps < 0 or self.outcome_steps < 0 or self.nominal_weight < 0 or self.teach_token < 0:
            raise ValueError(f"estimator_steps/outcome_steps/nominal_weight/teach_token must be ≥ 0: {self}")
        if self.estimator_target not in ESTIMATOR_TARGETS:
            raise ValueError(f"estimator_target must be one of {ESTIMATOR_TARGETS}, got {self.estimator_target!r}")
        if not (math.isfinite(self.full_velocity_weight) and self.full_velocity_weight > 0):
            raise ValueError(f"full_velocity_weight must be a positive number, got {self.full_velocity_weight}")
        if not 0.0 <= self.grasp_share < 1.0:
            raise ValueError(f"grasp_share must be in [0, 1), got {self.grasp_share}")
        if self.full_token_reads not in TOKEN_READS:
            raise ValueError(f"full_token_reads must be one of {TOKEN_READS}, got {self.full_token_reads!r}")
        if self.precision not in TRAIN_PRECISIONS:
            raise ValueError(f"precision must be one of {TRAIN_PRECISIONS}, got {self.precision!r}")
        if self.estimator_thrusters not in ESTIMATOR_THRUSTERS:
            raise ValueError(f"estimator_thrusters must be one of {ESTIMATOR_THRUSTERS}, got {self.estimator_thrusters!r}")

    def velocity_weight_for(self, state_dim: int) -> float:
        """The weight of the velocity channels in the predictor's loss at this scale."""
        return self.full_velocity_weight if state_dim == L.FULL.dim else 1.0

    def steps_for(self, what: str) -> int:
        return {"estimator": self.estimator_steps, "outcome": self.outcome_steps}.get(what, 0) or self.steps


def _t(x: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x, np.float32))


def _learned_channels(state_dim: int) -> torch.Tensor:
    """Channels that enter the loss: all but the last-command ones (they are copied, not learned)."""
    keep = torch.ones(state_dim, dtype=torch.bool)
    keep[L.StateLayout.thrusters] = False
    return keep


def multistep_loss(model: Predictor, w: Windows, residual: bool = True,
                   token: torch.Tensor | None = None, velocity_weight: float = 1.0) -> torch.Tensor:
    """Mean squared error over ŝ_{t+1:t+H} = imagine(s_t, H_t, a) (Eq. 2 chained, gradients
    through every call), in units of each channel's K-step offset spread (token: encode(H_t), if
    computed already); the velocity channels' squared errors × ``velocity_weight``."""
    pred = model.imagine(_t(w.state), _t(w.history), _t(w.actions), residual=residual, token=token)
    err = (pred - _t(w.future)) / model.delta_std
    sq = err[..., _learned_channels(model.config.state_dim)] ** 2
    if velocity_weight != 1.0:  # the learned channels begin with the velocity (layout.StateLayout)
        sq = torch.cat([sq[..., _VEL] * velocity_weight, sq[..., _VEL.stop :]], dim=-1)
    return sq.mean()


#: TrainConfig.precision: the arithmetic of the training's forward passes.
TRAIN_PRECISIONS = ("float32", "bfloat16")


def forward_precision(precision: str):
    """The context a training step's forward pass runs in: torch's CPU autocast to bfloat16 for
    "bfloat16" (the backward pass follows the same casts), nothing for "float32"."""
    if precision == "bfloat16":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def bfloat16_is_fast() -> bool:
    """Whether this CPU multiplies bfloat16 matrices in hardware (AVX-512 BF16 or AMX tiles), where
    "bfloat16" trains about twice as fast as float32 (models/README "Training in bfloat16");
    without them torch emulates it, slower than float32."""
    probes = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(bool(getattr(torch.cpu, name, lambda: False)()) for name in probes)


def _optimiser(module: nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    return torch.optim.AdamW(module.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)


def optimiser_step(module: nn.Module, opt: torch.optim.Optimizer, loss: torch.Tensor, grad_clip: float) -> None:
    """One step on ``loss``: its gradients, clipped to ``grad_clip`` in norm, applied by ``opt``."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    nn.utils.clip_grad_norm_(module.parameters(), grad_clip)
    opt.step()


def predictor_loss(model: Predictor, b: Windows, cfg: TrainConfig, velocity_weight: float,
                   teacher: "TokenTeacher | None" = None, nominal_only: bool = False) -> torch.Tensor:
    """The predictor's training loss on the minibatch ``b``: the multi-step loss with f_res, plus
    cfg.nominal_weight × the nominal network's own (``nominal_only``, the warm-up: that one alone),
    plus cfg.teach_token × the token's teaching loss when ``teacher`` is given."""
    token = model.encode(_t(b.history)) if teacher is not None else None
    taught = cfg.teach_token * teacher.loss(token, b.disturbance) if teacher is not None else 0.0
    if nominal_only:
        return multistep_loss(model, b, residual=False, velocity_weight=velocity_weight) + taught
    full = multistep_loss(model, b, token=token, velocity_weight=velocity_weight)
    if cfg.nominal_weight:
        full = full + cfg.nominal_weight * multistep_loss(model, b, residual=False, velocity_weight=velocity_weight)
    return full + taught


def _fit(module: nn.Module, n: int, loss_fn: Callable[[np.ndarray, int], torch.Tensor], cfg: TrainConfig,
         steps: int, what: str, check: Callable[[], None] | None) -> list[float]:
    """The shared loop: seeded minibatches of ``n`` samples, clipping, a cosine schedule, a
    dataset check every ``verify_every`` steps. Returns the loss of every step."""
    rng = np.random.default_rng(cfg.seed)
    opt = _optimiser(module, cfg)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps)
    losses = []
    module.train()
    bar = tqdm(range(steps), desc=f"train {what}", disable=not cfg.progress, leave=False)
    for step in bar:
        if check is not None and step % cfg.verify_every == 0:
            check()
        idx = rng.integers(0, n, size=min(cfg.batch_size, n))
        with forward_precision(cfg.precision):
            loss = loss_fn(idx, step)
        optimiser_step(module, opt, loss, cfg.grad_clip)
        sched.step()
        losses.append(loss.item())
        if step % 20 == 0:
            bar.set_postfix(loss=f"{losses[-1]:.4f}")
    if check is not None:
        check()
    module.eval()
    return losses


#: The teaching loss's targets in units of about one: the current / 0.1 m/s (play's currents are
#: 0–0.15 m/s), each thruster's efficiency − 1 (play's are 0.4–1).
DISTURBANCE_SCALE = 0.1


class TokenTeacher(nn.Module):
    """A linear head on d_t, trained beside the predictor (TrainConfig.teach_token) to regress what
    the token should know: Episode.disturbance at the history's last row, the water's velocity in the
    body frame and each thruster's efficiency. The end-to-end loss alone does not draw the current out
    of 16 steps of history; taught, it does (models/README, "An oracle, and a token taught the
    truth"). The head is for training only: the predictor, its graph and the runtime are unchanged."""

    def __init__(self, token_dim: int) -> None:
        super().__init__()
        self.head = nn.Linear(token_dim, DISTURBANCE_DIM)

    @staticmethod
    def target(disturbance: np.ndarray) -> torch.Tensor:
        z = _t(disturbance).clone()
        z[:, :3] /= DISTURBANCE_SCALE
        z[:, 3:] -= 1.0
        return z

    def loss(self, token: torch.Tensor, disturbance: np.ndarray) -> torch.Tensor:
        return ((self.head(token) - self.target(disturbance)) ** 2).mean()


#: TrainConfig.full_token_reads: the history channels the 35-dim predictor's token reads.
TOKEN_READS = ("all", "vehicle")


def vehicle_only_token(model: Predictor) -> torch.utils.hooks.RemovableHandle:
    """Make E_φ read only the vehicle block and the commands of a full-state history: the columns of
    its first layer for the arm's and the object's channels are set to zero and their gradient held
    at zero, so they stay zero through AdamW (its decoupled decay keeps a zero at zero). The 19-dim
    token reads the same channels; the exported graph is the same function of the same inputs.
    Returns the gradient hook's handle (remove it once trained)."""
    if model.config.state_dim != L.FULL.dim or model.encoder is None:
        raise ValueError("vehicle_only_token: for a 35-dim predictor with a token")
    weight = model.encoder.embed[0].weight  # [width, S + 13]: the history's state columns, then the command's
    cols = torch.zeros(weight.shape[1], dtype=torch.bool)
    cols[L.VEHICLE.dim : L.FULL.dim] = True
    with torch.no_grad():
        weight[:, cols] = 0.0
    return weight.register_hook(lambda g: g.masked_fill(cols[None, :], 0.0))


#: The grasp scale: every thruster command within this over a window's horizon (the report's pulse windows).
GRASP_SCALE = 0.40


def grasp_pool(w: Windows, share: float, peak: float = GRASP_SCALE) -> np.ndarray:
    """Indices into ``w`` in which the grasp-scale windows (every thruster within ±``peak`` over the
    horizon) make up ``share`` of the entries, to one entry (or all of them once, where they are more
    already): each of them repeated, every other window once, so a uniform draw from the pool is a
    grasp-scale window with that probability (TrainConfig.grasp_share).
    The thrust pulses of Eq. 4 are such windows, a seventh of a collection's: drawn as often as the
    rest, they get a seventh of the predictor's training (models/README "Where a pulse ends")."""
    mask = _subset(w, -1.0, peak)
    small, others = np.flatnonzero(mask), np.flatnonzero(~mask)
    rest = len(others)
    if not 0.0 < share < 1.0:
        raise ValueError(f"grasp_pool: the share must be in (0, 1), got {share}")
    if not len(small) or not rest:
        raise ValueError(f"grasp_pool: {len(small)} of the {len(w)} windows are at the grasp scale (|a| ≤ {peak}); "
                         "a share needs some of both kinds")
    copies = max(len(small), int(round(share * rest / (1.0 - share))))  # the grasp-scale entries in all
    counts = np.full(len(small), copies // len(small))
    counts[: copies % len(small)] += 1  # the first windows of the remainder once more: within one of the share
    return np.sort(np.concatenate([others, np.repeat(small, counts)]))


def pooled(idx: np.ndarray, pool: np.ndarray | None, n: int) -> np.ndarray:
    """The windows a minibatch takes: ``idx``, drawn uniformly from the ``n`` windows, itself without a
    pool, else mapped onto the pool (grasp_pool) in proportion."""
    return idx if pool is None else pool[idx * len(pool) // n]


def predictor_episodes(train: EpisodeSet, state_dim: int, cfg: TrainConfig) -> EpisodeSet:
    """The training episodes the predictor learns from, and its Fossen baseline is fitted on; with
    cfg.no_play the demonstrations alone: neither play nor the runtime's own (blind) flights."""
    es = train.at_scale(state_dim)
    return es.select(lambda e: e.kind not in PLAY_KINDS + (BLIND_KIND,)) if cfg.no_play else es


def train_predictor(train: EpisodeSet, state_dim: int, cfg: TrainConfig,
                    check: Callable[[], None] | None = None) -> tuple[Predictor, list[float]]:
    """f_nom, f_res and E_φ trained jointly with the multi-step loss (after the nominal warm-up);
    with cfg.teach_token, plus that weight × the token's teaching loss (TokenTeacher)."""
    torch.manual_seed(cfg.seed)
    es = predictor_episodes(train, state_dim, cfg)
    w = make_windows(es)
    model = Predictor(PredictorConfig(state_dim=state_dim, width=cfg.width, token_dim=cfg.token_dim,
                                      use_token=cfg.use_token))
    model.set_normalization(NormStats.from_episodes(es))
    masked = vehicle_only_token(model) if cfg.full_token_reads == "vehicle" and state_dim == L.FULL.dim \
        and cfg.use_token else None
    warm = int(cfg.nominal_warmup * cfg.steps)
    teacher = None
    if cfg.teach_token:
        if not cfg.use_token:
            raise ValueError("teach_token: there is no token to teach without one (use_token is off)")
        if w.disturbance is None:
            missing = sorted(e.name for e in es.episodes if e.disturbance is None)
            raise ValueError(f"teach_token needs every episode's recorded disturbance (a collection since "
                             f"2026-12-22); {len(missing)} have none, e.g. {missing[:3]}")
        teacher = TokenTeacher(cfg.token_dim)
    module = model if teacher is None else nn.ModuleDict({"predictor": model, "teacher": teacher})
    pool = grasp_pool(w, cfg.grasp_share) if cfg.grasp_share else None
    vw = cfg.velocity_weight_for(state_dim)

    def loss(idx, step):
        return predictor_loss(model, w.take(pooled(idx, pool, len(w))), cfg, vw, teacher, nominal_only=step < warm)

    losses = _fit(module, len(w), loss, cfg, cfg.steps, f"predictor {state_dim}", check)
    if masked is not None:
        masked.remove()
    return model, losses


#: TrainConfig.estimator_thrusters: the episodes the estimator trains on.
ESTIMATOR_THRUSTERS = ("all", "nominal")


def nominal_thrusters(es: EpisodeSet, atol: float = 1e-6) -> EpisodeSet:
    """The episodes of ``es`` whose eight recorded thruster efficiencies are 1 at every step."""
    missing = [e.name for e in es.episodes if e.disturbance is None]
    if missing:
        raise ValueError(f"estimator_thrusters nominal needs every episode's recorded thruster efficiencies "
                         f"(collections since 2026-12-22); {missing[0]} has none")
    keep = [e for e in es.episodes if np.allclose(e.disturbance[:, 3:], 1.0, rtol=0.0, atol=atol)]
    if not keep:
        raise ValueError(f"estimator_thrusters nominal: none of the {len(es.episodes)} episodes ran every "
                         "thruster at full efficiency")
    return EpisodeSet(keep, es.settings)


def train_estimator(train: EpisodeSet, cfg: TrainConfig, init_from: Predictor | None = None,
                    check: Callable[[], None] | None = None) -> tuple[VelocityEstimator, list[float]]:
    """Three heads on masked histories → v_t (§3.5); each head sees its own bootstrap weights
    (Poisson(1) per window), so their spread σ_t reflects what the data leaves undetermined.
    cfg.estimator_target "through_water": v_t less the recorded current at t (ValueError when an
    episode recorded none). The normalisation stays the over-ground velocity's, so σ_0 and the
    trust statistic's scale mean what they meant.

    cfg.estimator_thrusters "nominal": only the episodes whose recorded thruster efficiencies are
    all 1 (``nominal_thrusters``; ValueError when an episode recorded none, or none is nominal).
    Play draws a weaker thruster in three episodes of four (export.play.Disturbance) so that the
    predictor's token, which reads the DVL's velocity, learns to tell; the estimator reads no
    velocity and cannot tell a weak thruster from a slow hull in steady flight. Measured, the choice
    made no difference one can tell from a retraining's spread under DVL dropout (README "What a
    perfect estimator would give"): an option for experiments, not the shipped recipe."""
    torch.manual_seed(cfg.seed + 1)
    if cfg.estimator_thrusters == "nominal":
        train = nominal_thrusters(train)
    es = train.at_scale(L.VEHICLE.dim)
    config = EstimatorConfig(width=cfg.width, token_dim=cfg.token_dim, target=cfg.estimator_target)
    w = make_windows(es, nan_ok=config.masked)  # blind stretches train it too, the target v_t is known
    model = VelocityEstimator(config)
    model.set_normalization(NormStats.from_episodes(es))
    if init_from is not None and init_from.encoder is not None:
        model.load_encoder_from(init_from)
    v = w.state[:, _VEL]
    if config.target == "through_water":
        current = w.current_body
        if current is None:
            missing = next(e.name for e in es.episodes if e.disturbance is None)
            raise ValueError(f"estimator target through_water needs every episode's recorded current "
                             f"(truth_current_body_m_s; collections since 2026-12-22); {missing} has none")
        v = v - current
    target = (v - model.state_mean[_VEL].numpy()) / model.state_std[_VEL].numpy()
    boot = np.random.default_rng(cfg.seed).poisson(1.0, size=(model.config.n_heads, len(w))).astype(np.float32)

    def loss(idx, _step):
        err = (model.heads_out(_t(w.take(idx).history)) - _t(target[idx])) ** 2  # [heads, B, 3]
        return (err.mean(-1) * _t(boot[:, idx])).mean()

    return model, _fit(model, len(w), loss, cfg, cfg.steps_for("estimator"), "estimator", check)


def closure_samples(es: EpisodeSet) -> tuple[np.ndarray, np.ndarray]:
    """(states at each recorded closure [M, S], firm-hold labels [M] float32)."""
    s = [e.states[e.closure_steps] for e in es.episodes if len(e.closure_steps)]
    y = [e.closure_held for e in es.episodes if len(e.closure_steps)]
    if not s:
        return np.zeros((0, es.state_dim), np.float32), np.zeros(0, np.float32)
    s, y = np.concatenate(s).astype(np.float32), np.concatenate(y).astype(np.float32)
    ok = np.isfinite(s).all(axis=1)  # a closure without a DVL or object reading cannot be scored
    return s[ok], y[ok]


def train_outcome(train: EpisodeSet, cfg: TrainConfig,
                  check: Callable[[], None] | None = None) -> tuple[OutcomeHead, list[float]]:
    """p(firm hold | s at closure) by class-balanced binary cross-entropy on recorded closures."""
    if train.state_dim != L.FULL.dim:
        raise ValueError(f"the outcome head needs {L.FULL.dim}-dim episodes, got {train.state_dim}")
    torch.manual_seed(cfg.seed + 2)
    x, y = closure_samples(train)
    model = OutcomeHead(OutcomeConfig())
    if len(x) == 0 or y.min() == y.max():
        raise ValueError(f"the outcome head needs closures of both outcomes, found {len(x)} ({int(y.sum())} held)")
    # Normalise by the closures themselves: over whole episodes the object offset spreads over
    # metres, which squeezes the centimetres that decide a hold into ~0.01 std (held-out AUC 0.46).
    ep = NormStats.from_episodes(train)
    model.set_normalization(dataclasses.replace(ep, state_mean=x.mean(0).astype(np.float32),
                                                state_std=np.maximum(x.std(0), 1e-3).astype(np.float32)))
    pos_weight = torch.tensor((len(y) - y.sum()) / y.sum())
    bce = nn.BCEWithLogitsLoss(pos_weight=pos_weight)
    return model, _fit(model, len(x), lambda idx, _s: bce(model.logits(_t(x[idx])), _t(y[idx])), cfg,
                       cfg.steps_for("outcome"), "outcome", check)


def hindsight_goal(w: Windows, chunk: int = 4096) -> np.ndarray:
    """g for the amortized head: the mean body velocity actually reached over the horizon [N, 3]."""
    return np.concatenate([w.take(slice(i, i + chunk)).future[:, :, _VEL].mean(axis=1)
                           for i in range(0, len(w), chunk)])


def train_amortized(train: EpisodeSet, state_dim: int, cfg: TrainConfig,
                    check: Callable[[], None] | None = None) -> tuple[AmortizedPolicy, list[float]]:
    """The "w/o imagination" head: (s_t, H_t, g) → a_{t:t+K} by regression on the recorded commands."""
    torch.manual_seed(cfg.seed + 3)
    es = train.at_scale(state_dim)
    w = make_windows(es)
    model = AmortizedPolicy(AmortizedConfig(state_dim=state_dim, width=cfg.width, token_dim=cfg.token_dim))
    model.set_normalization(NormStats.from_episodes(es))
    goal, k = hindsight_goal(w), model.config.k
    half_range = (model.high - model.low) / 2  # not the std: joint targets may never move in play

    def loss(idx, _step):
        b = w.take(idx)
        a = model(_t(b.state), _t(b.history), _t(goal[idx]))
        return (((a - _t(b.actions[:, :k])) / half_range) ** 2).mean()

    return model, _fit(model, len(w), loss, cfg, cfg.steps, f"amortized {state_dim}", check)


# --- checkpoints ---------------------------------------------------------------------------------

_CLASSES = {"Predictor": (Predictor, PredictorConfig), "VelocityEstimator": (VelocityEstimator, EstimatorConfig),
            "OutcomeHead": (OutcomeHead, OutcomeConfig), "AmortizedPolicy": (AmortizedPolicy, AmortizedConfig)}


class CheckpointError(AquawamError):
    """A file is not a checkpoint that ``save_checkpoint`` wrote."""


def save_checkpoint(path, models: dict[str, nn.Module], fingerprint: str, extra: dict | None = None) -> None:
    """Every network's class, config and weights (normalisation buffers included) in one file, written
    atomically: a write that fails (a full disk) leaves the previous checkpoint whole and loadable."""
    blob = {name: {"class": type(m).__name__, "config": dataclasses.asdict(m.config), "state": m.state_dict()}
            for name, m in models.items()}
    buf = io.BytesIO()  # serialised first: torch reports a failed file write as a RuntimeError, not an OSError
    torch.save({"models": blob, "dataset_fingerprint": fingerprint, "extra": extra or {}}, buf)
    atomic_write(path, lambda f: f.write(buf.getbuffer()))


def split_as_trained(es: EpisodeSet, config: dict | None = None) -> tuple[EpisodeSet, EpisodeSet]:
    """(train, held out) of ``es`` as training split it: by ``config``, a checkpoint's recorded
    training config (its report's ``config``; TrainConfig's defaults where absent)."""
    cfg = {**vars(TrainConfig()), **(config or {})}
    return es.split(cfg["held_out_fraction"], cfg["seed"])


def held_out(es: EpisodeSet, config: dict | None = None) -> EpisodeSet:
    """The held-out part of ``es`` as training split it (split_as_trained)."""
    return split_as_trained(es, config)[1]


def load_checkpoint(path) -> tuple[dict[str, nn.Module], str, dict]:
    """(models by name, dataset fingerprint, extra) from ``save_checkpoint``."""
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
    except FileNotFoundError:
        raise CheckpointError(f"no checkpoint at {path}; `aquawam train` writes one (OUT/checkpoint.pt)") from None
    except (pickle.UnpicklingError, EOFError, RuntimeError, IsADirectoryError) as exc:  # a truncated zip: RuntimeError
        raise CheckpointError(f"{path} is not a checkpoint written by `aquawam train`: {exc}") from None
    if not isinstance(blob, dict) or not {"models", "dataset_fingerprint", "extra"} <= set(blob):
        raise CheckpointError(f"{path} is not a checkpoint written by `aquawam train`: it lacks models, "
                              "dataset_fingerprint or extra")
    models = {}
    for name, entry in blob["models"].items():
        cls, cfg_cls = _CLASSES[entry["class"]]
        cfg = {k: tuple(v) if isinstance(v, list) else v for k, v in entry["config"].items()}
        m = cls(cfg_cls(**cfg))
        m.load_state_dict(entry["state"])
        for buf, value in m.named_buffers():  # the normalisation: refused here, not later as parity "nan"
            if "_std" not in buf and "_mean" not in buf:
                continue
            if not bool(torch.isfinite(value).all()):
                raise CheckpointError(f"{path}: {name}'s normalisation {buf} is not finite at channels "
                                      f"{torch.nonzero(~torch.isfinite(value)).flatten().tolist()}; retrain it")
            if "_std" in buf and not bool((value > 0).all()):
                raise CheckpointError(f"{path}: {name}'s normalisation {buf} must be > 0 everywhere, found "
                                      f"{value[value <= 0].tolist()} at channels "
                                      f"{torch.nonzero(value <= 0).flatten().tolist()}; retrain it")
        models[name] = m.eval()
    return models, blob["dataset_fingerprint"], blob["extra"]


# --- baselines and the held-out report ------------------------------------------------------------

def constant_velocity(w: Windows) -> np.ndarray:
    """v̂_{t+k} = v_t: velocity [N, H, 3] m/s."""
    return np.repeat(w.state[:, None, _VEL], w.actions.shape[1], axis=1)


def predicted_velocity(model: Predictor, w: Windows, residual: bool = True, batch: int = 512) -> np.ndarray:
    """The predictor's (or, residual=False, the nominal network's alone) v̂ [N, H, 3] m/s."""
    out = []
    with torch.no_grad():
        for i in range(0, len(w), batch):
            c = w.take(slice(i, i + batch))
            out.append(model.imagine(_t(c.state), _t(c.history), _t(c.actions), residual=residual)[..., _VEL].numpy())
    return np.concatenate(out)


class FossenLinear:
    """M ν̇ + D ν + D_q |v|v = B τ + g, fitted by ridge least squares on one-step differences:
    (ν_{t+1} - ν_t)/dt = Θᵀ [v, ω, |v|∘v, a_thrusters, 1], ν = (v, ω): the quadratic damping of
    the translations only, no |ω|∘ω term.
    Linear in Θ, so it has no dead band: the baseline the learned predictor must beat."""

    def __init__(self, ridge: float = 1e-6) -> None:
        self.ridge = ridge
        self.theta: np.ndarray | None = None

    @staticmethod
    def features(v: np.ndarray, omega: np.ndarray, thrusters: np.ndarray) -> np.ndarray:
        return np.concatenate([v, omega, np.abs(v) * v, thrusters, np.ones((len(v), 1))], axis=1)

    def fit(self, w: Windows) -> FossenLinear:
        s0, s1, a = w.state, w.next_state, w.first_action
        phi = self.features(s0[:, _VEL], s0[:, L.StateLayout.angular_rate], a[:, L.THRUSTERS]).astype(np.float64)
        nu = lambda s: np.concatenate([s[:, _VEL], s[:, L.StateLayout.angular_rate]], axis=1)  # noqa: E731
        y = (nu(s1) - nu(s0)) / L.DT_S
        self.theta = np.linalg.solve(phi.T @ phi + self.ridge * len(phi) * np.eye(phi.shape[1]), phi.T @ y)
        return self

    def velocity(self, w: Windows) -> np.ndarray:
        """Rolled out along the actions: v̂ [N, H, 3] m/s."""
        if self.theta is None:
            raise RuntimeError("FossenLinear: call fit() first")
        v, om = w.state[:, _VEL].astype(np.float64), w.state[:, L.StateLayout.angular_rate].astype(np.float64)
        out = []
        for k in range(w.actions.shape[1]):
            d = self.features(v, om, w.actions[:, k, L.THRUSTERS]) @ self.theta
            v, om = v + L.DT_S * d[:, :3], om + L.DT_S * d[:, 3:]
            out.append(v)
        return np.stack(out, axis=1).astype(np.float32)


def rmse(pred: np.ndarray, true: np.ndarray) -> float:
    return float(np.sqrt(np.mean((pred - true) ** 2))) if pred.size else float("nan")


def end_position_error(pred_v: np.ndarray, true_v: np.ndarray) -> np.ndarray:
    """‖Σ_k dt (v̂_k − v_k)‖ per window [N], m: where the hull ends, body frame, small turns."""
    return np.linalg.norm(L.DT_S * (pred_v - true_v).sum(axis=1), axis=1)


def median_end_position_error(pred_v: np.ndarray, true_v: np.ndarray, mask: np.ndarray) -> float | None:
    """The median of end_position_error over the windows ``mask`` selects, m; None when it selects none."""
    return float(np.median(end_position_error(pred_v[mask], true_v[mask]))) if mask.any() else None


def auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve (Mann–Whitney, ties counted half)."""
    pos, neg = scores[labels > 0.5], scores[labels <= 0.5]
    if not len(pos) or not len(neg):
        return float("nan")
    greater = (pos[:, None] > neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
    return float(greater / (len(pos) * len(neg)))


def _subset(w: Windows, low: float, high: float) -> np.ndarray:
    peak = np.abs(w.actions[:, :, L.THRUSTERS]).max(axis=(1, 2))
    return (peak > low) & (peak <= high)


#: Eq. 4's pulses: translational body commands of these magnitudes, held for 1 … K − 1 steps.
PULSE_MAGNITUDES = (0.12, 0.40)


def eq4_pulses(w: Windows, magnitudes: tuple[float, float] = PULSE_MAGNITUDES, tol: float = 1e-5) -> np.ndarray:
    """[N] bool: the windows whose commands are a thrust pulse of Eq. 4. The thrusters hold one
    translational body command (no roll, pitch or yaw part) of magnitude within ``magnitudes`` for
    the first 1 … K − 1 steps, then coast, every thruster at zero, to the end of the horizon. The
    body command is read back through the mixer (unmix), which these magnitudes leave unscaled."""
    from aquawam_edge.mixer import MIX_MATRIX, unmix

    th = w.actions[:, :, L.THRUSTERS].astype(np.float64)
    body = unmix(th[:, 0])
    m = np.linalg.norm(body[:, :3], axis=1)
    shaped = (np.abs(body[:, 3:]).max(axis=1) < tol) & (m >= magnitudes[0] - tol) & (m <= magnitudes[1] + tol)
    shaped &= np.abs(th[:, 0] - body @ MIX_MATRIX.T).max(axis=1) < tol  # a body command, exactly
    coast = np.abs(th).max(axis=2) < tol  # [N, H]
    held = np.cumprod(np.abs(th - th[:, :1]).max(axis=2) < tol, axis=1).astype(bool)  # still the first command
    out = np.zeros(len(w), bool)
    for tau in range(1, L.K):
        out |= held[:, tau - 1] & coast[:, tau:].all(axis=1)
    return out & shaped


def predictor_report(model: Predictor, held: Windows, train: Windows) -> dict:
    """2-s velocity RMSE of the predictor and the three baselines on the same held-out windows,
    on all windows, on small (|a| ≤ 0.12: coasting, |a| = 0, and the dead band, 0 < |a| ≤ 0.12)
    and on grasp-scale (|a| ≤ 0.4) commands; the end-position error of grasp-scale windows and
    of Eq. 4's pulses (the issue's target, ≤ 1 cm median)."""
    true = held.future[:, :, _VEL]
    preds = {"predictor": predicted_velocity(model, held), "constant_velocity": constant_velocity(held),
             "nominal_only": predicted_velocity(model, held, residual=False),
             "fossen_linear": FossenLinear().fit(train).velocity(held)}
    out: dict = {"n_windows": len(held)}
    # small_commands (|a| ≤ 0.12) is mostly coasting (every thruster at zero); dead_band is the
    # windows that do command thrust, all of it inside the dead band (0 < |a| ≤ 0.12)
    for subset, mask in (("all", np.ones(len(held), bool)), ("small_commands", _subset(held, -1.0, 0.12)),
                         ("coasting", _subset(held, -1.0, 0.0)), ("dead_band", _subset(held, 0.0, 0.12)),
                         ("grasp_scale", _subset(held, -1.0, GRASP_SCALE))):
        out[subset] = {"n": int(mask.sum())}
        out[subset].update({name: {"velocity_rmse_2s_m_s": rmse(p[mask], true[mask]),
                                   "velocity_rmse_at_2s_m_s": rmse(p[mask, -1], true[mask, -1])}
                            for name, p in preds.items()})
    best = min(out["all"][b]["velocity_rmse_2s_m_s"] for b in ("constant_velocity", "nominal_only", "fossen_linear"))
    ratio = out["all"]["predictor"]["velocity_rmse_2s_m_s"] / best if best > 0 else float("nan")
    g = _subset(held, -1.0, GRASP_SCALE)
    out["ratio_to_best_baseline"] = ratio
    out["target_ratio_le_0_5_met"] = bool(ratio <= 0.5)
    # every grasp-scale window (coasts and dead-band commands included); the target is on
    # Eq. 4's pulses themselves, eq4_pulse_end_position_error_m below
    out["pulse_end_position_error_m"] = {"median": median_end_position_error(preds["predictor"], true, g),
                                         "n": int(g.sum())}
    # The same error on the windows that are Eq. 4's pulses themselves (a pulse, then a coast): mostly
    # play's pulse regime (export.play.BodyOU). A diagonal pulse of 0.4 drives a thruster beyond 0.4,
    # so a few of them are not grasp-scale windows.
    p = eq4_pulses(held)
    med = {name: median_end_position_error(preds[name], true, p) for name in ("predictor", "nominal_only")}
    out["eq4_pulse_end_position_error_m"] = {"n": int(p.sum()), "median": med["predictor"],
                                             "nominal_only_median": med["nominal_only"],
                                             "target_median_le_0_01_met": bool(p.any() and med["predictor"] <= 0.01)}
    return out


def imu_integration(states: np.ndarray, t0: int, n: int, history: int = L.HISTORY) -> np.ndarray:
    """Dead-reckoned v [n, 3] from v_{t0}: v̇ = f − f_g − ω × v, with the gravity part f_g of the
    specific force f estimated over the ``history`` steps before the loss (attitude assumed fixed)."""
    s = states.astype(np.float64)
    pre = s[t0 - history : t0 + 1]
    v_pre, om_pre, f_pre = pre[:, _VEL], pre[:, L.StateLayout.angular_rate], pre[:, L.StateLayout.accel]
    vdot = np.diff(v_pre, axis=0) / L.DT_S + np.cross(om_pre[:-1], v_pre[:-1])
    f_g = (0.5 * (f_pre[1:] + f_pre[:-1]) - vdot).mean(axis=0)
    v, out = s[t0, _VEL].copy(), []
    for k in range(t0, t0 + n):
        f = 0.5 * (s[k, L.StateLayout.accel] + s[k + 1, L.StateLayout.accel])
        v = v + L.DT_S * (f - f_g - np.cross(s[k, L.StateLayout.angular_rate], v))
        out.append(v.copy())
    return np.asarray(out, np.float32)


def estimator_report(model: VelocityEstimator, held: EpisodeSet, seconds=(10, 30, 60),
                     withheld_only: bool = False) -> dict:
    """Velocity RMSE over blind windows of 10, 30 and 60 s, estimator against IMU integration.
    withheld_only: windows only where a blind flight's runtime flew without its DVL.

    A through-water estimator (EstimatorConfig.target) is scored over ground as the runtime flies
    it, its estimate plus the current; here the current is the recorded one (the runtime's is what
    it measured before the loss, so in the loop the figure is a bound it approaches), which makes
    the figure the through-water RMSE (``current``: "recorded"). Episodes without a recorded
    current are left out."""
    es, out = held.at_scale(L.VEHICLE.dim), {}
    water = model.config.target == "through_water"
    for sec in seconds:
        n = int(round(sec / L.DT_S))
        est, imu, true, current = [], [], [], []
        for e in es.episodes:
            if withheld_only and e.withheld_from_step < 0:
                continue
            if water and e.disturbance is None:
                continue
            sa = np.concatenate([e.states, e.commands], axis=1)
            imu_ok = np.isfinite(e.states[:, : L.StateLayout.accel.stop]).all(axis=1)
            first = max(L.HISTORY, e.withheld_from_step) if withheld_only else L.HISTORY
            for t0 in range(first, len(e.states) - n - 1, n):
                steps = np.arange(t0 + 1, t0 + n + 1)
                if not imu_ok[t0 - L.HISTORY : t0 + n + 2].all():
                    continue  # the truth (or the IMU) is missing somewhere in this window
                hist = np.stack([sa[t - L.HISTORY : t] for t in steps]).astype(np.float32)
                with torch.no_grad():
                    est.append(model(_t(hist))[0].numpy())
                imu.append(imu_integration(e.states, t0, n))
                true.append(e.states[steps][:, _VEL])
                current.append(e.disturbance[steps, :3] if water else np.zeros((n, 3), np.float32))
        key = f"{sec}s"
        if not true:
            out[key] = {"n_windows": 0, "note": f"no held-out episode is longer than {sec} s + history"}
            continue
        true_a, est_a, cur_a = np.concatenate(true), np.concatenate(est), np.concatenate(current)
        e_r, i_r = rmse(est_a + cur_a, true_a), rmse(np.concatenate(imu), true_a)
        out[key] = {"n_windows": len(true), "estimator_rmse_m_s": e_r, "imu_integration_rmse_m_s": i_r,
                    "ratio": e_r / i_r if i_r > 0 else float("nan")}
        if water:  # over ground with the recorded current: the same as through the water against v − c
            out[key]["current"] = "recorded"
    if "30s" in out and "ratio" in out["30s"]:
        out["target_30s_ratio_le_0_5_met"] = bool(out["30s"]["ratio"] <= 0.5)
    return out


def outcome_report(model: OutcomeHead, held: EpisodeSet) -> dict:
    x, y = closure_samples(held)
    if not len(x):
        return {"n_closures": 0, "auc": None}
    with torch.no_grad():
        p = model(_t(x)).numpy()
    a = auc(p, y)
    return {"n_closures": int(len(x)), "n_held": int(y.sum()), "auc": a, "target_auc_ge_0_9_met": bool(a >= 0.9)}


def estimator_figures(est: VelocityEstimator, held: EpisodeSet, flights: list | None = None) -> dict:
    """The training report's held-out estimator figures: ``blind`` on ``held`` (the collection's
    episodes, blind flights apart) and, with ``flights`` (held-out blind flights, export.play.blind),
    ``blind_flights`` on those from when their DVL was withheld."""
    out = {"blind": estimator_report(est, held)}
    if flights:
        out["blind_flights"] = {"n_episodes": len(flights),
                                **estimator_report(est, EpisodeSet(flights), withheld_only=True)}
    return out


def _lane(train: EpisodeSet, held: EpisodeSet, S: int, cfg: TrainConfig, check: Callable[[], None] | None,
          then: tuple[str, ...], threads: int | None = None) -> tuple[dict, dict]:
    """One lane of ``train_all``: the predictor at scale S (and its amortized head), then the
    networks in ``then`` ("estimator" reads this lane's E_φ, "outcome" the full-scale closures)."""
    if threads is not None:  # a worker process: one lane per core
        torch.set_num_threads(threads)
    models, report = {}, {}
    # Held-out blind flights get their own estimator figures; every other figure stays on the
    # collection's other episodes, so it means what it meant before blind flights were added.
    flights = [e for e in held.episodes if e.kind == BLIND_KIND]
    if flights:
        held = held.select(lambda e: e.kind != BLIND_KIND)
    model, losses = train_predictor(train, S, cfg, check)
    models[f"predictor_{S}"] = model
    # the Fossen baseline sees what the predictor saw (no play data in the no-play ablation either)
    tr_w, held_w = make_windows(predictor_episodes(train, S, cfg)), make_windows(held.at_scale(S))
    report[f"predictor_{S}"] = {"parameters": count(model), "loss_first": losses[0], "loss_last": losses[-1],
                                **predictor_report(model, held_w, tr_w)}
    if cfg.amortized:
        amo, a_losses = train_amortized(train, S, cfg, check)
        models[f"amortized_{S}"] = amo
        report[f"amortized_{S}"] = {"parameters": count(amo), "loss_first": a_losses[0], "loss_last": a_losses[-1]}
    if "estimator" in then:
        est, e_losses = train_estimator(train, cfg, model if S == L.VEHICLE.dim else None, check)
        models["estimator"] = est
        report["estimator"] = {"parameters": count(est), "loss_first": e_losses[0], "loss_last": e_losses[-1],
                               **estimator_figures(est, held, flights)}
    if "outcome" in then:
        out, o_losses = train_outcome(train, cfg, check)
        models["outcome"] = out
        report["outcome"] = {"parameters": count(out), "loss_first": o_losses[0], "loss_last": o_losses[-1],
                             **outcome_report(out, held)}
    return models, report


def train_all(es: EpisodeSet, cfg: TrainConfig, scales=(L.VEHICLE.dim, L.FULL.dim),
              workers: int = 1) -> tuple[dict, dict]:
    """Everything the bundle needs, from one dataset: (models by name, held-out report).

    Models: ``predictor_S`` per scale, ``estimator`` (from the 19-dim E_φ when trained),
    ``outcome`` (full-scale episodes with closures), ``amortized_S`` (cfg.amortized). The dataset's
    fingerprint (and its recorded truth's, EpisodeSet.truth_fingerprint) is checked every
    ``cfg.verify_every`` steps; a change stops the run. A taught training's report records the truth's
    fingerprint beside the dataset's.

    The work runs in one lane per scale: the 19-dim predictor then the estimator, the 35-dim
    predictor then the outcome head. ``workers`` > 1 trains the lanes in that many processes (one
    torch thread each); every network seeds itself, so the networks do not depend on ``workers``.
    """
    train, held = es.split(cfg.held_out_fraction, cfg.seed)
    check = es.verify
    scales = tuple(scales)
    has_outcome = es.state_dim == L.FULL.dim and len(closure_samples(train)[1])
    then: dict[int, tuple[str, ...]] = {S: () for S in scales}
    then[L.VEHICLE.dim if L.VEHICLE.dim in scales else scales[0]] += ("estimator",)
    if has_outcome:
        then[L.FULL.dim if L.FULL.dim in scales else scales[-1]] += ("outcome",)
    jobs = list(then.items())
    if workers > 1 and len(jobs) > 1:
        ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no forked torch thread pools
        with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=ctx) as pool:
            futures = [pool.submit(_lane, train, held, S, cfg, check, then, 1) for S, then in jobs]
            results = [f.result() for f in futures]
    else:
        results = [_lane(train, held, S, cfg, check, then) for S, then in jobs]
    models, report = {}, {"dataset_fingerprint": es.fingerprint, "config": dataclasses.asdict(cfg),
                          "episodes": {"train": len(train.episodes), "held_out": len(held.episodes),
                                       # the runtime's own flights trained on: export.blind_flights
                                       # scores a checkpoint only on flights it did not see
                                       "blind_trained": sorted(e.name for e in train.episodes
                                                               if e.kind == BLIND_KIND)}}
    if cfg.teach_token:  # the taught token's targets, which the dataset fingerprint leaves out
        report["truth_fingerprint"] = es.truth_fingerprint
    for m, r in results:
        models.update(m)
        report.update(r)
    order = [f"{kind}_{S}" for S in scales for kind in ("predictor", "amortized")] + ["estimator", "outcome"]
    models = {k: models[k] for k in order if k in models}
    if "outcome" not in report:
        report["outcome"] = {"note": "not trained: needs full-scale episodes with recorded closures"}
    report = {**{k: report[k] for k in report if k not in order}, **{k: report[k] for k in order if k in report}}
    return models, report


def count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
