"""``python -m train.conditioned``: one price-conditioned policy against the tuned front.

A policy trained with ``comm_cost=(lo, hi)`` and ``observe_comm_cost`` (``train.es`` or
``train.mappo --comm-cost-range``) sets its own rate from the price it observes. This command
judges it across the front (issue 16's second target):

1. **Prices, on training episodes.** For each target rate it finds the price at which the
   policy broadcasts at that rate: a log-spaced scan of ``--price-range``, then secant steps in
   (log price, log rate), all on ``--calibration-episodes`` episodes from ``CALIBRATION_SEED``
   (training seeds; the held-out ones are never looked at to choose a price).
2. **Held-out comparison.** At each chosen price, the policy on ``--episodes`` held-out
   episodes against the tuned envelope at its own rate, paired per episode. The front's points
   are run once: their rates and errors do not depend on the price, and their returns at price
   ``c`` follow exactly from the ones at the env's price (below), so every price shares them.

A price meets the target when the held-out rate is within ``--tolerance`` of the target rate
and the paired difference's 95 % interval lies below 0.

Returns at another price: an episode's return is ``-sum_k (c b_k + w e_k)``, with ``b_k`` the
mean broadcasts per agent in step ``k`` (the ``N`` broadcasts at t = 0 are not in a step), so
``R(c) = R(c0) - (c - c0) (broadcasts - N) / N`` for the same episode and actions (an analytic
rule's actions do not read the price).
"""

from __future__ import annotations

import argparse
import json
import math
import warnings

import numpy as np

from train.evaluate import (EVAL_SEED, add_env_arguments, envelope, env_kwargs_from_args,
                            evaluate, mean_ci)  # fmt: skip
from train.files import atomic_write_text, json_default

__all__ = ["CALIBRATION_SEED", "calibrate", "main", "price_returns"]

#: Episodes that choose the prices (training seeds, disjoint from ES's, tune's and the held-out).
CALIBRATION_SEED = 950_000
DEFAULT_RATES = (0.8, 1.2, 2.0, 5.0)


def _rate(policy: str, price: float, episodes: int, threads: int, env_kwargs: dict) -> float:
    r = evaluate([policy], episodes, CALIBRATION_SEED, threads=threads, comm_cost=price,
                 **env_kwargs)  # fmt: skip
    return float(r[policy]["broadcast_rate"])


def calibrate(policy: str, rates, *, price_range=(0.05, 4.0), scan: int = 7, steps: int = 3,
              episodes: int = 48, threads: int = 1, env_kwargs=None, log=print) -> dict:
    """Target rate -> ``{"price", "train_rate"}``: the price at which ``policy`` broadcasts at
    the target rate on the calibration episodes (rate assumed to fall with the price)."""
    env_kwargs = env_kwargs or {}
    lo, hi = price_range
    if not 0 < lo < hi:
        raise ValueError(f"--price-range: need 0 < LO < HI, got {price_range}")
    seen = {}
    for c in np.geomspace(lo, hi, scan):
        seen[float(c)] = _rate(policy, float(c), episodes, threads, env_kwargs)
        log(f"conditioned: price {c:.4g} -> rate {seen[float(c)]:.4g} (calibration)")
    out = {}
    for target in rates:
        t = math.log(target)
        for _ in range(steps):
            pts = sorted(seen.items())
            lp = np.log([p for p, _ in pts])
            lr = np.log([r for _, r in pts])
            # The adjacent prices whose rates bracket the target (the end pair otherwise:
            # extrapolation), rates falling with the price.
            above = np.flatnonzero(lr >= t)
            k = int(min(max(above[-1] if above.size else 0, 0), len(pts) - 2))
            if lr[k] == lr[k + 1]:
                break
            guess = lp[k] + (t - lr[k]) * (lp[k + 1] - lp[k]) / (lr[k + 1] - lr[k])
            price = float(np.exp(np.clip(guess, math.log(lo) - 1, math.log(hi) + 1)))
            if price in seen or abs(min(lr, key=lambda v: abs(v - t)) - t) < 0.01:
                break
            seen[price] = _rate(policy, price, episodes, threads, env_kwargs)
            log(f"conditioned: price {price:.4g} -> rate {seen[price]:.4g} (target {target})")
        best = min(seen.items(), key=lambda kv: abs(math.log(kv[1] / target)))
        out[float(target)] = {"price": best[0], "train_rate": best[1]}
    return out


def price_returns(result: dict, price: float, base_price: float, N: int) -> np.ndarray:
    """Per-episode returns of an analytic rule's ``result`` (run at ``base_price``) at
    ``price`` (module docstring)."""
    pe = result["per_episode"]
    steps = (np.asarray(pe["broadcasts"], dtype=np.float64) - N) / N
    return np.asarray(pe["return_mean"], dtype=np.float64) - (price - base_price) * steps


def compare(policy: str, prices: dict, *, episodes: int = 200, threads: int = 1,
            env_kwargs=None, front=None, tolerance: float = 0.15, plot=None) -> dict:
    """The held-out comparison at each calibrated price (module docstring); ``plot``: a PNG
    path for the Pareto plot of the front's curves with the policy's points at those prices."""
    from navenv.env_core import NCSCore
    from train.evaluate import LEARNED_FAMILIES
    from train.front import default_front_path, front_policies, load_front

    env_kwargs = env_kwargs or {}
    plain = {k: v for k, v in env_kwargs.items() if k not in ("observe_comm_cost",
                                                               "comm_cost")}  # fmt: skip
    data = load_front(front or default_front_path(plain), plain)
    names = front_policies(data)
    flat = list(dict.fromkeys(n for ns in names.values() for n in ns))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # held thresholds of front points may clip: expected
        fr = evaluate(flat, episodes, EVAL_SEED, threads=threads, **plain)
    env = envelope(fr, names)
    probe = NCSCore(1, **plain).cfg
    base_price, N = probe.comm_cost, probe.network.N
    rows = []
    for target, cal in prices.items():
        price = cal["price"]
        lr = evaluate([policy], episodes, EVAL_SEED, threads=threads, comm_cost=price,
                      **env_kwargs)[policy]  # fmt: skip
        diff = env.paired_difference(lr)
        own = np.asarray(lr["per_episode"]["return_mean"], dtype=np.float64)
        analytic = {n: price_returns(r, price, base_price, N) for n, r in fr.items()
                    if r["family"] not in LEARNED_FAMILIES}  # fmt: skip
        best = max(analytic, key=lambda n: analytic[n].mean())
        ret_d, ret_ci = mean_ci(own - analytic[best])
        rate = float(lr["broadcast_rate"])
        in_band = abs(rate / target - 1) <= tolerance
        met = in_band and diff.get("mean") is not None and diff["ci95"][1] < 0
        rows.append({"target_rate": target, "price": price, "train_rate": cal["train_rate"],
                     "rate": rate, "error": lr["nav_ideal_error_mean"],
                     "return": float(own.mean()), "envelope_difference": diff,
                     "best_analytic_return": {"policy": best, "return":
                                              float(analytic[best].mean()),
                                              "difference": ret_d, "ci95": ret_ci},
                     "rate_in_band": in_band, "met": bool(met)})  # fmt: skip
    if plot:
        from train.evaluate import pareto_plot

        mine = sorted((r["rate"], r["error"]) for r in rows)
        pareto_plot(fr, plot, env, extra=[(f"{policy} at the chosen prices",
                                           [a for a, _ in mine], [e for _, e in mine])])
    return {"policy": policy, "episodes": episodes, "tolerance": tolerance, "rows": rows,
            "met": all(r["met"] for r in rows)}


def format_rows(out: dict) -> str:
    head = ("| target rate | price | held-out rate | error | vs tuned envelope | return | vs best "
            "analytic return at that price | met |")
    lines = [head, "|" + "---|" * 8]
    for r in out["rows"]:
        d, b = r["envelope_difference"], r["best_analytic_return"]
        env = ("n/a" if d.get("mean") is None else
               f"{100 * d['relative']:+.1f} % [{100 * d['ci95'][0] / d['envelope_error']:+.1f}, "
               f"{100 * d['ci95'][1] / d['envelope_error']:+.1f}]")  # fmt: skip
        lines.append(f"| {r['target_rate']:g} | {r['price']:.4g} | {r['rate']:.3f}"
                     f"{'' if r['rate_in_band'] else ' (out of band)'} | {r['error']:.5f} | "
                     f"{env} | {r['return']:.2f} | {b['difference']:+.2f} [{b['ci95'][0]:+.2f}, "
                     f"{b['ci95'][1]:+.2f}] | {'yes' if r['met'] else 'no'} |")  # fmt: skip
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m train.conditioned",
                                 description=__doc__.split("\n\n")[0])  # fmt: skip
    ap.add_argument("policy", help="a price-conditioned policy name, e.g. torch:RUN")
    ap.add_argument("--rates", type=float, nargs="+", default=list(DEFAULT_RATES),
                    help=f"target broadcast rates (/agent/s) {list(DEFAULT_RATES)}")
    ap.add_argument("--price-range", type=float, nargs=2, default=[0.05, 4.0],
                    metavar=("LO", "HI"), help="prices scanned for the calibration (0.05 4)")
    ap.add_argument("--calibration-episodes", type=int, default=48,
                    help="training episodes per calibration point (48)")
    ap.add_argument("--episodes", type=int, default=200, help="held-out episodes (200)")
    ap.add_argument("--tolerance", type=float, default=0.15,
                    help="relative band around each target rate (0.15)")
    ap.add_argument("--threads", type=int, default=1, help="integrator threads (1)")
    ap.add_argument("--front", help="front file (the shipped one for the configuration)")
    ap.add_argument("--json", metavar="PATH", help="write the results as JSON")
    ap.add_argument("--plot", metavar="PATH", help="write the Pareto plot (PNG): the front's "
                    "curves and the policy at each chosen price")
    add_env_arguments(ap)
    return ap


def main(argv=None) -> dict:
    """The command line: calibrate the prices, judge the policy at each, print the table."""
    args = build_parser().parse_args(argv)
    kw = env_kwargs_from_args(args)
    if args.comm_cost is not None:
        raise SystemExit("--comm-cost: this command chooses the prices itself (--price-range)")
    kw["observe_comm_cost"] = True
    prices = calibrate(args.policy, args.rates, price_range=tuple(args.price_range),
                       episodes=args.calibration_episodes, threads=args.threads,
                       env_kwargs=kw)  # fmt: skip
    out = compare(args.policy, prices, episodes=args.episodes, threads=args.threads,
                  env_kwargs=kw, front=args.front, tolerance=args.tolerance,
                  plot=args.plot)  # fmt: skip
    print(format_rows(out))
    print("target met at every price" if out["met"] else "target not met at every price")
    if args.json:
        atomic_write_text(args.json, json.dumps(out, indent=1, default=json_default))
    return out


if __name__ == "__main__":
    from navenv._warmup import command

    command(("batch",))  # the compile notice and a cold cache's compile side by side
    main()
