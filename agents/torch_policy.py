"""A policy trained by ``train.mappo`` or ``train.es`` (an actor shared by every agent).

``TorchPolicy.load(path)`` reads the ``.pt`` file the trainer writes (``policy.pt``): the
actor's weights, the observation normaliser's statistics (frozen) and the action mode. The actor
maps one agent's own observation to that agent's action, so execution is decentralized; the
mean action is used (deterministic) unless ``deterministic=False``.

The network is defined here, once, and the trainer builds the same module.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np

from agents.base import Binding, NativeBase, Policy, PolicyModeError, core_of
from navenv.errors import InvalidArgumentError

__all__ = ["FORMAT", "LEVEL_PARAMS", "KindBands", "NativeResidual", "Residual", "TorchPolicy",
           "build_actor", "forced", "native_residual", "normalise"]

FORMAT = 1
#: What the errors call a policy file of this module.
WHO = "torch policy (a train.es or train.mappo run)"
#: Normalised observations are clipped to this magnitude (as SB3's VecNormalize does).
CLIP_OBS = 10.0


def build_actor(obs_dim: int, hidden, out_dim: int = 1, out_gain: float = 0.01):
    """An MLP with tanh activations (the actor: its output is the action's mean, or the logits
    in broadcast mode; the critic too), orthogonally initialised as in CleanRL and SB3: hidden
    layers with gain sqrt(2), the output with ``out_gain`` (small for the actor, so that it
    starts near action 0)."""
    import math

    import torch.nn as nn

    layers, width = [], obs_dim
    for h in hidden:
        lin = nn.Linear(width, h)
        nn.init.orthogonal_(lin.weight, math.sqrt(2.0))
        nn.init.zeros_(lin.bias)
        layers += [lin, nn.Tanh()]
        width = h
    out = nn.Linear(width, out_dim)
    nn.init.orthogonal_(out.weight, out_gain)
    nn.init.zeros_(out.bias)
    layers.append(out)
    return nn.Sequential(*layers)


class Residual:
    """A residual threshold: ``eps = base(obs) * exp(scale * a)``, the base an analytic
    threshold-mode rule (a policy name), so that action 0 is the base rule itself."""

    def __init__(self, base: str, scale: float) -> None:
        from agents.spec import make_policy

        self.name = base
        self.scale = float(scale)
        self.policy = make_policy(base.split("@")[0])
        if not {"threshold", "threshold_force"} & set(self.policy.modes):
            raise InvalidArgumentError(f"residual base {base!r}: needs a threshold-mode rule")

    def bind(self, env) -> None:
        """Bind the base rule to ``env``."""
        self.policy.bind(env)

    def env_action(self, obs: np.ndarray, a: np.ndarray) -> np.ndarray:
        """The env's threshold action (B, N) for raw actions ``a`` (B, N)."""
        b = self.policy.binding
        eps = self.policy.thresholds(obs) * np.exp(self.scale * np.asarray(a, dtype=np.float64))
        return b.action_from_eps(np.clip(eps, b.eps_min, b.eps_max))


#: The parameters of each family that set its threshold's level, with their power: multiplying
#: them by ``f ** power`` multiplies the gap at which it fires by ``f`` (for a gap threshold,
#: ``eps_i(t)`` by ``f`` at every instant; the others, ``alpha``, ``theta``, ..., shape it in
#: time). ``Event`` has the one column of its firing level. ``Dynamic``'s static condition
#: ``sigma q / 4 + d c0^2 - d ||e||^2`` is then ``f^2 (sigma q / 4 + d c0^2) - d ||e||^2``; its
#: internal variable keeps its course (``set_trigger_params(..., keep_state=True)``).
LEVEL_PARAMS = {"Event": {"level": 1}, "DecayingEvent": {"c0": 1, "c1": 1},
                "StateEvent": {"eps0": 1, "sigma": 1}, "Combined": {"c0": 1, "c1": 1, "sigma": 1},
                "Dynamic": {"c0": 1, "sigma": 2}}


class NativeResidual:
    """A residual on a rule the env runs natively: ``base`` (an analytic gap-threshold rule's
    policy name) checks its threshold at every substep in broadcast mode, and at each decision
    instant each agent's threshold level is multiplied by ``exp(scale * a)`` until the next one
    (the level parameters :data:`LEVEL_PARAMS`, per copy and agent, through
    ``NCSCore.set_trigger_params``). Action 0 is the base rule itself, to the last bit.

    Unlike :class:`Residual`, whose threshold is held between decisions, the threshold keeps
    the base rule's own course between them (its decay in time, its state term as held values
    change): the tuned envelope is made of such native points at most rates.

    ``base`` may be a ``priced:`` rule (``agents.priced``) whose anchors are all of one family:
    each copy then runs the anchors' parameters interpolated at the price it observes (in log
    price, geometrically where both anchors' values are positive, else linearly), so that
    one policy starts from the native rule best at each price (``train.priced_base
    --native``)."""

    def __init__(self, base: str, scale: float) -> None:
        from agents.priced import PricedRule
        from agents.spec import make_policy

        self.name = base
        self.scale = float(scale)
        pol = make_policy(base.split("@")[0])
        self.priced = pol if isinstance(pol, PricedRule) else None
        if self.priced is None and not hasattr(pol, "trigger"):
            raise InvalidArgumentError(f"native residual base {base[:80]!r}: not an analytic rule")
        rules = [r.trigger for r in pol.rules] if self.priced else [pol.trigger]
        kinds = sorted({type(t).__name__ for t in rules})
        if len(kinds) != 1 or kinds[0] not in LEVEL_PARAMS:
            raise InvalidArgumentError(
                f"native residual base {base[:80]!r}: needs an event, decaying, state, "
                f"combined or dynamic rule (a priced one with every anchor of one of them), "
                f"whose threshold level a factor scales (got {', '.join(kinds)})"
            )
        self.anchors = rules
        self.trigger = rules[0]
        self.level = LEVEL_PARAMS[kinds[0]]
        self.core = None

    def bind(self, env) -> None:
        """Bind to ``env``, whose base trigger must be this rule (``env_kwargs()``)."""
        core = core_of(env)
        base = core.cfg.trigger
        if core.cfg.action_mode != "broadcast" or base is None or not self.trigger.same_as(
                base, core.N):
            raise PolicyModeError(
                f"native residual on {self.name[:80]!r}: the env must run it natively; make "
                "it with action_mode='broadcast', trigger=<that rule> (env_kwargs())"
            )
        if self.priced is not None:
            self.priced._check_binding(Binding.from_core(core))
        names = getattr(self.trigger, "PARAMS", None) or ("level",)
        self.rows = np.stack([t.user_params(core.N) for t in self.anchors])
        self.power = np.array([float(self.level.get(k, 0)) for k in names])
        self.layout = core.layout
        self.core = core

    def env_kwargs(self, env_kwargs=None) -> dict:
        """The env settings under which the base rule runs natively (``env_kwargs``, the rest
        of the env's settings, matter only to :class:`KindBands`)."""
        return {"action_mode": "broadcast", "trigger": self.trigger}

    def select(self, env) -> NativeResidual:
        """The residual that acts in ``env``: this one (:class:`KindBands` picks a band)."""
        return self

    def select_for(self, env_kwargs) -> NativeResidual:
        """The residual that acts in an env made with ``env_kwargs``: this one."""
        return self

    def base_rows(self, obs: np.ndarray) -> np.ndarray:
        """The base rule's parameters (1 or B, N, k) for observations ``obs`` (B, N, D): a
        ``priced:`` base's at each copy's observed price."""
        rows = self.rows
        if self.priced is None:
            return rows
        price = np.asarray(obs[..., self.layout["comm_cost"]][..., 0], dtype=np.float64)
        k, w = self.priced.weights(price)
        agent = np.arange(rows.shape[1])
        lo, hi = rows[k, agent], rows[np.minimum(k + 1, len(rows) - 1), agent]
        w = w[..., None]
        pos = (lo > 0.0) & (hi > 0.0)
        geo = np.exp((1.0 - w) * np.log(np.where(pos, lo, 1.0))
                     + w * np.log(np.where(pos, hi, 1.0)))  # fmt: skip
        mid = np.where(pos, geo, (1.0 - w) * lo + w * hi)
        return np.where(w == 0.0, lo, np.where(w == 1.0, hi, mid))  # an anchor's own, exactly

    def apply(self, a: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Scale every copy's and agent's level by ``exp(scale * a)`` (``a`` (B, N)) for the
        next decision period; returns broadcast mode's actions (B, N): all 0 (no broadcast is
        forced)."""
        rows = self.base_rows(obs)
        f = np.exp(self.scale * np.asarray(a, dtype=np.float64))[..., None]
        # The internal state runs on between decisions; at an episode's first decision it starts
        # from these parameters (a priced base's eta0 at the copy's price), not from those the
        # core's previous episode ended with.
        started = obs[:, 0, self.layout["time"]][:, 0] > 0.0
        self.core.set_trigger_params(rows * f ** self.power, keep_state=started)
        return np.zeros(np.shape(a), dtype=np.int64)


def native_residual(base: str, scale: float):
    """:class:`NativeResidual` on ``base``, or :class:`KindBands` when ``base`` is a ``priced:``
    rule whose anchors are of more than one trigger kind."""
    from agents.priced import PricedRule
    from agents.spec import make_policy

    pol = make_policy(base.split("@")[0])
    if isinstance(pol, PricedRule) and len({type(r.trigger) for r in pol.rules}) > 1:
        return KindBands(pol, scale)
    return NativeResidual(base, scale)


class KindBands:
    """A native residual whose ``priced:`` base changes trigger kind with the price, for
    example Yi et al.'s dynamic rule at high prices and ``combined`` at low ones (the tuned
    envelope's own shapes: no one native family is on it at every rate).

    A core runs one trigger kind, so the anchors are split into *bands*, runs of adjacent
    anchors of one kind, each a :class:`NativeResidual` of its own. A band reaches from the
    geometric mean of its first anchor's price and the previous band's last one to the same
    point at its other end. An env runs one band: its price, or its whole price range
    ``comm_cost=(lo, hi)``, must lie in one (``train.es`` runs one core per band, each
    drawing its copies' prices in that band, :meth:`split`). Inside a band its anchors are
    interpolated as :class:`NativeResidual` does; beyond its outermost anchors it holds them.
    """

    def __init__(self, priced, scale: float) -> None:
        from agents.priced import PricedRule

        self.name, self.scale = priced.name, float(scale)
        runs = []
        for c, r in zip(priced.prices, priced.rules, strict=True):
            if runs and type(runs[-1][1][-1].trigger) is type(r.trigger):
                runs[-1][0].append(c)
                runs[-1][1].append(r)
            else:
                runs.append(([c], [r]))
        self.bands = [NativeResidual(PricedRule(cs, rs).name, scale) for cs, rs in runs]
        self.edges = np.array([math.sqrt(a[0][-1] * b[0][0]) for a, b in itertools.pairwise(runs)])
        self.active = self.bands[0]

    @property
    def trigger(self):
        """The base trigger of the band last selected (the first before any)."""
        return self.active.trigger

    def band_of(self, price: float) -> int:
        """The index of the band that holds ``price``."""
        return int(np.searchsorted(self.edges, float(price), side="right"))

    def _band_for(self, lo: float, hi: float) -> NativeResidual:
        j = self.band_of(lo)
        if self.band_of(hi) != j and not math.isclose(hi, self.edges[j]):
            shown = f"{lo:.6g}" if lo == hi else f"({lo:.6g}, {hi:.6g})"
            raise InvalidArgumentError(
                f"native residual {self.name[:60]!r}...: its base runs a different trigger "
                f"kind on each side of the prices {', '.join(f'{e:.6g}' for e in self.edges)}, "
                f"and one env runs one kind; give comm_cost within one band, not {shown} "
                "(train.es runs one core per band)"
            )
        return self.bands[j]

    def select_for(self, env_kwargs) -> NativeResidual:
        """The band of ``env_kwargs["comm_cost"]`` (a price or a pair (lo, hi); the env's
        default price without it)."""
        from navenv.env_core import DEFAULT_COMM_COST

        c = np.atleast_1d(np.asarray((env_kwargs or {}).get("comm_cost", DEFAULT_COMM_COST),
                                     dtype=np.float64))  # fmt: skip
        return self._band_for(float(c[0]), float(c[-1]))

    def env_kwargs(self, env_kwargs=None) -> dict:
        """The settings under which the band of ``env_kwargs``' price runs natively."""
        return self.select_for(env_kwargs).env_kwargs()

    def select(self, env) -> NativeResidual:
        """Make the band of ``env``'s price (or price range) the active one; returns it."""
        cfg = core_of(env).cfg
        lo, hi = cfg.comm_cost_range or (cfg.comm_cost, cfg.comm_cost)
        self.active = self._band_for(lo, hi)
        return self.active

    def bind(self, env) -> None:
        """Bind the band of ``env``'s price to ``env``."""
        self.select(env).bind(env)

    def apply(self, a: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """:meth:`NativeResidual.apply` of the band bound last."""
        return self.active.apply(a, obs)

    def split(self, lo: float, hi: float) -> list[tuple[NativeResidual, tuple, float]]:
        """The bands that the prices ``[lo, hi]`` cross: ``(band, (lo_j, hi_j), share)``, the
        part of the range in the band and its share of ``log(hi / lo)``. Prices drawn
        log-uniformly in each part, each part's share of the episodes, are drawn
        log-uniformly in ``[lo, hi]`` (stratified)."""
        bounds = np.concatenate([[0.0], self.edges, [math.inf]])
        out = []
        for j, band in enumerate(self.bands):
            a, b = max(lo, bounds[j]), min(hi, bounds[j + 1])
            if b > a:
                out.append((band, (a, b), math.log(b / a) / math.log(hi / lo)))
        return out


#: How far the learned force correction can move the base decision (+-1): past it, the
#: correction overrules the re-sending rule.
FORCE_SCALE = 2.0


def _number_or_array(v):
    return float(v) if np.ndim(v) == 0 else np.asarray(v, dtype=np.float64)


def forced(obs: np.ndarray, layout, timeout: float, a: np.ndarray,
           min_gap: float | None = None) -> np.ndarray:
    """(B, N) bool: the re-sending rule's decision at the decision instant
    (``agents.baselines.unacked_after``, gated by ``min_gap`` when given) as +-1, plus
    ``FORCE_SCALE * tanh(a)``, above 0. With ``a = 0`` it is the rule itself."""
    from agents.baselines import unacked_after

    base = np.where(unacked_after(obs, layout, timeout, min_gap), 1.0, -1.0)
    return base + FORCE_SCALE * np.tanh(a) > 0.0


def load_policy_file(path, who: str) -> dict:
    """The checkpoint at ``path`` (a ``policy.pt``, or the run folder holding one); ``who``
    names the policy kind in the error for a missing file."""
    import torch

    p = Path(path).expanduser()
    if p.is_dir():
        p = p / "policy.pt"
    if not p.is_file():
        raise InvalidArgumentError(f"{who}: no policy file at {str(path)!r}")
    return torch.load(p, map_location="cpu", weights_only=False)


def log_features(x: np.ndarray, log_columns=()) -> np.ndarray:
    """``x`` as float64 with the ``log_columns`` (last axis) replaced by their logarithm: a
    price drawn log-uniformly over decades (``comm_cost=(lo, hi)``) is spread evenly by its log,
    while a standardised raw price crowds the low decade into a small fraction of its range."""
    x = np.asarray(x, dtype=np.float64)
    if len(log_columns):
        x = x.copy()
        x[..., log_columns] = np.log(np.maximum(x[..., log_columns], 1e-12))
    return x


def log_columns(layout) -> list[int]:
    """The observation columns :func:`log_features` takes the log of: the ``comm_cost`` field."""
    return list(range(layout["comm_cost"].start, layout["comm_cost"].stop)) if (
        "comm_cost" in layout.names) else []  # fmt: skip


def normalise(x: np.ndarray, mean: np.ndarray, var: np.ndarray, log_columns=()) -> np.ndarray:
    """``(x - mean) / sqrt(var + 1e-8)`` clipped to ``CLIP_OBS`` (float32), after the log of
    ``log_columns`` (:func:`log_features`)."""
    z = (log_features(x, log_columns) - mean) / np.sqrt(var + 1e-8)
    return np.clip(z, -CLIP_OBS, CLIP_OBS).astype(np.float32)


class TorchPolicy(Policy):
    """A ``train.es`` or ``train.mappo`` actor acting for every agent (see the module
    docstring)."""

    family = "torch"
    params = ()

    def __init__(self, checkpoint: dict, *, deterministic: bool = True,
                 name: str = "torch") -> None:
        import torch

        if checkpoint.get("format") != FORMAT:
            raise InvalidArgumentError(
                f"{WHO}: policy file of format {checkpoint.get('format')!r}, expected {FORMAT}"
            )
        self.checkpoint = checkpoint
        self.obs_dim = int(checkpoint["obs_dim"])
        self.mode = checkpoint["action_mode"]
        self.modes = (self.mode,)
        self.preferred_mode = self.mode
        out = 1 if self.mode == "threshold" or checkpoint.get("native_residual") else 2
        force = checkpoint.get("force")
        # A number, or one per agent (a per-degree gated base); no gap: saved before the gate.
        self.force_timeout = None if force is None else _number_or_array(force["timeout"])
        gap = None if force is None else force.get("gap")
        self.force_gap = None if gap is None else _number_or_array(gap)
        self.actor = build_actor(self.obs_dim, checkpoint["hidden"], out)
        self.actor.load_state_dict(checkpoint["actor"])
        self.actor.eval()
        self.mean = np.asarray(checkpoint["obs_mean"], dtype=np.float64)
        self.var = np.asarray(checkpoint["obs_var"], dtype=np.float64)
        self.log_columns = [int(k) for k in checkpoint.get("log_columns", [])]
        self.log_std = float(checkpoint.get("log_std", -1.0))
        res = checkpoint.get("residual")
        self.residual = Residual(res["base"], res["scale"]) if res else None
        # The output through tanh (train.es), and without a residual base a log-scale threshold
        # around the middle of [eps_min, eps_max]: eps = mid * exp(midpoint_scale * a).
        self.squash = bool(checkpoint.get("squash", False))
        self.midpoint_scale = checkpoint.get("midpoint_scale")
        self.layout = list(checkpoint.get("layout", []))
        self.deterministic = bool(deterministic)
        self.name = name
        self._torch = torch
        self._rng = np.random.default_rng()

    @classmethod
    def load(cls, path, *, deterministic: bool = True) -> TorchPolicy:
        """Load the policy file at ``path`` (a ``policy.pt``, or the run folder holding it)."""

        ckpt = load_policy_file(path, WHO)
        kind = NativeResidualPolicy if ckpt.get("native_residual") else cls
        return kind(ckpt, deterministic=deterministic, name=f"mappo:{path}")

    def reset(self, seed=None) -> None:
        """Reseed the sampling of stochastic actions when ``seed`` is given (None keeps the
        stream)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    def bind(self, env):
        """Bind to ``env`` as :meth:`Policy.bind`, and the residual base rule too; returns
        ``self``."""
        super().bind(env)
        if self.residual is not None:
            self.residual.bind(env)
        return self

    def _check_binding(self, b: Binding) -> None:
        if b.layout.size != self.obs_dim:
            raise PolicyModeError(
                f"policy {self.name!r}: the actor observes {self.obs_dim} values, the env's "
                f"agent observation has {b.layout.size}; it was trained on another env "
                "configuration (observation options such as observe_comm_cost must match)"
            )
        if self.layout and self.layout != b.layout.names:
            raise PolicyModeError(
                f"policy {self.name!r}: trained on observation fields {self.layout}, the env "
                f"has {b.layout.names}"
            )

    def _forward(self, obs) -> np.ndarray:
        """The actor's outputs (B N, out) for observations (B, N, D)."""
        B, N, D = obs.shape
        x = normalise(obs.reshape(B * N, D), self.mean, self.var, self.log_columns)
        with self._torch.no_grad():
            return self.actor(self._torch.from_numpy(x)).numpy().astype(np.float64)

    def _act(self, obs, state):
        B, N, _ = obs.shape
        out = self._forward(obs)
        if self.mode == "broadcast":
            if self.deterministic:
                return (out[:, 1] > out[:, 0]).astype(np.int64).reshape(B, N)
            p1 = 1.0 / (1.0 + np.exp(out[:, 0] - out[:, 1]))
            return (self._rng.random(B * N) < p1).astype(np.int64).reshape(B, N)
        if self.mode == "threshold_force":
            from agents.baselines import with_force

            if self.residual is None or not self.squash:
                raise InvalidArgumentError(f"policy {self.name!r}: a threshold_force policy "
                                           "needs a residual base and squashed outputs")
            eps = self.residual.env_action(obs, np.tanh(out[:, 0]).reshape(B, N))
            push = forced(obs, self.binding.layout, self.force_timeout, out[:, 1].reshape(B, N),
                          self.force_gap)  # fmt: skip
            return with_force(eps, push)
        a = out[:, 0]
        if not self.deterministic:
            a = a + np.exp(self.log_std) * self._rng.standard_normal(a.shape)
        if self.squash:
            a = np.tanh(a)
        if self.residual is not None:
            return self.residual.env_action(obs, a.reshape(B, N))
        if self.midpoint_scale is not None:
            b = self.binding
            eps = math.sqrt(b.eps_min * b.eps_max) * np.exp(self.midpoint_scale * a)
            return b.action_from_eps(np.clip(eps, b.eps_min, b.eps_max)).reshape(B, N)
        return np.clip(a, -1.0, 1.0).astype(np.float32).reshape(B, N)


class NativeResidualPolicy(NativeBase, TorchPolicy):
    """A ``train.es --native`` policy: its actor scales the level of a rule that the env runs
    natively (:class:`NativeResidual`), per agent at each decision instant; it acts in
    ``native`` mode (``train.evaluate`` makes the env with ``native_env_kwargs()``)."""

    def __init__(self, checkpoint: dict, **kw) -> None:
        super().__init__(checkpoint, **kw)
        res = checkpoint["native_residual"]
        self.native_residual = native_residual(res["base"], res["scale"])
        self.base = self.native_residual.trigger
        self.modes = ("native",)
        self.preferred_mode = "native"

    def native_env_kwargs(self, env_kwargs=None) -> dict:
        """The env settings under which the base rule runs natively (for a base of several
        kinds, :class:`KindBands`, the band of ``env_kwargs``' price)."""
        return self.native_residual.env_kwargs(env_kwargs)

    def bind(self, env):
        """Bind to ``env``, which runs the base rule natively; returns ``self``."""
        self.base = self.native_residual.select(env).trigger
        Policy.bind(self, env)
        self.native_residual.bind(env)
        return self

    def _act(self, obs, state):
        B, N, _ = obs.shape
        a = np.tanh(self._forward(obs)[:, 0]).reshape(B, N)
        return self.native_residual.apply(a, obs)
