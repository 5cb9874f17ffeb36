"""``python -m benchmarks.ab``: its options and its one-copy measurement (no timing asserted)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from benchmarks import ab

ROOT = Path(__file__).resolve().parent.parent


def test_one_and_compile_cannot_be_asked_together(capsys):
    with pytest.raises(SystemExit) as exc:
        ab.main(["--base", "HEAD", "--one", "--compile"])
    assert exc.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_the_one_copy_measurement_runs_in_a_tree_and_reports_positive_rates():
    # The measuring code as ab passes it to each tree's process (warm caches: the suite's).
    got = ab._run(ROOT, ab._ONE, fresh_caches=False)
    assert set(got) == {"simulate 10 s, Never (runs/s)", "simulate 10 s, Event(0.4) (runs/s)",
                        "simulate 10 s, Dynamic(0.02,0.5,1,2,0.5,0.1) (runs/s)",
                        "env step, one copy (steps/s)",
                        "env step, one copy, the dynamic rule natively (steps/s)"}  # fmt: skip
    assert all(math.isfinite(v) and v > 0 for v in got.values())


def test_the_shipped_ceiling_patches_still_apply_to_the_kernel():
    # A patch that no longer applies would make `ab --patch` fail at once, with git's reason;
    # this says which one before anyone waits for a worktree.
    import subprocess

    patches = sorted((ROOT / "benchmarks" / "patches").glob("*.patch"))
    assert patches
    for p in patches:
        done = subprocess.run(["git", "-C", str(ROOT), "apply", "--check", str(p)],
                              capture_output=True, text=True)  # fmt: skip
        assert done.returncode == 0, (p.name, done.stderr)
