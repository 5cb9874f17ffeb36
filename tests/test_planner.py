"""train.planner: the rollout is never worse than its base on its own cost, on fixed episodes;
candidate sets; the ideal channel only."""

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


def test_planner_refuses_a_channel_and_a_hold_without_threshold():
    from navenv.triggers import make_trigger

    p = PL.RolloutPlanner(make_trigger("event:0.1"), 0.02)
    with pytest.raises(InvalidArgumentError, match="ideal channel"):
        evaluate([p], 2, 10**6, channel="delay:0.01", **FAST)
    with pytest.raises(InvalidArgumentError, match="gap-threshold or the dynamic"):
        PL.RolloutPlanner(make_trigger("periodic:0.5"), 0.02, hold=True)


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
