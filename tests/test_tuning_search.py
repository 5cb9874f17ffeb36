"""benchmarks.tuning_search: the project's search and Optuna's samplers get the same budget and
the same starting points, and the output is complete."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytest.importorskip("optuna")

from benchmarks import tuning_search as TS
from train.families import FAMILIES, BatchEvaluator, Space
from train.search import INIT_ROUND
from train.tune import SCREEN_EPISODES, TUNE_SEED

# Short episodes: the tests check the machinery, not the numbers.
FAST = ["--scenario", "paper", "--horizon", "2"]


def test_same_budget_finite_envelopes_and_json(tmp_path):
    path = tmp_path / "out.json"
    data = TS.main([*FAST, "--spaces", "event@native", "--episodes", "4",
                    "--validation-episodes", "4", "--batch", "16", "--json", str(path)])
    on_disk = json.loads(path.read_text())
    assert {"optuna_version", "command", "seeds", "validation_seeds", "spaces"} <= set(on_disk)
    sp = on_disk["spaces"]["event@native"]
    assert set(sp["methods"]) == {"project", *TS.SAMPLERS}
    assert set(sp["relative"]) == set(TS.SAMPLERS)
    points = {name: r["points"] for name, r in sp["methods"].items()}
    raced = points.pop("race")
    assert len(set(points.values())) == 1 and points["project"] > 0, points
    # The race (on the first episode of four here) evaluates fewer children to the end.
    assert sp["methods"]["race"]["raced_out"] > 0
    assert raced == points["project"] - sp["methods"]["race"]["raced_out"]
    for r in sp["methods"].values():
        assert {"seconds", "screened_out", "envelope", "front", "rates_covered"} <= set(r)
        assert set(r["envelope"]) == {str(x) for x in on_disk["table_rates"]}
        # Rates well inside what a 2 s episode reaches.
        assert all(math.isfinite(r["envelope"][k]) for k in ("2.0", "5.0"))
        assert r["rates_covered"] > 0
    for rel in sp["relative"].values():
        assert rel["rates"] > 0 and all(math.isfinite(rel[k]) for k in ("median", "max", "min"))
    # The validation episodes follow the training ones.
    assert data["validation_seeds"][0] == data["seeds"][1]


def test_optuna_starts_from_the_project_start_and_stops_at_the_budget():
    env = {"scenario": "paper", "horizon": 2.0}
    seeds = range(TUNE_SEED, TUNE_SEED + 4)
    ev = BatchEvaluator(env, seeds)
    scr = BatchEvaluator(env, list(seeds)[-SCREEN_EPISODES:])
    fam = FAMILIES["event@native"]
    space = Space(fam, ev.N)
    project, proposed, raced_out = TS.run_project(space, fam, ev, scr, TUNE_SEED)
    assert raced_out == 0 and proposed >= len(project)
    start = np.stack([p.u for p in project if p.round <= 0])  # screened like Optuna's
    init = TS.initial_points(space, fam.label, TUNE_SEED)
    assert len(init) >= len(start) and {p.round for p in project} >= {INIT_ROUND, 0}
    n0 = ev.points_evaluated
    pts, _ = TS.run_optuna("nsga2", space, fam, ev, scr, budget=len(start) + 5, init=init,
                           seed=TUNE_SEED, batch=64)  # fmt: skip
    assert ev.points_evaluated - n0 == len(pts) == len(start) + 5
    np.testing.assert_allclose(np.stack([p.u for p in pts[:len(start)]]), start, atol=1e-12)
