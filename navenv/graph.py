"""Communication graphs: topologies, Laplacian and edge arrays.

A :class:`Graph` stores the directed communication *links* ``sender -> receiver`` of a network of
``N`` agents as flat edge arrays sorted by ``(receiver, sender)``, with a CSR-style ``indptr`` by
receiver. The simulator holds one broadcast value per link, so these arrays (not an ``N x N``
matrix) are what it indexes.

Conventions (MODEL.md section 1): ``N_i`` are the in-neighbours of ``i`` (the agents ``i`` hears),
``A[i, j]`` is the weight of the link ``j -> i`` and

.. math::

    \\mathrm{Lap} = D_{in} - A, \\qquad (D_{in})_{ii} = \\sum_j A_{ij}.

An undirected edge ``{i, j}`` is stored as the two links ``i -> j`` and ``j -> i`` with equal
weights, so for an undirected graph ``Lap`` is symmetric.

Graphs are built with :meth:`Graph.from_edges`, :meth:`Graph.from_adjacency`,
:meth:`Graph.from_networkx`, the named topologies (:func:`line`, :func:`ring`, :func:`star`,
:func:`complete`, :func:`grid`, :func:`random_geometric`) or :func:`make_graph`, which accepts any
of these descriptions.
"""

from __future__ import annotations

import math
import numbers
import sys
from collections.abc import Iterable
from dataclasses import KW_ONLY, dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.sparse
from scipy.sparse import csgraph

from navenv.errors import ArgumentTypeError, GraphError, InvalidArgumentError, UnknownNameError

__all__ = [
    "GRAPH_NAMES",
    "Graph",
    "complete",
    "grid",
    "line",
    "make_graph",
    "random_geometric",
    "ring",
    "star",
]

#: Names accepted by :func:`make_graph`.
GRAPH_NAMES: tuple[str, ...] = ("complete", "grid", "line", "random_geometric", "ring", "star")

# Above this many nodes a dense N x N Laplacian (8 N^2 bytes) and its O(N^3) SVD stop being cheap,
# so laplacian_norm2 switches to ARPACK on the sparse matrix.
_DENSE_NORM_MAX_NODES = 1000

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


# --------------------------------------------------------------------------------------------
# Argument checks shared by the constructors
# --------------------------------------------------------------------------------------------


def _as_int(value: Any, arg: str, minimum: int | None = None, what: str = "") -> int:
    """Return ``value`` as an ``int``, rejecting bools and floats; check ``value >= minimum``."""
    # bool is an int subclass, but num_nodes=True is always a mistake.
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise ArgumentTypeError(
            f"{arg}: expected an int, got {type(value).__name__} {value!r}; "
            "give a whole number (a Python int or numpy integer, not a float or bool)"
        )
    result = int(value)
    if minimum is not None and result < minimum:
        raise GraphError(f"{arg}: got {result}; {what or f'it must be >= {minimum}'}")
    return result


def _as_bool(value: Any, arg: str) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise ArgumentTypeError(
            f"{arg}: expected True or False, got {type(value).__name__} {value!r}"
        )
    return bool(value)


def _as_name(value: Any) -> str | None:
    if value is not None and not isinstance(value, str):
        raise ArgumentTypeError(f"name: expected a str or None, got {type(value).__name__}")
    return value


def _as_index_array(value: Any, arg: str) -> IntArray:
    """A 1-D int64 array of node indices (an empty sequence of any dtype is allowed)."""
    arr = np.asarray(value)
    if arr.ndim != 1:
        raise GraphError(f"{arg}: expected a 1-D array of node indices, got shape {arr.shape}")
    if arr.size and arr.dtype.kind not in "iu":
        raise ArgumentTypeError(
            f"{arg}: node indices must be integers, got dtype {arr.dtype}; nodes are 0..N-1"
        )
    return arr.astype(np.int64)


def _as_weight_array(value: Any, arg: str, size: int) -> FloatArray:
    """A 1-D float64 array of ``size`` weights; a scalar is broadcast to every link."""
    arr = np.asarray(value)
    if arr.dtype.kind in "bcSUMmV":
        raise ArgumentTypeError(f"{arg}: weights must be real numbers, got dtype {arr.dtype}")
    try:
        arr = arr.astype(np.float64)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(f"{arg}: weights must be real numbers ({exc})") from exc
    if arr.ndim == 0:
        return np.full(size, float(arr))
    if arr.shape != (size,):
        raise GraphError(
            f"{arg}: expected one weight per edge, shape ({size},), got shape {arr.shape}"
        )
    return arr


def _check_links(
    a: IntArray, b: IntArray, w: FloatArray, n: int, *, arg: str, weight_arg: str, pairs: bool
) -> None:
    """Raise GraphError for the first bad entry of the links ``a[k] -> b[k]`` with weight ``w[k]``.

    ``pairs=True`` treats ``(a, b)`` and ``(b, a)`` as the same undirected edge when looking for
    duplicates. Positions are those of the caller's input, so the message points at what to fix.
    """
    bad = np.flatnonzero((a < 0) | (a >= n) | (b < 0) | (b >= n))
    if bad.size:
        k = int(bad[0])
        node = int(a[k]) if not 0 <= a[k] < n else int(b[k])
        raise GraphError(
            f"{arg}: unknown node {node} in ({int(a[k])}, {int(b[k])}) at position {k}; "
            f"nodes are 0..{n - 1} (num_nodes={n})"
        )
    bad = np.flatnonzero(a == b)
    if bad.size:
        k = int(bad[0])
        raise GraphError(
            f"{arg}: self-loop ({int(a[k])}, {int(b[k])}) at position {k}; "
            "a node cannot be its own neighbour"
        )
    bad = np.flatnonzero(~(np.isfinite(w) & (w > 0)))
    if bad.size:
        k = int(bad[0])
        raise GraphError(
            f"{weight_arg}: weight {float(w[k])!r} at position {k} is not positive and finite; "
            "weights must be finite and > 0 (leave a link out instead of giving it weight 0)"
        )
    if pairs:
        key = np.minimum(a, b) * n + np.maximum(a, b)
    else:
        key = b * n + a
    order = np.argsort(key, kind="stable")
    skey = key[order]
    dup = np.flatnonzero(skey[1:] == skey[:-1])
    if dup.size:
        # The stable sort keeps equal keys in input order, so order[dup + 1] are the repeats and
        # the first occurrence of a key is where searchsorted lands.
        k = int(order[dup + 1].min())
        k0 = int(order[np.searchsorted(skey, key[k])])
        hint = "an undirected edge {i, j} is listed once" if pairs else "list each link once"
        raise GraphError(
            f"{arg}: duplicate link ({int(a[k])}, {int(b[k])}) at position {k} "
            f"(already given at position {k0}); {hint}"
        )


def _first_asymmetric(row: IntArray, col: IntArray, val: FloatArray, n: int) -> int | None:
    """Index of the first entry ``(row, col)`` whose mirror is missing or has another value.

    Entries must be unique. O(E log E): it never forms the N x N matrix.
    """
    if row.size == 0:
        return None
    key = row * n + col
    order = np.argsort(key, kind="stable")
    skey = key[order]
    pos = np.minimum(np.searchsorted(skey, col * n + row), skey.size - 1)
    mirror = order[pos]
    ok = (skey[pos] == col * n + row) & (val[mirror] == val)
    bad = np.flatnonzero(~ok)
    return int(bad[0]) if bad.size else None


def _mirror_value(row: IntArray, col: IntArray, val: FloatArray, k: int) -> float:
    hit = np.flatnonzero((row == col[k]) & (col == row[k]))
    return float(val[hit[0]]) if hit.size else 0.0


def _read_only(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, copy=True)
    arr.flags.writeable = False
    return arr


def _rebuild_graph(
    cls: type[Graph],
    num_nodes: int,
    src: IntArray,
    dst: IntArray,
    weight: FloatArray,
    directed: bool,
    name: str | None,
) -> Graph:
    # Pickle and deepcopy go through __init__ so that restored arrays are read-only again
    # (numpy unpickles arrays as writeable) and a tampered pickle is validated.
    return cls(num_nodes, src, dst, weight, directed=directed, name=name)


# --------------------------------------------------------------------------------------------
# Graph
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, repr=False)
class Graph:
    """An immutable communication graph stored as links ``sender -> receiver``.

    Most code should build graphs with the constructors (:meth:`from_edges`,
    :meth:`from_adjacency`, :meth:`from_networkx`, :meth:`line`, ...) or :func:`make_graph`; the
    raw constructor takes the links themselves, in any order, and sorts them.

    Parameters
    ----------
    num_nodes : int
        Number of agents ``N >= 1``; nodes are ``0..N-1``.
    src, dst : array_like of int, shape (E,)
        Link ``k`` goes from ``src[k]`` (sender) to ``dst[k]`` (receiver, who hears ``src[k]``).
    weight : array_like of float, shape (E,) or scalar
        Positive finite weight of each link, ``A[dst[k], src[k]] = weight[k]``.
    directed : bool, default False
        If False, every link must come with its reverse at the same weight.
    name : str, optional
        A label shown by ``repr``. It is not part of equality: two graphs with the same links are
        equal whatever their names.

    Attributes
    ----------
    src, dst : ndarray of int64, shape (E,)
        Links sorted by ``(dst, src)``, so any sum over the links into a node runs in a fixed
        order. Read-only.
    weight : ndarray of float64, shape (E,)
        Link weights in the same order. Read-only.
    indptr : ndarray of int64, shape (N + 1,)
        The links into receiver ``i`` are positions ``indptr[i]:indptr[i + 1]`` (CSR by
        receiver). Read-only.

    Raises
    ------
    GraphError
        Self-loops, unknown nodes, duplicate links, bad weights, ``N < 1``, or (undirected) a link
        without its reverse.
    ArgumentTypeError
        Non-integer sizes or indices.

    Examples
    --------
    >>> g = line(4)
    >>> g
    Graph(num_nodes=4, links=6, directed=False, name='line')
    >>> g.neighbours(1)
    array([0, 2])
    """

    num_nodes: int
    src: IntArray
    dst: IntArray
    weight: FloatArray
    _: KW_ONLY
    directed: bool = False
    name: str | None = None
    indptr: IntArray = field(init=False)

    def __post_init__(self) -> None:
        n = _as_int(self.num_nodes, "num_nodes", 1, "a graph needs at least one node")
        directed = _as_bool(self.directed, "directed")
        name = _as_name(self.name)
        src = _as_index_array(self.src, "src")
        dst = _as_index_array(self.dst, "dst")
        if src.shape != dst.shape:
            raise GraphError(
                f"src/dst: got {src.size} senders and {dst.size} receivers; "
                "they must have the same length"
            )
        weight = _as_weight_array(self.weight, "weight", src.size)
        _check_links(src, dst, weight, n, arg="src/dst", weight_arg="weight", pairs=False)
        order = np.lexsort((src, dst))
        src, dst, weight = src[order], dst[order], weight[order]
        if not directed:
            k = _first_asymmetric(dst, src, weight, n)
            if k is not None:
                raise GraphError(
                    f"src/dst: link ({int(src[k])}, {int(dst[k])}) with weight "
                    f"{float(weight[k])!r} has no reverse link ({int(dst[k])}, {int(src[k])}) "
                    "of the same weight; an undirected graph (directed=False) needs every link "
                    "in both directions (Graph.from_edges adds them), or pass directed=True"
                )
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(dst, minlength=n), out=indptr[1:])
        # object.__setattr__ because the dataclass is frozen; this is the only place it is set.
        object.__setattr__(self, "num_nodes", n)
        object.__setattr__(self, "directed", directed)
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "src", _read_only(src))
        object.__setattr__(self, "dst", _read_only(dst))
        object.__setattr__(self, "weight", _read_only(weight))
        object.__setattr__(self, "indptr", _read_only(indptr))

    # ---------------------------------------------------------------- dunder methods

    def __repr__(self) -> str:
        name = "" if self.name is None else f", name={self.name!r}"
        return (
            f"Graph(num_nodes={self.num_nodes}, links={self.num_links}, "
            f"directed={self.directed}{name})"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Graph):
            return NotImplemented
        return (
            self.num_nodes == other.num_nodes
            and self.directed == other.directed
            and np.array_equal(self.src, other.src)
            and np.array_equal(self.dst, other.dst)
            and np.array_equal(self.weight, other.weight)
        )

    def __hash__(self) -> int:
        return hash(
            (
                self.num_nodes,
                self.directed,
                self.src.tobytes(),
                self.dst.tobytes(),
                self.weight.tobytes(),
            )
        )

    def __reduce__(self) -> tuple[Any, ...]:
        return (
            _rebuild_graph,
            (
                type(self),
                self.num_nodes,
                self.src,
                self.dst,
                self.weight,
                self.directed,
                self.name,
            ),
        )

    # ---------------------------------------------------------------- structure

    @property
    def num_links(self) -> int:
        """Number of directed links ``E`` (an undirected edge counts twice)."""
        return int(self.src.size)

    @cached_property
    def in_degree(self) -> FloatArray:
        """Weighted in-degree ``sum_j A[i, j]``, float64 shape (N,), read-only."""
        # bincount returns int64 when there are no links; the degree is always float64.
        degree = np.bincount(self.dst, weights=self.weight, minlength=self.num_nodes)
        return _read_only(degree.astype(np.float64))

    @cached_property
    def out_degree(self) -> FloatArray:
        """Weighted out-degree ``sum_i A[i, j]``, float64 shape (N,), read-only."""
        # bincount returns int64 when there are no links; the degree is always float64.
        degree = np.bincount(self.src, weights=self.weight, minlength=self.num_nodes)
        return _read_only(degree.astype(np.float64))

    @property
    def max_in_neighbours(self) -> int:
        """Largest number of in-neighbours of a node (0 when there are no links)."""
        return int(np.diff(self.indptr).max())

    def neighbours(self, i: int) -> IntArray:
        """In-neighbours of node ``i`` (the nodes ``i`` hears), sorted, int64, read-only.

        Parameters
        ----------
        i : int
            A node, ``0 <= i < num_nodes``.
        """
        i = _as_int(i, "i")
        if not 0 <= i < self.num_nodes:
            raise InvalidArgumentError(
                f"i: node {i} is not in the graph; nodes are 0..{self.num_nodes - 1}"
            )
        return self.src[self.indptr[i] : self.indptr[i + 1]]

    @property
    def edges(self) -> list[tuple[int, int]]:
        """The links as ``(sender, receiver)`` tuples, in the stored order."""
        return list(zip(self.src.tolist(), self.dst.tolist(), strict=True))

    # ---------------------------------------------------------------- matrices

    def adjacency(self, sparse: bool = False) -> np.ndarray | scipy.sparse.csr_array:
        """Weighted adjacency ``A``, with ``A[i, j]`` the weight of link ``j -> i``.

        Parameters
        ----------
        sparse : bool, default False
            Return a ``scipy.sparse.csr_array`` instead of a dense float64 ndarray. Use it for
            large graphs: the dense matrix takes ``8 N^2`` bytes.
        """
        n = self.num_nodes
        if sparse:
            # The links are already CSR by receiver: rows = dst, columns = src in sorted order.
            return scipy.sparse.csr_array(
                (self.weight.copy(), self.src.copy(), self.indptr.copy()), shape=(n, n)
            )
        a = np.zeros((n, n))
        a[self.dst, self.src] = self.weight
        return a

    def laplacian(self, sparse: bool = False) -> np.ndarray | scipy.sparse.csr_array:
        """Graph Laplacian ``Lap = D_in - A`` (rows sum to zero).

        .. math::

            \\mathrm{Lap}_{ii} = \\sum_{j \\in N_i} a_{ij}, \\qquad
            \\mathrm{Lap}_{ij} = -a_{ij} \\ (i \\ne j)

        so ``(Lap x)_i = sum_{j in N_i} a_ij (x_i - x_j)`` and the consensus dynamics are
        ``x' = -Lap x``.

        Parameters
        ----------
        sparse : bool, default False
            Return a ``scipy.sparse.csr_array`` instead of a dense float64 ndarray.
        """
        if sparse:
            diag = scipy.sparse.diags_array(self.in_degree.copy(), format="csr")
            lap = scipy.sparse.csr_array(diag - self.adjacency(sparse=True))
            lap.sort_indices()
            return lap
        n = self.num_nodes
        lap = np.zeros((n, n))
        lap[self.dst, self.src] = -self.weight
        lap[np.diag_indices(n)] = self.in_degree
        return lap

    def laplacian_norm2(self) -> float:
        """Spectral norm ``||Lap||_2`` (largest singular value), computed once and cached.

        Dense LAPACK up to 1000 nodes. Above, ARPACK ``eigsh`` in shift-invert mode on the sparse
        matrix ``M = Lap`` (undirected: symmetric positive semi-definite, so ``||Lap||_2`` is its
        largest eigenvalue) or ``M = Lap^T Lap`` (directed: the largest eigenvalue is
        ``||Lap||_2^2``), shifted just above the bound ``||Lap||_1 ||Lap||_inf >= ||Lap||_2^2``
        (undirected: ``2 max_i d_i >= ||Lap||_2``). The start vector is fixed, so the value is
        reproducible, and it agrees with the dense value to rounding.
        """
        cached = self.__dict__.get("_laplacian_norm2")
        if cached is not None:
            return cached
        if self.num_links == 0:
            value = 0.0
        elif self.num_nodes <= _DENSE_NORM_MAX_NODES:
            lap = self.laplacian()
            if self.directed:
                value = float(np.linalg.norm(lap, 2))
            else:
                value = float(np.linalg.eigvalsh(lap)[-1])
        else:
            value = _sparse_laplacian_norm2(self)
        self.__dict__["_laplacian_norm2"] = value
        return value

    # ---------------------------------------------------------------- connectivity

    def _num_components(self, connection: str) -> int:
        n_comp, _ = csgraph.connected_components(
            self.adjacency(sparse=True), directed=self.directed, connection=connection
        )
        return int(n_comp)

    def is_connected(self) -> bool:
        """Connected (undirected) or weakly connected (directed), in O(N + E)."""
        return self._num_components("weak") == 1

    def is_strongly_connected(self) -> bool:
        """Every node reaches every other along links, in O(N + E).

        Same as :meth:`is_connected` for an undirected graph.
        """
        return self._num_components("strong") == 1

    # ---------------------------------------------------------------- constructors

    @classmethod
    def from_edges(
        cls,
        edges: Iterable[tuple[int, int]] | npt.ArrayLike,
        num_nodes: int | None = None,
        *,
        directed: bool = False,
        weights: npt.ArrayLike | None = None,
        name: str | None = None,
    ) -> Graph:
        """Build a graph from a list of edges.

        Parameters
        ----------
        edges : iterable of (int, int) pairs, or int array of shape (E, 2)
            Undirected: ``(a, b)`` is the edge ``{a, b}`` (both links). Directed: ``(a, b)``
            means ``a`` sends to ``b`` (``b`` hears ``a``).
        num_nodes : int, optional
            Number of nodes; defaults to the largest index + 1 (required if ``edges`` is empty).
        directed : bool, default False
        weights : array_like of float, shape (E,), or float, optional
            Positive finite weight per edge (default 1).
        name : str, optional

        Raises
        ------
        GraphError
            Self-loops, unknown nodes, duplicate edges (for an undirected graph ``(a, b)`` and
            ``(b, a)`` are the same edge), non-positive or non-finite weights.
        ArgumentTypeError
            Items that are not pairs of ints.

        Examples
        --------
        >>> Graph.from_edges([(0, 1), (1, 2)]).edges
        [(1, 0), (0, 1), (2, 1), (1, 2)]
        """
        a, b = _parse_edges(edges)
        return _from_pairs(cls, a, b, weights, num_nodes, directed=directed, name=name, arg="edges")

    @classmethod
    def from_adjacency(
        cls,
        adjacency: npt.ArrayLike | scipy.sparse.sparray | scipy.sparse.spmatrix,
        *,
        directed: bool | None = None,
        name: str | None = None,
    ) -> Graph:
        """Build a graph from a weighted adjacency matrix.

        Parameters
        ----------
        adjacency : array_like or scipy sparse matrix, shape (N, N)
            ``adjacency[i, j] != 0`` means ``i`` hears ``j`` (link ``j -> i``) with that weight.
            Entries must be finite and non-negative with a zero diagonal; bools count as 0/1.
        directed : bool, optional
            None infers it: a symmetric matrix gives an undirected graph. False with a
            non-symmetric matrix is an error.
        name : str, optional
        """
        if scipy.sparse.issparse(adjacency):
            coo = scipy.sparse.coo_array(adjacency, copy=True)
            if coo.ndim != 2:
                raise GraphError(f"adjacency: expected a 2-D matrix, got {coo.ndim}-D")
            shape = coo.shape
            coo.sum_duplicates()
            data = _adjacency_values(coo.data)
            keep = data != 0
            row = coo.row.astype(np.int64)[keep]
            col = coo.col.astype(np.int64)[keep]
            val = data[keep]
        else:
            dense = np.asarray(adjacency)
            if dense.ndim != 2:
                raise GraphError(
                    f"adjacency: expected a 2-D (N, N) matrix, got shape {dense.shape}"
                )
            shape = dense.shape
            dense = _adjacency_values(dense)
            # NaN != 0, so non-finite entries are kept here and rejected below.
            row, col = np.nonzero(dense)
            row, col = row.astype(np.int64), col.astype(np.int64)
            val = dense[row, col]
        if shape[0] != shape[1]:
            raise GraphError(f"adjacency: expected a square (N, N) matrix, got shape {shape}")
        n = shape[0]
        if n < 1:
            raise GraphError("adjacency: got a 0 x 0 matrix; a graph needs at least one node")
        if directed is not None:
            directed = _as_bool(directed, "directed")
        for mask, problem in (
            (~np.isfinite(val), "is not finite"),
            (val < 0, "is negative; weights must be positive (0 means no link)"),
            (
                row == col,
                "is a self-loop; the diagonal must be zero (a node cannot be its own neighbour)",
            ),
        ):
            bad = np.flatnonzero(mask)
            if bad.size:
                k = int(bad[0])
                raise GraphError(
                    f"adjacency: adjacency[{int(row[k])}, {int(col[k])}] = {float(val[k])!r} "
                    f"{problem}"
                )
        k = _first_asymmetric(row, col, val, n)
        if directed is None:
            directed = k is not None
        elif not directed and k is not None:
            i, j = int(row[k]), int(col[k])
            raise GraphError(
                f"adjacency: not symmetric: adjacency[{i}, {j}] = {float(val[k])!r} but "
                f"adjacency[{j}, {i}] = {_mirror_value(row, col, val, k)!r}; an undirected graph "
                "(directed=False) needs a symmetric matrix; pass directed=True or None "
                f"(adjacency[i, j] is the weight of the link j -> i)"
            )
        return cls(n, col, row, val, directed=directed, name=name)

    @classmethod
    def from_networkx(cls, graph: Any, *, name: str | None = None) -> Graph:
        """Build a graph from a ``networkx.Graph`` or ``networkx.DiGraph``.

        Nodes already labelled ``0..N-1`` keep their labels; otherwise they are relabelled
        ``0..N-1`` in sorted order. The edge attribute ``'weight'`` is used when present
        (default 1). A DiGraph edge ``(u, v)`` is the link ``u -> v``.

        Raises
        ------
        ImportError
            networkx is not installed.
        ArgumentTypeError
            Not a networkx graph, a multigraph, or node labels that cannot be sorted.
        """
        try:
            import networkx as nx
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError(
                "Graph.from_networkx needs networkx, an optional dependency of navenv; "
                "install it with `pip install networkx`"
            ) from exc
        if not isinstance(graph, nx.Graph):
            raise ArgumentTypeError(
                f"graph: expected a networkx.Graph or networkx.DiGraph, got {type(graph).__name__}"
            )
        if graph.is_multigraph():
            raise ArgumentTypeError(
                f"graph: multigraphs ({type(graph).__name__}) are not supported, since a link "
                "has one weight; convert with networkx.Graph(g) or networkx.DiGraph(g)"
            )
        nodes = list(graph.nodes)
        n = len(nodes)
        if n == 0:
            raise GraphError("graph: has no nodes; a graph needs at least one node")
        if set(nodes) == set(range(n)):
            order: list[Any] = list(range(n))
        else:
            try:
                order = sorted(nodes)
            except TypeError as exc:
                raise ArgumentTypeError(
                    f"graph: node labels cannot be sorted ({exc}); relabel them first, e.g. "
                    "networkx.convert_node_labels_to_integers(g)"
                ) from exc
        index = {node: k for k, node in enumerate(order)}
        a, b, w = [], [], []
        for u, v, data in graph.edges(data=True):
            a.append(index[u])
            b.append(index[v])
            w.append(data.get("weight", 1.0))
        return _from_pairs(
            cls,
            np.asarray(a, dtype=np.int64),
            np.asarray(b, dtype=np.int64),
            w,
            n,
            directed=graph.is_directed(),
            name=name,
            arg="graph",
        )

    # ---------------------------------------------------------------- named topologies

    @classmethod
    def line(cls, n: int, *, directed: bool = False) -> Graph:
        """Path ``0 - 1 - ... - (n-1)``; directed: links ``i -> i+1`` only.

        Parameters
        ----------
        n : int
            Number of nodes, ``n >= 1`` (one node has no links).
        directed : bool, default False
        """
        n = _as_int(n, "n", 1, "a line needs n >= 1 nodes")
        i = np.arange(n - 1, dtype=np.int64)
        return _from_pairs(cls, i, i + 1, None, n, directed=directed, name="line", arg="line")

    @classmethod
    def ring(cls, n: int, *, directed: bool = False) -> Graph:
        """Cycle ``0 - 1 - ... - (n-1) - 0``; directed: links ``i -> (i+1) mod n`` only.

        Parameters
        ----------
        n : int
            Number of nodes, ``n >= 3`` (fewer would repeat a link or make a self-loop).
        directed : bool, default False
        """
        n = _as_int(n, "n", 3, "a ring needs n >= 3 nodes (use line for 1 or 2)")
        i = np.arange(n, dtype=np.int64)
        return _from_pairs(cls, i, (i + 1) % n, None, n, directed=directed, name="ring", arg="ring")

    @classmethod
    def star(cls, n: int, center: int = 0, *, directed: bool = False) -> Graph:
        """Star: ``center`` linked to every other node; directed: links ``center -> leaf``.

        The directed star is a leader-follower topology: the leaves hear the center and the
        center hears no one.

        Parameters
        ----------
        n : int
            Number of nodes, ``n >= 2``.
        center : int, default 0
            The hub, ``0 <= center < n``.
        directed : bool, default False
        """
        n = _as_int(n, "n", 2, "a star needs n >= 2 nodes")
        center = _as_int(center, "center")
        if not 0 <= center < n:
            raise GraphError(f"center: got {center}; it must be a node, 0 <= center < n={n}")
        leaves = np.flatnonzero(np.arange(n) != center).astype(np.int64)
        hub = np.full(leaves.size, center, dtype=np.int64)
        return _from_pairs(cls, hub, leaves, None, n, directed=directed, name="star", arg="star")

    @classmethod
    def complete(cls, n: int) -> Graph:
        """Complete graph on ``n >= 1`` nodes (every pair linked both ways)."""
        n = _as_int(n, "n", 1, "a complete graph needs n >= 1 nodes")
        i, j = np.triu_indices(n, 1)
        return _from_pairs(
            cls,
            i.astype(np.int64),
            j.astype(np.int64),
            None,
            n,
            directed=False,
            name="complete",
            arg="complete",
        )

    @classmethod
    def grid(cls, rows: int, cols: int, *, periodic: bool = False) -> Graph:
        """2-D lattice of ``rows x cols`` nodes, node ``r * cols + c`` at row ``r``, column ``c``.

        Each node is linked to its horizontal and vertical neighbours: degree 2 at a corner, 3 on
        a side, 4 inside.

        Parameters
        ----------
        rows, cols : int
            Lattice size, each ``>= 1``.
        periodic : bool, default False
            Wrap around both ways (a torus, every degree 4); needs ``rows, cols >= 3``, since a
            wrap-around on a side of length 1 or 2 would make a self-loop or repeat a link.
        """
        rows = _as_int(rows, "rows", 1, "a grid needs rows >= 1")
        cols = _as_int(cols, "cols", 1, "a grid needs cols >= 1")
        periodic = _as_bool(periodic, "periodic")
        if periodic and (rows < 3 or cols < 3):
            raise GraphError(
                f"periodic: a periodic grid needs rows >= 3 and cols >= 3, got {rows} x {cols}; "
                "a wrap-around on a side of length 1 or 2 would make a self-loop or repeat a link"
            )
        idx = np.arange(rows * cols, dtype=np.int64).reshape(rows, cols)
        a = [idx[:, :-1].ravel(), idx[:-1, :].ravel()]
        b = [idx[:, 1:].ravel(), idx[1:, :].ravel()]
        if periodic:
            a += [idx[:, -1], idx[-1, :]]
            b += [idx[:, 0], idx[0, :]]
        return _from_pairs(
            cls,
            np.concatenate(a),
            np.concatenate(b),
            None,
            rows * cols,
            directed=False,
            name="grid",
            arg="grid",
        )

    @classmethod
    def random_geometric(
        cls, n: int, radius: float, *, seed: int | np.random.Generator, dim: int = 2
    ) -> Graph:
        """Random geometric graph: ``n`` uniform points in ``[0, 1]^dim``, linked within ``radius``.

        Points are drawn with ``numpy.random.default_rng(seed).random((n, dim))``; nodes ``i`` and
        ``j`` are linked when their Euclidean distance is ``<= radius``. Pairs are found with
        ``scipy.spatial.cKDTree``, in O(n log n + E).

        Parameters
        ----------
        n : int
            Number of nodes, ``n >= 1``.
        radius : float
            Link distance, finite and ``> 0``. In 2-D, ``sqrt(d / (pi n))`` gives a mean degree of
            about ``d`` (less near the boundary).
        seed : int or numpy.random.Generator
            Required, so that the graph is reproducible.
        dim : int, default 2
            Dimension of the cube, ``>= 1``.

        Notes
        -----
        The result may be disconnected; check :meth:`is_connected` if it matters.
        """
        from scipy.spatial import cKDTree

        n = _as_int(n, "n", 1, "a random geometric graph needs n >= 1 nodes")
        dim = _as_int(dim, "dim", 1, "the dimension must be >= 1")
        if isinstance(radius, bool | np.bool_) or not isinstance(radius, numbers.Real):
            raise ArgumentTypeError(
                f"radius: expected a real number, got {type(radius).__name__} {radius!r}"
            )
        radius = float(radius)
        if not (math.isfinite(radius) and radius > 0):
            raise InvalidArgumentError(f"radius: got {radius!r}; it must be finite and > 0")
        rng = _as_rng(seed)
        points = rng.random((n, dim))
        pairs = cKDTree(points).query_pairs(radius, output_type="ndarray").astype(np.int64)
        pairs = pairs.reshape(-1, 2)
        return _from_pairs(
            cls,
            pairs[:, 0],
            pairs[:, 1],
            None,
            n,
            directed=False,
            name="random_geometric",
            arg="random_geometric",
        )


# --------------------------------------------------------------------------------------------
# Construction helpers
# --------------------------------------------------------------------------------------------


def _as_rng(seed: Any) -> np.random.Generator:
    if seed is None:
        raise InvalidArgumentError(
            "seed: got None; random_geometric needs a seed (an int >= 0 or a "
            "numpy.random.Generator) so that the graph is reproducible"
        )
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, int | np.integer):
        raise ArgumentTypeError(
            f"seed: expected an int >= 0 or a numpy.random.Generator, got {type(seed).__name__}"
        )
    if seed < 0:
        raise InvalidArgumentError(f"seed: got {int(seed)}; it must be >= 0")
    return np.random.default_rng(int(seed))


def _sparse_laplacian_norm2(graph: Graph) -> float:
    """``||Lap||_2`` by shift-invert Lanczos; O(fill-in of a sparse LU), no N x N matrix."""
    from scipy.sparse.linalg import eigsh

    lap = graph.laplacian(sparse=True)
    if graph.directed:
        matrix = (lap.T @ lap).tocsc()
        absolute = abs(lap)
        bound = float(absolute.sum(axis=0).max() * absolute.sum(axis=1).max())
    else:
        matrix = lap.tocsc()
        bound = 2.0 * float(graph.in_degree.max())
    # Plain Lanczos for the top eigenvalue stalls on clustered spectra (a 10,000-node line takes
    # minutes). Shift-invert with sigma just above every eigenvalue maps the top one to an
    # isolated dominant eigenvalue of (M - sigma I)^-1, which converges in a few iterations. The
    # relative margin keeps M - sigma I nonsingular when the bound is attained (an even ring).
    sigma = bound * (1.0 + 1e-8)
    # ARPACK starts from a random vector unless given one; fix it for reproducibility. Not the
    # ones vector: it is in the kernel of Lap.
    v0 = np.random.default_rng(0).standard_normal(graph.num_nodes)
    top = float(eigsh(matrix, k=1, sigma=sigma, which="LM", v0=v0, return_eigenvectors=False)[0])
    return math.sqrt(max(top, 0.0)) if graph.directed else top


def _parse_edges(edges: Any) -> tuple[IntArray, IntArray]:
    """Senders and receivers of an edge list, as int64 arrays (input order kept)."""
    if isinstance(edges, str | bytes):
        raise ArgumentTypeError("edges: got a string; expected pairs (a, b) of node indices")
    if isinstance(edges, np.ndarray):
        if edges.size == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        if edges.ndim != 2 or edges.shape[1] != 2:
            raise GraphError(f"edges: expected an array of shape (E, 2), got shape {edges.shape}")
        if edges.dtype.kind not in "iu":
            raise ArgumentTypeError(
                f"edges: node indices must be integers, got dtype {edges.dtype}"
            )
        arr = edges.astype(np.int64)
        return arr[:, 0].copy(), arr[:, 1].copy()
    if not isinstance(edges, Iterable):
        raise ArgumentTypeError(
            f"edges: expected an iterable of (a, b) pairs or an (E, 2) int array, "
            f"got {type(edges).__name__}"
        )
    items = list(edges)
    a = np.empty(len(items), dtype=np.int64)
    b = np.empty(len(items), dtype=np.int64)
    for k, item in enumerate(items):
        if isinstance(item, str | bytes) or not isinstance(item, Iterable):
            raise ArgumentTypeError(
                f"edges: item {item!r} at position {k} is not a pair; each edge is (a, b)"
            )
        pair = tuple(item)
        if len(pair) != 2:
            raise ArgumentTypeError(
                f"edges: item {item!r} at position {k} has {len(pair)} entries; "
                "each edge is a pair (a, b)"
            )
        for node in pair:
            if isinstance(node, bool | np.bool_) or not isinstance(node, int | np.integer):
                raise ArgumentTypeError(
                    f"edges: node {node!r} in {item!r} at position {k} is not an int; "
                    "nodes are integers 0..N-1"
                )
        a[k], b[k] = pair
    return a, b


def _from_pairs(
    cls: type[Graph],
    a: IntArray,
    b: IntArray,
    weights: Any,
    num_nodes: int | None,
    *,
    directed: bool,
    name: str | None,
    arg: str,
) -> Graph:
    """Validate edges ``(a[k], b[k])`` and build the graph (both links per edge if undirected)."""
    directed = _as_bool(directed, "directed")
    if num_nodes is None:
        if a.size == 0:
            raise GraphError(f"{arg}: no edges and num_nodes not given; give num_nodes")
        n = int(max(a.max(), b.max())) + 1
        n = max(n, 1)
    else:
        n = _as_int(num_nodes, "num_nodes", 1, "a graph needs at least one node")
    w = np.ones(a.size) if weights is None else _as_weight_array(weights, "weights", a.size)
    _check_links(a, b, w, n, arg=arg, weight_arg="weights", pairs=not directed)
    if directed:
        return cls(n, a, b, w, directed=True, name=name)
    return cls(
        n,
        np.concatenate([a, b]),
        np.concatenate([b, a]),
        np.concatenate([w, w]),
        directed=False,
        name=name,
    )


def _adjacency_values(values: Any) -> FloatArray:
    arr = np.asarray(values)
    if arr.dtype.kind == "b":
        return arr.astype(np.float64)
    if arr.dtype.kind in "cSUMmV":
        raise ArgumentTypeError(f"adjacency: entries must be real numbers, got dtype {arr.dtype}")
    try:
        return arr.astype(np.float64)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(f"adjacency: entries must be real numbers ({exc})") from exc


# Module-level names for the named topologies (same objects as the classmethods).
line = Graph.line
ring = Graph.ring
star = Graph.star
complete = Graph.complete
grid = Graph.grid
random_geometric = Graph.random_geometric


def _default_radius(n: int) -> float:
    # Expected degree of an interior node is n * pi * r^2 in 2-D; aim for 6.
    return math.sqrt(6.0 / (math.pi * n))


def make_graph(
    spec: Any,
    num_nodes: int | None = None,
    *,
    seed: int | np.random.Generator | None = None,
    directed: bool | None = None,
) -> Graph:
    """Build a :class:`Graph` from any supported description.

    Parameters
    ----------
    spec : Graph, str, edge list, numpy.ndarray, scipy sparse matrix or networkx graph
        - a :class:`Graph`: returned as is;
        - a name in :data:`GRAPH_NAMES`: ``'line'``, ``'ring'``, ``'star'`` (center 0),
          ``'complete'``, ``'grid'`` (square: ``num_nodes`` must be a perfect square; call
          :func:`grid` for ``rows x cols``) or ``'random_geometric'`` (2-D, radius
          ``sqrt(6 / (pi n))`` for a mean degree of about 6; needs ``seed``);
        - a list, tuple or other iterable of ``(a, b)`` pairs: :meth:`Graph.from_edges`;
        - a numpy array (always read as an adjacency matrix; pass an ``(E, 2)`` edge array to
          :meth:`Graph.from_edges` directly) or a scipy sparse matrix: :meth:`Graph.from_adjacency`;
        - a ``networkx.Graph`` / ``DiGraph``: :meth:`Graph.from_networkx`.
    num_nodes : int, optional
        Required for names; for an edge list, as in :meth:`Graph.from_edges`; for other specs,
        if given it must match.
    seed : int or numpy.random.Generator, optional
        Used by ``'random_geometric'`` only (required there).
    directed : bool, optional
        None (default) means undirected for names and edge lists, inferred from symmetry for a
        matrix, and taken from the object for a Graph or networkx graph (an explicit value must
        then agree). True is allowed for ``'line'``, ``'ring'`` and ``'star'``.

    Raises
    ------
    UnknownNameError
        ``spec`` is a string that is not a known name.
    GraphError
        Invalid graph, or ``num_nodes``/``directed`` disagreeing with ``spec``.
    ArgumentTypeError
        ``spec`` of an unsupported type.
    """
    if directed is not None:
        directed = _as_bool(directed, "directed")
    if isinstance(spec, Graph):
        graph = spec
    elif isinstance(spec, str):
        return _make_named(spec, num_nodes, seed=seed, directed=bool(directed))
    elif scipy.sparse.issparse(spec) or isinstance(spec, np.ndarray):
        graph = Graph.from_adjacency(spec, directed=directed)
    elif _is_networkx_graph(spec):
        graph = Graph.from_networkx(spec)
    elif isinstance(spec, Iterable):
        return Graph.from_edges(spec, num_nodes, directed=bool(directed))
    else:
        raise ArgumentTypeError(
            f"spec: got {type(spec).__name__}; expected a Graph, a name ({_names()}), an edge "
            "list, a numpy or scipy sparse adjacency matrix, or a networkx graph"
        )
    if num_nodes is not None and _as_int(num_nodes, "num_nodes") != graph.num_nodes:
        raise GraphError(
            f"num_nodes: got {num_nodes} but the graph given as spec has {graph.num_nodes} nodes"
        )
    if directed is not None and directed != graph.directed:
        raise GraphError(
            f"directed: got {directed} but the graph given as spec has directed={graph.directed}"
        )
    return graph


def _names() -> str:
    return ", ".join(repr(name) for name in GRAPH_NAMES)


def _is_networkx_graph(obj: Any) -> bool:
    # Only look if networkx is already imported: an object cannot be a networkx graph otherwise,
    # and importing it here would make the optional dependency a slow import for everyone.
    nx = sys.modules.get("networkx")
    return nx is not None and isinstance(obj, nx.Graph)


def _make_named(name: str, num_nodes: int | None, *, seed: Any, directed: bool) -> Graph:
    if name not in GRAPH_NAMES:
        raise UnknownNameError(f"spec: unknown graph name {name!r}; valid names are {_names()}")
    if num_nodes is None:
        raise GraphError(f"num_nodes: required to build the named graph {name!r}")
    n = _as_int(num_nodes, "num_nodes", 1, "a graph needs at least one node")
    if directed and name not in ("line", "ring", "star"):
        raise GraphError(
            f"directed: {name!r} has no directed variant; directed=True is allowed for "
            "'line', 'ring' and 'star'"
        )
    if name == "line":
        return Graph.line(n, directed=directed)
    if name == "ring":
        return Graph.ring(n, directed=directed)
    if name == "star":
        return Graph.star(n, directed=directed)
    if name == "complete":
        return Graph.complete(n)
    if name == "grid":
        side = math.isqrt(n)
        if side * side != n:
            raise GraphError(
                f"num_nodes: 'grid' needs a perfect square, got {n}; "
                "call navenv.graph.grid(rows, cols) for a rectangular grid"
            )
        return Graph.grid(side, side)
    return Graph.random_geometric(n, _default_radius(n), seed=_as_rng(seed))
