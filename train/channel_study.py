"""Navigator-ideal error against delay and loss rate: analytic triggers and learned policies.

``python -m train.channel_study`` trains two PPO policies briefly (one with the ideal channel,
one with ``TRAIN_CHANNEL`` on), then evaluates them and fixed-threshold event triggers with
``train.evaluate`` on the same held-out episodes under constant delays ``DELAYS`` and Bernoulli
loss rates ``LOSSES``; it prints a table and writes ``channels.json`` and ``channels.png``
(error and broadcast rate against delay and against loss) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from train.files import atomic_write, atomic_write_text

DELAYS = (0.0, 0.01, 0.02, 0.05, 0.1, 0.2)
LOSSES = (0.0, 0.1, 0.2, 0.3, 0.5, 0.7)
#: The channel the second policy trains with (mid-range on both axes).
TRAIN_CHANNEL = "delay:0.05+bernoulli:0.3"
TRIGGERS = ("event:0.1", "event:0.4")


def tolerance_table(factors=(0.5, 0.9, 1.5, 3.0)) -> str:
    """The delay-tolerant trigger on the paper scenario (x0 of the tests, seed 2024): its
    tolerance at the measured navigator rate, and the largest receiver gap under constant
    delays of ``factors`` times it, with and without ``eps_low``."""
    import warnings

    import numpy as np

    import navenv
    from navenv import channels as C
    from navenv import triggers as T

    net = navenv.scenarios.paper()
    x0 = np.random.default_rng(2024).uniform(-5, 5, 4)
    trig = T.Event(0.4, eps_low=0.2)
    nominal = navenv.simulate(net, trig, x0, 10.0)
    rate = C.navigator_rate(nominal.navigator.y, nominal.dt)
    tol = C.delay_tolerance(0.4, 0.2, rate)
    lines = [f"Event(0.4, eps_low=0.2): navigator rate {rate:.3f} /s, tolerated delay {tol:.4f} s",
             "  D (s)   max receiver gap (eps_low=0.2)   same, Event(0.4)"]
    for f in factors:
        gaps = []
        for trigger in (trig, T.Event(0.4)):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", C.DelayToleranceWarning)
                traj = navenv.simulate(net, trigger, x0, 10.0, channel=C.Delay(f * tol))
            gaps.append(traj.receiver_gap()[traj.t > 0].max())
        lines.append(f"  {f * tol:.4f}  {gaps[0]:.3f}{'':28s}{gaps[1]:.3f}")
    return "\n".join(lines)


def channel_name(delay: float, loss: float) -> str | None:
    """The ``channel`` spec of a constant delay and a Bernoulli loss rate (None: ideal)."""
    parts = ([f"delay:{delay:g}"] if delay else []) + ([f"bernoulli:{loss:g}"] if loss else [])
    return "+".join(parts) or None


def study(policies: dict, episodes: int, seed: int) -> dict:
    """``{axis: {policy: [result per grid point]}}`` for the delay and the loss axis."""
    from train.evaluate import evaluate

    out: dict = {"delay": {}, "loss": {}}
    grid = {"delay": [(d, 0.0) for d in DELAYS], "loss": [(0.0, p) for p in LOSSES]}
    for axis, points in grid.items():
        for delay, loss in points:
            res = evaluate(list(policies.values()), episodes=episodes, seed=seed,
                           channel=channel_name(delay, loss))
            for label, spec in policies.items():
                r = res[spec if isinstance(spec, str) else spec.name]
                out[axis].setdefault(label, []).append({
                    "delay": delay, "loss": loss,
                    "nav_ideal_error": r["nav_ideal_error_mean"],
                    "nav_ideal_error_ci": r["nav_ideal_error_mean_ci95"],
                    "broadcast_rate": r["broadcast_rate"],
                    "return": r["return_mean"],
                })  # fmt: skip
    return out


def figure(results: dict, path: Path) -> None:
    """Plot error (95% CI) and broadcast rate against delay and loss; write the PNG to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7), dpi=110, sharex="col")
    for col, (axis, xlabel) in enumerate((("delay", "constant delay D (s)"),
                                          ("loss", "Bernoulli loss probability"))):
        for label, rows in results[axis].items():
            x = [r[axis] for r in rows]
            err = [r["nav_ideal_error"] for r in rows]
            lo = [r["nav_ideal_error"] - r["nav_ideal_error_ci"][0] for r in rows]
            hi = [r["nav_ideal_error_ci"][1] - r["nav_ideal_error"] for r in rows]
            axes[0, col].errorbar(x, err, yerr=[lo, hi], marker="o", capsize=3, label=label)
            axes[1, col].plot(x, [r["broadcast_rate"] for r in rows], marker="o", label=label)
        axes[0, col].set_ylabel("navigator-ideal error (mean)")
        axes[1, col].set_ylabel("broadcasts / agent / s")
        axes[1, col].set_xlabel(xlabel)
        axes[0, col].grid(alpha=0.3)
        axes[1, col].grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("paper scenario under imperfect channels (held-out episodes, 95% CI)")
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png"))
    plt.close(fig)


def format_table(results: dict) -> str:
    """The text table of ``error @ rate`` per grid point and policy, for each axis."""
    lines = []
    for axis in ("delay", "loss"):
        labels = list(results[axis])
        lines.append(f"{axis:>6} | " + " | ".join(f"{lab:>24}" for lab in labels))
        for k, row in enumerate(results[axis][labels[0]]):
            cells = [f"{results[axis][lab][k]['nav_ideal_error']:.4f} @ "
                     f"{results[axis][lab][k]['broadcast_rate']:5.2f}/s" for lab in labels]
            lines.append(f"{row[axis]:>6g} | " + " | ".join(f"{c:>24}" for c in cells))
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> dict:
    """Train the two PPO policies, run :func:`study`, write the figure and JSON; the results."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=1_000_000, help="PPO agent-steps per policy")
    ap.add_argument("--episodes", type=int, default=50, help="held-out episodes per point")
    ap.add_argument("--seed", type=int, default=0, help="training seed")
    ap.add_argument("--out", default="results/channels", help="output folder (overwritten)")
    ap.add_argument("--tolerance-only", action="store_true",
                    help="only print the delay-tolerant trigger's table (seconds)")
    args = ap.parse_args(argv)
    print(tolerance_table())
    if args.tolerance_only:
        return {}

    from agents.sb3 import SB3Policy
    from train.evaluate import EVAL_SEED
    from train.ppo import PPOConfig, train

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    policies: dict = {name: name for name in TRIGGERS}
    for label, channel in (("PPO, trained ideal", None),
                           (f"PPO, trained {TRAIN_CHANNEL}", TRAIN_CHANNEL)):
        tag = "ideal" if channel is None else "channel"
        cfg = PPOConfig(total_timesteps=args.timesteps, seed=args.seed, channel=channel,
                        run_dir=str(out / f"ppo_{tag}"), overwrite=True, eval_every=10**12,
                        checkpoint_every=10**12, progress_bar=False)
        run = train(cfg)
        policy = SB3Policy.load(run / "model.zip")
        policy.name = label
        policies[label] = policy
    t_train = time.perf_counter() - t0
    results = study(policies, args.episodes, EVAL_SEED)
    figure(results, out / "channels.png")
    atomic_write_text(out / "channels.json", json.dumps(
        {"results": results, "train_channel": TRAIN_CHANNEL, "timesteps": args.timesteps,
         "episodes": args.episodes, "train_seconds": t_train,
         "total_seconds": time.perf_counter() - t0}, indent=2))  # fmt: skip
    print(format_table(results))
    print(f"written {out / 'channels.png'} and channels.json in {time.perf_counter() - t0:.0f} s")
    return results


if __name__ == "__main__":
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    main()
