"""Blasting passes over a segment's surface, spaced by the footprint so the steel is dosed once.

The SLD-centre plans walk the spot from disc centre to disc centre, about μ apart, so their rows
lie about μ apart where a Gaussian footprint of σ = μ needs them 2μ apart (`coverage`'s target
dose 1 / (2μ v) is the mean dose of rows 2μ apart at the spot speed v). A pass plan lays parallel
passes over each segment instead, ``spacing`` apart measured along the surface:

- **Patches.** A segment is cut into patches of SLDs whose normals lie within ``patch_angle`` of
  their patch's seed (`patches`: a breadth-first growth over SLDs within 2μ), so each patch is
  close to a plane or a gently curved sheet; each is laid on its own and the segment's passes are
  chained through all of them. A pass's run past a patch's edge is cut where it would pass over
  another patch's or segment's points (within ``spacing`` / 2), so only free edges are overrun.
- **Surface coordinates.** A patch's points are put on their principal axes: ``u`` along the
  passes (a principal axis), ``v`` across them, the arc length of the segment's mean profile (its
  height over the across axis in bins of spacing / 8), so a cylinder cut along its axis or a
  corrugated sheet along its ridges gets passes spaced along the steel, not along the chord.
- **Rows.** Across a width W (arc length) the rows lie evenly, at most ``spacing`` apart, the
  outermost on a free edge, half their spacing inside an edge shared with steel facing the same
  way (most of the edge's points within spacing / 2 of another patch's or segment's, normals within
  45°), where the neighbour's rows take over, and FOLD_INSET inside a fold onto other steel. The
  spot speed is 1 / (target dose × their spacing) (`pass_speed`; `pass_plan.balanced_speeds` then
  counts the spray of neighbouring passes). A free edge gets at least 0.9 of the target from a
  Gaussian of σ = spacing / 2 (0.91 at the full spacing), where rows inset by half a spacing
  would leave it 0.49.
- **Passes.** Each row's band of points (those nearer that row than any other) is cut into
  intervals along ``u`` at gaps wider than ``gap``; each interval is one pass, run ``overrun``
  past both ends (the edge then gets (1 + erf(overrun / √2σ)) / 2 of the pass's dose: 0.93 at
  1.5σ) and cut into equal steps of at most ``step``.
- **Waypoints** lie on the profile at their (u, v), moved along their normal onto the mean of the
  segment's points within spacing / 2 (so a segment that is not an exact extrusion is followed),
  with the normal of the nearest SLDs (inverse-distance weighted mean of four).
- **Direction.** Passes along each of the two in-plane principal axes are laid and the layout
  with fewer passes (fewer turns) is kept, the shorter total path on a tie.
- **Order.** A boustrophedon: from the first row's first pass, always the pass whose nearer end
  is nearest, entered from that end, so turnarounds are one spacing long.

Step rule: waypoints at most ``step`` (default μ, the footprint's σ) apart along a pass; the spot
and the TCP move in straight chords between them, which leave a surface of curvature radius R by
step² / 8R (2 mm at R = 0.1 m), and the coverage model integrates the same chords.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from sldseg.core.clouds.cloud import thinned
from sldseg.core.errors import SldsegError

#: Most points of one segment the layout looks at: a seeded subset of larger segments (spacing
#: / 2 bands of a 40 mm-μ layout still hold hundreds of points each).
LAYOUT_POINTS = 40_000
#: Profile bins per spacing.
BINS_PER_SPACING = 8
#: Inset (in row spacings) of the outermost row at an edge folded onto other steel (normals more than
#: 45° apart), whose passes' spray reaches across the fold.
FOLD_INSET = 0.25
#: Patches of fewer SLDs join a neighbouring patch (`patches`).
MIN_PATCH = 6
#: Share of a patch's points taken to lie past a shared edge's border (`_rows`).
SHARED_QUANTILE = 0.01
#: Majority votes that straighten the borders between patches (`patches`).
MAJORITY_SWEEPS = 3
#: Most registered points `foreign_steel` looks at (a seeded subset of more).
FOREIGN_POINTS = 1_000_000
#: An edge is shared with steel whose SLD normals are within 45° of the patch's (cosine): there the
#: neighbour's rows take over; across a sharper fold each face's rows reach its edge.
COPLANAR = math.cos(math.radians(45.0))


class PassError(SldsegError):
    """Inputs the pass layout cannot use."""


@dataclass(frozen=True)
class PassParams:
    """How passes are laid over a segment, in multiples of the SLD radius μ."""

    spacing_per_radius: float = 2.0
    """Distance between passes along the surface / μ: 2 puts the mean dose of a Gaussian spot of
    σ = μ on `coverage.target_dose` at the spot speed, uniform within ±1.44 %."""
    step_per_radius: float = 1.0
    """Largest waypoint spacing along a pass / μ."""
    overrun_per_radius: float = 1.5
    """How far a pass runs past the segment's edge / μ."""
    gap_per_radius: float = 1.0
    """A gap in a row wider than this / μ splits it into two passes."""
    patch_angle: float = math.radians(25.0)
    """Largest angle between a patch's SLD normals and its seed's (rad)."""
    balance_sweeps: int = 3
    """Sweeps of `pass_plan.balanced_speeds`, which scale the speeds so the dose that spreads from
    neighbouring passes is counted; 0 keeps each pass's speed from its row spacing alone."""

    def __post_init__(self) -> None:
        for name in ("spacing_per_radius", "step_per_radius", "gap_per_radius"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise PassError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not (math.isfinite(self.overrun_per_radius) and self.overrun_per_radius >= 0):
            raise PassError(f"overrun_per_radius must be at least 0, got {self.overrun_per_radius!r}")
        if not (isinstance(self.balance_sweeps, int) and 0 <= self.balance_sweeps <= 10):
            raise PassError(f"balance_sweeps must be an integer in 0..10, got {self.balance_sweeps!r}")


@dataclass(frozen=True)
class Pass:
    """One pass over a segment, in blasting order."""

    centres: np.ndarray
    """(k, 3) spot positions (m)."""
    normals: np.ndarray
    """(k, 3) unit surface normals there."""
    sld_ids: np.ndarray
    """(k,) int64 the SLD nearest each waypoint (of the segment's)."""
    row: int
    """Row index across the segment, 0 first."""
    spacing: float
    """Distance to the neighbouring rows along the surface (m), at most the layout's spacing."""


def segment_passes(points: np.ndarray, sld_centres: np.ndarray, sld_normals: np.ndarray, sld_ids: np.ndarray,
                   radius: float, params: PassParams = PassParams(),
                   foreign: Callable[..., np.ndarray] | None = None) -> list[Pass]:
    """Passes over one segment's surface, chained in boustrophedon order through its patches.

    points: (n, 3) m registered to the segment's SLDs, each laid with the patch of the SLD centre
    nearest it (so patches meet along crisp borders: the points registered to neighbouring SLDs
    interleave by up to μ); sld_centres, sld_normals: (k, 3), sld_ids (k,) the SLDs' ids;
    radius: μ (m). ``foreign(p, sld_ids, facing=None)``: (w,) bool, whether each position p (w, 3)
    lies within spacing / 2 of registered points of SLDs other than ``sld_ids`` (of those whose
    normal is near ``facing`` (3,), if given): the overrun is cut there, and an edge whose points
    have such steel facing the patch's way is shared; None: no other steel.
    """
    patch = patches(sld_centres, sld_normals, radius, params.patch_angle)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    point_patch = patch[cKDTree(sld_centres).query(points)[1]] if len(points) else np.zeros(0, dtype=np.int64)
    passes = []
    for k in range(int(patch.max(initial=-1)) + 1):
        ids = np.flatnonzero(patch == k)
        cut = None if foreign is None else (lambda p, facing=None, ids=ids: foreign(p, np.asarray(sld_ids)[ids],
                                                                                      facing))
        passes += layout_passes(points[point_patch == k], sld_centres[ids], sld_normals[ids],
                                np.asarray(sld_ids)[ids], radius, params, cut)
    return boustrophedon_passes(passes)


def foreign_steel(points: np.ndarray, point_labels: np.ndarray, sld_normals: np.ndarray, reach: float
                  ) -> Callable[..., np.ndarray]:
    """The test `segment_passes` takes for other steel: ``foreign(p, own, facing=None)`` says (w,) for
    positions p (w, 3) whether registered points of SLDs not in ``own`` (ids) lie within ``reach``
    (m), counting only SLDs whose normal (of ``sld_normals`` (m, 3)) is within 45° of ``facing``
    (3,) when that is given. points (n, 3) m, point_labels (n,) their SLDs (-1: none)."""
    registered = np.flatnonzero(np.asarray(point_labels) >= 0)
    registered = registered[thinned(len(registered), FOREIGN_POINTS)]
    tree, owner = cKDTree(np.asarray(points)[registered]), np.asarray(point_labels)[registered]

    def foreign(p: np.ndarray, own: np.ndarray, facing: np.ndarray | None = None) -> np.ndarray:
        out = np.zeros(len(p), dtype=bool)
        for k, hits in enumerate(tree.query_ball_point(p, reach)):
            other = owner[hits][~np.isin(owner[hits], own)]
            if facing is not None:
                other = other[sld_normals[other] @ facing >= COPLANAR]
            out[k] = len(other) > 0
        return out

    return foreign


def patches(centres: np.ndarray, normals: np.ndarray, radius: float, angle: float) -> np.ndarray:
    """(k,) int64 patch of each SLD (centres, normals (k, 3)), grown over SLDs within 2μ of each other.

    Seeds are taken in order of how many neighbours' normals lie within ``angle`` (rad) of their own
    (so a patch starts inside a face, not at a noisy border), each patch taking by breadth-first
    growth the SLDs whose normal lies within ``angle`` of its seed's. Patches of fewer than
    MIN_PATCH SLDs (scan noise, a disc across an edge) join the patch they have most neighbours in,
    after MAJORITY_SWEEPS votes in which each SLD takes its neighbours' most common patch.
    """
    k = len(centres)
    out = np.full(k, -1, dtype=np.int64)
    if k == 0:
        return out
    neighbours = cKDTree(centres).query_ball_point(centres, 2.0 * radius)
    cos_angle = math.cos(angle)
    agree = np.array([np.count_nonzero(normals[n] @ normals[i] >= cos_angle) for i, n in enumerate(neighbours)])
    label = 0
    for seed in np.argsort(-agree, kind="stable"):
        if out[seed] >= 0:
            continue
        out[seed] = label
        queue = [int(seed)]
        while queue:
            current = queue.pop()
            for j in neighbours[current]:
                if out[j] < 0 and normals[j] @ normals[seed] >= cos_angle:
                    out[j] = label
                    queue.append(j)
        label += 1
    # Normals near the threshold interleave two patches' SLDs along their border: a few majority
    # votes over each SLD's neighbours make the border a line.
    for _ in range(MAJORITY_SWEEPS):
        out = np.array([np.bincount(out[n]).argmax() for n in neighbours], dtype=np.int64)
    sizes = np.bincount(out, minlength=label)
    for small in np.flatnonzero((sizes > 0) & (sizes < MIN_PATCH)):
        members = np.flatnonzero(out == small)
        around = np.concatenate([out[neighbours[i]] for i in members])
        around = around[(around != small) & (sizes[around] >= MIN_PATCH)]
        if len(around):
            out[members] = np.bincount(around).argmax()
    return np.unique(out, return_inverse=True)[1].astype(np.int64)


def layout_passes(points: np.ndarray, sld_centres: np.ndarray, sld_normals: np.ndarray, sld_ids: np.ndarray,
                  radius: float, params: PassParams = PassParams(),
                  foreign: Callable[..., np.ndarray] | None = None) -> list[Pass]:
    """Passes over one patch of surface, in boustrophedon order (see the module docstring).

    points: (n, 3) m registered to the patch's SLDs; sld_centres, sld_normals: (k, 3) of those
    SLDs, sld_ids (k,) their ids; radius: μ (m). ``foreign(p, facing=None)``: (w,) bool, whether
    each position p (w, 3) lies over other steel (facing near ``facing`` (3,), if given): an
    overrun stops there, and an edge over steel facing the patch's way is shared.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    sld_centres = np.asarray(sld_centres, dtype=np.float64).reshape(-1, 3)
    sld_normals = np.asarray(sld_normals, dtype=np.float64).reshape(-1, 3)
    if len(sld_centres) == 0 or len(sld_normals) != len(sld_centres) or len(sld_ids) != len(sld_centres):
        raise PassError(f"a segment needs SLDs with one centre, normal and id each, got {len(sld_centres)}, "
                        f"{len(sld_normals)}, {len(sld_ids)}")
    if len(points) < 3:
        points = sld_centres if len(points) == 0 else np.vstack([points, sld_centres])
    points = points[thinned(len(points), LAYOUT_POINTS)]
    spacing, step = params.spacing_per_radius * radius, params.step_per_radius * radius
    overrun, gap = params.overrun_per_radius * radius, params.gap_per_radius * radius
    origin = points.mean(axis=0)
    rel = points - origin
    axes = _principal_axes(rel, sld_normals)

    def inset(near_edge: np.ndarray) -> float:
        if foreign is None or not near_edge.any():
            return 0.0
        edge = points[near_edge]
        sample = edge[np.linspace(0, len(edge) - 1, min(len(edge), 16)).astype(np.int64)]
        if foreign(sample, axes[2]).mean() > 0.5:
            return 0.5
        return FOLD_INSET if foreign(sample).mean() > 0.5 else 0.0

    layouts = [_rows(rel, axes[along], axes[1 - along], axes[2], spacing, step, overrun, gap, inset)
               for along in (0, 1)]
    rows = min(layouts, key=lambda r: (len(r), sum(_length(p) for p, *_ in r)))
    tree = cKDTree(points)
    sld_tree = cKDTree(sld_centres)
    passes = []
    for positions, over, row, row_spacing in rows:
        p = positions + origin
        normals, nearest = _normals(p, sld_tree, sld_normals)
        p = _onto_surface(p, normals, tree, points, spacing / 2)
        if foreign is not None and over.any():
            cut = np.zeros(len(p), dtype=bool)
            cut[over] = foreign(p[over])
            # Only the ends are overrun: dropping the cut ones keeps the pass in one piece.
            p = p[~cut]
        if len(p) == 0:
            continue
        normals, nearest = _normals(p, sld_tree, sld_normals)
        passes.append(Pass(p, normals, np.asarray(sld_ids, dtype=np.int64)[nearest], row, row_spacing))
    return boustrophedon_passes(passes)


def boustrophedon_passes(passes: list[Pass]) -> list[Pass]:
    """``passes`` chained from the first row's first: each next the pass whose nearer end is nearest
    the current end, entered from that end (reversed when entered from its last waypoint)."""
    if not passes:
        return []
    left = sorted(range(len(passes)), key=lambda k: passes[k].row)
    ordered = [passes[left.pop(0)]]
    while left:
        end = ordered[-1].centres[-1]
        heads = np.array([passes[k].centres[0] for k in left])
        tails = np.array([passes[k].centres[-1] for k in left])
        dh, dt = np.linalg.norm(heads - end, axis=1), np.linalg.norm(tails - end, axis=1)
        k = int(np.argmin(np.minimum(dh, dt)))
        chosen = passes[left.pop(k)]
        if dt[k] < dh[k]:
            chosen = Pass(chosen.centres[::-1].copy(), chosen.normals[::-1].copy(), chosen.sld_ids[::-1].copy(),
                          chosen.row, chosen.spacing)
        ordered.append(chosen)
    return ordered


def pass_speed(target: float, row_spacing: float) -> float:
    """Spot speed (m/s) along rows ``row_spacing`` (m) apart that gives the mean dose ``target``
    (s/m²): the dose is time per area, 1 / (spacing × speed)."""
    return 1.0 / (target * row_spacing)


def _principal_axes(rel: np.ndarray, sld_normals: np.ndarray) -> np.ndarray:
    """(3, 3) rows: two in-plane axes (largest spread first), then the normal side, right-handed;
    from the SLDs' mean normal alone when the points have no plane (fewer than 3, or a line)."""
    mean_normal = sld_normals.sum(axis=0)
    axes = None
    if len(rel) >= 3:
        _, spread, axes = np.linalg.svd(rel, full_matrices=False)
        if spread[1] <= 1e-9 * max(spread[0], 1e-12):
            axes = None
    if axes is None:
        up = mean_normal / max(np.linalg.norm(mean_normal), 1e-12)
        side = np.eye(3)[int(np.argmin(np.abs(up)))]
        first = np.cross(up, side)
        axes = np.array([first / np.linalg.norm(first), np.zeros(3), up])
    axes = np.array(axes, dtype=np.float64)
    if axes[2] @ mean_normal < 0:
        axes[2] = -axes[2]
    axes[1] = np.cross(axes[2], axes[0])
    return axes


def _rows(rel: np.ndarray, along: np.ndarray, across: np.ndarray, up: np.ndarray, spacing: float, step: float,
          overrun: float, gap: float, edge_inset: Callable[[np.ndarray], float]
          ) -> list[tuple[np.ndarray, np.ndarray, int, float]]:
    """The passes of one direction as (positions (k, 3) relative to the points' mean, (k,) bool
    which are overrun past the points, row, the rows' spacing (m))."""
    u, c, h = rel @ along, rel @ across, rel @ up
    knots_c, knots_h, knots_s = _profile(c, h, spacing / BINS_PER_SPACING)
    v = np.interp(c, knots_c, knots_s)
    width = float(knots_s[-1])
    # Inset (in row spacings) at each edge: none at a free edge, half at one shared with steel facing
    # the same way, FOLD_INSET at a fold onto other steel.
    inset = [edge_inset(v <= spacing / 4), edge_inset(v >= width - spacing / 4)]
    # A shared edge's border is the patch's Voronoi border (a line), but a few points of an SLD
    # whose neighbours across it are sparse reach past it: it is taken at the 1 % quantile.
    lo = float(np.quantile(v, SHARED_QUANTILE)) if inset[0] == 0.5 else 0.0
    hi = float(np.quantile(v, 1.0 - SHARED_QUANTILE)) if inset[1] == 0.5 else width
    span = max(hi - lo, 0.0)
    n_rows = max(int(math.ceil(span / spacing - sum(inset) - 1e-9)) + 1, 1)
    intervals = n_rows - 1 + sum(inset)
    spacing = span / intervals if intervals > 0 and span > 1e-9 else spacing
    first = lo + inset[0] * spacing if intervals > 0 and span > 1e-9 else (lo + hi) / 2
    row_of = np.clip(np.rint((v - first) / spacing), 0, n_rows - 1).astype(np.int64)
    out = []
    by_row = np.argsort(row_of, kind="stable")
    bounds = np.searchsorted(row_of[by_row], np.arange(n_rows + 1))
    for r in range(n_rows):
        band = np.sort(u[by_row[bounds[r]:bounds[r + 1]]])
        if len(band) == 0:
            continue
        v_r = first + r * spacing
        c_r, h_r = _extrapolated(v_r, knots_s, knots_c), _extrapolated(v_r, knots_s, knots_h)
        cuts = np.flatnonzero(np.diff(band) > gap)
        for a, b in zip(np.r_[0, cuts + 1], np.r_[cuts, len(band) - 1]):
            u0, u1 = band[a] - overrun, band[b] + overrun
            k = max(int(math.ceil((u1 - u0) / step - 1e-9)), 1) + 1
            us = np.linspace(u0, u1, k)
            over = (us < band[a]) | (us > band[b])
            out.append((us[:, None] * along + c_r * across + h_r * up, over, r, spacing))
    return out


def _profile(c: np.ndarray, h: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The mean height h over c in bins of ``width`` (empty bins interpolated), as knots (c, h) with
    their arc length s from the first (all (b,)); c and h (n,) m."""
    lo, hi = float(c.min()), float(c.max())
    n_bins = max(int(math.ceil((hi - lo) / width)), 1)
    b = np.minimum(((c - lo) / width).astype(np.int64), n_bins - 1)
    counts = np.bincount(b, minlength=n_bins)
    filled = counts > 0
    mean_c = np.bincount(b, c, n_bins)[filled] / counts[filled]
    mean_h = np.bincount(b, h, n_bins)[filled] / counts[filled]
    knots_c = np.r_[lo, mean_c, hi]
    knots_h = np.r_[mean_h[0], mean_h, mean_h[-1]]
    s = np.r_[0.0, np.cumsum(np.hypot(np.diff(knots_c), np.diff(knots_h)))]
    return knots_c, knots_h, s


def _extrapolated(x: float, xs: np.ndarray, ys: np.ndarray) -> float:
    """ys over xs (ascending) at x, extended linearly beyond both ends by the end slopes."""
    if len(xs) < 2 or xs[-1] - xs[0] <= 0:
        return float(ys[0])
    if x < xs[0]:
        k = np.flatnonzero(xs > xs[0])[0]
        return float(ys[0] + (x - xs[0]) * (ys[k] - ys[0]) / (xs[k] - xs[0]))
    if x > xs[-1]:
        k = np.flatnonzero(xs < xs[-1])[-1]
        return float(ys[-1] + (x - xs[-1]) * (ys[-1] - ys[k]) / (xs[-1] - xs[k]))
    return float(np.interp(x, xs, ys))


def _normals(p: np.ndarray, sld_tree: cKDTree, sld_normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(k, 3) inverse-distance weighted mean normal of the four SLDs nearest each of p (k, 3), and
    (k,) the nearest SLD's index."""
    kn = min(4, len(sld_normals))
    d, idx = sld_tree.query(p, k=kn)
    d, idx = d.reshape(len(p), kn), idx.reshape(len(p), kn)
    w = 1.0 / np.maximum(d, 1e-6)
    n = np.einsum("kj,kjd->kd", w, sld_normals[idx])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 1e-9, n / np.maximum(length, 1e-12), sld_normals[idx[:, 0]])
    return n, idx[:, 0]


def _onto_surface(p: np.ndarray, normals: np.ndarray, tree: cKDTree, points: np.ndarray, reach: float) -> np.ndarray:
    """p (k, 3) moved along its normals (k, 3) onto the mean of the points within ``reach`` m; a
    waypoint with fewer than three (beyond the edge) takes the offset of the nearest one that has."""
    hits = tree.query_ball_point(p, reach)
    offset = np.full(len(p), np.nan)
    for k, h in enumerate(hits):
        if len(h) >= 3:
            offset[k] = (points[h].mean(axis=0) - p[k]) @ normals[k]
    known = np.flatnonzero(np.isfinite(offset))
    if len(known) == 0:
        return p
    offset = np.interp(np.arange(len(p)), known, offset[known])
    return p + offset[:, None] * normals


def _length(positions: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum())
