"""``python -m train.compare_fronts OLD NEW``: how far one front's envelope lies below another's.

A rebuilt front is judged against the one it replaces: how much it lowered the bar, and where.
The doubling test of ``train.tune --check-convergence`` measures one run's tail; two runs (a
restart, another box, another warm start) on the same validation episodes measure its spread,
which near 0.6 /s was larger (docs/baselines.md, "The shipped front").

Both envelopes are the lower convex hulls of the files' tuned curves (``train.search.interpolate``),
compared at 64 log-spaced rates over ``RATE_RANGE``, on the validation numbers (``--numbers train``,
the same training episodes for files of the same ``--seed``) or the held-out ones.

``--fresh-episodes K`` measures both tuned curves again on K further training episodes, after
NEW's validation episodes (``--fresh-seed``): neither curve was chosen on them, so a lower
envelope there is not the luck of a larger choice, and each rate gets a 95 % interval over
resamples of those episodes (``train.tune.fresh_convergence``). For OLD the default run and NEW
the same run at twice the budget (``train.tune --check-convergence``'s two halves) it is that
check's test.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from train.files import atomic_write_text, json_default
from train.search import RATE_RANGE, Point
from train.tune import TABLE_RATES, convergence, fresh_convergence, serial_map

__all__ = ["envelope_points", "main", "relative_change"]


def envelope_points(data: dict, numbers: str = "train") -> list[Point]:
    """The tuned curve of a front file as points (rate, error) on ``numbers`` (train|heldout),
    with their parameters."""
    pts = []
    for e in data["curves"]["tuned"]:
        if numbers == "train":
            rate, err = e["train"]["rate"], e["train"]["error"]
        else:
            rate, err = e["heldout"]["broadcast_rate"], e["heldout"]["nav_ideal_error_mean"]
        pts.append(Point(e["space"], None, np.asarray(e["params"]), rate, err, 0.0))
    return sorted(pts, key=lambda p: p.rate)


def fresh_change(old: dict, new: dict, episodes: int, seed: int | None = None, *,
                 threads: int = 1, mapper=serial_map) -> dict:
    """``train.tune.fresh_convergence`` of the two files' tuned curves (``old`` as the half) on
    ``episodes`` training episodes from ``seed`` (default: after ``new``'s validation episodes)."""
    if seed is None:
        seed = new["training"]["validation_seeds"][1]
    if old["key"] != new["key"]:
        raise ValueError("the two front files belong to different env configurations: "
                         f"{old['key']} and {new['key']}")  # fmt: skip
    return fresh_convergence(new["env_kwargs"], envelope_points(old), envelope_points(new),
                             range(seed, seed + episodes), threads, mapper)  # fmt: skip


def relative_change(old: dict, new: dict, numbers: str = "train") -> list[dict]:
    """``new``'s envelope relative to ``old``'s (negative: lower), at 64 rates over RATE_RANGE."""
    table = convergence(envelope_points(old, numbers), envelope_points(new, numbers))["table"]
    return [{"rate": r["rate"], "old": r["half"], "new": r["full"], "change": 0.0 - r["lowering"]}
            for r in table]  # fmt: skip


def _format(rows: list[dict]) -> str:
    change = np.array([r["change"] for r in rows])
    rates = np.array([r["rate"] for r in rows])
    k, m = int(np.nanargmin(change)), int(np.nanargmax(change))
    lines = [f"lowest  {100 * change[k]:+.2f} % at {rates[k]:.3g} /s",
             f"highest {100 * change[m]:+.2f} % at {rates[m]:.3g} /s"]  # fmt: skip
    for r in TABLE_RATES:
        j = int(np.argmin(np.abs(np.log(rates / r))))
        lines.append(f"  {rates[j]:7.3g} /s  {rows[j]['old']:.4g} -> {rows[j]['new']:.4g}"
                     f"  ({100 * change[j]:+.2f} %)")  # fmt: skip
    return "\n".join(lines)


def main(argv=None) -> list[dict]:
    """The command line: prints the comparison, returns its 64 rows."""
    ap = argparse.ArgumentParser(prog="python -m train.compare_fronts", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("old", help="the front file compared against")
    ap.add_argument("new", help="the front file compared")
    ap.add_argument("--numbers", choices=("train", "heldout"), default="train",
                    help="validation (train, default) or held-out numbers")
    ap.add_argument("--fresh-episodes", type=int, metavar="K",
                    help="also measure both curves on K further training episodes, with 95 %% "
                    "intervals")
    ap.add_argument("--fresh-seed", type=int, default=None,
                    help="first seed of those (default: after NEW's validation episodes)")
    ap.add_argument("--workers", type=int, default=None,
                    help="processes for --fresh-episodes (default: this machine's CPUs)")
    ap.add_argument("--json", metavar="PATH", help="write the rows (and the fresh measure) here")
    args = ap.parse_args(argv)
    if args.fresh_episodes is not None and args.fresh_episodes < 1:
        ap.error(f"--fresh-episodes: needs 1 or more episodes, got {args.fresh_episodes}")
    with open(args.old) as fa, open(args.new) as fb:
        old, new = json.load(fa), json.load(fb)
    rows = relative_change(old, new, args.numbers)
    print(f"{args.new} against {args.old} ({args.numbers} numbers, "
          f"{RATE_RANGE[0]}-{RATE_RANGE[1]} /s):")
    print(_format(rows))
    if args.fresh_episodes:
        from train.process_map import ProcessMap
        from train.tune import convergence_line, job_cost

        with ProcessMap(args.workers, cost=job_cost) as mapper:
            c = fresh_change(old, new, args.fresh_episodes, args.fresh_seed, mapper=mapper)
        print(convergence_line(c))
        for row in c["table"]:
            lo, hi = row["ci95"]
            print(f"  {row['rate']:7.3g} /s  {row['half']:.4g} -> {row['full']:.4g}  "
                  f"lowered {100 * row['lowering']:+.2f} % [{100 * lo:+.1f}, {100 * hi:+.1f}]")
        out = {"rows": rows, "fresh": c}
    else:
        out = rows
    if args.json:
        atomic_write_text(args.json, json.dumps(out, indent=1, default=json_default) + "\n")
    return out


if __name__ == "__main__":
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    main()
