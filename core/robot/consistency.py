"""Keeping neighbouring SLDs on one arm configuration.

Pure helpers for pose selection: a preferred stream per SLD from the normals averaged around
it (so across an edge the stream turns by the least both cones allow), carry a solved
neighbour's aim over to the next SLD (so the IK target, and with it the pose, changes only
as much as the SLDs' positions do),
list the joint vectors that give the same stream axis (wrist flip, whole turns), move whole
patches of one wrist class to their wrist equivalent or by whole turns where that smooths
their borders, and choose one candidate pose per SLD jointly over the neighbour graph
(iterated conditional modes).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


def propagated_aim(d_prev: np.ndarray, s_prev: float, centre: np.ndarray, normal: np.ndarray,
                   max_angle: float, relax: float) -> tuple[np.ndarray, np.ndarray]:
    """Nozzle exit (3,) m and stream direction (3,) unit for an SLD, from a neighbour's aim.

    d_prev (3,) is the neighbour's stream direction, s_prev its stand-off (m). The direction
    is turned by the fraction `relax` of its angle towards the SLD's inverse normal (so aims
    drift back to straight-on over a few SLDs), then into the cone of half-angle `max_angle`.
    """
    inv = -normal
    cos_t = float(np.clip(d_prev @ inv, -1.0, 1.0))
    theta = math.acos(cos_t)
    perp = d_prev - cos_t * inv
    norm = np.linalg.norm(perp)
    if norm < 1e-12:
        return centre - s_prev * inv, inv.copy()
    t = min((1.0 - relax) * theta, max_angle)
    d = math.cos(t) * inv + math.sin(t) * (perp / norm)
    return centre - s_prev * d, d


def equivalents(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint vectors (e, 6) rad within [lower, upper] with the same stream axis as q (6,).

    The wrist flip (q4 + π, -q5) and whole turns of every joint. The flip turns the flange
    by π about the stream (q6 + π would undo that, but the roll about the stream is free
    and moving joint 6 by π is not). Also returns (e,) bool: True where the wrist is
    flipped (other link placements, so collisions must be checked again); whole turns
    alone leave every link where it was. Unflipped first, each set ordered with joint 1
    varying slowest.
    """
    return _equivalents(np.asarray(q, dtype=np.float64), np.asarray(lower, dtype=np.float64),
                        np.asarray(upper, dtype=np.float64))


@numba.njit(cache=True)
def _equivalents(q, lower, upper):
    two_pi = 2 * math.pi
    grids = []
    flips = []
    for flip in (False, True):
        base = q.copy()
        if flip:
            base[3] += math.pi
            base[4] = -base[4]
        first = np.empty(6, dtype=np.int64)
        count = np.empty(6, dtype=np.int64)
        for j in range(6):
            first[j] = math.ceil((lower[j] - base[j]) / two_pi - 1e-12)
            count[j] = max(math.floor((upper[j] - base[j]) / two_pi + 1e-12) + 1 - first[j], 0)
        n = 1
        for j in range(6):
            n *= count[j]
        grid = np.empty((n, 6))
        for r in range(n):
            rest = r
            for j in range(5, -1, -1):  # joint 1 varies slowest
                grid[r, j] = base[j] + two_pi * (first[j] + rest % count[j])
                rest //= count[j]
        grids.append(grid)
        flips.append(np.full(n, flip))
    return np.concatenate((grids[0], grids[1])), np.concatenate((flips[0], flips[1]))


def nearest_turns(q: np.ndarray, ref: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """q (..., 6) shifted by whole turns per joint, within the limits, nearest to ref (..., 6)."""
    k = np.round((ref - q) / (2 * math.pi))
    lo = np.ceil((lower - q) / (2 * math.pi) - 1e-12)
    hi = np.floor((upper - q) / (2 * math.pi) + 1e-12)
    return q + 2 * math.pi * np.clip(k, lo, hi)


def pose_distance(q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Summed cost (k,) of poses q (k, 6) against reference poses ref (r, 6), rad.

    Per pair: the largest joint difference plus a tenth of their sum (the largest move
    sets the time, the sum breaks ties towards moving fewer joints).
    """
    d = np.abs(q[:, None, :] - ref[None, :, :])
    return (d.max(axis=2) + 0.1 * d.sum(axis=2)).sum(axis=1)


def smooth(q: np.ndarray, order: np.ndarray, nbrs: np.ndarray, candidates, valid, sweeps: int,
           jump: float) -> int:
    """Iterated conditional modes on q (m, 6) rad in place; returns the number of changes.

    Each sweep visits the SLDs in `order` whose pose moves some joint by more than `jump`
    (rad) from a posed neighbour (nbrs (m, r), padded with m) and takes the cheapest of
    `candidates(i)` -> (poses (c, 6), checked (c,) bool) by `pose_distance` to those
    neighbours that is cheaper than the current pose and, unless already checked,
    passes `valid(i, pose)`. Deterministic.
    """
    m = len(q)
    posed = np.isfinite(q).all(axis=1)
    changes = 0
    for _ in range(sweeps):
        before = changes
        for i in order:
            if not posed[i]:
                continue
            nb = nbrs[i][nbrs[i] < m]
            ref = q[nb[posed[nb]]]
            if len(ref) == 0 or np.abs(ref - q[i]).max() <= jump:
                continue
            current = pose_distance(q[i:i + 1], ref)[0]
            cand, checked = candidates(i)
            cost = pose_distance(cand, ref)
            for c in np.argsort(cost, kind="stable"):
                if cost[c] >= current - 1e-9:
                    break
                if checked[c] or valid(i, cand[c]):
                    q[i] = cand[c]
                    changes += 1
                    break
        if changes == before:
            break
    return changes


def preferred_streams(centres: np.ndarray, normals: np.ndarray, radius: float, max_angle: float) -> np.ndarray:
    """Stream directions (m, 3) unit: the inverse of the normal averaged over `radius` (m), into each cone.

    centres, normals (m, 3). Near an edge between faces both sides tilt towards each
    other (by at most `max_angle`, rad), so the stream, and with it the wrist, turns by the
    least the two cones allow; far from edges the stream stays straight on.
    """
    pairs = cKDTree(centres).query_pairs(radius, output_type="ndarray")
    mean = _weighted_sums(np.ascontiguousarray(centres, dtype=np.float64),
                          np.ascontiguousarray(normals, dtype=np.float64), pairs, float(radius))
    return into_cones(-mean, -normals, max_angle)


@numba.njit(cache=True)
def _weighted_sums(centres, normals, pairs, radius):
    """normals (m, 3) plus, per SLD, its partners' normals over the pairs (p, 2), weighted by
    1 - distance / radius. One pass in pair order (as numpy's add.at), without the (p, 3) temporaries
    that took 0.4 s on 1.8M pairs."""
    out = normals.copy()
    w = np.empty(len(pairs))
    for p in range(len(pairs)):
        a, b = pairs[p, 0], pairs[p, 1]
        dx = centres[a, 0] - centres[b, 0]
        dy = centres[a, 1] - centres[b, 1]
        dz = centres[a, 2] - centres[b, 2]
        w[p] = 1.0 - math.sqrt(dx * dx + dy * dy + dz * dz) / radius
        for c in range(3):
            out[a, c] += w[p] * normals[b, c]
    for p in range(len(pairs)):
        a, b = pairs[p, 0], pairs[p, 1]
        for c in range(3):
            out[b, c] += w[p] * normals[a, c]
    return out


def into_cones(d: np.ndarray, axis: np.ndarray, max_angle: float) -> np.ndarray:
    """Directions d (m, 3) normalised and turned towards the unit axes (m, 3) into cones of half-angle max_angle."""
    d = d / np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
    cos_t = np.clip(np.einsum("ij,ij->i", d, axis), -1.0, 1.0)
    perp = d - cos_t[:, None] * axis
    norm = np.linalg.norm(perp, axis=1)
    t = np.minimum(np.arccos(cos_t), max_angle)
    side = np.where(norm[:, None] > 1e-12, perp / np.maximum(norm, 1e-12)[:, None], 0.0)
    return np.cos(t)[:, None] * axis + np.sin(t)[:, None] * side


def neighbour_edges(nbrs: np.ndarray, posed: np.ndarray) -> np.ndarray:
    """Unique pairs (e, 2) i < j of posed SLDs from the neighbour table nbrs (m, r), padded with m."""
    m = len(nbrs)
    i = np.repeat(np.arange(m), nbrs.shape[1])
    j = nbrs.ravel()
    keep = j < m
    i, j = i[keep], j[keep]
    keep = posed[i] & posed[j]
    e = np.sort(np.c_[i[keep], j[keep]], axis=1)
    return np.unique(e, axis=0) if len(e) else np.zeros((0, 2), dtype=np.int64)


def edge_cost(q: np.ndarray, edges: np.ndarray, jump: float) -> np.ndarray:
    """Cost (e,) of each edge (e, 2) between poses q (m, 6): the largest joint move plus a tenth of
    their sum (rad), plus 3 where some joint moves by more than `jump` (rad), so that removing a
    jump counts for more than making a smooth edge a little rougher (girder: 229 -> 194 baseline
    jumps against the plain cost)."""
    d = np.abs(q[edges[:, 0]] - q[edges[:, 1]])
    return d.max(axis=1) + 0.1 * d.sum(axis=1) + 3.0 * (d.max(axis=1) > jump)


def patches(q: np.ndarray, edges: np.ndarray, jump: float) -> np.ndarray:
    """Patch label (m,) per SLD, -1 where unposed: components over the edges (e, 2) whose poses
    q (m, 6) share the wrist class (sign of q5) and move no joint by more than `jump` (rad)."""
    m = len(q)
    a, b = edges[:, 0], edges[:, 1]
    keep = (np.signbit(q[a, 4]) == np.signbit(q[b, 4])) & (np.abs(q[a] - q[b]).max(axis=1) <= jump)
    g = coo_matrix((np.ones(int(keep.sum())), (a[keep], b[keep])), shape=(m, m))
    _, labels = connected_components(g, directed=False)
    labels[~np.isfinite(q).all(axis=1)] = -1
    return labels


def patch_moves(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whole-patch alternatives (t, k, 6) rad of poses q (k, 6), NaN rows outside the limits (6,),
    and (t,) bool: True where the wrist is flipped (links move, so collisions need checking).

    Wrist flip (q4 ± π, -q5), and turns of q4 or q1 by ±2π (same links, no check needed).
    """
    moves, flipped = [], []
    for j, step, flip in ((3, math.pi, True), (3, -math.pi, True), (3, 2 * math.pi, False),
                          (3, -2 * math.pi, False), (0, 2 * math.pi, False), (0, -2 * math.pi, False)):
        x = q.copy()
        x[:, j] += step
        if flip:
            x[:, 4] = -x[:, 4]
        x[~((x >= lower) & (x <= upper)).all(axis=1)] = np.nan
        moves.append(x)
        flipped.append(flip)
    return np.stack(moves), np.array(flipped)


def smooth_patches(q: np.ndarray, edges: np.ndarray, lower: np.ndarray, upper: np.ndarray, valid,
                   jump: float, passes: int, only: np.ndarray | None = None) -> int:
    """Move whole patches of q (m, 6) rad in place (`patch_moves`) where that lowers the summed
    `edge_cost` over the edges (e, 2) touching them; returns the number of poses changed.

    Patches (`patches`) are visited smallest first, with `only` (m,) bool just those holding a
    True SLD. A move applies to the poses it keeps within the limits and, if it flips the wrist,
    for which `valid(ids (k,), poses (k, 6))` -> (k,) bool holds; the cheapest move that still
    lowers the cost after that is taken. Deterministic.
    """
    changes = 0
    for _ in range(passes):
        before = changes
        labels = patches(q, edges, jump)
        sizes = np.bincount(labels[labels >= 0])
        members = _grouped(labels, np.arange(len(q)), len(sizes))
        # Edges touching each patch, in edge order: each edge under both its ends' patches.
        la, lb = labels[edges[:, 0]], labels[edges[:, 1]]
        two = la != lb
        e_all = np.arange(len(edges))
        touching = _grouped(np.r_[la, lb[two]], np.r_[e_all, e_all[two]], len(sizes))
        for p in np.lexsort((np.arange(len(sizes)), sizes)):
            ids = members[p]
            if len(ids) == 0 or (only is not None and not only[ids].any()):
                continue
            touch = edges[touching[p]]
            if len(touch) == 0:
                continue  # no edge to smooth: every move gains nothing
            # The poses the touching edges see, locally: a move changes only these.
            sub, local = np.unique(touch, return_inverse=True)
            local = local.reshape(touch.shape)
            q_sub = q[sub]
            ids_sub = np.searchsorted(sub, ids)
            current = edge_cost(q_sub, local, jump).sum()
            moves, flipped = patch_moves(q[ids], lower, upper)
            gains = []
            for t in range(len(moves)):
                ok = np.isfinite(moves[t]).all(axis=1)
                if not ok.any():
                    gains.append(0.0)
                    continue
                trial = q_sub.copy()
                trial[ids_sub[ok]] = moves[t][ok]
                gains.append(current - edge_cost(trial, local, jump).sum())
            for t in np.argsort(-np.array(gains), kind="stable"):
                if gains[t] <= 1e-9:
                    break
                ok = np.isfinite(moves[t]).all(axis=1)
                if flipped[t]:
                    ok[ok] = valid(ids[ok], moves[t][ok])
                trial = q_sub.copy()
                trial[ids_sub[ok]] = moves[t][ok]
                if edge_cost(trial, local, jump).sum() < current - 1e-9:
                    q[ids[ok]] = moves[t][ok]
                    changes += int(ok.sum())
                    break
        if changes == before:
            break
    return changes


def _grouped(keys: np.ndarray, values: np.ndarray, n: int) -> list[np.ndarray]:
    """values (k,) split by keys (k,) in [0, n) (negative keys dropped), each group in the values' order."""
    keep = keys >= 0
    keys, values = keys[keep], values[keep]
    order = np.lexsort((values, keys))
    bounds = np.searchsorted(keys[order], np.arange(n + 1))
    return [values[order[bounds[i]:bounds[i + 1]]] for i in range(n)]
