"""The planner on a real (randomly initialised, tiny) exported bundle through onnxruntime sessions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from aquawam_edge.layout import COMMAND_HIGH, COMMAND_LOW, FULL, H, K
from aquawam_edge.planner import PlannerConfig
from aquawam_edge.sessions import SessionConfig
from fakes.runtime_fakes import ToyWorld, rest_state
from fakes.tiny_bundle import write_tiny_bundle


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory) -> Path:
    pytest.importorskip("torch")
    return write_tiny_bundle(tmp_path_factory.mktemp("bundles") / "tiny")


def test_planner_runs_on_the_bundle_networks(bundle_dir):
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import networks_from_bundle

    nets = networks_from_bundle(load_bundle(bundle_dir), SessionConfig(providers=("CPUExecutionProvider",),
                                                                            global_thread_pool=False))
    assert nets.vehicle.session.ready and nets.full.session.ready and len(nets.trust.velocity_scale_m_s) == 3
    p = nets.planner(PlannerConfig(reach_radius_m=0.12))
    assert p.config.trust == nets.trust and p.config.reach_radius_m == 0.12  # the bundle's trust, the rest kept
    assert p.vehicle is nets.vehicle and p.full is nets.full and p.estimator is nets.estimator
    s = rest_state()
    s[FULL.object_pos] = (0.05, 0.02, 0.03)
    w = ToyWorld(s)
    for obs, mode, dim in ((w.observe((0.2, 0.0, 0.0)), "cruise", 19),
                           (w.observe((0.2, 0.0, 0.0), dvl_valid=False), "cruise", 19),
                           (w.observe(object_visible=True), "pulse", 35)):
        d = p.decide(obs)
        assert d.mode == mode, d.reason
        assert d.future.shape == (H, dim) and np.isfinite(d.future).all()
        assert d.commands.shape == (K, 13) and (d.commands >= COMMAND_LOW).all() and (d.commands <= COMMAND_HIGH).all()
        if obs.dvl_valid is False:
            assert d.blind and d.timings.estimate_ms > 0
