"""``train.tune`` on Ray: every space's search and validation as a Ray Tune trial gives the
serial run's front, bit for bit (every job is seeded), the per-degree-class phase included."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ray.tune")

from train import tune as TU
from train.ray_map import RayMap, RayMapError

FAST = {"scenario": "paper", "horizon": 2.0}
KW = {"spaces": ["event@native", "decaying@threshold"], "episodes": 4,
      "rounds_per_parameter": 0.7, "degree_rate": 1.2, "validation_episodes": 4, "threads": 1,
      "progress": None}  # fmt: skip


def _key(points):
    return [(p.label, np.round(p.params, 15).tolist(), p.rate, p.error, p.ret) for p in points]


def _fail(x):
    raise ValueError(f"job {x} fails")


def test_tune_on_ray_equals_the_serial_run(tmp_path):
    serial = TU.tune(FAST, **KW)
    with RayMap(num_cpus=2, storage=tmp_path, name="t") as mapper:
        on_ray = TU.tune(FAST, mapper=mapper, **KW)
        # The shared searches, the envelope's spaces going on, the per-degree ones, the
        # validation.
        assert mapper.calls == 4
        with pytest.raises(RayMapError, match="_fail"):
            RayMap(storage=tmp_path, max_failures=0)(_fail, [1])
    assert serial["degree"] is not None and serial["degree"]["spaces"]
    assert _key(on_ray["front"]) == _key(serial["front"])
    assert _key(on_ray["points"]) == _key(serial["points"])
    for label, pts in serial["families"].items():
        assert _key(on_ray["families"][label]) == _key(pts), label
    assert on_ray["points_evaluated"] == serial["points_evaluated"]
