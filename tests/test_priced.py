"""The price-indexed threshold rule (``agents.priced``) and its builder (``train.priced_base``)."""

import numpy as np
import pytest

from agents.base import PolicyModeError
from agents.spec import make_policy
from navenv.env_core import NCSCore
from navenv.errors import InvalidArgumentError
from train.front import default_front_path, load_front
from train.priced_base import best_at, priced_name, threshold_points

LOW, HIGH = "decaying:0.02,0.3,0.5", "combined:0.1,1,1.2,0.01"
NAME = f"priced:0.1={LOW};1={HIGH}"


def _obs(prices):
    core = NCSCore(len(prices), action_mode="threshold", comm_cost=(0.01, 10.0),
                   observe_comm_cost=True, horizon=1.0)  # fmt: skip
    obs, _ = core.reset(seed=3, options={"comm_cost": prices})
    # Past t = 0 and with neighbour disagreement, so that both terms of the rules are live.
    for _ in range(4):
        obs, *_ = core.step(np.zeros((core.B, core.N), dtype=np.float32))
    return core, obs


def test_interpolates_thresholds_geometrically_in_log_price():
    core, obs = _obs([0.05, 0.1, np.sqrt(0.1), 1.0, 5.0])
    rule = make_policy(NAME).bind(core)
    lo = make_policy(LOW).bind(core).thresholds(obs)
    hi = make_policy(HIGH).bind(core).thresholds(obs)
    eps = rule.thresholds(obs)
    assert not np.allclose(lo, hi)  # (the price is observed in float32: rtol 1e-6)
    np.testing.assert_allclose(eps[[0, 1]], lo[[0, 1]], rtol=1e-6)  # at and below the first
    np.testing.assert_allclose(eps[2], np.sqrt(lo[2] * hi[2]), rtol=1e-6)  # log midpoint
    np.testing.assert_allclose(eps[[3, 4]], hi[[3, 4]], rtol=1e-6)  # at and above the last
    act = rule.act(obs)
    np.testing.assert_allclose(core.eps_from_action(act), np.clip(eps, core.cfg.eps_min,
                                                                  core.cfg.eps_max), rtol=1e-5)


def test_needs_the_price_in_the_observation():
    with pytest.raises(PolicyModeError, match="observe_comm_cost=True"):
        make_policy(NAME).bind(NCSCore(1, action_mode="threshold"))


@pytest.mark.parametrize("spec, match", [
    ("priced:0.1", "priced:C1=RULE1"),
    ("priced:x=event:0.1", "not a number"),
    ("priced:1=event:0.1;0.5=event:0.2", "increasing"),
    ("priced:0.1=periodic:0.5", "no threshold-mode rule"),
])  # fmt: skip
def test_bad_names_are_refused(spec, match):
    with pytest.raises(InvalidArgumentError, match=match):
        make_policy(spec)


def test_built_from_the_front_by_training_return():
    kw = {"scenario": "paper"}
    front = load_front(default_front_path(kw), kw)
    points = threshold_points(front)
    assert all("@" not in p["policy"] for p in points)
    cheap, dear = best_at(points, 0.05, 0.05, 1.0), best_at(points, 5.0, 0.05, 1.0)
    assert cheap["rate"] > 2 * dear["rate"]  # a dearer broadcast picks a sparser point
    name = priced_name(front, [0.05, 0.5, 5.0], 0.05, 1.0)
    rule = make_policy(name)
    assert rule.rules[0].name == cheap["policy"]
    assert rule.rules[-1].name == dear["policy"]
    # An anchor between two of the same rule changes nothing and is dropped.
    prices = np.geomspace(0.3, 1.0, 60)
    picks = [best_at(points, c, 0.05, 1.0)["policy"] for c in prices]
    k = next(k for k in range(len(prices) - 2) if picks[k] == picks[k + 2])
    same = priced_name(front, list(prices[k:k + 3]), 0.05, 1.0)
    assert same.count("=") == 2


def test_the_native_anchors_are_the_fronts_combined_native_points():
    # The base of train.es --native: one family, so that the env runs one trigger kind.
    from agents.torch_policy import NativeResidual

    kw = {"scenario": "paper"}
    front = load_front(default_front_path(kw), kw)
    native = threshold_points(front, "native", "combined")
    assert native and all(p["policy"].startswith("combined:") for p in native)
    tuned_native = {e["policy"].removesuffix("@native") for e in front["curves"]["tuned"]
                    if e["policy"].startswith("combined:") and e["policy"].endswith("@native")}
    assert tuned_native <= {p["policy"] for p in native}
    name = priced_name(front, [0.05, 0.5, 5.0], 0.05, 1.0, native=True)
    res = NativeResidual(name, 1.0)
    assert res.priced.rules[0].name == best_at(native, 0.05, 0.05, 1.0)["policy"]
    assert {type(t).__name__ for t in res.anchors} == {"Combined"}


def test_a_residual_es_over_it_saves_a_policy_that_loads_and_acts(tmp_path):
    from agents.priced import PricedRule
    from agents.torch_policy import TorchPolicy
    from train.es import ESConfig, train

    env = {"horizon": 1.0, "comm_cost": [0.05, 2.0], "observe_comm_cost": True}
    cfg = ESConfig(generations=1, population=2, episodes=2, eval_every=1, eval_episodes=2,
                   base=NAME, fitness="episode-rank", env_kwargs=env, threads=1,
                   run_dir=str(tmp_path / "es"))  # fmt: skip
    run = train(cfg, log=lambda _: None)
    pol = TorchPolicy.load(run)
    assert isinstance(pol.residual.policy, PricedRule)
    core, obs = _obs([0.1, 1.0])
    act = pol.bind(core).act(obs)
    assert act.shape == (2, core.N) and np.all(np.isfinite(act))


def test_native_anchors_of_two_families_change_kind_with_the_price():
    # The dynamic rule is the envelope's shape at high prices (low rates), combined at low
    # ones: a base of both is one KindBands, and it is no threshold-mode policy.
    from agents.torch_policy import KindBands, native_residual

    kw = {"scenario": "paper"}
    front = load_front(default_front_path(kw), kw)
    name = priced_name(front, [0.05, 0.5, 5.0], 0.05, 1.0, native=True,
                       families=("combined", "dynamic"))  # fmt: skip
    rule = make_policy(name)
    assert [r.name.split(":")[0] for r in rule.rules] == ["combined", "combined", "dynamic"]
    pts = [p for f in ("combined", "dynamic") for p in threshold_points(front, "native", f)]
    assert rule.rules[-1].name == best_at(pts, 5.0, 0.05, 1.0)["policy"]
    bands = native_residual(name, 1.0)
    assert isinstance(bands, KindBands) and len(bands.bands) == 2
    with pytest.raises(PolicyModeError, match="base of a native residual"):
        rule.bind(NCSCore(1, action_mode="threshold", observe_comm_cost=True))
