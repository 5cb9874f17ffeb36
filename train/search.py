"""The lowest error at every broadcast rate: a search over one family's parameters.

The rate axis is cut into bins (ratio ``BIN_RATIO``, finer below ``FINE_BELOW``); each bin keeps
the best point (lowest mean error on the training episodes) whose mean rate falls in it. A round
perturbs every bin's best point (Gaussian steps in the unit coordinates of
:class:`train.families.Space`, the step shrinking with the round number), and moves the scale
parameter of the nearest bin's best point towards each empty bin; all of a round's points are
evaluated in one batch. The budget is a number of rounds, and the step schedule depends only on
the round index, so the first R rounds of a run with budget 2R are a run with budget R: doubling
the budget is a nested experiment
(:func:`search` returns the snapshot after each requested round), and a search can go on from
where it stopped (``resume``), point for point as the longer run.

This is an evolution strategy per rate bin, seeded by a scrambled Sobol sample of the box and by
given points (the old one-parameter grids). A library multi-objective sampler (Optuna's NSGA-II
or TPE) was measured against it at the same budget: ``benchmarks/tuning_search.py``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["BIN_RATIO", "RACE_SLACK", "RATE_RANGE", "Point", "Race", "RateBins", "envelope_at",
           "front", "interpolate", "search", "thin"]

#: Rates the front must cover densely (broadcasts per agent per second).
RATE_RANGE = (0.5, 10.0)
#: Ratio of adjacent bin edges of the search (the front is built from every evaluated point, so
#: its density does not depend on the bins).
BIN_RATIO = 1.1
#: Bins extend a little beyond RATE_RANGE so that its ends are interpolated, not extrapolated.
_BIN_SPAN = (0.42, 12.0)
#: Below this rate the bins are finer (ratio FINE_RATIO): there the envelope falls steeply as
#: communication vanishes (paper scenario: log-log slope about -3 over 0.5-0.8 /s against about
#: -1.2 over 1.2-5 /s), so a 1.1 bin spans some 30 % of error and one best point per bin leaves
#: the interpolated envelope at the low end to chance; 1.04 spans about what 1.1 spans at slope -1.
FINE_BELOW = 0.8
FINE_RATIO = 1.04
#: Children per round of a bin of ratio BIN_RATIO (a finer bin gets proportionally fewer).
CHILDREN_PER_BIN = 2
#: The round number of the given starting points (the old grids): they are kept apart.
INIT_ROUND = -1
#: Points whose rate on a few screening episodes lies outside this range are not evaluated on
#: all of them (a point broadcasting 50 times a second costs 20 of an ordinary one).
SCREEN_RANGE = (0.3, 16.0)
#: How far above the envelope on the first episodes a raced child may lie and still go on.
RACE_SLACK = 0.15


@dataclass
class Point:
    """One evaluated parameter point of a family (means over the training episodes)."""

    label: str  # the space (family@mode, /degree for per-class parameters)
    u: np.ndarray  # unit coordinates
    params: np.ndarray  # (N, k)
    rate: float
    error: float
    ret: float
    round: int = 0
    #: Rate and error on the race's first episodes (:class:`Race`; NaN without one).
    head_rate: float = math.nan
    head_error: float = math.nan

    def to_json(self) -> dict:
        """The point as a JSON-ready dict (its space label, params, metrics and round)."""
        return {"space": self.label, "params": self.params.tolist(), "rate": self.rate,
                "error": self.error, "return": self.ret, "round": self.round}  # fmt: skip


class RateBins:
    """The best point per rate bin."""

    def __init__(self, span=_BIN_SPAN, ratio: float = BIN_RATIO,
                 fine: tuple[float, float] | None = None) -> None:
        """Bins of ``ratio`` over ``span``; ``fine=(below, fine_ratio)`` makes the bins under
        ``below`` finer (from ``below`` down, so the coarse bins keep their edges)."""
        lo, hi = span
        cut = lo if fine is None else min(max(fine[0], lo), hi)
        n = math.ceil(math.log(hi / cut) / math.log(ratio))
        edges = cut * ratio ** np.arange(n + 1)
        if cut > lo:
            m = math.ceil(math.log(cut / lo) / math.log(fine[1]))
            edges = np.concatenate([cut / fine[1] ** np.arange(m, 0, -1), edges])
        self.edges = edges
        self.best: list[Point | None] = [None] * (len(edges) - 1)

    def children(self, j: int) -> int:
        """Children per round of bin ``j``'s best point: 2 per BIN_RATIO of rate, at least 1, so
        that finer bins keep more best points without more children per unit of log-rate."""
        width = math.log(self.edges[j + 1] / self.edges[j]) / math.log(BIN_RATIO)
        return max(1, round(CHILDREN_PER_BIN * width))

    def index(self, rate: float) -> int:
        """The bin of ``rate`` (-1 outside the bins)."""
        if not (rate >= self.edges[0] and rate < self.edges[-1]):
            return -1
        return int(np.searchsorted(self.edges, rate, side="right") - 1)

    def centre(self, j: int) -> float:
        """The geometric centre of bin ``j``."""
        return float(math.sqrt(self.edges[j] * self.edges[j + 1]))

    def add(self, p: Point) -> None:
        """Keep ``p`` as its bin's best when its error is finite and lower."""
        j = self.index(p.rate)
        if j >= 0 and np.isfinite(p.error) and (self.best[j] is None
                                                or p.error < self.best[j].error):  # fmt: skip
            self.best[j] = p

    def occupied(self) -> list[tuple[int, Point]]:
        """``(bin, best point)`` of every non-empty bin."""
        return [(j, p) for j, p in enumerate(self.best) if p is not None]


@dataclass(frozen=True)
class Race:
    """A round's children evaluated on the first episodes first, and on the others only when
    near the envelope: ``head(params)`` and ``tail(params)`` return :func:`search`'s metrics on
    the first K and on the remaining episodes of ``evaluate``'s (in that order), so a child
    that survives gets ``evaluate``'s numbers bit for bit. A child whose error on the first
    episodes is more than ``slack`` above the envelope of every point's numbers on them, at its
    rate there, is dropped (on the same episodes, so paired: ``benchmarks/tuning_search.py``'s
    ``race`` method measures what that loses)."""

    head: Callable[[np.ndarray], dict]
    tail: Callable[[np.ndarray], dict]
    episodes: int  # K, the head's
    slack: float = RACE_SLACK


@dataclass
class SearchResult:
    points: list[Point]
    snapshots: dict[int, list[Point]] = field(default_factory=dict)  # round -> bin-best points
    rounds: int = 0
    raced_out: int = 0  # children dropped after the race's first episodes
    #: The random generator's state after the last round, from which ``search(resume=...)``
    #: goes on exactly as an uninterrupted run would.
    rng_state: dict | None = None


def search(space, evaluate: Callable[[np.ndarray], dict], *, rounds: int, seed: int = 0,
           init: np.ndarray | None = None, n_sobol: int | None = None, snapshot_at=(),
           screen: Callable[[np.ndarray], np.ndarray] | None = None,
           window: tuple[float, float] = RATE_RANGE, race: Race | None = None,
           progress: Callable[[str], None] | None = None,
           resume: SearchResult | None = None) -> SearchResult:
    """Search ``space`` (a :class:`train.families.Space`) for ``rounds`` rounds.

    ``evaluate(params (P, N, k)) -> {"broadcast_rate": (P, K), "nav_ideal_error_mean": (P, K),
    "return_mean": (P, K)}``; ``init`` (M, dim) unit coordinates evaluated first with the
    Sobol sample. ``screen(params) -> rates (P,)`` on a few episodes, when given, drops points
    outside ``SCREEN_RANGE`` before the full evaluation. Only the bins that meet ``window`` get
    children and are steered into. ``race`` (:class:`Race`) evaluates the rounds' children on
    fewer episodes first. Deterministic for a given seed.

    ``resume``: a result of this search (the same space, evaluator, seed and options) after
    fewer rounds; the search goes on from its last round to ``rounds``, point for point as one
    run of ``rounds`` rounds (``init``, ``n_sobol`` and ``seed`` are then not used)."""
    from scipy.stats import qmc

    rng = np.random.default_rng(seed)
    dim = space.dim
    scale_dims = [s * len(space.family.dims) + space.family.scale for s in range(space.n_sets)]
    bins = RateBins(fine=(FINE_BELOW, FINE_RATIO))
    if resume is not None:
        if resume.rng_state is None:
            raise ValueError("resume: the result holds no generator state (a result of search(), "
                             "which records it, is needed)")  # fmt: skip
        points = list(resume.points)
        result = SearchResult(points, dict(resume.snapshots), resume.rounds, resume.raced_out)
        rng.bit_generator.state = resume.rng_state
        for p in points:
            bins.add(p)
    else:
        n0 = n_sobol if n_sobol is not None else 2 ** math.ceil(math.log2(max(8, 12 * dim)))
        start = (qmc.Sobol(d=dim, scramble=True, seed=rng).random(n0) if n0
                 else np.zeros((0, dim)))  # fmt: skip
        points = []
        result = SearchResult(points)

    def run(us: np.ndarray, r: int) -> None:
        params = space.decode(us)
        if screen is not None and len(us):
            rate0 = screen(params)
            keep = (rate0 >= SCREEN_RANGE[0]) & (rate0 <= SCREEN_RANGE[1])
            us, params = us[keep], params[keep]
            if not len(us):
                return
        if race is None or r <= 0:
            m = evaluate(params)
            head = None if race is None else race.episodes
        else:
            m = race.head(params)
            keep = _near_envelope(points, m, race.slack)
            result.raced_out += int((~keep).sum())
            us, params, m = us[keep], params[keep], {k: v[keep] for k, v in m.items()}
            if not len(us):
                return
            rest = race.tail(params)
            head = race.episodes
            m = {k: np.concatenate([v, rest[k]], axis=1) for k, v in m.items()}
        rate = m["broadcast_rate"].mean(axis=1)
        err = m["nav_ideal_error_mean"].mean(axis=1)
        ret = m["return_mean"].mean(axis=1)
        for k in range(us.shape[0]):
            p = Point(space.label, us[k].copy(), params[k], float(rate[k]), float(err[k]),
                      float(ret[k]), r)  # fmt: skip
            if head is not None:
                p.head_rate = float(m["broadcast_rate"][k, :head].mean())
                p.head_error = float(m["nav_ideal_error_mean"][k, :head].mean())
            points.append(p)
            bins.add(p)

    if resume is None:
        if init is not None and len(init):
            run(np.asarray(init, dtype=np.float64).reshape(-1, dim), INIT_ROUND)
        run(start, 0)
    # Rate per unit of the scale coordinate, fitted on what was seen (log-rate against u).
    for r in range(result.rounds + 1, rounds + 1):
        occ = bins.occupied()
        if not occ:
            break
        step = max(0.02, 0.3 * 0.8 ** (r - 1))
        slope = _rate_slope(points, scale_dims)
        children = []
        lo_j = max(bins.index(window[0]), 0)
        hi_j = bins.index(window[1])
        hi_j = len(bins.best) - 1 if hi_j < 0 else hi_j
        occ = [(j, p) for j, p in occ if lo_j - 1 <= j <= hi_j + 1] or occ
        for j, parent in occ:
            for _ in range(bins.children(j)):
                children.append(np.clip(parent.u + step * rng.standard_normal(dim), 0.0, 1.0))
        filled = {j for j, _ in occ}
        for j in range(lo_j, hi_j + 1):
            if j in filled:
                continue
            # The nearest occupied bin's best point, its scale moved towards this bin's rate.
            _, parent = min(occ, key=lambda q: abs(q[0] - j))
            shift = math.log(bins.centre(j) / parent.rate) / slope
            u = parent.u.copy()
            u[scale_dims] += shift
            children.append(np.clip(u, 0.0, 1.0))
        run(np.array(children), r)
        result.rounds = r
        if r in snapshot_at:
            result.snapshots[r] = [p for _, p in bins.occupied()]
        if progress is not None:
            progress(f"{space.label}: round {r}/{rounds}, {len(points)} points, "
                     f"{len(bins.occupied())} rate bins filled")  # fmt: skip
    result.snapshots[result.rounds] = [p for _, p in bins.occupied()]
    result.rng_state = rng.bit_generator.state
    return result


def _near_envelope(points: list[Point], m: dict, slack: float) -> np.ndarray:
    """Which of the batch (metrics ``m`` on the race's first episodes) lie within ``slack`` of
    the polyline, in log-rate, through the non-dominated points' numbers on those episodes
    (not their convex hull, which lies lower: a child that lifts a non-convex stretch of the
    bins is kept). Outside the points' rates everything is kept."""
    rate = m["broadcast_rate"].mean(axis=1)
    err = m["nav_ideal_error_mean"].mean(axis=1)
    ref = sorted((p.head_rate, p.head_error) for p in points
                 if p.head_rate > 0 and np.isfinite(p.head_error))  # fmt: skip
    xs, ys = [], []
    for r, e in ref:
        if not ys or e < ys[-1]:
            xs.append(math.log(r))
            ys.append(e)
    keep = np.ones(len(rate), dtype=bool)
    if len(xs) < 2:
        return keep
    x = np.log(np.maximum(rate, 1e-300))
    inside = (x >= xs[0]) & (x <= xs[-1]) & np.isfinite(err)
    line = np.interp(x, xs, ys)
    keep[inside] = err[inside] <= (1.0 + slack) * line[inside]
    return keep


def _rate_slope(points: list[Point], scale_dims: list[int]) -> float:
    """d log(rate) / d u along the scale coordinate(s), fitted by least squares (negative: a
    higher threshold broadcasts less); -1 when the data say nothing."""
    if len(points) < 4:
        return -1.0
    u = np.array([np.mean(p.u[scale_dims]) for p in points])
    lr = np.log(np.maximum([p.rate for p in points], 1e-12))
    if np.ptp(u) <= 0:
        return -1.0
    slope = float(np.polyfit(u, lr, 1)[0])
    return slope if slope < -1e-3 else -1.0


def front(points: list[Point], *, max_gap: float = 1.09, span=RATE_RANGE) -> list[Point]:
    """The lower envelope's points: the non-dominated points (no other point has a rate and an
    error both no larger, one smaller), sorted by rate, and where two of them inside ``span``
    are more than ``max_gap`` apart in rate, the best point of each stretch between them (so
    that interpolation never bridges a wide gap)."""
    pts = sorted((p for p in points if np.isfinite(p.error) and p.rate > 0),
                 key=lambda p: (p.rate, p.error))  # fmt: skip
    nd: list[Point] = []
    for p in pts:
        if not nd or p.error < nd[-1].error:
            nd.append(p)
    out: list[Point] = []
    for a, b in zip(nd, [*nd[1:], None][: len(nd)], strict=True):
        out.append(a)
        if b is None or b.rate / a.rate <= max_gap or b.rate < span[0] or a.rate > span[1]:
            continue
        # Fill the gap with stretches of ratio <= sqrt(max_gap).
        lo = a.rate
        while lo * max_gap < b.rate:
            hi = lo * math.sqrt(max_gap)
            inside = [p for p in pts if lo < p.rate <= hi]
            if inside:
                best = min(inside, key=lambda p: p.error)
                out.append(best)
                lo = best.rate
            else:
                lo = hi
    return sorted(out, key=lambda p: p.rate)


def thin(points: list[Point], *, min_ratio: float = 1.04, tol: float = 0.0) -> list[Point]:
    """Front points (sorted by rate) without the ones that lie within ``min_ratio`` in rate of
    the last kept point and on or above the interpolation of the kept neighbours (``tol`` > 0
    also drops those less than ``tol`` below it): with ``tol = 0`` the envelope is nowhere
    raised, with fewer points to re-evaluate."""
    if len(points) <= 2:
        return list(points)
    kept = [points[0]]
    for k in range(1, len(points) - 1):
        p, nxt = points[k], points[k + 1]
        if p.rate >= kept[-1].rate * min_ratio:
            kept.append(p)
            continue
        a = kept[-1]
        w = math.log(p.rate / a.rate) / math.log(nxt.rate / a.rate) if nxt.rate > a.rate else 0
        line = a.error + w * (nxt.error - a.error)
        if p.error < line * (1.0 - tol):
            kept.append(p)
    kept.append(points[-1])
    return kept


def lower_hull(log_rates, errors) -> list[int]:
    """Indices of the lower convex hull of the points (``log_rates`` increasing): the envelope
    joins those by chords. A point above the chord of its neighbours (a dominated gap filler,
    or noise) is never part of it, so the envelope is at or below the polyline through any of
    the points, the one-parameter slices included."""
    hull: list[int] = []
    for k, (x, y) in enumerate(zip(log_rates, errors, strict=True)):
        while len(hull) >= 2:
            i, j = hull[-2], hull[-1]
            # j lies on or above the chord i -> k: drop it (cross product >= 0).
            if (log_rates[j] - log_rates[i]) * (y - errors[i]) \
                    <= (errors[j] - errors[i]) * (x - log_rates[i]):
                hull.pop()
            else:
                break
        if hull and x == log_rates[hull[-1]]:
            if y >= errors[hull[-1]]:
                continue
            hull.pop()
        hull.append(k)
    return hull


def interpolate(points: list[Point], rate: float) -> float:
    """The envelope of ``points`` (sorted by rate) at ``rate``: their lower convex hull in
    (log-rate, error), chords between its vertices; NaN outside the points' rates."""
    return float(envelope_at(points, [rate])[0])


def envelope_at(points: list[Point], rates) -> np.ndarray:
    """:func:`interpolate` at each of ``rates``, the hull built once."""
    out = np.full(len(rates), math.nan)
    if not len(points):
        return out
    pr = np.array([p.rate for p in points])
    errs = np.array([p.error for p in points])
    x = np.log(pr)
    h = lower_hull(x, errs)
    for k, r in enumerate(rates):
        if pr[0] <= r <= pr[-1]:
            out[k] = np.interp(math.log(r), x[h], errs[h])
    return out


def gaps(points: list[Point], span=RATE_RANGE) -> list[tuple[float, float]]:
    """Pairs of adjacent front rates inside ``span`` more than 10 % apart."""
    rates = [p.rate for p in points]
    out = []
    for a, b in itertools.pairwise(rates):
        if b > span[0] and a < span[1] and b / a > 1.10:
            out.append((a, b))
    if rates and (rates[0] > span[0] or rates[-1] < span[1]):
        out.append((rates[0], rates[-1]))
    return out
