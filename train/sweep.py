"""``python -m train.sweep``: training runs (seeds, reward prices, env options, PPO settings) as
Ray Tune trials, on a local Ray or on a cluster.

``python -m train.sweep --seeds 0 1 --comm-cost 0.25 0.5 --timesteps 8192 --episodes 10 --out DIR``

runs four trials (2 prices x 2 seeds). Every trial trains one policy (``--trainer sb3``:
``train.ppo``, SB3 PPO with the project's VecEnv) for ``--timesteps`` agent-steps (as
``python -m train``), then evaluates it with ``train.evaluate`` on ``--episodes`` held-out
episodes (seeds from ``EVAL_SEED = 10**6``) at the trial's reward weights.

**Trials.** The product of ``--grid FIELD=V1,V2,...`` (repeatable; any :class:`PPOConfig` field,
each value parsed with the field's type: ``--grid learning_rate=1e-4,3e-4``, ``--grid
normalize=true,false``, ``--grid net_arch=64x64,128`` for lists, ``--grid
'channel=["delay:0.05", null]'`` as a JSON array), ``--comm-cost`` and ``--seeds``; a grid field
of a single value just sets it. ``--env-kwargs JSON`` sets environment options for every trial
(``{"scenario": "consensus", "scenario_kwargs": {"num_agents": 6}}``; PPOConfig's env fields such
as ``scenario``, ``channel``, ``decision_period`` go to those fields, the rest to
``PPOConfig.env_kwargs``). Each trial fixes its torch threads (``torch_threads``, default 1, and
the core's ``threads`` 1) and is seeded, so its row is reproducible on the same machine.

**Random search.** ``--sample FIELD=DIST:LO:HI`` (repeatable; ``DIST`` one of Ray Tune's sample
domains ``uniform``, ``loguniform``, ``randint``, ``lograndint``, over a numeric PPOConfig field)
with ``--num-samples N`` draws N points with a generator seeded by ``--sample-seed``, crossed
with the grid, the prices and the seeds. The points are drawn up front, not by a searcher that
watches results, so a sweep is the same on any cluster, in any order and after a resume.

**Adaptive search.** ``--search optuna`` hands the ``--sample`` space to Tune's
``OptunaSearch`` (TPE, seeded by ``--sample-seed``; ``SEARCHERS`` maps a name to a searcher
factory) for ``--num-samples`` points in rounds of ``--search-batch``. Each point's trials (its
``--seeds``) run as Tune trials; each is scored by its mean return on ``--select-episodes``
*training* episodes (seeds from ``train.evaluate.SELECT_SEED``), and the searcher is told a
point's score (the mean over its seeds) before the next round. It never sees the held-out
episodes, so the best point's held-out row (``results.json``'s ``search.best.heldout``) is an
honest estimate. A Tune searcher driven by the scheduler (``Tuner(search_alg=...)``) would
suggest from whichever trials finished first; the rounds make the suggestions depend only on the
earlier rounds' scores, so a search is the same at any parallelism, and ``--resume`` rebuilds
the searcher and replays the finished rounds from their rows (no searcher state to save). A
search is over one configuration: one value per ``--grid`` field and one price (returns at two
prices are not comparable).

**The reference.** Before the trials, once per environment configuration (the front file's key:
the network and everything but the reward weights, ``train.front.env_key``) and not once per
trial, the shipped tuned front (``train/fronts/<scenario>.json``) is evaluated on the same held-out
episodes (``train.tune.front_results``). Each trial's row gets its paired difference to that lower
envelope at its own broadcast rate (``Envelope.paired_difference``: mean, 95 % interval,
relative), as ``python -m train`` reports it. A configuration without a shipped front (another
scenario, a channel, ...) has no reference: its rows say so (``reference_reason`` names the
``python -m train.tune`` command that would write one); nothing weaker is put in its place.
``--target-episodes K`` also runs the main job's search for the best analytic point at each
trial's own rate (``train.tune.tune_at_rate`` on K training episodes, then
``own_rate_comparison``): per trial, because every trial has its own rate (default 0: off).

**Results** in ``--out DIR``: ``results.json`` (``trials``: one row per trial; ``aggregate``: per
configuration, the mean and 95 % t-interval over its seeds; ``references``; ``failed``; with
``--search``, ``search``: every point's score and the best point with its held-out aggregate),
``results.csv`` and ``aggregate.csv``, ``pareto.png`` (with matplotlib: every trial, the mean
over seeds with its intervals, the tuned envelope), ``sweep.json`` (the sweep's definition),
``trials/<key>.json`` (each finished trial's row), ``runs/<key>/`` (each trial's model and
train.ppo run folder), ``references/`` and ``ray/`` (Tune's own experiment folders).

**Where it runs.** With ``--address`` (or ``RAY_ADDRESS``) on that cluster (every node needs
navenv installed, and ``DIR`` on a shared file system for the models; the rows come back to the
driver through Tune either way); without, a local Ray started in the process with this machine's
CPUs (``--num-cpus``). Each trial asks for ``--cpus-per-trial`` CPUs (default 1).

**Faults and resuming.** A trial whose worker process dies is retried (Tune's
``FailureConfig(max_failures=--max-failures)``, from the start: a trial is seeded, so a retry
gives the same row). Every finished trial's row is written to ``DIR/trials/<key>.json``
(atomically) the moment it completes, by the driver (Tune's result callback) and by the worker
itself; ``<key>`` is a hash of everything that defines the trial. ``--resume DIR`` (or the same
command again) reads ``DIR/sweep.json`` and runs only the trials without a row, so completed
trials never run twice and are never lost, whether the driver was interrupted, a node died or
trials failed past their retries; a worker that finds its row already written reports it
without training.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import difflib
import hashlib
import io
import itertools
import json
import math
import os
import pickle
import sys
import time
import typing
from pathlib import Path
from typing import Any

from navenv.errors import InvalidArgumentError
from train.files import atomic_write, atomic_write_text, json_default

__all__ = [
    "GridError",
    "aggregate",
    "build_parser",
    "compute_reference",
    "main",
    "parse_grid",
    "run_trial",
    "sweep",
    "trial_specs",
]

#: Format of ``sweep.json`` and of the rows.
FORMAT = 1
TRAINERS = ("sb3", "rllib", "mappo")
#: PPOConfig fields the sweep sets through its own flags, not through ``--grid``.
OWN_FLAGS = {
    "seed": "--seeds",
    "total_timesteps": "--timesteps",
    "comm_cost": "--comm-cost",
    "env_kwargs": "--env-kwargs",
    "run_dir": "--out (each trial has its own run folder)",
    "resume_from": "--resume (a sweep resumes by trial)",
}
#: What a trial sets differently from PPOConfig's defaults (``--grid`` overrides any of them):
#: only the final model is needed, so no periodic evaluations, checkpoints or baselines.
TRIAL_DEFAULTS = {
    "eval_every": 10**12,
    "checkpoint_every": 10**12,
    "baselines": False,
    "progress_bar": False,
    "overwrite": True,
}
#: The keys of sweep.json that define its trials (the rest say where and how they run).
DEFINING = (
    "trainer",
    "grid",
    "sample",
    "num_samples",
    "sample_seed",
    "search",
    "search_batch",
    "select_episodes",
    "env_kwargs",
    "seeds",
    "comm_cost",
    "timesteps",
    "episodes",
    "target_episodes",
)
#: Test hooks (read by the driver, passed to the trials): every attempt to run a trial (a
#: trainer call, unless a later hook kills it first) appends the trial's key to the attempt log;
#: the first attempt that creates the crash-once file kills its own worker process
#: (``os._exit``); the first that creates the hold-once file writes ``key pid`` into it and
#: sleeps for ``HOLD_SECONDS``, so that a test can kill its worker from outside while it runs.
ATTEMPT_LOG_ENV = "NAVENV_SWEEP_ATTEMPT_LOG"
CRASH_ONCE_ENV = "NAVENV_SWEEP_CRASH_ONCE"
HOLD_ONCE_ENV = "NAVENV_SWEEP_HOLD_ONCE"
HOLD_SECONDS = 120.0
_HOOKS = {"attempt_log": ATTEMPT_LOG_ENV, "crash_once": CRASH_ONCE_ENV,
          "hold_once": HOLD_ONCE_ENV}
#: Scalars of train.evaluate's result copied into a row (each with its ``_ci95``).
METRICS = (
    "broadcast_rate",
    "nav_ideal_error_mean",
    "return_mean",
    "real_nav_error_mean",
    "nav_ideal_error_max",
)


class GridError(InvalidArgumentError):
    """A ``--grid`` item that names no PPOConfig field, or a value of the wrong type."""


# -- the grid -----------------------------------------------------------------------------------
def _field_types() -> dict[str, Any]:
    from train.ppo_config import _field_types

    return _field_types()


def _parse_value(item: str, name: str, text: str, tp):
    from train.ppo_config import _split_optional

    inner, optional = _split_optional(tp)
    where = f"--grid {item!r}: {name}"
    if optional and text.lower() in ("none", "null"):
        return None
    if inner is bool:
        low = text.lower()
        if low in ("true", "1", "yes", "on"):
            return True
        if low in ("false", "0", "no", "off"):
            return False
        raise GridError(f"{where} is a boolean: expected true or false, got {text!r}")
    if inner is int:
        try:
            return int(text)
        except ValueError:
            try:
                v = float(text)
            except ValueError:
                v = math.nan
            if math.isfinite(v) and v == int(v):
                return int(v)  # 1e6
            raise GridError(f"{where} is an integer: cannot read {text!r}") from None
    if inner is float:
        try:
            return float(text)
        except ValueError:
            raise GridError(f"{where} is a number: cannot read {text!r}") from None
    if inner is str:
        return text
    if typing.get_origin(inner) is list:
        (elem,) = typing.get_args(inner)
        parts = [p for p in text.replace("x", " ").split()]
        try:
            return [elem(p) for p in parts]
        except ValueError:
            raise GridError(
                f"{where} is a list of {elem.__name__}: write each value as "
                f"64x64 (layers joined by x), got {text!r}"
            ) from None
    raise GridError(
        f"{where} is a {tp}: give its values as a JSON array, e.g. --grid '{name}=[...]'"
    )


def parse_grid(items) -> dict[str, list]:
    """``["FIELD=V1,V2", ...]`` -> ``{field: [values]}`` in order, each value of the field's type
    (``FIELD=[JSON, ...]``: a JSON array of values). :class:`GridError` names a wrong field."""
    from train.ppo_config import PPOConfig, _coerce

    hints = _field_types()
    allowed = [f.name for f in dataclasses.fields(PPOConfig) if f.name not in OWN_FLAGS]
    out: dict[str, list] = {}
    for item in items or ():
        name, sep, text = item.partition("=")
        field = name.strip().replace("-", "_")
        if not sep or not field or not text.strip():
            raise GridError(f"--grid {item!r}: expected FIELD=V1,V2,... (a PPOConfig field)")
        if field in OWN_FLAGS:
            raise GridError(f"--grid {item!r}: {field} is set by {OWN_FLAGS[field]}, not --grid")
        if field not in hints:
            close = difflib.get_close_matches(field, allowed, n=3)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise GridError(
                f"--grid {item!r}: {name.strip()!r} is not a PPOConfig field{hint}; "
                f"valid fields are {allowed}"
            )
        if field in out:
            raise GridError(f"--grid {item!r}: {field} is given twice")
        text = text.strip()
        if text.startswith("["):
            try:
                raw = json.loads(text)
            except ValueError as exc:
                raise GridError(f"--grid {item!r}: not a JSON array ({exc})") from None
            try:
                values = [_coerce(field, v, hints[field]) for v in raw]
            except ValueError as exc:
                raise GridError(f"--grid {item!r}: {exc}") from None
        else:
            values = [_parse_value(item, field, v.strip(), hints[field]) for v in text.split(",")]
        if not values:
            raise GridError(f"--grid {item!r}: no values")
        canon = [json.dumps(v, sort_keys=True) for v in values]
        if len(set(canon)) != len(canon):
            raise GridError(f"--grid {item!r}: a value is given twice")
        out[field] = values
    return out


#: ``--sample`` distributions: Ray Tune's sample domains (``tune.uniform`` ...), by name.
SAMPLE_DISTRIBUTIONS = ("uniform", "loguniform", "randint", "lograndint")


def parse_sample(items) -> dict[str, list]:
    """``["FIELD=DIST:LO:HI", ...]`` -> ``{field: [dist, lo, hi]}`` (a float or int PPOConfig
    field; ``randint`` draws integers in ``[LO, HI)``, as Tune's domains do)."""
    from train.ppo_config import _split_optional

    hints = _field_types()
    out: dict[str, list] = {}
    for item in items or ():
        name, sep, text = item.partition("=")
        field = name.strip().replace("-", "_")
        parts = text.split(":")
        if not sep or len(parts) != 3 or parts[0] not in SAMPLE_DISTRIBUTIONS:
            raise GridError(f"--sample {item!r}: expected FIELD=DIST:LO:HI with DIST one of "
                            f"{list(SAMPLE_DISTRIBUTIONS)}, e.g. "
                            "learning_rate=loguniform:1e-4:1e-3")
        if field in OWN_FLAGS:
            raise GridError(f"--sample {item!r}: {field} is set by {OWN_FLAGS[field]}")
        tp = _split_optional(hints[field])[0] if field in hints else None
        want = int if parts[0].endswith("randint") else float
        if tp not in (int, float) or (want is int and tp is not int):
            raise GridError(f"--sample {item!r}: {field!r} is not a{'n int' if want is int else ''}"
                            f" numeric PPOConfig field")
        try:
            lo, hi = want(float(parts[1])), want(float(parts[2]))
        except ValueError:
            raise GridError(f"--sample {item!r}: LO and HI must be numbers") from None
        if not lo < hi or (parts[0].startswith("log") and lo <= 0):
            raise GridError(f"--sample {item!r}: expected 0 < LO < HI for log scales, LO < HI "
                            "otherwise")
        if field in out:
            raise GridError(f"--sample {item!r}: {field} is given twice")
        out[field] = [parts[0], lo, hi]
    return out


def sampled_points(sample: dict, num_samples: int, seed: int) -> list[dict]:
    """``num_samples`` points drawn up front from Ray Tune's sample domains (``tune.uniform``,
    ``tune.loguniform``, ``tune.randint``, ``tune.lograndint``) with a generator seeded by
    ``seed``: the same points on every machine and in every order, so the sweep resumes and its
    rows are reproducible (Tune's random search, materialised)."""
    if not sample or num_samples < 1:
        return [{}]
    import numpy as np
    from ray import tune

    rng = np.random.RandomState(seed)
    cols = {}
    for field, (dist, lo, hi) in sample.items():
        values = getattr(tune, dist)(lo, hi).sample(size=num_samples, random_state=rng)
        cast = int if dist.endswith("randint") else float
        cols[field] = [cast(v) for v in np.atleast_1d(values)]
    return [{f: cols[f][k] for f in sample} for k in range(num_samples)]


def split_env_kwargs(env: dict) -> dict:
    """``--env-kwargs`` as PPOConfig values: its env fields (scenario, channel, ...) as fields,
    the rest in ``env_kwargs``."""
    from train.ppo_config import _ENV_FIELDS

    if not isinstance(env, dict):
        raise InvalidArgumentError(f"--env-kwargs: expected a JSON object, got {env!r}")
    if "comm_cost" in env:
        raise InvalidArgumentError("--env-kwargs: give comm_cost with --comm-cost")
    if "action_mode" in env:
        raise InvalidArgumentError("--env-kwargs: give action_mode with --grid action_mode=...")
    fields = {k: v for k, v in env.items() if k in _ENV_FIELDS}
    rest = {k: v for k, v in env.items() if k not in _ENV_FIELDS}
    return {**fields, "env_kwargs": rest}


# -- the trials ---------------------------------------------------------------------------------
def _digest(obj) -> str:
    text = json.dumps(obj, sort_keys=True, default=json_default, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _short(v) -> str:
    if isinstance(v, list):
        return "x".join(map(str, v))
    if isinstance(v, float):
        return f"{v:.6g}"  # a drawn or suggested value: its label, not its digits
    return str(v)


def trial_specs(spec: dict, points: list[dict] | None = None, first: int = 0) -> list[dict]:
    """The trials of a sweep definition (see :func:`sweep`), in order: grid point, price, seed.
    Each is ``{"key", "group", "label", "trainer", "grid", "ppo", "episodes", ...}``, its
    PPOConfig values checked. A search (``spec["search"]``) has no trials of its own: they are
    those of the searcher's ``points``, numbered from ``first``."""
    from train.ppo_config import PPOConfig

    if spec["trainer"] not in TRAINERS:
        raise InvalidArgumentError(f"--trainer: expected one of {TRAINERS}, got {spec['trainer']}")
    env_fields = split_env_kwargs(spec["env_kwargs"])
    grid = spec["grid"]
    sample = spec.get("sample") or {}
    clash = sorted(set(grid) & set(sample))
    if clash:
        raise InvalidArgumentError(f"--grid and --sample both set {clash}")
    searching = bool(spec.get("search"))
    if searching:
        check_search(spec)
        draws = list(points or ())
    else:
        draws = sampled_points(sample, spec.get("num_samples", 0), spec.get("sample_seed", 0))
    select = int(spec.get("select_episodes") or 0)
    prices = spec["comm_cost"] if spec["comm_cost"] else [None]
    out = []
    for combo, (index, drawn) in itertools.product(
        itertools.product(*grid.values()), enumerate(draws, start=first)
    ):
        point = {**dict(zip(grid, combo, strict=True)), **drawn}
        for price in prices:
            for seed in spec["seeds"]:
                ppo = {
                    **TRIAL_DEFAULTS,
                    **env_fields,
                    **point,
                    "seed": int(seed),
                    "total_timesteps": int(spec["timesteps"]),
                }
                if price is not None:
                    ppo["comm_cost"] = float(price)
                defining = {
                    "trainer": spec["trainer"],
                    "ppo": ppo,
                    "episodes": spec["episodes"],
                    "target_episodes": spec["target_episodes"],
                    "format": FORMAT,
                }
                if select:  # absent otherwise: the keys of earlier sweeps stay
                    defining["select_episodes"] = select
                if searching:  # a searcher may suggest a point twice: each is its own trial
                    defining["search_point"] = index
                group = {**defining, "ppo": {k: v for k, v in ppo.items() if k != "seed"}}
                varying = {k: v for k, v in point.items() if k in sample or len(grid[k]) > 1}
                shown = {**varying, **({"comm_cost": price} if price is not None else {})}
                label = ",".join(f"{k}={_short(v)}" for k, v in shown.items())
                if sample:
                    label = f"{'point' if searching else 'sample'}={index}," + label
                label = f"{label},seed={seed}" if label else f"seed={seed}"
                trial = {
                    "key": _digest(defining),
                    "group": _digest(group),
                    "label": label,
                    "trainer": spec["trainer"],
                    "grid": point,
                    "comm_cost": price,
                    "seed": int(seed),
                    "ppo": ppo,
                    "episodes": spec["episodes"],
                    "target_episodes": spec["target_episodes"],
                    "select_episodes": select,
                    "point": index,
                }
                try:
                    cfg = PPOConfig(**ppo).validate()
                except (TypeError, ValueError) as exc:
                    raise InvalidArgumentError(f"trial {label}: {exc}") from None
                trial["eval_env"], trial["reference"] = _env_of(cfg, spec["episodes"])
                out.append(trial)
    keys = [t["key"] for t in out]
    if len(set(keys)) != len(keys):  # pragma: no cover - the grid's values are distinct
        raise InvalidArgumentError("two trials of the sweep are the same")
    return out


def _env_of(cfg, episodes: int) -> tuple[dict, str]:
    """The evaluation env keywords of a trial (its reward weights included, no action mode) and
    the id of its reference (the front's key of the env, and the episodes)."""
    from train.front import _REWARD_KEYS, env_key
    from train.ppo_config import env_kwargs

    kw = env_kwargs(cfg)
    kw.pop("action_mode")
    ref_kw = {k: v for k, v in kw.items() if k not in _REWARD_KEYS}
    try:
        key = env_key(ref_kw)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(f"environment {kw}: {exc}") from None
    return kw, _digest({"env_key": key, "episodes": episodes})


# -- the reference ------------------------------------------------------------------------------
def reference_env(eval_env: dict) -> dict:
    from train.front import _REWARD_KEYS

    return {k: v for k, v in eval_env.items() if k not in _REWARD_KEYS}


def compute_reference(env_kwargs: dict, episodes: int, *, threads: int = 1) -> dict:
    """The shipped tuned front of ``env_kwargs`` (``train.front``) evaluated on ``episodes``
    held-out episodes: ``{"available": True, "envelope", "front", "data", ...}``, or
    ``{"available": False, "reason"}`` when no front file belongs to the configuration."""
    from train.evaluate import EVAL_SEED
    from train.front import StaleFrontError, default_front_path, load_front
    from train.tune import front_results

    path = default_front_path(env_kwargs)
    base = {"env_kwargs": env_kwargs, "episodes": episodes}
    try:
        data = load_front(path, env_kwargs)
    except StaleFrontError as exc:
        return {**base, "available": False, "reason": str(exc)}
    t0 = time.perf_counter()
    _, env = front_results(data, episodes, EVAL_SEED, env_kwargs=env_kwargs, threads=threads)
    return {
        **base,
        "available": True,
        "front": str(path),
        "envelope": env,
        "data": data,
        "points": env.points(),
        "rate_range": list(env.rate_range),
        "seconds": time.perf_counter() - t0,
    }


def _reference_summary(ref: dict) -> dict:
    keep = (
        "available",
        "env_kwargs",
        "episodes",
        "front",
        "reason",
        "rate_range",
        "seconds",
        "points",
    )
    return {k: ref[k] for k in keep if k in ref}


def _references(trials: list[dict], out: Path, threads: int, log) -> dict:
    """Every reference the trials need, from ``out/references`` or computed (as Ray tasks, in
    parallel) and written there."""
    import ray

    folder = out / "references"
    folder.mkdir(parents=True, exist_ok=True)
    refs, todo = {}, {}
    for t in trials:
        rid = t["reference"]
        if rid in refs or rid in todo:
            continue
        path = folder / f"{rid}.pkl"
        if path.exists():
            with open(path, "rb") as fh:
                refs[rid] = pickle.load(fh)  # our own output folder
            continue
        todo[rid] = reference_env(t["eval_env"])
    if todo:
        log(
            f"evaluating the tuned front for {len(todo)} env configuration(s) on "
            f"{trials[0]['episodes']} held-out episodes"
        )
        task = ray.remote(num_cpus=threads)(compute_reference)
        futures = {
            rid: task.remote(kw, trials[0]["episodes"], threads=threads) for rid, kw in todo.items()
        }
        for rid, fut in futures.items():
            ref = ray.get(fut)
            atomic_write(folder / f"{rid}.pkl", lambda fh, r=ref: pickle.dump(r, fh))
            refs[rid] = ref
    for ref in refs.values():
        if not ref["available"]:
            log(f"no reference for {ref['env_kwargs']}: {ref['reason']}")
    return refs


# -- one trial ----------------------------------------------------------------------------------
def _train_sb3(trial: dict, run_dir: Path) -> tuple[str, dict]:
    from train.ppo import PPOConfig, train

    cfg = PPOConfig(**trial["ppo"], run_dir=str(run_dir))
    run = Path(train(cfg))
    resolved = json.loads((run / "config.json").read_text())
    model = run / "model.zip"
    return f"sb3:{model}", {
        "model": str(model),
        "agent_steps": resolved["total_timesteps"],
        "comm_cost": resolved["comm_cost"],
        "torch_threads": resolved["torch_threads"],
    }


def _train_rllib(trial: dict, run_dir: Path) -> tuple[str, dict]:
    """RLlib's multi-agent PPO (``train.rllib``, one module shared by the agents, as SB3's MLP
    is) with the PPOConfig fields both PPOs have: the learning rate, the hidden layers, the
    epochs, the minibatch, the rollout (``n_steps x num_envs`` env steps per iteration), the
    discount, GAE lambda, clipping, entropy and value coefficients, gradient clipping."""
    import torch

    from train import rllib as trl
    from train.ppo_config import PPOConfig

    cfg = PPOConfig(**trial["ppo"]).validate()
    kw, _, price = _trial_env(cfg)
    torch.set_num_threads(cfg.torch_threads)
    extra = {"gamma": cfg.gamma, "lambda_": cfg.gae_lambda, "clip_param": cfg.clip_range,
             "entropy_coeff": cfg.ent_coef, "vf_loss_coeff": cfg.vf_coef,
             "grad_clip": cfg.max_grad_norm}  # fmt: skip
    meta = trl.train(kw, timesteps=cfg.total_timesteps, out=run_dir,
                     seed=cfg.seed, log=None, lr=cfg.learning_rate, hidden=cfg.net_arch,
                     batch=cfg.n_steps * cfg.num_envs, minibatch=cfg.batch_size,
                     epochs=cfg.n_epochs, training=extra)  # fmt: skip
    return f"rllib:{run_dir}", {
        "model": str(run_dir),
        "agent_steps": meta["agent_steps"],
        "comm_cost": price,
        "torch_threads": cfg.torch_threads,
    }


def _trial_env(cfg) -> tuple[dict, int, float]:
    """The env keywords of a trial's PPOConfig, its number of agents and its price of a
    broadcast (the env's default resolved), from one env core."""
    from navenv.env_core import NCSCore
    from train.ppo_config import env_kwargs

    kw = env_kwargs(cfg)
    core = NCSCore(1, **kw)
    return kw, core.N, float(core.cfg.comm_cost)


def _train_mappo(trial: dict, run_dir: Path) -> tuple[str, dict]:
    """The project's own PPO with a centralized critic (``train.mappo``, on the batched core)
    with the PPOConfig fields it shares: the rollout (``num_envs`` copies x ``n_steps``), the
    epochs, the minibatch (as a number of minibatches of the rollout), the learning rate, the
    discount, GAE lambda, clipping, entropy and value coefficients, gradient clipping, the
    actor's hidden layers and initial log std."""
    from train.mappo import MAPPOConfig
    from train.mappo import train as mappo_train
    from train.ppo_config import PPOConfig

    cfg = PPOConfig(**trial["ppo"]).validate()
    kw, N, price = _trial_env(cfg)
    kw = dict(kw)
    samples = cfg.n_steps * cfg.num_envs * N
    mcfg = MAPPOConfig(
        total_timesteps=cfg.total_timesteps, seed=cfg.seed, num_envs=cfg.num_envs,
        rollout_steps=cfg.n_steps, epochs=cfg.n_epochs,
        minibatches=max(1, samples // cfg.batch_size), learning_rate=cfg.learning_rate,
        gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range,
        ent_coef=cfg.ent_coef, vf_coef=cfg.vf_coef, max_grad_norm=cfg.max_grad_norm,
        hidden=list(cfg.net_arch), log_std_init=cfg.log_std_init,
        action_mode=kw.pop("action_mode"), scenario=kw.pop("scenario", "paper"),
        comm_cost=kw.pop("comm_cost", None), channel=kw.pop("channel", None), env_kwargs=kw,
        threads=cfg.threads, torch_threads=cfg.torch_threads, run_dir=str(run_dir),
        progress=False,
    )  # fmt: skip
    run = Path(mappo_train(mcfg))
    return f"mappo:{run}", {
        "model": str(run / "policy.pt"),
        "agent_steps": cfg.total_timesteps,
        "comm_cost": price,
        "torch_threads": cfg.torch_threads,
    }


_TRAIN = {"sb3": _train_sb3, "rllib": _train_rllib, "mappo": _train_mappo}


def run_trial(trial: dict, reference: dict | None, run_dir) -> dict:
    """Train ``trial`` in ``run_dir``, evaluate it on its held-out episodes and compare it with
    ``reference`` (:func:`compute_reference`); returns the row (JSON-ready)."""
    from train.evaluate import EVAL_SEED, SELECT_SEED, _jsonable, evaluate

    t0 = time.perf_counter()
    learned, trained = _TRAIN[trial["trainer"]](trial, Path(run_dir))
    t_train = time.perf_counter() - t0
    t1 = time.perf_counter()
    kw = trial["eval_env"]
    res = evaluate([learned], trial["episodes"], EVAL_SEED, threads=1, **kw)[learned]
    row: dict[str, Any] = {
        "key": trial["key"],
        "group": trial["group"],
        "label": trial["label"],
        "trainer": trial["trainer"],
        "seed": trial["seed"],
        "grid": trial["grid"],
        "comm_cost": trained["comm_cost"],
        "timesteps": trial["ppo"]["total_timesteps"],
        "episodes": trial["episodes"],
        "policy": learned,
        **trained,
    }
    for k in METRICS:
        row[k], row[k + "_ci95"] = res[k], res[k + "_ci95"]
    row["diverged_fraction"] = res["diverged_fraction"]
    if trial.get("select_episodes"):
        # The score a searcher sees: training episodes, never the held-out ones above.
        sel = evaluate([learned], trial["select_episodes"], SELECT_SEED, threads=1, **kw)[learned]
        row["select_episodes"] = trial["select_episodes"]
        row["select_return"] = sel["return_mean"]
        row["select_rate"] = sel["broadcast_rate"]
        row["select_error"] = sel["nav_ideal_error_mean"]
    row["reference"] = trial["reference"]
    if reference is not None and reference["available"]:
        row["envelope_difference"] = reference["envelope"].paired_difference(res)
        if trial["target_episodes"]:
            row["at_own_rate"] = _own_rate(res, reference, trial)
    else:
        row["envelope_difference"] = None
        row["reference_reason"] = (reference or {}).get("reason", "no reference computed")
    row["train_seconds"] = t_train
    row["eval_seconds"] = time.perf_counter() - t1
    row["host"] = os.uname().nodename
    row["config"] = trial["ppo"]
    return _jsonable(json.loads(json.dumps(row, default=json_default)))


def _own_rate(res: dict, reference: dict, trial: dict) -> dict | None:
    """As ``train.main.comparison``: the best analytic point at the learned rate on training
    episodes, compared at the learned held-out rate through its level slice."""
    import warnings

    from train.evaluate import EVAL_SEED, evaluate
    from train.families import FAMILIES, policy_name
    from train.tune import level_slice, own_rate_comparison, tune_at_rate

    kw = trial["eval_env"]
    best = tune_at_rate(
        kw,
        float(res["broadcast_rate"]),
        reference["data"],
        episodes=trial["target_episodes"],
        threads=1,
        progress=None,
    )
    if best is None:
        return {"reason": "no analytic point within 2 % of the learned rate"}
    name = policy_name(FAMILIES[best.label.split("/")[0]], best.params)
    level = [name, *(n for n in level_slice(best) if n != name)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = evaluate(level, trial["episodes"], EVAL_SEED, threads=1, **kw)
    own = own_rate_comparison(res, results, name, level)
    return {
        "policy": name,
        "train_rate": best.rate,
        "heldout_rate": results[name]["broadcast_rate"],
        "difference": own["matched"],
        "level_slice": own["slice"],
    }


def _write_row(out: Path, row: dict) -> None:
    folder = out / "trials"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{row['key']}.json"
    if not path.exists():
        atomic_write_text(path, json.dumps(row, indent=1))


def _read_row(out: Path, key: str) -> dict | None:
    path = out / "trials" / f"{key}.json"
    try:
        row = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return row if row.get("key") == key else None


def _first(path: str | None) -> bool:
    """True for the one caller that creates ``path`` (a test hook's once-per-sweep file)."""
    if not path:
        return False
    try:
        os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return False
    return True


def _trainable(config: dict, trials=None, references=None, out=None, hooks=None,
               plugins=()) -> None:  # fmt: skip
    """The Tune function trainable: the trial ``config["trial"]`` (a key of ``trials``), reported
    once (its row as JSON)."""
    from ray import tune

    from navenv.plugins import load_plugins

    load_plugins(plugins)  # the driver's registrations, on whatever node this runs

    trial, out, hooks = trials[config["trial"]], Path(out), hooks or {}
    row = _read_row(out, trial["key"])  # finished before (a worker that died after writing)
    if row is None:
        if hooks.get("attempt_log"):
            with open(hooks["attempt_log"], "a") as fh:
                fh.write(trial["key"] + "\n")
        if _first(hooks.get("crash_once")):
            os._exit(3)  # test hook: this worker process dies, once per sweep
        if _first(hooks.get("hold_once")):
            atomic_write_text(Path(hooks["hold_once"] + ".pid"), f"{trial['key']} {os.getpid()}")
            time.sleep(HOLD_SECONDS)  # test hook: killed from outside meanwhile
        ref = (references or {}).get(trial["reference"])
        row = run_trial(trial, ref, out / "runs" / trial["key"])
        try:
            _write_row(out, row)
        except OSError:  # a worker without the driver's file system: the driver writes it
            pass
    d = row.get("envelope_difference") or {}
    tune.report(
        {
            "row_json": json.dumps(row),
            "broadcast_rate": row["broadcast_rate"],
            "nav_ideal_error_mean": row["nav_ideal_error_mean"],
            "return_mean": row["return_mean"],
            "select_return": row.get("select_return", math.nan),
            "envelope_difference": d.get("mean") if d.get("mean") is not None else math.nan,
        }
    )


# -- aggregation and output ---------------------------------------------------------------------
def aggregate(rows: list[dict]) -> list[dict]:
    """Per configuration (every trial field but the seed): the seeds, and the mean and 95 %
    t-interval over them of the rate, error, return and envelope difference."""
    from train.evaluate import _jsonable, mean_ci

    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r["group"], []).append(r)
    out = []
    for g, rs in groups.items():
        first = rs[0]
        agg: dict[str, Any] = {
            "group": g,
            "label": first["label"].rpartition(",seed=")[0] if ",seed=" in first["label"] else "",
            "trainer": first["trainer"],
            "grid": first["grid"],
            "comm_cost": first["comm_cost"],
            "seeds": [r["seed"] for r in rs],
            "n": len(rs),
            "reference": first["reference"],
        }
        for k in ("broadcast_rate", "nav_ideal_error_mean", "return_mean", "diverged_fraction"):
            agg[k], agg[k + "_ci95"] = mean_ci([r[k] for r in rs])
        if all("select_return" in r for r in rs):
            agg["select_return"], agg["select_return_ci95"] = mean_ci(
                [r["select_return"] for r in rs]
            )
        diffs = [r["envelope_difference"] for r in rs if r.get("envelope_difference")]
        diffs = [d for d in diffs if d.get("mean") is not None]
        if diffs:
            agg["envelope_difference"], agg["envelope_difference_ci95"] = mean_ci(
                [d["mean"] for d in diffs]
            )
            agg["envelope_relative"], agg["envelope_relative_ci95"] = mean_ci(
                [d["relative"] for d in diffs]
            )
            agg["envelope_difference_n"] = len(diffs)
        else:
            agg["envelope_difference"] = None
            agg["reference_reason"] = first.get("reference_reason") or (
                "every trial's rate lies outside the envelope's rate range"
            )
        out.append(_jsonable(agg))
    return out


def _csv(rows: list[dict], path: Path) -> None:
    buf = io.StringIO(newline="")
    fields = list(dict.fromkeys(k for r in rows for k in r)) or ["key"]
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def _flat(r: dict, per_trial: bool) -> dict:
    out: dict[str, Any] = {}
    for k in (
        ("key", "label", "trainer", "seed", "comm_cost")
        if per_trial
        else ("group", "label", "trainer", "comm_cost", "n")
    ):
        out[k] = r.get(k)
    if not per_trial:
        out["seeds"] = " ".join(map(str, r["seeds"]))
    for k, v in r["grid"].items():
        out[k] = _short(v)
    keys = ["broadcast_rate", "nav_ideal_error_mean", "return_mean", "diverged_fraction"]
    for k in keys:
        out[k] = r[k]
        if k + "_ci95" in r:
            out[k + "_lo"], out[k + "_hi"] = r[k + "_ci95"]
    d = r.get("envelope_difference")
    if per_trial:
        d = d or {}
        out["envelope_difference"] = d.get("mean")
        out["envelope_difference_lo"], out["envelope_difference_hi"] = d.get("ci95") or [None] * 2
        out["envelope_relative"] = d.get("relative")
        out["envelope_error"] = d.get("envelope_error")
        own = (r.get("at_own_rate") or {}).get("level_slice") or {}
        if own:
            out["own_rate_difference"] = own.get("mean")
            out["own_rate_difference_lo"], out["own_rate_difference_hi"] = own.get("ci95")
            out["own_rate_policy"] = r["at_own_rate"]["policy"]
        out["model"] = r.get("model")
        out["train_seconds"] = r.get("train_seconds")
    else:
        out["envelope_difference"] = d
        out["envelope_difference_lo"], out["envelope_difference_hi"] = (
            r.get("envelope_difference_ci95") or [None] * 2
        )
        out["envelope_relative"] = r.get("envelope_relative")
    out["reference"] = r.get("reference_reason") or r.get("reference")
    return out


def pareto_plot(rows: list[dict], agg: list[dict], refs: dict, path: Path) -> bool:
    """Broadcast rate against nav-ideal error: every trial, each configuration's mean over
    seeds with its 95 % intervals, and the tuned envelope of each reference; False without
    matplotlib."""
    try:
        import matplotlib
    except ImportError:
        return False
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10.0, 5.6), dpi=120)
    rates = [r["broadcast_rate"] for r in rows if r["broadcast_rate"]]
    x_lo, x_hi = (min(rates) / 3, max(rates) * 3) if rates else (0.3, 30.0)
    for rid, ref in refs.items():
        if not ref.get("available"):
            continue
        env = ref["envelope"]
        lo, hi = env.rate_range
        lo, hi = max(lo, x_lo), min(hi, x_hi)
        if not lo < hi:
            continue
        grid = np.geomspace(lo, hi, 400)
        ax.plot(
            grid,
            [env.at(float(r))[0] for r in grid],
            "k--",
            lw=1.0,
            label=f"tuned envelope ({ref['episodes']} held-out episodes)"
            if len(refs) == 1
            else f"tuned envelope {rid[:6]}",
        )
    colours = plt.cm.tab10(np.linspace(0, 1, 10)).tolist()
    for k, a in enumerate(agg):
        c = colours[k % 10]
        mine = [r for r in rows if r["group"] == a["group"]]
        ax.plot(
            [r["broadcast_rate"] for r in mine],
            [r["nav_ideal_error_mean"] for r in mine],
            "o",
            ms=4,
            alpha=0.45,
            color=c,
        )

        def half(key, a=a):
            m, ci = a[key], a[key + "_ci95"]
            if ci[0] is None or not math.isfinite(ci[0]):
                return 0.0
            return [[max(m - ci[0], 0.0)], [max(ci[1] - m, 0.0)]]

        ax.errorbar(
            [a["broadcast_rate"]],
            [a["nav_ideal_error_mean"]],
            xerr=half("broadcast_rate"),
            yerr=half("nav_ideal_error_mean"),
            marker="*",
            ms=13,
            color=c,
            mec="black",
            mew=0.6,
            capsize=3,
            label=f"{a['label'] or 'sweep'} (mean of {a['n']} seeds)",
        )
    ax.set_xscale("log")
    ax.set_xlim(x_lo, x_hi)
    ys = [y for line in ax.get_lines() for y in line.get_ydata() if y > 0]
    from train.evaluate import finish_pareto_plot

    finish_pareto_plot(fig, ax, ys, "nav-ideal error (mean over held-out episodes)",
                       f"train.sweep: {len(rows)} trials", path)  # fmt: skip
    return True


def write_results(out: Path, spec: dict, trials: list[dict], refs: dict, failed: list,
                  search: dict | None = None) -> dict:  # fmt: skip
    """``results.json``, ``results.csv``, ``aggregate.csv`` and ``pareto.png`` from the rows in
    ``out/trials`` (in the trials' order); a search's summary (:func:`search_rounds`) with its
    best point's held-out aggregate."""
    rows = [r for r in (_read_row(out, t["key"]) for t in trials) if r is not None]
    agg = aggregate(rows)
    missing = [t["label"] for t in trials if _read_row(out, t["key"]) is None]
    if search is not None and search.get("best"):
        best = search["best"]
        best["heldout"] = next(a for a in agg if a["group"] == best["group"])
    result = {
        "format": FORMAT,
        **({"search": search} if search is not None else {}),
        "sweep": {k: spec[k] for k in DEFINING},
        "trials": rows,
        "aggregate": agg,
        "references": {k: _reference_summary(v) for k, v in refs.items()},
        "failed": failed,
        "missing": missing,
    }
    atomic_write_text(out / "results.json", json.dumps(result, indent=1, default=json_default))
    _csv([_flat(r, True) for r in rows], out / "results.csv")
    _csv([_flat(a, False) for a in agg], out / "aggregate.csv")
    if rows:
        result["plot"] = pareto_plot(rows, agg, refs, out / "pareto.png")
    return result


def format_aggregate(agg: list[dict]) -> str:
    lines = [
        f"{'configuration':<40} {'n':>2} {'rate':>8} {'error':>9} {'return':>9}  "
        "vs tuned envelope at own rate"
    ]
    for a in agg:
        d = a.get("envelope_difference")
        if d is None:
            txt = "- (" + (a.get("reference_reason") or "")[:60] + ")"
        else:
            lo, hi = a["envelope_difference_ci95"]
            rel = a.get("envelope_relative")
            txt = f"{d:+.4g}" + (f" [{lo:+.4g}, {hi:+.4g}]" if lo is not None else "")
            txt += f" ({100 * rel:+.1f} %)" if rel is not None else ""
        lines.append(
            f"{a['label'] or '-':<40} {a['n']:>2} {a['broadcast_rate']:8.4g} "
            f"{a['nav_ideal_error_mean']:9.5g} {a['return_mean']:9.4g}  {txt}"
        )
    return "\n".join(lines)


# -- adaptive search ----------------------------------------------------------------------------
def _optuna_searcher(space: dict, seed: int, total: int):
    """Tune's ``OptunaSearch`` with a seeded TPE sampler whose random start is the first third
    of the points (2 to 10; Optuna's default of 10 would leave a search of 30 expensive trials
    random for a third of it, and one of 10 random throughout)."""
    import optuna
    from ray.tune.search.optuna import OptunaSearch

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=min(10, max(2, total // 3)))
    return OptunaSearch(space=OptunaSearch.convert_search_space(space), metric=SEARCH_METRIC,
                        mode="max", sampler=sampler)  # fmt: skip


#: ``--search`` names: a factory ``(Tune search space, seed, number of points) -> Tune
#: Searcher`` each, its sampler seeded so that the same scores give the same suggestions.
SEARCHERS = {"optuna": _optuna_searcher}
#: ``--select-episodes`` when ``--search`` is given without it.
SEARCH_SELECT_EPISODES = 20
#: What a searcher maximises: the mean over the point's seeds of the return on
#: ``select_episodes`` training episodes (from ``train.evaluate.SELECT_SEED``).
SEARCH_METRIC = "select_return"


def check_search(spec: dict) -> None:
    """Refuse a search definition that cannot score its points (:class:`InvalidArgumentError`
    naming the flag and the fix)."""
    name = spec.get("search")
    if name not in SEARCHERS:
        raise InvalidArgumentError(f"--search: expected one of {sorted(SEARCHERS)}, got {name!r}")
    if not spec.get("sample") or int(spec.get("num_samples") or 0) < 1:
        raise InvalidArgumentError(
            "--search: give the space with --sample FIELD=DIST:LO:HI and the number of points "
            "with --num-samples N"
        )
    if int(spec.get("search_batch") or 0) < 1:
        raise InvalidArgumentError("--search-batch: expected 1 or more points per round")
    if int(spec.get("select_episodes") or 0) < 1:
        raise InvalidArgumentError(
            "--search scores each point on training episodes: give --select-episodes K (K >= 1)"
        )
    several = [k for k, v in spec["grid"].items() if len(v) > 1]
    if several or len(spec.get("comm_cost") or ()) > 1:
        what = several + (["--comm-cost"] if len(spec.get("comm_cost") or ()) > 1 else [])
        raise InvalidArgumentError(
            f"--search compares returns of one configuration: {what} take several values, whose "
            "returns are not comparable; give one value each (one search per price)"
        )


def _search_space(sample: dict) -> dict:
    from ray import tune

    return {f: getattr(tune, dist)(lo, hi) for f, (dist, lo, hi) in sample.items()}


def search_rounds(spec: dict, out: Path, run, log) -> tuple[list[dict], dict]:
    """An adaptive search: rounds of ``search_batch`` points suggested by Tune's searcher
    ``spec["search"]``, each point's trials (its seeds) run by ``run(trials)``, their scores
    told to the searcher before the next round. Returns the trials and the search's summary.

    A round's suggestions depend only on the scores of the rounds before it, never on which
    trial finished first, so a search is the same at any parallelism; a resume replays the
    finished rounds from their rows (the searcher is rebuilt, not restored) and goes on as the
    uninterrupted search would. It stops at a round with a trial that has no row: the next
    suggestions would need its score (``--resume`` retries it)."""
    total, batch = int(spec["num_samples"]), int(spec["search_batch"])
    searcher = SEARCHERS[spec["search"]](_search_space(spec["sample"]), int(spec["sample_seed"]),
                                         total)  # fmt: skip
    casts = {f: int if d.endswith("randint") else float for f, (d, _, _) in spec["sample"].items()}
    trials: list[dict] = []
    points: list[dict] = []
    while len(points) < total:
        first = len(points)
        ids = [f"point-{k}" for k in range(first, min(first + batch, total))]
        suggested = [{f: casts[f](c[f]) for f in casts} for c in map(searcher.suggest, ids)]
        round_trials = trial_specs(spec, suggested, first)
        trials += round_trials
        log(f"train.sweep: round {first // batch + 1}, points {first}-{first + len(ids) - 1}")
        run(round_trials)
        rows = [_read_row(out, t["key"]) for t in round_trials]
        if any(r is None for r in rows):
            log("train.sweep: the search stops here: a trial of this round has no row")
            points += [{"point": first + k, "config": c} for k, c in enumerate(suggested)]
            break
        point_of = {t["key"]: t["point"] for t in round_trials}
        for k, (tid, config) in enumerate(zip(ids, suggested, strict=True)):
            (agg,) = aggregate([r for r in rows if point_of[r["key"]] == first + k])
            searcher.on_trial_complete(tid, {SEARCH_METRIC: agg[SEARCH_METRIC]})
            points.append({"point": first + k, "config": config, "group": agg["group"],
                           SEARCH_METRIC: agg[SEARCH_METRIC]})  # fmt: skip
    scored = [p for p in points if SEARCH_METRIC in p]
    best = max(scored, key=lambda p: p[SEARCH_METRIC]) if scored else None
    return trials, {"searcher": spec["search"], "metric": SEARCH_METRIC, "points": points,
                    "complete": len(scored) == total, "best": best}  # fmt: skip


# -- the sweep ----------------------------------------------------------------------------------
def sweep(
    spec: dict,
    out,
    *,
    address: str | None = None,
    num_cpus: int | None = None,
    cpus_per_trial: int = 1,
    max_failures: int = 2,
    max_concurrent: int | None = None,
    verbose: int = 1,
    log=None,
) -> dict:
    """Run the trials of ``spec`` (the keys of ``DEFINING``) that have no row in ``out`` yet,
    as Ray Tune trials; returns ``results.json``'s content (see the module docstring)."""
    from train.ray_map import connect

    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    out = Path(out).resolve()
    spec = json.loads(json.dumps({k: spec.get(k, _DEFAULTS[k]) for k in DEFINING}))
    searching = bool(spec["search"])
    trials = [] if searching else trial_specs(spec)
    out.mkdir(parents=True, exist_ok=True)
    saved = out / "sweep.json"
    if saved.exists():
        old = json.loads(saved.read_text())
        diff = [k for k in DEFINING if old.get(k, _DEFAULTS.get(k)) != spec[k]]
        if diff:
            raise InvalidArgumentError(
                f"{out} holds another sweep (it differs in {diff}); use another --out, or "
                f"--resume {out} to continue that one"
            )
    atomic_write_text(
        saved, json.dumps({"format": FORMAT, **{k: spec[k] for k in DEFINING}}, indent=1)
    )
    if searching:
        log(f"train.sweep: searching {sorted(spec['sample'])} with {spec['search']}, "
            f"{spec['num_samples']} points in rounds of {spec['search_batch']}; results in {out}")
    else:
        todo = [t for t in trials if _read_row(out, t["key"]) is None]
        log(
            f"train.sweep: {len(trials)} trials, {len(trials) - len(todo)} already done, "
            f"{len(todo)} to run; results in {out}"
        )
    connected = started = False
    failed: list[dict] = []
    refs: dict = {}
    search: dict | None = None

    def run(batch: list[dict]) -> None:
        """The trials of ``batch`` without a row, as Tune trials (Ray started on first need)."""
        nonlocal connected, started
        todo = [t for t in batch if _read_row(out, t["key"]) is None]
        cached = all((out / "references" / f"{t['reference']}.pkl").exists() for t in batch)
        if (todo or not cached) and not connected:  # a finished sweep needs no Ray
            started, connected = connect(address, num_cpus), True
        refs.update(_references(batch, out, cpus_per_trial, log))
        if todo:
            failed.extend(_run_trials(todo, refs, out, cpus_per_trial=cpus_per_trial,
                                      max_failures=max_failures, max_concurrent=max_concurrent,
                                      verbose=verbose))  # fmt: skip

    try:
        if searching:
            trials, search = search_rounds(spec, out, run, log)
        else:
            run(trials)
    finally:
        result = write_results(out, spec, trials, refs, failed, search)
        if started:
            import ray

            ray.shutdown()
    return result


def _run_trials(todo: list[dict], refs: dict, out: Path, *, cpus_per_trial: int,
                max_failures: int, max_concurrent: int | None,
                verbose: int) -> list[dict]:  # fmt: skip
    """Run ``todo`` as one Tune experiment (retries, rows written as they come); the trials
    that failed past their retries without a row."""
    from ray import tune

    from navenv.plugins import loaded_plugins

    hooks = {k: os.environ.get(v) for k, v in _HOOKS.items()}
    # The trials' definitions travel in the object store; Tune's config is the key.
    trainable = tune.with_resources(
        tune.with_parameters(
            _trainable,
            trials={t["key"]: t for t in todo},
            references={t["reference"]: refs.get(t["reference"]) for t in todo},
            out=str(out),
            hooks=hooks,
            plugins=loaded_plugins(),
        ),
        {"cpu": cpus_per_trial},
    )

    def name(trial) -> str:
        return f"trial-{trial.config['trial']}"

    tuner = tune.Tuner(
        trainable,
        param_space={"trial": tune.grid_search([t["key"] for t in todo])},
        tune_config=tune.TuneConfig(
            max_concurrent_trials=max_concurrent,
            trial_name_creator=name,
            trial_dirname_creator=name,
        ),
        run_config=tune.RunConfig(
            name=f"sweep-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}",
            storage_path=str(out / "ray"),
            verbose=verbose,
            failure_config=tune.FailureConfig(max_failures=max_failures),
            callbacks=[_row_writer(out)],
        ),
    )
    failed = []
    for res in tuner.fit():
        if res.error is not None:
            t = next(t for t in todo if t["key"] == res.config["trial"])
            if _read_row(out, t["key"]) is None:
                failed.append(
                    {"key": t["key"], "label": t["label"], "error": repr(res.error)[:2000]}
                )
    return failed


def _row_writer(out: Path):
    """A Tune callback (driver side) that writes each trial's row into ``out/trials`` as soon as
    Tune has its result."""
    from ray import tune

    class RowWriter(tune.Callback):
        def on_trial_result(self, iteration, trials, trial, result, **info):
            text = result.get("row_json")
            if text:
                _write_row(out, json.loads(text))

    return RowWriter()


# -- command line -------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m train.sweep``."""
    ap = argparse.ArgumentParser(
        prog="python -m train.sweep",
        description="Training runs (seeds, broadcast prices, env options, PPOConfig grids) as Ray "
        "Tune trials on a local Ray or a cluster, each evaluated on held-out episodes against the "
        "tuned analytic envelope; one row per trial, aggregates over seeds, a Pareto plot.",
        epilog="Trial-defining flags left out take their defaults (with --resume: the sweep's).",
    )
    d = ap.add_argument_group("trials (saved in DIR/sweep.json)")
    d.add_argument("--trainer", choices=TRAINERS,
                   help="sb3: train.ppo (default); rllib: train.rllib, RLlib's multi-agent PPO; "
                   "mappo: train.mappo, the project's PPO with a centralized critic on the "
                   "batched core (both with the PPOConfig fields they share; rllib needs "
                   "ray[rllib])")
    d.add_argument(
        "--grid",
        action="append",
        metavar="FIELD=V1,V2,...",
        help="values of a PPOConfig field (repeatable; the trials are the product); "
        "lists as 64x64, any field as a JSON array FIELD=[...]",
    )
    d.add_argument(
        "--sample",
        action="append",
        metavar="FIELD=DIST:LO:HI",
        help="random search: draw --num-samples values of a numeric PPOConfig field from Ray "
        f"Tune's domain DIST ({', '.join(SAMPLE_DISTRIBUTIONS)}; repeatable; crossed with "
        "--grid, prices and seeds), drawn up front with --sample-seed",
    )
    d.add_argument("--num-samples", type=int, metavar="N",
                   help="points drawn by --sample (with --search: points suggested)")
    d.add_argument("--sample-seed", type=int, metavar="S",
                   help="seed of the --sample draws, or of the --search sampler (default 0)")
    d.add_argument("--search", choices=sorted(SEARCHERS),
                   help="adaptive search over the --sample space with Tune's searcher "
                   "(optuna: OptunaSearch, TPE): rounds of --search-batch points, each scored "
                   "by its return on --select-episodes training episodes (mean over --seeds) "
                   "before the next round; one configuration (one value per --grid field, one "
                   "price)")
    d.add_argument("--search-batch", type=int, metavar="B",
                   help="points per round of --search (default 2; the rounds, not the "
                   "scheduling, fix the suggestions)")
    d.add_argument("--select-episodes", type=int, metavar="K",
                   help="training episodes (seeds from 700,000) that score each trial for "
                   "--search (default 20 with --search, else 0: none)")
    d.add_argument(
        "--env-kwargs",
        metavar="JSON",
        help="environment options for every trial "
        "(scenario, scenario_kwargs, channel, decision_period, ...)",
    )
    d.add_argument("--seeds", type=int, nargs="+", metavar="S", help="training seeds (default 0)")
    d.add_argument(
        "--comm-cost",
        type=float,
        nargs="+",
        metavar="C",
        help="prices of a broadcast (the env's comm_cost; default: the env's)",
    )
    d.add_argument(
        "--timesteps",
        type=int,
        metavar="N",
        help="agent-steps per trial, as python -m train (default 1,000,000)",
    )
    d.add_argument(
        "--episodes", type=int, metavar="K", help="held-out evaluation episodes (default 100)"
    )
    d.add_argument(
        "--target-episodes",
        type=int,
        metavar="K",
        help="training episodes of the search for "
        "the best analytic point at each trial's own rate, as python -m train "
        "(default 0: off; the envelope difference is always reported)",
    )
    r = ap.add_argument_group("where and how")
    r.add_argument("--out", metavar="DIR", help="results folder (default results/sweep)")
    r.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                   help="import MODULE first, here and in every trial (its registered "
                   "scenarios, uncertainties, channels; repeatable; navenv.plugins)")
    r.add_argument(
        "--resume",
        metavar="DIR",
        help="continue the sweep in DIR: its trials without a row run, the others never again",
    )
    r.add_argument(
        "--address",
        help="address of an existing Ray cluster (default: RAY_ADDRESS, "
        "else a local Ray in this process)",
    )
    r.add_argument(
        "--num-cpus", type=int, metavar="N", help="CPUs of the local Ray (default: this machine's)"
    )
    r.add_argument(
        "--cpus-per-trial", type=int, default=1, metavar="N", help="CPUs each trial reserves"
    )
    r.add_argument(
        "--max-failures",
        type=int,
        metavar="N",
        default=2,
        help="retries of a trial whose worker dies or that raises",
    )
    r.add_argument(
        "--max-concurrent",
        type=int,
        metavar="N",
        help="trials at once (default: as the CPUs allow)",
    )
    r.add_argument("--verbose", type=int, default=1, metavar="V", help="Tune's verbosity (0-3)")
    return ap


_DEFAULTS = {
    "trainer": "sb3",
    "grid": {},
    "sample": {},
    "num_samples": 0,
    "sample_seed": 0,
    "search": None,
    "search_batch": 2,
    "select_episodes": 0,
    "env_kwargs": {},
    "seeds": [0],
    "comm_cost": None,
    "timesteps": 1_000_000,
    "episodes": 100,
    "target_episodes": 0,
}


def _spec_from_args(args, ap) -> tuple[dict, Path]:
    given: dict[str, Any] = {}
    try:
        if args.grid is not None:
            given["grid"] = parse_grid(args.grid)
        if args.sample is not None:
            given["sample"] = parse_sample(args.sample)
        if args.env_kwargs is not None:
            try:
                given["env_kwargs"] = json.loads(args.env_kwargs)
            except ValueError as exc:
                raise InvalidArgumentError(f"--env-kwargs: not JSON ({exc})") from None
            split_env_kwargs(given["env_kwargs"])
    except InvalidArgumentError as exc:
        ap.error(str(exc))
    for k in ("trainer", "seeds", "comm_cost", "timesteps", "episodes", "target_episodes",
              "num_samples", "sample_seed", "search", "search_batch", "select_episodes"):
        if getattr(args, k) is not None:
            given[k] = getattr(args, k)
    if given.get("search") and "select_episodes" not in given and args.resume is None:
        given["select_episodes"] = SEARCH_SELECT_EPISODES
    for k in ("timesteps", "episodes"):
        if k in given and given[k] < 1:
            ap.error(f"--{k}: expected a positive number, got {given[k]}")
    if given.get("target_episodes", 0) < 0:
        ap.error("--target-episodes: expected 0 or more")
    if given.get("select_episodes", 0) < 0:
        ap.error("--select-episodes: expected 0 or more")
    if given.get("sample") and given.get("num_samples", 0) < 1:
        ap.error("--sample: give --num-samples N (N >= 1), the number of points to draw")
    if given.get("num_samples") and not given.get("sample"):
        ap.error("--num-samples: give the fields to draw with --sample FIELD=DIST:LO:HI")
    if given.get("search_batch") is not None and not given.get("search"):
        ap.error("--search-batch: only with --search")
    if "seeds" in given and len(set(given["seeds"])) != len(given["seeds"]):
        ap.error("--seeds: a seed is given twice")
    if "comm_cost" in given and len(set(given["comm_cost"])) != len(given["comm_cost"]):
        ap.error("--comm-cost: a price is given twice")
    if args.resume is not None:
        if args.out is not None and Path(args.out).resolve() != Path(args.resume).resolve():
            ap.error("--resume DIR continues the sweep in DIR: leave --out out")
        out = Path(args.resume)
        path = out / "sweep.json"
        if not path.exists():
            ap.error(f"--resume {out}: no sweep there ({path} is missing)")
        saved = json.loads(path.read_text())
        diff = [k for k in given if json.dumps(given[k]) != json.dumps(saved.get(k))]
        if diff:
            ap.error(f"--resume {out}: the sweep there has other {diff}; leave those flags out")
        return {k: saved.get(k, _DEFAULTS[k]) for k in DEFINING}, out
    return {**_DEFAULTS, **given}, Path(args.out or "results/sweep")


def main(argv=None) -> dict:
    """Run (or resume) the sweep of the CLI arguments and print its aggregate; the result."""
    from navenv.plugins import load_plugins

    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        load_plugins(args.plugin)
    except InvalidArgumentError as exc:
        ap.error(str(exc))
    spec, out = _spec_from_args(args, ap)
    try:
        import ray  # noqa: F401
    except ImportError:
        ap.error('needs Ray Tune: pip install -e ".[ray]" (or pip install "ray[tune]")')
    try:
        if spec["search"]:
            check_search(spec)
        trial_specs(spec)  # every trial's configuration checked before Ray starts
        result = sweep(
            spec,
            out,
            address=args.address,
            num_cpus=args.num_cpus,
            cpus_per_trial=args.cpus_per_trial,
            max_failures=args.max_failures,
            max_concurrent=args.max_concurrent,
            verbose=args.verbose,
        )
    except InvalidArgumentError as exc:
        ap.error(str(exc))
    print(format_aggregate(result["aggregate"]))
    best = (result.get("search") or {}).get("best")
    if best:
        print(f"best of the search by {SEARCH_METRIC} (training episodes): point "
              f"{best['point']} {best['config']}, {SEARCH_METRIC} {best[SEARCH_METRIC]:.4g}; "
              f"held-out return {best['heldout']['return_mean']:.4g}")
    print(
        f"{len(result['trials'])} trial rows in {Path(out) / 'results.json'} (and "
        f"results.csv, aggregate.csv{', pareto.png' if result.get('plot') else ''})"
    )
    if result["failed"] or result["missing"] or not (result.get("search") or {}).get(
        "complete", True
    ):
        raise SystemExit(
            f"train.sweep: {len(result['missing'])} trial(s) without a row "
            f"({len(result['failed'])} failed past their retries); run again with "
            f"--resume {out}"
        )
    return result


if __name__ == "__main__":
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    main()
