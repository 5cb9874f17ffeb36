"""``python -m benchmarks.validation_cuts --points PATH``: what cutting ``train.tune``'s
validation would lose.

``train.tune`` re-evaluates its candidates (``train.tune._candidates``) on 200 further
training episodes and builds the fronts from those numbers. This takes the points of a tuning
run (``python -m train.tune --points PATH``), evaluates the same candidates on the same
validation episodes once, per episode, and measures two ways to do less work against that
reference:

``race K slack``   every candidate on the first K validation episodes, the rest only for those
                   within ``slack`` of their own space's envelope on them
                   (``train.search._near_envelope``, the search's race); the old grids' points
                   of the shared spaces always go on, as they are always validated
``degree init``    the per-degree spaces' starting points (the shared front re-encoded, always
                   validated today) kept only where they qualify like any other point

For each: the share of candidates dropped, the share of the validation's episodes saved, and
how far the validated envelope (``train.search.envelope_at`` of the thinned front, 64 rates
over [0.5, 10] /s) and each space's own front rise against the reference (0: nothing lost).
"""

from __future__ import annotations

import argparse
import copy
import json

import numpy as np

from train import tune as TU
from train.process_map import ProcessMap
from train.search import INIT_ROUND, RATE_RANGE, Point, _near_envelope, envelope_at, front, thin

RATES = np.geomspace(*RATE_RANGE, 64)
METRICS = ("broadcast_rate", "nav_ideal_error_mean", "return_mean")


def load_points(path) -> list[Point]:
    """The points of a ``train.tune --points`` file."""
    out = []
    with open(path) as f:
        for line in f:
            e = json.loads(line)
            out.append(Point(e["space"], np.zeros(0), np.asarray(e["params"]), e["rate"],
                             e["error"], e["return"], e["round"]))  # fmt: skip
    return out


def per_episode(cands: list[Point], seeds, workers: int) -> list[dict]:
    """Each candidate's per-episode metrics on ``seeds`` (one job per space)."""
    groups: dict[str, list[int]] = {}
    for k, p in enumerate(cands):
        groups.setdefault(p.label, []).append(k)
    labels = sorted(groups)
    jobs = [({"scenario": "paper"}, [cands[k] for k in groups[lab]], list(seeds), 1)
            for lab in labels]  # fmt: skip
    out: list[dict] = [{}] * len(cands)
    with ProcessMap(workers, cost=TU.job_cost) as mapper:
        for lab, m in zip(labels, mapper(TU._episode_metrics, jobs), strict=True):
            for j, k in enumerate(groups[lab]):
                out[k] = {name: m[name][j] for name in METRICS}
    return out


def _mean_point(p: Point, m: dict, K: int | None = None) -> Point:
    sl = slice(None) if K is None else slice(0, K)
    return Point(p.label, p.u, p.params, *(float(m[name][sl].mean()) for name in METRICS),
                 p.round)  # fmt: skip


def rises(kept: list[Point], reference: list[Point]) -> dict:
    """How far the envelope of ``kept`` (validated points) and each space's front lie above
    those of ``reference`` (fractions; the largest over RATES)."""
    ref = envelope_at(thin(front(reference)), RATES)
    env = envelope_at(thin(front(kept)), RATES)
    fam = 0.0
    for lab in {p.label for p in reference}:
        a = envelope_at(front([p for p in kept if p.label == lab]), RATES)
        b = envelope_at(front([p for p in reference if p.label == lab]), RATES)
        ok = np.isfinite(a) & np.isfinite(b)
        if ok.any():
            fam = max(fam, float(np.max(a[ok] / b[ok] - 1.0)))
    return {"envelope_rise": float(np.nanmax(env / ref - 1.0)), "family_rise": fam}


def race_keep(cands: list[Point], metrics: list[dict], K: int, slack: float) -> np.ndarray:
    """Which candidates go on after the first K episodes (per-space race)."""
    keep = np.ones(len(cands), dtype=bool)
    for lab in {p.label for p in cands}:
        idx = [k for k, p in enumerate(cands) if p.label == lab]
        heads = []
        for k in idx:
            h = _mean_point(cands[k], metrics[k], K)
            h.head_rate, h.head_error = h.rate, h.error
            heads.append(h)
        m = {"broadcast_rate": np.array([[h.rate] for h in heads]),
             "nav_ideal_error_mean": np.array([[h.error] for h in heads])}  # fmt: skip
        near = _near_envelope(heads, m, slack)
        for k, n in zip(idx, near, strict=True):
            p = cands[k]
            keep[k] = n or (p.round == INIT_ROUND and not p.label.endswith("/degree"))
    return keep


def analyse(points: list[Point], cands: list[Point], metrics: list[dict]) -> list[dict]:
    """The rows of the module docstring's measurements."""
    valid = [_mean_point(p, m) for p, m in zip(cands, metrics, strict=True)]
    episodes = len(next(iter(metrics[0].values())))
    rows = []
    for K in (25, 50, 100):
        for slack in (0.05, 0.1, 0.15, 0.25):
            keep = race_keep(cands, metrics, K, slack)
            dropped = 1.0 - float(keep.mean())
            rows.append({"cut": f"race {K} {slack}", "dropped": dropped,
                         "work_saved": dropped * (1.0 - K / episodes),
                         **rises([v for v, k in zip(valid, keep, strict=True) if k], valid)})
    # The per-degree spaces' starting points not forced: their round moved off INIT_ROUND.
    moved = [copy.copy(p) for p in points]
    for p in moved:
        if p.label.endswith("/degree") and p.round == INIT_ROUND:
            p.round = INIT_ROUND - 1
    key = {(p.label, p.params.tobytes()): v for p, v in zip(cands, valid, strict=True)}
    kept = [key[(p.label, p.params.tobytes())] for p in TU._candidates(moved)]
    dropped = 1.0 - len(kept) / len(cands)
    rows.append({"cut": "degree init", "dropped": dropped, "work_saved": dropped,
                 **rises(kept, valid)})
    return rows


def main(argv=None) -> list[dict]:
    """Run the measurements of the module docstring and print their table."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.validation_cuts",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", required=True,
                    help="a paper-scenario run's points (python -m train.tune --points PATH)")
    ap.add_argument("--episodes", type=int, default=48,
                    help="that run's training episodes per point (48)")
    ap.add_argument("--validation-episodes", type=int, default=TU.VALIDATION_EPISODES)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", help="write the rows here")
    args = ap.parse_args(argv)
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    points = load_points(args.points)
    cands = TU._candidates(points)
    first = TU.TUNE_SEED + args.episodes
    metrics = per_episode(cands, range(first, first + args.validation_episodes), args.workers)
    rows = analyse(points, cands, metrics)
    print(f"{len(cands)} candidates x {args.validation_episodes} validation episodes")
    print(f"{'cut':<18}{'dropped':>9}{'saved':>9}{'envelope':>10}{'family':>9}")
    for r in rows:
        print(f"{r['cut']:<18}{r['dropped']:>9.1%}{r['work_saved']:>9.1%}"
              f"{r['envelope_rise']:>10.2%}{r['family_rise']:>9.2%}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return rows


if __name__ == "__main__":
    main()
