"""How long one training step of the predictor takes, in float32 and in bfloat16 (aquawam train --precision).

    .venv/bin/python -m benchmarks.train_step [--scale 19] [--batch 64] [--width 384] [--token-dim 96]
        [--threads 1] [--steps 12] [--warmup 3] [--json PATH]

One step as ``export.train.train_predictor`` takes it (``predictor_loss`` and ``optimiser_step``): the
multi-step loss through the four chained calls with f_res and, at the nominal weight, without it,
backward, clipping and AdamW, on a minibatch of the recipe's size drawn from synthetic episodes'
windows (the token's teaching head, a linear layer on the token, left out); each precision on its
own freshly seeded network, the two alternating in blocks so that the host's drift falls on both. It
prints the median milliseconds per step of each, their ratio and whether torch sees bfloat16
instructions on this CPU (export.train.bfloat16_is_fast); with ``--json`` it writes the same.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from aquawam_edge.cli_args import count, positive_int
from benchmarks.machine import write_results


def step_function(precision: str, scale: int, batch: int, width: int, token_dim: int, seed: int = 0):
    """(step, model): a function that runs one training step of a fresh predictor at ``precision``
    (export.train's own loss and optimiser step, on a minibatch of synthetic episodes' windows), and
    that predictor."""
    import torch

    from export.dataset import NormStats, make_windows, synthetic_episodes
    from export.models import Predictor, PredictorConfig
    from export.train import TrainConfig, _optimiser, forward_precision, optimiser_step, predictor_loss

    cfg = TrainConfig(batch_size=batch, width=width, token_dim=token_dim, precision=precision, seed=seed)
    episodes = synthetic_episodes(max(2, batch // 40 + 1), 120, scale, seed=seed)
    windows = make_windows(episodes)
    minibatch = windows.take(np.random.default_rng(seed).integers(0, len(windows), batch))
    torch.manual_seed(seed)
    model = Predictor(PredictorConfig(state_dim=scale, width=width, token_dim=token_dim))
    model.set_normalization(NormStats.from_episodes(episodes))
    opt = _optimiser(model, cfg)
    weight = cfg.velocity_weight_for(scale)
    model.train()

    def step() -> None:
        with forward_precision(precision):
            loss = predictor_loss(model, minibatch, cfg, weight)
        optimiser_step(model, opt, loss, cfg.grad_clip)

    return step, model


def measure(scale: int, batch: int, width: int, token_dim: int, threads: int, steps: int, warmup: int) -> dict:
    import torch

    from benchmarks.machine import machine_info
    from export.train import TRAIN_PRECISIONS, bfloat16_is_fast

    torch.set_num_threads(threads)
    fns = {p: step_function(p, scale, batch, width, token_dim)[0] for p in TRAIN_PRECISIONS}
    times: dict[str, list[float]] = {p: [] for p in fns}
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    block = max(1, steps // 4)
    while min(len(v) for v in times.values()) < steps:
        for p, fn in fns.items():
            for _ in range(min(block, steps - len(times[p]))):
                t0 = time.perf_counter()
                fn()
                times[p].append((time.perf_counter() - t0) * 1e3)
    ms = {p: float(np.median(v)) for p, v in times.items()}
    return {"ms_per_step": ms, "bfloat16_speedup": ms["float32"] / ms["bfloat16"],
            "bfloat16_is_fast": bfloat16_is_fast(), "scale": scale, "batch": batch, "width": width,
            "token_dim": token_dim, "threads": threads, "steps": steps, "torch": torch.__version__,
            "machine": machine_info()}


def table(res: dict) -> str:
    ms = res["ms_per_step"]
    return "\n".join([f"predictor {res['scale']} training step, batch {res['batch']}, width {res['width']}, "
                      f"{res['threads']} thread(s), median of {res['steps']}:",
                      *(f"  {p:<9} {v:8.1f} ms" for p, v in ms.items()),
                      f"  bfloat16 {res['bfloat16_speedup']:.2f}x as fast; bfloat16 instructions: "
                      f"{'yes' if res['bfloat16_is_fast'] else 'no (emulated)'}"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.train_step", description=__doc__.splitlines()[0])
    p.add_argument("--scale", type=int, choices=(19, 35), default=19, help="the predictor's state width")
    p.add_argument("--batch", type=positive_int, default=64)
    p.add_argument("--width", type=positive_int, default=384)
    p.add_argument("--token-dim", type=positive_int, default=96)
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads (a training lane has one)")
    p.add_argument("--steps", type=positive_int, default=12, help="timed steps per precision")
    p.add_argument("--warmup", type=count, default=3, help="untimed steps first")
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    a = p.parse_args(argv)
    res = measure(a.scale, a.batch, a.width, a.token_dim, a.threads, a.steps, a.warmup)
    print(table(res))
    write_results(a.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
