"""navenv._warmup: the cold compile's two parts in processes side by side, only when cold."""

from __future__ import annotations

import subprocess
import sys

import pytest

from navenv import _warmup


_POPEN = subprocess.Popen


class _Spawned(list):
    def __call__(self, args, **kwargs):
        self.append(args)
        return _POPEN(["true"])


def test_a_warm_cache_compiles_in_this_process_only(monkeypatch):
    spawned = _Spawned()
    monkeypatch.setattr(_warmup.subprocess, "Popen", spawned)
    monkeypatch.setattr(_warmup, "_cold", lambda: False)
    _warmup.compile_all()
    assert spawned == []


def test_a_cold_cache_compiles_each_part_in_a_process_of_its_own(monkeypatch):
    spawned = _Spawned()
    monkeypatch.setattr(_warmup.subprocess, "Popen", spawned)
    monkeypatch.setattr(_warmup, "_cold", lambda: True)
    monkeypatch.setattr(_warmup, "_cores", lambda: 2)
    done = []
    monkeypatch.setattr(_warmup, "compile_part", done.append)
    _warmup.compile_all()
    assert [a[-1] for a in spawned] == [f"from navenv._warmup import compile_part; "
                                        f"compile_part({p!r})" for p in _warmup.PARTS]
    assert done == list(_warmup.PARTS)  # then loaded here (or compiled, if a process failed)
    monkeypatch.setattr(_warmup, "_cores", lambda: 1)
    spawned.clear()
    _warmup.compile_all()
    assert spawned == []  # one core: nothing to run side by side


def test_an_interrupted_warm_up_leaves_no_compile_running(monkeypatch):
    started = []

    def popen(args, **kwargs):
        started.append(_POPEN(["sleep", "60"]))
        return started[-1]

    monkeypatch.setattr(_warmup.subprocess, "Popen", popen)
    monkeypatch.setattr(_warmup, "_cold", lambda: True)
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
    assert len(started) == len(_warmup.PARTS)
    assert all(p.wait(timeout=10) is not None for p in started)  # killed, not left running


def test_precompile_runs_only_on_a_cold_cache_with_cores_to_spare(monkeypatch):
    ran = []
    monkeypatch.setattr(_warmup, "compile_all", lambda parallel=None: ran.append(parallel))
    for cold, cores, expect in ((False, 2, False), (True, 1, False), (True, 2, True)):
        monkeypatch.setattr(_warmup, "_cold", lambda c=cold: c)
        monkeypatch.setattr(_warmup, "_cores", lambda n=cores: n)
        assert _warmup.precompile() is expect
    assert ran == [True]


def test_the_parts_run_in_a_fresh_process_and_leave_the_cache_warm():
    # What the processes run, for real (the suite's cache is warm: loads, seconds).
    for part in _warmup.PARTS:
        out = subprocess.run([sys.executable, "-c", "from navenv._warmup import compile_part; "
                              f"compile_part({part!r})"], capture_output=True, text=True,
                             timeout=300)  # fmt: skip
        assert out.returncode == 0, out.stderr
    assert not _warmup._cold()


def test_an_unknown_part_is_refused():
    with pytest.raises(ValueError, match="part"):
        _warmup.compile_part("gpu")
