"""``ncs_v0``: the PettingZoo parallel environment of the navigator architecture.

``parallel_env`` is a thin dict view over the batched core :class:`navenv.env_core.NCSCore`
with one copy; ``batched_env`` is the core itself; ``raw_env`` is ``parallel_to_aec`` of the
parallel view and ``env`` adds PettingZoo's usual wrappers. ``gym_env`` is a single-agent
Gymnasium view (joint action, team reward).
"""

from __future__ import annotations

import copy

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle
from pettingzoo import ParallelEnv
from pettingzoo.utils import parallel_to_aec, wrappers

from navenv.env_core import NCSCore
from navenv.errors import ActionError, ArgumentTypeError, InvalidArgumentError
from navenv.simulator import Signals

__all__ = ["NCSGymEnv", "NCSParallelEnv", "batched_env", "env", "gym_env", "parallel_env",
           "raw_env"]  # fmt: skip

RENDER_MODES = ("human", "rgb_array", "ansi")


def batched_env(num_envs: int = 1, **kwargs) -> NCSCore:
    """The batched core: ``num_envs`` copies stepped with arrays (see :class:`NCSCore`)."""
    return NCSCore(num_envs, **kwargs)


class NCSParallelEnv(ParallelEnv, EzPickle):
    """Agents of an uncertain networked control system learn when to broadcast.

    Description
    -----------
    Each agent ``i`` has an ideal model, a navigator (the ideal model fed with neighbours'
    broadcasts) and a real plant with unknown uncertainty that a disturbance-observer control
    generator drives to follow the navigator (MODEL.md). Agents broadcast navigator outputs.
    The action replaces the trigger: it decides when agent ``i`` broadcasts. The default
    scenario is the paper's Section VI (4 scalar agents on a line graph, consensus,
    ``F(s) = 30 / (s + 30)``, uncertainty ``sum_j 0.2 x_j^2``).

    Action Space
    ------------
    ``action_mode="threshold"`` (default): ``Box(-1, 1, (1,), float32)`` per agent, mapped on a
    log scale to the event threshold ``eps = eps_min * (eps_max / eps_min) ** ((a + 1) / 2)``;
    the event trigger ``||y_i^s - yhat_i|| >= eps`` then runs at substep resolution (instants
    located inside the substep) until the next decision, so several broadcasts may happen in one
    step. ``action_mode="broadcast"``: ``Discrete(2)`` per agent; 1 broadcasts at the decision
    instant, so an agent broadcasts at most once per decision period.

    Observation Space
    -----------------
    ``Box`` float32 per agent, local information only (never the ideal model); fields by name in
    ``env.observation_layout`` (a :class:`navenv.env_core.ObservationLayout`):

    ======================  =======  ====================================================
    field                   size     meaning
    ======================  =======  ====================================================
    y_s                     m        navigator output
    u_s                     m        navigator input
    last_broadcast          m        value the agent sent last
    gap                     m        ``y_s - last_broadcast``
    time_since_broadcast    1        seconds since the agent's last broadcast
    time                    1        seconds since the episode began
    time_to_go              1        seconds until the horizon
    eps_prev                1        threshold in force during the last step (0: broadcast mode)
    neighbours              D m      held neighbour values minus ``y_s`` (D = max in-degree),
                                     zero-padded
    neighbour_mask          D        1 for a real neighbour, 0 for padding
    y_real                  m        the agent's real output (only with ``observe_real=True``)
    ======================  =======  ====================================================

    Output-like fields are clipped to ``[-1000, 1000]``; times lie in ``[0, horizon]``.

    Rewards
    -------
    Per step, ``-(comm_cost * b + error_weight * e)`` where ``b`` is the mean number of
    broadcasts per agent in the step and ``e`` the step's time average of
    ``max_i ||y_i^s - y_i^id||_inf`` (capped at 100). ``reward_scope="team"`` (default) gives
    every agent this reward; ``"neighbourhood"`` averages broadcasts and per-agent errors over
    the closed neighbourhood of each agent. A diverged episode ends with a penalty of
    ``(remaining steps + 1) * worst step cost``, so ending early never pays.
    ``infos[agent]`` holds the decomposition: ``broadcasts`` (this step), ``broadcasts_total``,
    ``nav_ideal_error``, ``real_nav_error``, ``error_bound_a_posteriori`` (bound (19) with the
    observed max |y| as rho_y; inf where (17) fails), ``diverged``, ``time``.

    Starting State
    --------------
    ``x0`` uniform on ``[x0_low, x0_high]`` (default [-5, 5]) per agent and state, the same for
    every layer, or ``reset(options={"x0": ...})``; every agent broadcasts at ``t = 0``.
    Uncertainty families (``Uniform`` parameters) are drawn per episode.

    Episode End
    -----------
    Truncation at the horizon (``horizon`` seconds, default 10, or ``max_cycles`` decisions).
    Termination with ``infos[agent]["diverged"] = True`` when any state becomes non-finite or
    leaves ``|x| <= divergence_bound`` (default 1e6), which can happen when (17) fails; the
    observation is then the last finite one. Agents are removed from ``agents`` when done.

    Arguments
    ---------
    Keyword-only: ``scenario`` (name or Network, default ``"paper"``) with ``scenario_kwargs``,
    or network pieces ``graph``, ``num_agents``, ``models``, ``algorithm``, ``uncertainty``,
    ``omega`` (not both); ``decision_period`` (0.05 s), ``substep`` (1e-3 s, a divisor of the
    decision period), ``horizon`` (10 s) or ``max_cycles``; ``action_mode``; ``eps_min`` (0.01),
    ``eps_max`` (2.0); ``comm_cost`` (0.01), ``error_weight`` (1.0), ``reward_scope``;
    ``observe_real`` (False); ``x0_low``, ``x0_high``, ``x0_sampler``; ``divergence_bound``;
    ``render_mode``.

    Version History
    ---------------
    * v0: initial release.
    """

    metadata = {
        "name": "ncs_v0",
        "render_modes": list(RENDER_MODES),
        "is_parallelizable": True,
        "render_fps": 20,
    }

    def __init__(self, *, render_mode: str | None = None, **kwargs) -> None:
        EzPickle.__init__(self, render_mode=render_mode, **kwargs)
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise InvalidArgumentError(
                f"render_mode: expected None or one of {RENDER_MODES}, got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.core = NCSCore(1, autoreset=False, **kwargs)
        N = self.core.N
        self.possible_agents = [f"agent_{i}" for i in range(N)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        lo, hi = self.core.obs_bounds()
        self._obs_space = {a: spaces.Box(lo, hi, dtype=np.float32) for a in self.possible_agents}
        if self.core.cfg.action_mode == "threshold":
            self._act_space = {a: spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
                               for a in self.possible_agents}  # fmt: skip
        else:
            self._act_space = {a: spaces.Discrete(2) for a in self.possible_agents}
        bound = np.float32(self.core.cfg.divergence_bound)
        self.state_space = spaces.Box(-bound, bound, (self.core.state_dim,), dtype=np.float32)
        self.observation_layout = self.core.layout
        self._history: list = []

    # -- spaces --------------------------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._act_space[agent]

    @property
    def network(self):
        return self.core.network

    # -- API -----------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, info = self.core.reset(seed=seed, options=options)
        self.np_random = self.core._rngs[0]
        self.agents = list(self.possible_agents)
        self._history = []
        self._record(np.zeros(self.core.N, dtype=np.int64) + 1)
        total = info["broadcasts_total"][0]
        infos = {a: {"broadcasts_total": int(total[i])} for i, a in enumerate(self.agents)}
        return self._dict(obs[0].astype(np.float32)), infos

    def _dict(self, arr) -> dict:
        return {a: arr[self._index[a]] for a in self.agents}

    def _actions_array(self, actions) -> np.ndarray:
        if not isinstance(actions, dict):
            raise ActionError(f"actions: expected a dict agent -> action, got {type(actions).__name__}")
        missing = [a for a in self.agents if a not in actions]
        extra = [a for a in actions if a not in self.agents]
        if missing or extra:
            raise ActionError(
                f"actions: missing agents {missing} and unexpected agents {extra}; give one "
                f"action for each of {self.agents}"
            )
        out = np.zeros((1, self.core.N))
        threshold = self.core.cfg.action_mode == "threshold"
        for a, v in actions.items():
            arr = np.asarray(v)
            if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number)
                                           or arr.dtype == np.bool_):  # fmt: skip
                raise ActionError(f"actions[{a!r}]: expected a number, got {v!r}")
            if arr.size != 1:
                raise ActionError(f"actions[{a!r}]: expected a single value, got shape {arr.shape}")
            val = float(arr.reshape(()))
            if not threshold and np.issubdtype(arr.dtype, np.floating) and val not in (0.0, 1.0):
                raise ActionError(f"actions[{a!r}]: broadcast mode takes 0 or 1, got {v!r}")
            out[0, self._index[a]] = val
        return out

    def step(self, actions):
        if not self.agents:
            raise InvalidArgumentError("step called on a finished episode: call reset() first")
        try:
            a = self._actions_array(actions)
            obs, rew, term, trunc, info = self.core.step(a)
        except ActionError as exc:
            raise ActionError(str(exc).replace("of copy 0 ", "")) from None
        bound = self.core.error_bound(0)
        self._record(info["broadcasts"][0])
        agents = list(self.agents)
        infos = {}
        for a in agents:
            i = self._index[a]
            infos[a] = {
                "broadcasts": int(info["broadcasts"][0, i]),
                "broadcasts_total": int(info["broadcasts_total"][0, i]),
                "nav_ideal_error": float(info["nav_ideal_error"][0, i]),
                "real_nav_error": float(info["real_nav_error"][0, i]),
                "error_bound_a_posteriori": bound,
                "diverged": bool(info["diverged"][0, i]),
                "time": float(info["time"][0, i]),
            }
        observations = {a: obs[0, self._index[a]] for a in agents}
        rewards = {a: float(rew[0, self._index[a]]) for a in agents}
        terminations = {a: bool(term[0, self._index[a]]) for a in agents}
        truncations = {a: bool(trunc[0, self._index[a]]) for a in agents}
        self.agents = [a for a in agents if not (terminations[a] or truncations[a])]
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        if self.core.state is None:
            raise InvalidArgumentError("state() before reset(): call reset() first")
        return self.core.state_array()[0]

    # -- rendering -----------------------------------------------------------------------------
    def _record(self, bcount) -> None:
        if self.render_mode is None:
            return
        core = self.core
        y = {k: np.einsum("imn,in->im", core._C, core._view(k)[:, :, 0]) for k in ("x_id", "x_s", "x")}
        t = float(core.state.kstep[0] * core.cfg.substep)
        self._history.append((t, y, np.asarray(bcount).copy()))

    def _trajectory(self):
        from types import SimpleNamespace

        t = np.array([h[0] for h in self._history])
        layers = {}
        for key, name in (("x_id", "ideal"), ("x_s", "navigator"), ("x", "real")):
            ys = np.stack([h[1][key] for h in self._history])
            layers[name] = Signals(ys, ys)
        broadcasts = [(h[0], i) for h in self._history for i in np.flatnonzero(h[2])]

        def error(a="navigator", b="ideal"):
            return np.abs(layers[a].y - layers[b].y).max(axis=(1, 2))

        return SimpleNamespace(t=t, broadcasts=broadcasts, error=error, **layers)

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without render_mode; pass render_mode=...")
            return None
        if self.render_mode == "ansi":
            if not self._history:
                return ""
            t, y, b = self._history[-1]
            ys = " ".join(f"{v:+.3f}" for v in y["x_s"].ravel())
            return f"t={t:6.3f} y_s=[{ys}] broadcasts={b.tolist()}"
        from navenv.render import trajectory_image

        img = trajectory_image(self._trajectory())
        if self.render_mode == "human":
            from navenv.render import _pyplot

            plt = _pyplot()
            plt.imshow(img)
            plt.axis("off")
            plt.pause(0.001)
            return None
        return img

    def close(self) -> None:
        self._history = []

    def __deepcopy__(self, memo):
        new = type(self).__new__(type(self))
        memo[id(self)] = new
        for k, v in self.__dict__.items():
            setattr(new, k, copy.deepcopy(v, memo))
        return new


def parallel_env(**kwargs) -> NCSParallelEnv:
    """The PettingZoo ``ParallelEnv`` (see :class:`NCSParallelEnv`)."""
    return NCSParallelEnv(**kwargs)


def raw_env(**kwargs):
    """The AEC version: ``parallel_to_aec(parallel_env(**kwargs))``."""
    return parallel_to_aec(parallel_env(**kwargs))


def env(**kwargs):
    """The AEC version with PettingZoo's usual wrappers (order enforcing, bounds checks)."""
    e = raw_env(**kwargs)
    if parallel_env_mode(kwargs) == "threshold":
        e = wrappers.ClipOutOfBoundsWrapper(e)
    else:
        e = wrappers.AssertOutOfBoundsWrapper(e)
    return wrappers.OrderEnforcingWrapper(e)


def parallel_env_mode(kwargs) -> str:
    """The action mode that ``kwargs`` select."""
    return kwargs.get("action_mode", "threshold")


class NCSGymEnv(gymnasium.Env):
    """Single-agent Gymnasium view: the joint action of all agents, the team reward.

    Observation ``Box`` of shape (N, D) (every agent's local observation); action
    ``Box(-1, 1, (N,))`` in threshold mode or ``MultiBinary(N)`` in broadcast mode; reward the
    team reward (the mean of the agents' rewards). Truncation is left to ``TimeLimit``
    (registered with ``max_episode_steps``) and also reported by the env itself.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 20}

    def __init__(self, *, render_mode: str | None = None, **kwargs) -> None:
        self._par = NCSParallelEnv(render_mode=render_mode, **kwargs)
        self.render_mode = render_mode
        core = self._par.core
        lo, hi = core.obs_bounds()
        N = core.N
        self.observation_space = spaces.Box(np.tile(lo, (N, 1)), np.tile(hi, (N, 1)),
                                            dtype=np.float32)  # fmt: skip
        if core.cfg.action_mode == "threshold":
            self.action_space = spaces.Box(-1.0, 1.0, (N,), dtype=np.float32)
        else:
            self.action_space = spaces.MultiBinary(N)

    @property
    def core(self) -> NCSCore:
        return self._par.core

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None and not self.core._seeded:
            seed = int(self.np_random.integers(2**31 - 1))
        obs, info = self.core.reset(seed=seed, options=options)
        self._par.agents = list(self._par.possible_agents)
        return obs[0].astype(np.float32), {"broadcasts_total": info["broadcasts_total"][0]}

    def step(self, action):
        a = np.asarray(action)
        if a.shape != (self.core.N,):
            raise ActionError(f"action: expected shape ({self.core.N},), got {a.shape}")
        obs, rew, term, trunc, info = self.core.step(a[None])
        infos = {k: v[0] for k, v in info.items() if not k.startswith("_")}
        return (obs[0], float(rew[0].mean()), bool(term[0, 0]), bool(trunc[0, 0]), infos)

    def render(self):
        return self._par.render()


def gym_env(**kwargs) -> NCSGymEnv:
    """The single-agent Gymnasium view (see :class:`NCSGymEnv`)."""
    return NCSGymEnv(**kwargs)
