"""`aquawam train DATA`: train the predictor (both scales), estimator and outcome head; write a checkpoint and the report."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch

from export.dataset import EpisodeSet
from export.train import TrainConfig, save_checkpoint, train_all


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = TrainConfig()
    parser.add_argument("data", type=Path, help="folder of *.npz episodes (and generator.json)")
    parser.add_argument("--out", type=Path, default=Path("runs/train"), help="folder for checkpoint.pt")
    parser.add_argument("--report", type=Path, help="write the held-out training report (JSON) here")
    parser.add_argument("--scales", default="19,35", help="state widths to train, comma-separated")
    parser.add_argument("--steps", type=int, default=d.steps)
    parser.add_argument("--estimator-steps", type=int, default=d.estimator_steps, help="0 = --steps")
    parser.add_argument("--outcome-steps", type=int, default=d.outcome_steps, help="0 = --steps")
    parser.add_argument("--batch-size", type=int, default=d.batch_size)
    parser.add_argument("--lr", type=float, default=d.lr)
    parser.add_argument("--width", type=int, default=d.width, help="hidden width (paper 384)")
    parser.add_argument("--token-dim", type=int, default=d.token_dim, help="disturbance token size (paper 96)")
    parser.add_argument("--held-out", type=float, default=d.held_out_fraction, help="fraction of episodes held out")
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the dev machine has 2 cores)")
    parser.add_argument("--workers", type=int, default=1,
                        help="processes: >1 trains the 19-dim lane (predictor, estimator) and the 35-dim lane "
                             "(predictor, outcome head) side by side, one torch thread each")
    parser.add_argument("--no-play", action="store_true", help="ablation: train without the play episodes")
    parser.add_argument("--no-token", action="store_true", help="ablation: no disturbance token")
    parser.add_argument("--amortized", action="store_true", help="ablation: also train the amortized action head")
    parser.add_argument("--no-progress", action="store_true")


def _finite(obj):
    """JSON without NaN: NaN/inf become null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    cfg = TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, held_out_fraction=args.held_out,
                      seed=args.seed, no_play=args.no_play, use_token=not args.no_token, amortized=args.amortized,
                      width=args.width, token_dim=args.token_dim, estimator_steps=args.estimator_steps,
                      outcome_steps=args.outcome_steps, progress=not args.no_progress)
    es = EpisodeSet.load(args.data)
    scales = tuple(int(s) for s in args.scales.split(","))
    models, report = train_all(es, cfg, scales, workers=args.workers)
    args.out.mkdir(parents=True, exist_ok=True)
    ckpt = args.out / "checkpoint.pt"
    save_checkpoint(ckpt, models, es.fingerprint, {"report": _finite(report)})
    print(f"wrote {ckpt} ({', '.join(models)})")
    if args.report:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(_finite(report), indent=1))
        print(f"wrote {args.report}")
    for S in scales:
        r = report[f"predictor_{S}"]
        print(f"predictor {S}: 2-s velocity RMSE {r['all']['predictor']['velocity_rmse_2s_m_s']:.4f} m/s, "
              f"{r['ratio_to_best_baseline']:.2f} x the best baseline")
    return 0
