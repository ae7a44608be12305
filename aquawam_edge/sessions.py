"""The one helper that creates every onnxruntime session of the runtime (DESIGN.md §11.5, §11.6, §12).

Providers are resolved in the order TensorRT → CUDA → CPU (or as configured), checked against those
the session really uses, the process shares one thread pool, spinning is off, and a session is not
``ready`` until its warm-up runs are done.

Thread pool (onnxruntime 1.32, checked): ``onnxruntime.set_global_thread_pool_sizes(intra, inter)``
creates the process-wide pools once (a second call raises, and a session with
``use_per_session_threads = False`` fails to construct before it); sessions join them with
``SessionOptions.use_per_session_threads = False``. Once they exist, onnxruntime refuses every
session of the process that asks for its own pools (the default of a bare ``InferenceSession``):
with the global pool, every session must come from here. Spinning: the session entries
``session.intra_op.allow_spinning``, ``session.inter_op.allow_spinning`` and
``session.force_spinning_stop`` are set from ``allow_spinning``, but onnxruntime applies them to
per-session pools only; the Python API has no spin control for the global pools (the C API's
``SetGlobalSpinControl`` is not exposed in 1.32), so with ``global_thread_pool`` the shared pool
keeps onnxruntime's default spinning. ``spin_control_effective`` says which case a config is in.
Sessions that only check a graph (bundle verification, export parity) take ``following_process``'s
config, so they work on either side of the global pool's creation without choosing for the process.
TensorRT engines are cached whenever TensorRT is requested (``trt_cache_dir``); never without it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import glob
import hashlib
import importlib
import importlib.metadata
import logging
import os
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Mapping

import numpy as np
import onnxruntime as ort

from .errors import (
    GraphContractError,
    NotReadyError,
    ProviderMismatchError,
    ProviderUnavailableError,
    ThreadPoolConflictError,
    first_line,
)

TENSORRT = "TensorrtExecutionProvider"
CUDA = "CUDAExecutionProvider"
CPU = "CPUExecutionProvider"
#: Preference order when providers are not configured (DESIGN.md §12).
PREFERENCE = (TENSORRT, CUDA, CPU)

_OPT_LEVELS = {
    "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
    "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
    "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
    "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
}
#: Where TensorRT engines are cached when ``SessionConfig.trt_cache_root`` is None: this variable's
#: folder when it is set, else DEFAULT_TRT_CACHE.
TRT_CACHE_ENV = "AQUAWAM_TRT_CACHE"
DEFAULT_TRT_CACHE = "~/.cache/aquawam/trt"
#: ``warmup_runs`` of a session that is never run before its caller warms it up itself, or that only
#: checks a graph (CHECK_CONFIG; imagination's rollout graph, warmed up by OnnxPredictor.use_token_split).
NO_WARMUP = 0

log = logging.getLogger(__name__)

_ORT_TYPES = {"tensor(float)": np.float32, "tensor(double)": np.float64, "tensor(int64)": np.int64,
              "tensor(int32)": np.int32, "tensor(bool)": np.bool_, "tensor(float16)": np.float16}


@dataclass(frozen=True)
class SessionConfig:
    """How every session of the runtime is made.

    providers: execution providers in priority order; ``None`` picks TensorRT → CUDA → CPU among
        those this onnxruntime build offers. CPU is always appended last (onnxruntime adds it anyway).
    intra_op_threads, inter_op_threads: sizes of the thread pools (the global pool when
        ``global_thread_pool``); 0 lets onnxruntime choose. One by default: the predictors use the
        other core by running their batch in shards (imagination.OnnxPredictor), which beats an
        intra-op pool on this 2-core machine (README "Latency").
    global_thread_pool: one process-wide pool shared by all sessions (DESIGN.md §12: 9.0 ms against
        16.3 ms for a two-round decision with per-session spinning pools).
    allow_spinning: keep pool threads spinning between runs (off: the 2-core machine is shared).
    optimization_level: "disable", "basic", "extended" or "all".
    warmup_runs: runs with zero inputs before a session reports ready (an integer >= 0). ``NO_WARMUP``
        (0) is for a session whose caller warms it up itself or that only checks a graph (CHECK_CONFIG):
        a session the decisions run with 0 would raise NotReadyError at the first decision.
    trt_cache_root: folder under which TensorRT engines (and TensorRT's timing cache) are cached, one
        sub-folder per model hash, runtime versions and ``trt_fp16`` (``engine_cache_dir``). Used
        whenever TensorRT is requested; None: ``$AQUAWAM_TRT_CACHE`` if set, else
        ``~/.cache/aquawam/trt``. Without TensorRT nothing is read or created. With TensorRT of an
        unknown version (``tensorrt_version``), or a folder that cannot be created, no cache is used
        (a warning is logged): an engine keyed on a wrong version could be a stale one.
    trt_fp16: let TensorRT build fp16 engines.
    """

    providers: tuple[str, ...] | None = None
    intra_op_threads: int = 1
    inter_op_threads: int = 1
    global_thread_pool: bool = True
    allow_spinning: bool = False
    optimization_level: str = "all"
    warmup_runs: int = 3
    trt_cache_root: str | None = None
    trt_fp16: bool = False

    def __post_init__(self) -> None:
        if self.providers is not None:
            # a str is iterable: "CPUExecutionProvider" would become 20 one-letter providers
            if isinstance(self.providers, (str, bytes)) or not isinstance(self.providers, (tuple, list)):
                raise ValueError(f"providers must be None (auto) or a tuple of provider names, got {self.providers!r}"
                                 + (f" (write ({self.providers!r},))" if isinstance(self.providers, str) else ""))
            if not self.providers or not all(isinstance(p, str) and p for p in self.providers):
                raise ValueError(f"providers must be None (auto) or a non-empty tuple of names, got {self.providers!r}")
            object.__setattr__(self, "providers", tuple(self.providers))  # a list, frozen and hashable
        if self.optimization_level not in _OPT_LEVELS:
            raise ValueError(f"optimization_level {self.optimization_level!r} not in {sorted(_OPT_LEVELS)}")
        for key in ("intra_op_threads", "inter_op_threads", "warmup_runs"):
            v = getattr(self, key)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"{key} must be an integer >= 0, got {v!r}")
        for key in ("global_thread_pool", "allow_spinning", "trt_fp16"):
            if not isinstance(getattr(self, key), bool):
                raise ValueError(f"{key} must be True or False, got {getattr(self, key)!r}")
        if self.trt_cache_root is not None and not (isinstance(self.trt_cache_root, (str, os.PathLike))
                                                    and str(self.trt_cache_root)):
            raise ValueError(f"trt_cache_root must be None or a folder, got {self.trt_cache_root!r}")

    @property
    def spin_control_effective(self) -> bool:
        """Whether ``allow_spinning`` reaches the pools (False with the global pool, see module doc)."""
        return not self.global_thread_pool


def resolve_providers(config: SessionConfig, available: tuple[str, ...] | None = None) -> tuple[str, ...]:
    """The providers to request, in order, CPU last; raises if a configured one is unavailable."""
    available = tuple(ort.get_available_providers() if available is None else available)
    if config.providers is None:
        chosen = tuple(p for p in PREFERENCE if p in available)
    else:
        missing = tuple(p for p in config.providers if p not in available)
        if missing:
            raise ProviderUnavailableError(tuple(config.providers), available)
        chosen = tuple(config.providers)
    return tuple(p for p in chosen if p != CPU) + (CPU,)


def check_providers(name: str, requested: tuple[str, ...], active: tuple[str, ...]) -> None:
    """Raise :class:`ProviderMismatchError` unless ``active`` equals ``requested`` (DESIGN.md §11.5)."""
    if tuple(active) != tuple(requested):
        raise ProviderMismatchError(name, tuple(requested), tuple(active))


def runtime_versions() -> dict[str, str]:
    """Versions that invalidate a compiled engine: onnxruntime, CUDA and TensorRT ("none" when unknown)."""
    return {"onnxruntime": ort.__version__, "cuda": str(getattr(ort, "cuda_version", "") or "none"),
            "tensorrt": tensorrt_version() or "none"}


def tensorrt_version() -> str | None:
    """TensorRT's version, or None: from its pip distribution, else its Python module (JetPack installs
    one without pip metadata), else ``getInferLibVersion()`` of libnvinfer.so (a JetPack with no Python
    bindings), else ``$AQUAWAM_TENSORRT_VERSION``. Every failure is a fallthrough, never an error."""
    for dist in ("tensorrt", "tensorrt-cu12", "tensorrt-cu11", "tensorrt_libs"):
        try:
            return importlib.metadata.version(dist)
        except Exception:  # noqa: BLE001 — PackageNotFoundError, or a broken distribution's metadata
            continue
    return _tensorrt_module_version() or _libnvinfer_version() or os.environ.get("AQUAWAM_TENSORRT_VERSION") or None


@functools.lru_cache(maxsize=1)
def _tensorrt_module_version() -> str | None:
    try:
        version = importlib.import_module("tensorrt").__version__
    except Exception:  # noqa: BLE001 — ImportError, or a broken install failing as it loads its libraries
        return None
    return str(version) if version else None


@functools.lru_cache(maxsize=1)
def _libnvinfer_version() -> str | None:
    names = [ctypes.util.find_library("nvinfer"), "libnvinfer.so", "libnvinfer.so.10", "libnvinfer.so.8"]
    for pattern in ("/usr/lib/*-linux-gnu/libnvinfer.so*", "/usr/local/cuda*/lib*/libnvinfer.so*"):
        names += sorted(glob.glob(pattern))
    for name in dict.fromkeys(n for n in names if n):
        try:
            fn = ctypes.CDLL(name).getInferLibVersion
            fn.restype, fn.argtypes = ctypes.c_int32, []
            version = int(fn())
        except Exception:  # noqa: BLE001 — OSError (no such library), AttributeError (no such symbol)
            continue
        if version > 0:
            return decode_infer_lib_version(version)
    return None


def decode_infer_lib_version(version: int) -> str:
    """"major.minor.patch" of ``getInferLibVersion()``: major·10000 + minor·100 + patch from TensorRT 10,
    major·1000 + minor·100 + patch before (NvInferVersion.h)."""
    if version >= 100000:
        return f"{version // 10000}.{version // 100 % 100}.{version % 100}"
    return f"{version // 1000}.{version // 100 % 10}.{version % 100}"


def trt_cache_dir(config: SessionConfig, model_bytes: bytes) -> Path | None:
    """The engine cache folder of ``model_bytes`` under ``config`` (see ``SessionConfig.trt_cache_root``),
    created; None, with a warning, where no cache can be used. Call only when TensorRT is requested."""
    versions = runtime_versions()
    if versions["tensorrt"] == "none":
        log.warning("TensorRT is requested but its version is unknown (no tensorrt distribution, module or "
                    "libnvinfer.so found; set AQUAWAM_TENSORRT_VERSION): engines are not cached, so each start "
                    "builds them again")
        return None
    root = config.trt_cache_root or os.environ.get(TRT_CACHE_ENV) or DEFAULT_TRT_CACHE
    try:
        cache = engine_cache_dir(Path(root).expanduser(), model_bytes, {**versions, "trt_fp16": str(config.trt_fp16)})
        cache.mkdir(parents=True, exist_ok=True)
    except (OSError, RuntimeError) as exc:  # RuntimeError: "~" with no home directory
        log.warning("TensorRT engine cache under %s cannot be used (%s): engines are not cached", root, exc)
        return None
    return cache


def engine_cache_dir(root: str | os.PathLike, model_bytes: bytes, versions: Mapping[str, str] | None = None) -> Path:
    """``root/<sha256(model)[:16]>-<sha256(versions)[:12]>``: a new model or runtime never reuses an engine.
    ``versions``: runtime_versions() and the settings that change the engine (trt_fp16)."""
    versions = runtime_versions() if versions is None else versions
    model_key = hashlib.sha256(model_bytes).hexdigest()[:16]
    version_key = hashlib.sha256(repr(sorted(versions.items())).encode()).hexdigest()[:12]
    return Path(root) / f"{model_key}-{version_key}"


_pool_lock = threading.Lock()
_pool_sizes: tuple[int, int] | None = None


def ensure_global_thread_pool(intra: int, inter: int) -> tuple[int, int]:
    """Create the process-wide onnxruntime pools once; a later request must ask for the same sizes."""
    global _pool_sizes
    with _pool_lock:
        if _pool_sizes is None:
            try:
                ort.set_global_thread_pool_sizes(intra, inter)
            except Exception as exc:  # onnxruntime raises its own Fail type
                raise ThreadPoolConflictError((intra, inter), None) from exc
            _pool_sizes = (intra, inter)
        elif _pool_sizes != (intra, inter):
            raise ThreadPoolConflictError((intra, inter), _pool_sizes)
        return _pool_sizes


def global_thread_pool_sizes() -> tuple[int, int] | None:
    """The (intra, inter) sizes of the global pool this module created, or None."""
    return _pool_sizes


def following_process(config: SessionConfig) -> SessionConfig:
    """``config`` made to fit the process as it is now: joining the global pool (at its sizes) when this
    module created one, else a session with its own pools of ``config``'s sizes.

    For sessions that only check or compare a graph (bundle verification, export parity): they must
    work before and after the runtime's global pool exists and never decide the process's threading.
    """
    if _pool_sizes is None:
        return replace(config, global_thread_pool=False)
    return replace(config, global_thread_pool=True, intra_op_threads=_pool_sizes[0], inter_op_threads=_pool_sizes[1])


#: The session of a check (bundle verification, export parity): CPU, one thread, no warm-up (it is run
#: once by the check itself, never by a decision); pass it through :func:`following_process`.
CHECK_CONFIG = SessionConfig(providers=(CPU,), intra_op_threads=1, inter_op_threads=1, global_thread_pool=False,
                             warmup_runs=NO_WARMUP)


def _session_options(config: SessionConfig) -> ort.SessionOptions:
    so = ort.SessionOptions()
    so.graph_optimization_level = _OPT_LEVELS[config.optimization_level]
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    spin = "1" if config.allow_spinning else "0"
    so.add_session_config_entry("session.intra_op.allow_spinning", spin)
    so.add_session_config_entry("session.inter_op.allow_spinning", spin)
    if not config.allow_spinning:
        so.add_session_config_entry("session.force_spinning_stop", "1")
    if config.global_thread_pool:
        ensure_global_thread_pool(config.intra_op_threads, config.inter_op_threads)
        so.use_per_session_threads = False
    else:
        so.intra_op_num_threads = config.intra_op_threads
        so.inter_op_num_threads = config.inter_op_threads
    return so


def _provider_entries(requested: tuple[str, ...], config: SessionConfig, model_bytes: bytes) -> list:
    entries: list = []
    for p in requested:
        if p != TENSORRT:
            entries.append(p)
            continue
        options = {"trt_fp16_enable": "True" if config.trt_fp16 else "False"}
        cache = trt_cache_dir(config, model_bytes)
        if cache is not None:
            options.update({"trt_engine_cache_enable": "True", "trt_engine_cache_path": str(cache),
                            "trt_timing_cache_enable": "True", "trt_timing_cache_path": str(cache)})
        entries.append((p, options))
    return entries


@dataclass
class ManagedSession:
    """An onnxruntime session made by :func:`create_session`, with its names resolved once."""

    name: str
    session: ort.InferenceSession
    providers: tuple[str, ...]
    model_sha256: str
    input_names: tuple[str, ...] = field(init=False)
    output_names: tuple[str, ...] = field(init=False)
    ready: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        self.input_names = tuple(i.name for i in self.session.get_inputs())
        self.output_names = tuple(o.name for o in self.session.get_outputs())

    def expect(self, inputs: Mapping[str, tuple], outputs: Mapping[str, tuple]) -> None:
        """Check names, ranks and dims of the graph: an int must match; ``None`` or a str must be free there."""
        for kind, want, got in (("inputs", inputs, self.session.get_inputs()),
                                ("outputs", outputs, self.session.get_outputs())):
            found = {a.name: tuple(a.shape) for a in got}
            if set(found) != set(want):
                raise GraphContractError(self.name, f"{kind} names", sorted(want), sorted(found))
            for n, shape in want.items():
                g = found[n]
                ok = len(g) == len(shape) and all(
                    (not isinstance(d, int)) if (w is None or isinstance(w, str)) else (isinstance(d, int) and d == w)
                    for w, d in zip(shape, g))
                if not ok:
                    raise GraphContractError(self.name, f"shape of {kind[:-1]} {n!r}", shape, g)

    def warm_up(self, runs: int, dims: Mapping[str, int] | None = None, free_dim: int = 1) -> None:
        """Run ``runs`` times on zeros (free dims from ``dims`` by name, else ``free_dim``), then report ready."""
        dims = dict(dims or {})
        feeds = {}
        for a in self.session.get_inputs():
            shape = tuple(d if isinstance(d, int) else dims.get(str(d), free_dim) for d in a.shape)
            feeds[a.name] = np.zeros(shape, _ORT_TYPES.get(a.type, np.float32))
        for _ in range(runs):
            self.session.run(None, feeds)
        self.ready = True

    def run(self, feeds: Mapping[str, np.ndarray]) -> list[np.ndarray]:
        """``session.run`` for all outputs; refuses before warm-up (DESIGN.md §11.6)."""
        if not self.ready:
            raise NotReadyError(self.name)
        return self.session.run(None, dict(feeds))


def create_session(model: bytes | str | os.PathLike, config: SessionConfig = SessionConfig(), *,
                   name: str = "model", warmup_dims: Mapping[str, int] | None = None,
                   warmup_free_dim: int = 1, available: tuple[str, ...] | None = None) -> ManagedSession:
    """Make, check and warm up one session.

    model: the ONNX file's bytes or path. warmup_dims: values for the graph's free dims by name during
    warm-up (e.g. ``{"B": 128}``), warmup_free_dim for the others. Raises ProviderUnavailableError,
    ProviderMismatchError, ThreadPoolConflictError.
    """
    model_bytes = model if isinstance(model, (bytes, bytearray)) else Path(model).read_bytes()
    requested = resolve_providers(config, available)
    if not config.global_thread_pool and _pool_sizes is not None:
        raise ThreadPoolConflictError(None, _pool_sizes, f"with (intra, inter) {_pool_sizes}")
    try:
        session = ort.InferenceSession(bytes(model_bytes), _session_options(config),
                                       providers=_provider_entries(requested, config, model_bytes))
    except RuntimeError as exc:  # onnxruntime's own untyped error when the pools do not match
        if "global thread pool" in str(exc) or "per session threadpools" in str(exc):
            raise ThreadPoolConflictError(None, _pool_sizes, "(created outside this module)") from exc
        raise
    check_providers(name, requested, tuple(session.get_providers()))
    session.disable_fallback()  # a failing provider at run time must fail, not silently move to CPU
    managed = ManagedSession(name, session, requested, hashlib.sha256(model_bytes).hexdigest())
    if config.warmup_runs:
        try:
            managed.warm_up(config.warmup_runs, warmup_dims, warmup_free_dim)
        except Exception as exc:  # onnxruntime's untyped failure of a graph that opens but cannot run
            raise GraphContractError(name, "a warm-up run on zeros:", "to run", f"an error: {first_line(exc)}") from exc
    return managed
