"""`aquawam export CHECKPOINT --out BUNDLE`: ONNX graphs with parity checks, candidates and manifest, then verified."""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from aquawam_edge import layout as L
from aquawam_edge.bundle import load_bundle
from aquawam_edge.check_bundle import trust_line
from export.dataset import DatasetChangedError, EpisodeSet, make_windows
from export.onnx_export import write_bundle
from export.train import held_out, load_checkpoint
from export.trust_calibration import calibrate_trust


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", type=Path, help="checkpoint.pt written by `aquawam train`")
    parser.add_argument("--out", type=Path, required=True, help="bundle folder to write (replaced atomically)")
    parser.add_argument("--data", type=Path, help="the training episodes: play snippets for the candidates, "
                                                  "recorded inputs for the parity check and the held-out blind "
                                                  "windows the trust statistic is calibrated on (must match the "
                                                  "checkpoint); without it the runtime's default κ, η are used")
    parser.add_argument("--n-candidates", type=int, default=256)
    parser.add_argument("--no-fp16", action="store_true", help="skip the fp16 predictor variants")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--paper-form", action="store_true",
                        help="fp32 predictor graphs in the paper's form instead of the inference form "
                             "(export/inference_form.py): the same numbers, more work; for comparison")


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)
    models, fingerprint, extra = load_checkpoint(args.checkpoint)
    need = [f"predictor_{L.VEHICLE.dim}", f"predictor_{L.FULL.dim}", "estimator", "outcome"]
    missing = [n for n in need if n not in models]
    if missing:
        raise SystemExit(f"aquawam export: {args.checkpoint} lacks {missing}; a bundle needs {need}")
    episodes, recorded, trust = None, {}, None
    if args.data:
        episodes = EpisodeSet.load(args.data)
        if episodes.fingerprint != fingerprint:
            raise DatasetChangedError(f"{args.data} has fingerprint {episodes.fingerprint[:16]}…, the checkpoint "
                                      f"was trained on {fingerprint[:16]}…; pass the episodes it was trained on")
        recorded = {S: make_windows(episodes.at_scale(S), stride=50) for S in (L.VEHICLE.dim, L.FULL.dim)
                    if S <= episodes.state_dim}
        # the checkpoint's own held-out split (its training config), so no window it learned from is used
        held = held_out(episodes, extra.get("report", {}).get("config"))
        try:
            trust = calibrate_trust(models["estimator"], held)
        except ValueError as exc:  # too little held-out flight to calibrate on: say so, keep the defaults
            print(f"aquawam export: trust not calibrated: {exc}")
    preds = {S: models[f"predictor_{S}"] for S in (L.VEHICLE.dim, L.FULL.dim)}
    amo = next((m for n, m in models.items() if n.startswith("amortized_")), None)
    manifest = write_bundle(args.out, preds, models["estimator"], models["outcome"], amortized=amo,
                            episodes=episodes, recorded=recorded, fp16=not args.no_fp16,
                            n_candidates=args.n_candidates, seed=args.seed, fingerprint=fingerprint,
                            inference_form=not args.paper_form, trust=trust)
    load_bundle(args.out)
    print(f"wrote {args.out}: {len(manifest['files'])} files, verified")
    for name, p in sorted(manifest["parity"].items()):
        print(f"  {name:28s} parity {p['max_error']:.2g} (tolerance {p['tolerance']:g}, {p['unit']}; {p['inputs']})")
    print(f"  trust: {trust_line(trust)}")
    return 0
