"""The a-posteriori bound (19) in the env's infos holds along whole episodes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navenv.ncs_v0 import parallel_env


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bound_covers_the_real_navigator_error(seed):
    env = parallel_env()  # paper scenario, quadratic uncertainty, omega = 30: (17) holds
    env.reset(seed=seed)
    worst = 0.0
    bound = math.inf
    while env.agents:
        _, _, _, _, infos = env.step({a: np.array([0.0], np.float32) for a in env.agents})
        info = next(iter(infos.values()))
        worst = max(worst, info["real_nav_error"])
        bound = info["error_bound_a_posteriori"]
        assert math.isfinite(bound)
        assert info["real_nav_error"] <= bound
    assert 0 < worst < bound


def test_bound_is_infinite_without_a_lipschitz_constant():
    env = parallel_env(scenario_kwargs={"uncertainty": "paper_I"})
    env.reset(seed=0)
    _, _, _, _, infos = env.step({a: np.array([0.0], np.float32) for a in env.agents})
    assert all(math.isinf(i["error_bound_a_posteriori"]) for i in infos.values())
