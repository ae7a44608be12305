"""The velocity estimators of checkpoints on a collection's held-out blind flights (issue 4 item 3).

    python -m export.blind_flights CKPT [CKPT ...] [--data data/aquawam-v1d] [--json PATH]

Blind flights (``aquawam collect … --blind N``, export.play.blind) are the runtime's own flights with
its DVL withheld from a drawn time on and recorded throughout. The collection is split as training
splits it (the default held-out fraction and seed), so a checkpoint trained on that collection has
seen none of these flights, and one trained before blind flights existed has seen none either.
Windows start where the DVL was withheld; the estimator against IMU integration, as in the training
report.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from export.cli_train import _finite
from export.dataset import BLIND_KIND, EpisodeSet
from export.train import estimator_report, held_out, load_checkpoint


def held_out_flights(es: EpisodeSet) -> EpisodeSet:
    flights = [e for e in held_out(es).episodes if e.kind == BLIND_KIND]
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
    flights = held_out_flights(es)
    out = {"data": str(a.data), "dataset_fingerprint": es.fingerprint,
           "n_flights": len(flights.episodes), "checkpoints": {}}
    print(f"{len(flights.episodes)} held-out blind flights of {a.data}, from where the DVL was withheld")
    print(f"{'checkpoint':40s} {'window':>6s} {'windows':>7s} {'estimator cm/s':>14s} {'IMU cm/s':>9s} {'ratio':>7s}")
    for ck in a.checkpoints:
        models, fp, _ = load_checkpoint(ck)
        if "estimator" not in models:
            raise SystemExit(f"{ck}: no estimator in this checkpoint")
        r = estimator_report(models["estimator"], flights, withheld_only=True)
        out["checkpoints"][str(ck)] = {"dataset_fingerprint": fp, **r}
        for k, v in r.items():
            if isinstance(v, dict) and "ratio" in v:
                print(f"{str(ck):40s} {k:>6s} {v['n_windows']:7d} {100 * v['estimator_rmse_m_s']:14.2f} "
                      f"{100 * v['imu_integration_rmse_m_s']:9.1f} {v['ratio']:7.4f}")
    if a.json:
        a.json.write_text(json.dumps(_finite(out), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
