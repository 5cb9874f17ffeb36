"""What the environment does: determinism, the batched core, the simulator, observations,
rewards, episode end, auto-reset, input validation, state, rendering and copying."""

from __future__ import annotations

import copy
import pickle
import re

import gymnasium
import numpy as np
import pytest
from pettingzoo.utils import parallel_to_aec

import navenv
from navenv import ncs_v0, triggers
from navenv import _kernel as K
from navenv.env_core import BROADCAST_CAP_PER_SUBSTEP, ERROR_CAP, NCSCore
from navenv.errors import ActionError, ArgumentTypeError, InvalidArgumentError, StepSizeError
from navenv.graph import make_graph

MODES = ("threshold", "broadcast")
DIVERGING = {"scenario_kwargs": {"uncertainty": "paper_II", "omega": 0.5}}
X0_DIVERGING = [5.0, -5.0, 5.0, -5.0]


def random_actions(env, rng) -> dict:
    """One action per live agent, drawn from ``rng`` (so two runs can share a sequence)."""
    if env.core.cfg.action_mode == "threshold":
        return {a: rng.uniform(-1, 1, 1).astype(np.float32) for a in env.agents}
    return {a: int(rng.integers(2)) for a in env.agents}


def run_episode(env, seed, action_seed=0, options=None):
    """Observations, rewards, flags and infos of a whole episode, one list entry per step."""
    rng = np.random.default_rng(action_seed)
    obs, infos = env.reset(seed=seed, options=options)
    out = [(obs, None, None, None, infos)]
    while env.agents:
        out.append(env.step(random_actions(env, rng)))
    return out


def assert_same_step(s1, s2):
    for d1, d2 in zip(s1, s2, strict=True):
        if d1 is None:
            assert d2 is None
            continue
        assert d1.keys() == d2.keys()
        for a in d1:
            v1, v2 = d1[a], d2[a]
            if isinstance(v1, np.ndarray):
                assert v1.dtype == v2.dtype and np.array_equal(v1, v2)
            else:
                assert v1 == v2, (a, v1, v2)


def obs_field(env, obs, agent, name):
    return obs[agent][env.observation_layout[name]]


# -- determinism and the batched core -----------------------------------------------------------
@pytest.mark.parametrize("mode", MODES)
def test_whole_episode_is_deterministic(mode):
    run1 = run_episode(ncs_v0.parallel_env(action_mode=mode), seed=11)
    run2 = run_episode(ncs_v0.parallel_env(action_mode=mode), seed=11)
    assert len(run1) == len(run2) == 201  # reset + 200 decisions of the 10 s horizon
    for s1, s2 in zip(run1, run2, strict=True):
        assert_same_step(s1, s2)
    other = run_episode(ncs_v0.parallel_env(action_mode=mode), seed=12)
    assert not np.array_equal(run1[0][0]["agent_0"], other[0][0]["agent_0"])
    assert any(
        not np.array_equal(s1[0]["agent_1"], s2[0]["agent_1"])
        for s1, s2 in zip(run1, other, strict=True)
    )


def test_reset_without_seed_continues_the_stream():
    env = ncs_v0.parallel_env(max_cycles=3)
    first = run_episode(env, seed=5)
    second = run_episode(env, seed=None)
    assert not np.array_equal(first[0][0]["agent_0"], second[0][0]["agent_0"])
    again = ncs_v0.parallel_env(max_cycles=3)
    run_episode(again, seed=5)
    for s1, s2 in zip(second, run_episode(again, seed=None), strict=True):
        assert_same_step(s1, s2)
    assert env.np_random is env.core._rngs[0]


@pytest.mark.parametrize("mode", MODES)
def test_dict_view_equals_batched_core(mode):
    """Copy b of the core seeded s is the dict view seeded s + b, for a whole episode, and
    (auto-reset) its second episode is the dict view's next episode after reset()."""
    B, s, extra = 3, 40, 15
    core = ncs_v0.batched_env(num_envs=B, action_mode=mode)
    envs = [ncs_v0.parallel_env(action_mode=mode) for _ in range(B)]
    rng = np.random.default_rng(0)
    cobs, cinfo = core.reset(seed=s)
    assert cobs.shape == (B, core.N, core.obs_dim) and cobs.dtype == np.float32
    for b, env in enumerate(envs):
        obs, infos = env.reset(seed=s + b)
        for i, a in enumerate(env.possible_agents):
            assert np.array_equal(cobs[b, i], obs[a])
            assert cinfo["broadcasts_total"][b, i] == infos[a]["broadcasts_total"]
    T = core.cfg.max_cycles
    for k in range(T + extra):
        if mode == "threshold":
            act = rng.uniform(-1, 1, (B, core.N, 1)).astype(np.float32)
        else:
            act = rng.integers(0, 2, (B, core.N))
        cobs, crew, cterm, ctrunc, cinfo = core.step(act)
        assert crew.shape == cterm.shape == ctrunc.shape == (B, core.N)
        for b, env in enumerate(envs):
            acts = {a: act[b, i] for i, a in enumerate(env.possible_agents)}
            obs, rew, term, trunc, infos = env.step(acts)
            final = k == T - 1
            ref_obs = cinfo["final_observation"][b] if final else cobs[b]
            for i, a in enumerate(env.possible_agents):
                assert np.array_equal(ref_obs[i], obs[a])
                assert crew[b, i] == rew[a]
                assert cterm[b, i] == term[a] and ctrunc[b, i] == trunc[a]
                for key in ("broadcasts", "broadcasts_total", "nav_ideal_error",
                            "real_nav_error", "diverged", "time"):  # fmt: skip
                    assert cinfo[key][b, i] == infos[a][key], key
            if final:
                assert all(trunc.values()) and not env.agents
                assert cinfo["_final"].all()
                obs, _ = env.reset()  # no seed: the stream goes on, as in the core
                for i, a in enumerate(env.possible_agents):
                    assert np.array_equal(cobs[b, i], obs[a])


def test_batched_core_arrays_and_copies_differ():
    core = NCSCore(num_envs=4)
    obs, info = core.reset(seed=3)
    assert obs.shape == (4, 4, core.obs_dim)
    assert info["broadcasts_total"].shape == (4, 4)
    assert not np.array_equal(obs[0], obs[1])
    obs, rew, term, trunc, info = core.step(np.zeros((4, 4)))
    assert rew.shape == (4, 4) and rew.dtype == np.float64
    assert term.dtype == trunc.dtype == np.bool_
    for key in ("broadcasts", "broadcasts_total", "nav_ideal_error", "real_nav_error",
                "nav_ideal_error_agent", "diverged", "time"):  # fmt: skip
        assert info[key].shape == (4, 4), key


# -- the simulator ------------------------------------------------------------------------------
SIM_CASES = {
    "paper": {},
    "ring6": {"graph": "ring", "num_agents": 6},
    "directed_ring5": {"graph": make_graph("ring", 5, directed=True)},
    "double_integrator": {"scenario": "double_integrator"},
}


@pytest.mark.parametrize("name", list(SIM_CASES))
@pytest.mark.parametrize("action", [0.1, -0.6])
def test_constant_threshold_matches_simulate(name, action):
    """With the same eps for every agent the env broadcasts exactly when simulate does."""
    env = ncs_v0.parallel_env(**SIM_CASES[name])
    core, net = env.core, env.network
    x0 = np.random.default_rng(5).uniform(-5, 5, (net.N, net.n))
    eps = float(core.eps_from_action(np.float32(action)))  # the threshold the env applies
    horizon, dt = core.cfg.horizon, core.cfg.substep
    kmax = core.cfg.substeps_per_decision
    traj = navenv.simulate(net, triggers.Event(eps), x0, horizon, dt)
    times, agents = traj.broadcast_times, traj.broadcast_agents
    # Bin into decision periods: a broadcast inside substep j (in (t_j-1, t_j]) belongs to
    # step ceil(j / kmax); the ones at t = 0 to the reset.
    sub = np.ceil(times / dt - 1e-6).astype(np.int64)
    step = np.where(times == 0.0, 0, (sub + kmax - 1) // kmax)
    expected = np.zeros((core.cfg.max_cycles + 1, net.N), dtype=np.int64)
    np.add.at(expected, (step, agents), 1)

    _, infos = env.reset(seed=0, options={"x0": x0})
    got = [[infos[a]["broadcasts_total"] for a in env.possible_agents]]
    _, _, o_tl, _, _ = (int(v) for v in K.held_offsets(net.N, net.m, core._d))
    k = 0
    while env.agents:
        _, _, _, _, infos = env.step({a: np.float32([action]) for a in env.agents})
        k += 1
        got.append([infos[a]["broadcasts"] for a in env.possible_agents])
        # Each agent's last broadcast instant is simulate's, bit for bit.
        t_k = k * kmax * dt
        for i in range(net.N):
            mine = times[(agents == i) & (times <= t_k + 1e-12 * dt)]
            assert core.state.H[o_tl + i, 0] == mine.max()
        # So is the navigator.
        ys = np.einsum("imn,in->im", core._C, core._view("x_s")[:, :, 0])
        assert np.array_equal(ys, traj.navigator.y[k * kmax])
    got = np.array(got)
    assert got.sum() > 2 * net.N  # the trigger did fire after t = 0
    np.testing.assert_array_equal(got, expected)


# -- observations -------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("kw", [{}, {"observe_real": True, "graph": "star", "num_agents": 5},
                                {"scenario": "double_integrator"}, DIVERGING])  # fmt: skip
def test_observations_inside_box_and_float32(mode, kw):
    env = ncs_v0.parallel_env(action_mode=mode, **kw)
    rng = np.random.default_rng(1)
    for seed, fixed in ((0, None), (1, -1.0), (2, 1.0)):
        obs, _ = env.reset(seed=seed)
        while True:
            for a, o in obs.items():
                space = env.observation_space(a)
                assert o.dtype == np.float32 and o.shape == space.shape
                assert np.all(np.isfinite(o)) and space.contains(o), (a, o)
            if not env.agents:
                break
            if fixed is None:
                acts = random_actions(env, rng)
            elif mode == "threshold":
                acts = {a: np.float32([fixed]) for a in env.agents}
            else:
                acts = dict.fromkeys(env.agents, int(fixed > 0))
            obs, rew, *_ = env.step(acts)
            assert all(np.isfinite(r) for r in rew.values())
    lo, hi = env.core.obs_bounds()
    assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("kw", [{}, {"graph": make_graph("ring", 5, directed=True)},
                                {"scenario": "consensus",
                                 "scenario_kwargs": {"graph": "random_geometric", "num_agents": 8,
                                                     "seed": 3}},
                                {"scenario": "double_integrator"}])  # fmt: skip
def test_observation_fields(mode, kw):
    env = ncs_v0.parallel_env(action_mode=mode, horizon=3.0, **kw)
    core, net = env.core, env.network
    g = net.graph
    L = env.observation_layout
    m = net.m
    assert L.size == env.observation_space("agent_0").shape[0]
    assert L.names[:4] == ["y_s", "u_s", "last_broadcast", "gap"]
    rng = np.random.default_rng(2)
    obs, _ = env.reset(seed=9)
    acts = None
    while True:
        t = None
        for i, a in enumerate(env.possible_agents):
            o = obs[a].astype(np.float64)
            ys, last = o[L["y_s"]], o[L["last_broadcast"]]
            np.testing.assert_allclose(o[L["gap"]], ys - last, atol=1e-5)
            np.testing.assert_allclose(o[L["time"]] + o[L["time_to_go"]], 3.0, rtol=1e-6)
            t = o[L["time"]][0] if t is None else t
            assert o[L["time"]][0] == t  # every agent sees the same clock
            mask = o[L["neighbour_mask"]]
            deg = g.indptr[i + 1] - g.indptr[i]
            assert mask.sum() == deg == len(g.neighbours(i))
            np.testing.assert_array_equal(mask, np.arange(core.max_deg) < deg)
            # Neighbour slots: the sender's last broadcast minus y_s (ideal channel), then 0.
            nb = o[L["neighbours"]].reshape(core.max_deg, m)
            for slot, j in enumerate(g.neighbours(i)):
                other = obs[f"agent_{j}"].astype(np.float64)[L["last_broadcast"]]
                np.testing.assert_allclose(nb[slot], other - ys, atol=1e-5)
            assert np.all(nb[deg:] == 0.0)
            assert 0.0 <= o[L["time_since_broadcast"]][0] <= t + 1e-6
            if acts is None:  # right after reset: everybody just broadcast, no threshold yet
                assert o[L["time_since_broadcast"]][0] == 0.0 and o[L["eps_prev"]][0] == 0.0
                assert np.all(o[L["gap"]] == 0.0)
            elif mode == "threshold":
                eps = core.eps_from_action(acts[a].astype(np.float64))[0]
                assert o[L["eps_prev"]][0] == np.float32(eps)
            else:
                assert o[L["eps_prev"]][0] == 0.0
                if acts[a] == 1:  # it broadcast at the start of the step just taken
                    np.testing.assert_allclose(o[L["time_since_broadcast"]], 0.05, rtol=1e-5)
        if kw == {}:
            # Paper consensus (own-broadcast form): u_i = sum_j (last_j - last_i).
            for i, a in enumerate(env.possible_agents):
                o = obs[a].astype(np.float64)
                nb = o[L["neighbours"]]
                deg = len(g.neighbours(i))
                expect = nb.sum() + deg * o[L["gap"]][0]
                np.testing.assert_allclose(o[L["u_s"]][0], expect, atol=1e-4)
        if not env.agents:
            assert t == pytest.approx(3.0)
            break
        acts = random_actions(env, rng)
        obs, _, _, _, infos = env.step(acts)
        assert obs["agent_0"][L["time"]][0] == np.float32(infos["agent_0"]["time"])


def test_reset_x0_sets_the_initial_state():
    env = ncs_v0.parallel_env()
    x0 = np.array([1.5, -2.0, 0.25, 4.0])
    obs, infos = env.reset(seed=0, options={"x0": x0})
    L = env.observation_layout
    for i, a in enumerate(env.possible_agents):
        assert obs[a][L["y_s"]][0] == np.float32(x0[i])
        assert obs[a][L["last_broadcast"]][0] == np.float32(x0[i])
        assert infos[a]["broadcasts_total"] == 1  # the t = 0 broadcast counts
    obs2, _ = env.reset(seed=1, options={"x0": x0[:, None]})  # (N, n) works too
    assert all(np.array_equal(obs[a], obs2[a]) for a in obs)
    # Vector states: y_s = C x0.
    di = ncs_v0.parallel_env(scenario="double_integrator")
    x0 = np.random.default_rng(0).uniform(-1, 1, (4, 2))
    obs, _ = di.reset(seed=0, options={"x0": x0})
    C = di.core._C
    for i, a in enumerate(di.possible_agents):
        assert obs[a][L["y_s"]][0] == np.float32(C[i] @ x0[i])
    # In the batched core: one x0 for every copy, or one per copy.
    core = NCSCore(num_envs=2)
    obs, _ = core.reset(seed=0, options={"x0": np.stack([x0[:, 0], -x0[:, 0]])[:, :, None]})
    np.testing.assert_array_equal(obs[0, :, 0], x0[:, 0].astype(np.float32))
    np.testing.assert_array_equal(obs[1, :, 0], -x0[:, 0].astype(np.float32))


# -- rewards ------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("weights", [{}, {"comm_cost": 0.2, "error_weight": 3.0}])
def test_team_reward_decomposition(mode, weights):
    env = ncs_v0.parallel_env(action_mode=mode, **weights)
    cfg = env.core.cfg
    cap = BROADCAST_CAP_PER_SUBSTEP * cfg.substeps_per_decision
    rng = np.random.default_rng(3)
    env.reset(seed=4)
    while env.agents:
        _, rew, _, _, infos = env.step(random_actions(env, rng))
        bc = np.array([min(infos[a]["broadcasts"], cap) for a in rew], dtype=np.float64)
        e = infos["agent_0"]["nav_ideal_error"]
        assert 0.0 <= e <= ERROR_CAP
        expected = -(cfg.comm_cost * bc.mean() + cfg.error_weight * e)
        for a in rew:
            assert infos[a]["nav_ideal_error"] == e
            assert rew[a] == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_neighbourhood_reward_decomposition():
    core = NCSCore(num_envs=2, graph="star", num_agents=5, reward_scope="neighbourhood")
    A = (core.network.graph.adjacency() != 0) | np.eye(5, dtype=bool)
    core.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(30):
        _, rew, _, _, info = core.step(rng.uniform(-1, 1, (2, 5)))
        for b in range(2):
            bc = info["broadcasts"][b].astype(float)
            e = info["nav_ideal_error_agent"][b]
            for i in range(5):
                hood = A[i]
                expected = -(core.cfg.comm_cost * bc[hood].mean() + e[hood].mean())
                assert rew[b, i] == pytest.approx(expected, rel=1e-12)


def test_broadcast_mode_all_ones_and_all_zeros():
    env = ncs_v0.parallel_env(action_mode="broadcast")
    _, infos = env.reset(seed=0)
    assert all(infos[a]["broadcasts_total"] == 1 for a in infos)
    steps = 0
    while env.agents:
        _, _, _, _, infos = env.step(dict.fromkeys(env.agents, 1))
        steps += 1
        assert all(infos[a]["broadcasts"] == 1 for a in infos)
        assert all(infos[a]["broadcasts_total"] == 1 + steps for a in infos)
    env.reset(seed=0)
    while env.agents:
        _, _, _, _, infos = env.step(dict.fromkeys(env.agents, np.int64(0)))
        assert all(infos[a]["broadcasts"] == 0 for a in infos)
        assert all(infos[a]["broadcasts_total"] == 1 for a in infos)


# -- episode end --------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", MODES)
def test_divergence_terminates_and_never_pays(mode):
    env = ncs_v0.parallel_env(action_mode=mode, **DIVERGING)
    obs, _ = env.reset(seed=0, options={"x0": X0_DIVERGING})
    ret = dict.fromkeys(env.possible_agents, 0.0)
    steps = 0
    while env.agents:
        act = np.float32([0.0]) if mode == "threshold" else 1
        obs, rew, term, trunc, infos = env.step(dict.fromkeys(env.agents, act))
        steps += 1
        for a, r in rew.items():
            assert np.isfinite(r)
            ret[a] += r
        for a, o in obs.items():
            assert np.all(np.isfinite(o)) and env.observation_space(a).contains(o)
    assert steps < env.core.cfg.max_cycles
    assert all(term.values()) and not any(trunc.values())
    assert all(info["diverged"] for info in infos.values())
    assert np.isfinite(env.state()).all() and env.state_space.contains(env.state())
    # The worst possible full episode costs the worst step cost at every one of its steps.
    worst_full = -env.core.cfg.max_cycles * env.core.worst_step_cost
    assert all(r <= worst_full for r in ret.values())
    with pytest.raises(InvalidArgumentError, match="finished episode"):
        env.step({})


def test_truncation_at_max_cycles():
    env = ncs_v0.parallel_env(max_cycles=7)
    obs, _ = env.reset(seed=0)
    L = env.observation_layout
    for k in range(7):
        obs, _, term, trunc, _ = env.step({a: np.float32([0.0]) for a in env.agents})
        assert all(trunc.values()) == (k == 6) and not any(term.values())
    assert env.agents == []
    assert obs["agent_0"][L["time_to_go"]][0] == 0.0
    assert obs["agent_0"][L["time"]][0] == np.float32(0.35)


def test_autoreset_in_batched_core():
    core = NCSCore(num_envs=2, max_cycles=5)
    core.reset(seed=0)
    L = core.layout
    for k in range(5):
        obs, _, term, trunc, info = core.step(np.zeros((2, 4)))
        if k < 4:
            assert "_final" not in info and "final_observation" not in info
    assert trunc.all() and not term.any()
    assert info["_final"].tolist() == [True, True]
    final = info["final_observation"]
    assert final.shape == obs.shape and final.dtype == np.float32
    assert np.allclose(final[:, :, L["time"]], 0.25)
    assert np.all(obs[:, :, L["time"]] == 0.0)  # a fresh episode
    assert np.all(obs[:, :, L["gap"]] == 0.0)
    assert info["final_state"].shape == (2, core.state_dim)
    # The next step belongs to the new episodes.
    obs, _, term, trunc, info = core.step(np.zeros((2, 4)))
    assert not (term.any() or trunc.any()) and "_final" not in info
    assert np.allclose(obs[:, :, L["time"]], 0.05)


def test_autoreset_of_one_copy_leaves_the_other_alone():
    kw = {**DIVERGING, "max_cycles": 50}
    core = NCSCore(num_envs=2, **kw)
    calm = [0.5, 0.2, -0.1, 0.3]
    core.reset(seed=0, options={"x0": np.array([X0_DIVERGING, calm])[:, :, None]})
    single = ncs_v0.parallel_env(**kw)
    single.reset(seed=1, options={"x0": calm})
    L = core.layout
    seen_final = False
    for _ in range(20):
        obs, rew, term, _, info = core.step(np.zeros((2, 4)))
        sobs, srew, *_ = single.step({a: np.float32([0.0]) for a in single.agents})
        # Copy 1 is undisturbed by copy 0's divergence and reset.
        np.testing.assert_array_equal(obs[1], np.stack(list(sobs.values())))
        assert rew[1, 0] == srew["agent_0"]
        if "_final" in info:  # copy 0 diverges (maybe again after its reset), copy 1 never
            assert info["_final"].tolist() == [True, False]
            assert term[0].all() and info["diverged"][0].all() and not term[1].any()
            assert np.all(obs[0, :, L["time"]] == 0.0)
            assert np.all(np.isfinite(info["final_observation"][0]))
            assert info["final_observation"][0, 0, L["time"]][0] > 0
            seen_final = True
        else:
            assert not term.any()
    assert seen_final


def test_without_autoreset_a_finished_copy_stays_finished():
    core = NCSCore(num_envs=2, autoreset=False, max_cycles=3)
    core.reset(seed=0)
    for _ in range(3):
        obs, *_ = core.step(np.zeros((2, 4)))
    for _ in range(2):
        obs2, rew, term, trunc, info = core.step(np.zeros((2, 4)))
        assert np.array_equal(obs, obs2) and np.all(rew == 0.0)
        assert trunc.all() and not term.any() and np.all(info["broadcasts"] == 0)
    assert np.all(core.state.kstep == 150)


# -- bad input ----------------------------------------------------------------------------------
def test_unknown_keyword_lists_the_valid_ones():
    with pytest.raises(ArgumentTypeError, match=r"unknown keyword.*'horizn'") as exc:
        ncs_v0.parallel_env(horizn=5.0)
    for name in ("horizon", "decision_period", "action_mode", "render_mode", "scenario"):
        assert repr(name) in str(exc.value)
    with pytest.raises(ArgumentTypeError, match=r"valid are .*'num_envs'"):
        ncs_v0.batched_env(num_envs=2, horizn=5.0)
    with pytest.raises(ArgumentTypeError, match="horizn"):
        ncs_v0.gym_env(horizn=5.0)
    with pytest.raises(TypeError):  # keyword-only
        ncs_v0.NCSParallelEnv("paper")


@pytest.mark.parametrize(
    ("kw", "error", "pattern"),
    [
        ({"scenario": "paper", "graph": "ring"}, InvalidArgumentError,
         r"graph does not apply to scenario 'paper' \(its parameters: \['uncertainty'"),
        ({"scenario": "paper", "num_agents": 6}, InvalidArgumentError, "does not apply"),
        ({"scenario": "consensus", "num_agents": 6, "scenario_kwargs": {"num_agents": 5}},
         InvalidArgumentError, "both directly and in scenario_kwargs"),
        ({"network": navenv.scenarios.paper(), "omega": 3.0}, InvalidArgumentError, "not both"),
        ({"network": navenv.scenarios.paper(), "scenario": "paper"}, InvalidArgumentError,
         "not both"),
        ({"network": navenv.scenarios.paper(), "scenario_kwargs": {"omega": 2.0}},
         InvalidArgumentError, "scenario_kwargs"),
        ({"network": "paper"}, ArgumentTypeError, "Network"),
        ({"decision_period": 0.05, "substep": 0.003}, StepSizeError, "integer"),
        ({"decision_period": 0.0}, InvalidArgumentError, "decision_period"),
        ({"substep": "1e-3"}, ArgumentTypeError, "substep"),
        ({"horizon": 5.0, "max_cycles": 100}, InvalidArgumentError, "not both"),
        ({"horizon": 1.01}, StepSizeError, "horizon"),
        ({"max_cycles": 0}, ArgumentTypeError, "max_cycles"),
        ({"max_cycles": 2.5}, ArgumentTypeError, "max_cycles"),
        ({"action_mode": "continuous"}, InvalidArgumentError, "'continuous'"),
        ({"eps_min": 0.5, "eps_max": 0.5}, InvalidArgumentError, "eps_min < eps_max"),
        ({"eps_min": 1.0, "eps_max": 0.5}, InvalidArgumentError, "eps_min < eps_max"),
        ({"eps_min": -1.0}, InvalidArgumentError, "eps_min"),
        ({"comm_cost": -0.1}, InvalidArgumentError, "comm_cost"),
        ({"reward_scope": "selfish"}, InvalidArgumentError, "reward_scope"),
        ({"x0_low": 1.0, "x0_high": 0.0}, InvalidArgumentError, "x0_low"),
        ({"x0_sampler": 3}, ArgumentTypeError, "x0_sampler"),
        ({"render_mode": "video"}, InvalidArgumentError, "render_mode"),
        ({"scenario": "nope"}, InvalidArgumentError, "nope"),
    ],
)
def test_bad_constructor_arguments(kw, error, pattern):
    with pytest.raises(error, match=pattern):
        ncs_v0.parallel_env(**kw)


@pytest.mark.parametrize(
    ("mode", "agent", "value", "pattern"),
    [
        ("threshold", "agent_2", np.float32([np.nan]), "agent_2.*nan"),
        ("threshold", "agent_1", np.inf, "agent_1.*inf"),
        ("threshold", "agent_3", -np.inf, "agent_3.*-inf"),
        ("threshold", "agent_0", 1.5, r"agent_0.*1\.5.*\[-1, 1\]"),
        ("threshold", "agent_3", np.array([-2.0]), r"agent_3.*-2\.0"),
        ("threshold", "agent_1", "0.3", "agent_1.*'0.3'"),
        ("threshold", "agent_1", np.array(["a"]), "agent_1.*'a'"),
        ("threshold", "agent_0", None, "agent_0.*None"),
        ("threshold", "agent_2", np.array([0.1, 0.2]), r"agent_2.*single value"),
        ("threshold", "agent_2", 1j, "agent_2.*1j"),
        ("broadcast", "agent_1", 0.5, r"agent_1.*0\.5.*0.*1"),
        ("broadcast", "agent_0", 2, r"agent_0.*2\.0"),
        ("broadcast", "agent_2", -1, r"agent_2.*-1\.0"),
        ("broadcast", "agent_3", np.nan, "agent_3.*nan"),
        ("broadcast", "agent_0", "1", "agent_0.*'1'"),
    ],
)
def test_bad_action_names_agent_and_value(mode, agent, value, pattern):
    env = ncs_v0.parallel_env(action_mode=mode)
    env.reset(seed=0)
    good = np.float32([0.0]) if mode == "threshold" else 0
    acts = dict.fromkeys(env.agents, good)
    acts[agent] = value
    with pytest.raises(ActionError, match=pattern):
        env.step(acts)
    env.step(dict.fromkeys(env.agents, good))  # the env is still usable


@pytest.mark.parametrize("mode", MODES)
def test_missing_and_extra_agents(mode):
    env = ncs_v0.parallel_env(action_mode=mode)
    env.reset(seed=0)
    good = np.float32([0.0]) if mode == "threshold" else 0
    acts = dict.fromkeys(env.agents, good)
    del acts["agent_2"]
    with pytest.raises(ActionError, match=r"missing agents \['agent_2'\]"):
        env.step(acts)
    acts = dict.fromkeys(env.agents, good)
    acts["agent_9"] = good
    with pytest.raises(ActionError, match=r"unexpected agents \['agent_9'\]"):
        env.step(acts)
    with pytest.raises(ActionError, match="dict"):
        env.step([good] * 4)


@pytest.mark.parametrize(
    ("mode", "values"),
    [
        ("threshold", [np.float64(0.3), np.int64(1), -1, 0.5, np.float32(-0.25),
                       np.array([0.7], dtype=np.float64), np.array([[0.1]]), np.int8(0),
                       np.float16(0.5), 1.0 + 1e-9]),
        ("broadcast", [np.int64(1), np.int64(0), 1, 0, np.float64(1.0), np.float32(0.0),
                       np.array([1]), np.uint8(1), True, np.array(0, dtype=np.int32)]),
    ],
)  # fmt: skip
def test_numpy_scalars_that_cast_safely_are_accepted(mode, values):
    # Each numpy scalar or one-element array acts exactly as the Python number it holds.
    env, plain = ncs_v0.parallel_env(action_mode=mode), ncs_v0.parallel_env(action_mode=mode)
    env.reset(seed=0)
    plain.reset(seed=0)
    for v in values:
        number = np.asarray(v).item()
        number = float(min(max(number, -1.0), 1.0)) if mode == "threshold" else int(number)
        got, want = env.step(dict.fromkeys(env.agents, v)), plain.step(
            dict.fromkeys(plain.agents, number))
        for a in env.agents:
            np.testing.assert_array_equal(got[0][a], want[0][a])
            assert got[1][a] == want[1][a], (v, number)


def test_batched_and_gym_action_errors():
    core = NCSCore(num_envs=3)
    core.reset(seed=0)
    bad = np.zeros((3, 4))
    bad[1, 2] = np.nan
    with pytest.raises(ActionError, match=r"agent 'agent_2' of copy 1.*nan"):
        core.step(bad)
    bad[1, 2] = -1.2
    with pytest.raises(ActionError, match=r"agent 'agent_2' of copy 1.*-1\.2"):
        core.step(bad)
    with pytest.raises(ActionError, match=r"shape \(3, 4\)"):
        core.step(np.zeros((3, 5)))
    with pytest.raises(ActionError, match="dtype"):
        core.step(np.full((3, 4), "x"))
    core.step(np.zeros((3, 4, 1), dtype=np.float32))
    core.step(np.zeros((3, 4), dtype=np.int64))
    with pytest.raises(InvalidArgumentError, match="before reset"):
        NCSCore().step(np.zeros((1, 4)))
    gym = ncs_v0.gym_env()
    with pytest.raises(InvalidArgumentError, match="reset"):
        gym.step(np.zeros(4))
    gym.reset(seed=0)
    with pytest.raises(ActionError, match=r"shape \(4,\)"):
        gym.step(np.zeros(3))
    with pytest.raises(ActionError, match=r"agent 'agent_3'.*2\.0"):
        gym.step(np.array([0, 0, 0, 2.0]))
    gb = ncs_v0.gym_env(action_mode="broadcast")
    gb.reset(seed=0)
    with pytest.raises(ActionError, match=r"agent 'agent_1'.*0\.5"):
        gb.step(np.array([0, 0.5, 0, 1]))


def test_bad_reset_arguments():
    env = ncs_v0.parallel_env()
    with pytest.raises(InvalidArgumentError, match="x0"):
        env.reset(seed=0, options={"x0": [1.0, 2.0]})
    with pytest.raises(InvalidArgumentError, match="finite"):
        env.reset(seed=0, options={"x0": [1.0, np.nan, 0.0, 0.0]})
    with pytest.raises(ArgumentTypeError, match="seed"):
        env.reset(seed=-1)
    with pytest.raises(ArgumentTypeError, match="seed"):
        env.reset(seed=1.5)
    with pytest.raises(ArgumentTypeError, match="options"):
        env.reset(seed=0, options=[1])
    with pytest.warns(UserWarning, match="X0"):
        env.reset(seed=0, options={"X0": [0.0] * 4})
    with pytest.raises(InvalidArgumentError, match="before reset"):
        ncs_v0.parallel_env().state()


# -- state, metadata, rendering, copies ---------------------------------------------------------
@pytest.mark.parametrize("mode", MODES)
def test_state_and_state_space(mode):
    env = ncs_v0.parallel_env(action_mode=mode, graph="ring", num_agents=6)
    space = env.state_space  # from __init__, before any reset
    assert isinstance(space, gymnasium.spaces.Box) and space.dtype == np.float32
    assert space.shape == (env.core.state_dim,)
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    assert callable(env.state)
    env.reset(seed=0)
    s = env.state()
    assert s.dtype == np.float32 and space.contains(s)
    assert s[-1] == 0.0  # the time
    rng = np.random.default_rng(0)
    for _ in range(10):
        env.step(random_actions(env, rng))
        assert space.contains(env.state())
    assert env.state()[-1] == np.float32(0.5)
    aec = parallel_to_aec(env)
    assert aec.state_space is space


def test_metadata_is_never_mutated():
    cls_meta = copy.deepcopy(ncs_v0.NCSParallelEnv.metadata)
    assert cls_meta["name"] == "ncs_v0" and cls_meta["is_parallelizable"] is True
    assert set(cls_meta["render_modes"]) == {"human", "rgb_array", "ansi"}
    assert cls_meta["render_fps"] > 0
    e1 = ncs_v0.parallel_env(render_mode="ansi")
    e1.metadata["render_modes"].append("bogus")
    e1.metadata["name"] = "changed"
    e2 = ncs_v0.parallel_env()
    assert e2.metadata == cls_meta and ncs_v0.NCSParallelEnv.metadata == cls_meta
    ncs_v0.env(render_mode="rgb_array").reset(seed=0)
    parallel_to_aec(ncs_v0.parallel_env()).metadata["render_modes"].append("x")
    assert ncs_v0.NCSParallelEnv.metadata == cls_meta
    g1 = ncs_v0.gym_env()
    g1.metadata["render_modes"].append("bogus")
    assert ncs_v0.gym_env().metadata == ncs_v0.NCSGymEnv.metadata
    assert "bogus" not in ncs_v0.NCSGymEnv.metadata["render_modes"]


def test_render_modes():
    env = ncs_v0.parallel_env(render_mode="rgb_array", graph="ring", num_agents=6)
    img = env.render()  # before reset: a blank picture, still an image
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    env.reset(seed=0)
    for _ in range(5):
        env.step({a: np.float32([0.0]) for a in env.agents})
    img = env.render()
    assert isinstance(img, np.ndarray) and img.dtype == np.uint8
    assert img.ndim == 3 and img.shape[2] == 3 and img.shape[0] > 50 and img.shape[1] > 50
    assert img.std() > 0
    env.close()
    txt = ncs_v0.parallel_env(render_mode="ansi")
    txt.reset(seed=0)
    txt.step({a: np.float32([0.0]) for a in txt.agents})
    out = txt.render()
    assert isinstance(out, str) and "t=" in out and "0.050" in out
    assert ncs_v0.parallel_env().render() is None  # no render_mode: a warning, nothing else
    gym = ncs_v0.gym_env(render_mode="rgb_array")
    gym.reset(seed=0)
    gym.step(np.zeros(4, dtype=np.float32))
    assert gym.render().shape == img.shape


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
@pytest.mark.parametrize("mode", MODES)
def test_copies_continue_bit_identically(how, mode):
    def clone(obj):
        return copy.deepcopy(obj) if how == "deepcopy" else pickle.loads(pickle.dumps(obj))

    env = ncs_v0.parallel_env(action_mode=mode, render_mode="ansi")
    rng = np.random.default_rng(0)
    env.reset(seed=3)
    for _ in range(10):
        env.step(random_actions(env, rng))
    twin = clone(env)
    assert twin.agents == env.agents and twin.np_random is twin.core._rngs[0]
    assert np.array_equal(twin.state(), env.state())
    for _ in range(40):
        acts = random_actions(env, rng)
        assert_same_step(env.step(acts), twin.step(acts))
    assert twin.render() == env.render()
    # Seeds drawn later continue identically too (the random stream was copied).
    assert_same_step(env.reset(), twin.reset())
    # The batched core and the single-agent view as well.
    core = NCSCore(num_envs=2, action_mode=mode)
    core.reset(seed=1)
    core.step(np.ones((2, 4)))
    c2 = clone(core)
    for _ in range(5):
        r1, r2 = core.step(np.ones((2, 4))), c2.step(np.ones((2, 4)))
        assert all(np.array_equal(a, b) for a, b in zip(r1[:4], r2[:4], strict=True))
    gym = ncs_v0.gym_env(action_mode=mode)
    gym.reset(seed=2)
    g2 = clone(gym)
    act = gym.action_space.sample()
    o1, o2 = gym.step(act)[0], g2.step(act)[0]
    assert np.array_equal(o1, o2)


def test_gym_view_matches_parallel_view():
    par = ncs_v0.parallel_env()
    gym = ncs_v0.gym_env()
    pobs, _ = par.reset(seed=8)
    gobs, _ = gym.reset(seed=8)
    assert gym.np_random is gym.core._rngs[0]
    np.testing.assert_array_equal(gobs, np.stack([pobs[a] for a in par.possible_agents]))
    rng = np.random.default_rng(1)
    for _ in range(200):
        act = rng.uniform(-1, 1, 4).astype(np.float32)
        pobs, prew, pterm, ptrunc, _ = par.step({a: act[i : i + 1] for i, a in
                                                  enumerate(par.possible_agents)})  # fmt: skip
        gobs, grew, gterm, gtrunc, ginfo = gym.step(act)
        np.testing.assert_array_equal(gobs, np.stack(list(pobs.values())))
        assert grew == pytest.approx(np.mean(list(prew.values())), rel=1e-12)
        assert gobs in gym.observation_space
        assert gterm == any(pterm.values()) and gtrunc == any(ptrunc.values())
        assert ginfo["broadcasts"].shape == (4,)
    assert gtrunc and not par.agents
    with pytest.raises(InvalidArgumentError, match="finished"):
        gym.step(act)


def test_max_cycles_and_horizon():
    assert ncs_v0.parallel_env(max_cycles=4).core.cfg.horizon == pytest.approx(0.2)
    env = ncs_v0.parallel_env(horizon=2.0, decision_period=0.1, substep=0.002)
    assert env.core.cfg.max_cycles == 20 and env.core.cfg.substeps_per_decision == 50
    env.reset(seed=0)
    n = 0
    while env.agents:
        env.step({a: np.float32([0.0]) for a in env.agents})
        n += 1
    assert n == 20
    assert re.search(r"ncs_v0", str(env))


@pytest.mark.parametrize("value", [True, np.bool_(False), np.array([True])])
def test_booleans_are_refused_as_thresholds_and_taken_as_broadcast_decisions(value):
    env = navenv.parallel_env(action_mode="threshold")
    env.reset(seed=0)
    with pytest.raises(ActionError, match=r"booleans are broadcast decisions.*'broadcast'"):
        env.step({a: value for a in env.agents})
    core = NCSCore(2, action_mode="threshold")
    core.reset(seed=0)
    with pytest.raises(ActionError, match="booleans are broadcast decisions"):
        core.step(np.ones((2, 4), dtype=bool))
    env = navenv.parallel_env(action_mode="broadcast")
    env.reset(seed=0)
    _, _, _, _, infos = env.step({a: value for a in env.agents})
    assert all(infos[a]["broadcasts"] == int(bool(np.asarray(value).item())) for a in infos)


def test_step_before_the_first_reset_says_so():
    with pytest.raises(InvalidArgumentError, match=r"before reset\(\)"):
        navenv.parallel_env().step({})
    with pytest.raises(InvalidArgumentError, match=r"before reset\(\)"):
        ncs_v0.gym_env().step(np.zeros(4))
    env = navenv.parallel_env(horizon=0.05)
    env.reset(seed=0)
    env.step({a: 0.0 for a in env.agents})
    with pytest.raises(InvalidArgumentError, match="finished episode"):
        env.step({})


def test_trajectory_is_public_and_needs_a_render_mode():
    env = navenv.parallel_env(render_mode="rgb_array", horizon=0.5)
    env.reset(seed=0)
    while env.agents:
        env.step({a: 0.0 for a in env.agents})
    traj = env.trajectory()
    assert traj.t[0] == 0.0 and len(traj.t) == 11
    assert traj.navigator.y.shape[0] == len(traj.t)
    with pytest.raises(InvalidArgumentError, match="render_mode"):
        navenv.parallel_env().trajectory()


@pytest.mark.parametrize(("spec", "kwargs"), [
    ("event:0.4", {}), ("event:0.2", {"observe_age": True, "horizon": 2.0}),
    ("periodic:0.5", {"action_mode": "broadcast"}), ("combined:0.01,0.2,0.5,0.04", {}),
    ("decaying:0.01,0.3,0.5", {"observe_age": True})])  # fmt: skip
def test_an_episode_on_the_batched_core_is_the_envs_episode_bit_for_bit(spec, kwargs):
    # The main job draws its episode figure on the batched core (so that it never compiles the
    # one-copy kernel): the figure must be the PettingZoo env's episode.
    from agents.spec import make_policy

    env = navenv.parallel_env(render_mode="rgb_array", **kwargs)
    policy = make_policy(spec)
    obs, _ = env.reset(seed=10**6)
    policy.bind(env)
    policy.reset(seed=10**6)
    while env.agents:
        obs, *_ = env.step(policy.act_dict(obs, env))
    want = env.trajectory()
    got = ncs_v0.episode_on_core(make_policy(spec), 10**6, **kwargs)
    assert len(want.broadcasts) > 4 and got.broadcasts == want.broadcasts
    np.testing.assert_array_equal(got.t, want.t)
    for layer in ("ideal", "navigator", "real"):
        np.testing.assert_array_equal(getattr(got, layer).y, getattr(want, layer).y)
    np.testing.assert_array_equal(got.error(), want.error())


def test_a_named_scenario_takes_its_own_keywords_directly():
    env = navenv.parallel_env(scenario="consensus", num_agents=10)
    assert len(env.possible_agents) == 10
    same = navenv.parallel_env(scenario="consensus", scenario_kwargs={"num_agents": 6},
                               graph="line")  # fmt: skip
    assert len(same.possible_agents) == 6 and same.core.network.graph.name == "line"
    assert np.all(navenv.parallel_env(scenario="paper", omega=3.0).core.network.omega == 3.0)


def test_a_registered_scenario_works_by_name_everywhere():
    from navenv import scenarios as S

    S.register_scenario("test_ring5", lambda **kw: S.consensus(5, "ring", **kw), overwrite=True)
    assert "test_ring5" in S.scenario_names()
    assert len(navenv.parallel_env(scenario="test_ring5").possible_agents) == 5
    assert S.scenario_parameters("consensus")[:2] == ["num_agents", "graph"]
    with pytest.raises(InvalidArgumentError, match=r"already registered.*overwrite=True"):
        S.register_scenario("paper", S.paper)
