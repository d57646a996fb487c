"""Partitions by other surfaces: the rule the paper's experiment 3 asks for (§4.3, §4.4).

On the real girder of experiment 3 one segment spans both sides of the vertical ribs: the
SLDs, their poses and the four criteria of §3.1 are alike on either side, so B joins them, and
blasting that segment in one run would sweep the stream through the ribs. The paper proposes
"an additional segmentation rule that separates SLDs if there is a perpendicular surface
between them". This module is that rule: a pair of SLDs is *blocked* when scanned points of
another surface lie in the sheet the stream sweeps from one pose to the other.

The sheet of a pair (i, j) is the bilinear patch

    Q(s, t) = (1 - s)·[(1 - t)·a_i + t·a_j] + s·[(1 - t)·e_i + t·e_j],   s, t in [0, 1],

whose bottom edge a_i → a_j is the spot's straight path from one centre to the other lifted
``lift`` off the surface, whose top edge e_i → e_j is the nozzle's path (nozzle exit i to
nozzle exit j), and whose sides are the two streams. a_i is the point of stream i at height
``lift`` above SLD i's plane (c_i + lift·n_i without a nozzle, where the sheet is the lifted
spot path alone). A cloud point blocks the pair when it lies within ``radius`` of the sheet
and more than ``margin`` in front of both SLDs' planes.

Why these two conditions keep smooth surfaces whole:

- lifting: between two SLDs of a plane or of a concave surface the lifted path stays at least
  ``lift`` off the surface, and the sheet's sides start where pose selection's stream test
  starts (defaults: its ``stream_ignore_radius + stream_radius`` = 0.06 m), so the streams that
  test found free are free here too;
- "in front of both planes": a convex surface (a cylinder, the convex bends of a corrugated
  sheet) lies behind each of its tangent planes, so its points never block, even where the
  chord between two lifted spots dips into the steel (across a sharp convex bend it does). A
  rib standing between two discs of a wall rises in front of both of their planes.

Two discs either side of a rib are therefore cut wherever the rib is taller than about
``lift - radius`` (52 mm); two discs on one side of it keep their edge, because the sheet
between two free streams stays on their side of the rib's face (on the bundled girder, none of
the edges of B between discs on one side of a rib is cut; 231 of the 258 across one are, the
rest join bottom-flange discs in front of the rib's free edge).

What the plane test gives up: a surface lying behind either disc's tangent plane counts as
their own (a rib beside a steep slope that faces away from it). Such pairs differ in plane by
far more than τp, so they are no edges of B anyway.

The test is computed once per pose set for all candidate pairs (``PairCriteria.i, j``) and
cached beside the criteria (``PairCriteria.blocked``); thresholds stay a mask. Per pair, a
numba kernel walks a KD-tree of the cloud (scipy's ``cKDTree``, flattened with tight node
boxes: `FlatTree`), pruning every node whose box lies entirely within ``margin`` of, or
behind, either SLD's plane, and every node outside the sheet's oriented box (the corners'
extent along i → j, along the streams and across, ± ``radius``). So a wall's own points
are dropped a whole node at a time, and only points of other surfaces near the sheet are
looked at. Each such point is tested against the sheet by splitting its parameter square: a
cell lies in the hull of its corners, within its circumradius ρ of its centre X, and is dropped
when the point is farther than ρ + ``radius`` from X; a centre within ``radius`` decides, and
so does a cell not dropped once ρ is ``leaf × radius``. Every point within ``radius`` of the
sheet is found, and none beyond ``(1 + leaf) × radius`` counts (the safe side, like the stream
test's tube). The first blocking point ends a pair's walk.

Cost (`bench/bench_barriers.py`, 2 cores): the bundled girder's 55k candidate pairs at
τd = 0.2 m in 0.08 s (its poses take 1.6 s); the corrugated scene's 55k in 41 ms, 13× their
``pair_criteria``; 643k pairs of a 20k-SLD cloud in 0.64 s. The kernel compiles once (a few
seconds) and is cached by numba like the others.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial import cKDTree

from sldseg.core.params import ParamsError, check_positive

#: Pairs tested between two progress reports, and tree nodes flattened between two.
PAIRS_PER_REPORT = 25_000
NODES_PER_REPORT = 25_000


@dataclass(frozen=True)
class BarrierParams:
    """Geometry of the partition test. Lengths metres.

    The defaults fit the default task (``TaskParams``: streams of 0.15-0.30 m tested free with
    a 0.01 m tube beyond 0.05 m of the target) and scans with a few millimetres of noise and
    up to about 15 mm between points.
    """

    lift: float = 0.06
    """Height (m) above the SLDs' surface of the sheet's bottom edge, the lifted spot path.
    Pose selection's stream test ignores points within ``stream_ignore_radius`` (0.05 m) of
    the target and tests a ``stream_radius`` (0.01 m) tube, so at 0.06 m the sheet's sides are
    parts of the streams already found free. A chord between two discs τd apart on a convex
    cylinder of radius R dips about τd² / 8(R + lift) towards it (14 mm at R = 0.3 m, τd = 0.2 m),
    still clear of it. Surfaces lower than about lift - radius (0.052 m) do not partition."""
    radius: float = 0.008
    """A point within this distance (m) of the sheet blocks, and none beyond (1 + leaf) × radius
    (0.010 m) does: the stream tube pose selection keeps free (``stream_radius``), so the sheet's
    sides, streams it accepted, never block by themselves. A 2-D sheet crossing a surface meets a
    point within 8 mm wherever its points are less than about 16 mm apart."""
    margin: float = 0.02
    """A blocking point lies more than this (m) in front of both SLDs' planes: above the scan
    noise and the small offsets of PCA planes on gently curved surfaces, well below the height
    (lift - radius) at which a rib between them is met."""
    leaf: float = 0.25
    """Fraction of ``radius``: the sheet is refined near a point until cells have this
    circumradius, so points up to ``(1 + leaf) × radius`` from the sheet may block (the safe
    side); smaller is tighter and costs a few more cells per point near the sheet."""

    def __post_init__(self) -> None:
        for name in ("lift", "radius", "margin", "leaf"):
            check_positive(name, getattr(self, name))
        if self.margin + self.radius >= self.lift:
            raise ParamsError(f"margin + radius must be below lift, or a rib would be met below the margin: "
                              f"{self.margin!r} + {self.radius!r} >= {self.lift!r}")


def sheet_corners(centres: np.ndarray, normals: np.ndarray, nozzles: np.ndarray | None,
                  i: np.ndarray, j: np.ndarray, lift: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Corners (a_i, a_j, e_i, e_j), each (k,) × 3 m, of the sheets of the pairs (i[k], j[k]).

    a: the point of each end's stream at height ``lift`` above its SLD's plane (the stream
    runs from the nozzle exit ``nozzles[x]`` to the centre); where there is no nozzle (None, or
    a NaN row) c + lift·n, and e = a (the sheet is the lifted spot path). A nozzle nearer the
    surface than ``lift`` gives a = e.
    """
    centres = np.asarray(centres, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    n = len(centres)
    if nozzles is None:
        nozzles = np.full((n, 3), np.nan)
    nozzles = np.asarray(nozzles, dtype=np.float64)
    up = nozzles - centres
    length = np.linalg.norm(up, axis=1)
    has = np.isfinite(length) & (length > 0)
    unit = np.where(has[:, None], up / np.where(has, length, 1.0)[:, None], normals)
    cos = np.einsum("ij,ij->i", unit, normals)
    has &= cos > 1e-6  # a nozzle behind its disc's plane: no stream to follow
    along = np.where(has, np.minimum(lift / np.where(has, cos, 1.0), np.where(has, length, 0.0)), lift)
    foot = centres + np.where(has[:, None], unit, normals) * along[:, None]
    top = np.where(has[:, None], nozzles, foot)
    return foot[i], foot[j], top[i], top[j]


def blocked_pairs(points: np.ndarray, centres: np.ndarray, normals: np.ndarray, nozzles: np.ndarray | None,
                  i: np.ndarray, j: np.ndarray, params: BarrierParams = BarrierParams(),
                  tree: cKDTree | None = None, progress: Callable[[float], None] | None = None) -> np.ndarray:
    """(k,) bool: whether another surface's points stand between SLDs i[k] and j[k].

    points: (n, 3) m, the scanned cloud (the SLDs' own surface included: the plane test leaves
    it out). centres, normals: (m, 3) SLDs; nozzles: (m, 3) m nozzle exit of each SLD's pose
    (NaN rows, or None, for none: the lifted spot path alone is tested); i, j: (k,) int pairs.
    ``tree``: a ``cKDTree`` of ``points`` to reuse. See the module docstring for the rule.
    ``progress(fraction)`` is called while the tree is flattened and after every
    ``PAIRS_PER_REPORT`` pairs; an exception it raises stops the test.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    centres = np.asarray(centres, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    i = np.asarray(i, dtype=np.int64)
    j = np.asarray(j, dtype=np.int64)
    if len(i) == 0 or len(pts) == 0:
        return np.zeros(len(i), dtype=bool)
    report = progress or (lambda fraction: None)
    flat = FlatTree.of(cKDTree(pts) if tree is None else tree, progress=lambda f: report(0.5 * f))
    a_i, a_j, e_i, e_j = sheet_corners(centres, normals, nozzles, i, j, params.lift)
    out = np.empty(len(i), dtype=bool)
    for k in range(0, len(i), PAIRS_PER_REPORT):  # blocks of pairs, for the progress reports
        b = slice(k, k + PAIRS_PER_REPORT)
        out[b] = _blocked_kernel(flat.points, flat.lo, flat.hi, flat.left, flat.right, flat.start, flat.end,
                                 flat.depth, a_i[b], a_j[b], e_i[b], e_j[b], centres[i[b]], normals[i[b]],
                                 centres[j[b]], normals[j[b]], float(params.radius), float(params.margin),
                                 float(params.leaf * params.radius))
        report(0.5 + 0.5 * min(1.0, (k + PAIRS_PER_REPORT) / len(i)))
    return out


def sheet_reach(params: BarrierParams = BarrierParams()) -> float:
    """Distance (m) from the sheet beyond which a point never blocks: (1 + leaf) × radius."""
    return (1.0 + params.leaf) * params.radius


@dataclass(frozen=True, eq=False)
class FlatTree:
    """A scipy ``cKDTree`` as flat arrays numba can walk, nodes in breadth-first order (root 0).

    Node v holds the points ``points[start[v]:end[v]]`` (the cloud in the tree's order) inside
    the tight box ``lo[v]``-``hi[v]``; inner nodes have children ``left[v]``, ``right[v]``,
    leaves -1. ``depth`` is the number of levels.
    """

    points: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    left: np.ndarray
    right: np.ndarray
    start: np.ndarray
    end: np.ndarray
    depth: int

    @classmethod
    def of(cls, tree: cKDTree, progress: Callable[[float], None] | None = None) -> FlatTree:
        """The tree flattened; ``progress(fraction)`` is called every ``NODES_PER_REPORT`` nodes."""
        nodes = [tree.tree]
        expected = 2 * max(1, tree.n // max(tree.leafsize, 1))  # about the node count
        left, right, start, end, level = [], [], [], [], [0]
        k = 0
        while k < len(nodes):  # breadth first, so children come after their parent
            node = nodes[k]
            start.append(node.start_idx)
            end.append(node.end_idx)
            if node.split_dim < 0:
                left.append(-1)
                right.append(-1)
            else:
                left.append(len(nodes))
                right.append(len(nodes) + 1)
                nodes += [node.lesser, node.greater]
                level += [level[k] + 1, level[k] + 1]
            k += 1
            if progress is not None and k % NODES_PER_REPORT == 0:
                progress(min(0.99, k / expected))
        as_int = lambda a: np.asarray(a, dtype=np.int64)  # noqa: E731
        points = np.ascontiguousarray(tree.data[tree.indices], dtype=np.float64)
        left, right, start, end = as_int(left), as_int(right), as_int(start), as_int(end)
        lo, hi = _node_boxes(points, start, end, left, right)
        return cls(points, lo, hi, left, right, start, end, int(max(level)) + 1)


@numba.njit(cache=True)
def _node_boxes(points, start, end, left, right):
    """Tight boxes (N, 3) lo and hi of the nodes, children (after their parents) first."""
    n = start.shape[0]
    lo = np.empty((n, 3))
    hi = np.empty((n, 3))
    for v in range(n - 1, -1, -1):
        for x in range(3):
            if left[v] < 0:
                a, b = np.inf, -np.inf
                for p in range(start[v], end[v]):
                    a = min(a, points[p, x])
                    b = max(b, points[p, x])
            else:
                a = min(lo[left[v], x], lo[right[v], x])
                b = max(hi[left[v], x], hi[right[v], x])
            lo[v, x] = a
            hi[v, x] = b
    return lo, hi


@numba.njit(cache=True)
def _at(A, B, C, D, s, t):
    """The sheet's point Q(s, t) (bilinear in its corners) as three floats."""
    a, b, c, d = (1.0 - s) * (1.0 - t), (1.0 - s) * t, s * (1.0 - t), s * t
    return (a * A[0] + b * B[0] + c * C[0] + d * D[0],
            a * A[1] + b * B[1] + c * C[1] + d * D[1],
            a * A[2] + b * B[2] + c * C[2] + d * D[2])


@numba.njit(cache=True)
def _dist(p, q):
    return np.sqrt((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 + (p[2] - q[2]) ** 2)


@numba.njit(cache=True)
def _near_sheet(P, A, B, C, D, r, leaf, cells):
    """Whether the point P (3,) is within r of the sheet (surely), or within r + leaf (maybe).

    Splits the parameter square: a cell lies in the hull of its corners, within rho of its
    centre X, so it is dropped when |P - X| > rho + r; a centre within r decides; a cell of
    circumradius at most ``leaf`` that is not dropped decides too. ``cells`` (c, 4) is scratch.
    """
    cells[0, 0], cells[0, 1], cells[0, 2], cells[0, 3] = 0.0, 1.0, 0.0, 1.0
    top = 1
    while top > 0:
        top -= 1
        s0, s1, t0, t1 = cells[top, 0], cells[top, 1], cells[top, 2], cells[top, 3]
        X = _at(A, B, C, D, 0.5 * (s0 + s1), 0.5 * (t0 + t1))
        d = _dist(P, X)
        if d <= r:
            return True
        q00 = _at(A, B, C, D, s0, t0)
        q01 = _at(A, B, C, D, s0, t1)
        q10 = _at(A, B, C, D, s1, t0)
        q11 = _at(A, B, C, D, s1, t1)
        rho = max(max(_dist(q00, X), _dist(q01, X)), max(_dist(q10, X), _dist(q11, X)))
        if d > rho + r:
            continue
        if rho <= leaf or top + 2 > cells.shape[0]:
            return True
        span_t = max(_dist(q00, q01), _dist(q10, q11))
        span_s = max(_dist(q00, q10), _dist(q01, q11))
        if span_t >= span_s:
            m = 0.5 * (t0 + t1)
            cells[top, 0], cells[top, 1], cells[top, 2], cells[top, 3] = s0, s1, t0, m
            cells[top + 1, 0], cells[top + 1, 1], cells[top + 1, 2], cells[top + 1, 3] = s0, s1, m, t1
        else:
            m = 0.5 * (s0 + s1)
            cells[top, 0], cells[top, 1], cells[top, 2], cells[top, 3] = s0, m, t0, t1
            cells[top + 1, 0], cells[top + 1, 1], cells[top + 1, 2], cells[top + 1, 3] = m, s1, t0, t1
        top += 2
    return False


@numba.njit(cache=True)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@numba.njit(cache=True)
def _frame(A, B, C, D, out):
    """Fill out (3, 3) with orthonormal rows u (along i -> j), w (along the streams), v, the
    axes of a sheet's box."""
    for x in range(3):
        out[0, x] = (B[x] - A[x]) + (D[x] - C[x])
        out[1, x] = (C[x] - A[x]) + (D[x] - B[x])
    if _dot(out[0], out[0]) < 1e-24:
        for x in range(3):
            out[0, x] = out[1, x]
    if _dot(out[0], out[0]) < 1e-24:
        out[0, 0], out[0, 1], out[0, 2] = 1.0, 0.0, 0.0
    norm = np.sqrt(_dot(out[0], out[0]))
    for x in range(3):
        out[0, x] /= norm
    along = _dot(out[1], out[0])
    for x in range(3):
        out[1, x] -= along * out[0, x]
    if _dot(out[1], out[1]) < 1e-18:  # no stream direction apart from i -> j: any normal will do
        a = 0
        for x in range(1, 3):
            if abs(out[0, x]) < abs(out[0, a]):
                a = x
        for x in range(3):
            out[1, x] = (1.0 if x == a else 0.0) - out[0, a] * out[0, x]
    norm = np.sqrt(_dot(out[1], out[1]))
    for x in range(3):
        out[1, x] /= norm
    out[2, 0] = out[0, 1] * out[1, 2] - out[0, 2] * out[1, 1]
    out[2, 1] = out[0, 2] * out[1, 0] - out[0, 0] * out[1, 2]
    out[2, 2] = out[0, 0] * out[1, 1] - out[0, 1] * out[1, 0]


@numba.njit(cache=True)
def _blocked_kernel(points, lo, hi, left, right, start, end, depth, A, B, C, D, ci, ni, cj, nj, r, margin, leaf):
    """Per pair, walk the KD-tree for points in front of both planes near the sheet (see blocked_pairs)."""
    k = A.shape[0]
    out = np.zeros(k, dtype=np.bool_)
    stack = np.empty(2 * depth + 2, dtype=np.int64)
    cells = np.empty((4 * 64 + 4, 4))
    R = np.empty((3, 3))
    pmin = np.empty(3)
    pmax = np.empty(3)
    bmin = np.empty(3)
    bmax = np.empty(3)
    for e in range(k):
        # The sheet's oriented box (rows of R, ranges of the corners' projections, ± r) and its
        # axis-aligned box: every point within r of the sheet is in both.
        _frame(A[e], B[e], C[e], D[e], R)
        for x in range(3):
            pa, pb, pc, pd = _dot(R[x], A[e]), _dot(R[x], B[e]), _dot(R[x], C[e]), _dot(R[x], D[e])
            pmin[x] = min(min(pa, pb), min(pc, pd)) - r
            pmax[x] = max(max(pa, pb), max(pc, pd)) + r
            bmin[x] = min(min(A[e, x], B[e, x]), min(C[e, x], D[e, x])) - r
            bmax[x] = max(max(A[e, x], B[e, x]), max(C[e, x], D[e, x])) + r
        hi_i = _dot(ci[e], ni[e]) + margin  # a point blocks only if n_i . p > hi_i
        hi_j = _dot(cj[e], nj[e]) + margin
        top = 1
        stack[0] = 0
        found = False
        while top > 0 and not found:
            top -= 1
            v = stack[top]
            skip = False
            for x in range(3):
                if lo[v, x] > bmax[x] or hi[v, x] < bmin[x]:
                    skip = True
            if skip:
                continue
            # The node's box: centre c, half sizes h. Its highest point above each plane, and
            # its extent along each axis of the sheet's box.
            c0, c1, c2 = 0.5 * (lo[v, 0] + hi[v, 0]), 0.5 * (lo[v, 1] + hi[v, 1]), 0.5 * (lo[v, 2] + hi[v, 2])
            h0, h1, h2 = 0.5 * (hi[v, 0] - lo[v, 0]), 0.5 * (hi[v, 1] - lo[v, 1]), 0.5 * (hi[v, 2] - lo[v, 2])
            top_i = ni[e, 0] * c0 + ni[e, 1] * c1 + ni[e, 2] * c2 + abs(ni[e, 0]) * h0 + abs(ni[e, 1]) * h1 \
                + abs(ni[e, 2]) * h2
            top_j = nj[e, 0] * c0 + nj[e, 1] * c1 + nj[e, 2] * c2 + abs(nj[e, 0]) * h0 + abs(nj[e, 1]) * h1 \
                + abs(nj[e, 2]) * h2
            if top_i <= hi_i or top_j <= hi_j:
                continue
            for x in range(3):
                pc = R[x, 0] * c0 + R[x, 1] * c1 + R[x, 2] * c2
                rad = abs(R[x, 0]) * h0 + abs(R[x, 1]) * h1 + abs(R[x, 2]) * h2
                if pc + rad < pmin[x] or pc - rad > pmax[x]:
                    skip = True
            if skip:
                continue
            if left[v] >= 0:
                stack[top] = left[v]
                stack[top + 1] = right[v]
                top += 2
                continue
            for p in range(start[v], end[v]):
                P = points[p]
                if _dot(ni[e], P) <= hi_i or _dot(nj[e], P) <= hi_j:
                    continue
                inside = True
                for x in range(3):
                    pc = _dot(R[x], P)
                    if pc < pmin[x] or pc > pmax[x]:
                        inside = False
                if inside and _near_sheet(P, A[e], B[e], C[e], D[e], r, leaf, cells):
                    found = True
                    break
        out[e] = found
    return out
