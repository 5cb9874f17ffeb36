"""``train.behaviour``: the learned factor on the base threshold, recorded per decision."""

import numpy as np
import pytest

from navenv.errors import InvalidArgumentError


def _zero_residual(tmp_path, base="decaying:0.05,0.5,1"):
    """A residual ES policy whose MLP outputs 0: it is its base rule exactly."""
    from navenv.env_core import NCSCore
    from train.es import MLP, ESConfig, _save

    cfg = ESConfig(base=base, hidden=[4], env_kwargs={"horizon": 1.0, "observe_age": True},
                   run_dir=str(tmp_path))  # fmt: skip
    core = NCSCore(1, action_mode="threshold", **cfg.env())
    D = core.obs_dim
    mlp = MLP([D, 4, 1])
    _save(tmp_path, cfg, mlp, mlp.init(np.random.default_rng(0)), np.zeros(D), np.ones(D), D, [])
    return f"torch:{tmp_path}", cfg.env()


def test_a_zero_residual_applies_factor_one(tmp_path):
    from train.behaviour import SIGNALS, record, summary

    spec, env = _zero_residual(tmp_path)
    rows = record(spec, 4, env)
    assert rows.shape[1] == 1 + len(SIGNALS) and len(rows) == 4 * 4 * 19  # t = 0 left out
    np.testing.assert_allclose(rows[:, 0], 0.0, atol=1e-6)
    s = summary(rows)
    assert s["factor_median"] == pytest.approx(1.0, abs=1e-6)
    assert set(s["signals"]) == set(SIGNALS) and np.all(np.isfinite(rows[:, 1:]))


def test_refuses_a_policy_without_a_base():
    from train.behaviour import record

    with pytest.raises(InvalidArgumentError, match="not a residual policy"):
        record("event:0.1", 2, {"horizon": 1.0})


def test_refuses_a_native_residual_by_name(tmp_path):
    from navenv.env_core import NCSCore
    from train.behaviour import record
    from train.es import MLP, ESConfig, _save

    cfg = ESConfig(base="combined:0.01,0.2,0.4,0.04", native=True, hidden=[4],
                   env_kwargs={"horizon": 1.0}, run_dir=str(tmp_path))  # fmt: skip
    D = NCSCore(1).obs_dim
    mlp = MLP([D, 4, 1])
    _save(tmp_path, cfg, mlp, mlp.init(np.random.default_rng(0)), np.zeros(D), np.ones(D), D, [])
    with pytest.raises(InvalidArgumentError, match=r"train\.es --native"):
        record(f"torch:{tmp_path}", 2, cfg.env())


def test_a_zero_residual_with_force_is_its_resend_rule(tmp_path):
    from navenv.env_core import NCSCore
    from train.behaviour import SIGNALS, record, summary
    from train.es import MLP, ESConfig, _save

    env = {"horizon": 1.0, "channel": "delay:0.05+bernoulli:0.5+acks", "observe_acks": True}
    cfg = ESConfig(base="event:0.05", hidden=[4], force_timeout=0.1, env_kwargs=env,
                   run_dir=str(tmp_path))  # fmt: skip
    D = NCSCore(1, action_mode="threshold_force", **env).obs_dim
    mlp = MLP([D, 4, 2])
    _save(tmp_path, cfg, mlp, mlp.init(np.random.default_rng(0)), np.zeros(D), np.ones(D), D, [])
    rows = record(f"torch:{tmp_path}", 4, env)
    assert rows.shape[1] == 3 + len(SIGNALS)
    f = summary(rows)["force"]
    assert f["rule"] > 0 and f["forced"] == f["rule"] and f["added"] == f["dropped"] == 0
