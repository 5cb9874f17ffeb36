"""Policies (agents/): each rule on hand-built observations (fields set by name), the numpy
rules against the compiled ones through the env, the policy grammar and the SB3 loader."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

import navenv
from agents import (
    Always,
    Centralized,
    DecayingTrigger,
    EventTrigger,
    Never,
    Periodic,
    PolicyModeError,
    Random,
    StateTrigger,
    make_policy,
    parse_sweep,
    sweep_names,
)
from navenv import triggers as T
from navenv.dynamics import local_layout
from navenv.env_core import NCSCore
from navenv.errors import InvalidArgumentError, ShapeError, UnknownNameError

N = 4


@pytest.fixture(scope="module")
def thr_core():
    return NCSCore(1, autoreset=False, action_mode="threshold")


@pytest.fixture(scope="module")
def bc_core():
    return NCSCore(1, autoreset=False, action_mode="broadcast")


def make_obs(core, B=1, **fields):
    """Observations (B, N, D) with the named fields set (values (N,), (B, N) or per-agent
    vectors (N, k) for the multi-entry fields); the rest 0."""
    lay = core.layout
    obs = np.zeros((B, core.N, lay.size), dtype=np.float32)
    for name, value in fields.items():
        sl = lay[name]
        width = sl.stop - sl.start
        v = np.asarray(value, dtype=np.float64)
        if width == 1:
            v = np.broadcast_to(v, (B, core.N))[..., None]
        else:
            v = np.broadcast_to(v, (B, core.N, width))
        obs[:, :, sl] = v
    return obs


def at_time(core, t, **fields):
    return make_obs(core, time=t, time_to_go=core.cfg.horizon - t, **fields)


# ---------------------------------------------------------------------------------------------
# Each rule on hand-built observations
# ---------------------------------------------------------------------------------------------


def test_event_threshold_mode_is_the_constant_action(thr_core):
    pol = EventTrigger(0.3).bind(thr_core)
    assert pol.modes == ("threshold", "broadcast", "native", "threshold_force")
    assert not pol.needs_state
    obs = at_time(thr_core, 1.25, gap=[0.0, 0.5, -2.0, 0.29])
    a = pol.act(obs)
    assert a.shape == (1, N) and a.dtype == np.float32
    np.testing.assert_array_equal(a, np.full((1, N), thr_core.action_from_eps(0.3)))
    np.testing.assert_allclose(thr_core.eps_from_action(a), 0.3, rtol=1e-6)


def test_event_broadcast_mode_fires_when_the_gap_reaches_eps(bc_core):
    pol = EventTrigger(0.3).bind(bc_core)
    obs = at_time(bc_core, 1.0, gap=[0.1, 0.3, -0.35, 0.2999])
    np.testing.assert_array_equal(pol.act(obs), [[0, 1, 1, 0]])
    assert pol.act(obs).dtype == np.int64


def test_event_per_agent_eps(bc_core, thr_core):
    eps = [0.1, 0.2, 0.3, 0.4]
    obs = at_time(bc_core, 1.0, gap=[0.15, 0.15, 0.35, 0.35])
    np.testing.assert_array_equal(EventTrigger(eps).bind(bc_core).act(obs), [[1, 0, 1, 0]])
    a = EventTrigger(eps).bind(thr_core).act(obs)
    np.testing.assert_allclose(thr_core.eps_from_action(a)[0], eps, rtol=1e-6)


def test_event_outside_the_threshold_range_cannot_be_served(thr_core, bc_core):
    with pytest.raises(PolicyModeError, match=r"outside the env's threshold range"):
        EventTrigger(5.0).bind(thr_core)
    EventTrigger(5.0).bind(bc_core)  # broadcast mode has no range


def test_decaying_threshold_at_the_decision_instant(thr_core, bc_core):
    c0, c1, alpha, t = 0.1, 0.5, 0.8, 1.5
    eps_t = c0 + c1 * math.exp(-alpha * t)
    a = DecayingTrigger(c0, c1, alpha).bind(thr_core).act(at_time(thr_core, t))
    np.testing.assert_allclose(thr_core.eps_from_action(a), eps_t, rtol=1e-6)
    obs = at_time(bc_core, t, gap=[eps_t * 0.99, eps_t * 1.01, -eps_t * 1.01, 0.0])
    np.testing.assert_array_equal(DecayingTrigger(c0, c1, alpha).bind(bc_core).act(obs),
                                  [[0, 1, 1, 0]])


def test_decaying_threshold_is_clipped_with_a_warning(thr_core):
    with pytest.warns(UserWarning, match="clipped"):
        pol = DecayingTrigger(0.001, 5.0, 1.0).bind(thr_core)
    np.testing.assert_array_equal(pol.act(at_time(thr_core, 0.0)), 1.0)  # eps(0) > eps_max
    np.testing.assert_array_equal(pol.act(at_time(thr_core, 9.95)), -1.0)  # eps < eps_min
    mid = pol.act(at_time(thr_core, 3.0))  # eps(3) = 0.25 lies inside the range
    np.testing.assert_allclose(thr_core.eps_from_action(mid), 0.001 + 5.0 * math.exp(-3.0),
                               rtol=1e-5)


def _line_state_obs(core, t=2.0):
    """y_s, gaps and the held neighbour values of an ideal channel on the line graph."""
    ys = np.array([1.0, 2.0, 0.5, -1.0])
    gap = np.array([0.1, 0.2, -0.3, 0.05])
    own = ys - gap
    g = core.network.graph
    nb = np.zeros((N, core.max_deg))
    mask = np.zeros((N, core.max_deg))
    for i in range(N):
        for k, j in enumerate(g.neighbours(i)):
            nb[i, k] = own[j] - ys[i]
            mask[i, k] = 1.0
    obs = at_time(core, t, y_s=ys, gap=gap, last_broadcast=own, neighbours=nb,
                  neighbour_mask=mask)
    lap_hat = np.abs(g.laplacian() @ own)  # |(Lap yhat)_i| computed independently
    return obs, lap_hat


def test_state_threshold_from_the_held_neighbour_values(thr_core, bc_core):
    eps0, sigma = 0.05, 0.1
    obs, lap_hat = _line_state_obs(thr_core)
    expected = eps0 + sigma * lap_hat
    a = StateTrigger(eps0, sigma).bind(thr_core).act(obs)
    np.testing.assert_allclose(thr_core.eps_from_action(a)[0], expected, rtol=1e-5)
    # Broadcast mode: agents whose |gap| reaches their own threshold fire.
    pol = StateTrigger(eps0, sigma).bind(bc_core)
    gaps = np.abs([0.1, 0.2, -0.3, 0.05])
    np.testing.assert_array_equal(pol.act(obs)[0], (gaps >= expected).astype(int))
    sig = 0.5 * gaps / lap_hat  # thresholds just under every |gap|: all fire
    np.testing.assert_array_equal(StateTrigger(1e-6, float(sig.min())).bind(bc_core).act(obs),
                                  [[1, 1, 1, 1]])


def test_periodic_fires_a_period_after_the_last_broadcast(bc_core):
    pol = Periodic(0.5).bind(bc_core)
    # Last broadcasts at 0.5, 0.8, 1.0 and 0.3 (time - time_since_broadcast), now t = 1.0.
    obs = at_time(bc_core, 1.0, time_since_broadcast=[0.5, 0.2, 0.0, 0.7])
    np.testing.assert_array_equal(pol.act(obs), [[1, 0, 0, 1]])
    assert not pol.act(at_time(bc_core, 0.0)).any()


def _state_with(core, ys, own):
    lay = local_layout(core.n, core.m, core.p)
    d = lay["size"].stop
    state = np.zeros((1, core.state_dim), dtype=np.float32)
    for i in range(N):
        state[0, i * d + lay["x_s"].start] = ys[i]  # scalar agents: y = x
        state[0, N * d + i] = own[i]
    return state


def test_centralized_needs_the_global_state_and_fires_for_everyone(bc_core):
    ys = np.array([1.0, 2.0, 0.5, -1.0])
    own = np.array([0.8, 2.3, 0.5, -1.2])
    L = bc_core.network.graph.laplacian()
    ratio = np.linalg.norm(own - ys) * np.linalg.norm(L, 2) / np.linalg.norm(L @ ys)
    obs = at_time(bc_core, 1.0, y_s=ys, gap=ys - own)
    state = _state_with(bc_core, ys, own)
    fire = Centralized(0.9 * ratio).bind(bc_core)
    assert fire.needs_state
    np.testing.assert_array_equal(fire.act(obs, state=state), [[1, 1, 1, 1]])
    np.testing.assert_array_equal(Centralized(1.1 * ratio).bind(bc_core).act(obs, state=state),
                                  [[0, 0, 0, 0]])
    # No gap: never fires, whatever sigma (as in the kernel).
    calm = _state_with(bc_core, ys, ys)
    assert not Centralized(1e-6).bind(bc_core).act(obs, state=calm).any()
    with pytest.raises(InvalidArgumentError, match="needs the privileged global state"):
        fire.act(obs)
    with pytest.raises(ShapeError, match="state"):
        fire.act(obs, state=state[:, :-1])


def test_always_never_random(bc_core):
    t0, t1 = at_time(bc_core, 0.0), at_time(bc_core, 0.5)
    assert not Always().bind(bc_core).act(t0).any()  # every agent has just broadcast
    np.testing.assert_array_equal(Always().bind(bc_core).act(t1), [[1, 1, 1, 1]])
    assert not Never().bind(bc_core).act(t1).any()
    pol = Random(0.3, seed=1).bind(bc_core)
    many = np.repeat(t1, 2000, axis=0)
    a = pol.act(many)
    assert abs(a.mean() - 0.3) < 0.02
    pol.reset(seed=7)
    first = pol.act(many)
    pol.reset(seed=7)
    np.testing.assert_array_equal(pol.act(many), first)
    assert not Random(1.0).bind(bc_core).act(t0).any()
    assert Random(1.0).bind(bc_core).act(t1).all()
    assert not Random(0.0).bind(bc_core).act(t1).any()
    with pytest.raises(InvalidArgumentError, match="probability"):
        Random(1.5)


@pytest.mark.parametrize("policy", [Periodic(0.5), Centralized(0.2), Always(), Never(),
                                    Random(0.1)], ids=lambda p: p.name)
def test_broadcast_only_policies_refuse_threshold_mode(policy, thr_core):
    # Periodic and centralized also run natively (the env's integrator runs the rule).
    assert policy.modes in (("broadcast",), ("broadcast", "native"))
    assert "threshold" not in policy.modes
    with pytest.raises(PolicyModeError, match=r"cannot act in 'threshold' mode.*broadcast"):
        policy.bind(thr_core)


def test_act_checks_binding_and_shapes(bc_core):
    with pytest.raises(InvalidArgumentError, match="call bind"):
        EventTrigger(0.2).act(np.zeros((1, N, bc_core.obs_dim)))
    pol = EventTrigger(0.2).bind(bc_core)
    with pytest.raises(ShapeError, match=r"expected \(B, 4, 12\)"):
        pol.act(np.zeros((1, N, 3)))


def test_centralized_refuses_a_directed_graph():
    core = NCSCore(1, action_mode="broadcast", graph=navenv.graph.ring(4, directed=True))
    with pytest.raises(InvalidArgumentError, match="undirected"):
        Centralized(0.2).bind(core)


# ---------------------------------------------------------------------------------------------
# The numpy rules agree with the compiled ones
# ---------------------------------------------------------------------------------------------

X0S = [np.random.default_rng(s).uniform(-5, 5, 4) for s in (2024, 7)]
AGREEMENT = [
    ("event:0.3", T.Event(0.3)),
    ("decaying:0.1,0.8,0.7", T.DecayingEvent(0.1, 0.8, 0.7)),
    ("state:0.1,0.3", T.StateEvent(0.1, 0.3)),
    ("periodic:0.5", T.Periodic(0.5)),
    ("periodic:0.07", T.Periodic(0.07)),  # not a multiple of the decision period
    ("centralized:0.2", T.Centralized(0.2)),
]


def _env_broadcasts(spec, x0, **kw):
    core = NCSCore(len(x0), autoreset=False, **kw)
    pol = make_policy(spec).bind(core)
    obs, _ = core.reset(options={"x0": np.asarray(x0)[..., None]})
    per_step = []
    for _ in range(core.cfg.max_cycles):
        state = core.state_array() if pol.needs_state else None
        a = pol.act(obs, state=state)
        obs, _, _, _, info = core.step(a)
        per_step.append((a, info["broadcasts"]))
    return core, per_step


@pytest.mark.parametrize(("spec", "trigger"), AGREEMENT, ids=[s for s, _ in AGREEMENT])
def test_broadcast_mode_reproduces_the_sampled_trigger(spec, trigger):
    """Env in broadcast mode driven by the policy == simulate(sampled(trigger, h)), exactly."""
    net = navenv.scenarios.paper()
    core, per_step = _env_broadcasts(spec, X0S, action_mode="broadcast")
    h = core.cfg.decision_period
    for b, x0 in enumerate(X0S):
        env = sorted((k, i) for k, (a, _) in enumerate(per_step) for i in np.flatnonzero(a[b]))
        traj = navenv.simulate(net, T.sampled(trigger, h), x0, core.cfg.horizon)
        times = np.array([t for t, _ in traj.broadcasts if t > 0])
        np.testing.assert_allclose(times / h, np.round(times / h), atol=1e-9)  # on the grid
        sim = sorted((round(t / h), i) for t, i in traj.broadcasts if t > 0)
        assert env == sim
        assert len(env) > 10
        # What the env counted is what the policy asked for.
        counted = np.array([bc[b] for _, bc in per_step])
        asked = np.array([a[b] for a, _ in per_step])
        np.testing.assert_array_equal(counted, asked)


@pytest.mark.parametrize("eps", [0.05, 0.4])
def test_threshold_mode_event_reproduces_simulate(eps):
    """EventTrigger(eps) in threshold mode: the env's per-step broadcast counts are simulate's
    located broadcast instants binned into decision periods."""
    net = navenv.scenarios.paper()
    core, per_step = _env_broadcasts(f"event:{eps}", X0S, action_mode="threshold")
    h = core.cfg.decision_period
    counts = np.array([bc for _, bc in per_step])  # (steps, B, N)
    for b, x0 in enumerate(X0S):
        traj = navenv.simulate(net, T.Event(eps), x0, core.cfg.horizon)
        sim = np.zeros((len(per_step), N), dtype=np.int64)
        for t, i in traj.broadcasts:
            if t > 0:
                sim[math.ceil(t / h - 1e-9) - 1, i] += 1
        np.testing.assert_array_equal(counts[:, b], sim)
        assert sim.sum() > 10


def test_broadcast_mode_event_count_tends_to_the_continuous_count():
    net = navenv.scenarios.paper()
    x0s = np.random.default_rng(7).uniform(-5, 5, (4, 4))
    eps, horizon = 0.2, 5.0
    cont = sum(len(navenv.simulate(net, T.Event(eps), x0, horizon).broadcasts) for x0 in x0s)
    errors = []
    for h in (0.05, 0.01, 0.002):
        core = NCSCore(4, autoreset=False, action_mode="broadcast", decision_period=h,
                       horizon=horizon)
        pol = EventTrigger(eps).bind(core)
        obs, info = core.reset(options={"x0": x0s[..., None]})
        for _ in range(core.cfg.max_cycles):
            obs, _, _, _, info = core.step(pol.act(obs))
        errors.append(abs(info["broadcasts_total"].sum() / cont - 1.0))
    assert errors[0] > errors[1] > errors[2] or errors[2] == 0
    assert errors[0] > 0.1 and errors[2] < 0.05


def test_numpy_rules_match_their_formulas():
    t = np.array([0.0, 1.0])
    gap = np.array([[0.1, 0.2], [0.3, 0.4]])
    d = T.DecayingEvent(0.1, 0.5, 2.0)
    np.testing.assert_allclose(d.threshold(t, N=2), (0.1 + 0.5 * np.exp(-2.0 * t))[:, None]
                               * np.ones(2))
    np.testing.assert_array_equal(d.fires(t=t, gap_inf=gap), [[False, False], [True, True]])
    s = T.sampled(T.StateEvent(0.1, 0.5), 0.05)
    assert s.gap_threshold
    np.testing.assert_allclose(s.threshold(t, np.array([[0.2, 0.0], [1.0, 0.4]])),
                               [[0.2, 0.1], [0.6, 0.3]])
    assert not T.Periodic(0.5).gap_threshold and not T.Centralized(0.2).gap_threshold
    assert not T.Never().fires(t=t, N=3).any()
    with pytest.raises(InvalidArgumentError, match="no threshold"):
        T.Periodic(0.5).threshold(t, N=2)
    with pytest.raises(InvalidArgumentError, match="gap_inf"):
        T.Event(0.1).phi(t=t)


# ---------------------------------------------------------------------------------------------
# PettingZoo dict step
# ---------------------------------------------------------------------------------------------


def test_act_dict_on_the_parallel_env():
    env = navenv.parallel_env(action_mode="broadcast")
    obs, _ = env.reset(seed=3)
    pol = Centralized(0.2)
    total = 0
    while env.agents:
        actions = pol.act_dict(obs, env)
        assert set(actions) == set(env.agents)
        assert all(isinstance(v, int) for v in actions.values())
        obs, _, _, _, _ = env.step(actions)
        total += sum(int(v) for v in actions.values())
    assert total > 0
    tenv = navenv.parallel_env(action_mode="threshold")
    obs, _ = tenv.reset(seed=3)
    act = EventTrigger(0.4).act_dict(obs, tenv)
    assert act["agent_0"].shape == (1,) and act["agent_0"].dtype == np.float32
    tenv.step(act)


# ---------------------------------------------------------------------------------------------
# Policy names
# ---------------------------------------------------------------------------------------------


def test_policy_grammar():
    cases = {
        "event:0.4": (EventTrigger, (0.4,)),
        "decaying:0.1,1,0.5": (DecayingTrigger, (0.1, 1.0, 0.5)),
        "state:0.05,0.2": (StateTrigger, (0.05, 0.2)),
        "periodic:0.5": (Periodic, (0.5,)),
        "centralized:0.2": (Centralized, (0.2,)),
        "random:0.1": (Random, (0.1,)),
        "always": (Always, ()),
        "never": (Never, ()),
    }
    for spec, (cls, params) in cases.items():
        pol = make_policy(spec)
        assert type(pol) is cls and pol.name == spec
        assert tuple(pol.params) == params
    per_agent = make_policy("event:0.1,0.2,0.3,0.4")
    np.testing.assert_array_equal(per_agent.eps, [0.1, 0.2, 0.3, 0.4])
    with pytest.raises(UnknownNameError, match="unknown family 'evnt'"):
        make_policy("evnt:0.4")
    with pytest.raises(InvalidArgumentError, match="decaying takes 3 parameter"):
        make_policy("decaying:0.1")
    with pytest.raises(InvalidArgumentError, match="comma-separated numbers"):
        make_policy("event:x")
    with pytest.raises(InvalidArgumentError, match="no saved model"):
        make_policy("sb3:/nonexistent/model.zip")


def test_sweep_grammar():
    fam, values, others = parse_sweep("decaying:0.02..0.5:8,1.0,0.5")
    assert fam == "decaying" and others == (1.0, 0.5)
    np.testing.assert_allclose(values, np.geomspace(0.02, 0.5, 8))
    names = sweep_names("event:0.05..1.0:12")
    assert len(names) == 12 and names[0] == "event:0.05" and names[-1] == "event:1"
    assert sweep_names("decaying:0.02..0.5:2,1,0.5") == ["decaying:0.02,1,0.5",
                                                         "decaying:0.5,1,0.5"]
    for bad in ("event:0.05..1.0", "event:0.05-1.0:3", "decaying:0.1..1:3", "always:1..2:3",
                "event:0..1:3"):
        with pytest.raises(InvalidArgumentError):
            parse_sweep(bad)


# ---------------------------------------------------------------------------------------------
# stable-baselines3 models
# ---------------------------------------------------------------------------------------------


def _agent_env(core, discrete=False):
    """A single-agent gymnasium env whose observation is one agent's observation of ``core``
    (agent 0 acts; the others follow a fixed threshold)."""
    import gymnasium
    from gymnasium import spaces

    class AgentEnv(gymnasium.Env):
        def __init__(self):
            lo, hi = core.obs_bounds()
            self.observation_space = spaces.Box(lo, hi, dtype=np.float32)
            self.action_space = (spaces.Discrete(2) if discrete
                                 else spaces.Box(-1.0, 1.0, (1,), dtype=np.float32))

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            obs, _ = core.reset(seed=seed)
            return obs[0, 0], {}

        def step(self, action):
            a = np.zeros((1, core.N))
            a[0, 0] = float(np.asarray(action).reshape(-1)[0])
            obs, r, term, trunc, _ = core.step(a)
            return obs[0, 0], float(r[0, 0]), bool(term[0, 0]), bool(trunc[0, 0]), {}

    return AgentEnv()


@pytest.fixture(scope="module")
def ppo_model(tmp_path_factory):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    core = NCSCore(1, autoreset=False, horizon=0.5)
    model = PPO("MlpPolicy", _agent_env(core), n_steps=32, batch_size=16, n_epochs=1, seed=0,
                device="cpu")
    model.learn(64)
    path = tmp_path_factory.mktemp("ppo") / "model.zip"
    model.save(path)
    return model, path


def _batch_obs(core, B=3, seed=0):
    obs, _ = NCSCore(B, autoreset=False).reset(seed=seed)
    return obs


def test_sb3_policy_is_one_shared_deterministic_model(ppo_model, thr_core):
    from agents.sb3 import SB3Policy

    model, path = ppo_model
    pol = SB3Policy.load(path)
    assert pol.modes == ("threshold",) and pol.vecnormalize is None and pol.deterministic
    pol.bind(thr_core)
    obs = _batch_obs(thr_core)
    obs[..., thr_core.layout["gap"]] = np.random.default_rng(0).normal(size=(3, N, 1))
    a = pol.act(obs)
    assert a.shape == (3, N) and a.dtype == np.float32
    expected, _ = model.predict(obs.reshape(-1, obs.shape[-1]), deterministic=True)
    np.testing.assert_allclose(a, np.clip(expected.reshape(3, N), -1, 1), rtol=1e-6)
    # Agent by agent: the same model acts for every agent from its own observation.
    one, _ = model.predict(obs[1, 2], deterministic=True)
    np.testing.assert_allclose(a[1, 2], np.clip(one[0], -1, 1), rtol=1e-6)
    np.testing.assert_array_equal(pol.act(obs), a)  # deterministic
    assert make_policy(f"sb3:{path}").name == f"sb3:{path}"
    with pytest.raises(PolicyModeError, match="cannot act in 'broadcast' mode"):
        SB3Policy.load(path).bind(NCSCore(1, action_mode="broadcast"))
    with pytest.raises(PolicyModeError, match="observes shape"):
        SB3Policy.load(path).bind(NCSCore(1, observe_real=True))


def test_sb3_policy_applies_vecnormalize_stats_beside_the_model(ppo_model, tmp_path, thr_core):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from agents.sb3 import VECNORMALIZE_FILE, SB3Policy

    _, path = ppo_model
    target = tmp_path / "model.zip"
    target.write_bytes(path.read_bytes())
    core = NCSCore(1, autoreset=False, horizon=0.5)
    vn = VecNormalize(DummyVecEnv([lambda: _agent_env(core)]), norm_obs=True, clip_obs=3.0)
    D = core.obs_dim
    vn.obs_rms.mean = np.linspace(-1, 1, D)
    vn.obs_rms.var = np.linspace(0.5, 4, D)
    vn.save(tmp_path / VECNORMALIZE_FILE)
    pol = SB3Policy.load(target).bind(thr_core)
    assert pol.vecnormalize is not None
    obs = _batch_obs(thr_core, seed=4)
    flat = obs.reshape(-1, D)
    norm = np.clip((flat - vn.obs_rms.mean) / np.sqrt(vn.obs_rms.var + vn.epsilon), -3, 3)
    loaded = PPO.load(target, device="cpu")
    expected, _ = loaded.predict(norm.astype(np.float32), deterministic=True)
    np.testing.assert_allclose(pol.act(obs), np.clip(expected, -1, 1).reshape(obs.shape[:2]),
                               rtol=1e-5)
    raw, _ = loaded.predict(flat, deterministic=True)
    assert not np.allclose(raw, expected)  # the normalisation changed the input
    bare = SB3Policy.load(target, vecnormalize=False)
    assert bare.vecnormalize is None
    with open(tmp_path / VECNORMALIZE_FILE, "rb") as fh:
        assert pickle.load(fh).obs_rms.mean.shape == (D,)


def test_sb3_discrete_model_serves_broadcast_mode(tmp_path, bc_core):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from agents.sb3 import SB3Policy

    core = NCSCore(1, autoreset=False, action_mode="broadcast", horizon=0.5)
    model = PPO("MlpPolicy", _agent_env(core, discrete=True), n_steps=16, batch_size=16,
                device="cpu", seed=0)
    model.save(tmp_path / "disc")
    pol = SB3Policy.load(tmp_path / "disc")
    assert pol.modes == ("broadcast",)
    a = pol.bind(bc_core).act(_batch_obs(bc_core))
    assert a.dtype == np.int64 and set(np.unique(a)) <= {0, 1}
