"""Configuration of a ``train.ppo`` run: :class:`PPOConfig`, its command line and TOML files.

Every field of :class:`PPOConfig` is a command-line flag (``--total-timesteps`` for
``total_timesteps``; booleans as ``--normalize / --no-normalize``; lists as several values;
``none`` for None; ``--help`` lists them with the documentation written under each field,
read by :func:`field_docs`). ``--config FILE`` reads a TOML file whose top-level keys are field
names (``-`` or ``_``; ``env_kwargs`` a table), each value checked against the field's type
(:func:`load_config_file`). The precedence is defaults < ``--config`` < flags; with
``--resume-from`` the checkpoint's configuration replaces the defaults (:func:`parse_config`).
:func:`env_kwargs` turns a configuration into the keywords of the environment core.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import itertools
import json
import math
import os
import tomllib
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navenv.errors import InvalidArgumentError
from train.evaluate import EVAL_SEED
from train.ppo_checkpoint import CheckpointError, load_checkpoint

__all__ = [
    "DEFAULT_SWEEPS",
    "PPOConfig",
    "build_parser",
    "env_kwargs",
    "field_docs",
    "load_config_file",
    "parse_config",
]

#: First line of ``python -m train.ppo --help``.
DESCRIPTION = (
    "Train one PPO policy (stable-baselines3) shared by every agent of the ncs_v0 network."
)
#: Analytic families evaluated by ``train.evaluate`` at the start of a run (``baseline_sweeps``).
DEFAULT_SWEEPS = ("event:0.01..2:12", "decaying:0.02..0.5:6,1,0.5", "state:0.02..0.5:6,0.2")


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
    """Evaluate the deterministic policy (train.evaluate's metrics) every this many timesteps
    (0: only at the start and the end)."""
    eval_episodes: int = 16
    """Episodes per evaluation (batched copies of the evaluation core)."""
    eval_seed: int = EVAL_SEED
    """First seed of the held-out evaluation episodes (episode b draws from eval_seed + b; the
    same episodes for every run, disjoint from the training copies' seeds)."""
    baselines: bool = True
    """Evaluate baselines with train.evaluate on the evaluation episodes at the start: the
    constant-threshold event trigger on a grid over [eps_min, eps_max] in the run's action mode,
    and ``baseline_sweeps``; written to baselines.json, logged as eval/baseline_*."""
    baseline_sweeps: list[str] = field(default_factory=lambda: list(DEFAULT_SWEEPS))
    """Further sweeps of analytic families for the baselines (train.evaluate's
    FAMILY:LO..HI:COUNT grammar, each family in its preferred action mode); ``none`` for only
    the constant-eps grid."""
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
        """The config as a plain dict (``dataclasses.asdict``)."""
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
        prog="python -m train.ppo", description=DESCRIPTION,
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
    """Keywords of the environment core for ``cfg`` (``navenv.env_core.env_settings``; None
    fields are left to the env)."""
    from navenv.env_core import env_settings

    fields = ("uncertainty", "num_agents", "graph", "decision_period", "max_cycles",
              "comm_cost", "error_weight", "channel")  # fmt: skip
    # The fields win over env_kwargs, as their own flags.
    settings = {**cfg.env_kwargs, "action_mode": cfg.action_mode,
                **{k: getattr(cfg, k) for k in fields if getattr(cfg, k) is not None}}  # fmt: skip
    scenario = settings.pop("scenario", None)
    return env_settings(cfg.scenario if cfg.scenario is not None else scenario, **settings)


# -- resuming -----------------------------------------------------------------------------------
def _checkpoint_defaults(saved: dict) -> dict:
    """A checkpoint's configuration as the defaults of a resumed run (its own run folder and
    ``overwrite`` excepted)."""
    names = {f.name for f in dataclasses.fields(PPOConfig)}
    return {k: v for k, v in saved.items()
            if k in names and k not in ("run_dir", "overwrite", "resume_from")}  # fmt: skip
