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

The kernel has two entry points that share no caller: one copy (``simulate``, the PettingZoo
env) and a batch of copies (the batched core). A run may compile only one of them (the main job
uses the batch alone), so a cache can be warm for one path and cold for the other. The import
check speaks when the whole cache is cold; otherwise the first simulate or core of a path whose
entry point is not cached yet says so then (:func:`announce` with the path).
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
#: The kernel's entry point of each path, and what the path serves.
ENTRY_POINTS = {"one": ("advance_one", "the one-copy kernel (simulate, the PettingZoo env)"),
                "batch": ("advance_many", "the kernel over copies (the batched core)")}
#: Lines logged while nobody listened (replayed by :func:`log_to_stderr`).
_pending: list[str] = []
#: What :func:`announce` has checked in this process: "import" and the paths.
_checked: set[str] = set()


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


def is_cold(source: pathlib.Path, dirs: list[pathlib.Path] | None = None,
            function: str | None = None) -> bool:
    """True when no numba index of ``source`` (of its ``function`` alone, when given) in
    ``dirs`` is as new as the source."""
    source = pathlib.Path(source)
    stamp = source.stat().st_mtime
    pattern = f"{source.stem}.{function}-*.nbi" if function else f"{source.stem}.*.nbi"
    for d in cache_dirs(source) if dirs is None else dirs:
        try:
            entries = list(d.glob(pattern))
        except OSError:
            continue
        if any(e.stat().st_mtime >= stamp for e in entries):
            return False
    return True


def path_is_cold(path: str) -> bool:
    """True when the entry point of ``path`` (a key of :data:`ENTRY_POINTS`) is not cached."""
    return is_cold(pathlib.Path(__file__).parent / COMPILED[0], function=ENTRY_POINTS[path][0])


def cold_message(path: str | None = None) -> str | None:
    """The line to log when a compiled module's cache is cold (or, with ``path``, the entry
    point of that path), else None."""
    here = pathlib.Path(__file__).parent
    if path is not None:
        if not path_is_cold(path):
            return None
        return (f"navenv: compiling {ENTRY_POINTS[path][1]}: a one-off of 20-60 s, longer "
                f"on a busy machine. It is cached in {cache_dirs(here / COMPILED[0])[0]}; "
                f"later runs load it in about a second.")  # fmt: skip
    cold = [name for name in COMPILED if is_cold(here / name)]
    if not cold:
        return None
    where = cache_dirs(here / cold[0])[0]
    return (
        f"navenv: compiling the simulation kernels ({', '.join(cold)}): a one-off of about a "
        f"minute (1-2.5 min of CPU, longer on a busy machine). They are "
        f"cached in {where}; later runs load them in about a second."
    )


def cold_message_or_none(path: str | None = None) -> str | None:
    """:func:`cold_message`, or None when the cache cannot be read (an unreadable cache is
    not the user's problem: say nothing, and compile as usual)."""
    try:
        return cold_message(path)
    except OSError:
        return None


def announce(path: str | None = None) -> None:
    """Log the cold-cache line once per process: at import, and again at the first simulate or
    env (what compiles) if nobody listened before; :func:`log_to_stderr` shows it too.

    ``path`` (a key of :data:`ENTRY_POINTS`: what is about to run): when the import found the
    cache warm, the first use of a path whose entry point is not cached says so, once."""
    if path is not None:
        from navenv import _warmup

        _warmup.join_pending()  # a compile started side by side (``_warmup.command``)
    if "import" not in _checked:
        _checked.add("import")
        msg = cold_message_or_none()
        if msg is not None:
            _pending.append(msg)
            _checked.update(ENTRY_POINTS)  # the line at import covers both paths
    if path is not None and path not in _checked:
        _checked.add(path)
        msg = cold_message_or_none(path)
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
