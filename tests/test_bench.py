"""`aquawam bench --quick` on a tiny random bundle writes the documented JSON (keys and finite numbers;
never absolute times). Run in a fresh interpreter: the bench makes the process-wide thread pool."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

WRITE = """
import sys
from export.random_bundle import random_bundle
random_bundle(sys.argv[1], seed=0, width=32, token_dim=8, fp16=False)
"""

DECISIONS = ("cruise_decision", "pulse_decision")
IMAGINE = tuple(f"imagine_b{b}" for b in (1, 32, 128, 256, 512, 1024))
PER_WORKLOAD = ("p50_ms", "p95_ms", "p99_ms", "max_ms", "torch_eager_p50_ms")


def _finite_positive(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def bench(tmp_path_factory) -> tuple[dict, str]:
    pytest.importorskip("torch")
    pytest.importorskip("onnx")
    tmp = tmp_path_factory.mktemp("bench")
    res = subprocess.run([sys.executable, "-c", WRITE, str(tmp / "tiny")], cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    out = tmp / "bench.json"
    res = subprocess.run([sys.executable, "-m", "aquawam_edge.cli", "bench", "--quick", "--bundle", str(tmp / "tiny"),
                          "--json", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-3000:]
    return json.loads(out.read_text()), res.stdout


def test_bench_json_has_every_workload_with_finite_percentiles(bench):
    doc, _ = bench
    assert set(DECISIONS + IMAGINE) <= set(doc["workloads"])
    for name in DECISIONS + IMAGINE:
        e = doc["workloads"][name]
        for key in PER_WORKLOAD:
            assert _finite_positive(e[key]), (name, key, e[key])
        assert e["p50_ms"] <= e["p95_ms"] <= e["p99_ms"] <= e["max_ms"]
        assert e["runs"] >= 10
    assert doc["workloads"]["pulse_decision"]["candidates"] == 101
    assert doc["workloads"]["cruise_decision"]["candidates"] == 256
    for name in ("cruise_decision", "pulse_decision", "imagine_b128"):  # timed again without torch between
        a = doc["workloads"][name]["alone"]
        assert a["runs"] == doc["workloads"][name]["runs"] and a["p50_ms"] <= a["p99_ms"] <= a["max_ms"]
        assert all(_finite_positive(a[k]) for k in ("p50_ms", "p99_ms", "max_ms"))
    b128 = doc["workloads"]["imagine_b128"]["alone"]
    assert 0 < b128["peak_fraction"] < 10 and len(b128["matmul_around_gflops"]) == 2
    assert all(_finite_positive(g) for g in b128["matmul_around_gflops"]) and 0 < b128["peak_fraction_around"] < 10
    assert b128["peak_fraction_around"] == pytest.approx(b128["gflops"] / max(b128["matmul_around_gflops"]))
    assert b128["peak_fraction_around"] >= b128["peak_fraction"]  # the peak is the highest rate measured
    for name in DECISIONS:  # their candidate rows' FLOPs: the decision's rate, around its alone block too
        e = doc["workloads"][name]
        assert _finite_positive(e["gflop"]) and e["gflops"] == pytest.approx(e["gflop"] / (e["p50_ms"] * 1e-3))
        assert 0 < e["peak_fraction"] < 10 and len(e["alone"]["matmul_around_gflops"]) == 2
    # two rounds of 128 rows against one imagine at B = 128 (its token included): twice its rows' FLOPs
    cruise, b128_flops = doc["workloads"]["cruise_decision"], doc["imagine_flops"]["128"]
    assert cruise["gflop"] == pytest.approx(2 * b128_flops["per_candidate"] / 1e9)
    assert "alone" not in doc["workloads"]["imagine_b32"]


def test_bench_decisions_take_their_tokens_from_the_prepared_prefix_the_tick_before(bench):
    """The first decision of a workload computes its token whole (its predictor last prepared
    another history); after each decision the next one's token is computed from the prefix
    prepared after it, the tick before the next decision (Cycle.between, as the bridge does), and
    every later decision finds it there (the quick run's calls do not reach the cycle's wrap): one
    token per call, the last one's for a decision not made. The alone run goes on where its
    workload's cycle left off."""
    from benchmarks.latency import N_HISTORIES

    doc, stdout = bench
    assert doc["history_prefix"] is True and doc["history_prefix_note"] == "" and "history prefix True" in stdout
    assert doc["token_ahead"] is True and "token ahead True" in stdout
    calls = doc["runs"] + doc["warmup"]
    assert calls < N_HISTORIES
    for name in DECISIONS:
        assert doc["workloads"][name]["token_runs"] == {"whole": 1, "rest": calls, "ahead": calls - 1}
        # the alone run's first decision finds the token the last between left, unless the imagine
        # workloads ran on its predictor since (the cruise's): then it computes it, from the prefix
        alone = doc["workloads"][name]["alone"]["token_runs"]
        assert alone["whole"] == 0 and alone["ahead"] in (calls - 1, calls) and alone["rest"] == 2 * calls - alone["ahead"]
    assert "tokens computed" in stdout and "computed the tick before the decision" in stdout


def test_bench_json_records_peak_flops_machine_providers_and_threads(bench):
    doc, _ = bench
    assert _finite_positive(doc["matmul_peak_gflops"]) and _finite_positive(doc["imagine_b128_gflops"])
    assert 0 < doc["imagine_b128_peak_fraction"] < 10
    # the highest GEMM rate measured: before and after the workloads, and around the alone imagine
    assert doc["matmul_peak_gflops"] == max(doc["matmul"]["peak"], doc["matmul_end"]["peak"],
                                            *(g for n in DECISIONS + ("imagine_b128",)
                                              for g in doc["workloads"][n]["alone"]["matmul_around_gflops"]))
    b128 = doc["workloads"]["imagine_b128"]
    assert b128["peak_fraction"] == pytest.approx(b128["gflops"] / doc["matmul_peak_gflops"])
    assert doc["providers"] == ["CPUExecutionProvider"]
    assert doc["precision"] == "float32" and doc["precision_error_m_s"] is None  # fp32 on the CPU: nothing checked
    assert doc["threads"]["intra_op"] >= 1 and doc["threads"]["global_pool"]
    assert {"cpu", "cpu_id", "onnxruntime", "numpy", "torch", "python"} <= set(doc["machine"])
    assert doc["torch_eager"]["available"] and max(doc["torch_eager"]["parity_max_abs"].values()) < 1e-3
    assert isinstance(doc["guard"]["ok"], bool)
    # imagine's calls share one history: its token is computed before them, so their FLOPs are the rows'
    assert doc["token_split"] and doc["workloads"]["imagine_b128"]["token_runs"] == {"whole": 0, "rest": 0, "ahead": 0}
    assert b128["gflop"] == pytest.approx(doc["imagine_flops"]["128"]["per_candidate"] / 1e9)
    import os

    assert doc["matmul"]["numpy_counted"] == (doc["threads"]["shards"] >= os.cpu_count())
    assert doc["block"] == 1 and doc["threads"]["shards"] == len(doc["part_speed"]["predictor_19"])
    # pinned by default, one CPU per shard, where the process has a CPU for each (shard_cpus)
    from aquawam_edge.imagination import shard_cpus

    want = shard_cpus(doc["threads"]["shards"], os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set())
    assert doc["pinned_cpus"] == (list(want) if want is not None else None)


def test_cpu_id_reads_the_first_processor_of_cpuinfo():
    """Family, model, stepping and the SIMD flags a GEMM's speed turns on: two EPYCs of one model
    name can differ 4× in GEMM rate (README "Latency")."""
    from benchmarks.machine import cpu_id

    text = ("processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 23\nmodel\t\t: 1\n"
            "model name\t: AMD EPYC\nstepping\t: 2\nflags\t\t: fpu sse4_2 avx fma avx2 sha_ni\n\n"
            "processor\t: 1\ncpu family\t: 25\nflags\t\t: avx512f\n")
    assert cpu_id(text) == {"vendor": "AuthenticAMD", "family": "23", "model": "1", "stepping": "2",
                            "simd": ["sse4_2", "avx", "avx2", "fma"]}
    assert cpu_id("") == {}
    arm = cpu_id("processor\t: 0\nFeatures\t: fp asimd sve\nCPU part\t: 0xd42\n")
    assert arm == {"simd": ["asimd", "sve"]}


def test_bench_prints_a_table_of_the_workloads(bench):
    _, stdout = bench
    for name in DECISIONS + ("imagine_b128", "matmul peak", "guard", "onnxruntime alone"):
        assert name in stdout


def test_measure_interleaves_the_frameworks_in_blocks_swapping_their_order():
    from benchmarks.latency import measure

    calls = []
    times = measure({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, runs=6, warmup=1, block=2)
    assert calls[:2] == ["a", "b"]  # warm-up
    assert "".join(calls[2:]) == "aabbbbaaaabb"
    assert all(w.shape == (6,) and c.shape == (6,) for w, c in times.values())
    calls.clear()
    measure({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, runs=3, warmup=0)
    assert "".join(calls) == "abbaab"  # block 1: call by call
    with pytest.raises(ValueError, match="block"):
        measure({"a": lambda: None}, runs=2, warmup=0, block=0)


def test_decision_workloads_see_a_new_history_every_call_k_steps_on_from_the_last():
    """Every decision of a vehicle has a history it has not seen, and the next one K steps on shares
    its first 16 − K rows with it: the bench's decisions cycle through such windows of one descent
    (only the depth channel changes), so each computes its token, from the prepared prefix where
    the predictor has one."""
    from aquawam_edge.layout import FULL, HISTORY, K
    from benchmarks.latency import N_HISTORIES, Cycle, rolling_histories, scene

    obs = scene(False)
    cycle = rolling_histories(obs)
    assert len(cycle) == N_HISTORIES
    assert len({o.history.tobytes() for o in cycle}) == N_HISTORIES
    others = np.ones(obs.history.shape[1], bool)
    others[FULL.depth] = False
    assert all(np.array_equal(o.state, obs.state) and np.array_equal(o.history[:, others], obs.history[:, others])
               for o in cycle)
    depth = cycle[0].history[:, FULL.depth] - obs.history[0, FULL.depth]  # a descent, 1 mm a row
    np.testing.assert_allclose(depth, np.arange(HISTORY) * 1e-3, atol=1e-6)
    for a, b in zip(cycle, cycle[1:]):
        np.testing.assert_array_equal(a.history[K:], b.history[:HISTORY - K])
        assert not np.array_equal(a.history[-K:], b.history[-K:])

    class Seen:
        def __init__(self):
            self.histories, self.between = [], []

        def decide(self, o):
            self.histories.append(o.history.tobytes())

        def prepare(self):
            self.between.append("prepare")

        def prepare_next(self, history):
            self.between.append(history.tobytes())

    planner = Seen()
    f = Cycle(planner, cycle)
    for _ in range(2 * N_HISTORIES):
        f()
        f.between()
    assert all(a != b for a, b in zip(planner.histories, planner.histories[1:]))
    # after each decision: the prepare, then the next decision's token on its history
    assert planner.between[0::2] == ["prepare"] * 2 * N_HISTORIES
    assert planner.between[1::2] == planner.histories[1:] + planner.histories[:1]
    off = Seen()
    g = Cycle(off, cycle, ahead=False)
    g(), g.between()
    assert off.between == ["prepare"]


def test_measure_runs_the_after_hook_untimed_after_each_call():
    import time

    from benchmarks.latency import measure

    calls = []
    times = measure({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, runs=2, warmup=1,
                    after={"a": lambda: (calls.append("A"), time.sleep(0.02))})
    assert "".join(calls) == "aAb" + "aAb" + "baA"
    assert times["a"][0].max() < 20.0  # the hook's 20 ms are not in the call's time


@pytest.mark.parametrize("argv", [["--gap-ms", "-1"], ["--gap-ms", "nan"], ["--block", "0"], ["--batches", "0"],
                                  ["--runs", "0"], ["--threads", "two"], ["--warmup", "-1"]])
def test_bench_refuses_bad_arguments_by_name(argv):
    import argparse

    from benchmarks.latency import add_arguments

    p = argparse.ArgumentParser(exit_on_error=False)
    add_arguments(p)
    with pytest.raises(argparse.ArgumentError, match=argv[0]):
        p.parse_args(argv)
    assert p.parse_args(["--gap-ms", "0", "--warmup", "0"]).gap_ms == 0.0


def test_quick_sets_only_the_runs_and_warmup_not_given():
    import argparse

    from benchmarks.latency import QUICK_RUNS, QUICK_WARMUP, RUNS, WARMUP, add_arguments, runs_and_warmup

    p = argparse.ArgumentParser()
    add_arguments(p)
    assert runs_and_warmup(p.parse_args([])) == (RUNS, WARMUP)
    assert runs_and_warmup(p.parse_args(["--quick"])) == (QUICK_RUNS, QUICK_WARMUP)
    assert runs_and_warmup(p.parse_args(["--quick", "--runs", "300", "--warmup", "0"])) == (300, 0)


def test_the_gemm_peak_counts_only_rates_measured_on_the_cores_the_workloads_get():
    import os

    from benchmarks.machine import matmul_peak_gflops

    pytest.importorskip("torch")
    one = matmul_peak_gflops(1, size=256, reps=2)  # numpy's BLAS would use every core
    assert one["numpy_counted"] is (os.cpu_count() == 1)
    assert one["peak"] == (max(one["numpy"], one["torch"]) if one["numpy_counted"] else one["torch"])
    every = matmul_peak_gflops(os.cpu_count(), size=256, reps=2)
    assert every["numpy_counted"] and every["peak"] == max(every["numpy"], every["torch"])


def test_bench_refuses_a_json_path_and_a_guard_it_cannot_honour_before_timing_anything(tmp_path):
    import argparse

    from benchmarks.latency import add_arguments, run

    p = argparse.ArgumentParser()
    add_arguments(p)
    (tmp_path / "afile").write_text("")
    for target in (tmp_path, tmp_path / "afile" / "out.json"):
        with pytest.raises(SystemExit, match="--json .*not a file path"):
            run(p.parse_args(["--json", str(target), "--quick", "--no-torch", "--batches", "1"]))
    with pytest.raises(SystemExit, match="--guard .*--no-torch"):
        run(p.parse_args(["--guard", "--no-torch", "--quick"]))


def test_bench_with_a_bundle_that_does_not_match_is_a_message(tmp_path):
    import argparse

    from benchmarks.latency import add_arguments, run

    p = argparse.ArgumentParser()
    add_arguments(p)
    with pytest.raises(SystemExit, match=r"(?s)aquawam bench: .*manifest.json"):
        run(p.parse_args(["--bundle", str(tmp_path), "--no-torch", "--quick", "--batches", "1"]))


@pytest.mark.parametrize("tool,argv", [("host_wake", ["--runs", "0"]), ("host_wake", ["--gaps-ms", "nan"]),
                                       ("host_wake", ["--gaps-ms", "0"]), ("host_wake", ["--batch", "0"]),
                                       ("host_wake", ["--warmup", "-1"]), ("op_profile", ["--runs", "0"]),
                                       ("op_profile", ["--batch", "-3"]), ("op_profile", ["--threads", "0"])])
def test_the_profiling_tools_refuse_bad_arguments_before_loading_anything(tool, argv, capsys):
    import importlib

    main = importlib.import_module(f"benchmarks.{tool}").main
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2 and argv[0] in capsys.readouterr().err
