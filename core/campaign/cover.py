"""The fewest stations that pose every SLD some station can pose: a set cover, by HiGHS."""

from __future__ import annotations

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse import csr_matrix


class CoverError(RuntimeError):
    """The solver gave no optimal cover (time limit, or a failure it reports)."""


def minimum_cover(posable: np.ndarray, time_limit: float = 60.0) -> np.ndarray:
    """Indices (ascending) of the fewest rows of `posable` (k, m) bool whose union holds every
    column that any row holds: binary x (k,), minimise sum x subject to posable.T x >= 1 over the
    coverable columns, solved exactly by scipy's `milp` (HiGHS branch and cut)."""
    posable = np.asarray(posable, dtype=bool)
    k = posable.shape[0]
    cols = posable.any(axis=0)
    if k == 0 or not cols.any():
        return np.zeros(0, dtype=np.int64)
    A = csr_matrix(posable[:, cols].T.astype(np.float64))
    res = milp(np.ones(k), constraints=LinearConstraint(A, lb=1.0, ub=np.inf), integrality=np.ones(k),
               bounds=Bounds(0.0, 1.0), options={"time_limit": time_limit})
    if res.status != 0 or res.x is None:
        raise CoverError(f"set cover over {k} stations and {int(cols.sum())} SLDs not solved: {res.message}")
    return np.flatnonzero(res.x > 0.5)
