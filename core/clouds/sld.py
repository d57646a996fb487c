"""Scale-Like Disc (SLD) generation, the paper's section 2.2.

The cloud is cut into voxels of edge μ/√3. Each occupied voxel gets at most one SLD: a random
unregistered point of the voxel is the seed, the points within μ of it in the voxel and its 26
neighbours are its point group, PCA of the group gives the normal (the eigenvector of the
smallest eigenvalue), the seed projected onto the fitted plane is the disc centre, and the
points within μ of the centre and of the plane are registered to the disc.

The algorithm is greedy and sequential (each disc registers points that later seeds must skip),
so the loop over voxels is compiled with numba; everything around it is vectorised numpy.
A group that fails the planarity test or has fewer than n_min points is recorded as a reject
and the voxel tries another seed, up to ``Params.seed_attempts`` times.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numba
import numpy as np

from sldseg.core.clouds.orient import orient_consistently
from sldseg.core.clouds.voxels import VoxelGridError, block_voxels, build_voxel_grid
from sldseg.core.params import Params

#: Points per block of the greedy loop between progress reports.
_PROGRESS_POINTS = 250_000

#: Reasons a point group gave no SLD, as stored in ``SLDs.rejected_reasons``.
REJECT_TOO_FEW = 1
REJECT_NOT_PLANAR = 2


class SLDError(ValueError):
    """Input that SLD generation cannot work on (wrong shape, non-finite values, coordinates that cannot
    be voxelised at this μ)."""


@dataclass(frozen=True)
class SLDs:
    """Scale-Like Discs of a cloud of n points: m discs of radius ``radius``."""

    centres: np.ndarray
    """(m, 3) float64 disc centres on their fitted planes (m)."""
    normals: np.ndarray
    """(m, 3) float64 unit normals, oriented out of the surface."""
    radius: float
    """μ, the disc radius (m)."""
    n_points: np.ndarray
    """(m,) int64 size of each disc's point group (points within μ of the seed)."""
    eigenvalues: np.ndarray
    """(m, 3) float64 covariance eigenvalues of each point group, descending (m²)."""
    point_labels: np.ndarray
    """(n,) int64 index of the disc each input point is registered to, -1 if none."""
    seed_indices: np.ndarray
    """(m,) int64 index of each disc's seed point in the input."""
    voxels: np.ndarray
    """(m, 3) int64 voxel of each disc's seed: no two discs share one."""
    voxel_size: float
    """Voxel edge (m)."""
    rejected_seeds: np.ndarray
    """(r,) int64 input indices of seeds whose group gave no disc."""
    rejected_reasons: np.ndarray
    """(r,) int8 why: REJECT_TOO_FEW or REJECT_NOT_PLANAR."""

    def __len__(self) -> int:
        return len(self.centres)

    def take(self, ids: np.ndarray) -> SLDs:
        """The discs ids (k,) of these, in that order; points registered to any other disc become
        unregistered. Rejected seeds are kept as they are."""
        ids = np.asarray(ids, dtype=np.int64)
        renumber = np.full(len(self.centres) + 1, -1, dtype=np.int64)
        renumber[ids] = np.arange(len(ids))
        return replace(self, centres=self.centres[ids], normals=self.normals[ids], n_points=self.n_points[ids],
                       eigenvalues=self.eigenvalues[ids], point_labels=renumber[self.point_labels],
                       seed_indices=self.seed_indices[ids], voxels=self.voxels[ids])

    @property
    def n_unregistered(self) -> int:
        return int(np.count_nonzero(self.point_labels < 0))

    @property
    def n_planarity_rejects(self) -> int:
        return int(np.count_nonzero(self.rejected_reasons == REJECT_NOT_PLANAR))

    @property
    def n_too_few_rejects(self) -> int:
        return int(np.count_nonzero(self.rejected_reasons == REJECT_TOO_FEW))


def generate_slds(points: np.ndarray, normals: np.ndarray | None = None, params: Params = Params(),
                  progress: Callable[[float], None] | None = None) -> SLDs:
    """SLDs of a cloud.

    points: (n, 3) float64 positions (m). normals: optional (n, 3) point normals (mesh or
    sensor-facing) used only to choose each disc normal's sign; without them the signs are
    made consistent across the surface (see ``sldseg.core.clouds.orient``). Same input and seed give the
    same SLDs. ``progress(fraction)`` is called after the voxel grid is built and then after
    every block of about ``_PROGRESS_POINTS`` points (tenths of a second on one core), so an
    exception it raises stops the work quickly.
    """
    report = progress or (lambda fraction: None)
    pts = _as_points(points)
    nrm = _as_normals(normals, len(pts))
    try:
        grid = build_voxel_grid(pts, params.voxel_size)
    except VoxelGridError as e:
        raise SLDError(f"the coordinates cannot be voxelised at μ = {params.radius:.4g} m: {e}") from None
    report(0.2)
    sorted_pts = np.ascontiguousarray(pts[grid.order])
    sorted_nrm = np.ascontiguousarray(nrm[grid.order]) if nrm is not None else np.zeros((0, 3))
    rng = np.random.default_rng(params.seed)
    draws = rng.random((grid.n_voxels, params.seed_attempts))

    (centres, disc_normals, n_points, eigenvalues, labels_sorted, seeds_sorted, disc_voxel,
     rejected_sorted, rejected_reasons) = _greedy_discs(sorted_pts, sorted_nrm, grid, draws, params, report)
    if nrm is None and len(centres):
        disc_normals = orient_consistently(centres, disc_normals, link_radius=2.0 * params.radius)

    point_labels = np.empty(len(pts), dtype=np.int64)
    point_labels[grid.order] = labels_sorted
    return SLDs(
        centres=centres,
        normals=disc_normals,
        radius=float(params.radius),
        n_points=n_points,
        eigenvalues=eigenvalues,
        point_labels=point_labels,
        seed_indices=grid.order[seeds_sorted],
        voxels=grid.coords_of(disc_voxel),
        voxel_size=grid.voxel_size,
        rejected_seeds=grid.order[rejected_sorted],
        rejected_reasons=rejected_reasons,
    )


def _as_points(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise SLDError(f"points must be an (n, 3) array, got shape {pts.shape}")
    if len(pts) == 0:
        raise SLDError("points is empty")
    if not np.isfinite(pts).all():
        raise SLDError(f"points holds {int((~np.isfinite(pts).all(axis=1)).sum())} non-finite rows; drop them first")
    return pts


def _as_normals(normals: np.ndarray | None, n: int) -> np.ndarray | None:
    if normals is None:
        return None
    nrm = np.asarray(normals, dtype=np.float64)
    if nrm.shape != (n, 3):
        raise SLDError(f"normals must be ({n}, 3) like the points, got shape {nrm.shape}")
    return np.where(np.isfinite(nrm), nrm, 0.0)


def _greedy_discs(pts, nrm, grid, draws, params: Params, report: Callable[[float], None]):
    """Run the greedy kernel over the voxels in blocks of about ``_PROGRESS_POINTS`` points,
    reporting progress (0.2 to 1) between blocks; the result is that of one pass."""
    n, n_vox, attempts = len(pts), grid.n_voxels, draws.shape[1]
    out = (np.full(n, -1, dtype=np.int64), np.zeros(n, dtype=np.bool_),  # labels, tried
           np.empty((n_vox, 3)), np.empty((n_vox, 3)), np.empty(n_vox, dtype=np.int64),  # centres, normals, n
           np.empty((n_vox, 3)), np.empty(n_vox, dtype=np.int64), np.empty(n_vox, dtype=np.int64),  # λ, seed, voxel
           np.empty(n_vox * attempts, dtype=np.int64), np.empty(n_vox * attempts, dtype=np.int8))  # rejects
    bounds = np.unique(np.searchsorted(grid.starts, np.arange(0, n, _PROGRESS_POINTS)[1:]))
    m = r = 0
    for v0, v1 in zip([0, *bounds.tolist()], [*bounds.tolist(), n_vox]):
        m, r = _sld_kernel(pts, nrm, grid.starts, grid.keys, grid.strides, draws, float(params.radius),
                           float(params.registration_tolerance), int(params.n_min), float(params.min_planarity),
                           v0, v1, m, r, *out)
        report(0.2 + 0.8 * v1 / n_vox)
    labels, _, centres, normals, n_points, eigenvalues, seeds, disc_voxel, rejected, reasons = out
    return (centres[:m].copy(), normals[:m].copy(), n_points[:m].copy(), eigenvalues[:m].copy(),
            labels, seeds[:m].copy(), disc_voxel[:m].copy(), rejected[:r].copy(), reasons[:r].copy())


@numba.njit(cache=True)
def _sld_kernel(pts, nrm, starts, voxel_keys, strides, draws, mu, plane_tol, n_min, min_planarity, v0, v1, m, r,
                labels, tried, centres, normals, n_points, eigenvalues, seeds, disc_voxel, rejected, reasons):
    """The greedy loop over voxels v0..v1-1, on points sorted by voxel, continuing from ``m``
    discs and ``r`` rejected seeds in the output arrays; returns the new (m, r). See ``generate_slds``."""
    n = pts.shape[0]
    attempts = draws.shape[1]
    has_normals = nrm.shape[0] == n
    mu2 = mu * mu
    group = np.empty(256, dtype=np.int64)
    block = np.empty(27, dtype=np.int64)
    cov = np.empty((3, 3))

    for v in range(v0, v1):
        for attempt in range(attempts):
            free = 0
            for i in range(starts[v], starts[v + 1]):
                if labels[i] < 0 and not tried[i]:
                    free += 1
            if free == 0:
                break
            pick = min(int(draws[v, attempt] * free), free - 1)
            s = -1
            for i in range(starts[v], starts[v + 1]):
                if labels[i] < 0 and not tried[i]:
                    if pick == 0:
                        s = i
                        break
                    pick -= 1
            tried[s] = True
            sx, sy, sz = pts[s, 0], pts[s, 1], pts[s, 2]

            # Point group: points within mu of the seed in the 27-voxel block.
            if attempt == 0:
                block_voxels(voxel_keys, voxel_keys[v], strides, block)
            g = 0
            for b in range(27):
                w = block[b]
                if w < 0:
                    continue
                for i in range(starts[w], starts[w + 1]):
                    dx = pts[i, 0] - sx
                    dy = pts[i, 1] - sy
                    dz = pts[i, 2] - sz
                    if dx * dx + dy * dy + dz * dz <= mu2:
                        if g == group.shape[0]:
                            grown = np.empty(2 * g, dtype=np.int64)
                            grown[:g] = group
                            group = grown
                        group[g] = i
                        g += 1
            if g < n_min:
                rejected[r] = s
                reasons[r] = 1
                r += 1
                continue

            # PCA in coordinates relative to the seed, which keeps float64 precision for
            # clouds far from the origin.
            mx = 0.0
            my = 0.0
            mz = 0.0
            for k in range(g):
                i = group[k]
                mx += pts[i, 0] - sx
                my += pts[i, 1] - sy
                mz += pts[i, 2] - sz
            mx /= g
            my /= g
            mz /= g
            cov[:, :] = 0.0
            for k in range(g):
                i = group[k]
                dx = pts[i, 0] - sx - mx
                dy = pts[i, 1] - sy - my
                dz = pts[i, 2] - sz - mz
                cov[0, 0] += dx * dx
                cov[0, 1] += dx * dy
                cov[0, 2] += dx * dz
                cov[1, 1] += dy * dy
                cov[1, 2] += dy * dz
                cov[2, 2] += dz * dz
            cov[1, 0] = cov[0, 1]
            cov[2, 0] = cov[0, 2]
            cov[2, 1] = cov[1, 2]
            cov /= g
            evals, evecs = np.linalg.eigh(cov)  # ascending
            lam_min = max(evals[0], 0.0)
            lam_mid = evals[1]
            if not (lam_mid > 0.0 and lam_mid >= min_planarity * lam_min):
                rejected[r] = s
                reasons[r] = 2
                r += 1
                continue

            nx, ny, nz = evecs[0, 0], evecs[1, 0], evecs[2, 0]
            if has_normals:
                dot = 0.0
                for k in range(g):
                    i = group[k]
                    dot += nrm[i, 0] * nx + nrm[i, 1] * ny + nrm[i, 2] * nz
                if dot < 0.0:
                    nx, ny, nz = -nx, -ny, -nz
            # Centre: the seed projected onto the plane through the group mean.
            off = -mx * nx - my * ny - mz * nz  # signed distance of the seed from the plane
            cx = -off * nx
            cy = -off * ny
            cz = -off * nz
            for k in range(g):
                i = group[k]
                if labels[i] >= 0:
                    continue
                dx = pts[i, 0] - sx - cx
                dy = pts[i, 1] - sy - cy
                dz = pts[i, 2] - sz - cz
                h = dx * nx + dy * ny + dz * nz
                if dx * dx + dy * dy + dz * dz <= mu2 and abs(h) <= plane_tol:
                    labels[i] = m

            centres[m, 0] = sx + cx
            centres[m, 1] = sy + cy
            centres[m, 2] = sz + cz
            normals[m, 0] = nx
            normals[m, 1] = ny
            normals[m, 2] = nz
            n_points[m] = g
            eigenvalues[m, 0] = evals[2]
            eigenvalues[m, 1] = evals[1]
            eigenvalues[m, 2] = evals[0]
            seeds[m] = s
            disc_voxel[m] = v
            m += 1
            break
    return m, r
