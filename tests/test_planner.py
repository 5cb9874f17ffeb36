"""train.planner: the rollout is never worse than its base on its own cost, on fixed episodes;
candidate sets; under a channel its rollouts draw fresh futures, never the episode's own."""

from __future__ import annotations

import numpy as np
import pytest

from navenv.errors import InvalidArgumentError
from train import planner as PL
from train.evaluate import evaluate

FAST = {"scenario": "paper", "horizon": 2.0}


def _cost(r, lam):
    pe = r["per_episode"]
    return np.asarray(pe["nav_ideal_error_mean"]) + lam * np.asarray(pe["broadcast_rate"])


@pytest.mark.parametrize(("base", "lam", "hold"), [
    ("decaying:0.05,0.5,2", 0.025, False),
    ("combined:0.04,0.3,1.5,0.1", 0.01, True),
    ("dynamic:0.03,0.5,1,2,0.5,0.1", 0.05, False),
    ("dynamic:0.02,0.5,1,2,0.5,0.1", 0.02, True),
])
def test_rollout_is_never_worse_than_its_base(base, lam, hold):
    from navenv.triggers import make_trigger

    planner = PL.RolloutPlanner(make_trigger(base), lam, hold=hold, threads=1)
    res = evaluate([planner, f"{base}@native"], 4, 10**6, **FAST)
    mine, theirs = _cost(res[planner.name], lam), _cost(res[f"{base}@native"], lam)
    assert np.all(mine <= theirs + 1e-12), (mine, theirs)
    assert np.any(mine < theirs - 1e-6)  # and it does improve somewhere
    assert res[planner.name]["action_mode"] == "native"


def test_candidate_sets():
    c = PL.candidates(4)
    assert c.shape == (16, 4) and (c[0] == PL.FOLLOW).all()
    assert PL.candidates(4, hold=True).shape == (81, 4)
    one = PL.candidates(4, hold=True, max_changed=1)
    assert one.shape == (9, 4) and ((one != PL.FOLLOW).sum(axis=1) <= 1).all()
    four = PL.candidates(4, hold=True, max_changed=1, broadcast_hold=True)
    assert four.shape == (13, 4) and (four == PL.BROADCAST_HOLD).sum() == 4
    assert PL.candidates(2, broadcast_hold=True).shape == (9, 2)


@pytest.mark.parametrize("base", ["event:0.0005", "dynamic:0.0005,0,1,2,0,0"])
def test_broadcast_then_hold_sends_once_and_mutes_the_rest_of_the_period(base):
    # The chosen agent broadcasts at the decision instant and not again in that period (its base
    # would fire many times), the others follow the base; the next period is the base's again.
    from navenv import ncs_v0
    from navenv.triggers import make_trigger

    trig = make_trigger(base)
    core = ncs_v0.batched_env(num_envs=2, action_mode="broadcast", trigger=trig, **FAST)
    core.reset(seed=5)
    planner = PL.RolloutPlanner(trig, 0.02, broadcast_hold=True, threads=1).bind(core)
    pick = [k for k, c in enumerate(planner.cands)
            if c[1] == PL.BROADCAST_HOLD and (np.delete(c, 1) == PL.FOLLOW).all()]
    cost = np.ones((2, len(planner.cands)))
    cost[0, pick[0]] = 0.0  # copy 0: agent 1 broadcasts, then holds; copy 1 follows the base
    cost[1, 0] = 0.0
    actions = planner.decide(np.arange(2), cost)
    assert actions.tolist() == [[0, 1, 0, 0], [0, 0, 0, 0]]
    sent = core.step(actions)[4]["broadcasts"]  # (B, N) in the period
    assert sent[0, 1] == 1 and sent[1, 1] > 1, sent
    assert (sent[:, [0, 2, 3]] > 1).all(), sent
    planner._restore_held(core.state)  # what the next decision does first
    again = core.step(np.zeros_like(actions))[4]["broadcasts"]
    assert again[0, 1] > 1, again


def test_planner_refuses_samples_without_a_channel_and_a_hold_without_threshold():
    from navenv.triggers import make_trigger

    p = PL.RolloutPlanner(make_trigger("event:0.1"), 0.02, samples=2)
    with pytest.raises(InvalidArgumentError, match="samples: the ideal channel"):
        evaluate([p], 2, 10**6, **FAST)
    for bad in (0, 1.5, True):
        with pytest.raises(InvalidArgumentError, match="samples: expected a positive int"):
            PL.RolloutPlanner(make_trigger("event:0.1"), 0.02, samples=bad)
    with pytest.raises(InvalidArgumentError, match="gap-threshold or the dynamic"):
        PL.RolloutPlanner(make_trigger("periodic:0.5"), 0.02, hold=True)


def test_under_a_channel_the_rollouts_draw_fresh_futures_not_the_episodes_own():
    # Every channel draw hashes the copy's channel seed (CI row 0): changing the live copies'
    # seed changes their future, and must not change what the planner sees of it. The planner's
    # own stream decides its futures: another stream gives other costs, the same one the same.
    from navenv import ncs_v0
    from navenv.triggers import make_trigger

    trig = make_trigger("event:0.05")
    core = ncs_v0.batched_env(num_envs=2, action_mode="broadcast", trigger=trig,
                              channel="delay:0.05+bernoulli:0.3+acks", **FAST)
    core.reset(seed=5)
    for _ in range(3):
        core.step(np.zeros((2, 4), dtype=np.int64))
    planner = PL.RolloutPlanner(trig, 0.02, samples=3, threads=1).bind(core)

    def costs(stream, live_seed=None):
        if live_seed is not None:
            core.state.CI[0] = live_seed
        planner.reset(seed=stream)
        return planner.candidate_costs()[1]

    first = costs(1)
    assert first.shape == (2, 16) and np.isfinite(first).all()
    np.testing.assert_array_equal(costs(1, live_seed=[123, 456]), first)
    assert not np.array_equal(costs(2), first)
    # The mean over the futures: one future per planner gives other costs than three.
    one = PL.RolloutPlanner(trig, 0.02, samples=1, threads=1).bind(core)
    one.reset(seed=1)
    assert not np.allclose(one.candidate_costs()[1], first)


def test_the_screen_keeps_only_improvements_that_clear_z_standard_errors():
    from navenv.triggers import make_trigger

    p = PL.RolloutPlanner(make_trigger("event:0.1"), 0.02, samples=4, z=2.0)
    follow = np.array([1.0, 2.0, 3.0, 4.0])
    cost = np.stack([follow, follow - 0.5, follow - np.array([3, -3, 3, -3]) * 0.2,
                     follow + 1.0])[None]  # (1 copy, 3 candidates + 1, 4 futures)
    out = p.screen(cost)
    # A steady gain of 0.5 clears any z; a gain of 0 +- 0.6 does not; a loss never does.
    assert out[0, 0] == 2.5 and out[0, 1] == 2.0 and np.isinf(out[0, 2:]).all(), out
    np.testing.assert_array_equal(PL.RolloutPlanner(make_trigger("event:0.1"), 0.02,
                                                    samples=4).screen(cost), cost.mean(axis=2))
    with pytest.raises(InvalidArgumentError, match="z: a standard error needs samples >= 2"):
        PL.RolloutPlanner(make_trigger("event:0.1"), 0.02, z=2.0)
    with pytest.raises(InvalidArgumentError, match="z: expected a finite number"):
        PL.RolloutPlanner(make_trigger("event:0.1"), 0.02, samples=2, z=-1.0)


def test_a_forced_packet_is_numbered_apart_so_later_packets_meet_the_same_fates():
    # Two copies of one state, one forcing agent 0 at the decision instant, under a base that
    # also sends in the period: afterwards each copy's packet numbers on agent 0's links have
    # moved by the base's own packets only, as if the forced one had taken no number.
    from navenv import ncs_v0
    from navenv.simulator import Counters, advance, channel_rows
    from navenv.triggers import make_trigger

    trig = make_trigger("event:0.002")  # the base sends several times a period
    core = ncs_v0.batched_env(num_envs=1, action_mode="broadcast", trigger=trig,
                              channel="delay:0.05+bernoulli:0.3", **FAST)
    core.reset(seed=5)
    core.step(np.zeros((1, 4), dtype=np.int64))
    planner = PL.RolloutPlanner(trig, 0.02, max_changed=1, threads=1).bind(core)
    rows = channel_rows(core.state, core.network).ints("count")
    before = core.state.CI[rows, 0].copy()
    tiled = PL._tile(core.state, np.array([0]), 2)
    force = np.zeros((4, 2), dtype=bool)
    force[0, 1] = True
    shifted = planner._number_apart(tiled, force)
    out0 = core.network.graph.src == 0
    assert (tiled.CI[rows][out0, 1] == before[out0] + PL._APART).all()
    counters = Counters.zeros(4, 2)
    advance(core.network, tiled, core.cfg.substeps_per_decision, core.cfg.substep, trig,
            force=force, counters=counters)
    PL._number_back(tiled, shifted)
    sent = counters.bcount - force  # (N, copies): the base's own broadcasts
    assert sent[0, 1] > 0, sent  # the forced copy's base sent after the forced packet
    src = np.asarray(core.network.graph.src)
    np.testing.assert_array_equal(tiled.CI[rows] - before[:, None], sent[src])


def _in_flight_core(channel="delay:0.05+bernoulli:0.3+acks"):
    """A core whose latest packet on some link is in flight at a decision instant, and where:
    (link, copy)."""
    from navenv import ncs_v0
    from navenv.simulator import channel_rows
    from navenv.triggers import make_trigger

    trig = make_trigger("event:0.03")
    core = ncs_v0.batched_env(num_envs=2, action_mode="broadcast", trigger=trig, channel=channel,
                              **FAST)  # fmt: skip
    core.reset(seed=3)
    rows = channel_rows(core.state, core.network)
    for _ in range(20):
        core.step(np.zeros((2, 4), dtype=np.int64))
        ln = core.state.CI[rows.ints("length")]
        if (ln > 0).any():
            e, b = (int(v[0]) for v in np.nonzero(ln > 0))
            return core, trig, rows, e, b
    raise AssertionError("no packet in flight at a decision instant")


@pytest.mark.parametrize("causal", [True, False])
def test_a_causal_planner_cannot_tell_a_packet_in_flight_from_a_lost_one(causal):
    # The same state twice, the second with the latest packet of one link lost instead of in
    # flight: a causal planner's rollouts re-draw that fate, so its costs are the same to the
    # bit; one that keeps the episode's fates (causal=False) sees the difference.
    from train.planner import RolloutPlanner

    core, trig, rows, e, b = _in_flight_core()
    planner = RolloutPlanner(trig, 0.02, samples=3, max_changed=1, causal=causal,
                             threads=1).bind(core)  # fmt: skip
    planner.reset(seed=9)
    queued = planner.sample_costs()[1]
    ln = rows.ints("length").start + e
    core.state.CI[ln, b] -= 1  # the packet is lost, so it is no longer queued
    planner.reset(seed=9)
    lost = planner.sample_costs()[1]
    assert np.array_equal(queued, lost) == causal


def test_forced_broadcasts_are_counted_by_what_their_receivers_held():
    core, trig, rows, e, b = _in_flight_core()
    planner = PL.RolloutPlanner(trig, 0.02, samples=2, threads=1).bind(core)
    i = int(core.network.graph.src[e])
    actions = np.zeros((2, 4), dtype=np.int64)
    actions[b, i] = 1

    def tally():
        before = dict(planner.forced)
        planner._tally_forced(actions)
        return {k: planner.forced[k] - before[k] for k in before}

    first = tally()
    assert sum(first[k] for k in ("current", "in_flight", "lost")) == 1
    core.state.CI[rows.ints("length").start + e, b] -= 1  # that packet is lost instead
    assert tally() == {"current": 0, "in_flight": 0, "lost": 1, "lost_recent": 1}
    assert first["lost"] == 1 or first["in_flight"] == 1


def test_the_redraw_queues_an_in_flight_packet_with_probability_one_minus_p():
    from navenv import _build

    core, trig, rows, e, b = _in_flight_core()
    planner = PL.RolloutPlanner(trig, 0.02, samples=2, threads=1).bind(core)
    planner.reset(seed=1)
    st = core.state
    K = 4000
    tiled = PL._tile(st, np.array([b]), K)
    before = int(st.CI[rows.ints("length").start + e, b])
    planner._redraw_in_flight(tiled, 1, 1, K)
    ln = tiled.CI[rows.ints("length").start + e]
    assert set(np.unique(ln)) == {before - 1, before}
    share = np.mean(ln == before)
    assert abs(share - 0.7) < 4 * np.sqrt(0.21 / K), share
    # A queued packet arrives one delay after its sender's last broadcast, with its value.
    N, m = core.N, core.network.m
    src = int(core.network.graph.src[e])
    o = _build.pure.held_offsets(N, m, core.network.local_size)
    slot = e * rows.cap + (int(st.CI[rows.ints("head").start + e, b]) + before - 1) % rows.cap
    # The same when the episode lost it: the re-draw writes the packet back itself.
    st.CI[rows.ints("length").start + e, b] -= 1
    st.CF[rows.floats("arrival").start + slot, b] = st.CF[rows.floats("value").start
                                                          + slot * m, b] = np.nan  # fmt: skip
    lost = PL._tile(st, np.array([b]), K)
    planner.reset(seed=1)  # the same draws
    planner._redraw_in_flight(lost, 1, 1, K)
    assert np.array_equal(lost.CI[rows.ints("length").start + e], ln)
    for copies in (tiled, lost):
        keep = copies.CI[rows.ints("length").start + e] == before
        np.testing.assert_array_equal(copies.CF[rows.floats("arrival").start + slot, keep],
                                      st.H[o[2] + src, b] + 0.05)
        np.testing.assert_array_equal(copies.CF[rows.floats("value").start + slot * m, keep],
                                      st.H[o[0] + src * m, b])
        assert (copies.CF[rows.floats("next")] > core._step_count[b] * core.cfg.decision_period
                ).all()


def test_a_packet_due_at_the_decision_instant_is_settled_not_re_drawn():
    # A broadcast forced at one decision instant is due at the next one (the delay is one
    # period): the episode has delivered or lost it by then, and the re-draw must leave it so.
    from navenv import ncs_v0
    from navenv.triggers import make_trigger

    trig = make_trigger("periodic:10")  # silent between decisions
    core = ncs_v0.batched_env(num_envs=4, action_mode="broadcast", trigger=trig,
                              channel="delay:0.05+bernoulli:0.3", **FAST)
    core.reset(seed=2)
    planner = PL.RolloutPlanner(trig, 0.02, samples=2, threads=1).bind(core)
    planner.reset(seed=0)
    from navenv.simulator import channel_rows

    rows = channel_rows(core.state, core.network)
    for _ in range(30):
        core.step(np.ones((4, 4), dtype=np.int64))
        tiled = PL._tile(core.state, np.arange(4), 8)
        ln = tiled.CI[rows.ints("length")].copy()
        planner._redraw_in_flight(tiled, 4, 1, 8)
        np.testing.assert_array_equal(tiled.CI[rows.ints("length")], ln)


def test_the_causal_planner_needs_constant_delays_and_bernoulli_losses():
    from navenv import ncs_v0
    from navenv.triggers import make_trigger

    trig = make_trigger("event:0.1")
    core = ncs_v0.batched_env(num_envs=1, action_mode="broadcast", trigger=trig,
                              channel="uniform_delay:0,0.05+bernoulli:0.2", **FAST)
    with pytest.raises(InvalidArgumentError, match="causal=False"):
        PL.RolloutPlanner(trig, 0.02, samples=2).bind(core)
    PL.RolloutPlanner(trig, 0.02, samples=2, causal=False).bind(core)


def test_the_channel_planner_is_reproducible_and_improves_on_its_base():
    from navenv.triggers import make_trigger

    base = "dynamic:0.03,0.5,1,2,0.5,0.1"
    chan = {"channel": "delay:0.05+bernoulli:0.3+acks", **FAST}
    p = PL.RolloutPlanner(make_trigger(base), 0.025, samples=2, threads=1)
    res = evaluate([p, f"{base}@native"], 3, 10**6, **chan)
    again = evaluate([PL.RolloutPlanner(make_trigger(base), 0.025, samples=2, threads=1)], 3,
                     10**6, **chan)  # fmt: skip
    np.testing.assert_array_equal(again[p.name]["per_episode"]["nav_ideal_error_mean"],
                                  res[p.name]["per_episode"]["nav_ideal_error_mean"])
    assert p.name == "planner:0.025x2"
    # Not guaranteed per episode (the cost is a sampled mean), but far on the mean here.
    assert np.mean(_cost(res[p.name], 0.025)) < np.mean(_cost(res[f"{base}@native"], 0.025))


@pytest.mark.parametrize("base", ["dynamic:0.02,0.5,1,2,0.5,0.1",
                                  "dynamic:0.02,0.5,1,2,0.5,0/0.03,0.4,1,2,0.5,0/"
                                  "0.03,0.4,1,2,0.5,0/0.02,0.5,1,2,0.5,0"])
def test_a_hold_mutes_the_dynamic_rule_and_its_eta_decays_freely(base):
    # The held agent must not broadcast for the period while the others go on as before, its
    # eta must decay as exp(-beta t) (the forcing off: a raised c0 alone would feed d c0^2 into
    # it), and the rows must come back as they were.
    from navenv import _kernel as K
    from navenv import ncs_v0
    from navenv.simulator import Counters, advance
    from navenv.triggers import make_trigger

    trig = make_trigger(base)
    core = ncs_v0.batched_env(num_envs=8, action_mode="broadcast", trigger=trig, **FAST)
    core.reset(seed=3)
    planner = PL.RolloutPlanner(trig, 0.02, hold=True, threads=1).bind(core)
    st = core.state
    nsub = 10 * core.cfg.substeps_per_decision  # 0.5 s, at the start: every agent broadcasts
    held = PL._tile(st, np.arange(st.B), 1)
    free = PL._tile(st, np.arange(st.B), 1)
    Q0 = held.Q.copy()
    mask = np.zeros((st.B, core.N), dtype=bool)
    mask[:, 1] = True
    saved = planner._apply_hold(held, mask)
    r = K.DYN_ROWS
    assert held.Q[r, 0] == PL._HOLD_C0 and held.Q[r + 4, 0] == 0.0
    eta0 = Q0[r + K.DYN_ETA].copy()
    ch, cf = Counters.zeros(core.N, st.B), Counters.zeros(core.N, st.B)
    for s, c in ((held, ch), (free, cf)):
        advance(core.network, s, nsub, core.cfg.substep, trig, counters=c, threads=1)
    assert (cf.bcount[1] > 0).all() and (ch.bcount[1] == 0).all()
    beta = Q0[r + 3]
    np.testing.assert_allclose(held.Q[r + K.DYN_ETA], eta0 * np.exp(-beta * nsub
                                                                  * core.cfg.substep),
                               rtol=1e-12, atol=1e-300)
    held.Q[saved[0]] = saved[1]
    keep = np.ones(len(Q0), dtype=bool)
    rows = core.N * r  # the trigger's rows; the uncertainty's follow
    keep[K.DYN_ETA:rows:r] = keep[K.DYN_TRIAL:rows:r] = False  # eta itself moves on
    for row in range(K.DYN_BEH, r):
        keep[row:rows:r] = False  # and the kernel's cache of its exponentials fills
    np.testing.assert_array_equal(held.Q[keep], Q0[keep])


def test_the_planner_file_is_refused_beside_another_front(tmp_path):
    import json

    from train.front import default_front_path, env_key, front_digest
    from train.main import load_planner

    front = json.loads(default_front_path({"scenario": "paper"}).read_text())
    rows = {"rows": [], "key": env_key({"scenario": "paper"}), "front_sha256": front_digest(front)}
    path = tmp_path / "paper_planner.json"
    path.write_text(json.dumps(rows))
    assert load_planner(path) is not None
    other = dict(front, curves={"tuned": front["curves"]["tuned"][1:]})
    other_path = tmp_path / "paper.json"
    other_path.write_text(json.dumps(other))
    assert load_planner(path, front_path=other_path) is None  # another front: its bases differ
    path.write_text(json.dumps(dict(rows, front_sha256=None)))
    assert load_planner(path) is None


def test_the_shipped_planner_file_belongs_to_the_shipped_front():
    # A front rebuilt without rerunning `python -m train.planner --write` would leave the main
    # job without its planner row, silently: the shipped pair must match.
    from train.main import PLANNER_FILE, load_planner

    assert PLANNER_FILE.exists() and load_planner() is not None


def test_the_rows_print_the_forced_broadcasts_only_where_a_channel_counted_them():
    row = {"planner": "planner:0.02x16z2", "base": "event:0.1@native", "rate": 2.0,
           "error": 0.05, "agent_decisions": 800,
           "envelope_difference": {"mean": -0.01, "relative": -0.2, "ci95": [-0.02, -0.005],
                                   "envelope_error": 0.05},
           "forced": {"current": 3, "in_flight": 1, "lost": 6, "lost_recent": 2}}
    text = PL.format_rows({"rows": [row]})
    assert "10 forced broadcasts in 800 agent-decisions" in text
    assert "lost the latest packet 6 (of which sent less than the largest delay ago: 2)" in text
    quiet = PL.format_rows({"rows": [{**row, "forced": dict.fromkeys(row["forced"], 0)}]})
    assert "forced" not in quiet and "-20.0%" in quiet


@pytest.mark.parametrize("flags", [["--samples", "4"], ["--z", "2"], ["--known-in-flight"]])
def test_the_cli_refuses_channel_options_on_the_ideal_channel(flags, capsys):
    with pytest.raises(SystemExit):
        PL.main(["--episodes", "1", *flags])
    assert f"{flags[0]}: only under --channel" in capsys.readouterr().err


def test_a_front_without_native_points_is_refused_with_the_way_out():
    # The shipped lossy front is all gated re-senders (threshold_force): the planner rolls out
    # only native rules, and says where a front with native points is.
    from train.planner import base_for

    gated = {"policy": "gated:0.03,0.01,0.5,0.05,0.2,0.05@threshold_force",
             "train": {"rate": 2.0, "error": 0.1, "return": -30.0}}  # fmt: skip
    with pytest.raises(InvalidArgumentError, match=r"no native point.*--front.*git show"):
        base_for({"curves": {"tuned": [gated]}}, 0.02)
