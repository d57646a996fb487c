"""Consistent signs for unoriented normals (when a cloud carries no normals).

PCA gives a normal's line, not its sign. Neighbouring discs on a smooth surface should point
the same way, so signs are propagated along a minimum spanning tree of the disc neighbourhood
graph weighted by 1 - |n_i · n_j| (Hoppe et al. 1992, as open3d's
``orient_normals_consistent_tangent_plane``). Each connected part of the surface has one free
sign, fixed so that the normal of its root disc points away from the part's centroid (outward
on closed and curved surfaces); for a flat part, where that is undecided, towards +z, else +y,
else +x. A scan's sensor-facing normals, where the file has them, are better: they are used
instead whenever given.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree


def orient_consistently(centres: np.ndarray, normals: np.ndarray, link_radius: float) -> np.ndarray:
    """Flip (m, 3) unit normals so that neighbours within ``link_radius`` (m) agree.

    Returns a new (m, 3) array; each row is the input row or its negation.
    """
    m = len(centres)
    pairs = cKDTree(centres).query_pairs(link_radius, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    # The small offset keeps edges between parallel normals (weight 0) in the sparse graph.
    weight = 1.0 - np.abs(np.einsum("ij,ij->i", normals[i], normals[j])) + 1e-9
    mst = minimum_spanning_tree(coo_matrix((weight, (i, j)), shape=(m, m)).tocsr())
    tree = (mst + mst.T).tocsr()
    n_parts, part = connected_components(tree, directed=False)
    roots, root_flip = _roots_and_signs(centres, normals, part, n_parts, flat=0.5 * link_radius)
    flip = _propagate(tree.indptr, tree.indices, normals, roots, root_flip)
    return np.where(flip[:, None], -normals, normals)


def _roots_and_signs(centres, normals, part, n_parts, flat):
    """Root disc of each part, (p,) int64, and whether its normal must flip, (p,) bool.

    A part counts as flat when no disc lies more than ``flat`` (m) off-centroid along its normal.
    """
    size = np.bincount(part, minlength=n_parts).astype(np.float64)
    centroid = np.stack([np.bincount(part, centres[:, k], n_parts) for k in range(3)], axis=1) / size[:, None]
    outward = np.einsum("ij,ij->i", centres - centroid[part], normals)
    # Per part, the disc whose normal is most clearly outward or inward.
    by_part = np.lexsort((-np.abs(outward), part))
    roots = by_part[np.r_[0, np.flatnonzero(np.diff(part[by_part])) + 1]]
    decided = np.abs(outward[roots]) > flat
    n = normals[roots]
    axis = np.where(np.abs(n[:, 2]) > 1e-6, 2, np.where(np.abs(n[:, 1]) > 1e-6, 1, 0))
    fallback = n[np.arange(len(roots)), axis] < 0.0
    return roots, np.where(decided, outward[roots] < 0.0, fallback)


@numba.njit(cache=True)
def _propagate(indptr, indices, normals, roots, root_flip):
    """Breadth-first from each root over a CSR tree: each disc agrees in sign with its parent."""
    m = normals.shape[0]
    flip = np.zeros(m, dtype=np.bool_)
    seen = np.zeros(m, dtype=np.bool_)
    queue = np.empty(m, dtype=np.int64)
    for r in range(roots.shape[0]):
        head = 0
        tail = 1
        queue[0] = roots[r]
        seen[roots[r]] = True
        flip[roots[r]] = root_flip[r]
        while head < tail:
            p = queue[head]
            head += 1
            for e in range(indptr[p], indptr[p + 1]):
                c = indices[e]
                if seen[c]:
                    continue
                seen[c] = True
                dot = normals[c, 0] * normals[p, 0] + normals[c, 1] * normals[p, 1] + normals[c, 2] * normals[p, 2]
                flip[c] = flip[p] != (dot < 0.0)
                queue[tail] = c
                tail += 1
    return flip
