"""``train.sweep --sample``: random search over Ray Tune's sample domains, drawn up front, so
the trials are the same in any order, on any cluster and after a resume."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("ray.tune")

from test_sweep import TINY, main_with_own_ray
from train import sweep as S


def _spec(**kw):
    return {**S._DEFAULTS, "timesteps": 256, "episodes": 2, **kw}


def test_sampled_trials_are_drawn_up_front_within_their_bounds():
    sample = S.parse_sample(["learning_rate=loguniform:1e-4:1e-3", "n_epochs=randint:1:4"])
    assert sample == {"learning_rate": ["loguniform", 1e-4, 1e-3], "n_epochs": ["randint", 1, 4]}
    spec = _spec(sample=sample, num_samples=3, seeds=[0, 1], grid={"gamma": [0.9, 0.99]})
    trials = S.trial_specs(spec)
    assert len(trials) == 2 * 3 * 2  # grid x samples x seeds
    for t in trials:
        assert 1e-4 <= t["ppo"]["learning_rate"] < 1e-3
        assert isinstance(t["ppo"]["n_epochs"], int) and 1 <= t["ppo"]["n_epochs"] < 4
        assert t["label"].startswith("sample=")
    draws = {(t["ppo"]["learning_rate"], t["ppo"]["n_epochs"]) for t in trials}
    assert len(draws) == 3  # the same 3 points for every grid value and seed
    assert [t["key"] for t in S.trial_specs(spec)] == [t["key"] for t in trials]
    other = S.trial_specs({**spec, "sample_seed": 1})
    assert {t["key"] for t in other}.isdisjoint({t["key"] for t in trials})
    # A seed's trials at one point form one group (aggregated over seeds).
    assert len({t["group"] for t in trials}) == 2 * 3


def test_bad_samples_are_named():
    cases = {
        "learning_rate=normal:0:1": "DIST one of",
        "learning_rate=loguniform:0:1": "0 < LO < HI",
        "learning_rate=uniform:1e-3:1e-4": "LO < HI",
        "n_epochs=randint:a:4": "numbers",
        "normalize=uniform:0:1": "numeric PPOConfig field",
        "learning_rate=randint:1:4": "an int",
        "seed=randint:0:4": "--seeds",
    }
    for item, words in cases.items():
        with pytest.raises(S.GridError, match=words):
            S.parse_sample([item])
    with pytest.raises(S.InvalidArgumentError, match="both set"):
        S.trial_specs(_spec(grid={"gamma": [0.9]}, sample={"gamma": ["uniform", 0.9, 0.99]},
                            num_samples=2))  # fmt: skip


def test_cli_needs_both_sample_flags(tmp_path, capsys):
    for argv, words in ((["--sample", "gamma=uniform:0.9:0.99"], "--num-samples"),
                        (["--num-samples", "3"], "--sample FIELD")):  # fmt: skip
        with pytest.raises(SystemExit):
            S.main([*argv, "--out", str(tmp_path / "x")])
        assert words in capsys.readouterr().err


def test_sampled_sweep_runs_and_resumes(tmp_path):
    out = tmp_path / "out"
    args = ["--sample", "learning_rate=loguniform:1e-4:1e-3", "--num-samples", "2", *TINY,
            "--out", str(out), "--num-cpus", "2"]  # fmt: skip
    result = main_with_own_ray(args)
    rows = result["trials"]
    assert len(rows) == 2 and result["failed"] == [] and result["missing"] == []
    assert len({r["grid"]["learning_rate"] for r in rows}) == 2
    saved = json.loads((out / "sweep.json").read_text())
    assert saved["num_samples"] == 2 and saved["sample"]["learning_rate"][0] == "loguniform"
    again = S.main(["--resume", str(out), "--verbose", "0"])  # every row there: nothing runs
    assert again["trials"] == rows


def test_sweep_trial_with_the_projects_own_ppo(tmp_path):
    """``--trainer mappo``: train.mappo with the shared PPOConfig fields, one row."""
    out = tmp_path / "out"
    args = ["--trainer", "mappo", "--seeds", "0", "--timesteps", "1024", "--episodes", "2",
            "--grid", "num_envs=4", "--grid", "n_steps=32", "--grid", "batch_size=128",
            "--grid", "n_epochs=1", "--grid", "net_arch=8", "--grid", "gamma=0.9",
            "--out", str(out), "--num-cpus", "2", "--verbose", "0"]  # fmt: skip
    result = main_with_own_ray(args)
    (row,) = result["trials"]
    assert row["trainer"] == "mappo" and row["policy"].startswith("mappo:")
    assert row["broadcast_rate"] > 0 and row["envelope_difference"]["mean"] is not None
    cfg = json.loads((out / "runs" / row["key"] / "config.json").read_text())
    assert (cfg["num_envs"], cfg["rollout_steps"], cfg["minibatches"]) == (4, 32, 4)
    assert cfg["gamma"] == 0.9 and cfg["hidden"] == [8]
