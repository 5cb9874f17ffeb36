"""The four layers' equations (navenv.dynamics) and the matrices the integrator applies.

* ``agent_matrices`` reproduces ``agent_derivative`` (it is affine: M s + P a + R (own, agg) + k
  + E delta) for the scalar agent, the double integrator and a random 3-state 2-output agent,
  under every algorithm, and the compiled ``rhs`` applies exactly those equations;
* for the paper's scalar agent the DOB rows reduce to MODEL.md section 5's scalar form
  ``v_c = omega (x0 - x + p)``, ``p' = u_s + x_s - x``: the realization integrated by scipy, the
  scalar form integrated by scipy and navenv.simulate agree;
* the DOB loop's transfer functions: from Delta to y - y_s it is (I + G L)^-1 G with
  G = (I - F) Hhat (the rewriting (7) with f_i = -L_i y_i^s), zero at s = 0 (constant
  disturbances are rejected); from e = y - C xhat to v_c it is -F Hbar^-1.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

import navenv
from navenv import _build
from navenv import triggers as T
from navenv import uncertainty as U
from navenv.algorithms import Consensus, Formation, LinearAlgorithm, Stabilization
from navenv.dynamics import agent_derivative, agent_matrices, local_layout
from navenv.graph import Graph, line
from navenv.model import AgentModel

N = 4


def random_agent(seed: int = 0) -> AgentModel:
    """A random 3-state, 2-output minimum-phase agent with A + L C Hurwitz (poles -1, -2, -3)."""
    return AgentModel.random(3, 2, seed=seed)


def test_random_agent_is_valid():
    mdl = random_agent(0)
    assert (mdl.n, mdl.m) == (3, 2)
    assert np.linalg.eigvals(mdl.Am).real.max() < -0.5
    assert mdl.zeros.size == 1 and mdl.zeros.real.max() < 0
    assert abs(np.linalg.det(mdl.C @ mdl.B)) >= 0.3


MODELS = {
    "scalar": AgentModel.scalar(),
    "double_integrator": AgentModel.double_integrator(),
    "random3x2": random_agent(0),
}
# Weighted, so that degrees and weights are not all one.
GRAPH = Graph.from_edges([(0, 1), (1, 2), (2, 3), (3, 0)], 4, weights=[0.5, 1.5, 2.0, 1.0])


def _algorithms(n, m):
    rng = np.random.default_rng(1)
    return {
        "consensus-own": Consensus("own", gain=1.5),
        "consensus-ideal": Consensus("ideal"),
        "formation": Formation(rng.normal(size=(N, m))),
        "stabilization": Stabilization(2.0, 0.3),
        "linear-p2": LinearAlgorithm(
            p=2, Fn=rng.normal(size=(N, n, m)), f0=rng.normal(size=(N, n)),
            Hy=rng.normal(size=(m, m)), Ho=rng.normal(size=(m, m)), Hn=rng.normal(size=(m, m)),
            Hz=rng.normal(size=(m, 2)), h0=rng.normal(size=m), Gz=rng.normal(size=(2, 2)),
            Gy=rng.normal(size=(2, m)), Go=rng.normal(size=(2, m)), Gn=rng.normal(size=(2, m)),
            g0=rng.normal(size=2),
        ),
    }  # fmt: skip


CASES = [
    (mname, aname)
    for mname in MODELS
    for aname in ("consensus-own", "consensus-ideal", "formation", "stabilization", "linear-p2")
]


def _network(mname, aname, omega=(10.0, 20.0, 30.0, 40.0), uncertainty=None):
    mdl = MODELS[mname]
    alg = _algorithms(mdl.n, mdl.m)[aname]
    return navenv.Network(models=mdl, graph=GRAPH, algorithm=alg, omega=list(omega),
                          uncertainty=uncertainty)


# ---------------------------------------------------------------------------------------------
# Affine identity
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("mname", "aname"), CASES)
def test_matrices_reproduce_the_equations(mname, aname):
    net = _network(mname, aname)
    mdl, alg, am = net.models[0], net.matrices, net.agent_matrices
    n, m, p = mdl.n, mdl.m, alg.p
    d = local_layout(n, m, p)["size"].stop
    assert am.M.shape == (N, d, d) and am.P.shape == (N, d, m) and am.R.shape == (N, d, 2 * m)
    rng = np.random.default_rng(2)
    x_rows = local_layout(n, m, p)["x"]
    for i in range(N):
        for _ in range(3):
            s, a = rng.normal(size=d), rng.normal(size=m)
            own, agg, delta = rng.normal(size=m), rng.normal(size=m), rng.normal(size=n)
            want = agent_derivative(mdl, net.omega[i], alg, i, s, a, own, agg, 1.0, delta)
            E = np.zeros((d, n))
            E[x_rows] = np.eye(n)
            got = (am.M[i] @ s + am.P[i] @ a + am.R[i] @ np.concatenate([own, agg]) + am.k[i]
                   + E @ delta)  # fmt: skip
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # The constant k holds exactly the algorithm's offsets (zero for the pure consensus).
    if aname.startswith("consensus") or aname == "stabilization":
        assert not am.k.any()
    else:
        assert am.k.any()


@pytest.mark.parametrize("mname", list(MODELS))
def test_delta_enters_the_plant_rows_only(mname):
    net = _network(mname, "consensus-own")
    mdl = net.models[0]
    lay = local_layout(mdl.n, mdl.m, net.p)
    rng = np.random.default_rng(3)
    d = lay["size"].stop
    s, a, own, agg = rng.normal(size=d), *rng.normal(size=(3, mdl.m))
    delta = rng.normal(size=mdl.n)
    args = (mdl, 30.0, net.matrices, 1, s, a, own, agg, 1.0)
    diff = agent_derivative(*args, delta) - agent_derivative(*args)
    want = np.zeros(d)
    want[lay["x"]] = delta
    np.testing.assert_allclose(diff, want, rtol=0, atol=1e-14)


def test_agent_matrices_of_a_model_list_match_the_network():
    net = _network("double_integrator", "formation")
    am = agent_matrices(net.models, net.omega, net.matrices)
    for key in ("M", "P", "R", "k"):
        np.testing.assert_array_equal(getattr(am, key), getattr(net.agent_matrices, key))


def test_layout():
    lay = local_layout(3, 2, 4)
    sizes = {k: v.stop - v.start for k, v in lay.items()}
    assert sizes == {"x_id": 3, "z_id": 4, "x_s": 3, "z_s": 4, "xhat": 3, "zeta": 3, "eta": 2,
                     "x": 3, "size": 25}
    order = ["x_id", "z_id", "x_s", "z_s", "xhat", "zeta", "eta", "x"]
    assert [lay[k].start for k in order] == [0, 3, 7, 10, 14, 17, 20, 22]


# ---------------------------------------------------------------------------------------------
# The compiled right-hand side applies these equations
# ---------------------------------------------------------------------------------------------


def _coupling_numpy(G, adj):
    def fn(y):
        V = y[None, :, :] - y[:, None, :]
        return np.einsum("ij,irc,ijc->ir", adj, G, np.tanh(V))

    return fn


@pytest.mark.parametrize(("mname", "aname"), [
    ("scalar", "consensus-own"), ("scalar", "consensus-ideal"), ("double_integrator", "formation"),
    ("random3x2", "linear-p2"), ("random3x2", "stabilization"),
])  # fmt: skip
@pytest.mark.parametrize("build", ["compiled", "pure"])
def test_kernel_rhs_equals_agent_derivative(mname, aname, build):
    mdl = MODELS[mname]
    G = np.random.default_rng(4).normal(size=(N, mdl.n, mdl.m))
    bias = np.random.default_rng(5).normal(size=(N, mdl.n))
    net = _network(mname, aname, uncertainty=U.Bias(bias) + U.Coupling(G, "tanh", relative=True))
    pk, am, alg = net.packed, net.agent_matrices, net.matrices
    n, m, p, d = net.n, net.m, net.p, net.local_size
    lay = local_layout(n, m, p)
    B = 3
    rng = np.random.default_rng(6)
    X = rng.normal(size=(N * d, B))
    own, agg = rng.normal(size=(N, m, B)), rng.normal(size=(N, m, B))
    cvec = np.einsum("idc,icb->idb", am.R, np.concatenate([own, agg], axis=1)) + am.k[:, :, None]
    E = net.graph.num_links
    H = np.concatenate([own.reshape(N * m, B), agg.reshape(N * m, B), np.zeros((N, B)),
                        cvec.reshape(N * d, B), np.zeros((E * m, B))])  # fmt: skip
    Q = np.repeat(net.sample_uncertainty(np.random.default_rng(0))[:, None], B, axis=1)
    kernel = getattr(_build, build)
    W = np.zeros((kernel.workspace_rows(N, n, m), B))
    dX = np.full_like(X, np.nan)
    ts = np.array([0.0, 0.3, 1.7])
    # (b0, B) means the same for a (b0, b1) and a (b0, nb) signature when b0 = 0.
    kernel.rhs(ts, X, dX, H, Q, W, pk.net, pk.dims, pk.terms, 0, B, None)
    adj = net.graph.adjacency()
    delta_fn = _coupling_numpy(G, adj)
    for b in range(B):
        S = X[:, b].reshape(N, d)
        y_id = S[:, lay["x_id"]] @ mdl.C.T
        y = S[:, lay["x"]] @ mdl.C.T
        a = adj @ y_id
        delta = bias + delta_fn(y)
        for i in range(N):
            want = agent_derivative(mdl, net.omega[i], alg, i, S[i], a[i], own[i, :, b],
                                    agg[i, :, b], 1.0, delta[i])
            np.testing.assert_allclose(dX[i * d:(i + 1) * d, b], want, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# The scalar agent: the paper's form of the DOB
# ---------------------------------------------------------------------------------------------

X0 = np.array([1.0, -2.0, 3.0, -4.0])
BIAS = np.array([0.8, -0.5, 1.2, 0.3])
PERIOD = 0.25
OMEGA = 30.0


def _segments(rhs, z0, broadcast, t_final, grid):
    """Integrate piecewise between periodic broadcasts; returns the states on ``grid``."""
    out = np.empty((grid.size, z0.size))
    z = z0.copy()
    held = broadcast(z)
    k = 0
    while k * PERIOD < t_final - 1e-12:
        t0, t1 = k * PERIOD, min((k + 1) * PERIOD, t_final)
        sol = solve_ivp(lambda t, z, h=held: rhs(t, z, h), (t0, t1), z, method="DOP853",
                        rtol=1e-12, atol=1e-12, dense_output=True)
        sel = (grid >= t0 - 1e-12) & (grid <= t1 + 1e-12)
        out[sel] = sol.sol(grid[sel]).T
        z = sol.y[:, -1]
        held = broadcast(z)
        k += 1
    return out


def _paper_scalar_form(form, grid):
    """MODEL.md section 5 (end): x_s' = u_s, x' = u_s + v_c + Delta, v_c = w (x0 - x + p),
    p' = u_s + x_s - x, ideal x_id' = -Lap x_id; returns (x_id, x_s, x, v_c) on grid."""
    adj = GRAPH.adjacency()
    lap = GRAPH.laplacian()
    deg = adj.sum(axis=1)

    def broadcast(z):
        yhat = z[N:2 * N].copy()
        return yhat, adj @ yhat

    def rhs(t, z, held):
        x_id, x_s, x, p = z.reshape(4, N)
        own, agg = held
        u_s = agg - deg * (own if form == "own" else x_s)
        v_c = OMEGA * (X0 - x + p)
        return np.concatenate([-lap @ x_id, u_s, u_s + v_c + BIAS, u_s + x_s - x])

    z0 = np.concatenate([X0, X0, X0, np.zeros(N)])
    Z = _segments(rhs, z0, broadcast, 1.0, grid)
    x_id, x_s, x, p = (Z[:, k * N:(k + 1) * N] for k in range(4))
    return x_id, x_s, x, OMEGA * (X0 - x + p)


def _realization(net, grid):
    """The agent matrices s_i' = M s + P a + R (own, agg) + k + E Delta, integrated by scipy."""
    am, mdl = net.agent_matrices, net.models[0]
    lay = local_layout(1, 1, net.p)
    d = net.local_size
    adj = net.graph.adjacency()
    E = np.zeros(d)
    E[lay["x"]] = 1.0

    def broadcast(z):
        S = z.reshape(N, d)
        yhat = S[:, lay["x_s"]][:, 0] * mdl.C[0, 0]
        return yhat, adj @ yhat

    def rhs(t, z, held):
        S = z.reshape(N, d)
        a = adj @ (S[:, lay["x_id"]][:, 0] * mdl.C[0, 0])
        own, agg = held
        ds = (np.einsum("ijk,ik->ij", am.M, S) + am.P[:, :, 0] * a[:, None]
              + am.R[:, :, 0] * own[:, None] + am.R[:, :, 1] * agg[:, None] + am.k
              + E[None, :] * BIAS[:, None])  # fmt: skip
        return ds.ravel()

    S0 = np.zeros((N, d))
    for block in ("x_id", "x_s", "xhat", "x"):
        S0[:, lay[block]] = X0[:, None]
    Z = _segments(rhs, S0.ravel(), broadcast, 1.0, grid).reshape(grid.size, N, d)
    e = Z[:, :, lay["x"]][..., 0] - Z[:, :, lay["xhat"]][..., 0]
    v_c = Z[:, :, lay["eta"]][..., 0] - OMEGA * e
    return Z, lay, v_c


@pytest.mark.parametrize("form", ["own", "ideal"])
def test_scalar_dob_reduces_to_the_papers_form(form):
    net = navenv.Network(models=AgentModel.scalar(), graph=GRAPH, algorithm=Consensus(form),
                         uncertainty=U.Bias(BIAS), omega=OMEGA)
    grid = np.arange(1001) * 1e-3
    x_id, x_s, x, v_c = _paper_scalar_form(form, grid)
    Z, lay, v_c_real = _realization(net, grid)
    np.testing.assert_allclose(Z[:, :, lay["x_id"]][..., 0], x_id, rtol=0, atol=1e-8)
    np.testing.assert_allclose(Z[:, :, lay["x_s"]][..., 0], x_s, rtol=0, atol=1e-8)
    np.testing.assert_allclose(Z[:, :, lay["x"]][..., 0], x, rtol=0, atol=1e-8)
    np.testing.assert_allclose(v_c_real, v_c, rtol=0, atol=1e-7)
    # n = m: C Abar = 0, so zeta stays at 0.
    np.testing.assert_allclose(Z[:, :, lay["zeta"]], 0.0, atol=1e-12)
    # The integrator (RK4, dt = 1e-3) on the same network.
    traj = navenv.simulate(net, T.Periodic(PERIOD), X0, 1.0)
    assert len(traj.broadcasts) == 4 * N
    np.testing.assert_allclose(traj.ideal.x[:, :, 0], x_id, rtol=0, atol=1e-8)
    np.testing.assert_allclose(traj.navigator.x[:, :, 0], x_s, rtol=0, atol=1e-8)
    np.testing.assert_allclose(traj.real.x[:, :, 0], x, rtol=0, atol=1e-8)
    v_c_sim = traj.dob["eta"][:, :, 0] - OMEGA * (traj.real.x[:, :, 0] - traj.dob["xhat"][:, :, 0])
    np.testing.assert_allclose(v_c_sim, v_c, rtol=0, atol=1e-7)


def test_scalar_form_comparison_detects_a_wrong_filter():
    # The comparison above is sensitive: the scalar form with omega off by 1% disagrees.
    net = navenv.Network(models=AgentModel.scalar(), graph=GRAPH, algorithm=Consensus(),
                         uncertainty=U.Bias(BIAS), omega=OMEGA * 1.01)
    grid = np.arange(1001) * 1e-3
    x = _paper_scalar_form("own", grid)[2]
    traj = navenv.simulate(net, T.Periodic(PERIOD), X0, 1.0)
    assert np.abs(traj.real.x[:, :, 0] - x).max() > 1e-5


# ---------------------------------------------------------------------------------------------
# Transfer functions of the DOB loop
# ---------------------------------------------------------------------------------------------

FREQS = [0.7 + 1.3j, 2.0 - 0.5j, 0.05 + 10.0j, 40.0]


def _single_agent(mname, omega):
    net = navenv.Network(models=MODELS[mname], graph=line(4), algorithm=Consensus(), omega=omega)
    mdl = net.models[0]
    lay = local_layout(mdl.n, mdl.m, net.p)
    return mdl, net.agent_matrices.M[0], lay, net.local_size


@pytest.mark.parametrize("mname", list(MODELS))
@pytest.mark.parametrize("omega", [10.0, 30.0])
def test_transfer_from_delta_to_tracking_error(mname, omega):
    mdl, M, lay, d = _single_agent(mname, omega)
    n, m = mdl.n, mdl.m
    E = np.zeros((d, n))
    E[lay["x"]] = np.eye(n)
    Cout = np.zeros((m, d))
    Cout[:, lay["x"]] = mdl.C
    Cout[:, lay["x_s"]] -= mdl.C
    for s in FREQS:
        got = Cout @ np.linalg.solve(s * np.eye(d) - M, E)
        G = (1 - omega / (s + omega)) * mdl.C @ np.linalg.inv(s * np.eye(n) - mdl.Am)
        want = np.linalg.solve(np.eye(m) + G @ mdl.L, G)
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-14)
    # Zero DC gain: a constant disturbance is rejected (T(s) = O(s)).
    s = 1e-7
    assert np.abs(Cout @ np.linalg.solve(s * np.eye(d) - M, E)).max() < 1e-6


@pytest.mark.parametrize("mname", list(MODELS))
def test_filter_from_e_to_compensation_is_minus_F_Hbar_inverse(mname):
    omega = 30.0
    mdl, M, lay, d = _single_agent(mname, omega)
    n, m = mdl.n, mdl.m
    E = np.zeros((d, n))
    E[lay["x"]] = np.eye(n)
    Ce = np.zeros((m, d))  # e = C x - C xhat
    Ce[:, lay["x"]] = mdl.C
    Ce[:, lay["xhat"]] = -mdl.C
    Cv = np.zeros((m, d))  # v_c = eta - omega M e
    Cv[:, lay["eta"]] = np.eye(m)
    Cv -= omega * mdl.M @ Ce
    for s in FREQS:
        res = np.linalg.solve(s * np.eye(d) - M, E)
        Te, Tv = Ce @ res, Cv @ res  # (m, n) each, from Delta
        K = Tv @ np.linalg.pinv(Te)  # v_c = K(s) e
        np.testing.assert_allclose(K @ Te, Tv, rtol=1e-9, atol=1e-14)
        want = -(omega / (s + omega)) * np.linalg.inv(mdl.Hbar(s))
        np.testing.assert_allclose(K, want, rtol=1e-8, atol=1e-12)


def test_constant_disturbance_is_rejected_with_the_exact_transient():
    # Scalar agent, omega = 30, Never trigger: y - y_s = c * h(t) with H(s) = 1 / (s^2 + w s + w)
    # (the step response of s / (s^2 + w s + w)); slowest pole about -1.036, so the error is
    # still 4.5e-3 c at t = 2 s and falls below 1e-6 only after about 10 s.
    c = np.array([1.0, -0.5, 2.0, 0.25])
    net = navenv.Network(models=AgentModel.scalar(), graph=line(4), uncertainty=U.Bias(c),
                         omega=OMEGA)
    traj = navenv.simulate(net, T.Never(), X0, 15.0)
    err = traj.real.y[:, :, 0] - traj.navigator.y[:, :, 0]
    p1, p2 = np.roots([1.0, OMEGA, OMEGA])
    h = (np.exp(p1 * traj.t) - np.exp(p2 * traj.t)) / (p1 - p2)
    np.testing.assert_allclose(err, np.outer(h.real, c), rtol=0, atol=1e-9)
    assert np.abs(err[traj.t >= 12.0]).max() < 1e-6
    assert np.abs(err[-1]).max() < 1e-7
    # Bias(1.0) on every agent: the real-navigator error is the same h(t) for all.
    one = navenv.simulate(net.replace(uncertainty=U.Bias(1.0)), T.Never(), X0, 15.0)
    assert one.error("real", "navigator")[-1] < 1e-7
    np.testing.assert_allclose(one.error("real", "navigator"), np.abs(h.real), rtol=0, atol=1e-9)


def _bias_response(mname, t_final):
    """Simulated y - y_s at t_final under Bias(c), Never, and the exact linear response."""
    mdl, M, lay, d = _single_agent(mname, 30.0)
    c = np.random.default_rng(7).normal(size=(N, mdl.n))
    net = navenv.Network(models=mdl, graph=line(4), uncertainty=U.Bias(c), omega=30.0)
    x0 = np.random.default_rng(8).normal(size=(N, mdl.n))
    traj = navenv.simulate(net, T.Never(), x0, t_final)
    assert not traj.diverged and traj.t[-1] == pytest.approx(t_final)
    E = np.zeros((d, mdl.n))
    E[lay["x"]] = np.eye(mdl.n)
    Cout = np.zeros((mdl.m, d))
    Cout[:, lay["x"]] = mdl.C
    Cout[:, lay["x_s"]] -= mdl.C
    # int_0^t e^{M tau} dtau, from the exponential of [[M, I], [0, 0]].
    aug = np.zeros((2 * d, 2 * d))
    aug[:d, :d] = M
    aug[:d, d:] = np.eye(d)
    phi = scipy.linalg.expm(aug * t_final)[:d, d:]
    want = np.stack([Cout @ phi @ E @ c[i] for i in range(N)])
    return traj, traj.real.y[-1] - traj.navigator.y[-1], want


# The random agent's consensus ideal model is unstable (A has an eigenvalue 0.79), so it runs
# only 1 s; the error system does not see that (it depends on Delta alone).
@pytest.mark.parametrize(("mname", "t_final"), [("double_integrator", 3.0), ("random3x2", 1.0)])
def test_bias_response_of_general_agents_is_the_linear_one(mname, t_final):
    _, got, want = _bias_response(mname, t_final)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    assert np.abs(want).max() > 1e-3  # not trivially zero


def test_constant_disturbance_is_rejected_by_the_double_integrator():
    # Slowest error mode about -0.31: after 60 s the error is e^-19 times its peak.
    traj, got, want = _bias_response("double_integrator", 60.0)
    err = traj.error("real", "navigator")
    assert err.max() > 1e-2
    assert err[-1] < 1e-6
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", navenv.scenarios.scenario_names())
def test_navigator_rows_depend_only_on_the_navigator(name):
    # The event locator integrates a crossing agent's navigator alone (_kernel._navigator_step):
    # its rows must read only its own navigator states (and the held broadcasts), so that this
    # is rk4 restricted to them, number for number.
    from navenv.dynamics import local_layout

    net = navenv.scenarios.make_scenario(name)
    pk = net.packed
    n, m, p, d = net.n, net.m, net.p, net.local_size
    o = local_layout(n, m, p)["x_s"].start
    M_row, M_col, P_row = pk.net[0], pk.net[1], pk.net[3]
    assert np.all(np.diff(M_row) >= 0)
    rng = np.random.default_rng(1)
    S, B = net.N * d, 2
    X = rng.normal(size=(S, B))
    H = rng.normal(size=(2 * net.N * m + net.N + net.N * d + net.graph.num_links * m, B))
    full = np.empty((S, B))
    k = _build.pure
    scratch = k._scratch(net.N, n, m, p, B)
    unc = np.zeros((net.packed.n_unc_params, B))
    k.rk4(np.zeros(B), 0.003, X, full, scratch[1], scratch[2], scratch[4], H, unc, scratch[3],
          pk.net, pk.dims, pk.terms, 0, B, net.uncertainty.make_callback(net.N, n))
    for i in range(net.N):
        rows = slice(i * d + o, i * d + o + n + p)
        sel = (M_row >= rows.start) & (M_row < rows.stop)
        assert np.all((M_col[sel] >= rows.start) & (M_col[sel] < rows.stop))
        assert not np.any((P_row >= rows.start) & (P_row < rows.stop))
        for b in range(B):
            alone = np.full((S, B), np.nan)
            k._navigator_step(i, b, 0.003, X, alone, H, pk.net, pk.dims, np.empty((5, n + p)), 0)
            assert np.array_equal(alone[rows, b], full[rows, b])
    # A sweep over agents in order (the locator's look-ahead), all of them and every other one,
    # chains the search for each agent's nonzeros: the same rows again.
    for agents in (np.arange(net.N), np.arange(0, net.N, 2)):
        swept = np.full((S, B), np.nan)
        for b in range(B):
            k._navigators_step(b, 0.003, X, swept, H, pk.net, pk.dims, agents, len(agents),
                               np.empty((5, n + p)))
        for i in agents:
            rows = slice(i * d + o, i * d + o + n + p)
            assert np.array_equal(swept[rows], full[rows])
