"""Smoke test of the benchmark suite: ``python -m benchmarks --quick`` runs and writes its files.

No timing is asserted here (timing belongs in ``python -m benchmarks``, never in a timed test):
only that every row ran and reported finite numbers.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ROW_NAMES = ("env_api", "core", "scale", "reference", "compile", "ppo", "torchrl", "plugins")
#: Entries that may be skipped with a reason instead of a number.
MAY_SKIP = {
    ("compile", "first call, cold cache (fresh NUMBA_CACHE_DIR)"),  # minutes: not in --quick
}


def _finite(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


@pytest.mark.slow
def test_quick_suite_writes_every_row_with_finite_numbers(tmp_path):
    out = tmp_path / "bench"
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks", "--quick", "--out", str(out)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800, check=False,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    report = json.loads((out / "latest.json").read_text())
    assert (out / "latest.md").read_text().startswith("# navenv benchmarks")
    assert (out / "scale.png").stat().st_size > 0
    assert report["quick"] is True
    assert report["rows_run"] == list(ROW_NAMES)
    for key in ("date", "cpu_count", "python", "numpy", "numba"):
        assert report["machine"][key], key
    for name in ROW_NAMES:
        row = report["rows"][name]
        assert "error" not in row, row.get("error")
        assert row["entries"], name
        for e in row["entries"]:
            if e.get("skipped"):
                ppo_missing = name == "ppo" and "train.vecenv not available" in e["skipped"]
                torchrl_missing = (name == "torchrl" and "torchrl not installed" in e["skipped"]
                                   and importlib.util.find_spec("torchrl") is None)
                assert (name, e["case"]) in MAY_SKIP or ppo_missing or torchrl_missing, e
                continue
            assert _finite(e["ours"]), e
            if e.get("peer"):
                assert _finite(e["peer_value"]) and _finite(e["ratio"]), e
            assert isinstance(e["passed"], bool), e
    scale = report["rows"]["scale"]["data"]["table"]
    assert {(r["graph"], r["N"]) for r in scale} == {
        (g, n) for g in ("ring", "grid", "random_geometric") for n in (100, 1000, 10000)
    }
    for r in scale:
        assert _finite(r["event"]["ns_per_agent_substep"]), r
        assert _finite(r["never"]["ns_per_agent_substep"]), r
    ref = report["rows"]["reference"]["data"]
    assert _finite(ref["max_abs_diff_navigator"]) and _finite(ref["max_abs_diff_real"])


def test_shared_cores_benchmark_times_both_and_finds_the_same_numbers(capsys):
    from benchmarks import shared_cores

    out = shared_cores.main(["--episodes", "1", "--pairs", "1"])
    assert out["bit_identical"] and out["policies"] > 100
    assert len(out["seconds"][False]) == len(out["seconds"][True]) == 1
    assert "the same bit for bit" in capsys.readouterr().out


def test_compile_times_splits_nested_compiles_into_own_time_and_spans():
    from types import SimpleNamespace

    from benchmarks.compile_times import _spans

    def ev(name, start):
        fn = SimpleNamespace(py_func=SimpleNamespace(__qualname__=name))
        return SimpleNamespace(is_start=start, data={"dispatcher": fn, "args": ("int64",)})

    # kernel [0, 10] calls a [1, 3] and then b [4, 8], which calls c [5, 6].
    buffer = [(100.0, ev("kernel", True)), (101.0, ev("a", True)), (103.0, ev("a", False)),
              (104.0, ev("b", True)), (105.0, ev("c", True)), (106.0, ev("c", False)),
              (108.0, ev("b", False)), (110.0, ev("kernel", False))]  # fmt: skip
    own, count, sigs, spans = _spans(buffer)
    assert own == {"kernel": 4.0, "a": 2.0, "b": 3.0, "c": 1.0}
    assert count == {"kernel": 1, "a": 1, "b": 1, "c": 1} and sigs["c"] == [["int64"]]
    assert [(s["function"], s["depth"], s["start_s"], s["end_s"]) for s in spans] == [
        ("kernel", 0, 0.0, 10.0), ("a", 1, 1.0, 3.0), ("b", 1, 4.0, 8.0), ("c", 2, 5.0, 6.0)]
