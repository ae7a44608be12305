"""benchmarks.latency_ab: the run order swaps every pair, the summary pairs the runs, a bad commit is
refused before anything runs (the benches themselves are the bench's own tests)."""

from __future__ import annotations

import pytest

from benchmarks.latency_ab import main, order, summarize, table


def test_the_two_trees_alternate_and_swap_every_pair():
    assert order(3) == [(0, "base"), (0, "head"), (1, "head"), (1, "base"), (2, "base"), (2, "head")]


def test_the_summary_gives_the_median_change_and_the_pairs_that_got_faster():
    def doc(*p50):
        return {"workloads": {"pulse_decision": {"p50_ms": p50[0]}, "cruise_decision": {"p50_ms": p50[1]}}}

    runs = {"base": [doc(6.0, 7.0), doc(6.5, 7.5), doc(7.0, 8.0)],
            "head": [doc(5.5, 7.2), doc(6.6, 7.1), doc(6.0, 8.3)]}
    s = summarize(runs)
    assert s["pulse_decision"]["median_change_ms"] == pytest.approx(-0.5)
    assert s["pulse_decision"]["head_faster"] == 2 and s["pulse_decision"]["pairs"] == 3
    assert s["cruise_decision"]["median_change_ms"] == pytest.approx(0.2)
    assert s["cruise_decision"]["head_faster"] == 1
    text = table(s, "abc1234")
    assert "abc1234" in text and "6.00->5.50" in text and "faster in 2/3" in text


def test_a_revision_that_is_not_a_commit_is_refused():
    with pytest.raises(SystemExit, match="not a commit"):
        main(["no-such-revision-xyz", "--pairs", "1"])
    with pytest.raises(SystemExit, match="pairs"):
        main(["HEAD", "--pairs", "0"])
