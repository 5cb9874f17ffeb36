"""Resumable checkpoints of ``train.ppo`` runs: the file format, reading and writing, the state.

A resumable checkpoint ``resume_<steps>_steps.pkl`` is one self-contained file: a header line
(:data:`_CHECKPOINT_MAGIC`), the SHA-256 digest (hex) of the pickle after it, then the pickle of
a dict (:data:`_CHECKPOINT_KEYS`): the model and optimizer (``model.save`` bytes), PPO's
counters, last observation and episode buffers (:data:`_ALGO_STATE`), the whole VecEnv stack
(``train.vecenv.vec_env_state``), the Python, NumPy and torch random states, the run's
configuration, run information and baselines, the callbacks' state (the evaluation history) and
SB3's pending log values. ``_checkpoint_state`` collects it from a live run,
``_restore`` puts it back into freshly built objects. A checkpoint is a pickle: load only
files you trust.
"""

from __future__ import annotations

import hashlib
import io
import pickle
import random
import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from navenv.errors import InvalidArgumentError
from train.files import atomic_write

if TYPE_CHECKING:
    from train.ppo_config import PPOConfig

__all__ = ["CheckpointError", "CheckpointNotFoundError", "load_checkpoint"]


class CheckpointError(InvalidArgumentError):
    """A checkpoint cannot be resumed from: not a train.ppo checkpoint, damaged, or of a
    different configuration. The message names the file."""


class CheckpointNotFoundError(CheckpointError, FileNotFoundError):
    """The checkpoint to resume from does not exist (or a folder holds none)."""


#: First line of a resumable checkpoint; the second is the SHA-256 (hex) of the pickle after it.
_CHECKPOINT_MAGIC = b"train.ppo resumable checkpoint v1\n"
#: What a resumable checkpoint holds (a dict pickled after the header).
_CHECKPOINT_KEYS = ("num_timesteps", "config", "run_info", "baselines", "model_zip", "algo",
                    "env", "rng", "callbacks", "logger")  # fmt: skip
#: PPO's attributes that, besides the parameters and the optimizer, determine the rest of a
#: run. ``model.save`` stores most of them too, but ``PPO.load`` drops ``_last_obs`` (so
#: ``learn`` would reset the env) and reseeds every generator.
_ALGO_STATE = ("num_timesteps", "_n_updates", "_current_progress_remaining", "_episode_num",
               "_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer",
               "ep_success_buffer", "observation_space", "action_space")  # fmt: skip
#: Fields a resumed run may change: where it writes, what it shows, and the core's integrator
#: threads (results do not depend on them). Every other field must equal the checkpoint's.
_RESUME_FREE = ("run_dir", "overwrite", "resume_from", "progress_bar", "verbose", "threads")
_RESUME_FILE = re.compile(r"resume_(\d+)_steps\.pkl")
_MODEL_FILE = re.compile(r"model_(\d+)_steps\.zip")


def _checkpoint_run_dir(path: Path) -> Path:
    """The run folder a checkpoint file belongs to."""
    return path.parent.parent if path.parent.name == "checkpoints" else path.parent


def _resolve_checkpoint(path) -> Path:
    """The resumable checkpoint file meant by ``path`` (see ``PPOConfig.resume_from``)."""
    p = Path(path)
    if p.is_dir():
        folder = p / "checkpoints" if (p / "checkpoints").is_dir() else p
        found = sorted((int(m.group(1)), q) for q in folder.iterdir()
                       if (m := _RESUME_FILE.fullmatch(q.name)) and q.is_file())  # fmt: skip
        if not found:
            raise CheckpointNotFoundError(
                f"resume_from {str(p)!r}: no resumable checkpoint (resume_<steps>_steps.pkl) in "
                f"{str(folder)!r}"
            )
        return found[-1][1]
    m = _MODEL_FILE.fullmatch(p.name)
    if m:
        q = p.with_name(f"resume_{m.group(1)}_steps.pkl")
        if not q.is_file():
            raise CheckpointNotFoundError(
                f"resume_from {str(p)!r}: a model zip holds only the weights, and the resumable "
                f"checkpoint next to it, {str(q)!r}, does not exist"
            )
        return q
    if not p.exists():
        raise CheckpointNotFoundError(f"resume_from {str(p)!r}: no such checkpoint")
    return p


def load_checkpoint(path) -> dict:
    """Read a resumable checkpoint (``resume_<steps>_steps.pkl``, its ``model_<steps>_steps.zip``
    or a run folder for the newest) into a dict: ``num_timesteps``, ``config`` (the run's
    :class:`PPOConfig` as a dict), ``model_zip`` (bytes for ``PPO.load``), the algorithm, env,
    RNG, callback and logger states, and ``path`` (the file read).

    Raises :class:`CheckpointNotFoundError` when there is no such file, and
    :class:`CheckpointError` when it is not a checkpoint or is damaged; both name the path.
    Unpickles the file: load only checkpoints you trust.
    """
    p = _resolve_checkpoint(path)
    where = f"checkpoint {str(p)!r}"
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise CheckpointNotFoundError(f"{where}: no such file") from None
    except OSError as exc:
        raise CheckpointError(f"{where}: cannot be read ({exc})") from None
    if not raw.startswith(_CHECKPOINT_MAGIC):
        hint = (" (a model zip holds only the weights: resume from resume_<steps>_steps.pkl)"
                if raw[:2] == b"PK" else "")  # fmt: skip
        raise CheckpointError(f"{where}: not a resumable train.ppo checkpoint{hint}")
    digest, sep, payload = raw[len(_CHECKPOINT_MAGIC):].partition(b"\n")
    if not sep or hashlib.sha256(payload).hexdigest().encode() != digest:
        raise CheckpointError(f"{where}: damaged (truncated or altered: the SHA-256 digest in its "
                              "header does not match its contents)")  # fmt: skip
    try:
        state = pickle.loads(payload)
    except Exception as exc:  # any unpickling failure is a checkpoint that cannot be used
        raise CheckpointError(
            f"{where}: cannot be unpickled ({exc!r}); was it written by other versions of "
            "navenv, stable-baselines3 or torch?"
        ) from None
    missing = [k for k in _CHECKPOINT_KEYS if not isinstance(state, dict) or k not in state]
    if missing:
        raise CheckpointError(f"{where}: incomplete, lacks {missing}")
    state["path"] = str(p)
    return state


def _write_checkpoint(path: Path, state: dict) -> None:
    """Header, digest and pickle of ``state``, written atomically."""
    payload = pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
    digest = hashlib.sha256(payload).hexdigest().encode()

    def write(fh) -> None:
        fh.write(_CHECKPOINT_MAGIC + digest + b"\n")
        fh.write(payload)

    atomic_write(path, write)


def _check_resumable(cfg: PPOConfig, state: dict) -> None:
    """CheckpointError unless ``cfg`` (resolved) trains exactly as the checkpoint's run."""
    saved, now = state["config"], cfg.to_dict()
    absent = "<absent>"
    differ = [k for k in sorted(set(saved) | set(now))
              if k not in _RESUME_FREE and saved.get(k, absent) != now.get(k, absent)]  # fmt: skip
    if differ:
        pairs = ", ".join(f"{k}: {saved.get(k, absent)!r} (checkpoint) vs {now.get(k, absent)!r}"
                          for k in differ)  # fmt: skip
        raise CheckpointError(
            f"checkpoint {state['path']!r}: a resumed run must train with the checkpoint's "
            f"configuration (only {list(_RESUME_FREE)} may change), but {pairs}"
        )


def _rng_state() -> dict:
    import torch

    out = {"python": random.getstate(), "numpy": np.random.get_state(),
           "torch": torch.get_rng_state()}  # fmt: skip
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        out["torch_cuda"] = torch.cuda.get_rng_state_all()
    return out


def _set_rng_state(state: dict) -> None:
    import torch

    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "torch_cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["torch_cuda"])


def _restore(model, state: dict, cfg: PPOConfig) -> None:
    """Put a checkpoint's state into a freshly built model and env stack (RNGs last)."""
    from train.vecenv import NCSVecEnv, set_vec_env_state

    where = f"checkpoint {state['path']!r}"
    try:
        model.set_parameters(io.BytesIO(state["model_zip"]), exact_match=True, device=cfg.device)
    except Exception as exc:  # a damaged or foreign model inside a valid file
        raise CheckpointError(f"{where}: its model does not load ({exc!r})") from None
    venv = model.get_env()
    try:
        set_vec_env_state(venv, state["env"])
    except ValueError as exc:
        raise CheckpointError(f"{where}: {exc}") from None
    base = venv
    while not isinstance(base, NCSVecEnv):
        base = base.venv
    base.core.threads = cfg.threads  # the one free field that lives in the env state
    for k, v in state["algo"].items():
        setattr(model, k, v)
    _set_rng_state(state["rng"])


def _checkpoint_state(
    model,
    model_zip: bytes,
    num_timesteps: int,
    *,
    config: dict,
    run_info: dict,
    baselines: dict,
    callbacks: dict,
    logger,
) -> dict:
    """Everything a resumed run needs, taken at a rollout boundary after ``num_timesteps``:
    ``model_zip`` (``model.save`` bytes), ``model``'s counters and buffers, its VecEnv stack,
    the random states, and the run's ``config``, ``run_info``, ``baselines``, ``callbacks``
    state and the pending values of SB3's ``logger``."""
    from train.vecenv import vec_env_state

    return {
        "num_timesteps": num_timesteps, "config": config, "run_info": run_info,
        "baselines": baselines, "model_zip": model_zip,
        "algo": {k: getattr(model, k) for k in _ALGO_STATE},
        "env": vec_env_state(model.get_env()), "rng": _rng_state(), "callbacks": callbacks,
        "logger": {"name_to_value": dict(logger.name_to_value),
                   "name_to_count": dict(logger.name_to_count),
                   "name_to_excluded": dict(logger.name_to_excluded)},
    }  # fmt: skip
