"""The decisions with and without the token's GRU run ahead over the rows a history shares with the
last one (or, with ``--lever ahead``, with and without the whole token computed the tick before),
in one process, call by call.

    .venv/bin/python -m benchmarks.prefix_ab [--bundle B] [--runs 300] [--warmup 20] [--lever prefix|ahead]
        [--json PATH]

Two planners over the same bundle, one whose predictors prepare the next history's first 16 − K
rows between decisions (OnnxPredictor.prepare_history, Planner.prepare) and one whose predictors
compute every token over all 16 rows, decide on the same observations (`benchmarks.latency`'s
scenes, K steps apart on one descent), alternating call by call with their order swapped every
call, each followed untimed by its prepare(). The host's drift then falls on both alike, which
`benchmarks.latency_ab` (separate processes, minutes apart) cannot promise for a change of a few
tenths of a millisecond. Both planners must choose the same plans and futures, bit for bit, or it
stops. Prints, and with ``--json`` writes, each workload's p50s, the median of the paired
differences (with − without) and how many calls were faster.

``--lever ahead``: both planners prepare the rows ahead; one of them also computes the next
decision's token on its history after its prepare() (Planner.prepare_next, what the bridge's
decision worker does the tick before a decision, DecisionWorker.ahead), so its decisions find it.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from aquawam_edge.cli_args import count, positive_int
from benchmarks.machine import write_results


LEVERS = ("prefix", "ahead")


def measure(bundle_path: Path, runs: int, warmup: int, lever: str = "prefix") -> dict:
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import networks_from_bundle
    from aquawam_edge.sessions import SessionConfig
    from benchmarks.latency import Cycle, rolling_histories, scene, token_runs

    bundle = load_bundle(bundle_path)
    config = SessionConfig(intra_op_threads=1, inter_op_threads=1)
    if lever not in LEVERS:
        raise ValueError(f"lever must be one of {LEVERS}, got {lever!r}")
    ahead = lever == "ahead"
    nets = {on: networks_from_bundle(bundle, config, max_batch=256, history_prefix=on or ahead) for on in (True, False)}
    if nets[True].vehicle.gru_split is None:
        raise SystemExit(f"{bundle_path}: its predictors have no GRU to run ahead (graph_split.split_at_gru)")
    planners = {on: n.planner() for on, n in nets.items()}
    out = {}
    for name, visible in (("cruise_decision", False), ("pulse_decision", True)):
        observations = rolling_histories(scene(visible))
        # one cycle per planner, in step: each call decides on the same observation in both; between
        # calls each prepares, and with the lever ahead the first also computes the next token
        cycles = {on: Cycle(planners[on], observations, ahead=ahead and on) for on in planners}
        ms = {True: np.empty(runs), False: np.empty(runs)}
        for i in range(warmup + runs):
            decided = {}
            for on in ((True, False) if i % 2 == 0 else (False, True)):
                t0 = time.perf_counter()
                decided[on] = cycles[on]()
                took = (time.perf_counter() - t0) * 1e3
                cycles[on].between()
                if i >= warmup:
                    ms[on][i - warmup] = took
            a, b = decided[True], decided[False]
            if not (a.mode == b.mode and np.array_equal(a.plan, b.plan) and np.array_equal(a.future, b.future)):
                raise SystemExit(f"{name} call {i}: the planners decided differently ({a.mode}, {b.mode})")
        diff = ms[True] - ms[False]
        out[name] = {"p50_ms": float(np.median(ms[True])), "without_p50_ms": float(np.median(ms[False])),
                     "median_change_ms": float(np.median(diff)), "faster_calls": int((diff < 0).sum()), "runs": runs}
    out["token_runs"] = {str(on).lower(): token_runs(nets[on]) for on in nets}
    out["lever"] = lever
    return out


def main(argv: list[str] | None = None) -> int:
    from benchmarks.latency import given_or_shipped_bundle

    p = argparse.ArgumentParser(prog="python -m benchmarks.prefix_ab", description=__doc__.splitlines()[0])
    p.add_argument("--bundle", type=Path, default=None, help="model bundle (default: the shipped one)")
    p.add_argument("--runs", type=positive_int, default=300, help="timed calls per workload and planner")
    p.add_argument("--warmup", type=count, default=20, help="untimed calls first")
    p.add_argument("--lever", choices=LEVERS, default="prefix",
                   help="prefix: the GRU over the shared rows run ahead (default); ahead: the whole token the "
                        "tick before the decision, both planners with the prefix")
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    args = p.parse_args(argv)
    res = measure(given_or_shipped_bundle(args.bundle), args.runs, args.warmup, args.lever)
    for name in ("cruise_decision", "pulse_decision"):
        r = res[name]
        print(f"{name:<16} with {r['p50_ms']:.2f} ms, without {r['without_p50_ms']:.2f} ms (p50); median change "
              f"{r['median_change_ms']:+.2f} ms, faster in {r['faster_calls']}/{r['runs']} calls; the same plans")
    with_, without = res["token_runs"]["true"], res["token_runs"]["false"]
    print(f"{args.lever}: tokens (whole / from the prepared rows / of those, computed before their decision): "
          f"with {with_['whole']} / {with_['rest']} / {with_['ahead']}, "
          f"without {without['whole']} / {without['rest']} / {without['ahead']}")
    write_results(args.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
