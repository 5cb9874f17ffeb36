"""Say, at once, that a one-off compile is coming (a cold numba cache), through the ``navenv``
logger.

The compiled kernels (``_kernel.py``, ``_env_kernel.py``) take about a minute to compile the first
time and load from numba's disk cache in about a second afterwards. A silent terminal for minutes
looks like a hang, so the package checks the cache when it is imported (standard library only:
it runs before numba is imported) and logs one INFO line when the kernels will compile. The
library never prints: the command-line tools attach a handler (:func:`log_to_stderr`), which
also shows a line logged before it was attached. A warm cache logs nothing.

The check reads file times only: the cache of a module is warm when one of numba's index files
for it (``<module>.<function>-<line>.py<ver>.nbi``) is at least as new as the module's source
(numba keys its cache by the source's time stamp, so an edited source makes every index stale).
"""

from __future__ import annotations

import hashlib
import logging
import os
import pathlib
import sys

__all__ = ["cache_dirs", "is_cold", "log_to_stderr"]

LOG = logging.getLogger("navenv")
#: The modules numba compiles with ``cache=True``.
COMPILED = ("_kernel.py", "_env_kernel.py")
#: Lines logged while nobody listened (replayed by :func:`log_to_stderr`).
_pending: list[str] = []
_checked = False


def cache_dirs(source: pathlib.Path) -> list[pathlib.Path]:
    """Where numba keeps the cache of ``source``: ``$NUMBA_CACHE_DIR`` (mirrored as numba does)
    when set, else the ``__pycache__`` beside it and the user-wide cache."""
    path = os.path.abspath(source)
    parent = os.path.dirname(path)
    sub = "_".join([os.path.split(parent)[-1], hashlib.sha1(parent.encode()).hexdigest()])
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user:
        return [pathlib.Path(user) / sub]
    home = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return [pathlib.Path(parent) / "__pycache__", pathlib.Path(home) / "numba" / sub]


def is_cold(source: pathlib.Path, dirs: list[pathlib.Path] | None = None) -> bool:
    """True when no numba index of ``source`` in ``dirs`` is as new as the source."""
    source = pathlib.Path(source)
    stamp = source.stat().st_mtime
    for d in cache_dirs(source) if dirs is None else dirs:
        try:
            entries = list(d.glob(f"{source.stem}.*.nbi"))
        except OSError:
            continue
        if any(e.stat().st_mtime >= stamp for e in entries):
            return False
    return True


def cold_message() -> str | None:
    """The line to log when a compiled module's cache is cold, else None."""
    here = pathlib.Path(__file__).parent
    cold = [name for name in COMPILED if is_cold(here / name)]
    if not cold:
        return None
    where = cache_dirs(here / cold[0])[0]
    return (
        f"navenv: compiling the simulation kernels ({', '.join(cold)}): a one-off of about a "
        f"minute (1-2.5 min of CPU, longer on a busy machine). They are "
        f"cached in {where}; later runs load them in about a second."
    )


def cold_message_or_none() -> str | None:
    """:func:`cold_message`, or None when the cache cannot be read (an unreadable cache is
    not the user's problem: say nothing, and compile as usual)."""
    try:
        return cold_message()
    except OSError:
        return None


def announce() -> None:
    """Log the cold-cache line once per process: at import, and again at the first simulate or
    env (what compiles) if nobody listened before; :func:`log_to_stderr` shows it too."""
    global _checked
    if not _checked:
        _checked = True
        msg = cold_message_or_none()
        if msg is not None:
            _pending.append(msg)
    if _pending and LOG.isEnabledFor(logging.INFO) and LOG.hasHandlers():
        while _pending:
            LOG.info(_pending.pop(0))


def log_to_stderr(level: int = logging.INFO) -> logging.Handler:
    """Show the ``navenv`` logger's lines on stderr (what the command-line tools call first),
    with the lines logged before; returns the handler (one per process).

    A command asked for its ``--help`` compiles nothing: the cold-cache line then waits for
    the first simulate or env (:func:`announce`) instead of being shown at once."""
    for h in LOG.handlers:
        if getattr(h, "_navenv_cli", False):
            return h
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    handler._navenv_cli = True
    LOG.addHandler(handler)
    LOG.setLevel(level)
    if not {"-h", "--help"} & set(sys.argv[1:]):
        while _pending:
            LOG.info(_pending.pop(0))
    return handler
