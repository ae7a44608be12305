"""Two `aquawam eval` runs trial by trial: successes per family in each, the trials one won and the other
lost, and a two-sided sign test on those (are the runs different, or is it the spread of retraining?).

    .venv/bin/python -m benchmarks.compare_runs runs/eval/A runs/eval/B [--before SECONDS]

Only trials recorded in both runs count, each judged from its saved trajectory by the official judge
as the code has it now (as `aquawam eval`'s table is). ``--before S`` also counts, per run and family, the successes that ended
within S seconds (e.g. 30: the grasps done before the DVL dropout protocol loses the lock).
"""

from __future__ import annotations

import argparse
from math import comb
from pathlib import Path

from sim.tasks.records import RecordStore


def sign_test(wins: int, losses: int) -> float:
    """Two-sided p of ``wins`` against ``losses`` if either were equally likely (ties left out)."""
    n, k = wins + losses, min(wins, losses)
    return 1.0 if n == 0 else min(1.0, 2.0 * sum(comb(n, i) for i in range(k + 1)) / 2 ** n)


def compare(a: Path, b: Path, before_s: float | None = None, rejudge: bool = True) -> dict:
    """rejudge: judge each trial from its saved trajectory (default); False: the verdicts as recorded."""
    def records(folder: Path) -> dict:
        store = RecordStore(folder)
        return {r.key: r for r in (store.rescore("official") if rejudge else store.load())}

    ra, rb = records(a), records(b)
    keys = sorted(set(ra) & set(rb))
    families: dict[str, list[int]] = {}
    for k in keys:
        f = families.setdefault(ra[k].family, [0, 0, 0])
        f[0] += ra[k].success
        f[1] += rb[k].success
        f[2] += 1
    lost = [k for k in keys if ra[k].success and not rb[k].success]
    gained = [k for k in keys if rb[k].success and not ra[k].success]
    out = {"trials": len(keys), "families": {f: {"a": x, "b": y, "n": n} for f, (x, y, n) in families.items()},
           "lost": lost, "gained": gained, "sign_test_p": sign_test(len(gained), len(lost))}
    if before_s is not None:
        out["successes_before_s"] = {f: {name: sum(r[k].success and r[k].duration_s < before_s
                                                   for k in keys if ra[k].family == f)
                                         for name, r in (("a", ra), ("b", rb))} for f in families}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.compare_runs", description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path, help="an `aquawam eval --out` folder")
    p.add_argument("b", type=Path)
    p.add_argument("--before", type=float, default=None, help="also count successes ending within this many s")
    p.add_argument("--as-recorded", action="store_true",
                   help="the verdicts the runs recorded, not re-judged from their trajectories")
    a = p.parse_args(argv)
    for run in (a.a, a.b):
        if not (run / "records.jsonl").exists():
            raise SystemExit(f"{run}: no records.jsonl (not an `aquawam eval` run folder)")
    r = compare(a.a, a.b, a.before, rejudge=not a.as_recorded)
    print(f"{r['trials']} trials in both runs")
    for f, c in r["families"].items():
        print(f"  {f:14s} {c['a']:4d} -> {c['b']:4d} of {c['n']}")
    print(f"B lost {len(r['lost'])} and gained {len(r['gained'])} trials: "
          f"two-sided sign test p = {r['sign_test_p']:.3f}")
    for f, s in r.get("successes_before_s", {}).items():
        print(f"  {f:14s} successes ending within {a.before:g} s: A {s['a']}, B {s['b']}")
    for k in r["lost"]:
        print(f"  lost   {k[0]} #{k[1]}")
    for k in r["gained"]:
        print(f"  gained {k[0]} #{k[1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
