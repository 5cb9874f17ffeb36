"""``python -m train.tune``: every analytic trigger family tuned in all its parameters.

Every family of ``train.families.FAMILIES`` (event, periodic, centralized, decaying,
state-dependent, combined and dynamic triggers run natively, and the decaying, state-dependent
and combined thresholds held at decision instants) is searched on *training* episodes (seeds
``--seed`` .. ``--seed + --episodes - 1``, below ``train.evaluate.TRAIN_SEED_LIMIT``) by
``train.search``, with parameters shared by all agents, and then, for the family that forms the
envelope at ``--degree-rate`` (and the next two), with one parameter set per degree class, on
rates within a factor 1.5 of it. The spaces that hold the envelope of the first searches
somewhere over [0.5, 10] /s go on for as many rounds again before that (``--envelope-rounds``),
since where one space alone forms the envelope its own budget decides it. The search starts from
the old one-parameter grids of ``train.main.SWEEPS``, which also stay in the envelope as curves
of their own, so the tuned envelope is never above them.

The front (the non-dominated points across families, with the gaps of more than 10 % in rate
over [0.5, 10] /s filled) is then evaluated once on held-out episodes (``--heldout-episodes``
from ``EVAL_SEED``), and written with its parameters (``--write-front``, ``--json``), a table and
the Pareto plot (``--plot``). ``--check-convergence`` runs every search for twice the rounds and
reports how much the doubled budget lowers the envelope at each rate over [0.5, 10] /s, both
fronts measured on further training episodes on which neither was chosen. The
searches, then the validations, run side by side in ``--workers`` processes
(``train.process_map``; ``--ray`` runs them as Ray Tune trials), with the same result.

``--target-rate R``: the best analytic error subject to a rate within 2 % of R, searched on the
training episodes from the front file's points, then evaluated on the held-out episodes (paired
with ``--learned POLICY`` when given).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
import zlib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from agents.spec import sweep_names
from train.evaluate import (
    EVAL_SEED,
    TRAIN_SEED_LIMIT,
    add_env_arguments,
    env_kwargs_from_args,
    envelope,
    evaluate,
    paired,
)
from train.families import (
    FAMILIES,
    BatchEvaluator,
    Space,
    bound_hits,
    default_spaces,
    degree_classes,
    policy_name,
)
from train.files import atomic_write, atomic_write_text, json_default
from train.front import FORMAT, default_front_path, env_key, load_front
from train.process_map import ProcessMap, default_workers
from train.search import (
    FINE_BELOW,
    INIT_ROUND,
    RACE_SLACK,
    RATE_RANGE,
    SCREEN_RANGE,
    Point,
    Race,
    RateBins,
    SearchResult,
    envelope_at,
    front,
    gaps,
    interpolate,
    search,
    thin,
)

__all__ = ["TUNE_SEED", "main", "one_parameter_slices", "tune", "tune_at_rate"]

#: First training seed of the tuning episodes (evaluation seeds start at 10**6; PPO trains on
#: seeds from its own small seed up).
TUNE_SEED = 500_000
#: The default budget: search rounds per searched parameter (1.5 until 2026-12-22). Started cold
#: in the wide boxes even this one is not converged at the ends of RATE_RANGE; the shipped front
#: is warm-started from the previous one (docs/baselines.md, "The shipped front").
ROUNDS_PER_PARAMETER = 2.25
#: Episodes on which a candidate's rate is screened before its full evaluation.
SCREEN_EPISODES = 4
#: Decision periods a candidate runs first, on the screening episodes, one stretch after the
#: other: broadcasts only add up, so one whose count over a stretch already puts its screening
#: rate above ``SCREEN_RANGE`` is out, exactly as the whole screen would have it, without
#: running the rest. A chattering rule (a threshold near 0) broadcasts 10,000-20,000 times a
#: second at first and costs 35-120 ordinary points over the horizon.
PRESCREEN_CYCLES = (1, 10)
#: Episodes (of ``--episodes``) on which a round's children race before the rest
#: (``train.search.Race``).
RACE_EPISODES = 16
#: A space's front point is validated when within this factor of the envelope of all points, or
#: when below ``FINE_BELOW``: there the envelope is steep (log-log slope -3 to -7 on the paper
#: scenario), so the search's 48 episodes put a point's error only within some 10-20 % and a
#: point left out for being 3 % above the envelope may well be below it on more episodes.
CANDIDATE_SLACK = 1.03
#: Training episodes (after the search's) on which the front's candidates are re-evaluated.
VALIDATION_EPISODES = 200
#: The per-degree-class search works on rates within this factor of ``degree_rate``.
DEGREE_SPAN = 1.5
#: The convergence test: doubling the budget lowers the envelope by at most this at every rate.
CONVERGED = 0.02
#: Training episodes (after the validation's) on which ``check_convergence`` compares the two
#: budgets' fronts. The validation episodes chose those fronts, so on them the doubled budget,
#: which chooses among more candidates, looks lower by selection alone where the envelope is
#: steep: on the paper scenario the cold run's 4.2-7.6 % over 0.55-0.58 /s on the validation
#: episodes were 0.05-1.5 % on 1,000 fresh ones. On 200 the lowering's 95 % interval there is
#: some +-5 points wide, on 1,000 +-2-4 (docs/baselines.md, "Convergence").
CONVERGENCE_EPISODES = 1000
#: Resamples of those episodes for the lowering's 95 % interval.
CONVERGENCE_RESAMPLES = 200
#: How many spaces (the lowest at ``degree_rate``) get one parameter set per degree class.
DEGREE_SPACES = 3
#: The budget factor of the spaces that hold the envelope of the first searches somewhere over
#: RATE_RANGE (they go on from where they stopped). At the default budget alone the searches
#: were not converged where one space forms the envelope (``combined@native`` over 4.5-10 /s and
#: ``dynamic@native`` over 0.55-0.63 /s on the paper scenario: doubling lowered it by 2.1-5.5 %),
#: and ``combined@native`` searched alone passed the 2 % test at 4.5 rounds per parameter, not
#: at 2.25. With them going on, the cold doubling test passes from 0.52 /s up on fresh
#: episodes (at most 1.1 %) and gives 2.19 % at 0.5 /s (docs/baselines.md, "Convergence").
ENVELOPE_ROUNDS = 2
#: Rates of the summary table.
TABLE_RATES = (0.5, 0.8, 1.2, 2.0, 5.0, 10.0)
#: The old one-parameter grids (first parameter swept, the others fixed), as the main job swept
#: them before the tuned front existed.
ONE_PARAMETER = ("event:0.01..2:10", "decaying:0.01..1:8,1.0,0.5", "state:0.01..1:8,0.3")


def one_parameter_slices() -> dict[str, list[str]]:
    """Curve label -> policy names of the old one-parameter grids, in the mode they ran."""
    out = {}
    for spec in ONE_PARAMETER:
        family = spec.split(":", 1)[0]
        out[f"{family} (one-parameter)"] = [f"{n}@threshold" for n in sweep_names(spec)]
    return out


def _slice_init(label: str, N: int) -> np.ndarray | None:
    """Unit coordinates of the old grid points that belong to the space ``label``."""
    fam = FAMILIES[label]
    rows = []
    for spec in ONE_PARAMETER:
        family = spec.split(":", 1)[0]
        if family != fam.name or (family != "event" and fam.mode != "threshold"):
            continue
        for name in sweep_names(spec):
            rows.append([float(v) for v in name.split(":", 1)[1].split(",")])
    if not rows:
        return None
    params = np.repeat(np.array(rows)[:, None, :], N, axis=1)
    return Space(fam, N).encode(params)


def _rounds(dim: int, per_parameter: float) -> int:
    return max(2, round(per_parameter * dim))


def _space_seed(seed: int, label: str) -> int:
    return (seed * 7919 + zlib.crc32(label.encode())) % 2**32


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def serial_map(fn, items: list) -> list:
    """``[fn(x) for x in items]``: how :func:`tune` runs its jobs without Ray."""
    return [fn(x) for x in items]


@dataclass
class SpaceJob:
    """One space's search on the training episodes (a picklable unit of work: a Ray trial)."""

    env_kwargs: dict
    seeds: list[int]
    threads: int
    label: str  # a FAMILIES label
    rounds: int  # the default budget R (the search runs R * factor rounds)
    factor: int
    seed: int
    classes: list[int] | None = None  # one parameter set per class
    init: np.ndarray | None = None
    n_sobol: int | None = None
    window: tuple[float, float] = RATE_RANGE
    progress: bool = True  # log each round on stderr
    race_episodes: int = 0  # > 0: children raced on that many episodes first (search.Race)
    race_slack: float = RACE_SLACK
    resume: SearchResult | None = None  # go on from this result of the same search


def job_cost(job) -> float:
    """A job's relative length, for the order the workers start them in: a search's rounds
    times the log-width of its rate window (children per round follow the bins filled), a
    validation's points times episodes."""
    if isinstance(job, SpaceJob):
        done = 0 if job.resume is None else job.resume.rounds
        return (job.rounds * job.factor - done) * math.log(job.window[1] / job.window[0])
    _, group, seeds, _ = job
    return float(len(group) * len(seeds))


def run_space(job: SpaceJob):
    """``(SearchResult, info)`` of one :class:`SpaceJob` (its own evaluators: a trial on
    another machine shares nothing with the driver)."""
    fam = FAMILIES[job.label]
    ev = BatchEvaluator(job.env_kwargs, job.seeds, threads=job.threads)
    scr = BatchEvaluator(job.env_kwargs, job.seeds[-SCREEN_EPISODES:], threads=job.threads)
    pre = prescreen_evaluators(scr)
    race = race_of(ev, fam, job.race_episodes, job.race_slack)
    classes = None if job.classes is None else np.asarray(job.classes, dtype=np.int64)
    space = Space(fam, ev.N, classes)
    t0 = time.perf_counter()
    res = search(space, lambda p: ev(fam, p), rounds=job.rounds * job.factor, seed=job.seed,
                 init=job.init, n_sobol=job.n_sobol, snapshot_at={job.rounds},
                 screen=_screen(scr, fam, pre), window=job.window, race=race,
                 progress=_log if job.progress else None, resume=job.resume)  # fmt: skip
    return res, {"rounds": job.rounds * job.factor, "points": len(res.points),
                 "raced_out": res.raced_out, "seconds": time.perf_counter() - t0}  # fmt: skip


def _warm_init(warm, label: str, space: Space) -> np.ndarray | None:
    """Unit coordinates of the warm-start points (front file entries) of space ``label``."""
    rows = [np.asarray(e["params"], dtype=np.float64) for e in warm if e["space"] == label]
    return space.encode(np.stack(rows)) if rows else None


def _stack_init(*parts) -> np.ndarray | None:
    parts = [p for p in parts if p is not None and len(p)]
    return np.concatenate(parts) if parts else None


def tune(env_kwargs: dict, *, spaces=None, episodes: int = 48, seed: int = TUNE_SEED,
         rounds_per_parameter: float = ROUNDS_PER_PARAMETER, degree_rate: float | None = 1.2,
         validation_episodes: int = VALIDATION_EPISODES, check_convergence: bool = False,
         threads: int = 2, progress=_log, mapper=serial_map, warm_start=(),
         race_episodes: int = RACE_EPISODES, envelope_rounds: int = ENVELOPE_ROUNDS,
         convergence_episodes: int = CONVERGENCE_EPISODES) -> dict:
    """Search every space on the training episodes, then re-evaluate the candidates of the
    front on ``validation_episodes`` more training episodes (the search's numbers are biased
    by its own selection) and build the front from those; returns the points and fronts
    (training seeds only; :func:`heldout` adds the held-out numbers).

    ``mapper(fn, jobs) -> results`` runs the independent jobs (the shared-parameter searches,
    then the per-degree-class ones, then the validation per space): :func:`serial_map`, or
    ``train.ray_map.RayMap`` for Ray Tune trials. Every job is seeded, so the result does not
    depend on the mapper.

    ``warm_start``: entries of a front file's tuned curve (``space``, ``params``, ``train``).
    They join their spaces' starting points (the per-degree space of each is searched too);
    those of spaces this run does not search join the validation as they are (``info`` counts
    them under ``carried``). Like the old grids they are always validated, so the new front is
    nowhere above theirs on the validation episodes: a wider box, another budget or a search
    of one new space cannot lose what an earlier search found.

    ``race_episodes``: each round's children are evaluated on that many of the ``episodes``
    first, and on the rest only when near the envelope (``train.search.Race``); 0 evaluates
    every child on all of them.

    ``envelope_rounds``: the shared-parameter spaces that hold the envelope of the first
    searches at the default budget, at any of 64 rates over RATE_RANGE, go on to that many times
    their rounds (1: none does). Every choice between the stages (these spaces, the per-degree
    spaces and their starting points) is made on the default budget's points, so with
    ``check_convergence`` the doubled run's first half is the default run point for point.

    ``convergence_episodes``: with ``check_convergence``, the two budgets' fronts are compared
    on that many further training episodes (:func:`fresh_convergence`)."""
    if envelope_rounds < 1:
        raise ValueError(f"--envelope-rounds: {envelope_rounds} must be >= 1 (1 gives every "
                         "space the same budget)")  # fmt: skip
    if race_episodes < 0:
        raise ValueError(f"--race-episodes: {race_episodes} must be >= 0 (0, or --episodes or "
                         "more, evaluates every child on all the episodes)")  # fmt: skip
    if check_convergence and convergence_episodes < 1:
        raise ValueError(f"--convergence-episodes: {convergence_episodes} must be >= 1")
    fresh = convergence_episodes if check_convergence else 0
    if seed < 0 or seed + episodes + validation_episodes + fresh > TRAIN_SEED_LIMIT:
        raise ValueError("--seed/--episodes: training seeds (the search's, the validation's"
                         + (" and --convergence-episodes'" if fresh else "")
                         + f") must lie in [0, {TRAIN_SEED_LIMIT})")  # fmt: skip
    spaces = list(spaces or default_spaces(env_kwargs))
    unknown = [s for s in spaces if s not in FAMILIES]
    if unknown:
        raise ValueError(f"--spaces: unknown {unknown}; valid are {list(FAMILIES)}")
    seeds = list(range(seed, seed + episodes))
    probe = BatchEvaluator(env_kwargs, seeds[:1], threads=threads)
    N = probe.N
    factor = 2 if check_convergence else 1
    t_start = time.perf_counter()
    jobs = []
    for label in spaces:
        dim = Space(FAMILIES[label], N).dim
        jobs.append(SpaceJob(env_kwargs, seeds, threads, label,
                             1 if dim == 1 else _rounds(dim, rounds_per_parameter), factor,
                             _space_seed(seed, label),
                             init=_stack_init(_slice_init(label, N), _warm_init(
                                 warm_start, label, Space(FAMILIES[label], N))),
                             progress=progress is not None,
                             race_episodes=race_episodes))  # fmt: skip
    results, info = {}, {}
    for job, (res, inf) in zip(jobs, mapper(run_space, jobs), strict=True):
        results[job.label] = (res, job.rounds)
        info[job.label] = inf
    holders = envelope_holders(_default_points(results)) if envelope_rounds > 1 else []
    jobs = [replace(job, rounds=job.rounds * envelope_rounds, resume=results[job.label][0])
            for job in jobs if job.label in holders]  # fmt: skip
    if jobs and progress is not None:
        progress(f"the envelope's spaces go on to {envelope_rounds} times their rounds: "
                 + ", ".join(job.label for job in jobs))  # fmt: skip
    for job, (res, inf) in zip(jobs, mapper(run_space, jobs) if jobs else [], strict=True):
        results[job.label] = (res, job.rounds)
        info[job.label] = {**inf, "seconds": info[job.label]["seconds"] + inf["seconds"],
                           "envelope_rounds": envelope_rounds}
    degree = None
    if degree_rate is not None and N > 1:
        classes = degree_classes(probe.network)
        if classes.max() > 0:
            pts = _default_points(results)
            window = (degree_rate / DEGREE_SPAN, degree_rate * DEGREE_SPAN)
            chosen = _families_at(pts, degree_rate, DEGREE_SPACES)
            chosen += [lab for lab in dict.fromkeys(e["space"].removesuffix("/degree")
                                                    for e in warm_start
                                                    if e["space"].endswith("/degree"))
                       if lab in results and lab not in chosen]  # fmt: skip
            jobs = []
            for best in chosen:
                space = Space(FAMILIES[best], N, classes)
                shared = [p for p in front(_until(*results[best]))
                          if window[0] / 1.2 <= p.rate <= window[1] * 1.2]  # fmt: skip
                init = _stack_init(space.encode(np.stack([p.params for p in shared]))
                                   if shared else None,
                                   _warm_init(warm_start, space.label, space))  # fmt: skip
                jobs.append(SpaceJob(env_kwargs, seeds, threads, best,
                                     _rounds(space.dim, rounds_per_parameter), factor,
                                     _space_seed(seed, space.label), classes=classes.tolist(),
                                     init=init, n_sobol=0, window=window,
                                     progress=progress is not None,
                                     race_episodes=race_episodes))  # fmt: skip
            for job, (res, inf) in zip(jobs, mapper(run_space, jobs), strict=True):
                results[f"{job.label}/degree"] = (res, job.rounds)
                info[f"{job.label}/degree"] = inf
            degree = {"spaces": [f"{b}/degree" for b in chosen], "rate": degree_rate,
                      "classes": classes.tolist()}  # fmt: skip
    points_evaluated = sum(inf["points"] for inf in info.values())
    all_points = [p for res, _ in results.values() for p in res.points]
    vseeds = list(range(seed + episodes, seed + episodes + validation_episodes))
    # The warm start's points of spaces not searched now join the validation as they are.
    carried = _carried(warm_start, results, N, probe.network)
    sets = {"full": [p for res, _ in results.values() for p in res.points] + carried}
    if check_convergence:
        sets["half"] = [p for res, R in results.values() for p in _until(res, R)] + carried
    if vseeds:
        t0 = time.perf_counter()
        picked = {k: _candidates(pts) for k, pts in sets.items()}
        if "half" in picked:
            # Nested: the doubled budget keeps every candidate of the first half, so that more
            # search can never raise the validated envelope.
            picked["full"] = list({id(p): p for p in picked["full"] + picked["half"]}.values())
        cands = {id(p): p for pts in picked.values() for p in pts}
        valid = _validate(env_kwargs, list(cands.values()), vseeds, threads, mapper)
        sets = {k: [valid[id(p)] for p in pts] for k, pts in picked.items()}
        info["validation"] = {"points": len(cands), "episodes": len(vseeds),
                              "seconds": time.perf_counter() - t0}  # fmt: skip
        if progress is not None:
            progress(f"validation: {len(cands)} candidates x {len(vseeds)} episodes in "
                     f"{info['validation']['seconds']:.0f} s")  # fmt: skip
    labels = list(dict.fromkeys([*results, *(p.label for p in carried)]))
    if carried:
        info["carried"] = {"points": len(carried), "spaces": sorted({p.label for p in carried})}
    out = {
        "points": all_points, "front": thin(front(sets["full"])),
        "families": {lab: front([p for p in sets["full"] if p.label == lab]) for lab in labels},
        "info": info, "degree": degree, "seeds": [seeds[0], seeds[-1] + 1],
        "validation_seeds": [vseeds[0], vseeds[-1] + 1] if vseeds else None,
        "episodes": episodes, "rounds_per_parameter": rounds_per_parameter,
        "envelope_rounds": envelope_rounds, "points_evaluated": points_evaluated,
        "seconds": time.perf_counter() - t_start,
    }  # fmt: skip
    if check_convergence:
        first = seed + episodes + validation_episodes
        out["convergence"] = fresh_convergence(env_kwargs, thin(front(sets["half"])),
                                               thin(front(sets["full"])),
                                               range(first, first + fresh), threads, mapper)
    return out


def _carried(warm_start, results: dict, N: int, network) -> list[Point]:
    """The warm-start entries of spaces that this run did not search, as starting points
    (their search numbers stand in until validation, which every starting point gets): a
    search of one space keeps the other spaces' points of the front it starts from."""
    out = []
    for e in warm_start:
        label = e["space"]
        if label in results:
            continue  # searched: a starting point of its space already
        base = label.removesuffix("/degree")
        classes = degree_classes(network) if label.endswith("/degree") else None
        params = np.asarray(e["params"], dtype=np.float64)
        train = e["train"]
        out.append(Point(label, Space(FAMILIES[base], N, classes).encode(params[None])[0],
                         params, float(train["rate"]), float(train["error"]),
                         float(train["return"]), INIT_ROUND))  # fmt: skip
    return out


def _candidates(points: list[Point]) -> list[Point]:
    """The points worth validating: each space's front, the front of all of them, and the old
    grids' points (so that the validated envelope is compared with them on equal terms)."""
    by_space: dict[str, list[Point]] = {}
    for p in points:
        by_space.setdefault(p.label, []).append(p)
    everything = front(points)
    out = {id(p): p for p in thin(everything, min_ratio=1.02)}
    for pts in by_space.values():
        for p in thin(front(pts), min_ratio=1.05):
            # Only points near the envelope can be on the validated one; below FINE_BELOW the
            # search's numbers cannot tell which are (CANDIDATE_SLACK).
            if p.rate < FINE_BELOW or p.error <= CANDIDATE_SLACK * interpolate(everything,
                                                                               p.rate):
                out[id(p)] = p
    out.update({id(p): p for p in points if p.round == INIT_ROUND})
    # The best point of every narrow rate bin, so that the validated front has no holes.
    bins = RateBins(ratio=1.04)
    for p in points:
        bins.add(p)
    out.update({id(p): p for _, p in bins.occupied()})
    return sorted(out.values(), key=lambda p: (p.label, p.rate))


def _validate(env_kwargs: dict, points: list[Point], seeds, threads: int,
              mapper=serial_map) -> dict:  # fmt: skip
    """id(point) -> the point with its numbers on the validation episodes (one job per space;
    each point's numbers do not depend on the others of its batch)."""
    groups = {}
    for p in points:
        groups.setdefault(p.label, []).append(p)
    labels = sorted(groups)
    jobs = [(env_kwargs, groups[label], list(seeds), threads) for label in labels]
    out = {}
    for label, valid in zip(labels, mapper(_validate_group, jobs), strict=True):
        out.update({id(p): v for p, v in zip(groups[label], valid, strict=True)})
    return out


def _validate_group(job) -> list[Point]:
    """The points of one space (``job``: env keywords, points, seeds, threads) with their
    numbers on the validation episodes."""
    m = _episode_metrics(job)
    return [Point(p.label, p.u, p.params, float(m["broadcast_rate"][k].mean()),
                  float(m["nav_ideal_error_mean"][k].mean()), float(m["return_mean"][k].mean()),
                  p.round) for k, p in enumerate(job[1])]  # fmt: skip


def _episode_metrics(job) -> dict:
    """The per-episode metrics (P, K) of one space's points (``job`` as
    :func:`_validate_group`'s)."""
    env_kwargs, group, seeds, threads = job
    ev = BatchEvaluator(env_kwargs, seeds, threads=threads)
    return ev(FAMILIES[group[0].label.split("/")[0]], np.stack([p.params for p in group]))


def race_of(ev: BatchEvaluator, fam, episodes: int, slack: float = RACE_SLACK) -> Race | None:
    """The race of ``fam`` over ``ev``'s episodes, its first ``episodes`` ahead (None when
    that is none or all of them)."""
    if not 0 < episodes < len(ev.seeds):
        return None
    head, tail = (BatchEvaluator(ev.env_kwargs, s, threads=ev.threads)
                  for s in (ev.seeds[:episodes], ev.seeds[episodes:]))  # fmt: skip
    return Race(lambda p: head(fam, p), lambda p: tail(fam, p), episodes, slack)


def prescreen_evaluators(scr: BatchEvaluator) -> list[BatchEvaluator]:
    """The screen's episodes cut to their first :data:`PRESCREEN_CYCLES` decision periods
    (the stretches shorter than the horizon)."""
    kw = {k: v for k, v in scr.env_kwargs.items() if k != "horizon"}
    return [BatchEvaluator({**kw, "max_cycles": c}, scr.seeds, threads=scr.threads)
            for c in PRESCREEN_CYCLES if c < scr.cfg.max_cycles]  # fmt: skip


def _screen(scr: BatchEvaluator, fam, pre=()):
    """``params -> rates (P,)`` on the screening episodes; inf for the points that a stretch of
    ``pre`` (:func:`prescreen_evaluators`) already puts above ``SCREEN_RANGE``."""

    def rates(params):
        out = np.full(len(params), np.inf)
        go = np.arange(len(params))
        for ev in pre:
            # The count over the stretch, over the whole horizon: a lower bound of the rate.
            floor = ev(fam, params[go])["broadcast_rate"].mean(axis=1) * (
                ev.cfg.horizon / scr.cfg.horizon)
            go = go[~(floor > SCREEN_RANGE[1])]
            if not len(go):
                return out
        out[go] = scr(fam, params[go])["broadcast_rate"].mean(axis=1)
        return out

    return rates


def _until(res, R: int) -> list[Point]:
    return [p for p in res.points if p.round <= R]


def _default_points(results: dict) -> list[Point]:
    """Every space's points up to its default budget (all of them without the convergence
    check's doubling)."""
    return [p for res, R in results.values() for p in _until(res, R)]


def envelope_holders(points: list[Point], n: int = 64) -> list[str]:
    """The spaces whose fronts are the lowest at one or more of ``n`` log-spaced rates over
    RATE_RANGE, in the order of their labels' first appearance."""
    held = {lab for r in np.geomspace(*RATE_RANGE, n) for lab in _families_at(points, float(r), 1)}
    return [lab for lab in dict.fromkeys(p.label for p in points) if lab in held]


def _families_at(points: list[Point], rate: float, k: int) -> list[str]:
    """The k shared-parameter spaces whose fronts are lowest at ``rate``."""
    scores = []
    for label in sorted({p.label for p in points}):
        e = interpolate(front([p for p in points if p.label == label]), rate)
        if math.isfinite(e):
            scores.append((e, label))
    return [label for _, label in sorted(scores)[:k]]


def convergence_line(c: dict) -> str:
    over = [f"{row['rate']:.3g}" for row in c["table"] if row["lowering"] > CONVERGED]
    where = (f" on episodes {c['episodes'][0]}-{c['episodes'][1] - 1}, where neither front was "
             "chosen" if "episodes" in c else "")
    line = (f"convergence: doubling the rounds lowers the envelope by at most "
            f"{100 * c['max_lowering']:.2f} % (at {c['at_rate']:.3g} /s) over "
            f"[{RATE_RANGE[0]}, {RATE_RANGE[1]}] /s{where}; by more than {100 * CONVERGED:g} % "
            "at " + (", ".join(over) + " /s" if over else "no rate"))  # fmt: skip
    if "selection" in c:
        sel = c["selection"]
        line += (f" (on the episodes that chose the fronts: at most "
                 f"{100 * sel['max_lowering']:.2f} % at {sel['at_rate']:.3g} /s)")
    return line


def fresh_convergence(env_kwargs: dict, half: list[Point], full: list[Point], seeds, threads: int,
                      mapper=serial_map, *, resamples: int = CONVERGENCE_RESAMPLES) -> dict:
    """:func:`convergence` of the two budgets' fronts (``half``, ``full``: chosen on other
    episodes) with both measured on ``seeds``, where neither was chosen, so that a lower
    envelope is the doubled search's and not its larger choice's luck; with each rate's 95 %
    interval over ``resamples`` resamples of those episodes (the same ones for every point:
    the two fronts stay paired). The lowering on the choosing episodes is kept as
    ``"selection"``."""
    def key(p):
        return p.label, np.asarray(p.params, dtype=np.float64).tobytes()

    groups: dict[str, list[Point]] = {}
    for p in {key(p): p for p in half + full}.values():
        groups.setdefault(p.label, []).append(p)
    labels = sorted(groups)
    jobs = [(env_kwargs, groups[lab], list(seeds), threads) for lab in labels]
    per = {}
    for lab, m in zip(labels, mapper(_episode_metrics, jobs), strict=True):
        for k, p in enumerate(groups[lab]):
            per[key(p)] = (m["broadcast_rate"][k], m["nav_ideal_error_mean"][k])

    def measured(points, idx=None):
        out = []
        for p in points:
            rate, err = per[key(p)]
            if idx is not None:
                rate, err = rate[idx], err[idx]
            out.append(Point(p.label, p.u, p.params, float(rate.mean()), float(err.mean()),
                             math.nan, p.round))
        return front(out)

    c = convergence(measured(half), measured(full))
    rng = np.random.default_rng(0)
    K = len(seeds)
    draws = np.array([[row["lowering"] for row in convergence(
        measured(half, idx), measured(full, idx))["table"]]
        for idx in (rng.integers(0, K, K) for _ in range(resamples))])  # fmt: skip
    for k, row in enumerate(c["table"]):
        col = draws[:, k][np.isfinite(draws[:, k])]
        row["ci95"] = ([float(v) for v in np.percentile(col, [2.5, 97.5])] if len(col)
                       else [math.nan, math.nan])  # fmt: skip
    c["episodes"] = [int(seeds[0]), int(seeds[-1]) + 1]
    c["selection"] = convergence(half, full)
    return c


def convergence(half: list[Point], full: list[Point], n: int = 64) -> dict:
    """How much the doubled budget lowers the envelope, at n log-spaced rates over
    RATE_RANGE: the largest relative lowering and where."""
    rates = [float(r) for r in np.geomspace(*RATE_RANGE, n)]
    rows = []
    for r, a, b in zip(rates, envelope_at(half, rates), envelope_at(full, rates), strict=True):
        a, b = float(a), float(b)
        rows.append((r, a, b, (a - b) / a if a and math.isfinite(a) else math.nan))
    worst = max(rows, key=lambda row: row[3] if math.isfinite(row[3]) else -1.0)
    return {"max_lowering": worst[3], "at_rate": worst[0],
            "table": [{"rate": r, "half": a, "full": b, "lowering": d} for r, a, b, d in rows]}


# -- held-out evaluation and the front file ----------------------------------------------------
def heldout(env_kwargs: dict, tuned: dict, *, episodes: int = 200, seed: int = EVAL_SEED,
            threads: int = 1) -> dict:
    """The front file's content: the tuned front and the old slices evaluated on held-out
    episodes."""
    N = BatchEvaluator(env_kwargs, [0]).N
    curves_train = {"tuned": tuned["front"]}
    names = {"tuned": [policy_name(FAMILIES[p.label.split("/")[0]], p.params)
                       for p in tuned["front"]]}  # fmt: skip
    names.update(one_parameter_slices())
    flat = list(dict.fromkeys(n for ns in names.values() for n in ns))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # clipped thresholds of held thresholds: expected
        res = evaluate(flat, episodes, seed, **env_kwargs, threads=threads)
    curves = {}
    for label, ns in names.items():
        pts = []
        for k, name in enumerate(ns):
            r = res[name]
            entry = {"policy": name, "heldout": _metrics(r)}
            if label == "tuned":
                p = curves_train["tuned"][k]
                entry.update({"space": p.label, "params": p.params.tolist(),
                              "train": {"rate": p.rate, "error": p.error, "return": p.ret}})
            pts.append(entry)
        curves[label] = pts
    families = {}
    for label, pts in tuned["families"].items():
        families[label] = [{"rate": p.rate, "error": p.error, "params": p.params.tolist()}
                           for p in pts]  # fmt: skip
    data = {
        "format": FORMAT, "key": env_key(env_kwargs),
        "env_kwargs": {k: v for k, v in env_kwargs.items() if isinstance(v, str | int | float)},
        "agents": N,
        "training": {"seeds": tuned["seeds"], "episodes": tuned["episodes"],
                     "validation_seeds": tuned["validation_seeds"],
                     "rounds_per_parameter": tuned["rounds_per_parameter"],
                     "envelope_rounds": tuned.get("envelope_rounds", 1),
                     "points_evaluated": tuned["points_evaluated"],
                     "seconds": tuned["seconds"], "spaces": tuned["info"]},
        "heldout": {"seed": seed, "episodes": episodes},
        "degree": tuned["degree"], "curves": curves, "families": families,
        "gaps": gaps(tuned["front"]),
        "bound_hits": front_bound_hits(tuned["front"]),
    }  # fmt: skip
    if "convergence" in tuned:
        data["convergence"] = tuned["convergence"]
    return data


def front_bound_hits(points: list[Point]) -> list[dict]:
    """The front points inside RATE_RANGE that sit on a bound of their box that is not the
    rule's own (``train.families.bound_hits``): there the search was stopped by the box."""
    out = []
    for p in points:
        hits = bound_hits(p.label, p.params)
        if hits and RATE_RANGE[0] <= p.rate <= RATE_RANGE[1]:
            out.append({"space": p.label, "rate": p.rate, "parameters": hits})
    return out


def _metrics(r: dict) -> dict:
    keys = ("broadcast_rate", "nav_ideal_error_mean", "return_mean")
    out = {}
    for k in keys:
        out[k] = r[k]
        out[k + "_ci95"] = r[k + "_ci95"]
    return out


def front_results(data: dict, episodes: int, seed: int = EVAL_SEED, *, extra=(), threads=1,
                  env_kwargs=None) -> tuple[dict, object]:
    """Evaluate a front file's curves (and the policies ``extra``) on ``episodes`` episodes from
    ``seed``; returns the results and the lower envelope of all curves (tuned and slices)."""
    names = {label: [p["policy"] for p in pts] for label, pts in data["curves"].items()}
    flat = list(dict.fromkeys([*extra, *(n for ns in names.values() for n in ns)]))
    kw = env_kwargs if env_kwargs is not None else data["env_kwargs"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # clipped thresholds of held thresholds: expected
        res = evaluate(flat, episodes, seed, threads=threads, **kw)
    return res, envelope(res, names)


def format_front(data: dict) -> str:
    """The table of the front file: the envelope per family (training episodes), across
    families (training and held-out), and the old one-parameter envelope (held-out)."""
    fams = data["families"]
    tuned = data["curves"]["tuned"]

    def curve(entries, key):
        pts = sorted((e[key]["rate"] if key == "train" else e[key]["broadcast_rate"],
                      e[key]["error"] if key == "train" else e[key]["nav_ideal_error_mean"])
                     for e in entries)  # fmt: skip
        return [Point("", np.zeros(0), np.zeros(0), r, e, 0.0) for r, e in pts]

    slices = [e for lab, es in data["curves"].items() if lab != "tuned" for e in es]
    old = front(curve(slices, "heldout"))
    rows = {lab: [Point("", np.zeros(0), np.zeros(0), p["rate"], p["error"], 0.0) for p in pts]
            for lab, pts in fams.items()}  # fmt: skip
    rows["all (training)"] = curve(tuned, "train")
    rows["all (held-out)"] = curve(tuned, "heldout")
    rows["one-parameter (held-out)"] = old
    head = f"{'envelope (nav-ideal error) at rate':<36}" + "".join(f"{r:>9.3g}" for r in
                                                                    TABLE_RATES)  # fmt: skip
    lines = [head, "-" * len(head)]
    for lab, pts in rows.items():
        vals = [interpolate(pts, r) for r in TABLE_RATES]
        lines.append(f"{lab:<36}" + "".join("        -" if not math.isfinite(v) else
                                            f"{v:9.4f}" for v in vals))  # fmt: skip
    return "\n".join(lines)


def plot_front(data: dict, path) -> None:
    """Pareto plot: each family's front (training), the tuned front and the old slices
    (held-out)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10.0, 5.8), dpi=120)
    for label, pts in data["families"].items():
        ax.plot([p["rate"] for p in pts], [p["error"] for p in pts], lw=0.9, alpha=0.7,
                label=f"{label} (training)")  # fmt: skip
    for label, pts in data["curves"].items():
        xs = [p["heldout"]["broadcast_rate"] for p in pts]
        ys = [p["heldout"]["nav_ideal_error_mean"] for p in pts]
        order = np.argsort(xs)
        style = "k-o" if label == "tuned" else "--s"
        ax.plot(np.array(xs)[order], np.array(ys)[order], style, ms=3, lw=1.6 if label ==
                "tuned" else 1.0, label=f"{label} (held-out)")  # fmt: skip
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(0.4, 12)
    ax.set_xlabel("broadcast rate [broadcasts per agent per second]")
    ax.set_ylabel("nav-ideal error (mean)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    ax.set_title("tuned analytic front")
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png"))
    plt.close(fig)


# -- the best analytic point at a given rate ---------------------------------------------------
def tune_at_rate(env_kwargs: dict, rate: float, data: dict, *, episodes: int = 48,
                 seed: int = TUNE_SEED, rounds: int = 3, n_spaces: int = 4, n_parents: int = 4,
                 tol: float = 0.02, threads: int = 2, progress=_log) -> Point | None:
    """The lowest training-episode error among analytic points whose rate is within ``tol`` of
    ``rate``. From the front file: the ``n_spaces`` spaces whose fronts are lowest at ``rate``,
    each from its ``n_parents`` front points nearest in rate; every round mutates them and
    re-solves the threshold level of every candidate (three secant steps in log-rate) to hit
    ``rate``, keeping the best within ``tol``."""
    ev = BatchEvaluator(env_kwargs, range(seed, seed + episodes), threads=threads)
    N = ev.N
    classes = degree_classes(ev.network)
    rng = np.random.default_rng(_space_seed(seed, f"rate{rate:.6g}"))
    scores = []
    for label, pts in data["families"].items():
        curve = [Point(label, np.zeros(0), np.asarray(p["params"]), p["rate"], p["error"], 0.0)
                 for p in pts]  # fmt: skip
        e = interpolate(curve, rate)
        if math.isfinite(e):
            near = sorted(curve, key=lambda p: abs(math.log(p.rate / rate)))[:n_parents]
            scores.append((e, label, near))
    best: Point | None = None
    for _, label, near in sorted(scores, key=lambda x: x[0])[:n_spaces]:
        fam_label, _, degree = label.partition("/")
        fam = FAMILIES[fam_label]
        space = Space(fam, N, classes if degree else None)
        pool = space.encode(np.stack([p.params for p in near]))
        scale = [s * len(fam.dims) + fam.scale for s in range(space.n_sets)]
        for r in range(rounds):
            step = 0.08 * 0.7**r
            kids = np.clip(pool[:, None, :] + step * rng.standard_normal((len(pool), 3,
                           space.dim)), 0, 1).reshape(-1, space.dim)  # fmt: skip
            cand, m = _hit_rate(space, fam, ev, np.concatenate([pool, kids]), rate, scale)
            ok = np.abs(m[:, 0] / rate - 1.0) <= tol
            if not ok.any():
                continue
            order = np.argsort(np.where(ok, m[:, 1], np.inf))
            order = order[ok[order]][:n_parents]
            pool = cand[order]
            k = order[0]
            pt = Point(space.label, cand[k], space.decode(cand[k:k + 1])[0], float(m[k, 0]),
                       float(m[k, 1]), float(m[k, 2]), r)  # fmt: skip
            if best is None or pt.error < best.error:
                best = pt
        if progress is not None and best is not None:
            progress(f"target rate {rate:.4g}: after {label}, best {best.label} rate "
                     f"{best.rate:.4g} error {best.error:.5g}")  # fmt: skip
    return best


def _hit_rate(space, fam, ev, u, rate, scale, iters: int = 3):
    """Move the scale coordinate(s) of each candidate so that its training rate is ``rate``
    (secant steps in log-rate); returns the candidates and their (rate, error, return)."""
    u = u.copy()
    prev = None
    for _ in range(iters + 1):
        m = ev(fam, space.decode(u))
        cur = np.stack([m["broadcast_rate"].mean(1), m["nav_ideal_error_mean"].mean(1),
                        m["return_mean"].mean(1)], axis=1)  # fmt: skip
        if prev is None:
            slope = np.full(len(u), -2.5)
        else:
            du = u[:, scale[0]] - prev[0][:, scale[0]]
            dl = np.log(cur[:, 0]) - np.log(prev[1][:, 0])
            with np.errstate(divide="ignore", invalid="ignore"):
                slope = np.where(np.abs(du) > 1e-9, dl / du, -2.5)
            slope = np.where(slope < -0.05, slope, -2.5)
        if _ == iters:
            return u, cur
        prev = (u.copy(), cur)
        shift = np.log(rate / cur[:, 0]) / slope
        for j in scale:
            u[:, j] = np.clip(u[:, j] + shift, 0.0, 1.0)
    return u, cur


# -- command line ------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m train.tune", description=__doc__.split("\n\n")[0],
                                 epilog="\n\n".join(__doc__.split("\n\n")[1:]),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    add_env_arguments(ap)
    t = ap.add_argument_group("tuning")
    t.add_argument("--spaces", nargs="+", metavar="FAMILY@MODE",
                   help=f"spaces to search (default all: {' '.join(FAMILIES)})")
    t.add_argument("--episodes", type=int, default=48, help="training episodes per point (48)")
    t.add_argument("--seed", type=int, default=TUNE_SEED,
                   help=f"first training seed ({TUNE_SEED})")
    t.add_argument("--rounds-per-parameter", type=float, default=ROUNDS_PER_PARAMETER,
                   help=f"search rounds per searched parameter ({ROUNDS_PER_PARAMETER})")
    t.add_argument("--degree-rate", type=float, default=1.2,
                   help="rate at which the envelope's family is tuned per degree class (1.2; 0: "
                   "no per-degree search)")
    t.add_argument("--race-episodes", type=int, default=RACE_EPISODES,
                   help="episodes a search's children are evaluated on before the rest, which "
                   f"only those near the envelope get (0: all of them; {RACE_EPISODES})")
    t.add_argument("--envelope-rounds", type=int, default=ENVELOPE_ROUNDS,
                   help="budget factor of the spaces that hold the envelope of the first "
                   f"searches somewhere over [0.5, 10] /s (1: every space alike; "
                   f"{ENVELOPE_ROUNDS})")
    t.add_argument("--check-convergence", action="store_true",
                   help="run every search for twice the rounds and report the lowering")
    t.add_argument("--convergence-episodes", type=int, default=CONVERGENCE_EPISODES,
                   help="further training episodes on which --check-convergence compares the "
                   f"two budgets' fronts ({CONVERGENCE_EPISODES})")
    t.add_argument("--threads", type=int, default=2,
                   help="integrator threads of the held-out evaluation, and of each job when "
                   "--workers is 1 (2)")
    t.add_argument("--workers", type=int, default=None,
                   help="processes the searches and validations run in side by side, one "
                   f"integrator thread each (default: this machine's CPUs, {default_workers()})")
    t.add_argument("--warm-start", metavar="FRONT",
                   help="a front file of this configuration whose points join the starting "
                   "points and are always validated: the new front is nowhere above it")
    c = ap.add_argument_group("Ray (extra ray): every space's search, and its validation, as a "
                              "Ray Tune trial")  # fmt: skip
    c.add_argument("--ray", action="store_true",
                   help="run on a local Ray with this machine's CPUs (or RAY_ADDRESS's cluster)")
    c.add_argument("--address", help="run on the Ray cluster at this address (implies --ray)")
    c.add_argument("--cpus-per-trial", type=int, default=None,
                   help="CPUs Ray reserves per trial (default: --threads)")
    c.add_argument("--ray-storage", default="runs/ray",
                   help="Tune's experiment folders (a shared file system on a cluster)")
    o = ap.add_argument_group("held-out evaluation and output")
    o.add_argument("--heldout-episodes", type=int, default=200,
                   help=f"held-out episodes from seed {EVAL_SEED} (200)")
    o.add_argument("--json", metavar="PATH", help="write the front (file format) here")
    o.add_argument("--points", metavar="PATH",
                   help="write every searched point, with its numbers on the search episodes, "
                   "as JSON lines here, as soon as the search ends (to study the search "
                   "without running it again)")  # fmt: skip
    o.add_argument("--write-front", metavar="PATH",
                   help="write the front file here (e.g. train/fronts/paper.json)")
    o.add_argument("--plot", metavar="PATH", help="Pareto plot PNG")
    r = ap.add_argument_group("one rate")
    r.add_argument("--target-rate", type=float, metavar="R",
                   help="best analytic error at a rate within 2%% of R (from the front file)")
    r.add_argument("--front", metavar="PATH", help="front file for --target-rate (default: "
                   "train/fronts/<scenario>.json)")
    r.add_argument("--learned", metavar="POLICY",
                   help="with --target-rate: compare this policy, paired on the held-out episodes")
    return ap


def main(argv=None) -> dict:
    """Tune the front (or, with ``--target-rate``, one rate) of the CLI arguments; its data."""
    ap = build_parser()
    args = ap.parse_args(argv)
    for flag in ("episodes", "heldout_episodes"):
        if getattr(args, flag) < 1:
            # Checked before the search: a bad count found after it would lose the whole run.
            ap.error(f"--{flag.replace('_', '-')}: needs 1 or more episodes, got "
                     f"{getattr(args, flag)}")  # fmt: skip
    env_kwargs = env_kwargs_from_args(args)
    if args.target_rate is not None:
        return _main_rate(args, env_kwargs)
    t0 = time.perf_counter()
    if args.ray or args.address:
        from train.ray_map import RayMap

        mapper = RayMap(address=args.address, cpus_per_job=args.cpus_per_trial or args.threads,
                        storage=args.ray_storage, name="tune")  # fmt: skip
        job_threads = args.threads
    else:
        mapper = ProcessMap(args.workers, cost=job_cost)
        job_threads = args.threads if mapper.workers == 1 else 1
    warm_data = load_front(args.warm_start, env_kwargs) if args.warm_start else None
    warm = warm_data["curves"]["tuned"] if warm_data else ()
    try:
        tuned = tune(env_kwargs, spaces=args.spaces, episodes=args.episodes, seed=args.seed,
                     rounds_per_parameter=args.rounds_per_parameter,
                     degree_rate=args.degree_rate or None,
                     check_convergence=args.check_convergence,
                     threads=job_threads, mapper=mapper, warm_start=warm,
                     race_episodes=args.race_episodes,
                     envelope_rounds=args.envelope_rounds,
                     convergence_episodes=args.convergence_episodes)  # fmt: skip
    finally:
        mapper.close()
    if args.points:
        Path(args.points).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.points, "".join(json.dumps(p.to_json()) + "\n"
                                               for p in tuned["points"]))  # fmt: skip
    _log(f"tuning: {tuned['points_evaluated']} points x {args.episodes} episodes in "
         f"{tuned['seconds']:.0f} s; evaluating the front on {args.heldout_episodes} held-out "
         "episodes")  # fmt: skip
    if "convergence" in tuned:
        _log(convergence_line(tuned["convergence"]))
    data = heldout(env_kwargs, tuned, episodes=args.heldout_episodes, threads=args.threads)
    data["seconds_total"] = time.perf_counter() - t0
    data["command"] = "python -m train.tune " + " ".join(argv if argv is not None else
                                                         sys.argv[1:])  # fmt: skip
    if warm_data:
        # The warm start's points keep their own search's record (a chain, one per warm start).
        data["warm_start"] = {k: warm_data[k] for k in ("command", "training", "warm_start")
                              if k in warm_data}  # fmt: skip
    print(format_front(data))
    if "convergence" in data:
        print("\n" + convergence_line(data["convergence"]))
    if data["gaps"]:
        print(f"\nwarning: front gaps over 10 % in rate: {data['gaps']}")
    for hit in data["bound_hits"]:
        print(f"\nwarning: {hit['space']} at {hit['rate']:.3g} /s sits on the bound of "
              f"{', '.join(hit['parameters'])}: widen its box in train/families.py")  # fmt: skip
    print(f"\n{len(data['curves']['tuned'])} front points; {tuned['points_evaluated']} points "
          f"searched; {data['seconds_total']:.0f} s in all")  # fmt: skip
    text = json.dumps(data, indent=1, default=json_default)
    for path in (args.json, args.write_front):
        if path:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(path, text)
    if args.plot:
        plot_front(data, args.plot)
    return data


#: Threshold levels of the held-out slice through a point found at one rate (factors of its
#: level parameter ``Family.scale``, for every agent; 1.26 apart). Wide, because the rate of
#: the richer families moves little with the level alone (combined: -8 % over 0.6-1.6).
LEVEL_FACTORS = tuple(float(f) for f in np.geomspace(0.25, 4.0, 13))


def level_slice(point: Point) -> list[str]:
    """Policy names of ``point`` with its threshold level (``Family.scale``) scaled by
    ``LEVEL_FACTORS``: a slice fixed on training episodes that held-out episodes interpolate at a
    learned policy's own held-out rate. A rate matched on training episodes lands a few % off on
    held-out ones (one episode's rate varies by about a third), and a few % more broadcasts is a
    few % less error, so the matched point alone is not an equal-rate comparison."""
    from agents.spec import make_policy

    fam = FAMILIES[point.label.split("/")[0]]
    names = []
    for f in LEVEL_FACTORS:
        p = np.array(point.params, dtype=np.float64)
        p[:, fam.scale] *= f
        name = policy_name(fam, p)
        try:
            make_policy(name.split("@")[0])
        except ValueError:  # a level the family refuses (its parameter conditions): left out
            continue
        names.append(name)
    return names


def own_rate_comparison(learned: dict, results: dict, point_name: str, slice_names) -> dict:
    """The learned result against the point found at its rate: paired at the matched training
    rate (``matched``), and against the held-out level slice at the learned policy's own
    held-out rate (``slice``, interpolated in log-rate: equal rates)."""
    out = {"matched": paired(learned, results[point_name])}
    out["slice"] = envelope(results, {"level slice": list(slice_names)}).paired_difference(learned)
    return out


def _main_rate(args, env_kwargs: dict) -> dict:
    path = args.front or default_front_path(env_kwargs)
    data = load_front(path, env_kwargs)
    best = tune_at_rate(env_kwargs, args.target_rate, data, episodes=args.episodes,
                        seed=args.seed, threads=args.threads)  # fmt: skip
    if best is None:
        print(f"no analytic point found within 2 % of {args.target_rate}")
        return {}
    name = policy_name(FAMILIES[best.label.split("/")[0]], best.params)
    level = [n for n in level_slice(best) if n != name]
    pols = [name, *level] + ([args.learned] if args.learned else [])
    res = evaluate(pols, args.heldout_episodes, EVAL_SEED, threads=args.threads, **env_kwargs)
    r = res[name]
    out = {"target_rate": args.target_rate, "policy": name, "space": best.label,
           "train": {"rate": best.rate, "error": best.error, "return": best.ret},
           "heldout": _metrics(r)}  # fmt: skip
    print(f"best analytic point at rate {args.target_rate:.4g} (+-2 %, training episodes): {name}")
    print(f"  training: rate {best.rate:.4g}, error {best.error:.5g}; held-out: rate "
          f"{r['broadcast_rate']:.4g}, error {r['nav_ideal_error_mean']:.5g}")  # fmt: skip
    if args.learned:
        cmp = own_rate_comparison(res[args.learned], res, name, [name, *level])
        out["learned"] = cmp["matched"]
        out["learned_slice"] = cmp["slice"]
        d = cmp["matched"]
        print(f"{args.learned}: error {d['error']:.5g} at rate {d['rate']:.4g}; paired difference "
              f"{d['mean']:+.4g} [{d['ci95'][0]:+.4g}, {d['ci95'][1]:+.4g}] "
              f"({100 * d['relative']:+.1f} %) to the matched point (held-out rate "
              f"{d['reference_rate']:.4g})")  # fmt: skip
        print("  against its level slice at the same held-out rate: "
              + format_difference(cmp["slice"]))
    if args.json:
        atomic_write_text(args.json, json.dumps(out, indent=1, default=json_default))
    return out


def format_difference(d: dict) -> str:
    if d.get("mean") is None:
        return d.get("reason", "not comparable")
    return (f"{d['mean']:+.4g} [{d['ci95'][0]:+.4g}, {d['ci95'][1]:+.4g}] "
            f"({100 * d['relative']:+.1f} %, envelope {d['envelope_error']:.5g})")  # fmt: skip


if __name__ == "__main__":
    from navenv._warmup import command

    command(("batch",))  # the compile notice; a cold compile side by side (the workers wait)
    main()
