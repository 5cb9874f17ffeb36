"""Return of the constant-threshold event trigger against epsilon, at the env's reward weights.

``python -m train.reward_curve [--episodes K] [--seed S] [--comm-cost C] [--error-weight W]``
prints, for a log-spaced grid of thresholds, the mean episode return of every agent using the
same constant epsilon in threshold mode, with the broadcast rate and the navigator-ideal error.
The default reward weights are chosen so that the best constant epsilon lies well inside
[eps_min, eps_max].
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from navenv.ncs_v0 import batched_env


def curve(eps_grid, *, episodes: int = 32, seed: int = 10_000, **env_kwargs) -> list[dict]:
    """Mean return, broadcast rate and error of constant-epsilon policies (batched)."""
    core = batched_env(num_envs=episodes, **env_kwargs)
    rows = []
    for eps in eps_grid:
        _, info = core.reset(seed=seed)
        action = np.full((episodes, core.N, 1), core.action_from_eps(eps))
        ret = np.zeros(episodes)
        err = np.zeros(episodes)
        done = np.zeros(episodes, dtype=bool)
        bc = info["broadcasts_total"].sum(axis=1).astype(float)
        steps = 0
        while not done.all():
            _, rew, term, trunc, info = core.step(action)
            live = ~done
            ret[live] += rew[live, 0]
            err[live] += info["nav_ideal_error"][live, 0]
            bc[live] += info["broadcasts"][live].sum(axis=1)
            done |= term[:, 0] | trunc[:, 0]
            steps += 1
        horizon = core.cfg.horizon
        rows.append({
            "eps": float(eps),
            "action": float(core.action_from_eps(eps)),
            "return_mean": float(ret.mean()),
            "broadcast_rate": float(bc.mean() / core.N / horizon),
            "nav_ideal_error_mean": float(err.mean() / steps),
        })  # fmt: skip
    return rows


def main(argv=None) -> list[dict]:
    """Print the constant-eps curve of the CLI arguments and the best eps; the rows."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=32)
    ap.add_argument("--seed", type=int, default=10_000)
    ap.add_argument("--comm-cost", type=float, default=None)
    ap.add_argument("--error-weight", type=float, default=None)
    ap.add_argument("--json", default=None, help="write the rows to this file")
    args = ap.parse_args(argv)
    kw = {}
    if args.comm_cost is not None:
        kw["comm_cost"] = args.comm_cost
    if args.error_weight is not None:
        kw["error_weight"] = args.error_weight
    rows = curve(np.geomspace(0.01, 2.0, 12), episodes=args.episodes, seed=args.seed, **kw)
    print(f"{'eps':>8} {'return':>10} {'bcast/agent/s':>14} {'nav-ideal err':>14}")
    for r in rows:
        print(f"{r['eps']:8.4f} {r['return_mean']:10.3f} {r['broadcast_rate']:14.3f} "
              f"{r['nav_ideal_error_mean']:14.4f}")
    best = max(rows, key=lambda r: r["return_mean"])
    print(f"best constant eps: {best['eps']:.4f} (return {best['return_mean']:.3f})")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)
    return rows


if __name__ == "__main__":
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    main()
