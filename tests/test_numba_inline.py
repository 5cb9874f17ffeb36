"""navenv._numba_inline: numba's inliner copies a callee once per inline, not once per block."""

import os
import subprocess
import sys

import numba
import pytest
from numba.core import inline_closurecall as ic
from numba.core import ir

import navenv  # noqa: F401  (importing the kernel installs the copy)
from navenv import _numba_inline

# A callee of many blocks (one per branch), each reading the same handful of variables: numba's
# own copy copies the whole scope once per block, the shared memo once per inline.
_BRANCHES = 40
_BODY = "".join(f"    if x > {k}:\n        y = y + {k + 1}.0 * x\n" for k in range(_BRANCHES))
_SOURCE = "def callee(x):\n    y = 0.0\n" + _BODY + "    return y\n"


def _compile_and_count(monkeypatch):
    """Compile a fresh caller of a fresh inlined callee; return (its value, Var copies)."""
    ns: dict = {}
    exec(_SOURCE, ns)
    callee = numba.njit(inline="always")(ns["callee"])

    @numba.njit
    def caller(x):
        return callee(x) + callee(x + 1.0)

    count = [0]
    original = ir.Var.__deepcopy__

    def counting(self, memo):
        count[0] += 1
        return original(self, memo)

    monkeypatch.setattr(ir.Var, "__deepcopy__", counting)
    value = caller(7.5)
    monkeypatch.setattr(ir.Var, "__deepcopy__", original)
    return value, count[0]


def _expected(x):
    ns: dict = {}
    exec(_SOURCE, ns)
    return ns["callee"](x) + ns["callee"](x + 1.0)


def test_the_copy_is_installed_when_the_kernel_loads():
    assert _numba_inline.active()
    assert _numba_inline.apply()  # idempotent


def test_an_inlined_callee_is_copied_once_per_inline_not_once_per_block(monkeypatch):
    value, shared = _compile_and_count(monkeypatch)
    assert value == _expected(7.5)
    # numba's own copy: the module's copy module back, the same compile again
    monkeypatch.setattr(ic, "copy", __import__("copy"))
    assert not _numba_inline.active()
    value_own, own = _compile_and_count(monkeypatch)
    assert value_own == value
    # Two inlines, two copies each, of ~2 x 40 blocks: numba's copies every variable per block.
    assert own > 10 * shared, (own, shared)


def test_it_can_be_turned_off_and_then_leaves_numba_alone():
    env = {**os.environ, "NAVENV_NUMBA_INLINE_COPY": "0"}
    code = ("import navenv; from navenv import _numba_inline as m; "
            "from numba.core import inline_closurecall as ic; import copy; "
            "print(m.active(), ic.copy is copy)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True, timeout=300)
    assert out.stdout.split() == ["False", "True"]


@pytest.mark.parametrize("x", [-1.0, 0.5, 39.5, 100.0])
def test_the_inlined_code_computes_what_python_does(monkeypatch, x):
    ns: dict = {}
    exec(_SOURCE, ns)
    callee = numba.njit(inline="always")(ns["callee"])

    @numba.njit
    def caller(v):
        return callee(v)

    assert caller(x) == ns["callee"](x)


def test_blocks_of_one_inline_share_one_copied_scope_and_a_block_copied_twice_gives_two():
    loc = ir.Loc("f", 1)
    scope = ir.Scope(None, loc)
    blocks = []
    for k in range(2):
        block = ir.Block(scope, loc)
        block.append(ir.Assign(ir.Const(k, loc), scope.define(f"x{k}", loc), loc))
        blocks.append(block)
    shim = ic.copy
    _numba_inline._MEMOS.append(({}, set()))
    try:
        first, second, again = (shim.deepcopy(b) for b in (blocks[0], blocks[1], blocks[0]))
    finally:
        _numba_inline._MEMOS.pop()
    assert first.scope is second.scope and first.scope is not scope  # one copy, shared
    assert again is not first and again.scope is not first.scope  # numba's own fresh copy
    assert shim.deepcopy(blocks[0]).scope is not first.scope  # outside a call: numba's own
