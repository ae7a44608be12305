"""Regenerate the shipped bundle from scratch: collect → train → export → check-bundle (issue 4, item 8).

    .venv/bin/python -m export.make_bundle [--out models/aquawam-v1] [--data data/aquawam-v1] [--workers 2]
                                          [--blind N]

With ``--blind N`` (default BLIND_FLIGHTS) the bundle so made (kept in WORK/bundle-stage1) then flies
N blind flights (``aquawam collect --blind N --extend``: the runtime with its DVL withheld, recorded
throughout), and the networks are trained again on the collection with them (§3.5: the estimator
learns from the runtime's own blind flights) and exported as the bundle.

Writes the bundle, ``models/training_report.json`` (the held-out report of ``aquawam train``) and
``models/make_bundle_timing.json`` (wall time of every stage and the machine). ``--ablations``
afterwards trains the Table 4 variants (without play data, without the token, amortized head) at
a reduced size next to an equally reduced reference, and writes ``models/ablation_report.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

from aquawam_edge.cli import main as aquawam
from aquawam_edge.cli_args import nonnegative_float, positive_float, positive_int, share
from export.dataset import read_settings
from export.train import ESTIMATOR_THRUSTERS, TOKEN_READS, TRAIN_PRECISIONS, bfloat16_is_fast

#: The shipped recipe: optimiser steps per network at batch 64, paper widths (384 / 96); sized so
#: that collect + train + export fit in 60 minutes on the shared 2-core machine, the two scales'
#: lanes trained side by side (``--workers``). 8000 predictor steps lower the held-out error by a
#: tenth and fit the hour too, but flew worse in the closed loop (models/README.md): not shipped.
#: The token is taught the recorded disturbance in training (``teach_token``, export.train.TokenTeacher;
#: since 2026-12-22, models/README.md "An oracle, and a token taught the truth"): it flew better
#: under DVL dropout, and the bundle's graphs and contract are those of an untaught training.
#: The estimator estimates the velocity through the water (``estimator_target``; since 2026-12-24,
#: README "The current carried"): the runtime adds the current it measured with the DVL.
#: A third of each predictor minibatch is drawn from the grasp-scale windows (``grasp_share``), and
#: the 35-dim predictor's velocity channels weigh 3 in its loss (``full_velocity_weight``; both since
#: 2026-12-25, models/README.md "Where a pulse ends"): the held-out pulse ends nearer where it ends,
#: most at 35 dims, the network the pulses fly on, and the closed loop flies as before.
RECIPE = {"steps": 1500, "estimator_steps": 1500, "outcome_steps": 1500, "batch_size": 64, "width": 384,
          "token_dim": 96, "teach_token": 1.0, "estimator_target": "through_water", "grasp_share": 1.0 / 3.0,
          "full_velocity_weight": 3.0}
#: The most predictor steps a training asked for in bfloat16 runs where the CPU has no bfloat16
#: instructions (torch emulates bfloat16 there, slower than float32): it runs in float32 at the
#: recipe's steps, which fit the hour of issue 4 on the hosts they were measured on (models/README
#: "Regenerate", "Training in bfloat16").
FLOAT32_STEPS = RECIPE["steps"]
#: The options of ``aquawam train`` that ``main`` passes to both trainings, each with the value at
#: which it is left out of the argv (untaught, no share, every channel alike); None: passed as given.
PASSED = {"teach_token": 0.0, "estimator_thrusters": None, "grasp_share": 0.0, "full_velocity_weight": 1.0,
          "full_token_reads": "all", "precision": "float32"}
#: Blind flights of the first bundle that the shipped one is trained on as well (``--blind``;
#: models/README.md "Blind flights").
BLIND_FLIGHTS = 120
#: The ablations' reduced recipe (the reference is trained with it too, so only the flag differs).
ABLATION_RECIPE = {"steps": 1200, "estimator_steps": 1, "outcome_steps": 1, "batch_size": 64, "width": 192,
                   "token_dim": 48}


def _train_argv(data: Path, out: Path, report: Path, recipe: dict, threads: int, extra=(),
                workers: int = 1) -> list[str]:
    argv = ["train", str(data), "--out", str(out), "--report", str(report), "--threads", str(threads),
            "--workers", str(workers), "--no-progress"]
    for k, v in recipe.items():
        argv += [f"--{k.replace('_', '-')}", str(v)]
    return argv + list(extra)


def _stage(timings: dict, name: str, argv: list[str]) -> None:
    t0 = time.perf_counter()
    print(f"== {name}: aquawam {' '.join(argv)}", flush=True)
    rc = aquawam(argv)
    timings[name] = round(time.perf_counter() - t0, 1)
    print(f"== {name}: {timings[name]:.0f} s", flush=True)
    if rc:
        raise SystemExit(f"make_bundle: stage {name} failed (exit {rc})")


def _has_blind_flights(data: Path) -> bool:
    gen = data / "generator.json"
    return gen.exists() and bool(read_settings(gen).get("counts", {}).get("blind"))


def make_bundle(out: Path, data: Path, work: Path, workers: int, threads: int, fresh: bool,
                blind: int = 0, recipe: dict | None = None, top_share: float = 0.0) -> dict:
    """recipe: ``aquawam train``'s options for both trainings (default RECIPE); top_share: the
    collection's ``--top-share`` (export.play.BodyOU's full-thrust regime; 0 by default)."""
    play = ["--top-share", str(top_share)] if top_share else []
    recipe = dict(RECIPE if recipe is None else recipe)
    if recipe.get("precision") == "bfloat16" and not bfloat16_is_fast():
        # emulated, bfloat16 trains slower than float32: float32 at the steps that fit the hour there
        # (the timing file records the recipe as run)
        steps = min(recipe.get("steps", FLOAT32_STEPS), FLOAT32_STEPS)
        print(f"make_bundle: this CPU has no bfloat16 instructions (AVX-512 BF16 or AMX): both trainings run in "
              f"float32, the predictors {steps} steps instead of {recipe.get('steps')} (FLOAT32_STEPS)", flush=True)
        del recipe["precision"]
        recipe["steps"] = steps
    if fresh and data.exists():
        shutil.rmtree(data)
    timings: dict = {}
    t_all = time.perf_counter()
    report = out.parent / "training_report.json"
    stage1 = work / "bundle-stage1"
    flights_begun = _has_blind_flights(data)
    if not flights_begun:  # a resumed run whose flights have begun skips to them
        _stage(timings, "collect", ["collect", str(data), "--workers", str(workers), "--no-progress", *play])
    if blind:
        if not (stage1 / "manifest.json").exists() or not flights_begun:
            _stage(timings, "train_stage1", _train_argv(data, work / "stage1", work / "stage1_report.json", recipe,
                                                        threads, workers=workers))
            _stage(timings, "export_stage1", ["export", str(work / "stage1" / "checkpoint.pt"), "--out", str(stage1),
                                              "--data", str(data)])
        _stage(timings, "collect_blind", ["collect", str(data), "--blind", str(blind), "--blind-bundle", str(stage1),
                                          "--extend", "--workers", str(workers), "--no-progress", *play])
    _stage(timings, "train", _train_argv(data, work, report, recipe, threads, workers=workers))
    _stage(timings, "export", ["export", str(work / "checkpoint.pt"), "--out", str(out), "--data", str(data)])
    _stage(timings, "check_bundle", ["check-bundle", str(out)])
    timings["total"] = round(time.perf_counter() - t_all, 1)
    size = sum(p.stat().st_size for p in out.iterdir())
    info = {"timings_s": timings, "bundle_bytes": size, "recipe": recipe, "blind_flights": blind, "top_share": top_share,
            "workers": workers, "torch_threads": threads,
            "machine": {**machine(), "load_average_at_end": os.getloadavg()}}
    (out.parent / "make_bundle_timing.json").write_text(json.dumps(info, indent=1))
    return info


def machine() -> dict:
    """What a regenerated bundle's bits depend on besides the code and the settings: the CPU (its
    family and model, and the SIMD paths numpy dispatches to on it) and the library versions. Two
    hosts that share them collect the same dataset bit for bit; an earlier host did not
    (models/README.md, "The same run on a third host")."""
    import mujoco
    import numpy as np

    from benchmarks.machine import machine_info

    simd = np.show_config(mode="dicts").get("SIMD Extensions", {})
    return {**machine_info(), "numpy_simd_found": list(simd.get("found", [])), "mujoco": mujoco.__version__}


def ablations(data: Path, work: Path, out_json: Path, threads: int) -> dict:
    """Reference (with the amortized heads beside it), without play and without token, both scales,
    at ABLATION_RECIPE; the report keeps the predictor and amortized sections of each."""
    variants = {"reference": ["--amortized"], "no_play": ["--no-play"], "no_token": ["--no-token"]}
    result, timings = {}, {}
    for name, flags in variants.items():
        rep = work / f"ablation_{name}.json"
        _stage(timings, f"ablation_{name}", _train_argv(data, work / name, rep, ABLATION_RECIPE, threads, flags))
        r = json.loads(rep.read_text())
        result[name] = {k: v for k, v in r.items() if k.startswith(("predictor_", "amortized_"))}
    summary = {"recipe": ABLATION_RECIPE, "timings_s": timings, "variants": result}
    out_json.write_text(json.dumps(summary, indent=1))
    return summary


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export.make_bundle", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("models/aquawam-v1"), help="bundle folder")
    p.add_argument("--data", type=Path, default=Path("data/aquawam-v1"), help="dataset folder (gitignored)")
    p.add_argument("--work", type=Path, default=Path("runs/aquawam-v1"), help="checkpoints (gitignored)")
    p.add_argument("--workers", type=int, default=2, help="collection processes, and training lanes side by side")
    p.add_argument("--threads", type=int, default=1, help="torch threads for training")
    p.add_argument("--fresh", action="store_true", help="delete the dataset first (default: resume it)")
    p.add_argument("--blind", type=int, default=BLIND_FLIGHTS,
                   help=f"blind flights of a first bundle to train on as well (default {BLIND_FLIGHTS}; 0: none)")
    p.add_argument("--ablations", action="store_true", help="train the ablation variants on --data instead")
    p.add_argument("--teach-token", type=nonnegative_float, default=None, metavar="WEIGHT",
                   help=f"the token's teaching weight for both trainings (default {RECIPE['teach_token']:g}, "
                        "the shipped recipe; 0: untaught)")
    p.add_argument("--estimator-thrusters", choices=ESTIMATOR_THRUSTERS, default=None,
                   help="the episodes the estimator trains on in both trainings: all (the shipped recipe) or "
                        "nominal (aquawam train --estimator-thrusters; README \"What a perfect estimator would give\")")
    p.add_argument("--grasp-share", type=share, default=None, metavar="SHARE",
                   help=f"the share of the predictors' minibatches drawn from grasp-scale windows in both "
                        f"trainings (default {RECIPE['grasp_share']:g}; aquawam train --grasp-share)")
    p.add_argument("--full-velocity-weight", type=positive_float, default=None, metavar="WEIGHT",
                   help="the weight of the velocity channels in the 35-dim predictor's loss in both trainings "
                        f"(default {RECIPE['full_velocity_weight']:g}; aquawam train --full-velocity-weight)")
    p.add_argument("--full-token-reads", choices=TOKEN_READS, default=None,
                   help="what the 35-dim predictor's token reads of its history in both trainings: all (the "
                        "shipped recipe) or vehicle (aquawam train --full-token-reads)")
    p.add_argument("--steps", type=positive_int, default=None,
                   help=f"the predictors' steps in both trainings (default {RECIPE['steps']}, the recipe's)")
    p.add_argument("--precision", choices=TRAIN_PRECISIONS, default=None,
                   help="the forward arithmetic of both trainings: float32, or bfloat16 (aquawam train "
                        "--precision; fast only on a CPU with bfloat16 instructions)")
    p.add_argument("--top-share", type=nonnegative_float, default=0.0,
                   help="the collection's share of OU regimes at full thrust along an axis (default 0)")
    a = p.parse_args(argv)
    if a.ablations:
        s = ablations(a.data, a.work / "ablations", a.out.parent / "ablation_report.json", a.threads)
        print(json.dumps(s["timings_s"], indent=1))
        return 0
    recipe = dict(RECIPE)
    if a.steps is not None:
        recipe["steps"] = a.steps
    for name, neutral in PASSED.items():
        if getattr(a, name) is not None:
            recipe[name] = getattr(a, name)
        if neutral is not None and recipe.get(name) == neutral:
            del recipe[name]  # the argv of the recipe before that option, so it trains bit for bit
    info = make_bundle(a.out, a.data, a.work, a.workers, a.threads, a.fresh, a.blind, recipe, a.top_share)
    print(json.dumps(info, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
