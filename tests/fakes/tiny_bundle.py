"""A randomly initialised bundle of tiny networks (width 16, token 4, seed 0), written by the real
exporter: what the bundle and runtime tests load. Needs torch; callers skip without it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

TINY = dict(width=16, token_dim=4)


def write_tiny_bundle(out: Path, fp16: bool = False) -> Path:
    import torch

    from aquawam_edge import layout as L
    from export.models import (EstimatorConfig, OutcomeConfig, OutcomeHead, Predictor, PredictorConfig,
                               VelocityEstimator)
    from export.onnx_export import write_bundle

    torch.manual_seed(0)
    preds = {S: Predictor(PredictorConfig(state_dim=S, **TINY)) for S in (L.VEHICLE.dim, L.FULL.dim)}
    est = VelocityEstimator(EstimatorConfig(head_width=8, **TINY))
    write_bundle(out, preds, est, OutcomeHead(OutcomeConfig(width=8)), n_candidates=8, fp16=fp16)
    return out


def copy_bundle(src: Path, tmp: Path) -> Path:
    """A copy of the bundle at ``src`` in ``tmp`` / "b", to corrupt."""
    return Path(shutil.copytree(src, tmp / "b"))


def read_manifest(path: Path) -> dict:
    return json.loads((path / "manifest.json").read_text())


def write_manifest(path: Path, m) -> None:
    (path / "manifest.json").write_text(json.dumps(m))
