"""Smoke test of ``python -m benchmarks.memory`` (issue 8) on a tiny run.

No timing and no memory figure is asserted (the long run is a benchmark, not a test): only
that both runs go through resets, sample their checkpoints and write finite numbers.
"""

from __future__ import annotations

import json
import math

import pytest

from benchmarks import memory


def _finite(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def test_least_squares_slope():
    assert memory.least_squares_slope([0, 1, 2, 3], [5, 7, 9, 11]) == pytest.approx(2.0)
    assert memory.least_squares_slope([1], [1]) is None
    assert memory.least_squares_slope([2, 2], [1, 3]) is None


def test_rss_is_positive():
    assert memory.rss_bytes() > 0
    assert memory.peak_rss_bytes() >= memory.rss_bytes() // 2


def test_tiny_run_writes_both_runs(tmp_path):
    rc = memory.main(["--steps", "480", "--warmup", "40", "--checkpoints", "4", "--num-envs", "4",
                      "--trace-steps", "60", "--out", str(tmp_path)])  # fmt: skip
    assert rc == 0
    report = json.loads((tmp_path / "memory.json").read_text())
    assert (tmp_path / "memory.md").read_text().startswith("# navenv memory over long runs")
    assert [r["run"] for r in report["runs"]] == ["pettingzoo", "batched"]
    for r in report["runs"]:
        s = r["summary"]
        assert len(r["samples"]) == 5, r["run"]
        assert r["samples"][-1]["step"] == r["steps"]
        for key in ("rss_start", "rss_end", "rss_max", "steps_per_s",
                    "rss_slope_second_half_per_1000_steps"):  # fmt: skip
            assert _finite(s[key]), (r["run"], key)
        assert s["verdict"] in ("flat", "GROWTH")
        assert r["trace"] is not None and _finite(r["trace"]["growth_per_1000_steps"])
        assert r["episodes"] == r["episodes_truncated"] + r["episodes_terminated"]
    pz, batched = report["runs"]
    # 480 steps of 200-step episodes (or shorter when a random episode diverges): >= 2 resets.
    assert pz["steps"] == 480 and pz["episodes"] >= 2
    # 120 calls of 4 copies after a warm-up of one episode and a bit: every copy ends once.
    assert batched["steps"] == 480 and batched["calls"] == 120
    assert batched["episodes_incl_warmup_and_trace"] >= 4
