"""The one-off compile notice: a cold kernel cache is announced through the ``navenv`` logger
(the command-line tools show it on stderr), a warm one says nothing, and the library never
prints."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import pytest

from navenv import _compile_notice as CN

ROOT = pathlib.Path(__file__).resolve().parents[1]
SOURCES = [ROOT / "navenv" / name for name in CN.COMPILED]


def _python(code: str, cache_dir: pathlib.Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=120)  # fmt: skip


def _fake_index(source: pathlib.Path, mtime: float) -> None:
    d = CN.cache_dirs(source)[0]
    d.mkdir(parents=True, exist_ok=True)
    f = d / f"{source.stem}.step-1.py311.nbi"
    f.write_bytes(b"")
    os.utime(f, (mtime, mtime))


def test_a_stale_or_missing_index_is_cold_and_a_fresh_one_warm(tmp_path):
    source = tmp_path / "_kernel.py"
    source.write_text("x = 1\n")
    t = source.stat().st_mtime
    assert CN.is_cold(source, [tmp_path / "none"])
    index = tmp_path / "_kernel.advance-10.py311.nbi"
    index.write_bytes(b"")
    os.utime(index, (t - 10, t - 10))  # written before the source was edited: stale
    assert CN.is_cold(source, [tmp_path])
    os.utime(index, (t + 10, t + 10))
    assert not CN.is_cold(source, [tmp_path])
    other = tmp_path / "_other.advance-10.py311.nbi"  # another module's index does not count
    index.unlink()
    other.write_bytes(b"")
    os.utime(other, (t + 10, t + 10))
    assert CN.is_cold(source, [tmp_path])


def test_numba_cache_dir_is_mirrored_as_numba_does(tmp_path, monkeypatch):
    numba_caching = pytest.importorskip("numba.core.caching")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    sub = numba_caching.UserProvidedCacheLocator.get_suitable_cache_subpath(str(SOURCES[0]))
    assert CN.cache_dirs(SOURCES[0]) == [tmp_path / sub]


def test_a_cold_cache_is_announced_on_stderr_by_the_tools_only(tmp_path):
    # Nothing compiles here: importing navenv does not run a kernel.
    shown = _python("import navenv; navenv.log_to_stderr()", tmp_path)
    assert shown.returncode == 0, shown.stderr
    assert "compiling the simulation kernels" in shown.stderr
    assert "one-off" in shown.stderr and str(tmp_path) in shown.stderr
    assert shown.stderr.count("compiling") == 1
    silent = _python("import navenv", tmp_path)  # a library user who set up no logging
    assert silent.returncode == 0 and silent.stdout == "" and silent.stderr == ""


def test_a_command_asked_for_its_help_does_not_announce_a_compile(tmp_path):
    # --help compiles nothing; the line would say what does not happen.
    code = "import sys; sys.argv[1:] = ['{}']; import navenv; navenv.log_to_stderr()"
    for flag in ("--help", "-h"):
        out = _python(code.format(flag), tmp_path)
        assert out.returncode == 0 and out.stderr == "", out.stderr
    shown = _python(code.format("--json"), tmp_path)
    assert "compiling the simulation kernels" in shown.stderr


def test_a_warm_cache_says_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    for source in SOURCES:
        _fake_index(source, source.stat().st_mtime + 1.0)
    out = _python("import navenv; navenv.log_to_stderr()", tmp_path)
    assert out.returncode == 0 and out.stderr == "", out.stderr


def test_a_path_whose_entry_point_is_not_cached_says_so_at_its_first_use(tmp_path, monkeypatch):
    # The main job compiles the batch path alone: a later one-copy run must not compile in
    # silence behind a cache that looks warm at import.
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    kernel, env_kernel = SOURCES
    _fake_index(env_kernel, env_kernel.stat().st_mtime + 1.0)
    folder = CN.cache_dirs(kernel)[0]
    index = folder / "_kernel.advance_many-1918.py311.nbi"
    index.write_bytes(b"")
    os.utime(index, (kernel.stat().st_mtime + 1.0,) * 2)
    code = ("import navenv; navenv.log_to_stderr(); from navenv import _compile_notice as C; "
            "import sys; print('-', file=sys.stderr); C.announce('batch'); C.announce('one'); "
            "C.announce('one')")  # fmt: skip
    out = _python(code, tmp_path)
    assert out.returncode == 0, out.stderr
    before, after = out.stderr.split("-\n")
    assert before == ""  # the import: the cache is warm for the batch path
    assert after.count("compiling") == 1 and "one-copy kernel" in after, after
    # With every entry point cold, the line at import is the only one.
    index.unlink()
    out = _python(code, tmp_path)
    before, after = out.stderr.split("-\n")
    assert "compiling the simulation kernels" in before and after == "", out.stderr


def test_every_command_of_train_and_benchmarks_attaches_the_notice():
    """A command run as ``python -m train.X`` shows the one-off compile notice: its
    ``__main__`` block (or the ``main`` it calls) attaches the library's log handler, itself or
    through ``navenv._warmup.command``."""
    import re
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    silent = []
    # benchmarks.ab compiles only in the processes it starts, which it times.
    paths = [*(repo / "train").rglob("*.py"), *(repo / "benchmarks").glob("*.py")]
    for path in sorted(p for p in paths if p.name != "ab.py"):
        text = path.read_text()
        runs = re.search(r'^if __name__ == "__main__":', text, flags=re.M)
        if runs and "log_to_stderr()" not in text and "_warmup import command" not in text:
            silent.append(str(path.relative_to(repo)))
    assert not silent, f"commands that would compile in silence: {silent}"
