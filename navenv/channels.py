r"""Imperfect communication: delay and loss per directed link (MODEL.md section 4).

A channel decides, for every packet (one broadcast on one directed link ``j -> i``), whether it
is lost and, if not, its delay ``D >= 0``: broadcast ``k`` of agent ``j`` sent at ``t_j^k``
reaches ``i`` at ``t_j^k + D``, and ``i`` holds it until a newer packet arrives. Order is kept per
link: a packet overtaken by a newer one is dropped when the newer one arrives first, so a held
value is never replaced by an older one. The sender always uses its own value as sent (the
own-broadcast form), and the broadcasts at ``t = 0`` reach every neighbour at once (the initial
state is common knowledge), so with ``BernoulliLoss(1)`` no information crosses a link after
``t = 0``.

Channels compose with ``+``: delays add (each random part drawn independently), a packet is lost
when any loss model loses it. Every parameter is a number, an array with one value per link in
the network's link order (:func:`links`), or a dict ``{(sender, receiver): value}`` (links not
named get the neutral value, 0). Random draws come from a counter-based hash of (copy seed, link,
packet number, component), so a run is reproducible bit for bit and a copy's draws do not depend
on the other copies.

Registered names (``make_channel``, the evaluation tool's ``--channel``, the env's ``channel=``)::

    ideal                        Ideal()
    delay:D                      Delay(D)                constant delay D seconds
    uniform_delay:LO,HI          UniformDelay(LO, HI)    uniform on [LO, HI]
    exp_delay:MEAN,MAX           ExponentialDelay(MEAN, MAX)  exponential truncated at MAX
    bernoulli:P                  BernoulliLoss(P)        each packet lost with probability P
    gilbert:PGB,PBG[,LG,LB]      GilbertElliott(...)     bursty loss (two-state Markov chain)
    acks                         Acks()                  receivers acknowledge every packet
    A+B                          A + B                   e.g. delay:0.05+bernoulli:0.1+acks

With :class:`Acks` in the sum, the receiver of every delivered packet sends an acknowledgement
back on the reverse link, with that link's delay and loss drawn from random streams of their
own (so the data packets' draws, and every run without acks, are unchanged). A sender's value
counts as acknowledged on a link once the ack of its *latest* packet there has arrived; the env
observes it (``observe_acks``), the re-sending trigger ``triggers.Resend`` acts on it, and acks
cost nothing but are counted.

The delay-tolerant trigger ``Event(eps, eps_low=...)`` fires at ``eps_low``: while a packet
travels, the receivers' gap grows from at most ``eps_low`` at a rate at most ``v`` (the largest
``||dy_i^s/dt||_inf``), so it stays below ``eps`` for delays up to
:func:`delay_tolerance` ``= (eps - eps_low) / v``; :func:`check_delay_tolerance` reports a channel
whose delay bound exceeds it.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import numpy as np

from navenv import _kernel as K
from navenv._checks import number
from navenv.errors import ArgumentTypeError, InvalidArgumentError, ShapeError, UnknownNameError

__all__ = [
    "Acks",
    "BernoulliLoss",
    "Channel",
    "Delay",
    "DelayToleranceWarning",
    "ExponentialDelay",
    "GilbertElliott",
    "Ideal",
    "UniformDelay",
    "channel_names",
    "check_delay_tolerance",
    "delay_tolerance",
    "links",
    "make_channel",
    "navigator_rate",
    "register_channel",
]

#: Packets in flight per link and copy at most; beyond it the newest pending packet gives way
#: to a newer one (counted as dropped).
MAX_CAPACITY = 4096
#: Broadcasts per agent and substep the buffers are sized for (an event trigger can fire more
#: than once in a substep; the env's reward counts up to this many too).
SENDS_PER_SUBSTEP = 4


class DelayToleranceWarning(UserWarning):
    """A channel's delay bound exceeds what the delay-tolerant trigger tolerates."""


def links(network) -> list[tuple[int, int]]:
    """``(sender, receiver)`` of every directed link, in the order of per-link arrays."""
    g = network.graph
    receivers = np.repeat(np.arange(network.N), np.diff(np.asarray(g.indptr)))
    return [(int(s), int(r)) for s, r in zip(np.asarray(g.src), receivers, strict=True)]


class _Param:
    """One channel parameter: a number, one value per link, or ``{(sender, receiver): v}``."""

    def __init__(self, value, name: str, check: Callable[[float, str], float]) -> None:
        self.name = name
        self.check = check
        if isinstance(value, dict):
            self.kind = "dict"
            self.value = {}
            for key, v in value.items():
                if not (isinstance(key, tuple) and len(key) == 2):
                    raise ArgumentTypeError(
                        f"{name}: dict keys must be (sender, receiver) pairs, got {key!r}"
                    )
                self.value[(int(key[0]), int(key[1]))] = check(v, f"{name}[{key!r}]")
            self.max = max(self.value.values(), default=0.0)
        elif isinstance(value, list | tuple | np.ndarray):
            arr = np.asarray(value, dtype=np.float64)
            if arr.ndim != 1:
                raise ShapeError(
                    f"{name}: expected a number or one value per link, got shape {arr.shape}"
                )
            for k, v in enumerate(arr):
                check(float(v), f"{name}[{k}]")
            self.kind, self.value, self.max = "array", arr, float(arr.max(initial=0.0))
        else:
            self.kind, self.value = "number", check(value, name)
            self.max = self.value

    def per_link(self, network) -> np.ndarray:
        E = network.graph.num_links
        if self.kind == "number":
            return np.full(E, self.value)
        if self.kind == "array":
            if self.value.shape != (E,):
                raise ShapeError(
                    f"{self.name}: {self.value.size} values for a network with {E} links; give "
                    "one per link in the order of navenv.channels.links(network)"
                )
            return self.value.copy()
        out = np.zeros(E)
        index = {pair: e for e, pair in enumerate(links(network))}
        for pair, v in self.value.items():
            if pair not in index:
                raise InvalidArgumentError(
                    f"{self.name}: the network has no link {pair[0]} -> {pair[1]} "
                    "(keys are (sender, receiver))"
                )
            out[index[pair]] = v
        return out

    def __repr__(self) -> str:
        return repr(self.value) if self.kind != "array" else f"array({self.value.tolist()})"


def _seconds(value, name: str) -> float:
    return number(value, name, allow_zero=True)


def _probability(value, name: str) -> float:
    p = number(value, name, allow_zero=True)
    if p > 1.0:
        raise InvalidArgumentError(f"{name}: a probability must lie in [0, 1], got {value!r}")
    return p


class Channel:
    """Base class: a sum of components, each a kernel code and its per-link parameters."""

    #: (kernel code, parameters) of each component, in order.
    parts: tuple = ()
    #: True when receivers acknowledge packets (an :class:`Acks` in the sum).
    acks: bool = False

    def __add__(self, other: Channel) -> Channel:
        if not isinstance(other, Channel):
            return NotImplemented
        combined = Channel()
        combined.parts = self.parts + other.parts
        combined.acks = self.acks or other.acks
        combined._names = self._label() + other._label()
        return combined

    def _label(self) -> tuple[str, ...]:
        if hasattr(self, "_names"):
            return self._names
        return (repr(self),) if self.parts or self.acks else ()

    def reverse_links(self, network) -> np.ndarray:
        """Index of link ``i -> j`` for every link ``j -> i`` (E,): where acknowledgements
        travel. Every link needs its reverse."""
        pairs = np.array(links(network), dtype=np.int64).reshape(-1, 2)
        N = network.N
        key = pairs[:, 0] * N + pairs[:, 1]
        want = pairs[:, 1] * N + pairs[:, 0]
        order = np.argsort(key)
        rev = order[np.minimum(np.searchsorted(key, want, sorter=order), max(len(key) - 1, 0))]
        missing = np.flatnonzero(key[rev] != want)
        if len(missing):
            s, r = (int(v) for v in pairs[missing[0]])
            raise InvalidArgumentError(
                f"channel: acknowledgements travel on the reverse link, but link {(s, r)} "
                f"has no reverse {(r, s)}; use an undirected graph, or a channel without Acks()"
            )
        return rev.astype(np.int64)

    @property
    def max_delay(self) -> float:
        """The largest delay any packet can have (seconds)."""
        total = 0.0
        for code, params in self.parts:
            if code == K.CH_DELAY:
                total += params[0].max
            elif code in (K.CH_UNIFORM, K.CH_EXPONENTIAL):
                total += params[1].max
        return total

    @property
    def has_loss(self) -> bool:
        """True when a part can drop packets (Bernoulli or Gilbert-Elliott loss)."""
        return any(code in (K.CH_BERNOULLI, K.CH_GILBERT) for code, _ in self.parts)

    def capacity(self, dt: float) -> int:
        """Packets in flight per link the integrator keeps: ``SENDS_PER_SUBSTEP`` broadcasts in
        every substep of the largest delay fit."""
        steps = math.ceil(self.max_delay / dt - 1e-9)
        return int(min(MAX_CAPACITY, SENDS_PER_SUBSTEP * steps + 2))

    def tables(self, network) -> tuple[np.ndarray, np.ndarray]:
        """The kernel's component table (K, 3) and per-link parameters (R, E)."""
        table = np.zeros((len(self.parts), 3), dtype=np.int64)
        rows = []
        for k, (code, params) in enumerate(self.parts):
            table[k] = (code, len(rows), 0)
            rows.extend(p.per_link(network) for p in params)
        E = network.graph.num_links
        cpar = np.array(rows, dtype=np.float64).reshape(len(rows), E)
        for code, r, _ in table:
            if code == K.CH_EXPONENTIAL:
                # Links a dict leaves out have mean 0: no delay (mean 1 on an empty range).
                none = cpar[r] <= 0
                cpar[r, none], cpar[r + 1, none] = 1.0, 0.0
            if code == K.CH_UNIFORM and np.any(cpar[r] > cpar[r + 1]):
                e = int(np.argmax(cpar[r] > cpar[r + 1]))
                raise InvalidArgumentError(
                    f"low, high: need low <= high on every link; link {links(network)[e]} has "
                    f"low = {cpar[r, e]} > high = {cpar[r + 1, e]}"
                )
        return table, cpar

    def __repr__(self) -> str:
        names = self._label()
        return " + ".join(names) if names else "Ideal()"

    def __eq__(self, other) -> bool:
        return isinstance(other, Channel) and repr(self) == repr(other)

    def __hash__(self) -> int:
        return hash(repr(self))


class Ideal(Channel):
    """Every packet arrives at once (bit-identical to having no channel, with its counters)."""

    def __repr__(self) -> str:
        return "Ideal()"


class Acks(Channel):
    """Receivers acknowledge every packet they get, on the reverse link (``+ Acks()`` to a
    channel; the ack's delay and loss are that link's, drawn independently)."""

    acks = True

    def __repr__(self) -> str:
        return "Acks()"


class Delay(Channel):
    """Constant delay of ``seconds`` (>= 0) on every link, or per link."""

    def __init__(self, seconds) -> None:
        self.seconds = _Param(seconds, "seconds", _seconds)
        self.parts = ((K.CH_DELAY, (self.seconds,)),)

    def __repr__(self) -> str:
        return f"Delay({self.seconds!r})"


class UniformDelay(Channel):
    """Delay drawn uniformly from ``[low, high]`` for each packet."""

    def __init__(self, low, high) -> None:
        self.low = _Param(low, "low", _seconds)
        self.high = _Param(high, "high", _seconds)
        lo = np.asarray(self.low.value if self.low.kind != "dict" else 0.0)
        hi = np.asarray(self.high.value if self.high.kind != "dict" else math.inf)
        if np.any(lo > hi):
            raise InvalidArgumentError(f"low, high: need low <= high, got {low!r} > {high!r}")
        self.parts = ((K.CH_UNIFORM, (self.low, self.high)),)

    def __repr__(self) -> str:
        return f"UniformDelay({self.low!r}, {self.high!r})"


class ExponentialDelay(Channel):
    """Exponential delay of mean ``mean`` truncated to ``[0, bound]`` (a bounded random delay)."""

    def __init__(self, mean, bound) -> None:
        self.mean = _Param(mean, "mean", number)
        self.bound = _Param(bound, "bound", number)
        self.parts = ((K.CH_EXPONENTIAL, (self.mean, self.bound)),)

    def __repr__(self) -> str:
        return f"ExponentialDelay({self.mean!r}, {self.bound!r})"


class BernoulliLoss(Channel):
    """Each packet is lost independently with probability ``p``."""

    def __init__(self, p) -> None:
        self.p = _Param(p, "p", _probability)
        self.parts = ((K.CH_BERNOULLI, (self.p,)),)

    def __repr__(self) -> str:
        return f"BernoulliLoss({self.p!r})"


class GilbertElliott(Channel):
    """Bursty loss: a two-state (good/bad) Markov chain per link, one transition per packet.

    ``p_gb``: probability good -> bad, ``p_bg``: bad -> good (mean burst ``1 / p_bg`` packets),
    ``loss_good`` and ``loss_bad``: loss probability in each state. Every link starts good. The
    long-run loss rate is ``(p_bg loss_good + p_gb loss_bad) / (p_gb + p_bg)``.
    """

    def __init__(self, p_gb, p_bg, loss_good=0.0, loss_bad=1.0) -> None:
        self.p_gb = _Param(p_gb, "p_gb", _probability)
        self.p_bg = _Param(p_bg, "p_bg", _probability)
        self.loss_good = _Param(loss_good, "loss_good", _probability)
        self.loss_bad = _Param(loss_bad, "loss_bad", _probability)
        self.parts = ((K.CH_GILBERT, (self.p_gb, self.p_bg, self.loss_good, self.loss_bad)),)

    @property
    def loss_rate(self) -> float:
        """Stationary loss probability (scalar parameters)."""
        pgb, pbg = self.p_gb.value, self.p_bg.value
        if pgb + pbg == 0:
            return self.loss_good.value
        return (pbg * self.loss_good.value + pgb * self.loss_bad.value) / (pgb + pbg)

    def __repr__(self) -> str:
        return (f"GilbertElliott({self.p_gb!r}, {self.p_bg!r}, {self.loss_good!r}, "
                f"{self.loss_bad!r})")


_REGISTRY: dict[str, tuple[Callable[..., Channel], tuple[int, int]]] = {
    "ideal": (Ideal, (0, 0)),
    "acks": (Acks, (0, 0)),
    "delay": (Delay, (1, 1)),
    "uniform_delay": (UniformDelay, (2, 2)),
    "exp_delay": (ExponentialDelay, (2, 2)),
    "bernoulli": (BernoulliLoss, (1, 1)),
    "gilbert": (GilbertElliott, (2, 4)),
}


def register_channel(name: str, factory: Callable[..., Channel], nargs: tuple[int, int]) -> None:
    """Register ``factory`` (numbers -> Channel) under ``name``, taking nargs[0]..nargs[1]
    numbers (``name:A,B``)."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ArgumentTypeError(f"name: expected an identifier, got {name!r}")
    if not callable(factory):
        raise ArgumentTypeError(f"factory: expected a callable, got {factory!r}")
    _REGISTRY[name] = (factory, tuple(nargs))


def channel_names() -> list[str]:
    """Registered channel names, sorted."""
    return sorted(_REGISTRY)


def _one(spec: str) -> Channel:
    name, _, args = spec.strip().partition(":")
    if name not in _REGISTRY:
        raise UnknownNameError(
            f"channel: unknown name {name!r} in {spec!r}; registered names are {channel_names()} "
            "(e.g. 'delay:0.05', 'bernoulli:0.1', 'delay:0.05+bernoulli:0.1')"
        )
    factory, (lo, hi) = _REGISTRY[name]
    try:
        values = [float(v) for v in args.split(",")] if args.strip() else []
    except ValueError:
        raise InvalidArgumentError(
            f"channel: {spec!r} needs numbers after ':', separated by commas"
        ) from None
    if not lo <= len(values) <= hi:
        want = f"{lo}" if lo == hi else f"{lo} to {hi}"
        raise InvalidArgumentError(
            f"channel: {name!r} takes {want} numbers, got {len(values)} in {spec!r}"
        )
    return factory(*values)


def make_channel(spec) -> Channel | None:
    """A :class:`Channel` from itself, ``None`` (no channel) or a name such as
    ``'delay:0.05+bernoulli:0.1'``."""
    if spec is None or isinstance(spec, Channel):
        return spec
    if isinstance(spec, str):
        parts = [_one(s) for s in spec.split("+")]
        out = parts[0]
        for p in parts[1:]:
            out = out + p
        return out
    raise ArgumentTypeError(
        f"channel: expected a navenv.channels Channel, None or a name like 'delay:0.05', got "
        f"{spec!r}"
    )


def delay_tolerance(eps, eps_low, rate) -> float:
    """The largest delay for which the receivers' gap stays below ``eps`` when the trigger fires
    at ``eps_low`` and the navigator outputs move at most ``rate`` (per second, inf-norm):
    ``(eps - eps_low) / rate`` (the smallest over agents when per agent)."""
    eps = np.asarray(eps, dtype=np.float64)
    eps_low = np.asarray(eps_low, dtype=np.float64)
    rate = number(rate, "rate", allow_zero=True)
    if np.any(eps_low >= eps) or np.any(eps_low <= 0):
        raise InvalidArgumentError(f"eps_low: need 0 < eps_low < eps, got {eps_low} and {eps}")
    return math.inf if rate == 0 else float(np.min(eps - eps_low)) / rate


def check_delay_tolerance(channel: Channel | None, trigger, rate, *, stacklevel: int = 2) -> float:
    """The tolerated delay of ``trigger`` (an ``Event`` with ``eps_low``) at navigator rate
    ``rate``; warns (:class:`DelayToleranceWarning`) when ``channel.max_delay`` exceeds it."""
    eps_low = getattr(trigger, "eps_low", None)
    if eps_low is None:
        raise InvalidArgumentError(
            f"trigger: {trigger!r} has no eps_low; use Event(eps, eps_low=...) for a delay bound"
        )
    tol = delay_tolerance(trigger.eps, eps_low, rate)
    if channel is not None and channel.max_delay > tol:
        warnings.warn(
            f"channel {channel!r}: delays up to {channel.max_delay:g} s exceed the "
            f"{tol:.4g} s that {trigger!r} tolerates at navigator rate {rate:.4g}/s; lower "
            "eps_low or the delay bound",
            DelayToleranceWarning,
            stacklevel=stacklevel,
        )
    return tol


def navigator_rate(navigator_y: np.ndarray, dt: float) -> float:
    """``max_i sup_t ||dy_i^s/dt||_inf`` measured on a recorded navigator output (T, N, m)."""
    y = np.asarray(navigator_y, dtype=np.float64)
    if y.ndim != 3 or y.shape[0] < 2:
        raise ShapeError(f"navigator_y: expected (T >= 2, N, m), got {y.shape}")
    return float(np.abs(np.diff(y, axis=0)).max() / number(dt, "dt"))
