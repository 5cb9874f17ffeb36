"""The batched environment core: B copies of the network, stepped with arrays.

This is the only place the environment's logic lives (actions, observations, rewards, episode
end, auto-reset). The PettingZoo view (``navenv.ncs_v0``), the SB3 adapter and the evaluation
tool are thin layers over it. See ``navenv.ncs_v0.parallel_env`` for the specification of
spaces, rewards and episode end; this module implements it.

Auto-reset (``autoreset=True``): when copy ``b`` ends (termination or truncation), the
observations returned by :meth:`NCSCore.step` hold that copy's *new* first observation (its
``time`` field is 0), while its rewards, flags and the other ``infos`` arrays still describe the
step that ended the finished episode; ``infos["_final"]`` (B,) marks the copies that ended,
``infos["final_observation"][b]`` holds copy ``b``'s last observation and
``infos["final_state"][b]`` its last :meth:`NCSCore.state_array` row (both keys are present only
on steps where some copy ended). This is the convention of SB3's VecEnv. The new episode of copy
``b`` continues that copy's random stream, so it equals the second episode of a single
environment seeded ``seed + b`` (reset without a seed) given the same actions. With
``autoreset=False`` a finished copy stays finished until :meth:`NCSCore.reset`: it is no longer
integrated, its observation is frozen, its reward is 0 and its flags stay set.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from navenv import _compile_notice
from navenv import _env_kernel as EK
from navenv import _kernel as K
from navenv._checks import integer_ratio, number
from navenv.analysis import dob_l1_norm
from navenv.dynamics import local_layout
from navenv.errors import ActionError, ArgumentTypeError, InvalidArgumentError, ShapeError
from navenv.network import Network
from navenv.observation import BOUNDS, FIELDS, OBS_CLIP, field_size
from navenv.scenarios import make_scenario, scenario_parameters
from navenv.channels import Channel, make_channel
from navenv.simulator import (
    DIVERGENCE_BOUND,
    Counters,
    advance,
    attach_channel,
    channel_rows,
    check_x0,
    initial_state,
    reset_channel,
)
from navenv.triggers import Event, Never, Trigger, make_trigger

__all__ = ["ACK_INFO_KEYS", "ACTION_MODES", "CHANNEL_INFO_KEYS", "THRESHOLD_MODES", "NCSConfig",
           "NCSCore", "ObservationLayout"]

ACTION_MODES = ("threshold", "broadcast", "threshold_force")
#: The modes whose first action component is the event threshold.
THRESHOLD_MODES = ("threshold", "threshold_force")
#: The per-step error term of the reward is clipped here, which bounds the worst step cost.
ERROR_CAP = 100.0
#: In the reward an agent's broadcasts in one step count up to this many per substep (the event
#: trigger can fire more than once per substep); with ERROR_CAP it bounds the worst step cost.
BROADCAST_CAP_PER_SUBSTEP = 4
#: Status of a copy that ended (truncated) and is not auto-reset: the integrator skips every
#: copy whose status is not ``_kernel.ST_RUNNING``.
_ST_FINISHED = 2


@dataclass(frozen=True)
class ObservationLayout:
    """Named slices of an agent's observation vector (policies read fields by name)."""

    slices: dict[str, slice]
    size: int

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]

    @property
    def names(self) -> list[str]:
        """Field names in observation order."""
        return list(self.slices)

    @classmethod
    def build(cls, m: int, max_deg: int, observe_real: bool, observe_age: bool = False,
              observe_comm_cost: bool = False, observe_acks: bool = False,
              observe_ack_gap: bool = False) -> ObservationLayout:
        """The layout of an agent's observation for m outputs, ``max_deg`` neighbour slots and
        the optional fields (``navenv.observation.FIELDS``, in its order)."""
        options = {"observe_real": observe_real, "observe_age": observe_age,
                   "observe_comm_cost": observe_comm_cost, "observe_acks": observe_acks,
                   "observe_ack_gap": observe_ack_gap}
        fields = [(f.name, field_size(f, m, max_deg)) for f in FIELDS
                  if f.option is None or options[f.option]]  # fmt: skip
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
    #: (lo, hi): each copy draws its price log-uniformly at every reset (``comm_cost`` is then
    #: the geometric mean, used where one number is needed); None: ``comm_cost`` everywhere.
    comm_cost_range: tuple | None
    reward_scope: str
    observe_real: bool
    channel: Channel | None
    observe_age: bool
    observe_comm_cost: bool
    x0_low: float
    x0_high: float
    x0_sampler: Callable | None
    divergence_bound: float
    #: Broadcast mode's base trigger: it runs inside the integrator (events located in the
    #: substep), and an action 1 adds a broadcast at the decision instant. Never by default.
    trigger: Trigger = field(default_factory=Never)
    #: The ``acked`` field (a channel with acknowledgements).
    observe_acks: bool = False
    #: The ``ack_gap`` field (a channel with acknowledgements).
    observe_ack_gap: bool = False

    @property
    def horizon(self) -> float:
        """Episode length in seconds: ``max_cycles * decision_period``."""
        return self.max_cycles * self.decision_period

    VALID = (
        "scenario", "scenario_kwargs", "network", "graph", "num_agents", "models", "algorithm",
        "uncertainty", "omega", "decision_period", "substep", "horizon", "max_cycles",
        "action_mode", "eps_min", "eps_max", "comm_cost", "error_weight", "reward_scope",
        "observe_real", "x0_low", "x0_high", "x0_sampler", "divergence_bound", "channel",
        "observe_age", "trigger", "observe_comm_cost", "observe_acks", "observe_ack_gap",
    )  # fmt: skip

    @classmethod
    def make(cls, *, extra_valid: tuple[str, ...] = (), **kw) -> NCSConfig:
        """Validate ``kw``; ``extra_valid`` names the caller's own keywords for the message
        that lists the valid ones when a keyword is unknown."""
        unknown = sorted(set(kw) - set(cls.VALID))
        if unknown:
            valid = sorted(set(cls.VALID) | set(extra_valid))
            raise ArgumentTypeError(
                f"unknown keyword argument(s) {unknown}; valid are {valid}"
            )
        network = _network(kw)
        dp = number(kw.get("decision_period", 0.05), "decision_period")
        dt = number(kw.get("substep", 1e-3), "substep")
        k = integer_ratio(dp, dt, f"decision_period / substep (decision_period={dp}, substep={dt})",
                          "for example decision_period = {k}")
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
            horizon = number(kw.get("horizon", 10.0), "horizon")
            max_cycles = integer_ratio(
                horizon, dp, f"horizon / decision_period (horizon={horizon}, decision_period={dp})",
                "for example horizon = {k}",
            )
        mode = kw.get("action_mode", "threshold")
        if mode not in ACTION_MODES:
            raise InvalidArgumentError(f"action_mode: expected one of {ACTION_MODES}, got {mode!r}")
        eps_min = number(kw.get("eps_min", 0.01), "eps_min")
        eps_max = number(kw.get("eps_max", 2.0), "eps_max")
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
        comm_cost, comm_range = _comm_cost(kw.get("comm_cost", DEFAULT_COMM_COST))
        trigger = make_trigger(kw.get("trigger"))
        if mode in THRESHOLD_MODES and not isinstance(trigger, Never):
            raise InvalidArgumentError(
                f"trigger: a base trigger ({trigger!r}) runs in broadcast mode, where an action 1 "
                "adds a broadcast to it; in threshold mode the action is the threshold itself. "
                "Use action_mode='broadcast'"
            )
        trigger.check(network)
        trigger.sample_every(dt)
        channel = make_channel(kw.get("channel"))
        trigger.check_channel(channel)
        observe_acks = bool(kw.get("observe_acks", False))
        observe_ack_gap = bool(kw.get("observe_ack_gap", False))
        for name, on in (("observe_acks", observe_acks), ("observe_ack_gap", observe_ack_gap)):
            if on and (channel is None or not channel.acks):
                raise InvalidArgumentError(
                    f"{name}: needs a channel with acknowledgements, got channel={channel!r}; "
                    "add Acks() (channel='delay:0.05+bernoulli:0.3+acks')"
                )
        sampler = kw.get("x0_sampler")
        if sampler is not None and not callable(sampler):
            raise ArgumentTypeError(
                f"x0_sampler: expected a callable (rng, N, n) -> x0, got {sampler!r}"
            )
        return cls(
            network=network, decision_period=dp, substep=dt, substeps_per_decision=int(k),
            max_cycles=max_cycles, action_mode=mode, eps_min=eps_min, eps_max=eps_max,
            comm_cost=comm_cost, comm_cost_range=comm_range,
            error_weight=number(kw.get("error_weight", 1.0), "error_weight", allow_zero=True),
            reward_scope=scope, observe_real=bool(kw.get("observe_real", False)),
            channel=channel, observe_acks=observe_acks, observe_ack_gap=observe_ack_gap,
            observe_age=bool(kw.get("observe_age", False)),
            observe_comm_cost=bool(kw.get("observe_comm_cost", False)),
            x0_low=x0_low, x0_high=x0_high, x0_sampler=sampler,
            divergence_bound=number(kw.get("divergence_bound", DIVERGENCE_BOUND),
                                  "divergence_bound"),
            trigger=trigger,
        )  # fmt: skip


def _comm_cost(value) -> tuple[float, tuple | None]:
    """``comm_cost``: a number, or a pair (lo, hi) of prices drawn log-uniformly per reset."""
    if isinstance(value, list | tuple):
        if len(value) != 2:
            raise InvalidArgumentError(
                f"comm_cost: a number or a pair (lo, hi) drawn log-uniformly per reset, got "
                f"{value!r}"
            )
        lo = number(value[0], "comm_cost[0]")
        hi = number(value[1], "comm_cost[1]")
        if lo > hi:
            raise InvalidArgumentError(f"comm_cost: (lo, hi) needs lo <= hi, got {value!r}")
        return math.sqrt(lo * hi), (lo, hi)
    return number(value, "comm_cost", allow_zero=True), None


#: Default price of one broadcast (per agent, in units of the navigator-ideal error): chosen so
#: that the best constant epsilon of the event trigger on the paper scenario lies well inside
#: [eps_min, eps_max] (``python -m train.reward_curve``).
DEFAULT_COMM_COST = 0.5


#: Where each per-step info array lives in the output blocks of ``_env_kernel.finish_step``
#: (block 0: float64, 1: int64, 2: bool; then the row), in the order of the ``infos`` keys.
_INFO_ROWS = {
    "broadcasts": (1, EK.IT_BROADCASTS),
    "broadcasts_total": (1, EK.IT_TOTAL),
    "nav_ideal_error": (0, EK.FL_NAV),
    "real_nav_error": (0, EK.FL_REAL),
    "nav_ideal_error_max": (0, EK.FL_NAV_MAX),
    "real_nav_error_max": (0, EK.FL_REAL_MAX),
    "nav_ideal_error_agent": (0, EK.FL_NAV_AGENT),
    "diverged": (2, EK.FG_DIVERGED),
    "time": (0, EK.FL_TIME),
}
#: The keys :meth:`NCSCore.channel_infos` adds to the step infos under a channel.
CHANNEL_INFO_KEYS = ("packets_sent", "packets_delivered", "packets_lost", "held_age_mean")
#: ... and these with acknowledgements (``navenv.channels.Acks``).
ACK_INFO_KEYS = ("acks_sent", "acks_lost")
#: Booleans are broadcast decisions: as thresholds they would silently mean 0 and 1.
_BOOL_THRESHOLD = ("actions: booleans are broadcast decisions, not thresholds; in threshold mode "
                   "give numbers in [-1, 1], or make the env with action_mode='broadcast'")
#: The neighbourhood terms passed to ``finish_step`` under the team reward (unused there).
_NO_HOOD = np.zeros((2, 0, 0))


_PIECES = ("graph", "num_agents", "models", "algorithm", "uncertainty", "omega")


#: Keywords of a named scenario that the tools take flat (``--num-agents``, PPOConfig fields).
SCENARIO_PIECES = ("uncertainty", "omega", "num_agents", "graph")


def env_settings(scenario: str | None = "paper", *, names: dict | None = None,
                 **settings) -> dict:  # fmt: skip
    """:class:`NCSCore` keywords from flat settings: the one place the tools (``train.evaluate``'s
    flags, ``train.ppo``'s ``PPOConfig``, and everything built on them) resolve them.

    A setting that is None is left to the env's default. The scenario pieces
    (:data:`SCENARIO_PIECES`) go to the named scenario's ``scenario_kwargs`` (merged with a
    ``scenario_kwargs`` setting), each checked against the scenario's parameters; with
    ``scenario=None`` they build the network directly. ``names`` maps a setting to how the
    caller spells it (a flag), for the errors."""
    from navenv import scenarios

    names = names or {}
    pieces = {k: settings.pop(k) for k in SCENARIO_PIECES if k in settings}
    pieces = {k: v for k, v in pieces.items() if v is not None}
    kw = {k: v for k, v in settings.items() if v is not None}
    if scenario is None:
        return {**kw, **pieces}
    known = scenarios.scenario_names()
    if scenario not in known:
        raise InvalidArgumentError(
            f"{names.get('scenario', 'scenario')}: unknown {scenario!r}; valid are {known} (a "
            "scenario registered by a module of yours needs --plugin MODULE)"
        )
    skw = scenario_keywords(scenario, pieces, kw.pop("scenario_kwargs", None), names)
    return {"scenario": scenario, **kw, **({"scenario_kwargs": skw} if skw else {})}


def scenario_keywords(scenario: str, pieces: dict, scenario_kwargs: dict | None = None,
                      names: dict | None = None) -> dict:  # fmt: skip
    """The keywords of the named ``scenario``: ``scenario_kwargs`` with the flat ``pieces``
    (``num_agents``, ``graph``, ...) merged in, each checked against the scenario's parameters
    (the one check, for the env's keywords and the tools' flags alike); ``names`` maps a
    setting to how the caller spells it (a flag), for the errors."""
    names = names or {}
    params = list(scenario_parameters(scenario))
    foreign = [k for k in pieces if k not in params]
    if foreign:
        hint = (f"{names['scenario']} consensus" if "scenario" in names
                else "scenario='consensus'")  # fmt: skip
        raise InvalidArgumentError(
            f"{', '.join(names.get(k, k) for k in foreign)} does not apply to scenario "
            f"{scenario!r} (its parameters: {params}); choose a scenario that takes it, e.g. "
            f"{hint}, or build the network from pieces without a scenario name"
        )
    clash = sorted(set(pieces) & set(scenario_kwargs or {}))
    if clash:
        raise InvalidArgumentError(f"{clash} given both directly and in scenario_kwargs")
    return {**(scenario_kwargs or {}), **pieces}


def _network(kw) -> Network:
    pieces = {k: kw[k] for k in _PIECES if kw.get(k) is not None}
    network = kw.get("network")
    scenario = kw.get("scenario")
    scenario_kwargs = kw.get("scenario_kwargs")
    given = [name for name, v in (("scenario", scenario), ("network", network)) if v is not None]
    if pieces and isinstance(scenario, str) and network is None:
        # A named scenario's own keywords (consensus: num_agents, graph, ...) go to it.
        scenario_kwargs = scenario_keywords(scenario, pieces, scenario_kwargs)
        pieces = {}
    if pieces and given:
        raise InvalidArgumentError(
            f"give either {given[0]} or network pieces {sorted(pieces)}, not both"
        )
    if len(given) > 1:
        raise InvalidArgumentError("give either scenario or network, not both")
    if scenario_kwargs is not None:
        if not isinstance(scenario_kwargs, dict):
            raise ArgumentTypeError(
                f"scenario_kwargs: expected a dict of keyword arguments, got {scenario_kwargs!r}"
            )
        if network is not None or pieces or isinstance(scenario, Network):
            with_ = "network" if network is not None else (
                "a Network as scenario" if isinstance(scenario, Network) else
                f"network pieces {sorted(pieces)}"
            )
            raise InvalidArgumentError(
                f"scenario_kwargs go with a scenario name (default 'paper'), not with {with_}"
            )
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
    return make_scenario(scenario, **(scenario_kwargs or {}))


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
        if isinstance(threads, bool) or not isinstance(threads, int | np.integer) or threads < 1:
            raise ArgumentTypeError(f"threads: expected a positive int, got {threads!r}")
        self.cfg = NCSConfig.make(extra_valid=("num_envs", "autoreset", "threads"), **config)
        # Shown now if logging was set up after the import, or if this path's entry point is
        # not cached yet (one copy and a batch compile apart).
        _compile_notice.announce("one" if num_envs == 1 else "batch")
        self.B = int(num_envs)
        self.autoreset = bool(autoreset)
        self.threads = int(threads)
        net = self.cfg.network
        self.network = net
        self.N, self.n, self.m, self.p = net.N, net.n, net.m, net.p
        #: Agent names used in error messages (the PettingZoo view's agent ids).
        self.agent_names = [f"agent_{i}" for i in range(self.N)]
        g = net.graph
        self.max_deg = max(1, g.max_in_neighbours)
        self.layout = ObservationLayout.build(self.m, self.max_deg, self.cfg.observe_real,
                                              self.cfg.observe_age, self.cfg.observe_comm_cost,
                                              self.cfg.observe_acks, self.cfg.observe_ack_gap)
        self._lay = local_layout(self.n, self.m, self.p)
        self._d = self._lay["size"].stop
        # Padded in-neighbour link table (N, max_deg) and its mask.
        counts = np.diff(g.indptr)
        self._nb_mask = (np.arange(self.max_deg)[None, :] < counts[:, None])
        self._nb_link = np.where(self._nb_mask, g.indptr[:-1, None] + np.arange(self.max_deg), 0)
        self._link_src = np.asarray(g.src, dtype=np.int64)
        channel = self.cfg.channel
        #: The link each in-neighbour slot's acknowledgements answer (the agent's out-link to
        #: that neighbour), with acks.
        self._ack_link = (channel.reverse_links(net)[self._nb_link]
                          if channel is not None and channel.acks else None)  # fmt: skip
        # Closed neighbourhoods (self included) for the neighbourhood reward.
        adj = (g.adjacency() != 0).astype(np.float64) + np.eye(self.N)
        self._hood = adj / adj.sum(axis=1, keepdims=True)
        self._C = np.stack([mdl.C for mdl in net.models])
        self._alg = net.matrices
        self._trigger = (Event(1.0) if self.cfg.action_mode in THRESHOLD_MODES
                         else self.cfg.trigger)  # fmt: skip
        self._trig_rows = self._trigger.params(self.N).size
        # The base trigger's rows of Q for every copy, written at each reset (broadcast mode).
        self._trigger_q = np.repeat(self._trigger.params(self.N).reshape(-1, 1), self.B, axis=1)
        #: Each copy's price of a broadcast in its current episode.
        self.comm_cost = np.full(self.B, self.cfg.comm_cost)
        self._comm_fixed = None
        pairs = zip(net.models, net.omega, strict=True)
        self._l1 = max(dob_l1_norm(mdl, float(w)) for mdl, w in pairs)
        self._L_norm = max(float(np.abs(mdl.L).sum(axis=1).max()) for mdl in net.models)
        alg = net.matrices
        deg = float(np.max(net.graph.in_degree, initial=0.0))
        # |f_i| <= f_lin * max|y_s| + f_const for the linear-form algorithm.
        self._f_lin = float(np.abs(alg.Fy).sum(axis=2).max(initial=0.0)
                            + np.abs(alg.Fn).sum(axis=2).max(initial=0.0) * deg)
        self._f_const = float(np.abs(alg.f0).max(initial=0.0))
        self.seed(None)
        self.state = None
        self._seeded = False
        lo, hi = self.obs_bounds()
        # Observations are clipped to the declared bounds (as float64, so the float32 cast
        # stays inside them).
        self._obs_lo, self._obs_hi = lo.astype(np.float64), hi.astype(np.float64)
        self._compiled_args()

    def _compiled_args(self) -> None:
        """The constant arguments of ``navenv._env_kernel``, built once (see its docstring)."""
        cfg, lay, L, alg = self.cfg, self._lay, self.layout, self._alg
        N, m = self.N, self.m
        o_own, o_agg, o_tl, _, o_held = (int(v) for v in K.held_offsets(N, m, self._d))
        ip = np.zeros(EK.I_SIZE, dtype=np.int64)
        ip[[EK.I_n, EK.I_m, EK.I_p, EK.I_D]] = self.n, m, self.p, self._d
        ip[[EK.I_XS, EK.I_ZS, EK.I_X]] = lay["x_s"].start, lay["z_s"].start, lay["x"].start
        ip[[EK.I_OWN, EK.I_AGG, EK.I_TL, EK.I_HELD]] = o_own, o_agg, o_tl, o_held
        ip[EK.I_SUBSTEPS_TOTAL] = cfg.max_cycles * cfg.substeps_per_decision
        ip[EK.I_MAX_CYCLES] = cfg.max_cycles
        ip[EK.I_BCAST_CAP] = BROADCAST_CAP_PER_SUBSTEP * cfg.substeps_per_decision
        ip[EK.I_TEAM] = cfg.reward_scope == "team"
        ip[EK.I_THRESHOLD] = cfg.action_mode in THRESHOLD_MODES
        ip[EK.I_ST_DIVERGED], ip[EK.I_ST_FINISHED] = K.ST_DIVERGED, _ST_FINISHED
        for k, name in enumerate(EK.LAY_NAMES):
            ip[EK.I_LAY + k] = L[name].start if name in L.slices else -1
        writers = self._python_fields()
        missing = [f.name for f in FIELDS if not f.compiled and f.name in L.slices
                   and f.name not in writers]  # fmt: skip
        if missing:
            raise NotImplementedError(
                f"observation fields {missing} are declared with compiled=False in "
                "navenv.observation.FIELDS but have no writer: add one to "
                "NCSCore._python_fields (or a line of _env_kernel._write_observations)"
            )
        self._py_writers = [(f.name, writers[f.name]) for f in FIELDS
                            if not f.compiled and f.name in L.slices]  # fmt: skip
        fp = np.zeros(EK.F_SIZE)
        fp[EK.F_SUBSTEP], fp[EK.F_SPAN] = cfg.substep, cfg.decision_period
        fp[EK.F_COMM_COST], fp[EK.F_ERROR_WEIGHT] = cfg.comm_cost, cfg.error_weight
        fp[EK.F_ERROR_CAP] = ERROR_CAP
        fp[EK.F_PENALTY] = cfg.max_cycles * self.worst_step_cost
        mats = {EK.K_C: self._C, EK.K_HY: alg.Hy, EK.K_HO: alg.Ho, EK.K_HN: alg.Hn,
                EK.K_HZ: alg.Hz, EK.K_H0: alg.h0[:, :, None]}  # fmt: skip
        coef = np.zeros((len(mats), N, m, max(a.shape[2] for a in mats.values())))
        for k, a in mats.items():
            coef[k, :, :, : a.shape[2]] = a
        nb = np.where(self._nb_mask, self._nb_link, -1).astype(np.int64)
        bounds = np.stack([self._obs_lo, self._obs_hi])
        self._ip, self._fp = ip, fp
        #: The constants of ``_env_kernel.observe`` and ``finish_step`` (their ``consts``).
        self._consts = (coef, nb, bounds, ip, fp)

    # -- spaces-related sizes ------------------------------------------------------------------
    @property
    def obs_dim(self) -> int:
        """Length of an agent's observation vector (``layout.size``)."""
        return self.layout.size

    @property
    def state_dim(self) -> int:
        """Length of the global state vector (:meth:`state_array`)."""
        channel = self.cfg.channel
        links = self.network.graph.num_links if channel is not None else 0
        acks = links if channel is not None and channel.acks else 0
        acked_values = links * self.m if self.cfg.observe_ack_gap else 0
        return (self.N * self._d + 2 * self.N * self.m + 1 + links * (self.m + 1) + acks
                + acked_values + int(self.cfg.observe_comm_cost))

    def eps_from_action(self, a: np.ndarray) -> np.ndarray:
        """Threshold for action ``a`` in [-1, 1]: log-uniform on [eps_min, eps_max],
        ``eps = eps_min * (eps_max / eps_min) ** ((a + 1) / 2)`` (float64)."""
        cfg = self.cfg
        a = np.asarray(a, dtype=np.float64)
        # This runs every step: the clipping and the affine map in compiled loops (a numpy
        # call on a few numbers costs about a microsecond), the exponential in numpy, whose
        # SIMD exp can differ in the last bit from the C library's that compiled code calls.
        eps = np.empty(a.size)
        EK.log_scale_exponent(a.ravel(), eps, math.log(cfg.eps_min), math.log(cfg.eps_max))
        np.exp(eps, out=eps)
        EK.clip_in_place(eps, cfg.eps_min, cfg.eps_max)
        return eps.reshape(a.shape) if a.ndim else eps[0]

    def action_from_eps(self, eps) -> np.ndarray:
        """Inverse of :meth:`eps_from_action` (clipped to [-1, 1])."""
        lo, hi = math.log(self.cfg.eps_min), math.log(self.cfg.eps_max)
        a = 2.0 * (np.log(np.asarray(eps, dtype=np.float64)) - lo) / (hi - lo) - 1.0
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    # -- reset ---------------------------------------------------------------------------------
    def seed(self, seed) -> None:
        """Copy ``b`` draws from ``default_rng(seed + b)`` (so copy 0 equals a single env), or
        from ``default_rng(seed[b])`` when ``seed`` is a sequence of B seeds (as Gymnasium's
        vector envs take them)."""
        if seed is None:
            seqs = [np.random.SeedSequence() for _ in range(self.B)]
        elif isinstance(seed, list | tuple | np.ndarray):
            seeds = list(np.asarray(seed).ravel()) if isinstance(seed, np.ndarray) else list(seed)
            if len(seeds) != self.B:
                raise ArgumentTypeError(
                    f"seed: a sequence of seeds needs one per copy ({self.B}), got {len(seeds)}"
                )
            for s_b in seeds:
                if isinstance(s_b, bool) or not isinstance(s_b, int | np.integer) or s_b < 0:
                    raise ArgumentTypeError(
                        f"seed: every seed of the sequence must be a non-negative int, got {s_b!r}"
                    )
            seqs = [np.random.SeedSequence(int(s_b)) for s_b in seeds]
        else:
            if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
                raise ArgumentTypeError(
                    f"seed: expected a non-negative int, a sequence of {self.B} of them, or None, "
                    f"got {seed!r}"
                )
            seqs = [np.random.SeedSequence(int(seed) + b) for b in range(self.B)]
        self._rngs = [np.random.default_rng(q) for q in seqs]
        # The channel draws from a stream of its own, so that a channel without randomness
        # (Ideal, Delay(0)) leaves every episode of the copy exactly as without a channel.
        self._channel_rngs = [np.random.default_rng(q.spawn(1)[0]) for q in seqs]
        # The price of a copy with comm_cost=(lo, hi) likewise (spawned after the channel's).
        self._price_rngs = [np.random.default_rng(q.spawn(1)[0]) for q in seqs]
        self._seeded = True

    def _draw_x0(self, b: int) -> np.ndarray:
        cfg, N, n = self.cfg, self.N, self.n
        rng = self._rngs[b]
        if cfg.x0_sampler is not None:
            return check_x0(self.network, cfg.x0_sampler(rng, N, n))
        return rng.uniform(cfg.x0_low, cfg.x0_high, size=(N, n))

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Reset every copy; returns ``(obs (B, N, D) float32, infos)``.

        ``options["comm_cost"]`` (a number, or one per copy) fixes each copy's price of a
        broadcast until the next ``reset`` (auto-resets keep it), instead of the configured one
        or the draw of ``comm_cost=(lo, hi)``.

        ``seed`` seeds copy ``b`` with ``seed + b`` (or ``seed[b]`` for a sequence of B seeds);
        without it the copies' random streams go on
        (the first reset without a seed draws fresh entropy). ``options`` may hold ``"x0"``:
        (N, n), (N,) when n = 1, or (B, N, n) initial states; other keys are ignored with a
        warning (PettingZoo's API test passes one). Each copy draws its initial state (unless
        given) and then its uncertainty parameters from its own stream.
        """
        if seed is not None or not self._seeded:
            self.seed(seed)
        x0 = None
        self._comm_fixed = None
        if options is not None:
            if not isinstance(options, dict):
                raise ArgumentTypeError(f"options: expected a dict or None, got {options!r}")
            unknown = sorted(set(options) - {"x0", "comm_cost"}, key=str)
            if unknown:
                warnings.warn(
                    f"reset: ignoring unknown option(s) {unknown}; the options are 'x0' and "
                    "'comm_cost'",
                    stacklevel=2,
                )
            x0 = options.get("x0")
            self._comm_fixed = self._price_option(options["comm_cost"]) if (
                "comm_cost" in options) else None
        x0s = self._x0_batch(x0)
        self._reset_copies(np.arange(self.B), x0s)
        return self._observe(), self._reset_infos()

    def reset_copies(self, copies):
        """Reset only ``copies`` (a (B,) boolean mask or copy indices), each from its own random
        stream as an auto-reset does (a fixed ``options["comm_cost"]`` of the last :meth:`reset`
        still applies); every other copy keeps its exact state. Returns ``(obs (k, N, D),
        infos)`` of the k reset copies, in increasing copy order, with the keys of
        :meth:`reset`'s infos as (k, N) arrays."""
        if self.state is None:
            raise InvalidArgumentError("reset_copies before reset: call reset(seed=...) first")
        arr = np.asarray(copies)
        if arr.dtype == np.bool_:
            if arr.shape != (self.B,):
                raise ShapeError(f"copies: a boolean mask needs shape ({self.B},), got {arr.shape}")
            idx = np.flatnonzero(arr)
        elif arr.ndim == 1 and (arr.size == 0 or np.issubdtype(arr.dtype, np.integer)):
            idx = np.unique(arr.astype(np.int64))
            if idx.size and (idx[0] < 0 or idx[-1] >= self.B):
                raise InvalidArgumentError(
                    f"copies: indices must lie in [0, {self.B}), got {arr.tolist()}"
                )
        else:
            raise ArgumentTypeError(
                f"copies: expected a ({self.B},) boolean mask or a 1-d array of copy indices, "
                f"got {copies!r}"
            )
        if idx.size:
            self._reset_copies(idx, np.stack([self._draw_x0(b) for b in idx]))
        obs = self._observe(idx)[idx]
        return obs, {key: v[idx] for key, v in self._reset_infos().items()}

    def _price_option(self, value) -> np.ndarray:
        arr = np.asarray(value, dtype=np.float64)
        if arr.ndim == 0:
            arr = np.full(self.B, float(arr))
        if arr.shape != (self.B,):
            raise ShapeError(f"options['comm_cost']: a number or one per copy ({self.B},), got "
                             f"shape {arr.shape}")  # fmt: skip
        for k, v in enumerate(arr):
            number(v, f"options['comm_cost'][{k}]", allow_zero=True)
        return arr

    def _x0_batch(self, x0) -> np.ndarray:
        N, n, B = self.N, self.n, self.B
        if x0 is None:
            return np.stack([self._draw_x0(b) for b in range(B)])
        arr = np.asarray(x0, dtype=np.float64)
        if arr.ndim == 3 or (arr.ndim == 2 and n == 1 and arr.shape == (B, N) and B > 1):
            arr = arr.reshape(B, N, n) if arr.size == B * N * n else arr
            if arr.shape != (B, N, n):
                raise InvalidArgumentError(
                    f"options['x0']: expected ({B}, {N}, {n}), got {arr.shape}"
                )
            return np.stack([check_x0(self.network, a) for a in arr])
        one = check_x0(self.network, arr)
        return np.repeat(one[None], B, axis=0)

    def _reset_copies(self, idx: np.ndarray, x0s: np.ndarray) -> None:
        net = self.network
        unc = np.stack([net.sample_uncertainty(self._rngs[b]) for b in idx])
        fresh = initial_state(net, x0s, unc, self._trig_rows)
        fresh.Q[: self._trig_rows] = self._trigger_q[:, idx]
        channel = self.cfg.channel
        # From the copy's channel stream (see ``seed``), one seed per episode.
        seeds = [self._channel_rngs[b].integers(2**32) for b in idx] if channel is not None else []
        if self.state is None or len(idx) == self.B:
            attach_channel(fresh, net, channel, self.cfg.substep, np.array(seeds))
            self.state = fresh
            self._eps_prev = np.zeros((self.N, self.B))
            self._rho = np.zeros(self.B)
            self._ys_max = np.zeros(self.B)
            self._bound_key = [None] * self.B
            self._total_bcast = np.zeros((self.N, self.B), dtype=np.int64)
            self._diverged = np.zeros(self.B, dtype=bool)
            self._truncated = np.zeros(self.B, dtype=bool)
            self._step_count = np.zeros(self.B, dtype=np.int64)
            if self.cfg.observe_ack_gap:
                # Filled below: the t = 0 broadcasts are common knowledge, acknowledged at once.
                self._acked_value = np.zeros((net.graph.num_links, self.m, self.B))
        else:
            st = self.state
            st.X[:, idx] = fresh.X
            st.H[:, idx] = fresh.H
            st.Q[:, idx] = fresh.Q
            st.kstep[idx] = 0
            st.status[idx] = K.ST_RUNNING
            if channel is not None:
                reset_channel(st, channel_rows(st, net), idx, seeds)
            self._eps_prev[:, idx] = 0.0
            self._rho[idx] = 0.0
            self._ys_max[idx] = 0.0
            for b in idx:
                self._bound_key[b] = None
            self._total_bcast[:, idx] = 0
            self._diverged[idx] = False
            self._truncated[idx] = False
            self._step_count[idx] = 0
        self._draw_prices(idx)
        # The a-posteriori bound uses the largest |y| and |y_s| seen in the episode, t = 0 included.
        EK.grow_maxima(np.asarray(idx, dtype=np.int64), self.state.X, self._consts[0],
                       self._ip, self._rho, self._ys_max)  # fmt: skip
        # Every agent broadcasts at t = 0 (those broadcasts count).
        force = np.zeros((self.N, self.B), dtype=np.bool_)
        force[:, idx] = True
        c = Counters.zeros(self.N, self.B)
        advance(net, self.state, 0, self.cfg.substep, Never(), force=force, counters=c)
        self._total_bcast[:, idx] += c.bcount[:, idx]
        self._track_acked_values()

    def _draw_prices(self, idx) -> None:
        rng_range = self.cfg.comm_cost_range
        if self._comm_fixed is not None:
            self.comm_cost[idx] = self._comm_fixed[idx]
        elif rng_range is not None:
            lo, hi = math.log(rng_range[0]), math.log(rng_range[1])
            self.comm_cost[idx] = [math.exp(lo + (hi - lo) * self._price_rngs[b].random())
                                   for b in idx]  # fmt: skip

    def _reset_infos(self) -> dict:
        """Every key of the step infos, with the same dtypes and shapes (consumers such as
        TorchRL build their info specs from the reset infos): the t = 0 broadcasts, zero
        step errors, time 0."""
        B, N = self.B, self.N
        dtypes = (np.float64, np.int64, np.bool_)
        infos = {key: np.zeros((B, N), dtype=dtypes[k]) for key, (k, _) in _INFO_ROWS.items()}
        total = self._total_bcast.T.copy()
        infos["broadcasts"] = total.copy()
        infos["broadcasts_total"] = total
        infos.update(self.channel_infos())
        return infos

    @property
    def info_keys(self) -> tuple[str, ...]:
        """The keys of every step's (and reset's) infos, in order: the arrays of
        ``finish_step``, then :data:`CHANNEL_INFO_KEYS` under a channel."""
        channel = self.cfg.channel
        if channel is None:
            return tuple(_INFO_ROWS)
        return tuple(_INFO_ROWS) + CHANNEL_INFO_KEYS + (ACK_INFO_KEYS if channel.acks else ())

    def channel_infos(self) -> dict:
        """Per agent (B, N), under a channel: its packets sent, delivered and lost this episode
        (over its out-links, the t = 0 ones included), the mean age of the values it holds,
        and with acks the acknowledgements of its packets sent and lost (they cost nothing)."""
        st = self.state
        if st.chan is None:
            return {}
        rows = channel_rows(st, self.network)

        def per_sender(name: str) -> np.ndarray:  # a per-link counter summed per sender (B, N)
            acc = np.zeros((self.N, self.B), dtype=np.int64)
            np.add.at(acc, self._link_src, st.CI[rows.ints(name)])
            return acc.T

        out = {key: per_sender(name) for key, name in (
            ("packets_sent", "count"), ("packets_delivered", "delivered"),
            ("packets_lost", "lost"))}  # fmt: skip
        age = self._ages()  # (B, N, max_deg)
        deg = np.maximum(self._nb_mask.sum(axis=1), 1)
        out["held_age_mean"] = (age * self._nb_mask).sum(axis=2) / deg
        if self._ack_link is not None:
            out.update({key: per_sender(key) for key in ACK_INFO_KEYS})
        return out

    def _acked_links(self) -> np.ndarray:
        """(E, B) bool: the latest packet on each link acknowledged by now (with acks)."""
        st = self.state
        t = st.kstep * self.cfg.substep
        return st.CF[channel_rows(st, self.network).floats("ack_at")] <= t[None, :]

    def _acked(self) -> np.ndarray:
        """(B, N, max_deg): 1 where the in-neighbour of the slot has acknowledged the agent's
        latest value (0 padding)."""
        acked = self._acked_links()[self._ack_link] * self._nb_mask[:, :, None]
        return np.moveaxis(acked, -1, 0)

    def _track_acked_values(self) -> None:
        """With ``observe_ack_gap``: on every link whose latest packet is acknowledged by now,
        the sender's newest acknowledged value becomes its latest broadcast. Read at decision
        instants only, so an ack overtaken by a newer packet before the next instant goes
        unseen and the value kept is older: what the sender can know, never more. Idempotent
        (an auto-reset calls it again after the step did)."""
        if not self.cfg.observe_ack_gap:
            return
        N, m, B = self.N, self.m, self.B
        own = self.state.H[: N * m].reshape(N, m, B)[self._link_src]  # (E, m, B)
        np.copyto(self._acked_value, own, where=self._acked_links()[:, None, :])

    def _ack_gaps(self) -> np.ndarray:
        """(B, N, max_deg * m): ``y_s`` minus the agent's newest value acknowledged by the
        in-neighbour of each slot, on the agent's out-link to it (0 padding)."""
        ys = np.einsum("imn,inb->imb", self._C, self._view("x_s"))  # (N, m, B)
        gap = ys[:, None] - self._acked_value[self._ack_link]  # (N, max_deg, m, B)
        gap = np.clip(gap, -OBS_CLIP, OBS_CLIP) * self._nb_mask[:, :, None, None]
        return np.moveaxis(gap, -1, 0).reshape(self.B, self.N, -1)

    def _ages(self) -> np.ndarray:
        """(B, N, max_deg): seconds since each held in-neighbour value was sent (0 padding)."""
        st = self.state
        t = st.kstep * self.cfg.substep  # (B,)
        if st.chan is not None:
            sent = st.CF[channel_rows(st, self.network).floats("held_sent")]  # (E, B)
        else:
            o_tl = int(K.held_offsets(self.N, self.m, self._d)[2])
            sent = st.H[o_tl:o_tl + self.N][self._link_src]  # sender's last broadcast
        age = t[None, None, :] - sent[self._nb_link]  # (N, max_deg, B)
        age = np.clip(age, 0.0, self.cfg.horizon) * self._nb_mask[:, :, None]
        return np.moveaxis(age, -1, 0)

    def _python_fields(self) -> dict[str, Callable[[], np.ndarray]]:
        """The writers of the observation fields that the compiled writer leaves out
        (``navenv.observation.Field.compiled`` False): name -> values (B, N, size) or
        broadcastable to it, within the field's bounds."""
        return {
            "age": self._ages,
            "comm_cost": lambda: np.minimum(self.comm_cost, OBS_CLIP)[:, None, None],
            "acked": self._acked,
            "ack_gap": self._ack_gaps,
        }

    def _write_python_fields(self, obs: np.ndarray, copies=None) -> None:
        for name, value in self._py_writers:
            v, sl = value().astype(np.float32), self.layout[name]
            if copies is None:
                obs[:, :, sl] = v
            else:
                obs[copies, :, sl] = v[copies]

    def set_trigger_params(self, params, *, keep_state: bool = False) -> None:
        """Parameters of broadcast mode's base trigger per copy: ``params`` (N, k) or
        (B, N, k) in the order of the trigger's ``PARAMS`` (``trigger.params(N)`` for one
        copy), so that the copies of one core can run different points of a family. They apply
        now and at every later reset; the dynamic trigger's internal variable restarts at its
        ``eta0``, unless ``keep_state``: then a running episode keeps every trigger's internal
        state (the rows past ``PARAMS``) and only the parameters change (a policy that adjusts
        the rule between decisions, ``agents.torch_policy.NativeResidual``). ``keep_state`` is
        one bool, or one per copy (B,): a copy whose episode has just begun restarts its state
        from the new parameters, not from those its previous episode ended with."""
        trig = self._trigger
        if self.cfg.action_mode != "broadcast" or isinstance(trig, Never):
            raise InvalidArgumentError(
                "set_trigger_params: the core has no base trigger; make it with "
                "action_mode='broadcast' and trigger=..."
            )
        k_user = trig.user_params(self.N).shape[1]
        arr = np.asarray(params, dtype=np.float64)
        if arr.shape == (self.N, k_user):
            arr = np.broadcast_to(arr, (self.B, self.N, k_user))
        if arr.shape != (self.B, self.N, k_user):
            raise ShapeError(
                f"params: expected ({self.N}, {k_user}) or ({self.B}, {self.N}, {k_user}) for "
                f"{trig!r}, got {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise InvalidArgumentError("params: every trigger parameter must be finite")
        full = trig.kernel_rows(arr) if hasattr(trig, "kernel_rows") else arr
        self._trigger_q = np.ascontiguousarray(full.reshape(self.B, -1).T)
        if self.state is None:
            return
        r = full.shape[-1]
        keep = np.broadcast_to(np.asarray(keep_state, dtype=bool), (self.B,))
        if keep.any() and r > k_user:
            # Row i r + j of Q holds column j of agent i: write the parameter columns only.
            rows = (np.arange(self.N)[:, None] * r + np.arange(k_user)[None, :]).ravel()
            self.state.Q[rows] = self._trigger_q[rows]
            if not keep.all():
                self.state.Q[: self._trig_rows, ~keep] = self._trigger_q[:, ~keep]
        else:
            self.state.Q[: self._trig_rows] = self._trigger_q

    # -- step ----------------------------------------------------------------------------------
    def _who(self, b: int, i: int) -> str:
        name = repr(self.agent_names[i])
        return f"agent {name} of copy {b}" if self.B > 1 else f"agent {name}"

    def check_actions(self, actions) -> np.ndarray:
        """Validate ``actions`` (B, N) or (B, N, 1); returns a float64 (N, B) array. In
        ``threshold_force`` mode they are (B, N, 2) (threshold, force) and the array is
        (N, 2, B).

        Threshold mode takes finite values in [-1, 1] (1e-6 of slack, then clipped), broadcast
        mode exactly 0 or 1; integer and float inputs of any width are accepted, strings and
        objects are not. Errors name the agent (and the copy when B > 1) and the value."""
        a = self._action_array(actions)
        self._check_action_values(a)
        return a

    def _action_array(self, actions) -> np.ndarray:
        """``actions`` as a float64 (N, B) array after the type and shape checks."""
        B, N = self.B, self.N
        try:
            a = np.asarray(actions)
        except Exception as exc:  # any failure to convert is the user's input
            raise ActionError(
                f"actions: cannot convert {type(actions).__name__} to an array"
            ) from exc
        if a.dtype == object or not (np.issubdtype(a.dtype, np.number) or a.dtype == np.bool_):
            raise ActionError(f"actions: expected numbers, got dtype {a.dtype}: {actions!r}")
        if np.issubdtype(a.dtype, np.complexfloating):
            raise ActionError(f"actions: expected real numbers, got dtype {a.dtype}")
        if a.dtype == np.bool_ and self.cfg.action_mode in THRESHOLD_MODES:
            raise ActionError(_BOOL_THRESHOLD)
        if self.cfg.action_mode == "threshold_force":
            if a.shape != (B, N, 2):
                raise ActionError(
                    f"actions: expected shape ({B}, {N}, 2) (threshold, force) in "
                    f"threshold_force mode, got {a.shape}"
                )
            return np.ascontiguousarray(a.astype(np.float64).transpose(1, 2, 0))
        if a.shape == (B, N, 1):
            a = a[..., 0]
        if a.shape != (B, N):
            raise ActionError(f"actions: expected shape ({B}, {N}) or ({B}, {N}, 1), got {a.shape}")
        return np.ascontiguousarray(a.astype(np.float64).T)

    def _check_action_values(self, a: np.ndarray) -> None:
        """Raise for the first (copy-major) non-finite action of ``a`` (N, B), then for the
        first outside the action mode's values (``threshold_force``: (N, 2, B), both
        components in [-1, 1])."""
        threshold = self.cfg.action_mode in THRESHOLD_MODES
        if a.ndim == 3:
            for k in range(2):
                self._check_action_values(np.ascontiguousarray(a[:, k]))
            return
        b, i, kind = EK.first_bad_action(a, threshold)
        if kind < 0:
            return
        value = float(a[i, b])
        if kind == 0:
            raise ActionError(f"actions: {self._who(b, i)} has a non-finite action {value!r}")
        if threshold:
            raise ActionError(
                f"actions: {self._who(b, i)} has action {value!r} outside [-1, 1] "
                "(threshold mode maps [-1, 1] to [eps_min, eps_max] on a log scale)"
            )
        raise ActionError(
            f"actions: {self._who(b, i)} has action {value!r}; broadcast mode "
            "takes 0 (stay silent) or 1 (broadcast now)"
        )

    @property
    def worst_step_cost(self) -> float:
        """The largest cost one step can have (capped broadcasts and error)."""
        cfg = self.cfg
        cc = cfg.comm_cost if cfg.comm_cost_range is None else cfg.comm_cost_range[1]
        return (cc * BROADCAST_CAP_PER_SUBSTEP * cfg.substeps_per_decision
                + cfg.error_weight * ERROR_CAP)  # fmt: skip

    def step(self, actions):
        """Advance every copy by one decision period; returns
        ``(obs (B, N, D) float32, rewards (B, N) float64, terminated (B, N), truncated (B, N),
        infos)`` where ``infos`` maps names to (B, N) arrays (plus the auto-reset keys, see the
        module docstring)."""
        if self.state is None:
            raise InvalidArgumentError("step called before reset: call reset(seed=...) first")
        obs, blocks, done, ended = self._step(self._action_array(actions))
        # Every array returned is new (views of this step's blocks): callers may keep them.
        infos = {key: blocks[k][row] for key, (k, row) in _INFO_ROWS.items()}
        infos.update(self.channel_infos())
        fl, _, fg = blocks
        if self.autoreset and ended:
            idx = np.flatnonzero(done)
            infos["final_observation"] = obs.copy()
            infos["final_state"] = self.state_array()
            infos["_final"] = done
            self._reset_copies(idx, np.stack([self._draw_x0(b) for b in idx]))
            self._observe(idx, obs)
        return obs, fl[EK.FL_REWARD], fg[EK.FG_TERMINATED], fg[EK.FG_TRUNCATED], infos

    def _step(self, a: np.ndarray):
        """One step of every copy for the actions ``a`` (N, B) float64 (values unchecked).

        Returns ``(obs (B, N, D) float32, (fl, it, fg), done (B,), ended)``: the output blocks
        of ``_env_kernel.finish_step`` (rows ``EK.FL_*``, ``EK.IT_*``, ``EK.FG_*``, each (B, N)),
        the copies that ended in this step and how many. No auto-reset: that is :meth:`step`'s.
        The dict view reads the blocks directly, so this is the whole step but for the dicts.
        """
        self._check_action_values(a)
        cfg, N, B = self.cfg, self.N, self.B
        st = self.state
        if cfg.action_mode == "threshold":
            eps = self.eps_from_action(a)
            st.Q[:N] = eps
            force = None
        elif cfg.action_mode == "threshold_force":
            # The threshold, and a broadcast at the decision instant where force > 0 (a re-send
            # when the gap is 0 just after a broadcast).
            eps = self.eps_from_action(a[:, 0])
            st.Q[:N] = eps
            force = a[:, 1] > 0.0
        else:
            eps = a  # not read in broadcast mode
            force = a > 0.5
        c = Counters.zeros(N, B)
        advance(self.network, st, cfg.substeps_per_decision, cfg.substep, self._trigger,
                force=force, counters=c, xmax=cfg.divergence_bound, threads=self.threads)
        hood = _NO_HOOD if cfg.reward_scope == "team" else self._hood_costs(c)
        obs = np.empty((B, N, self.layout.size), dtype=np.float32)
        fl = np.empty((EK.FL_ROWS, B, N))
        it = np.empty((EK.IT_ROWS, B, N), dtype=np.int64)
        fg = np.empty((EK.FG_ROWS, B, N), dtype=np.bool_)
        done = np.empty(B, dtype=np.bool_)
        ended = EK.finish_step(
            (st.X, st.H, st.kstep, st.status), (c.bcount, c.acc, c.acc_agent), eps, hood,
            self.comm_cost,
            (self._eps_prev, self._step_count, self._total_bcast, self._diverged,
             self._truncated, self._rho, self._ys_max),
            (obs, fl, it, fg, done), self._consts,
        )  # fmt: skip
        self._track_acked_values()
        self._write_python_fields(obs)
        return obs, (fl, it, fg), done, ended

    def _hood_costs(self, c: Counters) -> np.ndarray:
        """Neighbourhood averages (2, N, B) of the capped broadcasts and own errors (numpy's
        matrix product, as the reward has always been computed)."""
        costs = EK.agent_costs(c.bcount, c.acc_agent, self._ip, self._fp)
        return np.stack([self._hood @ costs[0], self._hood @ costs[1]])

    # -- observations and state ----------------------------------------------------------------
    def _view(self, block: str) -> np.ndarray:
        X = self.state.X.reshape(self.N, self._d, self.B)
        return X[:, self._lay[block], :]  # (N, dim, B)

    def navigator_input(self) -> np.ndarray:
        """``u_s`` (N, m, B) from the navigator state and the held broadcasts."""
        X, coef, ip = self.state.X, self._consts[0], self._ip
        return EK.navigator_input(X, self.state.H, EK.outputs(X, coef, ip, ip[EK.I_XS]), coef, ip)

    def _observe(self, copies=None, out=None) -> np.ndarray:
        """Observations (B, N, D) float32, clipped to :meth:`obs_bounds`, of ``copies`` (default
        all) written into ``out`` (default a new array, the other copies' rows undefined)."""
        st = self.state
        if out is None:
            out = np.empty((self.B, self.N, self.layout.size), dtype=np.float32)
        copies = np.arange(self.B) if copies is None else np.asarray(copies, dtype=np.int64)
        EK.observe(out, copies, st.X, st.H, st.kstep, self._eps_prev, self._consts)
        self._write_python_fields(out, copies)
        return out

    def obs_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Finite lower and upper bounds (float32) of an agent's observation, each field's from
        its kind (``navenv.observation.BOUNDS``): output-like fields in [-OBS_CLIP, OBS_CLIP],
        times in [0, horizon], ``eps_prev`` in [0, eps_max], the mask in [0, 1]."""
        L = self.layout
        numbers = {"-1000": -OBS_CLIP, "1000": OBS_CLIP, "0": 0.0, "1": 1.0,
                   "horizon": self.cfg.horizon, "eps_max": self.cfg.eps_max}  # fmt: skip
        lo = np.empty(L.size, dtype=np.float32)
        hi = np.empty(L.size, dtype=np.float32)
        for f in FIELDS:
            if f.name in L.slices:
                lo[L[f.name]], hi[L[f.name]] = (numbers[x] for x in BOUNDS[f.bounds])
        return lo, hi

    def state_array(self) -> np.ndarray:
        """Privileged global state per copy (B, state_dim): every layer's states, the held
        own and neighbour-sum broadcasts, the time, and under a channel the value held on each
        link and its age."""
        st = self.state
        N, m = self.N, self.m
        t = (st.kstep * self.cfg.substep)[None, :]
        parts = [st.X, st.H[: 2 * N * m], t]
        if st.chan is not None:
            # What every receiver holds (link order) and how old it is.
            o_held = int(K.held_offsets(N, m, self._d)[4])
            E = self.network.graph.num_links
            sent = st.CF[channel_rows(st, self.network).floats("held_sent")]
            parts += [st.H[o_held:o_held + E * m], t - sent]
            if self._ack_link is not None:
                parts.append(self._acked_links())
            if self.cfg.observe_ack_gap:
                # The senders' newest acknowledged values (link order), behind ``ack_gap``.
                parts.append(self._acked_value.reshape(-1, self.B))
        if self.cfg.observe_comm_cost:
            parts.append(self.comm_cost[None, :])
        out = np.concatenate(parts, axis=0).T
        bound = self.cfg.divergence_bound
        return np.clip(out, -bound, bound).astype(np.float32)

    def error_bound(self, b: int = 0) -> float:
        """A-posteriori bound (19) for copy ``b``, with the largest |y| of the episode so far as
        rho_y and the largest |y_s| bounding |f_i|; inf where (17) fails or the uncertainty has
        no Lipschitz constant. Recomputed only when those maxima grow."""
        key = (float(self._rho[b]), float(self._ys_max[b]))
        cached = self._bound_key[b]
        if cached is not None and cached[0] == key:
            return cached[1]
        rho, ys = key
        net = self.network
        lip = net.lipschitz(rho)
        if not math.isfinite(lip) or self._l1 * (lip + self._L_norm) >= 1.0:
            value = math.inf
        else:
            f_max = self._f_lin * ys + self._f_const
            b_delta = net.uncertainty.bias_bound()
            value = float(self._l1 * (rho * lip + rho * self._L_norm + f_max + b_delta))
        self._bound_key[b] = (key, value)
        return value
