"""``python -m train.behaviour``: what a residual learned trigger does that its analytic base
does not.

A residual policy (``train.es``) sets ``eps = base(obs) * exp(scale * a)``. This command runs it
on ``--episodes`` episodes (training seeds from ``BEHAVIOUR_SEED``; no result here is a score)
and records, at every decision instant of every agent, the log-factor ``log(eps / base)`` it
applies, against four signals an agent observes: time, its own gap relative to the base
threshold, the disagreement ``||(Lap yhat)_i||`` of the values it holds, and the largest age of
its neighbours' held values. The figure has one panel per signal (a 2-d histogram of the
factor, with its median per bin); ``--json`` writes the binned medians and the Spearman
correlation of the factor with each signal.

A ``threshold_force`` policy (``train.es --force-timeout``) also records, per decision, whether
it forced a broadcast and whether its base rule (a re-send where the latest value is
unacknowledged ``timeout`` after it was sent) would have: the summary gives how often each
happened, and how often the policy added a broadcast the rule would not make or dropped one it
would.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from agents.base import Policy
from train.files import atomic_write, atomic_write_text

__all__ = ["BEHAVIOUR_SEED", "main", "record"]

#: First seed of the episodes shown (training seeds, disjoint from the ES's and the held-out).
BEHAVIOUR_SEED = 980_000
SIGNALS = ("time (s)", "gap / base threshold", "||(Lap yhat)_i||", "largest neighbour age (s)")


class _Recorder(Policy):
    """Acts as ``policy`` and records the factor and the signals at every decision."""

    name = "behaviour-recorder"

    def __init__(self, policy) -> None:
        self.policy = policy
        self.modes = (policy.default_mode,)
        self.rows: list[np.ndarray] = []

    def bind(self, env):
        super().bind(env)
        self.policy.bind(env)
        return self

    def _act(self, obs, state):
        b = self.binding
        act = self.policy.act(obs)
        force = []
        if b.action_mode == "threshold_force":
            from agents.baselines import unacked_after

            rule = unacked_after(obs, b.layout, self.policy.force_timeout)
            force = [act[..., 1] > 0, rule]
            act, full = act[..., 0], act
        base = self.policy.residual.policy.thresholds(obs)
        eps = b.eps_from_action(act)
        clipped = np.clip(base, b.eps_min, b.eps_max)
        age = (b.field(obs, "age").max(axis=-1) if "age" in b.layout.names
               else np.full(base.shape, np.nan))  # fmt: skip
        t = np.broadcast_to(b.time(obs)[:, None], base.shape)
        cols = [np.log(eps / clipped), t, b.gap_inf(obs) / clipped, b.lap_hat_inf(obs), age, *force]
        self.rows.append(np.stack(cols, axis=-1).reshape(-1, len(cols)))
        return full if force else act


def record(spec: str, episodes: int = 50, env_kwargs=None, *, seed: int = BEHAVIOUR_SEED,
           threads: int = 1) -> np.ndarray:  # fmt: skip
    """(decisions, 5): the log-factor and the four signals of ``SIGNALS`` of every agent at
    every decision instant (after t = 0) of ``episodes`` episodes of the policy ``spec``; a
    ``threshold_force`` policy adds two columns, 1 where it forced a broadcast and 1 where its
    base rule would have."""
    from agents.spec import make_policy
    from navenv.env_core import NCSCore
    from navenv.errors import InvalidArgumentError
    from train.evaluate import run_episodes

    policy = make_policy(spec)
    if getattr(policy, "native_residual", None) is not None:
        raise InvalidArgumentError(
            f"policy {spec!r}: a residual on a rule the env runs natively (train.es --native); "
            "this figure reads a threshold held between decisions, which such a policy does "
            "not set (its factor scales the native rule's level: not built here)"
        )
    if getattr(policy, "residual", None) is None:
        raise InvalidArgumentError(
            f"policy {spec!r}: not a residual policy (train.es --base); it has no analytic "
            "base to compare with"
        )
    core = NCSCore(episodes, autoreset=False, action_mode=policy.default_mode, threads=threads,
                   **(env_kwargs or {}))  # fmt: skip
    rec = _Recorder(policy)
    run_episodes(rec, core, seed)
    rows = np.concatenate(rec.rows)
    return rows[rows[:, 1] > 0]


def _spearman(x: np.ndarray, y: np.ndarray) -> float:
    ok = np.isfinite(x) & np.isfinite(y)
    rx = np.argsort(np.argsort(x[ok]))
    ry = np.argsort(np.argsort(y[ok]))
    return float(np.corrcoef(rx, ry)[0, 1]) if ok.sum() > 2 else float("nan")


def _binned_median(x: np.ndarray, y: np.ndarray, edges: np.ndarray) -> list[float | None]:
    """The median of ``y`` over each bin of ``x`` between consecutive ``edges`` (None: empty)."""
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    return [float(np.median(y[idx == j])) if np.any(idx == j) else None
            for j in range(len(edges) - 1)]  # fmt: skip


def summary(rows: np.ndarray, bins: int = 12) -> dict:
    """Per signal: bin edges (quantiles), the factor's median per bin, and Spearman's rho."""
    out = {"decisions": len(rows), "factor_median": float(np.median(np.exp(rows[:, 0]))),
           "factor_p05_p95": [float(np.exp(np.quantile(rows[:, 0], q))) for q in (0.05, 0.95)],
           "signals": {}}  # fmt: skip
    if rows.shape[1] > 1 + len(SIGNALS):  # threshold_force: forced, and the rule's re-send
        forced, rule = rows[:, -2] > 0.5, rows[:, -1] > 0.5
        out["force"] = {"forced": float(forced.mean()), "rule": float(rule.mean()),
                        "added": float((forced & ~rule).mean()),
                        "dropped": float((rule & ~forced).mean())}  # fmt: skip
    for k, name in enumerate(SIGNALS, start=1):
        x = rows[:, k]
        ok = np.isfinite(x)
        if not ok.any():
            continue
        edges = np.unique(np.quantile(x[ok], np.linspace(0, 1, bins + 1)))
        med = [None if m is None else float(np.exp(m))
               for m in _binned_median(x[ok], rows[ok, 0], edges)]  # fmt: skip
        out["signals"][name] = {"edges": edges.tolist(), "factor_median": med,
                                "spearman": _spearman(x, rows[:, 0])}  # fmt: skip
    return out


def figure(rows: np.ndarray, path: Path, title: str) -> Path:
    """The four panels as a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(16, 3.8), dpi=110, sharey=True)
    f = rows[:, 0] / np.log(10)
    for k, (ax, name) in enumerate(zip(axes, SIGNALS, strict=True), start=1):
        x = rows[:, k]
        ok = np.isfinite(x)
        lo, hi = np.quantile(x[ok], [0.005, 0.995])
        ax.hist2d(x[ok], f[ok], bins=[60, 60], range=[[lo, hi], [f.min(), f.max()]], cmin=1,
                  cmap="viridis", norm=matplotlib.colors.LogNorm())  # fmt: skip
        edges = np.linspace(lo, hi, 21)
        med = [np.nan if m is None else m for m in _binned_median(x[ok], f[ok], edges)]
        ax.plot(0.5 * (edges[1:] + edges[:-1]), med, color="red", lw=1.5, label="median")
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xlabel(name)
    axes[0].set_ylabel("log10(eps / base eps)")
    axes[0].legend(loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png"))
    plt.close(fig)
    return path


def main(argv=None) -> dict:
    """The command line: record, print the summary, write the figure and JSON if asked."""
    from train.evaluate import add_env_arguments, env_kwargs_from_args

    ap = argparse.ArgumentParser(prog="python -m train.behaviour",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("policy", help="a residual learned policy, e.g. torch:RUN")
    ap.add_argument("--episodes", type=int, default=50, help="episodes recorded (50)")
    ap.add_argument("--plot", metavar="PATH", help="write the figure (PNG)")
    ap.add_argument("--json", metavar="PATH", help="write the binned medians as JSON")
    add_env_arguments(ap)
    args = ap.parse_args(argv)
    rows = record(args.policy, args.episodes, env_kwargs_from_args(args))
    out = summary(rows)
    print(f"{out['decisions']:,d} decisions: median factor {out['factor_median']:.3g} "
          f"(5-95 %: {out['factor_p05_p95'][0]:.3g}-{out['factor_p05_p95'][1]:.3g})")
    if "force" in out:
        f = out["force"]
        print(f"  forced a broadcast at {100 * f['forced']:.1f} % of the decisions; the base "
              f"rule's re-send at {100 * f['rule']:.1f} %; added {100 * f['added']:.2f} %, "
              f"dropped {100 * f['dropped']:.2f} %")  # fmt: skip
    for name, s in out["signals"].items():
        meds = ", ".join("-" if m is None else f"{m:.2f}" for m in s["factor_median"])
        print(f"  {name}: Spearman {s['spearman']:+.2f}; median factor per quantile bin: {meds}")
    if args.plot:
        figure(rows, Path(args.plot), f"{args.policy}: the learned factor on the base threshold")
    if args.json:
        atomic_write_text(Path(args.json), json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    from navenv._warmup import command

    command(("batch",))  # the compile notice and a cold cache's compile side by side
    main()
