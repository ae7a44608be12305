"""Where a decision's time goes: the pieces of the cruise and the pulse decision, timed inside decide().

    .venv/bin/python -m benchmarks.decision_profile [--bundle B] [--runs 300] [--warmup 20] [--gap-ms 2]
        [--no-pin] [--no-token-ahead] [--json PATH]

One planner over the bundle, as the runtime builds it (two batch shards, pinned unless --no-pin, the
token split and its prepared rows), decides on `benchmarks.latency`'s scenes (64 observations K steps
apart on one descent). Each decision follows a pause of --gap-ms and is followed by its untimed
prepare() and, unless --no-token-ahead, the next decision's token on its history (Planner.prepare_next,
the bridge's tick before a decision), as in `aquawam bench`. The pieces are wrapped on this planner, its candidate sets and its
predictors, and also the planner module's score and track functions. A piece is timed only while
decide() runs: what prepare() does between decisions is not counted. The pieces are the input check,
the candidates' build, the token, the rollout, the object track, the scores, the output check and the
gripper (the outcome head). "other" is the rest of decide(): the goal, the levelling, the selection.
Each wrapper adds a Python call and two clock reads to its piece, so a decision runs a little slower
here than in the bench.

For each piece it prints the calls per decision, the p50 over decisions of its calls' time summed,
and that p50's share of the decision's p50. With ``--json`` it writes the same.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

import numpy as np

from aquawam_edge.cli_args import count, nonnegative_float, positive_int
from benchmarks.machine import write_results

#: (piece, where, attribute): ``where`` names an object of :func:`_targets`.
PIECES = (
    ("input check", "planner", "_load"),
    ("candidates", "pulses", "build"),
    ("candidates", "cruise", "build_round1"),
    ("candidates", "cruise", "build_round2"),
    ("token", "vehicle", "_run_token"),
    ("token", "full", "_run_token"),
    ("rollout", "vehicle", "_run_sharded"),
    ("rollout", "full", "_run_sharded"),
    ("object track", "module", "track_static_object"),
    ("scores", "module", "J"),
    ("scores", "module", "J_pulse"),
    ("output check", "planner", "_output_ok"),
    ("gripper", "planner", "_gripper"),
)
WORKLOADS = (("cruise_decision", False), ("pulse_decision", True))


def _targets(planner) -> dict:
    import aquawam_edge.planner as planner_module

    return {"planner": planner, "pulses": planner.pulses, "cruise": planner.cruise,
            "vehicle": planner.vehicle, "full": planner.full, "module": planner_module}


class Profiler:
    """Wraps the pieces of one planner; ``record`` is on only inside decide()."""

    def __init__(self, planner) -> None:
        self.planner = planner
        self.record = False
        self.spent: dict[str, float] = {}  # this decision's time per piece, s
        self.calls: dict[str, int] = {}
        self._undo: list[tuple[object, str, object, bool]] = []
        for piece, where, name in PIECES:
            obj = _targets(planner)[where]
            if not hasattr(obj, name):  # a predictor without the token split has no _run_token calls
                continue
            self._wrap(obj, name, piece)

    def _wrap(self, obj, name: str, piece: str) -> None:
        fn = getattr(obj, name)
        own = name in vars(obj)  # an instance attribute (or a module's) to put back, else the class's method

        @functools.wraps(fn)
        def timed(*a, **k):
            if not self.record:
                return fn(*a, **k)
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.spent[piece] = self.spent.get(piece, 0.0) + time.perf_counter() - t0
                self.calls[piece] = self.calls.get(piece, 0) + 1

        setattr(obj, name, timed)
        self._undo.append((obj, name, fn, own))

    def decide(self, obs):
        """One decision with its pieces timed: (decision, total s, {piece: s}, {piece: calls})."""
        self.spent, self.calls, self.record = {}, {}, True
        t0 = time.perf_counter()
        try:
            d = self.planner.decide(obs)
        finally:
            total = time.perf_counter() - t0
            self.record = False
        return d, total, self.spent, self.calls

    def close(self) -> None:
        for obj, name, fn, own in reversed(self._undo):
            if own:
                setattr(obj, name, fn)
            else:
                delattr(obj, name)
        self._undo = []


def profile_workload(prof: Profiler, observations: list, mode: str, runs: int, warmup: int, gap_s: float,
                     ahead: bool = True) -> dict:
    from benchmarks.latency import Cycle

    cycle = Cycle(prof.planner, observations, ahead)
    totals = np.empty(runs)
    spent: dict[str, np.ndarray] = {}
    calls: dict[str, int] = {}
    for i in range(warmup + runs):
        if gap_s:
            time.sleep(gap_s)
        d, total, s, c = prof.decide(cycle.next_observation())
        if d.mode != mode:
            raise SystemExit(f"the benchmark scene meant a {mode} decision, got {d.mode}: {d.reason}")
        cycle.between()  # prepare(), and the tick before the next decision, as in `aquawam bench`
        if i < warmup:
            continue
        j = i - warmup
        totals[j] = total
        for piece, sec in s.items():
            if piece not in spent:
                spent[piece] = np.zeros(runs)
            spent[piece][j] = sec
            calls[piece] = calls.get(piece, 0) + c[piece]
    p50 = float(np.median(totals)) * 1e3
    pieces = {piece: {"calls_per_decision": calls[piece] / runs, "p50_ms": float(np.median(v)) * 1e3,
                      "share": float(np.median(v)) * 1e3 / p50} for piece, v in spent.items()}
    other = totals - sum(spent.values())
    return {"runs": runs, "decision_p50_ms": p50, "pieces": pieces, "other_p50_ms": float(np.median(other)) * 1e3}


def measure(bundle_path: Path, runs: int, warmup: int, gap_s: float, pin: bool = True, ahead: bool = True) -> dict:
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import networks_from_bundle
    from aquawam_edge.sessions import SessionConfig
    from benchmarks.latency import rolling_histories, scene, token_runs
    from benchmarks.machine import machine_info

    nets = networks_from_bundle(load_bundle(bundle_path), SessionConfig(intra_op_threads=1, inter_op_threads=1),
                                max_batch=256, pin=pin)
    prof = Profiler(nets.planner())
    try:
        out = {name: profile_workload(prof, rolling_histories(scene(visible)), name.split("_")[0], runs, warmup,
                                      gap_s, ahead) for name, visible in WORKLOADS}
    finally:
        prof.close()
    out["token_runs"] = token_runs(nets)
    out["shards"], out["cpus"] = nets.vehicle.shards, list(nets.cpus) if nets.cpus else None
    out["machine"], out["gap_ms"], out["token_ahead"] = machine_info(), gap_s * 1e3, ahead
    return out


def table(res: dict) -> str:
    lines = []
    for name, _ in WORKLOADS:
        r = res[name]
        lines.append(f"{name}: p50 {r['decision_p50_ms']:.2f} ms over {r['runs']} decisions")
        lines.append(f"  {'piece':<14} {'calls':>6} {'p50 ms':>8} {'share':>6}")
        for piece, p in sorted(r["pieces"].items(), key=lambda kv: -kv[1]["p50_ms"]):
            lines.append(f"  {piece:<14} {p['calls_per_decision']:>6.2f} {p['p50_ms']:>8.3f} {p['share']:>6.1%}")
        other = r["other_p50_ms"]
        lines.append(f"  {'other':<14} {'':>6} {other:>8.3f} {other / r['decision_p50_ms']:>6.1%}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from benchmarks.latency import given_or_shipped_bundle

    p = argparse.ArgumentParser(prog="python -m benchmarks.decision_profile", description=__doc__.splitlines()[0])
    p.add_argument("--bundle", type=Path, default=None, help="model bundle (default: the shipped one)")
    p.add_argument("--runs", type=positive_int, default=300, help="timed decisions per workload")
    p.add_argument("--warmup", type=count, default=20, help="untimed decisions first")
    p.add_argument("--gap-ms", type=nonnegative_float, default=2.0, help="an untimed pause before each decision")
    p.add_argument("--no-pin", action="store_true", help="leave the shards' threads to the OS")
    p.add_argument("--no-token-ahead", action="store_true",
                   help="leave each decision's token to the decision (as `aquawam bench --no-token-ahead`)")
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    args = p.parse_args(argv)
    res = measure(given_or_shipped_bundle(args.bundle), args.runs, args.warmup, args.gap_ms / 1e3,
                  pin=not args.no_pin, ahead=not args.no_token_ahead)
    print(table(res))
    write_results(args.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
