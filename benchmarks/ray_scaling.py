"""``python -m benchmarks.ray_scaling``: what Ray costs and buys for ``train.sweep``, and RLlib's
speed against SB3 on the project's VecEnv, each pair measured in one run.

1. **Overhead and scaling.** The same 4 trials (seeds 0 1 x prices 0.25 0.5, ``--timesteps``
   agent-steps of SB3 PPO each, then ``--episodes`` held-out episodes against the tuned front)
   three ways: a plain loop in one process (``train.sweep.run_trial``, one after the other, no
   Ray), ``train.sweep`` on a local Ray with 1 CPU (1 worker), and with 2 CPUs (2 workers). The
   reference (the tuned front on the held-out episodes) is computed once beforehand and given to
   all three, so every arm does the same work. Wall times include Ray's start and shutdown.
2. **RLlib against SB3.** ``train.rllib`` (RLlib's multi-agent PPO on its PettingZoo wrapper, one
   shared module, sampling in the driver) and ``train.ppo`` (SB3 PPO on the batched core's
   VecEnv) train for the same agent-steps; agent-steps per second of each, and their ratio.

Results go to ``benchmarks/results/ray_scaling.json`` and ``.md``. The machine is shared, so
read the ratios, not the absolute times.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

from benchmarks._util import atomic_write_text, machine_info

__all__ = ["main"]

RESULTS = Path(__file__).parent / "results"


def _spec(timesteps: int, episodes: int) -> dict:
    from train import sweep as S

    return {**S._DEFAULTS, "seeds": [0, 1], "comm_cost": [0.25, 0.5], "timesteps": timesteps,
            "episodes": episodes}  # fmt: skip


def overhead(timesteps: int, episodes: int, log=print) -> dict:
    """Plain loop vs ``train.sweep`` with 1 and 2 CPUs (the module docstring's part 1)."""
    import ray

    from train import sweep as S
    from train.ray_map import connect

    spec = _spec(timesteps, episodes)
    trials = S.trial_specs(spec)
    root = Path(tempfile.mkdtemp(prefix="ray_scaling_"))
    seed_dir = root / "reference"
    t0 = time.perf_counter()
    connect(num_cpus=1, log_to_driver=False)
    try:
        S._references(trials, seed_dir, 1, lambda m: None)
    finally:
        ray.shutdown()
    ref_seconds = time.perf_counter() - t0
    log(f"ray_scaling: reference in {ref_seconds:.0f} s")
    refs = S._references(trials, seed_dir, 1, lambda m: None)  # cached now: no Ray needed
    out = {"trials": len(trials), "timesteps": timesteps, "episodes": episodes,
           "reference_seconds": ref_seconds}  # fmt: skip

    t0 = time.perf_counter()
    rows_plain = [S.run_trial(t, refs[t["reference"]], root / "plain" / t["key"]) for t in trials]
    out["plain_loop_seconds"] = time.perf_counter() - t0
    log(f"ray_scaling: plain loop {out['plain_loop_seconds']:.1f} s")
    for cpus in (1, 2):
        d = root / f"ray{cpus}"
        d.mkdir()
        shutil.copytree(seed_dir / "references", d / "references")
        t0 = time.perf_counter()
        res = S.sweep(spec, d, num_cpus=cpus, verbose=0, log=lambda m: None)
        out[f"sweep_{cpus}cpu_seconds"] = time.perf_counter() - t0
        got = {r["key"]: r["return_mean"] for r in res["trials"]}
        out[f"sweep_{cpus}cpu_same_rows"] = got == {r["key"]: r["return_mean"] for r in rows_plain}
        log(f"ray_scaling: train.sweep with {cpus} CPU(s) {out[f'sweep_{cpus}cpu_seconds']:.1f} s")
    out["overhead_1cpu"] = out["sweep_1cpu_seconds"] / out["plain_loop_seconds"] - 1
    out["speedup_2cpu_vs_1cpu"] = out["sweep_1cpu_seconds"] / out["sweep_2cpu_seconds"]
    shutil.rmtree(root, ignore_errors=True)
    return out


def rllib_vs_sb3(timesteps: int, log=print) -> dict:
    """Agent-steps per second of ``train.rllib`` and ``train.ppo`` (part 2)."""
    from train import rllib as trl
    from train.ppo import PPOConfig
    from train.ppo import train as ppo_train

    root = Path(tempfile.mkdtemp(prefix="rllib_sb3_"))
    meta = trl.train({"action_mode": "threshold"}, timesteps=timesteps, out=root / "rllib",
                     log=None)  # fmt: skip
    t0 = time.perf_counter()
    ppo_train(PPOConfig(total_timesteps=timesteps, run_dir=str(root / "sb3"), overwrite=True,
                        progress_bar=False, baselines=False, eval_every=0,
                        checkpoint_every=0))  # fmt: skip
    sb3_seconds = time.perf_counter() - t0
    shutil.rmtree(root, ignore_errors=True)
    out = {"agent_steps": timesteps, "rllib_agent_steps": meta["agent_steps"],
           "rllib_seconds": meta["seconds"],
           "rllib_agent_steps_per_second": meta["agent_steps_per_second"],
           "sb3_seconds": sb3_seconds, "sb3_agent_steps_per_second": timesteps / sb3_seconds}
    out["sb3_over_rllib"] = out["sb3_agent_steps_per_second"] / out["rllib_agent_steps_per_second"]
    log(f"ray_scaling: RLlib {out['rllib_agent_steps_per_second']:.0f} agent-steps/s, SB3 "
        f"{out['sb3_agent_steps_per_second']:.0f} ({out['sb3_over_rllib']:.1f}x)")
    return out


def format_md(data: dict) -> str:
    o, r = data["overhead"], data["rllib_vs_sb3"]
    return "\n".join([
        f"# Ray scaling ({data['machine'].get('date', '')})", "",
        f"{o['trials']} trials of {o['timesteps']:,} agent-steps + {o['episodes']} held-out "
        "episodes each (reference computed once beforehand):", "",
        "| arm | wall (s) | vs plain loop |", "|---|---|---|",
        f"| plain loop (no Ray) | {o['plain_loop_seconds']:.1f} | 1.00 |",
        f"| train.sweep, 1 CPU | {o['sweep_1cpu_seconds']:.1f} | "
        f"{o['sweep_1cpu_seconds'] / o['plain_loop_seconds']:.2f} |",
        f"| train.sweep, 2 CPUs | {o['sweep_2cpu_seconds']:.1f} | "
        f"{o['sweep_2cpu_seconds'] / o['plain_loop_seconds']:.2f} |", "",
        f"Rows equal to the plain loop's: 1 CPU {o['sweep_1cpu_same_rows']}, 2 CPUs "
        f"{o['sweep_2cpu_same_rows']}.", "",
        f"RLlib PPO (PettingZoo wrapper): {r['rllib_agent_steps_per_second']:.0f} agent-steps/s; "
        f"SB3 PPO on the batched VecEnv: {r['sb3_agent_steps_per_second']:.0f} agent-steps/s "
        f"({r['sb3_over_rllib']:.1f}x), {r['agent_steps']:,} agent-steps each.", "",
    ])  # fmt: skip


def main(argv=None) -> dict:
    from navenv import log_to_stderr

    log_to_stderr()
    ap = argparse.ArgumentParser(prog="python -m benchmarks.ray_scaling",
                                 description=__doc__.split("\n\n")[0])  # fmt: skip
    ap.add_argument("--timesteps", type=int, default=20_000, help="agent-steps per trial")
    ap.add_argument("--episodes", type=int, default=20, help="held-out episodes per trial")
    ap.add_argument("--rllib-timesteps", type=int, default=32_000)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    data = {"machine": machine_info(), "overhead": overhead(args.timesteps, args.episodes),
            "rllib_vs_sb3": rllib_vs_sb3(args.rllib_timesteps)}  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "ray_scaling.json", json.dumps(data, indent=1) + "\n")
    atomic_write_text(args.out / "ray_scaling.md", format_md(data))
    print(format_md(data))
    return data


if __name__ == "__main__":
    main()
