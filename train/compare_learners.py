"""``python -m train.compare_learners``: learners at one agent-step budget, each tuned alike.

``python -m train.compare_learners --learners mappo ippo ppo --agent-steps 1000000
--lrs 1e-4 3e-4 1e-3 --seeds 0 1 2 --out DIR``

The protocol gives every learner the same tuning effort and judges them on one metric:

1. **Tune.** Each learner trains once per learning rate of ``--lrs`` with the first of
   ``--seeds``, for ``--agent-steps`` agent-steps. Each run is scored by its mean return at the
   env's reward weights on ``--select-episodes`` *training* episodes (seeds from
   :data:`SELECT_SEED`, disjoint from the held-out ones); the best rate is kept.
2. **Seeds.** The other seeds train at the kept rate.
3. **Judge.** Every final policy, and the points of the shipped tuned front, run on the same
   ``--episodes`` held-out episodes (``train.evaluate.compare_with_front``), so every policy's
   error difference to the tuned envelope at its own broadcast rate is paired per episode.

Learners: ``mappo`` and ``ippo`` (BenchMARL, threshold mode, needs the ``benchmarl`` extra) and
``ppo`` (SB3 PPO of ``train.ppo``, one MLP shared by the agents, threshold mode). A learner's
"agent-steps" are decisions of one agent (BenchMARL's frames times the agents; SB3's
timesteps). Runs that finished are kept in ``DIR/runs`` and not trained again, so an
interrupted comparison continues where it stopped. ``DIR/results.json`` holds every run, the
choice of each learner and the held-out table, which is also printed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from navenv.errors import InvalidArgumentError
from train.evaluate import SELECT_SEED
from train.files import atomic_write_text, json_default

__all__ = ["LEARNERS", "SELECT_SEED", "compare", "main"]

LEARNERS = ("mappo", "ippo", "ppo")


def _train_benchmarl(algorithm: str, agent_steps: int, lr: float, seed: int, out: Path,
                     env_kwargs: dict) -> tuple[str, int, float]:  # fmt: skip
    from train.benchmarl.cli import train as bm_train

    from navenv.env_core import NCSCore

    n_agents = NCSCore(num_envs=1, **env_kwargs).N
    config = {"env_kwargs": dict(env_kwargs)} if env_kwargs else None
    summary = bm_train(algorithm, frames=-(-agent_steps // n_agents), lr=lr, seed=seed,
                       out=out, task_config=config, log=None)  # fmt: skip
    return f"benchmarl:{summary['policy']}", summary["agent_steps"], summary["seconds"]


def _train_ppo(agent_steps: int, lr: float, seed: int, out: Path, env_kwargs: dict):
    from train.ppo import PPOConfig
    from train.ppo import train as ppo_train

    cfg = PPOConfig(total_timesteps=agent_steps, seed=seed, learning_rate=lr, run_dir=str(out),
                    overwrite=True, progress_bar=False, baselines=False, eval_every=0,
                    checkpoint_every=0, env_kwargs=dict(env_kwargs))  # fmt: skip
    t0 = time.perf_counter()
    run_dir = ppo_train(cfg)
    return f"sb3:{run_dir / 'model.zip'}", agent_steps, time.perf_counter() - t0


def _train(learner: str, agent_steps: int, lr: float, seed: int, out: Path, env_kwargs: dict):
    if learner == "ppo":
        return _train_ppo(agent_steps, lr, seed, out, env_kwargs)
    return _train_benchmarl(learner, agent_steps, lr, seed, out, env_kwargs)


def _run(learner: str, lr: float, seed: int, args, runs: Path, log) -> dict:
    """One training run and its selection score, or the record of an earlier one."""
    from train.evaluate import evaluate

    key = f"{learner}-lr{lr:g}-s{seed}"
    record = runs / f"{key}.json"
    if record.exists():
        return json.loads(record.read_text())
    log(f"compare: training {key} ({args.agent_steps:,} agent-steps)")
    policy, steps, seconds = _train(learner, args.agent_steps, lr, seed, runs / key,
                                    args.env_kwargs)  # fmt: skip
    res = evaluate([policy], args.select_episodes, SELECT_SEED, **args.env_kwargs)[policy]
    row = {"learner": learner, "lr": lr, "seed": seed, "policy": policy,
           "agent_steps": int(steps), "seconds": seconds,
           "select_return": res["return_mean"], "select_rate": res["broadcast_rate"],
           "select_error": res["nav_ideal_error_mean"]}  # fmt: skip
    atomic_write_text(record, json.dumps(row, indent=2, default=json_default) + "\n")
    log(f"compare: {key}: {seconds:.0f} s, selection return {row['select_return']:.3f} "
        f"(rate {row['select_rate']:.2f} /s, error {row['select_error']:.4f})")
    return row


def compare(args, log=print) -> dict:
    """Run the protocol of the module docstring for ``args`` (the CLI's namespace)."""
    from train.evaluate import compare_with_front

    out = Path(args.out)
    runs = out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    rows, chosen = [], {}
    for learner in args.learners:
        tuning = [_run(learner, lr, args.seeds[0], args, runs, log) for lr in args.lrs]
        best = max(tuning, key=lambda r: r["select_return"])
        chosen[learner] = best["lr"]
        rows += tuning
        rows += [_run(learner, best["lr"], s, args, runs, log) for s in args.seeds[1:]]
    finals = [r for r in rows if r["lr"] == chosen[r["learner"]]]
    log(f"compare: {len(finals)} policies and the tuned front on {args.episodes} held-out "
        "episodes")
    results, _ = compare_with_front([r["policy"] for r in finals], args.episodes,
                                    **args.env_kwargs)  # fmt: skip
    for r in finals:
        res = results[r["policy"]]
        d = res["envelope_difference"]
        r["held_out"] = {"broadcast_rate": res["broadcast_rate"],
                         "nav_ideal_error_mean": res["nav_ideal_error_mean"],
                         "return_mean": res["return_mean"], "envelope_difference": {
                             k: d.get(k) for k in ("mean", "ci95", "relative",
                                                   "envelope_error", "reason")}}  # fmt: skip
    summary = {"args": vars(args), "chosen_lr": chosen, "runs": rows,
               "learners": {ln: _aggregate([r for r in finals if r["learner"] == ln])
                            for ln in args.learners}}  # fmt: skip
    atomic_write_text(out / "results.json", json.dumps(summary, indent=2, default=json_default)
                      + "\n")  # fmt: skip
    log(format_table(summary))
    return summary


def _aggregate(finals: list[dict]) -> dict:
    rel = [r["held_out"]["envelope_difference"]["relative"] for r in finals]
    rel = [x for x in rel if x is not None]
    return {"seeds": [r["seed"] for r in finals],
            "relative_median": statistics.median(rel) if rel else None,
            "relative": rel,
            "return_median": statistics.median(r["held_out"]["return_mean"] for r in finals),
            "rate_median": statistics.median(r["held_out"]["broadcast_rate"] for r in finals)}


def format_table(summary: dict) -> str:
    """The held-out table: one row per final run, the median seed of each learner marked."""
    lines = ["| learner | lr | seed | agent-steps | training (s) | rate (/s) | error | "
             "vs tuned envelope [95 % CI] | return |", "|---|---|---|---|---|---|---|---|---|"]
    for r in summary["runs"]:
        h = r.get("held_out")
        if h is None:
            continue
        d = h["envelope_difference"]
        if d["mean"] is None:
            vs = d.get("reason") or "outside the front"
        else:
            e = d["envelope_error"]
            vs = (f"{100 * d['relative']:+.1f} % [{100 * d['ci95'][0] / e:+.1f}, "
                  f"{100 * d['ci95'][1] / e:+.1f}]")
        lines.append(f"| {r['learner']} | {r['lr']:g} | {r['seed']} | {r['agent_steps']:,} | "
                     f"{r['seconds']:.0f} | {h['broadcast_rate']:.3f} | "
                     f"{h['nav_ideal_error_mean']:.4f} | {vs} | {h['return_mean']:.2f} |")
    for ln, a in summary["learners"].items():
        med = a["relative_median"]
        lines.append(f"{ln}: lr {summary['chosen_lr'][ln]:g}, median over seeds "
                     f"{'n/a' if med is None else f'{100 * med:+.1f} %'} vs the tuned "
                     f"envelope, median return {a['return_median']:.2f}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m train.compare_learners",
                                 description=__doc__.split("\n\n")[0])  # fmt: skip
    ap.add_argument("--learners", nargs="+", default=list(LEARNERS), choices=LEARNERS)
    ap.add_argument("--agent-steps", type=int, default=1_000_000)
    ap.add_argument("--lrs", type=float, nargs="+", default=[1e-4, 3e-4, 1e-3],
                    help="learning rates tried with the first seed")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--select-episodes", type=int, default=50,
                    help="training episodes that choose the learning rate")
    ap.add_argument("--episodes", type=int, default=200, help="held-out episodes")
    ap.add_argument("--env-kwargs", type=json.loads, default={}, metavar="JSON",
                    help="navenv keywords (the front of this configuration must exist)")
    ap.add_argument("--out", default="runs/compare_learners")
    return ap


def check_args(args) -> None:
    """Raise the error that names a wrong argument of the CLI's namespace ``args``."""
    for name in ("agent_steps", "select_episodes", "episodes"):
        if getattr(args, name) < 1:
            raise InvalidArgumentError(f"--{name.replace('_', '-')}: expected a positive int, "
                                       f"got {getattr(args, name)}")  # fmt: skip
    if any(lr <= 0 for lr in args.lrs):
        raise InvalidArgumentError(f"--lrs: expected positive learning rates, got {args.lrs}")
    if len(set(args.seeds)) != len(args.seeds):
        raise InvalidArgumentError(f"--seeds: expected distinct seeds, got {args.seeds}")
    if not isinstance(args.env_kwargs, dict):
        raise InvalidArgumentError(f"--env-kwargs: expected a JSON object, got {args.env_kwargs!r}")


def main(argv=None) -> dict:
    """Parse and check the CLI arguments, then :func:`compare`; its results."""
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        check_args(args)
    except InvalidArgumentError as exc:
        ap.error(str(exc))
    import torch

    torch.set_num_threads(1)  # the small MLPs run fastest on one thread (train.benchmarl)
    return compare(args, log=lambda s: print(s, flush=True, file=sys.stdout))


if __name__ == "__main__":
    main()
