"""Uncertainty terms: the compiled integrator's Delta against independent numpy formulas.

Three independent checks of every built-in term (MODEL.md section 3):

* the compiled ``uncertainty`` kernel, called directly on random outputs ``Y`` and times, equals a
  numpy evaluation of the documented formula (for n = m = 1, n = 2 / m = 1 and n = 3 / m = 2);
* a short simulation of a network holding the term equals the same network holding
  ``Callback(numpy formula)``, which runs on the plain-Python build of the same integrator, to
  1e-12 (the real plant is the only layer that sees Delta);
* the reported Lipschitz constants bound |Delta(y1) - Delta(y2)|_inf / |y1 - y2|_inf on random
  pairs of the box |y| <= rho, and ``bias_bound`` equals sup_t |Delta(t, 0)|.

Then families (``Uniform``), the name registry, and the Callback's error messages.

Coupling terms run on a *directed, weighted* graph so that a transposed adjacency or ignored
weights would be caught (a check below confirms the graph makes those mistakes visible).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import navenv
from navenv import _build
from navenv import triggers as T
from navenv import uncertainty as U
from navenv.algorithms import Consensus
from navenv.errors import (
    ArgumentTypeError,
    InvalidArgumentError,
    NavenvError,
    ShapeError,
    UncertaintyError,
    UnknownNameError,
)
from navenv.graph import Graph, line
from navenv.model import AgentModel

N = 4
# Directed and weighted: 0->1, 1->2, 2->3, 3->0, 0->2, 2->0 (A[receiver, sender] = weight).
GRAPH = Graph.from_edges(
    [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2), (2, 0)], 4, directed=True,
    weights=[0.5, 1.5, 2.0, 1.0, 0.7, 1.3],
)  # fmt: skip
ADJ = GRAPH.adjacency()


def random_agent(seed: int = 0) -> AgentModel:
    """A random 3-state, 2-output minimum-phase agent with A + L C Hurwitz (poles -1, -2, -3)."""
    return AgentModel.random(3, 2, seed=seed)


MODELS = {
    (1, 1): AgentModel.scalar(),
    (2, 1): AgentModel.double_integrator(),
    (3, 2): random_agent(0),
}


# ---------------------------------------------------------------------------------------------
# Independent numpy formulas: fn(t, y) with y (N, m) -> Delta (N, n)
# ---------------------------------------------------------------------------------------------


def per_agent(value, shape):
    """The documented broadcasting of a parameter: (N,) is one value per agent."""
    v = np.asarray(value, dtype=float)
    if v.ndim == 1 and v.shape[0] == shape[0] and len(shape) > 1:
        v = v.reshape((shape[0],) + (1,) * (len(shape) - 1))
    return np.broadcast_to(v, shape)


def f_bias(value, n):
    def fn(t, y):
        return per_agent(value, (y.shape[0], n)).copy()

    return fn


def f_sine(a, w, ph, n):
    def fn(t, y):
        sh = (y.shape[0], n)
        return per_agent(a, sh) * np.sin(per_agent(w, sh) * t + per_agent(ph, sh))

    return fn


def f_linear(gain, n):
    def fn(t, y):
        K = per_agent(gain, (y.shape[0], n, y.shape[1]))
        return np.einsum("irc,ic->ir", K, y)

    return fn


ACT = {"identity": lambda v: v, "square": np.square, "tanh": np.tanh, "sin": np.sin}


def f_coupling(gain, act, relative, n, adj=ADJ):
    phi = ACT[act]

    def fn(t, y):
        G = per_agent(gain, (y.shape[0], n, y.shape[1]))
        V = y[None, :, :] - (1.0 if relative else 0.0) * y[:, None, :]  # V[i, j] = y_j - r y_i
        return np.einsum("ij,irc,ijc->ir", adj, G, phi(V))

    return fn


def f_paper_I(t, y):
    x1, x2, x3, x4 = y[:, 0]
    return np.array([
        [np.sin(t) * x1**2 + 0.1 * np.exp(0.2 * x2) - x3],
        [np.cos(30 * t) * x1 + x2 - np.sign(x4) * np.abs(x4) ** 0.3],
        [x2**2 + x3**2 + x4],
        [0.2 - 3 * x3 + x4],
    ])  # fmt: skip


def f_paper_II(t, y):
    x1, x2, x3, x4 = y[:, 0]
    return np.array([[x1**2 - x2], [x2 + x3**2 - x4**3], [x2**2 + x3**2 + x4**2], [x3 + x4]])


def f_sum(*fns):
    def fn(t, y):
        return sum(f(t, y) for f in fns)

    return fn


_R = np.random.default_rng(11)
G21 = _R.normal(size=(N, 2, 1))
G32 = _R.normal(size=(N, 3, 2))
B42 = _R.normal(size=(N, 2))


def _cases():
    """(id, (n, m), uncertainty, numpy formula)."""
    c = [
        ("bias-scalar", (1, 1), U.Bias(0.7), f_bias(0.7, 1)),
        ("bias-per-agent", (1, 1), U.Bias([0.1, -0.2, 0.3, 0.4]), f_bias([0.1, -0.2, 0.3, 0.4], 1)),
        ("sinusoid", (1, 1), U.Sinusoid([1.0, 2.0, -3.0, 4.0], 5.0, [0.0, 0.1, 0.2, 0.3]),
         f_sine([1.0, 2.0, -3.0, 4.0], 5.0, [0.0, 0.1, 0.2, 0.3], 1)),
        ("linear-scalar", (1, 1), U.Linear(0.8), f_linear(0.8, 1)),
        ("linear-per-agent", (1, 1), U.Linear([0.5, -1.0, 2.0, 0.3]),
         f_linear([0.5, -1.0, 2.0, 0.3], 1)),
        ("quadratic", (1, 1), U.quadratic(), f_coupling(0.2, "square", False, 1)),
        ("paper_I", (1, 1), U.PaperI(), f_paper_I),
        ("paper_II", (1, 1), U.PaperII(), f_paper_II),
        ("sum-scalar", (1, 1),
         U.Bias(0.2) + U.Sinusoid(1.0, 3.0) + U.quadratic(0.1) + U.Linear(-0.5),
         f_sum(f_bias(0.2, 1), f_sine(1.0, 3.0, 0.0, 1), f_coupling(0.1, "square", False, 1),
               f_linear(-0.5, 1))),
        ("sum-paper_II", (1, 1), U.PaperII() + U.Coupling(0.3, "tanh", relative=True),
         f_sum(f_paper_II, f_coupling(0.3, "tanh", True, 1))),
        ("bias-Nn", (2, 1), U.Bias(B42), f_bias(B42, 2)),
        ("bias-per-agent-n2", (2, 1), U.Bias([1.0, 2.0, 3.0, 4.0]),
         f_bias([1.0, 2.0, 3.0, 4.0], 2)),
        ("sinusoid-Nn", (2, 1), U.Sinusoid(B42, 2.0, 0.5), f_sine(B42, 2.0, 0.5, 2)),
        ("linear-Nnm", (2, 1), U.Linear(G21), f_linear(G21, 2)),
        ("coupling-nm-n2", (2, 1), U.Coupling([[0.4], [-0.3]], "sin", relative=True),
         f_coupling([[0.4], [-0.3]], "sin", True, 2)),
        ("linear-Nnm-m2", (3, 2), U.Linear(G32), f_linear(G32, 3)),
        ("coupling-Nnm-m2", (3, 2), U.Coupling(G32, "square", relative=True),
         f_coupling(G32, "square", True, 3)),
        ("sum-m2", (3, 2), U.Bias(0.3) + U.Coupling(G32, "tanh") + U.Sinusoid(0.5, 1.0, 0.2),
         f_sum(f_bias(0.3, 3), f_coupling(G32, "tanh", False, 3), f_sine(0.5, 1.0, 0.2, 3))),
    ]  # fmt: skip
    gains = [0.3, -0.2, 0.5, 0.1]
    for act in ("identity", "square", "tanh", "sin"):
        for rel in (False, True):
            c.append((f"coupling-{act}-{'rel' if rel else 'abs'}", (1, 1),
                      U.Coupling(gains, act, relative=rel), f_coupling(gains, act, rel, 1)))
    return c


CASES = _cases()
IDS = [c[0] for c in CASES]


# ---------------------------------------------------------------------------------------------
# Calling the kernel's ``uncertainty`` directly
# ---------------------------------------------------------------------------------------------


def term_table(unc, n, m):
    """The integrator's term table (code, row offset in Q, activation, relative) and its rows."""
    terms = unc.terms(N, n, m)
    table = np.zeros((len(terms), 4), dtype=np.int64)
    row = 0
    for k, t in enumerate(terms):
        table[k] = (t.code, row, t.act, t.relative)
        row += t.size
    return table, row


def kernel_delta(unc, n, m, ts, Y, Q=None, build=None, graph=GRAPH):
    """Delta (B, N, n) from the integrator's ``uncertainty`` for outputs Y (B, N, m) at ts (B,).

    Called with b0 = 0 and the copy count B as the last range argument, which means the same
    whether the kernel takes (b0, b1) or (b0, nb).
    """
    build = _build.compiled if build is None else build
    B = Y.shape[0]
    table, rows = term_table(unc, n, m)
    if Q is None:
        q = unc.sample(np.random.default_rng(0), N, n, m)
        Q = np.repeat(q[:, None], B, axis=1)
    assert Q.shape == (rows, B)
    Yk = np.ascontiguousarray(Y.reshape(B, N * m).T)
    D = np.full((N * n, B), np.nan)
    dims = np.array([N, n, m, 0, graph.num_links, 1], dtype=np.int64)
    build.uncertainty(
        np.array(ts, dtype=float), Yk, D, 0, np.ascontiguousarray(Q, dtype=float), table, dims,
        graph.indptr.copy(), graph.src.copy(), graph.weight.copy(), 0, B, None,
    )  # fmt: skip
    return D.T.reshape(B, N, n)


@pytest.mark.parametrize(("name", "nm", "unc", "fn"), CASES, ids=IDS)
def test_compiled_kernel_matches_numpy_formula(name, nm, unc, fn):
    n, m = nm
    rng = np.random.default_rng(3)
    B = 64
    Y = rng.uniform(-3, 3, (B, N, m))
    ts = rng.uniform(0, 10, B)
    got = kernel_delta(unc, n, m, ts, Y)
    want = np.stack([fn(ts[b], Y[b]) for b in range(B)])
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)


def test_plain_build_of_kernel_agrees_with_compiled():
    rng = np.random.default_rng(4)
    unc = U.Bias(0.3) + U.Coupling(G32, "tanh", relative=True) + U.Linear(G32)
    Y = rng.uniform(-3, 3, (8, N, 2))
    ts = rng.uniform(0, 10, 8)
    np.testing.assert_allclose(
        kernel_delta(unc, 3, 2, ts, Y, build=_build.pure), kernel_delta(unc, 3, 2, ts, Y),
        rtol=0, atol=1e-14,
    )  # fmt: skip


def test_graph_makes_transposition_and_weights_visible():
    # A kernel summing over out-neighbours, or ignoring weights, would be caught by the cases.
    rng = np.random.default_rng(5)
    Y = rng.uniform(-3, 3, (16, N, 1))
    ts = np.zeros(16)
    got = kernel_delta(U.Coupling(1.0, "identity"), 1, 1, ts, Y)
    wrong_t = np.stack([f_coupling(1.0, "identity", False, 1, ADJ.T)(0, y) for y in Y])
    wrong_w = np.stack([f_coupling(1.0, "identity", False, 1, (ADJ > 0) * 1.0)(0, y) for y in Y])
    assert np.abs(got - wrong_t).max() > 0.1
    assert np.abs(got - wrong_w).max() > 0.1


# ---------------------------------------------------------------------------------------------
# Full integration: built-in term (compiled) vs Callback of the numpy formula (plain Python)
# ---------------------------------------------------------------------------------------------


def _x0(n, seed=1):
    return np.random.default_rng(seed).uniform(-2, 2, (N, n))


def _run(unc, nm, t_final=0.05, x0=None):
    net = navenv.Network(models=MODELS[nm], graph=GRAPH, algorithm=Consensus(), uncertainty=unc)
    x0 = _x0(nm[0]) if x0 is None else x0
    return navenv.simulate(net, T.Periodic(0.01), x0, t_final)


@pytest.mark.parametrize(("name", "nm", "unc", "fn"), CASES, ids=IDS)
def test_simulation_matches_callback_of_numpy_formula(name, nm, unc, fn):
    compiled = _run(unc, nm)
    plain = _run(U.Callback(fn), nm)
    assert not compiled.diverged and len(compiled.t) == 51
    assert compiled.broadcasts == plain.broadcasts
    np.testing.assert_array_equal(compiled.navigator.x, plain.navigator.x)
    np.testing.assert_allclose(compiled.real.x, plain.real.x, rtol=0, atol=1e-12)
    for key in ("xhat", "zeta", "eta"):
        np.testing.assert_allclose(compiled.dob[key], plain.dob[key], rtol=0, atol=1e-11)
    # The uncertainty acted: the real plant left its navigator (except where Delta is tiny).
    assert np.abs(compiled.real.x - compiled.navigator.x).max() > 1e-6


def test_callback_comparison_detects_a_small_error():
    # The 1e-12 agreement is meaningful: a 1e-6 relative change of the formula is visible.
    fn = f_coupling(0.2, "square", False, 1)
    base = _run(U.quadratic(), (1, 1))
    off = _run(U.Callback(lambda t, y: fn(t, y) * (1 + 1e-6)), (1, 1))
    assert np.abs(base.real.x - off.real.x).max() > 1e-11


def test_callback_inside_a_sum_adds_to_builtin_terms():
    fn = f_coupling(0.3, "tanh", True, 1)
    both = _run(U.Bias(0.5) + U.Callback(fn), (1, 1))
    plain = _run(U.Callback(f_sum(f_bias(0.5, 1), fn)), (1, 1))
    np.testing.assert_allclose(both.real.x, plain.real.x, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Lipschitz constants and bias bounds
# ---------------------------------------------------------------------------------------------


def _pairs(rng, B, N_, m, rho):
    """Random pairs in the box: uniform ones, and close pairs at corners (where slopes peak)."""
    y1 = rng.uniform(-rho, rho, (B, N_, m))
    y2 = rng.uniform(-rho, rho, (B, N_, m))
    k = B // 2
    corner = rho * rng.choice([-1.0, 1.0], (k, N_, m))
    y1[:k] = corner
    y2[:k] = np.clip(corner - 1e-4 * rng.choice([-1.0, 1.0], (k, N_, m)), -rho, rho)
    return y1, y2


def _max_ratio(unc, n, m, rho, graph=GRAPH, B=4000, seed=0):
    rng = np.random.default_rng(seed)
    y1, y2 = _pairs(rng, B, graph.num_nodes, m, rho)
    ts = rng.uniform(0, 10, B)
    d1 = kernel_delta(unc, n, m, ts, y1, graph=graph)
    d2 = kernel_delta(unc, n, m, ts, y2, graph=graph)
    num = np.abs(d1 - d2).max(axis=(1, 2))
    den = np.abs(y1 - y2).max(axis=(1, 2))
    keep = den > 0  # a clipped corner pair may coincide
    return float((num[keep] / den[keep]).max()), float(num.max())


@pytest.mark.parametrize(("name", "nm", "unc", "fn"), CASES, ids=IDS)
@pytest.mark.parametrize("rho", [1.0, 5.0])
def test_lipschitz_constant_bounds_random_pairs(name, nm, unc, fn, rho):
    n, m = nm
    L = unc.lipschitz(rho, GRAPH, m)
    if math.isinf(L):
        assert name == "paper_I"
        return
    ratio, _ = _max_ratio(unc, n, m, rho)
    assert ratio <= L * (1 + 1e-9) + 1e-12, (ratio, L)


@pytest.mark.parametrize(("unc", "graph", "nm", "rho", "expected"), [
    (U.quadratic(), line(4), (1, 1), 5.0, 4.0),  # 0.2 * 2 rho * degree 2
    (U.PaperII(), line(4), (1, 1), 5.0, 86.0),  # Delta_2: 1 + 2 rho + 3 rho^2
    (U.Coupling(0.5, "identity", relative=True), line(4), (1, 1), 3.0, 2.0),  # 0.5 * 2 * deg 2
    (U.Linear(G32), GRAPH, (3, 2), 2.0, float(np.abs(G32).sum(-1).max())),
], ids=["quadratic", "paper_II", "spring", "linear"])  # fmt: skip
def test_lipschitz_constant_is_tight(unc, graph, nm, rho, expected):
    L = unc.lipschitz(rho, graph, nm[1])
    assert L == pytest.approx(expected)
    ratio, _ = _max_ratio(unc, *nm, rho, graph=graph, B=20000)
    assert L / 3 <= ratio <= L * (1 + 1e-9)


def test_paper_II_lipschitz_is_86_at_rho_5_and_network_reports_it():
    assert U.PaperII().lipschitz(5.0, line(4)) == 86.0
    net = navenv.scenarios.paper("paper_II")
    assert net.lipschitz(5.0) == 86.0
    assert net.lipschitz(1.0) == pytest.approx(6.0)  # max(3, 6, 6, 2)


def test_paper_I_has_no_lipschitz_constant():
    assert math.isinf(U.PaperI().lipschitz(5.0, line(4)))
    assert math.isinf(navenv.scenarios.paper("paper_I").lipschitz(0.1))
    # sign(x4)|x4|^0.3 is not Lipschitz at 0: the difference quotient blows up there.
    y1 = np.zeros((1, N, 1))
    y2 = y1.copy()
    y2[0, 3, 0] = 1e-12
    d = kernel_delta(U.PaperI(), 1, 1, [0.0], y1) - kernel_delta(U.PaperI(), 1, 1, [0.0], y2)
    assert np.abs(d).max() / 1e-12 > 1e6


def test_sum_lipschitz_and_bias_are_sums():
    a, b = U.quadratic(0.3), U.Linear(2.0)
    s = a + b + U.Bias(-1.5)
    assert s.lipschitz(2.0, GRAPH) == pytest.approx(a.lipschitz(2.0, GRAPH) + 2.0)
    assert s.bias_bound() == 1.5
    assert U.Zero().lipschitz(3.0, GRAPH) == 0.0 and U.Zero().bias_bound() == 0.0


def _sup_at_zero(unc, n, m, t_final=10.0):
    ts = np.arange(0.0, t_final, 1e-3)
    return float(np.abs(kernel_delta(unc, n, m, ts, np.zeros((ts.size, N, m)))).max())


@pytest.mark.parametrize(("name", "nm", "unc", "fn"), CASES, ids=IDS)
def test_bias_bound_is_sup_of_delta_at_zero(name, nm, unc, fn):
    bb = unc.bias_bound()
    sup = _sup_at_zero(unc, *nm)
    if isinstance(unc, U.Sum):
        assert sup <= bb + 1e-12
    else:
        assert sup == pytest.approx(bb, rel=1e-4, abs=1e-15)


def test_bias_bound_of_aligned_sum_is_attained():
    unc = U.Bias(1.0) + U.Sinusoid(2.0, 1.0)  # 1 + 2 sin(t) peaks at 3
    assert unc.bias_bound() == 3.0
    assert _sup_at_zero(unc, 1, 1) == pytest.approx(3.0, rel=1e-6)


# ---------------------------------------------------------------------------------------------
# Families: Uniform parameters
# ---------------------------------------------------------------------------------------------


def test_uniform_validation():
    with pytest.raises(InvalidArgumentError, match="low <= high"):
        U.Uniform(2.0, 1.0)
    with pytest.raises(InvalidArgumentError, match="finite"):
        U.Uniform(0.0, math.nan)
    with pytest.raises(InvalidArgumentError, match="finite"):
        U.Uniform(-math.inf, 0.0)
    assert U.Uniform(-3.0, 1.0).abs_max == 3.0


FAMILIES = [
    ("bias", U.Bias(U.Uniform(-1.0, 2.0)), (2, 1), [(-1.0, 2.0)]),
    ("sinusoid", U.Sinusoid(U.Uniform(10.0, 11.0), U.Uniform(1.0, 2.0), U.Uniform(-3.0, -2.0)),
     (2, 1), [(10.0, 11.0), (1.0, 2.0), (-3.0, -2.0)]),
    ("linear", U.Linear(U.Uniform(-0.5, 0.5)), (3, 2), [(-0.5, 0.5)]),
    ("coupling", U.Coupling(U.Uniform(0.1, 0.2), "square"), (3, 2), [(0.1, 0.2)]),
]  # fmt: skip


@pytest.mark.parametrize(("name", "unc", "nm", "ranges"), FAMILIES, ids=[f[0] for f in FAMILIES])
def test_uniform_sample_is_seeded_and_inside_its_range(name, unc, nm, ranges):
    n, m = nm
    assert unc.is_random
    a = unc.sample(np.random.default_rng(7), N, n, m)
    b = unc.sample(np.random.default_rng(7), N, n, m)
    c = unc.sample(np.random.default_rng(8), N, n, m)
    size = sum(t.size for t in unc.terms(N, n, m))
    assert a.shape == (size,) and a.dtype == np.float64
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # Interleaved parameters (the sinusoid's (a, w, phi) per component) land in their ranges.
    per = a.reshape(-1, len(ranges))
    for k, (lo, hi) in enumerate(ranges):
        assert np.all((per[:, k] >= lo) & (per[:, k] <= hi))
        assert np.unique(per[:, k]).size == per.shape[0]  # drawn per agent and component


def test_uniform_draws_are_what_the_kernel_uses():
    # Decode the sampled parameters with the documented layout and evaluate the formula.
    rng = np.random.default_rng(9)
    B = 16
    unc = U.Sinusoid(U.Uniform(10.0, 11.0), U.Uniform(1.0, 2.0), U.Uniform(-3.0, -2.0))
    q = np.stack([unc.sample(rng, N, 2, 1) for _ in range(B)], axis=1)
    ts = rng.uniform(0, 5, B)
    got = kernel_delta(unc, 2, 1, ts, np.zeros((B, N, 1)), Q=q)
    for b in range(B):
        a, w, ph = np.moveaxis(q[:, b].reshape(N, 2, 3), -1, 0)
        want = f_sine(a, w, ph, 2)(ts[b], np.zeros((N, 1)))
        np.testing.assert_allclose(got[b], want, rtol=1e-14, atol=1e-14)
    unc = U.Coupling(U.Uniform(-1.0, 1.0), "tanh", relative=True)
    q = np.stack([unc.sample(rng, N, 3, 2) for _ in range(B)], axis=1)
    Y = rng.uniform(-2, 2, (B, N, 2))
    got = kernel_delta(unc, 3, 2, ts, Y, Q=q)
    for b in range(B):
        G = q[:, b].reshape(N, 3, 2)
        np.testing.assert_allclose(got[b], f_coupling(G, "tanh", True, 3)(ts[b], Y[b]),
                                   rtol=1e-13, atol=1e-14)


def test_fixed_parameters_do_not_depend_on_the_generator():
    unc = U.Linear(G21)
    assert not unc.is_random and not (U.Bias(1.0) + U.quadratic()).is_random
    assert (U.Bias(1.0) + U.Linear(U.Uniform(0, 1))).is_random
    np.testing.assert_array_equal(unc.sample(np.random.default_rng(1), N, 2, 1),
                                  unc.sample(np.random.default_rng(2), N, 2, 1))


def test_uniform_lipschitz_and_bias_use_the_largest_magnitude():
    assert U.Linear(U.Uniform(-3.0, 1.0)).lipschitz(1.0, GRAPH, m=2) == 6.0
    assert U.Bias(U.Uniform(-3.0, 1.0)).bias_bound() == 3.0
    assert U.Sinusoid(U.Uniform(0.5, 2.0), 1.0).bias_bound() == 2.0
    c = U.Coupling(U.Uniform(-0.1, 0.4), "tanh")
    assert c.lipschitz(2.0, GRAPH) == pytest.approx(0.4 * GRAPH.in_degree.max())


def test_simulate_is_deterministic_per_seed():
    net = navenv.Network(models=AgentModel.scalar(), graph=line(4),
                         uncertainty=U.Bias(U.Uniform(-1, 1)) + U.Coupling(U.Uniform(0, 0.3)))
    x0 = [1.0, -2.0, 0.5, 3.0]
    a = navenv.simulate(net, T.Event(0.3), x0, 0.5, seed=3)
    b = navenv.simulate(net, T.Event(0.3), x0, 0.5, seed=3)
    c = navenv.simulate(net, T.Event(0.3), x0, 0.5, seed=4)
    np.testing.assert_array_equal(a.real.x, b.real.x)
    assert np.abs(a.real.x - c.real.x).max() > 1e-3
    # The navigators never see the uncertainty (decoupling).
    np.testing.assert_array_equal(a.navigator.x, c.navigator.x)
    assert a.broadcasts == c.broadcasts


# ---------------------------------------------------------------------------------------------
# Registry and construction errors
# ---------------------------------------------------------------------------------------------


def test_registered_names():
    assert {"zero", "quadratic", "paper_I", "paper_II"} <= set(U.uncertainty_names())
    assert isinstance(U.make_uncertainty("zero"), U.Zero)
    q = U.make_uncertainty("quadratic")
    assert isinstance(q, U.Coupling) and q.activation == "square" and not q.relative
    assert float(q.gain) == 0.2
    assert isinstance(U.make_uncertainty("paper_I"), U.PaperI)
    assert isinstance(U.make_uncertainty("paper_II"), U.PaperII)
    assert isinstance(U.make_uncertainty(None), U.Zero)
    b = U.Bias(1.0)
    assert U.make_uncertainty(b) is b
    cb = U.make_uncertainty(f_paper_II)
    assert isinstance(cb, U.Callback) and cb.fn is f_paper_II


def test_unknown_name_lists_registered_names():
    with pytest.raises(UnknownNameError, match=r"'cubic'.*paper_I.*quadratic") as exc:
        U.make_uncertainty("cubic")
    assert isinstance(exc.value, ValueError)
    with pytest.raises(ArgumentTypeError, match="registered name"):
        U.make_uncertainty(3.5)
    with pytest.raises(UnknownNameError):
        navenv.Network(models=AgentModel.scalar(), graph=line(4), uncertainty="cubic")


@pytest.fixture
def registry(monkeypatch):
    monkeypatch.setattr(U, "_REGISTRY", dict(U._REGISTRY))


def test_register_uncertainty(registry):
    U.register_uncertainty("half_bias", lambda: U.Bias(0.5))
    assert "half_bias" in U.uncertainty_names()
    assert isinstance(U.make_uncertainty("half_bias"), U.Bias)
    net = navenv.Network(models=AgentModel.scalar(), graph=line(4), uncertainty="half_bias")
    assert net.uncertainty.bias_bound() == 0.5
    with pytest.raises(ArgumentTypeError, match="name"):
        U.register_uncertainty("", lambda: U.Zero())
    with pytest.raises(ArgumentTypeError, match="name"):
        U.register_uncertainty(3, lambda: U.Zero())
    with pytest.raises(ArgumentTypeError, match="factory"):
        U.register_uncertainty("x", U.Zero())
    with pytest.raises(InvalidArgumentError, match="overwrite=True"):
        U.register_uncertainty("quadratic", lambda: U.Zero())  # a built-in name
    U.register_uncertainty("half_bias", lambda: U.Bias(0.25), overwrite=True)
    assert U.make_uncertainty("half_bias").bias_bound() == 0.25


def test_registered_factory_must_return_an_uncertainty(registry):
    U.register_uncertainty("broken", lambda: 42)
    with pytest.raises(NavenvError, match="broken"):
        U.make_uncertainty("broken")


def test_parameter_validation():
    for bad in (True, "0.2", None):
        with pytest.raises(ArgumentTypeError, match="value"):
            U.Bias(bad)
    with pytest.raises(InvalidArgumentError, match=r"amplitude.*finite"):
        U.Sinusoid(math.nan, 1.0)
    with pytest.raises(InvalidArgumentError, match=r"frequency.*finite"):
        U.Sinusoid(1.0, [1.0, math.inf])
    with pytest.raises(ArgumentTypeError, match="gain"):
        U.Linear("big")
    with pytest.raises(UnknownNameError, match=r"'relu'.*identity.*sin.*square.*tanh"):
        U.Coupling(1.0, "relu")
    with pytest.raises(ArgumentTypeError, match="Uncertainty"):
        U.Sum(U.Bias(1.0), 3.0)
    with pytest.raises(InvalidArgumentError, match="at most one Callback"):
        U.Callback(f_paper_I) + U.Callback(f_paper_II)
    with pytest.raises(ArgumentTypeError, match="callable"):
        U.Callback(3.0)
    with pytest.raises(TypeError):
        U.Bias(1.0) + 2.0
    s = U.Bias(1.0) + (U.Linear(1.0) + U.quadratic())
    assert len(s.parts) == 3  # sums are flattened


def test_paper_terms_need_the_papers_dimensions():
    with pytest.raises(InvalidArgumentError, match="N=4, n=m=1"):
        navenv.Network(models=AgentModel.scalar(), graph=line(3), uncertainty="paper_I")
    with pytest.raises(InvalidArgumentError, match="PaperII"):
        navenv.Network(models=AgentModel.double_integrator(), graph=line(4),
                       uncertainty=U.Bias(1.0) + U.PaperII())


def test_bias_of_wrong_shape_is_rejected_when_the_network_is_built():
    with pytest.raises(ShapeError, match=r"value: shape \(3,\) does not broadcast to \(4, 1\)"):
        navenv.Network(models=AgentModel.scalar(), graph=line(4), uncertainty=U.Bias([1, 2, 3]))


# ---------------------------------------------------------------------------------------------
# Callback errors
# ---------------------------------------------------------------------------------------------


def _paper_with(fn, model=None):
    return navenv.Network(models=model or AgentModel.scalar(), graph=line(4),
                          uncertainty=U.Callback(fn))


def test_callback_wrong_shape_names_shape_and_time():
    net = _paper_with(lambda t, y: np.zeros((4, 2)))
    with pytest.raises(UncertaintyError, match=r"shape \(4, 2\) at t=0\.0; expected \(4, 1\)"):
        navenv.simulate(net, T.Never(), np.ones(4), 0.01)


def test_callback_flat_output_of_the_right_size_is_accepted():
    flat = navenv.simulate(_paper_with(lambda t, y: 0.5 * y[:, 0]), T.Never(), np.ones(4), 0.02)
    col = navenv.simulate(_paper_with(lambda t, y: 0.5 * y), T.Never(), np.ones(4), 0.02)
    np.testing.assert_array_equal(flat.real.x, col.real.x)


def test_callback_transposed_output_is_rejected():
    net = _paper_with(lambda t, y: np.zeros((2, 4)), model=AgentModel.double_integrator())
    with pytest.raises(UncertaintyError, match=r"shape \(2, 4\)"):
        navenv.simulate(net, T.Never(), np.ones((4, 2)), 0.01)


def test_callback_nan_names_the_time():
    def fn(t, y):
        return np.full((4, 1), np.nan if t >= 0.02 else 0.1)

    with pytest.raises(UncertaintyError, match=r"non-finite values at t=0\.02"):
        navenv.simulate(_paper_with(fn), T.Never(), np.ones(4), 0.05)


def test_callback_receives_real_outputs_as_agents_by_outputs():
    seen = []

    def fn(t, y):
        seen.append((t, y.copy()))
        return np.zeros((4, 3))

    model = MODELS[(3, 2)]
    net = navenv.Network(models=model, graph=GRAPH, uncertainty=U.Callback(fn))
    x0 = _x0(3)
    navenv.simulate(net, T.Never(), x0, 0.001)
    t, y = seen[0]
    assert t == 0.0 and y.shape == (4, 2)
    np.testing.assert_allclose(y, x0 @ model.C.T, rtol=1e-14)
    assert sorted({round(s[0], 12) for s in seen}) == [0.0, 0.0005, 0.001]  # RK4 stages


def test_one_callback_can_serve_two_networks():
    cb = U.Callback(lambda t, y: 0.1 * y)
    small = navenv.Network(models=AgentModel.scalar(), graph=line(3), uncertainty=cb)
    big = navenv.Network(models=AgentModel.scalar(), graph=line(4), uncertainty=cb)
    shared = [navenv.simulate(big, T.Never(), np.ones(4), 0.01),
              navenv.simulate(small, T.Never(), np.ones(3), 0.01),
              navenv.simulate(big, T.Never(), np.ones(4), 0.01)]  # fmt: skip
    # Each run equals the run with a callback of its own (nothing of one network stays behind).
    for traj, n in zip(shared, (4, 3, 4), strict=True):
        own = navenv.Network(models=AgentModel.scalar(), graph=line(n),
                             uncertainty=U.Callback(lambda t, y: 0.1 * y))  # fmt: skip
        ref = navenv.simulate(own, T.Never(), np.ones(n), 0.01)
        np.testing.assert_array_equal(traj.real.y, ref.real.y)
    np.testing.assert_array_equal(shared[0].real.y, shared[2].real.y)
