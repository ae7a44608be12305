"""The bundle loader refuses every kind of corruption and names the difference (issue 4)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from aquawam_edge import bundle as B
from aquawam_edge import layout as L
from aquawam_edge.errors import BundleMismatchError
from tests.fakes.tiny_bundle import copy_bundle, read_manifest, write_manifest, write_tiny_bundle


@pytest.fixture(scope="module")
def tiny_bundle(tmp_path_factory) -> Path:
    pytest.importorskip("torch")
    return write_tiny_bundle(tmp_path_factory.mktemp("bundles") / "tiny", fp16=True)


@pytest.fixture()
def copy(tiny_bundle, tmp_path) -> Path:
    return copy_bundle(tiny_bundle, tmp_path)


_manifest, _write_manifest = read_manifest, write_manifest


def _refused(path: Path) -> str:
    with pytest.raises(BundleMismatchError) as info:
        B.load_bundle(path)
    return str(info.value)


def test_random_tiny_bundle_round_trips(copy):
    b = B.load_bundle(copy)
    assert b.model_path("predictor", L.VEHICLE.dim).name == "predictor_19.onnx"
    assert b.model_path("predictor", L.FULL.dim, "float16").name == "predictor_35_fp16.onnx"
    assert b.candidates.shape == (8, L.H, L.COMMAND_DIM) and b.candidates.dtype == np.float32
    assert b.manifest["layouts"]["full"] == L.FULL.to_dict()


def test_flipped_byte_is_refused_with_both_hashes(copy):
    p = copy / "predictor_19.onnx"
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))
    msg = _refused(copy)
    assert "predictor_19.onnx sha256: expected" in msg and _manifest(copy)["files"]["predictor_19.onnx"]["sha256"] in msg


def test_wrong_state_layout_names_the_channel(copy):
    m = _manifest(copy)
    m["layouts"]["vehicle"]["channels"][9]["name"] = "depth_ft"
    _write_manifest(copy, m)
    msg = _refused(copy)
    assert "state layout 'vehicle' channel 9" in msg and "depth_ft" in msg and "depth_m" in msg


def test_wrong_state_dim_and_timing_are_named(copy):
    m = _manifest(copy)
    m["layouts"]["full"] = {"dim": 34, "channels": m["layouts"]["full"]["channels"][:34]}
    m["dt_s"], m["H"] = 0.05, 40
    _write_manifest(copy, m)
    msg = _refused(copy)
    assert "expected dim 35, found 34" in msg and "dt_s: expected 0.1, found 0.05" in msg and "H: expected 20, found 40" in msg


def test_wrong_command_layout_is_refused(copy):
    m = _manifest(copy)
    m["command_layout"]["high"][0] = 2.0
    _write_manifest(copy, m)
    assert "command layout high" in _refused(copy)


def test_missing_file_is_named(copy):
    (copy / "estimator.onnx").unlink()
    assert "estimator.onnx: listed in the manifest, found no such file" in _refused(copy)


def test_missing_role_is_named(copy):
    m = _manifest(copy)
    del m["files"]["outcome.onnx"]
    _write_manifest(copy, m)
    assert "expected a float32 outcome (state_dim 35), found none" in _refused(copy)


def test_missing_manifest_and_wrong_format_version(copy):
    m = _manifest(copy)
    m["format_version"] = 99
    _write_manifest(copy, m)
    assert f"format_version: expected {B.FORMAT_VERSION}, found 99" in _refused(copy)
    (copy / B.MANIFEST).unlink()
    assert "manifest.json: expected a file" in _refused(copy)


def _set_opset(copy: Path, name: str, opset: int) -> None:
    onnx = pytest.importorskip("onnx")
    path = copy / name
    model = onnx.load(str(path))
    for op in model.opset_import:
        if op.domain in ("", "ai.onnx"):
            op.version = opset
    onnx.save(model, str(path))
    m = _manifest(copy)
    m["files"][name].update(sha256=B.sha256_file(path), opset=opset)
    _write_manifest(copy, m)


def test_opset_below_the_minimum_is_refused(copy):
    _set_opset(copy, "outcome.onnx", 16)
    assert f"outcome.onnx opset: expected >= {B.MIN_OPSET}, found 16" in _refused(copy)


def test_opset_the_runtime_cannot_run_is_refused(copy):
    _set_opset(copy, "outcome.onnx", 99)
    msg = _refused(copy)
    assert "outcome.onnx: onnxruntime" in msg and "cannot run it (opset 99)" in msg


def test_manifest_opset_must_equal_the_file(copy):
    m = _manifest(copy)
    m["files"]["estimator.onnx"]["opset"] = 18
    _write_manifest(copy, m)
    assert "estimator.onnx opset: manifest says 18, file has 20" in _refused(copy)


def test_metadata_must_match_the_manifest(copy):
    m = _manifest(copy)
    m["files"]["predictor_19.onnx"]["state_dim"] = 35  # the graph's metadata says 19
    _write_manifest(copy, m)
    assert "predictor_19.onnx metadata_props['state_dim']: expected '35', found '19'" in _refused(copy)


def test_corrupt_candidates_are_refused(copy):
    np.savez(copy / "candidates.npz", candidates=np.zeros((4, 10, 13), np.float64))
    m = _manifest(copy)
    m["files"]["candidates.npz"]["sha256"] = B.sha256_file(copy / "candidates.npz")
    _write_manifest(copy, m)
    assert "expected float32 [N, 20, 13], found float64 [4, 10, 13]" in _refused(copy)


def test_header_reader_matches_onnx(copy):
    onnx = pytest.importorskip("onnx")
    data = (copy / "predictor_35.onnx").read_bytes()
    opsets, meta = B.read_onnx_header(data)
    model = onnx.load_from_string(data)
    assert opsets == {o.domain: o.version for o in model.opset_import}
    assert meta == {p.key: p.value for p in model.metadata_props}
    assert meta == B.contract_metadata("predictor", 35, "float32")


def test_check_bundle_cli_exit_codes(copy):
    cmd = [sys.executable, "-m", "aquawam_edge.cli", "check-bundle", str(copy), "--json"]
    ok = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["ok"] is True
    (copy / "predictor_35_fp16.onnx").unlink()
    bad = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1
    assert json.loads(bad.stdout)["differences"] == ["predictor_35_fp16.onnx: listed in the manifest, found no such file"]


def test_runtime_modules_do_not_import_torch_or_onnx():
    code = ("import sys, aquawam_edge.bundle, aquawam_edge.check_bundle, aquawam_edge.errors; "
            "bad = {'torch', 'onnx'} & set(sys.modules); assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_a_graph_of_an_unknown_role_is_still_hashed_and_opened(copy):
    m = _manifest(copy)
    m["files"]["predictor_19_fp16.onnx"]["state_dim"] = 34
    _write_manifest(copy, m)
    assert "predictor_19_fp16.onnx state_dim: expected 19 or 35, found 34" in _refused(copy)
    assert B.io_contract("perception_nav", None) is None
