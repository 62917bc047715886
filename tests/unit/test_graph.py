"""Graph algebra of laws.md 3.2: L = D - A, B, (L + B), lambda_min, dense == sparse."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
from numpy.testing import assert_allclose

from gcs_formation.laws.graph import (
    Coupling,
    adjacency_matrix,
    auto_sparse,
    coupling_matrix,
    graph_adjacency,
    lambda_min,
    laplacian,
    mission_coupling,
    pinning_matrix,
    solve,
)
from gcs_formation.mission.schema import GraphConfig

IDS = [1, 2, 3]


def ring_adjacency(n: int, bidirectional: bool = False) -> np.ndarray:
    a = np.zeros((n, n))
    i = np.arange(n)
    a[i, (i - 1) % n] = 1.0
    if bidirectional:
        a[i, (i + 1) % n] = 1.0
    return a


def test_laplacian_is_degree_minus_adjacency() -> None:
    a = np.array([[0, 1, 1], [1, 0, 0], [0, 1, 0]], dtype=float)
    lap = laplacian(a)
    assert_allclose(lap, np.diag(a.sum(axis=1)) - a)
    assert_allclose(lap @ np.ones(3), 0.0)  # rows sum to zero


def test_self_loops_are_dropped() -> None:
    a = np.ones((3, 3))
    assert_allclose(np.diag(adjacency_matrix(a)), 0.0)
    assert_allclose(laplacian(a), 3 * np.eye(3) - np.ones((3, 3)))


def test_pinning_matrix() -> None:
    assert_allclose(pinning_matrix(3, [0]), np.diag([1.0, 0.0, 0.0]))
    assert_allclose(pinning_matrix(3, [0, 2], 2.5), np.diag([2.5, 0.0, 2.5]))
    with pytest.raises(ValueError):
        pinning_matrix(3, [3])


def test_default_complete_graph_eigenvalues() -> None:
    """laws.md 3.2: complete A = 11^T - I, B = diag(1, 0, 0): eig(L+B) = {0.268, 3, 3.732}."""
    c = mission_coupling(GraphConfig(kind="complete", pinned=[1]), IDS)
    assert_allclose(c.matrix, [[3, -1, -1], [-1, 2, -1], [-1, -1, 2]])
    eig = np.sort(np.linalg.eigvals(c.matrix).real)
    assert_allclose(eig, [2 - math.sqrt(3), 3.0, 2 + math.sqrt(3)], atol=1e-12)
    assert_allclose(np.round(eig, 3), [0.268, 3.0, 3.732])
    assert c.lambda_min() == pytest.approx(0.268, abs=5e-4)
    assert 2.0 * c.lambda_min() == pytest.approx(0.536, abs=5e-4)  # rate of (Z6)


def test_directed_ring_lambda_min() -> None:
    """laws.md 3.2 alternative: a21 = a32 = a13 = 1, B = diag(1, 0, 0): lambda_min = 0.245."""
    g = GraphConfig(kind="ring", pinned=[1])
    a = np.array(graph_adjacency(g, IDS))
    assert a[1, 0] == a[2, 1] == a[0, 2] == 1 and a.sum() == 3
    c = mission_coupling(g, IDS)
    assert c.lambda_min() == pytest.approx(0.245, abs=5e-4)


def test_all_pinned_complete_graph() -> None:
    """Z-T3: B = I gives L + B = 4I - 11^T, eigenvalues {1, 4, 4}."""
    c = mission_coupling(GraphConfig(kind="complete", pinned=[1, 2, 3]), IDS)
    assert_allclose(np.sort(np.linalg.eigvals(c.matrix).real), [1.0, 4.0, 4.0], atol=1e-12)


def test_steady_lag_formula() -> None:
    """Z-T2: (L+B)^-1 1 * 12 / alpha = (18, 24, 24) m."""
    c = mission_coupling(GraphConfig(kind="complete", pinned=[1]), IDS)
    x = solve(c.matrix, np.ones(3))
    assert_allclose(x, [3.0, 4.0, 4.0], rtol=1e-12)
    assert_allclose(12.0 / 2.0 * x, [18.0, 24.0, 24.0], rtol=1e-12)
    cs = mission_coupling(GraphConfig(kind="complete", pinned=[1]), IDS, sparse=True)
    assert_allclose(solve(cs.matrix, np.ones(3)), x, rtol=1e-12)


def test_mission_coupling_reuses_checks_adjacency() -> None:
    g = GraphConfig(kind="edges", edges=[(2, 1), (3, 2), (1, 3), (3, 1)], pinned=[2])
    c = mission_coupling(g, IDS)
    a = np.array(graph_adjacency(g, IDS), dtype=float)
    assert_allclose(c.matrix, laplacian(a) + pinning_matrix(3, [1]))
    assert sorted(zip(c.edge_rows.tolist(), c.edge_cols.tolist(), strict=True)) == [
        (0, 2),
        (1, 0),
        (2, 0),
        (2, 1),
    ]
    assert_allclose(c.diagonal, [1.0, 2.0, 2.0])
    assert_allclose(c.pinning, [0.0, 1.0, 0.0])


@pytest.mark.parametrize("n", [5, 50, 200])
def test_sparse_equals_dense(n: int) -> None:
    rng = np.random.default_rng(n)
    a = (rng.random((n, n)) < 0.08).astype(float) + ring_adjacency(n)
    a = np.minimum(a, 1.0)
    pinned = [0, n // 2]
    dense = Coupling.build(a, pinned, sparse=False)
    sparse = Coupling.build(sp.csr_matrix(a), pinned, sparse=True)
    assert isinstance(dense.matrix, np.ndarray) and sp.issparse(sparse.matrix)
    assert not dense.is_sparse and sparse.is_sparse
    assert_allclose(sparse.matrix.toarray(), dense.matrix)
    assert_allclose(coupling_matrix(a, pinned, sparse=True).toarray(), dense.matrix)
    x = rng.normal(size=(n, 3))
    assert_allclose(sparse.apply(x), dense.apply(x), rtol=1e-12, atol=1e-12)
    # The held-neighbour form with every value fresh is the plain product.
    assert_allclose(dense.apply_with_held(x, x[dense.edge_cols]), dense.apply(x), atol=1e-12)
    assert sparse.lambda_min() == pytest.approx(dense.lambda_min(), rel=1e-10)


def test_lambda_min_large_sparse_uses_arpack() -> None:
    """Above the dense-eig size: bidirectional ring with every node pinned -> lambda_min = 1."""
    n = 2100
    c = Coupling.build(sp.csr_matrix(ring_adjacency(n, bidirectional=True)), range(n), sparse=True)
    assert lambda_min(c.matrix) == pytest.approx(1.0, abs=1e-6)


def test_auto_sparse() -> None:
    assert not auto_sparse(np.ones((3, 3)) - np.eye(3))
    assert auto_sparse(ring_adjacency(500))
    assert not auto_sparse(np.ones((500, 500)))
    big = mission_coupling(GraphConfig(kind="ring", pinned=[1]), list(range(1, 201)))
    assert big.is_sparse and big.n == 200
