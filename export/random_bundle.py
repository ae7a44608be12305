"""A randomly initialised, full-size bundle, so the runtime can be built before trained weights exist.

    python -m export.random_bundle OUT_DIR [--seed N] [--no-fp16]

Its predictions are meaningless; its contract (names, shapes, layouts, manifest) is the real one.
The normalisation is set from synthetic episodes so random weights see plausible magnitudes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from aquawam_edge import layout as L
from export.dataset import NormStats, synthetic_episodes
from export.models import (AmortizedConfig, AmortizedPolicy, EstimatorConfig, OutcomeConfig, OutcomeHead,
                           Predictor, PredictorConfig, VelocityEstimator)
from export.onnx_export import write_bundle


def random_bundle(out_dir: str | Path, *, seed: int = 0, width: int = 384, token_dim: int = 96,
                  fp16: bool = True, amortized: bool = False) -> dict:
    """Write a bundle of untrained networks (paper sizes by default) to ``out_dir``; returns its manifest."""
    torch.manual_seed(seed)
    full = synthetic_episodes(n=2, steps=60, state_dim=L.FULL.dim, seed=seed)
    stats = {S: NormStats.from_episodes(full.at_scale(S)) for S in (L.VEHICLE.dim, L.FULL.dim)}
    preds = {}
    for S in stats:
        preds[S] = Predictor(PredictorConfig(state_dim=S, width=width, token_dim=token_dim))
        preds[S].set_normalization(stats[S])
    est = VelocityEstimator(EstimatorConfig(width=width, token_dim=token_dim))
    est.set_normalization(stats[L.VEHICLE.dim])
    out = OutcomeHead(OutcomeConfig())
    out.set_normalization(stats[L.FULL.dim])
    amo = {}
    for S in stats if amortized else ():
        amo[S] = AmortizedPolicy(AmortizedConfig(state_dim=S, width=width, token_dim=token_dim))
        amo[S].set_normalization(stats[S])
    return write_bundle(out_dir, preds, est, out, amortized=amo, fp16=fp16, seed=seed)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export.random_bundle", description=__doc__.splitlines()[0])
    p.add_argument("out_dir", type=Path)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-fp16", action="store_true", help="skip the fp16 predictor variants")
    p.add_argument("--amortized", action="store_true", help="also write the amortized-head graph")
    a = p.parse_args(argv)
    m = random_bundle(a.out_dir, seed=a.seed, fp16=not a.no_fp16, amortized=a.amortized)
    print(f"wrote {a.out_dir}: {', '.join(sorted(m['files']))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
