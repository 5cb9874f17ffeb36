r"""Broadcast triggers (MODEL.md section 4), decided from navigator signals only.

Each trigger is data for the integrator: a kind and per-agent parameters. The integrator fires
agent ``i`` when its trigger function :math:`\phi_i \ge 0` and locates the instant inside the
substep (Illinois regula falsi on the RK4 step size, to ``1e-10 dt`` in time or ``1e-13`` in
:math:`\phi`), splits the step there, applies the broadcast and continues, so there is no
O(dt) lag. :func:`sampled` checks a trigger only every ``h`` seconds instead (periodic
event-triggered control). All agents broadcast at ``t = 0``, and those broadcasts count.

Every trigger also states its rule as vectorised numpy (:meth:`Trigger.phi`, :meth:`Trigger.fires`
and, for the triggers that compare the gap with a threshold, :meth:`Trigger.threshold`): the
same formula as the compiled ``trigger_phi`` of ``navenv._kernel``, evaluated on arrays of
signals with any leading batch shape ``(...)`` and the agents last. The policies of ``agents``
use these, so each rule's threshold formula exists once outside the compiled kernel (and
``tests/test_agents.py`` checks that the two agree).
"""

from __future__ import annotations

import numpy as np

from navenv import _kernel as K
from navenv._checks import integer_ratio, number
from navenv.errors import ArgumentTypeError, InvalidArgumentError, ShapeError

__all__ = [
    "Centralized",
    "DecayingEvent",
    "Event",
    "Never",
    "Periodic",
    "StateEvent",
    "Trigger",
    "sampled",
]


def _positive(value, name: str, *, allow_zero: bool = False) -> float:
    return number(value, name, allow_zero=allow_zero)


def _per_agent(value, name: str, *, allow_zero: bool = False) -> np.ndarray | float:
    if np.ndim(value) == 0:
        return _positive(value, name, allow_zero=allow_zero)
    if np.ndim(value) != 1:
        raise ShapeError(
            f"{name}: expected a number or one value per agent (N,), got shape {np.shape(value)}"
        )
    checked = [_positive(v, f"{name}[{k}]", allow_zero=allow_zero) for k, v in enumerate(value)]
    arr = np.array(checked, dtype=np.float64)  # a copy: the caller's array stays writeable
    arr.flags.writeable = False
    return arr


def _column(value, N: int, name: str) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (N,)) if np.ndim(value) == 0 else (
        np.asarray(value, dtype=np.float64)
    )
    if arr.shape != (N,):
        raise ShapeError(f"{name}: expected one value per agent ({N},), got {arr.shape}")
    return arr


def _time(t) -> np.ndarray:
    """Time ``(...)`` as a float64 array with a trailing agent axis ``(..., 1)``."""
    return np.asarray(t, dtype=np.float64)[..., None]


def _need(value, name: str, trigger) -> np.ndarray:
    if value is None:
        raise InvalidArgumentError(f"{trigger!r}: phi needs the signal {name!r}")
    return np.asarray(value, dtype=np.float64)


#: Signals every rule's ``phi`` accepts (each rule reads the ones it needs).
SIGNALS = frozenset(
    ("t", "gap_inf", "last_time", "lap_hat_inf", "gap_norm2", "lap_y_norm2", "lapnorm", "dt", "N")
)


def _check_signals(signals) -> None:
    unknown = sorted(set(signals) - SIGNALS)
    if unknown:
        raise ArgumentTypeError(
            f"trigger rule: unknown signal(s) {unknown}; valid are {sorted(SIGNALS)}"
        )


class Trigger:
    r"""Base class: ``kind`` for the integrator and ``params(N)`` of shape (N, k).

    The numpy form of the rule, :meth:`phi`, takes keyword signals (arrays whose leading shape
    ``(...)`` is any batch shape; ``(..., N)`` is one value per agent):

    ``t`` (...,)
        time of the check;
    ``gap_inf`` (..., N)
        :math:`\|y_i^s(t) - \hat y_i^s\|_\infty`, the gap to the agent's last broadcast;
    ``last_time`` (..., N)
        the agent's last broadcast instant (periodic);
    ``lap_hat_inf`` (..., N)
        :math:`\|(Lap\,\hat y^s)_i\|_\infty` from held values (state-dependent);
    ``gap_norm2``, ``lap_y_norm2`` (...,)
        :math:`\|\hat y^s - y^s\|_2` and :math:`\|(Lap \otimes I) y^s\|_2` stacked over the
        agents, with ``lapnorm`` :math:`\|Lap\|_2` (centralized);
    ``dt``
        the substep (time-based triggers fire within ``TIME_TOL_REL * dt`` of their due time).

    It returns :math:`\phi` of shape (..., N); the agent fires where :math:`\phi \ge 0`.
    """

    kind: int = K.TRIG_NONE
    #: Checked only every ``every`` seconds (None: continuously, with event location).
    every: float | None = None

    def params(self, N: int) -> np.ndarray:
        return np.zeros((N, 0))

    def sample_every(self, dt: float) -> int:
        """Check period in substeps (0: continuous); ``every`` must be a multiple of ``dt``."""
        if self.every is None:
            return 0
        return integer_ratio(
            self.every, dt, f"sampled: h / dt (h = {self.every}, dt = {dt})",
            "choose h a multiple of the substep, for example h = {k}",
        )

    def check(self, network) -> None:
        """Raise if this trigger cannot be used on ``network``."""

    #: True for the triggers of the form ``gap_inf >= threshold`` (:meth:`threshold` defined).
    gap_threshold: bool = False

    def threshold(self, t, lap_hat_inf=None, *, N: int | None = None) -> np.ndarray:
        r"""The gap threshold :math:`\varepsilon_i` in force at time ``t`` (..., N).

        Only for gap-threshold triggers (``gap_threshold`` True); ``N`` gives the agent axis
        when no per-agent signal fixes it."""
        raise InvalidArgumentError(
            f"{self!r} does not compare the gap with a threshold, so it has no threshold"
        )

    def phi(self, *, t, gap_inf=None, last_time=None, lap_hat_inf=None, gap_norm2=None,
            lap_y_norm2=None, lapnorm: float = 1.0, dt: float = 1e-3, N: int | None = None):
        """The trigger function (..., N) at time ``t`` (numpy form of ``_kernel.trigger_phi``).

        ``N`` gives the agent axis for the triggers that read no per-agent signal."""
        shape = self._agent_shape(t, gap_inf, last_time, lap_hat_inf, N)
        return np.full(shape, -1.0)

    def fires(self, **signals) -> np.ndarray:
        """Boolean (..., N): where :meth:`phi` is ``>= 0``."""
        _check_signals(signals)
        return self.phi(**signals) >= 0.0

    @staticmethod
    def _agent_shape(t, gap_inf, last_time, lap_hat_inf, N) -> tuple:
        for v in (gap_inf, last_time, lap_hat_inf):
            if v is not None:
                return np.shape(v)
        if N is None:
            raise InvalidArgumentError("phi: give a per-agent signal or N")
        return (*np.shape(t), int(N))


class Never(Trigger):
    """Only the broadcasts at ``t = 0`` (the navigators then run open loop)."""

    def __repr__(self) -> str:
        return "Never()"


class Periodic(Trigger):
    """All agents broadcast every ``period`` seconds (the paper's trigger (1), T = 0.5)."""

    kind = K.TRIG_PERIODIC

    def __init__(self, period: float) -> None:
        self.period = _positive(period, "period")

    def params(self, N):
        return _column(self.period, N, "period")[:, None].copy()

    def phi(self, *, t, last_time=None, dt: float = 1e-3, **rest):
        _check_signals(rest)
        # Due at the next multiple of the period after the last broadcast (as in the kernel).
        last = _need(last_time, "last_time", self)
        T = self.period
        due = (np.floor(last / T + 0.5) + 1.0) * T
        return _time(t) - due + K.TIME_TOL_REL * dt

    def __repr__(self):
        return f"Periodic({self.period})"


class Event(Trigger):
    r"""The paper's distributed trigger: broadcast when :math:`\|y_i^s - \hat y_i^s\|_\infty`
    reaches :math:`\varepsilon_i` (a number or one per agent; :math:`\varepsilon_i > 0`).

    ``eps_low`` (``0 < eps_low < eps``) makes it the delay-tolerant trigger of MODEL.md
    section 4: it fires at ``eps_low``, and ``eps`` is the gap the receivers are promised while
    a packet travels (``navenv.channels.delay_tolerance``).
    """

    kind = K.TRIG_EVENT

    def __init__(self, eps, *, eps_low=None) -> None:
        self.eps = _per_agent(eps, "eps")
        self.eps_low = None
        if eps_low is not None:
            low = _per_agent(eps_low, "eps_low")
            if np.any(np.asarray(low) >= np.asarray(self.eps)):
                raise InvalidArgumentError(
                    f"eps_low: must be below eps (the gap promised to receivers), got "
                    f"eps_low={eps_low!r} and eps={eps!r}"
                )
            self.eps_low = low

    gap_threshold = True

    @property
    def firing_level(self):
        """The threshold the gap is compared with: ``eps_low`` when given, else ``eps``."""
        return self.eps if self.eps_low is None else self.eps_low

    def params(self, N):
        return _column(self.firing_level, N, "eps")[:, None].copy()

    def threshold(self, t, lap_hat_inf=None, *, N=None):
        eps = np.asarray(self.firing_level, dtype=np.float64)
        shape = self._agent_shape(t, None, None, lap_hat_inf, N if N is not None else eps.size)
        return np.broadcast_to(eps, shape).copy()

    def phi(self, *, t, gap_inf=None, lap_hat_inf=None, **rest):
        _check_signals(rest)
        gap = _need(gap_inf, "gap_inf", self)
        return gap - self.threshold(t, lap_hat_inf, N=gap.shape[-1])

    def __repr__(self):
        if self.eps_low is None:
            return f"Event({self.eps!r})"
        return f"Event({self.eps!r}, eps_low={self.eps_low!r})"


class DecayingEvent(Trigger):
    r"""Time-decaying threshold :math:`\varepsilon(t) = c_0 + c_1 e^{-\alpha t}`.

    From Seyboth, Dimarogonas and Johansson (2013).
    """

    kind = K.TRIG_DECAYING

    def __init__(self, c0: float, c1: float, alpha: float) -> None:
        self.c0 = _positive(c0, "c0")
        self.c1 = _positive(c1, "c1", allow_zero=True)
        self.alpha = _positive(alpha, "alpha", allow_zero=True)

    gap_threshold = True

    def params(self, N):
        return np.tile([self.c0, self.c1, self.alpha], (N, 1)).astype(np.float64)

    def threshold(self, t, lap_hat_inf=None, *, N=None):
        shape = self._agent_shape(t, None, None, lap_hat_inf, N)
        eps = self.c0 + self.c1 * np.exp(-self.alpha * _time(t))
        return np.broadcast_to(eps, shape).copy()

    def phi(self, *, t, gap_inf=None, **rest):
        _check_signals(rest)
        gap = _need(gap_inf, "gap_inf", self)
        return gap - self.threshold(t, N=gap.shape[-1])

    def __repr__(self):
        return f"DecayingEvent({self.c0}, {self.c1}, {self.alpha})"


class StateEvent(Trigger):
    r"""State-dependent threshold
    :math:`\varepsilon_i = \varepsilon_0 + \sigma \|(Lap\,\hat y^s)_i\|_\infty`.

    From Dimarogonas, Frazzoli and Johansson (2012); computed from the agent's own and held
    neighbour values.
    """

    kind = K.TRIG_STATE

    def __init__(self, eps0: float, sigma: float) -> None:
        self.eps0 = _positive(eps0, "eps0")
        self.sigma = _positive(sigma, "sigma", allow_zero=True)

    gap_threshold = True

    def params(self, N):
        return np.tile([self.eps0, self.sigma], (N, 1)).astype(np.float64)

    def threshold(self, t, lap_hat_inf=None, *, N=None):
        lap = _need(lap_hat_inf, "lap_hat_inf", self)
        return self.eps0 + self.sigma * lap

    def phi(self, *, t, gap_inf=None, lap_hat_inf=None, **rest):
        _check_signals(rest)
        gap = _need(gap_inf, "gap_inf", self)
        return gap - self.threshold(t, lap_hat_inf)

    def __repr__(self):
        return f"StateEvent({self.eps0}, {self.sigma})"


class Centralized(Trigger):
    r"""Dimarogonas–Johansson centralized trigger: every agent broadcasts when
    :math:`\|\hat y^s - y^s\|_2 \ge \sigma \|(Lap \otimes I) y^s\|_2 / \|Lap\|_2` with a positive
    gap (so it does not fire at every substep once consensus is reached).

    It assumes the own-broadcast consensus form on an undirected graph (``check`` enforces it).
    """

    kind = K.TRIG_CENTRAL

    def __init__(self, sigma: float) -> None:
        self.sigma = _positive(sigma, "sigma")

    def params(self, N):
        return np.full((N, 1), self.sigma)

    def phi(self, *, t, gap_norm2=None, lap_y_norm2=None, lapnorm: float = 1.0, N=None,
            gap_inf=None, **rest):
        _check_signals(rest)
        # One value for all agents; -1 while the gap is zero (never at every substep).
        gap2 = _need(gap_norm2, "gap_norm2", self)
        lap2 = _need(lap_y_norm2, "lap_y_norm2", self)
        val = np.where(gap2 > 0.0, gap2 - self.sigma * lap2 / lapnorm, -1.0)
        shape = self._agent_shape(t, gap_inf, None, None, N)
        return np.broadcast_to(val[..., None], shape).copy()

    def check(self, network):
        if network.graph.directed:
            raise InvalidArgumentError(
                "Centralized: the Dimarogonas-Johansson trigger assumes an undirected graph"
            )
        if not (network.algorithm.consensus_like and network.algorithm.own_broadcast):
            raise InvalidArgumentError(
                "Centralized: assumes the own-broadcast consensus form u^s = -Lap yhat^s "
                f"(Consensus(form='own')); the network uses {network.algorithm!r}"
            )

    def __repr__(self):
        return f"Centralized({self.sigma})"


class _Sampled(Trigger):
    def __init__(self, inner: Trigger, every: float) -> None:
        self.inner = inner
        self.kind = inner.kind
        self.every = _positive(every, "h")

    def params(self, N):
        return self.inner.params(N)

    def check(self, network):
        self.inner.check(network)

    @property
    def gap_threshold(self):
        return self.inner.gap_threshold

    def threshold(self, t, lap_hat_inf=None, *, N=None):
        return self.inner.threshold(t, lap_hat_inf, N=N)

    def phi(self, **signals):
        _check_signals(signals)
        return self.inner.phi(**signals)

    def __repr__(self):
        return f"sampled({self.inner!r}, {self.every})"


def sampled(trigger: Trigger, h: float) -> Trigger:
    """``trigger`` checked only at ``t = k h`` (``h`` a multiple of the substep); broadcasts
    happen at those instants, at most one per agent per ``h``."""
    if not isinstance(trigger, Trigger) or isinstance(trigger, _Sampled):
        raise ArgumentTypeError(f"trigger: expected an unsampled Trigger, got {trigger!r}")
    return _Sampled(trigger, h)
