"""``Network``: agent models, graph, control algorithm, uncertainty and DOB filter, as data.

A network is frozen and validated once. It knows nothing of reinforcement learning; the
simulator and the environment read the arrays it packs for the integrator (``packed``).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from navenv._kernel import KernelNet
from navenv.algorithms import Algorithm, AlgorithmMatrices, Consensus
from navenv.dynamics import AgentMatrices, agent_matrices, local_layout
from navenv.errors import ArgumentTypeError, InvalidArgumentError, ShapeError, StepSizeError
from navenv.graph import Graph, make_graph
from navenv.model import AgentModel
from navenv.uncertainty import Uncertainty, make_uncertainty

__all__ = ["Network", "Packed"]


@dataclass(frozen=True)
class Packed:
    """What the integrator needs: the network's arrays, the dimensions and the term table."""

    net: KernelNet
    dims: np.ndarray  # (N, n, m, p, E, d)
    terms: np.ndarray  # (terms, 4): code, row offset in Q, activation, relative
    n_unc_params: int
    lapnorm: float


@dataclass(frozen=True, eq=False)
class Network:
    """A networked system of MODEL.md: one :class:`AgentModel` per agent on a graph.

    Parameters
    ----------
    models : AgentModel or sequence of AgentModel
        One per agent (a single model is used for every agent). All agents must have the same
        ``n`` and ``m``; their matrices may differ.
    graph : Graph or spec accepted by :func:`navenv.graph.make_graph`
        Communication graph (and the neighbourhoods of coupling uncertainties).
    algorithm : Algorithm
        Control algorithm ``(f, g, h)``; default own-broadcast consensus.
    uncertainty : Uncertainty, name or callable
        ``Delta(t, y)`` of the real plant; default none.
    omega : float or sequence
        DOB filter bandwidth ``F(s) = omega / (s + omega)``, per agent or common.
    num_agents : int, optional
        Needed when ``graph`` is a name and ``models`` a single model.
    name : str
        Label used in reprs and plots.
    """

    models: tuple[AgentModel, ...]
    graph: Graph
    algorithm: Algorithm = field(default_factory=Consensus)
    uncertainty: Uncertainty = field(default=None)
    omega: np.ndarray = 30.0
    num_agents: int | None = None
    name: str = ""

    def __post_init__(self) -> None:
        models = self.models
        if isinstance(models, AgentModel):
            models = (models,)
        if not isinstance(models, list | tuple) or not models:
            raise ArgumentTypeError(
                f"models: expected an AgentModel or a non-empty sequence of them, got {models!r}"
            )
        for k, mdl in enumerate(models):
            if not isinstance(mdl, AgentModel):
                raise ArgumentTypeError(f"models[{k}]: expected an AgentModel, got {mdl!r}")
        N = self.num_agents
        graph = self.graph
        if not isinstance(graph, Graph):
            size = N if N is not None else (len(models) if len(models) > 1 else None)
            graph = make_graph(graph, size)
        N = graph.num_nodes
        if len(models) == 1:
            models = models * N
        if len(models) != N:
            raise ShapeError(
                f"models: the graph has {N} agents but {len(models)} models were given; "
                "give one model per agent or a single model for all"
            )
        n, m = models[0].n, models[0].m
        for k, mdl in enumerate(models):
            if (mdl.n, mdl.m) != (n, m):
                raise ShapeError(
                    f"models[{k}]: every agent must have n={n} states and m={m} outputs like "
                    f"models[0], got n={mdl.n}, m={mdl.m}"
                )
        if not isinstance(self.algorithm, Algorithm):
            raise ArgumentTypeError(
                f"algorithm: expected a navenv.algorithms.Algorithm, got {self.algorithm!r}"
            )
        unc = make_uncertainty(self.uncertainty)
        try:
            unc.check(N, n, m)
        except ShapeError as exc:
            raise ShapeError(f"uncertainty: {exc}") from None
        if isinstance(self.omega, bool | str) or (
            np.ndim(self.omega) > 0 and any(isinstance(v, bool | str) for v in np.ravel(self.omega))
        ):
            raise ArgumentTypeError(f"omega: expected a number or numbers, got {self.omega!r}")
        try:
            omega = np.array(self.omega, dtype=np.float64)  # a copy: never freeze the caller's
        except (TypeError, ValueError) as exc:
            raise ArgumentTypeError(
                f"omega: expected a number or numbers, got {self.omega!r}"
            ) from exc
        if omega.ndim == 0:
            omega = np.full(N, float(omega))
        if omega.shape != (N,):
            raise ShapeError(
                f"omega: expected a number or one value per agent ({N},), got {omega.shape}"
            )
        if not np.all(np.isfinite(omega) & (omega > 0)):
            raise InvalidArgumentError(
                f"omega: the DOB filter bandwidth must be positive and finite, got {omega.tolist()}"
            )
        omega.flags.writeable = False
        if self.algorithm.consensus_like and not graph.is_connected():
            warnings.warn(
                f"graph: the communication graph {graph!r} is not connected, so consensus is "
                "only reached within each component",
                stacklevel=3,
            )
        object.__setattr__(self, "models", tuple(models))
        object.__setattr__(self, "graph", graph)
        object.__setattr__(self, "uncertainty", unc)
        object.__setattr__(self, "omega", omega)
        object.__setattr__(self, "num_agents", N)
        # Fail now, not at the first step, if the algorithm's matrices do not fit.
        _ = self.matrices

    # -- dimensions ----------------------------------------------------------------------------
    @property
    def N(self) -> int:
        """Number of agents."""
        return self.graph.num_nodes

    @property
    def n(self) -> int:
        """States per agent."""
        return self.models[0].n

    @property
    def m(self) -> int:
        """Outputs (= inputs) per agent."""
        return self.models[0].m

    @property
    def p(self) -> int:
        """Controller states per agent."""
        return self.matrices.p

    @cached_property
    def matrices(self) -> AlgorithmMatrices:
        """The control algorithm's linear-form matrices for these agents and this graph."""
        return self.algorithm.matrices(self.models, self.graph).check(self.N, self.n, self.m)

    @property
    def state_size(self) -> int:
        """Rows of the integrator's continuous state."""
        return self.N * self.local_size

    @cached_property
    def agent_matrices(self) -> AgentMatrices:
        """Each agent's linear dynamics ``s' = M s + P a + R (own, agg) + k + E Delta``."""
        return agent_matrices(self.models, self.omega, self.matrices)

    @property
    def local_size(self) -> int:
        """Length ``d`` of one agent's stacked state."""
        return local_layout(self.n, self.m, self.p)["size"].stop

    @cached_property
    def packed(self) -> Packed:
        """Arrays for the integrator, built once."""
        N, n, m = self.N, self.n, self.m
        am = self.agent_matrices

        d = self.local_size
        lay = local_layout(n, m, self.p)

        def flat(mat):
            # Nonzeros of every agent's matrix, agent by agent and row-major inside: the
            # integrator's fixed summation order. Rows are absolute (i d + r); columns absolute
            # too, or into the neighbour sums (i m + c) for P.
            rows, cols, vals = [], [], []
            width = mat.shape[2]
            for i in range(N):
                r, c = np.nonzero(mat[i])
                rows.append(i * d + r)
                cols.append(i * (d if width == d else m) + c)
                vals.append(mat[i][r, c])
            cat = np.concatenate
            return cat(rows).astype(np.int64), cat(cols).astype(np.int64), cat(vals)

        C_all = np.stack([x.C for x in self.models])
        ci, cc, ck = np.nonzero(C_all)
        c_out = (ci * m + cc).astype(np.int64)
        c_base = (ci * d + ck).astype(np.int64)
        c_val = np.ascontiguousarray(C_all[ci, cc, ck])
        plant_rows = (np.arange(N)[:, None] * d + lay["x"].start + np.arange(n)).ravel()
        g = self.graph
        order = np.argsort(g.src, kind="stable")
        out_ptr = np.zeros(N + 1, dtype=np.int64)
        np.cumsum(np.bincount(g.src, minlength=N), out=out_ptr[1:])
        C = np.ascontiguousarray(np.stack([x.C for x in self.models]), dtype=np.float64)
        net = KernelNet(
            *flat(am.M), *flat(am.P), c_out, c_base, C,
            # Fresh writeable copies: numba types read-only arrays differently, and a copied
            # (deepcopy/pickle) graph's arrays come back writeable, which would recompile.
            np.array(g.indptr, dtype=np.int64),
            np.array(g.src, dtype=np.int64),
            np.array(g.weight, dtype=np.float64),
            out_ptr, order.astype(np.int64),
            np.ascontiguousarray(am.R), np.ascontiguousarray(am.k), c_val,
            plant_rows.astype(np.int64),
        )  # fmt: skip
        terms = self.uncertainty.terms(N, n, m)
        table = np.zeros((len(terms), 4), dtype=np.int64)
        row = 0
        for k, t in enumerate(terms):
            table[k] = (t.code, row, t.act, t.relative)
            row += t.size
        lapnorm = g.laplacian_norm2() if g.num_links else 1.0
        dims = np.array([N, n, m, self.p, g.num_links, self.local_size], dtype=np.int64)
        return Packed(net, dims, table, row, float(lapnorm) if lapnorm > 0 else 1.0)

    @cached_property
    def max_stable_substep(self) -> float:
        """Largest RK4 substep that keeps every decaying linear mode decaying.

        The modes are each agent's own loop (ideal model, navigator, DOB and plant: the
        eigenvalues of ``M_i``) and the ideal model's network coupling (the eigenvalues of the
        stacked ideal system for up to 1000 ideal states, an infinity-norm bound beyond).
        Modes that do not decay (for example the navigator's marginal consensus mode) are not
        limits. The uncertainty is not included: a large Lipschitz constant can need less.
        """
        from navenv.analysis import rk4_stable_step

        am = self.agent_matrices
        lay = local_layout(self.n, self.m, self.p)
        eigs = [np.linalg.eigvals(am.M).ravel()]  # batched over agents
        ideal = np.r_[lay["x_id"], lay["z_id"]] if self.p else np.arange(lay["x_id"].stop)
        k = ideal.size
        C = np.stack([mdl.C for mdl in self.models])
        g = self.graph
        if self.N * k <= 1000:
            big = np.zeros((self.N * k, self.N * k))
            for i in range(self.N):
                big[i * k : (i + 1) * k, i * k : (i + 1) * k] = am.M[i][np.ix_(ideal, ideal)]
            for e in range(g.num_links):
                i, j, wgt = int(g.dst[e]), int(g.src[e]), float(g.weight[e])
                coupling = wgt * am.P[i][ideal] @ C[j]  # (k, n) acting on x_id of j
                big[i * k : (i + 1) * k, j * k : j * k + self.n] += coupling
            eigs.append(np.linalg.eigvals(big))
        else:
            row = max(
                np.abs(am.M[i][np.ix_(ideal, ideal)]).sum(axis=1).max()
                + g.in_degree[i] * np.abs(am.P[i][ideal]).sum(axis=1).max()
                * np.abs(C).sum(axis=2).max()
                for i in range(self.N)
            )
            eigs.append(np.array([-row]))
        lam = np.concatenate(eigs)
        scale = max(1.0, float(np.abs(lam).max(initial=0.0)))
        # Identical agents repeat their eigenvalues: the stability limit needs each once.
        decaying = np.unique(lam[lam.real < -1e-9 * scale])
        return float(rk4_stable_step(decaying)) if decaying.size else math.inf

    def check_substep(self, dt: float, name: str = "dt") -> None:
        """Raise StepSizeError when ``dt`` exceeds :attr:`max_stable_substep`."""
        limit = self.max_stable_substep
        if dt > limit:
            raise StepSizeError(
                f"{name}: the substep {dt} is too large for RK4 to be stable on this network "
                f"(the DOB filter omega = {self.omega.max()} and A_m set its fastest modes); "
                f"the largest stable substep is {limit:.6g}: use {name} <= {limit:.3g}"
            )

    def sample_uncertainty(self, rng: np.random.Generator) -> np.ndarray:
        """One episode's uncertainty parameters (rows of Q after the trigger's)."""
        q = np.asarray(self.uncertainty.sample(rng, self.N, self.n, self.m), dtype=np.float64)
        if q.shape != (self.packed.n_unc_params,):
            raise ShapeError(
                f"uncertainty {self.uncertainty!r} sampled {q.shape[0]} parameters, expected "
                f"{self.packed.n_unc_params}"
            )
        return q

    def lipschitz(self, rho: float) -> float:
        """``L_Delta`` of the uncertainty on ``||y||_inf <= rho``."""
        return float(self.uncertainty.lipschitz(rho, self.graph, self.m))

    def __repr__(self) -> str:
        label = f"{self.name!r}, " if self.name else ""
        return (
            f"Network({label}N={self.N}, n={self.n}, m={self.m}, graph={self.graph!r}, "
            f"algorithm={self.algorithm!r}, uncertainty={self.uncertainty!r}, "
            f"omega={_omega_repr(self.omega)})"
        )

    def replace(self, **changes) -> Network:
        """A copy with some fields changed (``models``, ``graph``, ``uncertainty``, ...)."""
        valid = {"models", "graph", "algorithm", "uncertainty", "omega", "name"}
        unknown = sorted(set(changes) - valid)
        if unknown:
            raise ArgumentTypeError(
                f"replace: unknown field(s) {unknown}; valid are {sorted(valid)}"
            )
        kw = {
            "models": self.models, "graph": self.graph, "algorithm": self.algorithm,
            "uncertainty": self.uncertainty, "omega": self.omega, "name": self.name,
        }  # fmt: skip
        kw.update(changes)
        return Network(**kw)


def _omega_repr(omega: np.ndarray):
    return float(omega[0]) if np.all(omega == omega[0]) else omega.tolist()
