"""``train.sweep --search optuna``: Tune's OptunaSearch suggests rounds of points, each scored on
training episodes (never the held-out ones); the search is the same whatever order its trials
finish in, and a resume replays the finished rounds and goes on as the uninterrupted search."""

from __future__ import annotations

import json
import math

import pytest

pytest.importorskip("ray.tune")
pytest.importorskip("optuna")

from test_sweep import TINY, main_with_own_ray
from train import sweep as S


def _spec(**kw):
    sample = S.parse_sample(["learning_rate=loguniform:1e-5:1e-2"])
    base = {**S._DEFAULTS, "timesteps": 256, "episodes": 2, "search": "optuna", "sample": sample,
            "num_samples": 6, "search_batch": 2, "select_episodes": 3, "seeds": [0, 1]}  # fmt: skip
    return {**base, **kw}


def _score(row_or_trial) -> float:
    """A synthetic score with its peak at learning_rate 1e-3 (what the fake trials return)."""
    return -abs(math.log10(row_or_trial["ppo"]["learning_rate"]) + 3.0)


class FakeRun:
    """Stands for the Tune trials: writes each trial's row (its score from :func:`_score`, the
    seeds' rows in the given order), records what it trained, and can stop at a round."""

    def __init__(self, out, *, reverse=False, stop_at_round=None):
        self.out, self.reverse, self.stop_at_round = out, reverse, stop_at_round
        self.trained: list[str] = []
        self.rounds = 0
        self.sign = 1.0

    def __call__(self, trials):
        self.rounds += 1
        if self.rounds == self.stop_at_round:
            raise KeyboardInterrupt  # the driver is interrupted before this round runs
        for t in reversed(trials) if self.reverse else trials:
            if S._read_row(self.out, t["key"]) is not None:
                continue
            self.trained.append(t["key"])
            S._write_row(self.out, {
                "key": t["key"], "group": t["group"], "label": t["label"],
                "trainer": t["trainer"], "grid": t["grid"], "comm_cost": t["comm_cost"],
                "seed": t["seed"], "reference": t["reference"], "broadcast_rate": 1.0,
                "nav_ideal_error_mean": 0.1, "return_mean": -1.0, "diverged_fraction": 0.0,
                "envelope_difference": None,
                "select_return": self.sign * _score(t) + 0.01 * t["seed"],
            })  # fmt: skip


def _points(summary):
    return [(p["point"], p["config"]["learning_rate"]) for p in summary["points"]]


def test_search_is_the_same_in_any_completion_order_and_learns(tmp_path):
    spec = _spec()
    trials, summary = S.search_rounds(spec, tmp_path / "a", FakeRun(tmp_path / "a"), print)
    _, again = S.search_rounds(spec, tmp_path / "b", FakeRun(tmp_path / "b", reverse=True), print)
    assert _points(again) == _points(summary)  # the rounds, not the order, fix the suggestions
    assert S._optuna_searcher({}, 0, 6)._sampler._n_startup_trials == 2
    assert len(trials) == 6 * 2 and len({t["key"] for t in trials}) == 12
    assert summary["complete"] and len(summary["points"]) == 6
    for p in summary["points"]:  # the score is the mean over the point's seeds
        lr = p["config"]["learning_rate"]
        assert 1e-5 <= lr <= 1e-2
        assert p["select_return"] == pytest.approx(-abs(math.log10(lr) + 3.0) + 0.005)
    best = summary["best"]
    assert best["select_return"] == max(p["select_return"] for p in summary["points"])
    # It adapts: the same search told other scores suggests the same random start (the first
    # third of the points), then other points.
    flipped = FakeRun(tmp_path / "d")
    flipped.sign = -1.0
    _, told = S.search_rounds(spec, tmp_path / "d", flipped, print)
    assert _points(told)[:2] == _points(summary)[:2]
    assert _points(told)[2:] != _points(summary)[2:]
    other = S.search_rounds({**spec, "sample_seed": 1}, tmp_path / "c", FakeRun(tmp_path / "c"),
                            print)[1]  # fmt: skip
    assert _points(other) != _points(summary)


def test_a_resumed_search_replays_its_rounds_and_trains_only_the_rest(tmp_path):
    spec = _spec()
    whole = FakeRun(tmp_path / "whole")
    _, uninterrupted = S.search_rounds(spec, tmp_path / "whole", whole, print)
    first = FakeRun(tmp_path / "cut", stop_at_round=3)
    with pytest.raises(KeyboardInterrupt):
        S.search_rounds(spec, tmp_path / "cut", first, print)
    assert len(first.trained) == 2 * 2 * 2  # two rounds of two points, two seeds each
    resumed = FakeRun(tmp_path / "cut")
    _, summary = S.search_rounds(spec, tmp_path / "cut", resumed, print)
    assert _points(summary) == _points(uninterrupted)
    assert len(resumed.trained) == 12 - 8 and not set(resumed.trained) & set(first.trained)


def test_a_round_with_a_missing_row_stops_the_search(tmp_path):
    class Failing(FakeRun):
        def __call__(self, trials):
            super().__call__(trials if self.rounds else trials[:-1])  # round 1 loses a row

    _, summary = S.search_rounds(_spec(), tmp_path, Failing(tmp_path), print)
    assert not summary["complete"] and len(summary["points"]) == 2
    assert all("select_return" not in p for p in summary["points"])


def test_bad_searches_are_named():
    cases = {
        "search": ("hyperband", "expected one of"),
        "num_samples": (0, "--num-samples"),
        "select_episodes": (0, "--select-episodes"),
        "search_batch": (0, "--search-batch"),
        "comm_cost": ([0.25, 0.5], "one search per price"),
        "grid": ({"gamma": [0.9, 0.99]}, "gamma"),
    }
    for field, (value, words) in cases.items():
        with pytest.raises(S.InvalidArgumentError, match=words):
            S.check_search(_spec(**{field: value}))
    S.check_search(_spec(grid={"gamma": [0.9]}, comm_cost=[0.25]))  # one value each is fine


def test_cli_search_flags(tmp_path, capsys):
    with pytest.raises(SystemExit):
        S.main(["--search", "optuna", "--out", str(tmp_path / "x")])
    assert "--num-samples" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        S.main(["--search-batch", "2", "--out", str(tmp_path / "y")])
    assert "only with --search" in capsys.readouterr().err


def test_search_sweep_runs_on_ray_and_resumes(tmp_path):
    """Two rounds of one point, real (tiny) trials: every row has its training-episode score,
    the second point was suggested after the first one's score, and a resume runs nothing."""
    out = tmp_path / "out"
    args = ["--search", "optuna", "--sample", "learning_rate=loguniform:1e-4:1e-3",
            "--num-samples", "2", "--search-batch", "1", "--select-episodes", "2", *TINY,
            "--out", str(out), "--num-cpus", "2"]  # fmt: skip
    result = main_with_own_ray(args)
    rows = result["trials"]
    assert len(rows) == 2 and result["failed"] == [] and result["missing"] == []
    assert [r["label"].split(",")[0] for r in rows] == ["point=0", "point=1"]
    for r in rows:
        assert r["select_episodes"] == 2 and math.isfinite(r["select_return"])
        assert r["select_return"] != r["return_mean"]  # other episodes than the held-out ones
    search = result["search"]
    assert search["complete"] and search["best"]["heldout"]["n"] == 1
    assert [p["select_return"] for p in search["points"]] == [r["select_return"] for r in rows]
    saved = json.loads((out / "sweep.json").read_text())
    assert saved["search"] == "optuna" and saved["select_episodes"] == 2
    again = S.main(["--resume", str(out), "--verbose", "0"])
    assert again["trials"] == rows and again["search"]["points"] == search["points"]
