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
- **broadcast mode** (every rule): the agent broadcasts when the trigger condition
  ``phi >= 0`` holds at the decision instant, which is periodic event-triggered control,
  the same broadcasts as ``navenv.simulate(..., sampled(trigger, decision_period))``.

``Periodic``, ``Centralized``, ``Always``, ``Never`` and ``Random`` serve broadcast mode only:
none of them can be written as a per-agent gap threshold (the centralized condition couples all
agents' gaps through one inequality, and even ``eps_max`` lets an agent broadcast, so "never"
is not a threshold). ``Centralized`` needs the privileged global state.
"""

from __future__ import annotations

import warnings

import numpy as np

from agents.base import Binding, Policy, PolicyModeError
from navenv import triggers as T
from navenv._checks import number
from navenv.errors import InvalidArgumentError

__all__ = [
    "Always",
    "Centralized",
    "DecayingTrigger",
    "EventTrigger",
    "Never",
    "Periodic",
    "Random",
    "StateTrigger",
    "TriggerPolicy",
]


def _fmt(v: float) -> str:
    return f"{v:.6g}"


class TriggerPolicy(Policy):
    """A policy that applies the rule of ``trigger`` (a :class:`navenv.triggers.Trigger`)."""

    family: str = "trigger"

    def __init__(self, trigger: T.Trigger, *params: float) -> None:
        if not isinstance(trigger, T.Trigger):
            raise InvalidArgumentError(f"trigger: expected a navenv Trigger, got {trigger!r}")
        self.trigger = trigger
        self.params = tuple(float(p) for p in params)
        self.name = self.family + (":" + ",".join(_fmt(p) for p in params) if params else "")
        self.modes = ("threshold", "broadcast") if trigger.gap_threshold else ("broadcast",)
        self.preferred_mode = self.modes[0]

    def _mode_hint(self, mode: str) -> str:
        if mode == "threshold":
            return (f": {self.trigger!r} is not a per-agent threshold on the gap, so it has no "
                    "threshold-mode action")  # fmt: skip
        return ""

    def _check_binding(self, b: Binding) -> None:
        self.trigger.check(b.network)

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
        if b.action_mode == "threshold":
            eps = np.clip(self.thresholds(obs), b.eps_min, b.eps_max)
            return b.action_from_eps(eps)
        return self.trigger.fires(**self.signals(obs, state))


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
        eps = np.atleast_1d(self.eps)
        if b.action_mode == "threshold" and (eps.min() < b.eps_min * (1 - 1e-9)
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

    def __init__(self, c0: float, c1: float, alpha: float) -> None:
        trig = T.DecayingEvent(c0, c1, alpha)
        super().__init__(trig, trig.c0, trig.c1, trig.alpha)

    def _check_binding(self, b: Binding) -> None:
        lo, hi = self.trigger.c0, self.trigger.c0 + self.trigger.c1
        if b.action_mode == "threshold" and (lo < b.eps_min or hi > b.eps_max):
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

    def __init__(self, eps0: float, sigma: float) -> None:
        trig = T.StateEvent(eps0, sigma)
        super().__init__(trig, trig.eps0, trig.sigma)

    def _check_binding(self, b: Binding) -> None:
        if b.action_mode == "threshold" and self.trigger.eps0 < b.eps_min:
            warnings.warn(
                f"policy {self.name!r}: eps0 = {self.trigger.eps0} is below eps_min = "
                f"{b.eps_min}; thresholds are clipped to [eps_min, eps_max]",
                stacklevel=3,
            )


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
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def _act(self, obs, state):
        t = self.binding.time(obs)
        draw = self.rng.random(obs.shape[:2]) < self.p
        return draw & (t > 0)[:, None]
