"""``python -m train.priced_base``: a price-indexed threshold rule (``agents.priced``) from a
tuned front file, the base of a price-conditioned residual ES.

At each of ``--anchors`` log-spaced prices of ``--price-range`` it picks the front's
threshold-mode point (every family's own front and the tuned envelope's threshold points, the
per-degree ones included) with the best *training* return at that price, and prints the
``priced:`` policy name. An episode's return at price ``c`` is ``-(c (rate H - 1) + w (H / dp)
error)`` (``train.planner``), so the best point at ``c`` minimises ``error + c dp / w * rate``.
Held-out episodes are not read.

With ``--native`` the anchors are the front's ``combined@native`` points instead (one family,
so that the env runs one trigger whose parameters each copy interpolates at its price), the
base of ``train.es --native`` (``agents.torch_policy.NativeResidual``). ``--native-family``
(repeatable) picks other native families: with ``--native-family combined --native-family
dynamic`` each anchor takes the best point of either, so the base changes trigger kind with the
price (``agents.torch_policy.KindBands``: ``train.es`` then runs one core per kind).

    python -m train.es --base "$(python -m train.priced_base --price-range 0.02 20)" \\
        --env-kwargs '{"observe_age": true, "comm_cost": [0.02, 20], "observe_comm_cost": true}' \\
        --fitness episode-rank ...
"""

from __future__ import annotations

import argparse

import numpy as np

from train.families import FAMILIES, policy_name
from train.front import default_front_path, load_front

__all__ = ["best_at", "main", "priced_name", "threshold_points"]


def threshold_points(front: dict, mode: str = "threshold", family: str = "") -> list[dict]:
    """The front file's points held at decision instants (``mode="threshold"``) or run
    natively (``"native"``), of every family or of ``family`` only: ``{"policy", "rate",
    "error"}`` (training numbers), without ``@MODE`` in the names; one entry per name."""
    out = {}
    tail = f"@{mode}"
    for key, pts in front["families"].items():
        space = key.split("/")[0]  # "combined@threshold/degree": one set per degree class
        if space.endswith(tail) and family in ("", space.split("@")[0]):
            for p in pts:
                name = policy_name(FAMILIES[space], np.asarray(p["params"]))
                out[name] = (p["rate"], p["error"])
    for e in front["curves"]["tuned"]:
        if e["policy"].endswith(tail) and family in ("", e["policy"].split(":")[0]):
            out[e["policy"]] = (e["train"]["rate"], e["train"]["error"])
    return [{"policy": k.removesuffix(tail), "rate": r, "error": err}
            for k, (r, err) in out.items()]  # fmt: skip


def best_at(points: list[dict], price: float, decision_period: float,
            error_weight: float) -> dict:  # fmt: skip
    """The point with the best training return at ``price``."""
    lam = price * decision_period / error_weight
    return min(points, key=lambda p: p["error"] + lam * p["rate"])


def priced_name(front: dict, prices, decision_period: float, error_weight: float, *,
                native: bool = False, families=("combined",)) -> str:  # fmt: skip
    """The ``priced:`` name of the best point at each price (``native``: of the native points
    of ``families``); an anchor whose neighbours on both sides hold its rule is dropped (it
    changes nothing)."""
    points = ([p for f in families for p in threshold_points(front, "native", f)] if native
              else threshold_points(front))  # fmt: skip
    if not points:
        raise ValueError("the front file has no " + (
            "/".join(f"{f}@native" for f in families) if native else "threshold-mode")
            + " point")  # fmt: skip
    prices = sorted(float(c) for c in prices)
    rules = [best_at(points, c, decision_period, error_weight)["policy"] for c in prices]
    keep = [k for k in range(len(rules))
            if not (0 < k < len(rules) - 1 and rules[k - 1] == rules[k] == rules[k + 1])]
    return "priced:" + ";".join(f"{prices[k]:.6g}={rules[k]}" for k in keep)


def main(argv=None) -> str:
    """The command line: print (and return) the ``priced:`` name."""
    from navenv.env_core import NCSCore

    ap = argparse.ArgumentParser(prog="python -m train.priced_base",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--front", help="front file (default: the shipped one of the scenario)")
    ap.add_argument("--price-range", type=float, nargs=2, default=(0.02, 20.0),
                    metavar=("LO", "HI"))
    ap.add_argument("--anchors", type=int, default=9, help="log-spaced anchor prices (9)")
    ap.add_argument("--native", action="store_true",
                    help="anchors from the combined@native points (for train.es --native)")
    ap.add_argument("--native-family", action="append", choices=["event", "decaying", "state",
                                                                 "combined", "dynamic"],
                    help="with --native: the native families the anchors come from "
                         "(repeatable; default combined)")
    args = ap.parse_args(argv)
    lo, hi = args.price_range
    if not 0 < lo < hi or args.anchors < 1:
        ap.error("--price-range: need 0 < LO < HI; --anchors: 1 or more")
    if args.native_family and not args.native:
        ap.error("--native-family: only with --native")
    env_kwargs = {"scenario": args.scenario}
    front = load_front(args.front or default_front_path(env_kwargs), env_kwargs)
    cfg = NCSCore(1, **env_kwargs).cfg
    prices = np.geomspace(lo, hi, args.anchors) if args.anchors > 1 else [lo]
    name = priced_name(front, prices, cfg.decision_period, cfg.error_weight,
                       native=args.native,
                       families=args.native_family or ("combined",))  # fmt: skip
    print(name)
    return name


if __name__ == "__main__":
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    main()
