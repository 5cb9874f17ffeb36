"""C callbacks of user functions: plug-in trigger rules (``navenv.triggers.Plugin``) and
compiled uncertainty terms (``navenv.uncertainty.Compiled``).

Each is compiled once per process (``numba.cfunc``) and the kernel calls it through its address,
so a user function never recompiles the kernel. The plain-Python build of the kernel calls the
function's Python form instead, looked up by the same address (under ``NUMBA_DISABLE_JIT`` the
address is a made-up key).
"""

from __future__ import annotations

from collections.abc import Callable

#: key (the function and what its callback is specialised to) -> the compiled callback, or the
#: made-up address under NUMBA_DISABLE_JIT; address -> the Python form on the kernel's arrays.
_CFUNCS: dict = {}
_BY_ADDRESS: dict = {}


def jitted(fn):
    """``fn`` as a numba dispatcher (a plain Python function is jitted)."""
    if hasattr(fn, "py_func"):
        return fn
    import numba

    return numba.njit(fn)


def address(key, signature, callback: Callable, python_form: Callable, error: Callable) -> int:
    """The address of ``callback`` compiled to ``signature``, once per ``key`` and process.

    ``python_form``: what the plain build calls instead; ``error(exc)``: the exception to raise
    when the callback does not compile (``exc``: numba's)."""
    cf = _CFUNCS.get(key)
    if cf is None:
        import numba

        if numba.config.DISABLE_JIT:
            made_up = max(_BY_ADDRESS, default=0) + 1
            _BY_ADDRESS[made_up] = python_form
            cf = _CFUNCS[key] = made_up
            return made_up
        try:
            compiled = numba.cfunc(signature, cache=False)(callback)
        except numba.core.errors.NumbaError as exc:
            raise error(exc) from None
        _BY_ADDRESS[compiled.address] = python_form
        cf = _CFUNCS[key] = compiled
    return cf if isinstance(cf, int) else cf.address


def python_form_at(addr: int) -> Callable:
    """The Python form of the callback at ``addr`` (the plain build's call)."""
    return _BY_ADDRESS[addr]
