"""Latency of this tree against another commit, in alternating pairs of `aquawam bench` runs.

    .venv/bin/python -m benchmarks.latency_ab REV [--pairs 5] [-- BENCH ARGS ...]

This host's speed drifts by ±20–30 % from one minute to the next (README "Latency"), so two bench
runs made minutes apart do not compare. Here REV is checked out into a temporary git worktree and the
two trees' benchmarks run one after the other, the order swapped every pair (ABBA…), each in its own
process with this interpreter; the table gives every pair's p50s and, per workload, the median of the
differences (this tree − REV) and how many pairs got faster. This tree includes uncommitted changes.
BENCH ARGS go to both runs (default: ``--threads 2 --no-torch --batches 128 --runs 150``, about 15 s
a run). Nothing is judged: it prints, and with ``--json PATH`` writes, what it measured.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from aquawam_edge.atomic import atomic_write_text

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_BENCH_ARGS = ("--threads", "2", "--no-torch", "--batches", "128", "--runs", "150")


def order(pairs: int) -> list[tuple[int, str]]:
    """(pair, tree) in run order, tree "base" or "head", swapped every pair: base head head base …"""
    out = []
    for i in range(pairs):
        out += [(i, t) for t in (("base", "head") if i % 2 == 0 else ("head", "base"))]
    return out


def summarize(runs: dict[str, list[dict]]) -> dict[str, dict]:
    """Per workload: the p50s of each tree by pair, the median of head − base, how many pairs head was
    faster in. ``runs``: {"base": [bench JSON, …], "head": [...]}, one per pair, pair order."""
    out = {}
    for name in runs["base"][0]["workloads"]:
        base = [r["workloads"][name]["p50_ms"] for r in runs["base"]]
        head = [r["workloads"][name]["p50_ms"] for r in runs["head"]]
        diff = np.subtract(head, base)
        out[name] = {"base_p50_ms": base, "head_p50_ms": head, "median_change_ms": float(np.median(diff)),
                     "head_faster": int((diff < 0).sum()), "pairs": len(diff)}
    return out


def table(summary: dict[str, dict], base_rev: str) -> str:
    lines = [f"p50 ms, pair by pair: {base_rev} -> this tree"]
    for name, s in summary.items():
        pairs = "  ".join(f"{b:.2f}->{h:.2f}" for b, h in zip(s["base_p50_ms"], s["head_p50_ms"]))
        lines.append(f"{name:<17} {pairs}   median change {s['median_change_ms']:+.2f} ms, "
                     f"faster in {s['head_faster']}/{s['pairs']}")
    return "\n".join(lines)


def _bench(tree: Path, args: list[str], out: Path) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.latency", *args, "--json", str(out)]
    res = subprocess.run(cmd, cwd=tree, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"benchmarks.latency_ab: the bench failed in {tree}:\n{res.stderr[-2000:]}")
    return json.loads(out.read_text())


def run(rev: str, pairs: int, bench_args: list[str]) -> dict:
    base_rev = subprocess.run(["git", "rev-parse", "--short", f"{rev}^{{commit}}"], cwd=ROOT,
                              capture_output=True, text=True)
    if base_rev.returncode != 0:
        raise SystemExit(f"benchmarks.latency_ab: {rev!r} is not a commit of {ROOT}: {base_rev.stderr.strip()}")
    base_rev = base_rev.stdout.strip()
    with tempfile.TemporaryDirectory(prefix="aquawam-ab-") as tmp:
        tree = Path(tmp) / "base"
        added = subprocess.run(["git", "worktree", "add", "--detach", str(tree), base_rev], cwd=ROOT,
                               capture_output=True, text=True)
        if added.returncode != 0:
            raise SystemExit(f"benchmarks.latency_ab: cannot check {base_rev} out: {added.stderr.strip()}")
        try:
            runs: dict[str, list] = {"base": [None] * pairs, "head": [None] * pairs}
            for k, (i, which) in enumerate(order(pairs)):
                print(f"latency_ab [{k + 1}/{2 * pairs}] {which}", file=sys.stderr, flush=True)
                runs[which][i] = _bench(tree if which == "base" else ROOT, bench_args,
                                        Path(tmp) / f"{which}{i}.json")
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, capture_output=True)
    return {"base": base_rev, "bench_args": bench_args, "pairs": pairs, "workloads": summarize(runs)}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    bench_args = list(DEFAULT_BENCH_ARGS)
    if "--" in argv:
        k = argv.index("--")
        argv, bench_args = argv[:k], argv[k + 1:]
    p = argparse.ArgumentParser(prog="python -m benchmarks.latency_ab", description=__doc__.splitlines()[0])
    p.add_argument("rev", help="the commit to compare with (checked out into a temporary worktree)")
    p.add_argument("--pairs", type=int, default=5, help="pairs of runs, the order swapped every pair (default 5)")
    p.add_argument("--json", type=Path, default=None, help="write the summary here")
    args = p.parse_args(argv)
    if args.pairs < 1:
        raise SystemExit(f"benchmarks.latency_ab: --pairs must be >= 1, got {args.pairs}")
    doc = run(args.rev, args.pairs, bench_args)
    print(table(doc["workloads"], doc["base"]))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.json, json.dumps(doc, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
