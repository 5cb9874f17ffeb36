"""TorchRL view: B copies of the environment as one batched :class:`torchrl.envs.EnvBase`.

``NCSTorchRLEnv(num_envs=B, **config)`` (or :func:`torchrl_env`) steps every copy of one
:class:`navenv.env_core.NCSCore` in a single call, as ``VmasEnv`` does for VMAS; ``config`` is
that of ``navenv.parallel_env``. Needs the optional extra ``torchrl``.

Keys (batch size ``[B]``, N agents, observation size D, all on the cpu):

==================================  =====================================================
``("agents", "observation")``       (B, N, D) float32, the PettingZoo env's observations
``("agents", "action")``            threshold mode: (B, N, 1) float32 in [-1, 1];
                                    broadcast mode: (B, N) int64 in {0, 1}
                                    (``categorical_actions=True``, the default of TorchRL's
                                    PettingZoo and VMAS wrappers) or (B, N, 2) one-hot
``("agents", "reward")``            (B, N, 1) float32
``("agents", "done" | ...)``        per agent ``done``, ``terminated``, ``truncated``: (B, N, 1)
``"done" | ...``                    per copy: (B, 1), true when any of its agents is
``("agents", "info", key)``         (B, N) float32: the step infos of ``NCSCore.step``
                                    (those of ``parallel_env`` but the a-posteriori bound, a
                                    Python loop over copies that costs as much as the step)
``"state"``                         (B, state_dim) float32, with ``return_state=True``
==================================  =====================================================

Copies are reset by TorchRL (the core's auto-reset is off): ``_reset`` with a partial mask
re-draws only those copies, each from its own random stream, and leaves the others exactly as
they were. ``set_seed(s)`` seeds copy ``b`` with ``s + b``, so the episodes equal those of
``NCSCore(B)`` reset with seed ``s``, and copy ``b`` those of ``parallel_env`` reset with
``s + b``. ``reset(options={...})`` takes the core's options (``"x0"``, ``"comm_cost"``) on a
full reset.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase

from navenv.env_core import NCSConfig, NCSCore
from navenv.errors import ArgumentTypeError, InvalidArgumentError

__all__ = ["GROUP", "NCSTorchRLEnv", "torchrl_env"]

#: The one agent group (VMAS's name; BenchMARL's tasks read it from ``group_map``).
GROUP = "agents"
_OWN = ("num_envs", "categorical_actions", "return_state", "device", "threads", "seed")


class NCSTorchRLEnv(EnvBase):
    """B copies of the navenv network as one batched TorchRL environment (module docstring).

    Arguments: ``num_envs`` (B, default 1); keyword-only ``categorical_actions`` (broadcast
    mode: int64 actions rather than one-hot, default True), ``return_state`` (add ``"state"``,
    default False), ``device`` (``"cpu"`` only), ``threads`` (the integrator's), ``seed``
    (``set_seed`` at construction) and every keyword of ``navenv.parallel_env`` but
    ``render_mode``.
    """

    def __init__(self, num_envs: int = 1, *, categorical_actions: bool = True,
                 return_state: bool = False, device="cpu", threads: int = 1,
                 seed: int | None = None, **config) -> None:  # fmt: skip
        unknown = sorted(set(config) - set(NCSConfig.VALID))
        if unknown:
            valid = sorted(set(NCSConfig.VALID) | set(_OWN))
            raise ArgumentTypeError(f"unknown keyword argument(s) {unknown}; valid are {valid}")
        for name, value in (("categorical_actions", categorical_actions),
                            ("return_state", return_state)):  # fmt: skip
            if not isinstance(value, bool | np.bool_):
                raise ArgumentTypeError(f"{name}: expected a bool, got {value!r}")
        try:
            dev = torch.device(device)
        except (RuntimeError, TypeError) as exc:
            raise ArgumentTypeError(f"device: expected 'cpu', got {device!r}") from exc
        if dev.type != "cpu":
            raise InvalidArgumentError(
                f"device: the simulator runs on the cpu, so the env does too; got {device!r} "
                "(move the data to another device after the env, e.g. in the policy)"
            )
        self.core = NCSCore(num_envs, autoreset=False, threads=threads, **config)
        super().__init__(device=dev, batch_size=torch.Size([self.core.B]))
        self.categorical_actions = bool(categorical_actions)
        self.return_state = bool(return_state)
        mode = self.core.cfg.action_mode
        self._threshold = mode != "broadcast"
        #: Action components per agent: 1 (threshold), 2 (threshold_force: threshold, force).
        self._width = 2 if mode == "threshold_force" else 1
        self._info_keys = self.core.info_keys
        self._last = None  # the latest output as numpy arrays (what a partial reset keeps)
        self._make_specs()
        if seed is not None:
            self.set_seed(seed)

    # -- specs ---------------------------------------------------------------------------------
    @property
    def n_agents(self) -> int:
        """Number of agents N."""
        return self.core.N

    @property
    def agent_names(self) -> list[str]:
        """The agents' names."""
        return list(self.core.agent_names)

    @property
    def group_map(self) -> dict[str, list[str]]:
        """The one agent group: ``{GROUP: agent_names}``."""
        return {GROUP: self.agent_names}

    def _make_specs(self) -> None:
        core = self.core
        B, N, D = core.B, core.N, core.obs_dim
        lo, hi = (torch.from_numpy(np.broadcast_to(v, (B, N, D)).copy()) for v in core.obs_bounds())
        info = Composite({key: Unbounded(shape=(B, N), dtype=torch.float32)
                          for key in self._info_keys}, shape=(B, N))  # fmt: skip
        agents = Composite(
            {"observation": Bounded(lo, hi, shape=(B, N, D), dtype=torch.float32), "info": info},
            shape=(B, N),
        )
        obs = Composite({GROUP: agents}, shape=(B,))
        if self.return_state:
            bound = float(np.float32(core.cfg.divergence_bound))
            obs["state"] = Bounded(-bound, bound, shape=(B, core.state_dim), dtype=torch.float32)
        self.observation_spec = obs
        if self._threshold:
            action = Bounded(-1.0, 1.0, shape=(B, N, self._width), dtype=torch.float32)
        elif self.categorical_actions:
            action = Categorical(2, shape=(B, N), dtype=torch.int64)
        else:
            action = OneHot(2, shape=(B, N, 2), dtype=torch.int64)
        self.full_action_spec = Composite(
            {GROUP: Composite({"action": action}, shape=(B, N))}, shape=(B,)
        )
        self.full_reward_spec = Composite(
            {GROUP: Composite({"reward": Unbounded(shape=(B, N, 1), dtype=torch.float32)},
                              shape=(B, N))}, shape=(B,),
        )  # fmt: skip

        def flags(shape):
            return {k: Categorical(2, shape=shape, dtype=torch.bool)
                    for k in ("done", "terminated", "truncated")}  # fmt: skip

        self.full_done_spec = Composite(
            {**flags((B, 1)), GROUP: Composite(flags((B, N, 1)), shape=(B, N))}, shape=(B,)
        )

    # -- reset, step, seed ---------------------------------------------------------------------
    def _reset_mask(self, tensordict: TensorDictBase | None) -> np.ndarray | None:
        """The copies to reset, from the root and the agents' ``_reset`` (None: all)."""
        if tensordict is None:
            return None
        mask = None
        # A copy resets as a whole: one agent's reset signal resets its copy.
        for key in ("_reset", (GROUP, "_reset")):
            r = tensordict.get(key, None)
            if r is not None:
                r = r.reshape(self.core.B, -1).any(-1).numpy()
                mask = r if mask is None else mask | r
        return mask

    def _reset(self, tensordict: TensorDictBase | None = None, *, options: dict | None = None,
               **kwargs) -> TensorDictBase:  # fmt: skip
        if kwargs:
            raise ArgumentTypeError(
                f"reset: unknown keyword argument(s) {sorted(kwargs)}; the env takes options= "
                "(seed it with env.set_seed(seed))"
            )
        core = self.core
        mask = self._reset_mask(tensordict)
        if mask is None or mask.all() or self._last is None:
            obs, infos = core.reset(options=options)
            B, N = core.B, core.N
            flags = np.zeros((2, B, N), dtype=np.bool_)
            self._last = (obs, flags[0], flags[1], self._info_block(infos))
        else:
            if options is not None:
                raise InvalidArgumentError(
                    "reset: options apply to a full reset; a partial reset (a '_reset' mask) "
                    "draws the chosen copies as an auto-reset does"
                )
            obs_k, infos_k = core.reset_copies(mask)
            # Copies: the arrays of the previous output are shared with its tensors.
            obs, term, trunc, info = (a.copy() for a in self._last)
            obs[mask] = obs_k
            term[mask] = False
            trunc[mask] = False
            info[:, mask] = self._info_block(infos_k)
            self._last = (obs, term, trunc, info)
        return self._output(*self._last, reward=None)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action")).detach()
        if not (self._threshold or self.categorical_actions):
            action = action.argmax(-1)
        obs, reward, term, trunc, infos = self.core.step(action.numpy())
        self._last = (obs, term, trunc, self._info_block(infos))
        return self._output(*self._last, reward=reward)

    def _set_seed(self, seed: int | None) -> None:
        # The next reset draws from the new streams (copy b from seed + b, as NCSCore.seed).
        self.core.seed(seed)

    # -- output --------------------------------------------------------------------------------
    def _info_block(self, infos: dict) -> np.ndarray:
        """The info arrays as one (K, B', N) float32 block (one conversion, then views)."""
        return np.stack([infos[k] for k in self._info_keys]).astype(np.float32)

    def _output(self, obs, term, trunc, info, reward) -> TensorDict:
        B, N = self.core.B, self.core.N
        term_t = torch.from_numpy(term).unsqueeze(-1)
        trunc_t = torch.from_numpy(trunc).unsqueeze(-1)
        done_t = term_t | trunc_t
        agents = {
            "observation": torch.from_numpy(obs),
            "done": done_t,
            "terminated": term_t,
            "truncated": trunc_t,
            "info": TensorDict(
                dict(zip(self._info_keys, torch.from_numpy(info).unbind(0), strict=True)),
                batch_size=(B, N),
            ),
        }
        if reward is not None:
            agents["reward"] = torch.from_numpy(reward.astype(np.float32)).unsqueeze(-1)
        out = {
            GROUP: TensorDict(agents, batch_size=(B, N)),
            "done": done_t.any(1),
            "terminated": term_t.any(1),
            "truncated": trunc_t.any(1),
        }
        if self.return_state:
            out["state"] = torch.from_numpy(self.core.state_array())
        return TensorDict(out, batch_size=(B,))

    def __repr__(self) -> str:
        cfg = self.core.cfg
        return (f"{type(self).__name__}(num_envs={self.core.B}, n_agents={self.core.N}, "
                f"action_mode={cfg.action_mode!r}, batch_size={self.batch_size}, "
                f"device={self.device})")  # fmt: skip


def torchrl_env(num_envs: int = 1, **kwargs) -> NCSTorchRLEnv:
    """The batched TorchRL env (see :class:`NCSTorchRLEnv`)."""
    return NCSTorchRLEnv(num_envs, **kwargs)
