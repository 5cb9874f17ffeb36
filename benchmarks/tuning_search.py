"""``python -m benchmarks.tuning_search``: the project's front search against Optuna's samplers.

For each space (``--spaces``), on the training episodes of ``train.tune``:

``project``  :func:`train.search.search` as :func:`train.tune.tune` runs it (its starting
             points, screen and seed; 1.5 rounds per parameter; every child on all the
             episodes); its number of fully evaluated points is the budget E
``race``     the same search with its children raced (``train.search.Race``: the first
             ``train.tune.RACE_EPISODES`` episodes, the rest only near the envelope), as
             ``train.tune`` runs it by default: what the race saves in time and loses in front
``nsga2``    Optuna's NSGA-II, ``tpe`` Optuna's multi-objective TPE (``--samplers``): minimise
             (log rate, error) over the same unit box (decoded by ``Space.decode``), with the
             rate held to the span the project's rate bins cover as a constraint (outside it a
             point is no use to the front over [0.5, 10] /s, and an unconstrained sampler
             spends its budget on rates of 50 /s), started from the project's starting points
             (enqueued), asked and told in batches of ``--batch`` (one NSGA-II generation), until
             E points are evaluated

Both run every candidate through the same screen (``train.tune.SCREEN_EPISODES`` episodes;
rates outside ``train.search.SCREEN_RANGE`` are not evaluated further): the budget counts the
fully evaluated points only, the screened-out ones are reported apart (each costs
``SCREEN_EPISODES`` episodes instead of ``--episodes``). Optuna is told a screened-out point's
screening numbers, which break the constraint; the project's search drops it.

Each method's front (``train.search.front`` of its points) is then re-evaluated on
``--validation-episodes`` further training episodes, as ``train.tune`` validates its candidates
(the search's own numbers are biased by its selection), and the envelopes
(``train.search.interpolate``) are compared at 64 log-spaced rates over [0.5, 10] /s:
Optuna / project - 1, negative where Optuna's envelope is lower (better).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from train.evaluate import TRAIN_SEED_LIMIT, add_env_arguments, env_kwargs_from_args
from train.families import FAMILIES, BatchEvaluator, Space
from train.files import atomic_write_text, json_default
from train.search import (
    BIN_RATIO,
    RATE_RANGE,
    SCREEN_RANGE,
    Point,
    front,
    interpolate,
    search,
)
from train.tune import (
    RACE_EPISODES,
    SCREEN_EPISODES,
    TABLE_RATES,
    TUNE_SEED,
    _rounds,
    _screen,
    _slice_init,
    _space_seed,
    _validate,
    prescreen_evaluators,
    race_of,
)

__all__ = ["SAMPLERS", "compare", "main"]

SAMPLERS = ("race", "nsga2", "tpe")
#: The rates the Optuna samplers are held to: those of the project's rate bins, which reach a
#: little beyond RATE_RANGE so that its ends are interpolated.
SPAN = (RATE_RANGE[0] / BIN_RATIO**2, RATE_RANGE[1] * BIN_RATIO**2)
#: Rates at which the envelopes are compared.
N_RATES = 64


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def initial_points(space: Space, label: str, seed: int) -> np.ndarray:
    """The unit coordinates :func:`search` starts from (the old grid's points and its scrambled
    Sobol sample), from a zero-round run with a stub evaluator, so that they are its own."""

    def stub(params):
        zero = np.zeros((len(params), 1))
        return {"broadcast_rate": zero + 1.0, "nav_ideal_error_mean": zero, "return_mean": zero}

    res = search(space, stub, rounds=0, seed=_space_seed(seed, label),
                 init=_slice_init(label, space.N))  # fmt: skip
    return np.stack([p.u for p in res.points])


def run_project(space, fam, ev, scr, seed: int, *, race: bool = False) -> tuple[list, int, int]:
    """The search's points, how many candidates it screened, and how many it raced out."""
    R = 1 if space.dim == 1 else _rounds(space.dim, 1.5)  # as train.tune.tune
    # tune's race; a run of fewer than 48 episodes races on a third of them, so that it races.
    heat = race_of(ev, fam, min(RACE_EPISODES, len(ev.seeds) // 3)) if race else None
    rates = _screen(scr, fam, prescreen_evaluators(scr))
    proposed = []

    def screen(params):
        proposed.append(len(params))
        return rates(params)

    res = search(space, lambda p: ev(fam, p), rounds=R, seed=_space_seed(seed, space.label),
                 init=_slice_init(space.label, space.N), race=heat, screen=screen)  # fmt: skip
    return res.points, sum(proposed), res.raced_out


def run_optuna(sampler_name: str, space, fam, ev, scr, *, budget: int, init: np.ndarray,
               seed: int, batch: int) -> tuple[list[Point], float]:
    """The points of an Optuna study of ``budget`` fully evaluated points, and the seconds spent
    inside Optuna (ask and tell)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    s = _space_seed(seed, space.label)
    sampler = (optuna.samplers.NSGAIISampler(population_size=batch, seed=s)
               if sampler_name == "nsga2" else optuna.samplers.TPESampler(seed=s))  # fmt: skip
    study = optuna.create_study(directions=["minimize", "minimize"], sampler=sampler)
    names = [f"u{i}" for i in range(space.dim)]
    dists = {n: optuna.distributions.FloatDistribution(0.0, 1.0) for n in names}
    for u in init:
        study.enqueue_trial(dict(zip(names, map(float, u), strict=True)))
    points: list[Point] = []
    in_optuna = 0.0
    batch_no = 0
    while len(points) < budget:
        t0 = time.perf_counter()
        # Never more than the budget left: a screened-out trial does not count, so the last
        # batches shrink until exactly ``budget`` points are evaluated.
        trials = [study.ask(dists) for _ in range(min(batch, budget - len(points)))]
        in_optuna += time.perf_counter() - t0
        us = np.array([[t.params[n] for n in names] for t in trials])
        params = space.decode(us)
        m = {key: v.mean(1) for key, v in scr(fam, params).items()}
        keep = np.flatnonzero((m["broadcast_rate"] >= SCREEN_RANGE[0])
                              & (m["broadcast_rate"] <= SCREEN_RANGE[1]))  # fmt: skip
        if len(keep):
            for key, v in ev(fam, params[keep]).items():
                m[key][keep] = v.mean(1)
        rate, err, ret = m["broadcast_rate"], m["nav_ideal_error_mean"], m["return_mean"]
        t0 = time.perf_counter()
        for k, t in enumerate(trials):
            if not (rate[k] > 0 and math.isfinite(err[k])):
                study.tell(t, state=optuna.trial.TrialState.FAIL)
                continue
            t.set_constraint("rate_low", math.log(SPAN[0] / rate[k]))
            t.set_constraint("rate_high", math.log(rate[k] / SPAN[1]))
            study.tell(t, [math.log(rate[k]), float(err[k])])
        in_optuna += time.perf_counter() - t0
        for k in keep:
            points.append(Point(space.label, us[k], params[k], float(rate[k]), float(err[k]),
                                float(ret[k]), batch_no))  # fmt: skip
        batch_no += 1
    return points, in_optuna


def _relative(ref: list[Point], other: list[Point]) -> dict:
    """other / ref - 1 of the two envelopes at N_RATES log-spaced rates over RATE_RANGE."""
    d = np.array([interpolate(other, float(r)) / interpolate(ref, float(r)) - 1.0
                  for r in np.geomspace(*RATE_RANGE, N_RATES)])  # fmt: skip
    d = d[np.isfinite(d)]
    if not len(d):
        return {"median": math.nan, "max": math.nan, "min": math.nan, "rates": 0}
    return {"median": float(np.median(d)), "max": float(d.max()), "min": float(d.min()),
            "rates": len(d)}  # fmt: skip


def compare(env_kwargs: dict, *, spaces=("decaying@native", "combined@native"),
            samplers=SAMPLERS, episodes: int = 48, validation_episodes: int = 100,
            seed: int = TUNE_SEED, batch: int = 64, threads: int = 1, progress=_log) -> dict:
    """Every method on every space (see the module docstring); JSON-ready numbers."""
    if seed < 0 or seed + episodes + validation_episodes > TRAIN_SEED_LIMIT:
        raise ValueError(f"--seed/--episodes: training seeds must lie in [0, {TRAIN_SEED_LIMIT})")
    seeds = list(range(seed, seed + episodes))
    vseeds = list(range(seed + episodes, seed + episodes + validation_episodes))
    ev = BatchEvaluator(env_kwargs, seeds, threads=threads)
    scr = BatchEvaluator(env_kwargs, seeds[-SCREEN_EPISODES:], threads=threads)  # as tune
    out: dict = {"env_kwargs": env_kwargs, "episodes": episodes, "seeds": [seeds[0], seeds[-1] + 1],
                 "validation_seeds": [vseeds[0], vseeds[-1] + 1], "batch": batch,
                 "table_rates": list(TABLE_RATES), "span": list(SPAN), "spaces": {}}  # fmt: skip
    for label in spaces:
        fam = FAMILIES[label]
        space = Space(fam, ev.N)
        runs: dict[str, dict] = {}
        for name in ("project", *samplers):
            n0, s0, t0 = ev.points_evaluated, scr.points_evaluated, time.perf_counter()
            raced_out = None
            if name in ("project", "race"):
                pts, proposed, raced_out = run_project(space, fam, ev, scr, seed,
                                                       race=name == "race")  # fmt: skip
                in_optuna = None
            else:
                pts, in_optuna = run_optuna(name, space, fam, ev, scr, budget=runs["project"]
                                            ["points"], init=initial_points(space, label, seed),
                                            seed=seed, batch=batch)  # fmt: skip
            full = ev.points_evaluated - n0 if raced_out is None else len(pts)
            screened = (scr.points_evaluated - s0 if raced_out is None
                        else proposed - raced_out) - full  # fmt: skip
            runs[name] = {"points": full, "screened_out": screened, "raced_out": raced_out,
                          "seconds": time.perf_counter() - t0, "optuna_seconds": in_optuna,
                          "all": pts}  # fmt: skip
            if progress is not None:
                progress(f"{label} {name}: {runs[name]['points']} points (+"
                         f"{runs[name]['screened_out']} screened out) in "
                         f"{runs[name]['seconds']:.0f} s")  # fmt: skip
        t0 = time.perf_counter()
        cands = {name: front(r.pop("all")) for name, r in runs.items()}
        valid = _validate(env_kwargs, [p for c in cands.values() for p in c], vseeds, threads)
        for name, r in runs.items():
            r["train_front"] = cands[name]
            r["front"] = front([valid[id(p)] for p in cands[name]])
            r["candidates"] = len(cands[name])
            r["envelope"] = {str(x): interpolate(r["front"], x) for x in TABLE_RATES}
            # A front that stops short of a rate has no envelope there: not a comparison.
            r["rates_covered"] = sum(math.isfinite(interpolate(r["front"], float(x)))
                                     for x in np.geomspace(*RATE_RANGE, N_RATES))  # fmt: skip
        rel = {name: _relative(runs["project"]["front"], runs[name]["front"])
               for name in samplers}  # fmt: skip
        rel_train = {name: _relative(runs["project"]["train_front"], runs[name]["train_front"])
                     for name in samplers}  # fmt: skip
        out["spaces"][label] = {"dim": space.dim, "methods": runs, "relative": rel,
                                "relative_training": rel_train,
                                "validation_seconds": time.perf_counter() - t0}  # fmt: skip
        if progress is not None:
            progress(f"{label}: validation in {time.perf_counter() - t0:.0f} s")
    return out


def format_table(data: dict) -> str:
    rates = data["table_rates"]
    head = (f"{'space':<18}{'method':<9}" + "".join(f"{r:>9.3g}" for r in rates)
            + f"{'points':>8}{'screened':>9}{'seconds':>9}{'covered':>8}{'rel. median':>12}"
            f"{'max':>8}{'min':>8}")  # fmt: skip
    lines = [f"validated envelope (error) at rate [/s]; rel. = method / project - 1 over "
             f"{N_RATES} rates in [{RATE_RANGE[0]}, {RATE_RANGE[1]}] /s", head, "-" * len(head)]
    for label, sp in data["spaces"].items():
        for name, r in sp["methods"].items():
            vals = "".join(f"{r['envelope'][str(x)]:9.4f}" for x in rates)
            rel = sp["relative"].get(name)
            tail = ("" if rel is None else f"{100 * rel['median']:+11.2f}%"
                    f"{100 * rel['max']:+7.2f}%{100 * rel['min']:+7.2f}%")  # fmt: skip
            lines.append(f"{label:<18}{name:<9}{vals}{r['points']:>8}{r['screened_out']:>9}"
                         f"{r['seconds']:>9.0f}{r['rates_covered']:>8}{tail}")  # fmt: skip
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.tuning_search",
                                 description=__doc__.split("\n\n")[0],
                                 epilog="\n\n".join(__doc__.split("\n\n")[1:]),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    add_env_arguments(ap)
    ap.add_argument("--spaces", nargs="+", default=["decaying@native", "combined@native"],
                    choices=list(FAMILIES), metavar="FAMILY@MODE")
    ap.add_argument("--samplers", nargs="+", default=list(SAMPLERS), choices=SAMPLERS)
    ap.add_argument("--episodes", type=int, default=48, help="training episodes per point (48)")
    ap.add_argument("--validation-episodes", type=int, default=100,
                    help="further training episodes the fronts are re-evaluated on (100)")
    ap.add_argument("--seed", type=int, default=TUNE_SEED,
                    help=f"first training seed ({TUNE_SEED})")
    ap.add_argument("--batch", type=int, default=64,
                    help="Optuna trials asked and evaluated at once; NSGA-II's population (64)")
    ap.add_argument("--threads", type=int, default=1, help="integrator threads (1)")
    ap.add_argument("--json", metavar="PATH", help="write the results here")
    return ap


def main(argv=None) -> dict:
    import optuna

    args = build_parser().parse_args(argv)
    data = compare(env_kwargs_from_args(args), spaces=args.spaces, samplers=args.samplers,
                   episodes=args.episodes, validation_episodes=args.validation_episodes,
                   seed=args.seed, batch=args.batch, threads=args.threads)  # fmt: skip
    data["optuna_version"] = optuna.__version__
    data["command"] = "python -m benchmarks.tuning_search " + " ".join(
        argv if argv is not None else sys.argv[1:])
    print(format_table(data))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.json, json.dumps(data, indent=1, default=json_default))
    return data


if __name__ == "__main__":
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    main()
