"""The main job: train a triggering policy briefly, compare it with the tuned analytic triggers.

``python -m train`` (the README's first command) trains a triggering policy on the paper
scenario in threshold mode and evaluates it with ``train.evaluate`` on held-out seeds. The
default learner is ``train.es`` (``--trainer es``): evolution strategies on a small MLP that
corrects, per agent and instant, the threshold of the shipped front's threshold-mode point with
the best training return, observing the age of the held values. ``--trainer ppo`` trains
stable-baselines3 PPO instead. The learned policy is compared with

- the tuned analytic front shipped in ``train/fronts/paper.json`` (every family tuned in all
  its parameters by ``python -m train.tune``; its points are re-evaluated on the same
  episodes, so the differences are paired), interpolated at the learned policy's rate;
- the best analytic point at the learned policy's own rate (within 2 %), searched on training
  episodes from the front's points (``train.tune.tune_at_rate``) and evaluated on the same
  held-out episodes;
- the old one-parameter slices and single baselines (periodic, centralized, always, never).

It prints the table and the paired differences, and writes ``pareto.png`` (broadcast rate
against navigator-ideal error, with the rollout planner's front of
``train/fronts/paper_planner.json``), ``episode.png`` (one episode under the learned policy
and under the paper's event trigger) and ``summary.json`` in ``--out`` (default
``results/main``).
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import time
from pathlib import Path

from train.files import atomic_write, atomic_write_text, json_default

#: Single analytic baselines shown as points.
BASELINES = ("event:0.4", "periodic:0.5", "centralized:0.2", "always", "never")
#: Rates of the comparison table.
TABLE_RATES = (0.8, 1.2, 2.0, 5.0)
PLANNER_FILE = Path(__file__).parent / "fronts" / "paper_planner.json"


def episode_figure(learned: str, out: Path, seed: int, env_kwargs=None,
                   title: str = "learned") -> Path:
    """One episode under the learned policy (a policy name) and under Event(0.4), side by
    side, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agents.spec import make_policy
    from navenv.ncs_v0 import episode_on_core
    from navenv.render import plot_trajectories

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), dpi=110, sharey=True)
    for ax, spec, name in ((axes[0], learned, title),
                           (axes[1], "event:0.4", "event trigger, eps = 0.4")):  # fmt: skip
        # On the batched core, as the training and the evaluation: the run compiles one path.
        traj = episode_on_core(make_policy(spec), seed, **(env_kwargs or {}))
        plot_trajectories(traj, ax=ax)
        n_b = len(traj.broadcasts)
        ax.set_title(f"{name}: {n_b} broadcasts")
    fig.tight_layout()
    path = out / "episode.png"
    atomic_write(path, lambda fh: fig.savefig(fh, format="png"))
    plt.close(fig)
    return path


def load_planner(path=PLANNER_FILE, env_kwargs=None, front_path=None) -> dict | None:
    """The planner's front file (``python -m train.planner --write``), or None when absent or
    made for another env or another front (it is keyed by both: its bases and its differences
    are the front's)."""
    from train.front import default_front_path, env_key, front_digest

    env_kwargs = env_kwargs or {"scenario": "paper"}
    path = Path(path)
    if not path.exists():
        return None
    data = json.loads(path.read_text())
    if data.get("key") != env_key(env_kwargs):
        return None
    front = json.loads(Path(front_path or default_front_path(env_kwargs)).read_text())
    if data.get("front_sha256") != front_digest(front):
        return None
    return data


def comparison(learned: str, *, episodes: int = 100, env_kwargs=None,
               target_episodes: int = 48, threads: int = 2) -> dict:
    """The learned policy ``learned`` (a policy name) against the tuned front, the old slices
    and the baselines on held-out episodes; returns results, envelopes and the summary."""
    import warnings

    from train.evaluate import EVAL_SEED, compare_with_front, envelope, evaluate
    from train.front import default_front_path, load_front
    from train.tune import level_slice, one_parameter_slices, own_rate_comparison
    from train.tune import tune_at_rate

    env_kwargs = env_kwargs or {"scenario": "paper"}
    data = load_front(default_front_path(env_kwargs), env_kwargs)
    results, env = compare_with_front([learned, *BASELINES], episodes, EVAL_SEED,
                                      threads=threads, **env_kwargs)  # fmt: skip
    old = envelope(results, one_parameter_slices())
    lr = results[learned]
    out = {"learned": {k: lr[k] for k in ("broadcast_rate", "nav_ideal_error_mean",
                                          "return_mean") if k in lr}}  # fmt: skip
    out["learned"]["envelope_difference"] = lr["envelope_difference"]
    out["learned"]["one_parameter_difference"] = old.paired_difference(lr)
    # The best return of any analytic point evaluated here, at the env's weights.
    out["best_analytic_return"] = lr["best_analytic_return"]
    if target_episodes:
        rate = float(lr["broadcast_rate"])
        t0 = time.perf_counter()
        best = tune_at_rate(env_kwargs, rate, data, episodes=target_episodes, threads=threads,
                            progress=None)  # fmt: skip
        if best is not None:
            from train.families import FAMILIES, policy_name

            name = policy_name(FAMILIES[best.label.split("/")[0]], best.params)
            level = [name, *(n for n in level_slice(best) if n != name)]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                results.update(evaluate([n for n in level if n not in results], episodes,
                                        EVAL_SEED, threads=threads, **env_kwargs))  # fmt: skip
            own = own_rate_comparison(lr, results, name, level)
            out["at_own_rate"] = {"policy": name, "train_rate": best.rate,
                                  "heldout_rate": results[name]["broadcast_rate"],
                                  "difference": own["matched"], "level_slice": own["slice"],
                                  "level_policies": level,
                                  "seconds": time.perf_counter() - t0}  # fmt: skip
    out["table"] = rate_table(results, env, old, learned)
    return {"results": results, "envelope": env, "old": old, "summary": out, "front": data}


def rate_table(results: dict, env, old, learned: str) -> list[dict]:
    """Rows at TABLE_RATES: the old one-parameter envelope, the tuned envelope, the planner (from
    its file, at the rate it reached nearest), and the learned policy's own point."""
    planner = load_planner()
    rows = []
    for r in TABLE_RATES:
        row = {"rate": r, "one_parameter": old.at(r)[0], "tuned": env.at(r)[0]}
        if planner:
            near = min(planner["rows"], key=lambda p: abs(math.log(p["rate"] / r)))
            if abs(math.log(near["rate"] / r)) <= math.log(1.3):
                d = near["envelope_difference"]
                row["planner"] = {"rate": near["rate"], "error": near["error"],
                                  "relative": d.get("relative")}  # fmt: skip
        rows.append(row)
    return rows


def format_summary(s: dict, learned: str) -> str:
    """The main job's summary ``s`` as the lines it prints."""
    from train.tune import format_difference

    lines = []
    lr = s["learned"]
    d = lr["envelope_difference"]
    if d.get("mean") is not None:
        lo, hi = d["ci95"]
        lines.append(f"learned {learned}: rate {lr['broadcast_rate']:.4g} /s, error "
                     f"{lr['nav_ideal_error_mean']:.5g}; against the tuned envelope at its rate "
                     f"({d['envelope_error']:.5g}): {d['mean']:+.4g} [{lo:+.4g}, {hi:+.4g}] "
                     f"({100 * d['relative']:+.1f} %)")  # fmt: skip
    o = lr["one_parameter_difference"]
    if o.get("mean") is not None:
        lines.append(f"  against the old one-parameter envelope: {100 * o['relative']:+.1f} %")
    if "at_own_rate" in s:
        a = s["at_own_rate"]
        dd = a["difference"]
        lines.append(f"  against the best analytic point at its own training-episode rate "
                     f"({a['policy']}, held-out rate {a['heldout_rate']:.4g}): {dd['mean']:+.4g} "
                     f"[{dd['ci95'][0]:+.4g}, {dd['ci95'][1]:+.4g}] "
                     f"({100 * dd['relative']:+.1f} %)")  # fmt: skip
        lines.append(f"  against that point's level slice at the same held-out rate: "
                     f"{format_difference(a['level_slice'])}")
    b = s["best_analytic_return"]
    lines.append(f"  return {lr['return_mean']:.4g}; best analytic return {b['return']:.4g} "
                 f"({b['policy']})")  # fmt: skip
    lines.append("")
    lines.append(f"{'rate':>6}  {'one-parameter':>14}  {'tuned':>9}  {'planner':>24}")
    for row in s["table"]:
        p = row.get("planner")
        ptxt = (f"{p['error']:.4f} at {p['rate']:.3g} ({100 * p['relative']:+.1f} %)"
                if p and p.get("relative") is not None else "-")
        lines.append(f"{row['rate']:6.2f}  {row['one_parameter']:14.4f}  {row['tuned']:9.4f}  "
                     f"{ptxt:>24}")  # fmt: skip
    return "\n".join(lines)


def es_base(front: dict) -> str:
    """The residual ES's base rule: the shipped front's threshold-mode point with the best
    *training* return (held-out numbers never choose anything)."""
    pts = [e for e in front["curves"]["tuned"] if e["policy"].endswith("@threshold")]
    if not pts:
        raise ValueError("the front file has no threshold-mode point to start the ES from")
    return max(pts, key=lambda e: e["train"]["return"])["policy"].removesuffix("@threshold")


def train_es(args, out: Path, env_kwargs: dict) -> tuple[str, dict]:
    """The residual ES learner (``train.es``) from the front's best threshold-mode point;
    returns the policy name and what the summary records."""
    from train.es import ESConfig, train
    from train.front import default_front_path, load_front

    front = load_front(default_front_path(env_kwargs), env_kwargs)
    base = args.base or es_base(front)
    extra = {k: v for k, v in env_kwargs.items() if k != "scenario"}
    cfg = ESConfig(generations=args.generations, population=args.population,
                   episodes=args.es_episodes, hidden=[32], base=base, seed=args.seed,
                   env_kwargs=extra, threads=2, eval_every=args.eval_every,
                   eval_episodes=args.eval_episodes, run_dir=str(out / "es"))  # fmt: skip
    run = train(cfg, log=lambda m: print(m, flush=True))
    log = json.loads((run / "log.json").read_text())
    return f"torch:{run}", {"trainer": "es", "base": base, "generations": args.generations,
                            "agent_steps": log["agent_steps"], "model": str(run / "policy.pt"),
                            "best_generation": log["best_generation"]}  # fmt: skip


def train_ppo(args, out: Path) -> tuple[str, dict]:
    """SB3 PPO (``train.ppo``); returns the policy name and what the summary records."""
    from train.ppo import PPOConfig, train

    cfg = PPOConfig(total_timesteps=args.timesteps, seed=args.seed, run_dir=str(out / "ppo"),
                    overwrite=True, eval_every=10**12, checkpoint_every=10**12,
                    baselines=False)  # fmt: skip
    model = Path(train(cfg)) / "model.zip"
    return f"sb3:{model}", {"trainer": "ppo", "agent_steps": args.timesteps,
                            "timesteps": args.timesteps, "model": str(model)}  # fmt: skip


#: The ES trainer's flags and their defaults (``--trainer es``).
ES_DEFAULTS = {"generations": 40, "population": 48, "es_episodes": 32, "eval_every": 10,
               "eval_episodes": 200, "base": None}  # fmt: skip
#: Training episodes of the search at the learned rate (``train.tune.tune_at_rate``), and the
#: held-out episodes below which it is skipped unless asked for. The learned policy's margin
#: against its point's slice has differed from the margin against the tuned envelope by 0.2-1.2
#: points where measured (the main job -4.2 % against -3.0 %; an ES seed -4.5 % against -4.7 %,
#: the same front), inside the paired CI of fewer episodes (+-14 % at 10, about +-3 % at 50); at
#: 10 episodes it is most of the run.
TARGET_EPISODES, TARGET_MIN_HELDOUT = 48, 50
#: The PPO trainer's (``--trainer ppo``). The return first dips (towards large thresholds)
#: and passes its start after about 600k agent-steps.
PPO_DEFAULTS = {"timesteps": 1_000_000}


def main(argv=None) -> dict:
    """The main job: train, compare with the tuned front, write the summary and figures."""
    ap = argparse.ArgumentParser(prog="python -m train", description=__doc__.splitlines()[0])
    ap.add_argument("--trainer", choices=("es", "ppo"), default="es",
                    help="es (default): evolution strategies on a residual MLP over the tuned "
                    "front's best threshold rule (train.es); ppo: stable-baselines3 PPO "
                    "(train.ppo)")
    ap.add_argument("--episodes", type=int, default=100, help="held-out evaluation episodes")
    ap.add_argument("--seed", type=int, default=0, help="training seed")
    ap.add_argument("--out", default="results/main", help="output folder (overwritten)")
    ap.add_argument("--target-episodes", type=int, default=None,
                    help="training episodes of the search for the best analytic point at the "
                    f"learned policy's own rate (0: skip it; default {TARGET_EPISODES} when "
                    f"--episodes is {TARGET_MIN_HELDOUT} or more, else 0: the difference of "
                    "a point or so that it makes is inside the CI of fewer held-out episodes)")
    # Each trainer's flags default to None here and get their values once the trainer is
    # known, so that a flag of the other trainer is refused instead of silently ignored.
    es = ap.add_argument_group("--trainer es")
    es.add_argument("--generations", type=int, help="ES generations (40)")
    es.add_argument("--population", type=int, help="perturbations per generation (48)")
    es.add_argument("--es-episodes", type=int, help="training episodes per perturbation (32)")
    es.add_argument("--eval-every", type=int,
                    help="generations between validations (training seeds; 10)")
    es.add_argument("--eval-episodes", type=int, help="validation episodes (200)")
    es.add_argument("--base", help="the analytic threshold rule the MLP corrects (default: the "
                    "shipped front's threshold-mode point with the best training return)")
    ppo = ap.add_argument_group("--trainer ppo")
    ppo.add_argument("--timesteps", type=int, help="PPO agent-steps to train (1000000)")
    args = ap.parse_args(argv)
    own, other = ((ES_DEFAULTS, PPO_DEFAULTS) if args.trainer == "es"
                  else (PPO_DEFAULTS, ES_DEFAULTS))  # fmt: skip
    for key in other:
        if getattr(args, key) is not None:
            flag = "--" + key.replace("_", "-")
            ap.error(f"{flag}: a flag of --trainer {'ppo' if other is PPO_DEFAULTS else 'es'}, "
                     f"which this run (--trainer {args.trainer}) does not use; drop it, or "
                     f"add --trainer {'ppo' if other is PPO_DEFAULTS else 'es'}")  # fmt: skip
    for key, value in own.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    if args.target_episodes is None:
        args.target_episodes = TARGET_EPISODES if args.episodes >= TARGET_MIN_HELDOUT else 0
        if not args.target_episodes:
            print(f"(the search for the best analytic point at the learned rate is skipped with "
                  f"fewer than {TARGET_MIN_HELDOUT} held-out episodes; --target-episodes "
                  f"{TARGET_EPISODES} runs it)", flush=True)  # fmt: skip
    from navenv._warmup import start_precompile

    # Training, evaluation and figures all run the batched core: a first run compiles its
    # kernel and generated step side by side (a warm cache: nothing), while this process
    # imports the trainer (torch, SB3: seconds).
    compiling = start_precompile(paths=("batch",))
    for module in ("train.evaluate", f"train.{args.trainer}"):
        importlib.import_module(module)
    if compiling is not None:
        compiling.join()

    from train.evaluate import format_table, pareto_plot, write_json

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # The ES actor reads the age of the held values (it learned better with it).
    env_kwargs = {"scenario": "paper", **({"observe_age": True} if args.trainer == "es" else {})}
    t0 = time.perf_counter()
    if args.trainer == "es":
        learned, trained = train_es(args, out, env_kwargs)
    else:
        learned, trained = train_ppo(args, out)
    t_train = time.perf_counter() - t0
    t1 = time.perf_counter()
    cmp = comparison(learned, episodes=args.episodes, env_kwargs=env_kwargs,
                     target_episodes=args.target_episodes)  # fmt: skip
    t_eval = time.perf_counter() - t1
    results, env = cmp["results"], cmp["envelope"]
    shown = {n: results[n] for n in [learned, *BASELINES] if n in results}
    if "at_own_rate" in cmp["summary"]:
        shown[cmp["summary"]["at_own_rate"]["policy"]] = results[cmp["summary"]["at_own_rate"][
            "policy"]]
    print(format_table(shown))
    print()
    print(format_summary(cmp["summary"], learned))
    write_json(results, out / "evaluation.json", env)
    planner = load_planner()
    extra = []
    if planner:
        rows = sorted(planner["rows"], key=lambda p: p["rate"])
        extra = [("rollout planner (full information)", [p["rate"] for p in rows],
                  [p["error"] for p in rows])]
    own = cmp["summary"].get("at_own_rate", {})
    # The level slice is a reference for the number above, not points of the plot.
    hidden = set(own.get("level_policies", ())) - {own.get("policy")}
    pareto_plot({n: r for n, r in results.items() if n not in hidden}, out / "pareto.png", env,
                extra=extra)  # fmt: skip
    episode_figure(learned, out, seed=10**6, env_kwargs=env_kwargs,
                   title=f"learned ({args.trainer.upper()})")  # fmt: skip
    summary = {"train_seconds": t_train, "eval_seconds": t_eval, **trained, **cmp["summary"]}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=json_default))
    print(f"trained ({args.trainer}, {trained['agent_steps']:,d} agent-steps) in {t_train:.0f} s, "
          f"evaluated in {t_eval:.0f} s; figures in {out}/pareto.png and {out}/episode.png")
    return summary
