"""AgentModel: derived matrices and every validation error, with its message."""

from __future__ import annotations

import numpy as np
import pytest

from navenv import AgentModel
from navenv.errors import (
    ArgumentTypeError,
    NonMinimumPhaseError,
    NotHurwitzError,
    RelativeDegreeError,
    ShapeError,
)


def test_scalar_agent_of_example_1():
    m = AgentModel.scalar()
    assert m.n == m.m == 1
    np.testing.assert_array_equal(m.Am, [[-1.0]])
    np.testing.assert_array_equal(m.M, [[1.0]])
    np.testing.assert_array_equal(m.Abar, [[0.0]])  # C Abar = 0: zeta stays 0 for n = m


def test_double_integrator_dob_matrices():
    m = AgentModel.double_integrator()
    np.testing.assert_allclose(m.Am, [[-2.0, -1.0], [-1.0, -1.0]])
    np.testing.assert_allclose(m.C @ m.Abar, np.zeros((1, 2)), atol=1e-15)
    np.testing.assert_allclose(m.zeros, [-1.0])  # y = p + v: Hbar(s) = (s + 1) / ...
    np.testing.assert_allclose(m.BM @ m.C @ m.B, m.B)


def test_hbar_is_transfer_function():
    m = AgentModel.double_integrator()
    s = 0.3 + 2.0j
    np.testing.assert_allclose(m.Hbar(s), m.C @ np.linalg.inv(s * np.eye(2) - m.Am) @ m.B)


def test_models_are_immutable_and_comparable():
    a, b = AgentModel.scalar(), AgentModel(0.0, 1.0, 1.0, -1.0)
    assert a == b and hash(a) == hash(b)
    with pytest.raises(ValueError, match="read-only"):
        a.A[0, 0] = 1.0


_CANON = [[0, 1, 0], [0, 0, 1], [-1, -3, -3]]


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"A": [[0, 1]], "B": 1, "C": 1, "L": 1}, ShapeError, "A: expected a square"),
        ({"A": 0, "B": [[1, 0]], "C": 1, "L": -1}, ShapeError, "at most n = 1 inputs"),
        ({"A": np.zeros((2, 2)), "B": [[0], [1]], "C": [[1], [1]], "L": [[-1], [-1]]},
         ShapeError, "transposed"),
        ({"A": 0, "B": 1, "C": 1, "L": [[1, 2]]}, ShapeError, "L: expected shape"),
        ({"A": np.nan, "B": 1, "C": 1, "L": -1}, ShapeError, "finite"),
        ({"A": "x", "B": 1, "C": 1, "L": -1}, ArgumentTypeError, "A: expected a real matrix"),
        ({"A": 0, "B": 1, "C": 1, "L": 1}, NotHurwitzError, "A_m = A \\+ L C must be Hurwitz"),
        ({"A": 0, "B": 1, "C": 1, "L": 0}, NotHurwitzError, "Hurwitz"),
        ({"A": [[0, 1], [0, 0]], "B": [[0], [1]], "C": [[1, 0]], "L": [[-2], [-1]]},
         RelativeDegreeError, "relative degree above one"),
        ({"A": [[0, 1], [0, 0]], "B": [[0], [1]], "C": [[-1, 1]], "L": [[3], [1]]},
         NonMinimumPhaseError, "minimum phase"),
        # Hbar(s) = (s^2 + 1) / (s + 1)^3: zeros on the imaginary axis are rejected too.
        ({"A": _CANON, "B": [[0], [0], [1]], "C": [[1, 0, 1]], "L": np.zeros((3, 1))},
         NonMinimumPhaseError, "imaginary axis"),
    ],
)
def test_validation_errors(kwargs, error, match):
    with pytest.raises(error, match=match):
        AgentModel(**kwargs)


def test_errors_subclass_builtins():
    with pytest.raises(ValueError):
        AgentModel(0, 1, 1, 1)
    with pytest.raises(TypeError):
        AgentModel("x", 1, 1, -1)
