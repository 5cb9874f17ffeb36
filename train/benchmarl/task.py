"""navenv scenarios as BenchMARL tasks, on the pattern of BenchMARL's own VMAS tasks.

``NavenvTask.PAPER`` and ``NavenvTask.CONSENSUS`` (environment name ``navenv``, so
``navenv/paper`` and ``navenv/consensus`` in BenchMARL's registry once :func:`register` ran) are
:class:`benchmarl.environments.Task` members whose :class:`NavenvClass` builds
:class:`navenv.torchrl.NCSTorchRLEnv` with ``num_envs`` = BenchMARL's vectorised env count, so
every copy steps in one call (no ``SerialEnv``). Their default configs are the YAML files
``conf/task/navenv/<task>.yaml`` next to this module, checked by :class:`NavenvTaskConfig`:

- ``scenario``, ``scenario_kwargs``: the network (``navenv.scenarios``);
- ``action_mode``: ``auto`` (default) lets the algorithm choose, as VMAS does: continuous
  actions are threshold mode (MAPPO, IPPO, MADDPG, ...), discrete ones broadcast mode (QMIX,
  and MAPPO / IPPO with ``prefer_continuous_actions=False``); ``threshold`` or ``broadcast``
  fixes the mode, and an algorithm of the other action space is then refused by BenchMARL;
- ``comm_cost``: the price of a broadcast (a number, or ``[lo, hi]`` drawn per reset);
- ``max_cycles``: decisions per episode (None: the env's horizon); BenchMARL's ``max_steps``;
- ``return_state``: the privileged global state as ``"state"`` (the centralised critics of MAPPO
  and MADDPG and the QMIX mixer read it; without it they read the agents' observations);
- ``env_kwargs``: any other keyword of ``navenv.parallel_env`` (``channel``, ``observe_age``,
  ``reward_scope``, ``decision_period``, ...).

``NavenvTask.PAPER.get_task({"max_cycles": 20})`` overrides some fields of the YAML defaults;
``get_from_yaml(path)`` reads another file. The per-step infos of the env (``broadcasts``,
``nav_ideal_error``, ...) are the task's info spec, so BenchMARL logs them as
``collection/agents/info/<key>``.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field
from pathlib import Path
from typing import Any

from benchmarl.environments.common import Task, TaskClass
from benchmarl.utils import _read_yaml_config
from torchrl.data import Composite
from torchrl.envs import EnvBase

from navenv.errors import ArgumentTypeError, InvalidArgumentError
from navenv.torchrl import NCSTorchRLEnv

__all__ = ["CONF_DIR", "ENV_NAME", "NavenvClass", "NavenvTask", "NavenvTaskConfig", "register"]

#: BenchMARL's environment name of these tasks (``navenv/paper``).
ENV_NAME = "navenv"
#: The Hydra config folder: ``task/navenv/<task>.yaml``, the layout of ``benchmarl/conf``.
CONF_DIR = Path(__file__).resolve().parent / "conf"
MODES = ("auto", "threshold", "broadcast")
#: Keywords the task sets itself (not allowed in ``env_kwargs``).
_OWN_KEYS = ("scenario", "scenario_kwargs", "action_mode", "comm_cost", "max_cycles",
             "return_state", "num_envs", "categorical_actions", "seed", "device")  # fmt: skip


@dataclass
class NavenvTaskConfig:
    """The config of a navenv task (the fields of ``conf/task/navenv/<task>.yaml``)."""

    scenario: str = MISSING
    scenario_kwargs: dict[str, Any] = field(default_factory=dict)
    action_mode: str = "auto"
    comm_cost: Any = 0.5
    max_cycles: int | None = None
    return_state: bool = True
    env_kwargs: dict[str, Any] = field(default_factory=dict)


def _check_config(config: dict) -> dict:
    """``config`` as a full, checked dict of :class:`NavenvTaskConfig` (clear errors)."""
    names = [f.name for f in dataclasses.fields(NavenvTaskConfig)]
    unknown = sorted(set(config) - set(names))
    if unknown:
        raise ArgumentTypeError(
            f"navenv task config: unknown field(s) {unknown}; valid are {names}"
        )
    cfg = NavenvTaskConfig(**copy.deepcopy(dict(config))).__dict__
    if cfg["scenario"] is MISSING or not isinstance(cfg["scenario"], str):
        raise ArgumentTypeError(f"scenario: expected a scenario name, got {cfg['scenario']!r}")
    if cfg["action_mode"] not in MODES:
        raise InvalidArgumentError(
            f"action_mode: expected one of {list(MODES)}, got {cfg['action_mode']!r}"
        )
    if not isinstance(cfg["return_state"], bool):
        raise ArgumentTypeError(f"return_state: expected a bool, got {cfg['return_state']!r}")
    for key in ("scenario_kwargs", "env_kwargs"):
        if not isinstance(cfg[key], dict):
            raise ArgumentTypeError(f"{key}: expected a dict, got {cfg[key]!r}")
    clash = sorted(set(cfg["env_kwargs"]) & set(_OWN_KEYS))
    if clash:
        raise InvalidArgumentError(
            f"env_kwargs: {clash} are fields of the task config itself; set them there"
        )
    if isinstance(cfg["comm_cost"], list):  # YAML has no tuples: [lo, hi] is the range
        cfg["comm_cost"] = tuple(cfg["comm_cost"])
    return cfg


def _base(env: EnvBase) -> NCSTorchRLEnv:
    """The :class:`NCSTorchRLEnv` under BenchMARL's transforms."""
    while not isinstance(env, NCSTorchRLEnv):
        base = getattr(env, "base_env", None)
        if base is None:
            raise ArgumentTypeError(f"env: expected a navenv NCSTorchRLEnv (or a transformed one), "
                                    f"got {env!r}")  # fmt: skip
        env = base
    return env


class NavenvClass(TaskClass):
    """The BenchMARL task class of navenv (module docstring)."""

    def __init__(self, name: str, config: dict | None) -> None:
        super().__init__(name, _check_config(config or {}))

    def env_kwargs(self, continuous_actions: bool) -> dict:
        """The keywords of :class:`NCSTorchRLEnv` for this config and action space."""
        cfg = self.config
        mode = "threshold" if continuous_actions else "broadcast"
        if cfg["action_mode"] not in ("auto", mode):
            raise InvalidArgumentError(
                f"action_mode: the task is in {cfg['action_mode']!r} mode, but "
                f"{'continuous' if continuous_actions else 'discrete'} actions were asked for "
                f"({mode!r} mode)"
            )
        kwargs = dict(copy.deepcopy(cfg["env_kwargs"]))
        kwargs.update(scenario=cfg["scenario"], action_mode=mode, comm_cost=cfg["comm_cost"],
                      return_state=cfg["return_state"])  # fmt: skip
        if cfg["scenario_kwargs"]:
            kwargs["scenario_kwargs"] = dict(cfg["scenario_kwargs"])
        if cfg["max_cycles"] is not None:
            kwargs["max_cycles"] = cfg["max_cycles"]
        return kwargs

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device) -> Callable[[], EnvBase]:  # fmt: skip
        """A factory of one :class:`NCSTorchRLEnv` of ``num_envs`` copies (categorical actions)."""
        kwargs = self.env_kwargs(continuous_actions)
        # Categorical (int64) broadcast actions, as BenchMARL asks of VMAS and PettingZoo.
        return lambda: NCSTorchRLEnv(num_envs, categorical_actions=True, seed=seed,
                                     device=device, **kwargs)  # fmt: skip

    def supports_continuous_actions(self) -> bool:
        """Whether the action mode allows continuous (threshold) actions."""
        return self.config["action_mode"] in ("auto", "threshold")

    def supports_discrete_actions(self) -> bool:
        """Whether the action mode allows discrete (broadcast) actions."""
        return self.config["action_mode"] in ("auto", "broadcast")

    def has_render(self, env: EnvBase) -> bool:
        """False: navenv tasks do not render."""
        return False

    def max_steps(self, env: EnvBase) -> int:
        """The env's ``max_cycles`` (decisions per episode)."""
        return int(_base(env).core.cfg.max_cycles)

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        """The env's agent groups (group name -> agent names)."""
        return _base(env).group_map

    def observation_spec(self, env: EnvBase) -> Composite:
        """The unbatched spec of each group's ``observation`` only."""
        spec = env.full_observation_spec_unbatched.clone()
        for group in self.group_map(env):
            for key in list(spec[group].keys()):
                if key != "observation":
                    del spec[(group, key)]
        if "state" in spec.keys():
            del spec["state"]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        """The unbatched spec of each group's ``info`` only."""
        spec = env.full_observation_spec_unbatched.clone()
        for group in self.group_map(env):
            for key in list(spec[group].keys()):
                if key != "info":
                    del spec[(group, key)]
        if "state" in spec.keys():
            del spec["state"]
        return spec

    def state_spec(self, env: EnvBase) -> Composite | None:
        """The unbatched spec of the global ``state`` (None without ``return_state``)."""
        spec = env.full_observation_spec_unbatched
        if "state" in spec.keys():
            return Composite({"state": spec["state"].clone()})
        return None

    def action_spec(self, env: EnvBase) -> Composite:
        """The env's unbatched action spec."""
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        """None: navenv has no action masks."""
        return None

    @staticmethod
    def env_name() -> str:
        """The environment name, ``navenv``."""
        return ENV_NAME


class NavenvTask(Task):
    """navenv's BenchMARL tasks (one per shipped YAML config)."""

    PAPER = None
    CONSENSUS = None

    @staticmethod
    def associated_class():
        """The task class, :class:`NavenvClass`."""
        return NavenvClass

    def get_from_yaml(self, path: str | None = None) -> NavenvClass:
        """The task with the config of ``path`` (default: the shipped
        ``conf/task/navenv/<task>.yaml``)."""
        if path is None:
            path = CONF_DIR / "task" / ENV_NAME / f"{self.name.lower()}.yaml"
        return self.associated_class()(name=self.name, config=_read_yaml_config(str(path)))

    def get_task(self, config: dict | None = None) -> NavenvClass:
        """The task; ``config`` overrides fields of the shipped YAML defaults."""
        task = self.get_from_yaml()
        if config:
            task = self.associated_class()(name=self.name, config={**task.config, **config})
        return task


def task_names() -> list[str]:
    """The task names (``paper``, ``consensus``)."""
    return [t.name.lower() for t in NavenvTask]


def get_task(name: str, config: dict | None = None) -> NavenvClass:
    """The task ``name`` (``paper``, ``navenv/paper``, ...) with ``config`` overrides."""
    short = name.split("/", 1)[1] if name.startswith(f"{ENV_NAME}/") else name
    try:
        member = NavenvTask[short.upper()]
    except KeyError:
        raise InvalidArgumentError(
            f"task: expected one of {task_names()}, got {name!r}"
        ) from None
    return member.get_task(config)


def register() -> None:
    """Add the tasks to BenchMARL's registries (``task_config_registry["navenv/paper"]``, the
    Hydra schema ``navenv_paper_config``), as BenchMARL does for its own environments, so that
    ``benchmarl.hydra_config.load_task_config_from_hydra(cfg, "navenv/paper")`` finds them."""
    from benchmarl import environments

    for task in NavenvTask:
        full = f"{ENV_NAME}/{task.name.lower()}"
        environments.task_config_registry[full] = task
        environments._task_class_registry[full.replace("/", "_")] = NavenvTaskConfig
    try:
        from hydra.core.config_store import ConfigStore
    except ImportError:  # pragma: no cover - hydra comes with benchmarl
        return
    cs = ConfigStore.instance()
    for task in NavenvTask:
        cs.store(name=f"{ENV_NAME}_{task.name.lower()}_config", group="task",
                 node=NavenvTaskConfig)  # fmt: skip
