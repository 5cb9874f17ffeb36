"""Train a BenchMARL algorithm on a navenv task, then evaluate it.

``python -m train.benchmarl --algorithm mappo|ippo|maddpg|qmix [--task paper] [--frames N]
[--seed S] [--out DIR]``

Builds a BenchMARL ``Experiment`` on the navenv task (:mod:`train.benchmarl.task`, B copies in
one batched :class:`navenv.torchrl.NCSTorchRLEnv`) with small CPU-friendly defaults (MLPs of
64 x 64, 1600 frames per iteration from 8 copies, a few optimiser passes), runs it and reports
BenchMARL's own evaluation return (the mean over ``--eval-episodes`` deterministic episodes of
the episode return, summed over steps and averaged over agents) before and after training,
with the step infos' broadcast rate and navigator-ideal error of those episodes.

Action modes (``--action-mode``): ``auto`` lets the algorithm choose (MAPPO, IPPO and MADDPG act
in threshold mode, QMIX in broadcast mode); ``broadcast`` runs MAPPO / IPPO on the discrete
broadcast decisions; ``threshold`` refuses QMIX and ``broadcast`` MADDPG.

The experiment folder (``--out``, default ``runs/benchmarl``) holds BenchMARL's csv logs and
json, ``policy.pt`` (:class:`train.benchmarl.policy.BenchMARLPolicy`) and ``summary.json``.
``--compare-front`` also evaluates the trained policy with ``train.evaluate`` against the tuned
front (``train.evaluate.compare_with_front``) on ``--front-episodes`` held-out episodes.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch
from benchmarl.algorithms import IppoConfig, MaddpgConfig, MappoConfig, QmixConfig
from benchmarl.experiment import Callback, Experiment, ExperimentConfig
from benchmarl.models import MlpConfig

from navenv.errors import ArgumentTypeError, InvalidArgumentError, NavenvError
from train.benchmarl.policy import BenchMARLPolicy
from train.benchmarl.task import MODES, _base, get_task, task_names
from train.files import atomic_write_text, json_default

__all__ = ["ALGORITHMS", "build_experiment", "build_parser", "check_arguments", "main", "train"]

#: The algorithms of the CLI (BenchMARL's config classes).
ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig, "maddpg": MaddpgConfig, "qmix": QmixConfig}


class EvalRecorder(Callback):
    """Keeps the summary of every BenchMARL evaluation (the logger's return, and navenv's
    broadcast rate and navigator-ideal error from the step infos)."""

    def __init__(self) -> None:
        super().__init__()
        self.evaluations: list[dict] = []

    def on_evaluation_end(self, rollouts) -> None:
        exp = self.experiment
        dp = float(_base(exp.test_env).core.cfg.decision_period)
        returns, rates, errors = [], [], []
        for td in rollouts:
            nxt = td.get("next")
            done = nxt.get("done").reshape(td.batch_size[0], -1).any(-1).nonzero()
            if done.numel():  # cut at the first done, as BenchMARL's logger does
                td = td[: int(done[0, 0]) + 1]
                nxt = td.get("next")
            returns.append(float(nxt.get(("agents", "reward")).sum(0).mean()))
            info = nxt.get(("agents", "info"))
            steps = td.batch_size[0]
            rates.append(float(info.get("broadcasts").sum(0).mean()) / (steps * dp))
            errors.append(float(info.get("nav_ideal_error").mean()))
        k = len(returns)
        self.evaluations.append({
            "frames": int(exp.total_frames), "iteration": int(exp.n_iters_performed),
            "episodes": k, "return": sum(returns) / k,
            "broadcast_rate_steps": sum(rates) / k, "nav_ideal_error": sum(errors) / k,
        })  # fmt: skip


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ArgumentTypeError(f"{name}: expected a positive int, got {value!r}")
    return int(value)


def check_arguments(algorithm: str, task: str = "paper", task_config: dict | None = None,
                    **sizes) -> tuple:  # fmt: skip
    """The task and BenchMARL algorithm config of :func:`build_experiment`'s arguments, or the
    error that names the wrong one (before anything is built)."""
    if algorithm not in ALGORITHMS:
        raise InvalidArgumentError(
            f"algorithm: expected one of {sorted(ALGORITHMS)}, got {algorithm!r}"
        )
    for name, value in sizes.items():
        _positive_int(name, value)
    fpb, n_envs = sizes.get("frames_per_batch", 1600), sizes.get("n_envs", 8)
    if fpb % n_envs:
        raise InvalidArgumentError(
            f"frames_per_batch: a multiple of n_envs ({n_envs}) needed, got {fpb}"
        )
    task_obj = get_task(task, task_config)
    algo_cfg = ALGORITHMS[algorithm].get_from_yaml()
    mode = task_obj.config["action_mode"]
    can = {"threshold": algo_cfg.supports_continuous_actions(),
           "broadcast": algo_cfg.supports_discrete_actions()}  # fmt: skip
    if mode != "auto" and not can[mode]:
        other = [m for m, ok in can.items() if ok]
        raise InvalidArgumentError(
            f"algorithm: {algorithm} cannot act in {mode!r} mode (action_mode); it serves "
            f"{other}"
        )
    return task_obj, algo_cfg


def build_experiment(algorithm: str, task: str = "paper", *, frames: int = 16_000,
                     frames_per_batch: int = 1600, n_envs: int = 8, eval_episodes: int = 8,
                     seed: int = 0, out=None, lr: float = 3e-4, hidden=(64, 64),
                     minibatch_size: int = 400, minibatch_iters: int = 4,
                     off_policy_steps: int = 50, off_policy_batch: int = 256,
                     task_config: dict | None = None, callbacks=()) -> Experiment:  # fmt: skip
    """A BenchMARL ``Experiment`` of ``algorithm`` on the navenv task ``task``.

    ``frames`` (rounded up to whole iterations of ``frames_per_batch``, collected from
    ``n_envs`` copies) is the training budget in env steps of one copy (BenchMARL's frames);
    BenchMARL evaluates at the first iteration and after the last, on ``eval_episodes`` copies.
    ``task_config`` overrides fields of the task's YAML config (``action_mode``,
    ``comm_cost``, ``max_cycles``, ``env_kwargs``, ...)."""
    task_obj, algo_cfg = check_arguments(
        algorithm, task, task_config, frames=frames, frames_per_batch=frames_per_batch,
        n_envs=n_envs, eval_episodes=eval_episodes, minibatch_size=minibatch_size,
        minibatch_iters=minibatch_iters, off_policy_steps=off_policy_steps,
        off_policy_batch=off_policy_batch,
    )
    iters = math.ceil(frames / frames_per_batch)
    total = iters * frames_per_batch
    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.max_n_frames = total
    cfg.max_n_iters = None
    cfg.lr = float(lr)
    cfg.on_policy_collected_frames_per_batch = frames_per_batch
    cfg.off_policy_collected_frames_per_batch = frames_per_batch
    cfg.on_policy_n_envs_per_worker = n_envs
    cfg.off_policy_n_envs_per_worker = n_envs
    cfg.on_policy_minibatch_size = min(minibatch_size, frames_per_batch)
    cfg.on_policy_n_minibatch_iters = minibatch_iters
    cfg.off_policy_n_optimizer_steps = off_policy_steps
    cfg.off_policy_train_batch_size = off_policy_batch
    cfg.off_policy_memory_size = max(100_000, frames_per_batch)
    cfg.evaluation = True
    cfg.evaluation_interval = total  # at the first iteration and after the last
    cfg.evaluation_episodes = eval_episodes
    cfg.evaluation_deterministic_actions = True
    cfg.render = False
    cfg.loggers = ["csv"]
    cfg.create_json = True
    cfg.checkpoint_interval = 0
    cfg.checkpoint_at_end = False
    out = Path("runs/benchmarl" if out is None else out)
    out.mkdir(parents=True, exist_ok=True)
    cfg.save_folder = str(out)
    model = MlpConfig(num_cells=list(hidden), layer_class=torch.nn.Linear,
                      activation_class=torch.nn.Tanh)  # fmt: skip
    return Experiment(task=task_obj, algorithm_config=algo_cfg, model_config=model,
                      critic_model_config=model, seed=int(seed), config=cfg,
                      callbacks=list(callbacks))  # fmt: skip


def train(algorithm: str, task: str = "paper", *, compare_front: bool = False,
          front_episodes: int = 20, log=print, **kwargs) -> dict:
    """Build and run the experiment (:func:`build_experiment`'s arguments), save the policy and
    return the summary (also written to ``summary.json`` in the experiment folder)."""
    rec = EvalRecorder()
    exp = build_experiment(algorithm, task, callbacks=[rec, *kwargs.pop("callbacks", ())],
                           **kwargs)  # fmt: skip
    core = _base(exp.test_env).core
    t0 = time.perf_counter()
    exp.run()
    seconds = time.perf_counter() - t0
    folder = Path(exp.folder_name)
    policy = BenchMARLPolicy.from_experiment(exp)
    policy.save(folder / "policy.pt")
    evals = rec.evaluations
    summary = {
        "algorithm": algorithm, "task": f"navenv/{task.split('/')[-1]}",
        "action_mode": core.cfg.action_mode, "n_agents": core.N, "seed": exp.seed,
        "frames": int(exp.total_frames), "agent_steps": int(exp.total_frames) * core.N,
        "iterations": int(exp.n_iters_performed), "seconds": seconds,
        "frames_per_second": exp.total_frames / seconds,
        "eval_return_initial": evals[0]["return"] if evals else None,
        "eval_return": evals[-1]["return"] if evals else None,
        "evaluations": evals, "task_config": dict(exp.task.config),
        "folder": str(folder), "policy": str(folder / "policy.pt"),
    }  # fmt: skip
    if compare_front:
        from train.evaluate import compare_with_front

        env_kwargs = _evaluate_env_kwargs(exp.task.config)
        results, _ = compare_with_front([policy], front_episodes, **env_kwargs)
        r = results[policy.name]
        summary["front"] = {k: r.get(k) for k in (
            "episodes", "broadcast_rate", "nav_ideal_error_mean", "return_mean",
            "envelope_difference")}  # fmt: skip
    atomic_write_text(folder / "summary.json",
                      json.dumps(summary, indent=2, default=json_default) + "\n")  # fmt: skip
    if log is not None:
        log(_format(summary))
    return summary


def _evaluate_env_kwargs(config: dict) -> dict:
    """The ``train.evaluate`` keywords of a task config (its env, without the action mode)."""
    kw = dict(config["env_kwargs"])
    if config["scenario"] != "paper" or config["scenario_kwargs"]:
        kw["scenario"] = config["scenario"]
    if config["scenario_kwargs"]:
        kw["scenario_kwargs"] = dict(config["scenario_kwargs"])
    kw["comm_cost"] = config["comm_cost"]
    if config["max_cycles"] is not None:
        kw["max_cycles"] = config["max_cycles"]
    return kw


def _format(s: dict) -> str:
    lines = [
        f"{s['algorithm']} on {s['task']} ({s['action_mode']} mode, {s['n_agents']} agents): "
        f"{s['frames']} frames ({s['agent_steps']} agent-steps) in {s['iterations']} iterations, "
        f"{s['seconds']:.1f} s ({s['frames_per_second']:.0f} frames/s)",
    ]
    for e in s["evaluations"]:
        lines.append(f"  eval after {e['frames']:>7} frames: return {e['return']:.3f}, "
                     f"broadcasts/agent/s {e['broadcast_rate_steps']:.2f}, nav-ideal error "
                     f"{e['nav_ideal_error']:.4f} ({e['episodes']} episodes)")  # fmt: skip
    if "front" in s:
        f = s["front"]
        d = f.get("envelope_difference") or {}
        lines.append(f"  train.evaluate ({f['episodes']} episodes): rate "
                     f"{f['broadcast_rate']:.2f}, error {f['nav_ideal_error_mean']:.4f}, "
                     f"vs tuned envelope {d.get('mean', float('nan')):+.4f}")  # fmt: skip
    lines.append(f"  folder: {s['folder']}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m train.benchmarl``."""
    ap = argparse.ArgumentParser(prog="python -m train.benchmarl",
                                 description=__doc__.split("\n\n")[0])  # fmt: skip
    ap.add_argument("--algorithm", required=True, choices=sorted(ALGORITHMS))
    ap.add_argument("--task", default="paper", choices=task_names())
    ap.add_argument("--frames", type=int, default=16_000,
                    help="training frames (env steps of one copy; default 16000)")
    ap.add_argument("--frames-per-batch", type=int, default=1600)
    ap.add_argument("--n-envs", type=int, default=8, help="copies stepped in one call")
    ap.add_argument("--eval-episodes", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/benchmarl", help="folder of the experiment folders")
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    ap.add_argument("--action-mode", choices=MODES, default=None,
                    help="the task's action mode (default: the task config's, auto)")
    ap.add_argument("--comm-cost", type=float, default=None)
    ap.add_argument("--max-cycles", type=int, default=None, help="decisions per episode")
    ap.add_argument("--env-kwargs", type=json.loads, default=None, metavar="JSON",
                    help="other navenv keywords, e.g. '{\"channel\": \"bernoulli:0.2\"}'")
    ap.add_argument("--compare-front", action="store_true",
                    help="evaluate the policy with train.evaluate against the tuned front")
    ap.add_argument("--front-episodes", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (default 1: the small MLPs run fastest on one, and more "
                         "threads on a busy machine make each matmul many times slower)")
    return ap


def main(argv=None) -> dict:
    """Check the arguments and train; the run's summary (:func:`train`)."""
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    task_config = {k: v for k, v in (("action_mode", args.action_mode),
                                     ("comm_cost", args.comm_cost),
                                     ("max_cycles", args.max_cycles),
                                     ("env_kwargs", args.env_kwargs)) if v is not None}  # fmt: skip
    try:
        check_arguments(args.algorithm, args.task, task_config or None, frames=args.frames,
                        frames_per_batch=args.frames_per_batch, n_envs=args.n_envs,
                        eval_episodes=args.eval_episodes)  # fmt: skip
    except NavenvError as exc:
        ap.error(str(exc))
    return train(args.algorithm, args.task, frames=args.frames,
                 frames_per_batch=args.frames_per_batch, n_envs=args.n_envs,
                 eval_episodes=args.eval_episodes, seed=args.seed, out=args.out, lr=args.lr,
                 hidden=tuple(args.hidden), task_config=task_config or None,
                 compare_front=args.compare_front,
                 front_episodes=args.front_episodes)  # fmt: skip
