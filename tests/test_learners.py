"""The trainers of the batched core: a tiny seeded ES run learns (its validation return beats
the initial policy's), its policy file reproduces it, and MAPPO trains, saves and loads."""

from __future__ import annotations

import json

import numpy as np

from train.evaluate import evaluate


def test_es_improves_on_its_initial_policy_and_the_file_reproduces_it(tmp_path):
    from train.es import ESConfig, train

    cfg = ESConfig(generations=8, population=8, episodes=4, eval_every=4, eval_episodes=8,
                   env_kwargs={"horizon": 2.0}, threads=1, run_dir=str(tmp_path / "es"))
    run = train(cfg, log=lambda _: None)
    log = json.loads((run / "log.json").read_text())
    first = log["history"][0]
    start = evaluate([f"torch:{run}"], 8, 900_000, horizon=2.0)  # the best weights
    r = start[f"torch:{run}"]["return_mean"]
    assert abs(r - log["best_validation"]) < 1e-6 * abs(r)
    assert log["best_generation"] > 0, "no generation beat the initial policy"
    assert first["generation"] == 1


def test_mappo_trains_saves_and_loads(tmp_path):
    from train.mappo import MAPPOConfig, train

    cfg = MAPPOConfig(total_timesteps=4096, num_envs=4, rollout_steps=64, epochs=1,
                      env_kwargs={"horizon": 2.0}, run_dir=str(tmp_path / "m"), progress=False)
    run = train(cfg, log=lambda _: None)
    res = evaluate([f"mappo:{run}"], 2, 10**6, horizon=2.0)[f"mappo:{run}"]
    assert np.isfinite(res["return_mean"]) and res["action_mode"] == "threshold"
    hist = json.loads((run / "log.json").read_text())
    assert hist["agent_steps"] == 4096 and hist["agent_steps_per_s"] > 0


def test_oracle_features_are_the_nav_ideal_errors_of_the_state():
    from agents.base import Binding
    from navenv.env_core import NCSCore
    from agents.torch_policy import CLIP_OBS
    from train.es import ORACLE_SCALE, oracle_features
    from train.evaluate import _decision_errors

    core = NCSCore(3, action_mode="threshold", horizon=1.0)
    core.reset(seed=5)
    for _ in range(6):  # a large threshold: stale held values, so the errors are not 0
        core.step(np.ones((3, core.N), dtype=np.float32))
    b = Binding.from_core(core)
    f = oracle_features(b, core.state_array())
    nav, _ = _decision_errors(b, core.state_array())
    assert f.shape == (3, core.N, core.m + 1) and np.all(nav > 0)
    np.testing.assert_allclose(f[:, 0, -1] * ORACLE_SCALE, np.minimum(nav, CLIP_OBS * ORACLE_SCALE))
    np.testing.assert_allclose(np.abs(f[..., 0]).max(axis=1), f[:, 0, -1])
    full = oracle_features(b, core.state_array(), "full")
    N = core.N
    assert full.shape == (3, N, 3 * N)
    np.testing.assert_allclose(full[:, 1, :N], f[..., 0])  # every agent sees every error
    np.testing.assert_array_equal(full[0, :, 2 * N:], np.eye(N))


def test_an_oracle_run_is_judged_on_held_out_episodes_and_saves_no_policy(tmp_path):
    from train.es import ESConfig, train

    cfg = ESConfig(generations=2, population=4, episodes=2, eval_every=1, eval_episodes=4,
                   oracle="full", threads=1, run_dir=str(tmp_path / "o"))  # fmt: skip
    run = train(cfg, log=lambda _: None)
    assert not (run / "policy.pt").exists() and (run / "oracle.npz").exists()
    judged = json.loads((run / "oracle_eval.json").read_text())
    assert judged["envelope_difference"]["sweep"] == "tuned"
    assert np.isfinite(judged["nav_ideal_error_mean"])
