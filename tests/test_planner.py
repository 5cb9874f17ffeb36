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


def test_planner_refuses_a_channel_and_a_hold_without_threshold():
    from navenv.triggers import make_trigger

    p = PL.RolloutPlanner(make_trigger("event:0.1"), 0.02)
    with pytest.raises(InvalidArgumentError, match="ideal channel"):
        evaluate([p], 2, 10**6, channel="delay:0.01", **FAST)
    with pytest.raises(InvalidArgumentError, match="gap-threshold"):
        PL.RolloutPlanner(make_trigger("dynamic:0.03,0.5,1,2,0.5,0.1"), 0.02, hold=True)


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
