"""A trained stable-baselines3 model as a policy.

``SB3Policy.load(path)`` loads a model saved with ``model.save(path)`` (PPO, A2C, SAC, TD3,
DDPG or DQN; the algorithm is read from the saved policy class, or given as ``algo=``). The
model is **shared**: it maps one agent's local observation ``(D,)`` to that agent's action, and
acts for every agent (the observations ``(B, N, D)`` are flattened to ``(B N, D)`` rows). A
model trained on the joint single-agent view (``navenv.ncs_v0.gym_env``: observation
``(N, D)``, action ``(N,)``) is accepted too and acts on each copy's joint observation.

The action mode is the model's: a ``Box`` action is a threshold action in ``[-1, 1]``
(threshold mode), a ``Discrete(2)`` / ``MultiBinary`` action a broadcast decision (broadcast
mode). Predictions are deterministic unless ``deterministic=False``. When a VecNormalize
statistics file ``vecnormalize.pkl`` sits beside the model (``VecNormalize.save``), its
observation normalisation (mean, variance, clipping) is applied before every prediction.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from agents.base import Binding, Policy, PolicyModeError
from navenv.errors import InvalidArgumentError

__all__ = ["VECNORMALIZE_FILE", "SB3Policy"]

#: Name of the VecNormalize statistics file looked for beside the model.
VECNORMALIZE_FILE = "vecnormalize.pkl"

_ALGOS = ("PPO", "A2C", "SAC", "TD3", "DDPG", "DQN")


def _algo_class(name: str):
    import stable_baselines3 as sb3

    key = name.upper()
    if key not in _ALGOS:
        raise InvalidArgumentError(f"algo: expected one of {list(_ALGOS)}, got {name!r}")
    return getattr(sb3, key)


def _detect_algo(path: Path) -> str:
    """The algorithm of a saved model, from the module of its policy class."""
    from stable_baselines3.common.save_util import load_from_zip_file

    data, _, _ = load_from_zip_file(path, load_data=True, device="cpu")
    module = getattr((data or {}).get("policy_class"), "__module__", "") or ""
    for key, algo in (("sac", "SAC"), ("td3", "TD3"), ("ddpg", "TD3"), ("dqn", "DQN")):
        if f".{key}." in module:
            return algo
    # ActorCriticPolicy (stable_baselines3.common.policies) serves PPO and A2C alike.
    return "PPO"


class SB3Policy(Policy):
    """A stable-baselines3 model acting for every agent (see the module docstring)."""

    family = "sb3"
    params = ()

    def __init__(self, model, *, vecnormalize=None, deterministic: bool = True,
                 name: str = "sb3") -> None:
        from gymnasium import spaces

        self.model = model
        self.vecnormalize = vecnormalize
        if vecnormalize is not None:
            vecnormalize.training = False
        self.deterministic = bool(deterministic)
        self.name = name
        obs_space, act_space = model.observation_space, model.action_space
        if not isinstance(obs_space, spaces.Box):
            raise InvalidArgumentError(
                f"SB3Policy: the model's observation space must be a Box, got {obs_space}"
            )
        self.obs_shape = tuple(obs_space.shape)
        if isinstance(act_space, spaces.Box):
            self.modes = ("threshold",)
        elif isinstance(act_space, spaces.Discrete | spaces.MultiBinary):
            if isinstance(act_space, spaces.Discrete) and act_space.n != 2:
                raise InvalidArgumentError(
                    f"SB3Policy: a Discrete action space must be Discrete(2), got {act_space}"
                )
            self.modes = ("broadcast",)
        else:
            raise InvalidArgumentError(
                f"SB3Policy: unsupported action space {act_space} (Box for threshold mode, "
                "Discrete(2) or MultiBinary for broadcast mode)"
            )
        self.preferred_mode = self.modes[0]
        self.joint = len(self.obs_shape) == 2

    @classmethod
    def load(cls, path, *, algo: str | None = None, deterministic: bool = True,
             device: str = "cpu", vecnormalize: str | Path | bool | None = True) -> SB3Policy:
        """Load the model saved at ``path`` (``.zip`` added when missing).

        ``vecnormalize``: True looks for ``vecnormalize.pkl`` beside the model, a path loads
        that file, False/None applies no normalisation."""
        p = Path(path).expanduser()
        if not p.exists() and p.with_suffix(".zip").exists():
            p = p.with_suffix(".zip")
        if not p.is_file():
            raise InvalidArgumentError(f"sb3: no saved model at {str(path)!r}")
        algo_cls = _algo_class(algo or _detect_algo(p))
        model = algo_cls.load(p, device=device)
        vn = None
        if vecnormalize is True:
            candidate = p.parent / VECNORMALIZE_FILE
            vn = _load_vecnormalize(candidate) if candidate.is_file() else None
        elif vecnormalize:
            vn = _load_vecnormalize(Path(vecnormalize))
        return cls(model, vecnormalize=vn, deterministic=deterministic, name=f"sb3:{path}")

    def _check_binding(self, b: Binding) -> None:
        D = b.layout.size
        if self.obs_shape not in ((D,), (b.N, D)):
            raise PolicyModeError(
                f"policy {self.name!r}: the model observes shape {self.obs_shape}, but the env's "
                f"agent observation has shape ({D},) (or ({b.N}, {D}) for a joint model); the "
                "model was trained on another env configuration"
            )
        if self.vecnormalize is not None:
            shape = tuple(np.shape(self.vecnormalize.obs_rms.mean))
            if shape != self.obs_shape:
                raise PolicyModeError(
                    f"policy {self.name!r}: the VecNormalize statistics have shape {shape}, the "
                    f"model observes {self.obs_shape}"
                )

    def _act(self, obs, state):
        B, N, D = obs.shape
        x = np.asarray(obs, dtype=np.float32)
        x = x if self.joint else x.reshape(B * N, D)
        if self.vecnormalize is not None:
            x = self.vecnormalize.normalize_obs(x)
        action, _ = self.model.predict(x, deterministic=self.deterministic)
        return np.asarray(action).reshape(B, N)


def _load_vecnormalize(path: Path):
    if not path.is_file():
        raise InvalidArgumentError(f"sb3: no VecNormalize statistics at {str(path)!r}")
    with open(path, "rb") as fh:
        vn = pickle.load(fh)
    vn.training = False
    return vn
