r"""Uncertainties :math:`\Delta_i(t, y)` of the real plant (MODEL.md section 3), as terms.

Each term is data the compiled integrator evaluates (a code and per-agent parameters), so sums of
terms cost nothing extra. Parameters may be fixed numbers or :class:`Uniform` ranges, drawn per
agent at every episode from a seeded generator (``sample``): that is how a *family* of
uncertainties is given. Each term reports its Lipschitz constant in the infinity norm of the
stacked outputs on a box :math:`\|y\|_\infty \le \rho` and
:math:`B_\Delta = \sup_t \|\Delta(t, 0)\|`,
or ``math.inf`` when none exists (the bound (19) is then infinite).

Names registered for configuration files and the command line: ``zero``, ``quadratic``,
``paper_I``, ``paper_II`` (see :func:`make_uncertainty`); :func:`register_uncertainty` adds more.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from navenv import _callbacks
from navenv import _kernel as K
from navenv.errors import (
    ArgumentTypeError,
    InvalidArgumentError,
    ShapeError,
    UncertaintyError,
    UnknownNameError,
)

__all__ = [
    "Bias",
    "Callback",
    "Compiled",
    "Coupling",
    "Linear",
    "PaperI",
    "PaperII",
    "Sinusoid",
    "Sum",
    "Uncertainty",
    "Uniform",
    "Zero",
    "make_uncertainty",
    "quadratic",
    "register_uncertainty",
    "uncertainty_names",
]


@dataclass(frozen=True)
class Uniform:
    """A parameter drawn uniformly from ``[low, high]`` per agent (and component) per episode."""

    low: float
    high: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.low) and np.isfinite(self.high) and self.low <= self.high):
            raise InvalidArgumentError(
                f"Uniform: need finite low <= high, got low={self.low!r}, high={self.high!r}"
            )

    @property
    def abs_max(self) -> float:
        """``max(|low|, |high|)``: the largest magnitude a draw can have."""
        return max(abs(self.low), abs(self.high))


@dataclass(frozen=True)
class Term:
    """One term as the integrator sees it: a code, two integer options, a parameter count."""

    code: int
    size: int
    act: int = 0
    relative: int = 0


class Uncertainty:
    """Base class. Subclasses define ``terms``, ``sample``, ``lipschitz`` and ``bias_bound``."""

    def make_callback(self, N: int, n: int) -> Callable | None:
        """A checked Python callable for the plain-Python integrator, or None (compiled)."""
        return None

    def addresses(self, N: int, n: int, m: int) -> list[int]:
        """Per term of :meth:`terms`, the C address of a compiled user term in this process
        (:class:`Compiled`), 0 for the built-in ones."""
        return [0] * len(self.terms(N, n, m))

    def terms(self, N: int, n: int, m: int) -> list[Term]:
        """The term table for N agents with n states and m outputs: one :class:`Term` per term,
        each reading its ``size`` values of :meth:`sample`'s parameters, in order."""
        raise NotImplementedError

    def sample(self, rng: np.random.Generator, N: int, n: int, m: int) -> np.ndarray:
        """Concatenated parameters of ``terms`` for one episode (1-D float64)."""
        raise NotImplementedError

    def lipschitz(self, rho: float, graph, m: int = 1) -> float:
        """Lipschitz constant of Delta in the inf-norm of stacked y on ``||y|| <= rho``."""
        raise NotImplementedError

    def bias_bound(self) -> float:
        """``sup_t ||Delta(t, 0)||_inf``."""
        raise NotImplementedError

    @property
    def is_random(self) -> bool:
        """True when ``sample`` depends on the generator (a family)."""
        return False

    def check(self, N: int, n: int, m: int) -> None:
        """Raise if this uncertainty cannot act on N agents with n states and m outputs."""
        expected = sum(t.size for t in self.terms(N, n, m))
        params = self.sample(np.random.default_rng(0), N, n, m)
        if params.shape != (expected,):
            raise ShapeError(
                f"uncertainty {self!r}: its parameters do not fit N={N} agents with n={n} "
                f"states and m={m} outputs"
            )

    def __add__(self, other: Uncertainty) -> Uncertainty:
        if not isinstance(other, Uncertainty):
            return NotImplemented
        return Sum(self, other)


def _param(value, name: str):
    if isinstance(value, Uniform):
        return value
    if isinstance(value, bool | str) or value is None:
        raise ArgumentTypeError(f"{name}: expected a number, an array or Uniform, got {value!r}")
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise InvalidArgumentError(f"{name}: every value must be finite, got {value!r}")
    return arr


def _draw(spec, shape: tuple[int, ...], rng: np.random.Generator, name: str) -> np.ndarray:
    if isinstance(spec, Uniform):
        return rng.uniform(spec.low, spec.high, size=shape)
    if spec.ndim == 1 and spec.shape[0] == shape[0] and len(shape) > 1:
        # One value per agent: the same for every component.
        spec = spec.reshape((shape[0],) + (1,) * (len(shape) - 1))
    try:
        return np.broadcast_to(spec, shape).astype(np.float64)
    except ValueError as exc:
        raise ShapeError(
            f"{name}: shape {spec.shape} does not broadcast to {shape} (agents x components)"
        ) from exc


def _abs_max(spec) -> float:
    if isinstance(spec, Uniform):
        return spec.abs_max
    return float(np.max(np.abs(spec), initial=0.0))


class Zero(Uncertainty):
    """No uncertainty: the real plant is the nominal model."""

    def terms(self, N, n, m):
        """No terms."""
        return []

    def sample(self, rng, N, n, m):
        """No parameters (an empty array)."""
        return np.zeros(0)

    def lipschitz(self, rho, graph, m=1):
        """0."""
        return 0.0

    def bias_bound(self):
        """0."""
        return 0.0

    def __repr__(self):
        return "Zero()"


class Bias(Uncertainty):
    """Constant disturbance ``Delta_i = c_i`` (number, (N,), (N, n) array or :class:`Uniform`)."""

    def __init__(self, value) -> None:
        self.value = _param(value, "value")

    def terms(self, N, n, m):
        """One bias term of ``N * n`` parameters."""
        return [Term(K.UNC_BIAS, N * n)]

    def sample(self, rng, N, n, m):
        """The value drawn or broadcast to (N, n), flattened to (N * n,)."""
        return _draw(self.value, (N, n), rng, "value").ravel()

    def lipschitz(self, rho, graph, m=1):
        """0: the bias does not depend on y."""
        return 0.0

    def bias_bound(self):
        """The largest ``|value|`` (for :class:`Uniform`, its largest magnitude)."""
        return _abs_max(self.value)

    @property
    def is_random(self):
        """True when ``value`` is a :class:`Uniform`."""
        return isinstance(self.value, Uniform)

    def __repr__(self):
        return f"Bias({self.value!r})"


class Sinusoid(Uncertainty):
    """``Delta_i = a_i sin(w_i t + phi_i)`` per state component (numbers, arrays or Uniform)."""

    def __init__(self, amplitude, frequency, phase=0.0) -> None:
        self.amplitude = _param(amplitude, "amplitude")
        self.frequency = _param(frequency, "frequency")
        self.phase = _param(phase, "phase")

    def terms(self, N, n, m):
        """One sine term of ``3 * N * n`` parameters."""
        return [Term(K.UNC_SINE, 3 * N * n)]

    def sample(self, rng, N, n, m):
        """``(amplitude, frequency, phase)`` per agent and state, (N, n, 3) flattened."""
        shape = (N, n)
        a = _draw(self.amplitude, shape, rng, "amplitude")
        w = _draw(self.frequency, shape, rng, "frequency")
        ph = _draw(self.phase, shape, rng, "phase")
        return np.stack([a, w, ph], axis=-1).ravel()

    def lipschitz(self, rho, graph, m=1):
        """0: the sinusoid does not depend on y."""
        return 0.0

    def bias_bound(self):
        """The largest ``|amplitude|``."""
        return _abs_max(self.amplitude)

    @property
    def is_random(self):
        """True when the amplitude, frequency or phase is a :class:`Uniform`."""
        return any(isinstance(v, Uniform) for v in (self.amplitude, self.frequency, self.phase))

    def __repr__(self):
        return f"Sinusoid({self.amplitude!r}, {self.frequency!r}, {self.phase!r})"


class _GainTerm(Uncertainty):
    """A term proportional to a gain that vanishes at y = 0 (so B_Delta = 0)."""

    gain: np.ndarray | Uniform

    def bias_bound(self):
        return 0.0

    @property
    def is_random(self):
        return isinstance(self.gain, Uniform)


class Linear(_GainTerm):
    """Parametric (matched or unmatched) linear term ``Delta_i = K_i y_i``, ``K_i`` (n, m).

    ``gain`` is a number (times ones), an (n, m) or (N, n, m) array, or :class:`Uniform`.
    """

    def __init__(self, gain) -> None:
        self.gain = _param(gain, "gain")

    def terms(self, N, n, m):
        """One linear term of ``N * n * m`` parameters."""
        return [Term(K.UNC_LINEAR, N * n * m)]

    def sample(self, rng, N, n, m):
        """The gain drawn or broadcast to (N, n, m), flattened to (N * n * m,)."""
        return _draw(self.gain, (N, n, m), rng, "gain").ravel()

    def lipschitz(self, rho, graph, m=1):
        """The largest row sum of ``|K_i|`` (a number or :class:`Uniform` gain: its largest
        magnitude times m); independent of ``rho``."""
        if isinstance(self.gain, Uniform):
            return self.gain.abs_max * m
        g = np.abs(np.asarray(self.gain))
        if g.ndim < 2:
            return float(g.max(initial=0.0)) * m
        return float(np.max(g.sum(axis=-1)))

    def __repr__(self):
        return f"Linear({self.gain!r})"


_ACTIVATIONS = {
    "identity": K.ACT_IDENTITY,
    "square": K.ACT_SQUARE,
    "tanh": K.ACT_TANH,
    "sin": K.ACT_SIN,
}


class Coupling(_GainTerm):
    r"""Physical coupling with neighbours: :math:`\Delta_i = \sum_j a_{ij} G_i\, \phi(y_j - r y_i)`.

    Parameters
    ----------
    gain : number, (n, m) / (N, n, m) array or Uniform
        ``G_i``.
    activation : {"identity", "square", "tanh", "sin"}
        Elementwise ``phi``; ``tanh``, ``sin`` and ``identity`` are globally Lipschitz, ``square``
        only on a box.
    relative : bool
        ``r = 1`` (springs: depends on ``y_j - y_i``) or ``r = 0`` (depends on ``y_j``).
    """

    def __init__(self, gain, activation: str = "tanh", *, relative: bool = False) -> None:
        self.gain = _param(gain, "gain")
        if activation not in _ACTIVATIONS:
            raise UnknownNameError(
                f"activation: unknown {activation!r}; valid are {sorted(_ACTIVATIONS)}"
            )
        self.activation = activation
        self.relative = bool(relative)

    def terms(self, N, n, m):
        """One coupling term of ``N * n * m`` parameters, with the activation and ``relative``
        as its options."""
        return [Term(K.UNC_COUPLING, N * n * m, _ACTIVATIONS[self.activation], int(self.relative))]

    def sample(self, rng, N, n, m):
        """The gain drawn or broadcast to (N, n, m), flattened to (N * n * m,)."""
        return _draw(self.gain, (N, n, m), rng, "gain").ravel()

    def lipschitz(self, rho, graph, m=1):
        """``|G| m slope factor max_i d_i`` on the box: ``slope`` the activation's (``2 vmax`` for
        ``square``, with ``vmax`` = 2 rho when relative, else rho; 1 otherwise), ``factor`` 2
        when relative, else 1, and ``d_i`` the weighted in-degree."""
        vmax = 2.0 * rho if self.relative else rho
        slope = 2.0 * vmax if self.activation == "square" else 1.0
        g = _abs_max(self.gain)
        factor = 2.0 if self.relative else 1.0
        return float(g * m * slope * factor * np.max(graph.in_degree, initial=0.0))

    def __repr__(self):
        return f"Coupling({self.gain!r}, {self.activation!r}, relative={self.relative})"


def quadratic(gain: float = 0.2) -> Coupling:
    """The paper's Experiment 1 uncertainty ``Delta_i = sum_{j in N_i} 0.2 x_j^2``."""
    return Coupling(gain, "square")


class _PaperTerm(Uncertainty):
    code = -1

    def check(self, N, n, m):
        if (N, n, m) != (4, 1, 1):
            raise InvalidArgumentError(
                f"{type(self).__name__}: defined for the paper's 4 scalar agents only "
                f"(N=4, n=m=1), got N={N}, n={n}, m={m}"
            )

    def terms(self, N, n, m):
        return [Term(self.code, 0)]

    def sample(self, rng, N, n, m):
        return np.zeros(0)

    def __repr__(self):
        return f"{type(self).__name__}()"


class PaperI(_PaperTerm):
    r"""Experiment 2, uncertainty I (MODEL.md section 7); :math:`x_4^{0.3}` is
    :math:`\mathrm{sign}(x_4)|x_4|^{0.3}`, which is not Lipschitz at 0."""

    code = K.UNC_PAPER_I

    def lipschitz(self, rho, graph, m=1):
        """``math.inf``: :math:`x_4^{0.3}` is not Lipschitz at 0."""
        return math.inf

    def bias_bound(self):
        """0.2."""
        return 0.2


class PaperII(_PaperTerm):
    """Experiment 2, uncertainty II (MODEL.md section 7)."""

    code = K.UNC_PAPER_II

    def lipschitz(self, rho, graph, m=1):
        """The largest row sum of ``|dDelta_i/dx|`` on the box ``|x_i| <= rho``."""
        # Row sums of |dDelta_i/dx| on the box: the largest is Delta_2's 1 + 2 rho + 3 rho^2.
        return float(max(2 * rho + 1, 1 + 2 * rho + 3 * rho**2, 6 * rho, 2.0))

    def bias_bound(self):
        """0: the uncertainty vanishes at x = 0."""
        return 0.0


class Callback(Uncertainty):
    """A user function ``fn(t, y) -> Delta`` with ``y`` (N, m) and ``Delta`` (N, n).

    Compiled code cannot call Python, so a network holding one runs on the plain-Python build
    of the same integrator (much slower: prefer the built-in terms where they fit). Give
    ``lipschitz`` and ``bias_bound`` if you know them; otherwise the bound (19) is infinite.
    """

    def __init__(self, fn: Callable, *, lipschitz: float | None = None, bias_bound=None) -> None:
        if not callable(fn):
            raise ArgumentTypeError(f"fn: expected a callable (t, y) -> Delta, got {fn!r}")
        self.fn = fn
        self._lipschitz = math.inf if lipschitz is None else float(lipschitz)
        self._bias = math.inf if bias_bound is None else float(bias_bound)

    def terms(self, N, n, m):
        """No compiled terms: the callback runs on the plain-Python integrator."""
        return []

    def sample(self, rng, N, n, m):
        """No parameters (an empty array)."""
        return np.zeros(0)

    def make_callback(self, N: int, n: int):
        """``fn`` wrapped to check its result: (N, n) (or flat (N * n,)) and finite, else
        :class:`~navenv.errors.UncertaintyError`."""
        fn = self.fn
        shape = (N, n)
        flat_ok = {(N * n,)} | ({(N,)} if n == 1 else set())

        def call(t, y, _b):
            out = np.asarray(fn(t, y), dtype=np.float64)
            if out.shape != shape:
                if out.shape not in flat_ok:
                    raise UncertaintyError(
                        f"uncertainty callback returned shape {out.shape} at t={t}; expected "
                        f"{shape} (agents x states)" + (f" or ({N},)" if n == 1 else "")
                    )
                out = out.reshape(shape)
            if not np.all(np.isfinite(out)):
                raise UncertaintyError(
                    f"uncertainty callback returned non-finite values at t={t}: {out.tolist()}"
                )
            return out

        return call

    def lipschitz(self, rho, graph, m=1):
        """The ``lipschitz`` given at construction (``math.inf`` when none was)."""
        return self._lipschitz

    def bias_bound(self):
        """The ``bias_bound`` given at construction (``math.inf`` when none was)."""
        return self._bias

    def __repr__(self):
        return f"Callback({getattr(self.fn, '__name__', self.fn)!r})"


class Compiled(Uncertainty):
    """A compiled term of your own: ``fn(t, y, p) -> Delta`` with ``y`` (N, m) the real
    outputs, ``p`` its parameters (a 1-D array) and ``Delta`` (N, n), run inside the compiled
    integrator (no plain-Python build, unlike :class:`Callback`).

    ``fn`` is a numba function (a plain Python one is jitted). For each network shape it is
    compiled once per process into a C callback that the kernel calls through its address, so
    adding it costs its own compile of about a second, never the kernel's; a network holding
    it runs the generic compiled integrator (the generated per-network steps inline only the
    built-in terms). ``params``: numbers or :class:`Uniform` ranges, drawn per episode like
    the built-in terms' parameters. Give ``lipschitz`` (in the inf-norm of the stacked outputs
    on ``||y|| <= rho``, a function of ``rho`` or a number) and ``bias_bound`` if you know them;
    otherwise the bound (19) is infinite. A pickled network carries ``fn`` by reference (as
    pickle does functions), never the callback's address."""

    def __init__(self, fn: Callable, params=(), *, lipschitz=None, bias_bound=None) -> None:
        if not callable(fn):
            raise ArgumentTypeError(f"fn: expected a function (t, y, p) -> Delta, got {fn!r}")
        if isinstance(params, str) or not hasattr(params, "__len__"):
            raise ArgumentTypeError(f"params: expected a sequence of numbers or Uniform, got "
                                    f"{params!r}")  # fmt: skip
        self.fn = _callbacks.jitted(fn)
        self.params = tuple(
            v if isinstance(v, Uniform) else float(_param(v, f"params[{k}]"))
            for k, v in enumerate(params))  # fmt: skip
        if lipschitz is not None and not callable(lipschitz):
            lipschitz = float(lipschitz)
        self._lipschitz = math.inf if lipschitz is None else lipschitz
        self._bias = math.inf if bias_bound is None else float(bias_bound)

    def terms(self, N, n, m):
        """One term of ``len(params)`` parameters (its address is filled in per process)."""
        return [Term(K.UNC_PLUGIN, len(self.params), 0, len(self.params))]

    def addresses(self, N, n, m):
        """The address of ``fn``'s callback for this shape, compiled on first use."""
        return [_term_address(self.fn, N, n, m, len(self.params))]

    def sample(self, rng, N, n, m):
        """The parameters, each ``Uniform`` drawn from ``rng``."""
        return np.array([rng.uniform(v.low, v.high) if isinstance(v, Uniform) else v
                         for v in self.params], dtype=np.float64)  # fmt: skip

    def check(self, N, n, m):
        """``fn`` compiles for this shape and returns a finite (N, n) array at y = 0."""
        super().check(N, n, m)
        try:
            out = np.asarray(self.fn(0.0, np.zeros((N, m)), self.sample(
                np.random.default_rng(0), N, n, m)))  # fmt: skip
        except Exception as exc:
            raise UncertaintyError(
                f"Compiled: {self._name()}(t, y, p) with y of shape ({N}, {m}) and "
                f"{len(self.params)} parameters failed: "
                f"{str(exc).splitlines()[0] if str(exc) else exc!r}"
            ) from None
        if out.shape != (N, n) or not np.all(np.isfinite(out)):
            raise UncertaintyError(
                f"Compiled: {self._name()} must return a finite ({N}, {n}) array (agents x "
                f"states), got shape {out.shape} at t = 0, y = 0"
            )
        self.addresses(N, n, m)

    def lipschitz(self, rho, graph, m=1):
        """The ``lipschitz`` given at construction (``math.inf`` when none was)."""
        f = self._lipschitz
        return float(f(rho)) if callable(f) else f

    def bias_bound(self):
        """The ``bias_bound`` given at construction (``math.inf`` when none was)."""
        return self._bias

    @property
    def is_random(self):
        """True when a parameter is a ``Uniform`` range."""
        return any(isinstance(v, Uniform) for v in self.params)

    def _name(self):
        return getattr(self.fn, "__name__", repr(self.fn))

    def __repr__(self):
        return f"Compiled({self._name()}, {list(self.params)!r})"


def _term_address(fn, N: int, n: int, m: int, k: int) -> int:
    import numba

    carray = numba.carray

    def callback(t, yp, pp, op):
        out = carray(op, (N, n))
        out[:, :] = fn(t, carray(yp, (N, m)), carray(pp, (k,)))

    def python_form(t, y, p, out):
        out[:] = np.asarray(fn(t, y.reshape(N, m), p[:k]), dtype=np.float64).reshape(-1)

    def error(exc):
        return UncertaintyError(
            f"Compiled: {getattr(fn, '__name__', fn)!r} does not compile as fn(t, y, p) -> Delta "
            f"with y ({N}, {m}), p ({k},) and Delta ({N}, {n}) (numba says: "
            f"{str(exc).splitlines()[0]})"
        )

    return _callbacks.address(("uncertainty", fn, N, n, m, k), K.UNC_SIGNATURE, callback,
                              python_form, error)  # fmt: skip


class Sum(Uncertainty):
    """The sum of several uncertainties (``a + b`` builds one)."""

    def __init__(self, *parts: Uncertainty) -> None:
        flat: list[Uncertainty] = []
        for p in parts:
            if not isinstance(p, Uncertainty):
                raise ArgumentTypeError(f"Sum: every part must be an Uncertainty, got {p!r}")
            flat.extend(p.parts if isinstance(p, Sum) else [p])
        callbacks = [p for p in flat if isinstance(p, Callback)]
        if len(callbacks) > 1:
            raise InvalidArgumentError("Sum: at most one Callback term is supported")
        self.parts = tuple(flat)

    def terms(self, N, n, m):
        """The parts' terms, concatenated in order."""
        return [t for p in self.parts for t in p.terms(N, n, m)]

    def sample(self, rng, N, n, m):
        """The parts' parameters, concatenated in order."""
        chunks = [p.sample(rng, N, n, m) for p in self.parts]
        return np.concatenate(chunks) if chunks else np.zeros(0)

    def check(self, N, n, m):
        """Check every part, then the sum as a whole."""
        for p in self.parts:
            p.check(N, n, m)
        super().check(N, n, m)

    def addresses(self, N, n, m):
        """The parts' addresses, concatenated in order."""
        return [a for p in self.parts for a in p.addresses(N, n, m)]

    def make_callback(self, N, n):
        """The callback of the part that is a :class:`Callback`, or None."""
        for p in self.parts:
            if isinstance(p, Callback):
                return p.make_callback(N, n)
        return None

    def lipschitz(self, rho, graph, m=1):
        """The sum of the parts' Lipschitz constants."""
        return float(sum(p.lipschitz(rho, graph, m) for p in self.parts))

    def bias_bound(self):
        """The sum of the parts' bias bounds."""
        return float(sum(p.bias_bound() for p in self.parts))

    @property
    def is_random(self):
        """True when any part is random."""
        return any(p.is_random for p in self.parts)

    def __repr__(self):
        return " + ".join(repr(p) for p in self.parts)


_REGISTRY: dict[str, Callable[[], Uncertainty]] = {
    "zero": Zero,
    "quadratic": quadratic,
    "paper_I": PaperI,
    "paper_II": PaperII,
}


def register_uncertainty(name: str, factory: Callable[[], Uncertainty], *,
                         overwrite: bool = False) -> None:  # fmt: skip
    """Register ``factory`` (no arguments, returns an Uncertainty) under ``name``, in this
    process (a CLI in another process sees it only if it imports the registering module). A
    registered name, built-in ones included, is replaced only with ``overwrite=True``."""
    if not isinstance(name, str) or not name:
        raise ArgumentTypeError(f"name: expected a non-empty string, got {name!r}")
    if not callable(factory):
        raise ArgumentTypeError(f"factory: expected a callable, got {factory!r}")
    if name in _REGISTRY and not overwrite:
        raise InvalidArgumentError(
            f"uncertainty {name!r} is already registered; choose another name, or pass "
            "overwrite=True to replace it"
        )
    _REGISTRY[name] = factory


def uncertainty_names() -> list[str]:
    """Registered names."""
    return sorted(_REGISTRY)


def make_uncertainty(spec) -> Uncertainty:
    """An :class:`Uncertainty` from itself, a registered name, or a callable ``(t, y) -> Delta``."""
    if isinstance(spec, Uncertainty):
        return spec
    if spec is None:
        return Zero()
    if isinstance(spec, str):
        try:
            factory = _REGISTRY[spec]
        except KeyError:
            raise UnknownNameError(
                f"uncertainty: unknown name {spec!r}; registered names are {uncertainty_names()}"
            ) from None
        made = factory()
        if not isinstance(made, Uncertainty):
            raise ArgumentTypeError(
                f"uncertainty: the factory registered as {spec!r} returned {made!r}, not an "
                "Uncertainty"
            )
        return made
    if callable(spec):
        return Callback(spec)
    raise ArgumentTypeError(
        f"uncertainty: expected an Uncertainty, a registered name {uncertainty_names()} or a "
        f"callable (t, y) -> Delta, got {spec!r}"
    )
