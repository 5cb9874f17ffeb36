"""A linear-time copy of an inlined function's IR for numba's inliner (numba/numba#8989).

Numba inlines an ``inline="always"`` callee by copying its IR twice (``InlineWorker.inline_ir``),
one block at a time, each block with a fresh ``copy.deepcopy`` memo. Every variable of a block
refers to the function's scope, which holds all the function's variables, so each block's copy
copies every variable again: the work grows with blocks x variables, quadratically in the
callee's size. The kernel inlines its chunk loop (hundreds of blocks, about 850 variables) into
the one-copy entry point, and its trigger check and derivative into their callers; there this
copying was a quarter of the cold compile (29 of 119 s of CPU, 2.2 million variable copies for
2,626 block copies; ``python -m benchmarks.compile_times``, 2026-12-24).

``apply`` makes the block copies of one ``inline_ir`` call share one memo, so the copied blocks
share one copied scope, as the original blocks share theirs, and each object is copied once. The
copies are equal to numba's own (same statements, names and locations; only the scope copies,
which numba rebinds to the caller's scope right after, are shared instead of repeated), so the
compiled code is the same. It changes nothing else: other deep copies in numba, and copies
outside an ``inline_ir`` call, take numba's path. ``NAVENV_NUMBA_INLINE_COPY=0`` turns it off.
"""

from __future__ import annotations

import copy
import functools
import os

__all__ = ["active", "apply"]

# One (memo, ids of the blocks copied with it) per inline_ir call in progress, innermost last.
# A plain list, not per thread: numba compiles under its global compiler lock.
_MEMOS: list[tuple[dict, set]] = []


class _SharedMemoCopy:
    """Stands in for the ``copy`` module in numba's ``inline_closurecall``: a block copied
    inside an ``inline_ir`` call uses that call's memo."""

    def __init__(self, block_type):
        self._block_type = block_type

    def __getattr__(self, name):
        return getattr(copy, name)

    def deepcopy(self, x, memo=None):
        if memo is None and _MEMOS and isinstance(x, self._block_type):
            shared, seen = _MEMOS[-1]
            # A block copied twice in one call must give two copies (numba mutates one and
            # keeps the other): the second time, numba's own fresh memo.
            if id(x) not in seen:
                seen.add(id(x))
                memo = shared
        return copy.deepcopy(x, memo)


def active() -> bool:
    """Whether numba's inliner copies blocks with a shared memo in this process."""
    try:
        from numba.core import inline_closurecall as ic
    except ImportError:  # pragma: no cover - numba is a dependency
        return False
    return isinstance(ic.__dict__.get("copy"), _SharedMemoCopy)


def apply() -> bool:
    """Install the shared-memo copy in numba's inliner (idempotent). Returns whether it is on.

    Skipped, leaving numba as it is, where ``NAVENV_NUMBA_INLINE_COPY=0`` or where numba's
    inliner no longer has the shape this relies on (a module-level ``copy`` and
    ``InlineWorker.inline_ir``)."""
    if os.environ.get("NAVENV_NUMBA_INLINE_COPY", "1") == "0":
        return False
    from numba.core import inline_closurecall as ic
    from numba.core import ir

    if active():
        return True
    worker = getattr(ic, "InlineWorker", None)
    if ic.__dict__.get("copy") is not copy or not hasattr(worker, "inline_ir"):
        return False
    inline_ir = worker.inline_ir

    @functools.wraps(inline_ir)
    def inline_ir_shared_memo(self, *args, **kwargs):
        # One memo for both copies the call makes: the second copies the first's objects,
        # which are not keys of the memo (the memo keeps the originals alive, so no id is
        # reused), so it copies them anew, as with a memo of its own.
        _MEMOS.append(({}, set()))
        try:
            return inline_ir(self, *args, **kwargs)
        finally:
            _MEMOS.pop()

    ic.copy = _SharedMemoCopy(ir.Block)
    worker.inline_ir = inline_ir_shared_memo
    return True
