"""What a latency number depends on: the machine, the library versions, the measured fp32 matmul peak,
and the predictor's FLOPs counted from its weight shapes."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from aquawam_edge.layout import HISTORY


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


#: The vector extensions a GEMM's speed turns on, as /proc/cpuinfo names them.
SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "avx512_vnni", "avx_vnni", "amx_tile",
              "asimd", "sve")


def cpu_id(cpuinfo: str | None = None) -> dict:
    """The first processor's vendor, family, model and stepping and its SIMD_FLAGS, from /proc/cpuinfo
    (``cpuinfo``: its text, for tests); {} where there is none. A model name such as "AMD EPYC" may
    cover CPUs of 4× different GEMM rates (README "Latency", "A slower host")."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return {}
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        if not line.strip():
            if fields:
                break  # the first processor's block only
            continue
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    if not fields:
        return {}
    flags = set((fields.get("flags") or fields.get("Features") or "").split())
    out = {k: fields[f] for k, f in (("vendor", "vendor_id"), ("family", "cpu family"), ("model", "model"),
                                      ("stepping", "stepping")) if f in fields}
    out["simd"] = [f for f in SIMD_FLAGS if f in flags]
    return out


def machine_info() -> dict:
    """CPU model (and its cpu_id), cores, OS, Python and library versions (torch only if already
    importable)."""
    import onnxruntime as ort

    info = {"cpu": cpu_model(), "cpu_id": cpu_id(), "cpus": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__, "onnxruntime": ort.__version__}
    try:
        import torch

        info["torch"] = torch.__version__
    except ImportError:
        info["torch"] = None
    try:
        info["load_average_1min"] = round(os.getloadavg()[0], 2)
    except OSError:
        pass
    return info


def gemm_rate(matmul, a, b, reps: int) -> float:
    """Best GFLOP/s of ``matmul(a, b)`` over ``reps`` timed calls (after one untimed)."""
    n, k = a.shape
    m = b.shape[1]
    matmul(a, b)
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        matmul(a, b)
        best = min(best, time.perf_counter() - t0)
    return 2.0 * n * k * m / best / 1e9


def matmul_peak_gflops(threads: int, size: int = 2048, reps: int = 5) -> dict[str, float]:
    """fp32 square GEMM rate, GFLOP/s, of numpy (its BLAS, its own threads) and of torch at ``threads``
    threads if torch is installed; ``peak`` is the higher of those run on ``threads`` cores (best of
    ``reps`` each: a peak, not a median). numpy's BLAS uses every core whatever ``threads`` is, so
    its rate counts only when ``threads`` covers them all (``numpy_counted``); below that it is the
    rate of more cores than the workloads get."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((size, size), dtype=np.float32)
    b = rng.standard_normal((size, size), dtype=np.float32)
    out = {"numpy": gemm_rate(np.matmul, a, b, reps), "size": size}
    counted = ["numpy"] if threads >= (os.cpu_count() or 1) else []
    try:
        import torch
    except ImportError:
        torch = None
    if torch is not None:
        torch.set_num_threads(threads)
        ta, tb = torch.from_numpy(a), torch.from_numpy(b)
        out["torch"] = gemm_rate(torch.mm, ta, tb, reps)
        counted.append("torch")
    if not counted:  # neither runs on ``threads`` cores: numpy's all-core rate is the only one there is
        counted = ["numpy"]
    out["numpy_counted"] = "numpy" in counted
    out["peak"] = max(out[k] for k in counted)
    return out


def predictor_flops(path: Path, batch: int, calls: int) -> dict[str, float] | None:
    """FLOPs (a multiply-add = 2) of one imagine() at ``batch`` from the graph's weight shapes.

    per_candidate: the products each candidate row goes through, ``calls`` chained calls each, at
    ``batch`` rows: in the paper's form the Linear layers of f_nom and f_res (the token's part of f_res's
    first layer included: that graph computes it per row), in the inference form
    (export/inference_form.py) its first, middle and last layers (the token's part computed once, the
    last layers only for the learned channels); token: the history encoder E_φ once (embedding over 16
    steps, the GRU's input and recurrent products, the head) and, in the inference form, the token's
    first-layer product. None without the ``onnx`` package.
    """
    try:
        import onnx
    except ImportError:
        return None
    model = onnx.load(str(path), load_external_data=False)
    shapes = {i.name: tuple(i.dims) for i in model.graph.initializer}
    if "w1_nom" in shapes:
        layers = ("w1_nom", "w1_res", "l2_nom.weight", "l2_res.weight", "w3_nom", "w3_res")
        mlp = sum(shapes[n][0] * shapes[n][1] for n in layers)
    else:
        mlp = sum(r * c for n, (r, c) in ((n, s) for n, s in shapes.items() if len(s) == 2)
                  if n.startswith(("f_nom.", "f_res.")) and n.endswith(".weight"))
    per_candidate = 2.0 * batch * calls * mlp
    token = 0.0
    for node in model.graph.node:
        if node.op_type == "GRU":
            w, r = shapes[node.input[1]], shapes[node.input[2]]  # (1, 3H, in), (1, 3H, H)
            token += 2.0 * HISTORY * (w[1] * w[2] + r[1] * r[2])
        elif node.op_type == "MatMul" and node.input[1] in shapes and node.output[0].startswith("/encoder/"):
            rows, cols = shapes[node.input[1]]
            token += 2.0 * HISTORY * rows * cols
    for name in ("encoder.head.2.weight", "w1_token"):
        if name in shapes:
            token += 2.0 * shapes[name][0] * shapes[name][1]
    return {"per_candidate": per_candidate, "token": token, "total": per_candidate + token}


def write_results(path: Path | None, results: dict) -> None:
    """A benchmark's results as JSON at ``path`` (written atomically), and a line that says so;
    nothing when ``path`` is None (no ``--json``)."""
    if path is None:
        return
    from aquawam_edge.atomic import atomic_write_text

    atomic_write_text(path, json.dumps(results, indent=2))
    print(f"wrote {path}")
