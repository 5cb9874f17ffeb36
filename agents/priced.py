"""A threshold rule indexed by the price of a broadcast: ``priced:C1=RULE1;C2=RULE2;...``.

A policy conditioned on the price (an env made with ``comm_cost=(lo, hi)`` and
``observe_comm_cost=True``) needs a different analytic rule at each price: the tuned points
that earn the best return at a low price broadcast often, those at a high price seldom. This
rule holds one threshold-mode analytic rule per *anchor* price and, at the price ``c`` that a
copy observes, sets the geometric interpolation in log price of the thresholds of the two
anchors around ``c`` (the nearest anchor's outside them)::

    log eps(c) = (1 - w) log eps_k + w log eps_{k+1}
    w = (log c - log c_k) / (log c_{k+1} - log c_k)

Interpolating thresholds rather than parameters lets adjacent anchors come from different
families. ``train.es --base priced:...`` corrects it with a residual MLP, so that the search
starts, at every price, from the analytic rule best at that price (``train.priced_base``
writes the name from a front file).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from agents.base import Policy, PolicyModeError
from agents.baselines import TriggerPolicy
from agents.torch_policy import LEVEL_PARAMS
from navenv.errors import InvalidArgumentError

__all__ = ["PricedRule", "parse_priced"]


class PricedRule(Policy):
    """Threshold-mode rules ``rules`` at increasing prices ``prices`` (see the module
    docstring); the price is read from the observation's ``comm_cost`` field."""

    family = "priced"
    modes = ("threshold",)
    params = ()

    def __init__(self, prices, rules) -> None:
        prices = [float(c) for c in prices]
        if not prices or len(prices) != len(rules):
            raise InvalidArgumentError(
                f"priced: give one rule per price, got {len(prices)} prices and {len(rules)} rules"
            )
        if any(not (math.isfinite(c) and c > 0) for c in prices) or any(
            b <= a for a, b in itertools.pairwise(prices)
        ):
            raise InvalidArgumentError(
                f"priced: prices must be positive and increasing, got {prices}"
            )
        for r in rules:
            # A rule without a threshold-mode form whose level a native residual scales (the
            # dynamic one) can anchor a train.es --native base only.
            if not isinstance(r, TriggerPolicy) or not (
                    "threshold" in r.modes or type(r.trigger).__name__ in LEVEL_PARAMS):
                raise InvalidArgumentError(
                    f"priced: {r.name!r} has no threshold-mode rule; use event, decaying, state "
                    "or combined (or dynamic, in the base of train.es --native only)"
                )
        self.prices, self.rules = prices, list(rules)
        #: Anchors without a threshold-mode form (the dynamic rule) make a base that only a
        #: native residual runs (``agents.torch_policy.NativeResidual``).
        self.thresholds_held = all("threshold" in r.modes for r in self.rules)
        self._log_prices = np.log(prices)
        self.name = "priced:" + ";".join(f"{c:.6g}={r.name}" for c, r in zip(prices, rules,
                                                                              strict=True))

    def _check_binding(self, binding) -> None:
        if "comm_cost" not in binding.layout.names:
            raise PolicyModeError(
                f"policy {self.name[:60]!r}...: reads the price from the observation; make the "
                "env with observe_comm_cost=True"
            )

    def bind(self, env) -> PricedRule:
        """Bind to ``env`` and bind every anchor's rule to it; returns ``self``."""
        if not self.thresholds_held:
            held = [r.name.split(":")[0] for r in self.rules if "threshold" not in r.modes]
            raise PolicyModeError(
                f"policy {self.name[:60]!r}...: its {', '.join(sorted(set(held)))} anchors "
                "have no threshold-mode form; such a rule is the base of a native residual "
                "(train.es --native --base ...), not a policy"
            )
        super().bind(env)
        for r in self.rules:
            r.bind(env)
        return self

    def weights(self, price: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lower anchor index ``k`` and weight ``w`` of the upper one for prices (any shape)."""
        lp = np.log(np.maximum(np.asarray(price, dtype=np.float64), 1e-300))
        xs = self._log_prices
        if len(xs) == 1:
            return np.zeros(lp.shape, dtype=np.int64), np.zeros(lp.shape)
        k = np.clip(np.searchsorted(xs, lp, side="right") - 1, 0, len(xs) - 2)
        w = np.clip((lp - xs[k]) / (xs[k + 1] - xs[k]), 0.0, 1.0)
        return k, w

    def thresholds(self, obs: np.ndarray) -> np.ndarray:
        """The interpolated threshold (B, N) at the decision instant, before clipping."""
        b = self.binding
        price = b.field(obs, "comm_cost")[..., 0]  # (B, N)
        k, w = self.weights(price)
        # The signals once for every anchor (TriggerPolicy.thresholds would read them per rule).
        t, lap = b.time(obs), b.lap_hat_inf(obs)
        eps = np.stack([r.trigger.threshold(t, lap, N=b.N) for r in self.rules])
        logs = np.log(np.maximum(eps, 1e-300))
        lo = np.take_along_axis(logs, k[None], axis=0)[0]
        hi = np.take_along_axis(logs, np.minimum(k + 1, len(self.rules) - 1)[None], axis=0)[0]
        return np.exp((1.0 - w) * lo + w * hi)

    def _act(self, obs, state):
        b = self.binding
        return b.action_from_eps(np.clip(self.thresholds(obs), b.eps_min, b.eps_max))


def parse_priced(rest: str, spec: str, make_policy) -> PricedRule:
    """``C1=RULE1;C2=RULE2;...`` (the part after ``priced:``) -> :class:`PricedRule`."""
    prices, rules = [], []
    for part in rest.split(";"):
        price, eq, rule = part.partition("=")
        if not eq or not rule:
            raise InvalidArgumentError(
                f"policy {spec[:80]!r}: expected priced:C1=RULE1;C2=RULE2 such as "
                f"priced:0.1=event:0.02;1=event:0.1, got the anchor {part!r}"
            )
        try:
            prices.append(float(price))
        except ValueError:
            raise InvalidArgumentError(
                f"policy {spec[:80]!r}: anchor price {price!r} is not a number"
            ) from None
        rules.append(make_policy(rule))
    return PricedRule(prices, rules)
