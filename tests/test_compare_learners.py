"""``python -m train.compare_learners``: the same tuning for every learner (the learning rate
with the best training-episode return), the other seeds at it, and paired held-out numbers; a
second run reuses the finished runs. Tiny budgets: the numbers mean nothing."""

from __future__ import annotations

import importlib.util
import json

import pytest

pytest.importorskip("stable_baselines3")

from train import compare_learners as CL

LEARNERS = ["ppo", *(["ippo"] if importlib.util.find_spec("benchmarl") else [])]
ARGS = ["--learners", *LEARNERS, "--agent-steps", "3200", "--lrs", "3e-4", "3e-3", "--seeds",
        "0", "1", "--select-episodes", "3", "--episodes", "4"]  # fmt: skip


def test_protocol_tunes_alike_and_resumes(tmp_path):
    out = tmp_path / "cmp"
    summary = CL.main([*ARGS, "--out", str(out)])
    runs = summary["runs"]
    for learner in LEARNERS:
        mine = [r for r in runs if r["learner"] == learner]
        tuning = [r for r in mine if r["seed"] == 0]
        assert sorted(r["lr"] for r in tuning) == [3e-4, 3e-3]
        best = max(tuning, key=lambda r: r["select_return"])
        assert summary["chosen_lr"][learner] == best["lr"]
        finals = [r for r in mine if r["lr"] == best["lr"]]
        assert sorted(r["seed"] for r in finals) == [0, 1]
        assert len(mine) == 3  # two rates at seed 0, then seed 1 at the chosen one
        for r in finals:
            d = r["held_out"]["envelope_difference"]
            assert d["mean"] is not None or d["reason"]
        assert all("held_out" not in r for r in mine if r["lr"] != best["lr"])
        assert summary["learners"][learner]["seeds"] == [0, 1]
    saved = json.loads((out / "results.json").read_text())
    assert saved["chosen_lr"] == summary["chosen_lr"]
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")}
    again = CL.main([*ARGS, "--out", str(out)])  # every run finished: nothing trains again
    assert {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")} == stamps
    assert again["chosen_lr"] == summary["chosen_lr"]
    assert "| ppo |" in CL.format_table(again)


def test_bad_arguments_are_named(capsys):
    for bad, word in ((["--lrs", "0"], "--lrs"), (["--seeds", "1", "1"], "--seeds"),
                      (["--agent-steps", "0"], "--agent-steps")):  # fmt: skip
        with pytest.raises(SystemExit):
            CL.main(bad)
        assert word in capsys.readouterr().err
