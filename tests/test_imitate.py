"""train.imitate: the planner's advantages, the one-step gain of a cut, the imitated policy in
the env (its base alone when it never forces), and a tiny end-to-end run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navenv.errors import InvalidArgumentError
from navenv.triggers import make_trigger
from train import imitate as IM
from train import planner as PL
from train.evaluate import evaluate

FAST = {"scenario": "paper", "horizon": 2.0}
BASE = "combined:0.04,0.3,1.5,0.1"


def test_single_rows_pick_one_broadcast_and_the_rest_following():
    for hold in (False, True):
        c = PL.candidates(4, hold=hold)
        rows = IM.single_rows(c)
        for i, r in enumerate(rows):
            want = np.full(4, PL.FOLLOW)
            want[i] = PL.BROADCAST
            assert (c[r] == want).all()
    with pytest.raises(InvalidArgumentError, match="single broadcast"):
        IM.single_rows(PL.candidates(4)[:1])


def test_advantages_agree_with_the_planner_choice():
    data = IM.collect(make_trigger(BASE), 0.02, FAST, 2, threads=1)
    M, N = data["adv"].shape
    assert data["obs"].shape[:2] == (M, N) and data["action"].shape == (M, N)
    assert M == 2 * 40 and set(data["episode"]) == {0, 1}  # 2 s / 0.05 s decisions, 2 copies
    assert np.isfinite(data["adv"]).all()
    # Following is candidate 0: where the planner followed, no single broadcast was cheaper,
    # and where it forced exactly one agent, that agent's advantage is negative.
    followed = data["action"].sum(axis=1) == 0
    assert (data["adv"][followed] >= 0).all()
    one = data["action"].sum(axis=1) == 1
    assert one.any()
    assert (data["adv"][one][data["action"][one] == 1] < 0).all()


def test_gain_curve_finds_the_cut_and_the_oracle():
    adv = np.array([-3.0, -1.0, 2.0, 5.0, 0.5])
    perfect = IM.gain_curve(-adv, adv)
    assert perfect["gain"] == -4.0 and perfect["captured"] == 1.0 and perfect["forced"] == 2
    assert perfect["auc"] == 1.0 and perfect["cut"] == 1.0
    worst = IM.gain_curve(adv, adv)  # ranks the costly decisions first: forcing never pays
    assert worst["forced"] == 0 and worst["gain"] == 0.0 and math.isinf(worst["cut"])
    assert worst["auc"] == 0.0
    assert perfect["paying_mean"] == -2.0 and perfect["wrong_median"] == 2.0


def test_a_policy_that_never_forces_is_its_base_and_one_that_always_does_is_not():
    import torch

    base = make_trigger(BASE)
    net = torch.nn.Sequential(torch.nn.Linear(1, 1))  # scores are unused at cut = inf
    never = IM.ImitatedPolicy(base, name="never")
    always = IM.ImitatedPolicy(base, net=net, mean=0.0, std=1.0, cut=-math.inf, name="always")
    always.features = lambda obs, state=None: np.zeros((obs.shape[0] * obs.shape[1], 1))
    res = evaluate([never, always, f"{BASE}@native"], 3, 10**6, **FAST)
    ref = res[f"{BASE}@native"]["per_episode"]["nav_ideal_error_mean"]
    assert np.array_equal(res["never"]["per_episode"]["nav_ideal_error_mean"], ref)
    assert res["never"]["action_mode"] == "native"
    # a broadcast at every decision instant: 20 per agent-second at least
    assert res["always"]["broadcast_rate"] >= 1 / 0.05
    assert res["always"]["broadcast_rate"] > 2 * res["never"]["broadcast_rate"]


def test_run_end_to_end_and_its_errors():
    report, pol = IM.run(FAST, make_trigger(BASE), 0.02, episodes=3, validation=1, epochs=2,
                         threads=1)
    assert report["decisions"] == 40 * 4 and report["fit_decisions"] == 2 * 40 * 4
    assert 0.0 <= report["captured"] <= 1.0 and report["gain"] <= 0.0
    res = evaluate([pol], 2, 10**6, **FAST)
    assert res[pol.name]["action_mode"] == "native"
    gain, _ = IM.run(FAST, make_trigger(BASE), 0.02, episodes=3, validation=1, epochs=2,
                     loss="gain", threads=1)
    assert gain["loss"] == "gain" and 0.0 <= gain["fit_captured"] <= 1.0
    with pytest.raises(InvalidArgumentError, match="loss"):
        IM.run(FAST, make_trigger(BASE), 0.02, episodes=3, validation=1, loss="mse")
    with pytest.raises(InvalidArgumentError, match="validation"):
        IM.run(FAST, make_trigger(BASE), 0.02, episodes=3, validation=3)
    with pytest.raises(InvalidArgumentError, match="ideal"):
        IM.run({**FAST, "channel": "delay:0.01"}, make_trigger(BASE), 0.02, episodes=3,
               validation=1)
