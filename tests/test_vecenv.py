"""The SB3 adapter ``train.vecenv.NCSVecEnv`` against stable-baselines3's expectations."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")

from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

from navenv.env_core import NCSCore
from train.vecenv import NCSVecEnv

SHORT = {"max_cycles": 5, "comm_cost": 0.5}
DIVERGING = {"scenario_kwargs": {"uncertainty": "paper_II", "omega": 0.5}, "comm_cost": 0.5}
X0_DIVERGING = [5.0, -5.0, 5.0, -5.0]


def _actions(venv, rng):
    if isinstance(venv.action_space, spaces.Box):
        return rng.uniform(-1, 1, (venv.num_envs, 1)).astype(np.float32)
    return rng.integers(0, 2, venv.num_envs)


def test_spaces_and_sizes():
    v = NCSVecEnv(3, **SHORT)
    core = v.core
    assert v.num_envs == 3 * core.N and v.num_copies == 3 and v.num_agents == core.N
    lo, hi = core.obs_bounds()
    assert v.observation_space.dtype == np.float32
    assert np.array_equal(v.observation_space.low, lo)
    assert np.array_equal(v.observation_space.high, hi)
    assert v.action_space == spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
    vb = NCSVecEnv(2, action_mode="broadcast", **SHORT)
    assert vb.action_space == spaces.Discrete(2)


@pytest.mark.parametrize("mode", ["threshold", "broadcast"])
def test_agent_mapping_matches_core(mode):
    """Sub-env b * N + i is agent i of copy b: observations, rewards and actions."""
    B = 3
    v = NCSVecEnv(B, action_mode=mode, **SHORT)
    ref = NCSCore(B, autoreset=True, action_mode=mode, **SHORT)
    N = ref.N
    v.seed(11)
    obs = v.reset()
    robs, _ = ref.reset(seed=11)
    assert obs.shape == (B * N, ref.obs_dim) and obs.dtype == np.float32
    for b in range(B):
        for i in range(N):
            assert np.array_equal(obs[v.agent_index(b, i)], robs[b, i])
    rng = np.random.default_rng(0)
    for _ in range(3):
        a = _actions(v, rng)
        obs, rew, done, infos = v.step(a)
        shaped = a.reshape(B, N, 1) if mode == "threshold" else a.reshape(B, N)
        robs, rrew, rterm, rtrunc, rinfo = ref.step(shaped)
        assert np.array_equal(obs, robs.reshape(B * N, -1))
        assert np.array_equal(rew, rrew.reshape(-1))
        assert np.array_equal(done, (rterm | rtrunc).reshape(-1))
        for b in range(B):
            for i in range(N):
                k = b * N + i
                assert infos[k]["broadcasts"] == rinfo["broadcasts"][b, i]
                assert infos[k]["nav_ideal_error"] == rinfo["nav_ideal_error"][b, i]
                assert infos[k]["real_nav_error"] == rinfo["real_nav_error"][b, i]
                assert infos[k]["diverged"] is False


def test_action_shapes():
    v = NCSVecEnv(2, **SHORT)
    v.seed(0)
    v.reset()
    n = v.num_envs
    o1 = v.step(np.zeros(n, dtype=np.float32))[0]
    assert o1.shape[0] == n
    v.step(np.zeros((n, 1), dtype=np.float32))
    with pytest.raises(ValueError, match="expected 8 actions"):
        v.step(np.zeros((n + 1, 1), dtype=np.float32))


def test_horizon_truncation_terminal_observation():
    """At the horizon: dones, TimeLimit.truncated, terminal_observation = the last obs."""
    B = 2
    v = NCSVecEnv(B, **SHORT)
    ref = NCSCore(B, autoreset=False, **SHORT)
    v.seed(5)
    v.reset()
    ref.reset(seed=5)
    a = np.full((v.num_envs, 1), 0.3, dtype=np.float32)
    L = v.layout
    for t in range(1, 6):
        obs, _, done, infos = v.step(a)
        robs, *_ = ref.step(a.reshape(B, -1, 1))
        if t < 5:
            assert not done.any()
            assert all(info["TimeLimit.truncated"] is False for info in infos)
            assert all("terminal_observation" not in info for info in infos)
    assert done.all()
    for k, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True
        term = info["terminal_observation"]
        assert term.dtype == np.float32 and term.shape == v.observation_space.shape
        assert np.array_equal(term, robs.reshape(v.num_envs, -1)[k])
        assert term[L["time_to_go"]][0] == pytest.approx(0.0, abs=1e-6)
    # The returned observations already belong to the new episodes.
    assert np.all(obs[:, L["time"]] == 0.0)


def test_divergence_is_termination_not_truncation():
    v = NCSVecEnv(1, **DIVERGING)
    v.set_options({"x0": X0_DIVERGING})
    v.seed(0)
    v.reset()
    a = np.zeros((v.num_envs, 1), dtype=np.float32)
    for _ in range(v.core.cfg.max_cycles):
        _, rew, done, infos = v.step(a)
        if done.any():
            break
    assert done.all()
    for info in infos:
        assert info["diverged"] is True
        assert info["TimeLimit.truncated"] is False
        assert "terminal_observation" in info
    assert np.all(rew < -1000.0)  # the divergence penalty


def test_divergence_options_via_core():
    """The same through the core's reset options (per-copy x0 of shape (B, N, n))."""
    core = NCSCore(2, autoreset=True, **DIVERGING)
    v = NCSVecEnv(core=core)
    v.set_options({"x0": np.array([X0_DIVERGING, [0.1, 0.1, 0.1, 0.1]])[:, :, None]})
    v.seed(0)
    v.reset()
    a = np.zeros((v.num_envs, 1), dtype=np.float32)
    for _ in range(5):
        _, _, done, infos = v.step(a)
        if done.any():
            break
    N = v.num_agents
    assert done[:N].all() and not done[N:].any()
    assert all(info["TimeLimit.truncated"] is False for info in infos[:N])


def test_seed_then_reset_is_reproducible():
    def rollout(seed):
        v = NCSVecEnv(2, **SHORT)
        v.seed(seed)
        out = [v.reset()]
        rng = np.random.default_rng(1)
        for _ in range(7):  # crosses an auto-reset
            out.append(v.step(_actions(v, rng))[0])
        return np.stack(out)

    a, b, c = rollout(4), rollout(4), rollout(5)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    # seed() returns SB3's per-sub-env seeds; reset without a pending seed continues the stream.
    v = NCSVecEnv(2, **SHORT)
    assert list(v.seed(4)) == [4 + k for k in range(v.num_envs)]
    first = v.reset()
    assert np.array_equal(first, a[0])
    assert not np.array_equal(v.reset(), first)


def test_attributes_and_methods():
    v = NCSVecEnv(2, **SHORT)
    n = v.num_envs
    assert v.get_attr("render_mode") == [None] * n
    assert v.get_attr("N", indices=[0, 3]) == [v.num_agents] * 2
    assert v.get_attr("observation_space", 1) == [v.observation_space]
    assert v.has_attr("layout") and not v.has_attr("no_such_attribute")
    res = v.env_method("action_from_eps", 0.1, indices=[0, 1])
    assert len(res) == 2 and np.allclose(res[0], v.core.action_from_eps(0.1))
    assert v.env_is_wrapped(Monitor) == [False] * n
    with pytest.raises(ValueError, match="set for all"):
        v.set_attr("threads", 2, indices=[0])
    v.set_attr("threads", 2)
    assert v.core.threads == 2
    with pytest.raises(IndexError):
        v.get_attr("N", indices=[n])
    assert v.get_images() == [None] * n
    v.close()


def test_vecmonitor_and_vecnormalize():
    v = VecNormalize(VecMonitor(NCSVecEnv(2, **SHORT)), gamma=0.99)
    v.seed(0)
    obs = v.reset()
    assert obs.shape == (v.num_envs, v.observation_space.shape[0])
    a = np.zeros((v.num_envs, 1), dtype=np.float32)
    for _ in range(5):
        obs, rew, done, infos = v.step(a)
    assert done.all()
    for info in infos:
        ep = info["episode"]
        assert ep["l"] == 5 and np.isfinite(ep["r"])
        assert info["TimeLimit.truncated"] is True
        # VecNormalize normalises the terminal observation with the same statistics.
        assert np.all(np.abs(info["terminal_observation"]) <= v.clip_obs)
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))


def test_ppo_evalcallback_evaluate_policy_save_load(tmp_path):
    train_env = VecMonitor(NCSVecEnv(2, **SHORT))
    eval_env = VecMonitor(NCSVecEnv(1, **SHORT))
    cb = EvalCallback(eval_env, n_eval_episodes=4, eval_freq=16, deterministic=True,
                      log_path=str(tmp_path / "eval"), verbose=0)  # fmt: skip
    model = PPO("MlpPolicy", train_env, n_steps=16, batch_size=64, n_epochs=1, seed=0,
                policy_kwargs={"net_arch": [16]}, device="cpu")  # fmt: skip
    model.learn(total_timesteps=256, callback=cb)
    assert cb.evaluations_results and np.isfinite(cb.last_mean_reward)
    mean, std = evaluate_policy(model, eval_env, n_eval_episodes=4, deterministic=True)
    assert np.isfinite(mean) and np.isfinite(std)
    # Episodes of 5 steps with the team reward: every sub-env reports an episode.
    _, lengths = evaluate_policy(model, eval_env, n_eval_episodes=4,
                                 return_episode_rewards=True)  # fmt: skip
    assert lengths == [5, 5, 5, 5]
    path = tmp_path / "model.zip"
    model.save(path)
    loaded = PPO.load(path, env=train_env, device="cpu")
    obs = train_env.reset()
    a1, _ = model.predict(obs, deterministic=True)
    a2, _ = loaded.predict(obs, deterministic=True)
    assert np.array_equal(a1, a2)
    loaded.learn(32, reset_num_timesteps=False)  # continues training on the loaded model


def test_ppo_seed_is_reproducible():
    def run():
        model = PPO("MlpPolicy", NCSVecEnv(1, **SHORT), n_steps=8, batch_size=32, n_epochs=1,
                    seed=3, policy_kwargs={"net_arch": [8]}, device="cpu")  # fmt: skip
        model.learn(64)
        return model.policy.state_dict(), model.env.reset()

    (p1, o1), (p2, o2) = run(), run()
    assert all(np.array_equal(p1[k].numpy(), p2[k].numpy()) for k in p1)
    assert np.array_equal(o1, o2)


def test_broadcast_mode_trains():
    model = PPO("MlpPolicy", VecMonitor(NCSVecEnv(1, action_mode="broadcast", **SHORT)),
                n_steps=8, batch_size=32, n_epochs=1, seed=0, policy_kwargs={"net_arch": [8]},
                device="cpu")  # fmt: skip
    model.learn(64)
    a, _ = model.predict(model.env.reset(), deterministic=True)
    assert a.shape == (model.env.num_envs,) and set(np.unique(a)) <= {0, 1}


def test_rejects_conflicting_arguments():
    core = NCSCore(1, autoreset=False, **SHORT)
    with pytest.raises(ValueError, match="autoreset=True"):
        NCSVecEnv(core=core)
    with pytest.raises(TypeError, match="not both"):
        NCSVecEnv(core=NCSCore(1, **SHORT), max_cycles=3)
    v = NCSVecEnv(2, **SHORT)
    v.set_options([{"x0": X0_DIVERGING}] + [{}] * (v.num_envs - 1))
    with pytest.raises(ValueError, match="same for every sub-env"):
        v.reset()
