"""Acknowledgements on the channel, the re-sending trigger and the (threshold, force) action mode.

The deterministic channels make every instant known in advance: with a constant delay D each
way an ack is back 2 D after the send, and a dead link never answers, so the re-sending
trigger's broadcasts are exact multiples of its timeout or none at all.
"""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import navenv
from navenv import channels as C
from navenv import triggers as T
from navenv.env_core import NCSCore
from navenv.errors import ActionError, InvalidArgumentError
from navenv.scenarios import consensus, paper

LOSSY = "delay:0.05+bernoulli:0.3"
X0 = np.array([1.0, -2.0, 3.0, 0.5])
QUIET = 100.0  # an event threshold the gap never reaches in these runs


def _times(traj, agent):
    return np.array([t for t, i in traj.broadcasts if i == agent])


def test_acks_leave_the_data_packets_and_the_dynamics_unchanged():
    for spec in (LOSSY, "uniform_delay:0.01,0.08+gilbert:0.2,0.4"):
        a = navenv.simulate(paper(), T.Event(0.1), X0, 5.0, channel=spec, seed=4)
        b = navenv.simulate(paper(), T.Event(0.1), X0, 5.0, channel=spec + "+acks", seed=4)
        assert np.array_equal(a.navigator.y, b.navigator.y)
        assert np.array_equal(a.real.y, b.real.y)
        assert a.broadcasts == b.broadcasts
    # Acks alone (no delay, no loss) are the channel-free run.
    a = navenv.simulate(paper(), T.Event(0.1), X0, 5.0)
    b = navenv.simulate(paper(), T.Event(0.1), X0, 5.0, channel="acks")
    assert np.array_equal(a.navigator.y, b.navigator.y)


def _intervals_after_first_send(t):
    return np.diff(t[1:])  # t[0] = 0 is common knowledge: acknowledged by everyone


def test_a_round_trip_longer_than_the_timeout_resends_every_timeout():
    # Delay 0.03 each way: every ack is back 0.06 s after its packet was sent.
    ch = C.Delay(0.03) + C.Acks()
    event = navenv.simulate(paper(), T.Event(0.1), X0, 2.0, channel=ch)
    late = navenv.simulate(paper(), T.Resend(0.1, 0.07), X0, 2.0, channel=ch)
    assert late.broadcasts == event.broadcasts  # every ack is in before the timeout
    early = navenv.simulate(paper(), T.Resend(0.1, 0.05), X0, 2.0, channel=ch)
    for i in range(4):
        gaps = _intervals_after_first_send(_times(early, i))
        assert len(gaps) > 5 and gaps.max() <= 0.05 + 1e-9
        assert np.isclose(gaps, 0.05, atol=1e-9).sum() >= 3  # re-sends at the timeout


def test_a_dead_link_makes_both_its_ends_resend_and_no_one_else():
    # 0 -> 1 loses everything: 0's packets to 1 and the acks of 1's packets to 0 (which travel
    # on 0 -> 1). Agents 2 and 3 never reach their threshold, and no one waits for them.
    ch = C.BernoulliLoss({(0, 1): 1.0}) + C.Acks()
    trig = T.Resend([0.1, 0.1, QUIET, QUIET], 0.2)
    traj = navenv.simulate(paper(), trig, X0, 3.0, channel=ch)
    for i in (0, 1):
        gaps = _intervals_after_first_send(_times(traj, i))
        assert len(gaps) >= 5 and gaps.max() <= 0.2 + 1e-9
        assert np.isclose(gaps, 0.2, atol=1e-9).sum() >= 2
    for i in (2, 3):
        assert list(_times(traj, i)) == [0.0]
    # The same rule on a lossless channel re-sends nothing: its broadcasts are the event rule's.
    ok = navenv.simulate(paper(), trig, X0, 3.0, channel="acks")
    assert ok.broadcasts == navenv.simulate(paper(), T.Event([0.1, 0.1, QUIET, QUIET]), X0,
                                            3.0).broadcasts  # fmt: skip


def test_resend_phi_is_the_event_rule_or_the_missed_timeout():
    r = T.Resend(0.1, 0.2)
    phi = r.phi(t=1.0, gap_inf=np.array([0.05, 0.3, 0.0, 0.0]),
                last_time=np.array([0.9, 0.9, 0.5, 0.5]),
                acked_at=np.array([np.inf, np.inf, np.inf, 0.6]))  # fmt: skip
    np.testing.assert_allclose(phi, [-0.05, 0.2, 0.3, -0.1])
    assert list(r.fires(t=1.0, gap_inf=np.zeros(2), last_time=np.array([0.8, 0.81]),
                        acked_at=np.array([np.inf, np.inf]))) == [True, False]  # fmt: skip


def test_the_state_term_of_resend_is_the_state_rule_where_nothing_times_out():
    # Every ack is back before the timeout, so only the threshold acts: the state rule's.
    a = navenv.simulate(paper(), T.Resend(0.05, 5.0, 0.3), X0, 3.0, channel="delay:0.01+acks")
    b = navenv.simulate(paper(), T.StateEvent(0.05, 0.3), X0, 3.0, channel="delay:0.01")
    assert a.broadcasts == b.broadcasts and np.array_equal(a.navigator.y, b.navigator.y)
    phi = T.Resend(0.1, 0.2, 0.5).phi(t=1.0, gap_inf=np.array([0.3]), last_time=np.array([0.9]),
                                      acked_at=np.array([0.0]), lap_hat_inf=np.array([0.2]))
    np.testing.assert_allclose(phi, [0.3 - (0.1 + 0.5 * 0.2)])


def test_resend_runs_only_where_acks_come_back():
    with pytest.raises(InvalidArgumentError, match="Acks"):
        navenv.simulate(paper(), T.Resend(0.1, 0.2), X0, 1.0, channel=LOSSY)
    with pytest.raises(InvalidArgumentError, match="acknowledgements"):
        NCSCore(1, action_mode="broadcast", trigger="resend:0.1,0.2,0")
    with pytest.raises(InvalidArgumentError, match="observe_acks"):
        NCSCore(1, observe_acks=True, channel=LOSSY)
    g = navenv.graph.Graph(4, [0, 1, 2, 3], [1, 2, 3, 0], 1.0, directed=True)
    with pytest.raises(InvalidArgumentError, match="reverse"):
        NCSCore(1, scenario="consensus", num_agents=4, graph=g, channel="delay:0.01+acks")


def _core(B=3, **kw):
    return NCSCore(B, action_mode="threshold_force", channel=LOSSY + "+acks", observe_acks=True,
                   max_cycles=60, **kw)  # fmt: skip


def _pairs(B, N, rng, force_p=0.3):
    a = np.empty((B, N, 2), dtype=np.float32)
    a[..., 0] = rng.uniform(-1, 0.5, (B, N))
    a[..., 1] = np.where(rng.random((B, N)) < force_p, 1.0, -1.0)
    return a


def test_every_delivered_packet_is_acknowledged_and_a_share_of_acks_is_lost():
    core = _core(B=16)
    core.reset(seed=2)
    rng = np.random.default_rng(0)
    outdeg = np.bincount(core._link_src, minlength=core.N)
    for k in range(60):
        # (No forced broadcast at t = 0: it would be common knowledge, delivered unacknowledged.)
        _, _, _, _, info = core.step(_pairs(core.B, core.N, rng, force_p=0.3 if k else 0.0))
        # Every packet delivered after t = 0 sends one ack back.
        assert np.array_equal(info["acks_sent"], info["packets_delivered"] - outdeg)
    ratio = info["acks_lost"].sum() / info["acks_sent"].sum()
    assert 0.25 < ratio < 0.35  # Bernoulli(0.3) on the reverse links, drawn on its own stream


def test_the_acked_field_and_state_follow_the_links():
    ch = C.BernoulliLoss({(0, 1): 1.0}) + C.Acks()
    core = NCSCore(1, action_mode="threshold_force", channel=ch, observe_acks=True)
    obs, _ = core.reset(seed=0)
    L = core.layout
    mask = obs[0][:, L["neighbour_mask"]]
    assert np.array_equal(obs[0][:, L["acked"]], mask)  # t = 0: everyone knows everything
    a = np.zeros((1, 4, 2), dtype=np.float32)
    a[..., 1] = -1.0
    core.step(a)  # (a broadcast forced at t = 0 would be common knowledge)
    a[..., 1] = 1.0  # everyone broadcasts now
    obs, *_ = core.step(a)
    acked = obs[0][:, L["acked"]]
    # Agent 0's only neighbour (1) never hears it; 1 hears 0 and 2 but 1's ack to 0 is lost.
    assert acked[0, 0] == 0 and acked[1].tolist() == [0.0, 1.0]
    assert acked[2, :2].tolist() == [1.0, 1.0] and acked[3, 0] == 1
    state = core.state_array()
    assert state.shape == (1, core.state_dim)
    links = C.links(core.network)
    # The last E entries: each link's latest packet acknowledged.
    flags = state[0, -len(links):]
    for k, (s, r) in enumerate(links):
        assert flags[k] == (0.0 if (s, r) in ((0, 1), (1, 0)) else 1.0)


def _forced_once(core, at: int, steps: int):
    """Observations of copy 0 over ``steps`` steps at the largest threshold (no event fires
    with ``eps_max=QUIET``), every agent forced
    to broadcast at the decision instant of step ``at`` only."""
    a = np.ones((core.B, core.N, 2), dtype=np.float32)
    out = []
    for k in range(steps):
        a[..., 1] = 1.0 if k == at else -1.0
        obs, *_ = core.step(a)
        out.append(obs[0])
    return out


def test_the_ack_gap_holds_the_old_value_until_the_ack_is_back():
    # delay 0.05 each way, no loss: the ack of a packet sent at a decision instant is back two
    # decisions later; until then the gap is to the value acknowledged before.
    core = NCSCore(1, action_mode="threshold_force", channel="delay:0.05+acks",
                   observe_acks=True, observe_ack_gap=True, max_cycles=20,
                   eps_max=QUIET)  # fmt: skip
    obs, _ = core.reset(seed=1)
    L = core.layout
    assert np.all(obs[0][:, L["ack_gap"]] == 0.0)  # t = 0: the initial values are known
    mask = obs[0][:, L["neighbour_mask"]].astype(bool)
    ys0 = obs[0][:, L["y_s"]]
    seen = _forced_once(core, at=2, steps=6)
    for k, o in enumerate(seen):
        gap, ack_gap = o[:, L["gap"]], o[:, L["ack_gap"]]
        if k == 2:  # sent at the instant that began this step, not acknowledged yet
            assert not o[:, L["acked"]].any()
            want = (o[:, L["y_s"]] - ys0)[:, [0] * core.max_deg]
        else:  # every value acknowledged: the gap to it is the event trigger's gap
            assert np.array_equal(o[:, L["acked"]].astype(bool), mask)
            want = gap[:, [0] * core.max_deg]
        np.testing.assert_allclose(ack_gap, np.where(mask, want, 0.0), rtol=0, atol=1e-6)


def test_the_ack_gap_on_a_dead_link_keeps_the_initial_value_and_is_in_the_state():
    ch = C.BernoulliLoss({(0, 1): 1.0}) + C.Acks()
    core = NCSCore(2, action_mode="threshold_force", channel=ch, observe_acks=True,
                   observe_ack_gap=True, max_cycles=4, eps_max=QUIET)  # fmt: skip
    obs, _ = core.reset(seed=0)
    L = core.layout
    ys0 = obs[:, :, L["y_s"]]
    seen = _forced_once(core, at=1, steps=3)
    o = seen[-1]
    acked, ack_gap = o[:, L["acked"]], o[:, L["ack_gap"]]
    # The links of the test above: agent 0 never hears back from 1, nor 1 from 0.
    assert acked[0, 0] == 0 and acked[1, 0] == 0 and acked[1, 1] == 1
    np.testing.assert_allclose(ack_gap[[0, 1], [0, 0]], (o[:, L["y_s"]] - ys0[0])[[0, 1], 0],
                               rtol=0, atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(ack_gap[1, 1], o[1, L["gap"]][0], rtol=0, atol=1e-6)
    assert not np.allclose(ack_gap[0, 0], o[0, L["gap"]][0])  # 0 did broadcast since t = 0
    # The state ends with the senders' newest acknowledged values, in link order.
    state = core.state_array()
    assert state.shape == (2, core.state_dim)
    E = core.network.graph.num_links
    np.testing.assert_array_equal(state[0, -E:], core._acked_value[:, 0, 0].astype(np.float32))
    links = C.links(core.network)
    assert state[0, -E + links.index((0, 1))] == np.float32(ys0[0, 0, 0])
    # An auto-reset starts the copy's values afresh: every gap 0 at its t = 0.
    a = np.ones((2, core.N, 2), dtype=np.float32)
    obs, _, _, _, info = core.step(a)
    assert info["_final"].all() and np.abs(info["final_observation"][..., L["ack_gap"]]).max() > 0
    assert np.all(obs[..., L["ack_gap"]] == 0.0)


def test_the_ack_gap_changes_no_other_number():
    rng = np.random.default_rng(4)
    plain, gapped = (_core(B=2, observe_ack_gap=on) for on in (False, True))
    o1, _ = plain.reset(seed=9)
    o2, _ = gapped.reset(seed=9)
    keep = np.r_[tuple(np.arange(gapped.layout.size)[gapped.layout[f]]
                       for f in plain.layout.names)]  # fmt: skip
    for _ in range(60):
        a = _pairs(2, 4, rng)
        o1, r1, *_ = plain.step(a)
        o2, r2, *_ = gapped.step(a)
        assert np.array_equal(o1, o2[..., keep]) and np.array_equal(r1, r2)
    E = gapped.network.graph.num_links
    assert np.array_equal(plain.state_array(), gapped.state_array()[:, :-E])
    with pytest.raises(InvalidArgumentError, match="observe_ack_gap"):
        NCSCore(1, observe_ack_gap=True, channel=LOSSY)


def test_force_minus_one_is_threshold_mode_bit_for_bit_and_force_broadcasts():
    rng = np.random.default_rng(1)
    plain = NCSCore(2, channel=LOSSY + "+acks", max_cycles=40)
    forced = NCSCore(2, action_mode="threshold_force", channel=LOSSY + "+acks", max_cycles=40)
    o1, _ = plain.reset(seed=5)
    o2, _ = forced.reset(seed=5)
    for _ in range(40):
        eps = rng.uniform(-1, 1, (2, 4)).astype(np.float32)
        o1, r1, *_ = plain.step(eps)
        o2, r2, *_ = forced.step(np.stack([eps, -np.ones_like(eps)], axis=-1))
        assert np.array_equal(o1, o2) and np.array_equal(r1, r2)
    forced.reset(seed=5)
    a = np.ones((2, 4, 2), dtype=np.float32)  # the largest threshold and force
    for _ in range(5):
        _, _, _, _, info = forced.step(a)
        assert (info["broadcasts"] >= 1).all()


def test_same_seed_same_episode_bit_for_bit_under_acks():
    runs = []
    for _ in range(2):
        core = _core(observe_ack_gap=True)
        obs, _ = core.reset(seed=11)
        rng = np.random.default_rng(3)
        out = [obs]
        for _ in range(60):
            obs, r, _, _, info = core.step(_pairs(core.B, core.N, rng))
            out += [obs, r, info["acks_lost"], core.state_array()]
        runs.append(out)
    assert all(np.array_equal(a, b) for a, b in zip(*runs, strict=True))


def test_threshold_force_actions_are_checked():
    core = _core(B=1)
    core.reset(seed=0)
    with pytest.raises(ActionError, match=r"\(1, 4, 2\)"):
        core.step(np.zeros((1, 4)))
    bad = np.zeros((1, 4, 2))
    bad[0, 2, 1] = 3.0
    with pytest.raises(ActionError, match="agent_2"):
        core.step(bad)
    env = navenv.parallel_env(action_mode="threshold_force", channel=LOSSY + "+acks")
    env.reset(seed=0)
    with pytest.raises(ActionError, match="two numbers"):
        env.step({a: np.float32(0.0) for a in env.agents})


def test_conformance_checkers_pass_in_threshold_force_mode_with_acks():
    kw = {"action_mode": "threshold_force", "channel": LOSSY + "+acks", "observe_acks": True,
          "observe_ack_gap": True, "max_cycles": 30}
    parallel_api_test(navenv.parallel_env(**kw), num_cycles=40)
    parallel_seed_test(lambda: navenv.parallel_env(**kw))
    from gymnasium.utils.env_checker import check_env

    env = navenv.ncs_v0.NCSGymEnv(**kw)
    assert env.action_space.shape == (4, 2)
    check_env(env, skip_render_check=True)


def test_torchrl_specs_hold_the_acks_and_the_pair_actions():
    pytest.importorskip("torchrl")
    from torchrl.envs.utils import check_env_specs

    from navenv.torchrl import GROUP, NCSTorchRLEnv

    env = NCSTorchRLEnv(2, seed=0, action_mode="threshold_force", channel=LOSSY + "+acks",
                        observe_acks=True, observe_ack_gap=True, return_state=True,
                        max_cycles=6)  # fmt: skip
    check_env_specs(env, seed=1)
    td = env.rollout(8, break_when_any_done=False)
    assert env.full_action_spec[GROUP, "action"].shape == (2, 4, 2)
    assert (GROUP, "info", "acks_sent") in td.keys(True)


def test_a_consensus_ring_runs_the_resend_rule_natively():
    net = consensus(6, "ring")
    traj = navenv.simulate(net, T.Resend(0.2, 0.3), np.linspace(-2, 2, 6), 3.0,
                           channel="delay:0.02+bernoulli:0.5+acks", seed=1)  # fmt: skip
    m = traj.metrics()
    assert not m["diverged"] and m["packets_lost"] > 0


def test_the_shipped_lossy_front_is_current_and_searched_every_default_space():
    from train import front as F
    from train.families import default_spaces

    env = {"scenario": "paper", "channel": LOSSY + "+acks"}
    path = F.default_front_path(env)
    data = F.load_front(path, env)
    # Every default space was searched, in the file's own search or in its warm starts'.
    searched, record = set(), data
    while record:
        searched |= set(record["training"]["spaces"])
        record = record.get("warm_start")
    assert set(default_spaces(env)) <= searched
    assert {"resend@native", "gated@threshold_force"} <= searched
    with pytest.raises(F.StaleFrontError, match="channel"):
        F.load_front(path, {"scenario": "paper", "channel": LOSSY})
    # Without acks the default spaces leave the re-sending rules out; with them they are in.
    for label in ("resend@native", "gated@threshold_force"):
        assert label not in default_spaces({"channel": LOSSY})
        assert label in default_spaces(env)
