"""`aquawam bench`: latency of one decision and of imagine(), onnxruntime against the same networks in
PyTorch eager, interleaved in one process (issue 5 item 6, DESIGN.md §12).

Workloads: a two-round cruise decision (2 × 128 candidates, S = 19), a pulse decision (101 candidates,
S = 35, the outcome head on the chosen future), and imagine() alone at B = 1 … 1024. Each decision
sees a history it has not seen, K steps on from the last one's as a vehicle's next decision is (they
cycle through N_HISTORIES windows of one slow descent, ``rolling_histories``), so it computes its
disturbance token once, as a vehicle's every decision does, and both frameworks share it between a
decision's imagine calls (benchmarks.torch_eager.TorchPredictor does as the onnxruntime split at the
token does). Its first 16 − K rows are the last decision's last ones, so the GRU over them is run by
the ``prepare()`` after the last decision (below) where the predictor can (both frameworks can); the
JSON's ``token_runs`` counts the tokens computed whole and from such a prefix, and the decisions
that found theirs computed before they came (``ahead``, below). imagine() alone runs
on one history, its token computed once, as a decision's second round. (Before 2026-12-15 19:13 the
decisions repeated one observation: onnxruntime's token was never recomputed while torch's was,
twice per decision; until 19:50 they cycled through 8 histories that shared no rows.) Each is run
``--warmup`` times, then ``--runs`` times with onnxruntime and torch alternating (call by call, or in
blocks of ``--block`` calls; their order swapped every block); p50/p95/p99/max are over the timed runs
(time.perf_counter). The ratio comes from these interleaved runs; the decisions and imagine at
B = 128 are then timed again with onnxruntime alone (``alone`` in the JSON), as on a vehicle, where no
second framework's weights go through the caches between two decisions. After each decision its
planner's ``prepare()`` runs untimed, as the runtime runs it after publishing a decision (the next
decision's random draws and the GRU over the rows its history will share,
aquawam_edge.planner.Planner.prepare), and then, unless ``--no-token-ahead``, the next decision's
token on its history, as the bridge's decision worker computes it the tick before that decision
(``Cycle.between``, Planner.prepare_next; since 2026-12-24 session 36: decision figures before it
include the token's last rows, ≈ 0.4 ms). The fp32 matmul peak is measured first, before the runtime's sessions exist,
again right before and right after each alone block with a FLOP count (``matmul_around_gflops``),
and after the last workload; the highest is the peak the FLOP rates are a fraction of (this host's
speed drifts over a run's minutes, and the higher peak gives the lower, safer fraction). An alone
block's ``peak_fraction_around`` is its fraction of the higher of the two measured around it: the
rate of the same minutes, where the peak may come from another phase of the host. The predictor's
FLOPs are counted from its weight shapes: imagine()'s whole, and a decision's candidate rows
(``_decision_gflop``; since 2026-12-22), so a decision's GFLOP/s and fraction of peak say how near
its GEMM floor it runs on whatever host it runs on. A printed table and, with ``--json``, a file; times are never judged
here, only ``--guard`` (the onnxruntime path must not be slower than torch eager for imagine at
B = 128, measured in this run).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from aquawam_edge.atomic import atomic_write_text
from aquawam_edge.bundle import PRECISIONS
from aquawam_edge.cli_args import count, nonnegative_float, positive_int, unwritable_file
from aquawam_edge.layout import (COMMAND_DIM, COMMAND_HIGH, COMMAND_LOW, FULL, HISTORY, VEHICLE, H, K, hover_state,
                                 steady_history)
from benchmarks.machine import machine_info, matmul_peak_gflops, predictor_flops

ROOT = Path(__file__).resolve().parents[1]
BATCHES = (1, 32, 128, 256, 512, 1024)
#: Workloads also timed with onnxruntime alone (no torch call between its calls, as on a vehicle).
ALONE = ("cruise_decision", "pulse_decision", "imagine_b128")
RUNS, WARMUP = 200, 20
QUICK_RUNS, QUICK_WARMUP = 20, 3
PARITY_TOL = 1e-3  #: max |onnxruntime − torch| over imagine(), state units, for the torch column to count


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bundle", type=Path, default=None,
                   help="model bundle (default: the shipped one in models/, else a random full-size one in a temp dir)")
    p.add_argument("--runs", type=positive_int, default=None,
                   help=f"timed runs per workload and framework (default {RUNS}; {QUICK_RUNS} with --quick)")
    p.add_argument("--warmup", type=count, default=None,
                   help=f"untimed runs first (default {WARMUP}; {QUICK_WARMUP} with --quick)")
    p.add_argument("--quick", action="store_true",
                   help=f"CI: {QUICK_RUNS} runs, {QUICK_WARMUP} warm-up (unless --runs / --warmup say otherwise)")
    p.add_argument("--threads", type=positive_int, default=2,
                   help="cores each framework gets: torch's threads, onnxruntime's shards (default 2)")
    p.add_argument("--shards", type=positive_int, default=None,
                   help="run imagine()'s batch as this many shards on their own threads, one onnxruntime "
                        "intra-op thread each (OnnxPredictor shards; default: --threads); 1 with --threads N "
                        "uses an intra-op pool of N threads instead")
    p.add_argument("--batches", type=positive_int, nargs="+", default=list(BATCHES), help="imagine() batch sizes")
    p.add_argument("--precision", choices=PRECISIONS, default="float32",
                   help="the predictors' graphs onnxruntime runs: float32, or the bundle's float16 variant "
                        "(checked against the fp32 graphs at start-up; torch eager runs the fp32 ones)")
    p.add_argument("--no-torch", action="store_true", help="skip the PyTorch eager column")
    p.add_argument("--no-pin", action="store_true",
                   help="leave onnxruntime's shard threads unpinned (default: each shard on its own CPU, as "
                        "`aquawam run`; torch eager and the matmul peak always run unpinned)")
    p.add_argument("--no-token-split", action="store_true",
                   help="run the predictors as whole graphs (token recomputed in every imagine call)")
    p.add_argument("--no-history-prefix", action="store_true",
                   help="compute every decision's token over all 16 rows, not from the GRU state over the rows "
                        "it shares with the last decision's history (prepared between decisions)")
    p.add_argument("--no-token-ahead", action="store_true",
                   help="leave each decision's token to the decision, not computed the tick before it on the "
                        "history the bridge then knows (Planner.prepare_next)")
    p.add_argument("--gap-ms", type=nonnegative_float, default=2.0,
                   help="untimed pause before each timed call, ms (default 2; see measure())")
    p.add_argument("--block", type=positive_int, default=1,
                   help="calls of one framework in a row before the other's (default 1: strictly alternating; "
                        "see measure())")
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    p.add_argument("--guard", action="store_true",
                   help="exit 3 if onnxruntime's imagine at B=128 p50 is slower than torch eager's in this run, "
                        "4 if there was no torch eager run to compare with (torch missing, parity failed, --no-torch)")


# --- the bundle and the scenes -------------------------------------------------------------------

def shipped_bundle() -> Path | None:
    """models/ itself, or the first folder under it, holding a manifest.json."""
    models = ROOT / "models"
    if (models / "manifest.json").is_file():
        return models
    found = sorted(p.parent for p in models.glob("*/manifest.json")) if models.is_dir() else []
    return found[0] if found else None


def given_or_shipped_bundle(path: Path | None) -> Path:
    """``path``, or the shipped bundle when none is given; stops if there is neither."""
    bundle = path or shipped_bundle()
    if bundle is None:
        raise SystemExit("no bundle in models/ and none given (--bundle)")
    return bundle


def resolve_bundle(path: Path | None, tmp: Path) -> tuple[Path, str]:
    """(bundle folder, where it came from); a random one needs torch (export.random_bundle)."""
    if path is not None:
        return path, "given"
    shipped = shipped_bundle()
    if shipped is not None:
        return shipped, "shipped"
    try:
        from export.random_bundle import random_bundle
    except ImportError as exc:
        raise SystemExit(f"aquawam bench: no bundle in models/ and none given (--bundle); a random one needs "
                         f"the 'train' extra ({exc.name} is not installed): pip install 'aquawam-edge[train]'") from None
    out = tmp / "random_bundle"
    random_bundle(out, seed=0, fp16=False)
    return out, "random (export.random_bundle, seed 0, paper sizes)"


def scene(object_visible: bool) -> "Observation":  # noqa: F821
    """A level hull at 5 m depth, 3 m altitude, arm ready, DVL locked. Cruise: v = 0.1 m/s surge toward a
    0.2 m/s goal. Pulse: object 5, 2, 3 cm from the gripper and v = 2 cm/s, so all five pulse directions
    enter (δ/‖δ‖, three axes, braking): 1 + 5 · 20 = 101 candidates."""
    from aquawam_edge.planner import Observation

    s = hover_state(FULL.dim)
    if object_visible:
        s[FULL.velocity] = (0.02, 0.01, 0.0)
        s[FULL.object_pos] = (0.05, 0.02, 0.03)
    else:
        s[FULL.velocity] = (0.1, 0.0, 0.0)
    return Observation(state=s, history=steady_history(s), attitude_rad=np.zeros(3),
                       goal_velocity_body_m_s=np.array([0.0, 0.0, 0.0] if object_visible else [0.2, 0.0, 0.0]),
                       object_visible=object_visible)


#: Decisions cycle through this many observations, K steps apart along one slow descent (each row
#: HISTORY_STEP_M deeper than the one before): each decision then computes its token, as every
#: decision of a vehicle does (the same observation again would find the token of its history already
#: computed), and shares its first 16 − K rows with the last decision's history, as a vehicle's next
#: decision does, except at the cycle's wrap (one decision in N_HISTORIES, as a goal change would).
N_HISTORIES = 64
HISTORY_STEP_M = 1e-3


def rolling_histories(obs, n: int = N_HISTORIES) -> list:
    """``obs`` n times, the i-th with the history rows [K i, K i + 16) of a descent that starts at
    ``obs``'s first history row and goes HISTORY_STEP_M deeper every row."""
    from dataclasses import replace

    rows = np.repeat(obs.history[:1], K * (n - 1) + HISTORY, axis=0)
    rows[:, FULL.depth] += (np.arange(rows.shape[0]) * HISTORY_STEP_M).astype(np.float32)
    return [replace(obs, history=rows[K * i: K * i + HISTORY].copy()) for i in range(n)]


class Cycle:
    """A decision workload: each call decides on the next observation of the cycle. ``between``:
    the untimed work a vehicle does before its next decision, as the bridge's decision worker does
    it: the planner's prepare() after publishing, then, with ``ahead``, the tick before the next
    decision, that decision's token on its history (Planner.prepare_next; the bridge knows that
    history then: DecisionWorker.ahead)."""

    def __init__(self, planner, observations: list, ahead: bool = True) -> None:
        self.planner, self.observations, self.ahead = planner, observations, ahead
        self.i = 0

    def next_observation(self):
        """The cycle's next observation (what the next call decides on)."""
        obs = self.observations[self.i]
        self.i = (self.i + 1) % len(self.observations)
        return obs

    def __call__(self):
        return self.planner.decide(self.next_observation())

    def between(self) -> None:
        self.planner.prepare()
        if self.ahead:
            self.planner.prepare_next(self.observations[self.i].history)


# --- measuring -----------------------------------------------------------------------------------

def measure(fns: dict[str, callable], runs: int, warmup: int, gap_s: float = 0.0,
            block: int = 1, after: dict[str, callable] | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(wall ms, process CPU ms) per call, (runs,) each, for each function, interleaved in blocks of
    ``block`` calls, the order of the functions swapped every block. CPU time counts every thread of
    the process: on a shared machine it shows the work a call costs when wall time mostly shows the
    wait for a core. gap_s: an untimed pause before each call, so one framework's pool threads, still
    spinning after its call (onnxruntime's global pool cannot be told not to), do not run into the
    other's timed call (decisions come every 0.5 s anyway).

    after: per function, untimed work right after each of its calls (a decision's Planner.prepare,
    which the runtime does after publishing it).

    block: with 1 the frameworks alternate call by call, the order swapped every call (o t t o o t ...),
    so every other call follows the other framework's, whose weights and activations have just gone
    through the same caches: on this host that costs onnxruntime's imagine at B = 128 about
    1 ms (README "Latency"), a cost the runtime on a vehicle, where no second framework runs, does not
    pay. Larger blocks keep both frameworks under the same drift of the machine while most calls
    follow a call of their own; the first call of every block is still counted."""
    if block < 1:
        raise ValueError(f"block must be >= 1, got {block}")
    after = after or {}
    for _ in range(warmup):
        for name, f in fns.items():
            f()
            if name in after:
                after[name]()
    wall = {k: np.empty(runs) for k in fns}
    cpu = {k: np.empty(runs) for k in fns}
    items = list(fns.items())
    for j, first in enumerate(range(0, runs, block)):
        for name, f in (items if j % 2 == 0 else items[::-1]):
            for i in range(first, min(first + block, runs)):
                if gap_s:
                    time.sleep(gap_s)
                c0 = time.process_time()
                t0 = time.perf_counter()
                f()
                wall[name][i] = (time.perf_counter() - t0) * 1e3
                cpu[name][i] = (time.process_time() - c0) * 1e3
                if name in after:
                    after[name]()
    return {k: (wall[k], cpu[k]) for k in fns}


def stats(ms: np.ndarray, cpu_ms: np.ndarray | None = None) -> dict[str, float]:
    p50, p95, p99 = np.percentile(ms, [50, 95, 99])
    out = {"p50_ms": float(p50), "p95_ms": float(p95), "p99_ms": float(p99), "max_ms": float(ms.max()),
           "mean_ms": float(ms.mean()), "runs": int(ms.size)}
    if cpu_ms is not None:
        out["cpu_p50_ms"] = float(np.percentile(cpu_ms, 50))
    return out


def token_runs(nets, since: dict | None = None) -> dict[str, int]:
    """Tokens the two onnxruntime predictors computed, whole and from a prepared prefix
    (aquawam_edge.imagination.token_runs, warm-up runs included), in all or since an earlier count."""
    from aquawam_edge.imagination import token_runs as total

    return {k: v - (since or {}).get(k, 0) for k, v in total((nets.vehicle, nets.full)).items()}


def _torch_networks(bundle, nets, threads: int, history_prefix: bool = True) -> tuple[dict | None, str, dict]:
    """Torch eager twins of the predictors and the outcome head, parity-checked; (None, reason, {}) if not."""
    try:
        import torch

        from benchmarks.torch_eager import (TorchOutcome, TorchPredictor, outcome_from_onnx, parity,
                                            predictor_from_onnx)
    except ImportError as exc:
        return None, f"torch eager skipped: {exc.name} is not installed (pip install 'aquawam-edge[train]')", {}
    torch.set_num_threads(threads)
    twins = {"vehicle": TorchPredictor(predictor_from_onnx(bundle.model_path("predictor", VEHICLE.dim)), history_prefix),
             "full": TorchPredictor(predictor_from_onnx(bundle.model_path("predictor", FULL.dim)), history_prefix),
             "outcome": TorchOutcome(outcome_from_onnx(bundle.model_path("outcome", FULL.dim)))}
    errs = {"predictor_19": parity(nets.vehicle, twins["vehicle"]), "predictor_35": parity(nets.full, twins["full"])}
    bad = {k: v for k, v in errs.items() if not v <= PARITY_TOL}
    if bad:
        return None, f"torch eager skipped: rebuilt modules differ from the graphs by {bad} (> {PARITY_TOL})", errs
    return twins, f"torch {torch.__version__} eager, {threads} threads, weights from the ONNX initializers", errs


def _planner(vehicle, full, nets, outcome):
    from aquawam_edge.planner import Planner, PlannerConfig

    return Planner(vehicle, full, nets.library, nets.estimator, outcome, PlannerConfig(trust=nets.trust))


def _decision_gflop(bundle, n_cruise: int, n_pulse: int, dtype: str = "float32") -> dict[str, float | None]:
    """GFLOP of each decision's candidate rows (machine.predictor_flops' per_candidate): the cruise
    decision's two rounds of ``n_cruise`` on the vehicle predictor, the pulse decision's ``n_pulse`` on
    the full one. Their tokens are left out (most of each runs between decisions, from the prepared
    rows), as is the rest of a decision's work, so a decision's rate is the least its GEMMs ran at
    and its floor at the machine's peak is gflop / peak; None without the ``onnx`` package."""
    calls = H // K
    cruise = predictor_flops(bundle.model_path("predictor", VEHICLE.dim, dtype), n_cruise, calls)
    pulse = predictor_flops(bundle.model_path("predictor", FULL.dim, dtype), n_pulse, calls)
    return {"cruise_decision": 2 * cruise["per_candidate"] / 1e9 if cruise else None,
            "pulse_decision": pulse["per_candidate"] / 1e9 if pulse else None}


def runs_and_warmup(args: argparse.Namespace) -> tuple[int, int]:
    """--runs and --warmup as given, else --quick's or the defaults."""
    runs = args.runs if args.runs is not None else QUICK_RUNS if args.quick else RUNS
    warmup = args.warmup if args.warmup is not None else QUICK_WARMUP if args.quick else WARMUP
    return runs, warmup


def run_benchmark(args: argparse.Namespace) -> dict:
    """Every workload; returns the JSON document (see the module docstring)."""
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import free_thread, networks_from_bundle
    from aquawam_edge.sessions import SessionConfig, global_thread_pool_sizes

    runs, warmup = runs_and_warmup(args)
    if args.shards is None:
        args.shards = args.threads
    if runs < 1 or warmup < 0 or args.threads < 1 or args.shards < 1:
        raise SystemExit(f"aquawam bench: need runs >= 1, warmup >= 0, threads >= 1, shards >= 1; got {runs}, "
                         f"{warmup}, {args.threads}, {args.shards}")
    intra = 1 if args.shards > 1 else args.threads
    batches = sorted(set(args.batches) | {128})
    with tempfile.TemporaryDirectory(prefix="aquawam-bench-") as tmp:
        path, source = resolve_bundle(args.bundle, Path(tmp))
        bundle = load_bundle(path)  # a bundle that does not match stops the run before anything is timed
        machine = machine_info()
        peak = matmul_peak_gflops(args.threads, reps=3 if args.quick else 5)  # before the runtime's sessions
        config = SessionConfig(intra_op_threads=intra, inter_op_threads=1)
        nets = networks_from_bundle(bundle, config, max_batch=max(batches), token_split=not args.no_token_split,
                                    shards=args.shards, history_prefix=not args.no_history_prefix,
                                    precision=args.precision, pin=not args.no_pin)
        def unpinned(fn):
            """``fn`` with the calling thread first let run on every CPU again (the runtime's shards pin
            it, --no-pin aside): torch eager and the matmul peak run as they would without the
            runtime, their own pools following the caller's mask."""
            def call(*a, **k):
                free_thread()
                return fn(*a, **k)
            return call

        twins, torch_note, parity_errs = (None, "torch eager skipped (--no-torch)", {}) if args.no_torch else \
            _torch_networks(bundle, nets, args.threads, not args.no_history_prefix)
        flops = {b: predictor_flops(bundle.model_path("predictor", VEHICLE.dim, args.precision), b, H // K)
                 for b in batches}

        ort_planner = _planner(nets.vehicle, nets.full, nets, nets.outcome)
        torch_planner = _planner(twins["vehicle"], twins["full"], nets, twins["outcome"]) if twins else None
        cruise, pulse = scene(False), scene(True)
        cruises, pulses = rolling_histories(cruise), rolling_histories(pulse)
        n_pulse = 1 + ort_planner.pulses.config.per_direction * ort_planner.pulses.select_directions(
            pulse.state[FULL.object_pos] - (0.0, 0.0, ort_planner.config.pulse_score.target_above_m),
            pulse.state[FULL.velocity])
        decision_gflop = _decision_gflop(bundle, ort_planner.config.cruise.n_candidates, int(n_pulse), args.precision)
        for planner in filter(None, (ort_planner, torch_planner)):
            for observations, mode in ((cruises, "cruise"), (pulses, "pulse")):
                for obs in observations:
                    d = planner.decide(obs)
                    if d.mode != mode:
                        raise RuntimeError(f"benchmark scene meant a {mode} decision, got {d.mode}: {d.reason}")

        rng = np.random.default_rng(0)
        st, hist = cruise.state[: VEHICLE.dim].copy(), np.concatenate(
            [cruise.history[:, : VEHICLE.dim], cruise.history[:, FULL.dim:]], axis=1)
        ahead = not args.no_token_ahead
        cycles = {name: [Cycle(p, observations, ahead) for p in filter(None, (ort_planner, torch_planner))]
                  for name, observations in (("cruise_decision", cruises), ("pulse_decision", pulses))}
        workloads: dict[str, tuple] = {name: (c[0], unpinned(c[1]) if len(c) > 1 else None)
                                       for name, c in cycles.items()}
        for b in batches:
            acts = (COMMAND_LOW + rng.uniform(size=(b, H, COMMAND_DIM)) * (COMMAND_HIGH - COMMAND_LOW)).astype(np.float32)
            workloads[f"imagine_b{b}"] = ((lambda a=acts: nets.vehicle.imagine(st, hist, a)),
                                          unpinned(lambda a=acts: twins["vehicle"].imagine(st, hist, a)) if twins else None)

        # After each decision the runtime prepares the next, and computes its token the tick before
        # it (Cycle.between: untimed here as there).
        def after(workload: str) -> dict | None:
            c = cycles.get(workload)
            if c is None:
                return None
            return {"onnxruntime": c[0].between, **({"torch": unpinned(c[1].between)} if len(c) > 1 else {})}

        def start(workload: str) -> None:
            """Before a cruise workload: no object anchored. The pulse scene's object would stay in
            reach, unseen, for the cruise scene's first decisions (pulse decisions, then)."""
            if workload == "cruise_decision":
                for planner in filter(None, (ort_planner, torch_planner)):
                    planner.forget_object()

        results = {}
        for k, (name, (ort_fn, torch_fn)) in enumerate(workloads.items()):
            print(f"bench [{k + 1}/{len(workloads)}] {name}", file=sys.stderr, flush=True)  # a full run takes minutes
            fns = {"onnxruntime": ort_fn, **({"torch": torch_fn} if torch_fn else {})}
            start(name)
            before = token_runs(nets)
            times = measure(fns, runs, warmup, args.gap_ms * 1e-3, args.block, after(name))
            entry = stats(*times["onnxruntime"])
            entry["token_runs"] = token_runs(nets, before)
            t = stats(*times["torch"]) if "torch" in times else None
            entry["torch_eager_p50_ms"] = t["p50_ms"] if t else None
            entry["torch_eager_p99_ms"] = t["p99_ms"] if t else None
            entry["torch_eager_cpu_p50_ms"] = t["cpu_p50_ms"] if t else None
            entry["speedup_vs_torch"] = t["p50_ms"] / entry["p50_ms"] if t else None
            gflop = decision_gflop.get(name)
            if name.startswith("imagine_b"):
                b = int(name[len("imagine_b"):])
                entry["batch"] = b
                # the timed calls share one history: with the token split its token is computed once,
                # before them, so they do the candidates' rows only (the whole graph does both every call)
                gflop = flops[b]["per_candidate" if nets.vehicle.token_split is not None else "total"] / 1e9 \
                    if flops[b] else None
            if gflop:
                entry["gflop"] = gflop
                entry["gflops"] = gflop / (entry["p50_ms"] * 1e-3)
            if name == "pulse_decision":
                entry["candidates"] = int(n_pulse)
            if name == "cruise_decision":
                entry["candidates"] = 2 * ort_planner.config.cruise.n_candidates
            results[name] = entry
        for name in ALONE if twins else ():
            print(f"bench [alone] {name}", file=sys.stderr, flush=True)
            entry = results[name]
            start(name)
            before = token_runs(nets)
            # The GEMM rate right before and after the FLOP-rated block as well: the host's speed moves
            # within a run (README "Latency"), and the peak of the run's ends may be from another phase.
            around = [unpinned(matmul_peak_gflops)(args.threads, reps=3)["peak"]] if "gflop" in entry else []
            entry["alone"] = stats(*measure({"onnxruntime": workloads[name][0]}, runs, warmup, args.gap_ms * 1e-3,
                                            after=after(name))["onnxruntime"])
            entry["alone"]["token_runs"] = token_runs(nets, before)
            if "gflop" in entry:
                around.append(unpinned(matmul_peak_gflops)(args.threads, reps=3)["peak"])
                entry["alone"]["gflops"] = entry["gflop"] / (entry["alone"]["p50_ms"] * 1e-3)
                entry["alone"]["matmul_around_gflops"] = around
                entry["alone"]["peak_fraction_around"] = entry["alone"]["gflops"] / max(around)
        machine["load_average_1min_end"] = machine_info().get("load_average_1min")
        peak_end = unpinned(matmul_peak_gflops)(args.threads, reps=3 if args.quick else 5)
        around = [g for e in results.values() for g in (e.get("alone") or {}).get("matmul_around_gflops", ())]
        top = max(peak["peak"], peak_end["peak"], *around)
        for entry in results.values():
            if "gflops" in entry:
                entry["peak_fraction"] = entry["gflops"] / top
            if "gflops" in (entry.get("alone") or {}):
                entry["alone"]["peak_fraction"] = entry["alone"]["gflops"] / top
        b128 = results["imagine_b128"]
        # None: nothing to compare with (no torch, its parity failed, --no-torch); never an "ok"
        guard_ok = None if b128["torch_eager_p50_ms"] is None else b128["p50_ms"] <= b128["torch_eager_p50_ms"]
        free_thread()  # the caller's thread as it came
        return {
            "workloads": results,
            "matmul_peak_gflops": top,
            "matmul": peak,
            "matmul_end": peak_end,
            "imagine_b128_gflops": b128.get("gflops"),
            "imagine_b128_peak_fraction": b128.get("peak_fraction"),
            "imagine_flops": {str(b): f for b, f in flops.items()},
            "machine": machine,
            "providers": list(nets.vehicle.session.providers),
            "precision": nets.precision,
            # the fp16 predictors' largest difference from the fp32 graphs at start-up (m/s), per state width
            "precision_error_m_s": {str(k): v for k, v in (nets.precision_error_m_s or {}).items()} or None,
            "token_split": nets.vehicle.token_split is not None,
            "history_prefix": nets.vehicle.gru_split is not None,
            "history_prefix_note": nets.vehicle.history_prefix_note,
            "token_ahead": ahead,
            # each shard's measured speed relative to the caller's at the end (OnnxPredictor.cut)
            "part_speed": {"predictor_19": nets.vehicle.part_speed.round(3).tolist(),
                           "predictor_35": nets.full.part_speed.round(3).tolist()},
            # the CPU of each shard, the caller's first (networks_from_bundle's pin), or None: unpinned
            "pinned_cpus": list(nets.cpus) if nets.cpus is not None else None,
            "threads": {"intra_op": intra, "inter_op": 1, "shards": args.shards, "global_pool": list(global_thread_pool_sizes() or ()),
                        "torch": args.threads if twins else None},
            "torch_eager": {"available": twins is not None, "note": torch_note, "parity_max_abs": parity_errs,
                            "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY")},
            "bundle": {"path": str(path) if source != "random (export.random_bundle, seed 0, paper sizes)" else None,
                       "source": source, "code_revision": bundle.manifest.get("code_revision")},
            "runs": runs, "warmup": warmup, "quick": bool(args.quick), "gap_ms": args.gap_ms, "block": args.block,
            "guard": {"rule": "imagine_b128 onnxruntime p50 <= torch eager p50 (same run)", "ok": guard_ok},
        }


# --- reporting -----------------------------------------------------------------------------------

def _f(x, fmt="{:.2f}") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def table(doc: dict) -> str:
    m, th = doc["machine"], doc["threads"]
    cid = m.get("cpu_id") or {}
    ident = (f" (family {cid.get('family', '?')} model {cid.get('model', '?')}; {' '.join(cid.get('simd', []))})"
             if cid else "")
    lines = [f"machine: {m['cpu']}{ident}, {m['cpus']} CPUs; onnxruntime {m['onnxruntime']}, numpy {m['numpy']}, "
             f"torch {m['torch'] or 'not installed'}; load average {m.get('load_average_1min')} -> "
             f"{m.get('load_average_1min_end')}",
             f"providers {doc['providers']}; onnxruntime threads intra {th['intra_op']} inter {th['inter_op']} "
             f"(global pool {th['global_pool']}), {th.get('shards', 1)} shard(s)"
             + (f" (part speeds {doc['part_speed']['predictor_19']} / {doc['part_speed']['predictor_35']})"
                if doc.get("part_speed") and th.get("shards", 1) > 1 else "")
             + (f", pinned to CPUs {doc['pinned_cpus']}" if doc.get("pinned_cpus") else
                (", not pinned" if th.get("shards", 1) > 1 else ""))
             + f"; token split {doc['token_split']}, history prefix {doc.get('history_prefix')}, "
             f"token ahead {doc.get('token_ahead')}; "
             f"{doc['torch_eager']['note']}",
             f"bundle: {doc['bundle']['source']}, predictors {doc.get('precision', 'float32')}"
             + (" (velocity within {} m/s of the fp32 graphs)".format(
                 " / ".join(f"{v:.1e}" for v in doc["precision_error_m_s"].values()))
                if doc.get("precision_error_m_s") else "")
             + f"; {doc['runs']} runs after {doc['warmup']} warm-up, interleaved"
             f"{' in blocks of ' + str(doc['block']) if doc.get('block', 1) > 1 else ''}, {doc['gap_ms']} ms apart",
             f"fp32 matmul peak {doc['matmul_peak_gflops']:.0f} GFLOP/s ({doc['matmul']['size']}^3; "
             + "; ".join(f"{when} numpy {m['numpy']:.0f}" + (f", torch {m['torch']:.0f}" if "torch" in m else "")
                         for when, m in (("before", doc["matmul"]), ("after", doc.get("matmul_end"))) if m)
             + f"); imagine B=128: {_f(doc['imagine_b128_gflops'], '{:.0f}')} GFLOP/s = "
             f"{_f(doc['imagine_b128_peak_fraction'] and 100 * doc['imagine_b128_peak_fraction'], '{:.0f}')} % of peak",
             "",
             f"{'workload':<17}{'p50':>8}{'p95':>8}{'p99':>8}{'max':>8}{'cpu p50':>9}{'torch p50':>11}"
             f"{'torch cpu':>11}{'x faster':>10}{'GFLOP/s':>9}",
             f"{'(ms; cpu = process CPU time)':<17}"]
    for name, e in doc["workloads"].items():
        lines.append(f"{name:<17}{e['p50_ms']:>8.2f}{e['p95_ms']:>8.2f}{e['p99_ms']:>8.2f}{e['max_ms']:>8.2f}"
                     f"{e['cpu_p50_ms']:>9.2f}{_f(e['torch_eager_p50_ms']):>11}{_f(e['torch_eager_cpu_p50_ms']):>11}"
                     f"{_f(e['speedup_vs_torch']):>10}{_f(e.get('gflops'), '{:.0f}'):>9}")
    alone = {n: e["alone"] for n, e in doc["workloads"].items() if e.get("alone")}
    if alone:
        lines += ["", "onnxruntime alone (the same runs with no torch call between them, as on a vehicle):"]
        for name, a in alone.items():
            rate = (f", {a['gflops']:.0f} GFLOP/s = {100 * a['peak_fraction']:.0f} % of peak"
                    if "peak_fraction" in a else "")
            if "peak_fraction_around" in a:
                rate += (f" ({100 * a['peak_fraction_around']:.0f} % of the GEMM rate just before and after it, "
                         + " / ".join(f"{g:.0f}" for g in a["matmul_around_gflops"]) + " GFLOP/s)")
            lines.append(f"{name:<17}{a['p50_ms']:>8.2f}{a['p95_ms']:>8.2f}{a['p99_ms']:>8.2f}{a['max_ms']:>8.2f}"
                         f"{a['cpu_p50_ms']:>9.2f}{rate}")
    runs = {n: e["token_runs"] for n, e in doc["workloads"].items() if n.endswith("_decision") and e.get("token_runs")}
    if runs:
        lines += ["", "onnxruntime tokens computed (warm-up included; whole over 16 rows / the rest after a "
                      "prepared prefix / of those, computed the tick before the decision): "
                  + ", ".join(f"{n} {r['whole']} / {r['rest']} / {r.get('ahead', 0)}" for n, r in runs.items())]
    lines.append("")
    ok = doc["guard"]["ok"]
    lines.append(f"guard ({doc['guard']['rule']}): "
                 + ("not measured (no torch eager run)" if ok is None else "ok" if ok else "FAILED"))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    # torch's OpenMP threads otherwise spin-wait between ops; on a shared 2-core machine (and beside
    # onnxruntime's pool in this process) a descheduled spinner turns 3 ms into 200 ms. Recorded in the JSON.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from aquawam_edge.errors import AquawamError

    if args.json is not None and unwritable_file(args.json):  # before minutes of timing
        raise SystemExit(f"aquawam bench: --json {args.json}: not a file path that can be written")
    if args.guard and args.no_torch:
        raise SystemExit("aquawam bench: --guard compares with torch eager; it cannot be used with --no-torch")
    try:
        doc = run_benchmark(args)
    except AquawamError as exc:  # a bundle that does not match, sessions that cannot start
        raise SystemExit(f"aquawam bench: {exc}") from None
    print(table(doc))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.json, json.dumps(doc, indent=1))
        print(f"wrote {args.json}")
    if args.guard and doc["guard"]["ok"] is None:
        print(f"aquawam bench: no torch eager run to guard against ({doc['torch_eager']['note']})", file=sys.stderr)
        return 4
    if args.guard and not doc["guard"]["ok"]:
        print("aquawam bench: onnxruntime is slower than torch eager for imagine at B=128 in this run", file=sys.stderr)
        return 3
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.latency", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
