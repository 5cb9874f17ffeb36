"""Atomic file writes: a crash never leaves a half-written model, config or result."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

__all__ = ["atomic_write", "atomic_write_text"]


def atomic_write(path, write: Callable) -> None:
    """Write ``path`` through ``write(binary_file)`` into a temporary file, then ``os.replace``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_text(path, text: str) -> None:
    """``atomic_write`` of a UTF-8 string."""
    atomic_write(path, lambda fh: fh.write(text.encode()))
