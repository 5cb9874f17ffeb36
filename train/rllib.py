"""``python -m train.rllib``: RLlib's multi-agent PPO on ``navenv.parallel_env``.

``python -m train.rllib [--action-mode threshold|broadcast] [--policies shared|per-agent]
[--timesteps AGENT_STEPS] [--seed S] [--out DIR] [--compare-front]``

RLlib (new API stack: RL modules, learners, env runners) trains on RLlib's own
``ParallelPettingZooEnv`` wrapper around an unmodified ``navenv.parallel_env(**env_kwargs)``:
one RL module shared by every agent (``--policies shared``, the agents' samples pooled), or one
per agent (``per-agent``, each trained on its agent's samples). Each module reads only its
agent's observation, so execution is decentralized. It cannot use the batched core (RLlib steps
one PettingZoo env per env-runner slot), which is why it is several times slower than SB3 on
the project's VecEnv; use it where RLlib's ecosystem is the point (its algorithms, its
cluster scaling through ``--num-env-runners`` and ``--address``).

The budget ``--timesteps`` counts agent-steps, as ``python -m train`` does (env steps times
agents); training stops after the first iteration that reaches it. The run folder holds
``checkpoint/`` (``Algorithm.save_to_path``), ``rllib.json`` (the action mode, observation size,
module of each agent, env keywords, the training history and the versions) and, with
``--compare-front``, the comparison with the shipped tuned front on held-out episodes
(``train.evaluate.compare_with_front``). ``rllib:DIR`` is the policy's name in
``train.evaluate`` (:class:`agents.rllib.RLlibPolicy`).

Install: ``ray[rllib]`` pins ``gymnasium==1.2.2`` (the rest of the project needs only
``gymnasium>=1.0``): ``pip install torch==2.13.0 "ray[rllib]==2.61.*"`` then ``pip install -e
".[train]"`` in a venv of its own (docs/ray.md).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from navenv.errors import InvalidArgumentError
from train.files import atomic_write_text, json_default

__all__ = ["ENV_NAME", "build_config", "main", "make_env", "train"]

#: The name the env is registered under with Ray Tune's registry.
ENV_NAME = "navenv_parallel"
POLICIES = ("shared", "per-agent")


def make_env(config: dict):
    """RLlib's PettingZoo wrapper around ``navenv.parallel_env(**config)`` (runs on workers)."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    import navenv

    return ParallelPettingZooEnv(navenv.parallel_env(**dict(config)))


def _shared(agent_id, *args, **kwargs) -> str:
    return "shared"


def _own(agent_id, *args, **kwargs) -> str:
    return str(agent_id)


def build_config(env_kwargs: dict, *, policies: str = "shared", seed: int = 0,
                 lr: float = 3e-4, hidden=(64, 64), batch: int = 1600, minibatch: int = 400,
                 epochs: int = 4, num_env_runners: int = 0, training=None):  # fmt: skip
    """RLlib's ``PPOConfig`` for navenv with ``env_kwargs``; ``batch`` env steps per iteration
    (each of them one sample per agent); ``training`` more keywords of
    ``PPOConfig.training`` (``gamma``, ``lambda_``, ``clip_param``, ...). Returns ``(config,
    layout)``, the layout ``{"agents", "mapping" (the module of each agent), "action_mode",
    "obs_dim"}`` read from the env once."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.tune.registry import register_env

    import navenv

    if policies not in POLICIES:
        raise InvalidArgumentError(f"policies: expected one of {POLICIES}, got {policies!r}")
    for name, v in (("batch", batch), ("minibatch", minibatch), ("epochs", epochs)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise InvalidArgumentError(f"{name}: expected a positive int, got {v!r}")
    probe = navenv.parallel_env(**env_kwargs)  # validates the keywords before Ray is touched
    agents = list(probe.possible_agents)
    register_env(ENV_NAME, make_env)
    if policies == "shared":
        mapping, module_ids, fn = ["shared"] * len(agents), {"shared"}, _shared
    else:
        mapping, module_ids, fn = list(agents), set(agents), _own
    config = (
        PPOConfig()
        .environment(ENV_NAME, env_config=dict(env_kwargs))
        .env_runners(num_env_runners=int(num_env_runners), num_envs_per_env_runner=1,
                     rollout_fragment_length="auto")
        .multi_agent(policies=module_ids, policy_mapping_fn=fn)
        .training(lr=float(lr), train_batch_size_per_learner=batch,
                  minibatch_size=min(minibatch, batch), num_epochs=epochs, **(training or {}))
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=list(hidden)))
        .debugging(seed=int(seed))
        .reporting(metrics_num_episodes_for_smoothing=10)
    )
    layout = {"agents": agents, "mapping": mapping, "action_mode": probe.core.cfg.action_mode,
              "obs_dim": int(probe.observation_space(agents[0]).shape[0])}  # fmt: skip
    return config, layout


def train(env_kwargs: dict | None = None, *, timesteps: int = 100_000, out="runs/rllib",
          policies: str = "shared", seed: int = 0, address: str | None = None,
          compare_front: bool = False, front_episodes: int = 100, log=print,
          **config_kwargs) -> dict:  # fmt: skip
    """Train (the module docstring); returns the run's ``rllib.json`` contents."""
    import ray

    env_kwargs = dict(env_kwargs or {})
    if isinstance(timesteps, bool) or not isinstance(timesteps, int) or timesteps < 1:
        raise InvalidArgumentError(f"timesteps: expected a positive int, got {timesteps!r}")
    config, layout = build_config(env_kwargs, policies=policies, seed=seed, **config_kwargs)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    from train.ray_map import connect

    started = connect(address, log_to_driver=False)
    N = len(layout["agents"])
    history = []
    t0 = time.perf_counter()
    algo = config.build_algo()
    try:
        steps = 0
        while steps < timesteps:
            r = algo.train()
            env_steps = int(r.get("num_env_steps_sampled_lifetime", 0))
            steps = env_steps * N
            ret = r.get("env_runners", {}).get("episode_return_mean")
            ret = None if ret is None or not math.isfinite(ret) else float(ret) / N
            history.append({"iteration": len(history) + 1, "agent_steps": steps,
                            "episode_return_mean": ret,
                            "seconds": time.perf_counter() - t0})  # fmt: skip
            if log is not None:
                shown = "n/a" if ret is None else f"{ret:.3f}"
                log(f"rllib: iteration {len(history)}: {steps:,}/{timesteps:,} agent-steps, "
                    f"episode return (mean over agents) {shown}, "
                    f"{time.perf_counter() - t0:.0f} s")  # fmt: skip
        seconds = time.perf_counter() - t0
        algo.save_to_path(str((out / "checkpoint").resolve()))
    finally:
        algo.stop()
        if started:
            ray.shutdown()
    import gymnasium

    meta = {
        "format": 1, "checkpoint": "checkpoint", **layout, "policies": policies,
        "env_kwargs": env_kwargs, "seed": seed,
        "agent_steps": steps, "iterations": len(history), "seconds": seconds,
        "agent_steps_per_second": steps / seconds, "history": history,
        "config": dict(config_kwargs),
        "versions": {"ray": ray.__version__, "gymnasium": gymnasium.__version__},
    }  # fmt: skip
    if compare_front:
        from agents.rllib import RLlibPolicy
        from train.evaluate import compare_with_front

        atomic_write_text(out / "rllib.json", json.dumps(meta, indent=2, default=json_default))
        policy = RLlibPolicy.load(out, name=f"rllib:{out}")
        kw = {k: v for k, v in env_kwargs.items() if k != "action_mode"}
        results, _ = compare_with_front([policy], front_episodes, **kw)
        res = results[policy.name]
        meta["front"] = {k: res.get(k) for k in ("episodes", "broadcast_rate",
                                                 "nav_ideal_error_mean", "return_mean",
                                                 "envelope_difference")}  # fmt: skip
        if log is not None:
            d = res["envelope_difference"]
            rel = d.get("relative")
            log(f"rllib: {front_episodes} held-out episodes: rate {res['broadcast_rate']:.3f} "
                f"/s, error {res['nav_ideal_error_mean']:.4f}, return {res['return_mean']:.3f}"
                + ("" if rel is None else f", {100 * rel:+.1f} % vs the tuned envelope"))
    atomic_write_text(out / "rllib.json", json.dumps(meta, indent=2, default=json_default) + "\n")
    return meta


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m train.rllib",
                                 description=__doc__.split("\n\n")[0])  # fmt: skip
    ap.add_argument("--action-mode", choices=("threshold", "broadcast"), default="threshold")
    ap.add_argument("--policies", choices=POLICIES, default="shared",
                    help="one RL module for every agent, or one per agent")
    ap.add_argument("--timesteps", type=int, default=100_000, help="agent-steps to train for")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/rllib", help="run folder")
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    ap.add_argument("--batch", type=int, default=1600, help="env steps per iteration")
    ap.add_argument("--minibatch", type=int, default=400)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--num-env-runners", type=int, default=0,
                    help="remote env runners (0: sample in the driver)")
    ap.add_argument("--env-kwargs", type=json.loads, default={}, metavar="JSON",
                    help="navenv.parallel_env keywords, e.g. '{\"comm_cost\": 0.25}'")
    ap.add_argument("--address", default=None, help="an existing Ray cluster (default: local)")
    ap.add_argument("--compare-front", action="store_true",
                    help="evaluate against the shipped tuned front on held-out episodes")
    ap.add_argument("--front-episodes", type=int, default=100)
    return ap


def main(argv=None) -> dict:
    """Check the CLI arguments and train; the run's ``rllib.json`` contents."""
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    ap = build_parser()
    args = ap.parse_args(argv)
    if not isinstance(args.env_kwargs, dict):
        ap.error(f"--env-kwargs: expected a JSON object, got {args.env_kwargs!r}")
    if "action_mode" in args.env_kwargs:
        ap.error("--env-kwargs: give the action mode with --action-mode")
    env_kwargs = {**args.env_kwargs, "action_mode": args.action_mode}
    try:
        import torch

        torch.set_num_threads(1)  # small MLPs: one thread is fastest on a shared machine
        return train(env_kwargs, timesteps=args.timesteps, out=args.out, policies=args.policies,
                     seed=args.seed, address=args.address, compare_front=args.compare_front,
                     front_episodes=args.front_episodes, lr=args.lr, hidden=args.hidden,
                     batch=args.batch, minibatch=args.minibatch, epochs=args.epochs,
                     num_env_runners=args.num_env_runners,
                     log=lambda s: print(s, flush=True, file=sys.stdout))  # fmt: skip
    except InvalidArgumentError as exc:
        ap.error(str(exc))


if __name__ == "__main__":
    main()
