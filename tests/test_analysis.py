"""Tests of navenv.analysis: L1 norms, condition (17), bound (19), RK4 step limits, DOB loop."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
import scipy.signal

from navenv.analysis import (
    RK4_REAL_STABILITY_LIMIT,
    BoundResult,
    dob_error_realization,
    dob_l1_norm,
    dob_loop_matrix,
    error_bound,
    max_stable_substep,
    rk4_stable_step,
    scalar_dob_l1_norm,
    stability_margin,
    state_space_l1_norm,
)
from navenv.errors import ArgumentTypeError, InvalidArgumentError, ShapeError
from navenv.model import AgentModel

SCALAR = AgentModel.scalar()
DOUBLE = AgentModel.double_integrator()


def _literal_closed_form(omega: float) -> float:
    """MODEL.md's formula as written: 2 (e^{-t*} - e^{-omega t*}) / (omega - 1)."""
    t_star = math.log(omega) / (omega - 1.0)
    return 2.0 * (math.exp(-t_star) - math.exp(-omega * t_star)) / (omega - 1.0)


def _rk4_amp(z: complex) -> float:
    return abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


def _match_multisets(actual, expected, tol: float) -> None:
    """Every expected eigenvalue is matched by a distinct actual one within ``tol`` (relative)."""
    actual = list(np.asarray(actual, dtype=complex))
    expected = list(np.asarray(expected, dtype=complex))
    assert len(actual) == len(expected), (actual, expected)
    for e in expected:
        dist = [abs(a - e) for a in actual]
        i = int(np.argmin(dist))
        assert dist[i] <= tol * max(1.0, abs(e)), (e, actual)
        actual.pop(i)


# -- L1 norm ----------------------------------------------------------------------------------
@pytest.mark.parametrize("omega", [2.0, 10.0, 30.0, 100.0])
def test_numerical_l1_matches_closed_form_for_scalar_agent(omega):
    exact = scalar_dob_l1_norm(omega)
    assert dob_l1_norm(SCALAR, omega) == pytest.approx(exact, rel=1e-7)
    assert exact == pytest.approx(_literal_closed_form(omega), rel=1e-13)


def test_scalar_l1_value_at_omega_30():
    assert round(scalar_dob_l1_norm(30.0), 3) == 0.059
    assert round(dob_l1_norm(SCALAR, 30.0), 4) == 0.0593


def test_scalar_closed_form_limit_at_omega_1():
    assert scalar_dob_l1_norm(1.0) == pytest.approx(2.0 / math.e, rel=1e-15)
    for d in (1e-9, -1e-9):  # continuous at 1, slope -1/e
        assert scalar_dob_l1_norm(1.0 + d) == pytest.approx(2.0 / math.e - d / math.e, rel=1e-12)
    for d in (1e-4, -1e-4, 0.3):
        assert scalar_dob_l1_norm(1.0 + d) == pytest.approx(_literal_closed_form(1.0 + d), rel=1e-9)
    assert dob_l1_norm(SCALAR, 1.0) == pytest.approx(2.0 / math.e, rel=1e-7)


@pytest.mark.parametrize("rtol", [1e-2, 1e-4, 1e-10])
@pytest.mark.parametrize("omega", [0.3, 30.0, 1e4])
def test_rtol_holds_and_result_is_an_upper_estimate(rtol, omega):
    exact = scalar_dob_l1_norm(omega)
    value = dob_l1_norm(SCALAR, omega, rtol=rtol)
    assert exact * (1 - 1e-13) <= value <= exact * (1 + rtol)


def test_l1_decreases_with_omega_and_tends_to_zero():
    omegas = np.logspace(0, 4, 9)
    numeric = [dob_l1_norm(SCALAR, w) for w in omegas]
    closed = [scalar_dob_l1_norm(w) for w in omegas]
    assert all(np.diff(numeric) < 0)
    assert all(np.diff(closed) < 0)
    # Remark 4.2: the bound vanishes as omega grows, like 2 / omega.
    assert numeric[-1] < 3e-4
    assert scalar_dob_l1_norm(1e8) * 1e8 == pytest.approx(2.0, rel=1e-6)


def test_double_integrator_norm_finite_positive_and_decreasing():
    values = [dob_l1_norm(DOUBLE, w) for w in (3.0, 10.0, 30.0, 100.0, 300.0)]
    assert all(math.isfinite(v) and v > 0 for v in values)
    assert all(np.diff(values) < 0)
    assert values[-1] < 0.1 * values[0]


@pytest.mark.parametrize("omega", [2.0, 30.0])
def test_double_integrator_norm_matches_brute_force_impulse(omega):
    """Independent check: impulse responses from scipy.signal, trapezoid on a fine grid."""
    t = np.arange(0.0, 60.0, 2e-4)
    row_sum = 0.0  # m = 1: one row, a sum over the n = 2 columns of Hhat = C (sI - A_m)^-1
    for col in range(DOUBLE.n):
        e = np.zeros((DOUBLE.n, 1))
        e[col] = 1.0
        num, den = scipy.signal.ss2tf(DOUBLE.Am, e, DOUBLE.C, np.zeros((1, 1)))
        system = (np.polymul([1.0, 0.0], num[0]), np.polymul([1.0, omega], den))  # s/(s+w) Hhat
        _, h = scipy.signal.impulse(system, T=t)
        row_sum += np.trapezoid(np.abs(h), t)
    assert dob_l1_norm(DOUBLE, omega) == pytest.approx(row_sum, rel=1e-5)


def test_mimo_norm_is_max_over_rows_and_ignores_zero_entries():
    # A_m = diag(-1, -2), C = I: (I - F) Hhat is diagonal; the entry with pole a has L1 norm
    # scalar(omega / a) / a by time scaling.
    model = AgentModel(np.zeros((2, 2)), np.eye(2), np.eye(2), np.diag([-1.0, -2.0]))
    expected = max(scalar_dob_l1_norm(30.0), scalar_dob_l1_norm(15.0) / 2.0)
    assert dob_l1_norm(model, 30.0) == pytest.approx(expected, rel=1e-7)
    model = AgentModel(np.zeros((2, 2)), np.eye(2), np.eye(2), np.diag([-1.0, -0.1]))
    assert dob_l1_norm(model, 30.0) == pytest.approx(scalar_dob_l1_norm(300.0) / 0.1, rel=1e-7)


def test_state_space_l1_norm_of_an_oscillatory_system():
    # h(t) = e^{-t/2} cos(3t): many sign changes; compare with a fine trapezoid rule.
    A = np.array([[-0.5, 3.0], [-3.0, -0.5]])
    B = np.array([[1.0], [0.0]])
    C = np.array([[1.0, 0.0]])
    t = np.linspace(0.0, 80.0, 800_001)
    brute = np.trapezoid(np.abs(np.exp(-t / 2) * np.cos(3 * t)), t)
    assert state_space_l1_norm(A, B, C) == pytest.approx(brute, rel=1e-7)


@pytest.mark.parametrize("center", [1.0 + 0.5 / 60, 2.0 + 0.5 / 60, 1.3])
def test_close_pair_of_sign_changes_is_found(center):
    """h = u (u - u1)(u - u2), u = e^{-t}: two sign changes 0.015 apart. For the modes -1, -2,
    -3 the grid has cells of 1/60 on [0, 20]: the first two centers put both inside one cell
    (found by the hidden-crossing check), the third straddles a grid point."""
    t1, t2 = center - 0.0075, center + 0.0075
    u1, u2 = math.exp(-t1), math.exp(-t2)
    a = np.array([u1 * u2, -(u1 + u2), 1.0])  # h = sum_k a_k e^{-k t}
    A = np.diag([-1.0, -2.0, -3.0])
    B = np.ones((3, 1))
    C = a[None, :]

    def antiderivative(t: float) -> float:
        return float(sum(-a[k] * math.exp(-(k + 1) * t) / (k + 1) for k in range(3)))

    pts = [0.0, t1, t2]
    exact = sum(abs(antiderivative(b) - antiderivative(p)) for p, b in itertools.pairwise(pts))
    exact += abs(antiderivative(t2))  # F(inf) = 0
    middle_lobe = abs(antiderivative(t2) - antiderivative(t1))
    assert middle_lobe > 4e-9 * exact  # missing the pair would show at rtol = 1e-11
    assert state_space_l1_norm(A, B, C, rtol=1e-11) == pytest.approx(exact, rel=1e-10)


def test_dob_error_realization_shapes_and_dc_zero():
    A, B, C = dob_error_realization(DOUBLE, 30.0)
    assert A.shape == (3, 3) and B.shape == (3, 2) and C.shape == (1, 3)
    # (I - F)(0) = 0: the static gain -C A^-1 B vanishes.
    np.testing.assert_allclose(C @ np.linalg.solve(A, B), 0.0, atol=1e-14)
    _match_multisets(np.linalg.eigvals(A), [*np.linalg.eigvals(DOUBLE.Am), -30.0], 1e-10)


# -- condition (17) and bound (19) ------------------------------------------------------------
def test_stability_margin_sign():
    gain = dob_l1_norm(SCALAR, 30.0)
    ok = stability_margin([SCALAR] * 4, 30.0, 1.0)
    assert ok > 0
    assert ok == pytest.approx(1.0 - gain * (1.0 + 1.0))
    assert stability_margin([SCALAR] * 4, 30.0, 100.0) < 0
    assert stability_margin([SCALAR], 30.0, math.inf) == -math.inf


def test_stability_margin_uses_worst_agent():
    # The smallest omega has the largest L1 norm; ||L||_inf of the double integrator is 2.
    assert stability_margin([SCALAR, SCALAR], [10.0, 30.0], 1.0) == stability_margin(
        [SCALAR], 10.0, 1.0
    )
    mixed = stability_margin([SCALAR, DOUBLE], 30.0, 0.5)
    gain = max(dob_l1_norm(SCALAR, 30.0), dob_l1_norm(DOUBLE, 30.0))
    assert mixed == pytest.approx(1.0 - gain * (0.5 + 2.0))


def test_error_bound_finite_equals_formula():
    res = error_bound([SCALAR] * 4, 30.0, lipschitz=1.0, rho_y=5.0, f_max=5.0, b_delta=0.3)
    gain = dob_l1_norm(SCALAR, 30.0)
    assert res.finite and res.reason == ""
    assert res.value == pytest.approx(gain * (5.0 * 1.0 + 5.0 * 1.0 + 5.0 + 0.3))
    assert float(res) == res.value
    assert res.margin == pytest.approx(stability_margin([SCALAR] * 4, 30.0, 1.0))
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.value = 0.0  # type: ignore[misc]


def test_error_bound_b_delta_matters():
    # MODEL.md: Delta = 100 sin(30 t) has L_Delta = 0 but B_Delta = 100.
    without = error_bound([SCALAR], 30.0, lipschitz=0.0, rho_y=5.0, f_max=5.0, b_delta=0.0)
    with_b = error_bound([SCALAR], 30.0, lipschitz=0.0, rho_y=5.0, f_max=5.0, b_delta=100.0)
    assert with_b.value - without.value == pytest.approx(100.0 * dob_l1_norm(SCALAR, 30.0))


def test_error_bound_infinite_without_lipschitz_constant():
    res = error_bound([SCALAR], 30.0, lipschitz=math.inf, rho_y=5.0, f_max=5.0, b_delta=0.0)
    assert isinstance(res, BoundResult)
    assert res.value == math.inf and not res.finite and res.margin == -math.inf
    assert res.reason.startswith("no Lipschitz constant")


def test_error_bound_infinite_when_17_fails():
    res = error_bound([SCALAR], 30.0, lipschitz=100.0, rho_y=5.0, f_max=5.0, b_delta=0.0)
    assert res.value == math.inf and not res.finite
    assert res.margin < 0
    assert res.reason.startswith("(17) fails: margin = ")
    assert float(res) == math.inf


# -- RK4 ------------------------------------------------------------------------------------------
def test_rk4_real_limit():
    dt = rk4_stable_step(-1.0)
    assert dt == pytest.approx(2.7852935634, rel=1e-10)
    assert dt == pytest.approx(RK4_REAL_STABILITY_LIMIT, rel=1e-11)
    assert _rk4_amp(-dt) <= 1.0
    assert _rk4_amp(-dt * (1 + 1e-9)) > 1.0
    assert rk4_stable_step([-1.0, -30.0, -2.0]) == pytest.approx(dt / 30.0, rel=1e-11)


def test_rk4_complex_eigenvalues():
    # Near the imaginary axis the limit is about 2 sqrt(2), where the boundary meets the axis.
    assert rk4_stable_step([-1e-4 + 1j]) == pytest.approx(2.0 * math.sqrt(2.0), rel=1e-2)
    lam = -1.0 + 2.0j
    dt = rk4_stable_step([lam, np.conj(lam)])
    assert _rk4_amp(dt * lam) <= 1.0 < _rk4_amp(dt * lam * (1 + 1e-9))


def test_max_stable_substep_scalar():
    eig = np.linalg.eigvals(dob_loop_matrix(SCALAR, 30.0, reduced=True))
    fastest = float(np.abs(eig).max())
    assert fastest == pytest.approx((30.0 + math.sqrt(30.0**2 - 4 * 30.0)) / 2.0)
    dt = max_stable_substep(SCALAR, 30.0)
    assert dt == pytest.approx(RK4_REAL_STABILITY_LIMIT / fastest, rel=1e-10)
    assert RK4_REAL_STABILITY_LIMIT / 30.0 < dt < RK4_REAL_STABILITY_LIMIT / 28.0
    assert max_stable_substep(SCALAR, 300.0) < dt / 9


# -- DOB loop -------------------------------------------------------------------------------------
@pytest.mark.parametrize("omega", [10.0, 30.0, 100.0])
def test_scalar_loop_eigenvalues(omega):
    reduced = dob_loop_matrix(SCALAR, omega, reduced=True)
    assert reduced.shape == (3, 3)
    # eig(A_m) = -1 and the roots of (s + 1)(s + omega) - s = s^2 + omega s + omega.
    _match_multisets(np.linalg.eigvals(reduced), [-1.0, *np.roots([1.0, omega, omega])], 1e-9)
    assert np.all(np.linalg.eigvals(reduced).real < 0)  # Hurwitz
    full = dob_loop_matrix(SCALAR, omega)
    assert full.shape == (4, 4)
    _match_multisets(np.linalg.eigvals(full), [0.0, -1.0, *np.roots([1, omega, omega])], 1e-9)


@pytest.mark.parametrize("model", [SCALAR, DOUBLE], ids=["scalar", "double_integrator"])
@pytest.mark.parametrize("omega", [10.0, 30.0, 100.0])
def test_loop_eigenvalues_general(model, omega):
    n, m = model.n, model.m
    reduced = dob_loop_matrix(model, omega, reduced=True)
    assert reduced.shape == (3 * n, 3 * n)
    assert np.all(np.linalg.eigvals(reduced).real < 0)
    # roots of det(s^2 I + s (omega I - A) - omega A_m), minus -omega (n - m times)
    companion = np.block(
        [[np.zeros((n, n)), np.eye(n)], [omega * model.Am, -(omega * np.eye(n) - model.A)]]
    )
    expected = [*np.linalg.eigvals(model.Am), *np.real_if_close(model.zeros)]
    expected += list(np.linalg.eigvals(companion))
    actual = list(np.linalg.eigvals(reduced)) + [-omega] * (n - m)
    _match_multisets(actual, expected, 1e-7)
    full_eig = np.linalg.eigvals(dob_loop_matrix(model, omega))
    assert np.sum(np.abs(full_eig) < 1e-9 * omega) == m


@pytest.mark.parametrize("model", [SCALAR, DOUBLE], ids=["scalar", "double_integrator"])
def test_loop_transfer_matches_model_transfer_functions(model):
    """Disturbance d in x' = A x + B u + d: y = (I + G L)^-1 G d, G = (I - F) Hhat."""
    n, m = model.n, model.m
    omega = 30.0
    full = dob_loop_matrix(model, omega)
    size = full.shape[0]
    b_d = np.zeros((size, n))
    b_d[:n] = np.eye(n)
    c_y = np.zeros((m, size))
    c_y[:, :n] = model.C
    for s in (0.3j, 1.0 + 2.0j, 10.0j, 50.0):
        loop = c_y @ np.linalg.solve(s * np.eye(size) - full, b_d)
        G = s / (s + omega) * model.C @ np.linalg.inv(s * np.eye(n) - model.Am)
        expected = np.linalg.solve(np.eye(m) + G @ model.L, G)
        np.testing.assert_allclose(loop, expected, rtol=1e-9, atol=1e-12)


def test_loop_tracking_error_falls_like_one_over_omega():
    def gain(omega: float) -> float:
        full = dob_loop_matrix(SCALAR, omega)
        b_d = np.array([1.0, 0.0, 0.0, 0.0])
        c_y = np.array([1.0, 0.0, 0.0, 0.0])
        return float(abs(c_y @ np.linalg.solve(1j * np.eye(4) - full, b_d)))

    assert gain(10.0) / gain(100.0) == pytest.approx(10.0, rel=0.1)


# -- validation ---------------------------------------------------------------------------------
@pytest.mark.parametrize("omega", [0.0, -1.0, math.nan, math.inf])
def test_invalid_omega(omega):
    with pytest.raises(InvalidArgumentError, match="omega"):
        dob_l1_norm(SCALAR, omega)
    with pytest.raises(InvalidArgumentError, match="omega"):
        scalar_dob_l1_norm(omega)
    with pytest.raises(InvalidArgumentError, match="omega"):
        stability_margin([SCALAR], omega, 1.0)
    with pytest.raises(InvalidArgumentError, match="omega"):
        dob_loop_matrix(SCALAR, omega)
    with pytest.raises(InvalidArgumentError, match=r"omega\[1\]"):
        stability_margin([SCALAR, SCALAR], [30.0, omega], 1.0)


def test_wrong_types():
    with pytest.raises(ArgumentTypeError, match="omega"):
        dob_l1_norm(SCALAR, "30")
    with pytest.raises(ArgumentTypeError, match="omega"):
        dob_l1_norm(SCALAR, True)
    with pytest.raises(ArgumentTypeError, match="model"):
        dob_l1_norm(np.eye(1), 30.0)
    with pytest.raises(ArgumentTypeError, match="model"):
        max_stable_substep("scalar", 30.0)
    with pytest.raises(ArgumentTypeError, match=r"models\[1\]"):
        stability_margin([SCALAR, 3.0], 30.0, 1.0)
    with pytest.raises(ArgumentTypeError, match="models"):
        stability_margin(None, 30.0, 1.0)
    with pytest.raises(ArgumentTypeError, match="eigenvalues"):
        rk4_stable_step(["a"])


def test_invalid_values():
    with pytest.raises(InvalidArgumentError, match="models"):
        stability_margin([], 30.0, 1.0)
    with pytest.raises(ShapeError, match="one bandwidth per agent"):
        stability_margin([SCALAR] * 3, [30.0, 30.0], 1.0)
    with pytest.raises(InvalidArgumentError, match="lipschitz"):
        stability_margin([SCALAR], 30.0, -1.0)
    with pytest.raises(InvalidArgumentError, match="lipschitz"):
        stability_margin([SCALAR], 30.0, math.nan)
    with pytest.raises(InvalidArgumentError, match="rho_y"):
        error_bound([SCALAR], 30.0, lipschitz=1.0, rho_y=math.inf, f_max=1.0, b_delta=0.0)
    with pytest.raises(InvalidArgumentError, match="b_delta"):
        error_bound([SCALAR], 30.0, lipschitz=1.0, rho_y=1.0, f_max=1.0, b_delta=-1.0)
    with pytest.raises(InvalidArgumentError, match="rtol"):
        dob_l1_norm(SCALAR, 30.0, rtol=0.0)
    with pytest.raises(InvalidArgumentError, match="Hurwitz"):
        state_space_l1_norm([[0.0]], [[1.0]], [[1.0]])
    with pytest.raises(ShapeError, match="B"):
        state_space_l1_norm([[-1.0]], [[1.0], [1.0]], [[1.0]])


@pytest.mark.parametrize("bad", [[0.0], [-1.0, 0.5], [1j], []])
def test_rk4_rejects_non_hurwitz(bad):
    match = "at least one" if len(bad) == 0 else "non-negative real part.*no RK4 step is stable"
    with pytest.raises(InvalidArgumentError, match=match):
        rk4_stable_step(bad)


def test_single_model_is_one_agent():
    assert stability_margin(SCALAR, 30.0, 1.0) == stability_margin([SCALAR], 30.0, 1.0)
