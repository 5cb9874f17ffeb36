"""The tuned analytic front as a file: what it is keyed by, and comparisons against it.

A front file (``train/fronts/paper.json`` for the paper scenario, written by
``python -m train.tune --write-front``) holds the *parameters* of the tuned front's points and of
the old one-parameter slices, with their numbers on the training episodes and on the held-out
ones. Every comparison re-evaluates those points on its own episodes, so that its differences
are paired.

The file is keyed by the environment configuration without the reward weights
(:func:`env_key`: the network and its packed arrays, decision period, substep, horizon, threshold
range, channel, initial-state box) and by the kernel's trigger semantics version
(``navenv.triggers.TRIGGER_SEMANTICS``). A file whose key differs from the configuration asked
for is refused with :class:`StaleFrontError`, which names the command that regenerates it.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np

from navenv import triggers as T
from navenv.errors import InvalidArgumentError

__all__ = ["FRONT_DIR", "StaleFrontError", "default_front_path", "env_key", "front_digest",
           "load_front", "regenerate_command"]  # fmt: skip

FRONT_DIR = Path(__file__).parent / "fronts"
FORMAT = 1
#: Keys of the env configuration that do not change the front (the reward weights).
_REWARD_KEYS = ("comm_cost", "error_weight", "reward_scope")


class StaleFrontError(InvalidArgumentError):
    """A front file that does not belong to the configuration (or kernel) it is used with."""


def front_digest(data: dict) -> str:
    """A digest of a front file's tuned points (their policy names, which hold the parameters):
    a file built from a front (the planner's) is valid only beside that front."""
    names = sorted(e["policy"] for e in data["curves"]["tuned"])
    return hashlib.sha256("\n".join(names).encode()).hexdigest()[:16]


def env_key(env_kwargs: dict) -> dict:
    """What a front depends on, for the env made from ``env_kwargs`` (reward weights excepted)."""
    from navenv.env_core import NCSCore

    kw = {k: v for k, v in env_kwargs.items() if k not in _REWARD_KEYS}
    cfg = NCSCore(1, **kw).cfg
    net = cfg.network
    pk = net.packed
    h = hashlib.sha256()
    for a in (*pk.net, pk.dims, pk.terms, np.asarray(net.omega, dtype=np.float64)):
        arr = np.ascontiguousarray(a)
        h.update(str(arr.dtype).encode() + str(arr.shape).encode() + arr.tobytes())
    return {
        "network": repr(net), "network_sha256": h.hexdigest()[:16],
        "decision_period": cfg.decision_period, "substep": cfg.substep,
        "max_cycles": cfg.max_cycles, "eps_min": cfg.eps_min, "eps_max": cfg.eps_max,
        "channel": None if cfg.channel is None else repr(cfg.channel),
        "x0": [cfg.x0_low, cfg.x0_high, None if cfg.x0_sampler is None else repr(cfg.x0_sampler)],
        "divergence_bound": cfg.divergence_bound,
        "trigger_semantics": T.TRIGGER_SEMANTICS,
    }  # fmt: skip


def regenerate_command(env_kwargs: dict, path=None) -> str:
    """The command that writes the front for ``env_kwargs`` (for error messages)."""
    parts = ["python -m train.tune"]
    scenario = env_kwargs.get("scenario", "paper")
    if isinstance(scenario, str):
        parts.append(f"--scenario {scenario}")
    for key, value in sorted(env_kwargs.items()):
        if key in ("scenario", *_REWARD_KEYS) or value is None:
            continue
        if key == "scenario_kwargs":
            flags = {"uncertainty": "--uncertainty", "omega": "--omega",
                     "num_agents": "--num-agents", "graph": "--graph"}  # fmt: skip
            parts += [f"{flags.get(k, '--' + k)} {v}" for k, v in sorted(value.items())]
        else:
            parts.append(f"--{key.replace('_', '-')} {value}")
    parts.append(f"--write-front {path or default_front_path(env_kwargs)}")
    return " ".join(parts)


def default_front_path(env_kwargs: dict) -> Path:
    """The shipped front file of ``env_kwargs``: ``FRONT_DIR/<scenario>[_channel].json``."""
    scenario = env_kwargs.get("scenario", "paper")
    name = scenario if isinstance(scenario, str) and not env_kwargs.get("scenario_kwargs") else (
        "custom")
    if env_kwargs.get("channel"):
        name += "_channel"
    return FRONT_DIR / f"{name}.json"


def load_front(path, env_kwargs: dict) -> dict:
    """The front file at ``path`` for the env of ``env_kwargs``; :class:`StaleFrontError` when
    it is missing, of another format, or keyed to another configuration or kernel."""
    path = Path(path)
    cmd = regenerate_command(env_kwargs, path)
    if not path.exists():
        raise StaleFrontError(f"no tuned front at {path}; write it with: {cmd}")
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise StaleFrontError(f"front file {path} cannot be read ({exc}); regenerate it with: "
                              f"{cmd}") from exc  # fmt: skip
    if data.get("format") != FORMAT:
        raise StaleFrontError(f"front file {path} has format {data.get('format')!r}, expected "
                              f"{FORMAT}; regenerate it with: {cmd}")  # fmt: skip
    want = env_key(env_kwargs)
    have = data.get("key", {})
    diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
    if "eps_min" in diff and want["eps_min"] < have["eps_min"] <= threshold_floor(data):
        # Every point acts alike under the lower floor: native points do not read it, and no
        # threshold-mode point's threshold goes below the file's eps_min, so none was clipped.
        diff.remove("eps_min")
    if diff:
        detail = "; ".join(f"{k}: file {have.get(k)!r}, now {want.get(k)!r}" for k in diff[:4])
        raise StaleFrontError(
            f"front file {path} was tuned for another configuration or kernel ({detail}); "
            f"regenerate it with: {cmd}"
        )
    return data


def threshold_floor(data: dict) -> float:
    """The lowest threshold any threshold-mode point of the front file can hold: the smallest
    level (``event``'s thresholds, the first parameter of the other families) over its
    families and curves (inf without such a point)."""
    def level(name: str) -> float:  # a curve's point, by name: "decaying:C0,C1,A/...@threshold"
        family, _, rest = name.removesuffix("@threshold").partition(":")
        groups = [[float(v) for v in g.split(",")] for g in rest.split("/")]
        return min(min(g) if family == "event" else g[0] for g in groups)

    levels = [level(p["policy"]) for pts in data["curves"].values() for p in pts
              if p["policy"].endswith("@threshold")]  # fmt: skip
    # A family's point holds (N, k) parameters; every family's level is its first column.
    levels += [float(np.min(np.asarray(p["params"])[:, 0])) for key, pts in
               data["families"].items() if "@threshold" in key for p in pts]  # fmt: skip
    return min(levels, default=math.inf)


def front_policies(data: dict) -> dict[str, list[str]]:
    """Curve label -> policy names (with ``@mode``) of a front file: ``tuned`` and the old
    one-parameter slices."""
    return {label: [p["policy"] for p in pts] for label, pts in data["curves"].items()}


def finite(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None
