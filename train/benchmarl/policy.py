"""A trained BenchMARL policy as an :class:`agents.base.Policy` (for ``train.evaluate``).

``BenchMARLPolicy(experiment)`` takes the policy module of a BenchMARL experiment on a navenv
task (``experiment.policy``, a TensorDict module reading ``("agents", "observation")`` and
writing ``("agents", "action")``); ``save(path)`` writes it with its action mode and task config
to one ``.pt`` file and ``BenchMARLPolicy.load(path)`` reads it back (``torch.load`` with
``weights_only=False``: the file holds the pickled module, so load only files you wrote).

It acts with BenchMARL's deterministic exploration type (the evaluation's: the mean threshold,
the most likely or greedy broadcast decision), so the exploration layers (MADDPG's noise,
QMIX's epsilon-greedy) are off, and serves the one action mode it was trained in.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from agents.base import Binding, Policy, PolicyModeError
from navenv.errors import InvalidArgumentError
from navenv.torchrl import GROUP

__all__ = ["FORMAT", "BenchMARLPolicy"]

FORMAT = 1


class BenchMARLPolicy(Policy):
    """The policy of a BenchMARL experiment acting for every agent (module docstring)."""

    family = "benchmarl"
    params = ()

    def __init__(self, module, *, action_mode: str, obs_dim: int, n_agents: int,
                 name: str = "benchmarl", meta: dict | None = None) -> None:  # fmt: skip
        if action_mode not in ("threshold", "broadcast"):
            raise InvalidArgumentError(
                f"action_mode: expected 'threshold' or 'broadcast', got {action_mode!r}"
            )
        self.module = module
        self.mode = action_mode
        self.modes = (action_mode,)
        self.preferred_mode = action_mode
        self.obs_dim = int(obs_dim)
        self.n_agents = int(n_agents)
        self.name = name
        self.meta = dict(meta or {})

    @classmethod
    def from_experiment(cls, experiment, name: str | None = None) -> BenchMARLPolicy:
        """The policy of ``experiment`` (a BenchMARL ``Experiment`` on a navenv task)."""
        from train.benchmarl.task import NavenvClass, _base

        if not isinstance(experiment.task, NavenvClass):
            raise InvalidArgumentError(
                f"experiment: expected one on a navenv task, got task {experiment.task!r}"
            )
        core = _base(experiment.test_env).core
        meta = {"task": experiment.task.name.lower(), "task_config": dict(experiment.task.config),
                "algorithm": type(experiment.algorithm).__name__.lower(),
                "seed": experiment.seed}  # fmt: skip
        return cls(experiment.policy, action_mode=core.cfg.action_mode, obs_dim=core.obs_dim,
                   n_agents=core.N, name=name or f"benchmarl:{meta['algorithm']}",
                   meta=meta)  # fmt: skip

    def save(self, path) -> Path:
        """Write the policy to ``path`` (a ``.pt`` file; parent folders are made)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"format": FORMAT, "module": self.module, "action_mode": self.mode,
                    "obs_dim": self.obs_dim, "n_agents": self.n_agents, "meta": self.meta},
                   path)  # fmt: skip
        return path

    @classmethod
    def load(cls, path, name: str | None = None) -> BenchMARLPolicy:
        """Read a file written by :meth:`save` (or the run folder holding ``policy.pt``)."""
        from agents.torch_policy import load_policy_file

        ckpt = load_policy_file(path, "benchmarl")
        if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
            raise InvalidArgumentError(
                f"benchmarl: {str(path)!r} is not a policy file of format {FORMAT} "
                "(write one with BenchMARLPolicy.save)"
            )
        return cls(ckpt["module"], action_mode=ckpt["action_mode"], obs_dim=ckpt["obs_dim"],
                   n_agents=ckpt["n_agents"], name=name or f"benchmarl:{path}",
                   meta=ckpt.get("meta"))  # fmt: skip

    def _check_binding(self, binding: Binding) -> None:
        if binding.layout.size != self.obs_dim or binding.N != self.n_agents:
            raise PolicyModeError(
                f"policy {self.name!r} was trained on {self.n_agents} agents with observations "
                f"of size {self.obs_dim}; the env has {binding.N} of size {binding.layout.size}"
            )

    def _act(self, obs: np.ndarray, state: np.ndarray | None) -> np.ndarray:
        B = obs.shape[0]
        td = TensorDict(
            {GROUP: TensorDict({"observation": torch.as_tensor(obs, dtype=torch.float32)},
                               batch_size=(B, self.n_agents))},
            batch_size=(B,),
        )  # fmt: skip
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            action = self.module(td).get((GROUP, "action"))
        a = action.detach().cpu().numpy()
        if self.mode == "threshold":
            return a.reshape(B, self.n_agents).astype(np.float32)
        return a.reshape(B, self.n_agents).astype(np.int64)
