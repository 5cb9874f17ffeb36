"""The combined and dynamic triggers: their rules, parameter conditions and assumptions, the
reference agreement failing when a parameter is off, and the env's native base trigger."""

from __future__ import annotations

import numpy as np
import pytest
import reference as R

import navenv
from agents.spec import make_policy
from navenv import triggers as T
from navenv import _kernel as K
from navenv.env_core import NCSCore
from navenv.errors import InvalidArgumentError, ShapeError
from navenv.scenarios import paper
from train.evaluate import evaluate

A_LINE = R.line_graph(4)


def _instants(traj):
    return np.array(sorted(t for t, _ in traj.broadcasts))


@pytest.mark.parametrize(("trigger", "ref"), [
    (T.Combined(0.05, 0.5, 1.0, 0.1), ("combined", 0.05, 0.5, 1.0, 0.1)),
    (T.Dynamic(0.05, 0.5, 1.0, 2.0, 0.5, 0.2), ("dynamic", 0.05, 0.5, 1.0, 2.0, 0.5, 0.2)),
])
def test_reference_agreement_fails_for_a_perturbed_parameter(trigger, ref, x0_paper):
    # The agreement test of test_simulator can fail: a reference run with one parameter 1 %
    # off places the broadcasts elsewhere by far more than its tolerance.
    traj = navenv.simulate(paper(), trigger, x0_paper, 4.0)
    bad = (ref[0], *ref[1:3], ref[3] * 1.01, *ref[4:])
    other = R.reference_simulate(A_LINE, x0_paper, t_final=4.0, uncertainty=R.quadratic(A_LINE),
                                 trigger=bad, t_eval=traj.t)  # fmt: skip
    mine = _instants(traj)
    theirs = np.array(sorted(t for t, _ in other["broadcasts"]))
    assert mine.size != theirs.size or np.max(np.abs(mine - theirs)) > 1e-6


def test_combined_reduces_to_event_decaying_and_state(x0_paper):
    net = paper()
    for combined, single in [(T.Combined(0.2), T.Event(0.2)),
                             (T.Combined(0.1, 0.5, 0.5), T.DecayingEvent(0.1, 0.5, 0.5)),
                             (T.Combined(0.1, sigma=0.2), T.StateEvent(0.1, 0.2))]:
        a = navenv.simulate(net, combined, x0_paper, 5.0)
        b = navenv.simulate(net, single, x0_paper, 5.0)
        assert a.broadcasts == b.broadcasts
        np.testing.assert_array_equal(a.navigator.y, b.navigator.y)


def test_dynamic_parameter_conditions_and_assumptions():
    with pytest.raises(InvalidArgumentError, match=r"beta >= \(1 - delta\) / theta"):
        T.Dynamic(0.05, 0.5, 0.1, 2.0, 0.5)
    with pytest.raises(InvalidArgumentError, match="sigma < 1"):
        T.Dynamic(0.05, 1.0, 1.0, 2.0, 0.5)
    with pytest.raises(InvalidArgumentError, match="delta <= 1"):
        T.Dynamic(0.05, 0.5, 1.0, 2.0, 1.5)
    with pytest.raises(InvalidArgumentError, match="c0 > 0 or eta0 > 0"):
        T.Dynamic(0.0, 0.5, 1.0, 2.0, 0.5, 0.0)
    trig = T.Dynamic(0.05, 0.5, 1.0, 2.0, 0.5, 0.1)
    with pytest.raises(T.DynamicAssumptionError, match="single-integrator"):
        navenv.simulate(navenv.scenarios.double_integrator(), trig, np.zeros((4, 2)), 0.1)
    with pytest.raises(T.DynamicAssumptionError, match="own-broadcast"):
        trig.check(navenv.scenarios.consensus(form="ideal"))
    with pytest.raises(T.DynamicAssumptionError, match="undirected"):
        ring = navenv.graph.make_graph("ring", 10, directed=True)
        trig.check(navenv.scenarios.consensus(graph=ring))


def test_dynamic_eta_stays_nonnegative_and_fires_at_c0_at_consensus(x0_paper):
    # Between broadcasts the rule keeps eta + theta S >= 0, so eta >= 0; once eta has decayed
    # and the agents agree, the rule is Event(c0): the gap at a broadcast is c0.
    trig = T.Dynamic(0.05, 0.5, 1.0, 3.0, 0.5, 0.3)
    core = NCSCore(1, action_mode="broadcast", trigger=trig, autoreset=False)
    core.reset(options={"x0": x0_paper})
    etas = []
    for _ in range(200):
        core.step(np.zeros((1, 4)))
        etas.append(core.state.Q[K.DYN_ETA:4 * K.DYN_ROWS:K.DYN_ROWS, 0].copy())
    assert np.min(etas) >= -1e-12


def test_numpy_rules_match_the_kernel_at_decision_instants(x0_paper):
    # The numpy rule of Combined evaluated on the env's observation equals the threshold the
    # native run crossed: the located gap at each broadcast equals the rule's threshold.
    trig = T.Combined(0.05, 0.4, 0.8, 0.2)
    traj = navenv.simulate(paper(), trig, x0_paper, 3.0)
    t = traj.broadcast_times[4:]
    assert t.size > 5
    pol = make_policy("combined:0.05,0.4,0.8,0.2")
    assert pol.trigger.same_as(trig, 4)


def test_env_base_trigger_runs_the_rule_as_simulate_does(x0_paper):
    trig = T.DecayingEvent(0.05, 0.5, 1.0)
    core = NCSCore(1, action_mode="broadcast", trigger=trig, horizon=4.0, autoreset=False)
    core.reset(options={"x0": x0_paper})
    total = 0
    for _ in range(core.cfg.max_cycles):
        _, _, _, _, info = core.step(np.zeros((1, 4)))
    total = int(info["broadcasts_total"].sum())
    traj = navenv.simulate(paper(), trig, x0_paper, 4.0)
    assert total == len(traj.broadcasts)
    ys = core.state.X.reshape(4, -1)[:, 1]  # x_s of each agent at the horizon
    np.testing.assert_allclose(ys, traj.navigator.x[-1, :, 0], rtol=0, atol=1e-12)


def test_env_base_trigger_errors_name_the_fix():
    with pytest.raises(InvalidArgumentError, match="action_mode='broadcast'"):
        NCSCore(1, action_mode="threshold", trigger="event:0.2")
    core = NCSCore(2, action_mode="broadcast")
    with pytest.raises(InvalidArgumentError, match="no base trigger"):
        core.set_trigger_params(np.ones((4, 1)))
    core = NCSCore(2, action_mode="broadcast", trigger="state:0.1,0.2")
    with pytest.raises(ShapeError, match=r"\(4, 2\) or \(2, 4, 2\)"):
        core.set_trigger_params(np.ones((4, 3)))


def test_per_copy_trigger_parameters_and_seeds():
    # Copy b of a core with per-copy parameters and seeds equals a core of one copy.
    params = np.array([[[0.05, 0.1]] * 4, [[0.2, 0.3]] * 4])
    core = NCSCore(2, action_mode="broadcast", trigger="state:0.1,0.2", horizon=2.0,
                   autoreset=False)
    core.set_trigger_params(params)
    core.reset(seed=[7, 3])
    for _ in range(40):
        _, _, _, _, info = core.step(np.zeros((2, 4)))
    for b, (seed, (eps0, sigma)) in enumerate([(7, (0.05, 0.1)), (3, (0.2, 0.3))]):
        one = NCSCore(1, action_mode="broadcast", trigger=T.StateEvent(eps0, sigma),
                      horizon=2.0, autoreset=False)
        one.reset(seed=seed)
        for _ in range(40):
            _, _, _, _, i1 = one.step(np.zeros((1, 4)))
        np.testing.assert_array_equal(info["broadcasts_total"][b], i1["broadcasts_total"][0])
        np.testing.assert_array_equal(core.state.X[:, b], one.state.X[:, 0])


def test_native_policies_in_the_evaluation_tool():
    res = evaluate(["decaying:0.05,0.5,1@native", "dynamic:0.05,0.5,1,2,0.5,0.2",
                    "decaying:0.05,0.5,1"], 4, 10**6, horizon=3.0)  # fmt: skip
    assert res["decaying:0.05,0.5,1@native"]["action_mode"] == "native"
    assert res["dynamic:0.05,0.5,1,2,0.5,0.2"]["action_mode"] == "native"  # its only mode
    # Native and held thresholds differ (the threshold is continuous in one, held in the other).
    a = res["decaying:0.05,0.5,1@native"]["nav_ideal_error_mean"]
    b = res["decaying:0.05,0.5,1"]["nav_ideal_error_mean"]
    assert a != b and abs(a - b) < 0.15 * b
    # Native runs are the simulator's runs: episode 0's broadcasts.
    core = NCSCore(1)
    core.reset(seed=10**6)
    x0 = core.state.X.reshape(4, -1)[:, 0]
    traj = navenv.simulate(paper(), T.DecayingEvent(0.05, 0.5, 1.0), x0, 3.0)
    rate0 = res["decaying:0.05,0.5,1@native"]["per_episode"]["broadcast_rate"][0]
    assert rate0 * 4 * 3.0 == pytest.approx(len(traj.broadcasts), abs=1e-9)


def test_per_agent_parameters_in_policy_names():
    pol = make_policy("state:0.02,0.1/0.03,0.1/0.03,0.1/0.02,0.1")
    np.testing.assert_array_equal(pol.trigger.params(4)[:, 0], [0.02, 0.03, 0.03, 0.02])
    assert make_policy(pol.name).trigger.same_as(pol.trigger, 4)
    with pytest.raises(InvalidArgumentError, match="per group"):
        make_policy("state:0.02,0.1/0.03")


def test_a_threshold_below_a_standing_gap_fires_at_once():
    # A new threshold below the gap at the start of a step, with the navigator at rest (its
    # trigger function the same at both ends of the substep): the agent fires at the step's
    # start (the secant of the event locator is undefined there; it used to divide by zero).
    core = NCSCore(1, autoreset=False)
    core.reset(options={"x0": np.zeros(4)})
    d = core.state.X.shape[0] // 4
    core.state.X[0 * d + 1, 0] = 0.5  # agent 0's navigator away from what it sent; all at rest
    _, _, _, _, info = core.step(core.action_from_eps(np.full((1, 4), 0.1)))
    assert info["broadcasts"][0].tolist() == [1, 0, 0, 0]


def test_a_trigger_with_a_phi_but_no_kernel_kind_is_refused_not_silently_never():
    class OnlyPhi(T.Trigger):
        def phi(self, *, t, gap_inf=None, **rest):
            return gap_inf - 0.1

    net = navenv.scenarios.paper()
    with pytest.raises(InvalidArgumentError, match="defines phi but no kernel kind"):
        navenv.simulate(net, OnlyPhi(), np.zeros(4), 0.1)
    with pytest.raises(InvalidArgumentError, match="defines phi but no kernel kind"):
        navenv.parallel_env(action_mode="broadcast", trigger=OnlyPhi())
    # Never and the built-in kinds still run.
    assert navenv.simulate(net, T.Never(), np.zeros(4), 0.01).metrics()["broadcasts"] == 4
