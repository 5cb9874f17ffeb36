"""Imperfect communication (issue 7): channels in the simulator, their semantics and checks.

The independent solve_ivp comparison under delay is in ``test_channels_reference.py``; here:
ideal-like channels are bit-identical to no channel, deliveries happen exactly D after the send,
loss isolates agents, order is kept per link, the delay-tolerant trigger keeps its promise
within the tolerance and breaks it beyond, and the decoupling invariant survives any channel.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import navenv
from navenv import _build
from navenv import channels as C
from navenv import triggers as T
from navenv.errors import InvalidArgumentError, ShapeError, UnknownNameError
from navenv.scenarios import paper
from navenv.simulator import advance, attach_channel, channel_rows, initial_state, set_trigger

NET = paper()


def _same(a, b) -> bool:
    layers = ("ideal", "navigator", "real")
    return a.broadcasts == b.broadcasts and all(
        np.array_equal(getattr(a, k).x, getattr(b, k).x) for k in layers
    )


@pytest.mark.parametrize("channel", [
    C.Ideal(), C.Delay(0.0), C.BernoulliLoss(0.0), "delay:0+bernoulli:0",
    C.GilbertElliott(0.0, 1.0), C.UniformDelay(0.0, 0.0),
], ids=repr)
@pytest.mark.parametrize("trigger", [
    T.Event(0.4), T.Periodic(0.5), T.Centralized(0.2), T.sampled(T.Event(0.2), 0.05),
], ids=repr)
def test_ideal_like_channels_are_bit_identical_to_no_channel(channel, trigger, x0_paper):
    plain = navenv.simulate(NET, trigger, x0_paper, 5.0)
    ch = navenv.simulate(NET, trigger, x0_paper, 5.0, channel=channel)
    assert _same(plain, ch)
    m = ch.metrics()
    assert m["packets_lost"] == m["packets_dropped"] == m["packets_in_flight"] == 0
    assert m["packets_sent"] == m["packets_delivered"]


@pytest.mark.parametrize("D", [0.05, 0.0137])
def test_constant_delay_delivers_exactly_D_after_each_send(D, x0_paper):
    traj = navenv.simulate(NET, T.Event(0.2), x0_paper, 10.0, channel=C.Delay(D))
    pairs = C.links(NET)
    sends = [(t, i) for t, i in traj.broadcasts if t > 0]
    # Every packet of a broadcast sent before t_final - D reaches every out-neighbour.
    expected = sorted((t + D, i, r) for t, i in sends for s, r in pairs
                      if s == i and t + D < 10.0 - 1e-9)
    got = sorted((t_arr, s, r) for t_arr, s, r, _, _ in traj.deliveries)
    assert [g[1:] for g in got] == [e[1:] for e in expected]
    np.testing.assert_allclose([g[0] for g in got], [e[0] for e in expected], rtol=0, atol=1e-12)
    for t_arr, _, _, t_send, _ in traj.deliveries:
        assert abs(t_arr - t_send - D) < 1e-12


def test_constant_delay_changes_the_receivers_slope_only_at_arrivals(x0_paper):
    # Paper scenario: the navigator's slope sum_j (yhat_j - yhat_i) is piecewise constant, so a
    # kink of agent i's navigator sits in the substep of its own broadcast or of an arrival at i.
    D = 0.05
    traj = navenv.simulate(NET, T.Event(0.2), x0_paper, 5.0, channel=C.Delay(D))
    dt = traj.dt
    y = traj.navigator.y[:, :, 0]
    kink = np.abs(np.diff(y, 2, axis=0)) > 1e-9  # kink[k] between t[k] and t[k + 2]
    changes = {i: [t for t, a in traj.broadcasts if a == i] for i in range(NET.N)}
    for t_arr, _, r, _, _ in traj.deliveries:
        changes[r].append(t_arr)
    for i in range(NET.N):
        for k in np.flatnonzero(kink[:, i]):
            lo, hi = traj.t[k] - 1e-12, traj.t[k + 2] + 1e-12
            assert any(lo <= c <= hi for c in changes[i]), (i, traj.t[k + 1])
    # ... and arrivals do kink it: the receiver sees the delayed value, not the sent one.
    assert kink.any(axis=0).all()
    late = navenv.simulate(NET, T.Event(0.2), x0_paper, 5.0, channel=C.Delay(2 * D))
    assert not np.array_equal(late.navigator.y, traj.navigator.y)
    assert abs(dt - 1e-3) < 1e-15


def test_total_loss_isolates_agents_two_hops_away(x0_paper):
    # Line 0-1-2-3: with every packet after t = 0 lost, agent 2 only ever hears agent 1's and
    # agent 3's initial values, so changing agent 0's initial state cannot reach it.
    x0b = x0_paper.copy()
    x0b[0] += 1.0
    a = navenv.simulate(NET, T.Event(0.4), x0_paper, 5.0, channel=C.BernoulliLoss(1.0))
    b = navenv.simulate(NET, T.Event(0.4), x0b, 5.0, channel=C.BernoulliLoss(1.0))
    ya, yb = a.navigator.y[:, :, 0], b.navigator.y[:, :, 0]
    # Equal up to rounding: agent 0's broadcasts split the whole copy's substeps differently.
    np.testing.assert_allclose(ya[:, 2:], yb[:, 2:], rtol=0, atol=1e-12)
    assert np.abs(ya[:, 1] - yb[:, 1]).max() > 0.1  # one hop: the t = 0 value did arrive
    m = a.metrics()
    assert m["packets_delivered"] == NET.graph.num_links and m["packets_lost"] > 0
    # Without loss the change does travel two hops.
    c = navenv.simulate(NET, T.Event(0.4), x0_paper, 5.0)
    d = navenv.simulate(NET, T.Event(0.4), x0b, 5.0)
    assert np.abs(c.navigator.y[:, 2] - d.navigator.y[:, 2]).max() > 0.1


def test_random_delays_keep_order_per_link_and_count_every_packet(x0_paper):
    ch = C.UniformDelay(0.0, 0.3)
    traj = navenv.simulate(NET, T.Event(0.05), x0_paper, 10.0, channel=ch, seed=3)
    m = traj.metrics()
    assert m["packets_dropped"] > 0  # overtaken packets happen with these delays
    assert m["packets_sent"] == (m["packets_delivered"] + m["packets_lost"]
                                 + m["packets_dropped"] + m["packets_in_flight"])
    last = {}
    for t_arr, s, r, t_send, _ in traj.deliveries:
        assert 0.0 <= t_arr - t_send <= 0.3 + 1e-12
        assert t_send > last.get((s, r), -1.0)  # never an older value after a newer one
        last[(s, r)] = t_send
    assert traj.receiver_gap().shape == (traj.t.size, NET.graph.num_links)


def test_random_channels_are_seeded(x0_paper):
    ch = "uniform_delay:0.01,0.2+bernoulli:0.3"
    a = navenv.simulate(NET, T.Event(0.2), x0_paper, 5.0, channel=ch, seed=1)
    b = navenv.simulate(NET, T.Event(0.2), x0_paper, 5.0, channel=ch, seed=1)
    c = navenv.simulate(NET, T.Event(0.2), x0_paper, 5.0, channel=ch, seed=2)
    assert _same(a, b) and a.metrics() == b.metrics()
    assert not _same(a, c)


@pytest.mark.parametrize(("channel", "rate"), [
    (C.BernoulliLoss(0.3), 0.3),
    (C.GilbertElliott(0.1, 0.3, 0.0, 1.0), 0.25),
])
def test_loss_rates_match_the_model(channel, rate, x0_paper):
    traj = navenv.simulate(NET, T.sampled(T.Event(1e-6), 0.01), x0_paper, 20.0,
                           channel=channel, seed=0)
    m = traj.metrics()
    n = m["packets_sent"] - NET.graph.num_links  # the t = 0 packets cannot be lost
    assert n > 5000
    assert abs(m["packets_lost"] / n - rate) < 5 * np.sqrt(rate * (1 - rate) / n)


def test_loss_bursts_are_longer_under_gilbert_elliott(x0_paper):
    trig = T.sampled(T.Event(1e-6), 0.01)
    runs = {}
    for name, ch in {"ge": C.GilbertElliott(0.1, 0.3), "bern": C.BernoulliLoss(0.25)}.items():
        traj = navenv.simulate(NET, trig, x0_paper, 20.0, channel=ch, seed=0)
        runs[name] = traj.metrics()["held_age_max"]
    assert runs["ge"] > runs["bern"]


def test_overflowing_buffers_drop_and_count(x0_paper):
    # Broadcasts every substep with a 5 s delay need 5000 slots; the buffer holds 4096.
    traj = navenv.simulate(NET, T.sampled(T.Event(1e-9), 1e-3), x0_paper, 6.0,
                           channel=C.Delay(5.0))
    m = traj.metrics()
    assert m["packets_dropped"] > 0
    assert m["packets_sent"] == m["packets_delivered"] + m["packets_dropped"] + m[
        "packets_in_flight"]


def test_a_constant_delay_never_drops_even_with_several_sends_per_substep():
    # eps_min = 0.01 fires the event trigger more than once in some substeps.
    core = navenv.ncs_v0.batched_env(num_envs=4, channel="delay:0.05")
    core.reset(seed=0)
    for _ in range(150):
        *_, info = core.step(np.full((4, 4), -1.0))
    st = core.state
    rows = channel_rows(st, NET)
    assert st.CI[rows.ints("dropped")].sum() == 0
    assert info["packets_sent"].sum() > 6000


def test_an_exponential_delay_on_some_links_only(x0_paper):
    ch = C.ExponentialDelay({(1, 0): 0.05}, 0.2)
    traj = navenv.simulate(NET, T.Periodic(0.5), x0_paper, 3.0, channel=ch, seed=0)
    delayed = {(s, r) for t_arr, s, r, t_send, _ in traj.deliveries if t_arr > t_send}
    assert delayed == {(1, 0)}


def _max_receiver_gap(D, x0):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", C.DelayToleranceWarning)  # beyond: expected, asserted
        traj = navenv.simulate(NET, T.Event(0.4, eps_low=0.2), x0, 10.0, channel=C.Delay(D))
    return traj, traj.receiver_gap()[traj.t > 0].max()


def test_delay_tolerant_trigger_keeps_the_gap_within_the_tolerance_and_not_beyond(x0_paper):
    trig = T.Event(0.4, eps_low=0.2)
    # The navigator's largest rate, measured without delay, bounds the rate under small delays
    # up to rounding; the tolerance is (eps - eps_low) / rate.
    nominal = navenv.simulate(NET, trig, x0_paper, 10.0)
    rate = C.navigator_rate(nominal.navigator.y, nominal.dt)
    tol = C.delay_tolerance(0.4, 0.2, rate)
    assert 0.01 < tol < 1.0
    for D in (0.5 * tol, 0.9 * tol):
        traj, gap = _max_receiver_gap(D, x0_paper)
        assert C.navigator_rate(traj.navigator.y, traj.dt) <= rate * 1.05
        assert gap <= 0.4, (D, gap)
    _, gap = _max_receiver_gap(3.0 * tol, x0_paper)
    assert gap > 0.4
    # Without the lower level the same small delay breaks the promise at once.
    traj = navenv.simulate(NET, T.Event(0.4), x0_paper, 10.0, channel=C.Delay(0.5 * tol))
    assert traj.receiver_gap().max() > 0.4
    with pytest.warns(C.DelayToleranceWarning, match="exceed"):
        C.check_delay_tolerance(C.Delay(3.0 * tol), trig, rate)
    # simulate reports it too, at the rate of its own run.
    with pytest.warns(C.DelayToleranceWarning, match="exceed"):
        late = navenv.simulate(NET, trig, x0_paper, 10.0, channel=C.Delay(3.0 * tol))
    assert late.metrics()["delay_tolerance"] < 3.0 * tol


@pytest.mark.parametrize("channel", ["delay:0.05", "uniform_delay:0,0.2+bernoulli:0.2",
                                     "gilbert:0.2,0.3"])
def test_navigators_do_not_depend_on_the_uncertainty_under_any_channel(channel, x0_paper):
    a = navenv.simulate(paper("paper_I"), T.Event(0.2), x0_paper, 5.0, channel=channel, seed=4)
    b = navenv.simulate(paper("paper_II"), T.Event(0.2), x0_paper, 5.0, channel=channel, seed=4)
    assert a.broadcasts == b.broadcasts
    assert np.array_equal(a.navigator.x, b.navigator.x)
    assert not np.array_equal(a.real.x, b.real.x)


def _batch(network, x0s, channel, seeds):
    trig = T.Event(0.2)
    B = x0s.shape[0]
    unc = np.stack([network.sample_uncertainty(np.random.default_rng(0))] * B)
    st = initial_state(network, x0s[:, :, None], unc, trig.params(network.N).size)
    set_trigger(st, trig, network.N)
    attach_channel(st, network, C.make_channel(channel), 1e-3, seeds)
    return st, trig


@pytest.mark.parametrize("threads", [1, 2])
def test_a_batch_under_a_channel_equals_its_copies(threads, x0_paper):
    ch = "uniform_delay:0.01,0.1+bernoulli:0.2"
    x0s = np.stack([x0_paper, x0_paper[::-1], -x0_paper])
    seeds = np.array([5, 6, 7])
    st, trig = _batch(NET, x0s, ch, seeds)
    force = np.ones((NET.N, 3), dtype=np.bool_)
    advance(NET, st, 2000, 1e-3, trig, force=force, threads=threads)
    for b in range(3):
        one, _ = _batch(NET, x0s[b:b + 1], ch, seeds[b:b + 1])
        advance(NET, one, 2000, 1e-3, trig, force=force[:, :1])
        assert np.array_equal(one.X[:, 0], st.X[:, b])
        assert np.array_equal(one.CI[:, 0], st.CI[:, b])


def test_compiled_and_plain_builds_agree_under_a_channel(x0_paper):
    ch = "uniform_delay:0.01,0.1+gilbert:0.2,0.3"
    res = []
    for build in (_build.compiled, _build.pure):
        st, trig = _batch(NET, x0_paper[None], ch, np.array([9]))
        pk = NET.packed
        from navenv.simulator import Counters
        c = Counters.zeros(NET.N, 1)
        ev = np.zeros((0, 6))
        build.advance(300, 1e-3, (st.X, st.H, st.Q, st.kstep, st.status),
                      np.ones((NET.N, 1), dtype=np.bool_), pk.net, pk.dims, st.terms,
                      np.array([trig.kind, 0, 0, 0]), pk.lapnorm, 1e6,
                      (c.bcount, c.acc, c.acc_agent, np.zeros((0, st.X.shape[0], 1)), ev,
                       np.zeros(1, np.int64)), st.channel_args(), 0, 0, None)
        res.append((st.X.copy(), st.CI.copy(), c.bcount.copy()))
    np.testing.assert_allclose(res[0][0], res[1][0], rtol=0, atol=1e-12)
    assert np.array_equal(res[0][1], res[1][1]) and np.array_equal(res[0][2], res[1][2])


def test_held_age_is_the_time_since_the_held_value_was_sent(x0_paper):
    # Periodic T = 0.5 with delay D: the age saws between D and T + D, mean T / 2 + D.
    traj = navenv.simulate(NET, T.Periodic(0.5), x0_paper, 10.0, channel=C.Delay(0.1))
    mean, worst = traj.held_age()
    assert abs(worst - 0.6) < 1e-9
    assert abs(mean - 0.35) < 0.01


@pytest.mark.parametrize(("make", "error", "match"), [
    (lambda: C.Delay(-0.1), InvalidArgumentError, "seconds"),
    (lambda: C.Delay(float("nan")), InvalidArgumentError, "seconds"),
    (lambda: C.BernoulliLoss(1.5), InvalidArgumentError, r"p: a probability"),
    (lambda: C.UniformDelay(0.2, 0.1), InvalidArgumentError, "low <= high"),
    (lambda: C.GilbertElliott(0.1, -1), InvalidArgumentError, "p_bg"),
    (lambda: C.ExponentialDelay(0.0, 1.0), InvalidArgumentError, "mean"),
    (lambda: C.make_channel("wifi:3"), UnknownNameError, "registered names"),
    (lambda: C.make_channel("delay:x"), InvalidArgumentError, "numbers"),
    (lambda: C.make_channel("delay"), InvalidArgumentError, "takes 1 numbers"),
    (lambda: C.make_channel(3.0), TypeError, "channel"),
    (lambda: C.Delay({(0, 3): 0.1}).tables(NET), InvalidArgumentError, "no link 0 -> 3"),
    (lambda: C.Delay([0.1, 0.2]).tables(NET), ShapeError, "one per link"),
    (lambda: T.Event(0.2, eps_low=0.3), InvalidArgumentError, "eps_low"),
    (lambda: C.delay_tolerance(0.4, 0.5, 1.0), InvalidArgumentError, "eps_low"),
    (lambda: C.check_delay_tolerance(C.Delay(0.1), T.Event(0.4), 1.0), InvalidArgumentError,
     "eps_low"),
])
def test_bad_channel_input_is_named(make, error, match):
    with pytest.raises(error, match=match):
        make()


def test_per_link_parameters(x0_paper):
    # Only link 0 -> 1 is delayed: deliveries appear on it alone.
    traj = navenv.simulate(NET, T.Event(0.2), x0_paper, 5.0, channel=C.Delay({(0, 1): 0.05}))
    delayed = {(s, r) for t_arr, s, r, t_send, _ in traj.deliveries if t_arr > t_send}
    assert delayed == {(0, 1)}
    assert C.Delay({(0, 1): 0.05}).max_delay == 0.05
    assert (C.Delay(0.1) + C.UniformDelay(0, 0.2)).max_delay == pytest.approx(0.3)
    assert repr(C.make_channel("delay:0.1+bernoulli:0.2")) == "Delay(0.1) + BernoulliLoss(0.2)"
