"""Timing helpers, the machine's description and atomic file writes.

The machine the suite runs on is shared: other processes come and go. So every figure is the
best (smallest) time of several repeats, the repeats of the cases that are compared are
interleaved (A B A B ...), so a burst of load hits both sides, and each comparison is a ratio
of two figures measured in the same run.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import gc
import json
import math
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

__all__ = [
    "Entry",
    "atomic_write_bytes",
    "atomic_write_text",
    "best_of",
    "calibrate",
    "machine_info",
    "no_gc",
    "timed",
]


@contextlib.contextmanager
def no_gc():
    """Disable the cyclic garbage collector inside (as ``timeit`` does), for every case alike."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def timed(fn: Callable[[], object]) -> float:
    """Seconds ``fn()`` takes (``time.perf_counter``, garbage collector off)."""
    with no_gc():
        t0 = time.perf_counter()
        fn()
        return time.perf_counter() - t0


def best_of(cases: dict[str, Callable[[], float]], repeats: int) -> dict[str, float]:
    """Run every case ``repeats`` times, round robin, and keep each one's smallest time.

    Each case is a callable that does its own (untimed) set-up and returns the seconds of its
    timed part, so the set-up never counts.
    """
    best = {name: math.inf for name in cases}
    for _ in range(max(1, repeats)):
        for name, case in cases.items():
            best[name] = min(best[name], float(case()))
    return best


def calibrate(run: Callable[[int], float], target_s: float, start: int = 16,
              most: int = 10_000_000) -> int:
    """A work count for ``run(count) -> seconds`` that takes about ``target_s`` (also warms up)."""
    count = start
    while True:
        elapsed = run(count)
        if elapsed >= 0.2 * target_s or count >= most:
            break
        count = min(most, count * 8)
    if elapsed <= 0:
        return most
    return max(1, min(most, int(count * target_s / elapsed)))


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(module: str) -> str | None:
    try:
        mod = __import__(module)
    except Exception:  # any import failure: the package is simply not reported
        return None
    return getattr(mod, "__version__", None)


def machine_info() -> dict:
    """Processor, cores, load, Python and library versions, and the date (UTC)."""
    try:
        load = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        load = None
    info = {
        "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
        "processor": platform.processor(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "load_average_start": load,
    }
    for name in ("numpy", "numba", "scipy", "navenv", "pettingzoo", "gymnasium", "mpe2",
                 "stable_baselines3", "torch", "torchrl", "tensordict"):  # fmt: skip
        info[name] = _version(name)
    if info["mpe2"] is None:
        with contextlib.suppress(Exception):
            from importlib.metadata import version

            info["mpe2"] = version("mpe2")
    return info


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


class Entry(dict):
    """One line of the table: our figure, the peer's, the ratio and the target.

    ``higher_is_better`` says how ``ratio`` is formed: ours / peer for rates, peer / ours for
    times (so a ratio above 1 always means we are faster).
    """

    def __init__(self, row: str, case: str, *, ours: float | None, unit: str,
                 peer: str | None = None, peer_value: float | None = None,
                 higher_is_better: bool = True, target: str = "", target_ratio: float | None = None,
                 target_value: float | None = None, ratio_label: str = "", note: str = "",
                 skipped: str | None = None, **extra) -> None:  # fmt: skip
        ratio = None
        if ours is not None and peer_value is not None and ours > 0 and peer_value > 0:
            ratio = ours / peer_value if higher_is_better else peer_value / ours
        passed = None
        if target_ratio is not None and ratio is not None:
            passed = bool(ratio >= target_ratio)
        if target_value is not None and ours is not None:
            ok = ours >= target_value if higher_is_better else ours <= target_value
            passed = bool(ok) if passed is None else (passed and bool(ok))
        super().__init__(row=row, case=case, ours=ours, unit=unit, peer=peer,
                         peer_value=peer_value, ratio=ratio, ratio_label=ratio_label,
                         higher_is_better=higher_is_better, target=target,
                         target_ratio=target_ratio, target_value=target_value, passed=passed,
                         note=note, **extra)  # fmt: skip
        if skipped is not None:
            self["skipped"] = skipped


def clean_json(obj):
    """JSON-safe copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): clean_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [clean_json(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, np.ndarray):
        return clean_json(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj
