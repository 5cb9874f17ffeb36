"""Plug-in triggers with more signals and an internal state (``Plugin(signals=...,
derivative=...)``): two built-ins written again as plug-ins, the dynamic trigger (an internal
state) and the re-sending trigger (acknowledgements), agree with the built-ins."""

from __future__ import annotations

import numpy as np
import pytest

import navenv
from navenv import _kernel as K
from navenv import plugin_builtins as PB
from navenv import triggers as T
from navenv.errors import InvalidArgumentError
from navenv.scenarios import consensus, paper
from navenv.simulator import advance, initial_state, set_trigger
from fresh_process import step_there_and_here

DYN_SIGNALS = PB.DYNAMIC_SIGNALS
RESEND_SIGNALS = PB.RESEND_SIGNALS


def _dynamic_plugin(params, eta0):
    return PB.dynamic_plugin(*np.moveaxis(np.asarray(params, dtype=float), -1, 0), eta0)


def _instants(traj):
    return np.array([t for t, _ in traj.broadcasts])


def _agree(mine, builtin, tol):
    assert [i for _, i in mine.broadcasts] == [i for _, i in builtin.broadcasts]
    assert np.max(np.abs(_instants(mine) - _instants(builtin))) <= tol


def test_the_kernels_signal_indices_are_the_named_ones():
    names = [n for n in T.PLUGIN_SIGNALS]
    assert [getattr(K, "SIG_" + {"gap_inf": "GAP", "lap_hat_inf": "LAP", "held_spread":
            "SPREAD"}.get(n, n.upper())) for n in names] == list(range(K.N_SIGNALS))  # fmt: skip


@pytest.mark.parametrize("per_agent", [False, True])
def test_the_dynamic_trigger_as_a_plugin_agrees_with_the_built_in(per_agent):
    net = consensus(6, "ring")
    x0 = np.random.default_rng(0).uniform(-2, 2, (6, net.n))
    params = np.array([0.02, 0.5, 1.0, 2.0, 0.5])
    eta0 = np.full(6, 0.1)
    if per_agent:
        params = np.tile(params, (6, 1))
        params[::2, 0] = 0.03
        eta0[1::2] = 0.05
    cols = params.T if per_agent else params
    builtin = navenv.simulate(net, T.Dynamic(*cols, eta0), x0, 6.0)
    mine = navenv.simulate(net, _dynamic_plugin(params, eta0), x0, 6.0)
    assert len(builtin.broadcasts) > 30
    # RK4 on the state against the built-in's exact integrating factor: the located instants
    # differ at the level of the event tolerance.
    _agree(mine, builtin, 1e-8)
    # It can fail: without the internal state (eta frozen at eta0) the rule fires elsewhere.
    frozen = T.Plugin(lambda e2, q, d, p: -p[2] * PB.static_condition(e2, q, d, p) - 0.1, params,
                      signals=DYN_SIGNALS[:3])  # fmt: skip
    other = navenv.simulate(net, frozen, x0, 6.0)
    assert len(other.broadcasts) != len(builtin.broadcasts) or np.max(
        np.abs(_instants(other) - _instants(builtin))) > 1e-4  # fmt: skip


def _batch_events(net, trigger, x0):
    # The events of a batch of copies, through the batched kernel (advance_many).
    B, N = x0.shape[0], net.N
    unc = np.stack([net.sample_uncertainty(np.random.default_rng(0))] * B)
    st = initial_state(net, x0, unc, trigger.params(N).size)
    set_trigger(st, trigger, N)
    advance(net, st, 0, 1e-3, trigger, force=np.ones((N, B), bool))
    return advance(net, st, 4000, 1e-3, trigger, events_capacity=10_000)[2]


def test_the_dynamic_plugin_runs_batched_and_in_the_env():
    net = consensus(6, "ring")
    x0 = np.random.default_rng(1).uniform(-2, 2, (3, 6, net.n))
    params, eta0 = (0.02, 0.5, 1.0, 2.0, 0.5), 0.1
    builtin = _batch_events(net, T.Dynamic(*params, eta0), x0)
    mine = _batch_events(net, _dynamic_plugin(params, eta0), x0)
    assert len(builtin) > 60 and set(builtin[:, 2]) == {0, 1, 2}
    assert mine.shape == builtin.shape
    np.testing.assert_array_equal(mine[:, 1:3], builtin[:, 1:3])
    assert np.max(np.abs(mine[:, 0] - builtin[:, 0])) <= 1e-8
    env = navenv.parallel_env(scenario="consensus", trigger=_dynamic_plugin(params, eta0),
                              action_mode="broadcast", max_cycles=20)  # fmt: skip
    env.reset(seed=0)
    _, _, _, _, infos = env.step({a: 0 for a in env.agents})
    assert all(np.isfinite(v["nav_ideal_error"]) for v in infos.values())


def test_a_pickled_env_with_a_stateful_plugin_runs_in_another_process(tmp_path):
    # Only the functions travel: a fresh process compiles its own callbacks and addresses.
    env = navenv.parallel_env(scenario="consensus", trigger=_dynamic_plugin(
        (0.02, 0.5, 1.0, 2.0, 0.5), 0.1), action_mode="broadcast", max_cycles=30)  # fmt: skip
    env.reset(seed=2)
    env.step({a: 0 for a in env.agents})
    there, here = step_there_and_here(env, 0, tmp_path)
    assert there == here


def test_the_resend_trigger_as_a_plugin_agrees_with_the_built_in():
    channel = "delay:0.05+bernoulli:0.3+acks"
    x0 = np.random.default_rng(2).uniform(-1, 1, (4, 1))
    p = (0.12, 0.2, 0.1)
    builtin = navenv.simulate(paper(), T.Resend(*p), x0, 6.0, channel=channel, seed=3)
    mine = navenv.simulate(paper(), PB.resend_plugin(*p), x0, 6.0, channel=channel, seed=3)
    _agree(mine, builtin, 1e-9)
    # The re-sends are there: the event rule alone broadcasts less.
    event = navenv.simulate(paper(), T.StateEvent(p[0], p[2]), x0, 6.0, channel=channel, seed=3)
    assert len(event.broadcasts) < len(builtin.broadcasts)


def test_the_acked_signal_is_one_without_acknowledgements():
    x0 = np.random.default_rng(2).uniform(-1, 1, (4, 1))
    rule = PB.resend_plugin(0.12, 0.2, 0.1)
    for channel in (None, "delay:0.05+bernoulli:0.3"):
        mine = navenv.simulate(paper(), rule, x0, 6.0, channel=channel, seed=3)
        event = navenv.simulate(paper(), T.StateEvent(0.12, 0.1), x0, 6.0, channel=channel,
                                seed=3)  # fmt: skip
        _agree(mine, event, 1e-12)


def test_the_numpy_rule_reads_the_same_signals():
    rng = np.random.default_rng(0)
    e2, q, t = rng.uniform(0, 0.1, (5, 4)), rng.uniform(0, 0.2, (5, 4)), np.linspace(0, 2, 5)
    d, eta = np.array([1.0, 2.0, 2.0, 1.0]), rng.uniform(0, 0.1, (5, 4))
    dyn = T.Dynamic(0.02, 0.5, 1.0, 2.0, 0.5, 0.1)
    mine = _dynamic_plugin((0.02, 0.5, 1.0, 2.0, 0.5), 0.1)
    np.testing.assert_allclose(mine.phi(t=t[:, None], gap_sq=e2, held_spread=q, degree=d,
                                        state=eta),
                               dyn.phi(t=t[:, None], gap_sq=e2, held_spread=q, degree=d, eta=eta),
                               rtol=0, atol=1e-15)  # fmt: skip
    rs = PB.resend_plugin(0.12, 0.2)
    gap, last = rng.uniform(0, 0.2, (5, 4)), rng.uniform(0, 1.5, (5, 4))
    acked_at = np.where(rng.random((5, 4)) < 0.5, np.inf, 0.0)
    # (t - last) - timeout against t - (last + timeout): equal up to rounding.
    np.testing.assert_allclose(
        rs.phi(t=t[:, None], gap_inf=gap, last_time=last, lap_hat_inf=0 * gap, acked_at=acked_at),
        T.Resend(0.12, 0.2).phi(t=t[:, None], gap_inf=gap, last_time=last, acked_at=acked_at,
                                lap_hat_inf=0 * gap), rtol=0, atol=1e-15)  # fmt: skip
    with pytest.raises(InvalidArgumentError, match="state"):
        mine.phi(t=t[:, None], gap_sq=e2, held_spread=q, degree=d)


def test_the_plain_kernel_runs_a_stateful_plugin():
    # A Python callable in the network runs the plain build, which calls the Python forms.
    net = consensus(6, "ring", uncertainty=navenv.uncertainty.Callback(
        lambda t, y: np.zeros((6, 1))))  # fmt: skip
    x0 = np.random.default_rng(0).uniform(-2, 2, (6, net.n))
    params, eta0 = (0.02, 0.5, 1.0, 2.0, 0.5), 0.1
    builtin = navenv.simulate(net, T.Dynamic(*params, eta0), x0, 0.8)
    mine = navenv.simulate(net, _dynamic_plugin(params, eta0), x0, 0.8)
    assert len(builtin.broadcasts) > 10
    _agree(mine, builtin, 1e-8)


def test_bad_signals_and_states_are_named():
    with pytest.raises(InvalidArgumentError, match="signals"):
        T.Plugin(PB.dynamic_rule, (0.1,), signals=("gap", "state"), derivative=PB.dynamic_rate)
    with pytest.raises(InvalidArgumentError, match="derivative"):
        T.Plugin(PB.dynamic_rule, (0.1,), signals=DYN_SIGNALS)
    with pytest.raises(InvalidArgumentError, match="derivative"):
        T.Plugin(PB.resend_rule, (0.1,), signals=DYN_SIGNALS[:3], derivative=PB.dynamic_rate)
    with pytest.raises(InvalidArgumentError, match="does not compile as rule"):
        T.Plugin(PB.dynamic_rule, (0.1,), signals=("gap_inf",))  # five arguments, two given
    with pytest.raises(InvalidArgumentError, match="initial"):
        _dynamic_plugin((0.02, 0.5, 1.0, 2.0, 0.5), np.nan)
    with pytest.raises(navenv.errors.ShapeError, match="initial"):
        _dynamic_plugin((0.02, 0.5, 1.0, 2.0, 0.5), [0.1, 0.2]).params(4)


def test_a_registered_stateful_plugin_is_a_trigger_name():
    T.register_trigger("test_dynamic_plugin", PB.dynamic_rule, ("c0", "sigma", "theta", "beta",
                       "delta"), signals=DYN_SIGNALS, derivative=PB.dynamic_rate, initial=0.1,
                       overwrite=True)  # fmt: skip
    net = consensus(6, "ring")
    x0 = np.random.default_rng(0).uniform(-2, 2, (6, net.n))
    named = navenv.simulate(net, T.make_trigger("test_dynamic_plugin:0.02,0.5,1,2,0.5"), x0, 3.0)
    builtin = navenv.simulate(net, T.Dynamic(0.02, 0.5, 1.0, 2.0, 0.5, 0.1), x0, 3.0)
    _agree(named, builtin, 1e-8)
