"""benchmarks/train_step: one predictor training step timed in float32 and in bfloat16."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("torch")


def test_both_precisions_are_timed_and_written(tmp_path, capsys):
    from benchmarks.train_step import main

    out = tmp_path / "t.json"
    assert main(["--width", "16", "--token-dim", "4", "--batch", "8", "--steps", "3", "--warmup", "1",
                 "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    ms = res["ms_per_step"]
    assert set(ms) == {"float32", "bfloat16"} and all(v > 0 for v in ms.values())
    assert res["bfloat16_speedup"] == pytest.approx(ms["float32"] / ms["bfloat16"])
    assert isinstance(res["bfloat16_is_fast"], bool) and res["steps"] == 3 and res["machine"]
    assert "bfloat16" in capsys.readouterr().out


def test_a_step_changes_the_network_in_either_precision():
    import torch

    from benchmarks.train_step import step_function

    for precision in ("float32", "bfloat16"):
        step, model = step_function(precision, 35, 4, 16, 4)
        before = [p.detach().clone() for p in model.parameters()]
        step()
        assert any(not torch.equal(a, b) for a, b in zip(before, model.parameters()))
        assert all(p.dtype == torch.float32 for p in model.parameters())
