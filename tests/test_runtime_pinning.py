"""Shards pinned to CPUs (imagination.shard_cpus, OnnxPredictor ``cpus``, networks_from_bundle ``pin``):
each shard's thread on its own CPU, the caller's on the first, and the states those of an unpinned run.

Pinning the caller is a side effect on the calling thread, so every pinned call here runs on a thread
of its own: pytest's thread keeps the mask it came with."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import numpy as np
import pytest

from aquawam_edge.layout import FULL, H
from aquawam_edge.sessions import SessionConfig

CPU_ONLY = SessionConfig(providers=("CPUExecutionProvider",), warmup_runs=1, global_thread_pool=False,
                         intra_op_threads=1)
needs_affinity = pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                                    reason="pinning needs Linux and at least 2 CPUs")


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory) -> Path:
    pytest.importorskip("torch")
    from tests.fakes.tiny_bundle import write_tiny_bundle

    return write_tiny_bundle(tmp_path_factory.mktemp("pin") / "tiny")


def _on_a_thread(fn):
    """fn() on a new thread; its result, or its exception raised here."""
    box: dict = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as exc:  # handed to the test
            box["error"] = exc

    t = threading.Thread(target=run)
    t.start()
    t.join()
    if "error" in box:
        raise box["error"]
    return box["value"]


def test_shard_cpus_takes_the_lowest_allowed_cpus_one_per_shard_or_none():
    from aquawam_edge.imagination import shard_cpus

    assert shard_cpus(2, {0, 1}) == (0, 1)
    assert shard_cpus(2, {7, 3, 5}) == (3, 5)
    assert shard_cpus(3, {0, 1}) is None  # fewer CPUs than shards: nothing pinned
    assert shard_cpus(1, {0, 1}) is None  # one shard runs on the caller alone


@needs_affinity
def test_pinned_shards_run_on_their_cpus_and_give_the_unpinned_states(bundle_dir):
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import PROCESS_CPUS, networks_from_bundle, shard_cpus

    bundle = load_bundle(bundle_dir)
    mine = os.sched_getaffinity(0)
    free = networks_from_bundle(bundle, CPU_ONLY, max_batch=64, warmup_batch=8, shards=2)
    pinned = networks_from_bundle(bundle, CPU_ONLY, max_batch=64, warmup_batch=8, shards=2, pin=True)
    cpus = shard_cpus(2)
    assert free.cpus is None and pinned.cpus == cpus and pinned.full.cpus == pinned.vehicle.cpus == cpus
    worker = pinned.full._workers[0]
    assert worker.cpu == cpus[1] and os.sched_getaffinity(worker._thread.native_id) == {cpus[1]}
    rng = np.random.default_rng(3)
    state = rng.standard_normal(FULL.dim).astype(np.float32)
    hist = (0.1 * rng.standard_normal((16, FULL.dim + 13))).astype(np.float32)
    acts = rng.uniform(-1, 1, (64, H, 13)).astype(np.float32)
    want = free.full.imagine(state, hist, acts).copy()

    def pinned_call():
        got = pinned.full.imagine(state, hist, acts).copy()
        return got, os.sched_getaffinity(0)

    got, caller_mask = _on_a_thread(pinned_call)
    np.testing.assert_array_equal(got, want)
    assert caller_mask == {cpus[0]}  # the caller's thread, pinned by the sharded call
    assert os.sched_getaffinity(0) == mine and set(PROCESS_CPUS) >= mine  # this thread untouched
    for nets in (free, pinned):
        nets.vehicle.close()
        nets.full.close()


@needs_affinity
def test_free_thread_gives_the_thread_every_cpu_the_process_had():
    from aquawam_edge.imagination import PROCESS_CPUS, free_thread, pin_thread

    def pin_then_free():
        cpu = min(PROCESS_CPUS)
        pin_thread(cpu)
        pinned = os.sched_getaffinity(0)
        free_thread()
        return pinned, os.sched_getaffinity(0)

    pinned, freed = _on_a_thread(pin_then_free)
    assert pinned == {min(PROCESS_CPUS)} and freed == set(PROCESS_CPUS)


def test_one_shard_pins_nothing_and_a_cpu_list_must_match_the_shards(bundle_dir):
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import OnnxPredictor, networks_from_bundle

    nets = networks_from_bundle(load_bundle(bundle_dir), CPU_ONLY, max_batch=16, warmup_batch=8, shards=1, pin=True)
    assert nets.cpus is None and nets.full.cpus is None
    with pytest.raises(ValueError, match="one CPU per shard"):
        OnnxPredictor(nets.full.session, FULL.dim, 16, shards=2, cpus=(0,))


def test_aquawam_run_and_bench_pin_unless_told_not_to():
    import argparse

    from aquawam_edge.run_cli import add_arguments
    from benchmarks.latency import add_arguments as bench_arguments

    p = argparse.ArgumentParser()
    add_arguments(p)
    assert p.parse_args(["--waypoint", "1,2,3"]).no_pin is False
    assert p.parse_args(["--waypoint", "1,2,3", "--no-pin"]).no_pin is True
    b = argparse.ArgumentParser()
    bench_arguments(b)
    assert b.parse_args([]).no_pin is False and b.parse_args(["--no-pin"]).no_pin is True


@needs_affinity
def test_a_cpu_the_process_cannot_have_leaves_the_shard_unpinned_and_working():
    from aquawam_edge.imagination import ShardWorker

    w = ShardWorker("test-shard", cpu=4096)  # no such CPU: sched_setaffinity refuses it
    assert w.cpu is None and "CPU 4096" in w.pin_error
    seen = []
    w.start(lambda: seen.append(os.sched_getaffinity(0)))
    w.join()
    assert seen and len(seen[0]) >= 1
    w.close()
