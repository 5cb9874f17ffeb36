"""The main job: train a triggering policy briefly, compare it with the analytic baselines.

``python -m train`` (the README's first command) trains PPO on the paper scenario in
threshold mode, evaluates the learned policy with ``train.evaluate`` on held-out seeds against
sweeps of the event, decaying and state-dependent triggers plus periodic, centralized, always
and never, prints the table and the paired differences to the analytic lower envelope, and
writes ``pareto.png`` (broadcast rate against navigator-ideal error) and ``episode.png`` (one
episode's trajectories under the learned policy and under the paper's event trigger) in
``--out`` (default ``results/main``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from train.files import atomic_write, atomic_write_text

#: Analytic families swept for the envelope (first parameter log-spaced, others fixed).
SWEEPS = (
    "event:0.01..2:10",
    "decaying:0.01..1:8,1.0,0.5",
    "state:0.01..1:8,0.3",
)
#: Single analytic baselines shown as points.
BASELINES = ("event:0.4", "periodic:0.5", "centralized:0.2", "always", "never")


def episode_figure(model_path: Path, out: Path, seed: int) -> Path:
    """One episode under the learned policy and under Event(0.4), side by side, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agents.spec import make_policy
    from navenv.ncs_v0 import parallel_env
    from navenv.render import plot_trajectories

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), dpi=110, sharey=True)
    for ax, spec, title in ((axes[0], f"sb3:{model_path}", "learned (PPO)"),
                            (axes[1], "event:0.4", "event trigger, eps = 0.4")):  # fmt: skip
        env = parallel_env(render_mode="rgb_array")
        policy = make_policy(spec)
        obs, _ = env.reset(seed=seed)
        policy.bind(env)
        policy.reset(seed=seed)
        while env.agents:
            obs, *_ = env.step(policy.act_dict(obs, env))
        traj = env._trajectory()
        plot_trajectories(traj, ax=ax)
        n_b = len(traj.broadcasts)
        ax.set_title(f"{title}: {n_b} broadcasts")
    fig.tight_layout()
    path = out / "episode.png"
    atomic_write(path, lambda fh: fig.savefig(fh, format="png"))
    plt.close(fig)
    return path


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # The return first dips (towards large thresholds) and passes its start after about 600k.
    ap.add_argument("--timesteps", type=int, default=1_000_000, help="PPO agent-steps to train")
    ap.add_argument("--episodes", type=int, default=100, help="held-out evaluation episodes")
    ap.add_argument("--seed", type=int, default=0, help="training seed")
    ap.add_argument("--out", default="results/main", help="output folder (overwritten)")
    args = ap.parse_args(argv)

    from train.evaluate import envelope, format_envelope, format_table, pareto_plot, write_json
    from train.evaluate import evaluate as run_evaluation
    from train.ppo import PPOConfig, _json_default, train

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cfg = PPOConfig(total_timesteps=args.timesteps, seed=args.seed, run_dir=str(out / "ppo"),
                    overwrite=True, eval_every=10**12, checkpoint_every=10**12,
                    baselines=False)  # fmt: skip
    run_dir = train(cfg)
    t_train = time.perf_counter() - t0
    model = Path(run_dir) / "model.zip"
    learned = f"sb3:{model}"
    t1 = time.perf_counter()
    results = run_evaluation([learned, *BASELINES], episodes=args.episodes, sweeps=SWEEPS)
    env = envelope(results)
    t_eval = time.perf_counter() - t1
    print(format_table(results))
    print(format_envelope(results, env))
    write_json(results, out / "evaluation.json", env)
    pareto_plot(results, out / "pareto.png", env)
    episode_figure(model, out, seed=10**6)
    summary = {
        "train_seconds": t_train, "eval_seconds": t_eval, "timesteps": args.timesteps,
        "model": str(model), "learned": {k: results[learned][k] for k in (
            "broadcast_rate", "nav_ideal_error_mean", "return_mean", "envelope_difference")
            if k in results[learned]},
    }  # fmt: skip
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=_json_default))
    print(f"trained {args.timesteps} steps in {t_train:.0f} s, evaluated in {t_eval:.0f} s; "
          f"figures in {out}/pareto.png and {out}/episode.png")
    return summary


if __name__ == "__main__":
    main()
