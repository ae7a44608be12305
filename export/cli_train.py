"""`aquawam train DATA`: train the predictor (both scales), estimator and outcome head; write a checkpoint and the report."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from aquawam_edge import layout as L
from aquawam_edge.atomic import atomic_write_text, json_finite
from aquawam_edge.cli_args import (count, fraction, nonnegative_float, positive_float, positive_int, share,
                                   unmakeable_folder, unwritable_file)
from aquawam_edge.errors import AquawamError
from export.dataset import EpisodeSet
from export.models import ESTIMATOR_TARGETS
from export.train import ESTIMATOR_THRUSTERS, TOKEN_READS, TRAIN_PRECISIONS, TrainConfig, save_checkpoint, train_all

SCALES = (L.VEHICLE.dim, L.FULL.dim)


def scales(text: str) -> tuple[int, ...]:
    """``19,35``: the state widths to train, each once, among SCALES."""
    try:
        got = tuple(int(s) for s in text.split(","))
    except ValueError:
        got = ()
    if not got or len(set(got)) != len(got) or not set(got) <= set(SCALES):
        raise argparse.ArgumentTypeError(f"state widths among {SCALES}, comma-separated, each once; got {text!r}")
    return got


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = TrainConfig()
    parser.add_argument("data", type=Path, help="folder of *.npz episodes (and generator.json)")
    parser.add_argument("--out", type=Path, default=Path("runs/train"), help="folder for checkpoint.pt")
    parser.add_argument("--report", type=Path, help="write the held-out training report (JSON) here")
    parser.add_argument("--scales", type=scales, default=SCALES, help="state widths to train, comma-separated")
    parser.add_argument("--steps", type=positive_int, default=d.steps)
    parser.add_argument("--estimator-steps", type=count, default=d.estimator_steps, help="0 = --steps")
    parser.add_argument("--outcome-steps", type=count, default=d.outcome_steps, help="0 = --steps")
    parser.add_argument("--batch-size", type=positive_int, default=d.batch_size)
    parser.add_argument("--lr", type=positive_float, default=d.lr)
    parser.add_argument("--width", type=positive_int, default=d.width, help="hidden width (paper 384)")
    parser.add_argument("--token-dim", type=positive_int, default=d.token_dim,
                        help="disturbance token size (paper 96)")
    parser.add_argument("--held-out", type=fraction, default=d.held_out_fraction,
                        help="fraction of episodes held out")
    parser.add_argument("--seed", type=count, default=d.seed)
    parser.add_argument("--threads", type=positive_int, default=1, help="torch threads (the dev machine has 2 cores)")
    parser.add_argument("--workers", type=positive_int, default=1,
                        help="processes: >1 trains the 19-dim lane (predictor, estimator) and the 35-dim lane "
                             "(predictor, outcome head) side by side, one torch thread each")
    parser.add_argument("--no-play", action="store_true", help="ablation: train without the play episodes")
    parser.add_argument("--no-token", action="store_true", help="ablation: no disturbance token")
    parser.add_argument("--amortized", action="store_true", help="ablation: also train the amortized action head")
    parser.add_argument("--teach-token", type=nonnegative_float, default=d.teach_token, metavar="WEIGHT",
                        help="teach the disturbance token the simulator's recorded current and thruster efficiencies "
                             "with this weight (training only; needs a collection since 2026-12-22; 0 = off, as shipped)")
    parser.add_argument("--estimator-target", choices=ESTIMATOR_TARGETS, default=d.estimator_target,
                        help="what the velocity estimator estimates: over_ground (the DVL's velocity) or "
                             "through_water (less the recorded current, which the runtime carries from "
                             "before the loss; needs a collection since 2026-12-22; the shipped recipe's)")
    parser.add_argument("--estimator-thrusters", choices=ESTIMATOR_THRUSTERS, default=d.estimator_thrusters,
                        help="the episodes the estimator trains on: all (the shipped recipe's) or nominal (only "
                             "those whose thrusters all ran at full efficiency; needs the recorded efficiencies)")
    parser.add_argument("--grasp-share", type=share, default=d.grasp_share,
                        help="the share of the predictors' minibatches drawn from grasp-scale windows (every "
                             "thruster within ±0.4 over the horizon; 0 = every window equally often)")
    parser.add_argument("--full-velocity-weight", type=positive_float, default=d.full_velocity_weight,
                        metavar="WEIGHT",
                        help="the weight of the velocity channels in the 35-dim predictor's loss (3 of its 27 "
                             "learned channels; 3 gives them their share at 19 dims; 1 = every channel alike)")
    parser.add_argument("--full-token-reads", choices=TOKEN_READS, default=d.full_token_reads,
                        help="what the 35-dim predictor's disturbance token reads of its history: all (every "
                             "channel, the paper's) or vehicle (the vehicle block and the commands, as at 19 dims)")
    parser.add_argument("--precision", choices=TRAIN_PRECISIONS, default=d.precision,
                        help="the training's forward arithmetic: float32, or bfloat16 (torch's CPU autocast; "
                             "fast where the CPU has bfloat16 instructions, slow where it has not; the weights "
                             "and the exported networks stay float32)")
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    try:
        cfg = TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, held_out_fraction=args.held_out,
                          seed=args.seed, no_play=args.no_play, use_token=not args.no_token, amortized=args.amortized,
                          width=args.width, token_dim=args.token_dim, estimator_steps=args.estimator_steps,
                          outcome_steps=args.outcome_steps, teach_token=args.teach_token,
                          estimator_target=args.estimator_target, estimator_thrusters=args.estimator_thrusters,
                          grasp_share=args.grasp_share, full_velocity_weight=args.full_velocity_weight,
                          full_token_reads=args.full_token_reads, precision=args.precision,
                          progress=not args.no_progress)
    except ValueError as exc:  # TrainConfig's own checks, for callers that build args by hand
        raise SystemExit(f"aquawam train: {exc}") from None
    # where the results go, and everything that can be wrong with the data, before the first step is trained
    if unmakeable_folder(args.out):
        raise SystemExit(f"aquawam train: --out {args.out}: not a folder that can be written (a file is in the way)")
    if args.report is not None and unwritable_file(args.report):
        raise SystemExit(f"aquawam train: --report {args.report}: not a file path that can be written")
    try:
        es = EpisodeSet.load(args.data)
        es.split(cfg.held_out_fraction, cfg.seed)
    except (OSError, ValueError) as exc:  # no folder or episodes, an unreadable episode, too few to split
        raise SystemExit(f"aquawam train: {args.data}: {exc}") from None
    needs_truth = cfg.teach_token or cfg.estimator_target == "through_water" or cfg.estimator_thrusters == "nominal"
    missing = [e.name for e in es.episodes if e.disturbance is None] if needs_truth else []
    if missing:
        flag = "--teach-token" if cfg.teach_token else "--estimator-target through_water" \
            if cfg.estimator_target == "through_water" else "--estimator-thrusters nominal"
        raise SystemExit(f"aquawam train: {flag}: {len(missing)} episodes of {args.data} recorded no "
                         f"disturbance (truth_current_body_m_s; collections since 2026-12-22), e.g. {missing[0]}")
    scales = tuple(args.scales)
    if max(scales) > es.state_dim:
        raise SystemExit(f"aquawam train: --scales {','.join(map(str, scales))}: the episodes of {args.data} "
                         f"have {es.state_dim}-dim states; train --scales {es.state_dim} or collect full states")
    try:
        models, report = train_all(es, cfg, scales, workers=args.workers)
    except AquawamError as exc:  # the dataset changed under the run (a collection still writing)
        raise SystemExit(f"aquawam train: {exc}") from None
    ckpt = args.out / "checkpoint.pt"
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        save_checkpoint(ckpt, models, es.fingerprint, {"report": json_finite(report)})
        print(f"wrote {ckpt} ({', '.join(models)})")
        if args.report:
            args.report.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(args.report, json.dumps(json_finite(report), indent=1))
            print(f"wrote {args.report}")
    except OSError as exc:  # a full disk, a folder that cannot be written: the old files are kept whole
        raise SystemExit(f"aquawam train: {exc}") from None
    for S in scales:
        r = report[f"predictor_{S}"]
        print(f"predictor {S}: 2-s velocity RMSE {r['all']['predictor']['velocity_rmse_2s_m_s']:.4f} m/s, "
              f"{r['ratio_to_best_baseline']:.2f} x the best baseline")
    return 0
