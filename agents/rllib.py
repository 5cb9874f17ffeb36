"""A trained RLlib multi-agent PPO checkpoint as a policy (``rllib:PATH`` in ``train.evaluate``).

``RLlibPolicy.load(run)`` reads a run folder of ``python -m train.rllib``: its ``rllib.json``
(the action mode, the observation size and which RL module acts for which agent) and the RL
modules of its ``checkpoint`` (``RLModule.from_checkpoint`` on
``checkpoint/learner_group/learner/rl_module/<module id>``; Ray is not started). Each agent's
module reads only that agent's observation (decentralized execution) and acts with its
deterministic action: the Gaussian's mean clipped to ``[-1, 1]`` in threshold mode (RLlib's
``normalize_actions`` maps ``[-1, 1]`` onto the env's Box, which here is ``[-1, 1]`` itself), the
most likely decision in broadcast mode. Needs ``ray[rllib]`` (docs/ray.md).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from agents.base import Binding, Policy, PolicyModeError
from navenv.errors import InvalidArgumentError

__all__ = ["META_FILE", "RLlibPolicy", "module_path"]

#: What ``train.rllib`` writes beside the checkpoint.
META_FILE = "rllib.json"


def module_path(checkpoint: Path, module_id: str) -> Path:
    """Where an algorithm checkpoint keeps the RL module ``module_id``."""
    return Path(checkpoint) / "learner_group" / "learner" / "rl_module" / module_id


class RLlibPolicy(Policy):
    """RLlib RL modules acting for the agents they are mapped to (module docstring)."""

    family = "rllib"
    params = ()

    def __init__(self, modules: dict, mapping: list[str], *, action_mode: str, obs_dim: int,
                 name: str = "rllib") -> None:  # fmt: skip
        if action_mode not in ("threshold", "broadcast"):
            raise InvalidArgumentError(
                f"action_mode: expected 'threshold' or 'broadcast', got {action_mode!r}"
            )
        missing = sorted(set(mapping) - set(modules))
        if missing:
            raise InvalidArgumentError(f"mapping: no RL module for {missing}")
        self.modules = modules
        self.mapping = list(mapping)
        #: The agents each module acts for (module id -> agent indices).
        self.groups = {mid: [i for i, m in enumerate(self.mapping) if m == mid] for mid in modules}
        self.modes = (action_mode,)
        self.preferred_mode = action_mode
        self.obs_dim = int(obs_dim)
        self.name = name

    @classmethod
    def load(cls, path, name: str | None = None) -> RLlibPolicy:
        """The policy of the ``train.rllib`` run folder ``path`` (or its ``rllib.json``)."""
        run = Path(path).expanduser()
        if run.name == META_FILE:
            run = run.parent
        meta_file = run / META_FILE
        if not meta_file.is_file():
            raise InvalidArgumentError(
                f"rllib: no {META_FILE} in {str(path)!r}; give the run folder of "
                "python -m train.rllib"
            )
        meta = json.loads(meta_file.read_text())
        try:
            from ray.rllib.core.rl_module.rl_module import RLModule
        except ImportError as exc:
            raise InvalidArgumentError(
                "rllib: loading an RLlib policy needs ray[rllib] (pip install torch==2.13.0 "
                "'ray[rllib]==2.61.*', see docs/ray.md)"
            ) from exc
        ckpt = run / meta["checkpoint"]
        modules = {}
        for mid in dict.fromkeys(meta["mapping"]):
            mpath = module_path(ckpt, mid)
            if not mpath.is_dir():
                raise InvalidArgumentError(f"rllib: the checkpoint has no RL module at {mpath}")
            modules[mid] = RLModule.from_checkpoint(mpath)
        return cls(modules, meta["mapping"], action_mode=meta["action_mode"],
                   obs_dim=meta["obs_dim"], name=name or f"rllib:{path}")  # fmt: skip

    def _check_binding(self, b: Binding) -> None:
        if b.N != len(self.mapping) or b.layout.size != self.obs_dim:
            raise PolicyModeError(
                f"policy {self.name!r}: trained for {len(self.mapping)} agents observing "
                f"{self.obs_dim} values, the env has {b.N} agents observing {b.layout.size}; "
                "the model was trained on another env configuration"
            )

    def _act(self, obs, state):
        import torch

        B, N, _ = obs.shape
        out = np.empty((B, N), dtype=np.float64 if self.modes[0] == "threshold" else np.int64)
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        with torch.no_grad():
            for mid, module in self.modules.items():
                agents = self.groups[mid]
                if not agents:
                    continue
                rows = x[:, agents].reshape(B * len(agents), -1)
                logits = module.forward_inference({"obs": rows})["action_dist_inputs"]
                dist = module.get_inference_action_dist_cls().from_logits(logits)
                act = dist.to_deterministic().sample().numpy().reshape(B, len(agents))
                out[:, agents] = np.clip(act, -1.0, 1.0) if self.modes[0] == "threshold" else act
        return out
