"""The velocity estimators of checkpoints on a collection's held-out blind flights (issue 4 item 3).

    python -m export.blind_flights CKPT [CKPT ...] [--data data/aquawam-v1d] [--json PATH]

Blind flights (``aquawam collect … --blind N``, export.play.blind) are the runtime's own flights with
its DVL withheld from a drawn time on and recorded throughout. The collection is split as each
checkpoint's training split it (the held-out fraction and seed of its recorded config), so a checkpoint
trained on that collection has seen none of its flights, and one trained before blind flights existed
has seen none either.
Windows start where the DVL was withheld; the estimator against IMU integration, as in the training
report.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from aquawam_edge.atomic import atomic_write_text, json_finite
from export.dataset import BLIND_KIND, EpisodeSet, fingerprint
from export.train import estimator_report, held_out, load_checkpoint


def held_out_flights(es: EpisodeSet, config: dict | None = None) -> EpisodeSet:
    """The blind flights that training with ``config`` (a checkpoint's ``extra["report"]["config"]``;
    TrainConfig's defaults where absent) held out of ``es``."""
    flights = [e for e in held_out(es, config).episodes if e.kind == BLIND_KIND]
    if not flights:
        raise SystemExit(f"{es.source}: no held-out blind flights (collect some with --blind N --extend)")
    return EpisodeSet(flights)


def _without_flights(es: EpisodeSet) -> str:
    """The fingerprint ``es`` had before its blind flights were added (``aquawam collect --extend``):
    its other episodes under its settings less the blind kind (export.collect's settings without
    blind flights: no count, duration or bundle for them; ``blind_bundle…`` keys in every format)."""
    settings = dict(es.settings)
    for key in ("counts", "seconds"):
        if isinstance(settings.get(key), dict):
            settings[key] = {k: v for k, v in settings[key].items() if k != BLIND_KIND}
    for k in [k for k in settings if k.startswith("blind_")]:  # the flights' bundle, as each format named it
        del settings[k]
    return fingerprint(tuple(e for e in es.episodes if e.kind != BLIND_KIND), settings)


def check_unseen(ck: Path, flights: EpisodeSet, es: EpisodeSet, fp: str, report: dict) -> None:
    """SystemExit unless checkpoint ``ck`` (trained on the dataset of fingerprint ``fp``, its report
    ``report``) trained on none of ``flights``: the split is the checkpoint's own only on the dataset
    it was trained on; on that collection extended by more flights it can hold flights it trained on.
    Known when its report lists the flights it trained on (since 2026-12-24), when it was trained on
    ``es`` itself, or on ``es`` before its blind flights were added (a first bundle: none seen)."""
    names = {e.name for e in flights.episodes}
    trained = report.get("episodes", {}).get("blind_trained")
    if trained is not None:
        seen = sorted(names & set(trained))
        if seen:
            raise SystemExit(f"{ck}: trained on {len(seen)} of these held-out flights ({', '.join(seen[:3])}"
                             f"{' …' if len(seen) > 3 else ''}): the split of {es.source} is not its own; "
                             "score it on the collection it was trained on")
        return
    if fp not in (es.fingerprint, _without_flights(es)):
        raise SystemExit(f"{ck}: trained on dataset {fp[:16]}…, not {es.source} ({es.fingerprint[:16]}…) nor "
                         "that collection before its blind flights, and its report (from before 2026-12-24) does "
                         "not list the flights it trained on: this split may hold some; score it on its own dataset")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export.blind_flights", description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+", type=Path)
    p.add_argument("--data", type=Path, default=Path("data/aquawam-v1d"))
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args(argv)
    es = EpisodeSet.load(a.data)
    out = {"data": str(a.data), "dataset_fingerprint": es.fingerprint, "checkpoints": {}}
    print(f"held-out blind flights of {a.data} (each checkpoint's own split), from where the DVL was withheld")
    print(f"{'checkpoint':40s} {'window':>6s} {'windows':>7s} {'estimator cm/s':>14s} {'IMU cm/s':>9s} {'ratio':>7s}")
    for ck in a.checkpoints:
        models, fp, extra = load_checkpoint(ck)
        if "estimator" not in models:
            raise SystemExit(f"{ck}: no estimator in this checkpoint")
        # its own split: with another --seed or --held-out, the default split holds flights it trained on
        flights = held_out_flights(es, extra.get("report", {}).get("config"))
        check_unseen(ck, flights, es, fp, extra.get("report", {}))
        r = estimator_report(models["estimator"], flights, withheld_only=True)
        out["checkpoints"][str(ck)] = {"dataset_fingerprint": fp, "n_flights": len(flights.episodes),
                                       "flights": [e.name for e in flights.episodes], **r}
        for k, v in r.items():
            if isinstance(v, dict) and "ratio" in v:
                print(f"{str(ck):40s} {k:>6s} {v['n_windows']:7d} {100 * v['estimator_rmse_m_s']:14.2f} "
                      f"{100 * v['imu_integration_rmse_m_s']:9.1f} {v['ratio']:7.4f}")
    if a.json:
        atomic_write_text(a.json, json.dumps(json_finite(out), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
