"""`aquawam export CHECKPOINT --out BUNDLE`: ONNX graphs with parity checks, candidates and manifest, then verified."""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from aquawam_edge import layout as L
from aquawam_edge.bundle import load_bundle
from aquawam_edge.check_bundle import trust_line
from aquawam_edge.cli_args import count, positive_int
from aquawam_edge.errors import AquawamError
from export.dataset import DatasetChangedError, EpisodeSet, make_windows
from export.onnx_export import check_out_dir, write_bundle
from export.train import held_out, load_checkpoint
from export.trust_calibration import calibrate_trust


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", type=Path, help="checkpoint.pt written by `aquawam train`")
    parser.add_argument("--out", type=Path, required=True,
                        help="bundle folder to write: a new one, or an existing bundle (replaced atomically)")
    parser.add_argument("--data", type=Path, help="the training episodes: play snippets for the candidates, "
                                                  "recorded inputs for the parity check and the held-out blind "
                                                  "windows the trust statistic is calibrated on (must match the "
                                                  "checkpoint); without it the runtime's default κ, η are used")
    parser.add_argument("--n-candidates", type=positive_int, default=256)
    parser.add_argument("--no-fp16", action="store_true", help="skip the fp16 predictor variants")
    parser.add_argument("--seed", type=count, default=0)
    parser.add_argument("--paper-form", action="store_true",
                        help="fp32 predictor graphs in the paper's form instead of the inference form "
                             "(export/inference_form.py): the same numbers, more work; for comparison")


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except AquawamError as exc:  # a folder that may not be replaced, a checkpoint or data that do not fit
        raise SystemExit(f"aquawam export: {exc}") from None


def _run(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)
    # before any graph is exported: --out must not hold what this export reads (or anything but a bundle)
    check_out_dir(args.out, keep=[p for p in (args.checkpoint, args.data) if p is not None])
    models, fingerprint, extra = load_checkpoint(args.checkpoint)
    need = [f"predictor_{L.VEHICLE.dim}", f"predictor_{L.FULL.dim}", "estimator", "outcome"]
    missing = [n for n in need if n not in models]
    if missing:
        raise SystemExit(f"aquawam export: {args.checkpoint} lacks {missing}; a bundle needs {need}")
    episodes, recorded, est_recorded, trust = None, {}, None, None
    truth = extra.get("report", {}).get("truth_fingerprint")  # set when the token was taught the truth
    if args.data:
        try:
            episodes = EpisodeSet.load(args.data)
        except (OSError, ValueError) as exc:  # no such folder, no episodes, an episode that is not one
            raise SystemExit(f"aquawam export: --data {args.data}: {exc}") from None
        if episodes.fingerprint != fingerprint:
            raise DatasetChangedError(f"{args.data} has fingerprint {episodes.fingerprint[:16]}…, the checkpoint "
                                      f"was trained on {fingerprint[:16]}…; pass the episodes it was trained on")
        if truth is not None and episodes.truth_fingerprint != truth:  # the taught token's targets differ
            found = f"{episodes.truth_fingerprint[:16]}…" if episodes.truth_fingerprint else "none"
            raise DatasetChangedError(f"{args.data}'s recorded truth (truth_current_body_m_s, thruster_efficiency) "
                                      f"has fingerprint {found}, the checkpoint's token was taught on {truth[:16]}…; "
                                      "pass the episodes it was trained on")
        recorded = {S: make_windows(episodes.at_scale(S), stride=50) for S in (L.VEHICLE.dim, L.FULL.dim)
                    if S <= episodes.state_dim}
        # the estimator's own: its masked (DVL) channels may be NaN, so recorded blind stretches are checked too
        est_recorded = make_windows(episodes.at_scale(L.VEHICLE.dim), stride=50,
                                    nan_ok=tuple(models["estimator"].config.masked))
        # the checkpoint's own held-out split (its training config), so no window it learned from is used
        held = held_out(episodes, extra.get("report", {}).get("config"))
        try:
            trust = calibrate_trust(models["estimator"], held)
        except ValueError as exc:  # too little held-out flight to calibrate on: say so, keep the defaults
            print(f"aquawam export: trust not calibrated: {exc}")
    preds = {S: models[f"predictor_{S}"] for S in (L.VEHICLE.dim, L.FULL.dim)}
    amo = {m.config.state_dim: m for n, m in models.items() if n.startswith("amortized_")}
    try:
        manifest = write_bundle(args.out, preds, models["estimator"], models["outcome"], amortized=amo,
                                episodes=episodes, recorded=recorded, fp16=not args.no_fp16,
                                n_candidates=args.n_candidates, seed=args.seed, fingerprint=fingerprint,
                                truth_fingerprint=truth, inference_form=not args.paper_form, trust=trust,
                                estimator_recorded=est_recorded)
    except OSError as exc:  # a folder that cannot be written, a full disk: an older bundle there is kept whole
        raise SystemExit(f"aquawam export: --out {args.out}: {exc}") from None
    load_bundle(args.out)
    print(f"wrote {args.out}: {len(manifest['files'])} files, verified")
    for name, p in sorted(manifest["parity"].items()):
        print(f"  {name:28s} parity {p['max_error']:.2g} (tolerance {p['tolerance']:g}, {p['unit']}; {p['inputs']})")
    print(f"  trust: {trust_line(trust)}")
    return 0
