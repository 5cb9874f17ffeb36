r"""The equations of one agent's four layers, and the matrices the integrator applies.

Apart from the uncertainty, everything an agent's states do is linear: its ideal model and
controller (1)-(2), its navigator (4), the DOB control generator (MODEL.md section 5) and its
plant (3). :func:`agent_derivative` writes those equations once, readably, for one agent's
stacked state

.. math::  s_i = (x^{id}_i, z^{id}_i, x^s_i, z^s_i, \hat x_i, \zeta_i, \eta_i, x_i)

and the inputs ``a`` (the ideal model's neighbour sum :math:`\sum_j a_{ij} y^{id}_j`), ``own``
(the agent's last broadcast), ``agg`` (the sum of held neighbour broadcasts) and ``delta``
(the uncertainty). :func:`agent_matrices` evaluates it on unit vectors to obtain

.. math::  s_i' = M_i s_i + P_i a + R_i (own, agg) + k_i + E \Delta_i

which the compiled integrator applies (sparsely); ``tests/test_dynamics.py`` checks the
matrices reproduce the equations and the paper's scalar form.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navenv.algorithms import AlgorithmMatrices
from navenv.model import AgentModel

__all__ = ["AgentMatrices", "agent_derivative", "agent_matrices", "local_layout"]


def local_layout(n: int, m: int, p: int) -> dict[str, slice]:
    """Slices of one agent's stacked state."""
    sizes = [("x_id", n), ("z_id", p), ("x_s", n), ("z_s", p), ("xhat", n), ("zeta", n),
             ("eta", m), ("x", n)]  # fmt: skip
    out, start = {}, 0
    for name, size in sizes:
        out[name] = slice(start, start + size)
        start += size
    out["size"] = slice(0, start)
    return out


def agent_derivative(model: AgentModel, omega: float, alg: AlgorithmMatrices, i: int, s, a, own,
                     agg, one: float = 1.0, delta=None) -> np.ndarray:
    """``s'`` of agent ``i`` for the stacked state ``s`` (see the module docstring).

    ``one`` multiplies the algorithm's constant offsets (so that evaluating with ``one = 0``
    isolates the linear part).
    """
    n, m, p = model.n, model.m, alg.p
    lay = local_layout(n, m, p)
    x_id, z_id, x_s, z_s = s[lay["x_id"]], s[lay["z_id"]], s[lay["x_s"]], s[lay["z_s"]]
    xhat, zeta, eta, x = s[lay["xhat"]], s[lay["zeta"]], s[lay["eta"]], s[lay["x"]]
    A, B, C, Am = model.A, model.B, model.C, model.Am
    # Ideal model (1)-(2): own value and neighbours' values are the true outputs.
    y_id = C @ x_id
    u_id = alg.Hy[i] @ y_id + alg.Ho[i] @ y_id + alg.Hn[i] @ a + alg.Hz[i] @ z_id + one * alg.h0[i]
    f_id = alg.Fy[i] @ y_id + alg.Fn[i] @ a + one * alg.f0[i]
    dx_id = Am @ x_id + B @ u_id + f_id
    dz_id = (alg.Gz[i] @ z_id + alg.Gy[i] @ y_id + alg.Go[i] @ y_id + alg.Gn[i] @ a
             + one * alg.g0[i])  # fmt: skip
    # Navigator (4): held broadcasts instead of neighbours' outputs.
    y_s = C @ x_s
    u_s = alg.Hy[i] @ y_s + alg.Ho[i] @ own + alg.Hn[i] @ agg + alg.Hz[i] @ z_s + one * alg.h0[i]
    f_s = alg.Fy[i] @ y_s + alg.Fn[i] @ agg + one * alg.f0[i]
    dx_s = Am @ x_s + B @ u_s + f_s
    dz_s = (alg.Gz[i] @ z_s + alg.Gy[i] @ y_s + alg.Go[i] @ own + alg.Gn[i] @ agg
            + one * alg.g0[i])  # fmt: skip
    # DOB control generator (MODEL.md section 5), nominal part v^n = u_s.
    e = C @ x - C @ xhat
    xi = zeta + model.BM @ e
    v_c = eta - omega * (model.M @ e)
    u = u_s + v_c
    dxhat = Am @ xhat + B @ u + f_s
    dzeta = model.Abar @ xi
    deta = -omega * v_c + omega * (model.MCAm @ xi)
    # Real plant (3).
    dx = A @ x + B @ u + (0.0 if delta is None else delta)
    return np.concatenate([dx_id, dz_id, dx_s, dz_s, dxhat, dzeta, deta, dx])


@dataclass(frozen=True)
class AgentMatrices:
    """``s' = M s + P a + R (own, agg) + k + E delta`` for every agent (leading axis: agent)."""

    M: np.ndarray  # (N, d, d)
    P: np.ndarray  # (N, d, m)
    R: np.ndarray  # (N, d, 2m)
    k: np.ndarray  # (N, d)


def agent_matrices(models, omega, alg: AlgorithmMatrices) -> AgentMatrices:
    """Evaluate :func:`agent_derivative` on unit vectors: exact, since it is affine."""
    N = len(models)
    n, m, p = models[0].n, models[0].m, alg.p
    d = local_layout(n, m, p)["size"].stop
    M = np.zeros((N, d, d))
    P = np.zeros((N, d, m))
    R = np.zeros((N, d, 2 * m))
    k = np.zeros((N, d))
    zd, zm = np.zeros(d), np.zeros(m)
    # Agents with the same model, omega and algorithm rows have the same matrices (all agents
    # of a ring, a handful of degree classes on a grid): evaluate each class once.
    done: dict[tuple, int] = {}
    names = ("Fy", "Fn", "f0", "Hy", "Ho", "Hn", "Hz", "h0", "Gz", "Gy", "Go", "Gn", "g0")
    for i, model in enumerate(models):
        key = (model, float(omega[i]), *(getattr(alg, nm)[i].tobytes() for nm in names))
        j = done.get(key)
        if j is not None:
            M[i], P[i], R[i], k[i] = M[j], P[j], R[j], k[j]
            continue
        done[key] = i

        def f(s, a, own, agg, one, i=i, model=model):
            return agent_derivative(model, float(omega[i]), alg, i, s, a, own, agg, one)

        for c in range(d):
            M[i, :, c] = f(np.eye(d)[c], zm, zm, zm, 0.0)
        for c in range(m):
            P[i, :, c] = f(zd, np.eye(m)[c], zm, zm, 0.0)
            R[i, :, c] = f(zd, zm, np.eye(m)[c], zm, 0.0)
            R[i, :, m + c] = f(zd, zm, zm, np.eye(m)[c], 0.0)
        k[i] = f(zd, zm, zm, zm, 1.0)
    return AgentMatrices(M, P, R, k)
