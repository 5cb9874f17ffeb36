"""The batched environment core: B copies of the network, stepped with arrays.

This is the only place the environment's logic lives (actions, observations, rewards, episode
end, auto-reset). The PettingZoo view (``navenv.ncs_v0``), the SB3 adapter and the evaluation
tool are thin layers over it. See ``navenv.ncs_v0.parallel_env`` for the specification of
spaces, rewards and episode end; this module implements it.

Auto-reset (``autoreset=True``): when copy ``b`` ends (termination or truncation), the arrays
returned by :meth:`NCSCore.step` hold that copy's *new* first observation, and
``infos["final_observation"][b]`` the last observation of the finished episode
(``infos["_final"][b]`` is True); this is the convention of SB3's VecEnv. With
``autoreset=False`` a finished copy stays finished until :meth:`NCSCore.reset`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from navenv import _kernel as K
from navenv.analysis import dob_l1_norm
from navenv.dynamics import local_layout
from navenv.errors import ActionError, ArgumentTypeError, InvalidArgumentError, StepSizeError
from navenv.network import Network
from navenv.scenarios import make_scenario
from navenv.simulator import DIVERGENCE_BOUND, Counters, advance, initial_state, set_trigger
from navenv.triggers import Event, Never

__all__ = ["ACTION_MODES", "NCSConfig", "NCSCore", "ObservationLayout"]

ACTION_MODES = ("threshold", "broadcast")
#: Output-like observation fields are clipped to this magnitude (float32, finite bounds).
OBS_CLIP = 1e3
#: The per-step error term of the reward is clipped here, which bounds the worst step cost.
ERROR_CAP = 100.0


@dataclass(frozen=True)
class ObservationLayout:
    """Named slices of an agent's observation vector (policies read fields by name)."""

    slices: dict[str, slice]
    size: int

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]

    @property
    def names(self) -> list[str]:
        return list(self.slices)

    @classmethod
    def build(cls, m: int, max_deg: int, observe_real: bool) -> ObservationLayout:
        fields = [
            ("y_s", m),  # navigator output
            ("u_s", m),  # navigator input
            ("last_broadcast", m),  # value the agent sent last
            ("gap", m),  # y_s - last_broadcast (the event trigger's signal)
            ("time_since_broadcast", 1),
            ("time", 1),
            ("time_to_go", 1),
            ("eps_prev", 1),  # threshold in force during the last step (0 in broadcast mode)
            ("neighbours", max_deg * m),  # held neighbour values minus y_s, padded
            ("neighbour_mask", max_deg),  # 1 for a real neighbour, 0 for padding
        ]
        if observe_real:
            fields.append(("y_real", m))
        slices, start = {}, 0
        for name, size in fields:
            slices[name] = slice(start, start + size)
            start += size
        return cls(slices, start)


@dataclass(frozen=True)
class NCSConfig:
    """Validated configuration of the environment (built by :meth:`NCSConfig.make`)."""

    network: Network
    decision_period: float
    substep: float
    substeps_per_decision: int
    max_cycles: int
    action_mode: str
    eps_min: float
    eps_max: float
    comm_cost: float
    error_weight: float
    reward_scope: str
    observe_real: bool
    x0_low: float
    x0_high: float
    x0_sampler: Callable | None
    divergence_bound: float

    @property
    def horizon(self) -> float:
        return self.max_cycles * self.decision_period

    VALID = (
        "scenario", "scenario_kwargs", "network", "graph", "num_agents", "models", "algorithm",
        "uncertainty", "omega", "decision_period", "substep", "horizon", "max_cycles",
        "action_mode", "eps_min", "eps_max", "comm_cost", "error_weight", "reward_scope",
        "observe_real", "x0_low", "x0_high", "x0_sampler", "divergence_bound",
    )  # fmt: skip

    @classmethod
    def make(cls, **kw) -> NCSConfig:
        unknown = sorted(set(kw) - set(cls.VALID))
        if unknown:
            raise ArgumentTypeError(
                f"unknown keyword argument(s) {unknown}; valid are {sorted(cls.VALID)}"
            )
        network = _network(kw)
        dp = _pos(kw.get("decision_period", 0.05), "decision_period")
        dt = _pos(kw.get("substep", 1e-3), "substep")
        ratio = dp / dt
        k = round(ratio)
        if k < 1 or abs(ratio - k) > 1e-9 * ratio:
            raise StepSizeError(
                f"decision_period / substep = {ratio} must be a positive integer "
                f"(decision_period={dp}, substep={dt}); for example decision_period = "
                f"{max(k, 1) * dt}"
            )
        if kw.get("horizon") is not None and kw.get("max_cycles") is not None:
            raise InvalidArgumentError(
                "horizon and max_cycles: give one of them (horizon in seconds or max_cycles in "
                "decisions), not both"
            )
        if kw.get("max_cycles") is not None:
            mc = kw["max_cycles"]
            if isinstance(mc, bool) or not isinstance(mc, int | np.integer) or mc < 1:
                raise ArgumentTypeError(f"max_cycles: expected a positive int, got {mc!r}")
            max_cycles = int(mc)
        else:
            horizon = _pos(kw.get("horizon", 10.0), "horizon")
            cycles = horizon / dp
            max_cycles = round(cycles)
            if max_cycles < 1 or abs(cycles - max_cycles) > 1e-9 * cycles:
                raise StepSizeError(
                    f"horizon / decision_period = {cycles} must be a positive integer "
                    f"(horizon={horizon}, decision_period={dp})"
                )
        mode = kw.get("action_mode", "threshold")
        if mode not in ACTION_MODES:
            raise InvalidArgumentError(f"action_mode: expected one of {ACTION_MODES}, got {mode!r}")
        eps_min = _pos(kw.get("eps_min", 0.01), "eps_min")
        eps_max = _pos(kw.get("eps_max", 2.0), "eps_max")
        if not eps_min < eps_max:
            raise InvalidArgumentError(
                f"eps_min < eps_max required, got eps_min={eps_min}, eps_max={eps_max}"
            )
        scope = kw.get("reward_scope", "team")
        if scope not in ("team", "neighbourhood"):
            raise InvalidArgumentError(
                f"reward_scope: expected 'team' or 'neighbourhood', got {scope!r}"
            )
        x0_low = float(kw.get("x0_low", -5.0))
        x0_high = float(kw.get("x0_high", 5.0))
        if not (math.isfinite(x0_low) and math.isfinite(x0_high) and x0_low <= x0_high):
            raise InvalidArgumentError(
                f"x0_low <= x0_high (finite) required, got {x0_low}, {x0_high}"
            )
        sampler = kw.get("x0_sampler")
        if sampler is not None and not callable(sampler):
            raise ArgumentTypeError(
                f"x0_sampler: expected a callable (rng, N, n) -> x0, got {sampler!r}"
            )
        return cls(
            network=network, decision_period=dp, substep=dt, substeps_per_decision=int(k),
            max_cycles=max_cycles, action_mode=mode, eps_min=eps_min, eps_max=eps_max,
            comm_cost=_nonneg(kw.get("comm_cost", DEFAULT_COMM_COST), "comm_cost"),
            error_weight=_nonneg(kw.get("error_weight", 1.0), "error_weight"),
            reward_scope=scope, observe_real=bool(kw.get("observe_real", False)),
            x0_low=x0_low, x0_high=x0_high, x0_sampler=sampler,
            divergence_bound=_pos(kw.get("divergence_bound", DIVERGENCE_BOUND),
                                  "divergence_bound"),
        )  # fmt: skip


#: Default price of one broadcast (per agent, in units of the navigator-ideal error): chosen so
#: that the best constant epsilon of the event trigger on the paper scenario lies well inside
#: [eps_min, eps_max] (see the README's reward curve).
DEFAULT_COMM_COST = 0.01


def _pos(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ArgumentTypeError(f"{name}: expected a positive number, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise InvalidArgumentError(f"{name}: must be positive and finite, got {value!r}")
    return value


def _nonneg(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ArgumentTypeError(f"{name}: expected a non-negative number, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value >= 0):
        raise InvalidArgumentError(f"{name}: must be non-negative and finite, got {value!r}")
    return value


_PIECES = ("graph", "num_agents", "models", "algorithm", "uncertainty", "omega")


def _network(kw) -> Network:
    pieces = {k: kw[k] for k in _PIECES if kw.get(k) is not None}
    network = kw.get("network")
    scenario = kw.get("scenario")
    given = [name for name, v in (("scenario", scenario), ("network", network)) if v is not None]
    if pieces and given:
        raise InvalidArgumentError(
            f"give either {given[0]} or network pieces {sorted(pieces)}, not both"
        )
    if len(given) > 1:
        raise InvalidArgumentError("give either scenario or network, not both")
    if network is not None:
        if not isinstance(network, Network):
            raise ArgumentTypeError(f"network: expected a navenv Network, got {network!r}")
        return network
    if pieces:
        from navenv.model import AgentModel

        return Network(
            models=pieces.get("models", AgentModel.scalar()),
            graph=pieces.get("graph", "line"),
            algorithm=pieces.get("algorithm") or __import__("navenv").algorithms.Consensus(),
            uncertainty=pieces.get("uncertainty", "quadratic"),
            omega=pieces.get("omega", 30.0),
            num_agents=pieces.get("num_agents", 4),
        )
    if scenario is None:
        scenario = "paper"
    if isinstance(scenario, Network):
        return scenario
    return make_scenario(scenario, **(kw.get("scenario_kwargs") or {}))


class NCSCore:
    """B copies of the navigator / DOB / plant network as one environment, stepped with arrays.

    Parameters
    ----------
    num_envs : int
        Number of copies ``B``.
    autoreset : bool
        Reset finished copies inside :meth:`step` (see the module docstring).
    threads : int
        Threads for the integrator when ``num_envs > 1`` (copies are independent, so the
        numbers do not depend on it).
    **config
        See :meth:`NCSConfig.make` and ``navenv.ncs_v0.parallel_env``.
    """

    def __init__(self, num_envs: int = 1, *, autoreset: bool = True, threads: int = 1, **config):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ArgumentTypeError(f"num_envs: expected a positive int, got {num_envs!r}")
        self.cfg = NCSConfig.make(**config)
        self.B = int(num_envs)
        self.autoreset = bool(autoreset)
        self.threads = int(threads)
        net = self.cfg.network
        self.network = net
        self.N, self.n, self.m, self.p = net.N, net.n, net.m, net.p
        g = net.graph
        self.max_deg = max(1, g.max_in_neighbours)
        self.layout = ObservationLayout.build(self.m, self.max_deg, self.cfg.observe_real)
        self._lay = local_layout(self.n, self.m, self.p)
        self._d = self._lay["size"].stop
        # Padded in-neighbour link table (N, max_deg) and its mask.
        counts = np.diff(g.indptr)
        self._nb_mask = (np.arange(self.max_deg)[None, :] < counts[:, None])
        self._nb_link = np.where(self._nb_mask, g.indptr[:-1, None] + np.arange(self.max_deg), 0)
        # Closed neighbourhoods (self included) for the neighbourhood reward.
        adj = (g.adjacency() != 0).astype(np.float64) + np.eye(self.N)
        self._hood = adj / adj.sum(axis=1, keepdims=True)
        self._C = np.stack([mdl.C for mdl in net.models])
        self._alg = net.matrices
        self._trigger = Event(1.0) if self.cfg.action_mode == "threshold" else Never()
        self._trig_rows = self._trigger.params(self.N).size
        self._l1 = max(dob_l1_norm(mdl, float(w)) for mdl, w in zip(net.models, net.omega))
        self._L_norm = max(float(np.abs(mdl.L).sum(axis=1).max()) for mdl in net.models)
        self._rngs = [np.random.default_rng() for _ in range(self.B)]
        self.state = None
        self._seeded = False

    # -- spaces-related sizes ------------------------------------------------------------------
    @property
    def obs_dim(self) -> int:
        return self.layout.size

    @property
    def state_dim(self) -> int:
        return self.N * self._d + 2 * self.N * self.m + 1

    def eps_from_action(self, a: np.ndarray) -> np.ndarray:
        """Threshold for action ``a`` in [-1, 1]: log-uniform on [eps_min, eps_max]."""
        lo, hi = math.log(self.cfg.eps_min), math.log(self.cfg.eps_max)
        return np.exp(lo + (np.clip(a, -1.0, 1.0) + 1.0) * 0.5 * (hi - lo))

    def action_from_eps(self, eps) -> np.ndarray:
        """Inverse of :meth:`eps_from_action` (clipped to [-1, 1])."""
        lo, hi = math.log(self.cfg.eps_min), math.log(self.cfg.eps_max)
        a = 2.0 * (np.log(np.asarray(eps, dtype=np.float64)) - lo) / (hi - lo) - 1.0
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    # -- reset ---------------------------------------------------------------------------------
    def seed(self, seed: int | None) -> None:
        """Copy ``b`` draws from ``default_rng(seed + b)`` (so copy 0 equals a single env)."""
        if seed is None:
            self._rngs = [np.random.default_rng() for _ in range(self.B)]
        else:
            if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
                raise ArgumentTypeError(f"seed: expected a non-negative int or None, got {seed!r}")
            self._rngs = [np.random.default_rng(int(seed) + b) for b in range(self.B)]
        self._seeded = True

    def _draw_x0(self, b: int) -> np.ndarray:
        cfg, N, n = self.cfg, self.N, self.n
        rng = self._rngs[b]
        if cfg.x0_sampler is not None:
            x0 = np.asarray(cfg.x0_sampler(rng, N, n), dtype=np.float64).reshape(N, n)
        else:
            x0 = rng.uniform(cfg.x0_low, cfg.x0_high, size=(N, n))
        return x0

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Reset every copy; returns ``(obs (B, N, D), infos)``.

        ``options`` may hold ``"x0"``: (N, n), (N,) when n = 1, or (B, N, n) initial states.
        """
        if seed is not None or not self._seeded:
            self.seed(seed)
        x0 = None
        if options:
            unknown = sorted(set(options) - {"x0"})
            if unknown:
                raise ArgumentTypeError(f"options: unknown key(s) {unknown}; valid is 'x0'")
            x0 = options.get("x0")
        x0s = self._x0_batch(x0)
        self._reset_copies(np.arange(self.B), x0s)
        self._step_count = np.zeros(self.B, dtype=np.int64)
        obs = self._observe()
        return obs, self._reset_infos()

    def _x0_batch(self, x0) -> np.ndarray:
        N, n, B = self.N, self.n, self.B
        if x0 is None:
            return np.stack([self._draw_x0(b) for b in range(B)])
        from navenv.simulator import check_x0

        arr = np.asarray(x0, dtype=np.float64)
        if arr.ndim == 3 or (arr.ndim == 2 and n == 1 and arr.shape == (B, N) and B > 1):
            arr = arr.reshape(B, N, n) if arr.size == B * N * n else arr
            if arr.shape != (B, N, n):
                raise InvalidArgumentError(f"options['x0']: expected ({B}, {N}, {n}), got {arr.shape}")
            return np.stack([check_x0(self.network, a) for a in arr])
        one = check_x0(self.network, arr)
        return np.repeat(one[None], B, axis=0)

    def _reset_copies(self, idx: np.ndarray, x0s: np.ndarray) -> None:
        net = self.network
        unc = np.stack([net.sample_uncertainty(self._rngs[b]) for b in idx])
        fresh = initial_state(net, x0s, unc, self._trig_rows)
        if self.state is None or len(idx) == self.B:
            self.state = fresh
            self._eps_prev = np.zeros((self.N, self.B))
            self._rho = np.zeros(self.B)
            self._total_bcast = np.zeros((self.N, self.B), dtype=np.int64)
            self._diverged = np.zeros(self.B, dtype=bool)
        else:
            st = self.state
            st.X[:, idx] = fresh.X
            st.H[:, idx] = fresh.H
            st.Q[:, idx] = fresh.Q
            st.kstep[idx] = 0
            st.status[idx] = K.ST_RUNNING
            self._eps_prev[:, idx] = 0.0
            self._rho[idx] = 0.0
            self._total_bcast[:, idx] = 0
            self._diverged[idx] = False
        # Every agent broadcasts at t = 0 (those broadcasts count).
        force = np.zeros((self.N, self.B), dtype=np.bool_)
        force[:, idx] = True
        sub = self.state
        c = Counters.zeros(self.N, self.B)
        advance(net, sub, 0, self.cfg.substep, Never(), force=force, counters=c)
        self._total_bcast[:, idx] += c.bcount[:, idx]
        self._t0_bcast = c.bcount

    def _reset_infos(self) -> dict:
        return {"broadcasts_total": self._total_bcast.T.copy()}

    # -- step ----------------------------------------------------------------------------------
    def check_actions(self, actions) -> np.ndarray:
        """Validate ``actions`` (B, N) or (B, N, 1); returns a float64 (N, B) array."""
        B, N = self.B, self.N
        try:
            a = np.asarray(actions)
        except Exception as exc:  # noqa: BLE001 - any failure to convert is the user's input
            raise ActionError(f"actions: cannot convert {type(actions).__name__} to an array") from exc
        if a.dtype == object or not (np.issubdtype(a.dtype, np.number) or a.dtype == np.bool_):
            raise ActionError(f"actions: expected numbers, got dtype {a.dtype}")
        if a.shape == (B, N, 1):
            a = a[..., 0]
        if a.shape != (B, N):
            raise ActionError(f"actions: expected shape ({B}, {N}) or ({B}, {N}, 1), got {a.shape}")
        a = a.astype(np.float64)
        bad = ~np.isfinite(a)
        if bad.any():
            b, i = np.argwhere(bad)[0]
            raise ActionError(f"actions: agent {i} of copy {b} has a non-finite action {a[b, i]}")
        if self.cfg.action_mode == "threshold":
            out = (a < -1.0 - 1e-6) | (a > 1.0 + 1e-6)
            if out.any():
                b, i = np.argwhere(out)[0]
                raise ActionError(
                    f"actions: agent {i} of copy {b} has action {a[b, i]} outside [-1, 1] "
                    "(threshold mode maps [-1, 1] to [eps_min, eps_max] on a log scale)"
                )
        else:
            out = (a != 0.0) & (a != 1.0)
            if out.any():
                b, i = np.argwhere(out)[0]
                raise ActionError(
                    f"actions: agent {i} of copy {b} has action {a[b, i]}; broadcast mode takes "
                    "0 (stay silent) or 1 (broadcast now)"
                )
        return np.ascontiguousarray(a.T)

    def step(self, actions):
        """Advance every copy by one decision period; returns
        ``(obs (B, N, D), rewards (B, N), terminated (B, N), truncated (B, N), infos)``."""
        if self.state is None:
            raise InvalidArgumentError("step called before reset: call reset(seed=...) first")
        cfg, N, B = self.cfg, self.N, self.B
        a = self.check_actions(actions)
        st = self.state
        if cfg.action_mode == "threshold":
            eps = self.eps_from_action(a)
            st.Q[:N] = eps
            force = None
            self._eps_prev = eps
        else:
            force = a > 0.5
        c = Counters.zeros(N, B)
        advance(self.network, st, cfg.substeps_per_decision, cfg.substep, self._trigger,
                force=force, counters=c, xmax=cfg.divergence_bound, threads=self.threads)
        self._step_count += 1
        self._total_bcast += c.bcount
        diverged = (st.status == K.ST_DIVERGED) & ~self._diverged
        self._diverged |= diverged
        span = cfg.decision_period
        e_nav = np.minimum(c.acc[0] / span, ERROR_CAP)  # step mean of max_i ||y_s - y_id||
        e_real = c.acc[1] / span
        per_agent_nav = np.minimum(c.acc_agent[:N] / span, ERROR_CAP)  # (N, B)
        kmax = cfg.substeps_per_decision
        bc = np.minimum(c.bcount, kmax).astype(np.float64)
        if cfg.reward_scope == "team":
            cost = cfg.comm_cost * bc.mean(axis=0) + cfg.error_weight * e_nav  # (B,)
            rewards = -np.broadcast_to(cost, (N, B))
        else:
            cost_i = cfg.comm_cost * (self._hood @ bc) + cfg.error_weight * (self._hood @ per_agent_nav)
            rewards = -cost_i
        rewards = np.array(rewards, dtype=np.float64)
        worst = cfg.comm_cost * kmax + cfg.error_weight * ERROR_CAP
        remaining = cfg.max_cycles - self._step_count
        if diverged.any():
            rewards[:, diverged] -= (remaining[diverged] + 1) * worst
        truncated_b = (self._step_count >= cfg.max_cycles) & ~self._diverged
        terminated_b = self._diverged.copy()
        obs = self._observe()
        rho = self._observed_rho()
        self._rho = np.maximum(self._rho, rho)
        infos = {
            "broadcasts": c.bcount.T.copy(),
            "broadcasts_total": self._total_bcast.T.copy(),
            "nav_ideal_error": np.repeat(e_nav[:, None], N, axis=1),
            "real_nav_error": np.repeat(e_real[:, None], N, axis=1),
            "nav_ideal_error_agent": per_agent_nav.T.copy(),
            "diverged": np.repeat(self._diverged[:, None], N, axis=1),
            "time": np.repeat((st.kstep * cfg.substep)[:, None], N, axis=1),
        }
        terminated = np.repeat(terminated_b[:, None], N, axis=1)
        truncated = np.repeat(truncated_b[:, None], N, axis=1)
        done = terminated_b | truncated_b
        if self.autoreset and done.any():
            idx = np.flatnonzero(done)
            infos["final_observation"] = obs.copy()
            infos["final_state"] = self.state_array()
            infos["_final"] = done.copy()
            self._reset_copies(idx, np.stack([self._draw_x0(b) for b in idx]))
            self._step_count[idx] = 0
            obs[idx] = self._observe()[idx]
        return obs.astype(np.float32), rewards.T.astype(np.float32), terminated, truncated, infos

    # -- observations and state ----------------------------------------------------------------
    def _view(self, block: str) -> np.ndarray:
        X = self.state.X.reshape(self.N, self._d, self.B)
        return X[:, self._lay[block], :]  # (N, dim, B)

    def _observed_rho(self) -> np.ndarray:
        y = np.einsum("imn,inb->imb", self._C, self._view("x"))
        return np.abs(y).max(axis=(0, 1))

    def navigator_input(self) -> np.ndarray:
        """``u_s`` (N, m, B) from the navigator state and the held broadcasts."""
        N, m, B = self.N, self.m, self.B
        alg = self._alg
        H = self.state.H
        own = H[: N * m].reshape(N, m, B)
        agg = H[N * m : 2 * N * m].reshape(N, m, B)
        ys = np.einsum("imn,inb->imb", self._C, self._view("x_s"))
        u = (np.einsum("ijk,ikb->ijb", alg.Hy, ys) + np.einsum("ijk,ikb->ijb", alg.Ho, own)
             + np.einsum("ijk,ikb->ijb", alg.Hn, agg) + alg.h0[:, :, None])  # fmt: skip
        if self.p:
            u = u + np.einsum("ijk,ikb->ijb", alg.Hz, self._view("z_s"))
        return u

    def _observe(self) -> np.ndarray:
        N, m, B, L = self.N, self.m, self.B, self.layout
        cfg = self.cfg
        st = self.state
        H = st.H
        o_own, o_agg, o_tl, o_cv, o_held = (int(v) for v in K.held_offsets(N, m, self._d))
        ys = np.einsum("imn,inb->imb", self._C, self._view("x_s"))  # (N, m, B)
        own = H[o_own : o_own + N * m].reshape(N, m, B)
        t = st.kstep * cfg.substep  # (B,)
        obs = np.zeros((B, N, L.size), dtype=np.float64)
        obs[:, :, L["y_s"]] = ys.transpose(2, 0, 1)
        obs[:, :, L["u_s"]] = self.navigator_input().transpose(2, 0, 1)
        obs[:, :, L["last_broadcast"]] = own.transpose(2, 0, 1)
        obs[:, :, L["gap"]] = (ys - own).transpose(2, 0, 1)
        tl = H[o_tl : o_tl + N]  # (N, B)
        obs[:, :, L["time_since_broadcast"]] = (t[None, :] - tl).T[:, :, None]
        obs[:, :, L["time"]] = np.broadcast_to(t[:, None, None], (B, N, 1))
        obs[:, :, L["time_to_go"]] = np.broadcast_to((cfg.horizon - t)[:, None, None], (B, N, 1))
        obs[:, :, L["eps_prev"]] = self._eps_prev.T[:, :, None]
        held = H[o_held:].reshape(-1, m, B)  # (E, m, B)
        nb = held[self._nb_link] - ys[:, None, :, :]  # (N, max_deg, m, B)
        nb = nb * self._nb_mask[:, :, None, None]
        obs[:, :, L["neighbours"]] = nb.transpose(3, 0, 1, 2).reshape(B, N, -1)
        obs[:, :, L["neighbour_mask"]] = self._nb_mask[None].astype(np.float64)
        if cfg.observe_real:
            y = np.einsum("imn,inb->imb", self._C, self._view("x"))
            obs[:, :, L["y_real"]] = y.transpose(2, 0, 1)
        np.clip(obs, -OBS_CLIP, OBS_CLIP, out=obs)
        return obs

    def obs_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Finite lower and upper bounds of an agent's observation."""
        L = self.layout
        lo = np.full(L.size, -OBS_CLIP, dtype=np.float32)
        hi = np.full(L.size, OBS_CLIP, dtype=np.float32)
        h = self.cfg.horizon
        for name in ("time_since_broadcast", "time", "time_to_go"):
            lo[L[name]], hi[L[name]] = 0.0, h
        lo[L["eps_prev"]], hi[L["eps_prev"]] = 0.0, self.cfg.eps_max
        lo[L["neighbour_mask"]], hi[L["neighbour_mask"]] = 0.0, 1.0
        return lo, hi

    def state_array(self) -> np.ndarray:
        """Privileged global state per copy (B, state_dim): every layer's states, the held
        own and neighbour-sum broadcasts, and the time."""
        st = self.state
        N, m = self.N, self.m
        t = (st.kstep * self.cfg.substep)[None, :]
        out = np.concatenate([st.X, st.H[: 2 * N * m], t], axis=0).T
        return np.clip(out, -self.cfg.divergence_bound, self.cfg.divergence_bound).astype(np.float32)

    def error_bound(self, b: int = 0) -> float:
        """A-posteriori bound (19) for copy ``b`` with the observed max |y| as rho_y; inf
        where (17) fails or the uncertainty has no Lipschitz constant."""
        rho = float(max(self._rho[b], self._observed_rho()[b]))
        net = self.network
        lip = net.lipschitz(rho)
        if not math.isfinite(lip) or self._l1 * (lip + self._L_norm) >= 1.0:
            return math.inf
        ys = np.abs(np.einsum("imn,inb->imb", self._C, self._view("x_s"))[:, :, b]).max()
        alg = self._alg
        deg = float(np.max(net.graph.in_degree, initial=0.0))
        f_max = float(
            np.abs(alg.Fy).sum(axis=2).max() * ys + np.abs(alg.Fn).sum(axis=2).max() * deg * ys
            + np.abs(alg.f0).max(initial=0.0)
        )
        b_delta = net.uncertainty.bias_bound()
        return float(self._l1 * (rho * lip + rho * self._L_norm + f_max + b_delta))
