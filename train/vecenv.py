"""A stable-baselines3 ``VecEnv`` over the batched environment core: one sub-env per agent.

:class:`NCSVecEnv` wraps ONE :class:`navenv.env_core.NCSCore` with ``B`` copies of an ``N``-agent
network and shows it to SB3 as ``B * N`` single-agent environments sharing one policy: sub-env
``b * N + i`` is agent ``i`` of copy ``b`` (its observation is ``obs[b, i]``, its reward
``rewards[b, i]``). Every agent of a copy ends at the same step, so a copy's ``N`` sub-envs are
done together and auto-reset together (inside :meth:`NCSCore.step`).

SB3 conventions it follows:

* :meth:`seed` stores the seeds for the next :meth:`reset` (as SB3's ``VecEnv.seed`` does); the
  reset then seeds the core with ``seed`` (copy ``b`` draws from ``default_rng(seed + b)``), so
  ``PPO(seed=...)``, which calls ``env.seed(seed)`` before its first reset, is reproducible. A
  reset without a pending seed continues the copies' random streams.
* ``dones = terminated | truncated`` per agent; on a done step ``infos[k]`` holds
  ``terminal_observation`` (the agent's last observation; the returned observation is already the
  new episode's first) and ``TimeLimit.truncated`` is ``truncated and not terminated``, so PPO
  bootstraps the value at the horizon and not after a divergence.
* ``infos[k]`` also holds the step's decomposition of the reward: ``broadcasts`` (int, this
  step), ``nav_ideal_error``, ``real_nav_error`` (step time averages) and ``diverged``.
  ``episode`` entries are left to ``VecMonitor``.
* The copies share one core, so ``set_attr`` and ``env_method`` act on the core (``set_attr``
  only for every sub-env at once) and ``get_attr`` reads the same value for every index;
  ``env_is_wrapped`` is False (there are no Gymnasium wrappers inside).

:func:`vec_env_state` and :func:`set_vec_env_state` snapshot and restore a whole VecEnv stack
(this env with its core, and the SB3 wrappers around it such as ``VecMonitor`` and
``VecNormalize``, including the running discounted returns that pickling a ``VecNormalize``
leaves out), so that a training run can be resumed bit-identically from a checkpoint.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from navenv.env_core import NCSCore

__all__ = ["NCSVecEnv", "set_vec_env_state", "vec_env_state"]


class NCSVecEnv(VecEnv):
    """SB3 view of ``num_copies`` copies of the network, one sub-env per agent.

    Parameters
    ----------
    num_copies : int
        Number of network copies ``B`` (SB3's ``num_envs`` is ``B * N``).
    threads : int
        Integrator threads of the core (results do not depend on it).
    core : NCSCore, optional
        Use this core (built with ``autoreset=True``) instead of building one; then give no
        other argument.
    **config
        Environment configuration, as for :class:`navenv.env_core.NCSCore`.
    """

    render_mode = None

    def __init__(self, num_copies: int = 1, *, threads: int = 1, core: NCSCore | None = None,
                 **config) -> None:  # fmt: skip
        if core is None:
            core = NCSCore(num_copies, autoreset=True, threads=threads, **config)
        else:
            if not isinstance(core, NCSCore):
                raise TypeError(f"core: expected an NCSCore, got {core!r}")
            if config:
                raise TypeError(f"give either core or configuration {sorted(config)}, not both")
            if not core.autoreset:
                raise ValueError("core: NCSVecEnv needs a core built with autoreset=True")
        self.core = core
        self.num_copies = core.B
        self.num_agents = core.N
        self.layout = core.layout
        lo, hi = core.obs_bounds()
        obs_space = spaces.Box(lo, hi, dtype=np.float32)
        self.action_mode = core.cfg.action_mode
        if self.action_mode == "threshold":
            act_space: spaces.Space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
            self._act_shape: tuple[int, ...] = (core.B, core.N, 1)
        else:
            act_space = spaces.Discrete(2)
            self._act_shape = (core.B, core.N)
        self._actions: np.ndarray | None = None
        # Per-sub-env attributes that get_attr serves before falling back to the core.
        self._own_attrs = {"render_mode": None, "observation_space": obs_space,
                           "action_space": act_space, "metadata": {"render_modes": []}}  # fmt: skip
        super().__init__(core.B * core.N, obs_space, act_space)

    # -- reset / step --------------------------------------------------------------------------
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seeds for the next :meth:`reset`: sub-env ``k`` gets ``seed + k`` (SB3's convention)
        and the core is reset with ``seed`` (copy ``b`` then draws from ``seed + b``)."""
        return super().seed(seed)

    def reset(self) -> np.ndarray:
        """Reset the core with the pending seed and options; observations (B * N, D)."""
        seed = self._seeds[0]
        options = self._shared_options()
        obs, info = self.core.reset(seed=seed, options=options)
        self._reset_seeds()
        self._reset_options()
        totals = info["broadcasts_total"].ravel().tolist()
        self.reset_infos = [{"broadcasts_total": t} for t in totals]
        return obs.reshape(self.num_envs, -1)

    def _shared_options(self) -> dict | None:
        first = self._options[0]
        for other in self._options[1:]:
            if not _same_options(first, other):
                raise ValueError(
                    "NCSVecEnv: reset options must be the same for every sub-env (the agents "
                    "share one core); give per-copy initial states as options['x0'] of shape "
                    "(B, N, n)"
                )
        return dict(first) if first else None

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions (one per sub-env) for :meth:`step_wait`."""
        a = np.asarray(actions)
        if a.size != self.num_envs:
            raise ValueError(
                f"actions: expected {self.num_envs} actions (one per sub-env, shape "
                f"({self.num_envs},) or ({self.num_envs}, 1)), got shape {a.shape}"
            )
        self._actions = a.reshape(self._act_shape)

    def step_wait(self):
        """Step the core with the stored actions; SB3's ``(obs, rewards, dones, infos)``."""
        if self._actions is None:
            raise RuntimeError("step_wait called without step_async")
        actions, self._actions = self._actions, None
        obs, rew, term, trunc, info = self.core.step(actions)
        n = self.num_envs
        dones = (term | trunc).reshape(n)
        timeout = (trunc & ~term).reshape(n).tolist()
        infos = [
            {"broadcasts": b, "nav_ideal_error": e, "real_nav_error": r, "diverged": d,
             "TimeLimit.truncated": t}
            for b, e, r, d, t in zip(
                info["broadcasts"].reshape(n).tolist(), info["nav_ideal_error"].reshape(n).tolist(),
                info["real_nav_error"].reshape(n).tolist(), info["diverged"].reshape(n).tolist(),
                timeout, strict=True,
            )
        ]  # fmt: skip
        if "final_observation" in info:
            final = info["final_observation"].astype(np.float32).reshape(n, -1)
            for k in np.flatnonzero(dones).tolist():
                infos[k]["terminal_observation"] = final[k]
        return obs.reshape(n, -1), rew.reshape(n), dones, infos

    def close(self) -> None:
        """Drop the core's state."""
        self.core.state = None

    # -- attributes ----------------------------------------------------------------------------
    def _indices(self, indices) -> list[int]:
        idx = list(self._get_indices(indices))
        for k in idx:
            if not 0 <= int(k) < self.num_envs:
                raise IndexError(f"sub-env index {k} out of range [0, {self.num_envs})")
        return idx

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """The attribute for each index: the same value (of the shared core) for every one."""
        idx = self._indices(indices)
        if attr_name in self._own_attrs:
            value = self._own_attrs[attr_name]
        else:
            value = getattr(self.core, attr_name)
        return [value for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        """Set the attribute on the shared core: only for every sub-env at once."""
        idx = self._indices(indices)
        if sorted(set(idx)) != list(range(self.num_envs)):
            raise ValueError(
                "NCSVecEnv.set_attr: the sub-envs share one core, so an attribute can only be "
                "set for all of them (indices=None)"
            )
        if attr_name in self._own_attrs:
            raise AttributeError(f"NCSVecEnv.set_attr: {attr_name!r} is read-only")
        setattr(self.core, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        """Call the core's method ONCE (the sub-envs share it); its result for each index."""
        idx = self._indices(indices)
        result = getattr(self.core, method_name)(*method_args, **method_kwargs)
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        """False for each index (there are no Gymnasium wrappers inside)."""
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """None for each sub-env (no rendering)."""
        return [None for _ in range(self.num_envs)]

    # -- helpers -------------------------------------------------------------------------------
    def agent_index(self, copy: int, agent: int) -> int:
        """Sub-env index of agent ``agent`` of copy ``copy``."""
        return int(copy) * self.num_agents + int(agent)

    def __repr__(self) -> str:
        return (f"NCSVecEnv(copies={self.num_copies}, agents={self.num_agents}, "
                f"action_mode={self.action_mode!r})")  # fmt: skip


def _same_options(a: dict, b: dict) -> bool:
    if a is b:
        return True
    if set(a) != set(b):
        return False
    for key in a:
        va, vb = a[key], b[key]
        if isinstance(va, np.ndarray | list | tuple) or isinstance(vb, np.ndarray | list | tuple):
            try:
                if not np.array_equal(np.asarray(va), np.asarray(vb)):
                    return False
            except (ValueError, TypeError):  # ragged or odd values: compare by equality
                if va != vb:
                    return False
        elif va != vb:
            return False
    return True


#: Attributes of a layer that are structure, not state: the wrapped env, the class's members
#: (recomputed by the wrapper) and a Monitor's open results file.
_NOT_STATE = frozenset({"venv", "class_attributes", "results_writer"})


def _layers(venv) -> list:
    out = [venv]
    while isinstance(out[-1], VecEnvWrapper):
        out.append(out[-1].venv)
    return out


def vec_env_state(venv) -> list[tuple[str, dict[str, Any]]]:
    """The state of every layer of a VecEnv stack, outermost first: ``(class name,
    attributes)``, where the attributes are the layer's own (for :class:`NCSVecEnv` its core,
    with the copies' state, random generators and counters; for ``VecMonitor`` the episode
    accumulators; for ``VecNormalize`` the running statistics, the running discounted returns
    and the last raw observation and reward).

    The dictionaries share the live objects: pickle the result at once (as a checkpoint does)
    or ``copy.deepcopy`` it to keep a snapshot.
    """
    return [(type(layer).__qualname__,
             {k: v for k, v in vars(layer).items() if k not in _NOT_STATE})
            for layer in _layers(venv)]  # fmt: skip


def set_vec_env_state(venv, state: list[tuple[str, dict[str, Any]]]) -> None:
    """Restore :func:`vec_env_state` into a stack of the same structure, layer by layer, in
    place (the objects that hold the stack, such as an SB3 model, keep seeing it).

    Raises ValueError when the stack's layers differ from the snapshot's.
    """
    layers = _layers(venv)
    have = [type(layer).__qualname__ for layer in layers]
    want = [name for name, _ in state]
    if have != want:
        raise ValueError(f"set_vec_env_state: the VecEnv stack is {have}, the state is of {want}")
    for layer, (_, attrs) in zip(layers, state, strict=True):
        vars(layer).update(attrs)
