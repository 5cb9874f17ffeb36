"""``train.ppo``: configuration, run folder, reproducibility (tiny runs)."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

from stable_baselines3 import PPO  # noqa: E402

from train.ppo import (  # noqa: E402
    PPOConfig,
    build_parser,
    field_docs,
    main,
    parse_config,
    train,
)

ROOT = Path(__file__).resolve().parents[1]

#: A tiny run: 2 copies x 4 agents, 8-decision episodes, two rollouts of 256 timesteps.
TINY = {"total_timesteps": 512, "num_envs": 2, "max_cycles": 8, "n_steps": 32,
        "batch_size": 64, "n_epochs": 2, "net_arch": [16, 16], "eval_every": 256,
        "eval_episodes": 2, "checkpoint_every": 256, "comm_cost": 0.5,
        "progress_bar": False, "baseline_sweeps": []}  # fmt: skip


def _tiny(run_dir, **kw) -> PPOConfig:
    return PPOConfig(**{**TINY, "run_dir": str(run_dir), **kw})


def test_two_runs_same_seed_bit_identical(tmp_path):
    d1 = train(_tiny(tmp_path / "a", seed=7))
    d2 = train(_tiny(tmp_path / "b", seed=7))
    p1 = PPO.load(d1 / "model.zip", device="cpu").policy.state_dict()
    p2 = PPO.load(d2 / "model.zip", device="cpu").policy.state_dict()
    assert p1.keys() == p2.keys()
    assert all(torch.equal(p1[k], p2[k]) for k in p1)
    # ... and the policy did change from its initialisation (training happened).
    c1 = PPO.load(d1 / "checkpoints" / "model_256_steps.zip", device="cpu").policy.state_dict()
    assert not all(torch.equal(p1[k], c1[k]) for k in p1)
    e1 = json.loads((d1 / "evaluations.json").read_text())
    e2 = json.loads((d2 / "evaluations.json").read_text())
    assert e1 == e2 and [e["timesteps"] for e in e1] == [0, 256, 512]
    # train.evaluate's metric names, in the evaluations and the baselines alike.
    names = ("return_mean", "broadcast_rate", "nav_ideal_error_mean", "nav_ideal_error_transient",
             "nav_ideal_error_steady", "diverged_fraction", "return_mean_ci95")  # fmt: skip
    base = json.loads((d1 / "baselines.json").read_text())
    for row in (e1[-1], base["best"], *base["rows"]):
        assert set(names) <= set(row) and not {"nav_ideal_error", "diverged_frac"} & set(row)
    ends = [(r["policy"], r["eps"]) for r in base["rows"]][::14]  # the grid's 15 points
    assert ends == [("event:0.01@threshold", 0.01), ("event:2@threshold", 2.0)]
    # The evaluations read the live VecNormalize statistics and leave them training.
    vn = pickle.loads((d1 / "vecnormalize.pkl").read_bytes())
    assert vn.training and vn.obs_rms.count >= 512

    # The run folder.
    for name in ("model.zip", "config.json", "seed.txt", "vecnormalize.pkl", "run.json",
                 "baselines.json"):  # fmt: skip
        assert (d1 / name).is_file(), name
    assert (d1 / "seed.txt").read_text().strip() == "7"
    assert any((d1 / "tb").rglob("events.out.tfevents.*"))
    cfg = json.loads((d1 / "config.json").read_text())
    assert cfg["seed"] == 7 and cfg["total_timesteps"] == 512 and cfg["max_cycles"] == 8
    assert cfg["decision_period"] == 0.05 and cfg["comm_cost"] == 0.5  # resolved values
    assert PPOConfig(**cfg).validate().run_dir == str(d1)  # config.json is a PPOConfig
    assert not list(d1.glob(".*tmp*"))  # no temporary files left


def test_different_seed_differs(tmp_path):
    cfg = {"total_timesteps": 256, "eval_every": 0, "checkpoint_every": 0, "baselines": False}
    d1 = train(_tiny(tmp_path / "a", seed=1, **cfg))
    d2 = train(_tiny(tmp_path / "b", seed=2, **cfg))
    p1 = PPO.load(d1 / "model.zip", device="cpu").policy.state_dict()
    p2 = PPO.load(d2 / "model.zip", device="cpu").policy.state_dict()
    assert not all(torch.equal(p1[k], p2[k]) for k in p1)


def test_the_last_evaluation_is_train_evaluate_of_the_saved_model(tmp_path):
    """Evaluated at the start and the end only: the last entry is what ``train.evaluate`` gives
    the saved model (and its VecNormalize statistics) on the same held-out episodes."""
    from train.evaluate import EVAL_SEED, evaluate

    d = train(_tiny(tmp_path / "r", total_timesteps=256, eval_every=0, checkpoint_every=0,
                    baselines=False))  # fmt: skip
    last = json.loads((d / "evaluations.json").read_text())[-1]
    assert last["timesteps"] == 256
    name = f"sb3:{d / 'model.zip'}"
    res = evaluate([name], episodes=2, seed=EVAL_SEED, max_cycles=8, comm_cost=0.5)[name]
    for k in ("return_mean", "broadcast_rate", "nav_ideal_error_mean", "real_nav_error_max",
              "diverged_fraction"):  # fmt: skip
        assert last[k] == res[k], k


def test_broadcast_mode_without_normalisation(tmp_path):
    d = train(_tiny(tmp_path / "r", action_mode="broadcast", normalize=False,
                    total_timesteps=256, checkpoint_every=0))  # fmt: skip
    assert (d / "model.zip").is_file() and not (d / "vecnormalize.pkl").exists()
    base = json.loads((d / "baselines.json").read_text())
    assert base["best"]["return_mean"] == max(r["return_mean"] for r in base["rows"])


def test_refuses_to_overwrite(tmp_path):
    run = tmp_path / "r"
    run.mkdir()
    (run / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="--overwrite"):
        train(_tiny(run, total_timesteps=256))
    assert sorted(p.name for p in run.iterdir()) == ["notes.txt"]
    # A failing configuration fails before the run folder is touched.
    with pytest.raises(ValueError, match="environment configuration"):
        train(_tiny(tmp_path / "bad", num_agents=7))
    assert not (tmp_path / "bad").exists()
    # With --overwrite the earlier run's files are replaced, other files kept.
    d = train(_tiny(run, total_timesteps=256, eval_every=0, checkpoint_every=0, overwrite=True,
                    baselines=False))  # fmt: skip
    assert (d / "model.zip").is_file() and (d / "notes.txt").read_text() == "mine"


def test_cli_parsing_and_toml(tmp_path):
    cfg = parse_config(["--total-timesteps", "256", "--seed", "3", "--run-dir", "D"])
    assert (cfg.total_timesteps, cfg.seed, cfg.run_dir) == (256, 3, "D")
    assert cfg.net_arch == [64, 64] and cfg.normalize is True
    cfg = parse_config(["--net-arch", "32", "16", "--no-normalize", "--uncertainty", "paper_I",
                        "--scenario", "none", "--env-kwargs", '{"reward_scope": "neighbourhood"}',
                        "--baseline-sweeps", "none"])  # fmt: skip
    assert cfg.net_arch == [32, 16] and cfg.normalize is False and cfg.scenario is None
    assert cfg.uncertainty == "paper_I" and cfg.env_kwargs == {"reward_scope": "neighbourhood"}
    assert cfg.baseline_sweeps == []
    toml = tmp_path / "c.toml"
    toml.write_text('seed = 5\ntotal-timesteps = 1000\nlearning_rate = 1\naction_mode = '
                    '"broadcast"\nnet_arch = [8]\n[env_kwargs]\nreward_scope = "neighbourhood"\n')
    cfg = parse_config(["--config", str(toml), "--seed", "9"])
    assert cfg.seed == 9 and cfg.total_timesteps == 1000 and cfg.action_mode == "broadcast"
    assert cfg.learning_rate == 1.0 and cfg.net_arch == [8]
    assert cfg.env_kwargs == {"reward_scope": "neighbourhood"}


@pytest.mark.parametrize(
    ("text", "match"),
    [("sede = 1\n", "unknown key"), ("seed = 1.5\n", "expected an integer"),
     ("normalize = 1\n", "true or false"), ("seed = \n", "not valid TOML"),
     ("action_mode = 'both'\n", "action_mode")],
)  # fmt: skip
def test_bad_config_file(tmp_path, capsys, text, match):
    toml = tmp_path / "c.toml"
    toml.write_text(text)
    with pytest.raises(SystemExit):
        parse_config(["--config", str(toml)])
    assert match in capsys.readouterr().err


def test_every_field_has_a_flag_and_a_docstring():
    docs = field_docs()
    help_text = build_parser().format_help()
    for name in PPOConfig.__dataclass_fields__:
        assert docs.get(name), f"field {name} has no docstring"
        assert "--" + name.replace("_", "-") in help_text


def test_cli_smoke_subprocess(tmp_path):
    """``python -m train.ppo`` end to end, with the required flags."""
    run = tmp_path / "run"
    args = [sys.executable, "-m", "train.ppo", "--total-timesteps", "256", "--seed", "3",
            "--run-dir", str(run), "--num-envs", "2", "--max-cycles", "8", "--n-steps", "32",
            "--batch-size", "64", "--eval-episodes", "2", "--no-progress-bar",
            "--no-baselines", "--comm-cost", "0.5"]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert (run / "model.zip").is_file() and (run / "config.json").is_file()
    assert "return" in out.stdout
    # Run again into the same folder (in-process): a clear error, nothing touched.
    before = sorted(p.name for p in run.iterdir())
    with pytest.raises(SystemExit, match="--overwrite"):
        main(args[3:])
    assert sorted(p.name for p in run.iterdir()) == before


def test_validation_errors():
    with pytest.raises(ValueError, match="overlap the evaluation seeds"):
        PPOConfig(seed=999_990, num_envs=16).validate()
    with pytest.raises(ValueError, match="action_mode"):
        PPOConfig(action_mode="both").validate()
    with pytest.raises(ValueError, match="own options"):
        PPOConfig(env_kwargs={"comm_cost": 1.0}).validate()
    with pytest.raises(ValueError, match="net_arch"):
        PPOConfig(net_arch=[]).validate()
