"""``navenv.triggers.Plugin``: a user's rule compiled as a C callback and called by the kernel
through its address, with exact event location, and no recompile of the kernel."""

from __future__ import annotations

import math
import pickle

import numba
import numpy as np
import pytest

import navenv
from navenv import triggers as T
from navenv.errors import InvalidArgumentError
from navenv.scenarios import paper


@numba.njit
def event_rule(t, gap, since, lap, p):
    return gap - p[0]


@numba.njit
def combined_rule(t, gap, since, lap, p):
    return gap - (p[0] + p[1] * math.exp(-p[2] * t) + p[3] * lap)


@numba.njit
def timeout_rule(t, gap, since, lap, p):
    return since - p[0]


def _instants(traj):
    return np.array([t for t, _ in traj.broadcasts])


def test_a_plugin_rule_agrees_with_the_built_in_event_trigger(x0_paper):
    net = paper()
    mine = navenv.simulate(net, T.Plugin(event_rule, (0.1,)), x0_paper, 6.0)
    builtin = navenv.simulate(net, T.Event(0.1), x0_paper, 6.0)
    assert [i for _, i in mine.broadcasts] == [i for _, i in builtin.broadcasts]
    assert len(mine.broadcasts) > 20
    assert np.max(np.abs(_instants(mine) - _instants(builtin))) <= 1e-12
    np.testing.assert_allclose(mine.navigator.y, builtin.navigator.y, rtol=0, atol=1e-12)
    # It can fail: another level puts the broadcasts elsewhere.
    other = navenv.simulate(net, T.Plugin(event_rule, (0.11,)), x0_paper, 6.0)
    assert len(other.broadcasts) != len(mine.broadcasts) or np.max(
        np.abs(_instants(other) - _instants(mine))) > 1e-6  # fmt: skip


def test_the_plugins_signals_are_the_kernels(x0_paper):
    """Time, gap and ||(Lap yhat)_i||: the combined rule as a plug-in; the time since the
    broadcast: a silent timeout fires every p0 seconds, on the dot."""
    net = paper()
    params = [(0.05, 0.5, 1.0, 0.1), [[0.05, 0.5, 1.0, 0.1], [0.04, 0.3, 1.0, 0.2]] * 2]
    for p in params:
        mine = navenv.simulate(net, T.Plugin(combined_rule, p), x0_paper, 5.0)
        cols = np.broadcast_to(np.asarray(p, dtype=float), (4, 4)).T
        builtin = navenv.simulate(net, T.Combined(*cols), x0_paper, 5.0)
        assert mine.broadcasts == builtin.broadcasts
    timeout = navenv.simulate(net, T.Plugin(timeout_rule, (0.37,)), x0_paper, 2.0)
    for i in range(4):
        times = np.array([t for t, j in timeout.broadcasts if j == i])
        np.testing.assert_allclose(times, 0.37 * np.arange(len(times)), rtol=0, atol=1e-9)
        assert len(times) == 6  # t = 0, 0.37, ..., 1.85


def test_the_numpy_rule_is_the_compiled_one():
    rng = np.random.default_rng(0)
    sig = {"t": rng.uniform(0, 5, 7), "gap_inf": rng.uniform(0, 1, (7, 4)),
           "last_time": rng.uniform(0, 1, (7, 4)), "lap_hat_inf": rng.uniform(0, 2, (7, 4))}
    plug = T.Plugin(combined_rule, (0.05, 0.5, 1.0, 0.1))
    # numba's exp and numpy's may differ in the last bit.
    np.testing.assert_allclose(plug.phi(**sig), T.Combined(0.05, 0.5, 1.0, 0.1).phi(**sig),
                               rtol=0, atol=1e-15)
    np.testing.assert_array_equal(T.Plugin(event_rule, (0.1,)).phi(**sig),
                                  T.Event(0.1).phi(**sig))
    assert plug.fires(**sig).dtype == bool


def test_a_plain_python_rule_is_compiled_and_runs_on_the_plain_kernel_too(x0_paper):
    """A rule without numba's decorator is jitted; under a Python callback uncertainty (the
    plain-Python build of the kernel) it runs through its Python form, as Event does."""
    plain = T.Plugin(lambda t, gap, since, lap, p: gap - p[0], (0.2,))
    net = paper(uncertainty=navenv.uncertainty.Callback(lambda t, y: 0.1 * np.sin(y)))
    mine = navenv.simulate(net, plain, x0_paper, 1.5)
    builtin = navenv.simulate(net, T.Event(0.2), x0_paper, 1.5)
    assert len(mine.broadcasts) == len(builtin.broadcasts) > 4
    assert np.max(np.abs(_instants(mine) - _instants(builtin))) <= 1e-12


def test_the_env_runs_a_plugin_as_its_base_trigger_and_pickles_it():
    trig = T.Plugin(event_rule, (0.1,))
    env = navenv.parallel_env(action_mode="broadcast", trigger=trig, horizon=2.0)
    env.reset(seed=1)
    total = 0
    for _ in range(20):
        *_, infos = env.step({a: 0 for a in env.agents})
        total += sum(i["broadcasts"] for i in infos.values())
    assert total > 0
    again = pickle.loads(pickle.dumps(env))
    assert again.core._trigger.same_as(trig, 4)
    with pytest.raises(AssertionError):  # another rule is another trigger
        assert T.Plugin(timeout_rule, (0.1,)).same_as(trig, 4)


def test_bad_rules_and_parameters_are_named():
    with pytest.raises(InvalidArgumentError, match="does not compile"):
        T.Plugin(lambda t, gap, since, lap, p: "fire", (0.1,))
    with pytest.raises(InvalidArgumentError, match="at most 6"):
        T.Plugin(event_rule, (1, 2, 3, 4, 5, 6, 7))
    with pytest.raises(InvalidArgumentError, match="finite"):
        T.Plugin(event_rule, (math.nan,))
    with pytest.raises(navenv.errors.ArgumentTypeError, match="function"):
        T.Plugin(0.1)


@numba.njit
def dwell_rule(t, gap, since, lap, p):
    """The event trigger at p[0], not sooner than p[1] seconds after the last broadcast."""
    return min(gap - p[0], since - p[1])


@pytest.fixture(scope="module")
def registered():
    T.register_trigger("testdwell", dwell_rule, ("eps", "tau"),
                       bounds={"eps": (0.01, 3.0), "tau": (0.0, 0.5)}, overwrite=True)  # fmt: skip
    return "testdwell"


def test_a_registered_trigger_is_named_everywhere(registered, x0_paper):
    from agents.spec import make_policy, sweep_names
    from train.evaluate import evaluate
    from train.families import FAMILIES

    trig = T.make_trigger("testdwell:0.2,0")
    assert trig.PARAMS == ("eps", "tau") and trig.eps == 0.2
    same = navenv.simulate(paper(), trig, x0_paper, 3.0)
    assert same.broadcasts == navenv.simulate(paper(), T.Event(0.2), x0_paper, 3.0).broadcasts
    per_agent = T.make_trigger("testdwell:0.2,0/0.3,0/0.2,0/0.3,0")
    assert per_agent.params(4)[:, :2].tolist() == [[0.2, 0], [0.3, 0], [0.2, 0], [0.3, 0]]
    pol = make_policy("testdwell:0.2,0.1")
    assert pol.family == "testdwell" and pol.trigger.tau == 0.1
    assert sweep_names("testdwell:0.1..0.4:3,0.1") == [
        "testdwell:0.1,0.1", "testdwell:0.2,0.1", "testdwell:0.4,0.1"]
    res = evaluate(["testdwell:0.2,0@native", "event:0.2@native", "testdwell:0.2,0.3@native"],
                   2, horizon=2.0)  # fmt: skip
    a, b, c = res.values()
    assert a["action_mode"] == "native"
    assert a["broadcast_rate"] == b["broadcast_rate"]
    assert a["nav_ideal_error_mean"] == b["nav_ideal_error_mean"]
    assert c["broadcast_rate"] < a["broadcast_rate"]  # a dwell of 0.3 s holds broadcasts back
    fam = FAMILIES["testdwell@native"]
    assert [(d.name, d.lo, d.hi, d.log) for d in fam.dims] == [
        ("eps", 0.01, 3.0, True), ("tau", 0.0, 0.5, False)]


def test_train_tune_searches_a_registered_trigger(registered):
    from train import tune as TU

    out = TU.tune({"scenario": "paper", "horizon": 2.0}, spaces=["testdwell@native"], episodes=3,
                  rounds_per_parameter=0.5, degree_rate=None, validation_episodes=3, threads=1,
                  progress=None)  # fmt: skip
    pts = out["families"]["testdwell@native"]
    assert pts and all(p.label == "testdwell@native" for p in pts)
    assert len({p.rate for p in pts}) > 3  # it spread over the rate axis
    assert all(0.01 <= p.params[0, 0] <= 3.0 and 0.0 <= p.params[0, 1] <= 0.5 for p in pts)


def test_bad_registrations_are_named(registered):
    cases = [(("Bad", dwell_rule, ("eps",)), "lower-case identifier"),
             (("event", dwell_rule, ("eps",)), "taken"),
             (("testdwell", dwell_rule, ("eps", "tau")), "overwrite=True"),
             (("fresh", dwell_rule, ()), "1 to 6"),
             (("fresh", dwell_rule, ("eps",), {"tau": (0, 1)}), "bounds must give")]
    for args, words in cases:
        bounds = args[3] if len(args) > 3 else None
        with pytest.raises(InvalidArgumentError, match=words):
            T.register_trigger(*args[:3], bounds=bounds)
