"""A bundle the runtime could misread is refused at load with a one-line reason, never a traceback: two
files of one role, an oversized or unhashed-yet-read file, a manifest nested too deep, unreadable or
linked, candidates labelled for another width or type, and listed paths that are not files."""

from __future__ import annotations

import os
import shutil
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from aquawam_edge import bundle as B
from aquawam_edge import layout as L
from aquawam_edge.errors import BundleError, BundleMismatchError
from tests.fakes.tiny_bundle import read_manifest, write_manifest
from tests.test_bundle_hardening import copy, tiny_bundle  # noqa: F401 — the same fixtures (pytest finds them by name)


def _refused(path: Path) -> str:
    with pytest.raises(BundleMismatchError) as info:
        B.load_bundle(path, open_sessions=False)
    return str(info.value)


def _check_bundle(path: Path, *extra: str) -> int:
    from aquawam_edge import cli

    return cli.main(["check-bundle", str(path), "--no-sessions", *extra])


def _list(copy: Path, name: str, like: str) -> None:
    """List ``name`` in the manifest with the entry of ``like``, hashed as it is."""
    m = read_manifest(copy)
    m["files"][name] = dict(m["files"][like], sha256=B.sha256_file(copy / name))
    write_manifest(copy, m)


# --- 1: two files of one role, width and type -----------------------------------------------------

def test_two_predictor_graphs_of_one_width_are_refused_naming_both(copy, capsys):
    shutil.copy(copy / "predictor_35.onnx", copy / "a_old_predictor.onnx")  # sorts first: it would have run
    _list(copy, "a_old_predictor.onnx", "predictor_35.onnx")
    msg = _refused(copy)
    assert ("files: expected one float32 predictor graph at state_dim 35, found 2: a_old_predictor.onnx, "
            "predictor_35.onnx") in msg
    assert _check_bundle(copy) == 1 and "a_old_predictor.onnx, predictor_35.onnx" in capsys.readouterr().err


def test_two_candidates_files_are_refused_naming_both(copy):
    np.savez(copy / "zz.npz", candidates=np.zeros((1, L.H, L.COMMAND_DIM), np.float32))
    _list(copy, "zz.npz", "candidates.npz")
    assert "files: expected one candidates file, found 2: candidates.npz, zz.npz" in _refused(copy)


def test_model_path_without_a_width_refuses_to_choose_between_two(copy):
    bundle = B.load_bundle(copy, open_sessions=False)
    with pytest.raises(BundleError, match="2 float32 predictor files .*give the state_dim"):
        bundle.model_path("predictor")
    assert bundle.model_path("outcome").name == "outcome.onnx"


# --- 2: files are hashed by streaming, capped in size, and read only once they match -----------------

def test_a_file_over_the_size_cap_is_refused_by_its_size(copy, monkeypatch, capsys):
    monkeypatch.setattr(B, "MAX_FILE_BYTES", 4096)
    size = (copy / "outcome.onnx").stat().st_size
    assert size > 4096
    msg = _refused(copy)
    assert f"outcome.onnx: expected at most 4096 bytes (0.0 MiB), found {size} bytes" in msg
    assert _check_bundle(copy) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and f"found {size} bytes" in err


def test_a_file_that_does_not_match_its_hash_is_never_held_in_memory(copy):
    with open(copy / "outcome.onnx", "wb") as fh:  # 64 MiB: read whole, it would be the peak
        fh.write(b"\0" * (64 << 20))
    tracemalloc.start()
    try:
        msg = _refused(copy)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert "outcome.onnx sha256: expected" in msg
    assert peak < 16 << 20, f"peak {peak >> 20} MiB while checking a 64 MiB file"


@pytest.mark.parametrize("error", [MemoryError(), OSError(5, "Input/output error")])
@pytest.mark.parametrize("as_json", [False, True])
def test_check_bundle_reports_an_unforeseen_memory_or_os_error_in_one_line(copy, monkeypatch, capsys, error,
                                                                           as_json):
    from aquawam_edge import check_bundle

    def fail(*args, **kwargs):
        raise error

    monkeypatch.setattr(check_bundle, "load_bundle", fail)
    assert _check_bundle(copy, *(["--json"] if as_json else [])) == 1
    out = capsys.readouterr()
    text = out.out if as_json else out.err
    assert "Traceback" not in text and type(error).__name__ in text
    if not as_json:
        assert len(text.strip().splitlines()) == 1


# --- 3, 4: the manifest --------------------------------------------------------------------------

def test_a_manifest_nested_too_deeply_is_refused_not_a_recursion_error(copy, capsys):
    (copy / B.MANIFEST).write_text("[" * 200000 + "]" * 200000)
    assert "manifest.json: expected JSON, found one nested too deeply to parse" in _refused(copy)
    assert _check_bundle(copy) == 1 and "Traceback" not in capsys.readouterr().err


def test_a_manifest_that_is_not_utf8_is_refused(copy):
    (copy / B.MANIFEST).write_bytes(b'{"format_version": "\xff"}')
    assert "manifest.json: expected UTF-8 JSON, found a parse error" in _refused(copy)


def test_an_unreadable_manifest_is_refused(copy, monkeypatch):
    def denied(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(Path, "read_text", denied)
    assert "manifest.json: expected a readable file, found an error: Permission denied" in _refused(copy)


def test_a_manifest_that_is_a_symbolic_link_is_refused_as_a_listed_file_is(copy, tmp_path):
    outside = tmp_path / "elsewhere.json"
    shutil.move(copy / B.MANIFEST, outside)
    (copy / B.MANIFEST).symlink_to(outside)
    assert f"manifest.json: expected a file in the bundle, found a symbolic link to {outside}" in _refused(copy)


def test_a_manifest_that_is_a_directory_says_so(copy):
    (copy / B.MANIFEST).unlink()
    (copy / B.MANIFEST).mkdir()
    assert "manifest.json: expected a file, found a directory" in _refused(copy)


# --- 8: the candidates are loaded from the bytes that were hashed -----------------------------------

def test_the_candidates_are_the_bytes_that_were_verified_not_the_file_again(copy, monkeypatch):
    with np.load(copy / "candidates.npz") as z:
        verified = z["candidates"]
    original = B._check_candidates

    def swap_then_check(f, *args):  # the file changes after its hash was checked
        np.savez(f.path, candidates=np.zeros((1, L.H, L.COMMAND_DIM), np.float32))
        return original(f, *args)

    monkeypatch.setattr(B, "_check_candidates", swap_then_check)
    np.testing.assert_array_equal(B.load_bundle(copy, open_sessions=False).candidates, verified)


# --- 9: a message names the field or the kind of file that is wrong ----------------------------------

@pytest.mark.parametrize("key, value, named", [
    ("state_dim", 19, "candidates.npz state_dim: expected null for the candidates, found 19"),
    ("dtype", "float64", "candidates.npz dtype: expected 'float32' for the candidates, found 'float64'"),
    ("opset", 17, "candidates.npz opset: expected null for the candidates, found 17"),
])
def test_a_mislabelled_candidates_entry_names_the_field(copy, key, value, named):
    m = read_manifest(copy)
    m["files"]["candidates.npz"][key] = value
    write_manifest(copy, m)
    msg = _refused(copy)
    assert named in msg
    assert "found none" not in msg


def test_a_missing_role_names_the_file_of_that_role_with_the_wrong_width(copy):
    m = read_manifest(copy)
    m["files"]["outcome.onnx"]["state_dim"] = 19
    write_manifest(copy, m)
    assert ("files: expected a float32 outcome (state_dim 35), found only outcome.onnx (state_dim 19, "
            "dtype 'float32')") in _refused(copy)


def test_a_listed_path_that_is_a_directory_says_so(copy):
    (copy / "outcome.onnx").unlink()
    (copy / "outcome.onnx").mkdir()
    assert "outcome.onnx: listed in the manifest, found a directory" in _refused(copy)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this platform")
def test_a_listed_path_that_is_a_fifo_says_so_and_is_not_opened(copy):
    (copy / "outcome.onnx").unlink()
    os.mkfifo(copy / "outcome.onnx")  # opening it would block until a writer comes
    assert "outcome.onnx: listed in the manifest, found a named pipe (FIFO)" in _refused(copy)


def test_a_missing_listed_file_still_says_no_such_file(copy):
    (copy / "outcome.onnx").unlink()
    assert "outcome.onnx: listed in the manifest, found no such file" in _refused(copy)


# --- the shipped bundle ----------------------------------------------------------------------------

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "aquawam-v1"


@pytest.mark.skipif(not (SHIPPED / B.MANIFEST).is_file(), reason="no shipped bundle in this checkout")
def test_the_shipped_bundle_still_loads():
    bundle = B.load_bundle(SHIPPED, open_sessions=False)
    assert bundle.model_path("predictor", L.FULL.dim).name == "predictor_35.onnx"
    assert bundle.candidates.shape[1:] == (L.H, L.COMMAND_DIM)
