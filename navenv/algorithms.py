r"""Control algorithms ``(f, g, h)`` of MODEL.md section 2, vectorised over agents.

Every algorithm here is *linear* in the agent's own output, its own broadcast value, the
weighted sum of its neighbours' values and its controller state. For agent ``i`` with links
``j -> i`` of weight ``a_ij`` and ``s_i = sum_j a_ij yhat_j``:

.. math::

    f_i &= F^y_i y_i + F^n_i s_i + f^0_i \\
    u_i = h_i &= H^y_i y_i + H^o_i \hat y_i + H^n_i s_i + H^z_i z_i + h^0_i \\
    z_i' = g_i &= G^z_i z_i + G^y_i y_i + G^o_i \hat y_i + G^n_i s_i + g^0_i

In the ideal model ``yhat_j = y_j`` and ``yhat_i = y_i`` (perfect communication); in the
navigator they are the held broadcasts. This form covers consensus in both forms, formation,
interconnected stabilization and linear dynamic (PI-type) protocols, and it lets the compiled
integrator evaluate any of them. To plug in your own linear protocol, build a
:class:`LinearAlgorithm` from per-agent matrices (or subclass :class:`Algorithm` and return
:class:`AlgorithmMatrices` from ``matrices``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from navenv._checks import number
from navenv.errors import ArgumentTypeError, InvalidArgumentError, ShapeError

__all__ = [
    "Algorithm",
    "AlgorithmMatrices",
    "Consensus",
    "Formation",
    "LinearAlgorithm",
    "Stabilization",
]


@dataclass(frozen=True)
class AlgorithmMatrices:
    """Per-agent matrices of the linear form (leading axis: agent). See the module docstring."""

    Fy: np.ndarray  # (N, n, m)
    Fn: np.ndarray  # (N, n, m)
    f0: np.ndarray  # (N, n)
    Hy: np.ndarray  # (N, m, m)
    Ho: np.ndarray  # (N, m, m)
    Hn: np.ndarray  # (N, m, m)
    Hz: np.ndarray  # (N, m, p)
    h0: np.ndarray  # (N, m)
    Gz: np.ndarray  # (N, p, p)
    Gy: np.ndarray  # (N, p, m)
    Go: np.ndarray  # (N, p, m)
    Gn: np.ndarray  # (N, p, m)
    g0: np.ndarray  # (N, p)

    @property
    def p(self) -> int:
        """Dimension of the controller state ``z``."""
        return int(self.Gz.shape[1])

    def check(self, N: int, n: int, m: int) -> AlgorithmMatrices:
        """Return a contiguous float64 copy, or raise ShapeError naming the wrong matrix."""
        p = self.p
        want = {
            "Fy": (N, n, m), "Fn": (N, n, m), "f0": (N, n),
            "Hy": (N, m, m), "Ho": (N, m, m), "Hn": (N, m, m), "Hz": (N, m, p), "h0": (N, m),
            "Gz": (N, p, p), "Gy": (N, p, m), "Go": (N, p, m), "Gn": (N, p, m), "g0": (N, p),
        }  # fmt: skip
        out = {}
        for f in fields(self):
            arr = np.ascontiguousarray(getattr(self, f.name), dtype=np.float64)
            if arr.shape != want[f.name]:
                raise ShapeError(
                    f"algorithm matrix {f.name}: expected shape {want[f.name]} "
                    f"(N={N} agents, n={n} states, m={m} outputs, p={p}), got {arr.shape}"
                )
            if not np.all(np.isfinite(arr)):
                raise ShapeError(f"algorithm matrix {f.name}: every entry must be finite")
            arr.flags.writeable = False
            out[f.name] = arr
        return AlgorithmMatrices(**out)


def _zeros(N: int, n: int, m: int, p: int) -> dict[str, np.ndarray]:
    return {
        "Fy": np.zeros((N, n, m)), "Fn": np.zeros((N, n, m)), "f0": np.zeros((N, n)),
        "Hy": np.zeros((N, m, m)), "Ho": np.zeros((N, m, m)), "Hn": np.zeros((N, m, m)),
        "Hz": np.zeros((N, m, p)), "h0": np.zeros((N, m)), "Gz": np.zeros((N, p, p)),
        "Gy": np.zeros((N, p, m)), "Go": np.zeros((N, p, m)), "Gn": np.zeros((N, p, m)),
        "g0": np.zeros((N, p)),
    }  # fmt: skip


def _minus_L(models) -> np.ndarray:
    # The recipe of MODEL.md section 2: f_i = -L_i y_i makes the ideal model the nominal plant.
    return np.stack([-mdl.L for mdl in models])


class Algorithm:
    """Base class: a control algorithm maps agent models and a graph to linear-form matrices."""

    #: True when the navigator uses its own broadcast value (``u^s = -Lap yhat^s`` form).
    own_broadcast: bool = False
    #: True for consensus-type objectives (the centralized trigger assumes one).
    consensus_like: bool = False

    def matrices(self, models, graph) -> AlgorithmMatrices:  # pragma: no cover - interface
        """The :class:`AlgorithmMatrices` of this algorithm for ``models`` (one per agent) on
        ``graph``."""
        raise NotImplementedError


def _form(form: str) -> bool:
    if form not in ("own", "ideal"):
        raise InvalidArgumentError(
            f"form: expected 'own' (u_i = sum_j a_ij (yhat_j - yhat_i), Example 2) or 'ideal' "
            f"(u_i = sum_j a_ij (yhat_j - y_i), Example 1), got {form!r}"
        )
    return form == "own"


class Consensus(Algorithm):
    r"""Output consensus :math:`u_i = \sum_j a_{ij} (\hat y_j - \hat y_i)` with ``f_i = -L_i y_i``.

    Parameters
    ----------
    form : {"own", "ideal"}
        ``"own"`` (default, the paper's simulations, Example 2): the agent uses its own broadcast
        value, so ``u^s = -Lap yhat^s`` is piecewise constant. ``"ideal"`` (Example 1): the agent
        uses its own current output, ``u_i = sum_j a_ij (yhat_j - y_i)``.
    gain : float
        Multiplies the protocol (default 1).
    """

    consensus_like = True

    def __init__(self, form: str = "own", *, gain: float = 1.0) -> None:
        self.own_broadcast = _form(form)
        self.form = form
        self.gain = number(gain, "gain")

    def matrices(self, models, graph) -> AlgorithmMatrices:
        """``Fy = -L_i``, ``Hn = gain I`` and ``-gain d_i I`` on the own broadcast (``Ho``) or
        the own output (``Hy``), ``d_i`` the weighted in-degree."""
        N, n, m = len(models), models[0].n, models[0].m
        z = _zeros(N, n, m, 0)
        z["Fy"] = _minus_L(models)
        eye = np.eye(m)
        deg = graph.in_degree
        z["Hn"] = self.gain * np.broadcast_to(eye, (N, m, m)).copy()
        key = "Ho" if self.own_broadcast else "Hy"
        z[key] = -self.gain * deg[:, None, None] * eye
        return AlgorithmMatrices(**z)

    def __repr__(self) -> str:
        return f"Consensus(form={self.form!r}, gain={self.gain})"


class Formation(Consensus):
    r"""Consensus to offsets: :math:`u_i = \sum_j a_{ij} ((\hat y_j - d_j) - (\hat y_i - d_i))`.

    The outputs converge to ``c + d_i`` for a common ``c``.

    Parameters
    ----------
    offsets : array_like, shape (N, m) or (N,)
        Desired output offset ``d_i`` of each agent.
    form, gain
        As in :class:`Consensus`.
    """

    def __init__(self, offsets, form: str = "own", *, gain: float = 1.0) -> None:
        super().__init__(form, gain=gain)
        arr = np.asarray(offsets, dtype=np.float64)
        if arr.ndim == 1:
            arr = arr[:, None]
        if arr.ndim != 2 or not np.all(np.isfinite(arr)):
            raise ShapeError(f"offsets: expected a finite (N, m) array, got shape {arr.shape}")
        self.offsets = arr

    def matrices(self, models, graph) -> AlgorithmMatrices:
        """The consensus matrices with ``h0 = gain (Lap d)_i`` for the offsets ``d``."""
        mats = super().matrices(models, graph)
        N, m = len(models), models[0].m
        if self.offsets.shape != (N, m):
            raise ShapeError(
                f"offsets: expected shape (N, m) = ({N}, {m}), got {self.offsets.shape}"
            )
        # h0_i = gain * (d_i deg_i - sum_j a_ij d_j) = gain * (Lap d)_i
        h0 = self.gain * (graph.laplacian() @ self.offsets)
        return AlgorithmMatrices(**{**mats.__dict__, "h0": h0})

    def __repr__(self) -> str:
        return f"Formation(offsets={self.offsets.tolist()}, form={self.form!r}, gain={self.gain})"


class Stabilization(Algorithm):
    r"""Interconnected stabilization with an exponentially stable ideal system.

    The modelled interconnection is diffusive-free coupling :math:`f_i = -L_i y_i + \gamma
    \sum_j a_{ij} B_i \hat y_j` and the local law is :math:`u_i = -k y_i`. For the scalar agent the
    ideal system is :math:`x' = -(k I - \gamma A) x`, exponentially stable when
    :math:`k > \gamma \lambda_{max}(A)` (for example ``k > gamma * max degree``), which is where
    Proposition 5.1's O(epsilon) closeness of navigator and ideal model applies.

    Parameters
    ----------
    gain : float
        Local feedback gain ``k`` (default 2).
    coupling : float
        Interconnection strength ``gamma`` (default 0.5).
    """

    def __init__(self, gain: float = 2.0, coupling: float = 0.5) -> None:
        self.gain = number(gain, "gain")
        if not np.isfinite(coupling):
            raise InvalidArgumentError(f"coupling: must be finite, got {coupling!r}")
        self.coupling = float(coupling)

    def matrices(self, models, graph) -> AlgorithmMatrices:
        """``Fy = -L_i``, ``Fn = coupling B_i`` and ``Hy = -gain I``."""
        N, n, m = len(models), models[0].n, models[0].m
        z = _zeros(N, n, m, 0)
        z["Fy"] = _minus_L(models)
        z["Fn"] = self.coupling * np.stack([mdl.B for mdl in models])
        z["Hy"] = -self.gain * np.broadcast_to(np.eye(m), (N, m, m)).copy()
        return AlgorithmMatrices(**z)

    def __repr__(self) -> str:
        return f"Stabilization(gain={self.gain}, coupling={self.coupling})"


class LinearAlgorithm(Algorithm):
    """A user-defined linear protocol given by its matrices (see the module docstring).

    Each keyword is an array of the shape listed in :class:`AlgorithmMatrices`, or a single
    agent's matrix (broadcast to every agent); omitted ones are zero. ``p`` is the controller
    state dimension. ``f_minus_L=True`` (default) adds ``-L_i`` to ``Fy`` (the recipe of
    MODEL.md section 2).
    """

    _KEYS = ("Fy", "Fn", "f0", "Hy", "Ho", "Hn", "Hz", "h0", "Gz", "Gy", "Go", "Gn", "g0")

    def __init__(
        self, *, p: int = 0, own_broadcast: bool = False, f_minus_L: bool = True, **matrices
    ) -> None:
        unknown = sorted(set(matrices) - set(self._KEYS))
        if unknown:
            raise ArgumentTypeError(
                f"LinearAlgorithm: unknown keyword(s) {unknown}; valid are {list(self._KEYS)}, "
                "p, own_broadcast, f_minus_L"
            )
        if not isinstance(p, int | np.integer) or isinstance(p, bool) or p < 0:
            raise ArgumentTypeError(f"p: expected a non-negative int, got {p!r}")
        self.p = int(p)
        self.own_broadcast = bool(own_broadcast)
        self.f_minus_L = bool(f_minus_L)
        self._given = {k: np.asarray(v, dtype=np.float64) for k, v in matrices.items()}

    def matrices(self, models, graph) -> AlgorithmMatrices:
        """The given matrices broadcast to every agent (zeros elsewhere), plus ``-L_i`` in ``Fy``
        when ``f_minus_L``."""
        N, n, m = len(models), models[0].n, models[0].m
        z = _zeros(N, n, m, self.p)
        for k, v in self._given.items():
            target = z[k].shape
            try:
                z[k] = np.broadcast_to(v, target).copy()
            except ValueError as exc:
                raise ShapeError(
                    f"{k}: expected shape {target} or {target[1:]} (one agent's matrix), "
                    f"got {v.shape}"
                ) from exc
        if self.f_minus_L:
            z["Fy"] = z["Fy"] + _minus_L(models)
        return AlgorithmMatrices(**z)

    def __repr__(self) -> str:
        return f"LinearAlgorithm(p={self.p}, given={sorted(self._given)})"
