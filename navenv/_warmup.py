"""Compile (and cache on disk) every specialization of the integrator once.

``python -m navenv._warmup`` is what CI runs before the tests, so that parallel test workers
load the numba cache instead of compiling the same kernels side by side.

The compile has five parts that share no entry point: the kernel for one copy (``simulate``,
the PettingZoo env), the kernel over copies (the batched core), the env's own helpers, and each
path's generated step of the network (``navenv._codegen``, a C callback the kernel calls
through its address). A sixth, "callees", compiles some of the kernels' callees ahead
(``_kernel.type_callees``), for a kernel compiling in another process. On a
cold cache with more than one core the cold parts compile in processes side by side, one per
core (:func:`schedule`); this process then loads them from the disk cache. A command that runs
one path only asks for that path (the main job: the batch alone). A tool that calls
:func:`command` first goes on while the compile runs; its first simulate or core joins it.
Numba writes each cache file to a temporary name and renames it, so two processes that compile
a shared helper both write a whole file (numba's docs, "Cache Sharing"). A part that fails in
its process is compiled here, as without the processes.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import os
import pathlib
import subprocess
import sys
import time

#: The parts of the compile: five that share no entry point, and "callees".
PARTS = ("callees", "one", "one_step", "batch", "batch_step", "env")
#: The parts each path needs ("callees" comes with a cold kernel: :func:`_cold_parts`).
PATHS = {"one": ("one", "one_step", "env"), "batch": ("batch", "batch_step", "env")}


@contextlib.contextmanager
def _generic_kernel():
    # The kernel's own parts run it without the generated step, which is a part of its own:
    # the kernel takes the step's address as an argument, so it compiles the same either way.
    before = os.environ.get("NAVENV_SPECIALISE")
    os.environ["NAVENV_SPECIALISE"] = "0"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("NAVENV_SPECIALISE", None)
        else:
            os.environ["NAVENV_SPECIALISE"] = before


@functools.cache
def _paper():
    import navenv

    return navenv.scenarios.paper()


def compile_part(part: str) -> None:
    """Compile (or load) one part of :data:`PARTS`: ``"one"`` the single-copy kernel
    (``simulate``, with and without a channel), ``"batch"`` the kernel over copies, ``"env"``
    the env's own helpers (``_env_kernel``), ``"one_step"`` and ``"batch_step"`` the paper
    network's generated steps, ``"callees"`` the kernels' callees of
    ``_kernel.TYPED_AHEAD`` (``_kernel.type_callees``, which runs nothing)."""
    import numpy as np

    import navenv
    from navenv import _codegen, triggers

    if part in ("one_step", "batch_step"):
        _codegen.step_function(_paper(), force=True, batched=part == "batch_step")
    elif part == "one":
        with _generic_kernel():
            for channel in (None, "delay:0.01"):
                navenv.simulate(_paper(), triggers.Event(0.4), np.zeros(4), 0.01, channel=channel)
    elif part in ("batch", "callees"):
        from navenv import _build
        from navenv.simulator import advance, initial_state, set_trigger

        net, trig = _paper(), triggers.Event(0.4)
        unc = np.stack([net.sample_uncertainty(np.random.default_rng(0))] * 2)
        st = initial_state(net, np.zeros((2, 4, 1)), unc, trig.params(4).size)
        set_trigger(st, trig, 4)
        kernel = _build.compiled.advance_many
        if part == "callees":  # the batch kernel's own arguments
            _build.compiled.advance_many = _build.compiled.type_callees
        try:
            with _generic_kernel():
                advance(net, st, 2, 1e-3, trig, threads=2)  # threads: the same entry point
        finally:
            _build.compiled.advance_many = kernel
    elif part == "env":
        # With the kernel stubbed out: the helpers' types do not depend on what it computes
        # (the env ignores what it returns), so they compile apart from it, side by side.
        from navenv import env_core

        kernel = env_core.advance
        env_core.advance = lambda *args, **kwargs: None
        try:
            for copies, channel in ((1, None), (2, None), (2, "delay:0.01")):
                core = navenv.ncs_v0.batched_env(copies, max_cycles=2, channel=channel)
                core.reset(seed=0)
                core.step(np.zeros((core.B, core.N)))
        finally:
            env_core.advance = kernel
    else:
        raise ValueError(f"part: {part!r} is not one of {PARTS}")


def part_is_cold(part: str) -> bool:
    """Whether ``part`` would compile (its entry point, its step or one of its callees is not
    on disk)."""
    from navenv import _compile_notice

    kernel, env = (pathlib.Path(__file__).with_name(name) for name in _compile_notice.COMPILED)
    try:
        if part in PATHS:
            return _compile_notice.path_is_cold(part)
        if part == "callees":
            from navenv._kernel import TYPED_AHEAD

            return any(_compile_notice.is_cold(kernel, function=f) for f in TYPED_AHEAD)
        if part == "env":
            return _compile_notice.is_cold(env, function="finish_step")
        if part in ("one_step", "batch_step"):
            from navenv import _codegen

            return not _codegen.on_disk(_paper(), batched=part == "batch_step")
    except OSError:  # an unreadable cache: compile as usual, here
        return False
    raise ValueError(f"part: {part!r} is not one of {PARTS}")


def _parts(paths) -> list[str]:
    unknown = [p for p in paths if p not in PATHS]
    if unknown:
        raise ValueError(f"paths: {unknown} are not among {list(PATHS)}")
    return [part for part in PARTS if any(part in PATHS[p] for p in paths)]


#: Each part's compile in CPU seconds, relative, with the callees compiled ahead beside it
#: (2026-12-24): what :func:`schedule` balances.
COST = {"batch": 39.0, "one": 34.0, "callees": 19.0, "batch_step": 11.0, "env": 4.5,
        "one_step": 4.0}
#: What the one-copy kernel saves beside the batch kernel: the callees both compile and the
#: batch kernel reaches first (``_send``, the stateful rules, ``_locate_and_step``).
SHARED = 13.0


def schedule(parts: list[str], cores: int) -> list[list[str]]:
    """``parts`` in at most ``cores`` groups of about equal :data:`COST`, each group run in one
    process (the longest part first onto the least loaded group): more processes than cores
    would each start Python and compile the helpers they share again. "callees" goes first in
    its group: it is worth something only while a kernel in another group compiles."""
    cost = {p: COST[p] - (SHARED if p == "one" and "batch" in parts else 0.0) for p in parts}
    groups: list[list[str]] = [[] for _ in range(min(cores, len(parts)))]
    load = [0.0] * len(groups)
    for part in sorted(parts, key=lambda p: -cost[p]):
        k = load.index(min(load))
        groups[k].append(part)
        load[k] += cost[part]
    return [sorted(g, key=lambda p: p != "callees") for g in groups]


def _cores() -> int:
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


#: Compiles started and not joined yet: the process's first simulate or core joins them
#: (``_compile_notice.announce``), rather than compile the same kernels beside them.
_PENDING: list = []


class Compiling:
    """Parts compiling in processes (:func:`start`); :meth:`join` waits for them and loads
    every part here."""

    def __init__(self, parts: list[str], procs: list) -> None:
        self.parts, self.procs, self.pid = parts, procs, os.getpid()
        # Interrupted before join (Ctrl-C while the caller does other work): no compile goes
        # on behind the user's back.
        atexit.register(self.kill)
        _PENDING.append(self)

    def kill(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()

    def join(self) -> None:
        try:
            for p in self.procs:
                p.wait()
        finally:
            self.kill()
            atexit.unregister(self.kill)
            if self in _PENDING:  # before the loads below, which run the kernels
                _PENDING.remove(self)
        for part in self.parts:
            compile_part(part)  # loads what the processes cached (or compiles what failed)


def join_pending() -> None:
    """Join the compiles this process started (:func:`start`) and did not join: called at the
    first simulate or core of a path. A forked child drops its parent's."""
    while _PENDING:
        if _PENDING[0].pid != os.getpid():
            _PENDING.clear()
        else:
            _PENDING[0].join()


def _cold_parts(paths) -> list[str]:
    cold = [p for p in _parts(paths) if part_is_cold(p)]
    # The callees ahead of a kernel, where a kernel compiles (its load brings them along).
    if any(p in PATHS for p in cold) and part_is_cold("callees"):
        cold.insert(0, "callees")
    return cold


def _start(paths, cold: list[str]) -> Compiling:
    procs = []
    if len(cold) > 1:
        procs = [subprocess.Popen([sys.executable, "-c", "from navenv._warmup import "
                                   "compile_part; " + "; ".join(f"compile_part({p!r})"
                                                                for p in group)])
                 for group in schedule(cold, _cores())]  # fmt: skip
    return Compiling(_parts(paths), procs)


def start(paths=tuple(PATHS), parallel: bool | None = None) -> Compiling:
    """Start compiling the parts of ``paths``: the cold ones in processes side by side when
    ``parallel`` (by default when more than one core is free); the caller may work meanwhile
    and then calls :meth:`Compiling.join`."""
    if parallel is None:
        parallel = _cores() > 1
    return _start(paths, _cold_parts(paths) if parallel else [])


def start_precompile(paths=tuple(PATHS)) -> Compiling | None:
    """Before a command that runs the given paths: on a cold cache with more than one core,
    :func:`start` their parts side by side, instead of one part after the other as they are
    first used; None on a warm cache (nothing to do)."""
    cold = _cold_parts(paths) if _cores() > 1 else []
    return _start(paths, cold) if cold else None


def command(paths=tuple(PATHS)) -> None:
    """What a command-line tool runs first: the library's log lines on stderr (the one-off
    compile notice among them) and :func:`start_precompile` of the paths it runs. Its first
    simulate or core joins the compile; arguments refused before that exit at once, and the
    exit stops the compile."""
    from navenv import log_to_stderr

    log_to_stderr()
    start_precompile(paths)


def precompile(paths=tuple(PATHS)) -> bool:
    """:func:`start_precompile` and wait; returns whether it compiled."""
    pending = start_precompile(paths)
    if pending is not None:
        pending.join()
    return pending is not None


def compile_all(parallel: bool | None = None, paths=tuple(PATHS)) -> float:
    """Compile every part of ``paths`` (:func:`start`, then :meth:`Compiling.join`); returns
    the seconds it took."""
    t0 = time.perf_counter()
    start(paths, parallel).join()
    return time.perf_counter() - t0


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
