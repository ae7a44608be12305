"""Where one imagine() spends its time: onnxruntime's own profile of a predictor's rollout graph (the
part after the token split, aquawam_edge.graph_split), by operator type, at one batch and thread; with
``--part token`` the history's part instead (the disturbance token, computed once per decision).

    .venv/bin/python -m benchmarks.op_profile [--bundle models/aquawam-v1] [--dim 19] [--batch 128] [--runs 200]
                                              [--part rollout|token]

Prints the operators onnxruntime runs after its graph optimisations (their count, and each type's
share of the kernel time). Sessions here are private (profiling is a per-session option), so run it
in its own process, not beside the runtime's global thread pool.
"""

from __future__ import annotations

import argparse
import collections
import json
import tempfile
from pathlib import Path

import numpy as np

from aquawam_edge.bundle import load_bundle
from aquawam_edge.cli_args import positive_int
from aquawam_edge.graph_split import split_at_history
from aquawam_edge.layout import COMMAND_DIM, COMMAND_HIGH, COMMAND_LOW, HISTORY, H

ROOT = Path(__file__).resolve().parents[1]


def private_options(threads: int = 1):
    """A private session's options: ``threads`` intra-op threads, one inter-op, spinning off (the
    runtime's own sessions come from aquawam_edge.sessions and its global pool instead)."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads, so.inter_op_num_threads = threads, 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return so


def random_history(rng: np.random.Generator, dim: int) -> np.ndarray:
    """(1, HISTORY, dim + COMMAND_DIM) float32: 0.1 · N(0, 1), a history to compute a token from."""
    return (0.1 * rng.standard_normal((1, HISTORY, dim + COMMAND_DIM))).astype(np.float32)


def rollout_feeds(split, token, history: np.ndarray, rng: np.random.Generator, dim: int, batch: int) -> dict:
    """The rollout graph's feeds: a zero state, ``batch`` candidates uniform in the command range (drawn
    from ``rng`` after the history), and the token's frontier computed once by the ``token`` session."""
    actions = COMMAND_LOW + rng.uniform(size=(batch, H, COMMAND_DIM)) * (COMMAND_HIGH - COMMAND_LOW)
    return {"state": np.zeros((1, dim), np.float32), "actions": actions.astype(np.float32),
            **dict(zip(split.frontier, token.run(list(split.frontier), {"history": history})))}


def profile(bundle: Path, dim: int = 19, batch: int = 128, runs: int = 200, threads: int = 1,
            part: str = "rollout") -> dict:
    """{"operators": n after optimisation, "kernel_ms_per_run": total, "by_type": {op: (ms, share)}}.

    part: "rollout" (the candidates' chain, at ``batch``) or "token" (the history's part, once per
    decision; ``batch`` does not apply)."""
    if part not in ("rollout", "token"):
        raise ValueError(f"part must be 'rollout' or 'token', got {part!r}")
    import onnx
    import onnxruntime as ort

    split = split_at_history(Path(load_bundle(bundle).model_path("predictor", dim)).read_bytes())
    if split is None:
        raise SystemExit(f"{bundle}: the predictor_{dim} graph has no cut at its token")
    with tempfile.TemporaryDirectory(prefix="aquawam-op-profile-") as tmp:
        def options(profiling: bool) -> ort.SessionOptions:
            so = private_options(threads)
            if profiling:
                so.enable_profiling = True
                so.profile_file_prefix = str(Path(tmp) / part)
                so.optimized_model_filepath = str(Path(tmp) / "optimized.onnx")
            return so

        cpu = ["CPUExecutionProvider"]
        profiled = part == "token"
        token = ort.InferenceSession(split.token_model, options(profiled), providers=cpu)
        rollout = ort.InferenceSession(split.rollout_model, options(not profiled), providers=cpu)
        rng = np.random.default_rng(0)
        history = random_history(rng, dim)
        if profiled:
            session, feeds = token, {"history": history}
        else:
            session, feeds = rollout, rollout_feeds(split, token, history, rng, dim, batch)
        for _ in range(runs):
            session.run(None, feeds)
        events = json.loads(Path(session.end_profiling()).read_text())
        n_ops = len(onnx.load(str(Path(tmp) / "optimized.onnx")).graph.node)
    us = collections.Counter()
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            us[e["args"]["op_name"]] += e["dur"]
    total = sum(us.values())
    return {"bundle": str(bundle), "dim": dim, "part": part, "batch": batch if part == "rollout" else None,
            "runs": runs, "threads": threads, "operators": n_ops,
            "kernel_ms_per_run": total / runs / 1e3,
            "by_type": {op: (d / runs / 1e3, d / total) for op, d in us.most_common()}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.op_profile", description=__doc__.splitlines()[0])
    p.add_argument("--bundle", type=Path, default=ROOT / "models" / "aquawam-v1")
    p.add_argument("--dim", type=int, choices=(19, 35), default=19)
    p.add_argument("--batch", type=positive_int, default=128)
    p.add_argument("--runs", type=positive_int, default=200)
    p.add_argument("--threads", type=positive_int, default=1)
    p.add_argument("--part", choices=("rollout", "token"), default="rollout",
                   help="the candidates' chain (default) or the history's part (the disturbance token)")
    a = p.parse_args(argv)
    r = profile(a.bundle, a.dim, a.batch, a.runs, a.threads, a.part)
    where = f"rollout at B={r['batch']}" if a.part == "rollout" else "token (once per history)"
    print(f"{r['bundle']}: predictor_{r['dim']} {where}, {r['threads']} thread(s), {r['runs']} runs: "
          f"{r['operators']} operators after optimisation, kernels {r['kernel_ms_per_run']:.2f} ms per run "
          "(profiling adds its own overhead)")
    for op, (ms, share) in r["by_type"].items():
        print(f"  {op:24s} {ms:7.3f} ms  {100 * share:5.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
