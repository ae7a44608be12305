"""The predictor's inference form (export/inference_form.py): the same function as the trained Predictor,
exported as the fp32 graph, split at its per-decision part, rebuilt as the benchmark's torch twin and
counted by the benchmark's FLOP counter."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")
torch.set_num_threads(1)

from aquawam_edge import layout as L  # noqa: E402
from aquawam_edge.graph_split import split_at_history  # noqa: E402
from benchmarks.machine import predictor_flops  # noqa: E402
from benchmarks.torch_eager import TorchPredictor, predictor_from_onnx  # noqa: E402
from export import onnx_export as X  # noqa: E402
from export.dataset import NormStats, make_windows, synthetic_episodes  # noqa: E402
from export.inference_form import InferencePredictor, learned_channels  # noqa: E402
from export.models import Predictor, PredictorConfig  # noqa: E402

W, T = 24, 6


def _trained_like(S: int, use_token: bool = True) -> Predictor:
    """A small predictor with weights of a trained one's scale and the dataset's normalisation."""
    torch.manual_seed(S + 7)
    m = Predictor(PredictorConfig(state_dim=S, width=W, token_dim=T, use_token=use_token))
    m.set_normalization(NormStats.from_episodes(synthetic_episodes(3, 60, S)))
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.2 * torch.randn_like(p))
    return m.eval()


def _inputs(m: Predictor, S: int, batch: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return (torch.from_numpy(X._random_state(m, 1, rng)), torch.from_numpy(X._random_history(m, 1, S, rng)),
            torch.from_numpy(X.random_actions(batch, rng)))


@pytest.mark.parametrize("S", [L.VEHICLE.dim, L.FULL.dim])
@pytest.mark.parametrize("batch", [1, 9])
def test_inference_form_computes_the_predictors_states(S, batch):
    m = _trained_like(S)
    q = InferencePredictor.from_predictor(m)
    for seed in range(3):
        args = _inputs(m, S, batch, seed)
        with torch.no_grad():
            want, got = m(*args), q(*args)
        assert got.shape == (batch, L.H, S)
        scale = m.delta_std.max().item()
        assert torch.max(torch.abs(got - want)).item() <= 1e-5 * max(1.0, scale)
        # The last-command channels are the candidates' own commands, exactly.
        np.testing.assert_array_equal(got[..., L.StateLayout.thrusters].numpy(), args[2][..., :L.N_THRUSTERS].numpy())


def test_inference_form_predicts_only_the_learned_channels():
    assert learned_channels(L.VEHICLE.dim) == list(range(11))
    assert learned_channels(L.FULL.dim) == list(range(11)) + list(range(19, 35))
    q = InferencePredictor.from_predictor(_trained_like(L.FULL.dim))
    assert q.w3_nom.shape == (W, L.K * 27) and q.w1_nom.shape == (L.FULL.dim + L.K * L.COMMAND_DIM, W)


def test_a_predictor_without_a_token_is_refused_and_exports_in_the_papers_form(tmp_path):
    m = _trained_like(L.VEHICLE.dim, use_token=False)
    with pytest.raises(ValueError, match="token"):
        InferencePredictor.from_predictor(m)
    path = tmp_path / "p.onnx"
    assert X.export_predictor(m, path) <= X.PARITY_TOL
    names = {i.name for i in onnx.load(str(path)).graph.initializer}
    assert "f_nom.0.weight" in names and "w1_nom" not in names


@pytest.mark.parametrize("S", [L.VEHICLE.dim, L.FULL.dim])
def test_exported_graph_is_the_inference_form_and_splits_at_the_residual_bias(S, tmp_path):
    m, path = _trained_like(S), tmp_path / "p.onnx"
    recorded = make_windows(synthetic_episodes(2, 80, S, seed=1), stride=7)
    assert X.export_predictor(m, path, recorded=recorded) <= X.PARITY_TOL
    graph = onnx.load(str(path)).graph
    assert "w1_nom" in {i.name for i in graph.initializer}
    cut = split_at_history(path.read_bytes())
    assert cut is not None and len(cut.frontier) == 1
    # The per-decision part ends in f_res's first-layer bias [1, W]: the token never reaches a candidate row.
    from aquawam_edge.sessions import CHECK_CONFIG, create_session, following_process

    token = create_session(cut.token_model, following_process(CHECK_CONFIG), name="token").session
    _, history, _ = _inputs(m, S, 1)
    (bias,) = token.run(list(cut.frontier), {"history": history.numpy()})
    assert bias.shape == (1, W)


@pytest.mark.parametrize("use_token", [True, False])
def test_torch_twin_rebuilds_either_form_from_the_graph(use_token, tmp_path):
    S = L.VEHICLE.dim
    m, path = _trained_like(S, use_token), tmp_path / "p.onnx"
    X.export_predictor(m, path)
    twin = predictor_from_onnx(path)
    assert isinstance(twin, InferencePredictor) == use_token
    state, history, actions = (a.numpy() for a in _inputs(m, S, 5))
    got = TorchPredictor(twin).imagine(state[0], history[0], actions)
    with torch.no_grad():
        want = m(*(torch.from_numpy(a) for a in (state, history, actions))).numpy()
    assert np.max(np.abs(got - want)) <= X.PARITY_TOL


def test_torch_twin_computes_the_token_once_per_history(tmp_path):
    """As the runtime's split at the token: a decision's second imagine on the same history reuses
    the residual bias, a new history computes it again; the states are the whole module's."""
    S = L.VEHICLE.dim
    m, path = _trained_like(S), tmp_path / "p.onnx"
    X.export_predictor(m, path)
    twin = predictor_from_onnx(path)
    calls = []
    bias = twin.residual_bias
    twin.residual_bias = lambda h: (calls.append(1), bias(h))[1]
    p = TorchPredictor(twin)
    state, history, actions = (a.numpy() for a in _inputs(m, S, 5))
    other = history[0].copy()
    other[-1, 0] += 0.1
    for h, n_calls in ((history[0], 1), (history[0], 1), (other, 2), (history[0], 3)):
        got = p.imagine(state[0], h, actions)
        assert len(calls) == n_calls
        with torch.no_grad():  # the whole forward, with the unwrapped token part
            want = twin.rollout(torch.from_numpy(state), torch.from_numpy(actions), bias(torch.from_numpy(h[None])))
        np.testing.assert_array_equal(got, want.numpy())


def test_flop_count_of_the_inference_form(tmp_path):
    S, path = L.VEHICLE.dim, tmp_path / "p.onnx"
    m = _trained_like(S)
    X.export_predictor(m, path)
    n_in, n_out = S + L.K * L.COMMAND_DIM, L.K * (S - L.N_THRUSTERS)
    per_row_call = 2 * (n_in * W) + 2 * (W * W) + 2 * (W * n_out)
    f = predictor_flops(path, 128, L.H // L.K)
    assert f["per_candidate"] == 2.0 * 128 * (L.H // L.K) * per_row_call
    assert f["token"] > 2.0 * T * W  # E_φ once, plus the token's first-layer product
    paper = tmp_path / "paper.onnx"
    X.export_predictor(_trained_like(S, use_token=False), paper)
    assert predictor_flops(paper, 128, 4)["per_candidate"] > 0


def test_export_can_keep_the_papers_form_for_comparison(tmp_path):
    m, path = _trained_like(L.VEHICLE.dim), tmp_path / "p.onnx"
    assert X.export_predictor(m, path, inference_form=False) <= X.PARITY_TOL
    names = {i.name for i in onnx.load(str(path)).graph.initializer}
    assert "f_nom.0.weight" in names and "w1_nom" not in names


def test_torch_twin_runs_the_gru_ahead_over_a_prepared_prefix(tmp_path):
    """As OnnxPredictor.prepare_history: the GRU over the rows a coming history begins with, then
    over the rest, gives the whole module's states; a history that begins otherwise computes its
    token whole; without history_prefix nothing is prepared."""
    S = L.VEHICLE.dim
    m, path = _trained_like(S), tmp_path / "p.onnx"
    X.export_predictor(m, path)
    twin = predictor_from_onnx(path)
    state, history, actions = (a.numpy() for a in _inputs(m, S, 5))
    nxt = np.concatenate([history[0, L.K:], history[0, :L.K] + 0.05])  # K steps on
    calls = []
    bias = twin.residual_bias
    twin.residual_bias = lambda h: (calls.append(1), bias(h))[1]
    p = TorchPredictor(twin)
    assert p.prepare_history(history[0, L.K:])
    got = p.imagine(state[0], nxt, actions)
    assert calls == []  # not the whole token part
    with torch.no_grad():
        want = twin.rollout(torch.from_numpy(state), torch.from_numpy(actions), bias(torch.from_numpy(nxt[None])))
    assert np.max(np.abs(got - want.numpy())) <= 1e-6
    p.imagine(state[0], history[0], actions)  # begins otherwise
    assert calls == [1]
    assert not TorchPredictor(twin, history_prefix=False).prepare_history(history[0, L.K:])
