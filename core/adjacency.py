"""Sparse symmetric adjacency of undirected edge lists (scipy CSR), shared by every stage that walks a graph."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix


def adjacency(n: int, i: np.ndarray, j: np.ndarray) -> csr_matrix:
    """Symmetric (n, n) CSR adjacency of the undirected edges (i, j), each (k,) int."""
    g = coo_matrix((np.ones(len(i), dtype=np.int8), (i, j)), shape=(n, n)).tocsr()
    return (g + g.T).tocsr()


class PairSet:
    """A set of unordered pairs of n items (SLD ids), for vectorised membership tests."""

    def __init__(self, i: np.ndarray, j: np.ndarray, n: int) -> None:
        """The pairs (i[k], j[k]), each (k,) int in [0, n), in either order."""
        i, j = np.asarray(i, dtype=np.int64), np.asarray(j, dtype=np.int64)
        self.n = int(n)
        self._keys = np.unique(np.minimum(i, j) * self.n + np.maximum(i, j))

    def __len__(self) -> int:
        return len(self._keys)

    def contains(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(k,) bool: whether each pair (a[k], b[k]) is in the set."""
        a, b = np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64)
        keys = np.minimum(a, b) * self.n + np.maximum(a, b)
        at = np.minimum(np.searchsorted(self._keys, keys), max(len(self._keys) - 1, 0))
        return (self._keys[at] == keys) if len(self._keys) else np.zeros(len(keys), dtype=bool)
