"""The project's typed errors, one hierarchy under AquawamError: bundles, sessions, graph contracts,
readiness. Each says what was expected, what was found and where to look next (CONVENTIONS.md §9)."""

from __future__ import annotations


class AquawamError(Exception):
    """Base of every error this project raises on purpose."""


def first_line(exc: BaseException, limit: int = 300) -> str:
    """The first line of ``exc``'s message, at most ``limit`` characters (its type's name when the
    message is empty): how an untyped library error (onnxruntime's) is quoted in one of ours."""
    lines = str(exc).strip().splitlines()
    return (lines[0] if lines else type(exc).__name__)[:limit]


class BundleError(AquawamError):
    """A model bundle could not be used."""


class BundleMismatchError(BundleError):
    """A bundle differs from what this runtime expects (hash, layout, file, opset, metadata).

    ``differences`` lists every difference found, each as "what: expected X, found Y".
    """

    def __init__(self, path: str, differences: list[str]) -> None:
        self.path = str(path)
        self.differences = list(differences)
        lines = "\n  - ".join(self.differences)
        super().__init__(
            f"bundle {self.path} does not match this runtime:\n  - {lines}\n"
            "rebuild it with `aquawam export` from this code revision, or check it with `aquawam check-bundle`"
        )


class RuntimeStartupError(AquawamError, RuntimeError):
    """Base of every error that stops the runtime from becoming ready (sessions, graph contracts,
    readiness). Also a RuntimeError, as callers written before the merge catch it as one."""

    hint: str = ""

    def __init__(self, message: str, hint: str | None = None) -> None:
        self.message = message
        if hint is not None:
            self.hint = hint
        super().__init__(f"{message}" + (f" (hint: {self.hint})" if self.hint else ""))


class ProviderUnavailableError(RuntimeStartupError):
    """An execution provider was requested that this onnxruntime build does not offer."""

    hint = "install onnxruntime-gpu with TensorRT/CUDA, or configure providers=('CPUExecutionProvider',)"

    def __init__(self, requested: tuple[str, ...], available: tuple[str, ...]) -> None:
        self.requested = requested
        self.available = available
        missing = tuple(p for p in requested if p not in available)
        super().__init__(f"providers {missing} requested but onnxruntime offers only {available}")


class ProviderMismatchError(RuntimeStartupError):
    """The providers a session actually uses differ from those requested (DESIGN.md §11.5)."""

    hint = "onnxruntime fell back silently; read its log above for the provider's failure"

    def __init__(self, name: str, requested: tuple[str, ...], active: tuple[str, ...]) -> None:
        self.name = name
        self.requested = requested
        self.active = active
        super().__init__(f"session {name!r}: requested providers {requested}, active {active}")


class ThreadPoolConflictError(RuntimeStartupError):
    """The process-wide thread pool conflicts with a session's threading (sizes, or per-session pools).

    Once onnxruntime's global pools exist, every session of the process must join them.
    """

    hint = ("onnxruntime's global pools are created once per process and then every session must use "
            "them: make all sessions through aquawam_edge.sessions.create_session with one SessionConfig")

    def __init__(self, wanted: tuple[int, int] | None, existing: tuple[int, int] | None, detail: str = "") -> None:
        self.wanted = wanted
        self.existing = existing
        if wanted is None:
            msg = f"a session with its own thread pools was asked for, but the global pool exists {detail}"
        else:
            found = "by someone else, sizes unknown" if existing is None else f"with (intra, inter) {existing}"
            msg = f"global thread pool wanted with (intra, inter) {wanted}, already created {found}"
        super().__init__(msg.strip())


class GraphContractError(RuntimeStartupError):
    """A graph's inputs or outputs differ from the contract the runtime needs (DESIGN.md §8)."""

    hint = "re-export the bundle with the export package of this revision"

    def __init__(self, name: str, what: str, expected: object, found: object) -> None:
        self.name = name
        self.what = what
        self.expected = expected
        self.found = found
        super().__init__(f"graph {name!r}: {what} expected {expected}, found {found}")


class PrecisionMismatchError(RuntimeStartupError):
    """A predictor run at reduced precision (the bundle's fp16 variant, or TensorRT's fp16 engines)
    differs from the bundle's fp32 graph on the CPU by more than the runtime allows."""

    hint = "fly the fp32 graphs (precision float32, no trt_fp16), or re-export the bundle and check it again"

    def __init__(self, name: str, error_m_s: float, tolerance_m_s: float, detail: str = "") -> None:
        self.name = name
        self.error_m_s = error_m_s
        self.tolerance_m_s = tolerance_m_s
        super().__init__(f"{name}: predicted velocities differ from the fp32 graph's by up to {error_m_s:.3g} m/s "
                         f"(allowed {tolerance_m_s:.3g} m/s){detail}")


class NotReadyError(RuntimeStartupError):
    """A session was used before its warm-up runs finished."""

    hint = "call warm_up() (create_session does it unless warmup_runs=0)"

    def __init__(self, name: str) -> None:
        self.name = name
        super().__init__(f"session {name!r} is not ready: warm-up has not run")
