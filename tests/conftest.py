"""Shared fixtures: the paper's scenario and a fixed initial state."""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

# tests/reference.py is an independent oracle, imported as a plain module.
sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="session")
def x0_paper() -> np.ndarray:
    """The initial state used throughout (uniform on [-5, 5], seed 2024)."""
    return np.random.default_rng(2024).uniform(-5, 5, 4)


def pytest_configure(config):
    # SB3 without a log folder (a model built with its defaults) makes an empty SB3-<time>
    # folder in the system's temporary directory at each learn(): keep them in one folder of
    # this session, removed at its end.
    if "SB3_LOGDIR" not in os.environ:
        config._sb3_logdir = os.environ["SB3_LOGDIR"] = tempfile.mkdtemp(prefix="navenv-sb3-")
    # Compile the integrator once in the controlling process, before pytest-xdist starts its
    # workers, so that they load numba's on-disk cache instead of compiling side by side.
    if not hasattr(config, "workerinput"):
        from navenv._warmup import compile_all

        compile_all()


def pytest_unconfigure(config):
    logdir = getattr(config, "_sb3_logdir", None)
    if logdir is not None:
        shutil.rmtree(logdir, ignore_errors=True)
        del os.environ["SB3_LOGDIR"]
