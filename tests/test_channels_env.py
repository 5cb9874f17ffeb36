"""Channels through the environment, the evaluation tool and training (issue 7)."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, seed_test
from pettingzoo.utils.conversions import parallel_to_aec

from navenv.env_core import NCSCore
from navenv.ncs_v0 import batched_env, parallel_env

CHANNEL = "uniform_delay:0.01,0.1+bernoulli:0.2"


def _run(env, seed, steps=40, value=0.2):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, rew, _, _, info = env.step({a: np.float32(value) for a in env.agents})
        out.append((obs, rew, info))
    return out


def _equal(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, tuple | list):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return np.array_equal(a, b)


def test_ideal_channel_env_equals_the_channel_free_env():
    plain = _run(parallel_env(), 3)
    ideal = _run(parallel_env(channel="ideal"), 3)
    for p, q in zip(plain[1:], ideal[1:], strict=True):
        assert _equal(p[0], q[0]) and _equal(p[1], q[1])
        for agent, info in p[2].items():
            assert all(info[k] == q[2][agent][k] for k in info)
            assert q[2][agent]["packets_lost"] == 0


@pytest.mark.parametrize("mode", ["threshold", "broadcast"])
def test_ideal_like_channels_leave_every_episode_unchanged(mode):
    # Across auto-resets too: the channel's draws come from a stream of their own.
    runs = []
    for channel in (None, "ideal", "delay:0"):
        core = batched_env(num_envs=3, max_cycles=20, threads=2, channel=channel,
                           action_mode=mode)
        obs, _ = core.reset(seed=4)
        out = [obs]
        act = np.full((3, 4), 0.0 if mode == "broadcast" else 0.3)
        for k in range(45):
            if mode == "broadcast":
                act = np.full((3, 4), float(k % 3 == 0))
            obs, rew, *_ = core.step(act)
            out.append((obs, rew))
        runs.append(out)
    assert _equal(runs[0], runs[1]) and _equal(runs[0], runs[2])


def test_random_channel_episodes_are_seeded_and_differ_across_seeds():
    a = _run(parallel_env(channel=CHANNEL), 5)
    b = _run(parallel_env(channel=CHANNEL), 5)
    c = _run(parallel_env(channel=CHANNEL), 6)
    assert _equal(a, b)
    assert not _equal(a[-1][0], c[-1][0])


def test_a_batched_copy_equals_the_single_env_under_a_channel():
    core = batched_env(num_envs=3, channel=CHANNEL)
    obs_b, _ = core.reset(seed=10)
    single = parallel_env(channel=CHANNEL)
    obs_s, _ = single.reset(seed=12)
    assert np.array_equal(obs_b[2], np.stack([obs_s[a] for a in single.agents]))
    for _ in range(60):
        obs_b, *_, info_b = core.step(np.full((3, 4), np.float32(0.2)))
        obs_s, *_, info_s = single.step({a: np.float32(0.2) for a in single.agents})
    assert np.array_equal(obs_b[2], np.stack([obs_s[a] for a in single.agents]))
    assert [info_s[a]["packets_delivered"] for a in single.agents] == list(
        info_b["packets_delivered"][2])


def test_age_observation_is_the_time_since_the_held_value_was_sent():
    env = parallel_env(channel="delay:0.05", observe_age=True)
    env.reset(seed=0)
    lay = env.observation_layout
    for _ in range(20):
        obs, *_ = env.step({a: np.float32(-1.0) for a in env.agents})  # eps_min: many sends
    core = env.core
    t = core.state.kstep[0] * core.cfg.substep
    for i, agent in enumerate(env.agents):
        ages = obs[agent][lay["age"]]
        mask = obs[agent][lay["neighbour_mask"]] > 0
        assert np.all(ages[mask] >= 0.05 - 1e-6)  # nothing newer than the delay can be held
        assert np.all(ages[mask] <= t + 1e-6)
        assert np.all(ages[~mask] == 0)
        assert env.observation_space(agent).contains(obs[agent]), i
    assert env.state().shape == env.state_space.shape
    assert env.state_space.contains(env.state())


def test_age_without_a_channel_is_the_time_since_the_neighbour_broadcast():
    env = parallel_env(observe_age=True)
    obs, _ = env.reset(seed=0)
    sl = env.observation_layout["age"]
    assert all(np.all(obs[a][sl] == 0) for a in env.agents)  # everyone sent at t = 0
    for _ in range(10):
        obs, *_ = env.step({a: np.float32(1.0) for a in env.agents})  # eps_max: few sends
    own = {a: obs[a][env.observation_layout["time_since_broadcast"]][0] for a in env.agents}
    # Line graph: agent_0's only neighbour is agent_1.
    assert obs["agent_0"][sl][0] == pytest.approx(own["agent_1"], abs=1e-5)


def test_pettingzoo_checks_pass_with_a_channel():
    parallel_api_test(parallel_env(channel=CHANNEL, observe_age=True), num_cycles=60)
    parallel_seed_test(lambda: parallel_env(channel=CHANNEL, observe_age=True))
    api_test(parallel_to_aec(parallel_env(channel=CHANNEL, observe_age=True)), num_cycles=60)
    seed_test(lambda: parallel_to_aec(parallel_env(channel=CHANNEL, observe_age=True)))


def test_loss_shows_in_the_infos_and_raises_the_error():
    def final_error(channel):
        core = NCSCore(8, autoreset=False, channel=channel)
        core.reset(seed=0)
        errs = []
        for _ in range(200):
            _, _, _, _, info = core.step(np.full((8, 4), -0.5))
            errs.append(info["nav_ideal_error"][:, 0])
        return info, np.mean(errs)

    info_lossy, e_lossy = final_error("bernoulli:0.7")
    info_ideal, e_ideal = final_error(None)
    sent = info_lossy["packets_sent"].sum()
    lost = info_lossy["packets_lost"].sum()
    assert 0.55 < lost / (sent - 8 * 6) < 0.85  # the t = 0 packets are never lost
    assert "packets_sent" not in info_ideal
    assert e_lossy > e_ideal


def test_bad_channel_option_is_named():
    with pytest.raises(ValueError, match="channel: unknown name 'wifi'"):
        parallel_env(channel="wifi:1")
    with pytest.raises(TypeError, match="channel"):
        parallel_env(channel=0.1)


def test_evaluation_reports_channel_metrics():
    from train.evaluate import evaluate

    res = evaluate(["event:0.2"], episodes=4, channel="delay:0.02+bernoulli:0.3")
    r = res["event:0.2"]
    assert 0.6 < r["delivery_ratio"] < 0.85 and 0.15 < r["loss_ratio"] < 0.4
    assert r["held_age_mean"] > 0.02
    plain = evaluate(["event:0.2"], episodes=4)["event:0.2"]
    assert "delivery_ratio" not in plain
    assert r["nav_ideal_error_mean"] > plain["nav_ideal_error_mean"]
