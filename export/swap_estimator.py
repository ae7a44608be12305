"""A bundle with its velocity estimator retrained, everything else its own: for estimator experiments.

    .venv/bin/python -m export.swap_estimator DATA --checkpoint CKPT --out OUT [--bundle models/aquawam-v1]
        [--estimator-steps 1500] [--estimator-thrusters all|nominal] [--threads 1] [--seed 0]

Trains the estimator on DATA as ``aquawam train`` does (the shipped recipe's steps and batch, the
bundle's own velocity frame, the same held-out split; its encoder started from CKPT's 19-dim
predictor, as training starts it from the predictor it trains just before; with make_bundle's
checkpoint and recipe at one thread, the same file bit for bit), and writes a copy of
the bundle with that estimator in place of its own. The manifest gets the file's SHA-256, the new
velocity scale and ``estimator_source``: the dataset's fingerprint, the checkpoint, the settings
and the held-out figures. The predictors, the outcome head, the candidates and the trust
calibration stay the bundle's, so with full sensing such a bundle flies as the original does
(the estimator acts only blind) and a dropout run (``benchmarks.blind_drift``, ``aquawam eval
--dvl-dropout``) measures the estimator alone. The shipped bundle is not made this way
(``export.make_bundle`` is, from one dataset); README "What a perfect estimator would give".

The copy is built beside OUT and renamed into place once the runtime accepts it; OUT must not exist.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from collections import Counter
from pathlib import Path

from aquawam_edge import layout as L
from aquawam_edge.cli_args import count, positive_int
from export.make_bundle import RECIPE
from export.train import ESTIMATOR_THRUSTERS

ROOT = Path(__file__).resolve().parents[1]


def swap(data: Path, checkpoint: Path, bundle: Path, out: Path, estimator_steps: int = RECIPE["estimator_steps"],
         estimator_thrusters: str = "all", seed: int = 0, progress: bool = True) -> dict:
    """Train, write OUT, return its ``estimator_source``. Raises ValueError for inputs that do not fit
    (OUT exists, no 19-dim predictor in the checkpoint) and BundleMismatchError for a copy the runtime
    would refuse (OUT is then not written)."""
    from aquawam_edge import bundle as B
    from export.dataset import BLIND_KIND, EpisodeSet
    from export.onnx_export import export_estimator, velocity_scale
    from export.train import TrainConfig, estimator_figures, load_checkpoint, nominal_thrusters, train_estimator

    out = Path(out)
    if out.exists():
        raise ValueError(f"--out {out} exists: give a new folder (the bundle it would replace is left alone)")
    source = B.load_bundle(bundle, open_sessions=False)
    models, ckpt_fingerprint, _ = load_checkpoint(checkpoint)
    predictor = models.get(f"predictor_{L.VEHICLE.dim}")
    if predictor is None:
        raise ValueError(f"{checkpoint} has no 19-dim predictor to start the estimator's encoder from")
    es = EpisodeSet.load(data)
    cfg = TrainConfig(steps=RECIPE["steps"], estimator_steps=estimator_steps, batch_size=RECIPE["batch_size"],
                      width=predictor.config.width, token_dim=predictor.config.token_dim, seed=seed,
                      estimator_target=source.manifest.get("estimator_velocity_frame", "over_ground"),
                      estimator_thrusters=estimator_thrusters, progress=progress)
    train, held = es.split(cfg.held_out_fraction, cfg.seed)
    estimator, losses = train_estimator(train, cfg, predictor)
    used = nominal_thrusters(train) if estimator_thrusters == "nominal" else train  # what train_estimator read
    estimator.eval()
    # the held-out figures as aquawam train's report has them: the blind flights apart
    flights = [e for e in held.episodes if e.kind == BLIND_KIND]
    figures = estimator_figures(estimator, held.select(lambda e: e.kind != BLIND_KIND), flights)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(bundle, tmp)
    try:
        parity = export_estimator(estimator, tmp / "estimator.onnx")
        manifest = json.loads((tmp / B.MANIFEST).read_text())
        manifest["files"]["estimator.onnx"]["sha256"] = B.sha256_file(tmp / "estimator.onnx")
        manifest["parity"]["estimator.onnx"] = {**manifest["parity"].get("estimator.onnx", {}), "max_error": parity,
                                                "inputs": "random"}
        manifest["velocity_std_m_s"] = json.loads(velocity_scale(estimator)["velocity_std_m_s"])
        info = {"tool": "export.swap_estimator", "bundle": str(bundle), "dataset_fingerprint": es.fingerprint,
                "checkpoint": str(checkpoint), "checkpoint_dataset_fingerprint": ckpt_fingerprint,
                "estimator_steps": cfg.steps_for("estimator"), "estimator_thrusters": estimator_thrusters,
                "training_episodes": dict(sorted(Counter(e.kind for e in used.episodes).items())),
                "seed": seed, "loss_first": losses[0], "loss_last": losses[-1],
                "held_out_rmse_m_s": _rmse(figures["blind"]),
                "held_out_blind_flights_rmse_m_s": _rmse(figures.get("blind_flights", {})),
                "trust": "the bundle's own calibration, not redone for this estimator"}
        manifest["estimator_source"] = info
        (tmp / B.MANIFEST).write_text(json.dumps(manifest, indent=1))
        B.load_bundle(tmp)  # what the runtime would refuse is never put in place
        tmp.rename(out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return info


def _rmse(report: dict) -> dict:
    """{window: estimator RMSE, m/s} of an estimator_report."""
    return {k: v.get("estimator_rmse_m_s") for k, v in report.items() if isinstance(v, dict)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export.swap_estimator", description=__doc__.splitlines()[0])
    p.add_argument("data", type=Path, help="folder of episodes (aquawam collect)")
    p.add_argument("--checkpoint", type=Path, required=True, help="aquawam train's checkpoint.pt (its predictor_19)")
    p.add_argument("--bundle", type=Path, default=ROOT / "models" / "aquawam-v1")
    p.add_argument("--out", type=Path, required=True, help="the new bundle folder (must not exist)")
    p.add_argument("--estimator-steps", type=positive_int, default=RECIPE["estimator_steps"])
    p.add_argument("--estimator-thrusters", choices=ESTIMATOR_THRUSTERS, default="all",
                   help="train on every episode (as shipped) or on those whose thrusters all ran at full efficiency")
    p.add_argument("--threads", type=positive_int, default=1,
                   help="torch threads (default 1: make_bundle's, whose estimator it then gives bit for bit)")
    p.add_argument("--seed", type=count, default=0)
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    import torch

    from aquawam_edge.errors import AquawamError

    torch.set_num_threads(a.threads)
    try:
        info = swap(a.data, a.checkpoint, a.bundle, a.out, a.estimator_steps, a.estimator_thrusters, a.seed,
                    progress=not a.no_progress)
    except (ValueError, OSError, AquawamError) as exc:
        print(f"swap_estimator: {exc}", file=sys.stderr)
        return 2
    rmse = info["held_out_rmse_m_s"]
    kinds = info["training_episodes"]
    print(f"wrote {a.out}: estimator from {a.data} ({info['dataset_fingerprint'][:8]}…, thrusters "
          f"{a.estimator_thrusters}, {info['estimator_steps']} steps) on {sum(kinds.values())} training episodes ("
          + ", ".join(f"{k} {n}" for k, n in kinds.items()) + "); held-out RMSE "
          + ", ".join(f"{k} {100 * v:.2f} cm/s" for k, v in rmse.items() if v is not None))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
