"""The README's first command, ``python -m train``, end to end on a tiny budget."""

from __future__ import annotations

import json


def test_main_job_trains_evaluates_and_writes_its_files(tmp_path):
    from train.main import main

    out = tmp_path / "main"
    main(["--timesteps", "2048", "--episodes", "2", "--out", str(out)])
    for name in ("pareto.png", "episode.png", "evaluation.json", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["timesteps"] >= 2048 and "learned" in summary
