"""The predictors at reduced precision (the bundle's fp16 variant, or TensorRT's fp16 engines): flown
only after each is checked against the bundle's fp32 graph on the CPU at start-up, and refused with
the difference named when it is too far from it (imagination.networks_from_bundle ``precision``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from aquawam_edge.errors import BundleError, PrecisionMismatchError
from aquawam_edge.layout import COMMAND_HIGH, COMMAND_LOW, FULL, H, K
from aquawam_edge.planner import PlannerConfig
from aquawam_edge.sessions import SessionConfig
from fakes.runtime_fakes import ToyWorld, rest_state
from fakes.tiny_bundle import write_tiny_bundle

CONFIG = SessionConfig(providers=("CPUExecutionProvider",), global_thread_pool=False)
#: The tiny bundle's networks are random, so its fp16 graphs err more than a trained one's (the
#: shipped bundle is checked at the runtime's own tolerance below).
TINY_TOL_M_S = 1e-2
SHIPPED = Path(__file__).resolve().parents[1] / "models" / "aquawam-v1"


@pytest.fixture(scope="module")
def bundles(tmp_path_factory) -> dict[str, Path]:
    pytest.importorskip("torch")
    tmp = tmp_path_factory.mktemp("bundles")
    return {"fp16": write_tiny_bundle(tmp / "fp16", fp16=True), "fp32": write_tiny_bundle(tmp / "fp32")}


def _networks(path: Path, **kw):
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import networks_from_bundle

    return networks_from_bundle(load_bundle(path), kw.pop("config", CONFIG), **kw)


def test_the_shipped_bundles_fp16_variant_passes_the_runtimes_check():
    from aquawam_edge.imagination import PRECISION_TOL_M_S

    if not (SHIPPED / "manifest.json").is_file():
        pytest.skip("no shipped bundle")
    nets = _networks(SHIPPED, precision="float16")
    assert set(nets.precision_error_m_s) == {19, 35}
    # fp16 rounding shows, well within the runtime's tolerance
    assert all(0.0 < e <= PRECISION_TOL_M_S / 5 for e in nets.precision_error_m_s.values()), nets.precision_error_m_s


def test_the_fp16_predictors_are_checked_against_the_fp32_graphs_and_then_decide(bundles):
    nets = _networks(bundles["fp16"], precision="float16", precision_tol_m_s=TINY_TOL_M_S)
    assert nets.precision == "float16"
    assert set(nets.precision_error_m_s) == {19, 35}
    assert all(0.0 < e <= TINY_TOL_M_S for e in nets.precision_error_m_s.values()), nets.precision_error_m_s
    s = rest_state()
    s[FULL.object_pos] = (0.05, 0.02, 0.03)
    w = ToyWorld(s)
    p = nets.planner(PlannerConfig(reach_radius_m=0.12))
    for obs, mode in ((w.observe((0.2, 0.0, 0.0)), "cruise"), (w.observe(object_visible=True), "pulse")):
        d = p.decide(obs)
        assert d.mode == mode, d.reason
        assert np.isfinite(d.future).all() and d.future.shape[0] == H
        assert d.commands.shape == (K, 13) and (d.commands >= COMMAND_LOW).all() and (d.commands <= COMMAND_HIGH).all()


def test_the_fp16_graphs_are_the_ones_that_run(bundles):
    """The float16 networks' predictions are not the fp32 ones bit for bit (the variant's own files run)."""
    from aquawam_edge.imagination import precision_probe

    n16 = _networks(bundles["fp16"], precision="float16", precision_tol_m_s=TINY_TOL_M_S)
    n32 = _networks(bundles["fp16"])
    assert n32.precision == "float32" and n32.precision_error_m_s is None  # fp32 on the CPU: nothing to check
    state, history, actions = precision_probe(19, n32.library)
    a = n16.vehicle.imagine(state, history, actions).copy()
    b = n32.vehicle.imagine(state, history, actions)
    assert not np.array_equal(a, b) and np.abs(a - b)[..., FULL.velocity].max() <= TINY_TOL_M_S


def test_a_reduced_precision_predictor_beyond_the_tolerance_stops_the_start_and_names_the_difference(bundles):
    with pytest.raises(PrecisionMismatchError) as e:
        _networks(bundles["fp16"], precision="float16", precision_tol_m_s=1e-9)
    assert e.value.name == "predictor_19" and e.value.error_m_s > 1e-9 and e.value.tolerance_m_s == 1e-9
    assert "differ from the fp32 graph's by up to" in str(e.value) and "allowed 1e-09 m/s" in str(e.value)


def test_tensorrt_fp16_is_checked_too(bundles):
    """trt_fp16 lets TensorRT lower any graph's precision, so it starts the same check (here on the CPU,
    where onnxruntime ignores it: the fp32 graphs against themselves, no difference at all)."""
    nets = _networks(bundles["fp32"], config=SessionConfig(providers=("CPUExecutionProvider",),
                                                            global_thread_pool=False, trt_fp16=True))
    assert nets.precision == "float32" and nets.precision_error_m_s == {19: 0.0, 35: 0.0}


def test_a_bundle_without_the_fp16_variant_and_an_unknown_precision_are_refused_by_name(bundles):
    with pytest.raises(BundleError, match="no float16 predictor graph"):
        _networks(bundles["fp32"], precision="float16")
    with pytest.raises(ValueError, match="precision must be one of"):
        _networks(bundles["fp32"], precision="int8")


def test_aquawam_run_offers_the_precisions_the_bundle_may_hold():
    import argparse

    from aquawam_edge.bundle import PRECISIONS
    from aquawam_edge.run_cli import add_arguments

    p = argparse.ArgumentParser()
    add_arguments(p)
    wp = ["--waypoint", "1,0,0"]
    assert p.parse_args([*wp, "--precision", "float16"]).precision == "float16"
    assert p.parse_args(wp).precision == "float32" and PRECISIONS == ("float32", "float16")
    with pytest.raises(SystemExit):
        p.parse_args([*wp, "--precision", "int8"])
