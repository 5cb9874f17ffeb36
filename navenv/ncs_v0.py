"""``ncs_v0``: the PettingZoo parallel environment of the navigator architecture.

``parallel_env`` is a thin dict view over the batched core :class:`navenv.env_core.NCSCore`
with one copy; ``batched_env`` is the core itself; ``raw_env`` is ``parallel_to_aec`` of the
parallel view and ``env`` adds PettingZoo's usual wrappers. ``gym_env`` is a single-agent
Gymnasium view (joint action, team reward).
"""

from __future__ import annotations

import copy
import warnings
from typing import ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import parallel_to_aec, wrappers

from navenv import _env_kernel as EK
from navenv.env_core import (
    _BOOL_THRESHOLD,
    ACK_INFO_KEYS,
    CHANNEL_INFO_KEYS,
    THRESHOLD_MODES,
    NCSConfig,
    NCSCore,
)
from navenv.errors import ActionError, ArgumentTypeError, InvalidArgumentError
from navenv.observation import table as observation_table
from navenv.simulator import Signals

__all__ = ["NCSGymEnv", "NCSParallelEnv", "batched_env", "env", "episode_on_core", "gym_env",
           "parallel_env", "raw_env"]  # fmt: skip

RENDER_MODES = ("human", "rgb_array", "ansi")


def batched_env(num_envs: int = 1, **kwargs) -> NCSCore:
    """The batched core: ``num_envs`` copies stepped with arrays (see :class:`NCSCore`)."""
    return NCSCore(num_envs, **kwargs)


def _instant(core: NCSCore, b: int, bcount) -> tuple:
    """Copy ``b`` of ``core`` now, as the render history records it: ``(t, outputs of each
    layer, broadcasts of the step)``."""
    y = {k: np.einsum("imn,in->im", core._C, core._view(k)[:, :, b])
         for k in ("x_id", "x_s", "x")}  # fmt: skip
    return float(core.state.kstep[b] * core.cfg.substep), y, np.asarray(bcount).copy()


def _trajectory_of(history: list):
    """A history of :func:`_instant` as the trajectory ``NCSParallelEnv.trajectory`` returns."""
    from types import SimpleNamespace

    t = np.array([h[0] for h in history])
    layers = {}
    for key, name in (("x_id", "ideal"), ("x_s", "navigator"), ("x", "real")):
        ys = np.stack([h[1][key] for h in history])
        layers[name] = Signals(ys, ys)
    broadcasts = [(h[0], i) for h in history for i in np.flatnonzero(h[2])]

    def error(a="navigator", b="ideal"):
        return np.abs(layers[a].y - layers[b].y).max(axis=(1, 2))

    return SimpleNamespace(t=t, broadcasts=broadcasts, error=error, **layers)


def episode_on_core(policy, seed: int, **env_kwargs):
    """One episode of ``policy`` (an ``agents`` policy) from ``reset(seed=seed)``, run on a
    batched core, as the trajectory ``NCSParallelEnv.trajectory`` gives for the same episode.

    The core has two copies, so that it runs the kernel over copies: a command that uses only
    the batched core (the main job) then needs no compile of the one-copy kernel for a figure.
    Copy 0 is the episode (copy ``b`` is seeded ``seed + b``, so copy 0 equals a single env)."""
    core = batched_env(2, autoreset=False, **env_kwargs)
    policy.bind(core)
    policy.reset(seed=seed)
    obs, _ = core.reset(seed=seed)
    history = [_instant(core, 0, np.ones(core.N, dtype=np.int64))]
    for _ in range(core.cfg.max_cycles):
        state = core.state_array() if policy.needs_state else None
        obs, _, term, trunc, info = core.step(policy.act(obs, state=state))
        history.append(_instant(core, 0, info["broadcasts"][0]))
        if term[0, 0] or trunc[0, 0]:
            break
    return _trajectory_of(history)


#: The per-agent info keys of every step and reset (``error_bound_a_posteriori`` besides).
_AGENT_INFO_KEYS = ("broadcasts", "broadcasts_total", "nav_ideal_error", "real_nav_error",
                    "diverged", "time")


class NCSParallelEnv(ParallelEnv):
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
    ``action_mode="threshold_force"``: ``Box(-1, 1, (2,), float32)`` per agent, the threshold
    as in threshold mode and a force component: above 0 the agent broadcasts at the decision
    instant as well (a re-send, which threshold mode cannot express: the gap is 0 just after a
    broadcast). With a channel ``...+acks`` and ``observe_acks=True`` the agent sees which
    neighbours have acknowledged its latest value; with ``observe_ack_gap=True``, how far its
    output has moved from the newest value each of them has acknowledged (what a receiver that
    lost the latest packets may still hold).

    Observation Space
    -----------------
    ``Box`` float32 per agent, local information only (never the ideal model); fields by name in
    ``env.observation_layout`` (a :class:`navenv.env_core.ObservationLayout`):

    {observation_fields}

    D is the largest in-degree; the fields come from ``navenv.observation.FIELDS``.

    Rewards
    -------
    Per step, ``-(comm_cost * b + error_weight * e)`` where ``b`` is the mean over agents of
    the broadcasts in the step (an agent's count capped at 4 per substep, i.e. 200 per decision
    at the defaults; threshold mode can fire more than once per substep) and ``e`` the step's
    time average of ``max_i ||y_i^s - y_i^id||_inf`` (capped at 100). ``reward_scope="team"``
    (default) gives every agent this reward; ``"neighbourhood"`` averages broadcasts and
    per-agent errors over the closed neighbourhood of each agent. The step that diverges also
    pays ``max_cycles * worst step cost`` (``core.worst_step_cost``), so a diverged episode's
    return is below that of any episode that reaches the horizon: ending early never pays.
    ``infos[agent]`` holds the decomposition: ``broadcasts`` (this step), ``broadcasts_total``,
    ``nav_ideal_error``, ``real_nav_error``, ``error_bound_a_posteriori`` (bound (19) with the
    observed max |y| as rho_y; inf where (17) fails), ``diverged``, ``time``; under a channel
    also ``packets_sent``, ``packets_delivered``, ``packets_lost`` (this episode, over the
    agent's out-links, the t = 0 packets included) and ``held_age_mean`` (mean age of the values
    the agent holds).

    Communication
    -------------
    ``channel`` (a :mod:`navenv.channels` object or name such as ``"delay:0.05+bernoulli:0.2"``;
    default: every broadcast arrives at once) delays and loses packets per directed link; the
    channel's draws come from a stream of its own, spawned from the seed, so a channel without
    randomness leaves every episode as it is without a channel.

    Starting State
    --------------
    ``x0`` uniform on ``[x0_low, x0_high]`` (default [-5, 5]) per agent and state, the same for
    every layer, or ``reset(options={"x0": ...})`` ((N, n), or (N,) for scalar agents; other
    option keys are ignored with a warning); every agent broadcasts at ``t = 0``. Uncertainty
    families (``Uniform`` parameters) are drawn per episode.

    Seeding
    -------
    Only through ``reset(seed=...)``; ``np_random`` is the generator every draw comes from
    (the initial state, then the uncertainty parameters). The same seed gives the same episode
    bit for bit, and copy ``b`` of ``batched_env(num_envs=B)`` reset with ``seed`` equals this
    environment reset with ``seed + b``.

    Episode End
    -----------
    Truncation at the horizon (``horizon`` seconds, default 10, or ``max_cycles`` decisions).
    Termination with ``infos[agent]["diverged"] = True`` when any state becomes non-finite or
    leaves ``|x| <= divergence_bound`` (default 1e6), which can happen when (17) fails; the
    observation is then the last finite one (no NaN reaches an observation or a reward).
    Agents are removed from ``agents`` when done; stepping a finished episode raises.

    Actions are validated: missing or extra agents, non-numbers, NaN/inf, values outside
    [-1, 1] (threshold) or other than 0/1 (broadcast) raise :class:`navenv.errors.ActionError`
    naming the agent and the value; numpy integers and floats of any width are accepted.

    ``state()`` (after ``reset``) is the privileged global state in ``state_space``: every
    layer's states, the held broadcasts and the time (under a channel also the value held on
    each link and its age), clipped to ``divergence_bound``.

    Arguments
    ---------
    Keyword-only: ``scenario`` (name or Network, default ``"paper"``) with ``scenario_kwargs``,
    or network pieces ``graph``, ``num_agents``, ``models``, ``algorithm``, ``uncertainty``,
    ``omega`` (not both); ``decision_period`` (0.05 s), ``substep`` (1e-3 s, a divisor of the
    decision period), ``horizon`` (10 s) or ``max_cycles``; ``action_mode``; ``eps_min`` (0.01),
    ``eps_max`` (2.0); ``comm_cost`` (0.5, or a pair ``(lo, hi)``: each episode draws its
    price log-uniformly, ``reset(options={"comm_cost": c})`` fixes it), ``observe_comm_cost``
    (False), ``error_weight`` (1.0), ``reward_scope``; ``observe_real`` (False); ``channel``
    (None), ``observe_age`` (False), ``observe_acks`` and ``observe_ack_gap`` (False, a channel
    with acks); ``trigger`` (broadcast mode's base trigger, run by the
    integrator with located events; an action 1 adds a broadcast to it; default none);
    ``x0_low``, ``x0_high``, ``x0_sampler``; ``divergence_bound``; ``render_mode``.

    Version History
    ---------------
    * v0: initial release.
    """

    metadata: ClassVar[dict] = {
        "name": "ncs_v0",
        "render_modes": list(RENDER_MODES),
        "is_parallelizable": True,
        "render_fps": 20,
    }

    def __init__(self, *, render_mode: str | None = None, **kwargs) -> None:
        # An instance's own copy: mutating it never changes the class or other instances.
        self.metadata = copy.deepcopy(type(self).metadata)
        _check_keywords(kwargs)
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise InvalidArgumentError(
                f"render_mode: expected None or one of {RENDER_MODES}, got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.core = NCSCore(1, autoreset=False, **kwargs)
        self.possible_agents = list(self.core.agent_names)
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        lo, hi = self.core.obs_bounds()
        self._obs_space = {a: spaces.Box(lo, hi, dtype=np.float32) for a in self.possible_agents}
        mode = self.core.cfg.action_mode
        if mode in THRESHOLD_MODES:
            width = 2 if mode == "threshold_force" else 1
            self._act_space = {a: spaces.Box(-1.0, 1.0, (width,), dtype=np.float32)
                               for a in self.possible_agents}  # fmt: skip
        else:
            self._act_space = {a: spaces.Discrete(2) for a in self.possible_agents}
        bound = np.float32(self.core.cfg.divergence_bound)
        self.state_space = spaces.Box(-bound, bound, (self.core.state_dim,), dtype=np.float32)
        self.observation_layout = self.core.layout
        self._history: list = []
        self._window = None

    # -- spaces --------------------------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Space:
        """The agent's observation ``Box`` (float32)."""
        return self._obs_space[agent]

    def action_space(self, agent: str) -> spaces.Space:
        """``Box(-1, 1, (1,))`` in threshold mode, ``Discrete(2)`` in broadcast mode,
        ``Box(-1, 1, (2,))`` in threshold_force mode."""
        return self._act_space[agent]

    @property
    def network(self):
        """The :class:`~navenv.network.Network` being simulated."""
        return self.core.network

    @property
    def np_random(self) -> np.random.Generator:
        """The generator of the episode's random draws (set by ``reset(seed=...)``)."""
        return self.core._rngs[0]

    @np_random.setter
    def np_random(self, rng: np.random.Generator) -> None:
        if not isinstance(rng, np.random.Generator):
            raise ArgumentTypeError(f"np_random: expected a numpy Generator, got {rng!r}")
        self.core._rngs[0] = rng
        self.core._seeded = True

    # -- API -----------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode; returns per-agent observations and infos (copy 0 of the core)."""
        obs, info = self.core.reset(seed=seed, options=options)
        self._start_episode()
        return {a: obs[0, i] for i, a in enumerate(self.agents)}, self._agent_infos(info)

    def _agent_infos(self, info: dict) -> dict:
        """Copy 0's (B, N) info arrays as one dict of Python scalars per live agent, with the
        a-posteriori bound (the same keys at reset as at every step)."""
        bound = self.core.error_bound(0)
        rows = {key: arr[0].tolist() for key, arr in info.items()
                if key in _AGENT_INFO_KEYS or key in CHANNEL_INFO_KEYS
                or key in ACK_INFO_KEYS}  # fmt: skip
        index = self._index
        out = {}
        for a in self.agents:
            i = index[a]
            d = {key: row[i] for key, row in rows.items()}
            d["error_bound_a_posteriori"] = bound
            out[a] = d
        return out

    def _start_episode(self) -> None:
        self.agents = list(self.possible_agents)
        self._history = []
        self._record(np.ones(self.core.N, dtype=np.int64))

    def _actions_array(self, actions) -> np.ndarray:
        """The actions as the core's (N, 1) float64 array (values checked by the core)."""
        if not isinstance(actions, dict):
            raise ActionError(
                f"actions: expected a dict agent -> action, got {type(actions).__name__}"
            )
        if actions.keys() != set(self.agents):
            missing = [a for a in self.agents if a not in actions]
            extra = [a for a in actions if a not in self.agents]
            raise ActionError(
                f"actions: missing agents {missing} and unexpected agents {extra}; give one "
                f"action for each of {self.agents}"
            )
        if self.core.cfg.action_mode == "threshold_force":
            return self._pair_actions(actions)
        values = [0.0] * self.core.N
        index = self._index
        threshold = self.core.cfg.action_mode == "threshold"
        for a, v in actions.items():
            if threshold and (type(v) in _BOOL_TYPES
                              or (type(v) is np.ndarray and v.dtype == np.bool_)):
                raise ActionError(f"{_BOOL_THRESHOLD} (actions[{a!r}] = {v!r})")
            values[index[a]] = _action_value(a, v)
        return np.array(values).reshape(-1, 1)

    def _pair_actions(self, actions: dict) -> np.ndarray:
        """threshold_force mode: each action a pair (threshold, force) -> the core's (N, 2, 1)."""
        out = np.zeros((self.core.N, 2, 1))
        for a, v in actions.items():
            arr = np.asarray(v)
            if arr.dtype == np.bool_ or arr.dtype == object or not np.issubdtype(
                    arr.dtype, np.number) or arr.shape not in ((2,), (1, 2)):  # fmt: skip
                raise ActionError(
                    f"actions[{a!r}]: threshold_force mode takes two numbers in [-1, 1] "
                    f"(threshold, force), got {v!r}"
                )
            out[self._index[a], :, 0] = arr.reshape(2)
        return out

    def step(self, actions):
        """One decision step for a dict of actions of every live agent; returns per-agent
        observations, rewards, terminations, truncations and infos."""
        if not self.agents:
            raise InvalidArgumentError(_no_episode(self.core))
        core = self.core
        obs, (fl, it, fg), _, _ = core._step(self._actions_array(actions))
        self._record(it[EK.IT_BROADCASTS, 0])
        bound = core.error_bound(0)
        # Copy 0's rows as Python lists: one tolist per block instead of a numpy scalar per
        # agent and key (the per-agent values are Python floats, ints and bools).
        fl, it, fg = fl[:, 0].tolist(), it[:, 0].tolist(), fg[:, 0].tolist()
        reward, nav, real, time = fl[EK.FL_REWARD], fl[EK.FL_NAV], fl[EK.FL_REAL], fl[EK.FL_TIME]
        bcast, total = it[EK.IT_BROADCASTS], it[EK.IT_TOTAL]
        term, trunc, div = fg[EK.FG_TERMINATED], fg[EK.FG_TRUNCATED], fg[EK.FG_DIVERGED]
        rows = obs[0]
        agents = self.agents
        index = self._index
        observations, rewards, terminations, truncations, infos = {}, {}, {}, {}, {}
        for a in agents:
            i = index[a]
            observations[a] = rows[i]
            rewards[a] = reward[i]
            terminations[a] = term[i]
            truncations[a] = trunc[i]
            infos[a] = {
                "broadcasts": bcast[i],
                "broadcasts_total": total[i],
                "nav_ideal_error": nav[i],
                "real_nav_error": real[i],
                "error_bound_a_posteriori": bound,
                "diverged": div[i],
                "time": time[i],
            }
        if core.cfg.channel is not None:
            for key, arr in core.channel_infos().items():
                row = arr[0].tolist()
                for a in agents:
                    infos[a][key] = row[index[a]]
        self.agents = [a for a in agents if not (terminations[a] or truncations[a])]
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The global state (float32, inside ``state_space``); needs a ``reset`` first."""
        if self.core.state is None:
            raise InvalidArgumentError("state() before reset(): call reset() first")
        return self.core.state_array()[0]

    # -- rendering -----------------------------------------------------------------------------
    def _record(self, bcount) -> None:
        if self.render_mode is not None:
            self._history.append(_instant(self.core, 0, bcount))

    def trajectory(self):
        """The episode so far (needs a ``render_mode``): ``t``, the ``ideal``, ``navigator`` and
        ``real`` outputs, the ``broadcasts`` as (time, agent) and ``error(a, b)``, the largest
        output difference of two layers at each recorded instant."""
        if self.render_mode is None:
            raise InvalidArgumentError(
                "trajectory() records nothing without a render_mode: make the env with "
                "render_mode='rgb_array'"
            )
        return _trajectory_of(self._history)

    def render(self, mode: str | None = None):
        """``"rgb_array"``: the episode so far (outputs of every layer, broadcast ticks) as an
        (H, W, 3) uint8 image; ``"ansi"``: a line with the time, navigator outputs and the last
        step's broadcasts; ``"human"``: the image in a matplotlib window (returns None).

        The mode is the env's ``render_mode``, fixed when it is made (PettingZoo and Gymnasium
        API: ``render()`` takes no argument). ``mode`` is accepted for callers that pass one
        (RLlib's ``ParallelPettingZooEnv.render`` calls ``env.render(self.render_mode)``, its
        own attribute, usually None): None or the env's own ``render_mode``; another mode is an
        :class:`InvalidArgumentError` (the history a mode needs is recorded from the start)."""
        if mode is not None and mode != self.render_mode:
            if not isinstance(mode, str):
                raise ArgumentTypeError(
                    f"render(mode): expected None or one of {RENDER_MODES}, got {mode!r}"
                )
            if mode not in RENDER_MODES:
                raise InvalidArgumentError(
                    f"render(mode): unknown mode {mode!r}; valid are None (the env's "
                    f"render_mode) and {RENDER_MODES}"
                )
            raise InvalidArgumentError(
                f"render(mode={mode!r}): this env was made with render_mode="
                f"{self.render_mode!r}, and the mode is fixed when the env is made; make it with "
                f"render_mode={mode!r} (or call render() with no argument)"
            )
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without render_mode; pass render_mode=...")
            return None
        if self.render_mode == "ansi":
            if not self._history:
                return "(not reset)"
            t, y, b = self._history[-1]
            ys = " ".join(f"{v:+.3f}" for v in y["x_s"].ravel())
            return f"t={t:6.3f} y_s=[{ys}] broadcasts={b.tolist()}"
        from navenv.render import trajectory_image

        if self._history:
            with warnings.catch_warnings():
                # Right after reset the history is one instant (a zero-width time axis).
                warnings.filterwarnings("ignore", "Attempting to set identical", UserWarning)
                img = trajectory_image(self.trajectory())
        else:
            img = np.full((360, 640, 3), 255, dtype=np.uint8)  # not reset yet: a blank picture
        if self.render_mode == "human":
            self._show(img)
            return None
        return img

    def _show(self, img: np.ndarray) -> None:
        from navenv.render import _pyplot

        plt = _pyplot()
        import matplotlib

        if self._window is None:
            fig, ax = plt.subplots()
            ax.axis("off")
            self._window = (fig, ax.imshow(img))
        else:
            self._window[1].set_data(img)
        fig = self._window[0]
        non_interactive = ("agg", "cairo", "pdf", "pgf", "ps", "svg", "template")
        if matplotlib.get_backend().lower() in non_interactive:
            fig.canvas.draw()  # headless: draw, nothing to show
        else:
            plt.pause(1.0 / self.metadata["render_fps"])

    def close(self) -> None:
        """Forget the render history and close the render window, if any."""
        self._history = []
        if self._window is not None:
            from navenv.render import _pyplot

            _pyplot().close(self._window[0])
            self._window = None

    # -- copying and pickling: the whole state (mid-episode copies continue identically) -------
    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_window"] = None  # a matplotlib window is not copied
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)


#: Action types that are valid numbers as they come, converted by ``float`` to what the general
#: path of ``_action_value`` gives them; it runs for anything else (and does the rejecting).
# The table of observation fields is written from their one declaration.
NCSParallelEnv.__doc__ = NCSParallelEnv.__doc__.replace(
    "{observation_fields}", observation_table("    ").lstrip()
)

_SCALAR_TYPES = frozenset({float, bool, np.float64, np.float32, np.float16, np.bool_, np.int8,
                           np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32,
                           np.uint64})  # fmt: skip


_BOOL_TYPES = frozenset({bool, np.bool_})


def _no_episode(core: NCSCore) -> str:
    if core.state is None:
        return "step called before reset(): call reset(seed=...) first"
    return "step called on a finished episode: call reset() first"


def _action_value(agent: str, v) -> float:
    """One agent's action as a float: a real number, or an array holding exactly one."""
    # The usual cases first, without numpy's type machinery (this runs for every agent and step).
    t = type(v)
    if t in _SCALAR_TYPES:
        return float(v)
    if t is int and -(2**63) <= v < 2**63:  # larger ints are objects to numpy: rejected below
        return float(v)
    if t is np.ndarray and v.dtype.kind in "biuf" and v.size == 1:
        return float(v.item())
    return _general_action_value(agent, v)


def _general_action_value(agent: str, v) -> float:
    """``_action_value`` for any input, without the shortcuts (the one that rejects)."""
    try:
        arr = np.asarray(v)
    except Exception as exc:  # any failure to convert is the user's input
        raise ActionError(f"actions[{agent!r}]: expected a number, got {v!r}") from exc
    numeric = np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_
    if arr.dtype == object or not numeric or np.issubdtype(arr.dtype, np.complexfloating):
        raise ActionError(f"actions[{agent!r}]: expected a real number, got {v!r}")
    if arr.size != 1:
        raise ActionError(
            f"actions[{agent!r}]: expected a single value, got {v!r} of shape {arr.shape}"
        )
    # Range and finiteness are checked by the core, whose messages name the agent.
    return float(arr.reshape(()))


def _check_keywords(kwargs: dict, extra: tuple[str, ...] = ()) -> None:
    valid = set(NCSConfig.VALID) | {"render_mode", *extra}
    unknown = sorted(set(kwargs) - valid)
    if unknown:
        raise ArgumentTypeError(
            f"unknown keyword argument(s) {unknown}; valid are {sorted(valid)}"
        )


def parallel_env(**kwargs) -> NCSParallelEnv:
    """The PettingZoo ``ParallelEnv`` (see :class:`NCSParallelEnv`)."""
    return NCSParallelEnv(**kwargs)


def raw_env(**kwargs):
    """The AEC version: ``parallel_to_aec(parallel_env(**kwargs))``."""
    return parallel_to_aec(parallel_env(**kwargs))


def env(**kwargs):
    """The AEC version with PettingZoo's usual wrappers: actions clipped to the Box
    (threshold mode) or asserted in range (broadcast mode), and order enforcing."""
    e = raw_env(**kwargs)
    if kwargs.get("action_mode", "threshold") in THRESHOLD_MODES:
        e = wrappers.ClipOutOfBoundsWrapper(e)
    else:
        e = wrappers.AssertOutOfBoundsWrapper(e)
    return wrappers.OrderEnforcingWrapper(e)


class NCSGymEnv(gymnasium.Env):
    """Single-agent Gymnasium view: the joint action of all agents, the team reward.

    Observation ``Box`` of shape (N, D) (every agent's local observation, float32); action
    ``Box(-1, 1, (N,))`` in threshold mode or ``MultiBinary(N)`` in broadcast mode; reward the
    team reward (the mean of the agents' rewards); ``info`` the core's arrays for the one copy
    ((N,) per key). Truncation at the horizon is reported by the env itself (``gymnasium.make``
    also adds ``TimeLimit`` with ``max_episode_steps``). Seeding, validation and rendering are
    those of :class:`NCSParallelEnv`; ``np_random`` is the generator of the episode's draws.
    """

    metadata: ClassVar[dict] = {"render_modes": list(RENDER_MODES), "render_fps": 20}

    def __init__(self, *, render_mode: str | None = None, **kwargs) -> None:
        self.metadata = copy.deepcopy(type(self).metadata)
        self._par = NCSParallelEnv(render_mode=render_mode, **kwargs)
        self.render_mode = render_mode
        core = self._par.core
        lo, hi = core.obs_bounds()
        N = core.N
        self.observation_space = spaces.Box(np.tile(lo, (N, 1)), np.tile(hi, (N, 1)),
                                            dtype=np.float32)  # fmt: skip
        if core.cfg.action_mode == "threshold":
            self.action_space = spaces.Box(-1.0, 1.0, (N,), dtype=np.float32)
        elif core.cfg.action_mode == "threshold_force":
            self.action_space = spaces.Box(-1.0, 1.0, (N, 2), dtype=np.float32)
        else:
            self.action_space = spaces.MultiBinary(N)

    @property
    def core(self) -> NCSCore:
        """The batched :class:`NCSCore` underneath (one copy)."""
        return self._par.core

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; returns the observation (N, D) and the core's info for the copy."""
        super().reset(seed=seed)
        obs, info = self.core.reset(seed=seed, options=options)
        # Every random draw comes from the core's generator: make it this env's np_random.
        self._np_random = self.core._rngs[0]
        self._par._start_episode()
        return obs[0], {k: v[0] for k, v in info.items()}

    def step(self, action):
        """One step for the joint action (N,) ((N, 2) in threshold_force mode); returns the
        observation (N, D), the team reward,
        ``terminated``, ``truncated`` and the info."""
        if not self._par.agents:
            raise InvalidArgumentError(_no_episode(self.core))
        N = self.core.N
        try:
            a = np.asarray(action)
        except Exception as exc:  # any failure to convert is the user's input
            raise ActionError(f"action: expected {N} numbers, got {action!r}") from exc
        shape = self.action_space.shape or (N,)
        if a.shape != shape:
            raise ActionError(f"action: expected shape {shape}, got {a.shape}: {action!r}")
        obs, rew, term, trunc, info = self.core.step(a[None])
        par = self._par
        par._record(info["broadcasts"][0])
        terminated, truncated = bool(term[0, 0]), bool(trunc[0, 0])
        if terminated or truncated:
            par.agents = []
        if self.render_mode == "human":
            par.render()
        infos = {k: v[0] for k, v in info.items()}
        return obs[0], float(rew[0].mean()), terminated, truncated, infos

    def render(self, mode: str | None = None):
        """As :meth:`NCSParallelEnv.render` (``mode``: None or the env's ``render_mode``)."""
        return self._par.render(mode)

    def close(self) -> None:
        """Close the underlying :class:`NCSParallelEnv`."""
        self._par.close()


def gym_env(**kwargs) -> NCSGymEnv:
    """The single-agent Gymnasium view (see :class:`NCSGymEnv`)."""
    return NCSGymEnv(**kwargs)
