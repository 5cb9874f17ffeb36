"""The trainers of the batched core: a tiny seeded ES run learns (its validation return beats
the initial policy's), its policy file reproduces it, and MAPPO trains, saves and loads."""

from __future__ import annotations

import json

import numpy as np
import pytest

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


ACKS_ENV = {"horizon": 2.0, "channel": "delay:0.05+bernoulli:0.3+acks", "observe_acks": True}


def test_es_in_threshold_force_mode_trains_and_its_file_reproduces_it(tmp_path):
    from train.es import ESConfig, train

    cfg = ESConfig(generations=4, population=8, episodes=4, eval_every=2, eval_episodes=8,
                   base="event:0.12", force_timeout=0.15, env_kwargs=ACKS_ENV, threads=1,
                   run_dir=str(tmp_path / "es"))  # fmt: skip
    run = train(cfg, log=lambda _: None)
    log = json.loads((run / "log.json").read_text())
    res = evaluate([f"torch:{run}"], 8, 900_000, **ACKS_ENV)[f"torch:{run}"]
    assert res["action_mode"] == "threshold_force"
    assert abs(res["return_mean"] - log["best_validation"]) < 1e-6 * abs(res["return_mean"])


def test_the_untrained_force_policy_is_the_held_resend_rule():
    # Output weights 0: the threshold rule, re-sending where a value is unacknowledged after
    # the timeout, at decision instants; and a forcing correction changes what it does.
    from agents.baselines import EventTrigger, unacked_after, with_force
    from agents.spec import make_policy
    from train.es import _Population

    class Held(EventTrigger):
        modes = ("threshold_force",)

        def _act(self, obs, state):
            a = super()._act(obs, state)[..., 0]
            return with_force(a, unacked_after(obs, self.binding.layout, 0.15))

    def returns(policy, base=None):
        return _force_returns(policy, ACKS_ENV, base)

    mlp, theta, stats, logs = _untrained_force_mlp(ACKS_ENV)
    args = (*stats, make_policy("event:0.12"), 1.0, 0.1, logs, "", 0.15)
    start = returns(_Population(mlp, theta, *args), args[2])
    np.testing.assert_array_equal(start, returns(Held(0.12)))
    pushed = theta.copy()
    pushed[0, -1] = 5.0  # the force output's bias: always force
    assert not np.array_equal(returns(_Population(mlp, pushed, *args), args[2]), start)


def _force_returns(policy, env, base=None):
    """Per-episode returns of ``policy`` on 8 validation episodes of a threshold_force core."""
    from navenv.env_core import NCSCore
    from train.evaluate import run_episodes

    core = NCSCore(8, autoreset=False, action_mode="threshold_force", **env)
    if base is not None:
        base.bind(core)
    return run_episodes(policy, core, 900_000)["return_mean"]


def _untrained_force_mlp(env):
    """An ES MLP with two outputs for ``env``'s observation, its seeded weights, identity
    normalisation and the log columns (the untrained policy is its base rule)."""
    from agents.torch_policy import log_columns
    from navenv.env_core import NCSCore
    from train.es import MLP

    probe = NCSCore(1, action_mode="threshold_force", **env)
    D = probe.obs_dim
    mlp = MLP([D, 8, 2])
    return (mlp, mlp.init(np.random.default_rng(0))[None], (np.zeros(D), np.ones(D)),
            log_columns(probe.layout))  # fmt: skip


def test_mappo_trains_saves_and_loads(tmp_path):
    from train.mappo import MAPPOConfig, train

    cfg = MAPPOConfig(total_timesteps=4096, num_envs=4, rollout_steps=64, epochs=1,
                      env_kwargs={"horizon": 2.0}, run_dir=str(tmp_path / "m"), progress=False)
    run = train(cfg, log=lambda _: None)
    res = evaluate([f"mappo:{run}"], 2, 10**6, horizon=2.0)[f"mappo:{run}"]
    assert np.isfinite(res["return_mean"]) and res["action_mode"] == "threshold"
    hist = json.loads((run / "log.json").read_text())
    assert hist["agent_steps"] == 4096 and hist["agent_steps_per_s"] > 0


def test_a_missing_or_foreign_policy_file_is_named_as_a_torch_policy(tmp_path):
    import torch

    from agents.torch_policy import TorchPolicy
    from navenv.errors import InvalidArgumentError

    with pytest.raises(InvalidArgumentError, match=r"torch policy \(a train.es or train.mappo "
                       r"run\): no policy file at"):  # fmt: skip
        TorchPolicy.load(tmp_path / "absent")
    torch.save({"format": 99}, tmp_path / "policy.pt")
    with pytest.raises(InvalidArgumentError, match=r"torch policy .*format 99, expected 1"):
        TorchPolicy.load(tmp_path)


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


NATIVE_BASE = "combined:0.01,0.2,0.4,0.04"


def test_es_on_a_native_base_starts_at_it_and_its_file_acts_natively(tmp_path):
    # A zero output is the native rule to the last bit (its levels times exp(0)); the saved
    # policy runs in native mode, from the batched core and from the PettingZoo env, and a
    # scaled level changes what it does.
    import torch

    from agents.torch_policy import NativeResidualPolicy, load_policy_file
    from navenv import parallel_env
    from train.es import ESConfig, train

    cfg = ESConfig(generations=2, population=4, episodes=2, eval_every=1, eval_episodes=4,
                   base=NATIVE_BASE, native=True, env_kwargs={"horizon": 2.0}, threads=1,
                   run_dir=str(tmp_path / "n"))  # fmt: skip
    run = train(cfg, log=lambda _: None)
    log = json.loads((run / "log.json").read_text())
    res = evaluate([f"torch:{run}"], 4, 900_000, horizon=2.0)[f"torch:{run}"]
    assert res["action_mode"] == "native"
    assert abs(res["return_mean"] - log["best_validation"]) < 1e-9 * abs(res["return_mean"])

    ckpt = load_policy_file(run, "test")
    for w in ckpt["actor"].values():
        w.zero_()
    zero = NativeResidualPolicy(ckpt, name="zero")
    both = evaluate([zero, f"{NATIVE_BASE}@native"], 4, 900_000, horizon=2.0)
    for key in ("return_mean", "broadcast_rate", "nav_ideal_error_mean"):
        assert both["zero"][key] == both[f"{NATIVE_BASE}@native"][key]
    ckpt["actor"]["2.bias"] += torch.tensor([1.0])  # every level e^tanh(1) times the base's
    lifted = evaluate([NativeResidualPolicy(ckpt, name="up")], 4, 900_000, horizon=2.0)["up"]
    assert lifted["broadcast_rate"] < both["zero"]["broadcast_rate"]

    env = parallel_env(horizon=2.0, **zero.native_env_kwargs())
    obs, _ = env.reset(seed=3)
    acts = zero.act_dict(obs, env)
    assert set(acts) == set(env.agents) and all(a == 0 for a in acts.values())
    env.step(acts)


def test_a_native_residual_names_what_it_needs():

    from agents.torch_policy import NativeResidual
    from agents.base import PolicyModeError
    from navenv.env_core import NCSCore
    from navenv.errors import InvalidArgumentError
    from train.es import ESConfig, train

    with pytest.raises(InvalidArgumentError, match="event, decaying, state, combined or dynamic"):
        NativeResidual("periodic:0.5", 1.0)
    res = NativeResidual(NATIVE_BASE, 1.0)
    with pytest.raises(PolicyModeError, match="trigger=<that rule>"):
        res.bind(NCSCore(1, action_mode="broadcast", trigger=res.trigger.__class__(0.02)))
    with pytest.raises(ValueError, match="--native: needs --base"):
        train(ESConfig(native=True, run_dir="/nonexistent"), log=lambda _: None)


def test_a_priced_native_base_runs_each_anchor_at_its_price_and_interpolates_between():
    from agents.torch_policy import NativeResidual
    from navenv.env_core import NCSCore
    from train.evaluate import run_episodes

    # Anchor prices that float32 observations hold exactly.
    lo, hi = "combined:0.01,0.2,0.4,0.04", "combined:0.03,0.3,0.6,0"
    res = NativeResidual(f"priced:0.125={lo};1={hi}", 1.0)

    def returns(price, policy=None, trigger=None):
        core = NCSCore(3, autoreset=False, action_mode="broadcast", horizon=2.0,
                       trigger=trigger or res.trigger, comm_cost=price, observe_comm_cost=True)
        return run_episodes(policy or zero_residual(res), core, 900_000)["return_mean"]

    for price, rule in ((0.125, lo), (1.0, hi)):
        np.testing.assert_array_equal(returns(price), returns(price, make_rule(rule),
                                                              make_rule(rule).trigger))
    core = NCSCore(1, action_mode="broadcast", trigger=res.trigger, comm_cost=0.125 ** 0.5,
                   observe_comm_cost=True)  # fmt: skip
    res.bind(core)
    obs, _ = core.reset(seed=0)
    rows = res.base_rows(obs)[0, 0]
    mid = [0.01 ** 0.5 * 0.03 ** 0.5, 0.2 ** 0.5 * 0.3 ** 0.5, 0.4 ** 0.5 * 0.6 ** 0.5, 0.02]
    np.testing.assert_allclose(rows, mid, rtol=1e-6)  # sigma 0.04 and 0: linearly
    with pytest.raises(Exception, match="observe_comm_cost"):
        res.bind(NCSCore(1, action_mode="broadcast", trigger=res.trigger))
    with pytest.raises(Exception, match="one of them"):
        NativeResidual("priced:0.1=event:0.02;1=combined:0.03,0.3,0.6,0", 1.0)


def make_rule(name):
    from agents.spec import make_policy

    return make_policy(name)


def zero_residual(res):
    """A policy whose every factor on the native residual ``res``'s level is 1."""
    from agents.base import Policy

    class Zero(Policy):
        modes = ("broadcast",)

        def bind(self, env):
            super().bind(env)
            res.bind(env)
            return self

        def _act(self, obs, state):
            return res.apply(np.zeros(obs.shape[:2]), obs)

    return Zero()


def test_a_native_residual_on_the_dynamic_rule_keeps_its_internal_variable(monkeypatch):
    # The dynamic rule's eta runs on between decisions: a residual of factor 1 is the rule,
    # bit for bit; restarting eta at each decision (keep_state off) is not.
    from agents.torch_policy import NativeResidual
    from navenv.env_core import NCSCore
    from train.evaluate import run_episodes

    name = "dynamic:0.03,0.3,1.0,1.2,0.4,0.05"
    res = NativeResidual(name, 1.0)

    def run(policy):
        core = NCSCore(3, autoreset=False, action_mode="broadcast", horizon=2.0,
                       trigger=res.trigger)  # fmt: skip
        per = run_episodes(policy, core, 900_000)
        return per["return_mean"], per["broadcast_rate"]

    rule = run(make_rule(name))
    for a, b in zip(run(zero_residual(res)), rule, strict=True):
        np.testing.assert_array_equal(a, b)
    set_params = NCSCore.set_trigger_params
    monkeypatch.setattr(NCSCore, "set_trigger_params",
                        lambda self, p, keep_state=False: set_params(self, p))
    assert not np.array_equal(run(zero_residual(res))[0], rule[0])


MIXED = "priced:0.125=combined:0.01,0.2,0.4,0.04;1=dynamic:0.03,0.3,1.0,1.2,0.4,0.05"


def test_a_base_of_two_kinds_runs_one_kind_per_env_and_refuses_a_price_range_across():
    # Each band is its anchor's rule natively, bit for bit; a price range across the edge
    # would need two trigger kinds in one core.
    from agents.torch_policy import KindBands, native_residual
    from navenv.env_core import NCSCore
    from navenv.errors import InvalidArgumentError
    from train.evaluate import run_episodes

    bands = native_residual(MIXED, 1.0)
    assert isinstance(bands, KindBands)
    assert [type(b.trigger).__name__ for b in bands.bands] == ["Combined", "Dynamic"]
    np.testing.assert_allclose(bands.edges, [0.125 ** 0.5])
    for price, rule in ((0.05, MIXED.split(";")[0].split("=")[1]),
                        (2.0, MIXED.split(";")[1].split("=")[1])):  # fmt: skip
        kw = {"horizon": 2.0, "comm_cost": price, "observe_comm_cost": True}
        core = NCSCore(3, autoreset=False, **bands.env_kwargs(kw), **kw)
        got = run_episodes(zero_residual(bands), core, 900_000)
        plain = NCSCore(3, autoreset=False, action_mode="broadcast",
                        trigger=make_rule(rule).trigger, **kw)  # fmt: skip
        want = run_episodes(make_rule(rule), plain, 900_000)
        for key in ("return_mean", "broadcast_rate"):
            np.testing.assert_array_equal(got[key], want[key])
    with pytest.raises(InvalidArgumentError, match="within one band"):
        bands.env_kwargs({"comm_cost": (0.1, 1.0)})
    with pytest.raises(InvalidArgumentError, match="within one band"):
        bands.bind(NCSCore(1, action_mode="broadcast", trigger=bands.bands[0].trigger,
                           comm_cost=(0.1, 1.0), observe_comm_cost=True))  # fmt: skip
    parts = bands.split(0.05, 2.0)
    assert [p[1] for p in parts] == [(0.05, 0.125 ** 0.5), (0.125 ** 0.5, 2.0)]
    assert abs(sum(p[2] for p in parts) - 1.0) < 1e-12


def test_es_over_a_base_of_two_kinds_runs_a_core_per_band_and_its_file_reproduces_both(
        tmp_path):  # fmt: skip
    # Validation ran the first shares of the seeds in the combined band's core and the rest in
    # the dynamic band's, each drawing its prices in its part of the range: the saved policy,
    # evaluated in one env per part on the same seeds, gives the same mean return.
    from train.es import VALIDATION_SEED, ESConfig, _shares, train

    env = {"horizon": 2.0, "comm_cost": [0.05, 2.0], "observe_comm_cost": True}
    cfg = ESConfig(generations=2, population=4, episodes=3, eval_every=1, eval_episodes=5,
                   base=MIXED, native=True, env_kwargs=env, threads=1,
                   run_dir=str(tmp_path / "m"))  # fmt: skip
    lines = []
    run = train(cfg, log=lines.append)
    assert any("one core per trigger kind" in m and "[2, 1]" in m for m in lines)
    log = json.loads((run / "log.json").read_text())
    edge = 0.125 ** 0.5
    k = _shares(5, [np.log(edge / 0.05) / np.log(40.0), np.log(2.0 / edge) / np.log(40.0)])
    assert k == [3, 2]
    total, seed = 0.0, VALIDATION_SEED
    for part, n in zip(((0.05, edge), (edge, 2.0)), k, strict=True):
        r = evaluate([f"torch:{run}"], n, seed, **{**env, "comm_cost": part})[f"torch:{run}"]
        assert r["action_mode"] == "native"
        total += r["return_mean"] * n
        seed += n
    assert abs(total / 5 - log["best_validation"]) < 1e-9 * abs(log["best_validation"])
    at = {c: evaluate([f"torch:{run}"], 2, 900_000, **{**env, "comm_cost": c})
          for c in (0.1, 1.5)}  # one fixed price in each band
    assert all(np.isfinite(r[f"torch:{run}"]["return_mean"]) for r in at.values())


def test_the_bands_take_episodes_by_log_price_or_equally():
    from agents.torch_policy import native_residual
    from train.es import ESConfig, _plan, train

    env = {"comm_cost": [0.05, 2.0], "observe_comm_cost": True}
    edge = 0.125 ** 0.5
    for shares, want in (("log", [np.log(edge / 0.05) / np.log(40.0), np.log(2.0 / edge)
                                  / np.log(40.0)]), ("equal", [0.5, 0.5])):  # fmt: skip
        cfg = ESConfig(base=MIXED, native=True, env_kwargs=env, band_shares=shares)
        plan = _plan(cfg, native_residual(MIXED, 1.0))
        np.testing.assert_allclose([p[2] for p in plan], want)
        assert [p[1]["comm_cost"] for p in plan] == [(0.05, edge), (edge, 2.0)]
    with pytest.raises(ValueError, match="--band-shares"):
        train(ESConfig(base=MIXED, native=True, band_shares="even", run_dir="/nonexistent"),
              log=lambda _: None)


@pytest.mark.parametrize("validation", ["mean", "worst-band"])
def test_the_validation_score_over_bands_is_the_mean_or_the_worst_bands_gain(validation,
                                                                           tmp_path):  # fmt: skip
    # The start is the base itself (the output weights start at 0): the saved policy's gain
    # over its zeroed copy, per band on the same seeds, gives the logged best score.
    from agents.torch_policy import NativeResidualPolicy, load_policy_file
    from train.es import VALIDATION_SEED, ESConfig, train

    env = {"horizon": 2.0, "comm_cost": [0.05, 2.0], "observe_comm_cost": True}
    # (Seed and sigma chosen so that a generation beats the start, a different one for each
    # score: the two scores pick different weights.)
    cfg = ESConfig(generations=3, population=4, episodes=2, eval_every=1, eval_episodes=4,
                   sigma=0.2, seed=4, base=MIXED, native=True, env_kwargs=env, threads=1,
                   fitness="episode-rank", band_shares="equal", validation=validation,
                   run_dir=str(tmp_path / "v"))  # fmt: skip
    run = train(cfg, log=lambda _: None)
    log = json.loads((run / "log.json").read_text())
    best = log["best_validation"]
    assert log["best_generation"] == {"mean": 3, "worst-band": 2}[validation]
    ckpt = load_policy_file(run, "test")
    for w in ckpt["actor"].values():
        w.zero_()
    edge = 0.125 ** 0.5
    gains = []
    for j, part in enumerate(((0.05, edge), (edge, 2.0))):
        kw = {**env, "comm_cost": part}
        seed = VALIDATION_SEED + 2 * j
        got = evaluate([f"torch:{run}"], 2, seed, **kw)[f"torch:{run}"]["per_episode"]
        zero = evaluate([NativeResidualPolicy(ckpt, name="zero")], 2, seed, **kw)["zero"]
        a = np.asarray(got["return_mean"])
        b = np.asarray(zero["per_episode"]["return_mean"])
        gains.append((a - b) / np.abs(b))
    want = min(g.mean() for g in gains) if validation == "worst-band" else np.mean(gains)
    assert abs(best - want) < 1e-6  # the returns agree to ~1e-9 relative


def test_a_native_residual_starts_each_episode_from_its_own_parameters():
    # A priced dynamic base sets eta0 per copy by its price. Each episode's eta starts from the
    # eta0 of its first decision: a core's second run of the same episodes is its first, and
    # eta at t = 0 is the copy's own eta0, not what the previous episode's copy ended with.
    from agents.torch_policy import NativeResidual
    from navenv.env_core import NCSCore
    from navenv._kernel import DYN_ETA, DYN_ROWS
    from train.evaluate import run_episodes

    lo, hi = "dynamic:0.03,0.3,1.0,1.2,0.4,0.05", "dynamic:0.05,0.4,2.0,1.0,0.3,3.0"
    res = NativeResidual(f"priced:0.125={lo};1={hi}", 1.0)

    def core():
        return NCSCore(4, autoreset=False, action_mode="broadcast", horizon=2.0,
                       trigger=res.trigger, comm_cost=(0.1, 2.0), observe_comm_cost=True)

    used = core()
    first = run_episodes(zero_residual(res), used, 900_000)["return_mean"]
    again = run_episodes(zero_residual(res), used, 900_000)["return_mean"]
    np.testing.assert_array_equal(again, first)
    fresh = core()
    obs, _ = fresh.reset(seed=7)
    res.bind(fresh)
    res.apply(np.zeros(obs.shape[:2]), obs)
    eta0 = res.base_rows(obs)[..., 5]  # (B, N): interpolated at each copy's price
    eta = fresh.state.Q[np.arange(fresh.N) * DYN_ROWS + DYN_ETA]  # (N, B)
    np.testing.assert_array_equal(eta, eta0.T)
    assert len(set(np.round(eta0[:, 0], 9))) > 1  # the copies' prices differ


GATED_ENV = {**ACKS_ENV, "observe_ack_gap": True}


def test_the_untrained_gated_force_policy_is_the_gated_rule_and_its_file_keeps_the_gate(
        tmp_path):
    # Output weights 0 over a combined base with --force-timeout and --force-gap: the gated
    # re-sender (agents.baselines.GatedResend) bit for bit; the trained file re-reads the gate.
    from agents.spec import make_policy
    from train.es import ESConfig, _Population, train

    rule = "0.03,0.01,0.5,0.05"

    def returns(policy, base=None):
        return _force_returns(policy, GATED_ENV, base)

    mlp, theta, stats, logs = _untrained_force_mlp(GATED_ENV)
    base = make_policy(f"combined:{rule}")
    args = (*stats, base, 1.0, 0.1, logs, "", 0.15, 0.05)
    gated = returns(_Population(mlp, theta, *args), base)
    np.testing.assert_array_equal(gated, returns(make_policy(f"gated:{rule},0.15,0.05")))
    ungated = returns(_Population(mlp, theta, *args[:-1]), base)
    assert not np.array_equal(gated, ungated)
    with pytest.raises(ValueError, match="--force-gap"):
        train(ESConfig(force_gap=0.05, run_dir=str(tmp_path / "bad")), log=lambda _: None)
    with pytest.raises(ValueError, match="observe_ack_gap"):
        train(ESConfig(base=f"gated:{rule},0.15,0.05", env_kwargs=ACKS_ENV,
                       run_dir=str(tmp_path / "bad")), log=lambda _: None)  # fmt: skip
    cfg = ESConfig(generations=2, population=4, episodes=2, eval_every=1, eval_episodes=8,
                   base=f"combined:{rule}", force_timeout=0.15, force_gap=0.05,
                   env_kwargs=GATED_ENV, threads=1, run_dir=str(tmp_path / "es"))  # fmt: skip
    run = train(cfg, log=lambda _: None)
    log = json.loads((run / "log.json").read_text())
    res = evaluate([f"torch:{run}"], 8, 900_000, **GATED_ENV)[f"torch:{run}"]
    assert abs(res["return_mean"] - log["best_validation"]) < 1e-6 * abs(res["return_mean"])
