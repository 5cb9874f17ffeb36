"""Policy names: one string per policy, as the evaluation tool and scripts write them.

Grammar (numbers in Python float syntax)::

    event:EPS                 EventTrigger(EPS)                paper's trigger, e.g. event:0.4
                                                               (event:E1,..,EN: one per agent)
    decaying:C0,C1,ALPHA      DecayingTrigger(C0, C1, ALPHA)   eps(t) = C0 + C1 exp(-ALPHA t)
    state:EPS0,SIGMA          StateTrigger(EPS0, SIGMA)        eps_i = EPS0 + SIGMA |(Lap yhat)_i|
    combined:C0,C1,ALPHA,SIGMA
                              CombinedTrigger(...)             eps_i = C0 + C1 exp(-ALPHA t)
                                                                       + SIGMA |(Lap yhat)_i|
    dynamic:C0,SIGMA,THETA,BETA,DELTA,ETA0
                              DynamicTrigger(...)              Yi et al. (2019) dynamic trigger
                                                               with offset C0 (native only)
    resend:EPS,TIMEOUT,SIGMA  ResendTrigger(...)               eps_i = EPS + SIGMA |(Lap yhat)_i|,
                                                               and a re-send of a value not
                                                               acknowledged after TIMEOUT s
                                                               (a channel with acks; native)
    gated:C0,C1,ALPHA,SIGMA,TIMEOUT,EPS_R
                              GatedResend(...)                 combined's threshold held at
                                                               decision instants, and a re-send
                                                               where a neighbour's ack is
                                                               TIMEOUT s overdue and ack_gap
                                                               >= EPS_R (threshold_force mode)
    periodic:T                Periodic(T)                      broadcast every T seconds
    centralized:SIGMA         Centralized(SIGMA)               Dimarogonas-Johansson (global state)
    always                    Always()                         every decision instant
    never                     Never()                          only the t = 0 broadcasts
    random:P                  Random(P)                        probability P per decision instant
    NAME:P1,..,Pk             RegisteredTrigger(NAME, ...)     a plug-in trigger registered with
                                                               navenv.triggers.register_trigger
    priced:C1=RULE1;C2=RULE2  PricedRule(...)                  a threshold rule per price, read
                                                               from the comm_cost observation
                                                               (``agents.priced``)
    sb3:PATH                  SB3Policy.load(PATH)             a trained stable-baselines3 model
    torch:PATH                TorchPolicy.load(PATH)           a train.es or train.mappo policy
                                                               (run folder or its policy.pt;
                                                               ``mappo:PATH`` is the same)
    benchmarl:PATH            BenchMARLPolicy.load(PATH)       a train.benchmarl policy.pt
                                                               (extra ``benchmarl``)
    rllib:PATH                RLlibPolicy.load(PATH)           a train.rllib run folder
                                                               (needs ``ray[rllib]``)

Per-agent parameters: one comma-separated group per agent, groups separated by ``/``
(``state:0.02,0.1/0.03,0.1/0.03,0.1/0.02,0.1``); ``event:E1,..,EN`` also gives one threshold
per agent.

Sweeps (``FAMILY:LO..HI:COUNT[,P2,...]``) evaluate an analytic family at ``COUNT`` log-spaced
values of its *first* parameter between ``LO`` and ``HI``; the other parameters of a
multi-parameter family follow the count, e.g. ``event:0.05..1.0:12``,
``decaying:0.02..0.5:8,1.0,0.5`` (c0 swept, c1 = 1, alpha = 0.5), ``state:0.02..0.5:8,0.2``
(eps0 swept, sigma = 0.2). Every grid point is named like a single policy
(``decaying:0.02,1,0.5``).

Trained policies are read by *loaders*, one per prefix (``sb3``, ``torch``, ``mappo``,
``benchmarl``, ``rllib``); :func:`register_policy_loader` adds one, e.g. for a policy saved by
another library, and every tool that takes policy names (``train.evaluate``, ``train.tune
--learned``, ``train.conditioned``) then reads ``PREFIX:PATH``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np

from agents.base import Policy
from agents.baselines import (
    Always,
    Centralized,
    CombinedTrigger,
    DecayingTrigger,
    DynamicTrigger,
    EventTrigger,
    GatedResend,
    Never,
    Periodic,
    Random,
    ResendTrigger,
    StateTrigger,
    TriggerPolicy,
)
from navenv import triggers as T
from navenv.errors import InvalidArgumentError, UnknownNameError
from navenv.triggers import parse_values

__all__ = ["ANALYTIC_FAMILIES", "GRAMMAR", "POLICY_LOADERS", "make_policy", "parse_sweep",
           "register_policy_loader", "sweep_names"]

#: Family name -> (class, number of parameters).
ANALYTIC_FAMILIES = {
    "event": (EventTrigger, 1),
    "decaying": (DecayingTrigger, 3),
    "state": (StateTrigger, 2),
    "combined": (CombinedTrigger, 4),
    "dynamic": (DynamicTrigger, 6),
    "resend": (ResendTrigger, 3),
    "gated": (GatedResend, 6),
    "periodic": (Periodic, 1),
    "centralized": (Centralized, 1),
    "random": (Random, 1),
    "always": (Always, 0),
    "never": (Never, 0),
}


class RegisteredTrigger(TriggerPolicy):
    """The policy of a trigger registered with :func:`navenv.triggers.register_trigger`
    (``NAME:P1,..,Pk``, native with ``@native``)."""

    def __init__(self, family: str, *values) -> None:
        self.family = family
        super().__init__(T.TRIGGER_FAMILIES[family][0](*values))


def _add_registered(name: str) -> None:
    ANALYTIC_FAMILIES[name] = (functools.partial(RegisteredTrigger, name),
                               len(T.REGISTERED_TRIGGERS[name][1]))  # fmt: skip


T.on_register(_add_registered)



def _load_sb3(path: str) -> Policy:
    from agents.sb3 import SB3Policy

    return SB3Policy.load(path)


def _load_torch(path: str) -> Policy:
    from agents.torch_policy import TorchPolicy

    return TorchPolicy.load(path)


def _load_benchmarl(path: str) -> Policy:
    from train.benchmarl.policy import BenchMARLPolicy

    return BenchMARLPolicy.load(path)


def _load_rllib(path: str) -> Policy:
    from agents.rllib import RLlibPolicy

    return RLlibPolicy.load(path)


#: Prefix of a trained policy's name -> (loader of ``PATH``, what PATH is). The tools treat
#: every policy whose ``family`` is one of these as learned (not part of an envelope).
POLICY_LOADERS: dict[str, tuple[Callable[[str], Policy], str]] = {
    "sb3": (_load_sb3, "the path of the saved model"),
    "torch": (_load_torch, "the run folder or its policy.pt"),
    "mappo": (_load_torch, "the run folder or its policy.pt"),
    "benchmarl": (_load_benchmarl, "the saved policy.pt"),
    "rllib": (_load_rllib, "the run folder of python -m train.rllib"),
}


def register_policy_loader(prefix: str, loader: Callable[[str], Policy], what: str = "a path",
                           *, overwrite: bool = False) -> None:  # fmt: skip
    """Make ``PREFIX:PATH`` a policy name: ``loader(PATH)`` returns the :class:`Policy`.

    ``what`` says what PATH is (for the error on a missing one). The loaded policy should have
    ``family = prefix``, so that the tools treat it as learned. A prefix that names an analytic
    family, or a loader already registered (unless ``overwrite``), is refused."""
    if not isinstance(prefix, str) or not prefix.isidentifier() or prefix != prefix.lower():
        raise InvalidArgumentError(
            f"prefix: expected a lower-case identifier such as 'mylib', got {prefix!r}"
        )
    if prefix in ANALYTIC_FAMILIES or (prefix in POLICY_LOADERS and not overwrite):
        raise InvalidArgumentError(
            f"prefix: {prefix!r} is taken; choose another name, or pass overwrite=True to "
            "replace a registered loader"
        )
    if not callable(loader):
        raise InvalidArgumentError(f"loader: expected a callable PATH -> Policy, got {loader!r}")
    POLICY_LOADERS[prefix] = (loader, str(what))


#: The grammar table of the module docstring (for ``--help`` and error messages).
GRAMMAR = (__doc__.split("Grammar (numbers in Python float syntax)::", 1)[1]
           .split("\n\nSweeps", 1)[0].strip("\n"))


def _numbers(text: str, spec: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise InvalidArgumentError(
            f"policy {spec!r}: parameters must be comma-separated numbers, got {text!r}"
        ) from None


def make_policy(spec) -> Policy:
    """The policy named ``spec`` (see the module docstring); a :class:`Policy` is returned as
    is. The policy's ``name`` is ``spec`` as given."""
    if isinstance(spec, Policy):
        return spec
    if not isinstance(spec, str) or not spec:
        raise InvalidArgumentError(f"policy: expected a policy name such as 'event:0.4', got "
                                   f"{spec!r}")  # fmt: skip
    family, _, rest = spec.partition(":")
    family = family.strip().lower()
    if family in POLICY_LOADERS:
        loader, what = POLICY_LOADERS[family]
        if not rest:
            raise InvalidArgumentError(f"policy '{family}:PATH': give {what}")
        policy = loader(rest)
        if not isinstance(policy, Policy):
            raise InvalidArgumentError(
                f"policy {spec!r}: the {family!r} loader returned {type(policy).__name__}, not "
                "an agents.base.Policy"
            )
    elif family == "priced":
        from agents.priced import parse_priced

        policy = parse_priced(rest, spec, make_policy)
    elif family in ANALYTIC_FAMILIES:
        cls, nparams = ANALYTIC_FAMILIES[family]
        if "/" in rest and nparams > 0:
            values = parse_values(rest, f"policy {spec!r}", nparams)  # one group per agent
        else:
            values = _numbers(rest, spec) if rest else []
        if family == "event" and len(values) > 1:
            values = [values]  # one threshold per agent: event:0.1,0.2,0.3,0.4
        if len(values) != nparams:
            letters = ",".join("XYZUVW"[k] for k in range(nparams))
            form = f"{family}:{letters}" if nparams else family
            raise InvalidArgumentError(
                f"policy {spec!r}: {family} takes {nparams} parameter(s) ({form})"
            )
        policy = cls(*values)
    else:
        raise UnknownNameError(
            f"policy {spec!r}: unknown family {family!r}; valid are "
            f"{[*ANALYTIC_FAMILIES, 'priced', *POLICY_LOADERS]}\n{GRAMMAR}"
        )
    policy.name = spec
    return policy


def parse_sweep(spec: str) -> tuple[str, np.ndarray, tuple[float, ...]]:
    """``FAMILY:LO..HI:COUNT[,P2,...]`` -> (family, log-spaced values, other parameters)."""
    parts = spec.split(":")
    if len(parts) != 3 or ".." not in parts[1]:
        raise InvalidArgumentError(
            f"sweep {spec!r}: expected FAMILY:LO..HI:COUNT[,P2,...] such as event:0.05..1.0:12"
        )
    family, span, tail = parts[0].strip().lower(), parts[1], parts[2]
    if family not in ANALYTIC_FAMILIES or ANALYTIC_FAMILIES[family][1] == 0:
        swept = [f for f, (_, k) in ANALYTIC_FAMILIES.items() if k]
        raise InvalidArgumentError(f"sweep {spec!r}: the family must be one of {swept}")
    lo_s, hi_s = span.split("..", 1)
    try:
        lo, hi = float(lo_s), float(hi_s)
        count_s, *rest = tail.split(",")
        count = int(count_s)
        others = tuple(float(v) for v in rest)
    except ValueError:
        raise InvalidArgumentError(
            f"sweep {spec!r}: LO and HI must be numbers, COUNT an integer"
        ) from None
    if not (0 < lo and 0 < hi) or count < 1:
        raise InvalidArgumentError(f"sweep {spec!r}: need 0 < LO, 0 < HI and COUNT >= 1")
    nparams = ANALYTIC_FAMILIES[family][1]
    if len(others) != nparams - 1:
        raise InvalidArgumentError(
            f"sweep {spec!r}: {family} has {nparams} parameters; give the {nparams - 1} fixed "
            "one(s) after COUNT, e.g. decaying:0.02..0.5:8,1.0,0.5"
        )
    values = np.geomspace(lo, hi, count) if count > 1 else np.array([lo])
    return family, values, others


def sweep_names(spec: str) -> list[str]:
    """Policy names of the grid points of sweep ``spec`` (unique, in grid order)."""
    family, values, others = parse_sweep(spec)
    for digits in (4, 6, 8, 12, 17):
        names = [f"{family}:" + ",".join(f"{v:.{digits}g}" for v in (x, *others))
                 for x in values]  # fmt: skip
        if len(set(names)) == len(names):
            return names
    raise InvalidArgumentError(f"sweep {spec!r}: grid points are not distinct")
