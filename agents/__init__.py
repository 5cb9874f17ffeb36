"""Policies for the ``navenv`` environments: one small interface (``agents.base.Policy``),
the analytic baselines that wrap the core's triggers (``agents.baselines``), a loader for
trained stable-baselines3 models (``agents.sb3``) and the policy-name grammar
(``agents.spec``)."""

from agents.base import Binding, Policy, PolicyModeError, core_of
from agents.baselines import (
    Always,
    Centralized,
    DecayingTrigger,
    EventTrigger,
    Never,
    Periodic,
    Random,
    StateTrigger,
    TriggerPolicy,
)
from agents.spec import ANALYTIC_FAMILIES, GRAMMAR, make_policy, parse_sweep, sweep_names


def __getattr__(name):
    # SB3Policy imports torch lazily: only when asked for.
    if name == "SB3Policy":
        from agents.sb3 import SB3Policy

        return SB3Policy
    raise AttributeError(f"module 'agents' has no attribute {name!r}")


__all__ = [
    "ANALYTIC_FAMILIES",
    "GRAMMAR",
    "Always",
    "Binding",
    "Centralized",
    "DecayingTrigger",
    "EventTrigger",
    "Never",
    "Periodic",
    "Policy",
    "PolicyModeError",
    "Random",
    "SB3Policy",
    "StateTrigger",
    "TriggerPolicy",
    "core_of",
    "make_policy",
    "parse_sweep",
    "sweep_names",
]
