"""The policy interface: arrays from the batched env core in, actions out.

A policy is bound to an environment (:meth:`Policy.bind`), which gives it the observation
layout, the action mode, the threshold map and the graph; it then maps observations
``(B, N, D)`` of :class:`navenv.env_core.NCSCore` to actions ``(B, N)``:

- threshold mode: float32 actions in ``[-1, 1]`` (the env maps them to ``eps`` on a log scale,
  :meth:`~navenv.env_core.NCSCore.eps_from_action`);
- broadcast mode: int64 actions, 1 to broadcast at this decision instant, 0 to stay silent.

Policies that need privileged information (the global state
:meth:`~navenv.env_core.NCSCore.state_array`) have ``needs_state = True`` and take it as
``act(obs, state=...)``. ``modes`` lists the action modes a policy serves; binding it to an
environment in another mode raises :class:`PolicyModeError` at bind time.

:meth:`Policy.act_dict` acts on one PettingZoo step (``navenv.ncs_v0.parallel_env``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from navenv.dynamics import local_layout
from navenv.env_core import THRESHOLD_MODES, NCSCore, ObservationLayout
from navenv.errors import ArgumentTypeError, InvalidArgumentError, ShapeError

__all__ = ["Binding", "NativeBase", "Policy", "PolicyModeError", "core_of"]


class PolicyModeError(InvalidArgumentError):
    """A policy was bound to an environment whose action mode (or set-up) it cannot serve."""


def core_of(env) -> NCSCore:
    """The :class:`NCSCore` of ``env`` (a core, or a view with a ``core`` attribute)."""
    if isinstance(env, NCSCore):
        return env
    core = getattr(env, "core", None)
    if isinstance(core, NCSCore):
        return core
    raise ArgumentTypeError(
        f"env: expected a navenv NCSCore or a view over one (parallel_env, gym_env), got {env!r}"
    )


@dataclass(frozen=True)
class Binding:
    """What a bound policy knows about its environment (everything a rule needs)."""

    action_mode: str
    layout: ObservationLayout
    N: int
    n: int
    m: int
    max_deg: int
    decision_period: float
    substep: float
    horizon: float
    eps_min: float
    eps_max: float
    eps_from_action: Callable
    action_from_eps: Callable
    #: Weighted in-degree of every agent (N,).
    in_degree: np.ndarray
    #: Link weight of each padded neighbour slot of the observation (N, max_deg), 0 on padding.
    neighbour_weights: np.ndarray
    #: Graph Laplacian ``D_in - A`` (N, N) and its spectral norm (1 for an empty graph).
    laplacian: np.ndarray
    lapnorm: float
    #: Output matrices (N, m, n) and the per-agent block of the global state.
    C: np.ndarray
    state_block: dict
    state_dim: int
    network: object
    #: Broadcast mode's base trigger (``navenv.triggers.Never`` when there is none).
    base_trigger: object = None

    @classmethod
    def from_core(cls, core: NCSCore) -> Binding:
        """The binding of a policy to ``core``: its configuration, layout and graph arrays."""
        cfg, net = core.cfg, core.network
        g = net.graph
        counts = np.diff(g.indptr)
        mask = np.arange(core.max_deg)[None, :] < counts[:, None]
        links = np.where(mask, g.indptr[:-1, None] + np.arange(core.max_deg), 0)
        weights = np.where(mask, np.asarray(g.weight)[links] if g.num_links else 0.0, 0.0)
        return cls(
            action_mode=cfg.action_mode, layout=core.layout, N=core.N, n=core.n, m=core.m,
            max_deg=core.max_deg, decision_period=cfg.decision_period, substep=cfg.substep,
            horizon=cfg.horizon, eps_min=cfg.eps_min, eps_max=cfg.eps_max,
            eps_from_action=core.eps_from_action, action_from_eps=core.action_from_eps,
            in_degree=np.asarray(g.in_degree, dtype=np.float64), neighbour_weights=weights,
            laplacian=g.laplacian(), lapnorm=float(net.packed.lapnorm),
            C=np.stack([mdl.C for mdl in net.models]), state_block=local_layout(core.n, core.m,
                                                                                  core.p),
            state_dim=core.state_dim, network=net, base_trigger=cfg.trigger,
        )  # fmt: skip

    # -- signals read from observations by the layout's named fields --------------------------
    def field(self, obs: np.ndarray, name: str) -> np.ndarray:
        """Field ``name`` of every agent's observation, (B, N, size) float64."""
        return np.asarray(obs[..., self.layout[name]], dtype=np.float64)

    def time(self, obs: np.ndarray) -> np.ndarray:
        """Time of each copy (B,), snapped to the substep grid (observations are float32, the
        env's time is ``kstep * substep``)."""
        t = self.field(obs, "time")[:, 0, 0]
        return np.round(t / self.substep) * self.substep

    def last_time(self, obs: np.ndarray) -> np.ndarray:
        """Each agent's last broadcast instant (B, N) from ``time - time_since_broadcast``,
        snapped to the substep grid."""
        t = self.time(obs)[:, None]
        since = self.field(obs, "time_since_broadcast")[..., 0]
        return np.round((t - since) / self.substep) * self.substep

    def gap_inf(self, obs: np.ndarray) -> np.ndarray:
        """``||y_s - last_broadcast||_inf`` per agent (B, N)."""
        return np.abs(self.field(obs, "gap")).max(axis=-1)

    def lap_hat_inf(self, obs: np.ndarray) -> np.ndarray:
        """``||(Lap yhat)_i||_inf`` per agent (B, N) from the agent's own broadcast and the held
        neighbour values: ``sum_j a_ij (yhat_i - yhat_j) = -(d_i gap_i + sum_j a_ij nb_j)``
        with ``nb_j = yhat_j - y_s`` (the ``neighbours`` field)."""
        B = obs.shape[0]
        gap = self.field(obs, "gap")  # (B, N, m)
        nb = self.field(obs, "neighbours").reshape(B, self.N, self.max_deg, self.m)
        lap = -(self.in_degree[None, :, None] * gap
                + np.einsum("ik,bikc->bic", self.neighbour_weights, nb))  # fmt: skip
        return np.abs(lap).max(axis=-1)

    # -- signals read from the global state ---------------------------------------------------
    def outputs(self, state: np.ndarray, *blocks: str) -> list[np.ndarray]:
        """``C x`` (B, N, m) of every agent for each state block of ``blocks`` (``"x_id"``:
        the ideal model, ``"x_s"``: the navigator, ``"x"``: the real plant) from the global
        state (B, state_dim)."""
        N = self.N
        d = self.state_block["size"].stop
        X = np.asarray(state[:, : N * d], dtype=np.float64).reshape(-1, N, d)
        return [np.einsum("imn,bin->bim", self.C, X[:, :, self.state_block[k]]) for k in blocks]

    def navigator_outputs(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(y_s, yhat)`` (B, N, m) of every agent from the global state (B, state_dim)."""
        N, m = self.N, self.m
        d = self.state_block["size"].stop
        own = np.asarray(state[:, N * d : N * d + N * m], dtype=np.float64).reshape(-1, N, m)
        return self.outputs(state, "x_s")[0], own


class Policy:
    """Base class of every policy (see the module docstring).

    Subclasses set ``name``, ``needs_state`` and ``modes`` and implement :meth:`_act` (and
    optionally :meth:`_check_binding`, :meth:`reset`).
    """

    name: str = "policy"
    #: True when :meth:`act` needs the privileged global state (``state=``).
    needs_state: bool = False
    #: The action modes this policy serves (``threshold_force`` only where it says so).
    modes: tuple[str, ...] = ("threshold", "broadcast")
    #: Preferred mode when the caller leaves the choice to the policy.
    preferred_mode: str | None = None

    binding: Binding | None = None
    _core: NCSCore | None = None

    @property
    def default_mode(self) -> str:
        """``preferred_mode`` when set, else the first of ``modes``."""
        return self.preferred_mode or self.modes[0]

    def bind(self, env) -> Policy:
        """Bind to ``env`` (an :class:`NCSCore` or a view over one); returns ``self``.

        Raises :class:`PolicyModeError` when the policy cannot serve the env's action mode."""
        core = core_of(env)
        binding = Binding.from_core(core)
        mode = self.mode_of(binding)
        if mode not in self.modes:
            raise PolicyModeError(
                f"policy {self.name!r} cannot act in {mode!r} mode; it serves "
                f"{list(self.modes)} (make the env with action_mode={self.modes[0]!r})"
                + self._mode_hint(mode)
            )
        self._check_binding(binding)
        self.binding = binding
        self._core = core
        return self

    def _mode_hint(self, mode: str) -> str:
        return ""

    def mode_of(self, binding: Binding) -> str:
        """The mode this policy would act in on the env of ``binding``: its action mode, or
        ``"native"`` for an analytic rule that the env runs itself (``agents.baselines``)."""
        return binding.action_mode

    def _check_binding(self, binding: Binding) -> None:
        """Raise :class:`PolicyModeError` when the bound env cannot be served."""

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode batch; ``seed`` reseeds a random policy (None keeps its stream)."""

    def act(self, obs, *, state=None) -> np.ndarray:
        """Actions (B, N) for observations ``obs`` (B, N, D) of the bound env.

        float32 in ``[-1, 1]`` in threshold mode, int64 0/1 in broadcast mode, float32
        (B, N, 2) (threshold, force) in ``[-1, 1]`` in threshold_force mode."""
        b = self.binding
        if b is None:
            raise InvalidArgumentError(
                f"policy {self.name!r}: call bind(env) before act (it needs the env's layout)"
            )
        obs = np.asarray(obs)
        if obs.ndim != 3 or obs.shape[1:] != (b.N, b.layout.size):
            raise ShapeError(
                f"obs: expected (B, {b.N}, {b.layout.size}) from the bound env, got {obs.shape}"
            )
        if self.needs_state:
            if state is None:
                raise InvalidArgumentError(
                    f"policy {self.name!r} needs the privileged global state: "
                    "act(obs, state=core.state_array())"
                )
            state = np.asarray(state)
            if state.shape != (obs.shape[0], b.state_dim):
                raise ShapeError(
                    f"state: expected ({obs.shape[0]}, {b.state_dim}), got {state.shape}"
                )
        out = self._act(obs, state)
        if b.action_mode in THRESHOLD_MODES:
            return np.clip(np.asarray(out, dtype=np.float32), -1.0, 1.0)
        return np.asarray(out).astype(np.int64)

    def _act(self, obs: np.ndarray, state: np.ndarray | None) -> np.ndarray:
        raise NotImplementedError

    def act_dict(self, obs_dict: dict, env) -> dict:
        """Actions for one PettingZoo step: ``obs_dict`` agent -> observation of ``env``
        (a ``navenv.ncs_v0`` parallel env); binds to ``env`` on first use."""
        core = core_of(env)
        if self._core is not core:
            self.bind(env)
        default = [f"agent_{i}" for i in range(core.N)]
        agents = list(getattr(env, "possible_agents", None) or default)
        D = self.binding.layout.size
        obs = np.zeros((1, len(agents), D), dtype=np.float32)
        for k, a in enumerate(agents):
            if a in obs_dict:
                obs[0, k] = obs_dict[a]
        state = core.state_array() if self.needs_state else None
        act = self.act(obs, state=state)[0]
        mode = self.binding.action_mode
        if mode == "threshold_force":
            return {a: act[k].astype(np.float32) for k, a in enumerate(agents) if a in obs_dict}
        threshold = mode == "threshold"
        return {a: (np.array([act[k]], dtype=np.float32) if threshold else int(act[k]))
                for k, a in enumerate(agents) if a in obs_dict}  # fmt: skip

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}>"


class NativeBase:
    """Mixin for a policy that acts on top of a base trigger ``self.base`` which the env runs
    natively between decisions (broadcast mode with ``trigger=base``): the rollout planner and
    the imitated planner."""

    def native_env_kwargs(self, env_kwargs=None) -> dict:
        """The env settings under which the base trigger runs natively (``env_kwargs``, the
        env's other settings, do not change them)."""
        return {"action_mode": "broadcast", "trigger": self.base}

    def mode_of(self, binding: Binding) -> str:
        """``"native"`` when the env's base trigger is ``base``, else the env's action mode."""
        b = binding.base_trigger
        return "native" if b is not None and self.base.same_as(b, binding.N) else (
            binding.action_mode)  # fmt: skip
