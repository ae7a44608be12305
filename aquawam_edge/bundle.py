"""Load a model bundle and refuse it, naming every difference, unless it matches this runtime.

A bundle (DESIGN.md §8) is a folder: ONNX graphs, ``candidates.npz`` and ``manifest.json``.
Only numpy, onnxruntime and the standard library are used: this module ships on the vehicle.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import stat
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from aquawam_edge import layout as L
from aquawam_edge.errors import BundleError, BundleMismatchError, ThreadPoolConflictError, first_line
from aquawam_edge.protobuf import fields
from aquawam_edge.validation import InputBounds

#: 2: every graph's batch dynamic (the estimator's and the amortized head's were fixed at 1).
FORMAT_VERSION = 2
MANIFEST = "manifest.json"
#: The element type of every graph input and output (onnxruntime's name for float32).
IO_TYPE = "tensor(float)"
#: The predictor graphs a bundle may hold and the runtime can fly (a file's ``dtype``): fp32, or the
#: fp16 variant export writes for the Orin (f_nom and f_res in float16; IO, normalisation and the
#: token float32). imagination.networks_from_bundle's ``precision``.
PRECISIONS = ("float32", "float16")
MIN_OPSET = 17  #: oldest ai.onnx opset the export may use (issue 4)
#: How far a candidate command may lie outside COMMAND_LOW/COMMAND_HIGH: as far as the planner's
#: own input check lets a command be (float32 rounding).
COMMAND_TOL = InputBounds().command_tol
#: Roles (and state widths) a bundle must hold for the runtime to plan, estimate and grasp.
REQUIRED = (("predictor", L.VEHICLE.dim), ("predictor", L.FULL.dim), ("estimator", L.VEHICLE.dim),
            ("outcome", L.FULL.dim), ("candidates", None))
#: The largest listed file a bundle may hold (the shipped graphs are a few MB): a larger one is refused
#: by its size before it is hashed or read, so a stray multi-GB file costs neither the memory nor the time.
MAX_FILE_BYTES = 1 << 30
#: The largest manifest.json (the shipped one is about 10 kB).
MAX_MANIFEST_BYTES = 16 << 20
MANIFEST_KEYS = ("format_version", "layouts", "command_layout", "dt_s", "K", "H", "history", "files",
                 "dataset_fingerprint", "code_revision", "created_utc")


def io_contract(role: str, state_dim: int | None) -> tuple[dict, dict] | None:
    """(inputs, outputs) of a graph: name -> shape, a string for a dynamic dimension; None for a
    role this runtime does not use (its file is still hashed, opset-checked and opened)."""
    S, C = state_dim or 0, L.COMMAND_DIM
    return {
        "predictor": ({"state": [1, S], "history": [1, L.HISTORY, S + C], "actions": ["B", L.H, C]},
                      {"states": ["B", L.H, S]}),
        "estimator": ({"history": ["B", L.HISTORY, L.VEHICLE.dim + C]}, {"velocity": ["B", 3], "sigma": ["B", 3]}),
        "outcome": ({"state": ["B", L.FULL.dim]}, {"p_hold": ["B"]}),
        "amortized_policy": ({"state": ["B", S], "history": ["B", L.HISTORY, S + C], "goal": ["B", 3]},
                             {"commands": ["B", L.K, C]}),
    }.get(role)


def contract_metadata(role: str, state_dim: int | None, dtype: str) -> dict[str, str]:
    """The ``metadata_props`` every graph of the bundle carries (all values strings)."""
    names = list(L.layout_for(state_dim).names) if state_dim else []
    io = io_contract(role, state_dim)
    return {
        "format_version": str(FORMAT_VERSION), "role": role, "state_dim": str(state_dim or 0), "dtype": dtype,
        "dt_s": repr(L.DT_S), "K": str(L.K), "H": str(L.H), "history": str(L.HISTORY),
        "state_names": json.dumps(names), "command_names": json.dumps([c.name for c in L.COMMAND_CHANNELS]),
        **({"inputs": json.dumps(io[0]), "outputs": json.dumps(io[1])} if io else {}),
        "history_rows": "(s_tau, a_tau) for tau = t-16 .. t-1; state = s_t; actions[j] = a_{t+j}; "
                        "states[j] = s_{t+j+1}; units SI",
    }


# --- a lean reader of the ONNX ModelProto header (no `onnx` package on the vehicle) ---------------

_LEN, _VARINT = 2, 0  # protobuf wire types: length-delimited, varint

def _fields(buf: memoryview, message: str, wires: dict[int, int]):
    """(field number, value) of the fields of one protobuf message that are in ``wires`` (number ->
    the wire type the schema gives it); length-delimited values as memoryviews. ValueError on any
    other wire type for those numbers: bytes that do not follow the schema are not an ONNX model."""
    for number, wire, value, _ in fields(buf):
        if number in wires:
            if wire != wires[number]:
                raise ValueError(f"{message} field {number}: expected wire type {wires[number]}, found {wire}")
            yield number, value


def read_onnx_header(data: bytes) -> tuple[dict[str, int], dict[str, str]]:
    """(opset per domain, metadata_props) of a serialised ONNX model; '' is ai.onnx. ValueError
    when ``data`` is not a well-formed ModelProto (truncated, or fields of the wrong type)."""
    opsets, meta = {}, {}
    for number, value in _fields(memoryview(data), "ModelProto", {8: _LEN, 14: _LEN}):
        if number == 8:  # ModelProto.opset_import: OperatorSetIdProto {1: domain, 2: version}
            sub = dict(_fields(value, "OperatorSetIdProto", {1: _LEN, 2: _VARINT}))
            opsets[bytes(sub.get(1, b"")).decode()] = int(sub.get(2, 0))
        elif number == 14:  # ModelProto.metadata_props: StringStringEntryProto {1: key, 2: value}
            sub = dict(_fields(value, "StringStringEntryProto", {1: _LEN, 2: _LEN}))
            meta[bytes(sub.get(1, b"")).decode()] = bytes(sub.get(2, b"")).decode()
    return opsets, meta


# --- the bundle ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class BundleFile:
    name: str
    path: Path
    sha256: str
    role: str
    state_dim: int | None
    opset: int | None
    dtype: str


@dataclass(frozen=True)
class Bundle:
    """A verified bundle. ``candidates``: play snippets, float32 [N, H, 13] SI commands."""

    root: Path
    manifest: dict
    files: dict
    candidates: np.ndarray

    def model_path(self, role: str, state_dim: int | None = None, dtype: str = "float32") -> Path:
        """The one file of ``role`` (at ``state_dim``, any when None) and ``dtype``; BundleError when there
        is none or, with ``state_dim`` None, more than one (load_bundle refuses two at the same state_dim)."""
        found = [f for f in self.files.values()
                 if f.role == role and f.dtype == dtype and (state_dim is None or f.state_dim == state_dim)]
        if len(found) == 1:
            return found[0].path
        if found:
            raise BundleError(f"bundle {self.root} has {len(found)} {dtype} {role} files "
                              f"({', '.join(sorted(f.name for f in found))}): give the state_dim")
        raise BundleError(f"bundle {self.root} has no {dtype} {role} graph for state_dim={state_dim}")

    def model_bytes(self, role: str, state_dim: int | None = None, dtype: str = "float32") -> bytes:
        """The graph's bytes, read once and checked against the manifest's SHA-256 again: the sessions
        are built from these, so what runs is what was verified (a file changed since load_bundle is
        refused, never run)."""
        path = self.model_path(role, state_dim, dtype)
        entry = next(f for f in self.files.values() if f.path == path)
        data, diff = _read_verified(entry)
        if diff is not None:
            raise BundleMismatchError(self.root, [f"{diff} (changed since the bundle was verified)"])
        return data

    @property
    def dataset_fingerprint(self) -> str | None:
        return self.manifest["dataset_fingerprint"]


def sha256_file(path: Path) -> str:
    """SHA-256 of the file at ``path``, read in 1 MiB blocks (memory does not grow with the file)."""
    with open(path, "rb") as fh:
        return _sha256_stream(fh)


def _sha256_stream(fh) -> str:
    h = hashlib.sha256()
    for block in iter(lambda: fh.read(1 << 20), b""):
        h.update(block)
    return h.hexdigest()


def _what_is(path: Path) -> str:
    """What is at ``path`` in words, for a message that expected a regular file there."""
    try:
        mode = path.lstat().st_mode
    except FileNotFoundError:
        return "no such file"
    except OSError as exc:
        return f"an entry that cannot be examined ({exc.strerror or type(exc).__name__})"
    for test, words in ((stat.S_ISLNK, "a symbolic link"), (stat.S_ISREG, "a regular file"),
                        (stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a named pipe (FIFO)"),
                        (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
                        (stat.S_ISBLK, "a block device")):
        if test(mode):
            return words
    return f"a special file (mode {mode:o})"


def _size(n: int) -> str:
    return f"{n} bytes ({n / (1 << 20):.1f} MiB)"


def _read_verified(f: BundleFile) -> tuple[bytes | None, str | None]:
    """(the bytes of ``f``, None) when it is a regular file of at most MAX_FILE_BYTES whose SHA-256 is the
    manifest's, else (None, the difference). The hash is streamed first, so a wrong or oversized file is
    never held in memory; the bytes read after it are hashed again, so they are what matched."""
    try:
        with open(f.path, "rb") as fh:  # callers have refused links and non-files; this opens no FIFO
            info = os.fstat(fh.fileno())
            if not stat.S_ISREG(info.st_mode):
                return None, f"{f.name}: expected a regular file, found {_what_is(f.path)}"
            if info.st_size > MAX_FILE_BYTES:
                return None, f"{f.name}: expected at most {_size(MAX_FILE_BYTES)}, found {_size(info.st_size)}"
            digest = _sha256_stream(fh)
            if digest != f.sha256:
                return None, f"{f.name} sha256: expected {f.sha256}, found {digest}"
            fh.seek(0)
            data = fh.read(info.st_size + 1)  # read(n) allocates n: the checked size, not the cap
    except OSError as exc:
        return None, f"{f.name}: expected a readable file, found an error: {exc.strerror or exc}"
    digest = hashlib.sha256(data).hexdigest()
    if digest != f.sha256:  # written to between the two reads
        return None, f"{f.name} sha256: expected {f.sha256}, found {digest} (the file changed while it was read)"
    return data, None


def _diff_layout(what: str, expected: dict, found) -> list[str]:
    if not isinstance(found, dict) or found.get("dim") != expected["dim"]:
        dim = found.get("dim") if isinstance(found, dict) else found
        return [f"{what}: expected dim {expected['dim']}, found {dim!r}"]
    channels = found.get("channels", [])
    if not isinstance(channels, list):
        return [f"{what} channels: expected a list of {len(expected['channels'])}, found {channels!r}"]
    out = []
    for i, (e, f) in enumerate(zip(expected["channels"], channels)):
        if e != f:
            out.append(f"{what} channel {i}: expected {e}, found {f!r}")
    if len(channels) != len(expected["channels"]):
        out.append(f"{what}: expected {len(expected['channels'])} channels, found {len(channels)}")
    for key in set(expected) - {"channels", "dim"}:
        if found.get(key) != expected[key]:
            out.append(f"{what} {key}: expected {expected[key]}, found {found.get(key)!r}")
    return out


def _check_contract(manifest: dict) -> list[str]:
    diffs = []
    layouts = manifest.get("layouts")
    if isinstance(layouts, dict):
        diffs += _diff_layout("state layout 'vehicle'", L.VEHICLE.to_dict(), layouts.get("vehicle"))
        diffs += _diff_layout("state layout 'full'", L.FULL.to_dict(), layouts.get("full"))
    else:
        diffs.append(f"layouts: expected an object with 'vehicle' and 'full', found {type(layouts).__name__}")
    diffs += _diff_layout("command layout", L.command_layout_dict(), manifest.get("command_layout"))
    for key, expected in (("dt_s", L.DT_S), ("K", L.K), ("H", L.H), ("history", L.HISTORY)):
        if manifest.get(key) != expected:
            diffs.append(f"{key}: expected {expected}, found {manifest.get(key)!r}")
    # What the runtime records with every run (and check-bundle prints): strings, as export writes them.
    for key, nullable in (("code_revision", False), ("created_utc", False), ("dataset_fingerprint", True)):
        v = manifest.get(key)
        if not (isinstance(v, str) and v or nullable and v is None):
            diffs.append(f"{key}: expected a non-empty string{' or null' if nullable else ''}, found {v!r}")
    return diffs


def _check_entry(name: str, entry: dict) -> list[str]:
    """Type errors in one ``files`` entry, each naming its field: the checks after it compare and hash them.
    The name must be a file of the bundle folder itself: a path ("../x", "/x", "a/b") would load a file
    that the bundle does not hold."""
    if not name or name in (".", "..") or "/" in name or "\\" in name or "\0" in name or name == MANIFEST:
        return [f"files[{name!r}]: expected the name of a file in the bundle folder, found a path"]
    diffs = []
    for key in ("sha256", "role", "dtype"):
        if not isinstance(entry.get(key), str):
            diffs.append(f"files[{name!r}] {key}: expected a string, found {entry.get(key)!r}")
    for key in ("state_dim", "opset"):
        if entry.get(key) is not None and not _integer(entry.get(key)):
            diffs.append(f"files[{name!r}] {key}: expected an integer or null, found {entry.get(key)!r}")
    return diffs


def _check_onnx(f: BundleFile, data: bytes, open_session: bool) -> list[str]:
    try:
        opsets, meta = read_onnx_header(data)
    except ValueError as exc:  # protobuf.fields: truncated or malformed; UnicodeDecodeError is one too
        return [f"{f.name}: not a readable ONNX model ({exc})"]
    opset = opsets.get("", opsets.get("ai.onnx"))
    if f.state_dim not in (None, 0, L.VEHICLE.dim, L.FULL.dim):
        return [f"{f.name} state_dim: expected {L.VEHICLE.dim} or {L.FULL.dim}, found {f.state_dim}"]
    diffs = []
    if opset is None or opset < MIN_OPSET:
        diffs.append(f"{f.name} opset: expected >= {MIN_OPSET}, found {opset}")
    if opset != f.opset:
        diffs.append(f"{f.name} opset: manifest says {f.opset!r}, file has {opset!r}")
    for key, expected in contract_metadata(f.role, f.state_dim, f.dtype).items():
        if meta.get(key) != expected:
            diffs.append(f"{f.name} metadata_props[{key!r}]: expected {expected!r}, found {meta.get(key)!r}")
    if open_session and not diffs:
        diffs += _check_session(f, data, opset)
    return diffs


def _check_session(f: BundleFile, data: bytes, opset: int) -> list[str]:
    # Through the runtime's one session helper, following the process's threading: a check before the
    # global pool exists must not forbid it, and one after it must join it (sessions module doc).
    import onnxruntime as ort

    from aquawam_edge.sessions import CHECK_CONFIG, create_session, following_process

    config = following_process(replace(CHECK_CONFIG, optimization_level="disable"))
    try:
        sess = create_session(data, config, name=f.name).session
    except ThreadPoolConflictError:
        raise
    except Exception as exc:  # onnxruntime raises its own untyped errors
        return [f"{f.name}: onnxruntime {ort.__version__} cannot run it (opset {opset}): {first_line(exc)}"]
    io = io_contract(f.role, f.state_dim)
    if io is None:
        return []
    inputs, outputs = io
    diffs = []
    for kind, want, got in (("inputs", inputs, sess.get_inputs()), ("outputs", outputs, sess.get_outputs())):
        found = {a.name: [d if isinstance(d, int) else "dyn" for d in a.shape] for a in got}
        expect = {k: [d if isinstance(d, int) else "dyn" for d in v] for k, v in want.items()}
        if found != expect:
            diffs.append(f"{f.name} graph {kind}: expected {expect}, found {found}")
        # The runtime binds float32 buffers to every input and output, the fp16 variants' included.
        other = {a.name: a.type for a in got if a.type != IO_TYPE}
        if other:
            diffs.append(f"{f.name} graph {kind}: expected {IO_TYPE} throughout, found {other}")
    return diffs or _check_run(f, sess, inputs, outputs)


#: The batch the check runs each graph at: more than one row, so a graph that only runs at batch 1
#: (a Reshape to a fixed size, say) is caught here and not at the runtime's first decision.
CHECK_BATCH = 3


def _check_run(f: BundleFile, sess, inputs: dict, outputs: dict) -> list[str]:
    """Run the graph once on contract-shaped zeros (dynamic dims at CHECK_BATCH): it must run, and its
    outputs must have the contract's shapes and be finite."""
    def shape(dims):
        return [CHECK_BATCH if isinstance(d, str) else d for d in dims]

    feeds = {name: np.zeros(shape(dims), np.float32) for name, dims in inputs.items()}
    try:
        got = sess.run(list(outputs), feeds)
    except Exception as exc:  # onnxruntime's own untyped errors
        return [f"{f.name}: fails to run on contract-shaped inputs (batch {CHECK_BATCH}): {first_line(exc)}"]
    diffs = []
    for (name, dims), value in zip(outputs.items(), got):
        if list(np.shape(value)) != shape(dims):
            diffs.append(f"{f.name} output {name}: expected shape {shape(dims)} at batch {CHECK_BATCH}, "
                         f"found {list(np.shape(value))}")
        elif not np.isfinite(value).all():
            diffs.append(f"{f.name} output {name}: expected finite values on zero inputs, found NaN/inf")
    return diffs


def _check_candidates(f: BundleFile, data: bytes) -> tuple[list[str], np.ndarray | None]:
    """The candidates array of ``data`` (the file's verified bytes, never the file again) if it is one."""
    labels = [f"{f.name} {key}: expected {'null' if want is None else repr(want)} for the candidates, found {got!r}"
              for key, want, got in (("state_dim", None, f.state_dim), ("opset", None, f.opset),
                                     ("dtype", "float32", f.dtype)) if got != want]
    if labels:
        return labels, None
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            cand = z["candidates"]
    except Exception as exc:  # a corrupt archive: zipfile, KeyError, ValueError …
        return [f"{f.name}: expected an npz with 'candidates', found {type(exc).__name__}: {exc}"], None
    want = f"float32 [N, {L.H}, {L.COMMAND_DIM}]"
    if cand.dtype != np.float32 or cand.ndim != 3 or cand.shape[1:] != (L.H, L.COMMAND_DIM) or not len(cand):
        return [f"{f.name}: expected {want}, found {cand.dtype} {list(cand.shape)}"], None
    if not np.isfinite(cand).all():
        return [f"{f.name}: expected finite commands, found NaN/inf"], None
    lo, hi = cand.min(axis=(0, 1)), cand.max(axis=(0, 1))
    out = np.flatnonzero((lo < L.COMMAND_LOW - COMMAND_TOL) | (hi > L.COMMAND_HIGH + COMMAND_TOL))
    if len(out):
        return [f"{f.name} {L.COMMAND_CHANNELS[i].name}: expected commands within the command layout's "
                f"[{L.COMMAND_LOW[i]:.4g}, {L.COMMAND_HIGH[i]:.4g}], found [{lo[i]:.4g}, {hi[i]:.4g}]"
                for i in out], None
    return [], cand


def _check_trust(manifest: dict) -> list[str]:
    """The optional ``trust`` entry (export.trust_calibration): γ in (0, 1], κ ≥ 0, η > 0, σ_0 > 0;
    and ``velocity_std_m_s``, the trust statistic's velocity scale: three positive numbers."""
    diffs = []
    scale = manifest.get("velocity_std_m_s")
    if "velocity_std_m_s" in manifest and not (isinstance(scale, list) and len(scale) == 3 and all(_number(x) and x > 0 for x in scale)):
        diffs.append(f"velocity_std_m_s: expected three positive numbers, found {scale!r}")
    if "trust" not in manifest:
        return diffs
    trust = manifest["trust"]
    if not isinstance(trust, dict):
        return diffs + [f"trust: expected an object with gamma, kappa, eta, sigma0, found {type(trust).__name__}"]
    for key, ok, want in (("gamma", lambda v: 0 < v <= 1, "in (0, 1]"), ("kappa", lambda v: v >= 0, "≥ 0"),
                          ("eta", lambda v: v > 0, "> 0"), ("sigma0", lambda v: v > 0, "> 0")):
        v = trust.get(key)
        if not (_number(v) and ok(v)):
            diffs.append(f"trust {key}: expected a finite number {want}, found {v!r}")
    return diffs


def _check_velocity_scale(name: str, data: bytes, scale) -> list[str]:
    """The manifest's ``velocity_std_m_s`` (the trust statistic's scale) must be the estimator's own,
    which its graph's metadata carries under the file's hash: without it the trust would fall back to
    1 m/s and misjudge every blind decision by more than ten times."""
    try:
        meta = read_onnx_header(data)[1]
    except ValueError:
        return []  # an unreadable graph: _check_onnx names it
    try:
        graph = json.loads(meta.get("velocity_std_m_s", "null"))
    except ValueError as exc:
        return [f"{name} metadata_props['velocity_std_m_s']: expected a JSON list, found an error: {exc}"]
    if graph is None:
        return []  # an estimator from before its scale was recorded: nothing to compare
    if scale != graph:
        return [f"velocity_std_m_s: expected the estimator's {graph} ({name}), found {scale!r}"]
    return []


#: What the estimator's velocity is (its graph's ``velocity_frame``, the manifest's
#: ``estimator_velocity_frame``): over ground, as the DVL measures it (every bundle before
#: 2026-12-24, which record neither), or through the water, to which the runtime adds the current
#: it measured while the DVL had bottom lock (planner, "the current carried").
VELOCITY_FRAMES = ("over_ground", "through_water")


def velocity_frame(manifest: dict) -> str:
    """The manifest's ``estimator_velocity_frame`` (over_ground where a bundle records none)."""
    return manifest.get("estimator_velocity_frame", "over_ground")


def _check_velocity_frame(name: str, data: bytes, manifest: dict) -> list[str]:
    """The manifest's ``estimator_velocity_frame`` must be one the runtime knows and the estimator
    graph's own ``velocity_frame``: a through-water estimate flown as over ground would lose the
    current, an over-ground one given the current too would count it twice."""
    frame = velocity_frame(manifest)
    if frame not in VELOCITY_FRAMES:
        return [f"estimator_velocity_frame: expected one of {list(VELOCITY_FRAMES)}, found {frame!r}"]
    try:
        graph = read_onnx_header(data)[1].get("velocity_frame", "over_ground")
    except ValueError:
        return []  # an unreadable graph: _check_onnx names it
    if graph != frame:
        return [f"estimator_velocity_frame: expected the estimator's {graph!r} ({name}), found {frame!r}"]
    return []


def _unlisted(root: Path, listed: dict) -> list[str]:
    """Files in the bundle folder that the manifest does not list: a bundle is every file it hashes,
    and nothing else (a graph left beside it would be one that nothing verified). Folders are let be
    (a TensorRT engine cache may live there: SessionConfig.trt_cache_root)."""
    return [f"{p.name}: in the bundle folder, not in the manifest's files" for p in sorted(root.iterdir())
            if p.is_file() and p.name != MANIFEST and p.name not in listed]


def _duplicates(files: dict) -> list[str]:
    """Two files the runtime could not tell apart: the same role, state_dim and dtype (any two candidates
    files). The runtime loads one file per role and width, so the other would be verified but never run,
    and which one runs would follow the names' sort order."""
    groups: dict[str, list[str]] = {}
    for f in files.values():
        what = "candidates file" if f.role == "candidates" else f"{f.dtype} {f.role} graph at state_dim {f.state_dim}"
        groups.setdefault(what, []).append(f.name)
    return [f"files: expected one {what}, found {len(names)}: {', '.join(sorted(names))}"
            for what, names in groups.items() if len(names) > 1]


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and bool(np.isfinite(v))


def _integer(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _read_manifest(root: Path):
    """The parsed manifest.json of ``root``: a regular file of the folder itself (a link is refused as a
    listed file's is: it could point anywhere, and change), UTF-8 JSON; BundleMismatchError otherwise."""
    mpath = root / MANIFEST
    if mpath.is_symlink():
        raise BundleMismatchError(root, [f"{MANIFEST}: expected a file in the bundle, found a symbolic link to "
                                         f"{os.readlink(mpath)}"])
    if not mpath.is_file():
        what = _what_is(mpath)
        # an export killed between its two renames leaves the previous bundle beside the folder
        aside = sorted(p for p in root.parent.glob(f".{root.name}.old.*") if (p / MANIFEST).is_file())
        hint = (f" (an interrupted export left the previous bundle at {aside[-1]}: move it back to {root})"
                if aside else "")
        found = "none" if what == "no such file" else what
        raise BundleMismatchError(root, [f"{MANIFEST}: expected a file, found {found} in {root}{hint}"])
    try:
        size = mpath.stat().st_size
        if size > MAX_MANIFEST_BYTES:
            raise BundleMismatchError(root, [f"{MANIFEST}: expected at most {_size(MAX_MANIFEST_BYTES)}, found {_size(size)}"])
        return json.loads(mpath.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BundleMismatchError(root, [f"{MANIFEST}: expected UTF-8 JSON, found a parse error: {exc}"]) from None
    except RecursionError:  # json nests by recursion: "[" * 200000 exhausts the interpreter's stack
        raise BundleMismatchError(root, [f"{MANIFEST}: expected JSON, found one nested too deeply to parse"]) from None
    except OSError as exc:
        raise BundleMismatchError(root, [f"{MANIFEST}: expected a readable file, found an error: "
                                         f"{exc.strerror or exc}"]) from None


def load_bundle(path: str | Path, *, open_sessions: bool = True, require=REQUIRED) -> Bundle:
    """Verify and describe the bundle at ``path``; raise BundleMismatchError naming each difference.

    ``open_sessions`` also builds one onnxruntime session per graph, to prove this runtime can run it
    and that its inputs and outputs are the contract's (about 0.1 s per graph).
    """
    root = Path(path)
    manifest = _read_manifest(root)
    if not isinstance(manifest, dict):
        raise BundleMismatchError(root, [f"{MANIFEST}: expected a JSON object, found {type(manifest).__name__}"])
    version = manifest.get("format_version")
    if not (_integer(version) and version == FORMAT_VERSION):
        raise BundleMismatchError(root, [f"format_version: expected {FORMAT_VERSION}, found {version!r}"])
    missing = [k for k in MANIFEST_KEYS if k not in manifest]
    if missing:
        raise BundleMismatchError(root, [f"{MANIFEST}: expected key {k!r}, found none" for k in missing])
    diffs = _check_contract(manifest) + _check_trust(manifest)
    files, candidates = {}, None
    listed = manifest["files"] if isinstance(manifest["files"], dict) else {}
    if not isinstance(manifest["files"], dict) or not all(isinstance(e, dict) for e in listed.values()):
        raise BundleMismatchError(root, diffs + ["files: expected {name: {sha256, role, state_dim, opset, dtype}}, "
                                                 f"found {type(manifest['files']).__name__} with other entries"])
    for name, entry in sorted(listed.items()):
        bad = _check_entry(name, entry)
        if bad:
            diffs += bad
            continue
        f = BundleFile(name, root / name, entry.get("sha256", ""), entry.get("role", ""), entry.get("state_dim"),
                       entry.get("opset"), entry.get("dtype", ""))
        files[name] = f
        if f.path.is_symlink():  # a bundle holds its own files: a link could point anywhere, and change
            diffs.append(f"{name}: expected a file in the bundle, found a symbolic link to {os.readlink(f.path)}")
            continue
        if not f.path.is_file():
            diffs.append(f"{name}: listed in the manifest, found {_what_is(f.path)}")
            continue
        data, diff = _read_verified(f)
        if diff is not None:
            diffs.append(diff)
            continue
        if f.role == "candidates":
            d, candidates = _check_candidates(f, data)
            diffs += d
        else:  # every graph, whatever its file is called: the role, not the name, says what the runtime loads
            diffs += _check_onnx(f, data, open_sessions)
            if f.role == "estimator":
                diffs += _check_velocity_scale(f.name, data, manifest.get("velocity_std_m_s"))
                diffs += _check_velocity_frame(f.name, data, manifest)
        del data
    diffs += _unlisted(root, listed)
    diffs += _duplicates(files)
    have = {(f.role, f.state_dim) for f in files.values() if f.dtype == "float32"}
    for role, dim in require:
        if (role, dim) not in have:
            other = [f"{f.name} (state_dim {f.state_dim}, dtype {f.dtype!r})" for f in files.values() if f.role == role]
            diffs.append(f"files: expected a float32 {role} (state_dim {dim}), found "
                         + (f"only {', '.join(other)}" if other else "none"))
    if diffs:
        raise BundleMismatchError(root, diffs)
    return Bundle(root, manifest, files, candidates)
