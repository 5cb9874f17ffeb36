"""RLlib's multi-agent PPO (``train.rllib``) and its checkpoint as a policy (``rllib:PATH``).

Runs where ``ray[rllib]`` imports: the main venv (gymnasium 1.4) and CI's ``.venv-rllib``
(``ray[rllib]``, which pins gymnasium 1.2.2)."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("ray.rllib.algorithms.ppo")
torch = pytest.importorskip("torch")

from agents.rllib import META_FILE, RLlibPolicy  # noqa: E402
from agents.spec import make_policy  # noqa: E402
from navenv.errors import InvalidArgumentError  # noqa: E402
from train import rllib as trl  # noqa: E402
from train.evaluate import evaluate  # noqa: E402

TINY = {"batch": 200, "minibatch": 100, "epochs": 1, "hidden": [8]}


@pytest.fixture(scope="module")
def ray_local():
    import ray

    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def _train(tmp_path, ray_local, **kw):
    return trl.train(kw.pop("env_kwargs"), timesteps=1200, out=tmp_path, log=None, **TINY, **kw)


def test_shared_threshold_policy_trains_and_evaluates(tmp_path, ray_local):
    meta = _train(tmp_path, ray_local, env_kwargs={"action_mode": "threshold"})
    assert meta["mapping"] == ["shared"] * 4
    assert meta["agent_steps"] >= 1200 and meta["iterations"] == 2  # 800 agent-steps each
    assert [h["agent_steps"] for h in meta["history"]] == [800, 1600]
    assert json.loads((tmp_path / META_FILE).read_text())["action_mode"] == "threshold"
    policy = make_policy(f"rllib:{tmp_path}")
    assert isinstance(policy, RLlibPolicy) and policy.modes == ("threshold",)
    res = evaluate([policy], 3)[policy.name]
    assert res["action_mode"] == "threshold" and np.isfinite(res["nav_ideal_error_mean"])

    # The action is the module's deterministic one: the Gaussian's mean, clipped to [-1, 1].
    obs = np.random.default_rng(0).normal(size=(5, 4, policy.obs_dim)).astype(np.float32)
    module = policy.modules["shared"]
    with torch.no_grad():
        logits = module.forward_inference({"obs": torch.as_tensor(obs.reshape(20, -1))})
    mean = logits["action_dist_inputs"][:, 0].numpy().reshape(5, 4)
    np.testing.assert_allclose(policy._act(obs, None), np.clip(mean, -1, 1), rtol=0, atol=0)


def test_per_agent_broadcast_policies_are_one_module_per_agent(tmp_path, ray_local):
    meta = _train(tmp_path, ray_local, env_kwargs={"action_mode": "broadcast"},
                  policies="per-agent")  # fmt: skip
    assert meta["mapping"] == ["agent_0", "agent_1", "agent_2", "agent_3"]
    policy = RLlibPolicy.load(tmp_path)
    assert sorted(policy.modules) == meta["mapping"] and policy.modes == ("broadcast",)
    obs = np.random.default_rng(1).normal(size=(3, 4, policy.obs_dim)).astype(np.float32)
    acts = policy._act(obs, None)
    assert acts.dtype == np.int64 and set(np.unique(acts)) <= {0, 1}
    # Agent i's decision comes from agent i's module alone.
    for i, mid in enumerate(meta["mapping"]):
        with torch.no_grad():
            logits = policy.modules[mid].forward_inference({"obs": torch.as_tensor(obs[:, i])})
        np.testing.assert_array_equal(acts[:, i], logits["action_dist_inputs"].argmax(-1).numpy())
    res = evaluate([f"rllib:{tmp_path}"], 2)[f"rllib:{tmp_path}"]
    assert res["action_mode"] == "broadcast"


def test_bad_arguments_name_the_fix(tmp_path):
    with pytest.raises(InvalidArgumentError, match="policies"):
        trl.build_config({}, policies="each")
    with pytest.raises(InvalidArgumentError, match="batch"):
        trl.build_config({}, batch=0)
    with pytest.raises(InvalidArgumentError, match=r"train\.rllib"):
        RLlibPolicy.load(tmp_path)
    with pytest.raises(InvalidArgumentError, match="timesteps"):
        trl.train({}, timesteps=0, out=tmp_path)


def test_cli_refuses_action_mode_in_env_kwargs(capsys):
    with pytest.raises(SystemExit):
        trl.main(["--env-kwargs", '{"action_mode": "broadcast"}'])
    assert "--action-mode" in capsys.readouterr().err


def test_sweep_trial_with_the_rllib_trainer(tmp_path, ray_local):
    from train import sweep as S

    out = tmp_path / "out"
    result = S.main(["--trainer", "rllib", "--seeds", "0", "--timesteps", "800", "--episodes",
                     "2", "--grid", "n_steps=50", "--grid", "num_envs=4", "--grid",
                     "batch_size=100", "--grid", "n_epochs=1", "--grid", "net_arch=8",
                     "--out", str(out), "--verbose", "0"])  # fmt: skip
    (row,) = result["trials"]
    assert row["trainer"] == "rllib" and row["policy"].startswith("rllib:")
    assert row["agent_steps"] == 800  # one iteration of 50 x 4 env steps, 4 agents
    assert row["comm_cost"] == 0.5 and row["broadcast_rate"] > 0
    meta = json.loads((out / "runs" / row["key"] / META_FILE).read_text())
    assert meta["config"]["hidden"] == [8] and meta["config"]["training"]["gamma"] == 0.99
    assert row["envelope_difference"]["mean"] is not None
