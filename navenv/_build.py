"""The two builds of ``navenv._kernel``: compiled by numba, and plain Python.

The plain build is the same source executed without numba. It is used only when a network holds
a Python callable (a user uncertainty) that compiled code cannot call, and by the tests that
check the two builds agree.
"""

from __future__ import annotations

import importlib.util
import pathlib
import sys

from navenv import _kernel as compiled

__all__ = ["compiled", "pure"]


def _load_pure():
    path = pathlib.Path(compiled.__file__)
    spec = importlib.util.spec_from_file_location("navenv._kernel_pure", path)
    module = importlib.util.module_from_spec(spec)
    module._PURE_PYTHON = True
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


pure = _load_pure()
