"""train.evaluate: the CLI contract (JSON keys, CSV, table, PNG for sweeps), common random
numbers, the metrics' definitions and the paired difference to the envelope."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from agents import PolicyModeError
from train import evaluate as E

# Short episodes keep the tests fast; the transient window still splits them.
FAST = {"horizon": 3.0}
REQUIRED = ["broadcast_rate", "nav_ideal_error_mean", "nav_ideal_error_max",
            "real_nav_error_mean", "real_nav_error_max", "return_mean",
            "nav_ideal_error_transient", "nav_ideal_error_steady"]  # fmt: skip


def test_cli_writes_json_csv_and_a_table(tmp_path, capsys):
    js, cs = tmp_path / "out.json", tmp_path / "out.csv"
    names = ["event:0.4", "periodic:0.5", "centralized:0.2", "always", "never", "random:0.1",
             "decaying:0.1,0.8,0.7", "state:0.1,0.3", "event:0.2@broadcast"]
    E.main([*names, "--episodes", "3", "--seed", str(E.EVAL_SEED), "--json", str(js),
            "--csv", str(cs), "--horizon", "3", "--no-progress"])
    data = json.loads(js.read_text())
    assert list(data) == names  # keyed by each policy's name as given, nothing else
    for name in names:
        r = data[name]
        for key in REQUIRED:
            assert isinstance(r[key], float), (name, key)
            lo, hi = r[key + "_ci95"]
            assert lo <= r[key] <= hi, (name, key)
        assert r["episodes"] == 3 and r["seed"] == E.EVAL_SEED
        assert len(r["per_episode"]["nav_ideal_error_mean"]) == 3
        assert 0.0 <= r["diverged_fraction"] <= 1.0
    assert data["event:0.4"]["action_mode"] == "threshold"
    assert data["event:0.2@broadcast"]["action_mode"] == "broadcast"
    assert data["centralized:0.2"]["needs_state"] is True
    with open(cs) as fh:
        rows = list(csv.DictReader(fh))
    assert [r["policy"] for r in rows] == names
    assert {"broadcast_rate", "broadcast_rate_lo", "broadcast_rate_hi"} <= set(rows[0])
    out = capsys.readouterr().out
    assert "bcast/agent/s" in out and "nav-ideal mean" in out and "periodic:0.5" in out


def test_cli_sweeps_draw_the_pareto_plot_and_the_envelope(tmp_path, capsys):
    js, png = tmp_path / "sweep.json", tmp_path / "pareto.png"
    E.main(["event:0.3", "periodic:0.5", "--sweep", "event:0.05..1.0:3",
            "--sweep", "decaying:0.05..0.5:3,0.5,1.0", "--episodes", "3", "--horizon", "3",
            "--json", str(js), "--plot", str(png), "--no-progress"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads(js.read_text())
    grid = ["event:0.05", "event:0.2236", "event:1", "decaying:0.05,0.5,1",
            "decaying:0.1581,0.5,1", "decaying:0.5,0.5,1"]
    assert set(grid) <= set(data)
    assert data["event:0.05"]["sweep"] == "event:0.05..1.0:3"
    env = data["_envelope"]
    assert env["points"] and set(env["curves"]) == {"event:0.05..1.0:3",
                                                    "decaying:0.05..0.5:3,0.5,1.0"}
    d = data["event:0.3"]["envelope_difference"]
    assert d["mean"] is not None and d["ci95"][0] <= d["mean"] <= d["ci95"][1]
    assert "envelope_difference" not in data["event:0.05"]
    out = capsys.readouterr().out
    assert "Lower envelope" in out and "Paired difference" in out


def test_a_legend_of_long_names_is_saved_whole_without_a_warning(tmp_path):
    # Per-degree policy names run to hundreds of characters: tight_layout cannot fit them
    # beside the axes (a UserWarning a new user saw from the main job, and a clipped legend).
    import struct
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10.0, 5.6), dpi=120)
    name = "/".join(["combined:0.000142284349518,0.131224117884,0.307085039196,0.0367"] * 4)
    for k in range(3):
        ax.plot([1.0, 2.0], [k + 1.0, k + 2.0], label=f"{name}@native{k}")
    png = tmp_path / "pareto.png"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        E.finish_pareto_plot(fig, ax, [1.0, 4.0], "error", "title", png)
    width = struct.unpack(">I", png.read_bytes()[16:20])[0]  # the PNG's IHDR width
    assert 0.75 * 10.0 * 120 < width < 2 * 10.0 * 120  # the legend in, not a 3,000-px strip
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert all(len(t) <= 72 and t.endswith(f"@native{k}") for k, t in enumerate(texts))


def test_help_documents_the_grammar(capsys):
    with pytest.raises(SystemExit):
        E.main(["--help"])
    out = capsys.readouterr().out
    for token in ("event:EPS", "decaying:C0,C1,ALPHA", "state:EPS0,SIGMA", "periodic:T",
                  "centralized:SIGMA", "always", "never", "random:P", "sb3:PATH",
                  "--sweep", "10**6", "--scenario", "--uncertainty", "--action-mode",
                  "--num-agents", "--graph", "--decision-period"):
        assert token in out, token


def test_cli_reports_bad_input(capsys):
    with pytest.raises(SystemExit) as exc:
        E.main(["periodic:0.5", "--action-mode", "threshold", "--episodes", "2"])
    assert exc.value.code == 2
    assert "cannot act in 'threshold' mode" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        E.main(["event:0.4", "--num-agents", "6", "--episodes", "2"])
    assert "--num-agents does not apply to scenario 'paper'" in capsys.readouterr().err


def test_scenario_flags_become_scenario_kwargs():
    args = E.build_parser().parse_args(["never", "--scenario", "consensus", "--num-agents",
                                        "6", "--graph", "ring", "--omega", "50",
                                        "--comm-cost", "0.3", "--decision-period", "0.1"])
    kw = E.env_kwargs_from_args(args)
    assert kw == {"scenario": "consensus", "comm_cost": 0.3, "decision_period": 0.1,
                  "scenario_kwargs": {"num_agents": 6, "graph": "ring", "omega": 50.0}}


def test_common_random_numbers_and_seeds():
    both = E.evaluate(["event:0.3", "event:0.6"], episodes=2, seed=123, **FAST)
    alone = E.evaluate(["event:0.6"], episodes=2, seed=123, **FAST)
    for key in ("nav_ideal_error_mean", "broadcast_rate", "return_mean"):
        np.testing.assert_array_equal(both["event:0.6"]["per_episode"][key],
                                      alone["event:0.6"]["per_episode"][key])
    # Episode b is the episode of seed S + b.
    second = E.evaluate(["event:0.6"], episodes=1, seed=124, **FAST)
    assert (second["event:0.6"]["per_episode"]["nav_ideal_error_mean"][0]
            == alone["event:0.6"]["per_episode"]["nav_ideal_error_mean"][1])
    assert E.EVAL_SEED == 10**6 == E.TRAIN_SEED_LIMIT


def test_metric_definitions():
    res = E.evaluate(["never", "always", "periodic:0.5", "event:0.2"], episodes=2, seed=5,
                     **FAST)
    h, dp = 3.0, 0.05
    # Broadcasts per agent per second with the t = 0 broadcasts included.
    assert res["never"]["broadcast_rate"] == pytest.approx(1 / h)
    assert res["always"]["broadcast_rate"] == pytest.approx(1 / dp)  # t = 0 and every step after
    assert res["periodic:0.5"]["broadcast_rate"] == pytest.approx(6 / h)  # 0, 0.5, .., 2.5
    r = res["event:0.2"]
    per = r["per_episode"]
    tr, st = 2.0 / dp, (h - 2.0) / dp
    np.testing.assert_allclose(
        (per["nav_ideal_error_transient"] * tr + per["nav_ideal_error_steady"] * st) / (tr + st),
        per["nav_ideal_error_mean"], rtol=1e-12)
    assert np.all(per["nav_ideal_error_max"] >= per["nav_ideal_error_mean"])
    assert np.all(per["nav_ideal_error_steady_max"] <= per["nav_ideal_error_max"] + 1e-12)
    m, (lo, hi) = E.mean_ci(per["return_mean"])
    assert r["return_mean"] == m and r["return_mean_ci95"] == [lo, hi]
    assert r["return_mean"] < 0


def test_mean_ci_is_the_t_interval():
    x = np.array([1.0, 2.0, 4.0, 7.0])
    m, (lo, hi) = E.mean_ci(x)
    half = 3.182446305284263 * x.std(ddof=1) / 2.0  # t_{0.975, 3}
    assert m == 3.5 and lo == pytest.approx(m - half) and hi == pytest.approx(m + half)
    assert math.isnan(E.mean_ci([1.0])[1][0])


def test_paired_difference_of_a_policy_to_itself_is_zero():
    res = E.evaluate(["event:0.3"], episodes=3, seed=9, **FAST)
    env = E.envelope(res, names=["event:0.3"])
    d = env.paired_difference(res["event:0.3"])
    assert d["mean"] == pytest.approx(0.0, abs=1e-15)
    assert d["ci95"][0] == pytest.approx(0.0, abs=1e-15)
    # A positional policy that is also a grid point: evaluated once, difference 0.
    res = E.evaluate(["event:0.2"], sweeps=["event:0.1..0.4:3"], episodes=3, seed=9, **FAST)
    assert res["event:0.2"]["sweep"] == "event:0.1..0.4:3"
    assert res["event:0.2"]["envelope_difference"]["mean"] == pytest.approx(0.0, abs=1e-15)


def test_the_best_analytic_return_is_the_best_analytic_point_paired_per_episode():
    def result(family, returns):
        r = np.asarray(returns, dtype=np.float64)
        return {"family": family, "return_mean": float(r.mean()), "broadcast_rate": 1.0,
                "per_episode": {"return_mean": r}}  # fmt: skip

    mine = result("torch", [-10.0, -12.0, -11.0])
    results = {"torch:RUN": mine, "torch:OTHER": result("torch", [0.0, 0.0, 0.0]),
               "event:0.3": result("event", [-11.0, -12.5, -12.0]),
               "combined:1,2,3,4": result("combined", [-10.5, -13.5, -12.0])}  # fmt: skip
    b = E.best_analytic_return(mine, results)
    # The learned policies (itself and the better one) are no analytic point.
    assert b["policy"] == "event:0.3" and b["return"] == pytest.approx(-11.833333333333334)
    m, ci = E.mean_ci([1.0, 0.5, 1.0])
    assert b["difference"]["mean"] == pytest.approx(m) and b["difference"]["ci95"] == ci
    mine["best_analytic_return"] = b
    line = E.format_best_returns(results).splitlines()[1]
    assert line.split()[:2] == ["torch:RUN", f"{m:+.4g}"] and "event:0.3" in line
    with pytest.raises(E.InvalidArgumentError, match="no analytic policy"):
        E.best_analytic_return(mine, {"torch:RUN": mine})


def test_envelope_interpolates_in_log_rate_and_takes_the_minimum():
    def fake(rate, errs):
        return {"broadcast_rate": rate, "nav_ideal_error_mean": float(np.mean(errs)),
                "per_episode": {"nav_ideal_error_mean": np.asarray(errs, dtype=float)}}

    res = {"a1": fake(1.0, [1.0, 1.2]), "a2": fake(4.0, [0.2, 0.4]),
           "b1": fake(0.5, [3.0, 3.0]), "b2": fake(2.0, [0.1, 0.1])}
    env = E.envelope(res, names={"A": ["a1", "a2"], "B": ["b2", "b1"]})
    # At rate 2: A gives halfway (log) between 1.1 and 0.3 = 0.7; B gives 0.1 -> B.
    val, curve = env.at(2.0)
    assert curve.label == "B" and val == pytest.approx(0.1)
    val, curve = env.at(3.0)
    assert curve.label == "A"
    w = math.log(3.0) / math.log(4.0)
    assert val == pytest.approx((1 - w) * 1.1 + w * 0.3)
    d = env.paired_difference(fake(3.0, [1.0, 1.0]))
    expected = 1.0 - ((1 - w) * np.array([1.0, 1.2]) + w * np.array([0.2, 0.4]))
    assert d["mean"] == pytest.approx(expected.mean()) and d["between"] == ["a1", "a2"]
    assert env.paired_difference(fake(10.0, [1.0, 1.0]))["mean"] is None
    assert [p["policy"] for p in env.points()] == ["b1", "a1", "b2", "a2"]


def test_evaluate_checks_every_binding_before_running():
    with pytest.raises(PolicyModeError, match=r"periodic:0\.5"):
        E.evaluate(["event:0.3", "periodic:0.5"], episodes=2, action_mode="threshold", **FAST)


def test_one_hundred_paper_episodes_take_seconds():
    """The contract of the issue: 100 episodes of the paper scenario in seconds."""
    import time

    E.evaluate(["event:0.4"], episodes=2, seed=1)  # warm the compiled kernel
    t0 = time.perf_counter()
    res = E.evaluate(["event:0.4"], episodes=100)
    elapsed = time.perf_counter() - t0
    assert res["event:0.4"]["episodes"] == 100
    assert elapsed < 30.0, elapsed


def test_a_trained_model_is_evaluated_as_a_point_against_the_envelope(tmp_path):
    pytest.importorskip("stable_baselines3")
    import gymnasium
    from gymnasium import spaces
    from stable_baselines3 import PPO

    from navenv.env_core import NCSCore

    lo, hi = NCSCore(1).obs_bounds()

    class Spaces(gymnasium.Env):  # only the spaces matter: the model is not trained here
        observation_space = spaces.Box(lo, hi, dtype=np.float32)
        action_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)

    PPO("MlpPolicy", Spaces(), seed=0, device="cpu").save(tmp_path / "model.zip")
    js, png = tmp_path / "out.json", tmp_path / "p.png"
    name = f"sb3:{tmp_path / 'model.zip'}"
    E.main([name, "--sweep", "event:0.01..2:4", "--episodes", "2", "--horizon", "3",
            "--json", str(js), "--plot", str(png), "--no-progress"])
    r = json.loads(js.read_text())[name]
    assert r["family"] == "sb3" and r["action_mode"] == "threshold"
    assert "envelope_difference" in r
    assert png.stat().st_size > 0


def test_native_rules_sharing_a_core_give_each_rule_its_own_numbers_bit_for_bit(monkeypatch):
    # Native rules of one kind, and rules held at decision instants, run as one core of a copy
    # per point and episode; every number must be the one of a core per rule, under an ideal
    # and a lossy channel, and with the points split over several cores.
    names = ["combined:0.01,0.2,0.5,0.03@native", "event:0.3@native",
             "combined:0.02,0.3,0.4,0.05/0.01,0.2,0.5,0.03/0.02,0.3,0.4,0.05/"
             "0.01,0.2,0.5,0.03@native", "dynamic:0.02,0.5,1,2,0.5,0.1@native",
             "combined:0.03,0.1,1,0@native", "decaying:0.05,0.5,2",
             "dynamic:0.03,0.4,1,1.5,0.5,0.2@native", "combined:0.01,0.2,0.5,0.03@threshold",
             "state:0.05,0.2@threshold", "event:0.2@threshold"]  # fmt: skip
    for kw, copies in (({}, E.SHARED_CORE_COPIES), ({"channel": "delay:0.03+bernoulli:0.2"}, 6)):
        one = E.evaluate(names, 3, 123, share_cores=False, horizon=2.0, **kw)
        monkeypatch.setattr(E, "SHARED_CORE_COPIES", copies)  # 6: two points per core
        shared = E.evaluate(names, 3, 123, horizon=2.0, **kw)
        assert list(one) == list(shared) == names
        for n in names:
            for key, arr in one[n]["per_episode"].items():
                np.testing.assert_array_equal(arr, shared[n]["per_episode"][key], err_msg=n)
            assert {k: v for k, v in one[n].items() if k not in ("seconds", "per_episode")} == {
                k: v for k, v in shared[n].items() if k not in ("seconds", "per_episode")}
        assert len({tuple(shared[n]["per_episode"]["broadcasts"]) for n in names}) == len(names)
    pols = [E.make_policy(n.split("@")[0]) for n in names]
    modes = ["native"] * 5 + ["threshold", "native"] + ["threshold"] * 3
    assert E._shared_groups(pols, modes, 4) == [[0, 2, 4], [1], [3, 6], [5, 7, 8, 9]]
    modes[0] = modes[4] = "threshold"  # threshold rules of any family share one core
    assert E._shared_groups(pols, modes, 4) == [[0, 4, 5, 7, 8, 9], [1], [2], [3, 6]]
