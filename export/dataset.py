"""Episodes, training windows, normalisation statistics and the dataset fingerprint (issue 4).

An episode is ``states`` [T, S] and ``commands`` [T, 13] in SI units, where ``commands[t]`` is
applied during [t, t+1) after ``states[t]`` was read (so ``states[t+1][thrusters]`` is
``commands[t][:8]``). States may hold NaN where a sensor had nothing (the DVL without bottom
lock, the object out of view); windows that need those values skip them. On disk a dataset is a folder of ``*.npz`` episodes (keys ``states``,
``commands``, optional ``kind``, ``closure_steps`` [M] int, ``closure_held`` [M] bool) and an
optional ``generator.json`` with the settings that produced them.
"""

from __future__ import annotations

import hashlib
import json
import warnings
import zipfile
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from aquawam_edge import layout as L
from aquawam_edge.errors import AquawamError

PLAY_KINDS = ("play_ou", "play_scenes", "play_deploy")
#: The runtime's own flights with the DVL withheld from it (export.play.blind): labelled blind flights.
BLIND_KIND = "blind"
KINDS = PLAY_KINDS + ("demo", BLIND_KIND, "synthetic")
#: Episode.disturbance's width: the body-frame current (3) and the eight thruster efficiencies.
DISTURBANCE_DIM = 3 + L.N_THRUSTERS


class DatasetChangedError(AquawamError):
    """The episodes under training changed while it ran: restart on a stable dataset."""


@dataclass(frozen=True)
class Episode:
    """One recording. states [T, S] SI, commands [T, 13] SI; closures index rows of ``states``;
    withheld_from_step: in a blind flight, the first step the runtime flew without its DVL (-1: none;
    the recorded states keep the DVL's readings throughout). Training and the trust calibration read
    it, so the digest covers it (only where it is set: every other episode's digest is as before)."""

    name: str
    states: np.ndarray
    commands: np.ndarray
    kind: str = "synthetic"
    closure_steps: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    closure_held: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    withheld_from_step: int = -1
    #: [T, DISTURBANCE_DIM]: what the disturbance token should know at each step, as the simulator
    #: recorded it (the water's velocity in the body frame, m/s, then each thruster's efficiency),
    #: or None (a recording without it: a vehicle's own log, or a collection before 2026-12-22).
    #: Only ``aquawam train --teach-token`` reads it; the digest leaves it out, as it does the rest of
    #: the simulator's truth, so recording it changed no fingerprint. ``truth_digest`` covers it
    #: instead (EpisodeSet.truth_fingerprint).
    disturbance: np.ndarray | None = None

    def __post_init__(self) -> None:
        s, a = self.states, self.commands
        if s.ndim != 2 or a.shape != (s.shape[0], L.COMMAND_DIM):
            raise ValueError(f"episode {self.name}: states {s.shape} and commands {a.shape} disagree")
        L.layout_for(s.shape[1])
        if self.kind not in KINDS:
            raise ValueError(f"episode {self.name}: kind {self.kind!r} not in {KINDS}")
        if self.closure_steps.shape != self.closure_held.shape:
            raise ValueError(f"episode {self.name}: closure steps and labels differ in length")
        if np.isinf(s).any() or not np.isfinite(a).all():
            raise ValueError(f"episode {self.name}: infinite states or non-finite commands")
        z = self.disturbance
        if z is not None and (z.shape != (s.shape[0], DISTURBANCE_DIM) or not np.isfinite(z).all()):
            raise ValueError(f"episode {self.name}: disturbance {z.shape} is not finite ({s.shape[0]}, {DISTURBANCE_DIM})")

    @property
    def digest(self) -> str:
        h = hashlib.sha256()
        for arr in (self.states, self.commands, self.closure_steps, self.closure_held):
            _hash_array(h, arr)
        h.update(self.kind.encode())
        if self.withheld_from_step >= 0:
            h.update(f"withheld_from_step={self.withheld_from_step}".encode())
        return h.hexdigest()

    @property
    def truth_digest(self) -> str | None:
        """SHA-256 of ``disturbance`` (None without one): what the digest leaves out and a taught training reads."""
        if self.disturbance is None:
            return None
        h = hashlib.sha256()
        _hash_array(h, self.disturbance)
        return h.hexdigest()


def _hash_array(h, arr: np.ndarray) -> None:
    """Feed ``arr`` to the hash ``h``: its dtype and shape, then its bytes (C order)."""
    a = np.ascontiguousarray(arr)
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())


def fingerprint(episodes: tuple[Episode, ...], settings: dict) -> str:
    """SHA-256 of the sorted (name, content digest) list and the generator settings."""
    listing = sorted((e.name, e.digest) for e in episodes)
    blob = json.dumps({"episodes": listing, "settings": settings}, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()


def truth_fingerprint(episodes: tuple[Episode, ...]) -> str | None:
    """SHA-256 of the sorted (name, truth digest) list; None when no episode recorded a disturbance.
    Apart from ``fingerprint``, so that recording the truth changed no dataset's fingerprint (the
    shipped bundle's manifest names one), while a taught training's targets are covered too."""
    listing = sorted((e.name, e.truth_digest) for e in episodes)
    if all(d is None for _, d in listing):
        return None
    return hashlib.sha256(json.dumps(listing).encode()).hexdigest()


def episode_files(folder: Path) -> list[Path]:
    """The episodes of a folder; dot-files are a writer's temporaries (written, then renamed)."""
    return sorted(p for p in folder.glob("*.npz") if not p.name.startswith("."))


def _listing(folder: Path) -> tuple:
    """(name, size, mtime, inode, ctime) of the episodes and generator.json: what ``EpisodeSet.verify``
    compares. The inode and the change time because size and mtime alone miss an episode replaced by
    one of the same length whose mtime was kept (``cp -p``, ``rsync -t``, ``tar x``): a rename gives
    a new inode, and no one can set the ctime back."""
    files = episode_files(folder) + [folder / "generator.json"]
    out = []
    for p in files:
        try:
            st = p.stat()
        except FileNotFoundError:  # gone between the listing and here: absent from the listing
            continue
        out.append((p.name, st.st_size, st.st_mtime_ns, st.st_ino, st.st_ctime_ns))
    return tuple(out)


class EpisodeReadError(AquawamError, ValueError):
    """An episode file that is not a readable episode (truncated, a partial copy, not an .npz), or a
    collection's generator.json that is not its settings."""


def read_settings(path: Path) -> dict:
    """A collection's generator.json: a JSON object, or EpisodeReadError naming the file."""
    try:
        got = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise EpisodeReadError(f"{path} cannot be read as a collection's settings ({type(exc).__name__}: {exc}); "
                               "restore it, or collect into a new folder") from None
    if not isinstance(got, dict):
        raise EpisodeReadError(f"{path} holds a JSON {type(got).__name__}, not a collection's settings (an object); "
                               "restore it, or collect into a new folder")
    return got


def _read_episode(path: Path) -> Episode:
    try:
        return _read_episode_file(path)
    except (zipfile.BadZipFile, KeyError, EOFError, ValueError, OSError) as exc:
        raise EpisodeReadError(f"episode {path} cannot be read ({type(exc).__name__}: {exc}); a partial copy? "
                               "move it away (a collection run again re-collects it)") from None


def unreadable_episodes(paths) -> list[str]:
    """Why each of ``paths`` that does not read as an episode does not (``_read_episode``'s errors)."""
    out = []
    for p in paths:
        try:
            _read_episode(Path(p))
        except EpisodeReadError as exc:
            out.append(str(exc))
    return out


def _read_episode_file(path: Path) -> Episode:
    with np.load(path, allow_pickle=False) as z:
        extra = {k: z[k] for k in ("closure_steps", "closure_held") if k in z}
        if "withheld_from_step" in z:
            extra["withheld_from_step"] = int(z["withheld_from_step"])
        kind = str(z["kind"]) if "kind" in z else "demo"
        if "truth_current_body_m_s" in z and "thruster_efficiency" in z:
            c = z["truth_current_body_m_s"].astype(np.float32)
            extra["disturbance"] = np.concatenate(
                [c, np.broadcast_to(z["thruster_efficiency"].astype(np.float32), (len(c), L.N_THRUSTERS))], axis=1)
        return Episode(path.stem, z["states"].astype(np.float32), z["commands"].astype(np.float32), kind, **extra)


class EpisodeSet:
    """Episodes and their fingerprint; a folder-backed set can check it has not changed.

    listing: the folder's ``_listing`` from before its episodes were read (``load``), so a file that
    changes while they are read differs from it; default: the listing now."""

    def __init__(self, episodes, settings: dict | None = None, source: Path | None = None,
                 listing: tuple | None = None) -> None:
        self.episodes = tuple(episodes)
        if not self.episodes:
            raise ValueError("an episode set needs at least one episode")
        dims = {e.states.shape[1] for e in self.episodes}
        if len(dims) != 1:
            raise ValueError(f"episodes mix state widths {sorted(dims)}")
        self.state_dim = dims.pop()
        self.settings = dict(settings or {})
        self.source = source
        self.fingerprint = fingerprint(self.episodes, self.settings)
        self.truth_fingerprint = truth_fingerprint(self.episodes)
        self._stat = (listing if listing is not None else _listing(source)) if source else None

    @classmethod
    def load(cls, folder: str | Path) -> EpisodeSet:
        folder = Path(folder)
        # listed before anything is read: an episode that lands during the read makes verify() look again
        listing = _listing(folder)
        files = episode_files(folder)
        if not files:
            raise FileNotFoundError(f"no *.npz episodes in {folder}")
        gen = folder / "generator.json"
        settings = read_settings(gen) if gen.exists() else {}
        return cls([_read_episode(p) for p in files], settings, folder, listing)

    def verify(self) -> None:
        """Raise DatasetChangedError if the folder's episodes no longer give this fingerprint."""
        if self.source is None or _listing(self.source) == self._stat:
            return
        try:
            now = EpisodeSet.load(self.source)
        except (OSError, ValueError) as exc:  # moved away, emptied, an episode half copied in
            raise DatasetChangedError(f"dataset {self.source} changed during the run and can no longer be read: "
                                      f"{exc}") from None
        if now.fingerprint != self.fingerprint:
            raise DatasetChangedError(
                f"dataset {self.source} changed during the run: fingerprint was {self.fingerprint[:16]}…, "
                f"is now {now.fingerprint[:16]}…; stop the collection or train on a frozen copy"
            )
        if now.truth_fingerprint != self.truth_fingerprint:
            was, is_ = (f"{f[:16]}…" if f else "none" for f in (self.truth_fingerprint, now.truth_fingerprint))
            raise DatasetChangedError(
                f"dataset {self.source} changed during the run: its recorded truth (truth_current_body_m_s, "
                f"thruster_efficiency; what --teach-token reads) was {was}, is now {is_}; train on a frozen copy"
            )
        self._stat = now._stat  # the same content: the next check compares with this listing, not re-reads

    def select(self, keep) -> EpisodeSet:
        """A subset (same settings, not folder-backed), e.g. ``lambda e: e.kind not in PLAY_KINDS``."""
        return EpisodeSet([e for e in self.episodes if keep(e)], {**self.settings, "selected": True})

    def at_scale(self, state_dim: int) -> EpisodeSet:
        """The episodes cut to the first ``state_dim`` channels (the vehicle block of a full state)."""
        if state_dim == self.state_dim:
            return self
        if state_dim > self.state_dim:
            raise ValueError(f"cannot widen {self.state_dim}-dim episodes to {state_dim}")
        eps = [Episode(e.name, e.states[:, :state_dim], e.commands, e.kind, e.closure_steps, e.closure_held,
                       e.withheld_from_step, e.disturbance) for e in self.episodes]
        return EpisodeSet(eps, {**self.settings, "state_dim": state_dim})

    def split(self, held_out_fraction: float, seed: int) -> tuple[EpisodeSet, EpisodeSet]:
        """Train / held-out by whole episode (no window of a held-out episode is trained on).

        Blind flights (BLIND_KIND) are split on their own (seed + 1), so adding them to a collection
        leaves the split of every other episode as it was."""
        n = len(self.episodes)
        if n < 2 or not 0.0 < held_out_fraction < 1.0:
            raise ValueError(f"need ≥ 2 episodes and a fraction in (0, 1), got {n}, {held_out_fraction}")
        train, held = [], []
        for k, group in enumerate(([e for e in self.episodes if e.kind != BLIND_KIND],
                                   [e for e in self.episodes if e.kind == BLIND_KIND])):
            if not group:
                continue
            m = len(group)
            order = np.random.default_rng(seed + k).permutation(m)
            n_out = min(m - 1, max(1, round(m * held_out_fraction))) if m > 1 else 0
            train += [group[i] for i in sorted(order[n_out:])]
            held += [group[i] for i in sorted(order[:n_out])]
        if not held or not train:
            raise ValueError(f"need ≥ 2 episodes other than blind flights to split, got {n}")
        order = {e.name: i for i, e in enumerate(self.episodes)}  # the set's own order within each part
        pick = lambda eps: EpisodeSet(sorted(eps, key=lambda e: order[e.name]), self.settings)  # noqa: E731
        return pick(train), pick(held)


@dataclass(frozen=True)
class NormStats:
    """Per-channel statistics in SI units: state and command mean/std, and the std of the
    offsets s_{t+k} - s_t, k = 1 … K, which scale the networks' outputs (Eq. 2)."""

    state_mean: np.ndarray
    state_std: np.ndarray
    command_mean: np.ndarray
    command_std: np.ndarray
    delta_std: np.ndarray

    @classmethod
    def from_episodes(cls, es: EpisodeSet, k: int = L.K, floor: float = 1e-3) -> NormStats:
        s = np.concatenate([e.states for e in es.episodes]).astype(np.float64)
        a = np.concatenate([e.commands for e in es.episodes]).astype(np.float64)
        d = np.concatenate([e.states[j:] - e.states[:-j] for e in es.episodes for j in range(1, k + 1)
                            if len(e.states) > j])
        f = lambda x: np.maximum(x, floor).astype(np.float32)  # noqa: E731 - constant channels
        nan0 = lambda x, fill: np.where(np.isfinite(x), x, fill)  # noqa: E731 - a channel never seen
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            s_mean, s_std, d_std = np.nanmean(s, 0), np.nanstd(s, 0), np.nanstd(d, 0)
        return cls(nan0(s_mean, 0.0).astype(np.float32), f(nan0(s_std, 1.0)), a.mean(0).astype(np.float32),
                   f(a.std(0)), np.maximum(nan0(d_std, 1.0), floor * 0.1).astype(np.float32))


class Windows:
    """Training windows, each at one present step t of one episode (module docstring):
    history [N, 16, S+13] = (s, a) at t-16 … t-1; state [N, S] = s_t; actions [N, H, 13] =
    a_t … a_{t+H-1}; future [N, H, S] = s_{t+1} … s_{t+H}.

    Lazy: the episodes are kept once, concatenated, with the row of every window's t; each
    array is gathered on first access, so ``take(batch)`` costs only that batch's memory.
    """

    def __init__(self, rows: np.ndarray, states: np.ndarray, commands: np.ndarray, history: int, horizon: int,
                 disturbances: np.ndarray | None = None):
        self.rows, self._s, self._a, self._z = rows, states, commands, disturbances
        self.n_history, self.horizon = history, horizon

    def __len__(self) -> int:
        return len(self.rows)

    def take(self, idx) -> Windows:
        return Windows(self.rows[idx], self._s, self._a, self.n_history, self.horizon, self._z)

    @property
    def disturbance(self) -> np.ndarray | None:
        """[N, DISTURBANCE_DIM] Episode.disturbance at the history's last row, t − 1 (None unless
        every episode recorded it)."""
        return None if self._z is None else self._z[self.rows - 1]

    @property
    def current_body(self) -> np.ndarray | None:
        """[N, 3] the water's recorded velocity in the body frame at the present step t (m/s; None
        unless every episode recorded it): what separates v_t over ground from v_t through the water."""
        return None if self._z is None else self._z[self.rows, :3]

    def _span(self, lo: int, hi: int) -> np.ndarray:
        return self.rows[:, None] + np.arange(lo, hi)

    @cached_property
    def history(self) -> np.ndarray:
        r = self._span(-self.n_history, 0)
        return np.concatenate([self._s[r], self._a[r]], axis=2)

    @cached_property
    def state(self) -> np.ndarray:
        return self._s[self.rows]

    @cached_property
    def actions(self) -> np.ndarray:
        return self._a[self._span(0, self.horizon)]

    @cached_property
    def future(self) -> np.ndarray:
        return self._s[self._span(1, self.horizon + 1)]

    @property
    def next_state(self) -> np.ndarray:
        """s_{t+1} [N, S], without gathering the whole future."""
        return self._s[self.rows + 1]

    @property
    def first_action(self) -> np.ndarray:
        """a_t [N, 13]."""
        return self._a[self.rows]


def make_windows(es: EpisodeSet, history: int = L.HISTORY, horizon: int = L.H, stride: int = 1,
                 nan_ok: tuple[int, ...] = ()) -> Windows:
    """Every window of every episode long enough for ``history`` + 1 + ``horizon`` steps, except
    those with NaN in the state, the future, or the history outside the channels ``nan_ok``."""
    rows, offset = [], 0
    for e in es.episodes:
        T = len(e.states)
        sa = np.concatenate([e.states, e.commands], axis=1)
        check = np.ones(sa.shape[1], bool)
        check[list(nan_ok)] = False
        bad = np.concatenate([[0], np.cumsum(np.isnan(sa[:, check]).any(axis=1))])  # bad rows in [i, j)
        bad_s = np.concatenate([[0], np.cumsum(np.isnan(e.states).any(axis=1))])
        t = np.arange(history, max(history, T - horizon), stride)
        ok = (bad[t] - bad[t - history] == 0) & (bad_s[t + horizon + 1] - bad_s[t] == 0)
        rows.append(offset + t[ok])
        offset += T
    rows = np.concatenate(rows).astype(np.int64) if rows else np.zeros(0, np.int64)
    if not len(rows):
        raise ValueError(f"no episode has a complete (long enough, NaN-free) window of {history} + 1 + {horizon} steps")
    states = np.concatenate([e.states for e in es.episodes]).astype(np.float32)
    commands = np.concatenate([e.commands for e in es.episodes]).astype(np.float32)
    known = all(e.disturbance is not None for e in es.episodes)
    z = np.concatenate([e.disturbance for e in es.episodes]).astype(np.float32) if known else None
    return Windows(rows, states, commands, history, horizon, z)


def synthetic_episodes(n: int = 6, steps: int = 120, state_dim: int = L.VEHICLE.dim, seed: int = 0) -> EpisodeSet:
    """A tiny damped linear vehicle with a thruster dead band, for tests and smoke runs until
    recorded episodes exist: v̇ = -v/τ + B·dz(a) + c, with a per-episode current c."""
    rng = np.random.default_rng(seed)
    B = rng.normal(0.0, 0.25, (3, L.N_THRUSTERS)).astype(np.float32)
    tau, eps = 2.1, []
    for i in range(n):
        current = rng.normal(0.0, 0.03, 3)
        s = np.zeros((steps, state_dim), np.float32)
        a = np.tile(L.neutral_command(), (steps, 1))
        u = np.zeros(L.N_THRUSTERS)
        s[0, L.StateLayout.accel] = (0.0, 0.0, -9.81)
        s[0, L.StateLayout.depth] = 2.0
        for t in range(steps - 1):
            u = np.clip(u + 0.25 * (-u) + 0.35 * rng.normal(size=u.shape), -1, 1)  # OU exploration
            a[t, L.THRUSTERS] = u
            dz = np.sign(u) * np.maximum(np.abs(u) - 0.12, 0.0)
            v = s[t, L.StateLayout.velocity]
            dv = L.DT_S * (-v / tau + B @ dz + current)
            s[t + 1] = s[t]
            s[t + 1, L.StateLayout.velocity] = v + dv
            s[t + 1, L.StateLayout.accel] = dv / L.DT_S + np.array([0.0, 0.0, -9.81])
            s[t + 1, L.StateLayout.depth] = s[t, L.StateLayout.depth] + L.DT_S * v[2]
            s[t + 1, L.StateLayout.thrusters] = u
        closures = np.arange(20, steps, 25)
        held = np.abs(s[closures, 0]) < np.median(np.abs(s[:, 0]))
        eps.append(Episode(f"synthetic_{i:03d}", s, a.astype(np.float32), "play_ou" if i % 2 else "demo",
                           closures.astype(np.int64), held))
    return EpisodeSet(eps, {"generator": "synthetic_episodes", "n": n, "steps": steps, "seed": seed})
