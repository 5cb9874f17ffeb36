"""Property tests (hypothesis) of MODEL.md's guarantees over random agents, graphs and bounded
uncertainties with known Lipschitz constants.

- Decoupling (section 6): the navigators, the ideal models and the broadcast instants do not
  depend on the uncertainty at all, bit for bit.
- Proposition 4.1: whenever (17) holds, the real-navigator error stays under the bound (19)
  (with rho_y the observed max |y| of the real plant, f_max a valid bound on |f_i| over the
  navigator run and B_Delta the uncertainty's bias bound).
- Own-broadcast scalar consensus on an undirected graph preserves the navigators' average.
- B copies integrated together equal B single runs bit for bit (and with threads).

Agents are the paper's scalar agent or ``AgentModel.random`` (heterogeneous, one seed per
agent). ``AgentModel.random`` places ``A + L C`` only, while the ideal model of the consensus
algorithm runs ``A - (Lap (x) B C)``, which is often unstable for a random ``A``: every ``A_i``
is shifted by the same ``-s I`` so that the ideal network is exponentially stable (``A + L C``
moves by ``-s`` too, and the zeros of ``C (sI - A_m)^-1 B`` by ``-s``; the agents stay valid).

Sizes are small (3-8 agents, n <= 3) and horizons short (1-2 s) so that the file runs in tens
of seconds; every run uses the compiled integrator (no Callback uncertainty).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, note, settings
from hypothesis import strategies as st

import navenv
from navenv import graph as G
from navenv import triggers as T
from navenv import uncertainty as U
from navenv.algorithms import Consensus
from navenv.analysis import error_bound
from navenv.model import AgentModel
from navenv.simulator import advance, initial_state, set_trigger

DT = 1e-3
SETTINGS = {
    "deadline": None,
    "database": None,
    "suppress_health_check": [HealthCheck.too_slow, HealthCheck.filter_too_much],
}


# ---------------------------------------------------------------------------------------------
# Building blocks
# ---------------------------------------------------------------------------------------------
def make_graph(kind: str, N: int, seed: int, weighted: bool) -> G.Graph:
    """A connected undirected graph: ring, line, or the first connected random geometric graph
    from ``seed`` on; ``weighted`` redraws every edge weight in [0.5, 2]."""
    if kind == "ring":
        g = G.ring(N)
    elif kind == "line":
        g = G.line(N)
    else:
        for s in itertools.count(seed):
            g = G.random_geometric(N, 0.6, seed=s)
            if g.is_connected():
                break
    if weighted:
        pairs = [(a, b) for a, b in g.edges if a < b]
        w = np.random.default_rng(seed).uniform(0.5, 2.0, len(pairs))
        g = G.Graph.from_edges(pairs, N, weights=w)
    assert g.is_connected() and not g.directed
    return g


def ideal_matrix(models, g: G.Graph) -> np.ndarray:
    """The ideal consensus network ``x' = A x + B u``, ``u_i = sum_j a_ij (y_j - y_i)``
    (``f_i = -L_i y_i`` cancels ``L C``), stacked."""
    N, n = len(models), models[0].n
    adj, deg = g.adjacency(), g.in_degree
    big = np.zeros((N * n, N * n))
    for i, mi in enumerate(models):
        big[i * n : (i + 1) * n, i * n : (i + 1) * n] = mi.A - deg[i] * mi.B @ mi.C
        for j, mj in enumerate(models):
            if adj[i, j]:
                big[i * n : (i + 1) * n, j * n : (j + 1) * n] += adj[i, j] * mi.B @ mj.C
    return big


def make_agents(n: int, m: int, N: int, seed: int, g: G.Graph) -> list[AgentModel]:
    """``n = 0``: the scalar agent; otherwise heterogeneous random agents, shifted so that the
    ideal network has every eigenvalue at real part <= -0.5."""
    if n == 0:
        return [AgentModel.scalar()] * N
    models = [AgentModel.random(n, m, seed=seed + i) for i in range(N)]
    s = max(0.0, float(np.linalg.eigvals(ideal_matrix(models, g)).real.max()) + 0.5)
    shifted = [AgentModel(x.A - s * np.eye(n), x.B, x.C, x.L) for x in models]
    assert np.linalg.eigvals(ideal_matrix(shifted, g)).real.max() < -0.4
    return shifted


@st.composite
def uncertainty_part(draw, N: int, n: int, m: int, families: bool = False):
    """One bounded term with a known Lipschitz constant."""
    gain = st.floats(-1.0, 1.0, allow_nan=False)
    kind = draw(st.sampled_from(["coupling", "linear", "bias", "sinusoid", "zero"]))
    if kind == "coupling":
        act = draw(st.sampled_from(["tanh", "sin"]))
        g = draw(gain)
        if families and draw(st.booleans()):
            g = U.Uniform(min(0.0, g), max(0.0, g))
        return U.Coupling(g, act, relative=draw(st.booleans()))
    if kind == "linear":
        return U.Linear(0.5 * draw(gain))
    if kind == "bias":
        if draw(st.booleans()):
            return U.Bias(draw(gain))
        return U.Bias(np.array(draw(st.lists(gain, min_size=N, max_size=N))))
    if kind == "sinusoid":
        return U.Sinusoid(draw(gain), draw(st.floats(0.0, 40.0)), draw(st.floats(-3.0, 3.0)))
    return U.Zero()


@st.composite
def uncertainties(draw, N: int, n: int, m: int, families: bool = False):
    parts = draw(st.lists(uncertainty_part(N, n, m, families), min_size=1, max_size=3))
    total = parts[0]
    for p in parts[1:]:
        total = total + p
    return total


@st.composite
def setups(draw, *, scalar: bool = False, families: bool = False):
    """(models, graph, x0, omega, eps) of a random stable network."""
    N = draw(st.integers(3, 8))
    kind = draw(st.sampled_from(["ring", "line", "random_geometric"]))
    g = make_graph(kind, N, draw(st.integers(0, 10_000)), draw(st.booleans()))
    if scalar:
        n = m = 0
    else:
        n = draw(st.integers(0, 3))  # 0: the scalar agent
        m = draw(st.integers(1, n)) if n else 0
    models = make_agents(n, m, N, draw(st.integers(0, 10_000)), g)
    nx = models[0].n
    x0 = np.array(draw(st.lists(st.floats(-3.0, 3.0), min_size=N * nx, max_size=N * nx)))
    omega = draw(st.sampled_from([20.0, 30.0, 60.0, 100.0]))
    eps = draw(st.floats(0.05, 0.5))
    note(f"N={N} graph={g!r} n={nx} m={models[0].m} omega={omega} eps={eps}")
    return models, g, x0.reshape(N, nx), omega, eps


def network(models, g, unc, omega) -> navenv.Network:
    net = navenv.Network(models=models, graph=g, algorithm=Consensus("own"), uncertainty=unc,
                         omega=omega)  # fmt: skip
    assume(net.max_stable_substep >= DT)
    return net


# ---------------------------------------------------------------------------------------------
# (a) Decoupling: navigators and broadcasts do not depend on Delta
# ---------------------------------------------------------------------------------------------
@settings(max_examples=30, **SETTINGS)
@given(data=st.data(), setup=setups())
def test_decoupling_navigators_and_broadcasts_independent_of_uncertainty(data, setup):
    models, g, x0, omega, eps = setup
    N, n, m = len(models), models[0].n, models[0].m
    u1 = data.draw(uncertainties(N, n, m), label="uncertainty 1")
    u2 = data.draw(uncertainties(N, n, m), label="uncertainty 2")
    a = navenv.simulate(network(models, g, u1, omega), T.Event(eps), x0, 1.0, DT)
    b = navenv.simulate(network(models, g, u2, omega), T.Event(eps), x0, 1.0, DT)
    # A run stops where its real plant diverges: compare the common prefix.
    k = min(a.t.size, b.t.size)
    np.testing.assert_array_equal(a.t[:k], b.t[:k])
    np.testing.assert_array_equal(a.navigator.x[:k], b.navigator.x[:k])
    np.testing.assert_array_equal(a.navigator.y[:k], b.navigator.y[:k])
    np.testing.assert_array_equal(a.ideal.x[:k], b.ideal.x[:k])
    t_end = a.t[k - 1]
    assert [e for e in a.broadcasts if e[0] < t_end] == [e for e in b.broadcasts if e[0] < t_end]
    if not (a.diverged or b.diverged):
        assert a.broadcasts == b.broadcasts
        ma, mb = a.metrics(), b.metrics()
        for key in ("broadcasts", "nav_ideal_error_max", "nav_ideal_error_mean"):
            assert ma[key] == mb[key], key


# ---------------------------------------------------------------------------------------------
# (b) The real-navigator error stays under the bound (19) whenever (17) holds
# ---------------------------------------------------------------------------------------------
def bound_19(traj: navenv.Trajectory):
    """(19) a posteriori: rho_y the observed max |y| of the real plant, f_max a bound on
    ||f_i||_inf over the navigator run (Consensus: f_i = -L_i y_i^s)."""
    net = traj.network
    rho = float(np.abs(traj.real.y).max())
    l_inf = max(float(np.abs(mdl.L).sum(axis=1).max()) for mdl in net.models)
    f_max = l_inf * float(np.abs(traj.navigator.y).max())
    return error_bound(net.models, net.omega, lipschitz=net.lipschitz(rho), rho_y=rho,
                       f_max=f_max, b_delta=net.uncertainty.bias_bound())  # fmt: skip


@settings(max_examples=40, **SETTINGS)
@given(data=st.data(), setup=setups())
def test_real_navigator_error_under_bound_19_when_17_holds(data, setup):
    models, g, x0, omega, eps = setup
    N, n, m = len(models), models[0].n, models[0].m
    unc = data.draw(uncertainties(N, n, m), label="uncertainty")
    traj = navenv.simulate(network(models, g, unc, omega), T.Event(eps), x0, 1.0, DT)
    assert np.isfinite(traj.real.x).all() and np.isfinite(traj.navigator.x).all()
    bound = bound_19(traj)
    err = float(traj.error("real", "navigator").max())
    note(f"error {err}, bound {bound}")
    assume(bound.finite)  # (17) holds on the observed box
    assert not traj.diverged
    assert err <= bound.value * (1 + 1e-9) + 1e-12, (err, bound)
    assert traj.metrics()["real_nav_error_max"] <= bound.value * (1 + 1e-9) + 1e-12


def test_bound_19_holds_and_is_finite_on_a_known_case():
    # A fixed case where (17) holds, so the property above is not vacuous: scalar agents on a
    # ring of 5, tanh coupling + a sinusoid (B_Delta > 0) + a bias, omega = 30.
    g = G.ring(5)
    unc = U.Coupling(0.3, "tanh") + U.Sinusoid(1.0, 20.0, 0.3) + U.Bias(0.2)
    net = navenv.Network(models=AgentModel.scalar(), graph=g, uncertainty=unc, omega=30.0)
    x0 = np.array([2.0, -1.0, 0.5, -2.5, 1.5])
    traj = navenv.simulate(net, T.Event(0.2), x0, 2.0, DT)
    bound = bound_19(traj)
    err = float(traj.error("real", "navigator").max())
    assert bound.finite and bound.margin > 0
    assert 0 < err <= bound.value


def test_bound_19_infinite_when_17_fails():
    # paper_II on the box |y| <= 5 violates (17) (L_Delta = 86): no number is reported.
    net = navenv.scenarios.paper("paper_II")
    traj = navenv.simulate(net, T.Event(0.4), [5.0, -5.0, 5.0, -5.0], 1.0, DT)
    assert np.abs(traj.real.y).max() >= 5.0
    bound = bound_19(traj)
    assert not bound.finite and math.isinf(bound.value) and bound.reason


# ---------------------------------------------------------------------------------------------
# (c) Own-broadcast scalar consensus on undirected graphs preserves the navigators' average
# ---------------------------------------------------------------------------------------------
TRIGGERS = st.one_of(
    st.floats(0.02, 0.5).map(T.Event),
    st.floats(0.05, 0.5).map(T.Periodic),
    st.floats(0.05, 0.5).map(T.Centralized),
    st.tuples(st.floats(0.02, 0.2), st.floats(0.0, 1.0), st.floats(0.0, 2.0)).map(
        lambda p: T.DecayingEvent(*p)
    ),
    st.tuples(st.floats(0.02, 0.2), st.floats(0.0, 0.5)).map(lambda p: T.StateEvent(*p)),
    st.floats(0.02, 0.5).map(lambda e: T.sampled(T.Event(e), 0.01)),
)


@settings(max_examples=40, **SETTINGS)
@given(data=st.data(), setup=setups(scalar=True), trigger=TRIGGERS)
def test_own_broadcast_consensus_preserves_the_navigators_average(data, setup, trigger):
    models, g, x0, omega, _ = setup
    N = len(models)
    unc = data.draw(uncertainties(N, 1, 1), label="uncertainty")
    traj = navenv.simulate(network(models, g, unc, omega), trigger, x0, 2.0, DT)
    xs = traj.navigator.x[:, :, 0]
    scale = max(float(np.abs(xs).max()), 1e-300)
    drift = np.abs(xs.mean(axis=1) - x0[:, 0].mean()).max()
    note(f"drift {drift}, scale {scale}, broadcasts {len(traj.broadcasts)}")
    assert drift <= 1e-12 * scale


def test_average_not_preserved_on_a_directed_graph():
    # The property is specific: on an unbalanced digraph (a directed line) the average moves.
    net = navenv.Network(models=AgentModel.scalar(), graph=G.line(4, directed=True),
                         algorithm=Consensus("own"), uncertainty="zero")  # fmt: skip
    x0 = np.array([3.0, -1.0, 0.0, 2.0])
    traj = navenv.simulate(net, T.Event(0.1), x0, 1.0, DT)
    assert np.abs(traj.navigator.x[:, :, 0].mean(axis=1) - x0.mean()).max() > 1e-3


# ---------------------------------------------------------------------------------------------
# (d) Batched equals single, bit for bit (see tests/test_simulator.py _batch)
# ---------------------------------------------------------------------------------------------
def run_batch(net, trigger, x0s, unc, nsub, threads=1):
    B = len(x0s)
    st_ = initial_state(net, np.asarray(x0s, dtype=np.float64), unc, trigger.params(net.N).size)
    set_trigger(st_, trigger, net.N)
    c, _, _ = advance(net, st_, nsub, DT, trigger, force=np.ones((net.N, B), bool),
                      threads=threads)  # fmt: skip
    return st_, c


@settings(max_examples=25, **SETTINGS)
@given(data=st.data(), setup=setups(families=True), B=st.integers(2, 4))
def test_batched_equals_single_bit_for_bit(data, setup, B):
    models, g, _, omega, eps = setup
    N, n, m = len(models), models[0].n, models[0].m
    unc = data.draw(uncertainties(N, n, m, families=True), label="uncertainty")
    net = network(models, g, unc, omega)
    seed = data.draw(st.integers(0, 2**32 - 1), label="x0 seed")
    rng = np.random.default_rng(seed)
    x0s = rng.uniform(-3, 3, (B, N, n))
    params = np.stack([net.sample_uncertainty(rng) for _ in range(B)])
    trigger = data.draw(
        st.sampled_from([T.Event(eps), T.Periodic(0.1), T.sampled(T.Event(eps), 0.005)])
    )
    nsub = 500
    batch, cb = run_batch(net, trigger, x0s, params, nsub)
    par, cp = run_batch(net, trigger, x0s, params, nsub, threads=2)
    np.testing.assert_array_equal(batch.X, par.X)
    np.testing.assert_array_equal(batch.H, par.H)
    np.testing.assert_array_equal(cb.bcount, cp.bcount)
    np.testing.assert_array_equal(cb.acc, cp.acc)
    for b in range(B):
        single, cs = run_batch(net, trigger, x0s[b : b + 1], params[b : b + 1], nsub)
        np.testing.assert_array_equal(batch.X[:, b], single.X[:, 0])
        np.testing.assert_array_equal(batch.H[:, b], single.H[:, 0])
        np.testing.assert_array_equal(batch.status[b], single.status[0])
        np.testing.assert_array_equal(cb.bcount[:, b], cs.bcount[:, 0])
        np.testing.assert_array_equal(cb.acc[:, b], cs.acc[:, 0])
        np.testing.assert_array_equal(cb.acc_agent[:, b], cs.acc_agent[:, 0])


@pytest.mark.parametrize("n", [0, 2])
def test_random_setups_are_stable_and_valid(n):
    # The generators themselves: connected graphs, exponentially stable ideal networks.
    for seed in range(3):
        g = make_graph("random_geometric", 6, seed, weighted=bool(seed % 2))
        models = make_agents(n, 1, 6, seed, g)
        assert len(models) == 6 and g.num_nodes == 6
        assert np.linalg.eigvals(ideal_matrix(models, g)).real.max() < 0 or n == 0
