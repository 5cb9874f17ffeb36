"""The environment against the PettingZoo, Gymnasium and SB3 conformance checkers.

Every PettingZoo test runs on several graphs and sizes and in both action modes; the single-agent
Gymnasium view goes through Gymnasium's and SB3's ``check_env``.
"""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
    state_test,
)
from pettingzoo.utils import parallel_to_aec

import navenv
from navenv import ncs_v0
from navenv.graph import make_graph

# Horizons are shortened where a whole episode is not needed, to keep the module fast.
CONFIGS = {
    "paper": {},
    "ring6": {"graph": "ring", "num_agents": 6},
    "random_geometric8": {
        "scenario": "consensus",
        "scenario_kwargs": {"graph": "random_geometric", "num_agents": 8, "seed": 3},
    },
    "directed_ring5": {"graph": make_graph("ring", 5, directed=True), "horizon": 4.0},
    "double_integrator": {"scenario": "double_integrator", "horizon": 4.0},
    # One policy for the whole front: a price drawn per episode and observed.
    "conditioned": {"comm_cost": (0.1, 2.0), "observe_comm_cost": True, "horizon": 4.0},
}
MODES = ("threshold", "broadcast")
CASES = [(name, mode) for name in CONFIGS for mode in MODES]
# Broadcast mode over a base trigger run by the integrator (actions add broadcasts to it).
CONFIGS["base_trigger"] = {"trigger": "dynamic:0.03,0.5,1,2,0.5,0.1", "horizon": 4.0}
CASES.append(("base_trigger", "broadcast"))


def _kw(name: str, mode: str, **extra) -> dict:
    return {**CONFIGS[name], "action_mode": mode, **extra}


@pytest.fixture(autouse=True)
def _quiet():
    # Every other UserWarning fails the test: it is how PettingZoo's api_test reports NaN or
    # all-zero observations. These three are by design: parallel_api_test passes a reset option
    # the env ignores with a warning, and Gymnasium's checker cannot test render modes or wrappers
    # of an env made without gymnasium.make.
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        for text in (r"reset: ignoring unknown option\(s\) \['options'\]",
                     r".*Not able to test alternative render modes",
                     r".*is different from the unwrapped version"):  # fmt: skip
            warnings.filterwarnings("ignore", message=text, category=UserWarning)
        yield


def test_configs_are_what_they_claim():
    assert ncs_v0.parallel_env(**CONFIGS["ring6"]).core.N == 6
    geo = ncs_v0.parallel_env(**CONFIGS["random_geometric8"]).core
    assert geo.N == 8 and geo.max_deg >= 2
    directed = ncs_v0.parallel_env(**CONFIGS["directed_ring5"]).network.graph
    assert directed.directed and directed.num_links == 5
    assert ncs_v0.parallel_env(**CONFIGS["double_integrator"]).core.n == 2


@pytest.mark.parametrize(("name", "mode"), CASES)
def test_parallel_api(name, mode):
    parallel_api_test(ncs_v0.parallel_env(**_kw(name, mode)), num_cycles=250)


@pytest.mark.parametrize(("name", "mode"), CASES)
def test_parallel_seed(name, mode):
    parallel_seed_test(lambda: ncs_v0.parallel_env(**_kw(name, mode)))


@pytest.mark.parametrize(("name", "mode"), CASES)
def test_aec_api(name, mode):
    api_test(parallel_to_aec(ncs_v0.parallel_env(**_kw(name, mode))), num_cycles=250)


@pytest.mark.parametrize(("name", "mode"), CASES)
def test_aec_seed(name, mode):
    seed_test(lambda: parallel_to_aec(ncs_v0.parallel_env(**_kw(name, mode))), num_cycles=60)


@pytest.mark.parametrize(("name", "mode"), CASES)
def test_aec_state(name, mode):
    state_test(
        parallel_to_aec(ncs_v0.parallel_env(**_kw(name, mode))),
        ncs_v0.parallel_env(**_kw(name, mode)),
        num_cycles=30,
    )


@pytest.mark.parametrize("mode", MODES)
def test_wrapped_env_api(mode):
    api_test(ncs_v0.env(action_mode=mode, horizon=2.0), num_cycles=100)


@pytest.mark.parametrize("mode", MODES)
def test_render(mode):
    # render_test walks every mode in metadata (human, rgb_array, ansi) on the AEC env.
    def make(render_mode=None):
        return parallel_to_aec(ncs_v0.parallel_env(action_mode=mode, render_mode=render_mode))

    render_test(make)


def test_render_ring_ansi_and_rgb():
    def make(render_mode=None):
        return ncs_v0.env(render_mode=render_mode, **CONFIGS["ring6"])

    env = make("rgb_array")
    for res in __import__("pettingzoo").test.collect_render_results(env):
        assert isinstance(res, np.ndarray) and res.ndim == 3 and res.shape[2] == 3
        assert res.dtype == np.uint8
    env = make("ansi")
    assert all(isinstance(r, str) for r in pettingzoo.test.collect_render_results(env))


class _ModeModule:
    """``max_cycles_test`` takes a module with ``parallel_env`` and ``env``; this one fixes the
    action mode and the graph."""

    def __init__(self, **kw):
        self.kw = kw

    def parallel_env(self, **kw):
        return ncs_v0.parallel_env(**self.kw, **kw)

    def env(self, **kw):
        return ncs_v0.env(**self.kw, **kw)


def test_max_cycles_module():
    max_cycles_test(ncs_v0)


@pytest.mark.parametrize(("name", "mode"), [("paper", "broadcast"), ("ring6", "threshold"),
                                            ("directed_ring5", "broadcast")])  # fmt: skip
def test_max_cycles_configs(name, mode):
    kw = {k: v for k, v in _kw(name, mode).items() if k != "horizon"}
    max_cycles_test(_ModeModule(**kw))


def test_pettingzoo_make():
    par = pettingzoo.make("parallel", "navenv/ncs-v0")
    assert isinstance(par, ncs_v0.NCSParallelEnv)
    obs, _ = par.reset(seed=0)
    assert set(obs) == set(par.possible_agents)
    aec = pettingzoo.make("aec", "navenv/ncs-v0")
    aec.reset(seed=0)
    assert aec.agent_selection == "agent_0"
    assert navenv.parallel_env is ncs_v0.parallel_env and navenv.env is ncs_v0.env


def test_parallel_api_on_pettingzoo_make():
    parallel_api_test(pettingzoo.make("parallel", "navenv/ncs-v0"), num_cycles=250)


# -- the single-agent view ---------------------------------------------------------------------
GYM_CASES = [{}, {"action_mode": "broadcast"}, CONFIGS["ring6"]]


@pytest.mark.parametrize("kw", GYM_CASES)
def test_gymnasium_check_env(kw):
    from gymnasium.utils.env_checker import check_env

    check_env(ncs_v0.gym_env(**kw), skip_render_check=False)


@pytest.mark.parametrize("kw", GYM_CASES)
def test_sb3_check_env(kw):
    from stable_baselines3.common.env_checker import check_env

    check_env(ncs_v0.gym_env(**kw), warn=False)


def test_gymnasium_make_check_env():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("navenv/NCS-v0")
    assert env.spec.max_episode_steps == 200
    check_env(env.unwrapped)
    check_env(env)  # the wrapped env as well (Gymnasium only warns that it is wrapped)
    check_env(gymnasium.make("navenv/NCS-v0", render_mode="rgb_array").unwrapped)


def test_gymnasium_make_sb3_check_env_and_episode():
    from stable_baselines3.common.env_checker import check_env

    check_env(gymnasium.make("navenv/NCS-v0"), warn=False)
    env = gymnasium.make("navenv/NCS-v0", action_mode="broadcast")
    env.reset(seed=1)
    env.action_space.seed(1)
    steps, done = 0, False
    while not done:
        obs, rew, term, trunc, _ = env.step(env.action_space.sample())
        assert obs in env.observation_space and np.isfinite(rew)
        steps, done = steps + 1, term or trunc
    assert steps == 200 and trunc and not term


@pytest.mark.parametrize("channel", [None, "delay:0.05+bernoulli:0.3"])
@pytest.mark.parametrize("mode", MODES)
def test_reset_infos_hold_every_step_key(mode, channel):
    # TorchRL's PettingZooWrapper builds its info spec from the reset infos: a key missing
    # there, or of another type, breaks its rollouts.
    kw = {"action_mode": mode, "channel": channel}
    env = navenv.parallel_env(**kw)
    _, reset_infos = env.reset(seed=3)
    actions = {a: env.action_space(a).sample() for a in env.agents}
    _, _, _, _, step_infos = env.step(actions)
    for a in env.possible_agents:
        assert reset_infos[a].keys() == step_infos[a].keys()
        for key, value in step_infos[a].items():
            assert type(reset_infos[a][key]) is type(value), key
        assert reset_infos[a]["broadcasts"] == reset_infos[a]["broadcasts_total"] == 1
        assert reset_infos[a]["time"] == 0.0
    gym = ncs_v0.gym_env(**kw)
    _, reset_info = gym.reset(seed=3)
    _, _, _, _, step_info = gym.step(gym.action_space.sample())
    assert reset_info.keys() == step_info.keys()
    for key, value in step_info.items():
        assert reset_info[key].dtype == value.dtype and reset_info[key].shape == value.shape, key
