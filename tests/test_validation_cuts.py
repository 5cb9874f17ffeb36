"""``python -m benchmarks.validation_cuts``'s measures, on made-up validation numbers (no
simulation): nothing dropped rises by 0, a dropped front point shows, and the race keeps what
lies near its space's envelope."""

from __future__ import annotations

import numpy as np

from benchmarks import validation_cuts as VC
from train.search import INIT_ROUND, Point


def _point(label, rate, error, rnd=0):
    return Point(label, np.zeros(0), np.array([[rate]]), rate, error, -error, rnd)


def _metrics(rate, errors):
    errors = np.asarray(errors, dtype=float)
    return {"broadcast_rate": np.full(len(errors), rate), "nav_ideal_error_mean": errors,
            "return_mean": -errors}  # fmt: skip


def test_keeping_everything_rises_by_nothing_and_dropping_a_front_point_rises():
    pts = [_point("a", r, 1.0 / r) for r in (0.4, 1.0, 3.0, 12.0)]
    assert VC.rises(pts, pts) == {"envelope_rise": 0.0, "family_rise": 0.0}
    worse = [_point("a", 3.0, 0.5)]  # above the dropped point's 1/3
    got = VC.rises([pts[0], pts[1], worse[0], pts[3]], pts)
    assert got["envelope_rise"] > 0.1 and got["family_rise"] > 0.1


def test_the_race_drops_a_point_far_above_its_space_and_keeps_the_old_grids():
    # Each space is raced against its own envelope: "a/degree"'s far point goes although it
    # starts the per-degree search, "a"'s old-grid point (INIT_ROUND) stays.
    cands = [_point("a", 1.0, 1.0), _point("a", 2.0, 0.5), _point("a", 1.5, 5.0),
             _point("a", 1.6, 5.0, INIT_ROUND), _point("a", 4.0, 0.25),
             _point("a/degree", 1.0, 1.0), _point("a/degree", 2.0, 0.5),
             _point("a/degree", 1.5, 5.0, INIT_ROUND)]  # fmt: skip
    # On the first 2 episodes the numbers are the means; later episodes do not matter.
    metrics = [_metrics(p.rate, [p.error, p.error, 100.0]) for p in cands]
    keep = VC.race_keep(cands, metrics, 2, 0.1)
    assert keep.tolist() == [True, True, False, True, True, True, True, False]
    assert VC.race_keep(cands, metrics, 2, 10.0).all()  # a slack that keeps everything
