"""Compile (and cache on disk) every specialization of the integrator once.

``python -m navenv._warmup`` is what CI runs before the tests, so that parallel test workers
load the numba cache instead of compiling the same kernels side by side.

On a cold cache with more than one core the two paths that share no entry point, one copy
(``simulate``, the PettingZoo env) and a batch of copies (the vector env, batched studies),
compile in two processes side by side; this process then loads both from the disk cache.
Numba writes each cache file to a temporary name and renames it, so two processes that
compile a shared helper both write a whole file (numba's docs, "Cache Sharing"). A part
that fails in its process is compiled here, as without the processes.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np

#: The parts of the compile that share no entry point.
PARTS = ("one", "batch")


def compile_part(part: str) -> None:
    """Compile (or load) one part of :data:`PARTS`: ``"one"`` the single-copy step, simulate,
    the env's step with and without a channel; ``"batch"`` the kernel over copies and its
    generated step."""
    import navenv
    from navenv import _codegen, triggers
    from navenv.simulator import advance, initial_state, set_trigger

    net = navenv.scenarios.paper()
    if part == "one":
        _codegen.step_function(net, force=True)  # the env's and simulate's single-copy step
        navenv.simulate(net, triggers.Event(0.4), np.zeros(4), 0.01)  # serial, single copy
        for channel in (None, "delay:0.01"):  # the environment's compiled step, and a channel
            env = navenv.parallel_env(max_cycles=2, channel=channel)
            env.reset(seed=0)
            env.step({a: 0.0 for a in env.agents})
    elif part == "batch":
        # The vector env's generated step (a C callback of its own) with the kernel over
        # copies: so the two processes take about as long (the batch path about 65 s of CPU
        # and this step 14 s, against about 80 s for the one-copy part; 2026-12-24).
        _codegen.step_function(net, force=True, batched=True)
        trig = triggers.Event(0.4)
        unc = np.stack([net.sample_uncertainty(np.random.default_rng(0))] * 2)
        st = initial_state(net, np.zeros((2, 4, 1)), unc, trig.params(4).size)
        set_trigger(st, trig, 4)
        advance(net, st, 2, 1e-3, trig, threads=2)  # threads over copies: the same entry point
    else:
        raise ValueError(f"part: {part!r} is not one of {PARTS}")


def _cold() -> bool:
    from navenv import _compile_notice

    return _compile_notice.cold_message_or_none() is not None


def _cores() -> int:
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def precompile() -> bool:
    """Before a command that runs both paths (the main job: the batched core to train and
    evaluate, the PettingZoo env for its episode figure): on a cold cache with more than one
    core, :func:`compile_all` in processes side by side, instead of one path after the other
    as they are first used. Returns whether it compiled; a warm cache costs nothing here."""
    if _cores() < 2 or not _cold():
        return False
    compile_all(parallel=True)
    return True


def compile_all(parallel: bool | None = None) -> float:
    """Compile every part of :data:`PARTS` (in processes side by side when ``parallel``; by
    default when the cache is cold and more than one core is free), then load them here;
    returns the seconds it took."""
    start = time.perf_counter()
    if parallel is None:
        parallel = _cores() > 1 and _cold()
    if parallel:
        procs = [subprocess.Popen([sys.executable, "-c", "from navenv._warmup import "
                                   f"compile_part; compile_part({p!r})"])
                 for p in PARTS]  # fmt: skip
        try:
            for p in procs:
                p.wait()
        finally:  # interrupted: no compile goes on behind the user's back
            for p in procs:
                if p.poll() is None:
                    p.kill()
    for part in PARTS:
        compile_part(part)
    return time.perf_counter() - start


if __name__ == "__main__":
    import argparse

    from navenv import log_to_stderr

    ap = argparse.ArgumentParser(prog="python -m navenv._warmup", description="Compile the "
                                 "paper scenario's kernels and generated steps into the cache.")
    ap.add_argument("--serial", action="store_true", help="one path after the other in this "
                    "process (the default on a cold cache with two cores: side by side)")
    args = ap.parse_args()
    log_to_stderr()  # the one-off compile notice, and the library's log lines
    seconds = compile_all(parallel=False if args.serial else None)
    print(f"navenv: integrator compiled or loaded from cache in {seconds:.1f} s")
