"""Self-checks of the independent reference oracle in ``tests/reference.py``.

The oracle is checked against closed forms (piecewise-linear navigator, matrix exponential,
discrete periodic maps) and against the paper's claims (average preservation, decoupling,
real-navigator tracking that improves with omega). Paper scenario: line graph 1-2-3-4, x0 drawn
uniform on [-5, 5] with a fixed seed, t_final = 10.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

try:
    import reference as ref
except ModuleNotFoundError:  # pragma: no cover - depends on pytest's import mode
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import reference as ref

SEED = 2024
T_FINAL = 10.0
ADJ = ref.line_graph(4)
LAP = ref.laplacian(ADJ)
X0 = np.random.default_rng(SEED).uniform(-5.0, 5.0, 4)

UNCERTAINTIES = {
    "zero": ref.zero,
    "quadratic": ref.quadratic(ADJ),
    "paper_I": ref.paper_I,
    "paper_II": ref.paper_II,
}


@functools.cache
def run(
    trigger: tuple,
    uncertainty: str = "quadratic",
    omega: float = 30.0,
    consensus_form: str = "own",
    t_final: float = T_FINAL,
    method: str = "RK45",
) -> dict:
    return ref.reference_simulate(
        ADJ,
        X0,
        t_final=t_final,
        omega=omega,
        uncertainty=UNCERTAINTIES[uncertainty],
        consensus_form=consensus_form,
        trigger=trigger,
        method=method,
    )


def times_and_agents(broadcasts: list) -> tuple[np.ndarray, list[int]]:
    return np.array([b[0] for b in broadcasts]), [b[1] for b in broadcasts]


def assert_same_broadcasts(got: list, expected: list, tol: float) -> None:
    t_got, a_got = times_and_agents(got)
    t_exp, a_exp = times_and_agents(expected)
    assert a_got == a_exp, "broadcasting agents differ"
    np.testing.assert_allclose(t_got, t_exp, rtol=0, atol=tol)


def real_nav_error(res: dict) -> float:
    return float(np.max(np.abs(res["real"] - res["navigator"])))


# ------------------------------------------------------------------ closed forms


def test_closed_form_float_matches_exact_rational() -> None:
    for eps in (0.4, 0.2):
        exact = ref.closed_form_event_times(ADJ, X0, eps, T_FINAL, exact=True)
        approx = ref.closed_form_event_times(ADJ, X0, eps, T_FINAL)
        assert_same_broadcasts(approx, exact, 1e-11)
        assert exact[:4] == [(0.0, i) for i in range(4)]


@pytest.mark.parametrize("eps", [0.4, 0.2])
def test_event_times_match_closed_form(eps: float) -> None:
    res = run(("event", eps))
    expected = ref.closed_form_event_times(ADJ, X0, eps, T_FINAL, exact=True)
    assert len(res["broadcasts"]) == len(expected)
    assert_same_broadcasts(res["broadcasts"], expected, 1e-9)
    # (24): the gap never exceeds eps, and every broadcast after t = 0 happens at gap = eps
    gap = np.abs(res["navigator"] - res["held"])
    assert gap.max() <= eps + 1e-9
    for t_b, i, value in res["broadcast_values"][4:]:
        prev = [v for (tt, j, v) in res["broadcast_values"] if j == i and tt < t_b][-1]
        assert abs(abs(value - prev) - eps) < 1e-9


def test_event_times_dop853_short_horizon() -> None:
    res = run(("event", 0.4), uncertainty="zero", t_final=3.0, method="DOP853")
    expected = ref.closed_form_event_times(ADJ, X0, 0.4, 3.0, exact=True)
    assert_same_broadcasts(res["broadcasts"], expected, 1e-9)


def test_simultaneous_broadcasts() -> None:
    # mirror-symmetric x0 with |u_i| all equal: all four agents fire together every time
    x0 = np.array([2.0, -1.5, -1.5, 2.0])
    res = ref.reference_simulate(ADJ, x0, t_final=3.0, uncertainty=ref.zero, trigger=("event", 0.4))
    expected = ref.closed_form_event_times(ADJ, x0, 0.4, 3.0, exact=True)
    assert_same_broadcasts(res["broadcasts"], expected, 1e-9)
    t_b, agents = times_and_agents(res["broadcasts"])
    assert len(agents) % 4 == 0
    for k in range(0, len(agents), 4):
        assert agents[k : k + 4] == [0, 1, 2, 3]
        assert np.ptp(t_b[k : k + 4]) == 0.0


def test_centralized_matches_closed_form() -> None:
    res = run(("centralized", 0.2))
    expected = ref.closed_form_centralized_times(ADJ, X0, 0.2, T_FINAL)
    assert_same_broadcasts(res["broadcasts"], expected, 1e-9)
    # the rule is enforced between broadcasts
    xs, held = res["navigator"], res["held"]
    gap = np.linalg.norm(held - xs, axis=1)
    thr = 0.2 * np.linalg.norm(xs @ LAP.T, axis=1) / np.linalg.norm(LAP, 2)
    assert np.all(gap <= thr + 1e-9)


def test_periodic_own_form_is_the_euler_map() -> None:
    period = 0.5
    res = run(("periodic", period))
    rounds = 20  # k T for k = 0..19; the instant t_final itself is not a broadcast
    expected = [(k * period, i) for k in range(rounds) for i in range(4)]
    assert_same_broadcasts(res["broadcasts"], expected, 0.0)
    step = np.eye(4) - period * LAP
    xs = X0.copy()
    for k in range(rounds + 1):
        idx = round(k * period / 1e-3)
        np.testing.assert_allclose(res["navigator"][idx], xs, rtol=0, atol=1e-10)
        xs = step @ xs


def test_periodic_ideal_form_closed_form() -> None:
    # x_s,i' = (A yhat)_i - d_i x_s,i with yhat held: exponential relaxation on each segment
    period = 0.5
    res = run(("periodic", period), uncertainty="zero", consensus_form="ideal", t_final=3.0)
    deg = np.diag(LAP)
    a_mat = np.diag(deg) - LAP
    xs = X0.copy()
    for k in range(7):
        idx = round(k * period / 1e-3)
        np.testing.assert_allclose(res["navigator"][idx], xs, rtol=0, atol=1e-10)
        decay = np.exp(-deg * period)
        xs = decay * xs + (1.0 - decay) * (a_mat @ xs) / deg


def test_ideal_model_matches_expm() -> None:
    res = run(("event", 0.4))
    for k in range(0, len(res["t"]), 250):
        t = res["t"][k]
        np.testing.assert_allclose(res["ideal"][k], expm(-LAP * t) @ X0, rtol=0, atol=1e-9)


# ------------------------------------------------------------------ other triggers


def test_decaying_and_state_reduce_to_fixed_eps() -> None:
    fixed = run(("event", 0.4), uncertainty="zero", t_final=4.0)
    decaying = run(("decaying", 0.4, 0.0, 1.0), uncertainty="zero", t_final=4.0)
    state = run(("state", 0.4, 0.0), uncertainty="zero", t_final=4.0)
    assert_same_broadcasts(decaying["broadcasts"], fixed["broadcasts"], 1e-12)
    assert_same_broadcasts(state["broadcasts"], fixed["broadcasts"], 1e-12)


def test_decaying_and_state_enforce_their_thresholds() -> None:
    decaying = run(("decaying", 0.05, 0.5, 0.5), uncertainty="zero", t_final=4.0)
    t = decaying["t"][:, None]
    gap = np.abs(decaying["navigator"] - decaying["held"])
    assert np.all(gap <= 0.05 + 0.5 * np.exp(-0.5 * t) + 1e-9)
    state = run(("state", 0.05, 0.2), uncertainty="zero", t_final=4.0)
    gap = np.abs(state["navigator"] - state["held"])
    thr = 0.05 + 0.2 * np.abs(state["held"] @ LAP.T)
    assert np.all(gap <= thr + 1e-9)


# ------------------------------------------------------------------ paper claims


@pytest.mark.parametrize(
    "trigger", [("event", 0.4), ("centralized", 0.2), ("periodic", 0.5)], ids=str
)
def test_navigator_average_preserved_own_form(trigger: tuple) -> None:
    nav = run(trigger)["navigator"]
    np.testing.assert_allclose(nav.mean(axis=1), X0.mean(), rtol=0, atol=1e-10)


def test_decoupling_navigator_independent_of_uncertainty() -> None:
    a = run(("event", 0.2), uncertainty="quadratic")
    b = run(("event", 0.2), uncertainty="paper_I")
    assert_same_broadcasts(a["broadcasts"], b["broadcasts"], 1e-9)
    np.testing.assert_allclose(a["navigator"], b["navigator"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(a["ideal"], b["ideal"], rtol=0, atol=1e-9)
    # but the real plants differ, and both stay finite
    assert np.max(np.abs(a["real"] - b["real"])) > 1e-3
    assert np.all(np.isfinite(b["real"]))


def test_zero_uncertainty_real_equals_navigator() -> None:
    res = run(("event", 0.4), uncertainty="zero")
    assert real_nav_error(res) < 1e-8


@pytest.mark.parametrize(
    "trigger", [("event", 0.4), ("centralized", 0.2), ("periodic", 0.5)], ids=str
)
def test_real_tracks_navigator_quadratic(trigger: tuple) -> None:
    err = real_nav_error(run(trigger, uncertainty="quadratic", omega=30.0))
    assert 1e-3 < err < 0.5


def test_error_decreases_with_omega() -> None:
    omegas = (10.0, 30.0, 100.0)
    errs = [real_nav_error(run(("event", 0.4), omega=w)) for w in omegas]
    assert errs[0] > errs[1] > errs[2]
    slope = np.log(errs[2] / errs[0]) / np.log(omegas[2] / omegas[0])
    assert -1.2 < slope < -0.5


def test_dob_scalar_form_filters_a_constant_disturbance() -> None:
    # Delta = c: with q = x0 - x + p, e = x - x_s obeys e' = omega q + c and
    # q' = -omega q - c - e, so e'' + omega e' + omega e = 0, e(0) = 0, e'(0) = c:
    # e(t) = c (e^{r1 t} - e^{r2 t}) / (r1 - r2), r1,2 the roots of s^2 + omega s + omega
    c, omega = 2.0, 30.0
    t = np.linspace(0.0, 2.0, 201)
    res = ref.reference_simulate(
        ADJ,
        X0,
        t_final=2.0,
        omega=omega,
        uncertainty=lambda _t, x: np.full(np.shape(x), c),
        trigger=("event", 0.4),
        t_eval=t,
    )
    disc = np.sqrt(omega * omega - 4.0 * omega)
    r1, r2 = (-omega + disc) / 2.0, (-omega - disc) / 2.0
    expected = c * (np.exp(r1 * t) - np.exp(r2 * t)) / (r1 - r2)
    err = res["real"] - res["navigator"]
    np.testing.assert_allclose(err, np.repeat(expected[:, None], 4, axis=1), rtol=0, atol=1e-9)


# ------------------------------------------------------------------ argument checks


@pytest.mark.parametrize(
    "trigger",
    [("event", 0.0), ("event", -1.0), ("periodic", 0.0), ("centralized", 0.0), ("bogus", 1.0)],
    ids=str,
)
def test_bad_triggers_raise(trigger: tuple) -> None:
    with pytest.raises(ValueError):
        ref.reference_simulate(ADJ, X0, t_final=1.0, uncertainty=ref.zero, trigger=trigger)


def test_bad_consensus_form_raises() -> None:
    with pytest.raises(ValueError):
        ref.reference_simulate(
            ADJ,
            X0,
            t_final=1.0,
            uncertainty=ref.zero,
            trigger=("event", 0.4),
            consensus_form="other",
        )
