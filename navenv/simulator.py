"""``simulate``: the integrator driven by a trigger over a horizon, and its ``Trajectory``.

The state of B copies is held in :class:`BatchState` (arrays with the batch axis last, the
layout of ``navenv._kernel``); ``simulate`` and the environment both advance it with
:func:`advance`, so there is one implementation of the physics.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from navenv import _compile_notice
from navenv import _build, _codegen
from navenv import _kernel as K
from navenv.channels import (
    Channel,
    check_delay_tolerance,
    delay_tolerance,
    links,
    make_channel,
    navigator_rate,
)
from navenv.dynamics import local_layout
from navenv._checks import integer_ratio, number
from navenv.errors import ArgumentTypeError, InvalidArgumentError, ShapeError
from navenv.network import Network
from navenv.triggers import Trigger, check_runnable

__all__ = ["BatchState", "Signals", "Trajectory", "advance", "initial_state", "simulate"]

#: Default divergence bound: a copy stops when any state leaves ``|x| <= DIVERGENCE_BOUND``.
DIVERGENCE_BOUND = 1e6


@dataclass
class BatchState:
    """Integrator state of B copies of one network (batch axis last)."""

    X: np.ndarray  # (S, B) continuous state
    H: np.ndarray  # (2 N m + N + E m, B) held broadcasts
    Q: np.ndarray  # (N k + P, B) trigger thresholds and uncertainty parameters
    kstep: np.ndarray  # (B,) substeps since t = 0
    status: np.ndarray  # (B,) K.ST_RUNNING or K.ST_DIVERGED
    trig_rows: int = 0  # rows of Q that belong to the trigger
    terms: np.ndarray | None = None  # uncertainty term table with rows offset past the trigger's
    chan: tuple | None = None  # the channel's kernel tables; None: the ideal channel
    CF: np.ndarray | None = None  # channel state (``_kernel.channel_offsets``), floats
    CI: np.ndarray | None = None  # and integers
    # Arguments ``advance`` builds once and reuses (an env calls it every step): the trigger's
    # kernel row, the empty channel, record and event arrays. Never read by the kernel as state.
    _args: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def B(self) -> int:
        """Number of copies (batch size)."""
        return int(self.X.shape[1])

    def __getstate__(self) -> dict:
        # The memo holds this process's function addresses: a copy or a pickle starts afresh.
        return {**self.__dict__, "_args": {}}

    def channel_args(self) -> tuple:
        """``(chan, CF, CI)``, the kernel's ``Channel``: zero-row arrays stand for the ideal
        channel."""
        if self.chan is None:
            empty = self._args.get("channel")
            if empty is None or empty[1].shape[1] != self.B:
                B = self.B
                empty = _NO_CHANNEL, np.zeros((0, B)), np.zeros((0, B), dtype=np.int64)
                self._args["channel"] = empty
            return empty
        return self.chan, self.CF, self.CI


_NO_CHANNEL = (np.zeros((0, 3), dtype=np.int64), np.zeros((0, 0)),
               np.array([1, 0], dtype=np.int64))


@dataclass(frozen=True)
class ChannelRows:
    """Where each part of the channel state lives (``_kernel.channel_offsets``)."""

    E: int
    cap: int
    m: int

    def __post_init__(self):
        off = _build.pure.channel_offsets(self.E, self.cap, self.m)
        names = ("value", "arrival", "sent", "held_sent", "next", "nf", "head", "length",
                 "count", "chain", "delivered", "lost", "dropped", "ni", "ack_at", "ack_chain",
                 "acks_sent", "acks_lost")
        object.__setattr__(self, "off", dict(zip(names, off, strict=True)))

    def floats(self, name: str) -> slice:
        o = self.off
        size = {"value": self.E * self.cap * self.m, "arrival": self.E * self.cap,
                "sent": self.E * self.cap, "held_sent": self.E, "next": 1,
                "ack_at": self.E}[name]
        return slice(o[name], o[name] + size)

    def ints(self, name: str) -> slice:
        return slice(0, 1) if name == "seed" else slice(self.off[name], self.off[name] + self.E)


def attach_channel(state: BatchState, network: Network, channel: Channel | None, dt: float,
                   seeds: np.ndarray) -> None:
    """Give ``state`` the channel ``channel`` (None: ideal) with one seed per copy."""
    if channel is None:
        state.chan = state.CF = state.CI = None
        return
    table, cpar = channel.tables(network)
    cap = channel.capacity(dt)
    rows = ChannelRows(network.graph.num_links, cap, network.m)
    # Integer table: the buffer capacity, whether receivers acknowledge, and (with acks) the
    # reverse link of every link, on which its acknowledgements travel.
    reverse = channel.reverse_links(network) if channel.acks else np.zeros(0, dtype=np.int64)
    state.chan = (table, cpar, np.concatenate([[cap, int(channel.acks)], reverse]).astype(
        np.int64))
    state.CF = np.zeros((rows.off["nf"], state.B))
    state.CI = np.zeros((rows.off["ni"], state.B), dtype=np.int64)
    reset_channel(state, rows, np.arange(state.B), seeds)


def channel_rows(state: BatchState, network: Network) -> ChannelRows:
    return ChannelRows(network.graph.num_links, int(state.chan[2][0]), network.m)


def reset_channel(state: BatchState, rows: ChannelRows, idx: np.ndarray, seeds) -> None:
    """Empty links, zeroed counters and new seeds for copies ``idx`` (before t = 0)."""
    state.CF[:, idx] = 0.0
    state.CF[rows.floats("next"), idx] = np.inf
    state.CI[:, idx] = 0
    state.CI[0, idx] = np.asarray(seeds, dtype=np.int64) & 0xFFFFFFFF


def _kernel_terms(network: Network, terms: np.ndarray) -> np.ndarray:
    """The state's term table with the addresses of compiled user terms in this process
    (``uncertainty.Compiled``): the state holds none, so that a copy or a pickle never carries
    another process's address (the memo that holds this table starts afresh in either)."""
    user = terms[:, 0] == K.UNC_PLUGIN
    if not user.any():
        return terms
    out = terms.copy()
    addresses = network.uncertainty.addresses(network.N, network.n, network.m)
    out[user, 2] = np.asarray(addresses, dtype=np.int64)[user]
    return out


def held_rows(network: Network) -> int:
    N, m = network.N, network.m
    # own, agg, tlast, cvec, held, acked (_kernel.held_offsets, acked_row)
    return 2 * N * m + N + N * network.local_size + network.graph.num_links * m + N


def initial_state(network: Network, x0: np.ndarray, unc_params: np.ndarray, trig_rows: int = 0):
    """A :class:`BatchState` at ``t = 0`` with ``x0`` (B, N, n), before the t = 0 broadcasts."""
    N, n = network.N, network.n
    B = x0.shape[0]
    lay = local_layout(n, network.m, network.p)
    d = lay["size"].stop
    X = np.zeros((N, d, B))
    for block in ("x_id", "x_s", "xhat", "x"):  # z, zeta and eta start at 0
        X[:, lay[block], :] = np.moveaxis(x0, 0, -1)
    X = X.reshape(N * d, B)
    H = np.zeros((held_rows(network), B))
    Q = np.zeros((trig_rows + network.packed.n_unc_params, B))
    Q[trig_rows:] = unc_params.T
    terms = network.packed.terms.copy()
    terms[:, 1] += trig_rows
    return BatchState(
        X, H, Q, np.zeros(B, dtype=np.int64), np.zeros(B, dtype=np.int64), trig_rows, terms
    )


def set_trigger(state: BatchState, trigger: Trigger, N: int) -> None:
    """Write the trigger's per-agent parameters into every copy's rows of Q."""
    params = trigger.params(N).ravel()
    if params.size != state.trig_rows:
        raise ShapeError(f"trigger {trigger!r} needs {params.size} parameter rows")
    state.Q[: state.trig_rows] = params[:, None]


@dataclass
class Counters:
    """What one call of :func:`advance` measured per copy."""

    bcount: np.ndarray  # (N, B) broadcasts
    acc: np.ndarray  # (6, B) [int e_nav, int e_real, max e_nav, max e_real, e_nav, e_real]
    acc_agent: np.ndarray  # (4N, B) per-agent integrals then last values

    @classmethod
    def zeros(cls, N: int, B: int) -> Counters:
        return cls(
            np.zeros((N, B), dtype=np.int64), np.zeros((6, B)), np.zeros((4 * N, B))
        )


#: Copy-substeps below which a call with ``threads > 1`` runs serially (the same numbers): a
#: smaller call takes less time than handing it to threads (an env step of 16 copies ran at
#: half the serial speed in threads, 2026-12-24).
THREADS_MIN_WORK = 8192

# The worker threads of threaded calls, made on first use: [pool, its size, the process's id]
# (a forked child inherits the pool object without its threads, so it makes its own).
_POOL: list = [None, 0, 0]


def _advance_threads(nchunks: int, args: tuple) -> None:
    """``advance_many`` over ``nchunks`` contiguous groups of copies, in threads side by side.

    The batch entry point releases the GIL, so plain threads run it in parallel. Each group
    works on contiguous copies of its columns (each starting at column 0, which keeps the
    kernel's inner loops vectorised), written back afterwards; copies are independent, so
    every copy gets exactly the numbers of a serial call. Threads here rather than a numba
    ``parallel=True`` entry point: that one was the largest single compile of the kernel (46 s
    of CPU, 2026-12-24). The price is about 0.2 ms a call (the hand-off and numba's argument
    dispatch per group), hence :data:`THREADS_MIN_WORK`."""
    from concurrent.futures import ThreadPoolExecutor

    import numba

    nsub, dt, state, force, net, dims, terms, trig, lapnorm, xmax, out, channel, fast_addr, \
        fast_on = args
    bcount, acc, acc_agent, rec, ev, _ = out  # ev: zero rows (no recording in threads)
    chan, CF, CI = channel
    B = state[0].shape[1]
    size = -(-B // nchunks)
    groups = [(b0, min(B, b0 + size)) for b0 in range(0, B, size)]
    with_rec = rec.shape[0] > 0
    written = (*state, bcount, acc, acc_agent, CF, CI, *((rec,) if with_rec else ()))
    columns = (*state, force, *written[5:])  # force is read only

    def run(b0, b1):
        # Copies always (a contiguous slice would be a view): a call that raises or is
        # interrupted changes nothing, as the serial kernel's all-or-nothing call did.
        X, H, Q, kstep, status, f, bc, ac, aac, cf, ci, *r = (
            np.array(a[..., b0:b1], order="C") for a in columns)
        rc = r[0] if with_rec else np.zeros((0, X.shape[0], b1 - b0))
        # The one-copy generated step reads one column: a group gets the batched one or none.
        _build.compiled.advance_many(
            nsub, dt, (X, H, Q, kstep, status), f, net, dims, terms, trig, lapnorm, xmax,
            (bc, ac, aac, rc, ev, np.zeros(1, dtype=np.int64)),
            (chan, cf, ci), fast_addr, 2 if fast_on == 2 else 0, None)
        return (X, H, Q, kstep, status, bc, ac, aac, cf, ci, *((rc,) if with_rec else ()))

    # At most numba's thread count at once (the cores, or NUMBA_NUM_THREADS), as numba's own
    # pool ran the groups; more groups than workers queue, with the same numbers.
    workers = max(1, min(len(groups), numba.config.NUMBA_NUM_THREADS))
    if workers == 1:
        results = [run(*g) for g in groups]
    else:
        # The calling thread runs the first group itself: one hand-off fewer per call.
        if _POOL[1] < workers - 1 or _POOL[2] != os.getpid():
            _POOL[:] = [ThreadPoolExecutor(workers - 1, thread_name_prefix="navenv-advance"),
                        workers - 1, os.getpid()]
        rest = [_POOL[0].submit(run, *g) for g in groups[1:]]
        results = [run(*groups[0])] + [f.result() for f in rest]
    for (b0, b1), parts in zip(groups, results, strict=True):
        for a, part in zip(written, parts, strict=True):
            a[..., b0:b1] = part


def advance(
    network: Network,
    state: BatchState,
    nsub: int,
    dt: float,
    trigger: Trigger,
    *,
    force: np.ndarray | None = None,
    counters: Counters | None = None,
    record: bool = False,
    events_capacity: int = 0,
    xmax: float = DIVERGENCE_BOUND,
    threads: int = 1,
):
    """Advance every copy of ``state`` in place by ``nsub`` substeps of ``dt``.

    Returns ``(counters, rec, events)``: ``rec`` (nsub + 1, S, B) when ``record``, and the
    events (time, sender, copy, link, send time) when ``events_capacity > 0``: broadcasts with
    link -1 and, under a channel, deliveries (the buffer grows and the call is repeated from a
    copy of the state when it was too small).
    """
    pk = network.packed
    S, B = state.X.shape
    N = network.N
    args_memo = state._args
    if force is None:
        force = args_memo.get("no_force")
        if force is None or force.shape != (N, B):
            force = args_memo["no_force"] = np.zeros((N, B), dtype=np.bool_)
    if counters is None:
        counters = Counters.zeros(N, B)
    # The trigger's parameters are the first rows of Q.
    # [kind, first row of its parameters, check period in substeps, a plug-in rule's address,
    # its state derivative's address]
    key = ("trig", trigger.kind, trigger.sample_every(dt), trigger.rule_address(),
           trigger.derivative_address())
    trig = args_memo.get(key)
    if trig is None:
        trig = args_memo[key] = np.array([key[1], 0, *key[2:]], dtype=np.int64)
    prep = args_memo.get(network)
    if prep is None:
        prep = args_memo[network] = [network.uncertainty.make_callback(N, network.n), (0, 0),
                                     _kernel_terms(network, state.terms)]
    cb = prep[0]
    fast_args = prep[1]
    if fast_args[1] == 0 and cb is None and B > 0:
        # The network's generated step (navenv._codegen): kernel mode 1 for one copy, 2 for
        # a batch; same numbers as the generic kernel.
        batched = B != 1
        fast = _codegen.step_function(network, nsub * B, batched=batched)
        if fast is not None:
            fast_args = prep[1] = (fast.address, 2 if batched else 1)
    if fast_args[1] and not (state.X.flags.c_contiguous and state.H.flags.c_contiguous
                             and state.Q.flags.c_contiguous):
        fast_args = (0, 0)  # the generated steps read C-ordered (rows, B) arrays
    if record:
        rec = np.empty((nsub + 1, S, B))  # the kernel writes every row, diverged copies too
    else:
        rec = args_memo.get("rec")
        if rec is None or rec.shape[1:] != (S, B):
            rec = args_memo["rec"] = np.zeros((0, S, B))
    cap = events_capacity
    while True:
        if cap:
            # Only a recorded call can need a rerun (a too-small event buffer).
            snapshot = (state.X.copy(), state.H.copy(), state.kstep.copy(), state.status.copy())
            ch_snap = None if state.chan is None else (state.CF.copy(), state.CI.copy())
            c_snap = (counters.bcount.copy(), counters.acc.copy(), counters.acc_agent.copy())
            ev = np.zeros((cap, 5 + network.m))
            ev_count = np.zeros(1, dtype=np.int64)
        else:  # nothing is written to an empty buffer, only the count
            ev, ev_count = args_memo.get("events") or (None, None)
            if ev is None or ev.shape[1] != 5 + network.m:
                ev, ev_count = args_memo["events"] = (np.zeros((0, 5 + network.m)),
                                                      np.zeros(1, dtype=np.int64))
            ev_count[0] = 0
        # The kernel's State, KernelNet, Outputs and Channel as plain tuples (``_kernel.advance``).
        args = (
            nsub, dt, (state.X, state.H, state.Q, state.kstep, state.status), force,
            tuple(pk.net), pk.dims, prep[2], trig, pk.lapnorm, xmax,
            (counters.bcount, counters.acc, counters.acc_agent, rec, ev, ev_count),
            state.channel_args(), *fast_args,
        )  # fmt: skip
        if cb is not None:
            _build.pure.advance(*args, cb)
        elif threads > 1 and B > 1 and cap == 0 and B * nsub >= THREADS_MIN_WORK:
            _advance_threads(min(threads, B), args)
        elif B == 1:  # two entry points, so that a run compiles only the one it uses
            _build.compiled.advance_one(*args, None)
        else:
            _build.compiled.advance_many(*args, None)
        if cap == 0 or ev_count[0] <= cap:
            return counters, rec, ev[: ev_count[0]]
        # The event buffer was too small: restore and run again with room for all of them.
        state.X[...], state.H[...], state.kstep[...], state.status[...] = snapshot
        if ch_snap is not None:
            state.CF[...], state.CI[...] = ch_snap
        counters.bcount[...], counters.acc[...], counters.acc_agent[...] = c_snap
        cap = int(ev_count[0]) + 16


@dataclass(frozen=True)
class Signals:
    """States ``x`` (T, N, n) and outputs ``y`` (T, N, m) of one layer."""

    x: np.ndarray
    y: np.ndarray


@dataclass(frozen=True)
class Trajectory:
    """Result of :func:`simulate`.

    ``t`` (T,) is the substep grid up to the end (or the divergence), ``ideal``, ``navigator``
    and ``real`` are :class:`Signals`, ``dob`` holds the control generator's states
    (``xhat``, ``zeta``, ``eta``), ``broadcasts`` lists ``(time, agent)`` in time order on
    ``[0, t_final)``, the N broadcasts at t = 0 included.
    """

    t: np.ndarray
    ideal: Signals
    navigator: Signals
    real: Signals
    dob: dict
    broadcasts: list
    diverged: bool
    dt: float
    network: Network = field(repr=False)
    trigger: Trigger = field(repr=False)
    _acc: np.ndarray = field(repr=False)
    channel: Channel | None = None
    #: Under a channel: ``(arrival time, sender, receiver, send time, value (m,))`` of each
    #: delivered packet after t = 0, in time order (at t = 0 every value arrives at once).
    deliveries: list = field(default_factory=list, repr=False)
    #: The value sent with each of ``broadcasts`` (K, m).
    broadcast_values: np.ndarray | None = field(default=None, repr=False)
    _link_counts: dict | None = field(default=None, repr=False)

    @property
    def broadcast_times(self) -> np.ndarray:
        """The time of each broadcast (K,), in time order."""
        return np.array([b[0] for b in self.broadcasts])

    @property
    def broadcast_agents(self) -> np.ndarray:
        """The agent of each broadcast (K,) int64."""
        return np.array([b[1] for b in self.broadcasts], dtype=np.int64)

    def error(self, a: str = "navigator", b: str = "ideal") -> np.ndarray:
        """``max_i ||y_i^a - y_i^b||_inf`` at each time, for two of ideal/navigator/real."""
        ya, yb = getattr(self, a).y, getattr(self, b).y
        return np.abs(ya - yb).max(axis=(1, 2))

    def metrics(self) -> dict:
        """Counts and errors: ``_max`` is the maximum over the run, ``_mean`` the time average
        (trapezoid rule on the substep grid) of the error signal."""
        span = self.t[-1] - self.t[0]
        mean = (lambda v: v / span) if span > 0 else (lambda v: 0.0)
        return {
            "broadcasts": len(self.broadcasts),
            "nav_ideal_error_max": float(self._acc[2]),
            "nav_ideal_error_mean": float(mean(self._acc[0])),
            "real_nav_error_max": float(self._acc[3]),
            "real_nav_error_mean": float(mean(self._acc[1])),
            "diverged": bool(self.diverged),
            "t_end": float(self.t[-1]),
            **self.channel_metrics(),
        }

    def channel_metrics(self) -> dict:
        """Packets per link summed over links (sent = delivered + lost + dropped + in flight;
        the t = 0 broadcasts included), and the age ``t - send time`` of the held values
        (time average and maximum over links). Empty without a channel."""
        c = self._link_counts
        if c is None:
            return {}
        age_mean, age_max = self.held_age()
        out = {}
        if getattr(self.trigger, "eps_low", None) is not None and self.t.size > 1:
            # The delay the trigger tolerates at the navigator rate of this run.
            rate = navigator_rate(self.navigator.y, self.dt)
            out["delay_tolerance"] = delay_tolerance(self.trigger.eps, self.trigger.eps_low, rate)
        return {
            **out,
            "packets_sent": int(c["count"].sum()),
            "packets_delivered": int(c["delivered"].sum()),
            "packets_lost": int(c["lost"].sum()),
            "packets_dropped": int(c["dropped"].sum()),
            "packets_in_flight": int(c["length"].sum()),
            "held_age_mean": age_mean,
            "held_age_max": age_max,
        }

    def receiver_gap(self) -> np.ndarray:
        """(T, E): ``||y_j^s(t) - yhat_{j->i}(t)||_inf`` on each link j -> i (``links``) at each
        time of ``t``: how far the value a receiver holds is from the sender's navigator."""
        pairs = links(self.network)
        tol = K.TIME_TOL_REL * self.dt
        arrivals = [[] for _ in pairs]
        index = {pair: e for e, pair in enumerate(pairs)}
        values = self.broadcast_values
        for k, (t, i) in enumerate(self.broadcasts):
            for e, (snd, _) in enumerate(pairs):
                if snd == i and (t == 0.0 or self.channel is None):
                    arrivals[e].append((t, values[k]))
        for t_arr, snd, rcv, _, value in self.deliveries:
            arrivals[index[(snd, rcv)]].append((t_arr, value))
        ys = self.navigator.y
        gap = np.zeros((self.t.size, len(pairs)))
        for e, (snd, _) in enumerate(pairs):
            times = np.array([a[0] for a in arrivals[e]])
            held = np.stack([a[1] for a in arrivals[e]])
            k = np.searchsorted(times - tol, self.t, side="right") - 1
            gap[:, e] = np.abs(ys[:, snd, :] - held[k]).max(axis=1)
        return gap

    def held_age(self) -> tuple[float, float]:
        """Time average (over links and [0, t_end]) and maximum of the held values' age."""
        E = self.network.graph.num_links
        T = float(self.t[-1])
        if E == 0 or T <= 0:
            return 0.0, 0.0
        index = {pair: e for e, pair in enumerate(links(self.network))}
        # Per link the age is t - s_k between arrivals; every link holds a t = 0 value first.
        sent = [[(0.0, 0.0)] for _ in range(E)]
        for t_arr, snd, rcv, t_send, _ in self.deliveries:
            sent[index[(snd, rcv)]].append((t_arr, t_send))
        total, worst = 0.0, 0.0
        for pieces in sent:
            for k, (a, s) in enumerate(pieces):
                b = pieces[k + 1][0] if k + 1 < len(pieces) else T
                total += 0.5 * ((b - s) ** 2 - (a - s) ** 2)
                worst = max(worst, b - s)
        return total / (E * T), worst


def _check_number(value, name: str) -> float:
    return number(value, name)


def check_x0(network: Network, x0) -> np.ndarray:
    """``x0`` as a float64 (N, n) array, or a ShapeError naming the allowed shapes."""
    N, n = network.N, network.n
    try:
        arr = np.array(x0, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(f"x0: expected an array of numbers, got {x0!r}") from exc
    if arr.shape == (N,) and n == 1:
        arr = arr[:, None]
    if arr.shape != (N, n):
        allowed = f"({N}, {n})" + (f" or ({N},)" if n == 1 else "")
        raise ShapeError(f"x0: expected shape {allowed} (agents x states), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidArgumentError("x0: every initial state must be finite")
    return arr


def steps_in(t_final: float, dt: float, name: str = "t_final") -> int:
    """``t_final / dt`` as an int, or a StepSizeError when it is not (close to) one."""
    return integer_ratio(t_final, dt, f"{name} / dt ({name} = {t_final}, dt = {dt})",
                         f"use {name} a multiple of dt, for example {name} = {{k}}")


def simulate(
    network: Network,
    trigger: Trigger,
    x0,
    t_final: float,
    dt: float = 1e-3,
    channel=None,
    *,
    seed: int | None = None,
    xmax: float = DIVERGENCE_BOUND,
) -> Trajectory:
    """Simulate ideal model, navigator, DOB and real plant of ``network`` under ``trigger``.

    Parameters
    ----------
    network : Network
    trigger : Trigger
        Decides the broadcasts (``navenv.triggers``); every agent also broadcasts at t = 0.
    x0 : array_like, shape (N, n), or (N,) when n = 1
        Initial state of every layer.
    t_final : float
        Horizon; ``t_final / dt`` must be an integer.
    dt : float
        RK4 substep (default 1e-3).
    channel : Channel, str or None
        Delay and loss per directed link (``navenv.channels``, or a name such as
        ``"delay:0.05+bernoulli:0.1"``); None: every broadcast arrives at once. With the
        delay-tolerant ``Event(eps, eps_low=...)`` a :class:`~navenv.channels.DelayToleranceWarning`
        reports a delay bound beyond what the trigger tolerates at the run's navigator rate
        (``metrics()["delay_tolerance"]``).
    seed : int, optional
        Draws the uncertainty's parameters when it is a family (``Uniform`` parameters) and
        the channel's draws (from a separate stream).
    xmax : float
        Divergence bound: the run stops with ``metrics()["diverged"]`` when a state leaves
        ``|x| <= xmax`` or becomes non-finite; no NaN is returned.
    """
    if not isinstance(network, Network):
        raise ArgumentTypeError(f"network: expected a navenv Network, got {network!r}")
    if not isinstance(trigger, Trigger):
        raise ArgumentTypeError(f"trigger: expected a navenv.triggers Trigger, got {trigger!r}")
    check_runnable(trigger)
    _compile_notice.announce("one")  # now if logging came after the import, or one copy is cold
    channel = make_channel(channel)
    trigger.check_channel(channel)
    t_final = _check_number(t_final, "t_final")
    dt = _check_number(dt, "dt")
    xmax = _check_number(xmax, "xmax")
    nsub = steps_in(t_final, dt)
    network.check_substep(dt)
    trigger.check(network)
    x = check_x0(network, x0)
    N, n, m, p = network.N, network.n, network.m, network.p
    seeds = np.random.SeedSequence(seed)
    rng = np.random.default_rng(seeds)
    trig_params = trigger.params(N)
    state = initial_state(network, x[None], network.sample_uncertainty(rng)[None], trig_params.size)
    set_trigger(state, trigger, N)
    if channel is not None:
        # A stream of its own: the channel's draws do not depend on the uncertainty's.
        attach_channel(state, network, channel, dt, seeds.spawn(1)[0].generate_state(1))
    force = np.ones((N, 1), dtype=np.bool_)
    counters, rec, ev = advance(
        network, state, nsub, dt, trigger, force=force, record=True,
        events_capacity=4 * N + nsub // 4, xmax=xmax,
    )  # fmt: skip
    T = int(state.kstep[0]) + 1
    lay = local_layout(n, m, p)
    rec = rec[:T, :, 0].reshape(T, N, lay["size"].stop)
    C = np.stack([mdl.C for mdl in network.models])

    # Views of the record (each layer's columns of it), not copies: a 10 s run's record is
    # ~2 MB and copying it was a fifth of simulate's time for the paper's scenario.
    def layer(block: str) -> Signals:
        xs = rec[:, :, lay[block]]
        if n == 1:  # one product per output: einsum's numbers (up to the sign of a zero)
            return Signals(xs, xs * C[None, :, :, 0])
        return Signals(xs, np.einsum("imn,tin->tim", C, xs))

    # Broadcasts count on [0, t_final): one at the final instant would inform nothing.
    sends = ev[(ev[:, 3] < 0) & (ev[:, 0] < nsub * dt - K.TIME_TOL_REL * dt)]
    sends = sends[np.lexsort((sends[:, 1], sends[:, 0]))]
    broadcasts = [(float(t), int(i)) for t, i in sends[:, :2]]
    deliveries = _deliveries(network, ev[ev[:, 3] >= 0])
    navigator = layer("x_s")
    if (channel is not None and getattr(trigger, "eps_low", None) is not None and T > 1
            and channel.max_delay > 0):
        # Reported after the run: the tolerance needs the navigator's rate, measured here.
        check_delay_tolerance(channel, trigger, navigator_rate(navigator.y, dt), stacklevel=3)
    dob = {key: rec[:, :, lay[key]] for key in ("xhat", "zeta", "eta")}
    return Trajectory(
        t=np.arange(T) * dt, ideal=layer("x_id"), navigator=navigator, real=layer("x"), dob=dob,
        broadcasts=broadcasts, diverged=bool(state.status[0] == K.ST_DIVERGED), dt=dt,
        network=network, trigger=trigger, _acc=counters.acc[:, 0].copy(), channel=channel,
        deliveries=deliveries, _link_counts=_link_counts(state, network),
        broadcast_values=np.ascontiguousarray(sends[:, 5:]),
    )  # fmt: skip


def _deliveries(network: Network, ev: np.ndarray) -> list:
    pairs = links(network)
    order = np.lexsort((ev[:, 3], ev[:, 0]))
    return [(float(ev[k, 0]), *pairs[int(ev[k, 3])], float(ev[k, 4]), ev[k, 5:].copy())
            for k in order]


def _link_counts(state: BatchState, network: Network) -> dict | None:
    if state.chan is None:
        return None
    rows = channel_rows(state, network)
    counts = {key: state.CI[rows.ints(key), 0].copy()
              for key in ("count", "delivered", "lost", "dropped", "length")}
    counts["held_sent"] = state.CF[rows.floats("held_sent"), 0].copy()
    return counts

