"""The bundle's own networks in PyTorch eager, for the benchmark's ratio: torch modules of
export/models.py rebuilt from the ONNX graphs' initializers, then checked against onnxruntime.

Why from the initializers: a bundle ships ONNX only (DESIGN.md §8), so the weights the runtime runs
are the only honest source; a trained bundle and a random one are treated alike. The TorchScript
exporter keeps parameter names, except that it deduplicates equal tensors behind ``Identity`` nodes,
stores the history embedding as a transposed MatMul operand, and packs the GRU as ONNX W, R, B with
gates in (z, r, h) order where torch has (r, z, n). A parity check on random inputs proves the
rebuilt module computes what the graph computes; without it the torch column is not reported.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aquawam_edge.layout import COMMAND_DIM


def _initializers(path: Path) -> tuple[dict[str, np.ndarray], list]:
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(path))
    inits = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    for node in model.graph.node:  # deduplicated tensors: Identity(initializer) -> parameter name
        if node.op_type == "Identity" and node.input[0] in inits:
            inits.setdefault(node.output[0], inits[node.input[0]])
    return inits, list(model.graph.node)


def _gru_torch_order(x: np.ndarray, hidden: int) -> np.ndarray:
    """ONNX gate blocks (z, r, h) along axis 0 → torch's (r, z, n)."""
    z, r, h = x[:hidden], x[hidden:2 * hidden], x[2 * hidden:]
    return np.concatenate([r, z, h])


def _encoder_tensors(inits: dict, nodes: list, prefix: str) -> dict[str, np.ndarray]:
    out = {}
    for node in nodes:
        if node.op_type == "MatMul" and node.output[0].startswith(f"/{prefix}/embed/") and node.input[1] in inits:
            out[f"{prefix}.embed.0.weight"] = inits[node.input[1]].T
        if node.op_type == "GRU" and node.output[0].startswith(f"/{prefix}/gru/"):
            w, r, b = (inits[n] for n in node.input[1:4])
            hidden = r.shape[2]
            out[f"{prefix}.gru.weight_ih_l0"] = _gru_torch_order(w[0], hidden)
            out[f"{prefix}.gru.weight_hh_l0"] = _gru_torch_order(r[0], hidden)
            out[f"{prefix}.gru.bias_ih_l0"] = _gru_torch_order(b[0, :3 * hidden], hidden)
            out[f"{prefix}.gru.bias_hh_l0"] = _gru_torch_order(b[0, 3 * hidden:], hidden)
    return out


def _load_state(module, path: Path) -> None:
    import torch

    inits, nodes = _initializers(path)
    tensors = dict(inits)
    for prefix in ("encoder",):
        tensors.update(_encoder_tensors(inits, nodes, prefix))
    state = {}
    params = {k for k, _ in module.named_parameters()}
    for key, ref in module.state_dict().items():
        if key not in tensors:
            if key in params:
                raise KeyError(f"{path.name}: no initializer for torch parameter {key!r}")
            state[key] = ref  # a buffer the graph does not use (folded away): it cannot change the output
            continue
        value = np.array(tensors[key])
        if value.shape != tuple(ref.shape):
            raise ValueError(f"{path.name}: {key} has shape {value.shape}, torch expects {tuple(ref.shape)}")
        state[key] = torch.from_numpy(value).to(ref.dtype)
    module.load_state_dict(state)
    module.eval()


def predictor_from_onnx(path: Path):
    """The torch module the graph was exported from, with the graph's sizes and weights (eval mode):
    export.inference_form.InferencePredictor for a graph in the inference form (``w1_nom`` among its
    initializers), else export.models.Predictor."""
    inits, _ = _initializers(path)
    if "w1_nom" in inits:
        from export.inference_form import InferencePredictor

        width = inits["w1_nom"].shape[1]
        state_dim = inits["history_mean"].shape[0] - COMMAND_DIM
        model = InferencePredictor(state_dim, width, inits["w1_token"].shape[0])
        _load_state(model, path)
        return model
    from export.models import Predictor, PredictorConfig

    width, n_in = inits["f_nom.0.weight"].shape
    state_dim = inits["state_mean"].shape[0]
    token = inits["f_res.0.weight"].shape[1] - n_in
    model = Predictor(PredictorConfig(state_dim=state_dim, width=width, token_dim=max(token, 1),
                                      use_token=token > 0))
    _load_state(model, path)
    return model


def history_scale(model) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) of a history row [S+13] of either predictor form."""
    if hasattr(model, "history_mean"):
        return model.history_mean.numpy(), model.history_std.numpy()
    return (np.concatenate([model.state_mean.numpy(), model.command_mean.numpy()]),
            np.concatenate([model.state_std.numpy(), model.command_std.numpy()]))


def outcome_from_onnx(path: Path):
    """export.models.OutcomeHead with the graph's sizes and weights (eval mode)."""
    from export.models import OutcomeConfig, OutcomeHead

    inits, _ = _initializers(path)
    model = OutcomeHead(OutcomeConfig(width=inits["net.0.weight"].shape[0]))
    _load_state(model, path)
    return model


class TorchPredictor:
    """The planner's Predictor protocol over a torch module: imagine (B, H, S) in eager mode, no grad.

    A module in the inference form computes its token part once per history (``residual_bias``),
    as the onnxruntime predictor's split at the token does (aquawam_edge.graph_split): a decision's
    two rounds share it, a new history computes it again. With ``history_prefix`` it also runs the
    GRU over a coming history's first rows ahead (prepare_history), and a coming history's token
    part (prepare_token), as the onnxruntime predictor does (OnnxPredictor.prepare_history,
    prepare_token). The paper's form runs whole."""

    def __init__(self, model, history_prefix: bool = True) -> None:
        import torch

        self._torch = torch
        self.model = model
        self.state_dim = model.state_dim if hasattr(model, "state_dim") else model.config.state_dim
        self._split = hasattr(model, "residual_bias")
        self._history: np.ndarray | None = None
        self._bias = None
        self._prefix_ok = self._split and history_prefix
        self._prefix: tuple[np.ndarray, object] | None = None  # (rows, the GRU's state after them)

    def _embedded(self, rows: np.ndarray):
        m = self.model
        return m.encoder.embed((self._torch.from_numpy(rows[None]) - m.history_mean) / m.history_std)

    def prepare_history(self, rows: np.ndarray) -> bool:
        """The GRU over the first rows of a coming history, ahead (OnnxPredictor.prepare_history)."""
        if not self._prefix_ok:
            return False
        rows = np.array(rows, np.float32)
        with self._torch.inference_mode():
            _, state = self.model.encoder.gru(self._embedded(rows))
        self._prefix = (rows, state)
        return True

    def prepare_token(self, history: np.ndarray) -> bool:
        """A coming history's token part, now (OnnxPredictor.prepare_token): an imagine() on that
        history finds it computed. False, and nothing done, in the paper's form."""
        if not self._split:
            return False
        h = np.ascontiguousarray(history, np.float32)
        if self._history is None or not np.array_equal(self._history, h):
            with self._torch.inference_mode():
                self._bias = self._residual_bias(h)
            self._history = h.copy()
        return True

    def _residual_bias(self, h: np.ndarray):
        m, p = self.model, self._prefix
        if p is not None and np.array_equal(p[0], h[: len(p[0])]):
            _, state = m.encoder.gru(self._embedded(h[len(p[0]):]), p[1])
            return self._torch.addmm(m.b1_res, m.encoder.head(state[-1]), m.w1_token)
        return m.residual_bias(self._torch.from_numpy(h[None]))

    def imagine(self, state: np.ndarray, history: np.ndarray, actions: np.ndarray) -> np.ndarray:
        t = self._torch
        h = np.ascontiguousarray(history, np.float32)
        with t.inference_mode():
            s, a = t.from_numpy(np.ascontiguousarray(state, np.float32)[None]), t.from_numpy(
                np.ascontiguousarray(actions, np.float32))
            if not self._split:
                return self.model(s, t.from_numpy(h[None]), a).numpy()
            if self._history is None or not np.array_equal(self._history, h):
                self._bias = self._residual_bias(h)
                self._history = h.copy()
            return self.model.rollout(s, a, self._bias).numpy()


class TorchOutcome:
    """The planner's OutcomeModel protocol over a torch OutcomeHead."""

    def __init__(self, model) -> None:
        import torch

        self._torch = torch
        self.model = model

    def p_hold(self, states: np.ndarray) -> np.ndarray:
        with self._torch.inference_mode():
            return self.model(self._torch.from_numpy(np.ascontiguousarray(states, np.float32))).numpy()


def parity(onnx_predictor, torch_predictor: TorchPredictor, batch: int = 16, seed: int = 0) -> float:
    """max |onnxruntime − torch| over imagine() on random SI-scale inputs (state units)."""
    from aquawam_edge.layout import COMMAND_DIM, COMMAND_HIGH, COMMAND_LOW, HISTORY, H

    rng = np.random.default_rng(seed)
    s = onnx_predictor.state_dim
    mean, std = history_scale(torch_predictor.model)
    hist = (mean + std * rng.standard_normal((HISTORY, s + COMMAND_DIM))).astype(np.float32)
    state = hist[-1, :s].copy()
    acts = (COMMAND_LOW + rng.uniform(size=(batch, H, COMMAND_DIM)) * (COMMAND_HIGH - COMMAND_LOW)).astype(np.float32)
    got = np.array(onnx_predictor.imagine(state, hist, acts))
    want = torch_predictor.imagine(state, hist, acts)
    return float(np.max(np.abs(got - want)))
