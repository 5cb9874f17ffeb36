"""``python -m train.mappo``: PPO with a centralized critic (MAPPO) on the batched core.

One file, in CleanRL's manner: the rollout steps ``NCSCore`` (B copies of the network in one
call, auto-reset), the actor is one MLP shared by every agent that reads only the agent's own
observation (decentralized execution), and the critic reads the privileged global state
``NCSCore.state_array()`` of the copy (centralized training): with the team reward, one value
per copy. Time to go is part of the observation and the state, so the horizon is a terminal
state (no bootstrap past it); ``gamma = 1`` is the episode's undiscounted return.

Observations and states are normalised by running statistics (frozen in the saved policy),
rewards scaled by the running standard deviation of the return. The policy is written to
``RUN/policy.pt`` and evaluated with ``train.evaluate mappo:RUN``. Training throughput is
reported in agent-steps per second (one agent's decision is one agent-step).

With ``--comm-cost-range LO HI`` every copy draws its price of communication log-uniformly at
each reset and observes it (``observe_comm_cost``): one policy for the whole front, evaluated at
a fixed price with ``train.evaluate --comm-cost C``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agents.torch_policy import CLIP_OBS, FORMAT, Residual, build_actor
from train.files import atomic_write, atomic_write_text

__all__ = ["MAPPOConfig", "RunningStats", "main", "train"]


@dataclass
class MAPPOConfig:
    """Training settings (every field is a ``--flag``)."""

    total_timesteps: int = 20_000_000  # agent-steps
    seed: int = 0
    num_envs: int = 128
    rollout_steps: int = 100
    epochs: int = 4
    minibatches: int = 4
    learning_rate: float = 3e-4
    anneal_lr: bool = True
    gamma: float = 1.0
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    hidden: list[int] = field(default_factory=lambda: [64, 64])
    critic_hidden: list[int] = field(default_factory=lambda: [128, 128])
    log_std_init: float = -0.5
    #: A threshold-mode analytic rule (a policy name) the actor corrects: eps = base * exp(scale
    #: * a), so that the initial actor (action about 0) is that rule (residual policy learning).
    residual: str | None = None
    residual_scale: float = 1.0
    action_mode: str = "threshold"
    scenario: str = "paper"
    comm_cost: float | None = None
    comm_cost_range: list[float] | None = None
    channel: str | None = None
    env_kwargs: dict = field(default_factory=dict)
    threads: int = 1  # integrator threads
    torch_threads: int = 1
    run_dir: str = "runs/mappo"
    eval_every: int = 0  # agent-steps between validation evaluations (0: none)
    eval_episodes: int = 32
    progress: bool = True

    def env(self) -> dict:
        """The ``NCSCore`` keywords of this config (scenario, action mode, cost, channel, ...)."""
        kw = {"scenario": self.scenario, "action_mode": self.action_mode, **self.env_kwargs}
        if self.comm_cost is not None:
            kw["comm_cost"] = self.comm_cost
        if self.comm_cost_range is not None:
            kw["comm_cost"] = tuple(self.comm_cost_range)
            kw["observe_comm_cost"] = True
        if self.channel:
            kw["channel"] = self.channel
        return kw


class RunningStats:
    """Running mean and variance (Chan's parallel update), as SB3's RunningMeanStd."""

    def __init__(self, shape) -> None:
        self.mean = np.zeros(shape)
        self.var = np.ones(shape)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        """Fold the samples ``x`` (..., *shape) into the running mean and variance."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, *self.mean.shape)
        bm, bv, bc = x.mean(axis=0), x.var(axis=0), x.shape[0]
        delta = bm - self.mean
        tot = self.count + bc
        self.mean = self.mean + delta * bc / tot
        m2 = self.var * self.count + bv * bc + delta**2 * self.count * bc / tot
        self.var = m2 / tot
        self.count = tot

    def normalise(self, x: np.ndarray) -> np.ndarray:
        """``x`` standardised by the running stats, clipped to ``CLIP_OBS`` (float32)."""
        z = (np.asarray(x, dtype=np.float64) - self.mean) / np.sqrt(self.var + 1e-8)
        return np.clip(z, -CLIP_OBS, CLIP_OBS).astype(np.float32)


def _critic(in_dim: int, hidden):
    return build_actor(in_dim, hidden, 1, out_gain=1.0)


def train(cfg: MAPPOConfig, *, log=None) -> Path:
    """Train; returns the run folder (holding ``policy.pt``, ``config.json``, ``log.json``)."""
    import torch

    from navenv.env_core import NCSCore

    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)
    rng = np.random.default_rng(cfg.seed)
    run = Path(cfg.run_dir)
    run.mkdir(parents=True, exist_ok=True)
    core = NCSCore(cfg.num_envs, autoreset=True, threads=cfg.threads, **cfg.env())
    B, N, D = core.B, core.N, core.obs_dim
    S = core.state_dim
    broadcast = cfg.action_mode == "broadcast"
    residual = Residual(cfg.residual, cfg.residual_scale) if cfg.residual else None
    if residual is not None:
        residual.bind(core)
    actor = build_actor(D, cfg.hidden, 2 if broadcast else 1)
    critic = _critic(S, cfg.critic_hidden)
    log_std = torch.nn.Parameter(torch.full((1,), cfg.log_std_init))
    params = [*actor.parameters(), *critic.parameters()] + ([] if broadcast else [log_std])
    opt = torch.optim.Adam(params, lr=cfg.learning_rate, eps=1e-5)
    obs_rms, state_rms = RunningStats(D), RunningStats(S)
    ret_rms = RunningStats(())
    T = cfg.rollout_steps
    per_update = T * B * N
    updates = max(1, cfg.total_timesteps // per_update)
    obs, _ = core.reset(seed=cfg.seed * 10_000)
    state = core.state_array()
    disc_ret = np.zeros(B)
    buf_obs = np.zeros((T, B, N, D), dtype=np.float32)
    buf_state = np.zeros((T, B, S), dtype=np.float32)
    buf_act = np.zeros((T, B, N), dtype=np.float32)
    buf_logp = np.zeros((T, B, N), dtype=np.float32)
    buf_val = np.zeros((T + 1, B), dtype=np.float32)
    buf_rew = np.zeros((T, B), dtype=np.float32)
    buf_done = np.zeros((T, B), dtype=np.float32)
    history, ep_returns = [], []
    ep_ret = np.zeros(B)
    t_start = time.perf_counter()
    steps = 0
    for upd in range(updates):
        if cfg.anneal_lr:
            for g in opt.param_groups:
                g["lr"] = cfg.learning_rate * (1.0 - upd / updates)
        t_roll = time.perf_counter()
        for t in range(T):
            obs_rms.update(obs.reshape(-1, D))
            state_rms.update(state)
            o = obs_rms.normalise(obs)
            s = state_rms.normalise(state)
            buf_obs[t], buf_state[t] = o, s
            with torch.no_grad():
                out = actor(torch.from_numpy(o.reshape(B * N, D)))
                v = critic(torch.from_numpy(s))[:, 0]
                if broadcast:
                    dist = torch.distributions.Categorical(logits=out)
                    a = dist.sample()
                    logp = dist.log_prob(a)
                else:
                    dist = torch.distributions.Normal(out[:, 0], log_std.exp())
                    a = dist.sample()
                    logp = dist.log_prob(a)
            a_np = a.numpy().reshape(B, N)
            buf_act[t], buf_logp[t] = a_np, logp.numpy().reshape(B, N)
            buf_val[t] = v.numpy()
            if broadcast:
                env_a = a_np.astype(np.int64)
            elif residual is not None:
                env_a = residual.env_action(obs, a_np)
            else:
                env_a = np.clip(a_np, -1.0, 1.0)
            obs, rew, term, trunc, _ = core.step(env_a)
            r = rew.mean(axis=1)
            done = term[:, 0] | trunc[:, 0]
            ep_ret += r
            for b in np.flatnonzero(done):
                ep_returns.append(float(ep_ret[b]))
            ep_ret[done] = 0.0
            disc_ret = disc_ret * cfg.gamma + r
            ret_rms.update(disc_ret)
            disc_ret[done] = 0.0
            buf_rew[t] = r / math.sqrt(ret_rms.var + 1e-8)
            buf_done[t] = done
            state = core.state_array()
        with torch.no_grad():
            buf_val[T] = critic(torch.from_numpy(state_rms.normalise(state)))[:, 0].numpy()
        t_roll = time.perf_counter() - t_roll
        # GAE: the horizon is terminal (time to go is observed).
        adv = np.zeros((T, B), dtype=np.float32)
        last = np.zeros(B, dtype=np.float32)
        for t in reversed(range(T)):
            nonterm = 1.0 - buf_done[t]
            delta = buf_rew[t] + cfg.gamma * buf_val[t + 1] * nonterm - buf_val[t]
            last = delta + cfg.gamma * cfg.gae_lambda * nonterm * last
            adv[t] = last
        ret = adv + buf_val[:T]
        t_upd = time.perf_counter()
        stats = _update(cfg, actor, critic, log_std, opt, params, buf_obs, buf_state, buf_act,
                        buf_logp, adv, ret, rng, broadcast)  # fmt: skip
        t_upd = time.perf_counter() - t_upd
        steps += per_update
        rate = steps / (time.perf_counter() - t_start)
        recent = float(np.mean(ep_returns[-2 * B:])) if ep_returns else math.nan
        history.append({"agent_steps": steps, "return": recent, "agent_steps_per_s": rate,
                        "rollout_s": t_roll, "update_s": t_upd, **stats})  # fmt: skip
        if cfg.progress and (upd % max(1, updates // 20) == 0 or upd == updates - 1):
            log(f"mappo: {steps:>10,d}/{updates * per_update:,d} agent-steps  return "
                f"{recent:8.3f}  {rate:,.0f} agent-steps/s  (rollout {t_roll:.2f} s, update "
                f"{t_upd:.2f} s)")  # fmt: skip
        if cfg.eval_every and (steps // cfg.eval_every) != ((steps - per_update)
                                                            // cfg.eval_every):  # fmt: skip
            _save(run, cfg, core, actor, log_std, obs_rms, residual)
            history[-1]["validation"] = _validate(run, cfg)
            log(f"mappo: validation {history[-1]['validation']}")
    _save(run, cfg, core, actor, log_std, obs_rms, residual)
    total = time.perf_counter() - t_start
    atomic_write_text(run / "log.json", json.dumps({
        "history": history, "seconds": total, "agent_steps": steps,
        "agent_steps_per_s": steps / total}, indent=1))  # fmt: skip
    log(f"mappo: {steps:,d} agent-steps in {total:.0f} s ({steps / total:,.0f} agent-steps/s); "
        f"policy in {run / 'policy.pt'}")  # fmt: skip
    return run


def _update(cfg, actor, critic, log_std, opt, params, obs, state, act, logp_old, adv, ret, rng,
            broadcast):
    import torch

    T, B, N, D = obs.shape
    n = T * B
    o_all = torch.from_numpy(obs.reshape(n, N, D))
    s_all = torch.from_numpy(state.reshape(n, -1))
    a_all = torch.from_numpy(act.reshape(n, N))
    lp_all = torch.from_numpy(logp_old.reshape(n, N))
    adv_all = torch.from_numpy(adv.reshape(n))
    ret_all = torch.from_numpy(ret.reshape(n))
    mb = max(1, n // cfg.minibatches)
    clips, kls = [], []
    for _ in range(cfg.epochs):
        perm = torch.from_numpy(rng.permutation(n))
        for k in range(0, n, mb):
            idx = perm[k:k + mb]
            o = o_all[idx].reshape(-1, D)
            out = actor(o)
            if broadcast:
                dist = torch.distributions.Categorical(logits=out)
                lp = dist.log_prob(a_all[idx].reshape(-1).long())
                ent = dist.entropy().mean()
            else:
                dist = torch.distributions.Normal(out[:, 0], log_std.exp())
                lp = dist.log_prob(a_all[idx].reshape(-1))
                ent = dist.entropy().mean()
            lp = lp.reshape(-1, N)
            ratio = (lp - lp_all[idx]).exp()
            a = adv_all[idx]
            a = ((a - a.mean()) / (a.std() + 1e-8))[:, None]
            pg = -torch.min(ratio * a, ratio.clamp(1 - cfg.clip_range, 1 + cfg.clip_range) * a)
            v = critic(s_all[idx])[:, 0]
            vloss = 0.5 * ((v - ret_all[idx]) ** 2).mean()
            loss = pg.mean() + cfg.vf_coef * vloss - cfg.ent_coef * ent
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
            opt.step()
            with torch.no_grad():
                clips.append(float(((ratio - 1).abs() > cfg.clip_range).float().mean()))
                kls.append(float(((ratio - 1) - (lp - lp_all[idx])).mean()))
    return {"clip_fraction": float(np.mean(clips)), "approx_kl": float(np.mean(kls)),
            "log_std": float(log_std.detach()[0]) if not broadcast else None}  # fmt: skip


def _save(run: Path, cfg: MAPPOConfig, core, actor, log_std, obs_rms, residual=None) -> None:
    import io

    import torch

    ckpt = {
        "format": FORMAT, "kind": "mappo", "obs_dim": core.obs_dim, "hidden": list(cfg.hidden),
        "action_mode": cfg.action_mode, "actor": actor.state_dict(),
        "obs_mean": obs_rms.mean.copy(), "obs_var": obs_rms.var.copy(),
        "log_std": float(log_std.detach()[0]), "layout": core.layout.names,
        "config": dataclasses.asdict(cfg),
        "residual": None if residual is None else {"base": residual.name,
                                                   "scale": residual.scale},
    }  # fmt: skip
    buf = io.BytesIO()
    torch.save(ckpt, buf)
    atomic_write(run / "policy.pt", lambda fh: fh.write(buf.getvalue()))
    atomic_write_text(run / "config.json", json.dumps(dataclasses.asdict(cfg), indent=1))


def _validate(run: Path, cfg: MAPPOConfig) -> dict:
    """The saved policy on validation episodes (seeds from 900 000: training seeds, never the
    held-out ones)."""
    from train.evaluate import evaluate

    kw = {k: v for k, v in cfg.env().items() if k not in ("action_mode",)}
    if isinstance(kw.get("comm_cost"), tuple):
        kw.pop("comm_cost")
        kw.pop("observe_comm_cost", None)
        kw["observe_comm_cost"] = True
    r = evaluate([f"mappo:{run}"], cfg.eval_episodes, 900_000, **kw)[f"mappo:{run}"]
    return {"rate": r["broadcast_rate"], "error": r["nav_ideal_error_mean"],
            "return": r["return_mean"]}  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m train.mappo", description=__doc__.split(
        "\n\n")[0])  # fmt: skip
    for f in dataclasses.fields(MAPPOConfig):
        flag = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if f.type in ("bool", bool):
            ap.add_argument(flag, type=lambda v: v.lower() in ("1", "true", "yes"),
                            default=default, metavar="BOOL")  # fmt: skip
        elif f.name in ("hidden", "critic_hidden"):
            ap.add_argument(flag, type=int, nargs="+", default=default)
        elif f.name == "comm_cost_range":
            ap.add_argument(flag, type=float, nargs=2, default=default, metavar=("LO", "HI"))
        elif f.name == "env_kwargs":
            ap.add_argument(flag, type=json.loads, default=default, metavar="JSON")
        else:
            kind = {"int": int, "float": float, "str": str}.get(str(f.type).split(" ")[0], None)
            if kind is None:
                kind = float if "float" in str(f.type) else str
            ap.add_argument(flag, type=kind, default=default)
    return ap


def main(argv=None) -> Path:
    """Train the config of the CLI arguments; the run folder."""
    args = build_parser().parse_args(argv)
    cfg = MAPPOConfig(**vars(args))
    return train(cfg)


if __name__ == "__main__":
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    main()
