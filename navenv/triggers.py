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

from navenv import _callbacks
from navenv import _kernel as K
from navenv._checks import integer_ratio, number
from navenv.errors import ArgumentTypeError, InvalidArgumentError, ShapeError

__all__ = [
    "TRIGGER_FAMILIES",
    "Centralized",
    "Combined",
    "DecayingEvent",
    "Dynamic",
    "DynamicAssumptionError",
    "Event",
    "Never",
    "Periodic",
    "Plugin",
    "Resend",
    "StateEvent",
    "Trigger",
    "make_trigger",
    "on_register",
    "register_trigger",
    "sampled",
]


def _positive(value, name: str, *, allow_zero: bool = False) -> float:
    return number(value, name, allow_zero=allow_zero)


def _per_agent(value, name: str, *, allow_zero: bool = False) -> np.ndarray | float:
    if np.ndim(value) == 0:
        return _positive(value, name, allow_zero=allow_zero)
    if np.ndim(value) == 1 and len(value) == 0:
        raise ShapeError(f"{name}: expected a number or one value per agent, got an empty list")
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


def _columns(trigger, N: int) -> np.ndarray:
    """(N, k): the trigger's parameters ``trigger.PARAMS``, one row per agent."""
    return np.stack([_column(getattr(trigger, k), N, k) for k in trigger.PARAMS], axis=1)


def _time(t) -> np.ndarray:
    """Time ``(...)`` as a float64 array with a trailing agent axis ``(..., 1)``."""
    return np.asarray(t, dtype=np.float64)[..., None]


def _need(value, name: str, trigger) -> np.ndarray:
    if value is None:
        raise InvalidArgumentError(f"{trigger!r}: phi needs the signal {name!r}")
    return np.asarray(value, dtype=np.float64)


#: Version of what the integrator's triggers do (their rules, event location, the order of
#: simultaneous broadcasts): results tied to trigger behaviour, such as the tuned fronts of
#: ``train.tune``, record it, and a change of the kernel's trigger code must raise it
#: (``tests/test_front.py`` pins the code it covers).
TRIGGER_SEMANTICS = 2

#: Signals every rule's ``phi`` accepts (each rule reads the ones it needs).
SIGNALS = frozenset(
    ("t", "gap_inf", "last_time", "lap_hat_inf", "gap_norm2", "lap_y_norm2", "lapnorm", "dt", "N",
     "gap_sq", "held_spread", "degree", "eta", "acked_at", "state")
)


def decaying_threshold(t, c0, c1, alpha):
    r""":math:`c_0 + c_1 e^{-\alpha t}` with ``t`` (..., 1) and parameters broadcasting against
    the agents (numbers, (N,) or per-copy (..., N) arrays)."""
    return c0 + c1 * np.exp(-alpha * t)


def combined_threshold(t, lap_hat_inf, c0, c1, alpha, sigma):
    r""":math:`c_0 + c_1 e^{-\alpha t} + \sigma \|(Lap\,\hat y^s)_i\|_\infty` (the decaying
    and state-dependent terms together; ``t`` (..., 1), ``lap_hat_inf`` (..., N))."""
    return decaying_threshold(t, c0, c1, alpha) + sigma * lap_hat_inf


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
        """The integrator's rows of Q for this trigger, (N, k): one row per agent."""
        return np.zeros((N, 0))

    def user_params(self, N: int) -> np.ndarray:
        """(N, k): the parameters as ``NCSCore.set_trigger_params`` takes them, the columns of
        ``PARAMS`` (``params(N)`` without an internal state's rows), or every column for a
        rule without ``PARAMS``."""
        rows = self.params(N)
        return rows[:, : len(getattr(self, "PARAMS", ())) or rows.shape[1]]

    @classmethod
    def kernel_rows(cls, values: np.ndarray) -> np.ndarray:
        """The integrator's rows (..., N, k) from parameter values (..., N, len(PARAMS)) in the
        order of ``PARAMS``: the same for every trigger without an internal state."""
        return np.asarray(values, dtype=np.float64)

    def rule_address(self) -> int:
        """The C address of a plug-in rule (:class:`Plugin`), 0 for the built-in kinds."""
        return 0

    def derivative_address(self) -> int:
        """The C address of a plug-in's state derivative (:class:`Plugin`), 0 for none."""
        return 0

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

    def check_channel(self, channel) -> None:
        """Raise if this trigger cannot run under ``channel`` (a Channel or None)."""

    def same_as(self, other, N: int) -> bool:
        """The same rule with the same parameters on N agents (what the integrator runs)."""
        return (type(self) is type(other) and self.kind == other.kind
                and self.every == other.every and np.array_equal(self.params(N), other.params(N)))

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
        """One row per agent holding its period in seconds, (N, 1)."""
        return _column(self.period, N, "period")[:, None].copy()

    def phi(self, *, t, last_time=None, dt: float = 1e-3, **rest):
        """``t - due + TIME_TOL_REL * dt`` (..., N), ``due`` the next multiple of ``period``
        after ``last_time`` (required), as in the kernel."""
        _check_signals(rest)
        # Due at the next multiple of the period after the last broadcast (as in the kernel).
        last = _need(last_time, "last_time", self)
        T = self.period
        due = (np.floor(last / T + 0.5) + 1.0) * T
        return _time(t) - due + K.TIME_TOL_REL * dt

    def __repr__(self):
        return f"Periodic({self.period})"


class _GapThreshold(Trigger):
    """A trigger that fires when the gap ``||y_i^s - yhat_i||_inf`` reaches a threshold
    (``threshold(t, lap_hat_inf, N=...)``, per agent): phi = gap - threshold."""

    gap_threshold = True

    def phi(self, *, t, gap_inf=None, lap_hat_inf=None, **rest):
        _check_signals(rest)
        gap = _need(gap_inf, "gap_inf", self)
        return gap - self.threshold(t, lap_hat_inf, N=gap.shape[-1])


class Event(_GapThreshold):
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

    @property
    def firing_level(self):
        """The threshold the gap is compared with: ``eps_low`` when given, else ``eps``."""
        return self.eps if self.eps_low is None else self.eps_low

    def params(self, N):
        """One row per agent holding its firing level (``eps_low`` if given, else ``eps``),
        (N, 1)."""
        return _column(self.firing_level, N, "eps")[:, None].copy()

    def threshold(self, t, lap_hat_inf=None, *, N=None):
        """The firing level (..., N), constant in time (``lap_hat_inf`` or ``N`` only give the
        shape; by default one value per ``eps``)."""
        eps = np.asarray(self.firing_level, dtype=np.float64)
        shape = self._agent_shape(t, None, None, lap_hat_inf, N if N is not None else eps.size)
        return np.broadcast_to(eps, shape).copy()

    def __repr__(self):
        if self.eps_low is None:
            return f"Event({self.eps!r})"
        return f"Event({self.eps!r}, eps_low={self.eps_low!r})"


class Resend(Trigger):
    r"""The event trigger that re-sends an unacknowledged value: agent :math:`i` broadcasts
    when :math:`\|y_i^s - \hat y_i^s\|_\infty \ge \varepsilon_i + \sigma_i
    \|(Lap\,\hat y^s)_i\|_\infty` (``sigma = 0``: the paper's event rule), and again at
    :math:`t_k + \tau_i` when its latest broadcast (at :math:`t_k`) has not been acknowledged
    on every out-link by then (``timeout`` :math:`\tau_i`). Needs a channel with
    acknowledgements (``navenv.channels.Acks``, ``"...+acks"``).

    A re-send is a broadcast: it sends the current navigator output, so it also resets the gap.
    """

    kind = K.TRIG_RESEND
    PARAMS = ("eps", "timeout", "sigma")

    def __init__(self, eps, timeout, sigma=0.0) -> None:
        self.eps = _per_agent(eps, "eps")
        self.timeout = _per_agent(timeout, "timeout")
        self.sigma = _per_agent(sigma, "sigma", allow_zero=True)

    def params(self, N):
        """Rows ``eps, timeout, sigma`` per agent, (N, 3)."""
        return np.stack([_column(self.eps, N, "eps"), _column(self.timeout, N, "timeout"),
                         _column(self.sigma, N, "sigma")], axis=1)  # fmt: skip

    def check_channel(self, channel) -> None:
        """Raise unless ``channel`` has acknowledgements (``navenv.channels.Acks``)."""
        if channel is None or not channel.acks:
            raise InvalidArgumentError(
                f"trigger: {self!r} re-sends when no acknowledgement comes back, so it needs a "
                f"channel with acknowledgements; got channel={channel!r}. Add Acks() "
                "(channel='delay:0.05+bernoulli:0.3+acks')"
            )

    def phi(self, *, t, gap_inf=None, last_time=None, acked_at=None, lap_hat_inf=None, **rest):
        """``max(gap_inf - (eps + sigma lap_hat_inf), t - (last_time + timeout))``, the second
        only where ``acked_at`` (the instant the latest value is acknowledged on every
        out-link, inf if not yet) is later than ``last_time + timeout`` (as in the kernel);
        ``lap_hat_inf`` is needed when ``sigma`` is not 0."""
        _check_signals(rest)
        gap = _need(gap_inf, "gap_inf", self)
        thr = np.broadcast_to(self.eps, gap.shape)
        if np.any(np.asarray(self.sigma) != 0):
            thr = thr + self.sigma * _need(lap_hat_inf, "lap_hat_inf", self)
        due = _need(last_time, "last_time", self) + self.timeout
        late = np.where(_need(acked_at, "acked_at", self) > due, _time(t) - due, -np.inf)
        return np.maximum(gap - thr, late)

    def __repr__(self):
        return f"Resend({self.eps!r}, {self.timeout!r}, sigma={self.sigma!r})"


class DecayingEvent(_GapThreshold):
    r"""Time-decaying threshold :math:`\varepsilon(t) = c_0 + c_1 e^{-\alpha t}`.

    From Seyboth, Dimarogonas and Johansson (2013).
    """

    kind = K.TRIG_DECAYING
    PARAMS = ("c0", "c1", "alpha")

    def __init__(self, c0, c1, alpha) -> None:
        self.c0 = _per_agent(c0, "c0")
        self.c1 = _per_agent(c1, "c1", allow_zero=True)
        self.alpha = _per_agent(alpha, "alpha", allow_zero=True)

    def params(self, N):
        """The columns ``c0, c1, alpha``, one row per agent, (N, 3)."""
        return _columns(self, N)

    def threshold(self, t, lap_hat_inf=None, *, N=None):
        """``c0 + c1 exp(-alpha t)`` (..., N) (:func:`decaying_threshold`)."""
        shape = self._agent_shape(t, None, None, lap_hat_inf, N)
        eps = decaying_threshold(_time(t), self.c0, self.c1, self.alpha)
        return np.broadcast_to(eps, shape).copy()

    def __repr__(self):
        return f"DecayingEvent({self.c0!r}, {self.c1!r}, {self.alpha!r})"


class StateEvent(_GapThreshold):
    r"""State-dependent threshold
    :math:`\varepsilon_i = \varepsilon_0 + \sigma \|(Lap\,\hat y^s)_i\|_\infty`.

    From Dimarogonas, Frazzoli and Johansson (2012); computed from the agent's own and held
    neighbour values.
    """

    kind = K.TRIG_STATE
    PARAMS = ("eps0", "sigma")

    def __init__(self, eps0, sigma) -> None:
        self.eps0 = _per_agent(eps0, "eps0")
        self.sigma = _per_agent(sigma, "sigma", allow_zero=True)

    def params(self, N):
        """The columns ``eps0, sigma``, one row per agent, (N, 2)."""
        return _columns(self, N)

    def threshold(self, t, lap_hat_inf=None, *, N=None):
        """``eps0 + sigma * lap_hat_inf`` (..., N); ``lap_hat_inf`` is required."""
        lap = _need(lap_hat_inf, "lap_hat_inf", self)
        return self.eps0 + self.sigma * lap

    def __repr__(self):
        return f"StateEvent({self.eps0!r}, {self.sigma!r})"


class Combined(_GapThreshold):
    r"""The decaying and state-dependent thresholds together,
    :math:`\varepsilon_i(t) = c_0 + c_1 e^{-\alpha t} + \sigma \|(Lap\,\hat y^s)_i\|_\infty`.

    ``Combined(c0)`` is ``Event(c0)``, ``Combined(c0, c1, alpha)`` is ``DecayingEvent`` and
    ``Combined(c0, sigma=s)`` is ``StateEvent(c0, s)``: the same events. Each parameter is a
    number or one value per agent.
    """

    kind = K.TRIG_COMBINED
    PARAMS = ("c0", "c1", "alpha", "sigma")

    def __init__(self, c0, c1=0.0, alpha=0.0, sigma=0.0) -> None:
        self.c0 = _per_agent(c0, "c0")
        self.c1 = _per_agent(c1, "c1", allow_zero=True)
        self.alpha = _per_agent(alpha, "alpha", allow_zero=True)
        self.sigma = _per_agent(sigma, "sigma", allow_zero=True)

    def params(self, N):
        """The columns ``c0, c1, alpha, sigma``, one row per agent, (N, 4)."""
        return _columns(self, N)

    def threshold(self, t, lap_hat_inf=None, *, N=None):
        """``c0 + c1 exp(-alpha t) + sigma * lap_hat_inf`` (..., N) (:func:`combined_threshold`);
        ``lap_hat_inf`` is required."""
        lap = _need(lap_hat_inf, "lap_hat_inf", self)
        return combined_threshold(_time(t), lap, self.c0, self.c1, self.alpha, self.sigma)

    def __repr__(self):
        return f"Combined({self.c0!r}, {self.c1!r}, {self.alpha!r}, {self.sigma!r})"


class DynamicAssumptionError(InvalidArgumentError):
    """The dynamic trigger was asked to run on a network outside its assumptions."""


class Dynamic(Trigger):
    r"""Dynamic event trigger for consensus of single integrators (Yi, Liu, Dimarogonas and
    Johansson, "Dynamic event-triggered and self-triggered control for multi-agent systems",
    IEEE TAC 2019; the idea of an internal variable that filters the static condition is
    Girard's, "Dynamic triggering mechanisms for event-triggered control", IEEE TAC 2015).

    With the gap :math:`e_i = y_i^s - \hat y_i^s`, the held spread
    :math:`q_i = \sum_{j \in N_i} a_{ij} \|\hat y_i^s - \hat y_{j \to i}^s\|_2^2` and the
    weighted degree :math:`d_i`, the static condition is

    .. math:: S_i = \tfrac{\sigma_i}{4} q_i + d_i c_{0,i}^2 - d_i \|e_i\|_2^2 ,

    the internal variable follows :math:`\eta_i' = -\beta_i \eta_i + \delta_i S_i`,
    :math:`\eta_i(0) = \eta_{0,i}`, and agent ``i`` broadcasts when
    :math:`\theta_i (-S_i) \ge \eta_i`, i.e. :math:`\phi_i = -\theta_i S_i - \eta_i \ge 0`.
    ``c0 = 0`` is Yi et al.'s law; the offset ``c0 > 0`` keeps a floor on the gap (at consensus
    the rule is ``Event(c0)`` once eta has decayed), so that it does not chatter near consensus.
    Between broadcasts the rule keeps :math:`\eta_i + \theta_i S_i \ge 0`, hence
    :math:`\eta_i \ge 0`. Large ``theta`` is the static rule ``S_i < 0``.

    Parameter conditions (Yi et al., Theorem 1; checked): ``0 <= sigma < 1``,
    ``0 <= delta <= 1``, ``theta > 0``, ``beta > 0`` with ``beta >= (1 - delta) / theta``,
    ``eta0 >= 0``, ``c0 >= 0``, and ``c0 > 0`` or ``eta0 > 0`` (otherwise the rule fires at
    every instant once a gap and a spread vanish). Network assumptions (``check``, raising
    :class:`DynamicAssumptionError`): an undirected graph, the own-broadcast consensus form
    ``u^s = -Lap yhat^s``, and single-integrator navigators (no term of the navigator's
    derivative depends on its state, so its input is constant between broadcasts and the gap is
    linear in time there, which the integrator's eta uses). Each parameter is a number or one
    value per agent.
    """

    kind = K.TRIG_DYNAMIC
    PARAMS = ("c0", "sigma", "theta", "beta", "delta", "eta0")

    def __init__(self, c0, sigma, theta, beta, delta, eta0=0.0) -> None:
        self.c0 = _per_agent(c0, "c0", allow_zero=True)
        self.sigma = _per_agent(sigma, "sigma", allow_zero=True)
        self.theta = _per_agent(theta, "theta")
        self.beta = _per_agent(beta, "beta")
        self.delta = _per_agent(delta, "delta", allow_zero=True)
        self.eta0 = _per_agent(eta0, "eta0", allow_zero=True)
        arr = {k: np.asarray(getattr(self, k), dtype=np.float64) for k in self.PARAMS}
        if np.any(arr["sigma"] >= 1.0):
            raise InvalidArgumentError(f"sigma: Dynamic needs 0 <= sigma < 1, got {sigma!r}")
        if np.any(arr["delta"] > 1.0):
            raise InvalidArgumentError(f"delta: Dynamic needs 0 <= delta <= 1, got {delta!r}")
        need = (1.0 - arr["delta"]) / arr["theta"]
        if np.any(arr["beta"] < need * (1.0 - 1e-12)):
            raise InvalidArgumentError(
                f"beta: Dynamic needs beta >= (1 - delta) / theta = {np.max(need):.6g} (Yi et al., "
                f"Theorem 1), got beta={beta!r}; raise beta, theta or delta"
            )
        if np.any((arr["c0"] <= 0.0) & (arr["eta0"] <= 0.0)):
            raise InvalidArgumentError(
                "c0, eta0: Dynamic needs c0 > 0 or eta0 > 0 (with both zero it fires at every "
                "instant once the gap and the held spread vanish)"
            )

    def params(self, N):
        """The columns of ``PARAMS``, twice ``eta0`` (the internal variable's slots) and the
        kernel's empty cache of a piece's exponentials, (N, 14)."""
        return self.kernel_rows(_columns(self, N))

    @classmethod
    def kernel_rows(cls, values):
        """``values`` (..., N, 6) with ``eta0`` appended twice (the internal variable at the start
        of the piece and at the end of a trial piece) and an empty cache (``navenv._kernel``'s
        ``DYN_BEH`` row -1, then five zeros), (..., N, 14)."""
        v = np.asarray(values, dtype=np.float64)
        eta0 = v[..., 5:6]
        cache = np.zeros((*v.shape[:-1], K.DYN_ROWS - K.DYN_BEH))
        cache[..., 0] = -1.0  # beta h >= 0: no piece has been taken at it
        return np.concatenate([v, eta0, eta0, cache], axis=-1)

    def static_condition(self, gap_sq, held_spread, degree):
        """:math:`S_i` (..., N) from ``||e_i||_2^2``, ``q_i`` and the weighted degree (N,)."""
        d = np.asarray(degree, dtype=np.float64)
        c0 = np.asarray(self.c0, dtype=np.float64)
        return 0.25 * self.sigma * held_spread + d * c0 * c0 - d * gap_sq

    def eta_rate(self, eta, gap_sq, held_spread, degree):
        r""":math:`\eta_i' = -\beta_i \eta_i + \delta_i S_i`."""
        return -self.beta * eta + self.delta * self.static_condition(gap_sq, held_spread, degree)

    def phi(self, *, t, gap_sq=None, held_spread=None, degree=None, eta=None, **rest):
        r""":math:`\phi_i = -\theta_i S_i - \eta_i` (..., N); ``gap_sq``, ``held_spread``,
        ``degree`` and ``eta`` are required."""
        _check_signals(rest)
        e2 = _need(gap_sq, "gap_sq", self)
        q = _need(held_spread, "held_spread", self)
        d = _need(degree, "degree", self)
        h = _need(eta, "eta", self)
        return -self.theta * self.static_condition(e2, q, d) - h

    def check(self, network):
        """Raise :class:`DynamicAssumptionError` unless the graph is undirected, the algorithm is
        the own-broadcast consensus form and the navigators are single integrators."""
        from navenv.dynamics import local_layout

        if network.graph.directed:
            raise DynamicAssumptionError(
                "Dynamic: the dynamic trigger of Yi et al. assumes an undirected graph; use "
                "Event, DecayingEvent, StateEvent or Combined on a directed one"
            )
        if not (network.algorithm.consensus_like and network.algorithm.own_broadcast):
            raise DynamicAssumptionError(
                "Dynamic: assumes the own-broadcast consensus form u^s = -Lap yhat^s "
                f"(Consensus(form='own')); the network uses {network.algorithm!r}"
            )
        lay = local_layout(network.n, network.m, network.p)
        nav = np.r_[lay["x_s"], lay["z_s"]]
        if np.any(network.agent_matrices.M[:, nav, :] != 0.0):
            raise DynamicAssumptionError(
                "Dynamic: assumes single-integrator navigators (x_s' = B u_s with u_s constant "
                "between broadcasts, as in the paper scenario); this network's navigator "
                "derivative depends on its state. Use Event, DecayingEvent, StateEvent or "
                "Combined here"
            )

    def __repr__(self):
        vals = ", ".join(repr(getattr(self, k)) for k in self.PARAMS)
        return f"Dynamic({vals})"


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
        """``sigma`` for every agent, (N, 1)."""
        return np.full((N, 1), self.sigma)

    def phi(self, *, t, gap_norm2=None, lap_y_norm2=None, lapnorm: float = 1.0, N=None,
            gap_inf=None, **rest):
        """``gap_norm2 - sigma * lap_y_norm2 / lapnorm`` (-1 while the gap is zero), the same for
        every agent, (..., N); ``gap_inf`` or ``N`` gives the agent axis."""
        _check_signals(rest)
        # One value for all agents; -1 while the gap is zero (never at every substep).
        gap2 = _need(gap_norm2, "gap_norm2", self)
        lap2 = _need(lap_y_norm2, "lap_y_norm2", self)
        val = np.where(gap2 > 0.0, gap2 - self.sigma * lap2 / lapnorm, -1.0)
        shape = self._agent_shape(t, gap_inf, None, None, N)
        return np.broadcast_to(val[..., None], shape).copy()

    def check(self, network):
        """Raise :class:`InvalidArgumentError` unless the graph is undirected and the algorithm is
        the own-broadcast consensus form."""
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


#: The signals a :class:`Plugin` rule may read, in the kernel's order (``_kernel.SIG_*``).
PLUGIN_SIGNALS = ("t", "gap_inf", "since", "lap_hat_inf", "gap_sq", "held_spread", "degree",
                  "acked", "state")
#: What a rule reads unless told otherwise: ``rule(t, gap_inf, since, lap_hat_inf, p)``.
DEFAULT_PLUGIN_SIGNALS = PLUGIN_SIGNALS[:4]


def _plugin_signals(signals, derivative) -> tuple:
    """``signals`` checked: names of :data:`PLUGIN_SIGNALS`, ``state`` exactly with a
    derivative."""
    if isinstance(signals, str) or not all(isinstance(x, str) for x in signals):
        raise ArgumentTypeError(
            f"signals: Plugin needs a tuple of signal names such as ('t', 'gap_inf'), got "
            f"{signals!r}"
        )
    signals = tuple(signals)
    unknown = [x for x in signals if x not in PLUGIN_SIGNALS]
    if unknown or len(set(signals)) != len(signals):
        raise InvalidArgumentError(
            f"signals: Plugin reads each of {PLUGIN_SIGNALS} at most once, got {signals!r}"
        )
    if derivative is not None and not callable(derivative):
        raise ArgumentTypeError(f"derivative: Plugin needs a function, got {derivative!r}")
    if ("state" in signals) != (derivative is not None):
        raise InvalidArgumentError(
            "signals, derivative: a Plugin with an internal state reads 'state' and gives its "
            "derivative; pass both or neither"
        )
    return signals


def _plugin_address(fn, signals=DEFAULT_PLUGIN_SIGNALS, what: str = "rule") -> int:
    """Compile ``fn``'s C callback reading ``signals`` once per process; its address."""
    import numba

    idx = [PLUGIN_SIGNALS.index(x) for x in signals]
    # The callback unpacks the kernel's arrays into the floats the function reads.
    src = (
        "def callback(sp, pp):\n"
        f"    s = carray(sp, ({K.N_SIGNALS},))\n"
        f"    q = carray(pp, ({K.PLUGIN_PARAMS},))\n"
        f"    return fn({''.join(f's[{k}], ' for k in idx)}"
        f"({''.join(f'q[{k}], ' for k in range(K.PLUGIN_PARAMS))}))\n"
    )
    scope = {"fn": fn, "carray": numba.carray}
    exec(compile(src, f"<navenv plug-in {getattr(fn, '__name__', fn)}>", "exec"), scope)

    def error(exc):
        args = ", ".join(signals) + (", " if signals else "") + "p"
        return InvalidArgumentError(
            f"Plugin: the {what} {getattr(fn, '__name__', fn)!r} does not compile as "
            f"{what}({args}) -> float with floats and p a tuple of {K.PLUGIN_PARAMS} floats "
            f"(numba says: {str(exc).splitlines()[0]})"
        )

    return _callbacks.address(
        ("trigger", fn, signals), K.RULE_SIGNATURE, scope["callback"],
        lambda s, q: fn(*(s[k] for k in idx), tuple(q[: K.PLUGIN_PARAMS])), error,
    )  # fmt: skip


class Plugin(Trigger):
    r"""A trigger rule of your own, run by the integrator with exact event location and no
    recompile of the kernel: agent ``i`` fires when ``rule(*signals, p) >= 0``.

    ``rule`` takes the floats named by ``signals`` (default ``("t", "gap_inf", "since",
    "lap_hat_inf")``), in that order, then ``p``, a tuple of the agent's ``PLUGIN_PARAMS`` = 6
    parameters (``params`` zero-padded). The signals (:data:`PLUGIN_SIGNALS`):

    ``t``
        the time;
    ``gap_inf``, ``gap_sq``
        :math:`\|y_i^s - \hat y_i^s\|_\infty` and :math:`\|y_i^s - \hat y_i^s\|_2^2`, the gap to
        the agent's last broadcast;
    ``since``
        the seconds since that broadcast;
    ``lap_hat_inf``
        :math:`\|(Lap\,\hat y^s)_i\|_\infty` from the values it holds;
    ``held_spread``, ``degree``
        :math:`q_i = \sum_j a_{ij} \|\hat y_i^s - \hat y_{j 	o i}^s\|_2^2` and
        :math:`d_i = \sum_j a_{ij}` (what :class:`Dynamic` reads);
    ``acked``
        1.0 once its latest value is acknowledged on every out-link, else 0.0 (a channel with
        :class:`~navenv.channels.Acks`; without one every value counts as acknowledged);
    ``state``
        an internal state of the agent, with ``derivative``.

    ``derivative``: a function of the same arguments giving the state's rate of change, which
    the integrator carries along with the dynamics, as it does :class:`Dynamic`'s eta, from
    ``initial`` (a number or one per agent) at ``t = 0``. Along each piece between events it
    takes one classical RK4 step with the navigator outputs linear in time, which is exact to
    that order for single-integrator navigators (:class:`Dynamic`'s assumption) and second
    order otherwise.

    The rule must be continuous in time between broadcasts, as every built-in rule is, for the
    event locator (``acked`` may jump where the rule stays negative, as a re-send rule's does).
    A plain Python function is compiled with ``numba.njit``; it is compiled once per process
    into a C callback, which the kernel calls through its address (the generated steps'
    mechanism), so adding a rule costs its own compile of about a second, never the kernel's.

    ``params``: up to 6 numbers shared by the agents, or an (N, k) array of one row per agent.
    The same :meth:`phi` runs in numpy for policies (``agents.baselines.TriggerPolicy``).
    A pickled Plugin carries its functions (by reference, as pickle does functions), never the
    callbacks' addresses: each process compiles its own.

    Example: ``Plugin(lambda t, gap, since, lap, p: gap - p[0] * math.exp(-since / p[1]),
    (0.2, 2.0))``, a threshold that shrinks while the agent stays silent.
    """

    kind = K.TRIG_PLUGIN

    def __init__(self, rule, params=(), *, signals=DEFAULT_PLUGIN_SIGNALS, derivative=None,
                 initial=0.0, names=None, name: str | None = None) -> None:  # fmt: skip
        if not callable(rule):
            raise ArgumentTypeError(f"Plugin: rule must be a function, got {rule!r}")
        self.signals = _plugin_signals(signals, derivative)
        self.rule = _callbacks.jitted(rule)
        self.derivative = None if derivative is None else _callbacks.jitted(derivative)
        P = np.atleast_1d(np.asarray(params, dtype=np.float64))
        if P.ndim > 2 or P.shape[-1] > K.PLUGIN_PARAMS or not np.all(np.isfinite(P)):
            raise InvalidArgumentError(
                f"Plugin: params must be at most {K.PLUGIN_PARAMS} finite numbers, or an (N, k) "
                f"array with k <= {K.PLUGIN_PARAMS}, got {params!r}"
            )
        self.initial = np.asarray(initial, dtype=np.float64)
        if self.initial.ndim > 1 or not np.all(np.isfinite(self.initial)):
            raise InvalidArgumentError(
                f"initial: Plugin needs a finite number or one per agent, got {initial!r}"
            )
        #: The parameters' names (``p0, p1, ...`` unless given), each also an attribute holding
        #: its value (a number, or one per agent), as the built-in triggers have.
        self.PARAMS = tuple(names) if names is not None else tuple(
            f"p{k}" for k in range(P.shape[-1]))  # fmt: skip
        if len(self.PARAMS) != P.shape[-1]:
            raise InvalidArgumentError(
                f"Plugin: {len(self.PARAMS)} names {self.PARAMS} for {P.shape[-1]} parameters"
            )
        for k, n in enumerate(self.PARAMS):
            col = P[..., k]
            setattr(self, n, float(col) if col.ndim == 0 else col)
        self._params = P
        self.name = name or getattr(rule, "__name__", "rule")
        # Compiled now, so that a bad function fails here.
        _plugin_address(self.rule, self.signals, "rule")
        if self.derivative is not None:
            _plugin_address(self.derivative, self.signals, "derivative")

    def kernel_rows(self, values: np.ndarray) -> np.ndarray:
        """The integrator's rows (..., N, 8): the values zero-padded to ``PLUGIN_PARAMS``, then
        the internal state's two slots (both ``initial``)."""
        values = np.asarray(values, dtype=np.float64)
        out = np.zeros((*values.shape[:-1], K.PLUGIN_ROWS))
        out[..., : values.shape[-1]] = values
        out[..., K.PLUGIN_STATE] = out[..., K.PLUGIN_TRIAL] = self.initial
        return out

    def rule_address(self) -> int:
        """The address of the rule's C callback in this process."""
        return _plugin_address(self.rule, self.signals, "rule")

    def derivative_address(self) -> int:
        """The address of the derivative's C callback in this process (0: no state)."""
        if self.derivative is None:
            return 0
        return _plugin_address(self.derivative, self.signals, "derivative")

    def params(self, N):
        """The parameters zero-padded to ``PLUGIN_PARAMS`` columns and the state's two slots,
        one row per agent, (N, 8)."""
        P = self._params
        rows = np.broadcast_to(P, (N, P.shape[-1])) if P.ndim == 1 else P
        if rows.shape[0] != N:
            raise ShapeError(f"Plugin: params has {rows.shape[0]} rows for {N} agents")
        if self.initial.ndim == 1 and self.initial.shape[0] != N:
            raise ShapeError(f"Plugin: initial has {self.initial.shape[0]} values for {N} agents")
        return self.kernel_rows(rows)

    def same_as(self, other, N):
        """The same functions and signals with the same parameters and initial state."""
        def fn(r):
            return getattr(r, "py_func", r)

        return (super().same_as(other, N) and fn(self.rule) is fn(other.rule)
                and fn(self.derivative) is fn(other.derivative)
                and self.signals == other.signals)  # fmt: skip

    def phi(self, *, t, gap_inf=None, last_time=None, lap_hat_inf=None, gap_sq=None,
            held_spread=None, degree=None, acked_at=None, state=None, **rest):  # fmt: skip
        """``rule(*signals, p)`` (..., N), element by element; the keyword signals are those of
        :class:`Trigger` (``since = t - last_time``, ``acked = acked_at <= t``, ``state`` the
        internal state), and only the ones the rule reads are needed."""
        _check_signals(rest)
        tt = _time(t)
        given = {"gap_inf": gap_inf, "lap_hat_inf": lap_hat_inf, "gap_sq": gap_sq,
                 "held_spread": held_spread, "degree": degree, "state": state}  # fmt: skip
        cols = []
        for sname in self.signals:
            if sname == "t":
                cols.append(tt)
            elif sname == "since":
                cols.append(tt - _need(last_time, "last_time", self))
            elif sname == "acked":
                cols.append((_need(acked_at, "acked_at", self) <= tt).astype(np.float64))
            else:
                cols.append(_need(given[sname], sname, self))
        agents = [c for c in cols if np.ndim(c) and np.shape(c)[-1] != 1]
        N = np.shape(agents[0])[-1] if agents else self._params.shape[0] if (
            self._params.ndim == 2) else 1  # fmt: skip
        cols = np.broadcast_arrays(*cols, np.zeros(N))[:-1]
        P = self.params(cols[0].shape[-1])
        out = np.empty(cols[0].shape)
        rule = self.rule
        for idx in np.ndindex(out.shape):
            out[idx] = rule(*(c[idx] for c in cols), tuple(P[idx[-1], :K.PLUGIN_PARAMS]))
        return out

    def __repr__(self):
        return f"Plugin({self.name}, {self._params.tolist()!r})"


class _Sampled(Trigger):
    def __init__(self, inner: Trigger, every: float) -> None:
        self.inner = inner
        self.kind = inner.kind
        self.every = _positive(every, "h")

    def params(self, N):
        return self.inner.params(N)

    def rule_address(self) -> int:
        return self.inner.rule_address()

    def derivative_address(self) -> int:
        return self.inner.derivative_address()

    def check(self, network):
        self.inner.check(network)

    def check_channel(self, channel):
        self.inner.check_channel(channel)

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


#: Trigger name -> (class, parameter names): the grammar of :func:`make_trigger` (and of the
#: analytic policy names in ``agents.spec``).
TRIGGER_FAMILIES = {
    "event": (Event, ("eps",)),
    "periodic": (Periodic, ("period",)),
    "decaying": (DecayingEvent, DecayingEvent.PARAMS),
    "state": (StateEvent, StateEvent.PARAMS),
    "combined": (Combined, Combined.PARAMS),
    "dynamic": (Dynamic, Dynamic.PARAMS),
    "centralized": (Centralized, ("sigma",)),
    "resend": (Resend, Resend.PARAMS),
}


def parse_values(text: str, spec: str, nparams: int) -> list:
    """``P1,..,Pk`` (shared by all agents) or ``P1,..,Pk/P1,..,Pk/...`` (one group per agent)
    as a list of ``nparams`` numbers or per-agent lists."""
    groups = text.split("/")
    try:
        rows = [[float(v) for v in g.split(",")] for g in groups]
    except ValueError:
        raise InvalidArgumentError(
            f"{spec!r}: parameters must be comma-separated numbers, got {text!r}"
        ) from None
    if any(len(r) != nparams for r in rows):
        raise InvalidArgumentError(
            f"{spec!r}: expected {nparams} parameter(s) per group, got "
            f"{[len(r) for r in rows]}"
        )
    if len(rows) == 1:
        return rows[0]
    return [list(col) for col in zip(*rows, strict=True)]


def check_runnable(trigger: Trigger) -> Trigger:
    """``trigger`` if the integrator can run it as it claims, else an error. The integrator runs
    only the compiled trigger kinds, whatever a subclass's numpy ``phi`` says: a subclass that
    defines its own ``phi`` without a kernel ``kind`` would never fire, one that overrides the
    ``phi`` of a built-in would run the built-in's rule, and an unknown ``kind`` has no rule."""
    if isinstance(trigger, _Sampled):
        check_runnable(trigger.inner)
        return trigger
    cls = type(trigger)
    builtin = _BUILTIN_BY_KIND.get(trigger.kind)
    if trigger.kind == K.TRIG_NONE and cls.phi is not Trigger.phi and not isinstance(trigger,
                                                                                        Never):
        raise InvalidArgumentError(
            f"trigger: {cls.__name__} defines phi but no kernel kind, so simulate and the env "
            f"would never fire it (the integrator runs only the compiled trigger kinds). {_USE}"
        )
    if trigger.kind != K.TRIG_NONE and builtin is None:
        raise InvalidArgumentError(
            f"trigger: {cls.__name__} has kind {trigger.kind!r}, which is no compiled trigger "
            f"kind (valid: {sorted(_BUILTIN_BY_KIND)}); do not set kind yourself. {_USE}"
        )
    if builtin is not None and cls.phi is not builtin.phi:
        raise InvalidArgumentError(
            f"trigger: {cls.__name__} overrides the phi of {builtin.__name__}, but simulate and "
            f"the env run {builtin.__name__}'s compiled rule, not yours. {_USE}"
        )
    return trigger


_USE = ("Use a built-in trigger (Event, DecayingEvent, StateEvent, Combined, Dynamic, Periodic, "
        "Centralized, Resend; make_trigger names them) with your parameters, write your rule as a "
        "compiled plug-in (navenv.triggers.Plugin(rule, params), events located), or act with "
        "it as a policy in broadcast mode (agents.baselines.TriggerPolicy)")
_BUILTIN_BY_KIND = {c.kind: c for c in (Periodic, Event, DecayingEvent, StateEvent, Combined,
                                        Dynamic, Centralized, Plugin, Resend)}  # fmt: skip


#: Triggers registered by name (:func:`register_trigger`): name -> (rule, parameter names,
#: bounds or None). ``agents.spec`` and ``train.families`` subscribe with :func:`on_register`.
REGISTERED_TRIGGERS: dict = {}
_ON_REGISTER: list = []


def on_register(hook) -> None:
    """Call ``hook(name)`` for every trigger registered so far and every later one."""
    _ON_REGISTER.append(hook)
    for name in REGISTERED_TRIGGERS:
        hook(name)


def register_trigger(name: str, rule, params, *, bounds=None, signals=DEFAULT_PLUGIN_SIGNALS,
                     derivative=None, initial=0.0, overwrite: bool = False) -> None:  # fmt: skip
    """Make ``NAME:P1,..,Pk`` the name of the plug-in trigger ``Plugin(rule, (P1, .., Pk),
    signals=signals, derivative=derivative, initial=initial)``.

    ``params`` names its parameters (at most ``PLUGIN_PARAMS``). The name then works wherever
    a built-in family's does: :func:`make_trigger`, the env's ``trigger=``, the policy names
    and sweeps of ``agents.spec`` (``NAME:P1,..,Pk@native`` runs it inside the integrator) and
    so ``train.evaluate``. ``bounds`` (``{param: (lo, hi)}``, a log scale where ``lo > 0``)
    makes it a space of ``python -m train.tune`` (``NAME@native``). A command-line tool sees a
    registration made by a module it imports first (``--plugin MODULE``, ``navenv.plugins``)."""
    if not isinstance(name, str) or not name.isidentifier() or name != name.lower():
        raise InvalidArgumentError(
            f"register_trigger: name must be a lower-case identifier such as 'mydwell', got "
            f"{name!r}"
        )
    if name == "never" or (name in TRIGGER_FAMILIES and not (
            overwrite and name in REGISTERED_TRIGGERS)):  # fmt: skip
        raise InvalidArgumentError(
            f"register_trigger: {name!r} is taken; choose another name"
            + (", or pass overwrite=True" if name in REGISTERED_TRIGGERS else "")
        )
    params = tuple(params)
    if not 1 <= len(params) <= K.PLUGIN_PARAMS or not all(
            isinstance(p, str) and p.isidentifier() for p in params):  # fmt: skip
        raise InvalidArgumentError(
            f"register_trigger: params must name 1 to {K.PLUGIN_PARAMS} parameters, got "
            f"{params!r}"
        )
    if bounds is not None:
        if set(bounds) != set(params):
            raise InvalidArgumentError(
                f"register_trigger: bounds must give (lo, hi) for each of {params}, got "
                f"{sorted(bounds)}"
            )
        for p, (lo, hi) in bounds.items():
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise InvalidArgumentError(
                    f"register_trigger: bounds[{p!r}] must be finite with lo < hi, got "
                    f"{(lo, hi)!r}"
                )
        bounds = {p: (float(bounds[p][0]), float(bounds[p][1])) for p in params}
    rule = _callbacks.jitted(rule)
    # A function that does not compile fails here, not at first use.
    Plugin(rule, np.zeros(len(params)), signals=signals, derivative=derivative, initial=initial)

    def factory(*values):
        cols = [np.asarray(v, dtype=np.float64) for v in values]
        N = max((c.size for c in cols if c.ndim), default=0)
        P = np.stack([np.broadcast_to(c, (N,)) for c in cols], axis=1) if N else np.array(
            [float(c) for c in cols])  # fmt: skip
        return Plugin(rule, P, signals=signals, derivative=derivative, initial=initial,
                      names=params, name=name)

    factory.__name__ = f"Plugin[{name}]"
    TRIGGER_FAMILIES[name] = (factory, params)
    REGISTERED_TRIGGERS[name] = (rule, params, bounds)
    for hook in _ON_REGISTER:
        hook(name)


def make_trigger(spec) -> Trigger:
    """A trigger from its name, e.g. ``"event:0.4"``, ``"decaying:0.05,0.5,2"``,
    ``"combined:0.02,0.4,1.5,0.1"``, ``"dynamic:0.02,0.5,1,2,0.5,0.1"``; one parameter group
    per agent separated by ``/`` (``"state:0.02,0.1/0.03,0.1/0.03,0.1/0.02,0.1"``). A
    :class:`Trigger` is returned as is, ``None`` and ``"never"`` give :class:`Never`."""
    if spec is None:
        return Never()
    if isinstance(spec, Trigger):
        return check_runnable(spec)
    if not isinstance(spec, str):
        raise ArgumentTypeError(f"trigger: expected a Trigger or a name such as 'event:0.4', "
                                f"got {spec!r}")  # fmt: skip
    family, _, rest = spec.partition(":")
    family = family.strip().lower()
    if family == "never" and not rest:
        return Never()
    if family not in TRIGGER_FAMILIES:
        from navenv.errors import UnknownNameError

        raise UnknownNameError(
            f"trigger {spec!r}: unknown family {family!r}; valid are "
            f"{[*TRIGGER_FAMILIES, 'never']}"
        )
    cls, names = TRIGGER_FAMILIES[family]
    if not rest:
        raise InvalidArgumentError(f"trigger {spec!r}: give its parameters {', '.join(names)}, "
                                   f"e.g. {family}:" + ",".join("0.1" for _ in names))  # fmt: skip
    if len(names) == 1 and "/" not in rest and "," in rest:
        rest = rest.replace(",", "/")  # event:E1,..,EN: one threshold per agent
    values = parse_values(rest, f"trigger {spec!r}", len(names))
    return cls(*values)
