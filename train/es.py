"""``python -m train.es``: a learned trigger found by evolution strategies on the batched core.

The policy is an MLP shared by every agent that reads only the agent's own observation
(decentralized execution) and sets its threshold for the next decision period:

    log eps_i = log base_i(obs_i) + scale * tanh(MLP(normalised obs_i))

where ``base`` is an analytic threshold-mode rule (``--base``, a policy name: the policy starts
exactly at it, since the MLP's output weights start at 0) or, without a base, the geometric
middle of ``[eps_min, eps_max]``. The MLP is deterministic, so the objective optimised is the
one reported: the mean episode return at the env's reward weights.

With ``--native`` the env runs the base rule itself (broadcast mode, its threshold checked at
every substep) and the MLP's factor ``exp(scale * tanh(MLP))`` multiplies that rule's threshold
level per agent until the next decision (``agents.torch_policy.NativeResidual``; a ``priced:``
base of one family, ``train.priced_base --native``, is interpolated at each copy's price). A
``priced:`` base whose anchors change trigger kind with the price (``--native-family combined
--native-family dynamic``, ``agents.torch_policy.KindBands``) runs one core per kind: each takes
its band's share of every generation's episodes and draws their prices in its band, so that the
prices stay log-uniform over ``comm_cost=(lo, hi)``.

The search is OpenAI-ES (Salimans et al. 2017) with antithetic pairs, centred ranks and Adam:
each generation draws ``--population`` perturbations of the weights, runs every one of them on
the same ``--episodes`` training episodes (common random numbers: the copies of one batched core,
point-major, as ``train.tune`` runs analytic points), and fresh episodes each generation, so the
ranking is paired and the search cannot overfit one set of episodes. Every ``--eval-every``
generations the current weights are scored on validation episodes (training seeds, never the
held-out ones) and the best are kept. The result is a ``policy.pt`` that ``train.evaluate
mappo:RUN`` reads (``agents.torch_policy``).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import itertools
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agents.base import Policy
from agents.baselines import unacked_after, with_force
from agents.torch_policy import CLIP_OBS, FORMAT, forced, log_columns, log_features
from train.files import atomic_write, atomic_write_text

__all__ = ["ESConfig", "main", "train"]

#: First seed of the ES training episodes (each generation takes the next ``episodes``).
ES_SEED = 600_000
#: Validation episodes: training seeds, disjoint from the generations' ones.
VALIDATION_SEED = 900_000


@dataclass
class ESConfig:
    """Search settings (every field is a ``--flag``)."""

    generations: int = 100
    population: int = 32  # perturbations per generation (antithetic pairs: an even number)
    episodes: int = 24  # training episodes per perturbation (the same for all of a generation)
    sigma: float = 0.05  # perturbation scale of the weights
    learning_rate: float = 0.03
    hidden: list[int] = field(default_factory=lambda: [16])
    base: str | None = None  # a threshold-mode analytic rule the MLP corrects
    #: the env runs ``base`` natively and the MLP scales its threshold level per decision
    #: (``agents.torch_policy.NativeResidual``) instead of setting a held threshold
    native: bool = False
    scale: float = 1.0  # largest change of log eps the MLP can make
    fitness: str = "return"  # "return" (mean episode return) or "episode-rank"
    #: episodes per core of a base of several kinds (KindBands): "log" (by the band's share of
    #: log price: log-uniform over the range) or "equal" (the same number in each band)
    band_shares: str = "log"
    #: the validation score under episode-rank: "mean" (the mean relative gain over the start)
    #: or "worst-band" (that of the band, KindBands, where it is lowest)
    validation: str = "mean"
    oracle: str = ""  # diagnostic: "own" or "full" also read errors from the global state
    #: threshold_force mode: a broadcast is forced where the latest value is unacknowledged
    #: this many seconds after it was sent (the re-sending rule at decision instants), unless
    #: the MLP's second output overrules it (None: threshold mode, no force).
    force_timeout: float | None = None
    #: With ``force_timeout``: the base forces only where the agent's output is at least this
    #: far (inf-norm) from the newest value the silent neighbour acknowledged (the gated rule,
    #: ``agents.baselines.GatedResend``; the env needs ``observe_ack_gap``). None: no gate.
    force_gap: float | None = None
    seed: int = 0
    scenario: str = "paper"
    comm_cost: float | None = None
    env_kwargs: dict = field(default_factory=dict)
    threads: int = 2
    eval_every: int = 10
    eval_episodes: int = 200
    run_dir: str = "runs/es"

    @property
    def mode(self) -> str:
        """The env's action mode: threshold, threshold_force with ``force_timeout``, broadcast
        (the base rule run natively) with ``native``."""
        if self.native:
            return "broadcast"
        return "threshold" if self.force_timeout is None else "threshold_force"

    def env(self) -> dict:
        """The env keywords of the search (scenario, env options, price)."""
        kw = {"scenario": self.scenario, **self.env_kwargs}
        if self.comm_cost is not None:
            kw["comm_cost"] = self.comm_cost
        return kw

    def core(self, copies: int, *, base=None, **kw):
        """A core of ``copies`` episodes in the search's mode (with the native base rule,
        ``base`` or the config's); ``kw`` overrides the env keywords."""
        from navenv.env_core import NCSCore

        env = {**self.env(), **kw}
        if self.native:
            env["trigger"] = (base or _native_base(self)).select_for(env).trigger
        return NCSCore(copies, autoreset=False, action_mode=self.mode, **env)


def _native_base(cfg: ESConfig):
    from agents.torch_policy import native_residual

    return native_residual(cfg.base, cfg.scale)


def _plan(cfg: ESConfig, base) -> list[tuple]:
    """``(base, env keywords, share of the episodes)`` per core of the search: one, or for a
    native base of several trigger kinds (``agents.torch_policy.KindBands``) trained over a
    price range, one per band that the range crosses, each drawing its prices in its part
    (so that the prices are log-uniform over the range, stratified by band)."""
    from agents.torch_policy import KindBands

    price = cfg.env().get("comm_cost")
    if not isinstance(base, KindBands) or np.ndim(price) == 0:
        return [(base, {}, 1.0)]
    parts = base.split(*price)
    return [(band, {"comm_cost": part}, share if cfg.band_shares == "log" else 1.0 / len(parts))
            for band, part, share in parts]  # fmt: skip


def _shares(total: int, shares) -> list[int]:
    """``total`` split by ``shares`` (largest remainders), at least 1 each."""
    raw = np.asarray(shares, dtype=np.float64) * total
    n = np.maximum(np.floor(raw).astype(int), 1)
    for j in np.argsort(n - raw)[: max(total - int(n.sum()), 0)]:
        n[j] += 1
    if n.sum() > total:
        raise ValueError(f"{total} episodes cannot cover {len(n)} price bands: give more")
    return [int(k) for k in n]


class _Cores:
    """The search's episodes on the cores of :func:`_plan`: each core takes its share of
    every list of seeds (the first share the first core's, and so on), ``per_seed`` copies
    per seed (point-major, as :func:`_returns`)."""

    def __init__(self, cfg: ESConfig, plan, per_seed: int, episodes: int, threads: int) -> None:
        self.counts = _shares(episodes, [share for *_, share in plan])
        self.parts = [(cfg.core(per_seed * k, threads=threads, base=b, **kw), b)
                      for (b, kw, _), k in zip(plan, self.counts, strict=True)]  # fmt: skip

    def returns(self, pop: _Population, seeds: list[int]) -> np.ndarray:
        """(P, len(seeds)) returns, each core on its share of ``seeds``."""
        out, i = [], 0
        for (core, base), k in zip(self.parts, self.counts, strict=True):
            out.append(_returns(core, pop.with_base(base), seeds[i:i + k]))
            i += k
        return np.concatenate(out, axis=1)


class MLP:
    """A tanh MLP with one set of weights per copy group (numpy), flat parameter vectors."""

    def __init__(self, sizes: list[int]) -> None:
        self.sizes = sizes
        self.shapes = []
        for a, b in itertools.pairwise(sizes):
            self.shapes += [(b, a), (b,)]
        self.n = int(sum(np.prod(s) for s in self.shapes))

    def init(self, rng) -> np.ndarray:
        """Hidden layers orthogonal with gain sqrt(2), the output layer 0 (output 0 at start)."""
        out = []
        for k, s in enumerate(self.shapes):
            if len(s) == 1 or k == len(self.shapes) - 2:
                out.append(np.zeros(int(np.prod(s))))
            else:
                q, _ = np.linalg.qr(rng.standard_normal((max(s), min(s))))
                w = (q if s[0] >= s[1] else q.T)[: s[0], : s[1]] * math.sqrt(2.0)
                out.append(w.ravel())
        return np.concatenate(out)

    def unpack(self, theta: np.ndarray) -> list[np.ndarray]:
        """theta (P, n) -> weight arrays with a leading P axis."""
        out, k = [], 0
        for s in self.shapes:
            size = int(np.prod(s))
            out.append(theta[:, k:k + size].reshape(theta.shape[0], *s))
            k += size
        return out

    def __call__(self, theta: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Outputs (P, M, out) for inputs x (P, M, D) with weights theta (P, n)."""
        ws = self.unpack(theta)
        h = x
        for layer in range(len(ws) // 2):
            W, b = ws[2 * layer], ws[2 * layer + 1]
            h = np.einsum("pmd,phd->pmh", h, W) + b[:, None, :]
            if layer < len(ws) // 2 - 1:
                h = np.tanh(h)
        return h


#: Scale of the oracle's error features (the nav-ideal errors of the paper scenario at 1-2
#: broadcasts / agent / s are a few hundredths).
ORACLE_SCALE = 0.05


def oracle_features(binding, state: np.ndarray, kind: str = "own") -> np.ndarray:
    """Features no agent can observe, read from the global state, over ``ORACLE_SCALE`` and
    clipped to [-CLIP_OBS, CLIP_OBS]: ``"own"`` (B, N, m + 1), each agent's signed nav-ideal
    error ``y_s - y_id`` and the network's largest ``||y_s - y_id||_inf`` (what the error
    metric takes); ``"full"`` (B, N, 2 N m + N), every agent's signed error and gap
    ``y_s - yhat`` and the agent's index one-hot (the whole network's information)."""
    N, m = binding.N, binding.m
    ys, own = binding.navigator_outputs(state)
    err = ys - binding.outputs(state, "x_id")[0]
    B = err.shape[0]
    if kind == "own":
        worst = np.abs(err).max(axis=(1, 2))[:, None, None] * np.ones((1, N, 1))
        f = np.concatenate([err, worst], axis=-1) / ORACLE_SCALE
    else:
        every = np.concatenate([err.reshape(B, N * m), (ys - own).reshape(B, N * m)], axis=-1)
        f = np.concatenate([np.broadcast_to(every[:, None] / ORACLE_SCALE, (B, N, 2 * N * m)),
                            np.broadcast_to(np.eye(N), (B, N, N))], axis=-1)  # fmt: skip
    return np.clip(f, -CLIP_OBS, CLIP_OBS)


def oracle_size(kind: str, N: int, m: int) -> int:
    """Number of oracle features per agent (0 without an oracle)."""
    return {"": 0, "own": m + 1, "full": 2 * N * m + N}[kind]


class _Population(Policy):
    """P weight vectors acting on P K copies (point-major), one per copy group."""

    name = "es-population"

    def __init__(self, mlp: MLP, theta: np.ndarray, mean, var, base, scale: float, mid: float,
                 logs=(), oracle: str = "", force_timeout: float | None = None,
                 force_gap: float | None = None):  # fmt: skip
        self.mlp, self.theta = mlp, theta
        self.mean, self.var, self.logs = mean, var, list(logs)
        self.base, self.scale, self.mid = base, scale, mid
        self.oracle = oracle
        self.needs_state = bool(oracle)
        self.force_timeout, self.force_gap = force_timeout, force_gap
        from agents.torch_policy import KindBands, NativeResidual

        self.native = isinstance(base, NativeResidual | KindBands)
        self.modes = (("broadcast",) if self.native else ("threshold",) if force_timeout is None
                      else ("threshold_force",))  # fmt: skip

    def bind(self, env):
        super().bind(env)
        if self.base is not None:
            self.base.bind(env)
        return self

    def with_base(self, base) -> _Population:
        """The same weights over another base rule (the band of another core, :class:`_Cores`)."""
        if base is self.base:
            return self
        out = copy.copy(self)
        out.base = base
        return out

    def _act(self, obs, state):
        b = self.binding
        B, N = obs.shape[:2]
        P = self.theta.shape[0]
        z = np.clip((log_features(obs, self.logs) - self.mean) / np.sqrt(self.var + 1e-8),
                    -CLIP_OBS, CLIP_OBS)  # fmt: skip
        if self.needs_state:
            z = np.concatenate([z, oracle_features(b, state, self.oracle)], axis=-1)
        out = self.mlp(self.theta, z.reshape(P, (B // P) * N, z.shape[-1])).reshape(B, N, -1)
        if self.native:
            return self.base.apply(np.tanh(out[..., 0]), obs)
        base = self.base.thresholds(obs) if self.base is not None else np.full((B, N), self.mid)
        eps = base * np.exp(self.scale * np.tanh(out[..., 0]))
        action = b.action_from_eps(np.clip(eps, b.eps_min, b.eps_max))
        if self.force_timeout is None:
            return action
        return with_force(action, forced(obs, b.layout, self.force_timeout, out[..., 1],
                                         self.force_gap))  # fmt: skip


def _outputs(cfg: ESConfig) -> int:
    # The log-threshold correction, and in threshold_force mode the force correction.
    return 1 if cfg.force_timeout is None else 2


def _returns(core, pop: _Population, seeds: list[int]) -> np.ndarray:
    from train.evaluate import run_episodes

    P = pop.theta.shape[0]
    per = run_episodes(pop, core, seeds * P)
    return per["return_mean"].reshape(P, len(seeds))


def _fitness(returns: np.ndarray, kind: str) -> np.ndarray:
    """Fitness (P,) of returns (P, K): the mean return, or (``"episode-rank"``) the mean over
    episodes of each perturbation's rank within the episode, so that every episode weighs the
    same (returns drawn at different prices differ in scale: a price-conditioned policy would
    otherwise be trained at the high prices only)."""
    if kind == "return":
        return returns.mean(axis=1)
    ranks = np.argsort(np.argsort(returns, axis=0, kind="stable"), axis=0, kind="stable")
    return ranks.mean(axis=1) / max(returns.shape[0] - 1, 1)


def _obs_stats(cfg: ESConfig, plan) -> tuple[np.ndarray, np.ndarray]:
    """Observation mean and variance under the base rule (or eps_mid) on 32 episodes (each
    core of ``plan``, :func:`_plan`, its share)."""
    obs_seen, seed = [], ES_SEED - 1000
    for (base, kw, _), k in zip(plan, _shares(32, [p[2] for p in plan]), strict=True):
        _record_obs(cfg, cfg.core(k, base=base, **kw), base, seed, obs_seen)
        seed += k
    x = np.concatenate(obs_seen)
    return x.mean(axis=0), x.var(axis=0)


def _record_obs(cfg: ESConfig, core, base, seed: int, obs_seen: list) -> None:
    from train.evaluate import run_episodes

    logs = log_columns(core.layout)

    class Recorder(Policy):
        modes = (cfg.mode,)

        def _act(self, obs, state):
            obs_seen.append(log_features(obs.reshape(-1, obs.shape[-1]), logs))
            b = self.binding
            if cfg.native:  # the env runs the base rule itself
                return np.zeros(obs.shape[:2], dtype=np.int64)
            if base is not None:
                a = b.action_from_eps(np.clip(base.thresholds(obs), b.eps_min, b.eps_max))
            else:
                a = np.zeros(obs.shape[:2], dtype=np.float32)
            if cfg.force_timeout is None:
                return a
            return with_force(a, unacked_after(obs, b.layout, cfg.force_timeout, cfg.force_gap))

    if base is not None and not cfg.native:
        base.bind(core)
    run_episodes(Recorder(), core, seed)


def _number_or_list(v):
    return float(v) if np.ndim(v) == 0 else [float(x) for x in np.ravel(v)]


def train(cfg: ESConfig, *, log=None) -> Path:
    """Run the search; returns the run folder (``policy.pt``, ``config.json``, ``log.json``)."""
    from agents.spec import make_policy
    from train.evaluate import EVAL_SEED

    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    if cfg.population % 2:
        raise ValueError("--population: an even number (antithetic pairs)")
    if cfg.oracle not in ("", "own", "full"):
        raise ValueError(f"--oracle: 'own' or 'full', got {cfg.oracle!r}")
    if cfg.fitness not in ("return", "episode-rank"):
        raise ValueError(f"--fitness: 'return' or 'episode-rank', got {cfg.fitness!r}")
    if cfg.band_shares not in ("log", "equal"):
        raise ValueError(f"--band-shares: 'log' or 'equal', got {cfg.band_shares!r}")
    if cfg.validation not in ("mean", "worst-band"):
        raise ValueError(f"--validation: 'mean' or 'worst-band', got {cfg.validation!r}")
    if cfg.native and (not cfg.base or cfg.force_timeout is not None or cfg.oracle):
        raise ValueError("--native: needs --base (the rule the env runs), and takes neither "
                         "--force-timeout nor --oracle")
    if cfg.force_gap is not None and cfg.force_timeout is None:
        raise ValueError("--force-gap: gates the re-sends of --force-timeout; give both")
    gated_base = bool(cfg.base) and cfg.base.split(":")[0].strip().lower() == "gated"
    if (cfg.force_gap is not None or gated_base) and not cfg.env_kwargs.get("observe_ack_gap"):
        raise ValueError("--force-gap and a gated base read the ack_gap field: add "
                         "\"observe_ack_gap\": true (and \"observe_acks\": true) to --env-kwargs")
    if gated_base and not cfg.native:
        # The gated rule as the base: its threshold and its re-sends (one value per agent
        # where its parameters are per degree class).
        if cfg.force_timeout is not None or cfg.force_gap is not None:
            raise ValueError("--base gated:...: the gated rule brings its own re-sends; leave "
                             "out --force-timeout and --force-gap")
        gated = make_policy(cfg.base.split("@")[0])
        cfg = dataclasses.replace(cfg, force_timeout=_number_or_list(gated.timeout),
                                  force_gap=_number_or_list(gated.eps_r))
    run = Path(cfg.run_dir)
    run.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(cfg.seed)

    def make_base():
        if cfg.native:
            return _native_base(cfg)
        return make_policy(cfg.base.split("@")[0]) if cfg.base else None

    base = make_base()
    plan = _plan(cfg, base)
    probe = cfg.core(1, base=plan[0][0], **plan[0][1])
    D = probe.obs_dim
    logs = log_columns(probe.layout)
    mid = math.sqrt(probe.cfg.eps_min * probe.cfg.eps_max)
    mlp = MLP([D + oracle_size(cfg.oracle, probe.N, probe.m), *cfg.hidden, _outputs(cfg)])
    theta = mlp.init(rng)
    mean, var = _obs_stats(cfg, plan)
    P, K = cfg.population, cfg.episodes
    cores = _Cores(cfg, plan, P, K, cfg.threads)
    if len(plan) > 1:
        bands = ", ".join(f"{kw['comm_cost'][0]:.4g}-{kw['comm_cost'][1]:.4g} "
                          f"({type(b.trigger).__name__})" for b, kw, _ in plan)  # fmt: skip
        log(f"es: one core per trigger kind of the base, prices {bands}: {cores.counts} of "
            f"the {K} episodes of each perturbation")
    vbase = make_base()
    vcores = _Cores(cfg, _plan(cfg, vbase), 1, cfg.eval_episodes, cfg.threads)

    vseeds = list(range(VALIDATION_SEED, VALIDATION_SEED + cfg.eval_episodes))
    start = []  # the starting policy's validation returns, per episode

    def validate(th) -> float:
        """The mean validation return, or under ``episode-rank`` the mean relative gain over
        the starting policy per episode (every price weighs the same here too)."""
        pop = _Population(mlp, th[None], mean, var, vbase, cfg.scale, mid, logs, cfg.oracle,
                          cfg.force_timeout, cfg.force_gap)  # fmt: skip
        ret = vcores.returns(pop, vseeds)[0]
        if cfg.fitness == "return":
            return float(ret.mean())
        if not start:
            start.append(ret)
        gain = (ret - start[0]) / np.abs(start[0])
        if cfg.validation == "worst-band":
            ends = np.cumsum([0, *vcores.counts])
            return float(min(gain[a:b].mean() for a, b in itertools.pairwise(ends)))
        return float(gain.mean())

    m_adam, v_adam = np.zeros(mlp.n), np.zeros(mlp.n)
    history = []
    best = (validate(theta), theta.copy(), 0)
    score = "return" if cfg.fitness == "return" else "gain over the start"
    log(f"es: {mlp.n} weights; generation 0 validation {score} {best[0]:.4f}")
    t0 = time.perf_counter()
    for g in range(1, cfg.generations + 1):
        half = rng.standard_normal((P // 2, mlp.n))
        noise = np.concatenate([half, -half])
        seeds = list(range(ES_SEED + (g - 1) * K, ES_SEED + g * K))
        if seeds[-1] >= VALIDATION_SEED:
            raise ValueError("too many generations for the training seed range")
        pop = _Population(mlp, theta[None] + cfg.sigma * noise, mean, var, base, cfg.scale, mid,
                          logs, cfg.oracle, cfg.force_timeout, cfg.force_gap)  # fmt: skip
        rets = cores.returns(pop, seeds)  # (P, K): the same episodes for all
        fit = _fitness(rets, cfg.fitness)
        ret = rets.mean(axis=1)
        ranks = np.empty(P)
        ranks[np.argsort(fit)] = np.arange(P)
        shaped = ranks / (P - 1) - 0.5
        grad = (shaped @ noise) / (P * cfg.sigma)
        # Adam ascent on the shaped gradient.
        m_adam = 0.9 * m_adam + 0.1 * grad
        v_adam = 0.999 * v_adam + 0.001 * grad**2
        step = cfg.learning_rate * (m_adam / (1 - 0.9**g)) / (np.sqrt(v_adam / (1 - 0.999**g))
                                                             + 1e-8)  # fmt: skip
        theta = theta + step
        row = {"generation": g, "fitness_mean": float(ret.mean()), "fitness_max":
               float(ret.max()), "seconds": time.perf_counter() - t0}  # fmt: skip
        if g % cfg.eval_every == 0 or g == cfg.generations:
            row["validation"] = validate(theta)
            if row["validation"] > best[0]:
                best = (row["validation"], theta.copy(), g)
                # Saved at once: an interrupted run keeps its best policy.
                _save(run, cfg, mlp, theta, mean, var, D, logs)
            log(f"es: generation {g}/{cfg.generations}: population return {ret.mean():.4f} "
                f"(best {ret.max():.4f}); validation {row['validation']:.4f} (best "
                f"{best[0]:.4f} at {best[2]}); {row['seconds']:.0f} s")  # fmt: skip
        history.append(row)
    total = time.perf_counter() - t0
    steps = cfg.generations * P * K * probe.cfg.max_cycles * probe.N
    _save(run, cfg, mlp, best[1], mean, var, D, logs)
    if cfg.oracle:
        _judge_oracle(run, cfg, _Population(mlp, best[1][None], mean, var, vbase, cfg.scale, mid,
                                            logs, cfg.oracle), log)  # fmt: skip
    atomic_write_text(run / "log.json", json.dumps({
        "history": history, "best_generation": best[2], "best_validation": best[0],
        "seconds": total, "agent_steps": steps, "agent_steps_per_s": steps / total,
        "heldout_seed_untouched": EVAL_SEED}, indent=1))  # fmt: skip
    log(f"es: {steps:,d} agent-steps in {total:.0f} s ({steps / total:,.0f} agent-steps/s); "
        f"best validation {score} {best[0]:.4f} (generation {best[2]}); "
        f"{run / ('oracle.npz' if cfg.oracle else 'policy.pt')}")
    return run


def _judge_oracle(run: Path, cfg: ESConfig, pop: _Population, log) -> None:
    """An oracle run's policy against the tuned envelope on the held-out episodes (it cannot be
    saved as a loadable policy: no env observes its inputs), into ``oracle_eval.json``."""
    from train.evaluate import EVAL_SEED, compare_with_front

    pop.name = "es-oracle"
    res, _ = compare_with_front([pop], cfg.eval_episodes, EVAL_SEED, threads=cfg.threads,
                                **cfg.env())  # fmt: skip
    r = res[pop.name]
    out = {k: r[k] for k in ("broadcast_rate", "nav_ideal_error_mean", "return_mean")}
    out["envelope_difference"] = r["envelope_difference"]
    atomic_write_text(run / "oracle_eval.json", json.dumps(out, indent=1, default=float))
    log(f"es: oracle policy on {cfg.eval_episodes} held-out episodes: "
        f"{json.dumps(out, default=float)}")


def _save(run: Path, cfg: ESConfig, mlp: MLP, theta: np.ndarray, mean, var, D: int,
          logs) -> None:  # fmt: skip
    """The weights as an ``agents.torch_policy`` file (the same network in torch); an oracle
    run's weights go to ``oracle.npz`` instead."""
    atomic_write_text(run / "config.json", json.dumps(dataclasses.asdict(cfg), indent=1))
    if cfg.oracle:
        np.savez(run / "oracle.npz", theta=theta, mean=mean, var=var)
        return
    import io

    import torch

    from agents.torch_policy import build_actor

    actor = build_actor(D, cfg.hidden, _outputs(cfg))
    ws = mlp.unpack(theta[None])
    linears = [m for m in actor if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for k, lin in enumerate(linears):
            lin.weight.copy_(torch.from_numpy(ws[2 * k][0]))
            lin.bias.copy_(torch.from_numpy(ws[2 * k + 1][0]))
    ckpt = {
        "format": FORMAT, "kind": "es", "obs_dim": D, "hidden": list(cfg.hidden),
        "action_mode": cfg.mode, "actor": actor.state_dict(), "obs_mean": mean,
        "obs_var": var, "log_columns": list(logs), "log_std": -20.0, "squash": True,
        "residual": {"base": cfg.base, "scale": cfg.scale} if cfg.base and not cfg.native
        else None,
        "native_residual": {"base": cfg.base, "scale": cfg.scale} if cfg.native else None,
        "midpoint_scale": None if cfg.base else cfg.scale,
        "force": None if cfg.force_timeout is None else {"timeout": cfg.force_timeout,
                                                         "gap": cfg.force_gap},
        "config": dataclasses.asdict(cfg),
    }  # fmt: skip
    buf = io.BytesIO()
    torch.save(ckpt, buf)
    atomic_write(run / "policy.pt", lambda fh: fh.write(buf.getvalue()))


_HELP = {
    "generations": "ES updates",
    "population": "perturbations per generation (antithetic pairs: an even number)",
    "episodes": "training episodes per perturbation (the same for the whole generation)",
    "sigma": "perturbation scale of the weights",
    "learning_rate": "Adam step on the weights",
    "hidden": "hidden layer widths of the MLP",
    "base": "threshold-mode analytic rule the MLP corrects, e.g. decaying:0.014,0.33,0.57 "
            "(none: the MLP sets log eps itself); a gated:... rule brings its re-sends too "
            "(threshold_force mode, as --force-timeout and --force-gap)",
    "native": "run --base natively (the env checks its threshold at every substep, as the "
              "tuned front's @native points) and let the MLP scale its threshold level per "
              "agent and decision, instead of setting a threshold held between decisions",
    "scale": "largest change of log eps the MLP can make",
    "fitness": "what a perturbation is ranked by: 'return' (the mean episode return) or "
               "'episode-rank' (its mean rank over the episodes: every episode weighs the same, "
               "for a price-conditioned policy trained with comm_cost=(lo, hi))",
    "band_shares": "with a --native base of several trigger kinds over a price range: each "
                   "kind's core takes episodes by its band's share of log price ('log': "
                   "log-uniform prices) or 'equal' numbers",
    "validation": "under --fitness episode-rank, what picks the best weights: 'mean' (the "
                  "mean relative gain over the start on the validation episodes) or "
                  "'worst-band' (the lowest band's, with a base of several trigger kinds)",
    "oracle": "diagnostic, not a deployable policy: the MLP also reads, from the global state, "
              "'own': the agent's signed nav-ideal error and the network's largest one; 'full': "
              "every agent's error and gap (is the information an agent lacks what limits "
              "it?); judged on held-out episodes at the end, into oracle_eval.json",
    "force_timeout": "threshold_force mode (a channel with acks, observe_acks): force a "
                     "broadcast where the latest value is unacknowledged this many seconds "
                     "after it was sent, unless the MLP's second output overrules it",
    "force_gap": "with --force-timeout: force only where the agent's output is at least this "
                 "far from the newest value the neighbour acknowledged (the gated rule, "
                 "gated:...; env_kwargs observe_ack_gap)",
    "seed": "seed of the weights and perturbations",
    "scenario": "scenario name",
    "comm_cost": "price of a broadcast (env default)",
    "env_kwargs": "further env keywords as JSON, e.g. '{\"observe_age\": true}'",
    "threads": "torch threads",
    "eval_every": "generations between validations (on training seeds)",
    "eval_episodes": "validation episodes",
    "run_dir": "output directory (policy.pt, config.json, log.json)",
}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m train.es", description=__doc__.split("\n\n")[0])
    for f in dataclasses.fields(ESConfig):
        flag = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        kw = {"default": default, "help": f"{_HELP[f.name]} ({default})"}
        if f.name == "hidden":
            ap.add_argument(flag, type=int, nargs="+", **kw)
        elif f.name == "oracle":
            ap.add_argument(flag, choices=("", "own", "full"), default="", help=_HELP[f.name])
        elif f.type in (bool, "bool"):
            ap.add_argument(flag, action="store_true", help=_HELP[f.name])
        elif f.name == "env_kwargs":
            ap.add_argument(flag, type=json.loads, metavar="JSON", **kw)
        else:
            t = str(f.type)
            kind = int if t.startswith("int") else float if t.startswith("float") else str
            ap.add_argument(flag, type=kind, **kw)
    return ap


def main(argv=None) -> Path:
    """The command line: run the search; returns the run folder."""
    return train(ESConfig(**vars(build_parser().parse_args(argv))))


if __name__ == "__main__":
    from navenv._warmup import command

    command(("batch",))  # the compile notice and a cold cache's compile side by side
    main()
