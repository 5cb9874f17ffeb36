"""The compiled step of the environment core (``navenv._env_kernel``) against the numpy
formulas it replaced, the dict view's conversions of actions, and the freshness of what a step
returns."""

from __future__ import annotations

import math

import numpy as np
import pytest

import navenv
from navenv import _kernel as K
from navenv import ncs_v0
from navenv.env_core import BROADCAST_CAP_PER_SUBSTEP, ERROR_CAP, NCSCore
from navenv.errors import ActionError

MODES = ("threshold", "broadcast")
DIVERGING = {"scenario_kwargs": {"uncertainty": "paper_II", "omega": 0.5}}


def vector_network():
    """Three agents with n = 3, m = 2 and a controller state (p = 1): every sum has >= 2 terms."""
    models = [navenv.AgentModel.random(3, 2, seed=s) for s in (1, 2, 3)]
    alg = navenv.algorithms.LinearAlgorithm(p=1, Hz=0.1 * np.ones((2, 1)), Gz=-np.eye(1),
                                            Gy=0.2 * np.ones((1, 2)))  # fmt: skip
    return navenv.Network(models=models, graph=navenv.graph.ring(3), algorithm=alg)


CONFIGS = {
    "paper": {},
    "star5 observe_real": {"graph": "star", "num_agents": 5, "observe_real": True},
    "double_integrator": {"scenario": "double_integrator"},
    "vector p=1": {"network": vector_network(), "observe_real": True, "horizon": 1.0,
                   "decision_period": 0.1, "substep": 0.002},
    "diverging neighbourhood": {**DIVERGING, "reward_scope": "neighbourhood"},
}


def numpy_observations(core: NCSCore) -> np.ndarray:
    """The observation formulas in numpy (the implementation the compiled one replaced)."""
    N, m, B, L, cfg, st = core.N, core.m, core.B, core.layout, core.cfg, core.state
    alg, H = core._alg, st.H
    o_own, o_agg, o_tl, _, o_held = (int(v) for v in K.held_offsets(N, m, core._d))

    def out(block):
        return np.einsum("imn,inb->imb", core._C, core._view(block))

    ys = out("x_s")
    own = H[o_own : o_own + N * m].reshape(N, m, B)
    agg = H[o_agg : o_agg + N * m].reshape(N, m, B)
    u = (np.einsum("ijk,ikb->ijb", alg.Hy, ys) + np.einsum("ijk,ikb->ijb", alg.Ho, own)
         + np.einsum("ijk,ikb->ijb", alg.Hn, agg) + alg.h0[:, :, None])  # fmt: skip
    if core.p:
        u = u + np.einsum("ijk,ikb->ijb", alg.Hz, core._view("z_s"))
    t = st.kstep * cfg.substep
    to_go = (cfg.max_cycles * cfg.substeps_per_decision - st.kstep) * cfg.substep
    obs = np.zeros((B, N, L.size))
    obs[:, :, L["y_s"]] = ys.transpose(2, 0, 1)
    obs[:, :, L["u_s"]] = u.transpose(2, 0, 1)
    obs[:, :, L["last_broadcast"]] = own.transpose(2, 0, 1)
    obs[:, :, L["gap"]] = (ys - own).transpose(2, 0, 1)
    obs[:, :, L["time_since_broadcast"]] = (t[None, :] - H[o_tl : o_tl + N]).T[:, :, None]
    obs[:, :, L["time"]] = t[:, None, None]
    obs[:, :, L["time_to_go"]] = to_go[:, None, None]
    obs[:, :, L["eps_prev"]] = core._eps_prev.T[:, :, None]
    held = H[o_held : o_held + core.network.graph.num_links * m].reshape(-1, m, B)
    nb = np.where(core._nb_mask[:, :, None, None], held[core._nb_link] - ys[:, None], 0.0)
    obs[:, :, L["neighbours"]] = nb.transpose(3, 0, 1, 2).reshape(B, N, -1)
    obs[:, :, L["neighbour_mask"]] = core._nb_mask[None]
    if cfg.observe_real:
        obs[:, :, L["y_real"]] = out("x").transpose(2, 0, 1)
    lo, hi = core.obs_bounds()
    np.nan_to_num(obs, copy=False, nan=0.0)
    return np.clip(obs, lo.astype(np.float64), hi.astype(np.float64)).astype(np.float32)


def random_batch_actions(core, rng):
    if core.cfg.action_mode == "threshold":
        return rng.uniform(-1, 1, (core.B, core.N))
    return rng.integers(0, 2, (core.B, core.N))


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("name", list(CONFIGS))
def test_observations_match_the_numpy_formulas(name, mode):
    """Bit for bit, with B = 3 (einsum sums over a batch axis in index order, as the kernel
    does), along an episode and on states holding values the bounds and NaN rule must catch."""
    core = NCSCore(3, action_mode=mode, **CONFIGS[name])
    obs, _ = core.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(6):
        np.testing.assert_array_equal(obs, numpy_observations(core))
        obs, *_ = core.step(random_batch_actions(core, rng))
    st = core.state
    st.H[:, 1] *= 1e4  # beyond the bounds
    st.H[0, 2] = np.nan
    st.X[:, 0] = -0.0
    st.H[:, 0] = -0.0
    with np.errstate(invalid="ignore"):
        expected = numpy_observations(core)
    got = core._observe()
    np.testing.assert_array_equal(got, expected)
    assert not np.isnan(got).any()
    np.testing.assert_array_equal(np.signbit(got), np.signbit(expected))


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("scope", ["team", "neighbourhood"])
def test_rewards_and_infos_follow_their_formulas(mode, scope):
    core = NCSCore(4, action_mode=mode, reward_scope=scope, max_cycles=12, **DIVERGING)
    x0 = np.array([[5.0, -5.0, 5.0, -5.0], [0.5, 0.2, -0.1, 0.3]] * 2)[:, :, None]
    core.reset(seed=1, options={"x0": x0})
    cfg, rng = core.cfg, np.random.default_rng(2)
    cap = BROADCAST_CAP_PER_SUBSTEP * cfg.substeps_per_decision
    hood = core._hood
    for _ in range(15):
        live = ~(core._diverged | core._truncated)
        _, rew, term, trunc, info = core.step(random_batch_actions(core, rng))
        bc = np.minimum(info["broadcasts"], cap).astype(np.float64)  # (B, N)
        e_agent = info["nav_ideal_error_agent"]
        assert np.all((0.0 <= e_agent) & (e_agent <= ERROR_CAP))
        if scope == "team":
            expected = -(cfg.comm_cost * bc.T.mean(axis=0) + cfg.error_weight
                         * info["nav_ideal_error"][:, 0])[:, None] * np.ones(core.N)  # fmt: skip
        else:
            bc_t, e_t = np.ascontiguousarray(bc.T), np.ascontiguousarray(e_agent.T)
            expected = -(cfg.comm_cost * (hood @ bc_t) + cfg.error_weight * (hood @ e_t)).T
        ended_now = info.get("_final", np.zeros(core.B, dtype=bool)) & term[:, 0]
        expected[ended_now] -= cfg.max_cycles * core.worst_step_cost
        expected[~live] = 0.0
        np.testing.assert_array_equal(rew, expected)
        assert np.array_equal(term, info["diverged"]) and term is not info["diverged"]
        assert trunc.dtype == term.dtype == np.bool_


def test_single_env_equals_batched_copy_with_long_sums():
    """n = 3: copy b of the batched core seeded s is the single env seeded s + b, bit for bit
    (the numpy version summed such contractions in another order when B = 1)."""
    kw = CONFIGS["vector p=1"]
    B = 2
    core = NCSCore(B, **kw)
    singles = [ncs_v0.parallel_env(**kw) for _ in range(B)]
    cobs, _ = core.reset(seed=3)
    obs = [env.reset(seed=3 + b)[0] for b, env in enumerate(singles)]
    rng = np.random.default_rng(5)
    for _ in range(8):
        for b in range(B):
            np.testing.assert_array_equal(np.stack(list(obs[b].values())), cobs[b])
        act = rng.uniform(-1, 1, (B, core.N))
        cobs, *_ = core.step(act)
        obs = [env.step({a: act[b, i] for i, a in enumerate(env.agents)})[0]
               for b, env in enumerate(singles)]  # fmt: skip


@pytest.mark.parametrize("mode", MODES)
def test_returned_arrays_and_dicts_are_new_each_step(mode):
    core = NCSCore(2, action_mode=mode, max_cycles=3)
    core.reset(seed=0)
    first = core.step(np.zeros((2, 4)))
    kept = [np.array(v, copy=True) for v in first[:4]]
    kept_info = {k: v.copy() for k, v in first[4].items()}
    second = core.step(np.ones((2, 4)))
    for old, copy_ in zip(first[:4], kept, strict=True):
        np.testing.assert_array_equal(old, copy_)
    for k, v in first[4].items():
        np.testing.assert_array_equal(v, kept_info[k])
    for a, b in zip(first[:4], second[:4], strict=True):
        assert not np.shares_memory(a, b)
    env = ncs_v0.parallel_env(action_mode=mode)
    env.reset(seed=0)
    act = {a: np.float32([0.5]) if mode == "threshold" else 1 for a in env.agents}
    obs, rew, term, trunc, infos = env.step(act)
    saved = {a: o.copy() for a, o in obs.items()}
    obs2, _, _, _, infos2 = env.step(act)
    for a in env.possible_agents:
        np.testing.assert_array_equal(obs[a], saved[a])
        assert not np.shares_memory(obs[a], obs2[a])
        assert infos[a] is not infos2[a]
        assert type(rew[a]) is float and type(term[a]) is bool and type(trunc[a]) is bool
        for key, kind in (("broadcasts", int), ("broadcasts_total", int), ("diverged", bool),
                          ("nav_ideal_error", float), ("time", float)):  # fmt: skip
            assert type(infos[a][key]) is kind, key
    assert len({id(d) for d in infos.values()}) == len(infos)


general_action_value = ncs_v0._general_action_value


ACTION_VALUES = [
    0.25, -1.0, 1, 0, True, False, 2**62, 2**63, 2**64, -(2**63), -(2**63) - 1, math.nan,
    math.inf, np.float64(0.1), np.float32(0.1), np.float16(0.1), np.int8(-3), np.uint64(2**64 - 1),
    np.int64(1), np.bool_(True), np.array(0.1, dtype=np.float32), np.array([0.1]),
    np.array([[1]], dtype=np.uint8), np.array([True]), np.array([2**64 - 1], dtype=np.uint64),
    np.array([0.1], dtype=np.longdouble), np.array([1, 2]), np.array([]), [0.5], (1,), [[0.5]],
    "0.5", None, 1 + 2j, np.complex64(1), np.array([1j]), object(), np.timedelta64(1, "s"),
    np.datetime64("2020-01-01"), {"a": 1},
]  # fmt: skip


@pytest.mark.parametrize(
    "v", ACTION_VALUES, ids=[f"{k}-{type(v).__name__}" for k, v in enumerate(ACTION_VALUES)]
)
def test_action_conversion_shortcuts_agree_with_the_general_path(v):
    try:
        expected = general_action_value("agent_0", v)
    except Exception as exc:  # ActionError, or a TypeError from float() (timedelta)
        with pytest.raises(type(exc)) as got:
            ncs_v0._action_value("agent_0", v)
        assert str(got.value) == str(exc)
        return
    got = ncs_v0._action_value("agent_0", v)
    assert type(got) is float
    assert got == expected or (math.isnan(got) and math.isnan(expected))


@pytest.mark.parametrize("mode", MODES)
def test_action_errors_report_the_first_non_finite_then_the_first_invalid(mode):
    core = NCSCore(3, action_mode=mode)
    core.reset(seed=0)
    a = np.zeros((3, 4))
    a[0, 2] = 7.0
    a[2, 1] = np.nan
    a[1, 3] = np.inf
    with pytest.raises(ActionError, match=r"agent 'agent_3' of copy 1 has a non-finite action inf"):
        core.step(a)
    a[1, 3] = a[2, 1] = 0.0
    with pytest.raises(ActionError, match=r"agent 'agent_2' of copy 0 has action 7.0"):
        core.step(a)
    a[0, 2] = 1.0 + 1e-7 if mode == "threshold" else 1.0
    core.step(a)  # inside the slack (threshold) or a valid 0/1 (broadcast)
    env = ncs_v0.parallel_env(action_mode=mode)
    env.reset(seed=0)
    bad = {a: 0 for a in env.agents} | {"agent_1": -2.0}
    with pytest.raises(ActionError, match=r"agent 'agent_1' has action -2.0"):
        env.step(bad)
    with pytest.raises(ActionError, match=r"missing agents \['agent_3'\] and unexpected agents"):
        env.step({a: 0 for a in env.agents[:3]} | {"agent_9": 0})


def test_eps_from_action_is_the_clipped_log_scale():
    core = NCSCore(1)
    lo, hi = math.log(core.cfg.eps_min), math.log(core.cfg.eps_max)
    a = np.random.default_rng(0).uniform(-1.5, 1.5, (1000, 3))
    expected = np.clip(np.exp(lo + (np.clip(a, -1, 1) + 1.0) * 0.5 * (hi - lo)),
                       core.cfg.eps_min, core.cfg.eps_max)  # fmt: skip
    np.testing.assert_array_equal(core.eps_from_action(a), expected)
    assert type(core.eps_from_action(np.float32(0.3))) is np.float64
    assert core.eps_from_action([-1.0, 1.0]).shape == (2,)
    assert core.eps_from_action(3.0) == core.eps_from_action(1.0) <= core.cfg.eps_max


def test_navigator_input_is_the_observed_u_s():
    core = NCSCore(2, graph="star", num_agents=5)
    core.reset(seed=0)
    core.step(np.zeros((2, 5)))
    u = core.navigator_input()
    obs = core._observe()
    L = core.layout
    np.testing.assert_array_equal(obs[:, :, L["u_s"]], u.transpose(2, 0, 1).astype(np.float32))
