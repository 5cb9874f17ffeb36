"""The gated re-sender (``gated:C0,C1,ALPHA,SIGMA,TIMEOUT,EPS_R``): the analytic rule that
reads the ``ack_gap`` field, as a policy, as a search space of ``train.tune``, and in the
evaluation tool, which gives it the fields it reads."""

from __future__ import annotations

import numpy as np
import pytest

from agents.base import PolicyModeError
from agents.baselines import unacked_after
from agents.spec import make_policy
from navenv.env_core import NCSCore
from train.evaluate import evaluate
from train.families import FAMILIES, BatchEvaluator, Space, bound_hits, default_spaces, policy_name

ACKS = "delay:0.05+bernoulli:0.3+acks"
ENV = {"channel": ACKS, "horizon": 2.0}
RULE = "0.03,0.01,0.5,0.05"


def _obs(core, acked, ack_gap, since):
    """An observation of ``core`` (one copy) with the given ``acked`` (N, D), ``ack_gap``
    (N, D) (m = 1) and ``time_since_broadcast`` (N,); every slot a real neighbour."""
    L = core.layout
    obs = np.zeros((1, core.N, L.size), dtype=np.float32)
    obs[0, :, L["neighbour_mask"]] = 1.0
    obs[0, :, L["acked"]] = acked
    obs[0, :, L["ack_gap"]] = ack_gap
    obs[0, :, L["time_since_broadcast"]] = np.asarray(since)[:, None]
    return obs


def test_the_gate_counts_only_the_neighbours_far_from_their_acknowledged_value():
    core = NCSCore(1, action_mode="threshold_force", channel=ACKS, observe_acks=True,
                   observe_ack_gap=True)  # fmt: skip
    L = core.layout
    acked = np.array([[0, 1], [0, 1], [1, 0], [0, 0]])
    gap = np.array([[0.5, 9.0], [0.01, 9.0], [9.0, 0.01], [-0.2, 0.3]])
    obs = _obs(core, acked, gap, [0.3, 0.3, 0.3, 0.1])
    # Ungated: every agent with a missing ack and the timeout passed.
    assert unacked_after(obs, L, 0.2).tolist() == [[True, True, True, False]]
    assert np.array_equal(unacked_after(obs, L, 0.2, 0.0), unacked_after(obs, L, 0.2))
    # Gated at 0.1: agent 1's missing ack is close to its acknowledged value, agent 2's large
    # gap is on an acknowledged slot; agent 3 is gated in but its timeout has not passed.
    assert unacked_after(obs, L, 0.2, 0.1).tolist() == [[True, False, False, False]]
    assert unacked_after(obs, L, 0.05, 0.25).tolist() == [[True, False, False, True]]
    # Per-agent timeouts and gaps.
    assert unacked_after(obs, L, np.array([0.5, 0.2, 0.2, 0.05]),
                         np.array([0.1, 0.001, 0.1, 0.5])).tolist() == [[False, True, False, False]]
    # One copy's (N, size) observation reads the same.
    assert unacked_after(obs[0], L, 0.2, 0.1).tolist() == [True, False, False, False]
    with pytest.raises(PolicyModeError, match="observe_ack_gap"):
        bare = NCSCore(1, action_mode="threshold_force", channel=ACKS, observe_acks=True)
        unacked_after(np.zeros((1, 4, bare.layout.size)), bare.layout, 0.2, 0.1)


def test_a_gate_that_never_opens_is_the_combined_threshold_bit_for_bit():
    res = evaluate([f"gated:{RULE},0.2,10", f"combined:{RULE}@threshold", f"gated:{RULE},0.2,0"],
                   episodes=4, **ENV)  # fmt: skip
    shut, held, open_ = (res[k]["per_episode"] for k in res)
    for key in ("broadcast_rate", "nav_ideal_error_mean", "return_mean"):
        assert np.array_equal(shut[key], held[key]), key
    assert res[f"gated:{RULE},0.2,10"]["action_mode"] == "threshold_force"
    assert np.all(open_["broadcast_rate"] > held["broadcast_rate"])  # it does re-send


def test_the_search_space_runs_the_named_policys_numbers():
    fam = FAMILIES["gated@threshold_force"]
    assert fam.label in default_spaces({"channel": ACKS})
    assert fam.label not in default_spaces({"channel": "delay:0.05+bernoulli:0.3"})
    params = Space(fam, 4, np.array([0, 1, 1, 0])).decode(
        np.array([[0.3, 0.4, 0.5, 0.6, 0.2, 0.45, 0.35, 0.3, 0.5, 0.4, 0.25, 0.5]]))
    seeds = list(range(10**6, 10**6 + 4))
    batch = BatchEvaluator(ENV, seeds)(fam, params)
    name = policy_name(fam, params[0])
    assert name.endswith("@threshold_force")
    res = evaluate([name], episodes=4, seed=seeds[0], **ENV)[name]["per_episode"]
    for key in BatchEvaluator.METRICS:
        assert np.array_equal(batch[key][0], res[key]), key
    # A gate that never opens and a timeout of the horizon are the rule's own limits.
    top = params.copy()
    top[..., 4], top[..., 5] = fam.dims[4].hi, fam.dims[5].hi
    assert bound_hits(fam.label, top[0]) == []


def test_the_gated_rule_says_which_fields_and_mode_it_needs():
    pol = make_policy(f"gated:{RULE},0.2,0.05")
    assert pol.params == (0.03, 0.01, 0.5, 0.05, 0.2, 0.05)
    with pytest.raises(PolicyModeError, match=r"\['ack_gap'\].*observe_ack_gap=True"):
        pol.bind(NCSCore(1, action_mode="threshold_force", channel=ACKS, observe_acks=True))
    with pytest.raises(PolicyModeError, match="threshold_force"):
        pol.bind(NCSCore(1, channel=ACKS))
    with pytest.raises(PolicyModeError, match="timeout has 2 values for 4 agents"):
        make_policy("gated:0.03,0.01,0.5,0.05,0.2,0.1/0.03,0.01,0.5,0.05,0.3,0.1").bind(
            NCSCore(1, action_mode="threshold_force", channel=ACKS, observe_acks=True,
                    observe_ack_gap=True))
