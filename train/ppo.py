"""Train one PPO policy (stable-baselines3) shared by every agent of the ncs_v0 network.

``python -m train.ppo [--config FILE.toml] [--total-timesteps N] [--seed S] [--run-dir DIR] ...``

Every field of :class:`PPOConfig` is a command-line flag (``--total-timesteps`` for
``total_timesteps``; booleans as ``--normalize / --no-normalize``; ``--help`` lists them with
their documentation). ``--config FILE`` reads a TOML file whose top-level keys are field names
(``env_kwargs`` a table); the command line overrides it, and it overrides the defaults.

The environment is :class:`train.vecenv.NCSVecEnv` over one batched core with ``num_envs``
copies, each agent of each copy an SB3 sub-env, wrapped in ``VecMonitor`` and, with
``normalize``, ``VecNormalize`` (observations and rewards). The run folder holds:

=====================  ===========================================================
``config.json``        the resolved configuration (a :class:`PPOConfig`, env defaults filled)
``run.json``           environment keywords, observation layout, library versions
``seed.txt``           the seed
``model.zip``          the final model (``PPO.load``)
``vecnormalize.pkl``   the final normalisation statistics (with ``normalize``)
``evaluations.json``   every periodic evaluation (held-out seeds, deterministic policy)
``baselines.json``     analytic baselines on the same episodes and reward weights
``checkpoints/``       ``model_<steps>_steps.zip`` (+ ``vecnormalize_<steps>_steps.pkl``): the
                       weights; ``resume_<steps>_steps.pkl``: everything to resume from
``tb/``                TensorBoard logs (``eval/*`` holds the periodic evaluations)
=====================  ===========================================================

Files are written atomically (a temporary file, then ``os.replace``). Two runs with the same
configuration on the same machine give bit-identical parameters.

**Checkpoints and resuming.** Every ``checkpoint_every`` timesteps, at the first rollout
boundary after that many (after PPO's update, before the next rollout is collected, where
nothing is in flight), the run writes the model (and VecNormalize) for users who want the
weights, then ``resume_<steps>_steps.pkl``: one self-contained file (a header with a SHA-256
digest, then a pickle) that holds the model and optimizer, PPO's counters, last observation and
episode buffers, the whole VecEnv stack (the core's copies, random generators and counters,
VecMonitor's accumulators, VecNormalize's statistics and running returns), the Python, NumPy
and torch random states, the evaluation history and SB3's pending log values. ``--resume-from
CHECKPOINT`` (that file, its ``model_<steps>_steps.zip``, or a run folder for its newest
checkpoint) continues the run to ``total_timesteps``, by default in the checkpoint's run folder;
it ends with parameters, optimizer state, evaluations and checkpoints bit-identical to the run
that was never stopped. On the command line the other fields default to the checkpoint's
configuration; the fields that shape training must equal it (``CheckpointError`` names the
ones that differ). A checkpoint is a pickle: resume only from files you trust.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import datetime as _dt
import hashlib
import importlib.util
import io
import inspect
import itertools
import json
import math
import os
import pickle
import random
import re
import shutil
import sys
import types
import typing
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from navenv.errors import InvalidArgumentError
from train.files import atomic_write, json_default

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "CheckpointError",
    "CheckpointNotFoundError",
    "PPOConfig",
    "analytic_baselines",
    "build_parser",
    "constant_eps_baselines",
    "env_kwargs",
    "evaluate_core",
    "load_checkpoint",
    "load_config_file",
    "main",
    "parse_config",
    "resume",
    "train",
]

#: Files and folders a run writes; ``--overwrite`` removes exactly these from the run folder.
RUN_ARTIFACTS = ("config.json", "run.json", "seed.txt", "model.zip", "vecnormalize.pkl",
                 "evaluations.json", "baselines.json", "checkpoints", "tb")  # fmt: skip
#: First seed of the held-out evaluation episodes (train.evaluate's convention: evaluation seeds
#: start at 10**6, training seeds stay below).
EVAL_SEED = 1_000_000
#: Analytic families evaluated by ``train.evaluate`` at the start of a run (``baseline_sweeps``).
DEFAULT_SWEEPS = ("event:0.01..2:12", "decaying:0.02..0.5:6,1,0.5", "state:0.02..0.5:6,0.2")


class CheckpointError(InvalidArgumentError):
    """A checkpoint cannot be resumed from: not a train.ppo checkpoint, damaged, or of a
    different configuration. The message names the file."""


class CheckpointNotFoundError(CheckpointError, FileNotFoundError):
    """The checkpoint to resume from does not exist (or a folder holds none)."""


@dataclass
class PPOConfig:
    """Configuration of a PPO run (every field is a command-line flag and a TOML key)."""

    # -- run ------------------------------------------------------------------------------
    total_timesteps: int = 1_000_000
    """Environment steps to train for, counted per agent (SB3's timesteps: copies x agents x
    decisions)."""
    seed: int = 0
    """Seed of everything: Python, NumPy, torch, SB3 and the training environment."""
    run_dir: str | None = None
    """Run folder; default ``runs/<scenario>-<action_mode>-s<seed>-<date-time>`` (when resuming:
    the checkpoint's run folder)."""
    resume_from: str | None = None
    """Resume from this checkpoint (``RUN/checkpoints/resume_<steps>_steps.pkl``, its
    ``model_<steps>_steps.zip``, or a run folder for its newest): the run continues to
    total_timesteps and ends bit-identical to one that was never stopped. The fields that shape
    training must equal the checkpoint's (on the command line they default to them)."""
    overwrite: bool = False
    """Allow a non-empty run folder: the files of an earlier run are removed first."""
    progress_bar: bool = True
    """Show SB3's progress bar (only when tqdm and rich are installed)."""
    torch_threads: int = 1
    """``torch.set_num_threads``: intra-op threads of the policy (bit-identical runs need the
    same value)."""
    device: str = "cpu"
    """torch device of the policy."""
    verbose: int = 0
    """SB3 verbosity (0: silent, 1: training statistics on stdout)."""
    # -- environment ----------------------------------------------------------------------
    num_envs: int = 16
    """Network copies stepped together by the batched core (SB3 sees copies x agents
    sub-envs)."""
    threads: int = 1
    """Integrator threads of the core (results do not depend on it)."""
    action_mode: str = "threshold"
    """``threshold`` (each decision sets the event threshold) or ``broadcast`` (each decision
    broadcasts or not)."""
    scenario: str | None = "paper"
    """Scenario name (navenv.scenarios); ``none`` builds the network from ``graph``,
    ``num_agents`` and ``uncertainty`` directly."""
    uncertainty: str | None = None
    """Uncertainty name (e.g. ``quadratic``, ``paper_I``, ``paper_II``); None: the default."""
    num_agents: int | None = None
    """Number of agents (scenarios that take it, or ``scenario none``); None: the default."""
    graph: str | None = None
    """Graph name (scenarios that take it, or ``scenario none``); None: the default."""
    decision_period: float | None = None
    """Seconds between decisions; None: the environment's default (0.05)."""
    max_cycles: int | None = None
    """Decisions per episode; None: the environment's horizon (10 s)."""
    comm_cost: float | None = None
    """Price of one broadcast in the reward; None: the environment's default."""
    error_weight: float | None = None
    """Weight of the navigator-ideal error in the reward; None: the environment's default."""
    channel: str | None = None
    """Communication channel (navenv.channels name, e.g. ``delay:0.05+bernoulli:0.2``); None:
    every broadcast arrives at once."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Further environment keywords (``reward_scope``, ``eps_min``, ``horizon``,
    ``scenario_kwargs``, ...); JSON on the command line, a table in TOML."""
    # -- PPO ------------------------------------------------------------------------------
    learning_rate: float = 3e-4
    """Adam learning rate."""
    n_steps: int = 64
    """Steps per sub-env per rollout (a rollout holds n_steps x copies x agents samples)."""
    batch_size: int = 1024
    """Minibatch size."""
    n_epochs: int = 10
    """Passes over each rollout."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_range: float = 0.2
    """PPO clipping parameter."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient."""
    vf_coef: float = 0.5
    """Value loss coefficient."""
    max_grad_norm: float = 0.5
    """Gradient clipping norm."""
    net_arch: list[int] = field(default_factory=lambda: [64, 64])
    """Hidden layer sizes of the policy and value networks (separate networks)."""
    log_std_init: float = -0.5
    """Initial log standard deviation of the Gaussian policy (threshold mode)."""
    normalize: bool = True
    """Wrap in VecNormalize (running mean / std of observations and of discounted returns)."""
    # -- evaluation and checkpoints -------------------------------------------------------
    eval_every: int = 100_000
    """Evaluate the deterministic policy every this many timesteps (0: only at the start and
    the end)."""
    eval_episodes: int = 16
    """Episodes per evaluation (batched copies of the evaluation core)."""
    eval_seed: int = EVAL_SEED
    """First seed of the held-out evaluation episodes (episode b draws from eval_seed + b; the
    same episodes for every run, disjoint from the training copies' seeds)."""
    baselines: bool = True
    """Evaluate analytic baselines on the evaluation episodes at the start (a constant-eps grid,
    and ``baseline_sweeps`` when train.evaluate is available); logged as eval/baseline_*."""
    baseline_sweeps: list[str] = field(default_factory=lambda: list(DEFAULT_SWEEPS))
    """Sweeps of analytic families for train.evaluate (its FAMILY:LO..HI:COUNT grammar);
    ``none`` for only the built-in constant-eps grid."""
    checkpoint_every: int = 200_000
    """Save a checkpoint every this many timesteps (0: none)."""

    # -- helpers ----------------------------------------------------------------------------
    def validate(self) -> PPOConfig:
        """Raise ValueError for an impossible configuration; returns self."""
        pos = ("total_timesteps", "num_envs", "threads", "n_steps", "batch_size", "n_epochs",
               "eval_episodes", "torch_threads")  # fmt: skip
        for name in pos:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: expected a positive int, got {v!r}")
        for name in ("eval_every", "checkpoint_every", "seed", "verbose", "eval_seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{name}: expected a non-negative int, got {v!r}")
        if self.action_mode not in ("threshold", "broadcast"):
            raise ValueError(
                f"action_mode: expected 'threshold' or 'broadcast', got {self.action_mode!r}"
            )
        if not (0.0 < self.gamma <= 1.0 and 0.0 <= self.gae_lambda <= 1.0):
            raise ValueError(f"gamma in (0, 1] and gae_lambda in [0, 1] required, got "
                             f"{self.gamma}, {self.gae_lambda}")  # fmt: skip
        if not (self.learning_rate > 0 and math.isfinite(self.learning_rate)):
            raise ValueError(f"learning_rate: expected a positive number, got {self.learning_rate}")
        if not self.net_arch or any(isinstance(h, bool) or not isinstance(h, int) or h < 1
                                    for h in self.net_arch):  # fmt: skip
            raise ValueError(f"net_arch: expected positive layer sizes, got {self.net_arch!r}")
        if not isinstance(self.env_kwargs, dict):
            raise ValueError(f"env_kwargs: expected a table / dict, got {self.env_kwargs!r}")
        if (self.seed < self.eval_seed + self.eval_episodes
                and self.eval_seed < self.seed + self.num_envs):  # fmt: skip
            raise ValueError(
                f"the training copies' seeds [{self.seed}, {self.seed + self.num_envs}) overlap "
                f"the evaluation seeds [{self.eval_seed}, {self.eval_seed + self.eval_episodes}): "
                f"keep training seeds below {self.eval_seed - self.num_envs + 1} or move "
                "--eval-seed"
            )
        if self.baseline_sweeps == ["none"]:
            self.baseline_sweeps = []
        if isinstance(self.resume_from, os.PathLike):
            self.resume_from = os.fspath(self.resume_from)
        if self.resume_from is not None and not isinstance(self.resume_from, str):
            raise ValueError(f"resume_from: expected a path, got {self.resume_from!r}")
        clash = sorted(set(self.env_kwargs) & set(_ENV_FIELDS))
        if clash:
            raise ValueError(f"env_kwargs: set {clash} with their own options, not in env_kwargs")
        return self

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


#: Config fields that are environment keywords (they may not also appear in env_kwargs).
_ENV_FIELDS = ("action_mode", "scenario", "uncertainty", "num_agents", "graph", "decision_period",
               "max_cycles", "comm_cost", "error_weight", "channel")  # fmt: skip


# -- command line and TOML ----------------------------------------------------------------------
def field_docs(cls=PPOConfig) -> dict[str, str]:
    """The docstring under each field of a dataclass (read from its source)."""
    try:
        tree = ast.parse(inspect.getsource(cls))
    except (OSError, TypeError):  # pragma: no cover - source unavailable (frozen app)
        return {}
    body = tree.body[0].body
    docs = {}
    for node, nxt in itertools.pairwise(body):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)):  # fmt: skip
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _field_types() -> dict[str, Any]:
    return typing.get_type_hints(PPOConfig)


def _split_optional(tp) -> tuple[Any, bool]:
    """``(inner type, is optional)`` for ``X | None``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0], True
    return tp, False


def _coerce(name: str, value, tp):
    """Check / convert a TOML or JSON value for field ``name`` of type ``tp``."""
    inner, optional = _split_optional(tp)
    if value is None or (optional and isinstance(value, str) and value.lower() == "none"):
        if optional:
            return None
        raise ValueError(f"{name}: may not be none")
    origin = typing.get_origin(inner)
    if inner is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{name}: expected true or false, got {value!r}")
        return value
    if inner is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{name}: expected an integer, got {value!r}")
        return value
    if inner is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{name}: expected a number, got {value!r}")
        return float(value)
    if inner is str:
        if not isinstance(value, str):
            raise ValueError(f"{name}: expected a string, got {value!r}")
        return value
    if origin is list:
        (item,) = typing.get_args(inner)
        if not isinstance(value, list | tuple):
            raise ValueError(f"{name}: expected a list, got {value!r}")
        return [_coerce(f"{name}[{k}]", v, item) for k, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise ValueError(f"{name}: expected a table, got {value!r}")
        return dict(value)
    raise TypeError(f"{name}: unsupported field type {tp!r}")  # pragma: no cover


def _cli_type(name: str, tp) -> Callable[[str], Any]:
    inner, optional = _split_optional(tp)

    def convert(text: str):
        if optional and text.lower() == "none":
            return None
        if inner is int:
            return int(text)
        if inner is float:
            return float(text)
        if typing.get_origin(inner) is dict:
            value = json.loads(text)
            if not isinstance(value, dict):
                raise ValueError("expected a JSON object")
            return value
        return text

    convert.__name__ = getattr(inner, "__name__", name)
    return convert


def build_parser() -> argparse.ArgumentParser:
    """One flag per :class:`PPOConfig` field (defaults suppressed: unset flags stay unset)."""
    ap = argparse.ArgumentParser(
        prog="python -m train.ppo", description=(__doc__ or "").splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter, argument_default=argparse.SUPPRESS,
    )  # fmt: skip
    ap.add_argument("--config", metavar="FILE", help="TOML file of field values (the flags "
                    "override it)")  # fmt: skip
    ap.add_argument("--plugin", action="append", metavar="MODULE",
                    help="import MODULE first, for the scenarios, uncertainties and channels it "
                    "registers (repeatable; navenv.plugins)")  # fmt: skip
    docs = field_docs()
    hints = _field_types()
    for f in dataclasses.fields(PPOConfig):
        flag = "--" + f.name.replace("_", "-")
        tp = hints[f.name]
        inner, optional = _split_optional(tp)
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        help_ = docs.get(f.name, "") + f" (default: {default!r})"
        help_ = help_.replace("%", "%%")
        if inner is bool:
            ap.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, help=help_)
        elif typing.get_origin(inner) is list:
            (item,) = typing.get_args(inner)
            ap.add_argument(flag, dest=f.name, nargs="+", type=item,
                            metavar="N" if item is int else "SPEC", help=help_)  # fmt: skip
        else:
            metavar = "JSON" if typing.get_origin(inner) is dict else f.name.upper()
            ap.add_argument(flag, dest=f.name, type=_cli_type(f.name, tp), metavar=metavar,
                            help=help_ + (" ('none' for None)" if optional else ""))  # fmt: skip
    return ap


def load_config_file(path) -> dict:
    """Field values from a TOML file (keys are field names, ``-`` or ``_``), checked."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except FileNotFoundError:
        raise FileNotFoundError(f"--config: no such file {str(path)!r}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"--config {path}: not valid TOML: {exc}") from None
    hints = _field_types()
    out = {}
    for key, value in raw.items():
        name = key.replace("-", "_")
        if name not in hints:
            raise ValueError(f"--config {path}: unknown key {key!r}; valid are {sorted(hints)}")
        out[name] = _coerce(name, value, hints[name])
    return out


def parse_config(argv: list[str] | None = None) -> PPOConfig:
    """A :class:`PPOConfig` from the command line (defaults < ``--config`` TOML < flags)."""
    ap = build_parser()
    ns = vars(ap.parse_args(argv))
    from navenv.plugins import load_plugins

    try:
        load_plugins(ns.pop("plugin", None) or ())
    except InvalidArgumentError as exc:
        ap.error(str(exc))
    values: dict[str, Any] = {}
    cfg_file = ns.pop("config", None)
    if cfg_file is not None:
        try:
            values.update(load_config_file(cfg_file))
        except (ValueError, FileNotFoundError) as exc:
            ap.error(str(exc))
    values.update(ns)
    resume_from = values.get("resume_from")
    if resume_from is not None:
        # Resuming: the checkpoint's configuration is the default of every field.
        try:
            saved = load_checkpoint(resume_from)["config"]
        except CheckpointError as exc:
            ap.error(str(exc))
        values = {**_checkpoint_defaults(saved), **values}
    try:
        return PPOConfig(**values).validate()
    except ValueError as exc:
        ap.error(str(exc))
        raise  # pragma: no cover - ap.error exits


# -- environment --------------------------------------------------------------------------------
def env_kwargs(cfg: PPOConfig) -> dict:
    """Keywords of the environment core for ``cfg`` (None fields are left to the env)."""
    kw = dict(cfg.env_kwargs)
    pieces = {k: getattr(cfg, k) for k in ("uncertainty", "num_agents", "graph")
              if getattr(cfg, k) is not None}  # fmt: skip
    if cfg.scenario is not None:
        kw["scenario"] = cfg.scenario
        if pieces:
            skw = dict(kw.get("scenario_kwargs") or {})
            skw.update(pieces)
            kw["scenario_kwargs"] = skw
    else:
        kw.update(pieces)
    kw["action_mode"] = cfg.action_mode
    for k in ("decision_period", "max_cycles", "comm_cost", "error_weight", "channel"):
        if getattr(cfg, k) is not None:
            kw[k] = getattr(cfg, k)
    return kw


def _make_core(cfg: PPOConfig, num_envs: int, autoreset: bool):
    from navenv.env_core import NCSCore

    kw = env_kwargs(cfg)
    try:
        return NCSCore(num_envs, autoreset=autoreset, threads=cfg.threads, **kw)
    except TypeError as exc:
        hint = ""
        if cfg.scenario is not None and any(k in str(exc) for k in ("num_agents", "graph",
                                                                     "uncertainty")):  # fmt: skip
            hint = (f"; scenario {cfg.scenario!r} does not take that option: choose a scenario "
                    "that does (e.g. consensus) or --scenario none")  # fmt: skip
        raise ValueError(f"environment configuration {kw}: {exc}{hint}") from exc


def _resolved(cfg: PPOConfig, core, run_dir: Path) -> PPOConfig:
    c = core.cfg
    return dataclasses.replace(
        cfg, run_dir=str(run_dir), decision_period=c.decision_period, max_cycles=c.max_cycles,
        comm_cost=c.comm_cost, error_weight=c.error_weight,
    )  # fmt: skip


# -- evaluation ---------------------------------------------------------------------------------
def evaluate_core(core, act: Callable[[np.ndarray], np.ndarray], seed: int) -> dict:
    """Run every copy of ``core`` (built with ``autoreset=False``) for one episode with the
    policy ``act(obs (B, N, D)) -> actions`` from ``reset(seed=seed)``.

    Returns the mean over copies of: the episode return per agent, the broadcast rate (per
    agent per second, the t = 0 broadcasts included), the time mean of the navigator-ideal
    error over the episode, over ``t <= 2 s`` (transient) and ``t > 2 s`` (steady state; NaN
    when the horizon is shorter), and the fraction of diverged episodes.
    """
    if core.autoreset:
        raise ValueError("evaluate_core: needs a core built with autoreset=False")
    obs, info = core.reset(seed=seed)
    B, N = core.B, core.N
    ret = np.zeros((B, N))
    err = np.zeros((B, 2))
    cnt = np.zeros((B, 2))
    done = np.zeros(B, dtype=bool)
    diverged = np.zeros(B, dtype=bool)
    while not done.all():
        obs, rew, term, trunc, info = core.step(act(obs))
        live = ~done
        ret[live] += rew[live]
        steady = (info["time"][:, 0] > 2.0 + 1e-9).astype(int)
        e = info["nav_ideal_error"][:, 0]
        err[live, steady[live]] += e[live]
        cnt[live, steady[live]] += 1
        diverged |= term.any(axis=1)
        done |= term.any(axis=1) | trunc.any(axis=1)
    total = info["broadcasts_total"].sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        steady_err = err[:, 1] / cnt[:, 1]
    return {
        "return_mean": float(ret.mean()),
        "return_std": float(ret.mean(axis=1).std()),
        "broadcast_rate": float(total.mean() / N / core.cfg.horizon),
        "nav_ideal_error": float((err.sum(axis=1) / cnt.sum(axis=1)).mean()),
        "nav_ideal_error_transient": float((err[:, 0] / np.maximum(cnt[:, 0], 1)).mean()),
        "nav_ideal_error_steady": float(np.mean(steady_err)) if np.isfinite(steady_err).all()
        else float("nan"),
        "diverged_frac": float(diverged.mean()),
    }  # fmt: skip


def constant_eps_baselines(core, seed: int, eps_grid=None) -> list[dict]:
    """The constant-threshold event trigger on the evaluation seeds, for each eps of a
    log-spaced grid: in threshold mode the action of that eps; in broadcast mode a broadcast
    at a decision instant iff ``||gap||_inf >= eps``. Rows as :func:`evaluate_core`, plus
    ``eps``."""
    cfg = core.cfg
    if eps_grid is None:
        eps_grid = np.geomspace(cfg.eps_min, cfg.eps_max, 15)
    rows = []
    gap = core.layout["gap"]
    for eps in eps_grid:
        if cfg.action_mode == "threshold":
            a = np.full((core.B, core.N, 1), core.action_from_eps(eps), dtype=np.float32)

            def act(obs, a=a):
                return a
        else:
            def act(obs, eps=eps):
                return (np.abs(obs[:, :, gap]).max(axis=2) >= eps).astype(np.int64)
        rows.append({"eps": float(eps), **evaluate_core(core, act, seed)})
    return rows


def analytic_baselines(cfg: PPOConfig) -> dict | None:
    """``cfg.baseline_sweeps`` evaluated by ``train.evaluate`` on the evaluation episodes at
    the run's reward weights (each family in its preferred action mode): ``{name: metrics}``,
    or None when train.evaluate is not available or fails (a warning says why)."""
    if not cfg.baseline_sweeps:
        return None
    try:
        from train.evaluate import evaluate
    except ImportError as exc:
        warnings.warn(f"analytic baselines skipped: train.evaluate unavailable ({exc})",
                      stacklevel=2)  # fmt: skip
        return None
    kw = env_kwargs(cfg)
    kw.pop("action_mode")
    try:
        res = evaluate([], episodes=cfg.eval_episodes, seed=cfg.eval_seed,
                       sweeps=list(cfg.baseline_sweeps), threads=cfg.threads, **kw)  # fmt: skip
    except Exception as exc:  # a baseline must never stop a training run
        warnings.warn(f"analytic baselines skipped: train.evaluate failed ({exc!r})",
                      stacklevel=2)  # fmt: skip
        return None
    keys = ("return_mean", "broadcast_rate", "nav_ideal_error_mean", "nav_ideal_error_transient",
            "nav_ideal_error_steady", "diverged_fraction", "action_mode")  # fmt: skip
    return {name: {k: r[k] for k in keys if k in r} for name, r in res.items()}


def _baselines(cfg: PPOConfig, eval_core) -> dict:
    """Every baseline of a run (``baselines.json``); empty without ``cfg.baselines``."""
    if not cfg.baselines:
        return {}
    rows = constant_eps_baselines(eval_core, cfg.eval_seed)
    out: dict[str, Any] = {"seed": cfg.eval_seed, "episodes": cfg.eval_episodes,
                           "best": max(rows, key=lambda r: r["return_mean"]), "rows": rows}
    analytic = analytic_baselines(cfg)
    if analytic:
        name = max(analytic, key=lambda k: analytic[k]["return_mean"])
        out["best_analytic"] = {"policy": name, **analytic[name]}
        out["analytic"] = analytic
    return out


def _policy_act(model, vecnorm, core) -> Callable[[np.ndarray], np.ndarray]:
    B, N = core.B, core.N
    shape = (B, N, 1) if core.cfg.action_mode == "threshold" else (B, N)

    def act(obs):
        flat = obs.reshape(B * N, -1)
        if vecnorm is not None:
            flat = vecnorm.normalize_obs(flat)
        a, _ = model.predict(flat, deterministic=True)
        return np.asarray(a).reshape(shape)

    return act


# -- files --------------------------------------------------------------------------------------
_atomic_write = atomic_write  # the run folder's files are all written atomically


def _write_json(path: Path, obj) -> None:
    text = json.dumps(_nan_to_none(obj), indent=2, default=json_default, allow_nan=False)
    text += "\n"
    _atomic_write(path, lambda fh: fh.write(text.encode()))


def _nan_to_none(o):
    """Strict JSON: non-finite floats become null."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _nan_to_none(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_nan_to_none(v) for v in o]
    return o


def _save_model(model, path: Path) -> None:
    _atomic_write(path, model.save)


def _save_vecnormalize(vecnorm, path: Path) -> None:
    _atomic_write(path, lambda fh: pickle.dump(vecnorm, fh))


def _default_run_dir(cfg: PPOConfig) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{cfg.scenario or 'network'}-{cfg.action_mode}-s{cfg.seed}-{stamp}"


def _prepare_run_dir(run_dir: Path, overwrite: bool) -> None:
    if run_dir.exists() and not run_dir.is_dir():
        raise FileExistsError(f"run dir {str(run_dir)!r} exists and is not a folder")
    if run_dir.is_dir() and any(run_dir.iterdir()):
        if not overwrite:
            raise FileExistsError(
                f"run dir {str(run_dir)!r} exists and is not empty; choose another --run-dir or "
                "pass --overwrite to replace the earlier run's files"
            )
        for name in RUN_ARTIFACTS:
            p = run_dir / name
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
    run_dir.mkdir(parents=True, exist_ok=True)


def _versions() -> dict:
    import gymnasium
    import stable_baselines3
    import torch

    import navenv

    return {"python": sys.version.split()[0], "numpy": np.__version__, "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__,
            "gymnasium": gymnasium.__version__,
            "navenv": getattr(navenv, "__version__", "unknown")}  # fmt: skip


# -- checkpoints --------------------------------------------------------------------------------
#: First line of a resumable checkpoint; the second is the SHA-256 (hex) of the pickle after it.
_CHECKPOINT_MAGIC = b"train.ppo resumable checkpoint v1\n"
#: What a resumable checkpoint holds (a dict pickled after the header).
_CHECKPOINT_KEYS = ("num_timesteps", "config", "run_info", "baselines", "model_zip", "algo",
                    "env", "rng", "callbacks", "logger")  # fmt: skip
#: PPO's attributes that, besides the parameters and the optimizer, determine the rest of a
#: run. ``model.save`` stores most of them too, but ``PPO.load`` drops ``_last_obs`` (so
#: ``learn`` would reset the env) and reseeds every generator.
_ALGO_STATE = ("num_timesteps", "_n_updates", "_current_progress_remaining", "_episode_num",
               "_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer",
               "ep_success_buffer", "observation_space", "action_space")  # fmt: skip
#: Fields a resumed run may change: where it writes, what it shows, and the core's integrator
#: threads (results do not depend on them). Every other field must equal the checkpoint's.
_RESUME_FREE = ("run_dir", "overwrite", "resume_from", "progress_bar", "verbose", "threads")
_RESUME_FILE = re.compile(r"resume_(\d+)_steps\.pkl")
_MODEL_FILE = re.compile(r"model_(\d+)_steps\.zip")


def _checkpoint_run_dir(path: Path) -> Path:
    """The run folder a checkpoint file belongs to."""
    return path.parent.parent if path.parent.name == "checkpoints" else path.parent


def _resolve_checkpoint(path) -> Path:
    """The resumable checkpoint file meant by ``path`` (see ``PPOConfig.resume_from``)."""
    p = Path(path)
    if p.is_dir():
        folder = p / "checkpoints" if (p / "checkpoints").is_dir() else p
        found = sorted((int(m.group(1)), q) for q in folder.iterdir()
                       if (m := _RESUME_FILE.fullmatch(q.name)) and q.is_file())  # fmt: skip
        if not found:
            raise CheckpointNotFoundError(
                f"resume_from {str(p)!r}: no resumable checkpoint (resume_<steps>_steps.pkl) in "
                f"{str(folder)!r}"
            )
        return found[-1][1]
    m = _MODEL_FILE.fullmatch(p.name)
    if m:
        q = p.with_name(f"resume_{m.group(1)}_steps.pkl")
        if not q.is_file():
            raise CheckpointNotFoundError(
                f"resume_from {str(p)!r}: a model zip holds only the weights, and the resumable "
                f"checkpoint next to it, {str(q)!r}, does not exist"
            )
        return q
    if not p.exists():
        raise CheckpointNotFoundError(f"resume_from {str(p)!r}: no such checkpoint")
    return p


def load_checkpoint(path) -> dict:
    """Read a resumable checkpoint (``resume_<steps>_steps.pkl``, its ``model_<steps>_steps.zip``
    or a run folder for the newest) into a dict: ``num_timesteps``, ``config`` (the run's
    :class:`PPOConfig` as a dict), ``model_zip`` (bytes for ``PPO.load``), the algorithm, env,
    RNG, callback and logger states, and ``path`` (the file read).

    Raises :class:`CheckpointNotFoundError` when there is no such file, and
    :class:`CheckpointError` when it is not a checkpoint or is damaged; both name the path.
    Unpickles the file: load only checkpoints you trust.
    """
    p = _resolve_checkpoint(path)
    where = f"checkpoint {str(p)!r}"
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise CheckpointNotFoundError(f"{where}: no such file") from None
    except OSError as exc:
        raise CheckpointError(f"{where}: cannot be read ({exc})") from None
    if not raw.startswith(_CHECKPOINT_MAGIC):
        hint = (" (a model zip holds only the weights: resume from resume_<steps>_steps.pkl)"
                if raw[:2] == b"PK" else "")  # fmt: skip
        raise CheckpointError(f"{where}: not a resumable train.ppo checkpoint{hint}")
    digest, sep, payload = raw[len(_CHECKPOINT_MAGIC):].partition(b"\n")
    if not sep or hashlib.sha256(payload).hexdigest().encode() != digest:
        raise CheckpointError(f"{where}: damaged (truncated or altered: the SHA-256 digest in its "
                              "header does not match its contents)")  # fmt: skip
    try:
        state = pickle.loads(payload)
    except Exception as exc:  # any unpickling failure is a checkpoint that cannot be used
        raise CheckpointError(
            f"{where}: cannot be unpickled ({exc!r}); was it written by other versions of "
            "navenv, stable-baselines3 or torch?"
        ) from None
    missing = [k for k in _CHECKPOINT_KEYS if not isinstance(state, dict) or k not in state]
    if missing:
        raise CheckpointError(f"{where}: incomplete, lacks {missing}")
    state["path"] = str(p)
    return state


def _write_checkpoint(path: Path, state: dict) -> None:
    """Header, digest and pickle of ``state``, written atomically."""
    payload = pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
    digest = hashlib.sha256(payload).hexdigest().encode()

    def write(fh) -> None:
        fh.write(_CHECKPOINT_MAGIC + digest + b"\n")
        fh.write(payload)

    _atomic_write(path, write)


def _checkpoint_defaults(saved: dict) -> dict:
    """A checkpoint's configuration as the defaults of a resumed run (its own run folder and
    ``overwrite`` excepted)."""
    names = {f.name for f in dataclasses.fields(PPOConfig)}
    return {k: v for k, v in saved.items()
            if k in names and k not in ("run_dir", "overwrite", "resume_from")}  # fmt: skip


def _check_resumable(cfg: PPOConfig, state: dict) -> None:
    """CheckpointError unless ``cfg`` (resolved) trains exactly as the checkpoint's run."""
    saved, now = state["config"], cfg.to_dict()
    absent = "<absent>"
    differ = [k for k in sorted(set(saved) | set(now))
              if k not in _RESUME_FREE and saved.get(k, absent) != now.get(k, absent)]  # fmt: skip
    if differ:
        pairs = ", ".join(f"{k}: {saved.get(k, absent)!r} (checkpoint) vs {now.get(k, absent)!r}"
                          for k in differ)  # fmt: skip
        raise CheckpointError(
            f"checkpoint {state['path']!r}: a resumed run must train with the checkpoint's "
            f"configuration (only {list(_RESUME_FREE)} may change), but {pairs}"
        )


def _rng_state() -> dict:
    import torch

    out = {"python": random.getstate(), "numpy": np.random.get_state(),
           "torch": torch.get_rng_state()}  # fmt: skip
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        out["torch_cuda"] = torch.cuda.get_rng_state_all()
    return out


def _set_rng_state(state: dict) -> None:
    import torch

    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "torch_cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["torch_cuda"])


# -- callbacks ----------------------------------------------------------------------------------
def _callbacks(cfg: PPOConfig, run_dir: Path, eval_core, vecnorm_getter, baselines: dict,
               run_info: dict):  # fmt: skip
    from stable_baselines3.common.callbacks import BaseCallback

    from train.vecenv import vec_env_state

    class PeriodicEval(BaseCallback):
        """Deterministic evaluation on held-out seeds every ``eval_every`` timesteps."""

        def __init__(self):
            super().__init__()
            self.history: list[dict] = []
            self._last = 0
            self.resumed = False  # a resumed run evaluated its start before the checkpoint

        def _on_training_start(self) -> None:
            if not self.resumed:
                self.evaluate()

        def _on_step(self) -> bool:
            if cfg.eval_every and self.num_timesteps - self._last >= cfg.eval_every:
                self.evaluate()
            return True

        def evaluate(self) -> dict:
            self._last = self.num_timesteps
            act = _policy_act(self.model, vecnorm_getter(), eval_core)
            res = {"timesteps": int(self.num_timesteps),
                   **evaluate_core(eval_core, act, cfg.eval_seed)}
            self.history.append(res)
            for k, v in res.items():
                if k != "timesteps" and math.isfinite(v):
                    self.logger.record(f"eval/{k}", v)
            const, analytic = baselines.get("best"), baselines.get("best_analytic")
            if const is not None:
                self.logger.record("eval/baseline_const_eps_return", const["return_mean"])
                self.logger.record("eval/baseline_const_eps", const["eps"])
                self.logger.record("eval/return_minus_const_eps",
                                   res["return_mean"] - const["return_mean"])  # fmt: skip
            if analytic is not None:
                self.logger.record("eval/baseline_analytic_return", analytic["return_mean"])
                self.logger.record("eval/return_minus_analytic",
                                   res["return_mean"] - analytic["return_mean"])  # fmt: skip
            self.logger.dump(self.num_timesteps)
            _write_json(run_dir / "evaluations.json", self.history)
            return res

    class AtomicCheckpoint(BaseCallback):
        """Every ``checkpoint_every`` timesteps, at the next rollout boundary (after the update,
        before the next rollout): the model (and VecNormalize) for their weights, then the
        resumable checkpoint; each file written atomically, the resumable one last."""

        def __init__(self):
            super().__init__()
            self._last = 0
            self.pending_log: dict | None = None  # a resumed run's log values not yet dumped

        def _on_training_start(self) -> None:
            if self.pending_log is not None:
                lg = self.logger
                lg.name_to_value.update(self.pending_log["name_to_value"])
                lg.name_to_count.update(self.pending_log["name_to_count"])
                lg.name_to_excluded.update(self.pending_log["name_to_excluded"])
                self.pending_log = None

        def _on_step(self) -> bool:
            return True

        def _on_rollout_start(self) -> None:
            if cfg.checkpoint_every and self.num_timesteps - self._last >= cfg.checkpoint_every:
                self._last = self.num_timesteps
                self.save()

        def save(self) -> None:
            folder = run_dir / "checkpoints"
            folder.mkdir(exist_ok=True)
            n = self.num_timesteps
            buf = io.BytesIO()
            self.model.save(buf)
            model_zip = buf.getvalue()
            _atomic_write(folder / f"model_{n}_steps.zip", lambda fh: fh.write(model_zip))
            vn = vecnorm_getter()
            if vn is not None:
                _save_vecnormalize(vn, folder / f"vecnormalize_{n}_steps.pkl")
            lg = self.logger
            state = {
                "num_timesteps": n, "config": cfg.to_dict(), "run_info": run_info,
                "baselines": baselines, "model_zip": model_zip,
                "algo": {k: getattr(self.model, k) for k in _ALGO_STATE},
                "env": vec_env_state(self.model.get_env()), "rng": _rng_state(),
                "callbacks": {"eval_history": evaluator.history, "eval_last": evaluator._last,
                              "checkpoint_last": self._last},
                "logger": {"name_to_value": dict(lg.name_to_value),
                           "name_to_count": dict(lg.name_to_count),
                           "name_to_excluded": dict(lg.name_to_excluded)},
            }  # fmt: skip
            _write_checkpoint(folder / f"resume_{n}_steps.pkl", state)

    evaluator, checkpointer = PeriodicEval(), AtomicCheckpoint()
    return evaluator, checkpointer


# -- training -----------------------------------------------------------------------------------
def seed_everything(seed: int, torch_threads: int) -> None:
    """Python, NumPy (global), torch and SB3's generators; torch's thread count."""
    import torch
    from stable_baselines3.common.utils import set_random_seed

    torch.set_num_threads(torch_threads)
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    set_random_seed(seed)


def _make_venv(cfg: PPOConfig, core):
    """``(VecMonitor(NCSVecEnv(core)) [in VecNormalize], the VecNormalize or None)``."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from train.vecenv import NCSVecEnv

    venv = VecMonitor(NCSVecEnv(core=core))
    vecnorm = None
    if cfg.normalize:
        vecnorm = venv = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=cfg.gamma)
    return venv, vecnorm


def _make_model(cfg: PPOConfig, venv, run_dir: Path):
    from stable_baselines3 import PPO

    policy_kwargs: dict[str, Any] = {"net_arch": list(cfg.net_arch)}
    if cfg.action_mode == "threshold":
        policy_kwargs["log_std_init"] = cfg.log_std_init
    return PPO(
        "MlpPolicy", venv, learning_rate=cfg.learning_rate, n_steps=cfg.n_steps,
        batch_size=cfg.batch_size, n_epochs=cfg.n_epochs, gamma=cfg.gamma,
        gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range, ent_coef=cfg.ent_coef,
        vf_coef=cfg.vf_coef, max_grad_norm=cfg.max_grad_norm, policy_kwargs=policy_kwargs,
        tensorboard_log=str(run_dir / "tb"), seed=cfg.seed, device=cfg.device,
        verbose=cfg.verbose,
    )  # fmt: skip


def _restore(model, state: dict, cfg: PPOConfig) -> None:
    """Put a checkpoint's state into a freshly built model and env stack (RNGs last)."""
    from train.vecenv import NCSVecEnv, set_vec_env_state

    where = f"checkpoint {state['path']!r}"
    try:
        model.set_parameters(io.BytesIO(state["model_zip"]), exact_match=True, device=cfg.device)
    except Exception as exc:  # a damaged or foreign model inside a valid file
        raise CheckpointError(f"{where}: its model does not load ({exc!r})") from None
    venv = model.get_env()
    try:
        set_vec_env_state(venv, state["env"])
    except ValueError as exc:
        raise CheckpointError(f"{where}: {exc}") from None
    base = venv
    while not isinstance(base, NCSVecEnv):
        base = base.venv
    base.core.threads = cfg.threads  # the one free field that lives in the env state
    for k, v in state["algo"].items():
        setattr(model, k, v)
    _set_rng_state(state["rng"])


def train(cfg: PPOConfig) -> Path:
    """Train PPO for ``cfg`` (or resume ``cfg.resume_from``); returns the run folder (see the
    module docstring)."""
    cfg = dataclasses.replace(cfg).validate()
    # A checkpoint to resume from is read (and so checked) before anything else.
    state = load_checkpoint(cfg.resume_from) if cfg.resume_from is not None else None

    # Build (and so validate) the environments before touching the run folder.
    core = _make_core(cfg, cfg.num_envs, autoreset=True)
    eval_core = _make_core(cfg, cfg.eval_episodes, autoreset=False)
    if cfg.run_dir is not None:
        run_dir = Path(cfg.run_dir)
    elif state is not None:
        run_dir = _checkpoint_run_dir(Path(state["path"]))
    else:
        run_dir = _default_run_dir(cfg)
    cfg = _resolved(cfg, core, run_dir)
    if state is None:
        _prepare_run_dir(run_dir, cfg.overwrite)
    else:
        _check_resumable(cfg, state)
        if run_dir.resolve() == _checkpoint_run_dir(Path(state["path"])).resolve():
            run_dir.mkdir(parents=True, exist_ok=True)  # in place: keep the run's files
        else:
            _prepare_run_dir(run_dir, cfg.overwrite)
    run_cfg = dataclasses.replace(cfg, resume_from=None)  # the run's configuration
    _write_json(run_dir / "config.json", run_cfg.to_dict())
    _atomic_write(run_dir / "seed.txt", lambda fh: fh.write(f"{cfg.seed}\n".encode()))
    if state is None:
        run_info = {
            "env_kwargs": env_kwargs(cfg), "num_agents": core.N, "copies": core.B,
            "sub_envs": core.B * core.N, "observation_fields": core.layout.names,
            "observation_size": core.obs_dim, "horizon": core.cfg.horizon,
            "started": _dt.datetime.now().isoformat(timespec="seconds"), "versions": _versions(),
        }  # fmt: skip
    else:
        resumes = [*state["run_info"].get("resumes", []),
                   {"checkpoint": state["path"], "timesteps": state["num_timesteps"],
                    "at": _dt.datetime.now().isoformat(timespec="seconds"),
                    "versions": _versions()}]  # fmt: skip
        run_info = {**state["run_info"], "resumes": resumes}
    _write_json(run_dir / "run.json", run_info)

    # Baselines first: whatever generators they touch are seeded again below (a resumed run
    # has them in its checkpoint).
    baselines = _baselines(cfg, eval_core) if state is None else state["baselines"]
    if baselines:
        _write_json(run_dir / "baselines.json", baselines)

    # One block seeds everything (PPO(seed=...) seeds SB3, the action space and the env again);
    # a resumed run builds the same objects, then restores the checkpoint into them.
    seed_everything(cfg.seed, cfg.torch_threads)
    venv, vecnorm = _make_venv(cfg, core)
    model = _make_model(cfg, venv, run_dir)
    evaluator, checkpoint = _callbacks(run_cfg, run_dir, eval_core, lambda: vecnorm, baselines,
                                       run_info)  # fmt: skip
    if state is not None:
        cb = state["callbacks"]
        evaluator.history = list(cb["eval_history"])
        evaluator._last = cb["eval_last"]
        evaluator.resumed = True
        checkpoint._last = cb["checkpoint_last"]
        checkpoint.pending_log = state["logger"]
        if evaluator.history:
            _write_json(run_dir / "evaluations.json", evaluator.history)
        tb = run_dir / "tb"
        if not any(tb.glob("ppo_[0-9]*")):
            (tb / "ppo_1").mkdir(parents=True)  # SB3 continues the newest log folder
        _restore(model, state, cfg)  # the random generators last
    progress = bool(cfg.progress_bar and importlib.util.find_spec("tqdm")
                    and importlib.util.find_spec("rich"))  # fmt: skip
    # Resumed: learn() adds num_timesteps to the steps asked for, so the schedules see the same
    # total (progress remaining = 1 - num_timesteps / total_timesteps) as without a stop.
    model.learn(total_timesteps=cfg.total_timesteps - model.num_timesteps,
                callback=[evaluator, checkpoint], progress_bar=progress, tb_log_name="ppo",
                reset_num_timesteps=state is None)  # fmt: skip
    if not evaluator.history or evaluator.history[-1]["timesteps"] != model.num_timesteps:
        evaluator.num_timesteps = model.num_timesteps
        evaluator.evaluate()
    _save_model(model, run_dir / "model.zip")
    if vecnorm is not None:
        _save_vecnormalize(vecnorm, run_dir / "vecnormalize.pkl")
    venv.close()
    return run_dir


def resume(checkpoint, **overrides) -> Path:
    """Resume the run of ``checkpoint`` (a path as for ``PPOConfig.resume_from``) with the
    checkpoint's configuration, ``overrides`` (field values, e.g. ``run_dir``) on top; returns
    the run folder."""
    unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(PPOConfig)})
    if unknown:
        raise TypeError(f"resume: unknown keyword(s) {unknown}; valid ones are PPOConfig fields")
    state = load_checkpoint(checkpoint)
    values = {**_checkpoint_defaults(state["config"]), "resume_from": state["path"], **overrides}
    return train(PPOConfig(**values))


def main(argv: list[str] | None = None) -> Path:
    cfg = parse_config(argv)
    try:
        run_dir = train(cfg)
    except (FileExistsError, ValueError) as exc:
        raise SystemExit(f"train.ppo: error: {exc}") from None
    evals = json.loads((run_dir / "evaluations.json").read_text())
    last = evals[-1]
    line = (f"run {run_dir}: return {last['return_mean']:.3f}, broadcast rate "
            f"{last['broadcast_rate']:.2f}/s, nav-ideal error {last['nav_ideal_error']:.4f}")
    base = run_dir / "baselines.json"
    if base.exists():
        b = json.loads(base.read_text())
        best = b["best"]
        line += f"; best constant eps {best['eps']:.3g}: return {best['return_mean']:.3f}"
        if "best_analytic" in b:
            a = b["best_analytic"]
            line += f"; best analytic {a['policy']}: return {a['return_mean']:.3f}"
    print(line)
    return run_dir


if __name__ == "__main__":
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    main()
