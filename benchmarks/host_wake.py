"""What the host does to one imagine: the candidates' chain (a predictor's rollout graph, the part after
the token split) on one core, called back to back, after the core slept, after it spun, and beside a
twin of itself on the other core; beside them the core's own GEMM rate in onnxruntime.

    .venv/bin/python -m benchmarks.host_wake [--bundle models/aquawam-v1] [--dim 19] [--batch 128]
                                             [--runs 200] [--gaps-ms 0.5 2 10] [--json PATH]

A decision comes every 0.5 s and its cores sleep in between. On a virtual machine a vCPU that halted
may come back slower for a while (the host's power management, or another tenant on its core), which
no change to the runtime's work removes. This separates that from the work: the same call, on the same
inputs, in the same minute, differing only in what the core did just before: ``after sleep G`` pauses G
before every call with the core idle, ``after spin G`` the same pause with the core kept busy (so its
calls come from a core that never halts), ``back to back`` not at all. ``beside a twin`` runs two
such calls at once on two threads (onnxruntime releases the GIL): a machine whose two CPUs are two
cores keeps each call's time. The modes take turns in blocks of ``BLOCK`` calls, so the host's drift
over the run falls on all of them alike. Private sessions (one intra-op thread each, spinning off):
run it in its own process, not beside the runtime's global pool.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path

import numpy as np

from aquawam_edge.bundle import load_bundle
from aquawam_edge.cli_args import count, positive_float, positive_int
from aquawam_edge.graph_split import split_at_history
from aquawam_edge.layout import H, K
from benchmarks.latency import stats
from benchmarks.machine import gemm_rate, machine_info, predictor_flops
from benchmarks.op_profile import private_options, random_history, rollout_feeds

ROOT = Path(__file__).resolve().parents[1]
#: Calls of one mode in a row before the next mode's.
BLOCK = 20
#: The square MatMul whose one-thread rate in onnxruntime is the core's GEMM rate: at 512 its three
#: matrices (3 MiB) stay near the core as the rollout graph's weights (1.5 MiB) do; larger ones
#: run slower in MLAS on a 2 MiB L2 (on the host of 2026-12-23: 110, 96 and 89 GFLOP/s at 512, 1024
#: and 2048).
GEMM_SIZE = 512


def rollout_session(bundle: Path, dim: int, batch: int, seed: int = 0):
    """(rollout session, its feeds, GFLOP per call): the predictor_{dim} graph cut at its token, the
    token computed once from a random history, ``batch`` random candidates in the command range."""
    import onnxruntime as ort

    b = load_bundle(bundle)
    path = Path(b.model_path("predictor", dim))
    split = split_at_history(path.read_bytes())
    if split is None:
        raise SystemExit(f"{bundle}: the predictor_{dim} graph has no cut at its token")
    cpu = ["CPUExecutionProvider"]
    token = ort.InferenceSession(split.token_model, private_options(), providers=cpu)
    rollout = ort.InferenceSession(split.rollout_model, private_options(), providers=cpu)
    rng = np.random.default_rng(seed)
    feeds = rollout_feeds(split, token, random_history(rng, dim), rng, dim, batch)
    flops = predictor_flops(path, batch, H // K)
    return rollout, feeds, (flops["per_candidate"] / 1e9 if flops else None)


def gemm_gflops(size: int = GEMM_SIZE, reps: int = 10) -> float:
    """Best one-thread GFLOP/s of a (size × size) · (size × size) MatMul in onnxruntime (MLAS, the
    kernels the rollout's Gemms run on), best of ``reps`` after one untimed call."""
    import onnx
    import onnxruntime as ort
    from onnx import TensorProto, helper

    graph = helper.make_graph([helper.make_node("MatMul", ["a", "b"], ["c"])], "gemm",
                              [helper.make_tensor_value_info(n, TensorProto.FLOAT, [size, size]) for n in "ab"],
                              [helper.make_tensor_value_info("c", TensorProto.FLOAT, [size, size])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.checker.check_model(model)
    s = ort.InferenceSession(model.SerializeToString(), private_options(), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    a, b = (rng.standard_normal((size, size), dtype=np.float32) for _ in "ab")
    return gemm_rate(lambda x, y: s.run(None, {"a": x, "b": y}), a, b, reps)


def _spin(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def _twice_at_once(session, feeds: dict, n: int) -> np.ndarray:
    """(2 n,) ms: n calls on each of two threads at once, both started together."""
    out = np.empty((2, n))
    start = threading.Barrier(2)
    errors: list[BaseException] = []

    def loop(row: int) -> None:
        try:
            start.wait()
            for i in range(n):
                t0 = time.perf_counter()
                session.run(None, feeds)
                out[row, i] = (time.perf_counter() - t0) * 1e3
        except BaseException as exc:  # noqa: BLE001 — re-raised by the caller
            errors.append(exc)
            start.abort()

    twin = threading.Thread(target=loop, args=(1,), name="host-wake-twin")
    twin.start()
    loop(0)
    twin.join()
    if errors:
        raise errors[0]
    return out.ravel()


def measure(session, feeds: dict, runs: int, gaps_s: tuple[float, ...], warmup: int = 20,
            block: int = BLOCK) -> dict[str, np.ndarray]:
    """ms per call for each mode ("back to back", "after sleep G ms", "after spin G ms" for each gap G,
    "beside a twin"), ``runs`` calls each (the twin's 2 · runs: both threads' calls), in turns of
    ``block`` calls per mode."""
    if runs < 1 or block < 1 or warmup < 0 or any(g <= 0 for g in gaps_s):
        raise ValueError(f"need runs >= 1, block >= 1, warmup >= 0, gaps > 0; got {runs}, {block}, {warmup}, {gaps_s}")

    def paused(pause, seconds: float):
        return lambda: pause(seconds)

    modes = {"back to back": None}
    for g in gaps_s:
        modes[f"after sleep {1e3 * g:g} ms"] = paused(time.sleep, g)
    for g in gaps_s:
        modes[f"after spin {1e3 * g:g} ms"] = paused(_spin, g)
    for _ in range(warmup):
        session.run(None, feeds)
    samples: dict[str, list] = {m: [] for m in [*modes, "beside a twin"]}
    for first in range(0, runs, block):
        n = min(block, runs - first)
        for mode, pause in modes.items():
            for _ in range(n):
                if pause is not None:
                    pause()
                t0 = time.perf_counter()
                session.run(None, feeds)
                samples[mode].append((time.perf_counter() - t0) * 1e3)
        samples["beside a twin"].extend(_twice_at_once(session, feeds, n))
    return {m: np.asarray(v) for m, v in samples.items()}


def run(bundle: Path, dim: int = 19, batch: int = 128, runs: int = 200, gaps_ms: tuple[float, ...] = (0.5, 2.0, 10.0),
        warmup: int = 20) -> dict:
    """The JSON document: machine, settings, the core's GEMM rate before and after the calls (``best``
    the higher), and per mode p50/p95/p99/max/mean, the p50 against back to back's and the GFLOP/s at
    the p50."""
    machine = machine_info()
    session, feeds, gflop = rollout_session(bundle, dim, batch)
    before = gemm_gflops()
    ms = measure(session, feeds, runs, tuple(g / 1e3 for g in gaps_ms), warmup)
    gemm = {"before": before, "after": gemm_gflops()}
    gemm["best"] = max(gemm.values())
    base = float(np.percentile(ms["back to back"], 50))
    modes = {}
    for mode, x in ms.items():
        r = stats(x)
        r["calls"] = r.pop("runs")
        r["p50_vs_back_to_back"] = r["p50_ms"] / base
        r["gflops_at_p50"] = gflop / r["p50_ms"] * 1e3 if gflop else None
        modes[mode] = r
    return {"machine": machine, "bundle": str(bundle), "dim": dim, "batch": batch, "runs": runs, "block": BLOCK,
            "gaps_ms": list(gaps_ms), "gflop_per_call": gflop, "core_gemm_gflops": gemm,
            "gemm_size": GEMM_SIZE, "modes": modes}


def table(doc: dict) -> str:
    m, g = doc["machine"], doc["core_gemm_gflops"]
    lines = [f"machine: {m['cpu']} ({', '.join(m['cpu_id'].get('simd', []))}), {m['cpus']} CPUs; "
             f"onnxruntime {m['onnxruntime']}",
             f"{doc['bundle']}: predictor_{doc['dim']} rollout at B={doc['batch']}, one intra-op thread, "
             f"{doc['runs']} calls per mode in turns of {doc['block']}; one core's GEMM rate in onnxruntime "
             f"{g['best']:.0f} GFLOP/s ({doc['gemm_size']}^3; before {g['before']:.0f}, after {g['after']:.0f})",
             "",
             f"{'mode':22s} {'p50':>7s} {'p95':>7s} {'p99':>7s} {'max':>7s}  {'x back to back':>14s}  GFLOP/s  of core",
             "(ms)"]
    for mode, r in doc["modes"].items():
        rate = r["gflops_at_p50"]
        rate_s = f"{rate:7.0f}  {100 * rate / g['best']:5.0f} %" if rate else "      -"
        lines.append(f"{mode:22s} {r['p50_ms']:7.2f} {r['p95_ms']:7.2f} {r['p99_ms']:7.2f} {r['max_ms']:7.2f}  "
                     f"{r['p50_vs_back_to_back']:14.2f}  {rate_s}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.host_wake", description=__doc__.splitlines()[0])
    p.add_argument("--bundle", type=Path, default=ROOT / "models" / "aquawam-v1")
    p.add_argument("--dim", type=int, choices=(19, 35), default=19)
    p.add_argument("--batch", type=positive_int, default=128)
    p.add_argument("--runs", type=positive_int, default=200, help="timed calls per mode (default 200)")
    p.add_argument("--warmup", type=count, default=20)
    p.add_argument("--gaps-ms", type=positive_float, nargs="+", default=[0.5, 2.0, 10.0],
                   help="pauses before a call, slept and spun (default 0.5 2 10)")
    p.add_argument("--json", type=Path, help="write the results here")
    a = p.parse_args(argv)
    doc = run(a.bundle, a.dim, a.batch, a.runs, tuple(a.gaps_ms), a.warmup)
    print(table(doc))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(doc, indent=1))
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
