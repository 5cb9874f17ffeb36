"""train.conditioned: choosing prices on training episodes, and returns at another price."""

import math

import numpy as np
import pytest

from train import conditioned
from train.evaluate import evaluate


def test_calibrate_finds_the_price_of_each_target_rate(monkeypatch):
    # A policy whose rate falls as price^-0.7 (not a power the secant step assumes exactly).
    calls = []

    def fake_rate(policy, price, episodes, threads, env_kwargs):
        calls.append(price)
        return 1.3 * price**-0.7 + 0.05 * math.log(price) ** 2

    monkeypatch.setattr(conditioned, "_rate", fake_rate)
    out = conditioned.calibrate("p", [0.8, 2.0, 5.0], price_range=(0.05, 4.0), steps=4,
                                log=lambda m: None)  # fmt: skip
    for target, row in out.items():
        assert abs(row["train_rate"] / target - 1) < 0.02, (target, row)
        assert row["train_rate"] == pytest.approx(fake_rate("p", row["price"], 0, 0, {}))
    assert len(calls) <= 7 + 3 * 4 + 3  # the scan, the steps and the checks above


def test_calibrate_refuses_a_bad_range():
    with pytest.raises(ValueError, match="price-range"):
        conditioned.calibrate("p", [1.0], price_range=(2.0, 1.0))


def test_returns_at_another_price_follow_from_the_broadcasts():
    kw = {"horizon": 1.0}
    a = evaluate(["event:0.1"], 4, 5, comm_cost=0.5, **kw)["event:0.1"]
    b = evaluate(["event:0.1"], 4, 5, comm_cost=2.0, **kw)["event:0.1"]
    np.testing.assert_array_equal(a["per_episode"]["broadcasts"], b["per_episode"]["broadcasts"])
    got = conditioned.price_returns(a, 2.0, 0.5, N=4)
    np.testing.assert_allclose(got, b["per_episode"]["return_mean"], rtol=1e-12, atol=1e-12)
    assert not np.allclose(got, a["per_episode"]["return_mean"])


def test_compare_pairs_each_price_with_the_front(tmp_path):
    import json

    from train.front import FORMAT, env_key

    kw = {"scenario": "paper", "horizon": 1.0}
    pts = ["event:0.05", "event:0.1", "event:0.2", "event:0.4"]
    path = tmp_path / "front.json"
    path.write_text(json.dumps({"format": FORMAT, "key": env_key(kw),
                                "curves": {"tuned": [{"policy": p} for p in pts]}}))
    # An analytic rule as the "conditioned" policy: its rate is the same at every price, and it
    # is a point of the front, so its paired difference there is exactly 0.
    out = conditioned.compare("event:0.1", {1.0: {"price": 0.3, "train_rate": 1.0},
                                            2.0: {"price": 2.0, "train_rate": 2.0}},
                              episodes=6, env_kwargs={**kw, "observe_comm_cost": True},
                              front=path, plot=tmp_path / "front.png")  # fmt: skip
    assert (tmp_path / "front.png").read_bytes()[:4] == b"\x89PNG"
    assert [r["price"] for r in out["rows"]] == [0.3, 2.0]
    for r in out["rows"]:
        assert r["envelope_difference"]["mean"] == pytest.approx(0.0, abs=1e-12)
        assert not r["met"]  # a zero difference is not below the envelope
        # The best analytic return at that price includes the policy itself: it cannot be
        # beaten by more than 0.
        assert r["best_analytic_return"]["difference"] <= 1e-9
    assert out["rows"][0]["return"] > out["rows"][1]["return"]  # a higher price costs more
    assert not out["met"]
    assert "| 1 | 0.3 |" in conditioned.format_rows(out)


def test_episode_rank_fitness_weighs_every_episode_the_same():
    from train.es import _fitness

    # Perturbation 0 is far better on one large-scale (high-price) episode and worse on the
    # two others; the mean return picks it, the episode ranks do not.
    rets = np.array([[-10.0, -1.2, -1.2], [-30.0, -1.0, -1.0]])
    assert np.argmax(_fitness(rets, "return")) == 0
    assert np.argmax(_fitness(rets, "episode-rank")) == 1
    np.testing.assert_allclose(_fitness(rets, "episode-rank"), [1 / 3, 2 / 3])


def test_a_price_conditioned_es_run_trains_and_evaluates_at_a_fixed_price(tmp_path):
    import json

    from train.es import ESConfig, train

    env = {"horizon": 2.0, "comm_cost": [0.1, 2.0], "observe_comm_cost": True}
    cfg = ESConfig(generations=4, population=8, episodes=4, eval_every=2, eval_episodes=8,
                   env_kwargs=env, fitness="episode-rank", scale=2.0, threads=1,
                   run_dir=str(tmp_path / "es"))  # fmt: skip
    run = train(cfg, log=lambda _: None)
    log = json.loads((run / "log.json").read_text())
    assert log["best_validation"] >= 0.0  # a gain over the start (0 for the start itself)
    name = f"torch:{run}"
    lo, hi = (evaluate([name], 4, 10**6, horizon=2.0, comm_cost=c, observe_comm_cost=True)[name]
              for c in (0.1, 2.0))  # fmt: skip
    assert np.isfinite(lo["return_mean"]) and np.isfinite(hi["return_mean"])
    with pytest.raises(ValueError, match="--fitness"):
        train(ESConfig(fitness="mean", run_dir=str(tmp_path / "x")), log=lambda _: None)


def test_the_price_is_observed_by_its_log_and_the_policy_file_reproduces_training(tmp_path):
    import json

    import torch

    from train.es import ESConfig, train

    env = {"horizon": 2.0, "comm_cost": [0.05, 4.0], "observe_comm_cost": True}
    cfg = ESConfig(generations=4, population=8, episodes=4, eval_every=2, eval_episodes=8,
                   env_kwargs=env, scale=2.0, threads=1, run_dir=str(tmp_path / "es"))
    run = train(cfg, log=lambda _: None)
    ckpt = torch.load(run / "policy.pt", weights_only=False)
    D = ckpt["obs_dim"]
    assert ckpt["log_columns"] == [D - 1]  # comm_cost is the last field
    # The normalisation statistics are those of log(price): log-uniform over [0.05, 4] has
    # mean log(sqrt(0.05 * 4)) (up to the 32 draws).
    assert abs(ckpt["obs_mean"][D - 1] - math.log(math.sqrt(0.05 * 4.0))) < 0.6
    # The file acts as the trained weights did: the same mean return on the validation seeds
    # (their prices drawn from the same streams).
    log = json.loads((run / "log.json").read_text())
    name = f"torch:{run}"
    r = evaluate([name], 8, 900_000, **env)[name]["return_mean"]
    assert abs(r - log["best_validation"]) < 1e-5 * abs(r)
