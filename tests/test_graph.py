"""Tests of navenv.graph: conventions, constructors, validation, spectra and performance."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle
import re

import networkx as nx
import numpy as np
import pytest
import scipy.sparse
from hypothesis import given, settings
from hypothesis import strategies as st

from navenv import graph as graph_module
from navenv.errors import (
    ArgumentTypeError,
    GraphError,
    InvalidArgumentError,
    UnknownNameError,
)
from navenv.graph import (
    GRAPH_NAMES,
    Graph,
    complete,
    grid,
    line,
    make_graph,
    random_geometric,
    ring,
    star,
)


def _examples() -> list[Graph]:
    """A mix of undirected, directed, weighted and degenerate graphs."""
    return [
        line(1),
        line(4),
        line(5, directed=True),
        ring(3),
        ring(6, directed=True),
        star(5),
        star(5, center=2, directed=True),
        complete(5),
        grid(3, 4),
        grid(3, 3, periodic=True),
        random_geometric(40, 0.3, seed=1),
        Graph.from_edges([(0, 1), (1, 2), (2, 0), (3, 1)], directed=True, weights=[1, 2, 3, 4]),
        Graph.from_edges([(0, 2), (1, 2)], 4, weights=[0.5, 2.5]),
    ]


EXAMPLES = _examples()
IDS = [repr(g) for g in EXAMPLES]


# ------------------------------------------------------------------------------- Laplacian


def test_line4_laplacian_is_the_known_matrix():
    expected = np.array(
        [
            [1.0, -1.0, 0.0, 0.0],
            [-1.0, 2.0, -1.0, 0.0],
            [0.0, -1.0, 2.0, -1.0],
            [0.0, 0.0, -1.0, 1.0],
        ]
    )
    g = line(4)
    np.testing.assert_array_equal(g.laplacian(), expected)
    np.testing.assert_array_equal(g.laplacian(sparse=True).toarray(), expected)
    # MODEL.md section 7 (1-based): N_1 = {2}, N_2 = {1, 3}, N_3 = {2, 4}, N_4 = {3}.
    assert [g.neighbours(i).tolist() for i in range(4)] == [[1], [0, 2], [1, 3], [2]]


@pytest.mark.parametrize("g", EXAMPLES, ids=IDS)
def test_laplacian_rows_sum_to_zero_and_is_d_in_minus_a(g):
    lap = g.laplacian()
    assert lap.dtype == np.float64 and lap.shape == (g.num_nodes, g.num_nodes)
    np.testing.assert_allclose(lap.sum(axis=1), 0.0, atol=1e-12)
    a = g.adjacency()
    np.testing.assert_array_equal(lap, np.diag(a.sum(axis=1)) - a)
    np.testing.assert_array_equal(np.diag(lap), g.in_degree)
    assert g.in_degree.dtype == np.float64 and g.out_degree.dtype == np.float64
    np.testing.assert_array_equal(g.laplacian(sparse=True).toarray(), lap)
    np.testing.assert_array_equal(g.adjacency(sparse=True).toarray(), a)
    assert isinstance(g.laplacian(sparse=True), scipy.sparse.csr_array)
    assert isinstance(g.adjacency(sparse=True), scipy.sparse.csr_array)


@pytest.mark.parametrize("g", [g for g in EXAMPLES if not g.directed], ids=repr)
def test_undirected_laplacian_is_symmetric(g):
    lap = g.laplacian()
    np.testing.assert_array_equal(lap, lap.T)
    np.testing.assert_array_equal(g.in_degree, g.out_degree)


def test_directed_convention_on_three_nodes():
    # (0, 1) means 0 sends to 1: node 1 hears node 0, A[1, 0] = weight of the link 0 -> 1.
    g = Graph.from_edges([(0, 1), (1, 2)], directed=True, weights=[2.0, 3.0])
    assert g.neighbours(0).tolist() == []
    assert g.neighbours(1).tolist() == [0]
    assert g.neighbours(2).tolist() == [1]
    expected_a = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 3.0, 0.0]])
    np.testing.assert_array_equal(g.adjacency(), expected_a)
    expected_lap = np.array([[0.0, 0.0, 0.0], [-2.0, 2.0, 0.0], [0.0, -3.0, 3.0]])
    np.testing.assert_array_equal(g.laplacian(), expected_lap)
    np.testing.assert_array_equal(g.in_degree, [0.0, 2.0, 3.0])
    np.testing.assert_array_equal(g.out_degree, [2.0, 3.0, 0.0])
    # Consensus x' = -Lap x: node 1 moves toward node 0, which it hears.
    x = np.array([1.0, 0.0, 0.0])
    assert (-g.laplacian() @ x)[1] > 0


def test_directed_ring():
    g = ring(3, directed=True)
    np.testing.assert_array_equal(g.in_degree, [1.0, 1.0, 1.0])
    np.testing.assert_array_equal(g.out_degree, [1.0, 1.0, 1.0])
    # Links i -> i+1: node i hears i-1.
    assert [g.neighbours(i).tolist() for i in range(3)] == [[2], [0], [1]]
    expected = np.array([[1.0, 0.0, -1.0], [-1.0, 1.0, 0.0], [0.0, -1.0, 1.0]])
    np.testing.assert_array_equal(g.laplacian(), expected)
    big = ring(100, directed=True)
    np.testing.assert_array_equal(big.in_degree, np.ones(100))
    assert big.num_links == 100 and big.max_in_neighbours == 1
    assert big.is_strongly_connected()


def test_directed_line_is_one_direction():
    g = line(4, directed=True)
    assert g.edges == [(0, 1), (1, 2), (2, 3)]
    assert g.is_connected() and not g.is_strongly_connected()


# ------------------------------------------------------------------------------- edge arrays


@pytest.mark.parametrize("g", EXAMPLES, ids=IDS)
def test_indptr_src_dst_consistent_with_neighbours(g):
    n = g.num_nodes
    assert g.src.dtype == np.int64 and g.dst.dtype == np.int64 and g.indptr.dtype == np.int64
    assert g.weight.dtype == np.float64
    assert g.indptr.shape == (n + 1,) and g.indptr[0] == 0 and g.indptr[-1] == g.num_links
    a = g.adjacency()
    for i in range(n):
        lo, hi = g.indptr[i], g.indptr[i + 1]
        assert np.all(g.dst[lo:hi] == i)
        np.testing.assert_array_equal(g.src[lo:hi], g.neighbours(i))
        np.testing.assert_array_equal(g.neighbours(i), np.flatnonzero(a[i]))
        np.testing.assert_array_equal(g.weight[lo:hi], a[i, g.neighbours(i)])
    counts = np.diff(g.indptr)
    assert g.max_in_neighbours == (int(counts.max()) if g.num_links else 0)
    assert g.edges == list(zip(g.src.tolist(), g.dst.tolist(), strict=True))


@pytest.mark.parametrize("g", EXAMPLES, ids=IDS)
def test_links_sorted_by_receiver_then_sender(g):
    key = g.dst * g.num_nodes + g.src
    assert np.all(np.diff(key) > 0)  # strictly: sorted and no duplicates


def test_sort_order_does_not_depend_on_input_order():
    edges = [(3, 1), (0, 2), (2, 1), (0, 1), (3, 0)]
    weights = [1.0, 2.0, 3.0, 4.0, 5.0]
    g = Graph.from_edges(edges, directed=True, weights=weights)
    assert g.edges == [(3, 0), (0, 1), (2, 1), (3, 1), (0, 2)]
    np.testing.assert_array_equal(g.weight, [5.0, 4.0, 3.0, 1.0, 2.0])
    perm = [4, 2, 0, 3, 1]
    h = Graph.from_edges(
        [edges[k] for k in perm], directed=True, weights=[weights[k] for k in perm]
    )
    assert g == h
    raw = Graph(4, [0, 3, 2, 3, 0], [2, 1, 1, 0, 1], [2, 1, 3, 5, 4], directed=True)
    assert raw == g


def test_max_in_neighbours_and_empty_graph():
    assert star(6).max_in_neighbours == 5
    assert star(6, directed=True).max_in_neighbours == 1
    empty = Graph.from_edges([], 3)
    assert empty.num_links == 0 and empty.max_in_neighbours == 0 and empty.edges == []
    assert empty.neighbours(2).tolist() == []
    assert empty.laplacian_norm2() == 0.0
    np.testing.assert_array_equal(empty.laplacian(), np.zeros((3, 3)))
    assert not empty.is_connected()
    single = line(1)
    assert single.num_nodes == 1 and single.num_links == 0 and single.is_connected()


def test_undirected_edge_is_two_links():
    g = Graph.from_edges([(0, 1)], weights=[2.5])
    assert g.edges == [(1, 0), (0, 1)]
    np.testing.assert_array_equal(g.weight, [2.5, 2.5])
    assert g.num_links == 2


# ------------------------------------------------------------------------------- constructors


def test_from_edges_adjacency_networkx_agree_undirected():
    edges = [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2)]
    weights = [1.0, 2.0, 0.5, 3.0, 1.5]
    g1 = Graph.from_edges(edges, weights=weights)
    a = np.zeros((4, 4))
    for (i, j), w in zip(edges, weights, strict=True):
        a[i, j] = a[j, i] = w
    g2 = Graph.from_adjacency(a)
    g3 = Graph.from_adjacency(scipy.sparse.csr_matrix(a))
    g4 = Graph.from_adjacency(scipy.sparse.coo_array(a))
    nxg = nx.Graph()
    nxg.add_weighted_edges_from((i, j, w) for (i, j), w in zip(edges, weights, strict=True))
    g5 = Graph.from_networkx(nxg)
    g6 = Graph.from_edges(np.array(edges), weights=np.array(weights))
    assert g1 == g2 == g3 == g4 == g5 == g6
    assert not g2.directed and not g5.directed
    np.testing.assert_array_equal(g1.adjacency(), a)


def test_from_edges_adjacency_networkx_agree_directed():
    edges = [(0, 1), (1, 2), (2, 0), (2, 1)]
    weights = [1.0, 2.0, 3.0, 4.0]
    g1 = Graph.from_edges(edges, directed=True, weights=weights)
    a = np.zeros((3, 3))
    for (j, i), w in zip(edges, weights, strict=True):
        a[i, j] = w  # i hears j
    g2 = Graph.from_adjacency(a)
    g3 = Graph.from_adjacency(scipy.sparse.csr_array(a), directed=True)
    nxg = nx.DiGraph()
    nxg.add_weighted_edges_from((j, i, w) for (j, i), w in zip(edges, weights, strict=True))
    g4 = Graph.from_networkx(nxg)
    assert g1 == g2 == g3 == g4
    assert g2.directed and g4.directed


def test_from_adjacency_symmetric_but_directed_requested():
    a = line(3).adjacency()
    g = Graph.from_adjacency(a, directed=True)
    assert g.directed and g.num_links == 4
    assert g != line(3)  # same links, but directedness is part of equality
    assert Graph.from_adjacency(a.astype(bool)) == line(3)


def test_from_adjacency_sparse_duplicates_are_summed_and_zeros_dropped():
    coo = scipy.sparse.coo_array(
        (
            np.array([1.0, 1.0, 2.0, 0.0, 0.0]),
            (np.array([0, 0, 1, 1, 2]), np.array([1, 1, 0, 2, 1])),
        ),
        shape=(3, 3),
    )
    g = Graph.from_adjacency(coo)
    assert g == Graph.from_edges([(0, 1)], 3, weights=[2.0])


def test_from_networkx_relabels_sorted_and_uses_weight():
    nxg = nx.Graph()
    nxg.add_edge("c", "a", weight=2.0)
    nxg.add_edge("b", "c")
    g = Graph.from_networkx(nxg, name="letters")
    # a -> 0, b -> 1, c -> 2
    assert g == Graph.from_edges([(2, 0), (1, 2)], weights=[2.0, 1.0])
    assert g.name == "letters"
    # Already 0..N-1 (in any insertion order): labels are kept.
    h = nx.Graph()
    h.add_nodes_from([2, 0, 1])
    h.add_edge(2, 0)
    assert Graph.from_networkx(h) == Graph.from_edges([(0, 2)], 3)
    # Isolated nodes count.
    k = nx.path_graph(3)
    k.add_node(3)
    assert Graph.from_networkx(k).num_nodes == 4


def test_named_graph_structure():
    assert line(4).edges == Graph.from_edges([(0, 1), (1, 2), (2, 3)]).edges
    assert ring(4) == Graph.from_edges([(0, 1), (1, 2), (2, 3), (3, 0)])
    assert ring(5, directed=True) == Graph.from_edges(
        [(i, (i + 1) % 5) for i in range(5)], directed=True
    )
    assert star(4, center=1) == Graph.from_edges([(1, 0), (1, 2), (1, 3)])
    assert star(4, center=1, directed=True).edges == [(1, 0), (1, 2), (1, 3)]
    assert complete(4) == Graph.from_networkx(nx.complete_graph(4))
    assert complete(1).num_links == 0
    assert grid(3, 4) == Graph.from_networkx(
        nx.convert_node_labels_to_integers(nx.grid_2d_graph(3, 4), ordering="sorted")
    )
    assert grid(4, 5, periodic=True) == Graph.from_networkx(
        nx.convert_node_labels_to_integers(nx.grid_2d_graph(4, 5, periodic=True), ordering="sorted")
    )
    assert [g.name for g in (line(2), ring(3), star(2), complete(2), grid(1, 1))] == [
        "line",
        "ring",
        "star",
        "complete",
        "grid",
    ]


def test_module_functions_are_the_classmethods():
    assert line(5) == Graph.line(5)
    assert ring(5) == Graph.ring(5)
    assert star(5) == Graph.star(5)
    assert complete(5) == Graph.complete(5)
    assert grid(2, 3) == Graph.grid(2, 3)
    assert random_geometric(20, 0.4, seed=0) == Graph.random_geometric(20, 0.4, seed=0)


def test_grid_degrees():
    g = grid(4, 5)
    deg = g.in_degree.reshape(4, 5)
    for corner in (deg[0, 0], deg[0, -1], deg[-1, 0], deg[-1, -1]):
        assert corner == 2
    sides = np.concatenate([deg[0, 1:-1], deg[-1, 1:-1], deg[1:-1, 0], deg[1:-1, -1]])
    np.testing.assert_array_equal(sides, 3)
    np.testing.assert_array_equal(deg[1:-1, 1:-1], 4)
    # Node r * cols + c: node 6 is row 1, column 1, next to 1, 5, 7 and 11.
    assert g.neighbours(6).tolist() == [1, 5, 7, 11]
    np.testing.assert_array_equal(grid(4, 5, periodic=True).in_degree, 4)
    np.testing.assert_array_equal(grid(3, 3, periodic=True).in_degree, 4)
    assert grid(1, 5) == line(5)
    assert grid(1, 1).num_links == 0


def test_random_geometric_seeds():
    a = random_geometric(200, 0.1, seed=7)
    b = random_geometric(200, 0.1, seed=7)
    c = random_geometric(200, 0.1, seed=8)
    assert a == b
    assert a != c
    assert random_geometric(200, 0.1, seed=np.random.default_rng(7)) == a
    assert not a.directed and a.name == "random_geometric"


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_random_geometric_matches_brute_force(dim):
    n, radius, seed = 200, 0.12 * dim, 3
    g = random_geometric(n, radius, seed=seed, dim=dim)
    points = np.random.default_rng(seed).random((n, dim))
    dist = np.sqrt(((points[:, None, :] - points[None, :, :]) ** 2).sum(axis=-1))
    expected = (dist <= radius) & ~np.eye(n, dtype=bool)
    np.testing.assert_array_equal(g.adjacency() != 0, expected)
    assert g.num_links > 0


def test_make_graph():
    g = line(4)
    assert make_graph(g) is g
    assert make_graph(g, 4) is g
    assert make_graph("line", 4) == line(4)
    assert make_graph("ring", 5, directed=True) == ring(5, directed=True)
    assert make_graph("star", 5) == star(5)
    assert make_graph("complete", 4) == complete(4)
    assert make_graph("grid", 9) == grid(3, 3)
    assert make_graph("grid", np.int64(16)) == grid(4, 4)
    n = 400
    rgg = make_graph("random_geometric", n, seed=5)
    assert rgg == random_geometric(n, math.sqrt(6 / (math.pi * n)), seed=5)
    assert 3.0 < rgg.num_links / n < 7.0  # mean degree about 6, less near the boundary
    assert make_graph([(0, 1), (1, 2)]) == line(3)
    assert make_graph(((0, 1), (1, 2)), 4) == Graph.from_edges([(0, 1), (1, 2)], 4)
    assert make_graph([(0, 1), (1, 2)], directed=True) == line(3, directed=True)
    assert make_graph(line(3).adjacency()) == line(3)
    assert make_graph(ring(4, directed=True).adjacency()) == ring(4, directed=True)
    assert make_graph(scipy.sparse.csr_array(line(3).adjacency())) == line(3)
    assert make_graph(nx.path_graph(3)) == line(3)
    assert make_graph(nx.DiGraph([(0, 1)])) == line(2, directed=True)
    assert set(GRAPH_NAMES) == {"line", "ring", "star", "complete", "grid", "random_geometric"}


# ------------------------------------------------------------------------------- connectivity


def test_connectivity():
    assert line(5).is_connected() and line(5).is_strongly_connected()
    two = Graph.from_edges([(0, 1), (2, 3)])
    assert not two.is_connected() and not two.is_strongly_connected()
    assert ring(4, directed=True).is_strongly_connected()
    assert star(4, directed=True).is_connected()
    assert not star(4, directed=True).is_strongly_connected()
    big = grid(100, 100)
    assert big.is_connected() and big.is_strongly_connected()


# ------------------------------------------------------------------------------- spectral norm


@pytest.mark.parametrize("g", EXAMPLES, ids=IDS)
def test_laplacian_norm2_dense_matches_numpy(g):
    expected = np.linalg.norm(g.laplacian(), 2)
    assert g.laplacian_norm2() == pytest.approx(expected, rel=1e-12, abs=1e-12)
    value = g.laplacian_norm2()

    def recomputed(*args, **kwargs):
        raise AssertionError("laplacian_norm2 computed the norm again instead of caching it")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(graph_module.np.linalg, "norm", recomputed)
        mp.setattr(graph_module.np.linalg, "eigvalsh", recomputed)
        assert g.laplacian_norm2() == value


@pytest.mark.parametrize("g", EXAMPLES[1:], ids=IDS[1:])
def test_laplacian_norm2_sparse_branch_matches_numpy(g, monkeypatch):
    monkeypatch.setattr(graph_module, "_DENSE_NORM_MAX_NODES", 2)
    fresh = copy.deepcopy(g)  # no cached value
    expected = np.linalg.norm(g.laplacian(), 2)
    assert fresh.laplacian_norm2() == pytest.approx(expected, rel=1e-10)


def test_laplacian_norm2_large_rings_and_lines():
    # Eigenvalues of the ring Laplacian are 2 - 2 cos(2 pi k / n): 4 for even n. Above 1000 nodes
    # laplacian_norm2 uses the sparse branch.
    assert 1500 > graph_module._DENSE_NORM_MAX_NODES
    assert ring(1500).laplacian_norm2() == pytest.approx(4.0, rel=1e-12)
    n = 1501
    expected = max(2 - 2 * math.cos(2 * math.pi * k / n) for k in range(n))
    assert ring(n).laplacian_norm2() == pytest.approx(expected, rel=1e-12)
    # Directed ring: Lap = I - P is normal, singular values |1 - exp(2 pi i k / n)|, max 2.
    assert ring(1500, directed=True).laplacian_norm2() == pytest.approx(2.0, rel=1e-12)
    # Line: 2 - 2 cos(pi k / n), max at k = n - 1, a tightly clustered top of the spectrum.
    n = 3000
    expected = 2 - 2 * math.cos(math.pi * (n - 1) / n)
    assert line(n).laplacian_norm2() == pytest.approx(expected, rel=1e-12)
    g = random_geometric(1200, 0.05, seed=2)
    assert g.laplacian_norm2() == pytest.approx(np.linalg.norm(g.laplacian(), 2), rel=1e-10)
    d = line(1200, directed=True)
    assert d.laplacian_norm2() == pytest.approx(np.linalg.norm(d.laplacian(), 2), rel=1e-10)


def test_laplacian_norm2_10000_line():
    # Speed lives in benchmarks/; here only the value of the shift-invert branch.
    value = line(10_000).laplacian_norm2()
    assert value == pytest.approx(2 - 2 * math.cos(math.pi * 9999 / 10_000), rel=1e-12)


# ------------------------------------------------------------------------------- immutability


@pytest.mark.parametrize("g", EXAMPLES, ids=IDS)
def test_pickle_and_deepcopy_round_trip(g):
    for other in (pickle.loads(pickle.dumps(g)), copy.deepcopy(g), copy.copy(g)):
        assert other == g
        assert hash(other) == hash(g)
        assert other.name == g.name
        assert not other.src.flags.writeable
        assert not other.weight.flags.writeable
        assert not other.indptr.flags.writeable


def test_arrays_are_read_only():
    g = ring(5)
    for arr in (g.src, g.dst, g.weight, g.indptr, g.in_degree, g.out_degree, g.neighbours(0)):
        assert not arr.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.num_nodes = 7  # type: ignore[misc]
    # Mutating the caller's arrays after construction does not change the graph.
    src = np.array([0, 1])
    dst = np.array([1, 0])
    h = Graph(2, src, dst, np.ones(2))
    src[0] = 1
    assert h.edges == [(1, 0), (0, 1)]
    # Laplacians are fresh arrays: writing to one leaves the graph alone.
    lap = g.laplacian()
    lap[0, 0] = 99.0
    assert g.laplacian()[0, 0] == 2.0


def test_equality_hash_repr_and_replace():
    assert line(4) == line(4) and hash(line(4)) == hash(line(4))
    assert line(4) != ring(4)
    assert line(4) != line(5)
    assert line(4) != Graph.from_edges([(0, 1), (1, 2), (2, 3)], weights=2.0)
    assert line(4) == dataclasses.replace(line(4), name="other")  # the name is only a label
    assert line(4).__eq__("line") is NotImplemented
    assert repr(line(4)) == "Graph(num_nodes=4, links=6, directed=False, name='line')"
    assert repr(Graph.from_edges([(0, 1)], directed=True)) == (
        "Graph(num_nodes=2, links=1, directed=True)"
    )
    with pytest.raises(GraphError, match="no reverse link"):
        dataclasses.replace(line(3, directed=True), directed=False)


# ------------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        (
            {"edges": [(0, 1), (1, 2), (2, 3), (2, 2)]},
            GraphError,
            "edges: self-loop (2, 2) at position 3; a node cannot be its own neighbour",
        ),
        (
            {"edges": [(0, 1), (1, 5)], "num_nodes": 4},
            GraphError,
            "edges: unknown node 5 in (1, 5) at position 1; nodes are 0..3 (num_nodes=4)",
        ),
        (
            {"edges": [(0, 1), (-1, 2)]},
            GraphError,
            "edges: unknown node -1 in (-1, 2) at position 1",
        ),
        (
            {"edges": [(0, 1), (1, 2)], "weights": [1.0, 0.0]},
            GraphError,
            "weights: weight 0.0 at position 1 is not positive and finite",
        ),
        (
            {"edges": [(0, 1), (1, 2)], "weights": [-2.0, 1.0]},
            GraphError,
            "weights: weight -2.0 at position 0 is not positive and finite",
        ),
        (
            {"edges": [(0, 1), (1, 2)], "weights": [1.0, np.inf]},
            GraphError,
            "weights: weight inf at position 1",
        ),
        (
            {"edges": [(0, 1), (1, 2)], "weights": [np.nan, 1.0]},
            GraphError,
            "weights: weight nan at position 0",
        ),
        (
            {"edges": [(0, 1), (1, 2)], "weights": [1.0, 2.0, 3.0]},
            GraphError,
            "weights: expected one weight per edge, shape (2,), got shape (3,)",
        ),
        (
            {"edges": [(0, 1)], "weights": ["a"]},
            ArgumentTypeError,
            "weights: weights must be real numbers",
        ),
        (
            {"edges": [(0, 1), (1, 2), (1, 0)]},
            GraphError,
            "edges: duplicate link (1, 0) at position 2 (already given at position 0); "
            "an undirected edge {i, j} is listed once",
        ),
        (
            {"edges": [(0, 1), (1, 2), (0, 1)], "directed": True},
            GraphError,
            "edges: duplicate link (0, 1) at position 2 (already given at position 0); "
            "list each link once",
        ),
        (
            {"edges": [(0, 1)], "num_nodes": 0},
            GraphError,
            "num_nodes: got 0; a graph needs at least one node",
        ),
        (
            {"edges": [(0, 1)], "num_nodes": 2.0},
            ArgumentTypeError,
            "num_nodes: expected an int, got float 2.0",
        ),
        (
            {"edges": [(0, 1)], "num_nodes": True},
            ArgumentTypeError,
            "num_nodes: expected an int, got bool True",
        ),
        ({"edges": []}, GraphError, "edges: no edges and num_nodes not given"),
        (
            {"edges": [(0, 1, 2)]},
            ArgumentTypeError,
            "edges: item (0, 1, 2) at position 0 has 3 entries; each edge is a pair (a, b)",
        ),
        ({"edges": [(0, 1), 3]}, ArgumentTypeError, "edges: item 3 at position 1 is not a pair"),
        (
            {"edges": [(0, 1.0)]},
            ArgumentTypeError,
            "edges: node 1.0 in (0, 1.0) at position 0 is not an int",
        ),
        (
            {"edges": [(0, True)]},
            ArgumentTypeError,
            "edges: node True in (0, True) at position 0 is not an int",
        ),
        ({"edges": "01"}, ArgumentTypeError, "edges: got a string"),
        ({"edges": 5}, ArgumentTypeError, "edges: expected an iterable of (a, b) pairs"),
        (
            {"edges": np.zeros((3, 3), dtype=int)},
            GraphError,
            "edges: expected an array of shape (E, 2), got shape (3, 3)",
        ),
        (
            {"edges": np.array([[0.0, 1.0]])},
            ArgumentTypeError,
            "edges: node indices must be integers, got dtype float64",
        ),
        (
            {"edges": [(0, 1)], "directed": "yes"},
            ArgumentTypeError,
            "directed: expected True or False, got str 'yes'",
        ),
        ({"edges": [(0, 1)], "name": 3}, ArgumentTypeError, "name: expected a str or None"),
    ],
)
def test_from_edges_validation(kwargs, error, match):
    with pytest.raises(error, match=re.escape(match)):
        Graph.from_edges(**kwargs)


@pytest.mark.parametrize(
    ("adjacency", "kwargs", "error", "match"),
    [
        (
            np.array([[0.0, 1.0], [1.0, 1.0]]),
            {},
            GraphError,
            "adjacency: adjacency[1, 1] = 1.0 is a self-loop; the diagonal must be zero",
        ),
        (
            np.array([[0.0, -1.0], [-1.0, 0.0]]),
            {},
            GraphError,
            "adjacency: adjacency[0, 1] = -1.0 is negative; weights must be positive",
        ),
        (
            np.array([[0.0, np.nan], [1.0, 0.0]]),
            {},
            GraphError,
            "adjacency: adjacency[0, 1] = nan is not finite",
        ),
        (
            np.zeros((2, 3)),
            {},
            GraphError,
            "adjacency: expected a square (N, N) matrix, got shape (2, 3)",
        ),
        (
            np.zeros(4),
            {},
            GraphError,
            "adjacency: expected a 2-D (N, N) matrix, got shape (4,)",
        ),
        (np.zeros((0, 0)), {}, GraphError, "adjacency: got a 0 x 0 matrix"),
        (
            np.array([[0.0, 1.0], [0.0, 0.0]]),
            {"directed": False},
            GraphError,
            "adjacency: not symmetric: adjacency[0, 1] = 1.0 but adjacency[1, 0] = 0.0",
        ),
        (
            np.array([[0.0, 1.0], [2.0, 0.0]]),
            {"directed": False},
            GraphError,
            "adjacency: not symmetric: adjacency[0, 1] = 1.0 but adjacency[1, 0] = 2.0",
        ),
        (
            scipy.sparse.csr_array(np.array([[0.0, 1.0], [0.0, 0.0]])),
            {"directed": False},
            GraphError,
            "adjacency: not symmetric",
        ),
        (
            scipy.sparse.csr_array(np.array([[2.0, 0.0], [0.0, 0.0]])),
            {},
            GraphError,
            "adjacency[0, 0] = 2.0 is a self-loop",
        ),
        (
            np.array([[0, 1j], [1j, 0]]),
            {},
            ArgumentTypeError,
            "adjacency: entries must be real numbers, got dtype complex128",
        ),
        (
            np.array([["a", "b"], ["c", "d"]]),
            {},
            ArgumentTypeError,
            "adjacency: entries must be real numbers",
        ),
    ],
)
def test_from_adjacency_validation(adjacency, kwargs, error, match):
    with pytest.raises(error, match=re.escape(match)):
        Graph.from_adjacency(adjacency, **kwargs)


def test_raw_constructor_validation():
    with pytest.raises(GraphError, match=re.escape("src/dst: self-loop (1, 1) at position 0")):
        Graph(2, [1], [1], [1.0], directed=True)
    with pytest.raises(GraphError, match=re.escape("src/dst: got 2 senders and 1 receivers")):
        Graph(2, [0, 1], [1], [1.0, 1.0], directed=True)
    with pytest.raises(GraphError, match=re.escape("weight: expected one weight per edge")):
        Graph(2, [0], [1], [1.0, 1.0], directed=True)
    with pytest.raises(
        GraphError,
        match=re.escape("src/dst: link (0, 1) with weight 1.0 has no reverse link (1, 0)"),
    ):
        Graph(2, [0], [1], [1.0])
    with pytest.raises(GraphError, match="of the same weight"):
        Graph(2, [0, 1], [1, 0], [1.0, 2.0])
    with pytest.raises(ArgumentTypeError, match="src: node indices must be integers"):
        Graph(2, [0.0], [1], [1.0], directed=True)
    with pytest.raises(GraphError, match=re.escape("dst: expected a 1-D array")):
        Graph(2, [0], [[1]], [1.0], directed=True)
    with pytest.raises(GraphError, match=re.escape("src/dst: duplicate link (0, 1) at position 1")):
        Graph(2, [0, 0], [1, 1], [1.0, 1.0], directed=True)


def test_from_networkx_validation():
    with pytest.raises(ArgumentTypeError, match=re.escape("graph: expected a networkx.Graph")):
        Graph.from_networkx([(0, 1)])
    with pytest.raises(ArgumentTypeError, match="graph: multigraphs"):
        Graph.from_networkx(nx.MultiGraph([(0, 1)]))
    with pytest.raises(GraphError, match="graph: has no nodes"):
        Graph.from_networkx(nx.Graph())
    with pytest.raises(GraphError, match=re.escape("graph: self-loop (0, 0) at position")):
        Graph.from_networkx(nx.Graph([(0, 0), (0, 1)]))
    bad = nx.Graph()
    bad.add_edge(0, 1, weight=-1.0)
    with pytest.raises(GraphError, match=re.escape("weights: weight -1.0 at position 0")):
        Graph.from_networkx(bad)
    mixed = nx.Graph()
    mixed.add_edge("a", 1)
    mixed.add_edge(1, 5)
    with pytest.raises(ArgumentTypeError, match="graph: node labels cannot be sorted"):
        Graph.from_networkx(mixed)


@pytest.mark.parametrize(
    ("build", "error", "match"),
    [
        (lambda: ring(2), GraphError, "n: got 2; a ring needs n >= 3 nodes"),
        (lambda: star(1), GraphError, "n: got 1; a star needs n >= 2 nodes"),
        (lambda: line(0), GraphError, "n: got 0; a line needs n >= 1 nodes"),
        (lambda: complete(0), GraphError, "n: got 0; a complete graph needs n >= 1 nodes"),
        (lambda: grid(0, 3), GraphError, "rows: got 0; a grid needs rows >= 1"),
        (lambda: grid(3, 0), GraphError, "cols: got 0; a grid needs cols >= 1"),
        (
            lambda: grid(2, 3, periodic=True),
            GraphError,
            "periodic: a periodic grid needs rows >= 3 and cols >= 3, got 2 x 3",
        ),
        (lambda: star(4, center=4), GraphError, "center: got 4; it must be a node"),
        (lambda: ring(4.0), ArgumentTypeError, "n: expected an int, got float 4.0"),
        (lambda: line(True), ArgumentTypeError, "n: expected an int, got bool True"),
        (lambda: grid(2, np.float64(2)), ArgumentTypeError, "cols: expected an int"),
        (
            lambda: random_geometric(10, 0.0, seed=0),
            InvalidArgumentError,
            "radius: got 0.0; it must be finite and > 0",
        ),
        (
            lambda: random_geometric(10, -0.5, seed=0),
            InvalidArgumentError,
            "radius: got -0.5; it must be finite and > 0",
        ),
        (
            lambda: random_geometric(10, math.inf, seed=0),
            InvalidArgumentError,
            "radius: got inf",
        ),
        (
            lambda: random_geometric(10, "0.1", seed=0),
            ArgumentTypeError,
            "radius: expected a real number, got str",
        ),
        (
            lambda: random_geometric(10, 0.1, seed=None),
            InvalidArgumentError,
            "seed: got None; random_geometric needs a seed",
        ),
        (
            lambda: random_geometric(10, 0.1, seed=1.5),
            ArgumentTypeError,
            "seed: expected an int >= 0 or a numpy.random.Generator, got float",
        ),
        (lambda: random_geometric(10, 0.1, seed=-1), InvalidArgumentError, "seed: got -1"),
        (lambda: random_geometric(10, 0.1, seed=0, dim=0), GraphError, "dim: got 0"),
        (lambda: random_geometric(0, 0.1, seed=0), GraphError, "n: got 0"),
        (lambda: line(3).neighbours(3), InvalidArgumentError, "i: node 3 is not in the graph"),
        (lambda: line(3).neighbours(-1), InvalidArgumentError, "i: node -1 is not in the graph"),
        (lambda: line(3).neighbours(1.0), ArgumentTypeError, "i: expected an int"),
    ],
)
def test_named_graph_validation(build, error, match):
    with pytest.raises(error, match=re.escape(match)):
        build()


def test_sizes_accept_numpy_integers():
    assert ring(np.int64(5)) == ring(5)
    assert grid(np.int32(2), np.uint8(3)) == grid(2, 3)
    assert Graph.from_edges([(np.int64(0), np.int32(1))], np.int16(3)).num_nodes == 3
    assert line(4).neighbours(np.int64(1)).tolist() == [0, 2]
    assert isinstance(ring(np.int64(5)).num_nodes, int)


@pytest.mark.parametrize(
    ("call", "error", "match"),
    [
        (
            lambda: make_graph("hexagon", 6),
            UnknownNameError,
            "spec: unknown graph name 'hexagon'; valid names are 'complete', 'grid', 'line', "
            "'random_geometric', 'ring', 'star'",
        ),
        (lambda: make_graph("ring"), GraphError, "num_nodes: required to build the named graph"),
        (lambda: make_graph("grid", 10), GraphError, "num_nodes: 'grid' needs a perfect square"),
        (
            lambda: make_graph("random_geometric", 10),
            InvalidArgumentError,
            "seed: got None; random_geometric needs a seed",
        ),
        (
            lambda: make_graph("complete", 4, directed=True),
            GraphError,
            "directed: 'complete' has no directed variant",
        ),
        (
            lambda: make_graph(line(3), 4),
            GraphError,
            "num_nodes: got 4 but the graph given as spec has 3 nodes",
        ),
        (
            lambda: make_graph(line(3), directed=True),
            GraphError,
            "directed: got True but the graph given as spec has directed=False",
        ),
        (lambda: make_graph(3.5), ArgumentTypeError, "spec: got float; expected a Graph"),
        (lambda: make_graph("ring", 4.0), ArgumentTypeError, "num_nodes: expected an int"),
        (lambda: make_graph("line", 4, directed=1), ArgumentTypeError, "directed: expected"),
    ],
)
def test_make_graph_validation(call, error, match):
    with pytest.raises(error, match=re.escape(match)):
        call()


def test_errors_subclass_builtins():
    with pytest.raises(ValueError):
        ring(2)
    with pytest.raises(TypeError):
        ring(2.0)
    with pytest.raises(ValueError):
        make_graph("nope", 3)


# ------------------------------------------------------------------------------- performance


@pytest.mark.parametrize(
    "build",
    [
        lambda: ring(10_000),
        lambda: ring(10_000, directed=True),
        lambda: line(10_000),
        lambda: grid(100, 100),
        lambda: grid(100, 100, periodic=True),
        lambda: random_geometric(10_000, math.sqrt(6 / (math.pi * 10_000)), seed=0),
        lambda: make_graph("random_geometric", 10_000, seed=1),
    ],
)
def test_10000_nodes_build(build):
    # Speed lives in benchmarks/ (scale rows); here the large graphs are built and consistent.
    g = build()
    assert g.num_nodes == 10_000
    assert g.indptr[-1] == g.num_links == g.src.size
    assert isinstance(g.is_connected(), bool)


# ------------------------------------------------------------------------------- property-based


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(min_value=2, max_value=12),
    data=st.data(),
    directed=st.booleans(),
)
def test_random_edge_lists_match_networkx(n, data, directed):
    pairs = st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)).filter(lambda p: p[0] != p[1])
    if directed:
        edges = data.draw(st.lists(pairs, unique=True, max_size=n * (n - 1)))
    else:
        edges = data.draw(
            st.lists(pairs, unique_by=lambda p: (min(p), max(p)), max_size=n * (n - 1) // 2)
        )
    weights = data.draw(st.lists(st.floats(0.1, 10.0), min_size=len(edges), max_size=len(edges)))
    g = Graph.from_edges(edges, n, directed=directed, weights=weights)
    ref = nx.DiGraph() if directed else nx.Graph()
    ref.add_nodes_from(range(n))
    ref.add_weighted_edges_from((a, b, w) for (a, b), w in zip(edges, weights, strict=True))
    # networkx's adjacency is row = sender; ours is row = receiver.
    a_nx = nx.to_numpy_array(ref, nodelist=range(n), weight="weight").T
    np.testing.assert_array_equal(g.adjacency(), a_nx)
    np.testing.assert_allclose(g.laplacian().sum(axis=1), 0.0, atol=1e-9)
    assert Graph.from_networkx(ref) == g
    assert Graph.from_adjacency(g.adjacency(), directed=directed) == g
    assert g.is_connected() == (nx.is_weakly_connected(ref) if directed else nx.is_connected(ref))
    if directed:
        assert g.is_strongly_connected() == nx.is_strongly_connected(ref)
    assert pickle.loads(pickle.dumps(g)) == g
