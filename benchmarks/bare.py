"""The two "no work" peers: a ParallelEnv without physics and a bare RK4 kernel.

:class:`BareParallelEnv` has the agents, observation spaces (float32 ``Box`` with the same
bounds and sizes), action spaces and episode length of ``ncs_v0`` but does nothing: every
observation is zeros. It is the cost of the PettingZoo dict API itself, the floor an env that
does physics can approach.

:func:`bare_rk4` is the practical limit of the batched core: classical RK4 on the same array
layout (rows x copies, copies innermost), for a linear system ``x' = M x + c`` with exactly the
nonzeros of the network's packed ``M`` (``network.packed.net[0:3]``), applied with the same flat
loops over precomputed nonzeros. It has no neighbour sums, outputs, uncertainty, trigger,
divergence check or error accounting, so the core can only reach a fraction of it.
:func:`bare_rk4_parallel` gives each thread its own contiguous block of copies.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import prange
from pettingzoo import ParallelEnv

__all__ = ["BareParallelEnv", "bare_rk4", "bare_rk4_parallel"]


class BareParallelEnv(ParallelEnv):
    """A ParallelEnv with the given agents and spaces, zero observations and no dynamics."""

    metadata = {"name": "bare_v0", "render_modes": [], "is_parallelizable": True}  # noqa: RUF012

    def __init__(self, possible_agents, observation_spaces: dict, action_spaces: dict,
                 max_cycles: int) -> None:  # fmt: skip
        self.possible_agents = list(possible_agents)
        self.agents: list[str] = []
        self._obs_spaces = dict(observation_spaces)
        self._act_spaces = dict(action_spaces)
        self._shapes = {a: s.shape for a, s in self._obs_spaces.items()}
        self.max_cycles = int(max_cycles)
        self._t = 0
        self.render_mode = None

    @classmethod
    def like(cls, env) -> BareParallelEnv:
        """A bare env with ``env``'s agents, spaces and episode length (``max_cycles``)."""
        agents = list(env.possible_agents)
        max_cycles = getattr(getattr(env, "core", None), "cfg", None)
        max_cycles = max_cycles.max_cycles if max_cycles is not None else 200
        return cls(agents, {a: env.observation_space(a) for a in agents},
                   {a: env.action_space(a) for a in agents}, max_cycles)  # fmt: skip

    def observation_space(self, agent):
        return self._obs_spaces[agent]

    def action_space(self, agent):
        return self._act_spaces[agent]

    def _obs(self) -> dict:
        return {a: np.zeros(self._shapes[a], dtype=np.float32) for a in self.agents}

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        self._t = 0
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions):
        self._t += 1
        done = self._t >= self.max_cycles
        agents = self.agents
        obs = self._obs()
        rewards = {a: 0.0 for a in agents}
        terminations = {a: False for a in agents}
        truncations = {a: done for a in agents}
        infos = {a: {} for a in agents}
        if done:
            self.agents = []
        return obs, rewards, terminations, truncations, infos


@numba.njit(cache=True)
def _bare_chunk(b0, nb, nsub, dt, X, c, rows, cols, vals, K, Xs):
    S = X.shape[0]
    nnz = rows.shape[0]
    for _k in range(nsub):
        for s in range(4):
            src = X if s == 0 else Xs
            k = K[s]
            for r in range(S):
                for b in range(b0, b0 + nb):
                    k[r, b] = c[r, b]
            for q in range(nnz):
                a = vals[q]
                rr = rows[q]
                cc = cols[q]
                for b in range(b0, b0 + nb):
                    k[rr, b] += a * src[cc, b]
            if s < 3:
                h = 0.5 * dt if s < 2 else dt
                for r in range(S):
                    for b in range(b0, b0 + nb):
                        Xs[r, b] = X[r, b] + h * k[r, b]
        h6 = dt / 6.0
        k1, k2, k3, k4 = K[0], K[1], K[2], K[3]
        for r in range(S):
            for b in range(b0, b0 + nb):
                X[r, b] = X[r, b] + h6 * (k1[r, b] + 2.0 * k2[r, b] + 2.0 * k3[r, b] + k4[r, b])


@numba.njit(cache=True)
def bare_rk4(nsub, dt, X, c, rows, cols, vals):
    """``nsub`` RK4 steps of ``x' = M x + c`` for every column of ``X`` (S, B), in place."""
    S, B = X.shape
    K = np.empty((4, S, B))
    Xs = np.empty((S, B))
    if B == 1:
        _bare_chunk(0, 1, nsub, dt, X, c, rows, cols, vals, K, Xs)
    else:
        _bare_chunk(0, B, nsub, dt, X, c, rows, cols, vals, K, Xs)


@numba.njit(cache=True, parallel=True)
def bare_rk4_parallel(nchunks, nsub, dt, X, c, rows, cols, vals):
    """:func:`bare_rk4` over ``nchunks`` contiguous groups of copies in parallel threads.

    Each thread copies its group of columns into its own (S, nb) arrays and integrates them with
    the group starting at column 0, the form the compiler vectorises (a group addressed at a
    run-time column offset inside the shared arrays runs several times slower), then copies
    the result back: the practical limit for threads > 1 on this layout.
    """
    S, B = X.shape
    size = (B + nchunks - 1) // nchunks
    for ch in prange(nchunks):
        b0 = ch * size
        nb = min(B, b0 + size) - b0
        if nb > 0:
            Xc = np.ascontiguousarray(X[:, b0 : b0 + nb])
            cc = np.ascontiguousarray(c[:, b0 : b0 + nb])
            K = np.empty((4, S, nb))
            Xs = np.empty((S, nb))
            _bare_chunk(0, nb, nsub, dt, Xc, cc, rows, cols, vals, K, Xs)
            X[:, b0 : b0 + nb] = Xc
