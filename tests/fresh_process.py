"""A pickled env stepped once in a fresh Python process, and here: what a subprocess or a Ray
worker sees of it (its own compiled callbacks, never this process's addresses)."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np

_CODE = """
import json, pickle, sys
from fresh_process import step_summary
env = pickle.loads(open(sys.argv[1], "rb").read())
print(json.dumps(step_summary(env, float(sys.argv[2]))))
"""


def step_summary(env, action: float) -> dict:
    """One step with ``action`` for every agent: its observations and the broadcasts so far."""
    obs, _, _, _, infos = env.step({a: action for a in env.agents})
    return {"obs": np.concatenate([obs[a] for a in sorted(obs)]).tolist(),
            "broadcasts": int(sum(i["broadcasts_total"] for i in infos.values()))}  # fmt: skip


def step_there_and_here(env, action: float, tmp_path) -> tuple[dict, dict]:
    """``step_summary`` of a pickle of ``env`` in a fresh process, then of ``env`` here."""
    path = tmp_path / "env.pkl"
    path.write_bytes(pickle.dumps(env))
    env_vars = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(Path(__file__).parent), *filter(None, [os.environ.get("PYTHONPATH")])])}
    proc = subprocess.run([sys.executable, "-c", _CODE, str(path), str(action)],
                          capture_output=True, text=True, timeout=600, check=False,
                          env=env_vars)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1]), step_summary(env, action)
