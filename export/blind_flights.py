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
from export.dataset import BLIND_KIND, EpisodeSet
from export.train import estimator_report, held_out, load_checkpoint


def held_out_flights(es: EpisodeSet, config: dict | None = None) -> EpisodeSet:
    """The blind flights that training with ``config`` (a checkpoint's ``extra["report"]["config"]``;
    TrainConfig's defaults where absent) held out of ``es``."""
    flights = [e for e in held_out(es, config).episodes if e.kind == BLIND_KIND]
    if not flights:
        raise SystemExit(f"{es.source}: no held-out blind flights (collect some with --blind N --extend)")
    return EpisodeSet(flights)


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
