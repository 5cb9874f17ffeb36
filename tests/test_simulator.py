"""The simulator against the independent reference, closed forms and the paper's claims.

Tolerances. The integrator is classical RK4 with dt = 1e-3: its global error is O(dt^4) times
the size of the fourth derivatives, about 1e-10 here (the fastest pole is the DOB's at -omega =
-30, omega dt = 0.03). The reference uses solve_ivp with rtol 1e-10. Broadcast instants are
located to 1e-10 dt. So navigator and ideal trajectories and broadcast instants must agree to
1e-8 (absolute, states of size 5) and the real plant to 1e-7 on smooth uncertainties. paper_I
contains sign(x)|x|^0.3, which is not smooth at 0, so RK4 loses its order there: 1e-3.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import reference as R

import navenv
from navenv import _build
from navenv import triggers as T
from navenv.scenarios import paper
from navenv.simulator import advance, initial_state, set_trigger

A_LINE = R.line_graph(4)

TRIGGER_CASES = [
    ("event", T.Event(0.4), ("event", 0.4)),
    ("periodic", T.Periodic(0.5), ("periodic", 0.5)),
    ("centralized", T.Centralized(0.2), ("centralized", 0.2)),
    ("decaying", T.DecayingEvent(0.1, 0.5, 0.5), ("decaying", 0.1, 0.5, 0.5)),
    ("state", T.StateEvent(0.1, 0.2), ("state", 0.1, 0.2)),
    ("combined", T.Combined(0.05, 0.5, 1.0, 0.1), ("combined", 0.05, 0.5, 1.0, 0.1)),
    ("dynamic", T.Dynamic(0.05, 0.5, 1.0, 2.0, 0.5, 0.2),
     ("dynamic", 0.05, 0.5, 1.0, 2.0, 0.5, 0.2)),
    # Yi et al.'s law itself (no offset), with a slowly decaying internal variable.
    ("dynamic-c0=0", T.Dynamic(0.0, 0.5, 0.5, 1.0, 0.5, 0.5),
     ("dynamic", 0.0, 0.5, 0.5, 1.0, 0.5, 0.5)),
]


def _events(broadcasts):
    # Simultaneous broadcasts may be listed in either order: compare sorted by (time, agent).
    return [a for _, a in sorted((round(t, 6), a) for t, a in broadcasts)]


@pytest.mark.parametrize(("label", "trigger", "ref_trigger"), TRIGGER_CASES, ids=lambda c: c
                         if isinstance(c, str) else "")
@pytest.mark.parametrize(("unc", "ref_unc", "real_tol"), [
    ("quadratic", R.quadratic(A_LINE), 1e-7),
    ("paper_I", R.paper_I, 1e-3),
])
def test_matches_reference(label, trigger, ref_trigger, unc, ref_unc, real_tol, x0_paper):
    traj = navenv.simulate(paper(unc), trigger, x0_paper, 10.0)
    ref = R.reference_simulate(A_LINE, x0_paper, t_final=10.0, uncertainty=ref_unc,
                               trigger=ref_trigger, t_eval=traj.t)
    ours, theirs = traj.broadcasts, ref["broadcasts"]
    assert len(ours) == len(theirs)
    assert _events(ours) == _events(theirs)
    np.testing.assert_allclose(
        sorted(t for t, _ in ours), sorted(t for t, _ in theirs), rtol=0, atol=1e-8
    )
    np.testing.assert_allclose(traj.ideal.y[:, :, 0], ref["ideal"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(traj.navigator.y[:, :, 0], ref["navigator"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(traj.real.y[:, :, 0], ref["real"], rtol=0, atol=real_tol)


@pytest.mark.parametrize("eps", [0.4, 0.2, 0.05])
def test_event_instants_match_closed_form(eps, x0_paper):
    # Own-broadcast scalar consensus: the navigator is piecewise linear between broadcasts.
    traj = navenv.simulate(paper("zero"), T.Event(eps), x0_paper, 10.0)
    exact = R.closed_form_event_times(A_LINE, x0_paper, eps, 10.0, exact=True)
    assert [a for _, a in _sorted(traj.broadcasts)] == [a for _, a in _sorted(exact)]
    np.testing.assert_allclose(
        [t for t, _ in _sorted(traj.broadcasts)], [t for t, _ in _sorted(exact)], atol=1e-11
    )


def _sorted(b):
    return sorted(((float(t), int(a)) for t, a in b), key=lambda e: (round(e[0], 9), e[1]))


# ---------------------------------------------------------------------------------------------
# The paper's claims
# ---------------------------------------------------------------------------------------------


def test_real_error_below_bound_and_falls_like_one_over_omega(x0_paper):
    from navenv.analysis import dob_l1_norm, error_bound

    omegas = [10.0, 30.0, 100.0]
    errors = []
    for omega in omegas:
        net = paper("quadratic", omega=omega)
        traj = navenv.simulate(net, T.Event(0.4), x0_paper, 10.0)
        err = traj.metrics()["real_nav_error_max"]
        rho = float(np.abs(traj.real.y).max())
        f_max = float(np.abs(traj.navigator.y).max())  # f_i = y_i^s for the scalar agent
        bound = error_bound(net.models, omega, lipschitz=net.lipschitz(rho), rho_y=rho,
                            f_max=f_max, b_delta=net.uncertainty.bias_bound())
        assert bound.finite, bound.reason
        assert err <= bound.value
        assert dob_l1_norm(net.models[0], omega) > 0
        errors.append(err)
    slope = np.polyfit(np.log(omegas), np.log(errors), 1)[0]
    assert -1.2 <= slope <= -0.7, slope


def test_smaller_eps_more_broadcasts_smaller_error(x0_paper):
    results = [navenv.simulate(paper(), T.Event(eps), x0_paper, 10.0).metrics()
               for eps in (0.8, 0.4, 0.2, 0.1)]
    counts = [r["broadcasts"] for r in results]
    errs = [r["nav_ideal_error_mean"] for r in results]
    assert counts == sorted(counts) and len(set(counts)) == 4
    assert errs == sorted(errs, reverse=True)


@pytest.mark.parametrize("trigger", [T.Event(0.4), T.Periodic(0.5), T.Centralized(0.2)])
def test_navigator_average_is_preserved(trigger, x0_paper):
    traj = navenv.simulate(paper(), trigger, x0_paper, 10.0)
    avg = traj.navigator.x[:, :, 0].mean(axis=1)
    np.testing.assert_allclose(avg, avg[0], rtol=0, atol=1e-12)


def test_decoupling_paper_I_and_II_bit_identical(x0_paper):
    a = navenv.simulate(paper("paper_I"), T.Event(0.2), x0_paper, 10.0)
    b = navenv.simulate(paper("paper_II"), T.Event(0.2), x0_paper, 10.0)
    assert a.broadcasts == b.broadcasts
    np.testing.assert_array_equal(a.navigator.x, b.navigator.x)
    np.testing.assert_array_equal(a.ideal.x, b.ideal.x)
    for traj in (a, b):
        assert not traj.diverged
        assert np.all(np.isfinite(traj.real.x))
    assert not np.array_equal(a.real.x, b.real.x)


def test_stabilization_navigator_approaches_ideal_like_eps():
    # Proposition 5.1: exponentially stable ideal system, ||w_id - w_s|| = O(eps).
    net = navenv.scenarios.stabilization()
    x0 = np.array([4.0, -3.0, 2.0, -5.0])
    errs = []
    epsilons = [0.4, 0.2, 0.1, 0.05]
    for eps in epsilons:
        errs.append(navenv.simulate(net, T.Event(eps), x0, 10.0).metrics()["nav_ideal_error_max"])
    assert errs == sorted(errs, reverse=True)
    ratios = np.array(errs) / np.array(epsilons)
    assert ratios.max() / ratios.min() < 3.0  # O(eps): the ratio stays bounded


def test_double_integrator_follows_navigator_better_with_omega():
    errs = []
    x0 = np.array([[1.0, 0.5], [-2.0, 0.0], [3.0, -1.0], [0.5, 0.2]])
    for omega in (10.0, 30.0, 100.0):
        net = navenv.scenarios.double_integrator(omega=omega)
        traj = navenv.simulate(net, T.Event(0.3), x0, 10.0)
        assert not traj.diverged
        errs.append(traj.metrics()["real_nav_error_max"])
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.1


def test_sampled_trigger_fires_on_its_grid(x0_paper):
    traj = navenv.simulate(paper(), T.sampled(T.Event(0.2), 0.05), x0_paper, 10.0)
    times = np.array([t for t, _ in traj.broadcasts])
    k = times / 0.05
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)
    per_agent_instants = {}
    for t, a in traj.broadcasts:
        assert (a, round(t, 9)) not in per_agent_instants
        per_agent_instants[(a, round(t, 9))] = True


def test_divergence_stops_cleanly():
    net = paper("paper_II", omega=0.5)
    traj = navenv.simulate(net, T.Event(0.2), [5.0, -5.0, 5.0, -5.0], 10.0)
    m = traj.metrics()
    assert m["diverged"] and traj.diverged
    assert m["t_end"] < 10.0
    for sig in (traj.real, traj.navigator, traj.ideal):
        assert np.all(np.isfinite(sig.x)) and np.all(np.isfinite(sig.y))
    assert all(math.isfinite(v) for v in m.values() if isinstance(v, float))


def test_same_inputs_bit_identical(x0_paper):
    a = navenv.simulate(paper(), T.Event(0.3), x0_paper, 5.0)
    b = navenv.simulate(paper(), T.Event(0.3), x0_paper, 5.0)
    np.testing.assert_array_equal(a.real.x, b.real.x)
    assert a.broadcasts == b.broadcasts


# ---------------------------------------------------------------------------------------------
# Batched, parallel and plain-Python builds: exactly the same numbers
# ---------------------------------------------------------------------------------------------


def _batch(net, trigger, x0s, nsub, threads=1):
    B = len(x0s)
    x0 = np.asarray(x0s, dtype=float).reshape(B, net.N, net.n)
    unc = np.stack([net.sample_uncertainty(np.random.default_rng(0)) for _ in range(B)])
    st = initial_state(net, x0, unc, trigger.params(net.N).size)
    set_trigger(st, trigger, net.N)
    c, _, _ = advance(net, st, nsub, 1e-3, trigger, force=np.ones((net.N, B), bool),
                      threads=threads)
    return st, c


@pytest.mark.parametrize("threads", [2, 3, 7, 9])
def test_threads_split_the_copies_into_groups_with_the_serial_numbers(threads, monkeypatch):
    import navenv.simulator as S

    monkeypatch.setattr(S, "THREADS_MIN_WORK", 0)  # threads however small the call
    # 7 copies in groups of 4+3, 3+3+1, 1 x 7 and (more threads than copies) 1 x 7, recorded:
    # every group's columns, its recording included, are written back where they belong.
    net = paper()
    rng = np.random.default_rng(9)
    x0 = rng.uniform(-5, 5, (7, 4, 1))
    unc = np.stack([net.sample_uncertainty(np.random.default_rng(b)) for b in range(7)])
    trigger = T.Combined(0.05, 0.3, 0.5, 0.1)
    runs = []
    for th in (1, threads):
        st = initial_state(net, x0, unc, trigger.params(net.N).size)
        set_trigger(st, trigger, net.N)
        c, rec, _ = advance(net, st, 1500, 1e-3, trigger, record=True, threads=th)
        runs.append((st.X, st.H, st.Q, st.kstep, st.status, c.bcount, c.acc, c.acc_agent, rec))
    assert runs[0][5].sum() > 7 * 4  # the copies broadcast
    for serial, threaded in zip(*runs, strict=True):
        np.testing.assert_array_equal(serial, threaded)


@pytest.mark.parametrize("trigger", [T.Event(0.2), T.Centralized(0.2), T.Periodic(0.3),
                                     T.Dynamic(0.02, 0.5, 1.0, 2.0, 0.5, 0.1)],
                         ids=["event", "centralized", "periodic", "dynamic"])
def test_batch_equals_single_bit_for_bit(trigger):
    net = paper()
    rng = np.random.default_rng(5)
    x0s = rng.uniform(-5, 5, (7, 4))
    batch, cb = _batch(net, trigger, x0s, 2000)
    par, cp = _batch(net, trigger, x0s, 2000, threads=2)
    np.testing.assert_array_equal(batch.X, par.X)
    np.testing.assert_array_equal(cb.bcount, cp.bcount)
    for b in range(len(x0s)):
        single, cs = _batch(net, trigger, x0s[b : b + 1], 2000)
        np.testing.assert_array_equal(batch.X[:, b], single.X[:, 0])
        np.testing.assert_array_equal(batch.H[:, b], single.H[:, 0])
        np.testing.assert_array_equal(cb.acc[:, b], cs.acc[:, 0])


def test_the_dynamic_rules_cached_exponentials_follow_a_change_of_beta():
    # The kernel caches a piece's exponentials by beta h (navenv._kernel.DYN_BEH): a beta
    # changed mid-run (as set_trigger_params does) gives the numbers of a run whose cache was
    # emptied at the change. Keyed by h alone, the first run would go on with stale ones.
    from navenv import _kernel as K

    net, trig = paper(), T.Dynamic(0.02, 0.5, 1.0, 2.0, 0.5, 0.1)
    runs = []
    for empty in (False, True):
        st, _ = _batch(net, trig, np.random.default_rng(5).uniform(-5, 5, (5, 4)), 700)
        st.Q[3:4 * K.DYN_ROWS:K.DYN_ROWS] *= np.linspace(1.5, 3.0, 5)  # beta, per copy
        if empty:
            st.Q[K.DYN_BEH:4 * K.DYN_ROWS:K.DYN_ROWS] = -1.0
        c2, _, _ = advance(net, st, 700, 1e-3, trig)
        runs.append((st.X, st.Q, c2.bcount, c2.acc))
    assert runs[0][2].sum() > 5 * 4  # the copies broadcast after the change
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a, b)


def test_plain_python_build_agrees_with_compiled(x0_paper):
    # A Callback uncertainty equal to 'quadratic' runs on the plain-Python build of the same
    # integrator; the compiled build with the built-in term must agree to rounding.
    adj = A_LINE

    def quad(t, y):
        return (0.2 * adj @ (y[:, 0] ** 2))[:, None]

    compiled = navenv.simulate(paper("quadratic"), T.Event(0.4), x0_paper, 0.2)
    plain = navenv.simulate(paper(navenv.uncertainty.Callback(quad)), T.Event(0.4), x0_paper, 0.2)
    assert [a for _, a in compiled.broadcasts] == [a for _, a in plain.broadcasts]
    np.testing.assert_allclose(plain.real.x, compiled.real.x, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(plain.navigator.x, compiled.navigator.x)
    assert _build.pure.advance is not _build.compiled.advance


@pytest.mark.parametrize("B", [1, 2])
@pytest.mark.parametrize(("trigger", "dt"), [(T.Event(0.05), 1e-3), (T.Centralized(0.05), 2e-2)])
def test_whole_steps_per_substep_with_events(monkeypatch, trigger, dt, B):
    # After an event the locator searches the rest of the substep with the navigators alone and
    # steps the whole copy only to the next event or to the end: k event instants cost k + 1
    # whole-copy steps there (a whole-copy look-ahead after each event made it 2k), besides the
    # whole step that found the first event: a batch's shared one, or one copy's unless the
    # substep before had an event (then its navigators alone look ahead). Counted on the plain
    # build, whose rk4 is the step.
    nsub, N = 120, 12
    ring = navenv.scenarios.consensus(N, "ring", uncertainty=navenv.uncertainty.Callback(
        lambda t, y: np.zeros((N, 1))))
    calls = []
    real_rk4 = _build.pure.rk4

    def counting_rk4(t0, h, *args):
        calls.append(h)
        return real_rk4(t0, h, *args)

    monkeypatch.setattr(_build.pure, "rk4", counting_rk4)
    x0 = np.random.default_rng(3).uniform(-5, 5, (B, N, 1))
    unc = np.stack([ring.sample_uncertainty(np.random.default_rng(0))] * B)
    st = initial_state(ring, x0, unc, trigger.params(N).size)
    set_trigger(st, trigger, N)
    advance(ring, st, 0, dt, trigger, force=np.ones((N, B), bool))
    _, _, ev = advance(ring, st, nsub, dt, trigger, events_capacity=10_000)
    assert len(ev) < 10_000  # one run: a rerun for a bigger buffer would count twice
    expected = nsub  # the whole steps of the substeps (one call for the batch)
    most = 0
    for b in range(B):
        per_substep: dict[int, list[float]] = {}
        for t in sorted(set(ev[ev[:, 2] == b, 0])):
            per_substep.setdefault(math.ceil(t / dt - 1e-6) - 1, []).append(t)
        for k, ts in per_substep.items():
            # an event on the substep's end (within the locator's tolerance) leaves nothing after
            at_end = (k * dt + dt) - ts[-1] <= _build.pure.EVENT_TOL_REL * dt
            expected += len(ts) + (0 if at_end else 1)
            expected -= B == 1 and k - 1 in per_substep
        most = max([most, *(len(ts) for ts in per_substep.values())])
    assert most >= 2, "the case needs multi-event substeps"
    assert len(calls) == expected


def test_diverging_copy_alone_and_in_a_batch_agree():
    # A copy that leaves the bound inside a substep with an event: one copy (whose navigators
    # look ahead after an event substep) and the same copy in a batch (which took the whole
    # step first) both fire the events before the divergence and stop at the same state.
    N, dt = 4, 5e-3
    ring = navenv.scenarios.consensus(N, "ring", uncertainty=navenv.uncertainty.Callback(
        lambda t, y: 3.0 * y**2))
    trigger = T.Event(0.05)
    x0 = np.random.default_rng(7).uniform(-1, 1, (2, N, 1))
    unc = np.zeros((2, 0))
    diverged = 0
    for xmax in (10.96, 11.7, 15.4, 20.21, 21.32, 22.8):
        runs = []
        for B in (1, 2):
            st = initial_state(ring, x0[:B], unc[:B], trigger.params(N).size)
            set_trigger(st, trigger, N)
            advance(ring, st, 0, dt, trigger, force=np.ones((N, B), bool), xmax=xmax)
            c, _, _ = advance(ring, st, 150, dt, trigger, xmax=xmax)
            runs.append((st.X[:, 0], st.H[:, 0], st.status[0], st.kstep[0], c.bcount[:, 0]))
        for one, batch in zip(*runs, strict=True):
            np.testing.assert_array_equal(one, batch)
        diverged += int(runs[0][2] != 0)
    assert diverged, "the case needs diverging copies"
