"""SessionConfig refuses values that would fail later or confusingly, and the TensorRT engine cache is
used whenever TensorRT is requested (keyed on a version that is known, never "none"), never otherwise."""

from __future__ import annotations

import ctypes
import importlib.metadata
import logging
import sys
import types

import pytest

from aquawam_edge import sessions as SS

TRT = (SS.TENSORRT, SS.CPU)


@pytest.fixture(autouse=True)
def _fresh_versions(monkeypatch, tmp_path):
    """No TensorRT cache or version from this machine: a home in tmp_path, no env overrides, the
    version look-ups' caches cleared before and after."""
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.delenv(SS.TRT_CACHE_ENV, raising=False)
    monkeypatch.delenv("AQUAWAM_TENSORRT_VERSION", raising=False)
    SS._tensorrt_module_version.cache_clear()
    SS._libnvinfer_version.cache_clear()
    yield
    SS._tensorrt_module_version.cache_clear()
    SS._libnvinfer_version.cache_clear()


def _no_tensorrt(monkeypatch) -> None:
    """No pip distribution, no Python module, no libnvinfer."""
    def no_dist(name):
        raise importlib.metadata.PackageNotFoundError(name)

    def no_lib(name, *args, **kwargs):
        raise OSError(f"{name}: cannot open shared object file")

    monkeypatch.setattr(importlib.metadata, "version", no_dist)
    monkeypatch.setitem(sys.modules, "tensorrt", None)  # import raises ImportError
    monkeypatch.setattr(ctypes, "CDLL", no_lib)


def _options(entries: list) -> dict:
    (name, options), cpu = entries
    assert name == SS.TENSORRT and cpu == SS.CPU
    return options


# --- 7: values that would fail later ------------------------------------------------------------

@pytest.mark.parametrize("overrides, named", [
    (dict(providers="CPUExecutionProvider"), "providers must be None .* got 'CPUExecutionProvider'"),
    (dict(providers=()), "providers must be None"),
    (dict(providers=(SS.CPU, 3)), "providers must be None"),
    (dict(intra_op_threads=1.5), "intra_op_threads must be an integer >= 0, got 1.5"),
    (dict(inter_op_threads=-1), "inter_op_threads must be an integer >= 0, got -1"),
    (dict(intra_op_threads=True), "intra_op_threads must be an integer >= 0, got True"),
    (dict(warmup_runs=True), "warmup_runs must be an integer >= 0, got True"),
    (dict(warmup_runs=2.0), "warmup_runs must be an integer >= 0, got 2.0"),
    (dict(global_thread_pool=1), "global_thread_pool must be True or False, got 1"),
    (dict(trt_fp16="yes"), "trt_fp16 must be True or False"),
    (dict(trt_cache_root=""), "trt_cache_root must be None or a folder"),
    (dict(optimization_level="max"), "optimization_level"),
])
def test_config_refuses_a_value_that_would_fail_later(overrides, named):
    with pytest.raises(ValueError, match=named):
        SS.SessionConfig(**overrides)


def test_config_takes_a_list_of_providers_as_a_tuple():
    assert SS.SessionConfig(providers=[SS.CPU]).providers == (SS.CPU,)


def test_no_warm_up_is_kept_for_the_sessions_that_only_check_a_graph():
    assert SS.CHECK_CONFIG.warmup_runs == SS.NO_WARMUP == 0
    assert SS.SessionConfig().warmup_runs >= 1


# --- 5: the engine cache whenever TensorRT is requested --------------------------------------------

def test_tensorrt_caches_engines_under_the_home_by_default(monkeypatch, tmp_path):
    monkeypatch.setenv("AQUAWAM_TENSORRT_VERSION", "10.3.0")
    options = _options(SS._provider_entries(TRT, SS.SessionConfig(), b"model"))
    cache = tmp_path / "home" / ".cache" / "aquawam" / "trt"
    assert options["trt_engine_cache_enable"] == "True" and options["trt_timing_cache_enable"] == "True"
    assert options["trt_engine_cache_path"] == options["trt_timing_cache_path"]
    assert str(cache) in options["trt_engine_cache_path"]
    assert [p.name for p in cache.iterdir()] == [options["trt_engine_cache_path"].rsplit("/", 1)[1]]


def test_the_cache_root_comes_from_the_config_then_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("AQUAWAM_TENSORRT_VERSION", "10.3.0")
    monkeypatch.setenv(SS.TRT_CACHE_ENV, str(tmp_path / "env"))
    options = _options(SS._provider_entries(TRT, SS.SessionConfig(), b"model"))
    assert options["trt_engine_cache_path"].startswith(str(tmp_path / "env"))
    options = _options(SS._provider_entries(TRT, SS.SessionConfig(trt_cache_root=str(tmp_path / "cfg")), b"model"))
    assert options["trt_engine_cache_path"].startswith(str(tmp_path / "cfg"))


def test_the_cache_key_holds_the_fp16_setting(monkeypatch):
    monkeypatch.setenv("AQUAWAM_TENSORRT_VERSION", "10.3.0")
    fp32 = _options(SS._provider_entries(TRT, SS.SessionConfig(), b"model"))
    fp16 = _options(SS._provider_entries(TRT, SS.SessionConfig(trt_fp16=True), b"model"))
    assert fp16["trt_fp16_enable"] == "True" and fp32["trt_fp16_enable"] == "False"
    assert fp16["trt_engine_cache_path"] != fp32["trt_engine_cache_path"]


def test_without_tensorrt_no_cache_folder_is_made(tmp_path):
    """CPU only (the machine these tests run on): a real session, and nothing under the home."""
    from tests.test_runtime_sessions import tiny_predictor

    config = SS.following_process(SS.SessionConfig(providers=(SS.CPU,), warmup_runs=1))  # as other tests left it
    assert SS._provider_entries((SS.CPU,), config, b"model") == [SS.CPU]
    SS.create_session(tiny_predictor(19)[0], config, warmup_dims={"B": 2})
    assert not (tmp_path / "home").exists()


def test_an_unknown_tensorrt_version_uses_no_cache_and_says_so(monkeypatch, tmp_path, caplog):
    _no_tensorrt(monkeypatch)
    with caplog.at_level(logging.WARNING, logger=SS.__name__):
        options = _options(SS._provider_entries(TRT, SS.SessionConfig(), b"model"))
    assert "trt_engine_cache_enable" not in options and "trt_engine_cache_path" not in options
    assert "TensorRT is requested but its version is unknown" in caplog.text
    assert not (tmp_path / "home").exists()


def test_a_cache_folder_that_cannot_be_made_uses_no_cache(monkeypatch, tmp_path, caplog):
    monkeypatch.setenv("AQUAWAM_TENSORRT_VERSION", "10.3.0")
    (tmp_path / "file").write_text("")
    with caplog.at_level(logging.WARNING, logger=SS.__name__):
        options = _options(SS._provider_entries(TRT, SS.SessionConfig(trt_cache_root=str(tmp_path / "file")), b"m"))
    assert "trt_engine_cache_path" not in options and "cannot be used" in caplog.text


# --- 6: TensorRT's version on a Jetson (JetPack, no pip metadata) -------------------------------------

def test_the_tensorrt_version_falls_back_to_its_python_module(monkeypatch):
    _no_tensorrt(monkeypatch)
    monkeypatch.setitem(sys.modules, "tensorrt", types.SimpleNamespace(__version__="8.6.2"))
    assert SS.runtime_versions()["tensorrt"] == "8.6.2"


class _FakeLib:
    """A ctypes.CDLL of libnvinfer: ``getInferLibVersion`` returns ``version``."""

    def __init__(self, version: int) -> None:
        self.getInferLibVersion = _Function(version)


class _Function:
    def __init__(self, value: int) -> None:
        self.value, self.restype, self.argtypes = value, None, None

    def __call__(self) -> int:
        return self.value


@pytest.mark.parametrize("raw, version", [(8602, "8.6.2"), (100300, "10.3.0"), (8502, "8.5.2")])
def test_the_tensorrt_version_falls_back_to_libnvinfer(monkeypatch, raw, version):
    _no_tensorrt(monkeypatch)
    monkeypatch.setattr(ctypes, "CDLL", lambda name, *a, **k: _FakeLib(raw))
    assert SS.runtime_versions()["tensorrt"] == version


def test_the_tensorrt_version_is_none_only_when_every_look_up_fails(monkeypatch):
    _no_tensorrt(monkeypatch)
    assert SS.tensorrt_version() is None and SS.runtime_versions()["tensorrt"] == "none"
    monkeypatch.setenv("AQUAWAM_TENSORRT_VERSION", "10.1.0")
    assert SS.runtime_versions()["tensorrt"] == "10.1.0"


def test_the_decisions_networks_refuse_sessions_without_warm_up():
    """warmup_runs=0 is for check sessions; the decisions' would raise NotReadyError at the first
    decision, so networks_from_bundle refuses it at start-up, before any session is made."""
    from aquawam_edge.imagination import networks_from_bundle

    class NoBundle:  # never read: the check comes first
        def model_bytes(self, *_a):
            raise AssertionError("a session was made")

    with pytest.raises(ValueError, match="warmup_runs must be >= 1"):
        networks_from_bundle(NoBundle(), SS.SessionConfig(providers=("CPUExecutionProvider",), warmup_runs=0))
