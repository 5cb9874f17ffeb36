"""Linear agent models and the matrices of their disturbance-observer control generator.

An agent is the real plant ``x' = A x + B u + Delta(t, y)``, ``y = C x`` of MODEL.md section 3
together with the output injection ``L`` that makes ``A_m = A + L C`` Hurwitz (section 2). The
ideal model and the navigator use ``A_m``; the DOB realization of section 5 uses the derived
matrices exposed here as properties, so that every layer reads them from one place.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.linalg

from navenv.errors import (
    ArgumentTypeError,
    NonMinimumPhaseError,
    NotHurwitzError,
    RelativeDegreeError,
    ShapeError,
)

__all__ = ["AgentModel", "as_matrix"]

#: Eigenvalues and zeros must have real part below ``-STABILITY_TOL * max(1, ||A_m||)``; the
#: relative tolerance rejects poles and zeros on (or within rounding of) the imaginary axis.
STABILITY_TOL = 1e-9


def as_matrix(value, name: str, shape: tuple[int | None, int | None] | None = None) -> np.ndarray:
    """Return ``value`` as a read-only 2-D float64 array, or raise a typed error naming ``name``.

    Scalars become 1x1 and 1-D arrays become columns, the usual convention of python-control.
    ``shape`` entries that are not None are enforced.
    """
    if isinstance(value, bool | str) or value is None:
        raise ArgumentTypeError(
            f"{name}: expected a real matrix (array-like of numbers), got {type(value).__name__}"
        )
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(
            f"{name}: expected a real matrix (array-like of numbers), got {value!r}"
        ) from exc
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    elif arr.ndim != 2:
        raise ShapeError(f"{name}: expected a 2-D matrix, got an array with {arr.ndim} dimensions")
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name}: every entry must be finite, got {arr.tolist()}")
    if shape is not None:
        for axis, want in enumerate(shape):
            if want is not None and arr.shape[axis] != want:
                raise ShapeError(
                    f"{name}: expected shape {tuple('*' if s is None else s for s in shape)}, "
                    f"got {arr.shape}"
                )
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class AgentModel:
    r"""A linear agent with output injection, as in MODEL.md sections 2, 3 and 5.

    Parameters
    ----------
    A : array_like, shape (n, n)
        Real plant matrix.
    B : array_like, shape (n, m)
        Input matrix.
    C : array_like, shape (m, n)
        Output matrix; the output and the input have the same dimension ``m``.
    L : array_like, shape (n, m)
        Output injection such that :math:`A_m = A + L C` is Hurwitz.

    Raises
    ------
    ShapeError
        Inconsistent or non-finite matrices.
    NotHurwitzError
        :math:`A_m` has an eigenvalue with real part :math:`\ge -\text{tol}`.
    RelativeDegreeError
        :math:`C B` is singular (relative degree above one is not supported).
    NonMinimumPhaseError
        :math:`\bar H(s) = C (sI - A_m)^{-1} B` has an invariant zero with real part
        :math:`\ge -\text{tol}` (zeros on the imaginary axis are rejected too).

    Notes
    -----
    The DOB realization (MODEL.md section 5) uses :math:`M = (C B)^{-1}` and
    :math:`\bar A = (I - B M C) A_m`; both are exposed, together with ``BM = B M`` and
    ``MCAm = M C A_m`` which the integrator needs at every stage.

    Examples
    --------
    The paper's scalar agent (Example 1): ``A = 0``, ``B = C = 1``, ``L = -1``.

    >>> m = AgentModel(0.0, 1.0, 1.0, -1.0)
    >>> m.Am
    array([[-1.]])
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    L: np.ndarray

    def __post_init__(self) -> None:
        A = as_matrix(self.A, "A")
        n = A.shape[0]
        if A.shape != (n, n):
            raise ShapeError(f"A: expected a square matrix (n, n), got {A.shape}")
        B = as_matrix(self.B, "B", (n, None))
        m = B.shape[1]
        if m > n:
            raise ShapeError(f"B: at most n = {n} inputs are allowed, got m = {m}")
        C = as_matrix(self.C, "C")
        if C.shape != (m, n):
            if C.shape == (n, m) and m != n:
                raise ShapeError(
                    f"C: expected shape (m, n) = ({m}, {n}) (outputs x states), got {C.shape}; "
                    "did you pass C transposed?"
                )
            raise ShapeError(
                f"C: expected shape (m, n) = ({m}, {n}): the output y = C x must have the "
                f"dimension of the input (m = {m}), got {C.shape}"
            )
        L = as_matrix(self.L, "L", (n, m))
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "L", L)
        self._validate()

    # -- validation -------------------------------------------------------------------------
    def _validate(self) -> None:
        Am = self.Am
        scale = max(1.0, float(np.linalg.norm(Am, ord=2)))
        tol = STABILITY_TOL * scale
        eig = np.linalg.eigvals(Am)
        if np.any(eig.real >= -tol):
            raise NotHurwitzError(
                f"A_m = A + L C must be Hurwitz (every eigenvalue with real part < 0); its "
                f"eigenvalues are {np.round(eig, 6).tolist()}. Choose L so that A + L C is "
                "stable (for example by pole placement on (A^T, C^T))."
            )
        CB = self.C @ self.B
        if np.linalg.matrix_rank(CB, tol=1e-10 * max(1.0, np.abs(CB).max(initial=0.0))) < self.m:
            raise RelativeDegreeError(
                f"C B = {CB.tolist()} is singular: the agent has relative degree above one, "
                "which navenv does not support (the DOB realization needs (C B)^-1). "
                "Choose an output whose derivative depends on the input directly."
            )
        zeros = self.zeros
        if zeros.size and np.any(zeros.real >= -tol):
            raise NonMinimumPhaseError(
                "Hbar(s) = C (sI - A_m)^-1 B must be minimum phase (every invariant zero with "
                f"real part < 0); its zeros are {np.round(zeros, 6).tolist()}. The DOB inverts "
                "Hbar, so a zero in the closed right half-plane or on the imaginary axis would "
                "make the control generator unstable."
            )

    # -- dimensions and derived matrices ----------------------------------------------------
    @property
    def n(self) -> int:
        """Number of states."""
        return int(self.A.shape[0])

    @property
    def m(self) -> int:
        """Number of inputs, equal to the number of outputs."""
        return int(self.B.shape[1])

    @cached_property
    def Am(self) -> np.ndarray:
        """Hurwitz matrix of the ideal model and the navigator, ``A + L C``."""
        return _frozen(self.A + self.L @ self.C)

    @cached_property
    def M(self) -> np.ndarray:
        """``(C B)^{-1}``."""
        return _frozen(np.linalg.inv(self.C @ self.B))

    @cached_property
    def Abar(self) -> np.ndarray:
        """``(I - B M C) A_m``, the zeta dynamics of the DOB realization."""
        return _frozen((np.eye(self.n) - self.B @ self.M @ self.C) @ self.Am)

    @cached_property
    def BM(self) -> np.ndarray:
        """``B M``."""
        return _frozen(self.B @ self.M)

    @cached_property
    def MCAm(self) -> np.ndarray:
        """``M C A_m``."""
        return _frozen(self.M @ self.C @ self.Am)

    @cached_property
    def zeros(self) -> np.ndarray:
        """Invariant zeros of ``(A_m, B, C, 0)``: finite generalized eigenvalues of the
        Rosenbrock pencil ``[[A_m, B], [C, 0]] - s [[I, 0], [0, 0]]``."""
        n, m = self.n, self.m
        a = np.block([[self.Am, self.B], [self.C, np.zeros((m, m))]])
        b = np.block([[np.eye(n), np.zeros((n, m))], [np.zeros((m, n)), np.zeros((m, m))]])
        with np.errstate(divide="ignore", invalid="ignore"):
            ev = scipy.linalg.eigvals(a, b)
        ev = ev[np.isfinite(ev)]
        # The pencil of a relative-degree-one square system has exactly n - m finite zeros; the
        # QZ algorithm can return huge finite values for the infinite ones, so keep the smallest.
        order = np.argsort(np.abs(ev))
        zeros = np.ascontiguousarray(ev[order][: n - m], dtype=np.complex128)
        zeros.flags.writeable = False
        return zeros

    def Hbar(self, s: complex) -> np.ndarray:
        """Evaluate ``C (sI - A_m)^{-1} B`` at the complex frequency ``s``."""
        return self.C @ np.linalg.solve(s * np.eye(self.n) - self.Am, self.B)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, AgentModel):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, k), getattr(other, k)) for k in ("A", "B", "C", "L")
        )

    def __hash__(self) -> int:
        return hash(tuple(getattr(self, k).tobytes() for k in ("A", "B", "C", "L")))

    def __repr__(self) -> str:
        eig = np.round(np.linalg.eigvals(self.Am), 4).tolist()
        return f"AgentModel(n={self.n}, m={self.m}, eig(A_m)={eig})"

    @classmethod
    def scalar(cls) -> AgentModel:
        """The paper's scalar agent of Example 1: ``A = 0``, ``B = C = 1``, ``L = -1``."""
        return cls(0.0, 1.0, 1.0, -1.0)

    @classmethod
    def random(cls, n: int = 3, m: int = 2, *, seed: int, poles=None) -> AgentModel:
        """A random agent with ``C B`` well conditioned, minimum phase, and ``A + L C`` placed
        at ``poles`` (default ``-1, -2, ..., -n``), by rejection sampling from ``seed``."""
        from scipy.signal import place_poles

        rng = np.random.default_rng(seed)
        poles = np.arange(-1.0, -n - 1.0, -1.0) if poles is None else np.asarray(poles)
        while True:
            A = rng.normal(size=(n, n))
            B = rng.normal(size=(n, m))
            C = rng.normal(size=(m, n))
            if abs(np.linalg.det(C @ B)) < 0.3:
                continue
            L = -place_poles(A.T, C.T, poles).gain_matrix.T
            try:
                model = cls(A, B, C, L)
            except NonMinimumPhaseError:
                continue
            if model.zeros.size == 0 or -20.0 < model.zeros.real.max() < -0.5:
                return model

    @classmethod
    def double_integrator(cls, l1: float = -2.0, l2: float = -1.0) -> AgentModel:
        """Double integrator ``p' = v, v' = u`` with output ``y = p + v`` (n = 2, m = 1)."""
        return cls([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [[1.0, 1.0]], [[l1], [l2]])


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    arr.flags.writeable = False
    return arr
