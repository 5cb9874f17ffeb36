"""``simulate``: the integrator driven by a trigger over a horizon, and its ``Trajectory``.

The state of B copies is held in :class:`BatchState` (arrays with the batch axis last, the
layout of ``navenv._kernel``); ``simulate`` and the environment both advance it with
:func:`advance`, so there is one implementation of the physics.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from navenv import _build
from navenv import _kernel as K
from navenv.dynamics import local_layout
from navenv._checks import integer_ratio, number
from navenv.errors import ArgumentTypeError, InvalidArgumentError, ShapeError
from navenv.network import Network
from navenv.triggers import Trigger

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

    @property
    def B(self) -> int:
        return int(self.X.shape[1])


def held_rows(network: Network) -> int:
    N, m = network.N, network.m
    return 2 * N * m + N + N * network.local_size + network.graph.num_links * m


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
    broadcast events (time, agent, copy) when ``events_capacity > 0`` (the buffer grows and the
    call is repeated from a copy of the state when it was too small).
    """
    pk = network.packed
    N, B = network.N, state.B
    if force is None:
        force = np.zeros((N, B), dtype=np.bool_)
    if counters is None:
        counters = Counters.zeros(N, B)
    # The trigger's parameters are the first rows of Q.
    trig = np.array([trigger.kind, 0, trigger.sample_every(dt), 0], dtype=np.int64)
    cb = network.uncertainty.make_callback(network.N, network.n)
    S = state.X.shape[0]
    rec = np.zeros((nsub + 1 if record else 0, S, B))
    cap = events_capacity
    while True:
        if cap:
            # Only a recorded call can need a rerun (a too-small event buffer).
            snapshot = (state.X.copy(), state.H.copy(), state.kstep.copy(), state.status.copy())
            c_snap = (counters.bcount.copy(), counters.acc.copy(), counters.acc_agent.copy())
        ev = np.zeros((cap, 3))
        ev_count = np.zeros(1, dtype=np.int64)
        args = (
            nsub, dt, state.X, state.H, state.Q, state.kstep, state.status, force, pk.net,
            pk.dims, state.terms, trig, pk.lapnorm, xmax, counters.bcount, counters.acc,
            counters.acc_agent, rec, ev, ev_count,
        )  # fmt: skip
        if cb is not None:
            _build.pure.advance(*args, cb)
        elif threads > 1 and B > 1 and cap == 0:
            _build.compiled.advance_parallel(min(threads, B), *args)
        else:
            _build.compiled.advance(*args, None)
        if cap == 0 or ev_count[0] <= cap:
            return counters, rec, ev[: ev_count[0]]
        # The event buffer was too small: restore and run again with room for all of them.
        state.X[...], state.H[...], state.kstep[...], state.status[...] = snapshot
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

    @property
    def broadcast_times(self) -> np.ndarray:
        return np.array([b[0] for b in self.broadcasts])

    @property
    def broadcast_agents(self) -> np.ndarray:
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
        }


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
    channel : None
        Reserved for imperfect communication (only the ideal channel exists).
    seed : int, optional
        Draws the uncertainty's parameters when it is a family (``Uniform`` parameters).
    xmax : float
        Divergence bound: the run stops with ``metrics()["diverged"]`` when a state leaves
        ``|x| <= xmax`` or becomes non-finite; no NaN is returned.
    """
    if not isinstance(network, Network):
        raise ArgumentTypeError(f"network: expected a navenv Network, got {network!r}")
    if not isinstance(trigger, Trigger):
        raise ArgumentTypeError(f"trigger: expected a navenv.triggers Trigger, got {trigger!r}")
    if channel is not None:
        raise InvalidArgumentError("channel: only the ideal channel (None) is available")
    t_final = _check_number(t_final, "t_final")
    dt = _check_number(dt, "dt")
    xmax = _check_number(xmax, "xmax")
    nsub = steps_in(t_final, dt)
    network.check_substep(dt)
    trigger.check(network)
    x = check_x0(network, x0)
    N, n, m, p = network.N, network.n, network.m, network.p
    rng = np.random.default_rng(seed)
    trig_params = trigger.params(N)
    state = initial_state(network, x[None], network.sample_uncertainty(rng)[None], trig_params.size)
    set_trigger(state, trigger, N)
    force = np.ones((N, 1), dtype=np.bool_)
    counters, rec, ev = advance(
        network, state, nsub, dt, trigger, force=force, record=True,
        events_capacity=4 * N + nsub // 4, xmax=xmax,
    )  # fmt: skip
    T = int(state.kstep[0]) + 1
    lay = local_layout(n, m, p)
    rec = rec[:T, :, 0].reshape(T, N, lay["size"].stop)
    C = np.stack([mdl.C for mdl in network.models])

    def layer(block: str) -> Signals:
        xs = np.ascontiguousarray(rec[:, :, lay[block]])
        return Signals(xs, np.einsum("imn,tin->tim", C, xs))

    # Broadcasts count on [0, t_final): one at the final instant would inform nothing.
    ev = ev[ev[:, 0] < nsub * dt - K.TIME_TOL_REL * dt]
    order = np.lexsort((ev[:, 1], ev[:, 0]))
    broadcasts = [(float(ev[k, 0]), int(ev[k, 1])) for k in order]
    dob = {key: np.ascontiguousarray(rec[:, :, lay[key]]) for key in ("xhat", "zeta", "eta")}
    return Trajectory(
        t=np.arange(T) * dt, ideal=layer("x_id"), navigator=layer("x_s"), real=layer("x"), dob=dob,
        broadcasts=broadcasts, diverged=bool(state.status[0] == K.ST_DIVERGED), dt=dt,
        network=network, trigger=trigger, _acc=counters.acc[:, 0].copy(),
    )  # fmt: skip

