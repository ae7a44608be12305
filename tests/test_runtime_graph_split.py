"""The predictor cut at its token (graph_split.py): the same states as the whole graph, bit for bit,
the token recomputed only when the history changes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from aquawam_edge.graph_split import split_at_history
from aquawam_edge.layout import FULL, VEHICLE, H, K
from aquawam_edge.sessions import SessionConfig

CPU_ONLY = SessionConfig(providers=("CPUExecutionProvider",), warmup_runs=1, global_thread_pool=False,
                         intra_op_threads=1)


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory) -> Path:
    pytest.importorskip("torch")
    from export.random_bundle import random_bundle

    out = tmp_path_factory.mktemp("split") / "tiny"
    random_bundle(out, seed=0, width=16, token_dim=4, fp16=False)
    return out


@pytest.mark.parametrize("s", [VEHICLE.dim, FULL.dim])
def test_split_predictor_gives_the_whole_graphs_states(bundle_dir, s):
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import networks_from_bundle

    bundle = load_bundle(bundle_dir)
    split = networks_from_bundle(bundle, CPU_ONLY, max_batch=64, warmup_batch=8)
    whole = networks_from_bundle(bundle, CPU_ONLY, max_batch=64, warmup_batch=8, token_split=False)
    a, b = (split.vehicle, whole.vehicle) if s == VEHICLE.dim else (split.full, whole.full)
    assert a.token_split is not None and b.token_split is None
    rng = np.random.default_rng(0)
    state = rng.standard_normal(s).astype(np.float32)
    for _ in range(3):  # a new history each time, then the same history again at another batch
        hist = (0.1 * rng.standard_normal((16, s + 13))).astype(np.float32)
        for n in (64, 5):
            acts = rng.uniform(-1, 1, (n, H, 13)).astype(np.float32)
            np.testing.assert_array_equal(a.imagine(state, hist, acts), b.imagine(state, hist, acts))


def test_token_is_recomputed_when_the_history_changes_in_place(bundle_dir):
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import networks_from_bundle

    nets = networks_from_bundle(load_bundle(bundle_dir), CPU_ONLY, max_batch=8, warmup_batch=8)
    whole = networks_from_bundle(load_bundle(bundle_dir), CPU_ONLY, max_batch=8, warmup_batch=8, token_split=False)
    rng = np.random.default_rng(1)
    state = rng.standard_normal(VEHICLE.dim).astype(np.float32)
    hist = (0.1 * rng.standard_normal((16, VEHICLE.dim + 13))).astype(np.float32)
    acts = rng.uniform(-1, 1, (8, H, 13)).astype(np.float32)
    first = nets.vehicle.imagine(state, hist, acts).copy()
    hist[3] += 5.0  # the planner reuses its history buffer: same object, new content (a change large
    # enough to move this tiny random network's token beyond float32 rounding)
    second = nets.vehicle.imagine(state, hist, acts)
    np.testing.assert_array_equal(second, whole.vehicle.imagine(state, hist, acts))
    assert not np.array_equal(first, second)


def test_a_graph_of_the_history_alone_has_no_cut(bundle_dir):
    assert split_at_history((bundle_dir / "estimator.onnx").read_bytes()) is None
    assert split_at_history((bundle_dir / "outcome.onnx").read_bytes()) is None  # no history input
    cut = split_at_history((bundle_dir / "predictor_19.onnx").read_bytes())
    assert cut is not None and len(cut.frontier) == 1


@pytest.mark.parametrize("token_split", [True, False])
def test_sharded_imagine_gives_the_unsharded_states(bundle_dir, token_split):
    """Batch shards on worker threads (OnnxPredictor shards): the same states bit for bit, any batch."""
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import networks_from_bundle

    bundle = load_bundle(bundle_dir)
    one = networks_from_bundle(bundle, CPU_ONLY, max_batch=64, warmup_batch=8, token_split=token_split, shards=1)
    three = networks_from_bundle(bundle, CPU_ONLY, max_batch=64, warmup_batch=8, token_split=token_split, shards=3)
    assert three.full.shards == 3 and one.full.shards == 1
    three.full.min_shard = 4
    rng = np.random.default_rng(2)
    state = rng.standard_normal(FULL.dim).astype(np.float32)
    hist = (0.1 * rng.standard_normal((16, FULL.dim + 13))).astype(np.float32)
    for n in (64, 13, 7, 1):  # three parts, three uneven parts, one part (too few rows), one row
        acts = rng.uniform(-1, 1, (n, H, 13)).astype(np.float32)
        np.testing.assert_array_equal(three.full.imagine(state, hist, acts), one.full.imagine(state, hist, acts))
    three.full.close()
    acts = rng.uniform(-1, 1, (64, H, 13)).astype(np.float32)
    np.testing.assert_array_equal(three.full.imagine(state, hist, acts), one.full.imagine(state, hist, acts))


def test_actions_of_any_dtype_or_layout_give_the_states_of_float32_ones(bundle_dir):
    """C-contiguous float32 actions are bound as they are, others copied into the predictor's own
    buffer first: the states are the same either way, and the caller's array is left as it was."""
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import networks_from_bundle

    p = networks_from_bundle(load_bundle(bundle_dir), CPU_ONLY, max_batch=64, warmup_batch=8, shards=2).full
    p.min_shard = 4
    rng = np.random.default_rng(3)
    state = rng.standard_normal(FULL.dim).astype(np.float32)
    hist = (0.1 * rng.standard_normal((16, FULL.dim + 13))).astype(np.float32)
    acts = rng.uniform(-1, 1, (40, H, 13)).astype(np.float32)
    kept = acts.copy()
    want = p.imagine(state, hist, acts).copy()
    np.testing.assert_array_equal(acts, kept)
    wide = np.zeros((40, H, 26), np.float32)
    wide[:, :, ::2] = acts  # a strided view
    for other in (acts.astype(np.float64), np.asfortranarray(acts), wide[:, :, ::2]):
        np.testing.assert_array_equal(p.imagine(state, hist, other), want)
    p.close()


def test_the_cut_follows_the_parts_speeds_and_never_leaves_a_sliver(bundle_dir):
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import networks_from_bundle

    p = networks_from_bundle(load_bundle(bundle_dir), CPU_ONLY, max_batch=128, warmup_batch=8, shards=2).vehicle
    assert p.cut(128) == [0, 64, 128] and p.cut(101) == [0, 50, 101]
    p.part_speed[:] = (1.0, 0.5)  # the worker's part runs at half the caller's speed
    assert p.cut(128) == [0, 85, 128]
    p.part_speed[:] = (1.0, 0.01)
    assert p.cut(128) == [0, 128 - p.min_shard // 2, 128]
    assert p.cut(20) == [0, 20]  # under two parts of min_shard rows: one part
    p.close()


def test_a_slow_part_gets_fewer_rows_and_the_states_stay_the_same(bundle_dir):
    """The cut moves toward the caller when the worker's part ends late (a core that woke late);
    however it moves, every candidate's states are the unsharded ones, bit for bit."""
    import time

    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import networks_from_bundle

    bundle = load_bundle(bundle_dir)
    one = networks_from_bundle(bundle, CPU_ONLY, max_batch=64, warmup_batch=8, shards=1).full
    p = networks_from_bundle(bundle, CPU_ONLY, max_batch=64, warmup_batch=8, shards=2).full
    p.min_shard = 4
    p.part_speed[:] = 1.0  # whatever the warm-up runs measured
    worker = p._workers[0]
    start = worker.start
    worker.start = lambda fn: start(lambda: (time.sleep(0.02), fn()))
    rng = np.random.default_rng(5)
    state = rng.standard_normal(FULL.dim).astype(np.float32)
    hist = (0.1 * rng.standard_normal((16, FULL.dim + 13))).astype(np.float32)
    cuts = []
    for _ in range(6):
        acts = rng.uniform(-1, 1, (64, H, 13)).astype(np.float32)
        cuts.append(p.cut(64)[1])
        np.testing.assert_array_equal(p.imagine(state, hist, acts), one.imagine(state, hist, acts))
    assert cuts[0] == 32 and cuts == sorted(cuts) and cuts[-1] > 40
    assert p.part_speed[1] < 0.6
    p.balance_rate = 0.0  # off: the cut stays where it is
    before = p.cut(64)
    p.imagine(state, hist, acts)
    assert p.cut(64) == before
    p.close()


def test_a_shard_workers_error_reaches_the_caller():
    from aquawam_edge.imagination import ShardWorker

    w = ShardWorker("test-shard")

    def boom():
        raise ValueError("shard failed")

    w.start(boom)
    with pytest.raises(ValueError, match="shard failed"):
        w.join()
    seen = []
    w.start(lambda: seen.append(1))
    w.join()
    assert seen == [1]
    w.close()
    with pytest.raises(RuntimeError, match="closed"):
        w.start(lambda: None)


# --- the token part cut again at its GRU (split_at_gru, OnnxPredictor.prepare_history) -----------

def _nets(bundle_dir, **kw):
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import networks_from_bundle

    return networks_from_bundle(load_bundle(bundle_dir), CPU_ONLY, **{"max_batch": 16, "warmup_batch": 8, **kw})


def test_the_token_part_cuts_at_its_gru_and_other_graphs_do_not(bundle_dir):
    from aquawam_edge.graph_split import split_at_gru

    for dim in (VEHICLE.dim, FULL.dim):
        token = split_at_history((bundle_dir / f"predictor_{dim}.onnx").read_bytes()).token_model
        cut = split_at_gru(token)
        assert cut is not None and cut.hidden == 16 and cut.state_in != cut.state_out
    assert split_at_gru((bundle_dir / "outcome.onnx").read_bytes()) is None  # no history input
    assert split_at_gru((bundle_dir / "estimator.onnx").read_bytes()) is None  # three GRUs, one per head


@pytest.mark.parametrize("n", [1, 11, 15])
def test_a_token_from_a_prepared_prefix_gives_the_whole_graphs_states(bundle_dir, n):
    """The next decision's history begins with rows already seen: the GRU over them run ahead,
    then over the rest, gives the token of all 16 rows, so the same states bit for bit."""
    nets, whole = _nets(bundle_dir), _nets(bundle_dir, token_split=False)
    for a, b in ((nets.vehicle, whole.vehicle), (nets.full, whole.full)):
        assert a.gru_split is not None
        s = a.state_dim
        rng = np.random.default_rng(n)
        rows = (0.3 * rng.standard_normal((16 + n, s + 13))).astype(np.float32)
        state = rows[-1, :s].copy()
        acts = rng.uniform(-1, 1, (12, H, 13)).astype(np.float32)
        a.imagine(state, rows[:16], acts)  # the decision before: its token whole
        assert a.prepare_history(rows[n:16])  # the 16 − n rows the next history, n steps on, shares
        runs = dict(a.token_runs)
        got = a.imagine(state, rows[n:], acts).copy()
        assert a.token_runs == {**runs, "rest": runs["rest"] + 1}
        np.testing.assert_array_equal(got, b.imagine(state, rows[n:], acts))


def test_a_history_that_begins_otherwise_computes_its_token_whole(bundle_dir):
    nets, whole = _nets(bundle_dir), _nets(bundle_dir, token_split=False)
    a, b = nets.vehicle, whole.vehicle
    rng = np.random.default_rng(3)
    hist = (0.3 * rng.standard_normal((16, VEHICLE.dim + 13))).astype(np.float32)
    state, acts = hist[-1, :VEHICLE.dim].copy(), rng.uniform(-1, 1, (8, H, 13)).astype(np.float32)
    assert a.prepare_history(hist[5:])
    other = hist.copy()
    other[2, 0] += 1e-3  # one number of the rows prepared differs
    runs = dict(a.token_runs)
    np.testing.assert_array_equal(a.imagine(state, other, acts), b.imagine(state, other, acts))
    assert a.token_runs == {**runs, "whole": runs["whole"] + 1}
    with pytest.raises(ValueError, match="rows"):
        a.prepare_history(hist)  # all 16 rows: nothing is left for the decision to run
    with pytest.raises(ValueError, match="rows"):
        a.prepare_history(hist[5:, :10])


def test_a_gru_cut_that_does_not_give_the_token_is_not_used(bundle_dir, tmp_path):
    """use_gru_split checks the cut on numbers: a cut of another network's token part (here another
    seed's) gives other tokens and is refused, and the predictor goes on computing tokens whole."""
    from aquawam_edge.imagination import gru_split_sessions
    from export.random_bundle import random_bundle

    random_bundle(tmp_path / "other", seed=1, width=16, token_dim=4, fp16=False)
    token = split_at_history((tmp_path / "other" / "predictor_19.onnx").read_bytes()).token_model
    wrong = gru_split_sessions(token, CPU_ONLY, "other")
    pred = _nets(bundle_dir, history_prefix=False).vehicle
    assert pred.gru_split is None and not pred.prepare_history(np.zeros((11, VEHICLE.dim + 13), np.float32))
    assert pred.use_gru_split(wrong) is False and pred.gru_split is None


def test_decisions_k_steps_apart_take_their_tokens_from_the_prepared_prefix(bundle_dir):
    """Planner.prepare after each decision runs the GRU over the rows the next decision's history,
    K steps on, begins with: every later decision computes its token from there, and decides as a
    planner that computes every token whole."""
    from benchmarks.latency import rolling_histories, scene

    for visible, mode in ((False, "cruise"), (True, "pulse")):
        observations = rolling_histories(scene(visible), n=4)
        nets, whole = _nets(bundle_dir, max_batch=128), _nets(bundle_dir, max_batch=128, history_prefix=False)
        a, b = nets.planner(), whole.planner()
        pred = nets.full if visible else nets.vehicle
        before = dict(pred.token_runs)  # the warm-up's
        for obs in observations:
            da, db = a.decide(obs), b.decide(obs)
            a.prepare(), b.prepare()
            assert da.mode == db.mode == mode
            np.testing.assert_array_equal(da.plan, db.plan)
            np.testing.assert_array_equal(da.future, db.future)
        assert pred.token_runs == {"whole": before["whole"] + 1, "rest": before["rest"] + len(observations) - 1,
                                   "ahead": 0}
        assert (whole.full if visible else whole.vehicle).token_runs["rest"] == 0


def test_a_token_computed_ahead_is_the_one_a_decision_on_that_history_uses(bundle_dir):
    """prepare_token computes a coming history's token (from the prepared prefix): an imagine() on
    that history uses it, counted once as ahead, and gives the whole graph's states bit for bit; an
    imagine() on another history computes its own."""
    nets, whole = _nets(bundle_dir), _nets(bundle_dir, token_split=False)
    for a, b in ((nets.vehicle, whole.vehicle), (nets.full, whole.full)):
        s = a.state_dim
        rng = np.random.default_rng(7)
        rows = (0.3 * rng.standard_normal((16 + K, s + 13))).astype(np.float32)
        state, acts = rows[-1, :s].copy(), rng.uniform(-1, 1, (12, H, 13)).astype(np.float32)
        a.imagine(state, rows[:16], acts)  # the decision before
        assert a.prepare_history(rows[K:16])
        runs = dict(a.token_runs)
        assert a.prepare_token(rows[K:])
        assert a.token_runs == {**runs, "rest": runs["rest"] + 1}
        got = a.imagine(state, rows[K:], acts).copy()
        a.imagine(state, rows[K:], acts)  # a second round on it: the same token, not ahead again
        assert a.token_runs == {**runs, "rest": runs["rest"] + 1, "ahead": runs["ahead"] + 1}
        np.testing.assert_array_equal(got, b.imagine(state, rows[K:], acts))

        other = rows[K:].copy()
        other[-1, 0] += 1e-3  # the last row not as foreseen (another command applied)
        assert a.prepare_token(rows[K:]) and a.token_runs["rest"] == runs["rest"] + 1  # already there
        np.testing.assert_array_equal(a.imagine(state, other, acts), b.imagine(state, other, acts))
        assert a.token_runs == {**runs, "rest": runs["rest"] + 2, "ahead": runs["ahead"] + 1}
        assert not b.prepare_token(rows[K:])  # no token split: nothing to compute ahead
        with pytest.raises(ValueError, match="history"):
            a.prepare_token(rows[K + 1:])


def test_decisions_whose_token_came_the_tick_before_decide_as_without(bundle_dir):
    """Planner.prepare_next with the next observation's history (the bridge's tick before it):
    every later decision finds its token computed, and decides as a planner that computes every
    token whole. Rows the decision would fill from its state (non-finite) are left to it; the
    vehicle predictor does not read the object's columns."""
    from benchmarks.latency import rolling_histories, scene

    for visible, mode in ((False, "cruise"), (True, "pulse")):
        observations = rolling_histories(scene(visible), n=4)
        nets, whole = _nets(bundle_dir, max_batch=128), _nets(bundle_dir, max_batch=128, token_split=False)
        a, b = nets.planner(), whole.planner()
        pred = nets.full if visible else nets.vehicle
        assert not a.prepare_next(observations[0].history)  # no decision yet: which predictor is not known
        before = dict(pred.token_runs)
        for obs, nxt in zip(observations, observations[1:] + [None]):
            da, db = a.decide(obs), b.decide(obs)
            assert da.mode == db.mode == mode
            np.testing.assert_array_equal(da.plan, db.plan)
            np.testing.assert_array_equal(da.future, db.future)
            a.prepare(), b.prepare()
            if nxt is not None:
                assert a.prepare_next(nxt.history)
        n = len(observations) - 1
        assert pred.token_runs == {"whole": before["whole"] + 1, "rest": before["rest"] + n, "ahead": n}
        unseen = observations[0].history.copy()
        unseen[:, FULL.object_pos] = np.nan
        assert a.prepare_next(unseen) is (not visible)
        lost = observations[0].history.copy()
        lost[3, FULL.velocity.start] = np.nan  # a row without the DVL: the decision fills it
        assert not a.prepare_next(lost)
        assert not a.prepare_next(lost[:, :20])


def test_a_token_part_whose_gru_cut_does_not_run_loads_without_it(bundle_dir):
    """A node before the GRU with the 16 rows fixed in it (here a Reshape to [1, 16, D]) leaves
    a cut that onnxruntime cannot run on 11 or 5 rows: the predictor is used as before, its tokens
    whole, and says why."""
    onnx = pytest.importorskip("onnx")
    from onnx import helper, numpy_helper

    from aquawam_edge.imagination import OnnxPredictor, token_split_sessions
    from aquawam_edge.sessions import create_session

    model = onnx.load(str(bundle_dir / "predictor_19.onnx"))
    width = VEHICLE.dim + 13
    model.graph.initializer.append(numpy_helper.from_array(np.array([1, 16, width], np.int64), "fixed_rows"))
    for node in model.graph.node:
        node.input[:] = ["history_fixed" if i == "history" else i for i in node.input]
    model.graph.node.insert(0, helper.make_node("Reshape", ["history", "fixed_rows"], ["history_fixed"]))
    data = model.SerializeToString()
    split = token_split_sessions(data, CPU_ONLY, "fixed")
    assert split is not None and split.gru is None and "does not run" in split.gru_note
    pred = OnnxPredictor(create_session(data, CPU_ONLY, name="fixed", warmup_free_dim=8), VEHICLE.dim, 8)
    pred.use_token_split(split, 1, 8)
    assert not pred.prepare_history(np.zeros((11, width), np.float32))


def test_decisions_are_the_same_whether_prepare_runs_between_them_or_not(bundle_dir):
    """The bridge calls prepare() between decisions, the in-process evaluation never does: with the
    rows prepared, the trim searched a decision ahead either way, both decide alike, bit for bit."""
    from benchmarks.latency import rolling_histories, scene

    for visible in (False, True):
        observations = rolling_histories(scene(visible), n=5)
        a = _nets(bundle_dir, max_batch=128).planner()
        b = _nets(bundle_dir, max_batch=128).planner()
        for obs in observations:
            da, db = a.decide(obs), b.decide(obs)
            a.prepare()
            assert da.mode == db.mode == ("pulse" if visible else "cruise")
            np.testing.assert_array_equal(da.plan, db.plan)
            np.testing.assert_array_equal(da.future, db.future)


def test_buffers_written_anew_are_read_anew_and_bound_once(bundle_dir):
    """An io binding refers to its buffers' memory, so each is bound once (OnnxPredictor._bind_input):
    the same actions array written anew, another state and another history give the states of a
    whole-graph predictor, and a call on buffers bound already binds nothing."""
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import networks_from_bundle

    bundle = load_bundle(bundle_dir)
    p = networks_from_bundle(bundle, CPU_ONLY, max_batch=64, warmup_batch=8, shards=2).full
    whole = networks_from_bundle(bundle, CPU_ONLY, max_batch=64, warmup_batch=8, token_split=False).full
    p.min_shard, p.balance_rate = 4, 0.0  # equal parts: the same cut every call
    binds = []
    for b in p._rollout_bindings:
        for name in ("bind_cpu_input", "bind_output"):
            fn = getattr(b, name)
            setattr(b, name, lambda *a, fn=fn, name=name: (binds.append(name), fn(*a))[1])
    rng = np.random.default_rng(7)
    acts = rng.uniform(-1, 1, (40, H, 13)).astype(np.float32)
    hist = (0.1 * rng.standard_normal((16, FULL.dim + 13))).astype(np.float32)
    for i in range(4):
        state = rng.standard_normal(FULL.dim).astype(np.float32)
        if i == 3:
            hist = (0.1 * rng.standard_normal((16, FULL.dim + 13))).astype(np.float32)
        acts[:] = rng.uniform(-1, 1, acts.shape)
        binds.clear()
        np.testing.assert_array_equal(p.imagine(state, hist, acts), whole.imagine(state, hist, acts))
        if i:
            assert binds == []  # the state, the token, the actions and the output: all bound already
    p.close()
