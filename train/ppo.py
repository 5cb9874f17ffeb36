"""Train one PPO policy (stable-baselines3) shared by every agent of the ncs_v0 network.

``python -m train.ppo [--config FILE.toml] [--total-timesteps N] [--seed S] [--run-dir DIR] ...``

Every field of :class:`PPOConfig` is a command-line flag (``--total-timesteps`` for
``total_timesteps``; booleans as ``--normalize / --no-normalize``; ``--help`` lists them with
their documentation). ``--config FILE`` reads a TOML file whose top-level keys are field names
(``env_kwargs`` a table); the command line overrides it, and it overrides the defaults.

The environment is :class:`train.vecenv.NCSVecEnv` over one batched core with ``num_envs``
copies, each agent of each copy an SB3 sub-env, wrapped in ``VecMonitor`` and, with
``normalize``, ``VecNormalize`` (observations and rewards). The run folder holds:

=====================  ===========================================================
``config.json``        the resolved configuration (a :class:`PPOConfig`, env defaults filled)
``run.json``           environment keywords, observation layout, library versions
``seed.txt``           the seed
``model.zip``          the final model (``PPO.load``)
``vecnormalize.pkl``   the final normalisation statistics (with ``normalize``)
``evaluations.json``   every periodic evaluation (held-out seeds, deterministic policy)
``baselines.json``     the constant-eps and analytic baselines on the same episodes
``checkpoints/``       ``model_<steps>_steps.zip`` (+ ``vecnormalize_<steps>_steps.pkl``): the
                       weights; ``resume_<steps>_steps.pkl``: everything to resume from
``tb/``                TensorBoard logs (``eval/*`` holds the periodic evaluations)
=====================  ===========================================================

Files are written atomically (a temporary file, then ``os.replace``). Two runs with the same
configuration on the same machine give bit-identical parameters.

**Evaluation.** At the start, every ``eval_every`` timesteps and at the end, the deterministic
policy (the live model, observations normalised by the live VecNormalize statistics) runs
``eval_episodes`` held-out episodes through :func:`train.evaluate.run_episodes` on an
evaluation core of its own (episode b seeded ``eval_seed + b``, the same episodes every time;
the training env and the global random generators are not touched). Each entry of
``evaluations.json`` is ``timesteps`` and :func:`train.evaluate.summarize`'s metrics, under
train.evaluate's names: ``return_mean``, ``broadcast_rate``, ``nav_ideal_error_mean``,
``nav_ideal_error_max``, ``nav_ideal_error_transient`` / ``_steady`` (split at
``train.evaluate.TRANSIENT`` = 2 s), ``real_nav_error_mean``, ... each with its 95% interval
``*_ci95``, and ``diverged_fraction``; the scalars are logged as ``eval/<name>``. The baselines
(``baselines`` on) are :func:`train.evaluate.evaluate` of sweeps on the same episodes: the
constant-threshold event trigger on a grid over ``[eps_min, eps_max]`` in the run's action
mode (``rows``, the best by return as ``best``) and ``baseline_sweeps`` (``analytic``, the best
as ``best_analytic``), each row with the same metrics.

**Checkpoints and resuming.** Every ``checkpoint_every`` timesteps, at the first rollout
boundary after that many (after PPO's update, before the next rollout is collected, where
nothing is in flight), the run writes the model (and VecNormalize) for users who want the
weights, then ``resume_<steps>_steps.pkl``: one self-contained file (a header with a SHA-256
digest, then a pickle) that holds the model and optimizer, PPO's counters, last observation and
episode buffers, the whole VecEnv stack (the core's copies, random generators and counters,
VecMonitor's accumulators, VecNormalize's statistics and running returns), the Python, NumPy
and torch random states, the evaluation history and SB3's pending log values. ``--resume-from
CHECKPOINT`` (that file, its ``model_<steps>_steps.zip``, or a run folder for its newest
checkpoint) continues the run to ``total_timesteps``, by default in the checkpoint's run folder;
it ends with parameters, optimizer state, evaluations and checkpoints bit-identical to the run
that was never stopped. On the command line the other fields default to the checkpoint's
configuration; the fields that shape training must equal it (``CheckpointError`` names the
ones that differ). A checkpoint is a pickle: resume only from files you trust.

The configuration, its command line and TOML files are :mod:`train.ppo_config`; the checkpoint
file and the state in it :mod:`train.ppo_checkpoint`; this module is the training loop, and
re-exports their public names.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import importlib.util
import io
import json
import math
import pickle
import random
import shutil
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from agents.sb3 import SB3Policy
from navenv.errors import InvalidArgumentError
from train.evaluate import TRANSIENT, evaluate, run_episodes, summarize
from train.files import atomic_write, json_default
from train.ppo_checkpoint import (
    CheckpointError,
    CheckpointNotFoundError,
    _check_resumable,
    _checkpoint_run_dir,
    _checkpoint_state,
    _restore,
    _write_checkpoint,
    load_checkpoint,
)
from train.ppo_config import (
    PPOConfig,
    _checkpoint_defaults,
    build_parser,
    env_kwargs,
    load_config_file,
    parse_config,
)
from train.ppo_config import DEFAULT_SWEEPS, EVAL_SEED, field_docs  # noqa: F401 - as before

__all__ = [
    "CheckpointError",
    "CheckpointNotFoundError",
    "PPOConfig",
    "analytic_baselines",
    "build_parser",
    "env_kwargs",
    "load_checkpoint",
    "load_config_file",
    "main",
    "parse_config",
    "resume",
    "train",
]

#: Files and folders a run writes; ``--overwrite`` removes exactly these from the run folder.
RUN_ARTIFACTS = ("config.json", "run.json", "seed.txt", "model.zip", "vecnormalize.pkl",
                 "evaluations.json", "baselines.json", "checkpoints", "tb")  # fmt: skip
#: Grid points of the constant-eps baseline (the event trigger over [eps_min, eps_max]).
CONST_EPS_POINTS = 15


# -- environment --------------------------------------------------------------------------------
def _make_core(cfg: PPOConfig, num_envs: int, autoreset: bool):
    from navenv.env_core import NCSCore

    try:
        kw = env_kwargs(cfg)  # a scenario piece the scenario does not take is refused here
    except InvalidArgumentError as exc:
        raise ValueError(f"environment configuration: {exc}, or --scenario none to build the "
                         "network from the pieces") from exc  # fmt: skip
    try:
        return NCSCore(num_envs, autoreset=autoreset, threads=cfg.threads, **kw)
    except TypeError as exc:
        raise ValueError(f"environment configuration {kw}: {exc}") from exc


def _resolved(cfg: PPOConfig, core, run_dir: Path) -> PPOConfig:
    c = core.cfg
    return dataclasses.replace(
        cfg, run_dir=str(run_dir), decision_period=c.decision_period, max_cycles=c.max_cycles,
        comm_cost=c.comm_cost, error_weight=c.error_weight,
    )  # fmt: skip


# -- evaluation (train.evaluate) ----------------------------------------------------------------
class _LiveObsNormalization:
    """What :class:`agents.sb3.SB3Policy` reads of a VecNormalize (``obs_rms``,
    ``normalize_obs``), from the training env's live one. SB3Policy sets ``training = False``
    on what it is given: here on this view, so the training statistics keep updating."""

    training = False

    def __init__(self, vecnorm) -> None:
        self._vecnorm = vecnorm

    @property
    def obs_rms(self):
        return self._vecnorm.obs_rms

    def normalize_obs(self, obs):
        return self._vecnorm.normalize_obs(obs)


def _evaluate_model(model, vecnorm, core, seed: int) -> dict:
    """train.evaluate's metrics (``summarize``) of ``model``'s deterministic policy, its
    observations normalised by ``vecnorm`` (None: none), on one episode of every copy of the
    evaluation ``core`` (``autoreset=False``, reset with ``seed``)."""
    view = None if vecnorm is None else _LiveObsNormalization(vecnorm)
    policy = SB3Policy(model, vecnormalize=view, name="ppo")
    return summarize(run_episodes(policy, core, seed, transient=TRANSIENT))


def _evaluate_sweeps(cfg: PPOConfig, sweeps) -> dict:
    """``{name: result}`` of :func:`train.evaluate.evaluate` for ``sweeps`` on the run's
    evaluation episodes, at its environment keywords (reward weights included)."""
    kw = env_kwargs(cfg)
    kw.pop("action_mode")  # each sweep runs in its own (or its family's preferred) mode
    return evaluate([], episodes=cfg.eval_episodes, seed=cfg.eval_seed, sweeps=list(sweeps),
                    transient=TRANSIENT, threads=cfg.threads, **kw)  # fmt: skip


def _row(name: str, result: dict) -> dict:
    """A baseline row: the policy, its action mode and the metrics of a periodic evaluation."""
    return {"policy": name, "action_mode": result["action_mode"],
            **summarize(result["per_episode"])}  # fmt: skip


def _constant_eps_sweep(cfg: PPOConfig, core) -> str:
    """The constant-threshold event trigger at ``CONST_EPS_POINTS`` log-spaced eps over the
    env's ``[eps_min, eps_max]``, in the run's action mode, as a train.evaluate sweep (threshold
    mode: the constant action of eps; broadcast mode: a broadcast at a decision instant iff
    ``||gap||_inf >= eps``)."""
    lo, hi = float(core.cfg.eps_min), float(core.cfg.eps_max)
    # The grid points are named with 4 significant digits (agents.spec.sweep_names), and
    # threshold mode refuses an eps outside [eps_min, eps_max]: keep the rounded ends inside.
    if float(f"{lo:.4g}") < lo:
        lo *= 1 + 1e-3
    if float(f"{hi:.4g}") > hi:
        hi *= 1 - 1e-3
    return f"event:{lo!r}..{hi!r}:{CONST_EPS_POINTS}@{cfg.action_mode}"


def analytic_baselines(cfg: PPOConfig) -> dict | None:
    """``cfg.baseline_sweeps`` evaluated by ``train.evaluate`` on the evaluation episodes at
    the run's reward weights (each family in its preferred action mode): ``{name: metrics}``,
    or None when there are none or train.evaluate fails (a warning says why)."""
    if not cfg.baseline_sweeps:
        return None
    try:
        res = _evaluate_sweeps(cfg, cfg.baseline_sweeps)
    except Exception as exc:  # a baseline must never stop a training run
        warnings.warn(f"analytic baselines skipped: train.evaluate failed ({exc!r})",
                      stacklevel=2)  # fmt: skip
        return None
    return {name: _row(name, r) for name, r in res.items()}


def _baselines(cfg: PPOConfig, eval_core) -> dict:
    """Every baseline of a run (``baselines.json``); empty without ``cfg.baselines``."""
    if not cfg.baselines:
        return {}
    res = _evaluate_sweeps(cfg, [_constant_eps_sweep(cfg, eval_core)])
    rows = [{"eps": float(r["params"][0]), **_row(name, r)} for name, r in res.items()]
    out: dict[str, Any] = {
        "seed": cfg.eval_seed,
        "episodes": cfg.eval_episodes,
        "transient": TRANSIENT,
        "best": max(rows, key=lambda r: r["return_mean"]),
        "rows": rows,
    }
    analytic = analytic_baselines(cfg)
    if analytic:
        name = max(analytic, key=lambda k: analytic[k]["return_mean"])
        out["best_analytic"] = analytic[name]
        out["analytic"] = analytic
    return out


# -- files --------------------------------------------------------------------------------------
_atomic_write = atomic_write  # the run folder's files are all written atomically


def _write_json(path: Path, obj) -> None:
    text = json.dumps(_nan_to_none(obj), indent=2, default=json_default, allow_nan=False)
    text += "\n"
    _atomic_write(path, lambda fh: fh.write(text.encode()))


def _nan_to_none(o):
    """Strict JSON: non-finite floats become null."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _nan_to_none(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_nan_to_none(v) for v in o]
    return o


def _save_model(model, path: Path) -> None:
    _atomic_write(path, model.save)


def _save_vecnormalize(vecnorm, path: Path) -> None:
    _atomic_write(path, lambda fh: pickle.dump(vecnorm, fh))


def _default_run_dir(cfg: PPOConfig) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{cfg.scenario or 'network'}-{cfg.action_mode}-s{cfg.seed}-{stamp}"


def _prepare_run_dir(run_dir: Path, overwrite: bool) -> None:
    if run_dir.exists() and not run_dir.is_dir():
        raise FileExistsError(f"run dir {str(run_dir)!r} exists and is not a folder")
    if run_dir.is_dir() and any(run_dir.iterdir()):
        if not overwrite:
            raise FileExistsError(
                f"run dir {str(run_dir)!r} exists and is not empty; choose another --run-dir or "
                "pass --overwrite to replace the earlier run's files"
            )
        for name in RUN_ARTIFACTS:
            p = run_dir / name
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
    run_dir.mkdir(parents=True, exist_ok=True)


def _versions() -> dict:
    import gymnasium
    import stable_baselines3
    import torch

    import navenv

    return {"python": sys.version.split()[0], "numpy": np.__version__, "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__,
            "gymnasium": gymnasium.__version__,
            "navenv": getattr(navenv, "__version__", "unknown")}  # fmt: skip


# -- callbacks ----------------------------------------------------------------------------------
def _callbacks(cfg: PPOConfig, run_dir: Path, eval_core, vecnorm_getter, baselines: dict,
               run_info: dict):  # fmt: skip
    from stable_baselines3.common.callbacks import BaseCallback

    class PeriodicEval(BaseCallback):
        """Deterministic evaluation on held-out seeds every ``eval_every`` timesteps."""

        def __init__(self):
            super().__init__()
            self.history: list[dict] = []
            self._last = 0
            self.resumed = False  # a resumed run evaluated its start before the checkpoint

        def _on_training_start(self) -> None:
            if not self.resumed:
                self.evaluate()

        def _on_step(self) -> bool:
            if cfg.eval_every and self.num_timesteps - self._last >= cfg.eval_every:
                self.evaluate()
            return True

        def evaluate(self) -> dict:
            self._last = self.num_timesteps
            res = {
                "timesteps": int(self.num_timesteps),
                **_evaluate_model(self.model, vecnorm_getter(), eval_core, cfg.eval_seed),
            }
            self.history.append(res)
            for k, v in res.items():
                if k != "timesteps" and isinstance(v, float) and math.isfinite(v):
                    self.logger.record(f"eval/{k}", v)
            const, analytic = baselines.get("best"), baselines.get("best_analytic")
            if const is not None:
                self.logger.record("eval/baseline_const_eps_return", const["return_mean"])
                self.logger.record("eval/baseline_const_eps", const["eps"])
                self.logger.record("eval/return_minus_const_eps",
                                   res["return_mean"] - const["return_mean"])  # fmt: skip
            if analytic is not None:
                self.logger.record("eval/baseline_analytic_return", analytic["return_mean"])
                self.logger.record("eval/return_minus_analytic",
                                   res["return_mean"] - analytic["return_mean"])  # fmt: skip
            self.logger.dump(self.num_timesteps)
            _write_json(run_dir / "evaluations.json", self.history)
            return res

    class AtomicCheckpoint(BaseCallback):
        """Every ``checkpoint_every`` timesteps, at the next rollout boundary (after the update,
        before the next rollout): the model (and VecNormalize) for their weights, then the
        resumable checkpoint; each file written atomically, the resumable one last."""

        def __init__(self):
            super().__init__()
            self._last = 0
            self.pending_log: dict | None = None  # a resumed run's log values not yet dumped

        def _on_training_start(self) -> None:
            if self.pending_log is not None:
                lg = self.logger
                lg.name_to_value.update(self.pending_log["name_to_value"])
                lg.name_to_count.update(self.pending_log["name_to_count"])
                lg.name_to_excluded.update(self.pending_log["name_to_excluded"])
                self.pending_log = None

        def _on_step(self) -> bool:
            return True

        def _on_rollout_start(self) -> None:
            if cfg.checkpoint_every and self.num_timesteps - self._last >= cfg.checkpoint_every:
                self._last = self.num_timesteps
                self.save()

        def save(self) -> None:
            folder = run_dir / "checkpoints"
            folder.mkdir(exist_ok=True)
            n = self.num_timesteps
            buf = io.BytesIO()
            self.model.save(buf)
            model_zip = buf.getvalue()
            _atomic_write(folder / f"model_{n}_steps.zip", lambda fh: fh.write(model_zip))
            vn = vecnorm_getter()
            if vn is not None:
                _save_vecnormalize(vn, folder / f"vecnormalize_{n}_steps.pkl")
            state = _checkpoint_state(
                self.model, model_zip, n, config=cfg.to_dict(), run_info=run_info,
                baselines=baselines, logger=self.logger,
                callbacks={"eval_history": evaluator.history, "eval_last": evaluator._last,
                           "checkpoint_last": self._last},
            )  # fmt: skip
            _write_checkpoint(folder / f"resume_{n}_steps.pkl", state)

    evaluator, checkpointer = PeriodicEval(), AtomicCheckpoint()
    return evaluator, checkpointer


# -- training -----------------------------------------------------------------------------------
def seed_everything(seed: int, torch_threads: int) -> None:
    """Python, NumPy (global), torch and SB3's generators; torch's thread count."""
    import torch
    from stable_baselines3.common.utils import set_random_seed

    torch.set_num_threads(torch_threads)
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    set_random_seed(seed)


def _make_venv(cfg: PPOConfig, core):
    """``(VecMonitor(NCSVecEnv(core)) [in VecNormalize], the VecNormalize or None)``."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from train.vecenv import NCSVecEnv

    venv = VecMonitor(NCSVecEnv(core=core))
    vecnorm = None
    if cfg.normalize:
        vecnorm = venv = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=cfg.gamma)
    return venv, vecnorm


def _make_model(cfg: PPOConfig, venv, run_dir: Path):
    from stable_baselines3 import PPO

    policy_kwargs: dict[str, Any] = {"net_arch": list(cfg.net_arch)}
    if cfg.action_mode == "threshold":
        policy_kwargs["log_std_init"] = cfg.log_std_init
    return PPO(
        "MlpPolicy", venv, learning_rate=cfg.learning_rate, n_steps=cfg.n_steps,
        batch_size=cfg.batch_size, n_epochs=cfg.n_epochs, gamma=cfg.gamma,
        gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range, ent_coef=cfg.ent_coef,
        vf_coef=cfg.vf_coef, max_grad_norm=cfg.max_grad_norm, policy_kwargs=policy_kwargs,
        tensorboard_log=str(run_dir / "tb"), seed=cfg.seed, device=cfg.device,
        verbose=cfg.verbose,
    )  # fmt: skip


def train(cfg: PPOConfig) -> Path:
    """Train PPO for ``cfg`` (or resume ``cfg.resume_from``); returns the run folder (see the
    module docstring)."""
    cfg = dataclasses.replace(cfg).validate()
    # A checkpoint to resume from is read (and so checked) before anything else.
    state = load_checkpoint(cfg.resume_from) if cfg.resume_from is not None else None

    # Build (and so validate) the environments before touching the run folder.
    core = _make_core(cfg, cfg.num_envs, autoreset=True)
    eval_core = _make_core(cfg, cfg.eval_episodes, autoreset=False)
    if cfg.run_dir is not None:
        run_dir = Path(cfg.run_dir)
    elif state is not None:
        run_dir = _checkpoint_run_dir(Path(state["path"]))
    else:
        run_dir = _default_run_dir(cfg)
    cfg = _resolved(cfg, core, run_dir)
    if state is None:
        _prepare_run_dir(run_dir, cfg.overwrite)
    else:
        _check_resumable(cfg, state)
        if run_dir.resolve() == _checkpoint_run_dir(Path(state["path"])).resolve():
            run_dir.mkdir(parents=True, exist_ok=True)  # in place: keep the run's files
        else:
            _prepare_run_dir(run_dir, cfg.overwrite)
    run_cfg = dataclasses.replace(cfg, resume_from=None)  # the run's configuration
    _write_json(run_dir / "config.json", run_cfg.to_dict())
    _atomic_write(run_dir / "seed.txt", lambda fh: fh.write(f"{cfg.seed}\n".encode()))
    if state is None:
        run_info = {
            "env_kwargs": env_kwargs(cfg), "num_agents": core.N, "copies": core.B,
            "sub_envs": core.B * core.N, "observation_fields": core.layout.names,
            "observation_size": core.obs_dim, "horizon": core.cfg.horizon,
            "started": _dt.datetime.now().isoformat(timespec="seconds"), "versions": _versions(),
        }  # fmt: skip
    else:
        resumes = [*state["run_info"].get("resumes", []),
                   {"checkpoint": state["path"], "timesteps": state["num_timesteps"],
                    "at": _dt.datetime.now().isoformat(timespec="seconds"),
                    "versions": _versions()}]  # fmt: skip
        run_info = {**state["run_info"], "resumes": resumes}
    _write_json(run_dir / "run.json", run_info)

    # Baselines first: whatever generators they touch are seeded again below (a resumed run
    # has them in its checkpoint).
    baselines = _baselines(cfg, eval_core) if state is None else state["baselines"]
    if baselines:
        _write_json(run_dir / "baselines.json", baselines)

    # One block seeds everything (PPO(seed=...) seeds SB3, the action space and the env again);
    # a resumed run builds the same objects, then restores the checkpoint into them.
    seed_everything(cfg.seed, cfg.torch_threads)
    venv, vecnorm = _make_venv(cfg, core)
    model = _make_model(cfg, venv, run_dir)
    evaluator, checkpoint = _callbacks(run_cfg, run_dir, eval_core, lambda: vecnorm, baselines,
                                       run_info)  # fmt: skip
    if state is not None:
        cb = state["callbacks"]
        evaluator.history = list(cb["eval_history"])
        evaluator._last = cb["eval_last"]
        evaluator.resumed = True
        checkpoint._last = cb["checkpoint_last"]
        checkpoint.pending_log = state["logger"]
        if evaluator.history:
            _write_json(run_dir / "evaluations.json", evaluator.history)
        tb = run_dir / "tb"
        if not any(tb.glob("ppo_[0-9]*")):
            (tb / "ppo_1").mkdir(parents=True)  # SB3 continues the newest log folder
        _restore(model, state, cfg)  # the random generators last
    progress = bool(cfg.progress_bar and importlib.util.find_spec("tqdm")
                    and importlib.util.find_spec("rich"))  # fmt: skip
    # Resumed: learn() adds num_timesteps to the steps asked for, so the schedules see the same
    # total (progress remaining = 1 - num_timesteps / total_timesteps) as without a stop.
    model.learn(total_timesteps=cfg.total_timesteps - model.num_timesteps,
                callback=[evaluator, checkpoint], progress_bar=progress, tb_log_name="ppo",
                reset_num_timesteps=state is None)  # fmt: skip
    if not evaluator.history or evaluator.history[-1]["timesteps"] != model.num_timesteps:
        evaluator.num_timesteps = model.num_timesteps
        evaluator.evaluate()
    _save_model(model, run_dir / "model.zip")
    if vecnorm is not None:
        _save_vecnormalize(vecnorm, run_dir / "vecnormalize.pkl")
    venv.close()
    return run_dir


def resume(checkpoint, **overrides) -> Path:
    """Resume the run of ``checkpoint`` (a path as for ``PPOConfig.resume_from``) with the
    checkpoint's configuration, ``overrides`` (field values, e.g. ``run_dir``) on top; returns
    the run folder."""
    unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(PPOConfig)})
    if unknown:
        raise TypeError(f"resume: unknown keyword(s) {unknown}; valid ones are PPOConfig fields")
    state = load_checkpoint(checkpoint)
    values = {**_checkpoint_defaults(state["config"]), "resume_from": state["path"], **overrides}
    return train(PPOConfig(**values))


def main(argv: list[str] | None = None) -> Path:
    """Train the config of the CLI arguments and print the last evaluation; the run folder."""
    cfg = parse_config(argv)
    try:
        run_dir = train(cfg)
    except (FileExistsError, ValueError) as exc:
        raise SystemExit(f"train.ppo: error: {exc}") from None
    evals = json.loads((run_dir / "evaluations.json").read_text())
    last = evals[-1]
    line = (
        f"run {run_dir}: return {last['return_mean']:.3f}, broadcast rate "
        f"{last['broadcast_rate']:.2f}/s, nav-ideal error {last['nav_ideal_error_mean']:.4f}"
    )
    base = run_dir / "baselines.json"
    if base.exists():
        b = json.loads(base.read_text())
        best = b["best"]
        line += f"; best constant eps {best['eps']:.3g}: return {best['return_mean']:.3f}"
        if "best_analytic" in b:
            a = b["best_analytic"]
            line += f"; best analytic {a['policy']}: return {a['return_mean']:.3f}"
    print(line)
    return run_dir


if __name__ == "__main__":
    from navenv._warmup import command

    command(("batch",))  # the compile notice and a cold cache's compile side by side
    main()
