"""``python -m benchmarks.ab --base REF``: this tree against another commit, alternated.

A kernel change is judged against the code before it, on the same machine in the same hour:
the other commit is checked out in a temporary worktree and every measurement runs in a fresh
process of each tree in turn (A B A B ...), so a burst of load from the machine's other tenant
hits both sides. Printed: every pair and the median of each side.

- core (default): ``navenv.simulator.advance`` of the core row (paper scenario, B = 1024,
  500 substeps, Never, Event(0.4) and a dynamic rule, one and two threads), best of 8 per
  process, in agent-substeps/s, with both trees' generated steps compiled first
  (``NAVENV_SPECIALISE=0`` in the environment compares the generic kernels);
- ``--one``: one copy, what ``simulate`` and a one-copy env run: ``navenv.simulate`` of the
  paper scenario for 10 s with Never, Event(0.4) and a dynamic rule in runs/s, and 200 steps
  of a one-copy ``NCSCore`` (threshold 0.4, and the dynamic rule natively) in steps/s, best of
  8 per process after the same one-off compile;
- ``--rules``: each analytic kind natively over whole episodes (768 copies of the paper
  scenario's env, what the tuning evaluates), one thread, best of 3, in agent-substeps/s;
- ``--compile``: the cold compile of ``simulate`` and an env step (``benchmarks.compile_times
  --what all``'s measurement) with empty numba and step caches, in seconds of CPU;
- ``--first-run``: the README's first run with empty numba and step caches and then warm
  (``python -m train --trainer ppo --timesteps 20000 --episodes 10``), and the tests' warm-up
  (``python -m navenv._warmup``) and ``python -m navenv.reproduce``, each with empty caches of
  its own, in seconds of wall and of CPU (the commands' and their compile processes');
- ``--threads``: small calls with threads, what an env step of B copies runs (50 substeps,
  B = 16 to 1024, one and two threads), in copy-substeps/s;
- ``--digests``: sha256 of results (``simulate`` with the event and the dynamic rule, batched
  runs of five triggers with 1-3 threads and recorded, the env with and without a lossy channel
  with acknowledgements, and with the dynamic rule natively), one process per tree: each
  printed as the same or DIFFERENT.

``--patch FILE`` applies a patch (``git apply``) to the base's worktree: a lever's ceiling,
measured without building it, against this tree as its peer (``--base HEAD --patch
benchmarks/patches/no_channel_branches.patch --compile``: the kernel with every channel branch
pruned, docs/speed.md).

The measuring code is passed to each process as text, so it runs alike in a tree that does not
have this file.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["main"]

_CORE = r"""
import json, time
import numpy as np
from navenv import triggers as T
from navenv.scenarios import paper
from navenv.simulator import advance, initial_state, set_trigger

net = paper()
N, dt, B = net.N, 1e-3, 1024
rng = np.random.default_rng(0)
x0 = rng.uniform(-5, 5, (B, N, net.n))
unc = np.stack([net.sample_uncertainty(np.random.default_rng(b)) for b in range(B)])
force = np.ones((N, B), dtype=np.bool_)
out = {}
for name, trig in (("Never", T.Never()), ("Event(0.4)", T.Event(0.4)),
                   ("Dynamic(0.02,0.5,1,2,0.5,0.1)", T.Dynamic(0.02, 0.5, 1.0, 2.0, 0.5, 0.1))):
    for threads in (1, 2):
        best = float("inf")
        for _ in range(8):
            st = initial_state(net, x0, unc, trig.params(N).size)
            set_trigger(st, trig, N)
            advance(net, st, 0, dt, trig, force=force)
            t0 = time.perf_counter()
            advance(net, st, 500, dt, trig, threads=threads)
            best = min(best, time.perf_counter() - t0)
        out[f"{name}, {threads} thread(s)"] = N * B * 500 / best
print(json.dumps(out))
"""

_ONE = r"""
import json, time
import numpy as np
import navenv
from navenv import triggers as T
from navenv.env_core import NCSCore

net = navenv.scenarios.paper("quadratic", omega=30.0)
x0 = np.random.default_rng(0).uniform(-5, 5, net.N)
out = {}
for name, trig in (("Never", T.Never()), ("Event(0.4)", T.Event(0.4)),
                   ("Dynamic(0.02,0.5,1,2,0.5,0.1)", T.Dynamic(0.02, 0.5, 1.0, 2.0, 0.5, 0.1))):
    navenv.simulate(net, trig, x0, 0.01)
    best = float("inf")
    for _ in range(8):
        t0 = time.perf_counter()
        navenv.simulate(net, trig, x0, 10.0)
        best = min(best, time.perf_counter() - t0)
    out[f"simulate 10 s, {name} (runs/s)"] = 1 / best
for label, kw in (("", {"action_mode": "threshold"}),
                  (", the dynamic rule natively",
                   {"action_mode": "broadcast",
                    "trigger": T.Dynamic(0.02, 0.5, 1.0, 2.0, 0.5, 0.1)})):
    core = NCSCore(1, autoreset=True, **kw)
    core.reset(seed=0)
    act = (np.full((1, core.N, 1), 0.4) if kw["action_mode"] == "threshold"
           else np.zeros((1, core.N), dtype=bool))
    best = float("inf")
    for _ in range(8):
        t0 = time.perf_counter()
        for _ in range(200):
            core.step(act)
        best = min(best, time.perf_counter() - t0)
    out[f"env step, one copy{label} (steps/s)"] = 200 / best
print(json.dumps(out))
"""

_RULES = r"""
import json, time
from navenv import triggers as T
from navenv.env_core import NCSCore
from navenv.simulator import Counters, advance

B, out = 768, {}
for name, trig in (("Never", T.Never()), ("Periodic(0.6)", T.Periodic(0.6)),
                   ("DecayingEvent(0.01,0.3,0.5)", T.DecayingEvent(0.01, 0.3, 0.5)),
                   ("Combined(0.005,0.17,0.33,0.04)", T.Combined(0.005, 0.17, 0.33, 0.04)),
                   ("Dynamic(0.02,0.5,1,2,0.5,0.1)", T.Dynamic(0.02, 0.5, 1.0, 2.0, 0.5, 0.1))):
    core = NCSCore(B, autoreset=False, threads=1, action_mode="broadcast", trigger=trig)
    cfg = core.cfg
    n = cfg.max_cycles * cfg.substeps_per_decision
    best = float("inf")
    for _ in range(3):
        core.reset(seed=list(range(B)))
        t0 = time.perf_counter()
        advance(core.network, core.state, n, cfg.substep, core._trigger,
                counters=Counters.zeros(core.N, B), xmax=cfg.divergence_bound, threads=1)
        best = min(best, time.perf_counter() - t0)
    out[f"{name}, natively (agent-substeps/s)"] = B * n * core.N / best
print(json.dumps(out))
"""

_THREADS = r"""
import json, time
import numpy as np
import navenv.simulator as S
from navenv import triggers as T
from navenv.scenarios import paper

S.THREADS_MIN_WORK = 0  # where the tree has the serial fallback, time the threads anyway
net, trig, out = paper(), T.Event(0.3), {}
for B in (16, 64, 256, 1024):
    x0 = np.random.default_rng(0).uniform(-5, 5, (B, 4, 1))
    unc = np.stack([net.sample_uncertainty(np.random.default_rng(b)) for b in range(B)])
    st = S.initial_state(net, x0, unc, trig.params(4).size)
    S.set_trigger(st, trig, 4)
    for threads in (1, 2):
        for _ in range(5):
            S.advance(net, st, 50, 1e-3, trig, threads=threads)
        best = float("inf")
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(20):
                S.advance(net, st, 50, 1e-3, trig, threads=threads)
            best = min(best, time.perf_counter() - t0)
        out[f"B = {B}, 50 substeps a call, {threads} thread(s) (copy-substeps/s)"] = (
            20 * B * 50 / best)
print(json.dumps(out))
"""

_DIGESTS = r"""
import hashlib, json
import numpy as np
import navenv
from navenv import triggers as T
from navenv.env_core import NCSCore
from navenv.scenarios import paper
from navenv.simulator import advance, initial_state, set_trigger

def digest(arrays):
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]

out = {}
traj = navenv.simulate(paper(), T.Event(0.2), np.linspace(-3, 3, 4), 3.0, seed=7)
out["simulate"] = digest([traj.t, traj.navigator.x, traj.real.x, traj.real.y])
dyn = T.Dynamic(0.02, 0.5, 1.0, 2.0, 0.5, 0.1)
traj = navenv.simulate(paper(), dyn, np.linspace(-3, 3, 4), 3.0, seed=7)
out["simulate, Dynamic"] = digest([traj.t, traj.navigator.x, traj.real.x, traj.real.y])


def documented_q(st, trig):
    # Q without rows a tree may add after a trigger's first eight per agent (a cache).
    k = trig.params(4).shape[1]
    head = st.Q[: 4 * k].reshape(4, k, -1)[:, :8].reshape(-1, st.Q.shape[1])
    return [head, st.Q[4 * k:]]


net, B = paper(), 7
x0 = np.random.default_rng(5).uniform(-5, 5, (B, 4, 1))
unc = np.stack([net.sample_uncertainty(np.random.default_rng(b)) for b in range(B)])
# Per-agent alphas that repeat and change along the agents: the decaying rules' shared
# exponential is reused and recomputed.
dec = T.DecayingEvent(0.01, 0.3, [0.5, 0.5, 0.8, 0.5])
for trig in (T.Event(0.2), T.Centralized(0.2), T.Periodic(0.3), T.Combined(0.01, 0.2, 0.5, 0.03),
             dyn, dec):
    for threads, record in ((1, False), (2, False), (3, False), (2, True)):
        st = initial_state(net, x0, unc, trig.params(4).size)
        set_trigger(st, trig, 4)
        c, rec, _ = advance(net, st, 3000, 1e-3, trig, force=np.ones((4, B), bool),
                            threads=threads, record=record)
        out[f"{type(trig).__name__} batch, {threads} thread(s), record {record}"] = digest(
            [st.X, st.H, *documented_q(st, trig), c.bcount, c.acc, c.acc_agent]
            + ([rec] if record else []))
for channel in (None, "delay:0.05+bernoulli:0.3+acks"):
    for threads in (1, 2):
        core = NCSCore(6, autoreset=True, action_mode="threshold", threads=threads,
                       channel=channel)
        core.reset(seed=11)
        rng, parts = np.random.default_rng(3), []
        for _ in range(60):
            o, r, *_ = core.step(rng.uniform(0.01, 0.5, (6, core.N)))
            parts += [o, r]
        out[f"env, channel {channel}, {threads} thread(s)"] = digest(parts)
core = NCSCore(6, autoreset=True, action_mode="broadcast", trigger=dyn)
core.reset(seed=11)
rng, parts = np.random.default_rng(3), []
for _ in range(60):
    o, r, *_ = core.step(rng.uniform(size=(6, core.N)) < 0.05)
    parts += [o, r]
out["env, Dynamic natively"] = digest(parts)
print(json.dumps(out))
"""

_COMPILE = r"""
import json, time
import numpy as np
import navenv
from navenv.env_core import NCSCore

cpu0 = time.process_time()
core = NCSCore(4, autoreset=False, action_mode="threshold")
core.reset(seed=0)
core.step(np.zeros((4, core.N)))
navenv.simulate(navenv.scenarios.paper(), navenv.triggers.Event(0.4), np.zeros(4), 0.01)
print(json.dumps({"cold compile, simulate and env (s of CPU)": time.process_time() - cpu0}))
"""

_FIRST_RUN = r"""
import json, os, resource, subprocess, sys, tempfile, time

def timed(cmd, **env):
    # Children's CPU: the command's and that of the compile processes it waited for.
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env={**os.environ, **env})
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.perf_counter() - t0, r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime

out = {}
with tempfile.TemporaryDirectory() as tmp:
    job = [sys.executable, "-m", "train", "--trainer", "ppo", "--timesteps", "20000",
           "--episodes", "10", "--out", os.path.join(tmp, "main")]
    for key in ("empty caches", "warm"):
        out[f"main job, {key} (s)"], out[f"main job, {key} (s of CPU)"] = timed(job)
    for key, cmd in (("warm-up", ["navenv._warmup"]),
                     ("reproduce", ["navenv.reproduce", "--out", os.path.join(tmp, "paper")])):
        out[f"{key}, empty caches (s)"], out[f"{key}, empty caches (s of CPU)"] = timed(
            [sys.executable, "-m", *cmd], NUMBA_CACHE_DIR=os.path.join(tmp, key, "nb"),
            NAVENV_CACHE_DIR=os.path.join(tmp, key, "nv"))
print(json.dumps(out))
"""


def _run(tree: Path, code: str, fresh_caches: bool, **extra_env: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree), **extra_env}
    with tempfile.TemporaryDirectory() as numba_dir, tempfile.TemporaryDirectory() as step_dir:
        if fresh_caches:
            env.update(NUMBA_CACHE_DIR=numba_dir, NAVENV_CACHE_DIR=step_dir)
        done = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, check=True,
                              capture_output=True, text=True)  # fmt: skip
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None) -> dict:
    """Alternate the measurement between the base commit and this tree; print and return it."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.ab",
                                 description=__doc__.split("\n\n")[0])  # fmt: skip
    ap.add_argument("--base", required=True, metavar="REF", help="the commit to compare with")
    ap.add_argument("--pairs", type=int, default=3, help="alternated pairs (3)")
    ap.add_argument("--patch", metavar="FILE", help="apply this patch to the base (git apply)")
    what = ap.add_mutually_exclusive_group()
    what.add_argument("--compile", action="store_true", help="measure the cold compile instead")
    what.add_argument(
        "--one", action="store_true", help="measure one copy instead: simulate and an env step"
    )
    what.add_argument("--rules", action="store_true",
                      help="measure the rules natively over whole episodes instead (B = 768)")
    what.add_argument("--first-run", action="store_true",
                      help="measure the main job's first run and the warm-up instead (empty "
                      "caches; minutes per pair)")
    what.add_argument("--threads", action="store_true",
                      help="measure small threaded calls instead (one env step's 50 substeps)")
    what.add_argument("--digests", action="store_true",
                      help="compare results bit for bit instead (sha256, one process each)")
    args = ap.parse_args(argv)
    if args.digests:
        args.pairs = 1
    here = Path(__file__).resolve().parents[1]
    code = (_COMPILE if args.compile else _FIRST_RUN if args.first_run else _ONE if args.one
            else _THREADS if args.threads else _RULES if args.rules
            else _DIGESTS if args.digests else _CORE)  # fmt: skip
    cold = args.compile or args.first_run  # each measurement with empty caches
    sides: dict[str, list[dict]] = {"base": [], "this tree": []}
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        subprocess.run(["git", "-C", str(here), "worktree", "add", "--detach", str(base),
                        args.base], check=True, capture_output=True)  # fmt: skip
        try:
            if args.patch:
                subprocess.run(["git", "-C", str(base), "apply", str(Path(args.patch).resolve())],
                               check=True)  # fmt: skip
            print(f"benchmarks.ab: {args.base}{' + ' + args.patch if args.patch else ''} in "
                  f"{base}; each measurement runs in a fresh "
                  "process of each tree in turn"
                  + ("" if cold or args.digests
                     else " (first, the one-off compile of both trees: 1-3 min)"),
                  flush=True)  # fmt: skip
            if not (cold or args.digests):
                # Compile both once, outside the timings, the generated steps included: they
                # are cached per kernel source, and a tree whose steps are not cached yet would
                # run the generic kernel until compiling them pays (5x slower here).
                _run(base, code, False, NAVENV_SPECIALISE="1")
                _run(here, code, False, NAVENV_SPECIALISE="1")
            for k in range(args.pairs):
                for side, tree in (("base", base), ("this tree", here))[:: 1 if k % 2 == 0 else -1]:
                    sides[side].append(_run(tree, code, cold))
                    print(f"pair {k + 1}, {side}: " + json.dumps(sides[side][-1]), flush=True)
        finally:
            subprocess.run(["git", "-C", str(here), "worktree", "remove", "--force", str(base)],
                           check=False, capture_output=True)  # fmt: skip
    if args.digests:
        same = {k: sides["base"][0][k] == sides["this tree"][0].get(k) for k in sides["base"][0]}
        for k, eq in same.items():
            print(f"{k}: {'the same' if eq else 'DIFFERENT'}")
        return same
    medians = {side: {key: statistics.median(r[key] for r in rows) for key in rows[0]}
               for side, rows in sides.items()}  # fmt: skip
    for key in medians["base"]:
        a, b = medians["base"][key], medians["this tree"][key]
        print(f"median {key}: base {a:.4g}, this tree {b:.4g} ({100 * (b / a - 1):+.1f} %)")
    return medians


if __name__ == "__main__":
    main()
