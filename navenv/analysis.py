r"""Guarantees of MODEL.md section 6 and step-size limits of the integrator.

What this module computes, for agents given as :class:`~navenv.model.AgentModel`:

* the L1 norm :math:`\|(I - F)\hat H\|_{L_1}` of the disturbance observer's error map
  (:func:`dob_l1_norm`, :func:`state_space_l1_norm`; closed form for the scalar agent in
  :func:`scalar_dob_l1_norm`);
* the stability condition (17) as a margin (:func:`stability_margin`) and the bound (19) on the
  real-navigator error, with the offset :math:`B_\Delta` (:func:`error_bound`,
  :class:`BoundResult`);
* the linear loop of one agent's real plant and disturbance observer (:func:`dob_loop_matrix`)
  and the largest stable RK4 step for it (:func:`rk4_stable_step`, :func:`max_stable_substep`).

Everything is numpy/scipy; no function keeps state except a small cache of L1 norms keyed by
the (immutable, hashable) model, ``omega`` and ``rtol``.
"""

from __future__ import annotations

import itertools
import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.linalg
import scipy.optimize

from navenv.errors import ArgumentTypeError, InvalidArgumentError, ShapeError
from navenv.model import AgentModel

__all__ = [
    "RK4_REAL_STABILITY_LIMIT",
    "BoundResult",
    "dob_error_realization",
    "dob_l1_norm",
    "dob_loop_matrix",
    "error_bound",
    "max_stable_substep",
    "rk4_stable_step",
    "scalar_dob_l1_norm",
    "stability_margin",
    "state_space_l1_norm",
]

#: Largest ``r`` with ``|R(-r)| <= 1`` for the RK4 stability polynomial ``R``; the real root of
#: ``R(-r) = -1`` (value to 13 digits).
RK4_REAL_STABILITY_LIMIT = 2.785293563405

# -- numerical parameters of the L1 computation (see state_space_l1_norm, Notes) ------------
#: Grid cells per time constant ``1/|lambda|`` of the fastest mode still alive.
_CELLS_PER_TIME_CONSTANT = 20.0
#: A mode ``e^{lambda t}`` counts as alive while ``|Re lambda| t < _LIFETIME``
#: (``e^{-60}`` is about ``1e-26``).
_LIFETIME = 60.0
#: Largest number of grid points propagated at once (bounds the memory of one chunk).
_CHUNK = 8192
#: Smallest and largest ``rtol`` accepted by the L1 functions.
_RTOL_MIN, _RTOL_MAX = 1e-12, 0.5
#: The RK4 stability region lies inside ``|z| < 2.96``; rays are scanned up to this radius.
_RK4_SCAN_RADIUS = 3.2
_RK4_SCAN_POINTS = 3201


# =========================================================================================
# validation helpers
# =========================================================================================
def _check_model(model: object, name: str = "model") -> AgentModel:
    if not isinstance(model, AgentModel):
        raise ArgumentTypeError(
            f"{name}: expected a navenv.model.AgentModel, got {type(model).__name__}; build one "
            "with AgentModel(A, B, C, L) or AgentModel.scalar()"
        )
    return model


def _check_real(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ArgumentTypeError(f"{name}: expected a real number, got {type(value).__name__}")
    return float(value)


def _check_omega(omega: object, name: str = "omega") -> float:
    w = _check_real(omega, name)
    if not (math.isfinite(w) and w > 0.0):
        raise InvalidArgumentError(
            f"{name}: the filter bandwidth must be a finite number > 0, got {omega!r}"
        )
    return w


def _check_nonnegative(value: object, name: str, *, allow_inf: bool = False) -> float:
    v = _check_real(value, name)
    if math.isnan(v) or v < 0.0 or (math.isinf(v) and not allow_inf):
        allowed = "a number >= 0 (math.inf allowed)" if allow_inf else "a finite number >= 0"
        raise InvalidArgumentError(f"{name}: expected {allowed}, got {value!r}")
    return v


def _check_rtol(rtol: object) -> float:
    r = _check_real(rtol, "rtol")
    if not (_RTOL_MIN <= r <= _RTOL_MAX):
        raise InvalidArgumentError(
            f"rtol: expected a relative tolerance in [{_RTOL_MIN:g}, {_RTOL_MAX:g}], got {rtol!r} "
            "(below 1e-12 rounding dominates)"
        )
    return r


def _check_models(models: object) -> list[AgentModel]:
    if isinstance(models, AgentModel):
        return [models]
    if isinstance(models, str | bytes) or not isinstance(models, Sequence):
        raise ArgumentTypeError(
            "models: expected a sequence of AgentModel (one per agent), got "
            f"{type(models).__name__}"
        )
    if len(models) == 0:
        raise InvalidArgumentError("models: expected at least one agent, got an empty sequence")
    return [_check_model(mdl, f"models[{i}]") for i, mdl in enumerate(models)]


def _check_omegas(omega: object, count: int) -> list[float]:
    if isinstance(omega, numbers.Real) and not isinstance(omega, bool):
        return [_check_omega(omega)] * count
    if isinstance(omega, np.ndarray) and omega.ndim == 0:
        return [_check_omega(omega.item())] * count
    if isinstance(omega, str | bytes) or not isinstance(omega, Sequence | np.ndarray):
        raise ArgumentTypeError(
            "omega: expected a number or a sequence of numbers (one per agent), got "
            f"{type(omega).__name__}"
        )
    values = list(omega)
    if len(values) != count:
        raise ShapeError(
            f"omega: expected one bandwidth per agent ({count}), got a sequence of {len(values)}"
        )
    return [_check_omega(v, f"omega[{i}]") for i, v in enumerate(values)]


# =========================================================================================
# L1 norms
# =========================================================================================
def scalar_dob_l1_norm(omega: float) -> float:
    r"""Closed-form :math:`\|(1 - F)\hat H\|_{L_1}` for the paper's scalar agent.

    For :math:`A_m = -1`, :math:`B = C = 1` and :math:`F(s) = \omega/(s+\omega)`,

    .. math::

        (1 - F(s))\hat H(s) = \frac{s}{(s+\omega)(s+1)}, \qquad
        h(t) = \frac{\omega e^{-\omega t} - e^{-t}}{\omega - 1},

    which is positive before :math:`t^* = \ln\omega/(\omega-1)` and negative after. Since
    :math:`\int_0^\infty h = 0`,

    .. math::

        \|h\|_{L_1} = 2\int_0^{t^*} h
        = \frac{2\,(e^{-t^*} - e^{-\omega t^*})}{\omega - 1}
        = \frac{2\,e^{-t^*}}{\omega} = 2\,\omega^{-\omega/(\omega-1)},

    using :math:`e^{-(\omega-1)t^*} = 1/\omega`. The last form is evaluated (with
    ``log1p``), which is exact to rounding for every :math:`\omega > 0` and continuous at
    :math:`\omega = 1`, where the limit is :math:`2/e` (impulse response :math:`(1-t)e^{-t}`).

    Parameters
    ----------
    omega : float
        Filter bandwidth, finite and > 0.

    Returns
    -------
    float
        The L1 norm (about 0.0593 for ``omega = 30``).

    Raises
    ------
    InvalidArgumentError
        ``omega`` is not finite or not positive.
    ArgumentTypeError
        ``omega`` is not a real number.
    """
    w = _check_omega(omega)
    d = w - 1.0
    # ln(w) / (w - 1) = t*, with the removable singularity at w = 1 handled by log1p.
    t_star = 1.0 if d == 0.0 else (math.log1p(d) / d if abs(d) < 0.5 else math.log(w) / d)
    return 2.0 * math.exp(-w * t_star)


def dob_error_realization(model: AgentModel, omega: float) -> tuple[np.ndarray, ...]:
    r"""A state-space realization ``(A, B, C)`` (``D = 0``) of :math:`(I - F)\hat H`.

    With :math:`\hat H(s) = C (sI - A_m)^{-1}` (input :math:`\bar\Delta \in \mathbb R^n`, output
    in :math:`\mathbb R^m`) and :math:`I - F(s) = s/(s+\omega)\, I_m = I_m - \omega/(s+\omega)
    I_m`, the cascade with states :math:`(x, w) \in \mathbb R^{n+m}`,

    .. math::

        x' = A_m x + \bar\Delta, \quad w' = -\omega w + \omega C x, \quad y = C x - w,

    gives

    .. math::

        \mathcal A = \begin{pmatrix} A_m & 0 \\ \omega C & -\omega I_m \end{pmatrix},\quad
        \mathcal B = \begin{pmatrix} I_n \\ 0 \end{pmatrix},\quad
        \mathcal C = \begin{pmatrix} C & -I_m \end{pmatrix},

    whose eigenvalues are those of :math:`A_m` and :math:`-\omega` (``m`` times).

    Returns
    -------
    tuple of ndarray
        ``(A, B, C)`` of shapes ``(n+m, n+m)``, ``(n+m, n)``, ``(m, n+m)``.
    """
    model = _check_model(model)
    w = _check_omega(omega)
    n, m = model.n, model.m
    A = np.block([[model.Am, np.zeros((n, m))], [w * model.C, -w * np.eye(m)]])
    B = np.vstack([np.eye(n), np.zeros((m, n))])
    C = np.hstack([model.C, -np.eye(m)])
    return A, B, C


def dob_l1_norm(model: AgentModel, omega: float, *, rtol: float = 1e-8) -> float:
    r"""L1 norm of :math:`(I - F)\hat H` for one agent, with :math:`F = \omega/(s+\omega) I_m`.

    .. math::

        \|(I - F)\hat H\|_{L_1} = \max_{r} \sum_{c=1}^{n} \int_0^\infty |h_{rc}(t)|\,dt,

    where :math:`h` is the ``m x n`` impulse response of the realization of
    :func:`dob_error_realization`, :math:`h(t) = \mathcal C e^{\mathcal A t}\mathcal B`. This is
    the gain in (17) and (19) of MODEL.md section 6.

    Parameters
    ----------
    model : AgentModel
        The agent (``A_m`` Hurwitz by construction).
    omega : float
        Filter bandwidth, finite and > 0.
    rtol : float, optional
        Relative accuracy, in ``[1e-12, 0.5]``.

    Returns
    -------
    float
        An upper estimate ``v`` with ``true <= v <= (1 + rtol) true`` up to rounding (about
        ``1e-13`` relative); see :func:`state_space_l1_norm` for the method. The excess over the
        true norm comes from the (rigorous, conservative) tail bound and is typically about
        ``rtol / 2``: for the scalar agent it exceeds :func:`scalar_dob_l1_norm` by ``5e-9``
        relative at the default ``rtol``, for every ``omega`` tried (0.5 to 1e5). Results are
        cached per ``(model, omega, rtol)``; one evaluation takes 2 to 10 ms for small agents
        (single-threaded BLAS), nearly independent of ``omega``.

    Raises
    ------
    ArgumentTypeError
        ``model`` is not an :class:`~navenv.model.AgentModel`, or ``omega`` / ``rtol`` is not
        a real number.
    InvalidArgumentError
        ``omega`` is not finite and positive, or ``rtol`` is out of range.
    """
    model = _check_model(model)
    w = _check_omega(omega)
    tol = _check_rtol(rtol)
    return _dob_l1_cached(model, w, tol)


@lru_cache(maxsize=256)
def _dob_l1_cached(model: AgentModel, omega: float, rtol: float) -> float:
    A, B, C = dob_error_realization(model, omega)
    return _l1_norm(A, B, C, rtol)


def state_space_l1_norm(A, B, C, *, rtol: float = 1e-8) -> float:
    r"""L1 norm of the strictly proper stable system :math:`(A, B, C, 0)`.

    .. math::

        \|G\|_{L_1} = \max_r \sum_c \int_0^\infty |h_{rc}(t)|\,dt, \qquad
        h(t) = C e^{A t} B,

    the :math:`\infty`-induced gain of the convolution :math:`y = h * u`.

    Parameters
    ----------
    A : array_like, shape (N, N)
        Hurwitz matrix.
    B : array_like, shape (N, p)
    C : array_like, shape (q, N)
    rtol : float, optional
        Relative accuracy, in ``[1e-12, 0.5]``.

    Returns
    -------
    float
        ``v`` with ``true <= v <= (1 + rtol) true`` up to rounding.

    Raises
    ------
    ShapeError
        Inconsistent shapes or non-finite entries.
    InvalidArgumentError
        ``A`` is not Hurwitz, ``rtol`` out of range.

    Notes
    -----
    The integral of :math:`h` itself has the closed form
    :math:`\int_a^b h = Y(b) - Y(a)` with :math:`Y(t) = C A^{-1} e^{A t} B` and
    :math:`Y(\infty) = 0`. On an interval where an entry keeps its sign,
    :math:`\int |h_{rc}| = |Y_{rc}(b) - Y_{rc}(a)|` exactly, so the method only has to locate the
    sign changes of each entry:

    1. **Horizon.** With :math:`\alpha` the spectral abscissa of :math:`A` and
       :math:`\beta = -\alpha/2`, the Lyapunov matrix
       :math:`(A+\beta I)^T P + P(A+\beta I) = -I` gives
       :math:`\|e^{A s}x\|_P \le e^{-\beta s}\|x\|_P`, hence the rigorous tail bound
       :math:`\int_T^\infty |h_{rc}| \le \tau_{rc}(T) = \|C_r\|_{P^{-1}}
       \|e^{AT}B_c\|_P / \beta`. ``T`` is increased until
       :math:`2\sum_c \tau_{rc}(T) \le \mathrm{rtol}\cdot \underline{g}` for every row, where
       :math:`\underline g = \max_r \sum_c \max_k |G_{rc}(j w_k)| \le \|G\|_{L_1}` is a
       frequency-response lower bound.
    2. **Grid.** :math:`e^{A t}B` is propagated exactly (matrix exponential stepping, restarted
       from ``expm(A t0) B`` every 8192 points) on a graded grid whose step on
       :math:`[t, t + dt]` is :math:`1/(20\, r(t))`, with :math:`r(t)` the largest
       :math:`|\lambda|` among the modes still alive (:math:`|\mathrm{Re}\,\lambda|\, t < 60`):
       fast filter modes are resolved while they matter and the slow tail costs a few hundred
       points, so the cost hardly depends on :math:`\omega`.
    3. **Sign changes.** A cell where an entry changes sign, or where :math:`|h_{rc}|` decreases
       at the left end and increases at the right end (a possible hidden double crossing), is
       split into sub-cells of width at most :math:`1/\|A\|_2`, on which :math:`e^{A\tau}` is
       its Taylor polynomial (remainder below :math:`10^{-17}` relative). A sub-cell with a sign
       change gets one root by Brent's method; a suspect one is checked by locating the
       extremum (Brent on :math:`h'_{rc} = C_r A e^{At}B_c`). Grid values within rounding of
       zero are taken as breakpoints themselves (extra breakpoints never change the result).
    4. **Sum.** :math:`\ell_{rc} = \sum_j |Y_{rc}(b_{j+1}) - Y_{rc}(b_j)|` over the breakpoints
       :math:`0 = b_0 < b_1 < \dots < b_J < \infty`, a lower bound by the triangle
       inequality; the value returned is :math:`\max_r \sum_c (\ell_{rc} + 2\tau_{rc}(T))`, an
       upper bound within ``rtol`` of the norm provided no sign change was missed (the grid
       resolves every live mode with 20 points per time constant, about 125 per period of an
       oscillatory one).
    """
    A = _as_array(A, "A")
    N = A.shape[0]
    if A.shape != (N, N):
        raise ShapeError(f"A: expected a square matrix, got shape {A.shape}")
    B = _as_array(B, "B")
    if B.shape[0] != N:
        raise ShapeError(f"B: expected {N} rows (the order of A), got shape {B.shape}")
    C = _as_array(C, "C")
    if C.shape[1] != N:
        raise ShapeError(f"C: expected {N} columns (the order of A), got shape {C.shape}")
    tol = _check_rtol(rtol)
    eig = np.linalg.eigvals(A)
    if np.any(eig.real >= -1e-12 * max(1.0, float(np.abs(eig).max()))):
        raise InvalidArgumentError(
            "A: must be Hurwitz for the L1 norm to be finite; its eigenvalues are "
            f"{np.round(eig, 6).tolist()}"
        )
    return _l1_norm(A, B, C, tol)


def _as_array(value, name: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(f"{name}: expected a real matrix, got {value!r}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise ShapeError(f"{name}: expected a 2-D matrix, got {arr.ndim} dimensions")
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name}: every entry must be finite")
    return arr


def _frequency_lower_bound(A: np.ndarray, B: np.ndarray, C: np.ndarray, eig: np.ndarray) -> float:
    """``max_r sum_c max_k |G_rc(j w_k)|``, a lower bound of the L1 norm (L1 >= H-infinity)."""
    mags = np.abs(eig)
    lo, hi = np.log10(mags.min()) - 2.0, np.log10(mags.max()) + 2.0
    w = np.concatenate([[0.0], np.logspace(lo, hi, 241), np.abs(eig.imag)])
    N = A.shape[0]
    pencil = 1j * w[:, None, None] * np.eye(N)[None] - A[None]
    G = C[None] @ np.linalg.solve(pencil, np.broadcast_to(B, (w.size, *B.shape)))
    return float(np.abs(G).max(axis=0).sum(axis=1).max())


def _l1_norm(A: np.ndarray, B: np.ndarray, C: np.ndarray, rtol: float) -> float:
    N = A.shape[0]
    q, p = C.shape[0], B.shape[1]
    eig = np.linalg.eigvals(A)
    alpha = float(eig.real.max())
    beta = -0.5 * alpha
    eye = np.eye(N)

    # -- 1. horizon from the Lyapunov tail bound ----------------------------------------------
    P = scipy.linalg.solve_continuous_lyapunov((A + beta * eye).T, -eye)
    P = 0.5 * (P + P.T)
    c_norm = np.sqrt(np.maximum(np.einsum("ri,ij,rj->r", C, np.linalg.inv(P), C), 0.0))

    def tails(X: np.ndarray) -> np.ndarray:
        x_norm = np.sqrt(np.maximum(np.einsum("ic,ij,jc->c", X, P, X), 0.0))
        return c_norm[:, None] * x_norm[None, :] / beta

    floor = _frequency_lower_bound(A, B, C, eig)
    target = 0.5 * rtol * floor
    start = float(tails(B).sum(axis=1).max())
    T = math.log(max(start / target, math.e)) / (-alpha)  # optimistic: decay at rate |alpha|
    for _ in range(8):
        tail = tails(scipy.linalg.expm(A * T) @ B)
        worst = float(tail.sum(axis=1).max())
        if worst <= target:
            break
        T += math.log(worst / target) / beta + 1e-12 * T  # guaranteed by the P-norm decay
    else:  # pragma: no cover - the P-norm decay makes one extension sufficient
        raise InvalidArgumentError("L1 norm: could not bound the tail of the impulse response")

    # -- 2.-3. graded grid, sign changes --------------------------------------------------------
    CA = C @ A
    G = C @ np.linalg.solve(A, eye)  # Y(t) = G e^{At} B
    norm_a = float(np.linalg.norm(A, 2))
    Cs = (C, CA, G)
    breakpoints: list[list[list[tuple[float, float]]]] = [[[] for _ in range(p)] for _ in range(q)]
    noise = 1e3 * np.finfo(float).eps

    for t0, dt, count in _grid_segments(eig, T):
        Phi = scipy.linalg.expm(A * dt)
        cell = _CellSolver(A, norm_a, dt)
        for first in range(0, count, _CHUNK):
            k = min(_CHUNK, count - first)  # cells in this chunk: k, points: k + 1
            ta = t0 + first * dt
            X = _propagate(Phi, scipy.linalg.expm(A * ta) @ B, k + 1)
            H = np.einsum("ri,kic->krc", C, X)
            D = np.einsum("ri,kic->krc", CA, X)
            scale = np.einsum("ri,kic->krc", np.abs(C), np.abs(X))
            sign = np.where(np.abs(H) <= noise * scale, 0.0, np.sign(H))
            prod = sign[:-1] * sign[1:]
            cross = prod < 0
            dip = (prod > 0) & (H[:-1] * D[:-1] < 0) & (H[1:] * D[1:] > 0)
            zero = sign[1:] == 0  # a grid value within rounding of zero: a breakpoint
            Y = np.einsum("ri,kic->krc", G, X)
            for kk, r, c in zip(*np.nonzero(zero), strict=True):
                breakpoints[r][c].append((ta + (kk + 1) * dt, float(Y[kk + 1, r, c])))
            for kk, r, c in zip(*np.nonzero(cross | dip), strict=True):
                for tau, y in cell.roots(X[kk, :, c], *(mat[r] for mat in Cs)):
                    breakpoints[r][c].append((ta + kk * dt + tau, y))

    # -- 4. sum over sign-constant intervals -------------------------------------------------------
    Y0 = G @ B
    rows = np.zeros(q)
    for r in range(q):
        for c in range(p):
            pts = sorted(breakpoints[r][c])
            values = np.array([Y0[r, c], *(y for _, y in pts), 0.0])
            rows[r] += float(np.abs(np.diff(values)).sum()) + 2.0 * float(tail[r, c])
    return float(rows.max())


def _grid_segments(eig: np.ndarray, T: float) -> list[tuple[float, float, int]]:
    """Uniform pieces ``(t0, dt, cells)`` of the graded grid on ``[0, T]`` (see Notes above)."""
    rates = np.abs(eig.real)
    mags = np.abs(eig)
    lifetimes = _LIFETIME / rates
    cuts = np.unique(np.concatenate([[0.0], lifetimes[lifetimes < T], [T]]))
    pieces = []
    for a, b in itertools.pairwise(cuts):
        alive = lifetimes > a
        r = float(mags[alive].max()) if alive.any() else float(rates.min())
        cells = max(1, math.ceil((b - a) * r * _CELLS_PER_TIME_CONSTANT))
        pieces.append((float(a), (b - a) / cells, cells))
    return pieces


def _propagate(Phi: np.ndarray, X0: np.ndarray, count: int, block: int = 64) -> np.ndarray:
    """``X_j = Phi^j X0`` for ``j < count``, by blocks of precomputed powers."""
    N = Phi.shape[0]
    b = min(block, count)
    powers = np.empty((b, N, N))
    powers[0] = np.eye(N)
    for j in range(1, b):
        powers[j] = powers[j - 1] @ Phi
    jump = powers[b - 1] @ Phi
    out = np.empty((count, *X0.shape))
    cur = X0
    for s in range(0, count, b):
        e = min(b, count - s)
        out[s : s + e] = powers[:e] @ cur
        cur = jump @ cur
    return out


class _CellSolver:
    """Sign changes of ``h(tau) = c e^{A tau} x`` on one grid cell ``0 <= tau <= dt``.

    The cell is split into ``nsub`` equal sub-cells of width ``delta`` with
    ``||A||_2 delta <= 1``; on each, ``e^{A tau}`` is its Taylor polynomial, truncated where the
    remainder bound ``nu^{K+1} e^nu / (K+1)!`` (``nu = ||A||_2 delta``) is below ``1e-17``. A
    sub-cell where ``h`` changes sign gets one root (Brent), a sub-cell where ``|h|`` decreases
    then increases is checked for a hidden double crossing at the extremum of ``h``.
    """

    def __init__(self, A: np.ndarray, norm_a: float, dt: float) -> None:
        self.A = A
        self.nsub = max(1, math.ceil(norm_a * dt))
        self.delta = dt / self.nsub
        nu = norm_a * self.delta
        terms = [np.eye(A.shape[0])]
        bound, k = math.exp(nu), 0
        while bound > 1e-17 and k < 60:
            k += 1
            terms.append(terms[-1] @ A / k)
            bound *= nu / (k + 1)
        self.terms = np.array(terms)  # A^k / k!, shape (K + 1, N, N)
        self.powers = self.delta ** np.arange(len(terms))
        self.step = np.tensordot(self.powers, self.terms, axes=1)  # e^{A delta}

    def roots(
        self, x: np.ndarray, c: np.ndarray, ca: np.ndarray, g: np.ndarray
    ) -> list[tuple[float, float]]:
        """``(tau, g e^{A tau} x)`` at every zero of ``c e^{A tau} x`` found in ``(0, dt)``."""
        starts = _propagate(self.step, x[:, None], self.nsub + 1)[:, :, 0]  # (nsub + 1, N)
        hv, dv = starts @ c, starts @ ca
        found = []
        for i in range(self.nsub):
            h0, h1, d0, d1 = hv[i], hv[i + 1], dv[i], dv[i + 1]
            if h0 * h1 < 0 or (h0 * h1 > 0 and h0 * d0 < 0 and h1 * d1 > 0):
                coef = self.terms @ starts[i]  # (K + 1, N): A^k x_i / k!
                ch, cd, cg = coef @ c, coef @ ca, coef @ g
                for tau in _poly_roots(ch, cd, self.delta, crossing=h0 * h1 < 0):
                    found.append((i * self.delta + tau, _horner(cg, tau)))
        return found


def _horner(coef: np.ndarray, tau: float) -> float:
    acc = 0.0
    for a in coef[::-1]:
        acc = acc * tau + a
    return float(acc)


def _poly_roots(ch: np.ndarray, cd: np.ndarray, width: float, *, crossing: bool) -> list[float]:
    """Zeros in ``[0, width]`` of the polynomial ``ch`` (``cd``: its time derivative, a
    polynomial in the same variable): one when ``crossing``, else 0 or 2 around the extremum.

    Signs are re-evaluated on the polynomial; where they disagree with the propagated grid
    values (a zero within rounding of an end), the nearer end is returned as the breakpoint.
    """
    xtol = 1e-14 * width

    def h(tau: float) -> float:
        return _horner(ch, tau)

    def root(lo: float, hi: float) -> float:
        h_lo, h_hi = h(lo), h(hi)
        if h_lo * h_hi >= 0:  # a zero within rounding of an end
            return lo if abs(h_lo) <= abs(h_hi) else hi
        return float(scipy.optimize.brentq(h, lo, hi, xtol=xtol))

    if crossing:
        return [root(0.0, width)]

    def dh(tau: float) -> float:
        return _horner(cd, tau)

    if dh(0.0) * dh(width) >= 0:
        return []
    te = float(scipy.optimize.brentq(dh, 0.0, width, xtol=xtol))
    if h(te) * h(0.0) >= 0:
        return []
    return [root(0.0, te), root(te, width)]


# =========================================================================================
# condition (17) and bound (19)
# =========================================================================================
def _infinity_norm(L: np.ndarray) -> float:
    return float(np.abs(L).sum(axis=1).max())


def _gain_and_injection(models, omega, rtol: float) -> tuple[float, float]:
    agents = _check_models(models)
    omegas = _check_omegas(omega, len(agents))
    tol = _check_rtol(rtol)
    gain = max(_dob_l1_cached(mdl, w, tol) for mdl, w in zip(agents, omegas, strict=True))
    injection = max(_infinity_norm(mdl.L) for mdl in agents)
    return gain, injection


def stability_margin(models, omega, lipschitz: float, *, rtol: float = 1e-8) -> float:
    r"""Condition (17) of MODEL.md section 6 as a margin.

    .. math::

        \mu = 1 - \max_i \|(I - F_i)\hat H_i\|_{L_1}
        \Big(\max_i L_{\Delta_i} + \max_i \|L_i\|_\infty\Big),

    with :math:`\|L_i\|_\infty = \max_r \sum_c |(L_i)_{rc}|`. (17) holds iff :math:`\mu > 0`.

    Parameters
    ----------
    models : sequence of AgentModel
        One model per agent (a single AgentModel is taken as one agent).
    omega : float or sequence of float
        Filter bandwidth, common or one per agent; finite and > 0.
    lipschitz : float
        :math:`\max_i L_{\Delta_i}` on the relevant box, >= 0; ``math.inf`` when no Lipschitz
        constant exists (then the margin is ``-inf``).
    rtol : float, optional
        Relative accuracy of the L1 norms (:func:`dob_l1_norm`).

    Returns
    -------
    float
        The margin :math:`\mu` (at most 1; ``-inf`` for ``lipschitz = inf``).

    Raises
    ------
    ArgumentTypeError, InvalidArgumentError, ShapeError
        Bad models, bandwidths (``omega`` is named) or ``lipschitz``.
    """
    lip = _check_nonnegative(lipschitz, "lipschitz", allow_inf=True)
    gain, injection = _gain_and_injection(models, omega, rtol)
    if math.isinf(lip):
        return -math.inf
    return 1.0 - gain * (lip + injection)


@dataclass(frozen=True)
class BoundResult:
    """The bound (19) on :math:`\\|y - y^s\\|_{L_\\infty}`, or why there is none.

    Attributes
    ----------
    value : float
        The bound; ``math.inf`` when it does not exist.
    finite : bool
        Whether a bound exists ((17) holds and a Lipschitz constant is known).
    margin : float
        The margin of (17) (:func:`stability_margin`); ``-inf`` without a Lipschitz constant.
    reason : str
        Empty when ``finite``; otherwise why no bound is given.
    """

    value: float
    finite: bool
    margin: float
    reason: str

    def __float__(self) -> float:
        return float(self.value)


def error_bound(
    models,
    omega,
    *,
    lipschitz: float,
    rho_y: float,
    f_max: float,
    b_delta: float,
    rtol: float = 1e-8,
) -> BoundResult:
    r"""Bound (19) on the real-navigator error, with the offset :math:`B_\Delta`.

    .. math::

        \|y - y^s\|_{L_\infty} \le \max_i \|(I - F_i)\hat H_i\|_{L_1}
        \Big(\rho_y \max_i L_{\Delta_i} + \rho_y \max_i \|L_i\|_\infty + f_{\max}
        + B_\Delta\Big),

    valid when (17) holds (:func:`stability_margin` > 0). :math:`B_\Delta = \max_i \sup_t
    \|\Delta_i(t, 0)\|_\infty`; the paper omits it, which is only right when
    :math:`\Delta_i(t, 0) = 0` (MODEL.md section 6).

    Parameters
    ----------
    models : sequence of AgentModel
        One model per agent (a single AgentModel is taken as one agent).
    omega : float or sequence of float
        Filter bandwidth(s), finite and > 0.
    lipschitz : float
        :math:`\max_i L_{\Delta_i}`, >= 0, or ``math.inf`` when none exists.
    rho_y : float
        Bound (18) on the real outputs, finite and >= 0.
    f_max : float
        Bound on :math:`\|f_i\|_\infty` over the navigator box, finite and >= 0.
    b_delta : float
        :math:`B_\Delta`, finite and >= 0.
    rtol : float, optional
        Relative accuracy of the L1 norms.

    Returns
    -------
    BoundResult
        ``value = inf``, ``finite = False`` and a ``reason`` when ``lipschitz`` is infinite or
        (17) fails; the number otherwise.
    """
    lip = _check_nonnegative(lipschitz, "lipschitz", allow_inf=True)
    rho = _check_nonnegative(rho_y, "rho_y")
    fmax = _check_nonnegative(f_max, "f_max")
    bd = _check_nonnegative(b_delta, "b_delta")
    gain, injection = _gain_and_injection(models, omega, rtol)
    if math.isinf(lip):
        return BoundResult(
            math.inf,
            False,
            -math.inf,
            "no Lipschitz constant: lipschitz = inf, so condition (17) cannot hold and (19) "
            "gives no bound",
        )
    margin = 1.0 - gain * (lip + injection)
    if not margin > 0.0:
        return BoundResult(
            math.inf,
            False,
            margin,
            f"(17) fails: margin = {margin:.6g} <= 0 (max ||(I-F)Hhat||_L1 = {gain:.6g}, "
            f"max L_Delta + max ||L||_inf = {lip + injection:.6g}); raise omega or shrink the box",
        )
    value = gain * (rho * lip + rho * injection + fmax + bd)
    return BoundResult(value, True, margin, "")


# =========================================================================================
# RK4 step limits
# =========================================================================================
def _rk4_amplification(z: np.ndarray) -> np.ndarray:
    return np.abs(1.0 + z * (1.0 + z * (0.5 + z * (1.0 / 6.0 + z / 24.0))))


def rk4_stable_step(eigenvalues) -> float:
    r"""Largest step ``dt`` keeping ``dt * lambda`` in the RK4 stability region for every
    ``lambda``.

    The region is :math:`\{z : |R(z)| \le 1\}` with
    :math:`R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24`. For each eigenvalue the largest :math:`r`
    such that :math:`s\,\lambda/|\lambda|` lies in the region for all :math:`s \in [0, r]` is
    bracketed by a scan of the ray (step :math:`10^{-3}` up to :math:`|z| = 3.2`; the region lies
    inside :math:`|z| < 2.96`) and refined by bisection to :math:`10^{-12}` relative. The result
    is :math:`\min_\lambda r_\lambda / |\lambda|` (the lower end of each final bracket, so the
    step returned is stable). For real :math:`\lambda < 0` it is :math:`2.7852935634/|\lambda|`.

    Parameters
    ----------
    eigenvalues : array_like of complex
        One or more eigenvalues, each with negative real part.

    Returns
    -------
    float

    Raises
    ------
    InvalidArgumentError
        Empty input, non-finite values, or an eigenvalue with real part >= 0: such a mode does
        not decay, and no step makes an RK4 step reproduce a decaying (stable) mode.
    ArgumentTypeError
        The input is not numeric.
    """
    try:
        lam = np.asarray(eigenvalues, dtype=np.complex128).ravel()
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(
            f"eigenvalues: expected an array of complex numbers, got {eigenvalues!r}"
        ) from exc
    if lam.size == 0:
        raise InvalidArgumentError("eigenvalues: expected at least one eigenvalue, got none")
    if not np.all(np.isfinite(lam)):
        raise InvalidArgumentError(f"eigenvalues: every value must be finite, got {lam.tolist()}")
    bad = lam[lam.real >= 0.0]
    if bad.size:
        raise InvalidArgumentError(
            f"eigenvalues: {bad.tolist()} have non-negative real part, so no RK4 step is stable "
            "for them (the mode does not decay); only Hurwitz eigenvalues (real part < 0) have "
            "a largest stable step"
        )
    direction = lam / np.abs(lam)
    radii = np.linspace(0.0, _RK4_SCAN_RADIUS, _RK4_SCAN_POINTS)
    amp = _rk4_amplification(radii[:, None] * direction[None, :])
    outside = amp[1:] > 1.0  # amp[0] = 1 at z = 0
    first = np.argmax(outside, axis=0) + 1  # first radius outside, per eigenvalue
    lo, hi = radii[first - 1], radii[first]
    while np.any(hi - lo > 1e-12 * lo):
        mid = 0.5 * (lo + hi)
        inside = _rk4_amplification(mid * direction) <= 1.0
        lo = np.where(inside, mid, lo)
        hi = np.where(inside, hi, mid)
    return float(np.min(lo / np.abs(lam)))


# =========================================================================================
# the linear loop of one agent's plant and DOB
# =========================================================================================
def dob_loop_matrix(model: AgentModel, omega: float, *, reduced: bool = False) -> np.ndarray:
    r"""Closed-loop matrix of one agent's real plant and disturbance observer.

    The uncertainty is dropped and the navigator signals (:math:`u^s`, :math:`f`) are inputs,
    set to zero here. With the realization of MODEL.md section 5,

    .. math::

        e = C x - C\hat x,\quad \xi = \zeta + B M e,\quad v^c = \eta - \omega M e,\quad
        u = v^c,

        x' = A x + B u,\quad \hat x' = A_m \hat x + B u,\quad \zeta' = \bar A \xi,\quad
        \eta' = -\omega v^c + \omega M C A_m \xi,

    so, with :math:`K = B M C`, the state :math:`(x, \hat x, \zeta, \eta)` obeys

    .. math::

        \begin{pmatrix} x \\ \hat x \\ \zeta \\ \eta \end{pmatrix}' =
        \begin{pmatrix}
        A - \omega K & \omega K & 0 & B \\
        -\omega K & A_m + \omega K & 0 & B \\
        \bar A K & -\bar A K & \bar A & 0 \\
        \omega^2 M C + \omega M C A_m K & -\omega^2 M C - \omega M C A_m K
            & \omega M C A_m & -\omega I_m
        \end{pmatrix}
        \begin{pmatrix} x \\ \hat x \\ \zeta \\ \eta \end{pmatrix}.

    Since :math:`C\bar A = 0`, :math:`\bar A` has ``m`` eigenvalues at 0 and maps into
    :math:`\ker C`; from :math:`\zeta(0) = 0`, :math:`\zeta` stays in :math:`\ker C`. The full
    matrix therefore has ``m`` eigenvalues at 0 that no input reaches (an RK4 step propagates
    them exactly, :math:`R(0) = 1`). With ``reduced=True``, :math:`\zeta = V z` for an orthonormal
    basis ``V`` of :math:`\ker C` and the state is :math:`(x, \hat x, z, \eta)` of size ``3n``;
    that matrix is Hurwitz when the DOB loop is stable, and its eigenvalues are those of
    :math:`A_m`, the invariant zeros of :math:`\bar H`, and the ``n + m`` roots of
    :math:`\det\big((s+\omega)(sI - A_m) + s L C\big)/(s+\omega)^{n-m}`, i.e. the poles of the
    feedback of :math:`\bar\Delta = -L y` through :math:`(I - F)\hat H` (for the scalar agent
    :math:`s^2 + \omega s + \omega`).

    Parameters
    ----------
    model : AgentModel
    omega : float
        Filter bandwidth, finite and > 0.
    reduced : bool, optional
        Return the ``3n`` realization on :math:`\ker C` instead of the full ``3n + m`` one.

    Returns
    -------
    ndarray, shape (3n + m, 3n + m) or (3n, 3n)
    """
    model = _check_model(model)
    w = _check_omega(omega)
    n, m = model.n, model.m
    A, B, C, Am, M, Abar = model.A, model.B, model.C, model.Am, model.M, model.Abar
    K = model.BM @ C
    MC = M @ C
    MCAm = model.MCAm
    Z = np.zeros
    full = np.block(
        [
            [A - w * K, w * K, Z((n, n)), B],
            [-w * K, Am + w * K, Z((n, n)), B],
            [Abar @ K, -Abar @ K, Abar, Z((n, m))],
            [w * w * MC + w * MCAm @ K, -w * w * MC - w * MCAm @ K, w * MCAm, -w * np.eye(m)],
        ]
    )
    if not reduced:
        return full
    V = scipy.linalg.null_space(C)  # (n, n - m), orthonormal basis of ker C
    T = scipy.linalg.block_diag(np.eye(2 * n), V, np.eye(m))  # full state = T @ reduced state
    return T.T @ full @ T


def max_stable_substep(model: AgentModel, omega: float) -> float:
    r"""Largest RK4 substep for one agent's navigator, real plant and DOB.

    ``rk4_stable_step`` of the union of the eigenvalues of
    ``dob_loop_matrix(model, omega, reduced=True)`` and of :math:`A_m` (the navigator). The
    ``m`` zero eigenvalues of the full loop matrix are left out: they are unreachable from
    :math:`\zeta(0) = 0` and RK4 propagates them exactly. For the scalar agent it is about
    :math:`2.785/(\omega - 1)` for large :math:`\omega` (largest eigenvalue
    :math:`\approx -\omega + 1`). The uncertainty and the consensus coupling add their own
    eigenvalues; leave a safety factor.

    Raises
    ------
    InvalidArgumentError
        The DOB loop is unstable for this ``omega`` (no substep is stable).
    """
    model = _check_model(model)
    w = _check_omega(omega)
    eig = np.concatenate(
        [np.linalg.eigvals(dob_loop_matrix(model, w, reduced=True)), np.linalg.eigvals(model.Am)]
    )
    if np.any(eig.real >= 0.0):
        raise InvalidArgumentError(
            f"omega: the DOB loop of this agent is unstable at omega = {w:g} (eigenvalues "
            f"{np.round(eig, 6).tolist()}), so no substep is stable; raise omega"
        )
    return rk4_stable_step(eig)
