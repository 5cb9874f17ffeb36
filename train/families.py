"""The analytic trigger families as search spaces, and many of their points evaluated at once.

A :class:`Family` is one analytic rule in one way of running it:

- ``native``: the env runs the rule itself as broadcast mode's base trigger (continuous
  threshold, events located inside the substep: ``navenv.simulate``'s numbers);
- ``threshold``: the rule's threshold at each decision instant, held until the next (what a
  threshold-mode policy, a learned one included, can express exactly).

:class:`BatchEvaluator` runs P points of one family on the same K seeded episodes in one
batched core of P K copies, through :func:`train.evaluate.run_episodes` (so every metric is the
evaluation tool's), the copies of point p seeded with the K seeds in order: every point sees
the same initial states (common random numbers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from agents.base import Policy
from agents.baselines import GatedResend, unacked_after, with_force
from navenv import triggers as T
from navenv.env_core import NCSCore
from navenv.errors import InvalidArgumentError
from navenv.simulator import Counters, advance

__all__ = ["FAMILIES", "BatchEvaluator", "Dim", "Family", "Space", "bound_hits", "default_spaces",
           "degree_classes", "policy_name"]  # fmt: skip


@dataclass(frozen=True)
class Dim:
    """One searched parameter: bounds, and whether it is searched on a log scale."""

    name: str
    lo: float
    hi: float
    log: bool = True
    #: The bound is the rule's own limit (``sigma < 1`` of the dynamic rule, the env's threshold
    #: floor of a held threshold), not a choice of the box: a point may sit on it.
    lo_hard: bool = False
    hi_hard: bool = False

    def value(self, u):
        """Parameter value(s) at unit coordinate(s) ``u`` in [0, 1]."""
        u = np.clip(u, 0.0, 1.0)
        if self.log:
            return self.lo * (self.hi / self.lo) ** u
        return self.lo + (self.hi - self.lo) * u

    def unit(self, v):
        """Inverse of :meth:`value` (clipped to [0, 1])."""
        v = np.asarray(v, dtype=np.float64)
        if self.log:
            u = np.log(np.maximum(v, 1e-300) / self.lo) / math.log(self.hi / self.lo)
        else:
            u = (v - self.lo) / (self.hi - self.lo)
        return np.clip(u, 0.0, 1.0)


@dataclass(frozen=True)
class Family:
    """An analytic trigger family, the mode it runs in, and the box its parameters lie in.

    ``scale`` is the index of the parameter that moves the broadcast rate most (the threshold
    level); the search steers it to fill the rate axis."""

    name: str
    mode: str
    dims: tuple[Dim, ...]
    scale: int = 0
    #: The rule reads acknowledgements: a space only under a channel with acks.
    needs_acks: bool = False
    #: Env settings the rule's mode needs, as (key, value) pairs (``GatedResend.ENV_KWARGS``).
    env: tuple = ()

    @property
    def label(self) -> str:
        """The family's name with its ``@mode``."""
        return f"{self.name}@{self.mode}"

    @property
    def trigger_class(self) -> type:
        """The trigger class of the family (``navenv.triggers.TRIGGER_FAMILIES``)."""
        return T.TRIGGER_FAMILIES[self.name][0]

    def repair(self, params: np.ndarray) -> np.ndarray:
        """Parameters (..., N, k) moved into the family's admissible set."""
        if self.name == "dynamic":
            # Yi et al.'s condition beta >= (1 - delta) / theta, with a hair of margin.
            params = params.copy()
            need = (1.0 - params[..., 4]) / params[..., 2]
            params[..., 3] = np.maximum(params[..., 3], need * (1.0 + 1e-9))
        return params

    def trigger(self, params: np.ndarray) -> T.Trigger:
        """The trigger of one point, ``params`` (N, k) (rows equal: shared parameters)."""
        cols = [_shared_or_column(params[:, j]) for j in range(params.shape[1])]
        return self.trigger_class(*cols)


def _shared_or_column(col: np.ndarray):
    return float(col[0]) if np.all(col == col[0]) else [float(v) for v in col]


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def policy_name(family: Family, params: np.ndarray) -> str:
    """The ``agents.spec`` name of one point (``params`` (N, k)), with its ``@mode``.

    Parameters are written with 12 significant digits, so that the named policy runs the
    point's own numbers (a rounded name would be another point)."""
    params = np.asarray(params, dtype=np.float64)

    def group(row):
        return ",".join(f"{v:.12g}" for v in row)

    if np.all(params == params[0]):
        body = group(params[0])
    else:
        body = "/".join(group(row) for row in params)
    return f"{family.name}:{body}@{family.mode}"


# The boxes. Thresholds and gains on a log scale; sigma and delta of the dynamic rule, which
# live in [0, 1), on a linear one. A front point on a bound that is not hard means the box cut
# the search short (:func:`bound_hits`): the paper front of 2026-12-21, with c0 >= 3e-3 and
# c1 <= 10, sat on c0's bound at every rate from 2.5 to 10 /s and on c1's below 0.55 /s.
# A gain at its lower bound switches its term off (c1 = 1e-3 adds at most 1e-3 to the
# threshold, sigma = 1e-3 a thousandth of the disagreement), and a rate alpha at either end
# makes the decaying term constant over the horizon (alpha 1e-3: 1 % in 10 s) or gone after
# the first decision (alpha 100: e^-5 at 0.05 s): those bounds are hard. So is c0 = 1e-4, a
# fiftieth of the smallest error on the paper front: the rules must keep c0 > 0 (no chatter at
# consensus), and taking the front's points on that bound to c0 = 1e-6 moved their rates and
# errors by less than 0.5 % (2026-12-22, 48 training episodes). theta = 1e4 is the static
# rule's limit. eta0 = 1e-4 is eta starting at rest (eta0 = 0 is admissible with c0 > 0): the
# lossy-channel front's point on it moved by 1e-7 in error, not at all in rate, at eta0 = 0.
# The dynamic rule's beta >= 1e-4 and eta0 <= 1e6 were 0.01 and 1e4 until 2026-12-22, when
# three paper front points at 0.65-0.72 /s sat on them.
_C0 = Dim("c0", 1e-4, 3.0, lo_hard=True)
_C1 = Dim("c1", 1e-3, 100.0, lo_hard=True)
_ALPHA = Dim("alpha", 1e-3, 100.0, lo_hard=True, hi_hard=True)
_SIGMA = Dim("sigma", 1e-3, 3.0, lo_hard=True)
#: A held threshold's level: its lower bound is the env's default floor ``eps_min``.
_HELD_C0 = Dim("c0", 0.01, 2.0, lo_hard=True)
FAMILIES: dict[str, Family] = {f.label: f for f in (
    Family("event", "native", (Dim("eps", 0.01, 3.0),)),
    Family("periodic", "native", (Dim("period", 0.08, 3.0),)),
    Family("centralized", "native", (Dim("sigma", 0.05, 50.0),)),
    Family("decaying", "native", (_C0, _C1, _ALPHA)),
    Family("state", "native", (Dim("eps0", 1e-4, 3.0), _SIGMA)),
    Family("combined", "native", (_C0, _C1, _ALPHA, _SIGMA)),
    Family("dynamic", "native", (
        _C0, Dim("sigma", 0.0, 0.99, log=False, lo_hard=True, hi_hard=True),
        Dim("theta", 1e-3, 1e4, hi_hard=True), Dim("beta", 1e-4, 1e3),
        Dim("delta", 0.0, 1.0, log=False, lo_hard=True, hi_hard=True),
        Dim("eta0", 1e-4, 1e6, lo_hard=True),
    )),
    # Re-sends an unacknowledged value after a timeout (a channel with acknowledgements).
    Family("resend", "native", (Dim("eps", 1e-4, 3.0), Dim("timeout", 0.02, 2.0), _SIGMA),
           needs_acks=True),
    # Held at decision instants: what threshold mode can express.
    Family("decaying", "threshold", (_HELD_C0, _C1, _ALPHA)),
    Family("state", "threshold", (replace(_HELD_C0, name="eps0"), _SIGMA)),
    Family("combined", "threshold", (_HELD_C0, _C1, _ALPHA, _SIGMA)),
    # The combined threshold held, and a re-send where an ack is overdue and the agent has
    # moved eps_r from the value last acknowledged (agents.baselines.GatedResend). A timeout
    # of the horizon, or a gap of 10 (twice the initial states' range), never re-sends: the
    # rule's own limit, combined@threshold.
    Family("gated", "threshold_force", (
        _HELD_C0, _C1, _ALPHA, _SIGMA, Dim("timeout", 0.02, 10.0, hi_hard=True),
        Dim("eps_r", 1e-4, 10.0, hi_hard=True),
    ), needs_acks=True, env=tuple(GatedResend.ENV_KWARGS.items())),
)}  # fmt: skip


def bound_hits(label: str, params) -> list[str]:
    """The parameters of one point of space ``label`` (``family@mode``, ``/degree`` allowed;
    ``params`` (N, k)) that sit on a bound of the box that is not hard: a front point there was
    stopped by the box, not by the rule, and the box must be widened."""
    fam = FAMILIES[label.split("/")[0]]
    params = np.asarray(params, dtype=np.float64)
    hits = []
    for j, d in enumerate(fam.dims):
        u = d.unit(params[..., j])
        if (not d.lo_hard and np.any(u <= 1e-9)) or (not d.hi_hard and np.any(u >= 1 - 1e-9)):
            hits.append(d.name)
    return hits


def default_spaces(env_kwargs: dict) -> list[str]:
    """Every space of :data:`FAMILIES` that runs on the env of ``env_kwargs`` (the re-sending
    rule only under a channel with acknowledgements)."""
    from navenv.channels import make_channel

    channel = make_channel(env_kwargs.get("channel"))
    acks = channel is not None and channel.acks
    return [label for label, fam in FAMILIES.items() if acks or not fam.needs_acks]


def _add_registered(name: str) -> None:
    """A trigger registered with bounds (``navenv.triggers.register_trigger``) as a native
    space; its first parameter is taken as the level that moves the rate most."""
    bounds = T.REGISTERED_TRIGGERS[name][2]
    if bounds is None:
        return
    dims = tuple(Dim(p, lo, hi, log=lo > 0) for p, (lo, hi) in bounds.items())
    fam = Family(name, "native", dims)
    FAMILIES[fam.label] = fam


T.on_register(_add_registered)


def degree_classes(network) -> np.ndarray:
    """Class index per agent (N,): agents of equal weighted in-degree share a class (an agent
    can tell its degree from the neighbour mask of its observation)."""
    deg = np.round(np.asarray(network.graph.in_degree, dtype=np.float64), 12)
    _, cls = np.unique(deg, return_inverse=True)
    return cls.astype(np.int64)


@dataclass(frozen=True)
class Space:
    """A family's parameters as a flat vector of unit coordinates: one set shared by every
    agent (``classes`` None), or one set per class of agents (``classes`` (N,))."""

    family: Family
    N: int
    classes: np.ndarray | None = None

    @property
    def n_sets(self) -> int:
        """The number of parameter sets (1 when shared, else the number of classes)."""
        return 1 if self.classes is None else int(self.classes.max()) + 1

    @property
    def dim(self) -> int:
        """The length of the unit-coordinate vector (sets times the family's dims)."""
        return self.n_sets * len(self.family.dims)

    @property
    def label(self) -> str:
        """The family's label, with ``/degree`` when the sets are per class."""
        return self.family.label + ("" if self.classes is None else "/degree")

    def decode(self, u: np.ndarray) -> np.ndarray:
        """Parameters (P, N, k) of unit coordinates ``u`` (P, dim)."""
        u = np.atleast_2d(u)
        k = len(self.family.dims)
        sets = u.reshape(u.shape[0], self.n_sets, k)
        vals = np.stack([d.value(sets[:, :, j]) for j, d in enumerate(self.family.dims)],
                        axis=-1)  # (P, n_sets, k)  # fmt: skip
        idx = np.zeros(self.N, dtype=np.int64) if self.classes is None else self.classes
        return self.family.repair(vals[:, idx, :])

    def encode(self, params: np.ndarray) -> np.ndarray:
        """Unit coordinates (P, dim) of parameters (P, N, k) (the first agent of each class)."""
        params = np.asarray(params, dtype=np.float64)
        idx = np.zeros(self.N, dtype=np.int64) if self.classes is None else self.classes
        first = [int(np.flatnonzero(idx == c)[0]) for c in range(self.n_sets)]
        cols = [d.unit(params[:, first, j]) for j, d in enumerate(self.family.dims)]
        return np.stack(cols, axis=-1).reshape(params.shape[0], -1)


class _Batch(Policy):
    """P points of a family over P K copies (point-major): native rules run in the env (actions
    0), held thresholds from the combined formula, of which every gap-threshold family is a
    special case with the same arithmetic."""

    name = "batch"

    def __init__(self, family: Family, params: np.ndarray) -> None:
        self.family = family
        self.params = params  # (B, N, k)
        self.modes = ("broadcast",) if family.mode == "native" else (family.mode,)
        if family.mode != "native":
            k = params.shape[-1]
            z = np.zeros(params.shape[:-1])
            # The gated rule's first four parameters are the combined threshold's.
            cols = {
                "decaying": lambda p: (p[..., 0], p[..., 1], p[..., 2], z),
                "state": lambda p: (p[..., 0], z, z, p[..., 1]),
                "combined": lambda p: (p[..., 0], p[..., 1], p[..., 2], p[..., 3]),
            }["combined" if family.name == "gated" else family.name]
            self._rule = cols(params)
            if k != len(family.dims):
                raise InvalidArgumentError(f"{family.label}: expected {len(family.dims)} "
                                           f"parameters, got {k}")  # fmt: skip

    def bind(self, env):
        super().bind(env)
        if self.family.mode == "native":
            self._core.set_trigger_params(self.params)
        return self

    def _act(self, obs, state):
        b = self.binding
        if self.family.mode == "native":
            return np.zeros(obs.shape[:2], dtype=np.int64)
        c0, c1, alpha, sigma = self._rule
        t = b.time(obs)[:, None]
        eps = T.combined_threshold(t, b.lap_hat_inf(obs), c0, c1, alpha, sigma)
        action = b.action_from_eps(np.clip(eps, b.eps_min, b.eps_max))
        if self.family.mode != "threshold_force":
            return action
        p = self.params  # (B, N, k): the gated rule's timeout and eps_r
        return with_force(action, unacked_after(obs, b.layout, p[..., 4], p[..., 5]))


class BatchEvaluator:
    """Runs points of analytic families on the episodes seeded ``seeds`` (see the module
    docstring); ``env_kwargs`` are :class:`NCSCore`'s (not ``action_mode`` or ``trigger``).

    Calling it with a family and parameters (P, N, k) returns per-point, per-episode arrays
    (P, K) of the evaluation tool's metrics ``broadcast_rate``, ``nav_ideal_error_mean`` and
    ``return_mean``. ``max_copies`` bounds one core's batch (points are run in chunks)."""

    METRICS = ("broadcast_rate", "nav_ideal_error_mean", "return_mean")

    def __init__(self, env_kwargs: dict, seeds, *, threads: int = 1, max_copies: int = 8192):
        bad = {"action_mode", "trigger"} & set(env_kwargs)
        if bad:
            raise InvalidArgumentError(f"env_kwargs: {sorted(bad)} are chosen per family")
        self.env_kwargs = dict(env_kwargs)
        self.seeds = [int(s) for s in seeds]
        self.threads = int(threads)
        self.max_points = max(1, int(max_copies) // max(1, len(self.seeds)))
        probe = NCSCore(1, **self.env_kwargs)
        self.network = probe.network
        self.N = probe.N
        self.cfg = probe.cfg
        self.points_evaluated = 0
        self._cores: dict = {}

    def _core(self, family: Family, P: int) -> NCSCore:
        key = (family.label, P)
        core = self._cores.get(key)
        if core is None:
            if family.mode == "native":
                mid = Space(family, self.N).decode(np.full((1, len(family.dims)), 0.5))[0]
                kw = {"action_mode": "broadcast", "trigger": family.trigger(mid)}
            else:
                kw = {"action_mode": family.mode, **dict(family.env)}
            core = NCSCore(P * len(self.seeds), autoreset=False, threads=self.threads,
                           **{**self.env_kwargs, **kw})  # fmt: skip
            self._cores = {k: v for k, v in self._cores.items() if k[0] != family.label}
            self._cores[key] = core
        return core

    def __call__(self, family: Family, params: np.ndarray) -> dict:
        """``{metric: (P, K) array}`` of ``family`` at ``params`` (P, N, k) (class docstring)."""
        from train.evaluate import run_episodes

        params = family.repair(np.asarray(params, dtype=np.float64))
        P, K = params.shape[0], len(self.seeds)
        out = {m: np.empty((P, K)) for m in self.METRICS}
        for start in range(0, P, self.max_points):
            chunk = params[start:start + self.max_points]
            p = chunk.shape[0]
            core = self._core(family, p)
            per = self._native(core, chunk) if family.mode == "native" else None
            if per is None:
                per = run_episodes(_Batch(family, np.repeat(chunk, K, axis=0)), core,
                                   self.seeds * p)  # fmt: skip
            for m in self.METRICS:
                out[m][start:start + p] = per[m].reshape(p, K)
        self.points_evaluated += P
        return out

    def _native(self, core: NCSCore, chunk: np.ndarray) -> dict | None:
        """The episodes of a native rule in one integrator call over the horizon (no decision
        to take, so no step loop): the evaluation tool's numbers up to rounding (its per-step
        sums are grouped otherwise; ``tests/test_tune.py``). None when a copy diverged, whose
        metrics need the env's accounting."""
        cfg = core.cfg
        core.set_trigger_params(np.repeat(chunk, len(self.seeds), axis=0))
        core.reset(seed=self.seeds * chunk.shape[0])
        c = Counters.zeros(core.N, core.B)
        advance(core.network, core.state, cfg.max_cycles * cfg.substeps_per_decision,
                cfg.substep, core._trigger, counters=c, xmax=cfg.divergence_bound,
                threads=self.threads)  # fmt: skip
        if np.any(core.state.status != 0):
            return None
        T, N = cfg.horizon, core.N
        sent = c.bcount.sum(axis=0).astype(np.float64)
        err = c.acc[0] / T
        rate = (sent + core._total_bcast.sum(axis=0)) / (N * T)
        ret = -(cfg.comm_cost * sent / N + cfg.error_weight * c.acc[0] / cfg.decision_period)
        return {"broadcast_rate": rate, "nav_ideal_error_mean": err, "return_mean": ret}
