"""Analytic baselines: the core's triggers (``navenv.triggers``) as policies, and a few bounds.

Each trigger policy wraps one :class:`navenv.triggers.Trigger` and evaluates its numpy rule
(:meth:`~navenv.triggers.Trigger.threshold`, :meth:`~navenv.triggers.Trigger.phi`), the one
implementation of the rule outside the compiled kernel, on signals read from the observation's
named fields.

Action modes:

- **threshold mode** (gap-threshold triggers only: event, decaying, state): the action is the
  one for the threshold the rule has *at the decision instant*
  (:meth:`~navenv.env_core.NCSCore.action_from_eps`); the env then runs the event trigger with
  that constant threshold, located inside the substep, until the next decision. For
  ``EventTrigger`` this is exactly ``navenv.simulate(..., Event(eps))``; for the decaying and
  state-dependent rules it holds the threshold constant over each decision period (a
  zero-order hold of ``eps(t)``). Thresholds are clipped to the env's ``[eps_min, eps_max]``;
  a constant ``eps`` outside that range cannot be served and raises at bind time.
- **broadcast mode** (every rule but the dynamic one): the agent broadcasts when the trigger
  condition ``phi >= 0`` holds at the decision instant, which is periodic event-triggered
  control, the same broadcasts as ``navenv.simulate(..., sampled(trigger, decision_period))``.
- **native** (every rule; the only one of the dynamic rule, whose internal variable lives in
  the integrator): the env runs the rule itself as broadcast mode's base trigger
  (``NCSCore(action_mode="broadcast", trigger=policy.trigger)``) and the policy adds no
  broadcast (actions 0), so the episode is exactly ``navenv.simulate(..., trigger)``: the
  threshold is continuous in time and the events are located inside the substep.
  ``train.evaluate`` runs a policy this way with the suffix ``@native``.

``Periodic``, ``Centralized``, ``Always``, ``Never`` and ``Random`` serve broadcast mode only:
none of them can be written as a per-agent gap threshold (the centralized condition couples all
agents' gaps through one inequality, and even ``eps_max`` lets an agent broadcast, so "never"
is not a threshold). ``Centralized`` needs the privileged global state.
"""

from __future__ import annotations

import warnings
from typing import ClassVar

import numpy as np

from agents.base import Binding, Policy, PolicyModeError
from navenv import triggers as T
from navenv._checks import number
from navenv.env_core import THRESHOLD_MODES
from navenv.errors import InvalidArgumentError

__all__ = [
    "Always",
    "Centralized",
    "CombinedTrigger",
    "DecayingTrigger",
    "DynamicTrigger",
    "EventTrigger",
    "GatedResend",
    "Never",
    "Periodic",
    "Random",
    "ResendTrigger",
    "StateTrigger",
    "TriggerPolicy",
    "unacked_after",
    "with_force",
]


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def _named_params(family: str, trigger: T.Trigger) -> tuple[tuple, str]:
    """The parameters (shared: floats; per agent: tuples) and the policy name of ``trigger``
    in the grammar of ``agents.spec`` (per-agent groups separated by ``/``)."""
    return _named_values(family, [getattr(trigger, k) for k in trigger.PARAMS])


def _named_values(family: str, values: list) -> tuple[tuple, str]:
    """:func:`_named_params` of parameter values (numbers, or one per agent)."""
    if all(np.ndim(v) == 0 for v in values):
        params = tuple(float(v) for v in values)
        return params, f"{family}:" + ",".join(_fmt(v) for v in params)
    N = max(np.size(v) for v in values)
    cols = [np.broadcast_to(np.asarray(v, dtype=np.float64), (N,)) for v in values]
    params = tuple(tuple(float(x) for x in c) for c in cols)
    groups = ["," .join(_fmt(c[i]) for c in cols) for i in range(N)]
    return params, f"{family}:" + "/".join(groups)


class TriggerPolicy(Policy):
    """A policy that applies the rule of ``trigger`` (a :class:`navenv.triggers.Trigger`)."""

    family: str = "trigger"

    def __init__(self, trigger: T.Trigger, *params: float) -> None:
        if not isinstance(trigger, T.Trigger):
            raise InvalidArgumentError(f"trigger: expected a navenv Trigger, got {trigger!r}")
        self.trigger = trigger
        if not params and hasattr(trigger, "PARAMS"):
            self.params, self.name = _named_params(self.family, trigger)
        else:
            self.params = tuple(float(p) for p in params)
            self.name = self.family + (":" + ",".join(_fmt(p) for p in params) if params else "")
        self.modes = (("threshold", "broadcast", "native", "threshold_force")
                      if trigger.gap_threshold else ("broadcast", "native"))  # fmt: skip
        self.preferred_mode = self.modes[0]
        self.native = False

    def _mode_hint(self, mode: str) -> str:
        if mode == "threshold":
            return (f": {self.trigger!r} is not a per-agent threshold on the gap, so it has no "
                    "threshold-mode action")  # fmt: skip
        return ""

    def native_env_kwargs(self, env_kwargs=None) -> dict:
        """The env settings under which this rule runs natively (see the module docstring);
        ``env_kwargs``, the env's other settings, do not change them."""
        return {"action_mode": "broadcast", "trigger": self.trigger}

    def mode_of(self, binding: Binding) -> str:
        """``"native"`` when the env's base trigger is this rule (the env runs it itself), else
        the env's action mode."""
        base = binding.base_trigger
        if base is not None and self.trigger.same_as(base, binding.N):
            return "native"
        return binding.action_mode

    def _check_binding(self, b: Binding) -> None:
        self.trigger.check(b.network)
        base = b.base_trigger
        self.native = self.mode_of(b) == "native"
        if base is not None and base.kind != T.Never.kind and not self.native:
            raise PolicyModeError(
                f"policy {self.name!r}: the env runs another base trigger ({base!r}); make "
                f"it with trigger={self.trigger!r} to run this rule natively"
            )

    # -- signals --------------------------------------------------------------------------------
    def signals(self, obs: np.ndarray, state: np.ndarray | None) -> dict:
        """Keyword signals of :meth:`navenv.triggers.Trigger.phi` at the decision instant."""
        b = self.binding
        return {
            "t": b.time(obs), "gap_inf": b.gap_inf(obs), "last_time": b.last_time(obs),
            "lap_hat_inf": b.lap_hat_inf(obs), "dt": b.substep, "lapnorm": b.lapnorm,
            "N": b.N,
        }  # fmt: skip

    def thresholds(self, obs: np.ndarray) -> np.ndarray:
        """The rule's threshold (B, N) at the decision instant, before clipping."""
        b = self.binding
        return self.trigger.threshold(b.time(obs), b.lap_hat_inf(obs), N=b.N)

    def _act(self, obs, state):
        b = self.binding
        if self.native:  # the env runs the rule; no broadcast on top of it
            return np.zeros(obs.shape[:2], dtype=np.int64)
        if b.action_mode in THRESHOLD_MODES:
            eps = np.clip(self.thresholds(obs), b.eps_min, b.eps_max)
            if b.action_mode == "threshold_force":  # the rule itself never forces a broadcast
                return with_force(b.action_from_eps(eps), np.zeros(eps.shape, dtype=bool))
            return b.action_from_eps(eps)
        return self.trigger.fires(**self.signals(obs, state))


def with_force(eps_action: np.ndarray, force: np.ndarray) -> np.ndarray:
    """threshold_force actions (B, N, 2) from threshold actions (B, N) and where to force."""
    return np.stack([eps_action, np.where(force, 1.0, -1.0)], axis=-1).astype(np.float32)


def unacked_after(obs: np.ndarray, layout, timeout, min_gap=None) -> np.ndarray:
    """(B, N) bool: some neighbour has not acknowledged the agent's latest value and
    ``timeout`` seconds have passed since it was sent (the re-sending rule at a decision
    instant; needs the ``acked`` field, ``observe_acks=True``). With ``min_gap``, only a
    neighbour whose ``ack_gap`` (``observe_ack_gap=True``) is at least ``min_gap`` in the
    inf-norm counts: the agent has moved that far from the newest value it has acknowledged.
    ``timeout`` and ``min_gap`` are numbers, or (N,) or (B, N) arrays."""
    need = ["acked"] + ([] if min_gap is None else ["ack_gap"])
    absent = [f for f in need if f not in layout.names]
    if absent:
        flags = " and ".join(f"observe_{'acks' if f == 'acked' else f}=True" for f in need)
        raise PolicyModeError(f"the re-sending rule reads the field(s) {absent}: make the env "
                              f"with {flags} and a channel with acks")  # fmt: skip
    missing = (obs[..., layout["acked"]] < 0.5) & (obs[..., layout["neighbour_mask"]] > 0.5)
    if min_gap is not None:
        gap = np.abs(obs[..., layout["ack_gap"]]).reshape(*missing.shape, -1).max(axis=-1)
        missing &= gap >= np.asarray(min_gap, dtype=np.float64)[..., None]
    since = obs[..., layout["time_since_broadcast"]][..., 0]
    return missing.any(axis=-1) & (since >= np.asarray(timeout) - 1e-6)


class EventTrigger(TriggerPolicy):
    """The paper's distributed trigger: broadcast when ``||y_s - yhat||_inf`` reaches ``eps``.

    Threshold mode: the constant action ``action_from_eps(eps)`` (``eps`` must lie in the env's
    ``[eps_min, eps_max]``). Broadcast mode: broadcast when the gap is ``>= eps`` at a decision
    instant. ``eps`` may be one value per agent.
    """

    family = "event"

    def __init__(self, eps) -> None:
        trig = T.Event(eps)
        super().__init__(trig, *np.atleast_1d(trig.eps))
        self.eps = trig.eps

    def _check_binding(self, b: Binding) -> None:
        super()._check_binding(b)
        eps = np.atleast_1d(self.eps)
        if b.action_mode in THRESHOLD_MODES and (eps.min() < b.eps_min * (1 - 1e-9)
                                             or eps.max() > b.eps_max * (1 + 1e-9)):
            raise PolicyModeError(
                f"policy {self.name!r}: eps = {self.eps} lies outside the env's threshold range "
                f"[eps_min, eps_max] = [{b.eps_min}, {b.eps_max}], so threshold mode cannot "
                "express it; widen eps_min/eps_max or use action_mode='broadcast'"
            )


class DecayingTrigger(TriggerPolicy):
    """Time-decaying threshold ``eps(t) = c0 + c1 exp(-alpha t)`` (Seyboth et al. 2013).

    Threshold mode: the action for ``eps(t_k)`` at each decision instant ``t_k`` (clipped to
    ``[eps_min, eps_max]``, with a warning at bind time when that clips). Broadcast mode:
    broadcast when the gap is ``>= eps(t_k)``.
    """

    family = "decaying"

    def __init__(self, c0, c1, alpha) -> None:
        super().__init__(T.DecayingEvent(c0, c1, alpha))

    def _check_binding(self, b: Binding) -> None:
        super()._check_binding(b)
        lo = float(np.min(self.trigger.c0))
        hi = float(np.max(np.asarray(self.trigger.c0) + np.asarray(self.trigger.c1)))
        if b.action_mode in THRESHOLD_MODES and (lo < b.eps_min or hi > b.eps_max):
            warnings.warn(
                f"policy {self.name!r}: thresholds in [{lo:.4g}, {hi:.4g}] are clipped to the "
                f"env's [eps_min, eps_max] = [{b.eps_min}, {b.eps_max}]",
                stacklevel=3,
            )


class StateTrigger(TriggerPolicy):
    """State-dependent threshold ``eps_i = eps0 + sigma ||(Lap yhat)_i||_inf`` (Dimarogonas,
    Frazzoli, Johansson 2012), from the agent's own broadcast and the held neighbour values.

    Threshold mode: the action for the threshold at the decision instant (clipped to
    ``[eps_min, eps_max]``); the threshold is then held until the next decision even if a
    neighbour broadcasts in between (the continuous rule would update it). Broadcast mode:
    broadcast when the gap is ``>= eps_i`` at the decision instant.
    """

    family = "state"

    def __init__(self, eps0, sigma) -> None:
        super().__init__(T.StateEvent(eps0, sigma))

    def _check_binding(self, b: Binding) -> None:
        super()._check_binding(b)
        if b.action_mode in THRESHOLD_MODES and np.min(self.trigger.eps0) < b.eps_min:
            warnings.warn(
                f"policy {self.name!r}: eps0 = {self.trigger.eps0} is below eps_min = "
                f"{b.eps_min}; thresholds are clipped to [eps_min, eps_max]",
                stacklevel=3,
            )


class CombinedTrigger(TriggerPolicy):
    """The decaying and state-dependent thresholds together,
    ``eps_i = c0 + c1 exp(-alpha t) + sigma ||(Lap yhat)_i||_inf`` (``navenv.triggers.Combined``).

    Threshold mode: the threshold at each decision instant, held until the next (clipped to
    ``[eps_min, eps_max]``); broadcast mode: broadcast when the gap is ``>= eps_i`` at the
    decision instant; native: the continuous rule inside the integrator.
    """

    family = "combined"

    def __init__(self, c0, c1=0.0, alpha=0.0, sigma=0.0) -> None:
        super().__init__(T.Combined(c0, c1, alpha, sigma))

    def _check_binding(self, b: Binding) -> None:
        super()._check_binding(b)
        if b.action_mode in THRESHOLD_MODES and np.min(self.trigger.c0) < b.eps_min:
            warnings.warn(
                f"policy {self.name!r}: c0 = {self.trigger.c0} is below eps_min = {b.eps_min}; "
                "thresholds are clipped to [eps_min, eps_max]",
                stacklevel=3,
            )


class GatedResend(CombinedTrigger):
    """The combined threshold held at decision instants, plus a re-send at a decision instant
    where a neighbour has not acknowledged the agent's latest value ``timeout`` seconds after it
    was sent *and* the agent's output has moved at least ``eps_r`` (inf-norm) from the newest
    value that neighbour has acknowledged (:func:`unacked_after` with ``min_gap``).

    The analytic counterpart of a learned re-sender that reads the same fields: a missing ack
    means a lost packet only about half the time under loss each way, and a re-send pays only
    where the receiver's value is far from the agent's. ``threshold_force`` mode only; it reads
    ``acked`` and ``ack_gap``, so its env needs :attr:`ENV_KWARGS` (``train.evaluate`` and
    ``train.tune`` add them).
    """

    family = "gated"
    #: The env settings the rule reads (beside ``action_mode="threshold_force"``).
    ENV_KWARGS: ClassVar[dict] = {"observe_acks": True, "observe_ack_gap": True}

    def __init__(self, c0, c1, alpha, sigma, timeout, eps_r) -> None:
        super().__init__(c0, c1, alpha, sigma)
        for name, v in (("timeout", timeout), ("eps_r", eps_r)):
            for x in np.atleast_1d(v):
                number(x, name, allow_zero=True)
        self.timeout, self.eps_r = timeout, eps_r
        self.params, self.name = _named_values(self.family, [
            *(getattr(self.trigger, k) for k in T.Combined.PARAMS), timeout, eps_r])
        self.modes = ("threshold_force",)
        self.preferred_mode = "threshold_force"

    def _mode_hint(self, mode: str) -> str:
        return ": it forces re-sends beside its threshold (train.evaluate runs it so by itself)"

    def _check_binding(self, b: Binding) -> None:
        super()._check_binding(b)
        absent = [f for f in ("acked", "ack_gap") if f not in b.layout.names]
        if absent:
            raise PolicyModeError(f"policy {self.name!r} reads the fields {absent}: make the env "
                                  "with observe_acks=True, observe_ack_gap=True and a channel "
                                  "with acks")  # fmt: skip
        for name in ("timeout", "eps_r"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.ndim and v.size != b.N:
                raise PolicyModeError(f"policy {self.name!r}: {name} has {v.size} values for "
                                      f"{b.N} agents")  # fmt: skip

    def _act(self, obs, state):
        b = self.binding
        eps = np.clip(self.thresholds(obs), b.eps_min, b.eps_max)
        return with_force(b.action_from_eps(eps),
                          unacked_after(obs, b.layout, self.timeout, self.eps_r))


class DynamicTrigger(TriggerPolicy):
    """The dynamic event trigger of Yi, Liu, Dimarogonas and Johansson (2019) with an offset
    ``c0`` (``navenv.triggers.Dynamic``). Native only: its internal variable is integrated
    with the navigators inside the integrator, so it runs as the env's base trigger
    (``train.evaluate`` does this by itself)."""

    family = "dynamic"

    def __init__(self, c0, sigma, theta, beta, delta, eta0=0.0) -> None:
        super().__init__(T.Dynamic(c0, sigma, theta, beta, delta, eta0))
        self.modes = ("native",)
        self.preferred_mode = "native"

    def _mode_hint(self, mode: str) -> str:
        return (f": make the env with action_mode='broadcast', trigger={self.trigger!r} "
                "(train.evaluate does this for POLICY@native)")


class ResendTrigger(TriggerPolicy):
    """The event rule (with the state-dependent term ``sigma``) that re-sends a value not
    acknowledged within ``timeout`` (``navenv.triggers.Resend``). Native only: it reads the
    acknowledgements of a channel with acks, which arrive inside the substep."""

    family = "resend"

    def __init__(self, eps, timeout, sigma=0.0) -> None:
        super().__init__(T.Resend(eps, timeout, sigma))
        self.modes = ("native",)
        self.preferred_mode = "native"

    def _mode_hint(self, mode: str) -> str:
        return (f": make the env with action_mode='broadcast', trigger={self.trigger!r} and a "
                "channel with acks (train.evaluate does this for POLICY@native)")


class Periodic(TriggerPolicy):
    """Every agent broadcasts when ``period`` has passed since its last broadcast (the paper's
    trigger (1)); checked at decision instants, so with a period that is a multiple of the
    decision period it is exactly periodic. Broadcast mode only."""

    family = "periodic"

    def __init__(self, period: float) -> None:
        trig = T.Periodic(period)
        super().__init__(trig, trig.period)


class Centralized(TriggerPolicy):
    """Dimarogonas–Johansson centralized trigger: all agents broadcast together when
    ``||yhat - y_s||_2 >= sigma ||(Lap x I) y_s||_2 / ||Lap||_2`` (with a positive gap).

    Needs the global state (every agent's navigator output and last broadcast), so
    ``needs_state = True``. Broadcast mode only: the condition couples all agents, so it is no
    per-agent threshold. Requires the own-broadcast consensus form on an undirected graph.
    """

    family = "centralized"
    needs_state = True

    def __init__(self, sigma: float) -> None:
        trig = T.Centralized(sigma)
        super().__init__(trig, trig.sigma)

    def signals(self, obs, state):
        """The base signals plus ``gap_norm2`` and ``lap_y_norm2`` from the global ``state``."""
        sig = super().signals(obs, state)
        b = self.binding
        ys, own = b.navigator_outputs(state)
        lap_y = np.einsum("ij,bjc->bic", b.laplacian, ys)
        sig["gap_norm2"] = np.sqrt(((ys - own) ** 2).sum(axis=(1, 2)))
        sig["lap_y_norm2"] = np.sqrt((lap_y**2).sum(axis=(1, 2)))
        return sig


class _BroadcastOnly(Policy):
    modes = ("broadcast",)
    preferred_mode = "broadcast"


class Always(_BroadcastOnly):
    """Every agent broadcasts at every decision instant after ``t = 0`` (where every agent has
    just broadcast): the most communication broadcast mode allows. Broadcast mode only."""

    name = "always"
    family = "always"
    params = ()

    def _act(self, obs, state):
        t = self.binding.time(obs)
        return np.broadcast_to((t > 0)[:, None], obs.shape[:2])


class Never(_BroadcastOnly):
    """No broadcast after the ones at ``t = 0`` (the navigators run open loop). Broadcast mode
    only (in threshold mode even ``eps_max`` lets an agent broadcast)."""

    name = "never"
    family = "never"
    params = ()

    def _act(self, obs, state):
        return np.zeros(obs.shape[:2], dtype=np.int64)


class Random(_BroadcastOnly):
    """Each agent broadcasts with probability ``p`` at each decision instant after ``t = 0``,
    independently. Seeded: ``Random(p, seed)``, and :meth:`reset` with a seed restarts the
    stream. Broadcast mode only."""

    family = "random"

    def __init__(self, p: float, seed: int | None = None) -> None:
        p = number(p, "p", allow_zero=True)
        if p > 1.0:
            raise InvalidArgumentError(f"p: a probability in [0, 1], got {p!r}")
        self.p = p
        self.params = (p,)
        self.name = f"random:{_fmt(p)}"
        self._seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        """Reseed the draws when ``seed`` is given (None keeps the stream)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def _act(self, obs, state):
        t = self.binding.time(obs)
        draw = self.rng.random(obs.shape[:2]) < self.p
        return draw & (t > 0)[:, None]
