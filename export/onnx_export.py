"""ONNX export with parity checks, and the bundle writer (issue 4, DESIGN.md §8 and §12).

The TorchScript exporter is used at opset 20, where GELU stays one ``Gelu`` op (at 18 it becomes
Div/Erf/Mul, which onnxruntime does not fuse). Every graph is checked against torch at export.
"""

from __future__ import annotations

import copy
import json
import logging
import os
import re
import secrets
import shutil
import subprocess
import tempfile
import warnings
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch

from aquawam_edge import bundle as B
from aquawam_edge import layout as L
from aquawam_edge.atomic import fsync_folder
from aquawam_edge.errors import AquawamError
from aquawam_edge.sessions import CHECK_CONFIG, create_session, following_process
from export.dataset import PLAY_KINDS, EpisodeSet, Windows
from export.inference_form import InferencePredictor
from export.models import AmortizedPolicy, OutcomeHead, Predictor, VelocityEstimator

OPSET = 20
log = logging.getLogger(__name__)

PARITY_TOL = 1e-4  #: max abs difference, fp32 graph vs torch, SI units
FP16_TOL = 2e-2  #: max abs difference, fp16 graph vs fp32 torch, in units of delta_std


class ParityError(AquawamError):
    """An exported graph disagrees with its torch module beyond the tolerance."""


class BundleOutError(AquawamError):
    """The folder named to receive a bundle is not one that may be replaced."""


def check_out_dir(out_dir: str | Path, keep=()) -> Path:
    """``out_dir`` resolved, if writing a bundle there deletes nothing but an older bundle.

    Writing a bundle replaces the whole folder, so anything else there would be lost: refused are a
    path that is not a folder, a folder without a manifest.json (not a bundle: a dataset, a home
    folder, ``.``), and a folder that is or holds the current folder or any path in ``keep`` (the
    checkpoint, the episodes). A path that does not exist yet is fine.
    """
    out = Path(out_dir).resolve()
    if out.exists():
        if not out.is_dir():
            raise BundleOutError(f"--out {out_dir} is not a folder; name a new folder or an existing bundle")
        if not (out / B.MANIFEST).is_file():
            raise BundleOutError(f"--out {out_dir} exists and is not a bundle (no {B.MANIFEST}), and writing a "
                                 "bundle replaces the whole folder; name a new folder or an existing bundle")
    for path in (Path.cwd(), *keep):
        p = Path(path).resolve()
        if p == out or out in p.parents:
            raise BundleOutError(f"--out {out_dir} holds {path}, which replacing the folder would delete; "
                                 "name a folder of its own for the bundle")
    return out


def _export(module: torch.nn.Module, args: tuple, path: Path, inputs: list[str], outputs: list[str],
            dynamic: dict, metadata: dict[str, str], opset: int) -> None:
    module = module.eval()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(module, args, str(path), input_names=inputs, output_names=outputs,
                          dynamic_axes=dynamic, opset_version=opset, dynamo=False)
    model = onnx.load(str(path))
    _stamp_shapes(model, metadata)
    del model.metadata_props[:]
    for key, value in metadata.items():
        model.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def _stamp_shapes(model: onnx.ModelProto, metadata: dict[str, str]) -> None:
    """Declare the graph's inputs and outputs with the contract's shapes (``metadata``'s ``inputs`` /
    ``outputs``, from bundle.io_contract): the tracer leaves some dims it could have known symbolic
    (the predictor's state width came out as "Concatstates_dim_2")."""
    for key, values in (("inputs", model.graph.input), ("outputs", model.graph.output)):
        shapes = json.loads(metadata.get(key, "{}"))
        for v in values:
            if v.name not in shapes:
                continue
            dims = v.type.tensor_type.shape.dim
            if len(dims) != len(shapes[v.name]):
                raise ValueError(f"{v.name}: traced rank {len(dims)}, the contract's {shapes[v.name]}")
            for d, want in zip(dims, shapes[v.name]):
                if isinstance(want, int):
                    d.dim_value = want
                else:
                    d.dim_param = want


def _session(path: Path) -> ort.InferenceSession:
    # Through the runtime's session helper, following the process's threading: once a global pool exists
    # (a runtime or a benchmark in the same process) onnxruntime refuses sessions with their own pools.
    return create_session(path, following_process(CHECK_CONFIG), name=path.name).session


def max_abs_error(path: Path, reference, feeds: dict[str, np.ndarray]) -> float:
    """max |ONNX - torch| over every output, both run on ``feeds`` (float32 arrays); NaN when any
    output differs by NaN (``_check`` refuses it). ParityError when the graph and ``reference`` give a
    different number of outputs or an output of another shape."""
    got = _session(path).run(None, feeds)
    with torch.no_grad():
        want = reference(*(torch.from_numpy(v) for v in feeds.values()))
    want = want if isinstance(want, tuple) else (want,)
    if len(got) != len(want):
        raise ParityError(f"{path.name}: the graph gives {len(got)} outputs, torch {len(want)}")
    errs = []
    for i, (g, w) in enumerate(zip(got, want)):
        w = w.float().numpy()
        if g.shape != w.shape:
            raise ParityError(f"{path.name}: output {i} has shape {g.shape} in the graph, {w.shape} in torch")
        errs.append(float(np.max(np.abs(g - w))) if g.size else 0.0)
    # Python's max() keeps a NaN only when it comes first: a NaN in a later output would pass parity.
    return float("nan") if any(np.isnan(errs)) else max(errs)


def _random_history(model, n: int, S: int, rng) -> np.ndarray:
    mean = np.concatenate([model.state_mean.numpy(), model.command_mean.numpy()])
    std = np.concatenate([model.state_std.numpy(), model.command_std.numpy()])
    return (mean + std * rng.standard_normal((n, L.HISTORY, S + L.COMMAND_DIM))).astype(np.float32)


def _random_state(model, n: int, rng) -> np.ndarray:
    mean, std = model.state_mean.numpy(), model.state_std.numpy()
    return (mean + std * rng.standard_normal((n, len(mean)))).astype(np.float32)


def random_actions(n: int, rng, horizon: int = L.H) -> np.ndarray:
    """Commands uniform within the command bounds, float32 [n, horizon, 13]."""
    u = rng.uniform(size=(n, horizon, L.COMMAND_DIM))
    return (L.COMMAND_LOW + u * (L.COMMAND_HIGH - L.COMMAND_LOW)).astype(np.float32)


def _check(name: str, err: float, tol: float) -> float:
    if not err <= tol:
        raise ParityError(f"{name}: ONNX vs torch max error {err:.3g} exceeds the tolerance {tol:g}")
    return err


def export_predictor(model: Predictor, path: Path, *, fp16: bool = False, recorded: Windows | None = None,
                     opset: int = OPSET, seed: int = 0, inference_form: bool = True) -> float:
    """predictor graph (state [1,S], history [1,16,S+13], actions [B,20,13]) → states [B,20,S].

    The fp32 graph is the predictor's inference form (export/inference_form.py: the same function,
    rearranged for a batch of candidates), checked here against ``model`` itself; a predictor
    without a token, or ``inference_form=False``, keeps the paper's form. fp16: f_nom and f_res in
    float16 (the batch-heavy part), in the paper's form; E_φ, normalisation and IO stay float32, so
    the runtime feeds the same arrays. Returns the worst parity error found.
    """
    S = model.config.state_dim
    ref = model.eval()
    if fp16:
        graph = copy.deepcopy(ref)
        graph.f_nom.half()
        graph.f_res.half()
    elif inference_form and ref.encoder is not None:
        graph = InferencePredictor.from_predictor(ref)
    else:
        graph = ref
    rng = np.random.default_rng(seed)
    args = (torch.from_numpy(_random_state(ref, 1, rng)), torch.from_numpy(_random_history(ref, 1, S, rng)),
            torch.from_numpy(random_actions(3, rng)))
    meta = B.contract_metadata("predictor", S, "float16" if fp16 else "float32")
    _export(graph, args, path, ["state", "history", "actions"], ["states"],
            {"actions": {0: "B"}, "states": {0: "B"}}, meta, opset)
    cases = [(args[0].numpy(), args[1].numpy(), random_actions(17, rng))]
    if recorded is not None and len(recorded):
        recorded = _spread(recorded, 32, rng)
        for i in range(min(4, len(recorded))):
            cases.append((recorded.state[i : i + 1], recorded.history[i : i + 1], recorded.actions[: min(32, len(recorded))]))
    # fp16 is compared in units of each channel's offset spread (the networks' own output units).
    scale = ref.delta_std.numpy() if fp16 else np.ones(S, np.float32)
    worst = 0.0
    for state, history, actions in cases:
        got = _session(path).run(None, {"state": state, "history": history, "actions": actions})[0]
        with torch.no_grad():
            want = ref(*(torch.from_numpy(x) for x in (state, history, actions))).numpy()
        err = float(np.max(np.abs(got - want) / scale))
        worst = max(worst, _check(path.name, err, FP16_TOL if fp16 else PARITY_TOL))
    return worst


def _spread(recorded: Windows, n: int, rng: np.random.Generator) -> Windows:
    """n of the recorded windows drawn over the whole collection (in order), not its first episodes
    alone: the parity check then meets every kind of episode, not the ones whose names sort first."""
    return recorded.take(np.sort(rng.choice(len(recorded), min(n, len(recorded)), replace=False)))


def export_estimator(model: VelocityEstimator, path: Path, *, recorded: Windows | None = None,
                     opset: int = OPSET, seed: int = 0) -> float:
    """estimator graph history [B,16,32] → velocity [B,3], sigma [B,3] (m/s). The runtime asks one
    history per decision; a batch serves offline uses (calibration, scoring blind flights)."""
    rng = np.random.default_rng(seed)
    hist = _random_history(model, 2, L.VEHICLE.dim, rng)
    meta = {**B.contract_metadata("estimator", L.VEHICLE.dim, "float32"), **velocity_scale(model)}
    _export(model, (torch.from_numpy(hist),), path, ["history"], ["velocity", "sigma"],
            {"history": {0: "B"}, "velocity": {0: "B"}, "sigma": {0: "B"}}, meta, opset)
    blind = _random_history(model, 5, L.VEHICLE.dim, rng)
    blind[..., list(model.config.masked)] = np.nan  # the DVL is gone (velocity, altitude): the graph must not care
    cases = [hist[:1], hist, blind]
    if recorded is not None and len(recorded):  # vehicle block + commands, from either scale
        h = _spread(recorded, 8, rng).history
        cases.append(np.concatenate([h[..., : L.VEHICLE.dim], h[..., -L.COMMAND_DIM :]], axis=2))
    return max(_check(path.name, max_abs_error(path, model, {"history": h}), PARITY_TOL) for h in cases)


def velocity_scale(model: VelocityEstimator) -> dict[str, str]:
    """The velocity normalisation (m/s) the trust statistic's σ_0 is expressed in (Eq. 6, App. B),
    the history channels the graph ignores (the runtime may leave them NaN), and what its velocity
    is: over ground, or through the water (the runtime then adds the current it carries)."""
    v = L.StateLayout.velocity
    return {"velocity_mean_m_s": json.dumps(model.state_mean[v].tolist()),
            "velocity_std_m_s": json.dumps(model.state_std[v].tolist()),
            "masked_channels": json.dumps([L.VEHICLE.names[i] for i in model.config.masked]),
            "velocity_frame": model.config.target}


def export_outcome(model: OutcomeHead, path: Path, *, recorded: Windows | None = None,
                   opset: int = OPSET, seed: int = 0) -> float:
    """outcome graph state [B,35] → p_hold [B]."""
    rng = np.random.default_rng(seed)
    state = _random_state(model, 4, rng)
    _export(model, (torch.from_numpy(state),), path, ["state"], ["p_hold"],
            {"state": {0: "B"}, "p_hold": {0: "B"}}, B.contract_metadata("outcome", L.FULL.dim, "float32"), opset)
    cases = [_random_state(model, 9, rng)]
    if recorded is not None and len(recorded) and recorded.state.shape[1] == L.FULL.dim:
        cases.append(_spread(recorded, 64, rng).state)
    return max(_check(path.name, max_abs_error(path, model, {"state": s}), PARITY_TOL) for s in cases)


def export_amortized(model: AmortizedPolicy, path: Path, *, opset: int = OPSET, seed: int = 0) -> float:
    """amortized_policy graph (state [B,S], history [B,16,S+13], goal [B,3]) → commands [B,5,13]."""
    rng = np.random.default_rng(seed)
    S = model.config.state_dim
    names = ["state", "history", "goal"]

    def case(n: int) -> tuple:
        return (_random_state(model, n, rng), _random_history(model, n, S, rng),
                (0.2 * rng.standard_normal((n, 3))).astype(np.float32))

    args = case(2)
    _export(model, tuple(map(torch.from_numpy, args)), path, names, ["commands"],
            {n: {0: "B"} for n in [*names, "commands"]}, B.contract_metadata("amortized_policy", S, "float32"), opset)
    return max(_check(path.name, max_abs_error(path, model, dict(zip(names, c))), PARITY_TOL)
               for c in (tuple(a[:1] for a in args), args, case(5)))


def ou_snippets(n: int, seed: int = 0, horizon: int = L.H, theta: float = 0.25, sigma: float = 0.3) -> np.ndarray:
    """Play-like command sequences from an Ornstein–Uhlenbeck process on the thrusters (joint
    targets at the ready pose), float32 [n, horizon, 13]: the candidates when no play is given."""
    rng = np.random.default_rng(seed)
    out = np.tile(L.neutral_command(), (n, horizon, 1))
    u = rng.uniform(-0.5, 0.5, (n, L.N_THRUSTERS))
    for k in range(horizon):
        u = np.clip(u - theta * u + sigma * rng.standard_normal(u.shape), -1.0, 1.0)
        out[:, k, L.THRUSTERS] = u
    return out.astype(np.float32)


def play_snippets(es: EpisodeSet, n: int, seed: int = 0, horizon: int = L.H) -> np.ndarray:
    """n command sequences [n, horizon, 13] cut at random from the play episodes (all, if none is play)."""
    eps = [e for e in es.episodes if e.kind in PLAY_KINDS] or list(es.episodes)
    eps = [e for e in eps if len(e.commands) >= horizon]
    if not eps:
        raise ValueError(f"no episode has {horizon} steps to cut a snippet from")
    rng = np.random.default_rng(seed)
    out = np.empty((n, horizon, L.COMMAND_DIM), np.float32)
    for i in range(n):
        e = eps[rng.integers(len(eps))]
        t = rng.integers(len(e.commands) - horizon + 1)
        out[i] = e.commands[t : t + horizon]
    return out


def code_revision(root: str | Path | None = None) -> str:
    """The commit the code was exported from; ``+dirty`` when the working tree differs from it (a tracked
    file changed, or an untracked Python file that .gitignore does not exclude: a new module not yet
    added; untracked notes, plots or scratch data are not code),
    so the bundle came from code no commit holds; ``+dirty?`` when git named the commit but could not
    say whether the tree differs (an unexpected exit status, a timeout); "unknown" outside a checkout."""
    cwd = Path(root) if root is not None else Path(__file__).parent
    try:
        res = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    head = res.stdout.strip()
    if res.returncode != 0 or not head:
        return "unknown"
    try:
        diff = subprocess.run(["git", "diff", "--quiet", "HEAD", "--"], cwd=cwd, capture_output=True, timeout=30)
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all", "--", "*.py"], cwd=cwd,
                                capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return head + "+dirty?"
    if diff.returncode == 1 or (status.returncode == 0 and status.stdout.strip()):
        return head + "+dirty"
    if diff.returncode != 0 or status.returncode != 0:  # 128: git failed, which says nothing about the tree
        return head + "+dirty?"
    return head


def write_bundle(out_dir: str | Path, predictors: dict[int, Predictor], estimator: VelocityEstimator,
                 outcome: OutcomeHead, *, amortized: dict[int, AmortizedPolicy] | AmortizedPolicy | None = None,
                 episodes: EpisodeSet | None = None, recorded: dict[int, Windows] | None = None,
                 fp16: bool = True, n_candidates: int = 256, seed: int = 0, opset: int = OPSET,
                 fingerprint: str | None = None, inference_form: bool = True, trust: dict | None = None,
                 truth_fingerprint: str | None = None, estimator_recorded: Windows | None = None) -> dict:
    """Write the bundle folder atomically (built beside it, then swapped in); returns the manifest.

    ``out_dir`` must be new or an existing bundle (``check_out_dir``); a failed export leaves the old
    bundle as it was.

    predictors: {19: …, 35: …}; amortized: the "w/o imagination" heads by state width (or one head),
    as ``amortized_S.onnx``; recorded: windows per state width for the parity check;
    episodes: the play snippets' source; fingerprint: the training data's (default: episodes');
    inference_form: the fp32 predictors in the inference form (export_predictor); trust: the trust
    statistic's calibration (export.trust_calibration), written as the manifest's ``trust``;
    truth_fingerprint: the recorded truth's (EpisodeSet.truth_fingerprint) when the token was taught
    it, written as ``dataset_truth_fingerprint`` (the dataset fingerprint leaves those arrays out);
    estimator_recorded: the estimator's recorded windows (default ``recorded[19]``), which may keep NaN
    in its masked channels (make_windows's ``nan_ok``): blind stretches are checked too.

    The bundle is built in a sibling ``.{name}.{pid}.{hex}`` folder, created as ``mkdir`` would under
    the process umask; build folders that a killed export left behind are removed first.
    """
    if n_candidates < 1:  # checked before the graphs, which take the time
        raise ValueError(f"n_candidates must be ≥ 1, got {n_candidates}")
    if isinstance(amortized, AmortizedPolicy):
        amortized = {amortized.config.state_dim: amortized}
    amortized = amortized or {}
    out_dir = check_out_dir(out_dir)
    recorded = recorded or {}
    estimator_recorded = recorded.get(L.VEHICLE.dim) if estimator_recorded is None else estimator_recorded
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_builds(out_dir)
    _warn_aside(out_dir)
    tmp = _build_dir(out_dir)
    files, parity = {}, {}

    def add(name: str, role: str, dim: int | None, dtype: str, err: float | None, op: int | None) -> None:
        files[name] = {"sha256": B.sha256_file(tmp / name), "role": role, "state_dim": dim, "opset": op, "dtype": dtype}
        if err is not None:
            fp16_graph = dtype == "float16"
            if role == "estimator":
                rec = estimator_recorded is not None
            else:
                rec = dim in recorded and role != "amortized_policy"
            parity[name] = {"max_error": err, "tolerance": FP16_TOL if fp16_graph else PARITY_TOL,
                            "unit": "offset std (delta_std), vs fp32 torch" if fp16_graph else "SI, vs torch",
                            "inputs": "random + recorded" if rec else "random"}

    try:
        for S, model in sorted(predictors.items()):
            if model.config.state_dim != S:
                raise ValueError(f"predictor under key {S} has state_dim {model.config.state_dim}")
            rec = recorded.get(S)
            name = f"predictor_{S}.onnx"
            err = export_predictor(model, tmp / name, recorded=rec, opset=opset, seed=seed, inference_form=inference_form)
            add(name, "predictor", S, "float32", err, opset)
            if fp16:
                name = f"predictor_{S}_fp16.onnx"
                err = export_predictor(model, tmp / name, fp16=True, recorded=rec, opset=opset, seed=seed)
                add(name, "predictor", S, "float16", err, opset)
        add("estimator.onnx", "estimator", L.VEHICLE.dim, "float32",
            export_estimator(estimator, tmp / "estimator.onnx", recorded=estimator_recorded, opset=opset), opset)
        add("outcome.onnx", "outcome", L.FULL.dim, "float32",
            export_outcome(outcome, tmp / "outcome.onnx", recorded=recorded.get(L.FULL.dim), opset=opset), opset)
        for S, head in sorted(amortized.items()):
            if head.config.state_dim != S:
                raise ValueError(f"amortized head under key {S} has state_dim {head.config.state_dim}")
            name = f"amortized_{S}.onnx"
            add(name, "amortized_policy", S, "float32", export_amortized(head, tmp / name, opset=opset), opset)
        cand = play_snippets(episodes, n_candidates, seed) if episodes is not None else ou_snippets(n_candidates, seed)
        np.savez(tmp / "candidates.npz", candidates=cand)
        add("candidates.npz", "candidates", None, "float32", None, None)
        manifest = {
            "format_version": B.FORMAT_VERSION,
            "layouts": {"vehicle": L.VEHICLE.to_dict(), "full": L.FULL.to_dict()},
            "command_layout": L.command_layout_dict(),
            "dt_s": L.DT_S, "K": L.K, "H": L.H, "history": L.HISTORY,
            "files": files,
            "dataset_fingerprint": fingerprint or (episodes.fingerprint if episodes is not None else None),
            "code_revision": code_revision(),
            "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "candidates_source": "play episodes" if episodes is not None else f"OU process, seed {seed}",
            "velocity_std_m_s": json.loads(velocity_scale(estimator)["velocity_std_m_s"]),
            "estimator_velocity_frame": estimator.config.target,
            "parity": parity,
        }
        if truth_fingerprint is not None:  # the taught token's targets, which dataset_fingerprint leaves out
            manifest["dataset_truth_fingerprint"] = truth_fingerprint
        if trust is not None:
            manifest["trust"] = trust
        (tmp / B.MANIFEST).write_text(json.dumps(manifest, indent=1))
        try:  # what the runtime would refuse never replaces a bundle it accepts
            B.load_bundle(tmp)
        except B.BundleMismatchError as exc:
            raise B.BundleMismatchError(out_dir, exc.differences + [
                f"(not installed: {out_dir} was left as it was)"]) from None
        _fsync_tree(tmp)  # on disk before the rename makes it the bundle: a power cut leaves no empty file
        _swap_in(tmp, check_out_dir(out_dir))  # checked again: the folder may have changed during the export
        fsync_folder(out_dir.parent)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return manifest


def _build_dir(out_dir: Path) -> Path:
    """A new, empty sibling ``.{name}.{pid}.{hex}`` to build the bundle in. Made by ``os.mkdir``, so it
    gets the mode any new folder gets under the process umask (tempfile.mkdtemp's is always 0700, and a
    runtime running as another user could not read the bundle); the pid tells ``_remove_stale_builds``
    whether its export still runs."""
    for _ in range(100):
        path = out_dir.parent / f".{out_dir.name}.{os.getpid()}.{secrets.token_hex(4)}"
        try:
            os.mkdir(path, 0o777)
            return path
        except FileExistsError:
            continue
    raise FileExistsError(f"no unused build folder name beside {out_dir}")


def _remove_stale_builds(out_dir: Path) -> None:
    """Delete the build folders a killed export of ``out_dir`` left behind: ``.{name}.{pid}.{hex}`` whose
    process is gone, and the ``.{name}.XXXXXXXX`` of earlier versions (tempfile.mkdtemp's), unless they
    hold a manifest (a finished bundle that missed its rename). The ``.{name}.old.*`` folders, where
    ``_swap_in`` puts the previous bundle aside, are never touched: bundle.load_bundle's hint tells the
    user to move one back."""
    ours = re.compile(rf"\.{re.escape(out_dir.name)}\.(\d+)\.[0-9a-f]{{8}}")
    legacy = re.compile(rf"\.{re.escape(out_dir.name)}\.[a-z0-9_]{{8}}")
    for path in sorted(out_dir.parent.iterdir()):
        m = ours.fullmatch(path.name)
        if not (m or legacy.fullmatch(path.name)):  # never a ``.{name}.old.*``: "old" fits neither
            continue
        if path.is_symlink() or not path.is_dir() or (path / B.MANIFEST).exists() or (m and _alive(int(m[1]))):
            continue
        try:
            shutil.rmtree(path)
            log.info("removed %s, left behind by an export that did not finish", path)
        except OSError as exc:
            log.warning("could not remove %s, left behind by an export that did not finish: %s", path, exc)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return False  # this process builds one bundle at a time: a folder of its pid is an earlier one's
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True  # another user's process (or a pid we cannot ask about): leave its folder alone
    return True


def _warn_aside(out_dir: Path) -> None:
    """An export killed between ``_swap_in``'s two renames leaves no ``out_dir`` and the previous bundle
    in ``.{name}.old.*``: say so, since a new bundle is then written beside it (the old one is kept)."""
    if out_dir.exists():
        return
    prefix = f".{out_dir.name}.old."
    aside = sorted(p for p in out_dir.parent.iterdir() if p.name.startswith(prefix) and (p / B.MANIFEST).is_file())
    if aside:
        log.warning("%s is missing and an interrupted export left the previous bundle at %s; writing a new "
                    "bundle to %s (the previous one is kept there: delete it once the new one serves)",
                    out_dir, ", ".join(map(str, aside)), out_dir)


def _fsync_tree(folder: Path) -> None:
    """Every file of ``folder`` (not recursive: a bundle is flat) and the folder itself to disk."""
    for f in folder.iterdir():
        if f.is_file():
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
    fsync_folder(folder)


def _swap_in(new: Path, out_dir: Path) -> None:
    """Rename ``new`` to ``out_dir``; an old bundle there is moved aside first and deleted only once the
    new one is in place (put back if the rename fails), so ``out_dir`` is never left without a bundle."""
    if not out_dir.exists():
        new.rename(out_dir)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.old.", dir=out_dir.parent))
    old.rmdir()  # only the unique name is wanted: rename needs the target absent (or an empty folder)
    out_dir.rename(old)
    try:
        new.rename(out_dir)
    except BaseException:
        old.rename(out_dir)
        raise
    shutil.rmtree(old)
