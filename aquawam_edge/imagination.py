"""onnxruntime-backed networks of the bundle: imagine (Eq. 2 chained, Eq. 5), estimate (Eq. 5), the
grasp-outcome head. Each wraps a session from sessions.create_session, checks its graph contract once
and feeds preallocated float32 buffers through io binding (DESIGN.md §8). A predictor may also run
split at its disturbance token (graph_split.py): the token is then computed once per distinct history,
so the two cruise rounds of one decision share it. And a predictor may run a batch as shards on
persistent threads (onnxruntime releases the GIL while it runs): one core per shard, one hand-over
per imagine() instead of one per operator as with an intra-op pool."""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .errors import BundleError, NotReadyError, PrecisionMismatchError
from .bundle import PRECISIONS, velocity_frame
from .graph_split import ROWS, split_at_gru, split_at_history
from .layout import COMMAND_DIM, FULL, HISTORY, VEHICLE, H, K, hover_state, steady_history
from .sessions import NO_WARMUP, ManagedSession, SessionConfig, create_session
from .trust import TrustConfig

if TYPE_CHECKING:  # the planner imports nothing of this module; Networks.planner imports it when called
    from .planner import Planner, PlannerConfig

ESTIMATOR_HISTORY_DIM = VEHICLE.dim + COMMAND_DIM  # 32: vehicle state + command, velocity masked inside
#: Predictor batch shards by default: two cores where there are two (README "Latency").
DEFAULT_SHARDS = min(2, os.cpu_count() or 1)
#: The most a predictor at reduced precision (PRECISIONS' float16, or SessionConfig.trt_fp16) may
#: differ from the bundle's fp32 graph on the CPU, in predicted velocity over the 2-s horizon on the
#: probe of :func:`check_precision`: a tenth of the predictor's held-out 2-s error (about 1 cm/s).
PRECISION_TOL_M_S = 1e-3
#: Candidates the precision check imagines: the bundle library's first ones.
PRECISION_PROBE = 128


#: The CPUs this process could run on when the module was imported (before any pinning).
PROCESS_CPUS: frozenset[int] | None = frozenset(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None


def shard_cpus(shards: int, allowed: set[int] | None = None) -> tuple[int, ...] | None:
    """One CPU for each of ``shards`` shards, the lowest of ``allowed`` (default PROCESS_CPUS), or None
    where there are fewer, where shards < 2 or where the platform cannot pin a thread."""
    if shards < 2 or not hasattr(os, "sched_setaffinity"):
        return None
    cpus = sorted((PROCESS_CPUS or ()) if allowed is None else allowed)
    return tuple(cpus[:shards]) if len(cpus) >= shards else None


def pin_thread(cpu: int) -> None:
    """Let the calling thread run on ``cpu`` only (Linux: os.sched_setaffinity(0) sets the calling
    thread's own mask). OSError where the CPU is not the process's to use."""
    os.sched_setaffinity(0, {cpu})


def free_thread() -> None:
    """Let the calling thread run on every CPU the process could at start (undo pin_thread)."""
    if PROCESS_CPUS is not None:
        os.sched_setaffinity(0, PROCESS_CPUS)


class ShardWorker:
    """A persistent thread that runs one call at a time for the caller, who runs its own part meanwhile.

    ``start(fn)`` hands ``fn`` over, ``join()`` waits for it and re-raises what it raised. The thread is
    a daemon and sleeps between calls (no spinning: the machine is shared)."""

    def __init__(self, name: str, cpu: int | None = None) -> None:
        self._go, self._done = threading.Event(), threading.Event()
        self._fn = None
        self._error: BaseException | None = None
        self.finished_s = 0.0  # perf_counter when the last call ended
        self._closed = False
        self.cpu = cpu  # the one CPU the thread runs on (pin_thread), or None: wherever the OS puts it
        self.pin_error = ""  # why it is not on ``cpu`` after all (it then runs unpinned)
        self._pinned = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()
        self._pinned.wait()  # pinned (or not asked to be) before the first call

    def _loop(self) -> None:
        if self.cpu is not None:
            try:
                pin_thread(self.cpu)
            except OSError as exc:  # placement only speeds the work up: run unpinned, say why
                self.pin_error, self.cpu = f"CPU {self.cpu}: {exc}", None
        self._pinned.set()
        while True:
            self._go.wait()
            self._go.clear()
            if self._closed:
                return
            try:
                self._fn()
            except BaseException as exc:  # handed to the caller by join()
                self._error = exc
            self.finished_s = time.perf_counter()
            self._done.set()

    def start(self, fn) -> None:
        if self._closed:
            raise RuntimeError(f"{self._thread.name} is closed")
        self._fn, self._error = fn, None
        self._done.clear()
        self._go.set()

    def join(self) -> None:
        self._done.wait()
        if self._error is not None:
            raise self._error

    def close(self) -> None:
        self._closed = True
        self._go.set()
        self._thread.join(timeout=1.0)


class OnnxPredictor:
    """imagine(s_t, 𝓗_t, a) → ŝ_{t+1..t+H} with graph inputs state [1,S], history [1,16,S+13],
    actions [B,20,13] and output states [B,20,S]; normalisation inside the graph, SI units.

    shards: run a batch of at least ``shards · min_shard`` candidates as that many contiguous parts, the
    first on the caller's thread and each other on its own ShardWorker (sessions with one intra-op
    thread: each part on one core). Each candidate's rows are computed alone, so the states are the
    same as in one run, however the batch is cut.

    The cut follows the parts' measured speeds (rows per second from the common start to each
    part's end, a running mean with weight ``balance_rate``): a part on a core that woke late or runs
    slower gets fewer rows, so the parts end together. ``balance_rate`` 0 keeps equal parts.

    cpus: one CPU per shard (shard_cpus), or None. Each worker thread then runs on its own CPU, and
    the thread that calls imagine() is pinned to cpus[0] by every sharded call (a side effect on the
    caller's thread, which is why it is asked for: networks_from_bundle's ``pin``; free_thread undoes
    it; one system call, about a microsecond). A CPU that cannot be had leaves that thread unpinned
    (ShardWorker.pin_error), never a failed call. Unpinned, Linux may wake a worker on the caller's
    CPU after the cores have idled (every decision at the vehicle's 0.5 s cadence) and run both parts
    on one core: a decision then takes about twice as long (README "Latency", "Pinned shards")."""

    #: The least and most speed of a part relative to the caller's part that the cut assumes.
    SPEED_RANGE = (1 / 3, 3.0)

    def __init__(self, session: ManagedSession, state_dim: int, max_batch: int = 256, shards: int = 1,
                 min_shard: int = 16, balance_rate: float = 0.25, cpus: tuple[int, ...] | None = None) -> None:
        if state_dim not in (VEHICLE.dim, FULL.dim):
            raise ValueError(f"state_dim must be {VEHICLE.dim} or {FULL.dim}, got {state_dim}")
        if max_batch < 1:
            raise ValueError(f"max_batch must be >= 1, got {max_batch}")
        if shards < 1 or min_shard < 1:
            raise ValueError(f"shards and min_shard must be >= 1, got {shards}, {min_shard}")
        if not 0 <= balance_rate <= 1:
            raise ValueError(f"balance_rate must be in [0, 1], got {balance_rate}")
        if cpus is not None and len(cpus) != shards:
            raise ValueError(f"cpus must name one CPU per shard ({shards}), got {cpus}")
        s = state_dim
        session.expect({"state": (1, s), "history": (1, HISTORY, s + COMMAND_DIM), "actions": (None, H, COMMAND_DIM)},
                       {"states": (None, H, s)})
        self.session = session
        self.state_dim = s
        self.max_batch = max_batch
        self._state = np.zeros((1, s), np.float32)
        self._history = np.zeros((1, HISTORY, s + COMMAND_DIM), np.float32)
        self._actions = np.zeros((max_batch, H, COMMAND_DIM), np.float32)
        self._out = np.zeros((max_batch, H, s), np.float32)
        self.token_split: TokenSplit | None = None
        self.gru_split: GruSplitSessions | None = None
        #: Why prepare_history does nothing ("" while the GRU split is in use; networks_from_bundle's).
        self.history_prefix_note = "not set up"
        #: Tokens computed since start: "whole" over the 16 rows, "rest" from a prepared prefix's state;
        #: "ahead": imagine() calls on a new history whose token prepare_token had computed (counted
        #: also where it was computed, whole or rest).
        self.token_runs = {"whole": 0, "rest": 0, "ahead": 0}
        self._token_ahead = False  # the token buffers hold prepare_token's, not yet used by imagine()
        self._prefix_rows = 0  # rows of the prepared prefix (prepare_history); 0: none prepared
        self.min_shard = min_shard
        self.cpus = cpus
        self._workers = [ShardWorker(f"{session.name}-shard{i}", None if cpus is None else cpus[i])
                         for i in range(1, shards)]
        self.balance_rate = balance_rate
        self.part_speed = np.ones(shards)  # each part's speed relative to the caller's (index 0)
        self._shard_bindings = [session.session.io_binding() for _ in range(shards)]
        self._held: dict = {}  # io binding → what it holds bound (_bind_input); the keys keep them alive

    @property
    def shards(self) -> int:
        return 1 + len(self._workers)

    def close(self) -> None:
        """Stop the shard threads (imagine() then runs unsharded)."""
        for w in self._workers:
            w.close()
        self._workers = []
        self._shard_bindings = self._shard_bindings[:1]
        self.part_speed = self.part_speed[:1]

    def cut(self, b: int) -> list[int]:
        """The edges [0, …, b] of the parts a batch of b runs in (as many parts as shards, fewer when a
        part would have under min_shard rows), sized by part_speed. (Python floats: this runs on every
        imagine(), and numpy's set-up on two numbers costs more than the arithmetic.)"""
        n = min(self.shards, max(1, b // self.min_shard))
        if n == 1:
            return [0, b]
        speeds = self.part_speed[:n].tolist()
        total, acc, edges = sum(speeds), 0.0, [0]
        for x in speeds[:-1]:
            acc += x
            edges.append(int(round(b * (acc / total))))
        edges.append(b)
        lo = min(self.min_shard // 2, b // n)  # never a sliver, whatever the speeds say
        for i in range(1, n):
            edges[i] = min(max(edges[i], edges[i - 1] + lo), b - (n - i) * lo)
        return edges

    def _bind_input(self, binding, name: str, buf: np.ndarray) -> None:
        """Bind ``buf`` to the input ``name`` unless the binding holds that memory already. A binding
        refers to a C-contiguous array's memory (and keeps the array alive), so the same address
        and shape is the same input, whatever was written into it since; anything else is bound."""
        held = self._held.setdefault(binding, {})
        key = (buf.ctypes.data, buf.shape, buf.dtype.str) if buf.flags.c_contiguous else None
        if key is None or held.get(name) != key:
            binding.bind_cpu_input(name, buf)
            held[name] = key

    def _bind_output(self, binding, name: str, buf: np.ndarray) -> None:
        """Bind the float32 C-contiguous ``buf`` as the output ``name`` unless it is bound already."""
        held = self._held.setdefault(binding, {})
        key = (buf.ctypes.data, buf.shape)
        if held.get(name) != key:
            binding.bind_output(name, "cpu", 0, np.float32, list(buf.shape), buf.ctypes.data)
            held[name] = key

    def _bind(self, binding, inputs: dict, acts: np.ndarray, out: np.ndarray, lo: int, hi: int) -> None:
        for name, buf in inputs.items():
            self._bind_input(binding, name, buf)
        self._bind_input(binding, "actions", acts[lo:hi])
        self._bind_output(binding, "states", out[lo:hi])

    def _run_sharded(self, session, bindings, inputs: dict, acts: np.ndarray, out: np.ndarray) -> None:
        """Bind ``inputs`` (the same for every part), acts[lo:hi] and out[lo:hi], then run, for each
        part [lo, hi) of the batch (``cut``). Each worker's part is bound and started before the
        caller binds its own, so the workers start as early as they can."""
        edges = self.cut(out.shape[0])
        n = len(edges) - 1
        if n == 1:
            self._bind(bindings[0], inputs, acts, out, 0, out.shape[0])
            session.run_with_iobinding(bindings[0])
            return
        if self.cpus is not None:
            try:
                pin_thread(self.cpus[0])
            except OSError:  # the CPU was taken from the process: the part runs wherever the OS puts it
                pass
        workers = self._workers[: n - 1]
        started = 0
        t0 = time.perf_counter()
        try:
            for w, binding, lo, hi in zip(workers, bindings[1:n], edges[1:-1], edges[2:]):
                self._bind(binding, inputs, acts, out, lo, hi)
                w.start(lambda binding=binding: session.run_with_iobinding(binding))
                started += 1
            self._bind(bindings[0], inputs, acts, out, 0, edges[1])
            session.run_with_iobinding(bindings[0])
        finally:
            mine = time.perf_counter() - t0
            errors = []
            for w in workers[:started]:  # every part ends before a binding is reused
                try:
                    w.join()
                except Exception as exc:
                    errors.append(exc)
        if errors:
            raise errors[0]
        if self.balance_rate:
            speed0 = edges[1] / max(mine, 1e-9)
            lo_s, hi_s = self.SPEED_RANGE
            for i, w in enumerate(workers, start=1):
                rel = (edges[i + 1] - edges[i]) / max(w.finished_s - t0, 1e-9) / speed0
                self.part_speed[i] += self.balance_rate * (min(max(rel, lo_s), hi_s) - self.part_speed[i])

    def use_token_split(self, split: "TokenSplit", warmup_runs: int, warmup_batch: int) -> None:
        """Run as token graph + rollout graph from now on (same math: the full graph's cut, checked
        here on zeros against the full graph), and warm the rollout graph up."""
        tok = split.token.session
        feeds = {"history": self._history}
        self._token_out = [np.ascontiguousarray(x, np.float32) for x in tok.run(list(split.frontier), feeds)]
        self._token_binding = tok.io_binding()
        self._token_valid = False
        self._rollout_bindings = [split.rollout.session.io_binding() for _ in range(self.shards)]
        self.token_split = split
        split.rollout.ready = True
        b = min(warmup_batch, self.max_batch)
        acts = np.zeros((b, H, COMMAND_DIM), np.float32)
        want = self.session.session.run(None, {"state": self._state, "history": self._history, "actions": acts})[0]
        for _ in range(max(1, warmup_runs)):
            got = self.imagine(self._state[0], self._history[0], acts)
        if not np.allclose(got, want, rtol=1e-5, atol=1e-6, equal_nan=True):
            raise ValueError(f"{self.session.name}: the split graph differs from the full graph "
                             f"(max {float(np.nanmax(np.abs(got - want)))})")

    #: The scales of the random histories use_gru_split checks the cut on: small ones leave the
    #: GRU's gates unsaturated, large ones make the rows differ after the graph's normalisation.
    CHECK_SCALES = (0.01, 1.0, 100.0)

    def use_gru_split(self, gru: "GruSplitSessions", seed: int = 0) -> bool:
        """Let prepare_history run the token's GRU over the first rows of a coming history (after
        use_token_split). Checked first on random histories (CHECK_SCALES), cut where a decision K
        steps after the last one cuts them (16 − K rows ahead, K after): prefix then rest must give
        the token part's tensors bit for bit, so that a decision is the same whether its rows were
        prepared or not; else, or if the sessions fail on it, the split is not used (the graph's rows
        are then not computed row by row before the GRU, or not in the same arithmetic), False is
        returned and history_prefix_note says why."""
        if self.token_split is None:
            raise ValueError(f"{self.session.name}: use_gru_split needs the token split first")
        tok, rng = self.token_split.token.session, np.random.default_rng(seed)
        names, n = list(self.token_split.frontier), HISTORY - K
        try:
            for scale in self.CHECK_SCALES:
                h = (scale * rng.standard_normal(self._history.shape)).astype(np.float32)
                want = tok.run(names, {"history": h})
                state = gru.prefix.session.run([gru.state_out], {"history": h[:, :n]})[0]
                got = gru.suffix.session.run(names, {"history": h[:, n:], gru.state_in: state})
                if not all(np.array_equal(a, b) for a, b in zip(got, want)):
                    self.history_prefix_note = "the cut at its GRU does not give the token part's tensors bit for bit"
                    return False
        except Exception as exc:  # noqa: BLE001 — as a cut that does not run: the whole token, as before
            self.history_prefix_note = f"{type(exc).__name__}: {exc}"
            return False
        self._prefix_seen = np.zeros((1, HISTORY - 1, self._history.shape[2]), np.float32)
        self._prefix_state = np.zeros((1, 1, gru.hidden), np.float32)
        self._rest = np.zeros_like(self._history)
        self._suffix_binding = gru.suffix.session.io_binding()
        self.gru_split = gru
        self.history_prefix_note = ""
        return True

    def prepare_history(self, rows: np.ndarray) -> bool:
        """rows (n, S+13), 1 ≤ n < 16: the first rows of a history to come, already seen (the next
        decision's, K steps on, begins with this one's last 16 − K). Runs the token's GRU over them
        now, between decisions, so that an imagine() whose history begins with exactly these rows
        runs it over the others only (the same token: the same recurrence, cut at its state). A
        history that begins otherwise computes its token whole. False, and nothing done, without
        the GRU split. The parts are warmed up and checked for n = 16 − K, the planner's (another n
        is a new shape: with TensorRT, a new engine)."""
        gru = self.gru_split
        if gru is None:
            return False
        n = rows.shape[0]
        if not 1 <= n < HISTORY or rows.shape[1:] != self._history.shape[2:]:
            raise ValueError(f"rows {rows.shape}: need (1..{HISTORY - 1}, {self._history.shape[2]})")
        self._prefix_rows = 0  # until its state is computed
        seen = self._prefix_seen[:, :n]
        seen[0] = rows
        self._prefix_state[:] = gru.prefix.session.run([gru.state_out], {"history": seen})[0]
        self._prefix_rows = n
        return True

    def imagine(self, state: np.ndarray, history: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """state (S,), history (16, S+13), actions (B, 20, 13) → states (B, 20, S).

        The result is a view of a preallocated buffer, valid until the next call.
        """
        if not self.session.ready:
            raise NotReadyError(self.session.name)
        b = actions.shape[0]
        if not 1 <= b <= self.max_batch:
            raise ValueError(f"batch {b} outside [1, {self.max_batch}]")
        self._state[0] = state
        if actions.dtype == np.float32 and actions.flags.c_contiguous and actions.shape[1:] == (H, COMMAND_DIM):
            acts = actions  # bound as it is (the run is synchronous and keeps nothing of it)
        else:
            acts = self._actions[:b]
            acts[:] = actions
        out = self._out[:b]
        if self.token_split is not None:
            return self._imagine_split(history, acts, out)
        self._history[0] = history
        self._run_sharded(self.session.session, self._shard_bindings,
                          {"state": self._state, "history": self._history}, acts, out)
        return out

    def _run_token(self, session, binding, inputs: dict, kind: str) -> None:
        """Run a token graph (whole, or the rest after a prepared prefix) into the token buffers."""
        for name, buf in inputs.items():
            self._bind_input(binding, name, buf)
        for name, buf in zip(self.token_split.frontier, self._token_out):
            self._bind_output(binding, name, buf)
        session.run_with_iobinding(binding)
        self.token_runs[kind] += 1

    def prepare_token(self, history: np.ndarray) -> bool:
        """history (16, S+13): the history of a decision to come, as it will be. Computes its token
        now, between decisions (from the prepared prefix where it begins with it), so that an
        imagine() on exactly this history finds it computed; an imagine() on another history
        computes its own, as without. False, and nothing done, without the token split."""
        if self.token_split is None:
            return False
        if history.shape != self._history.shape[1:]:
            raise ValueError(f"history {history.shape}: need {self._history.shape[1:]}")
        if not (self._token_valid and np.array_equal(self._history[0], history)):
            self._compute_token(history)
            self._token_ahead = True
        return True

    def _compute_token(self, history: np.ndarray) -> None:
        """The token of ``history`` into the token buffers: from the prepared prefix's state over the
        other rows where the history begins with the prefix's rows, else whole."""
        split = self.token_split
        self._token_valid = False
        self._history[0] = history
        n = self._prefix_rows
        if n and np.array_equal(self._prefix_seen[0, :n], history[:n]):
            gru, rest = self.gru_split, self._rest[:, n:]
            rest[0] = history[n:]
            self._run_token(gru.suffix.session, self._suffix_binding,
                            {"history": rest, gru.state_in: self._prefix_state}, "rest")
        else:
            self._run_token(split.token.session, self._token_binding, {"history": self._history}, "whole")
        self._token_valid = True

    def _imagine_split(self, history: np.ndarray, acts: np.ndarray, out: np.ndarray) -> np.ndarray:
        split = self.token_split
        if self._token_valid and np.array_equal(self._history[0], history):
            if self._token_ahead:
                self.token_runs["ahead"] += 1
        else:
            self._compute_token(history)
        self._token_ahead = False
        self._run_sharded(split.rollout.session, self._rollout_bindings,
                          {"state": self._state, **dict(zip(split.frontier, self._token_out))}, acts, out)
        return out


def token_runs(predictors) -> dict[str, int] | None:
    """The tokens ``predictors`` computed since start-up, summed (OnnxPredictor.token_runs: whole
    over the 16 rows, or the rest after the rows prepared between decisions; and how many of them
    were computed ahead, before the decision that used them); None if one of them does not count."""
    runs = [getattr(p, "token_runs", None) for p in predictors]
    if any(r is None for r in runs):
        return None
    return {k: sum(r[k] for r in runs) for k in runs[0]}


@dataclass(frozen=True)
class TokenSplit:
    """A predictor graph cut at its token (graph_split.split_at_history): history → frontier tensors
    (token), and the rest (rollout); both sessions from sessions.create_session."""

    token: ManagedSession
    rollout: ManagedSession
    frontier: tuple[str, ...]
    #: The token part cut again at its GRU (Predictor.prepare_history), where it has that form.
    gru: GruSplitSessions | None = None
    #: Why ``gru`` is None ("" when it is not).
    gru_note: str = ""


@dataclass(frozen=True)
class GruSplitSessions:
    """A token graph cut at its GRU's initial state (graph_split.split_at_gru): prefix (the first
    rows → the GRU's state after them) and suffix (the other rows + that state → the token)."""

    prefix: ManagedSession
    suffix: ManagedSession
    state_in: str
    state_out: str
    hidden: int


def gru_split_sessions(token_model: bytes, config: SessionConfig, name: str) -> GruSplitSessions | None:
    """The two sessions of a token graph cut at its GRU, or None when it has no such cut; warmed up
    with the rows a decision K steps after the last shares with it (16 − K) and the K new ones."""
    cut = split_at_gru(token_model)
    if cut is None:
        return None
    prefix = create_session(cut.prefix_model, config, name=f"{name}_gru_prefix", warmup_dims={ROWS: HISTORY - K})
    suffix = create_session(cut.suffix_model, config, name=f"{name}_gru_rest", warmup_dims={ROWS: K})
    return GruSplitSessions(prefix, suffix, cut.state_in, cut.state_out, cut.hidden)


def token_split_sessions(model: bytes, config: SessionConfig, name: str, gru: bool = True) -> TokenSplit | None:
    """The two sessions of a split predictor, or None when the graph has no history-only part;
    gru: also the token part's cut at its GRU (gru_split_sessions), where it has one."""
    split = split_at_history(model)
    if split is None:
        return None
    token = create_session(split.token_model, config, name=f"{name}_token")
    # NO_WARMUP: OnnxPredictor.use_token_split warms the rollout up itself, with the token's real output
    rollout = create_session(split.rollout_model, replace(config, warmup_runs=NO_WARMUP), name=f"{name}_rollout")
    gru_split, note = None, "not asked for"
    if gru:
        try:
            gru_split = gru_split_sessions(split.token_model, config, name)
            note = "" if gru_split else "the token part has no GRU to cut (graph_split.split_at_gru)"
        except Exception as exc:  # noqa: BLE001 — a graph the cut does not suit: the whole token, as before
            note = f"the token part cut at its GRU does not run: {type(exc).__name__}: {exc}"
    return TokenSplit(token, rollout, split.frontier, gru_split, note)


class OnnxEstimator:
    """estimate(𝓗^v_t) → (v̂_t, σ_t): graph input history [B,16,32], outputs velocity [B,3], sigma [B,3];
    one history per decision."""

    def __init__(self, session: ManagedSession, through_water: bool = False) -> None:
        session.expect({"history": (None, HISTORY, ESTIMATOR_HISTORY_DIM)}, {"velocity": (None, 3), "sigma": (None, 3)})
        self.session = session
        #: the velocity is through the water (bundle.velocity_frame): the planner adds the current it carries
        self.through_water = bool(through_water)
        self._history = np.zeros((1, HISTORY, ESTIMATOR_HISTORY_DIM), np.float32)
        self._index = {n: i for i, n in enumerate(session.output_names)}

    def estimate(self, history_vehicle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """history_vehicle (16, 32) → (velocity (3,) m/s body, sigma (3,) m/s)."""
        self._history[0] = history_vehicle
        outs = self.session.run({"history": self._history})
        return outs[self._index["velocity"]][0].copy(), outs[self._index["sigma"]][0].copy()


class OnnxActionHead:
    """The amortized action head ("w/o imagination", amortized.py): graph inputs state [B,S], history
    [B,16,S+13], goal [B,3] (body m/s), output commands [B,K,13]; SI units; one row per decision."""

    def __init__(self, session: ManagedSession, state_dim: int) -> None:
        s = state_dim
        session.expect({"state": (None, s), "history": (None, HISTORY, s + COMMAND_DIM), "goal": (None, 3)},
                       {"commands": (None, K, COMMAND_DIM)})
        self.session, self.state_dim = session, s
        self._feeds = {"state": np.zeros((1, s), np.float32),
                       "history": np.zeros((1, HISTORY, s + COMMAND_DIM), np.float32),
                       "goal": np.zeros((1, 3), np.float32)}

    def act(self, state: np.ndarray, history: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """state (S,), history (16, S+13), goal (3,) → commands (K, 13)."""
        f = self._feeds
        f["state"][0], f["history"][0], f["goal"][0] = state, history, goal
        return self.session.run(f)[0][0]


class OnnxOutcome:
    """p(hold | ŝ): graph input state [B,35], output p_hold [B]."""

    def __init__(self, session: ManagedSession) -> None:
        session.expect({"state": (None, FULL.dim)}, {"p_hold": (None,)})
        self.session = session

    def p_hold(self, states: np.ndarray) -> np.ndarray:
        """states (B, 35) → probabilities (B,)."""
        return self.session.run({"state": np.ascontiguousarray(states, np.float32)})[0]


@dataclass(frozen=True)
class Networks:
    """The bundle's networks as the planner uses them, sessions made and warmed up.

    trust: the trust statistic the bundle was calibrated for (:func:`trust_from_manifest`); ``planner``
    hands it to the planner."""

    vehicle: OnnxPredictor
    full: OnnxPredictor
    estimator: OnnxEstimator
    outcome: OnnxOutcome
    library: np.ndarray
    trust: TrustConfig
    #: The amortized action heads by state width, when the bundle has them (an ablation bundle).
    amortized: dict[int, OnnxActionHead] | None = None
    #: The predictors' graphs (PRECISIONS), and where they run at reduced precision (fp16 graphs or
    #: TensorRT fp16 engines) the measured check_precision difference (m/s) per state width.
    precision: str = "float32"
    precision_error_m_s: dict[int, float] | None = None
    #: The CPUs the shards are pinned to (networks_from_bundle's ``pin``), or None: not pinned.
    cpus: tuple[int, ...] | None = None

    def planner(self, config: PlannerConfig | None = None) -> Planner:
        """Algorithm 1 over these networks, with ``config`` (default PlannerConfig()) but the bundle's
        own trust statistic: its velocity scale, and κ, η where export calibrated them."""
        from .planner import Planner

        return Planner(self.vehicle, self.full, self.library, self.estimator, self.outcome, self._config(config))

    def amortized_planner(self, config: PlannerConfig | None = None):
        """The "w/o imagination" ablation (amortized.AmortizedPlanner) over this bundle's action heads,
        estimator and outcome head, with the bundle's trust as in :meth:`planner`."""
        from .amortized import AmortizedPlanner

        if not self.amortized:
            raise BundleError("this bundle has no amortized_policy graphs (train with --amortized, then export)")
        return AmortizedPlanner(self.amortized, self.estimator, self.outcome, self._config(config))

    def _config(self, config: PlannerConfig | None) -> PlannerConfig:
        """``config`` (default PlannerConfig()) with this bundle's trust statistic."""
        from .planner import PlannerConfig

        return replace(config or PlannerConfig(), trust=self.trust)


def precision_probe(state_dim: int, library: np.ndarray, n: int = PRECISION_PROBE):
    """(state (S,), history (16, S+13), actions (B, 20, 13)): a level hull hovering at 5 m depth and
    3 m altitude, the arm in its ready pose, its history that state with a neutral command, and the
    first ``n`` play snippets of the bundle's library (commands the cruise flies)."""
    s = hover_state(state_dim)
    return s, steady_history(s), np.ascontiguousarray(library[:n], np.float32)


def check_precision(pred: OnnxPredictor, reference: OnnxPredictor, library: np.ndarray,
                    tolerance_m_s: float = PRECISION_TOL_M_S) -> float:
    """The largest difference in predicted velocity (m/s) between ``pred`` (reduced precision) and
    ``reference`` (the fp32 graph on the CPU) on :func:`precision_probe`; PrecisionMismatchError when
    it exceeds ``tolerance_m_s`` or either prediction is not finite."""
    state, history, actions = precision_probe(pred.state_dim, library, min(PRECISION_PROBE, pred.max_batch,
                                                                           reference.max_batch))
    got = pred.imagine(state, history, actions)[..., FULL.velocity].copy()
    want = reference.imagine(state, history, actions)[..., FULL.velocity]
    name = pred.session.name
    if not (np.isfinite(got).all() and np.isfinite(want).all()):
        raise PrecisionMismatchError(name, float("inf"), tolerance_m_s, " (a prediction is not finite)")
    err = float(np.abs(got - want).max())
    if not err <= tolerance_m_s:
        raise PrecisionMismatchError(name, err, tolerance_m_s, f" on {actions.shape[0]} candidates of the "
                                     "bundle's library from a level hover")
    return err


def trust_from_manifest(manifest: dict) -> TrustConfig:
    """The trust statistic of a bundle: its velocity scale (``velocity_std_m_s``, the estimator's
    training std) and, where ``aquawam export --data`` calibrated them on held-out blind windows,
    its ``trust`` γ, κ, η, σ_0 (export.trust_calibration); TrustConfig's defaults otherwise."""
    scale = tuple(float(x) for x in manifest.get("velocity_std_m_s", (1.0, 1.0, 1.0)))
    cal = manifest.get("trust") or {}
    fields_ = {k: float(cal[k]) for k in ("gamma", "kappa", "eta", "sigma0") if k in cal}
    return TrustConfig(velocity_scale_m_s=scale, **fields_)


def networks_from_bundle(bundle, config: SessionConfig = SessionConfig(), max_batch: int = 256,
                         warmup_batch: int = 128, token_split: bool = True,
                         shards: int = DEFAULT_SHARDS, history_prefix: bool = True,
                         precision: str = "float32", precision_tol_m_s: float = PRECISION_TOL_M_S,
                         pin: bool = False) -> Networks:
    """Sessions for a verified bundle (aquawam_edge.bundle.Bundle: ``model_path(role, state_dim)``,
    ``candidates`` [N, 20, 13], ``manifest``), all through sessions.create_session.

    token_split: run each predictor cut at its token, so the token is computed once per decision
    (falls back to the whole graph when the graph has no such cut). history_prefix: with the token
    split, let the predictors run the token's GRU over the rows a coming history shares with the last
    one ahead of time (OnnxPredictor.prepare_history, Planner.prepare). shards: the predictors' batch
    shards (OnnxPredictor), with config.intra_op_threads = 1 one core each. config.warmup_runs must
    be ≥ 1: these sessions are the decisions' (a session never warmed up is not ready, so 0 would
    fail at the first decision instead of here).

    precision: the predictors' graphs, "float32" or the bundle's "float16" variant (PRECISIONS; the
    estimator and the outcome head are fp32 only). At reduced precision (float16, or config.trt_fp16,
    which lets TensorRT build fp16 engines of any graph) each predictor is checked at start-up
    against the bundle's fp32 graph run on the CPU (check_precision, within ``precision_tol_m_s``):
    a mismatch stops the start with PrecisionMismatchError, before any decision is made.

    pin: each shard on its own CPU (shard_cpus; OnnxPredictor's ``cpus``), the thread that makes the
    decisions on the first; nothing is pinned where the process has fewer CPUs than shards. Both
    predictors share the CPUs (a decision runs one at a time). ``Networks.cpus`` says what was done."""
    cpus = shard_cpus(shards) if pin else None
    # The warm-up's sharded imagines pin the thread that builds: its own mask is restored.
    mask = os.sched_getaffinity(0) if cpus is not None else None
    try:
        return _build_networks(bundle, config, max_batch, warmup_batch, token_split, shards, history_prefix,
                               precision, precision_tol_m_s, cpus)
    finally:
        if mask is not None:
            os.sched_setaffinity(0, mask)


def _build_networks(bundle, config: SessionConfig, max_batch: int, warmup_batch: int, token_split: bool,
                    shards: int, history_prefix: bool, precision: str, precision_tol_m_s: float,
                    cpus: tuple[int, ...] | None) -> Networks:
    """networks_from_bundle's sessions, made, warmed up and checked, the shards on ``cpus``."""
    if config.warmup_runs < 1:
        raise ValueError(f"networks_from_bundle: warmup_runs must be >= 1 for the decisions' sessions, "
                         f"got {config.warmup_runs}")
    if precision not in PRECISIONS:
        raise ValueError(f"networks_from_bundle: precision must be one of {PRECISIONS}, got {precision!r}")

    def graph(role: str, dim: int, dtype: str = "float32") -> bytes:  # the verified bytes (Bundle.model_bytes)
        read = getattr(bundle, "model_bytes", None)
        return read(role, dim, dtype) if read is not None else Path(bundle.model_path(role, dim, dtype)).read_bytes()

    def make(role: str, dim: int, free: int, data: bytes | None = None):
        return create_session(graph(role, dim) if data is None else data, config, name=f"{role}_{dim}",
                              warmup_free_dim=free)

    def predictor(dim: int, free: int) -> OnnxPredictor:
        data = graph("predictor", dim, precision)
        pred = OnnxPredictor(make("predictor", dim, free, data), dim, max_batch, shards=shards, cpus=cpus)
        if token_split:
            split = token_split_sessions(data, config, f"predictor_{dim}", gru=history_prefix)
            if split is not None:
                pred.use_token_split(split, config.warmup_runs, free)
                pred.history_prefix_note = split.gru_note
                if split.gru is not None:
                    pred.use_gru_split(split.gru)  # sets the note
        return pred

    heads = {f.state_dim: OnnxActionHead(make("amortized_policy", f.state_dim, 1), f.state_dim)
             for f in bundle.files.values() if f.role == "amortized_policy" and f.dtype == "float32"}
    vehicle, full = predictor(VEHICLE.dim, warmup_batch), predictor(FULL.dim, 101)
    library = np.asarray(bundle.candidates, np.float32)
    errors = None
    if precision != "float32" or config.trt_fp16:
        # The reference: the fp32 graph, whole, on the CPU (one warm-up run; dropped after the check).
        cpu = replace(config, providers=("CPUExecutionProvider",), trt_fp16=False, warmup_runs=1)
        errors = {}
        try:
            for pred in (vehicle, full):
                n = min(PRECISION_PROBE, library.shape[0])
                ref = OnnxPredictor(create_session(graph("predictor", pred.state_dim), cpu, warmup_free_dim=n,
                                                   name=f"predictor_{pred.state_dim}_fp32_reference"), pred.state_dim, n)
                errors[pred.state_dim] = check_precision(pred, ref, library, precision_tol_m_s)
        except BaseException:
            vehicle.close()  # their shard threads: nothing of a refused start keeps running
            full.close()
            raise
    return Networks(vehicle, full,
                    OnnxEstimator(make("estimator", VEHICLE.dim, 1),
                                  velocity_frame(bundle.manifest) == "through_water"),
                    OnnxOutcome(make("outcome", FULL.dim, K)),
                    library, trust_from_manifest(bundle.manifest),
                    heads or None, precision, errors, cpus)
