"""navenv._warmup: the cold compile's parts in processes side by side, only the cold ones, only
the paths a command runs."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import time

import pytest

import navenv
from navenv import _compile_notice as CN
from navenv import _warmup

_POPEN = subprocess.Popen


class _Spawned(list):
    def __call__(self, args, **kwargs):
        self.append(args)
        return _POPEN(["true"])


def _code(*parts: str) -> str:
    return "from navenv._warmup import compile_part; " + "; ".join(f"compile_part({p!r})"
                                                                   for p in parts)


@pytest.fixture
def cold_on_two_cores(monkeypatch):
    """Every part cold, two cores, no process started for real: (the processes' command lines,
    the parts loaded here)."""
    spawned, done = _Spawned(), []
    monkeypatch.setattr(_warmup.subprocess, "Popen", spawned)
    monkeypatch.setattr(_warmup, "part_is_cold", lambda part: True)
    monkeypatch.setattr(_warmup, "_cores", lambda: 2)
    monkeypatch.setattr(_warmup, "compile_part", done.append)
    return spawned, done


def test_a_warm_cache_compiles_in_this_process_only(monkeypatch):
    spawned = _Spawned()
    monkeypatch.setattr(_warmup.subprocess, "Popen", spawned)
    monkeypatch.setattr(_warmup, "part_is_cold", lambda part: False)
    monkeypatch.setattr(_warmup, "_cores", lambda: 2)
    _warmup.compile_all()
    assert spawned == []


def test_a_cold_cache_compiles_each_cold_part_in_a_process_of_its_own(cold_on_two_cores,
                                                                       monkeypatch):
    spawned, done = cold_on_two_cores
    _warmup.compile_all()
    # One process per core, balanced by the parts' costs; the callees ahead of the kernel of
    # the other process.
    assert [a[-1] for a in spawned] == [_code("batch", "batch_step"),
                                        _code("callees", "one", "env", "one_step")]  # fmt: skip
    # Then loaded here (or compiled, if a process failed); the callees come with the kernels.
    assert done == [p for p in _warmup.PARTS if p != "callees"]
    # A command that runs the batched core alone compiles its parts, nothing of one copy.
    spawned.clear(), done.clear()
    _warmup.compile_all(paths=("batch",))
    assert [a[-1] for a in spawned] == [_code("batch"), _code("callees", "batch_step", "env")]
    assert done == ["batch", "batch_step", "env"]
    # Only the cold parts go to processes; a single cold part compiles here, as it would alone.
    spawned.clear(), done.clear()
    monkeypatch.setattr(_warmup, "part_is_cold", lambda part: part in ("one", "batch_step"))
    _warmup.compile_all()
    assert [a[-1] for a in spawned] == [_code("one"), _code("batch_step")]
    # Cold callees under warm kernels: nothing to compile them ahead of.
    spawned.clear(), done.clear()
    monkeypatch.setattr(_warmup, "part_is_cold", lambda part: part in ("callees", "env"))
    _warmup.compile_all()
    assert spawned == [] and "callees" not in done
    spawned.clear()
    _warmup.compile_all(paths=("one",))
    assert spawned == []
    monkeypatch.setattr(_warmup, "_cores", lambda: 1)
    monkeypatch.setattr(_warmup, "part_is_cold", lambda part: True)
    spawned.clear()
    _warmup.compile_all()
    assert spawned == []  # one core: nothing to run side by side
    with pytest.raises(ValueError, match="paths"):
        _warmup.compile_all(paths=("gpu",))


def test_an_interrupted_warm_up_leaves_no_compile_running(monkeypatch):
    started = []

    def popen(args, **kwargs):
        started.append(_POPEN(["sleep", "60"]))
        return started[-1]

    monkeypatch.setattr(_warmup.subprocess, "Popen", popen)
    monkeypatch.setattr(_warmup, "part_is_cold", lambda part: True)
    monkeypatch.setattr(_warmup, "_cores", lambda: 2)
    real_wait = _POPEN.wait

    def interrupted(self, timeout=None):
        if self is started[0] and self.poll() is None:
            raise KeyboardInterrupt  # Ctrl-C while the first part compiles
        return real_wait(self, timeout)

    monkeypatch.setattr(_POPEN, "wait", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _warmup.compile_all()
    monkeypatch.setattr(_POPEN, "wait", real_wait)
    assert len(started) == 2
    assert all(p.wait(timeout=10) is not None for p in started)  # killed, not left running


def test_precompile_runs_only_on_a_cold_path_with_cores_to_spare(monkeypatch):
    ran = []

    class Pending:
        def join(self):
            ran.append("joined")

    def start(paths, cold):
        ran.append((paths, cold))
        return Pending()

    monkeypatch.setattr(_warmup, "_start", start)
    for cold, cores, expect in ((False, 2, False), (True, 1, False), (True, 2, True)):
        monkeypatch.setattr(_warmup, "part_is_cold", lambda part, c=cold: c)
        monkeypatch.setattr(_warmup, "_cores", lambda n=cores: n)
        assert _warmup.precompile() is expect
    assert ran == [(("one", "batch"), list(_warmup.PARTS)), "joined"]
    # The one-copy path cold does not make a batch-only command compile.
    monkeypatch.setattr(_warmup, "part_is_cold", lambda part: part.startswith("one"))
    assert _warmup.start_precompile(paths=("batch",)) is None
    assert _warmup.precompile(paths=("one",)) is True


def test_the_schedule_balances_the_parts_over_the_cores():
    assert _warmup.schedule(list(_warmup.PARTS), 4) == [["batch"], ["one"], ["callees"],
                                                        ["batch_step", "env", "one_step"]]
    assert _warmup.schedule(["env", "callees", "batch"], 1) == [["callees", "batch", "env"]]
    # Alone, the one-copy kernel compiles the callees the batch kernel would have shared.
    assert _warmup.schedule(["callees", "one", "one_step", "env"], 2) == [
        ["one"], ["callees", "env", "one_step"]]
    assert _warmup.schedule(["one_step", "batch_step", "batch"], 2) == [["batch"],
                                                                        ["batch_step",
                                                                         "one_step"]]  # fmt: skip
    assert _warmup.schedule(["batch"], 2) == [["batch"]]


def test_a_compile_left_unjoined_is_killed_when_the_process_exits(tmp_path):
    # The main job imports its trainer while the parts compile; Ctrl-C then must not leave
    # them running.
    code = ("import subprocess, sys; from navenv import _warmup; "
            "p = subprocess.Popen(['sleep', '60']); print(p.pid, flush=True); "
            "_warmup.Compiling([], [p]); raise KeyboardInterrupt")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=30)  # fmt: skip
    assert out.returncode != 0 and "KeyboardInterrupt" in out.stderr
    pid = int(out.stdout.split()[0])
    with pytest.raises(ProcessLookupError):
        for _ in range(50):  # killed by the exit handler (then reaped by init)
            os.kill(pid, 0)
            time.sleep(0.1)


def test_a_part_is_cold_until_its_own_entry_point_or_step_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "nb"))
    monkeypatch.setenv("NAVENV_CACHE_DIR", str(tmp_path / "nv"))
    monkeypatch.delenv("NAVENV_SPECIALISE", raising=False)
    from navenv import _codegen

    # Only this test's folders (not the per-user fallback, nor steps this process loaded).
    monkeypatch.setattr(_codegen, "_cache_dirs", lambda: [tmp_path / "nv" / "steps"])
    monkeypatch.setattr(_codegen, "_loaded", {})
    assert all(_warmup.part_is_cold(p) for p in _warmup.PARTS)
    source = pathlib.Path(_warmup.__file__).with_name("_kernel.py")
    folder = CN.cache_dirs(source)[0]
    folder.mkdir(parents=True)
    index = folder / "_kernel.advance_many-1918.py311.nbi"
    index.write_bytes(b"")
    stamp = source.stat().st_mtime + 1
    os.utime(index, (stamp, stamp))
    assert not _warmup.part_is_cold("batch")
    assert _warmup.part_is_cold("one")  # another entry point's index does not count
    os.utime(index, (stamp - 2, stamp - 2))  # older than the kernel's source: stale
    assert _warmup.part_is_cold("batch")
    key = _codegen._key(navenv.scenarios.paper(), True)[0]
    (tmp_path / "nv" / "steps").mkdir(parents=True)
    (tmp_path / "nv" / "steps" / f"step_{key}.ok").touch()  # written after its compile
    assert not _warmup.part_is_cold("batch_step") and _warmup.part_is_cold("one_step")
    assert _warmup.part_is_cold("env")
    env_index = folder / "_env_kernel.finish_step-300.py311.nbi"
    env_index.write_bytes(b"")
    env_stamp = source.with_name("_env_kernel.py").stat().st_mtime + 1
    os.utime(env_index, (env_stamp, env_stamp))
    assert not _warmup.part_is_cold("env")
    monkeypatch.setenv("NAVENV_SPECIALISE", "0")  # no generated steps: nothing to compile
    assert not _warmup.part_is_cold("one_step") and not _warmup.part_is_cold("batch_step")
    with pytest.raises(ValueError, match="part"):
        _warmup.part_is_cold("gpu")


def test_the_parts_run_in_a_fresh_process_and_leave_the_cache_warm():
    # What the processes run, for real (the suite's cache is warm: loads, seconds).
    for part in _warmup.PARTS:
        out = subprocess.run([sys.executable, "-c", _code(part)], capture_output=True,
                             text=True, timeout=300)  # fmt: skip
        assert out.returncode == 0, out.stderr
    assert not any(_warmup.part_is_cold(p) for p in _warmup.PARTS)


def test_an_unknown_part_is_refused():
    with pytest.raises(ValueError, match="part"):
        _warmup.compile_part("gpu")


def test_the_callees_compiled_ahead_are_the_kernels_own():
    # type_callees mirrors the kernel's calls by hand: a call whose argument types differ from
    # the kernel's compiles a second signature (and the kernel still compiles its own). In a
    # fresh process, after both kernels are cached: the probe types each callee, and finds it.
    code = ("from navenv import _kernel as K; from navenv._warmup import compile_part; "
            "compile_part('batch'); compile_part('one'); compile_part('callees'); "
            "print([(len(getattr(K, f).signatures), "
            "len(getattr(K, f)._cache._cache_file._load_index())) for f in K.TYPED_AHEAD])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600)  # fmt: skip
    assert out.returncode == 0, out.stderr
    counts = eval(out.stdout.strip().splitlines()[-1])
    from navenv._kernel import TYPED_AHEAD

    assert counts == [(1, 1)] * len(TYPED_AHEAD), dict(zip(TYPED_AHEAD, counts, strict=True))


def test_a_compile_left_pending_is_joined_at_the_first_core_or_simulate(cold_on_two_cores,
                                                                         monkeypatch):
    # A tool starts the compile (``_warmup.command``) and goes on; its first core must wait for
    # it and load, not compile the same kernels beside it.
    _, done = cold_on_two_cores
    assert _warmup.start_precompile(paths=("batch",)) is not None and done == []
    navenv.ncs_v0.batched_env(2, max_cycles=2)
    assert done == ["batch", "batch_step", "env"] and _warmup._PENDING == []
    done.clear()
    _warmup.start_precompile(paths=("one",))
    navenv.simulate(navenv.scenarios.paper(), navenv.triggers.Event(0.4), [0.0] * 4, 0.01)
    assert done == ["one", "one_step", "env"] and _warmup._PENDING == []
    # A forked child does not wait for its parent's processes.
    done.clear()
    _warmup.start_precompile(paths=("one",))
    monkeypatch.setattr(_warmup._PENDING[0], "pid", -1)
    _warmup.join_pending()
    assert done == [] and _warmup._PENDING == []


def test_worker_processes_start_after_the_pending_compile(monkeypatch):
    # train.tune's workers load the kernels that its command compiles side by side.
    from train.process_map import ProcessMap

    order = []
    monkeypatch.setattr(_warmup, "join_pending", lambda: order.append("join"))

    class Pool:
        def __init__(self, *a, **kw):
            order.append("pool")

        def submit(self, fn, job):
            class Done:
                def result(self):
                    return fn(job)
            return Done()

        def shutdown(self, **kw):
            pass

    monkeypatch.setattr("train.process_map.ProcessPoolExecutor", Pool)
    with ProcessMap(2) as pm:
        assert pm(abs, [-1, -2]) == [1, 2]
    assert order == ["join", "pool"]


@pytest.mark.parametrize("module, paths", [
    ("navenv.reproduce", ("one",)),
    *((f"train.{m}", ("batch",))
      for m in ("evaluate", "es", "ppo", "planner", "conditioned", "behaviour", "imitate",
                "tune"))])
def test_the_tools_start_compiling_the_paths_they_run_at_once(module, paths, monkeypatch):
    import runpy
    import warnings

    started = []
    monkeypatch.setattr(_warmup, "start_precompile", started.append)
    monkeypatch.setattr(navenv, "log_to_stderr", lambda: None)
    monkeypatch.setattr(sys, "argv", [module, "--help"])
    with warnings.catch_warnings(), pytest.raises(SystemExit) as exit_:
        warnings.simplefilter("ignore", RuntimeWarning)  # the module was imported before
        runpy.run_module(module, run_name="__main__")
    assert exit_.value.code == 0 and started == [paths]
