"""The parts pose selection solves apart: components of the SLDs' seeding graph, large ones cut.

Pose selection grows poses over the proximity graph of the SLDs (`poses._solve_order`), so
components of that graph are independent problems. A component larger than a set size is cut
by median bisection along its longest side, so that the parts, and with them the answer, depend
only on the SLDs and never on how many processes solve them.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from sldseg.core.adjacency import adjacency


def pose_regions(centres: np.ndarray, base_pos: np.ndarray, radius: float, max_size: int
                 ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Parts (index arrays, ascending) of the SLDs with centres (m, 3) m, and the cut components.

    Components of the graph joining SLDs closer than `radius` (m); each with more than
    `max_size` SLDs is halved at the median of its longest bounding-box side until no part is
    larger. Parts come in solve order: by the distance of their SLD nearest `base_pos` (3,) (lowest
    index on ties), as components are taken by `poses._solve_order`. The second list holds the
    components that were cut, whose parts must be stitched.
    """
    m = len(centres)
    pairs = cKDTree(centres).query_pairs(radius, output_type="ndarray")
    _, labels = connected_components(adjacency(m, pairs[:, 0], pairs[:, 1]), directed=False)
    by_label = np.argsort(labels, kind="stable")
    comps = np.split(by_label, np.flatnonzero(np.diff(labels[by_label])) + 1)
    parts: list[np.ndarray] = []
    cut: list[np.ndarray] = []
    for comp in comps:
        pieces = _bisected(centres, comp, max_size)
        parts += pieces
        if len(pieces) > 1:
            cut.append(comp)
    d_base = np.linalg.norm(centres - base_pos, axis=1)
    root_d = np.array([d_base[p].min() for p in parts])
    root_i = np.array([p[np.argmin(d_base[p])] for p in parts])  # argmin: first (lowest index) on ties
    return [parts[i] for i in np.lexsort((root_i, root_d))], cut


def _bisected(centres: np.ndarray, idx: np.ndarray, max_size: int) -> list[np.ndarray]:
    """idx (ascending) halved at the median of its longest side until every piece has <= max_size."""
    if len(idx) <= max_size:
        return [idx]
    pts = centres[idx]
    axis = int(np.argmax(pts.max(axis=0) - pts.min(axis=0)))
    by_axis = idx[np.argsort(pts[:, axis], kind="stable")]
    half = len(idx) // 2
    return _bisected(centres, np.sort(by_axis[:half]), max_size) + _bisected(centres, np.sort(by_axis[half:]), max_size)
