"""Evaluate broadcast policies on the same seeded episodes, and compare them with the envelope.

``python -m train.evaluate POLICY [POLICY ...] --episodes K --seed S --json PATH``

Every policy runs the same K episodes: all K in one batched core
(``NCSCore(num_envs=K, autoreset=False)``) reset with ``seed=S``, so episode ``b`` draws its
initial state and uncertainty from ``default_rng(S + b)`` for every policy (common random
numbers: differences between policies are paired). The default seed is
``EVAL_SEED = 10**6``: evaluation seeds start at 10**6 and training uses seeds below it, so the
evaluation episodes are held out.

Per policy (means over episodes, each with a 95% t-interval ``*_ci95``):

- ``broadcast_rate``: broadcasts per agent per second, the N broadcasts at t = 0 included;
- ``nav_ideal_error_mean`` / ``real_nav_error_mean``: time average of
  ``max_i ||y_i^s - y_i^id||_inf`` (navigator-ideal, the price of communication) and of
  ``max_i ||y_i - y_i^s||_inf`` (real-navigator, the price of uncertainty);
- ``nav_ideal_error_max`` / ``real_nav_error_max``: the episode's maximum of the same signals
  (mean over episodes; ``*_max_worst`` is the maximum over episodes), taken over the step means
  and the values at the decision instants (the env reports no substep maximum);
- ``nav_ideal_error_transient`` (t < 2 s, ``--transient``) and ``nav_ideal_error_steady``
  (t >= 2 s) time averages, and ``nav_ideal_error_steady_max``;
- ``return_mean``: the episode return (mean over agents), at the env's reward weights;
- ``diverged_fraction``, ``action_mode``, ``seconds`` and ``per_episode`` arrays;
- under a channel (``--channel``): ``delivery_ratio`` (packets delivered / sent, the t = 0
  packets included), ``loss_ratio`` (lost / sent) and ``held_age_mean`` (the age of the values
  receivers hold, averaged over links and decision instants).

A diverged episode counts over the time it ran (its rate and time averages use its own
duration; the env caps each step's error at 100); the diverged fraction says how many there are.

Sweeps ``--sweep FAMILY:LO..HI:COUNT[,P2,...]`` evaluate an analytic family on a log-spaced grid
of its first parameter (the others given after COUNT). With sweeps, the tool prints the lower
envelope of all swept curves (each curve piecewise linear in log-rate between the vertices
of its points' lower convex hull, so a noisy or dominated point never raises it; the envelope
is their pointwise minimum), and for every other policy its paired
difference to the envelope at the policy's broadcast rate: per episode, the policy's error
minus the envelope curve's error interpolated between the two bracketing grid points, with a
95% t-interval. ``--plot PATH`` draws the Pareto plot.

Action modes: ``--action-mode auto`` (default) runs each policy in its preferred mode (the
gap-threshold rules event, decaying and state in threshold mode, the others in broadcast mode,
a trained model in the mode of its action space); a ``@MODE`` suffix on a policy or a sweep
(``event:0.2@broadcast``, ``event:0.05..1:12@broadcast``) chooses it for that one.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from agents.base import Binding, Policy
from agents.spec import GRAMMAR, POLICY_LOADERS, make_policy, parse_sweep, sweep_names
from navenv.env_core import ACTION_MODES, NCSCore
from navenv.errors import InvalidArgumentError
from train.files import atomic_write, atomic_write_text
from train.search import lower_hull

__all__ = [
    "EVAL_SEED",
    "TRAIN_SEED_LIMIT",
    "Envelope",
    "best_analytic_return",
    "envelope",
    "evaluate",
    "format_best_returns",
    "format_table",
    "main",
    "pareto_plot",
    "write_csv",
    "write_json",
]

#: First evaluation seed; training seeds stay below ``TRAIN_SEED_LIMIT`` (held-out episodes).
EVAL_SEED = 10**6
TRAIN_SEED_LIMIT = EVAL_SEED
#: First seed of the *selection* episodes: training episodes on which a choice among trained
#: policies is made (a learning rate, a searcher's score), so the held-out ones stay unseen.
SELECT_SEED = 700_000
#: Policy families that are learned (drawn as stars, never part of an analytic envelope): the
#: prefixes of ``agents.spec.POLICY_LOADERS`` (the same dict, so registered loaders count).
LEARNED_FAMILIES = POLICY_LOADERS
#: Transient part of the navigator-ideal error: t < TRANSIENT seconds.
TRANSIENT = 2.0

_MEANS = (
    "broadcast_rate", "nav_ideal_error_mean", "nav_ideal_error_max", "real_nav_error_mean",
    "real_nav_error_max", "return_mean", "nav_ideal_error_transient", "nav_ideal_error_steady",
    "nav_ideal_error_steady_max",
)  # fmt: skip
#: Reported when the environment has a channel.
_CHANNEL_MEANS = ("delivery_ratio", "loss_ratio", "held_age_mean")


# -- statistics -------------------------------------------------------------------------------
def mean_ci(x, level: float = 0.95) -> tuple[float, list[float]]:
    """Mean of the finite values of ``x`` and its t-interval (NaN when under two values)."""
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, [math.nan, math.nan]
    m = float(x.mean())
    if x.size < 2:
        return m, [math.nan, math.nan]
    from scipy.stats import t as student

    half = float(student.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return m, [m - half, m + half]


def paired(a: dict, b: dict, metric: str = "nav_ideal_error_mean") -> dict:
    """``a``'s metric minus ``b``'s, paired per episode, with a 95 % t-interval."""
    d = np.asarray(a["per_episode"][metric]) - np.asarray(b["per_episode"][metric])
    m, ci = mean_ci(d)
    return {"mean": m, "ci95": ci, "relative": m / b[metric], "error": a[metric],
            "rate": a["broadcast_rate"], "reference_error": b[metric],
            "reference_rate": b["broadcast_rate"]}  # fmt: skip


def best_analytic_return(result: dict, results: dict) -> dict:
    """The analytic policy of ``results`` (no learned family) with the best mean return, and
    ``result``'s return minus its, paired per episode (``difference``: mean, 95 % t-interval):
    issue 16's "a better return than every tuned analytic point" holds where the interval's
    lower end is above 0."""
    analytic = {n: r for n, r in results.items()
                if r is not result and r["family"] not in LEARNED_FAMILIES}  # fmt: skip
    if not analytic:
        raise InvalidArgumentError("best_analytic_return: no analytic policy among the results")
    name, best = max(analytic.items(), key=lambda kv: kv[1]["return_mean"])
    return {"policy": name, "return": best["return_mean"],
            "difference": paired(result, best, "return_mean")}


# -- running one policy -----------------------------------------------------------------------
#: Modes a policy name may ask for with ``@MODE``: the env's action modes, and ``native``
#: (an analytic rule run by the env itself as broadcast mode's base trigger, as
#: ``navenv.simulate`` runs it).
EVAL_MODES = (*ACTION_MODES, "native")


def _split_mode(spec: str) -> tuple[str, str | None]:
    head, sep, tail = spec.rpartition("@")
    if sep and tail in EVAL_MODES:
        return head, tail
    return spec, None


def _decision_errors(binding: Binding, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``max_i ||y_s - y_id||_inf`` and ``max_i ||y - y_s||_inf`` (B,) from the global state."""
    y_id, y_s, y = binding.outputs(state, "x_id", "x_s", "x")
    return np.abs(y_s - y_id).max(axis=(1, 2)), np.abs(y - y_s).max(axis=(1, 2))


def run_episodes(policy: Policy, core: NCSCore, seed: int, *, transient: float = TRANSIENT,
                 progress=None) -> dict:
    """Run ``policy`` on every copy of ``core`` (one episode each, reset with ``seed``);
    returns per-episode arrays."""
    policy.bind(core)
    policy.reset(seed)
    cfg = core.cfg
    B, N, S, dp = core.B, core.N, cfg.max_cycles, cfg.decision_period
    obs, info = core.reset(seed=seed)
    binding = policy.binding
    nav0, real0 = _decision_errors(binding, core.state_array())
    e_nav = np.full((B, S), np.nan)
    e_real = np.full((B, S), np.nan)
    ret = np.zeros(B)
    max_nav, max_real = nav0, real0
    totals = info["broadcasts_total"].sum(axis=1).astype(np.float64)
    steps = np.zeros(B, dtype=np.int64)
    diverged = np.zeros(B, dtype=bool)
    done = np.zeros(B, dtype=bool)
    channel = "packets_sent" in info
    if channel:
        packets = {key: info[key].sum(axis=1).astype(np.float64) for key in ("packets_sent",
                   "packets_delivered", "packets_lost")}  # fmt: skip
        age_sum = np.zeros(B)
    for k in range(S):
        state = core.state_array() if policy.needs_state else None
        obs, rew, term, trunc, info = core.step(policy.act(obs, state=state))
        live = ~done
        e_nav[live, k] = info["nav_ideal_error"][live, 0]
        e_real[live, k] = info["real_nav_error"][live, 0]
        ret[live] += np.asarray(rew, dtype=np.float64)[live].mean(axis=1)
        nav_k, real_k = _decision_errors(binding, core.state_array())
        if "nav_ideal_error_max" in info:  # a substep maximum, where the env reports one
            nav_k = np.maximum(nav_k, info["nav_ideal_error_max"][:, 0])
        if "real_nav_error_max" in info:
            real_k = np.maximum(real_k, info["real_nav_error_max"][:, 0])
        max_nav = np.where(live, np.maximum(max_nav, np.maximum(nav_k, e_nav[:, k])), max_nav)
        max_real = np.where(live, np.maximum(max_real, np.maximum(real_k, e_real[:, k])),
                            max_real)  # fmt: skip
        totals[live] = info["broadcasts_total"][live].sum(axis=1)
        if channel:
            for key, arr in packets.items():
                arr[live] = info[key][live].sum(axis=1)
            age_sum[live] += info["held_age_mean"][live].mean(axis=1)
        steps[live] += 1
        diverged |= live & np.asarray(info["diverged"])[:, 0]
        done |= term[:, 0] | trunc[:, 0]
        if progress is not None:
            progress(1)
        if done.all():
            if progress is not None:
                progress(S - k - 1)
            break
    t_start = np.arange(S) * dp
    tr = t_start < transient - 1e-9 * dp
    with np.errstate(invalid="ignore", divide="ignore"):
        def window(mask):
            vals = np.where(mask[None, :], e_nav, np.nan)
            cnt = np.isfinite(vals).sum(axis=1)
            return np.where(cnt > 0, np.nansum(vals, axis=1) / np.maximum(cnt, 1), np.nan)

        steady = np.where(~tr[None, :], e_nav, np.nan)
        steady_max = np.where(np.isfinite(steady).any(axis=1),
                              np.nanmax(np.where(np.isfinite(steady), steady, -np.inf), axis=1),
                              np.nan)  # fmt: skip
        duration = steps * dp
        extra = {}
        if channel:
            sent = np.maximum(packets["packets_sent"], 1.0)
            extra = {"delivery_ratio": packets["packets_delivered"] / sent,
                     "loss_ratio": packets["packets_lost"] / sent,
                     "held_age_mean": age_sum / np.maximum(steps, 1)}  # fmt: skip
        return {
            "broadcast_rate": totals / (N * np.maximum(duration, dp)),
            "broadcasts": totals,
            "nav_ideal_error_mean": np.nanmean(e_nav, axis=1),
            "nav_ideal_error_max": max_nav,
            "real_nav_error_mean": np.nanmean(e_real, axis=1),
            "real_nav_error_max": max_real,
            "return_mean": ret,
            "nav_ideal_error_transient": window(tr),
            "nav_ideal_error_steady": window(~tr),
            "nav_ideal_error_steady_max": steady_max,
            "diverged": diverged.astype(np.float64),
            "duration": duration.astype(np.float64),
            **extra,
        }


def summarize(per_episode: dict) -> dict:
    """Means with 95% intervals (and the worst maxima, the diverged fraction)."""
    out: dict = {}
    for key in _MEANS + tuple(k for k in _CHANNEL_MEANS if k in per_episode):
        m, ci = mean_ci(per_episode[key])
        out[key] = m
        out[key + "_ci95"] = ci
    out["nav_ideal_error_max_worst"] = float(np.nanmax(per_episode["nav_ideal_error_max"]))
    out["real_nav_error_max_worst"] = float(np.nanmax(per_episode["real_nav_error_max"]))
    out["diverged_fraction"] = float(np.mean(per_episode["diverged"]))
    return out


class _Progress:
    """tqdm when installed (and enabled), else a line per policy on stderr."""

    def __init__(self, total: int, enabled: bool | None) -> None:
        self.bar = None
        self.enabled = enabled if enabled is not None else sys.stderr.isatty()
        if not self.enabled:
            return
        try:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, unit="step", file=sys.stderr, dynamic_ncols=True)
        except ImportError:
            self.bar = None

    def start(self, name: str, k: int, n: int) -> None:
        if self.bar is not None:
            self.bar.set_description(name[:40])
        elif self.enabled:
            print(f"[{k}/{n}] {name} ...", file=sys.stderr, flush=True)

    def update(self, steps: int) -> None:
        if self.bar is not None and steps:
            self.bar.update(steps)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def evaluate(policies, episodes: int = 100, seed: int = EVAL_SEED, *, sweeps=(),
             action_mode: str = "auto", transient: float = TRANSIENT, threads: int = 1,
             progress: bool | None = False, share_cores: bool = True, **env_kwargs) -> dict:
    """Evaluate ``policies`` (names of the grammar, or :class:`Policy` objects) and the grid
    points of ``sweeps`` over the same ``episodes`` seeded episodes.

    ``env_kwargs`` go to :class:`navenv.env_core.NCSCore` (``scenario``, ``comm_cost``, ...;
    not ``action_mode``, which is chosen per policy: ``"auto"`` takes each policy's preferred
    mode, a ``@MODE`` suffix on a name overrides it). Returns ``{name: result}`` in order,
    sweep points after the policies, each result holding the module docstring's metrics and
    ``per_episode`` arrays (numpy); the non-sweep policies get ``envelope_difference`` when
    there are sweeps.

    With ``share_cores`` the analytic rules of one mode (and, run natively, of one kind) share
    one core, a copy per point and episode (:func:`_shared_groups`): the same numbers bit for
    bit, with one step loop of Python instead of one per point.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int | np.integer) or episodes < 1:
        raise InvalidArgumentError(f"episodes: expected a positive int, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidArgumentError(f"seed: expected a non-negative int, got {seed!r}")
    if action_mode not in ("auto", *EVAL_MODES):
        raise InvalidArgumentError(
            f"action_mode: expected 'auto' or one of {EVAL_MODES}, got {action_mode!r}"
        )
    if "action_mode" in env_kwargs:
        raise InvalidArgumentError("pass action_mode as evaluate(action_mode=...)")
    if "trigger" in env_kwargs:
        raise InvalidArgumentError(
            "trigger: evaluate runs an analytic rule inside the env with POLICY@native "
            "(e.g. 'decaying:0.05,0.5,2@native'), not with an env trigger"
        )
    if isinstance(policies, str | Policy):
        policies = [policies]
    if isinstance(sweeps, str):
        sweeps = [sweeps]
    # (name, policy, mode, sweep spec) for every evaluation.
    jobs: list[tuple[str, Policy, str | None, str | None]] = []
    seen: dict[str, int] = {}
    for spec in policies:
        if isinstance(spec, Policy):
            name, pol, mode = spec.name, spec, None
        else:
            base, mode = _split_mode(spec)
            pol, name = make_policy(base), spec
        if name in seen:
            raise InvalidArgumentError(f"policy {name!r} is given twice")
        seen[name] = len(jobs)
        jobs.append((name, pol, mode, None))
    for sw in sweeps:
        base, mode = _split_mode(sw)
        for pname in sweep_names(base):
            name = pname + (f"@{mode}" if mode else "")
            if name in seen:  # a positional policy that is also a grid point: run it once
                j = seen[name]
                jobs[j] = (*jobs[j][:3], sw)
                continue
            seen[name] = len(jobs)
            jobs.append((name, make_policy(pname), mode, sw))
    cores: dict = {}

    def core_for(mode: str, pol: Policy) -> NCSCore:
        if mode == "native":
            if not hasattr(pol, "native_env_kwargs"):
                raise InvalidArgumentError(
                    f"policy {pol.name!r}: @native runs an analytic trigger inside the env; "
                    "this policy is not one"
                )
            key = ("native", pol.name)
            kw = pol.native_env_kwargs(env_kwargs)
        else:
            # A rule that reads optional fields (``GatedResend.ENV_KWARGS``) gets them.
            kw = {"action_mode": mode, **getattr(pol, "ENV_KWARGS", {})}
            key = tuple(sorted(kw.items()))
        if key not in cores:
            cores[key] = NCSCore(episodes, autoreset=False, threads=threads,
                                 **{**env_kwargs, **kw})  # fmt: skip
        return cores[key]

    # Check every binding before the long run starts.
    modes, job_cores = [], []
    for _name, pol, mode, _ in jobs:
        chosen = mode or (action_mode if action_mode != "auto" else pol.default_mode)
        core = core_for(chosen, pol)
        pol.bind(core)
        modes.append(chosen)
        job_cores.append(core)
    any_core = job_cores[0]
    bar = _Progress(len(jobs) * any_core.cfg.max_cycles, progress)
    results: dict = {}
    scalar = str | int | float | bool | type(None)
    env_meta = {k: v for k, v in env_kwargs.items()
                if isinstance(v, scalar) or (isinstance(v, dict) and all(
                    isinstance(x, scalar) for x in v.values()))}  # fmt: skip
    groups = (_shared_groups([pol for _, pol, _, _ in jobs], modes, any_core.N) if share_cores
              else [[k] for k in range(len(jobs))])  # fmt: skip
    per_core = max(1, SHARED_CORE_COPIES // episodes)
    groups = [g[i:i + per_core] for g in groups for i in range(0, len(g), per_core)]
    runs: dict = {}
    try:
        for group in groups:
            name, pol = jobs[group[0]][:2]
            bar.start(name if len(group) == 1 else f"{name} and {len(group) - 1} more",
                      group[0] + 1, len(jobs))  # fmt: skip
            t0 = time.perf_counter()
            if len(group) == 1:
                runs[group[0]] = (run_episodes(pol, job_cores[group[0]], seed,
                                               transient=transient, progress=bar.update),
                                  time.perf_counter() - t0)  # fmt: skip
                continue
            per = _run_shared([jobs[k][1] for k in group], modes[group[0]], episodes, seed,
                              threads, env_kwargs, transient, bar.update)  # fmt: skip
            seconds = (time.perf_counter() - t0) / len(group)
            runs.update({k: (p, seconds) for k, p in zip(group, per, strict=True)})
            pol.bind(job_cores[group[0]])  # bound as without the batch
        for k, ((name, pol, _, sw), mode) in enumerate(zip(jobs, modes, strict=True)):
            per, seconds = runs[k]
            res = {
                "policy": name, "family": getattr(pol, "family", type(pol).__name__),
                "params": list(getattr(pol, "params", ())), "action_mode": mode,
                "needs_state": bool(pol.needs_state), "episodes": int(episodes),
                "seed": int(seed), "sweep": sw, **summarize(per),
                "seconds": seconds, "env": env_meta, "per_episode": per,
            }  # fmt: skip
            results[name] = res
    finally:
        bar.close()
    if sweeps:
        env = envelope(results)
        positional = {n for n, *_ in jobs[: len(policies)]}
        for name, res in results.items():
            if name in positional:
                res["envelope_difference"] = env.paired_difference(res)
    return results


#: The most copies of one shared core (:func:`_shared_groups`); a group with more points runs
#: in several.
SHARED_CORE_COPIES = 8192


def _shared_groups(policies: list, modes: list, N: int) -> list[list[int]]:
    """Indices of ``policies`` in groups that can share one core, in order of first
    appearance: the analytic rules (:class:`agents.baselines.TriggerPolicy`) held at decision
    instants (threshold mode: each computes its own copies' thresholds), and those run
    natively of one built-in trigger kind whose integrator rows are their parameters (no
    plug-in, the same check period: each copy gets its point's rows); every other policy
    alone."""
    from agents.baselines import TriggerPolicy

    groups: dict = {}
    for k, (pol, mode) in enumerate(zip(policies, modes, strict=True)):
        key = k
        trig = pol.trigger if isinstance(pol, TriggerPolicy) else None
        if trig is not None and mode == "threshold" and trig.gap_threshold:
            key = "threshold"
        elif (trig is not None and mode == "native" and trig.rule_address() == 0
              and trig.derivative_address() == 0):
            rows = trig.params(N)
            if np.array_equal(type(trig).kernel_rows(trig.user_params(N)), rows):
                key = (type(trig), trig.kind, trig.every, rows.shape)
        groups.setdefault(key, []).append(k)
    return list(groups.values())


class _Stacked(Policy):
    """Policies that act on their own consecutive ``episodes`` copies of one core each (every
    one bound to a core of its own, of the same layout and mode)."""

    name = "stacked"
    modes = ("threshold",)

    def __init__(self, pols: list, episodes: int) -> None:
        self.pols, self.episodes = pols, episodes

    def _act(self, obs, state):
        K = self.episodes
        return np.concatenate([p._act(obs[j * K:(j + 1) * K], None)
                               for j, p in enumerate(self.pols)])  # fmt: skip


def _run_shared(pols: list, mode: str, episodes: int, seed: int, threads: int,
                env_kwargs: dict, transient: float, progress) -> list[dict]:
    """:func:`run_episodes` of each policy of ``pols`` (one group of :func:`_shared_groups`,
    acting in ``mode``) on the same episodes, in one core of ``len(pols) * episodes`` copies,
    point-major; a copy's trajectory does not depend on the others of its batch, and each
    copy's action is its own policy's, so the numbers are those of one core per policy."""
    first = pols[0]
    P, N = len(pols), first.binding.N
    if mode == "native":
        core = NCSCore(P * episodes, autoreset=False, threads=threads,
                       **first.native_env_kwargs(env_kwargs), **env_kwargs)  # fmt: skip
        core.set_trigger_params(np.repeat(np.stack([p.trigger.user_params(N) for p in pols]),
                                          episodes, axis=0))  # fmt: skip
        actor = first  # bound natively: the env runs every copy's rule, it adds no broadcast
    else:
        core = NCSCore(P * episodes, autoreset=False, threads=threads, action_mode=mode,
                       **env_kwargs)  # fmt: skip
        actor = _Stacked(pols, episodes)
    per = run_episodes(actor, core, [seed + e for e in range(episodes)] * P,
                       transient=transient, progress=lambda s: progress(s * P))
    return [{key: arr[j * episodes:(j + 1) * episodes] for key, arr in per.items()}
            for j in range(P)]  # fmt: skip


def compare_with_front(policies, episodes: int = 100, seed: int = EVAL_SEED, *, front=None,
                       threads: int = 1, **kwargs) -> tuple[dict, Envelope]:
    """Evaluate ``policies`` with the tuned front's points and the old one-parameter slices
    (the front file of ``train.front`` for this configuration, ``StaleFrontError`` when it
    does not match) on the same episodes; every policy gets its paired
    ``envelope_difference`` to the lower envelope of those curves at its own rate."""
    from train.front import default_front_path, load_front

    env_kwargs = {k: v for k, v in kwargs.items() if k not in ("action_mode", "progress",
                                                                "transient")}  # fmt: skip
    data = load_front(front or default_front_path(env_kwargs), env_kwargs)
    names = {label: [p["policy"] for p in pts] for label, pts in data["curves"].items()}
    if isinstance(policies, str | Policy):
        policies = [policies]
    flat = [p for p in dict.fromkeys(n for ns in names.values() for n in ns)
            if p not in policies]  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # held thresholds of front points may clip: expected
        results = evaluate([*policies, *flat], episodes, seed, threads=threads, **kwargs)
    env = envelope(results, names)
    for p in policies:
        name = p.name if isinstance(p, Policy) else p
        results[name]["envelope_difference"] = env.paired_difference(results[name])
        results[name]["best_analytic_return"] = best_analytic_return(results[name], results)
    return results, env


# -- the envelope -----------------------------------------------------------------------------
@dataclass
class _Curve:
    label: str
    names: list[str]
    rates: np.ndarray  # (P,) increasing
    errors: np.ndarray  # (P,) mean error
    per_episode: np.ndarray  # (P, K)
    members: list[str] = field(default_factory=list)  # every point of the curve, hull or not

    def covers(self, rate: float) -> bool:
        return self.rates[0] * (1 - 1e-12) <= rate <= self.rates[-1] * (1 + 1e-12)

    def bracket(self, rate: float) -> tuple[int, int, float]:
        """Indices ``j <= k`` of the grid points around ``rate`` and the weight of ``k``."""
        if len(self.rates) == 1:
            return 0, 0, 0.0
        k = int(np.searchsorted(self.rates, rate))
        k = min(max(k, 1), len(self.rates) - 1)
        j = k - 1
        lj, lk = math.log(self.rates[j]), math.log(self.rates[k])
        w = 0.0 if lk == lj else (math.log(rate) - lj) / (lk - lj)
        return j, k, float(min(max(w, 0.0), 1.0))

    def at(self, rate: float) -> float:
        j, k, w = self.bracket(rate)
        return float((1 - w) * self.errors[j] + w * self.errors[k])


@dataclass
class Envelope:
    """Lower envelope of swept curves of (broadcast rate, error) (see the module docstring)."""

    curves: list[_Curve]
    metric: str = "nav_ideal_error_mean"
    _points: list = field(default_factory=list)

    def at(self, rate: float) -> tuple[float, _Curve | None]:
        """Envelope error at ``rate`` and the curve that attains it (NaN, None outside)."""
        best, arg = math.nan, None
        for c in self.curves:
            if c.covers(rate):
                v = c.at(rate)
                if arg is None or v < best:
                    best, arg = v, c
        return best, arg

    @property
    def rate_range(self) -> tuple[float, float]:
        """The lowest and highest rate any curve covers (NaN without curves)."""
        if not self.curves:
            return math.nan, math.nan
        return (min(float(c.rates[0]) for c in self.curves),
                max(float(c.rates[-1]) for c in self.curves))  # fmt: skip

    def points(self) -> list[dict]:
        """The grid points that lie on the envelope, in order of broadcast rate."""
        out = []
        for c in self.curves:
            for name, r, e in zip(c.names, c.rates, c.errors, strict=True):
                env, _ = self.at(float(r))
                if e <= env + 1e-12 * max(1.0, abs(env)):
                    out.append({"policy": name, "sweep": c.label, "broadcast_rate": float(r),
                                self.metric: float(e)})  # fmt: skip
        return sorted(out, key=lambda p: p["broadcast_rate"])

    def paired_difference(self, result: dict) -> dict:
        """``result``'s error minus the envelope's at its broadcast rate, paired per episode."""
        rate = float(result["broadcast_rate"])
        env_mean, curve = self.at(rate)
        if curve is None:
            lo, hi = self.rate_range
            return {"mean": None, "ci95": [None, None], "broadcast_rate": rate,
                    "reason": f"broadcast rate {rate:.4g} outside the envelope's range "
                              f"[{lo:.4g}, {hi:.4g}]"}  # fmt: skip
        j, k, w = curve.bracket(rate)
        env_ep = (1 - w) * curve.per_episode[j] + w * curve.per_episode[k]
        own = np.asarray(result["per_episode"][self.metric], dtype=np.float64)
        if own.shape != env_ep.shape:
            raise InvalidArgumentError(
                f"paired difference: {result.get('policy')!r} has {own.size} episodes, the "
                f"envelope {env_ep.size}; evaluate them on the same episodes"
            )
        m, ci = mean_ci(own - env_ep)
        return {"mean": m, "ci95": ci, "broadcast_rate": rate, "envelope_error": env_mean,
                "relative": m / env_mean if env_mean else math.nan, "sweep": curve.label,
                "between": [curve.names[j], curve.names[k]], "weight": w}  # fmt: skip


def envelope(results: dict, names=None, *, metric: str = "nav_ideal_error_mean") -> Envelope:
    """The lower envelope of the swept curves in ``results`` (from :func:`evaluate`).

    Curves are grouped by each result's ``sweep``; ``names`` (an iterable of names, or a dict
    curve label -> names) selects the points instead. Along each curve the grid points are
    sorted by broadcast rate (of equal rates the lower error is kept) and the vertices of their
    lower convex hull in (log-rate, error) are joined linearly in log-rate; the envelope is the
    pointwise minimum of the curves.
    """
    groups: dict[str, list[str]] = {}
    if names is None:
        for n, r in results.items():
            if r.get("sweep"):
                groups.setdefault(r["sweep"], []).append(n)
    elif isinstance(names, dict):
        groups = {k: list(v) for k, v in names.items()}
    else:
        groups = {"envelope": list(names)}
    curves = []
    for label, members in groups.items():
        rows = sorted(((float(results[n]["broadcast_rate"]), float(results[n][metric]), n)
                       for n in members), key=lambda r: (r[0], r[1]))  # fmt: skip
        kept = []
        for r in rows:
            if kept and r[0] <= kept[-1][0] * (1 + 1e-12):
                continue  # same rate: the first (lowest error) stays
            kept.append(r)
        if not kept or kept[0][0] <= 0:
            kept = [r for r in kept if r[0] > 0]
        if not kept:
            continue
        members = [n for *_, n in kept]
        # Chords of the lower convex hull (train.search.lower_hull): never above the polyline.
        kept = [kept[k] for k in lower_hull(np.log([r[0] for r in kept]), [r[1] for r in kept])]
        curves.append(_Curve(
            label, [n for *_, n in kept], np.array([r[0] for r in kept]),
            np.array([r[1] for r in kept]),
            np.stack([np.asarray(results[n]["per_episode"][metric], dtype=np.float64)
                      for *_, n in kept]), members,
        ))  # fmt: skip
    return Envelope(curves, metric)


# -- output -----------------------------------------------------------------------------------
def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return [_jsonable(x) for x in v.tolist()]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_json(results: dict, path, env: Envelope | None = None) -> None:
    """``{name: result}`` (per-episode arrays as lists, NaN as null); with an envelope, the key
    ``"_envelope"`` (keys starting with ``_`` are never policy names) holds its points."""
    out = {name: _jsonable(r) for name, r in results.items()}
    if env is not None:
        out["_envelope"] = _jsonable({"metric": env.metric, "points": env.points(),
                                      "curves": {c.label: c.names for c in env.curves}})
    atomic_write_text(path, json.dumps(out, indent=2))


def write_csv(results: dict, path) -> None:
    """One row per policy: the scalar metrics, intervals as ``_lo`` / ``_hi`` columns."""
    rows = []
    for name, r in results.items():
        row = {"policy": name, "action_mode": r["action_mode"], "sweep": r.get("sweep") or ""}
        for key in _MEANS:
            row[key] = r[key]
            row[key + "_lo"], row[key + "_hi"] = r[key + "_ci95"]
        for key in ("nav_ideal_error_max_worst", "real_nav_error_max_worst",
                    "diverged_fraction", "episodes", "seed", "seconds"):  # fmt: skip
            row[key] = r[key]
        d = r.get("envelope_difference") or {}
        row["envelope_difference"] = d.get("mean")
        ci = d.get("ci95") or [None, None]
        row["envelope_difference_lo"], row["envelope_difference_hi"] = ci
        rows.append(row)
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=list(rows[0]) if rows else ["policy"])
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def _pm(r: dict, key: str, digits: int = 4) -> str:
    m, (lo, hi) = r[key], r[key + "_ci95"]
    if m is None or not math.isfinite(m):
        return "-"
    if lo is None or not math.isfinite(lo):
        return f"{m:.{digits}g}"
    return f"{m:.{digits}g}±{(hi - lo) / 2:.2g}"


def format_table(results: dict) -> str:
    """A readable table of the metrics (mean ± half-width of the 95% interval)."""
    cols = [("policy", None), ("mode", None), ("bcast/agent/s", "broadcast_rate"),
            ("nav-ideal mean", "nav_ideal_error_mean"), ("nav-ideal max", "nav_ideal_error_max"),
            ("real-nav mean", "real_nav_error_mean"), ("real-nav max", "real_nav_error_max"),
            ("return", "return_mean"), ("transient", "nav_ideal_error_transient"),
            ("steady", "nav_ideal_error_steady"), ("div", None)]  # fmt: skip
    rows = []
    for name, r in results.items():
        row = [name, r["action_mode"]]
        row += [_pm(r, key) for _, key in cols[2:-1]]
        row.append(f"{r['diverged_fraction']:.2f}")
        rows.append(row)
    widths = [max(len(h), *(len(row[k]) for row in rows)) for k, (h, _) in enumerate(cols)]
    line = "  ".join(h.ljust(w) if k < 2 else h.rjust(w)
                     for k, ((h, _), w) in enumerate(zip(cols, widths, strict=True)))  # fmt: skip
    out = [line, "-" * len(line)]
    for row in rows:
        cells = zip(row, widths, strict=True)
        out.append("  ".join(v.ljust(w) if k < 2 else v.rjust(w) for k, (v, w) in enumerate(cells)))
    return "\n".join(out)


def format_envelope(results: dict, env: Envelope) -> str:
    lines = [f"Lower envelope of the analytic sweeps ({env.metric}, interpolated in log-rate):"]
    for p in env.points():
        lines.append(f"  {p['policy']:<34} rate {p['broadcast_rate']:8.4g}  "
                     f"error {p[env.metric]:.4g}   [{p['sweep']}]")  # fmt: skip
    diffs = [(n, r["envelope_difference"]) for n, r in results.items()
             if r.get("envelope_difference")]  # fmt: skip
    if diffs:
        lines.append("Paired difference to the envelope at the same broadcast rate "
                     "(policy - envelope, 95% CI):")  # fmt: skip
        for n, d in diffs:
            if d.get("mean") is None:
                lines.append(f"  {n:<34} {d['reason']}")
                continue
            lo, hi = d["ci95"]
            ci = f"[{lo:+.4g}, {hi:+.4g}]" if lo is not None and math.isfinite(lo) else "[-]"
            lines.append(f"  {n:<34} {d['mean']:+.4g} {ci}  (envelope {d['envelope_error']:.4g}"
                         f" at rate {d['broadcast_rate']:.4g}, {100 * d['relative']:+.1f}%)")
    return "\n".join(lines)


def format_best_returns(results: dict) -> str:
    """The lines of ``best_analytic_return`` (:func:`compare_with_front`), one per policy."""
    rows = [(n, r["best_analytic_return"]) for n, r in results.items()
            if r.get("best_analytic_return")]  # fmt: skip
    if not rows:
        return ""
    lines = ["Paired difference to the best analytic return (policy - best, 95% CI):"]
    for n, b in rows:
        d = b["difference"]
        lo, hi = d["ci95"]
        ci = f"[{lo:+.4g}, {hi:+.4g}]" if math.isfinite(lo) else "[-]"
        own = results[n]["return_mean"]
        lines.append(f"  {n:<34} {d['mean']:+.4g} {ci}  (return {own:.4g}; best "
                     f"{b['return']:.4g}: {_legend_label(b['policy'])})")  # fmt: skip
    return "\n".join(lines)


def pareto_plot(results: dict, path, env: Envelope | None = None, *,
                metric: str = "nav_ideal_error_mean", extra=()) -> None:
    """Broadcast rate (log-x) against ``metric``: one curve per sweep (or envelope curve),
    other policies as points (trained models as stars), the envelope dashed; ``extra``:
    ``(label, rates, errors)`` drawn as a line of diamonds (the planner's front). Log-y when
    the errors span more than a factor 20."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = env if env is not None else envelope(results, metric=metric)
    fig, ax = plt.subplots(figsize=(10.0, 5.6), dpi=120)
    for c in env.curves:
        lo = [results[n][metric + "_ci95"][0] for n in c.names]
        hi = [results[n][metric + "_ci95"][1] for n in c.names]
        yerr = np.array([[e - a if a is not None and math.isfinite(a) else 0.0
                          for e, a in zip(c.errors, lo, strict=True)],
                         [b - e if b is not None and math.isfinite(b) else 0.0
                          for e, b in zip(c.errors, hi, strict=True)]])  # fmt: skip
        bars = ax.errorbar(c.rates, c.errors, yerr=np.maximum(yerr, 0.0), marker="o", ms=3.5,
                           lw=1.2, capsize=2, label=c.label)  # fmt: skip
        off = [n for n in c.members if n not in set(c.names)]  # above the hull's chords
        if off:
            ax.plot([results[n]["broadcast_rate"] for n in off], [results[n][metric] for n in off],
                    "o", ms=2.5, alpha=0.4, color=bars[0].get_color())  # fmt: skip
    if env.curves:
        lo, hi = env.rate_range
        grid = np.geomspace(lo, hi, 600)
        ax.plot(grid, [env.at(float(r))[0] for r in grid], "k--", lw=1.0, alpha=0.8,
                label="lower envelope")  # fmt: skip
    for label, rates, errs in extra:
        ax.plot(rates, errs, "D-", color="darkviolet", ms=6, lw=1.2, mec="black", mew=0.5,
                label=label)  # fmt: skip
    markers = iter(["s", "D", "^", "v", "P", "X", "<", ">", "h", "p"] * 10)
    colours = iter(plt.cm.Dark2(np.linspace(0, 1, 8)).tolist() * 10)
    on_curves = {n for c in env.curves for n in (c.members or c.names)}
    for name, r in results.items():
        if (r.get("sweep") or name in on_curves) and "envelope_difference" not in r:
            continue  # a grid or front point, drawn on its curve
        learned = r["family"] in LEARNED_FAMILIES
        ax.plot([r["broadcast_rate"]], [r[metric]], "*" if learned else next(markers),
                ms=14 if learned else 8, color="crimson" if learned else next(colours),
                mec="black", mew=0.6, ls="none", label=name)  # fmt: skip
    ax.set_xscale("log")
    ys = [r[metric] for r in results.values() if r[metric] is not None and r[metric] > 0
          and 0.3 <= r["broadcast_rate"] <= 30]
    any_r = next(iter(results.values()))
    finish_pareto_plot(fig, ax, ys, metric.replace("_", " "),
                       f"{any_r['episodes']} episodes, seed {any_r['seed']}", path)  # fmt: skip


def _legend_label(name: str, limit: int = 72) -> str:
    # A per-degree policy name runs to hundreds of characters (the tables and JSON keep it
    # whole): the legend keeps its head and its mode.
    if len(name) <= limit:
        return name
    _, at, mode = name.rpartition("@")
    tail = at + mode if at and len(mode) <= 10 else ""
    return name[:limit - len(tail) - 1] + "…" + tail


def finish_pareto_plot(fig, ax, ys, ylabel: str, title: str, path) -> None:
    """The shared look of the Pareto plots (log error axis over a wide range, legend outside)
    and the atomic write of the PNG."""
    import matplotlib.pyplot as plt

    if ys and max(ys) / min(ys) > 20:
        ax.set_yscale("log")
    ax.set_xlabel("broadcast rate [broadcasts per agent per second]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    ax.legend(handles, [_legend_label(s) for s in labels], fontsize=7, loc="upper left",
              bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)  # fmt: skip
    with warnings.catch_warnings():
        # A legend of long policy names (per-degree parameter sets) leaves tight_layout no room
        # beside the axes; the saved figure's tight bounding box takes the legend in whole.
        warnings.filterwarnings("ignore", "Tight layout not applied", UserWarning)
        fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", bbox_inches="tight"))
    plt.close(fig)


# -- command line -----------------------------------------------------------------------------
_SCENARIO_FLAGS = (("uncertainty", "--uncertainty"), ("omega", "--omega"),
                   ("num_agents", "--num-agents"), ("graph", "--graph"))  # fmt: skip


def env_kwargs_from_args(args) -> dict:
    """NCSCore keyword arguments from the parsed flags (``navenv.env_core.env_settings``: scenario
    pieces as scenario_kwargs), after the ``--plugin`` modules are loaded
    (``navenv.plugins``)."""
    from navenv.env_core import env_settings
    from navenv.plugins import load_plugins

    load_plugins(getattr(args, "plugin", None) or ())
    flags = {"scenario": "--scenario", **dict(_SCENARIO_FLAGS)}
    keys = [k for k, _ in _SCENARIO_FLAGS] + [
        "decision_period", "horizon", "comm_cost", "error_weight", "eps_min", "eps_max",
        "substep", "channel", "observe_comm_cost", "observe_age", "observe_real",
        "observe_acks", "observe_ack_gap"]  # fmt: skip
    return env_settings(args.scenario, names=flags, **{k: getattr(args, k) for k in keys})


def _epilog() -> str:
    import textwrap

    def para(text: str) -> str:
        return textwrap.fill(" ".join(text.split()), width=92)

    return "\n\n".join([
        "Policy names:\n" + GRAMMAR,
        para("A suffix @threshold or @broadcast runs a policy (or every point of a sweep) in "
             "that action mode, e.g. event:0.2@broadcast (the event rule checked at decision "
             "instants). Without it, --action-mode auto runs event, decaying and state in "
             "threshold mode (the env's event trigger with the rule's threshold at each "
             "decision), the others in broadcast mode, and a trained model in the mode of its "
             "action space."),
        para("Sweeps: FAMILY:LO..HI:COUNT[,P2,...] evaluates COUNT log-spaced values of the "
             "family's FIRST parameter, the other parameters given after COUNT: "
             "event:0.05..1.0:12, decaying:0.02..0.5:8,1.0,0.5 (c0 swept), "
             "state:0.02..0.5:8,0.2 (eps0 swept), periodic:0.05..0.5:8, "
             "centralized:0.05..2:8. With sweeps the lower envelope of all swept curves is "
             "printed, and each POLICY's paired difference to it at the policy's broadcast "
             "rate (interpolated in log-rate)."),
        para(f"Seeds: episode b uses env seed S + b; the default S = {EVAL_SEED} (evaluation "
             "seeds start at 10**6, training seeds stay below), so the episodes are held out "
             "and every policy sees the same initial states and uncertainty draws."),
        para("Example: python -m train.evaluate event:0.4 periodic:0.5 centralized:0.2 "
             "--sweep event:0.02..1.0:12 --sweep decaying:0.02..0.5:8,1.0,0.5 --episodes 100 "
             "--json out.json --plot pareto.png"),
    ])


def add_env_arguments(ap: argparse.ArgumentParser):
    """The environment flags (read back by :func:`env_kwargs_from_args`); returns the group."""
    g = ap.add_argument_group("environment")
    g.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                   help="import MODULE first, for the scenarios, uncertainties, channels and "
                   "policy loaders it registers (repeatable; navenv.plugins)")
    g.add_argument("--scenario", default="paper", help="scenario name (paper)")
    g.add_argument("--uncertainty", help="uncertainty name (scenario's default)")
    g.add_argument("--omega", type=float, help="DOB filter bandwidth (scenario's default)")
    g.add_argument("--num-agents", type=int, help="number of agents (scenarios that take it)")
    g.add_argument("--graph", help="graph name (scenarios that take it)")
    g.add_argument("--decision-period", type=float, help="seconds per decision (env default)")
    g.add_argument("--horizon", type=float, help="episode length in seconds (env default)")
    g.add_argument("--substep", type=float, help="RK4 substep (env default)")
    g.add_argument("--comm-cost", type=float, help="price of a broadcast (env default)")
    g.add_argument("--error-weight", type=float, help="weight of the error (env default)")
    g.add_argument("--eps-min", type=float, help="smallest threshold action (env default)")
    g.add_argument("--eps-max", type=float, help="largest threshold action (env default)")
    g.add_argument("--channel", help="communication channel, e.g. delay:0.05+bernoulli:0.2 "
                   "(navenv.channels; default: ideal)")
    g.add_argument("--observe-comm-cost", action="store_true", default=None,
                   help="the price of a broadcast in every observation (a policy conditioned on "
                   "it)")
    g.add_argument("--observe-age", action="store_true", default=None,
                   help="the age of every held neighbour value in the observation (policies "
                   "trained with observe_age)")
    g.add_argument("--observe-real", action="store_true", default=None,
                   help="the real plant's output in the observation (policies trained with "
                   "observe_real)")
    g.add_argument("--observe-acks", action="store_true", default=None,
                   help="which neighbours acknowledged the agent's latest value (a channel "
                   "with acks, e.g. delay:0.05+bernoulli:0.3+acks; policies trained with "
                   "observe_acks)")
    g.add_argument("--observe-ack-gap", action="store_true", default=None,
                   help="the agent's output minus its newest value each neighbour acknowledged "
                   "(a channel with acks; policies trained with observe_ack_gap)")
    return g


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m train.evaluate",
        description="Evaluate broadcast policies on the same seeded episodes (common random "
        "numbers) of the batched navenv core, and compare them with the lower envelope of "
        "analytic trigger sweeps.",
        epilog=_epilog(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("policies", nargs="*", metavar="POLICY", help="policy names (see below)")
    ap.add_argument("--sweep", action="append", default=[], metavar="FAMILY:LO..HI:COUNT",
                    help="evaluate a family on a log-spaced grid (repeatable)")
    ap.add_argument("--episodes", type=int, default=100, help="episodes per policy (100)")
    ap.add_argument("--seed", type=int, default=EVAL_SEED,
                    help=f"first env seed ({EVAL_SEED}: held-out evaluation seeds)")
    ap.add_argument("--json", metavar="PATH", help="write the results as JSON")
    ap.add_argument("--csv", metavar="PATH", help="write one CSV row per policy")
    ap.add_argument("--plot", metavar="PATH", help="Pareto plot PNG (needs --sweep or "
                    "--envelope tuned)")
    ap.add_argument("--envelope", choices=("sweeps", "tuned"), default="sweeps",
                    help="what the POLICYs are compared with: the lower envelope of the --sweep "
                    "curves (default), or the tuned analytic front of train/fronts "
                    "(python -m train.tune), re-evaluated on the same episodes")
    ap.add_argument("--front", metavar="PATH", help="front file for --envelope tuned "
                    "(default train/fronts/<scenario>.json)")
    g = add_env_arguments(ap)
    g.add_argument("--action-mode", default="auto", choices=("auto", *EVAL_MODES),
                   help="auto: each policy's preferred mode (default)")
    o = ap.add_argument_group("run")
    o.add_argument("--transient", type=float, default=TRANSIENT,
                   help="transient window for the nav-ideal error, seconds (2)")
    o.add_argument("--threads", type=int, default=1, help="integrator threads (1)")
    p = o.add_mutually_exclusive_group()
    p.add_argument("--progress", dest="progress", action="store_true", default=None,
                   help="always show the progress bar (default: on a terminal)")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    return ap


def main(argv=None) -> dict:
    """The command line: evaluate the policies and print the table; returns the results."""
    ap = build_parser()
    args = ap.parse_args(argv)
    if not args.policies and not args.sweep:
        ap.error("give at least one POLICY or --sweep")
    tuned = args.envelope == "tuned"
    if args.plot and not (args.sweep or tuned):
        ap.error("--plot draws the Pareto plot of sweeps: give --sweep or --envelope tuned")
    if tuned and args.sweep:
        ap.error("--envelope tuned compares with the tuned front; drop --sweep")
    if args.seed < TRAIN_SEED_LIMIT:
        print(f"warning: seed {args.seed} < {TRAIN_SEED_LIMIT}: these episodes may overlap the "
              "training seeds", file=sys.stderr)  # fmt: skip
    try:
        env_kwargs = env_kwargs_from_args(args)
        for sw in args.sweep:
            parse_sweep(_split_mode(sw)[0])
        t0 = time.perf_counter()
        if tuned:
            results, env = compare_with_front(args.policies, args.episodes, args.seed,
                                              front=args.front, action_mode=args.action_mode,
                                              threads=args.threads, progress=args.progress,
                                              **env_kwargs)  # fmt: skip
        else:
            results = evaluate(args.policies, args.episodes, args.seed, sweeps=args.sweep,
                               action_mode=args.action_mode, transient=args.transient,
                               threads=args.threads, progress=args.progress, **env_kwargs)
    except (InvalidArgumentError, TypeError) as exc:
        ap.exit(2, f"{ap.prog}: error: {exc}\n")
    elapsed = time.perf_counter() - t0
    print(format_table({k: v for k, v in results.items() if not k.startswith("_")}
                       if not tuned else {p: results[p] for p in args.policies}))
    if not tuned:
        env = envelope(results) if args.sweep else None
    if env is not None:
        print()
        print(format_envelope(results, env))
    if tuned:
        print(format_best_returns(results))
    print(f"\n{len(results)} policies x {args.episodes} episodes in {elapsed:.1f} s")
    if args.json:
        write_json(results, args.json, env)
    if args.csv:
        write_csv(results, args.csv)
    if args.plot:
        pareto_plot(results, args.plot, env)
    return results


if __name__ == "__main__":
    from navenv._warmup import command

    command(("batch",))  # the compile notice and a cold cache's compile side by side
    main()
