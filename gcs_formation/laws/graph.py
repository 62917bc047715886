"""Communication-graph algebra of laws.md section 3.2: L = D - A, pinning B, (L + B).

Convention (laws.md 3.2, the paper's): ``a_ij = 1`` means row i *receives from* row j, so
row i of ``(L + B) @ x`` is ``sum_j a_ij (x_i - x_j) + b_i x_i``. Rows follow the mission's
vehicle order. Pure numpy/scipy, no I/O.

Dense ``numpy`` arrays are the default; ``sparse=True`` gives ``scipy.sparse`` CSR
matrices, which keep a step O(edges) for large sparse fleets (ring, k-nearest, ...).
The adjacency of a mission's graph is built by :func:`graph_adjacency` only: the law's
coupling, mission validation (:mod:`gcs_formation.mission.checks`, whose spanning-tree check
uses :func:`unreachable_from_pinned`) and the flight runner all call it.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeAlias, cast

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from gcs_formation.mission.schema import GraphConfig

Matrix: TypeAlias = np.ndarray | sp.csr_matrix

# Above this size lambda_min uses the ARPACK path instead of a dense eigen-decomposition.
_DENSE_EIG_MAX_N = 2000


def graph_adjacency(graph: GraphConfig, order: list[int]) -> list[list[int]]:
    """Adjacency a_ij (i receives from j) over ``order`` (vehicle ids), (n, n) of 0/1 as lists.

    Rows and columns follow ``order``; edges naming a vehicle outside it, and self-loops, are
    dropped (validation reports them).
    """
    n = len(order)
    index = {vid: k for k, vid in enumerate(order)}
    a = [[0] * n for _ in range(n)]
    if graph.kind == "complete":
        for i in range(n):
            for j in range(n):
                a[i][j] = int(i != j)
    elif graph.kind == "ring":
        for i in range(n):
            if n > 1:
                a[i][(i - 1) % n] = 1  # i receives from its predecessor: a21 = a32 = a13 = 1
    else:
        for i_id, j_id in graph.edges or []:
            if i_id in index and j_id in index and i_id != j_id:
                a[index[i_id]][index[j_id]] = 1
    return a


def unreachable_from_pinned(adjacency: list[list[int]], pinned_rows: list[int]) -> list[int]:
    """Rows that no information path from a pinned row reaches (j -> i when a_ij = 1)."""
    n = len(adjacency)
    seen = set(pinned_rows)
    queue = deque(pinned_rows)
    while queue:
        j = queue.popleft()
        for i in range(n):
            if adjacency[i][j] and i not in seen:
                seen.add(i)
                queue.append(i)
    return [i for i in range(n) if i not in seen]


def adjacency_matrix(
    adjacency: np.ndarray | Sequence[Sequence[float]] | sp.spmatrix, *, sparse: bool = False
) -> Matrix:
    """A as a dense (n, n) float array or a CSR matrix; the diagonal is dropped (no self-loops)."""
    if sp.issparse(adjacency):
        a = sp.csr_matrix(adjacency, dtype=float)
        a.setdiag(0.0)
        a.eliminate_zeros()
        return a if sparse else a.toarray()
    a_dense = np.array(adjacency, dtype=float)
    if a_dense.ndim != 2 or a_dense.shape[0] != a_dense.shape[1]:
        raise ValueError(f"adjacency must be square, got shape {a_dense.shape}")
    np.fill_diagonal(a_dense, 0.0)
    return sp.csr_matrix(a_dense) if sparse else a_dense


def laplacian(adjacency: Matrix, *, sparse: bool | None = None) -> Matrix:
    """L = D - A with D = diag(row sums of A) (in-degrees). ``sparse=None`` keeps A's kind."""
    want_sparse = sp.issparse(adjacency) if sparse is None else sparse
    a = adjacency_matrix(adjacency, sparse=want_sparse)
    if want_sparse:
        assert isinstance(a, sp.csr_matrix)
        degree = np.asarray(a.sum(axis=1)).ravel()
        return sp.csr_matrix(sp.diags(degree) - a)
    assert isinstance(a, np.ndarray)
    return np.diag(a.sum(axis=1)) - a


def pinning_matrix(
    n: int,
    pinned_rows: Sequence[int],
    gains: Sequence[float] | float = 1.0,
    *,
    sparse: bool = False,
) -> Matrix:
    """B = diag(b_i): ``b_i`` = gain for the rows that receive the leader, 0 elsewhere."""
    b = pinning_gains(n, pinned_rows, gains)
    return sp.csr_matrix(sp.diags(b)) if sparse else np.diag(b)


def pinning_gains(n: int, pinned_rows: Sequence[int], gains: Sequence[float] | float = 1.0) -> np.ndarray:
    """The diagonal (n,) of B."""
    b = np.zeros(n)
    rows = np.asarray(list(pinned_rows), dtype=int)
    if rows.size and (rows.min() < 0 or rows.max() >= n):
        raise ValueError(f"pinned rows must lie in 0..{n - 1}, got {rows.tolist()}")
    b[rows] = gains
    return b


def coupling_matrix(
    adjacency: Matrix | Sequence[Sequence[float]],
    pinned_rows: Sequence[int],
    gains: Sequence[float] | float = 1.0,
    *,
    sparse: bool = False,
) -> Matrix:
    """L + B, dense or CSR."""
    a = adjacency_matrix(adjacency, sparse=sparse)
    n = a.shape[0]
    lap = laplacian(a, sparse=sparse)
    b = pinning_matrix(n, pinned_rows, gains, sparse=sparse)
    if sparse:
        return sp.csr_matrix(lap + b)
    return np.asarray(lap + b)


def lambda_min(matrix: Matrix) -> float:
    """Smallest real part of the eigenvalues of ``matrix`` (e.g. L + B).

    For a symmetric L + B this is its smallest eigenvalue; for a directed graph the
    eigenvalues are complex and the consensus rate of (Z6) is alpha * min Re(lambda).
    """
    n = matrix.shape[0]
    if sp.issparse(matrix) and n > _DENSE_EIG_MAX_N:
        vals = spla.eigs(sp.csr_matrix(matrix, dtype=float), k=1, which="SR", return_eigenvectors=False)
        return float(np.min(vals.real))
    dense = cast("sp.spmatrix", matrix).toarray() if sp.issparse(matrix) else np.asarray(matrix, dtype=float)
    return float(np.min(np.linalg.eigvals(dense).real))


def solve(matrix: Matrix, rhs: np.ndarray) -> np.ndarray:
    """x with ``matrix @ x = rhs`` (dense or sparse), e.g. (L + B)^-1 1 of the steady lag."""
    if sp.issparse(matrix):
        return np.asarray(spla.spsolve(sp.csc_matrix(matrix), rhs))
    return np.linalg.solve(np.asarray(matrix), rhs)


@dataclass(frozen=True)
class Coupling:
    """The (L + B) coupling of a fleet, in the forms a law step needs.

    Attributes:
        matrix: L + B, (n, n) dense array or CSR.
        edge_rows, edge_cols, edge_weights: the edges (nnz,) of A: row ``edge_rows[e]``
            receives from ``edge_cols[e]`` with weight a_ij. Used when some links are down
            and each receiver mixes fresh and held neighbour states.
        diagonal: (n,) d_i + b_i (in-degree plus pinning gain).
        pinning: (n,) b_i.
    """

    matrix: Matrix
    edge_rows: np.ndarray
    edge_cols: np.ndarray
    edge_weights: np.ndarray
    diagonal: np.ndarray
    pinning: np.ndarray

    @property
    def n(self) -> int:
        return int(self.matrix.shape[0])

    @property
    def is_sparse(self) -> bool:
        return sp.issparse(self.matrix)

    @staticmethod
    def build(
        adjacency: Matrix | Sequence[Sequence[float]],
        pinned_rows: Sequence[int],
        gains: Sequence[float] | float = 1.0,
        *,
        sparse: bool = False,
    ) -> Coupling:
        """From an adjacency (i receives from j) and the pinned rows."""
        a = sp.coo_matrix(adjacency_matrix(adjacency, sparse=True))
        n = a.shape[0]
        b = pinning_gains(n, pinned_rows, gains)
        degree = np.bincount(a.row, weights=a.data, minlength=n)
        return Coupling(
            matrix=coupling_matrix(a.tocsr(), pinned_rows, gains, sparse=sparse),
            edge_rows=a.row.astype(np.intp),
            edge_cols=a.col.astype(np.intp),
            edge_weights=a.data.astype(float),
            diagonal=degree + b,
            pinning=b,
        )

    def apply(self, x: np.ndarray) -> np.ndarray:
        """(L + B) @ x for x (n,) or (n, k)."""
        return np.asarray(self.matrix @ x)

    def apply_with_held(self, x_own: np.ndarray, x_neighbor_per_edge: np.ndarray) -> np.ndarray:
        """Row i: (d_i + b_i) x_i - sum_e a_e x_e over i's edges, for x (n, k).

        ``x_neighbor_per_edge`` (nnz, k) is what each receiver holds of each sender (fresh or
        last received); with every value fresh this equals :meth:`apply`.
        """
        n, k = x_own.shape
        weighted = x_neighbor_per_edge * self.edge_weights[:, None]
        incoming = np.empty((n, k))
        for axis in range(k):
            incoming[:, axis] = np.bincount(self.edge_rows, weights=weighted[:, axis], minlength=n)
        return self.diagonal[:, None] * x_own - incoming

    def lambda_min(self) -> float:
        """min Re eig(L + B)."""
        return lambda_min(self.matrix)


def auto_sparse(adjacency: Sequence[Sequence[float]] | np.ndarray) -> bool:
    """Whether CSR pays off: many vehicles and a graph with at most 10% of the possible edges."""
    a = np.asarray(adjacency, dtype=float)
    n = a.shape[0]
    return n >= 50 and np.count_nonzero(a) <= 0.1 * n * n


def mission_coupling(
    graph: GraphConfig, vehicle_ids: Sequence[int], *, sparse: bool | None = None
) -> Coupling:
    """The (L + B) of a mission's graph over ``vehicle_ids`` (fleet order); b_i = 1 for the
    pinned vehicles. ``sparse=None`` chooses by :func:`auto_sparse`."""
    ids = list(vehicle_ids)
    adjacency = np.array(graph_adjacency(graph, ids), dtype=float)
    use_sparse = auto_sparse(adjacency) if sparse is None else sparse
    pinned_rows = [ids.index(p) for p in graph.pinned]
    return Coupling.build(adjacency, pinned_rows, 1.0, sparse=use_sparse)
