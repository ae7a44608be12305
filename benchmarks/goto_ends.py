"""Where an eval run's gotos ended: each goto trial re-judged from its saved trajectory, its distance
from the last waypoint when the program ended it (the judge's ``end_error_m``; the ball is 1.0 m),
and their quartiles.

    .venv/bin/python -m benchmarks.goto_ends RUN [RUN ...] [--json PATH]

Under DVL dropout the program ends a goto where the dead-reckoned pose enters the program's 0.9 m,
so the end error is the dead reckoning's drift plus up to that 0.9 m (README "The current carried").
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from aquawam_edge.atomic import atomic_write_text, json_finite


def goto_ends(folder: Path) -> dict:
    """{n, successes, end_error_m (sorted), quartiles_m} over the run's goto trials."""
    from sim.tasks.judges import get_judge
    from sim.tasks.records import RecordStore
    from sim.tasks.worlds import trial_spec

    if not (Path(folder) / "records.jsonl").exists():
        raise SystemExit(f"goto_ends: {folder}: no records.jsonl (not an `aquawam eval` run folder)")
    store, judge = RecordStore(Path(folder)), get_judge("official")
    ends, ok = [], 0
    for r in store.load():
        if not r.task.startswith("goto"):
            continue
        v = judge(trial_spec(r.task, r.trial, r.perturbation, r.dvl_dropout), store.trajectory(r))
        ends.append(float(v.details["end_error_m"]))
        ok += bool(v.success)
    e = np.sort(np.asarray(ends, np.float64))
    return {"run": str(folder), "n": len(e), "successes": ok, "end_error_m": e.tolist(),
            "quartiles_m": np.quantile(e, [0.25, 0.5, 0.75]).tolist() if len(e) else None}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.goto_ends", description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    out = [goto_ends(f) for f in a.runs]
    for r in out:
        q = "none" if r["quartiles_m"] is None else " / ".join(f"{x:.2f}" for x in r["quartiles_m"])
        print(f"{r['run']}: {r['successes']}/{r['n']} gotos within the 1.0 m ball; end error quartiles {q} m")
    if a.json:
        atomic_write_text(a.json, json.dumps(json_finite(out)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
