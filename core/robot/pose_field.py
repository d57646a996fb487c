"""One pose field over each surface: neighbouring SLDs of one face get poses a joint-threshold apart.

Pose selection finds a valid pose per SLD, grown from neighbours, but each SLD's aim (stream
direction and stand-off) is whatever the growth reached it with, so neighbours on one face can
differ by more than the q graph's thresholds τq where nothing forces them to: 40 % of same-face
neighbour pairs on the ribbed girder. This stage re-poses each surface, its aims free within the
task's cone and stand-off, and keeps a new pose only when it agrees with more neighbours and
passes every check pose selection applies. W = 1/τq per joint (`SolverParams.field_weights`:
Table 1's), so joint 6 (τ 120°) takes up the roll.

1. **One branch per surface** (`_regrow`): each connected surface is re-grown breadth-first from
   the root, of five, whose unchecked growth (`_flood`) leaves the fewest disagreeing neighbours;
   then grown again with every pose checked (`_grow_checked`), and kept if it disagrees less.
2. **Relaxation** (`_relax`): sweeps move each pose towards the mean q̄ of its neighbours' on its
   own branch (within `BRANCH` weighted units: a pose across a seam is another configuration, and
   the mean of the two would be neither) or, as a second proposal, on the branch across the seam,
   so that a seam moves to where fewer neighbours lie across it. A proposal is taken when it lowers
   the number of neighbours beyond W's thresholds plus those across a fold more than `JUMP` away
   (a thousandth of the summed squared weighted differences breaks ties).

Each proposal is `_project`: min ½ |W (q - q̄)|² with the stream line through the SLD centre, the
stand-off and incidence held at a bound (active set) where a step would leave them, joints within
their limits, by Gauss-Newton on the constraints' linearisation. The growth and the sweeps are
compiled (`chain.Chain`'s kinematics); the collision and stream checks are not, so they run on
every changed pose: one that fails goes back to its last valid pose and is held there while the
others relax again, up to `ROUNDS` times. Every pose returned has passed `check_pose`, `aim_ok` (by
pinocchio) and the stream test.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

import numba
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from sldseg.core.robot.aims import aim_ok, candidate_aims, check_pose
from sldseg.core.robot.chain import Chain, fk_jacobian
from sldseg.core.robot.consistency import nearest_turns
from sldseg.core.robot.environment import Environment
from sldseg.core.robot.ik import solve_aim
from sldseg.core.robot.placed import PlacedRobot
from sldseg.core.robot.pose_types import SolverParams
from sldseg.core.robot.task import TaskParams

#: Neighbours further than this (weighted units: largest joint difference over its threshold,
#: joints 1-5) from a pose are on another branch and are not averaged with it.
BRANCH = 4.0
#: Gauss-Newton iterations per projection, and the largest joint step of one (rad).
ITERATIONS, MAX_STEP = 15, 0.3
#: Weight of the summed squared weighted differences against the count of disagreeing neighbours.
TIE = 1e-3
#: Least lowering of the energy a new pose must bring: below it a change is rounding, and taking it
#: would make the answer depend on the frame the scene is given in.
MIN_GAIN = 1e-5
#: A joint move (rad) between neighbours across a fold that counts as a configuration change.
JUMP = 1.0
#: Rounds of relaxing, then checking the changed poses and holding those that fail.
ROUNDS = 2
#: How far inside its bound a held stand-off (m) or incidence cosine is put, so rounding cannot leave it.
INSIDE = 1e-6
#: Candidate aims tried, nearest the neighbour's stream first, where a grown pose fails its checks.
FALLBACK_AIMS = 6
#: The share of the work (for progress) that re-growing takes; relaxing takes the rest.
REGROW_SHARE = 0.6


def field_neighbours(centres: np.ndarray, normals: np.ndarray, posed: np.ndarray, radius: float,
                     max_angle: float, fold_angle: float, k: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Each posed SLD's posed neighbours, centres within `radius` (m), nearest first, padded with m:
    (m, k) those on its own surface (normals within `max_angle`, rad) and (m, k) those across a fold
    (normals further apart, but within `fold_angle`: not the other face of a plate)."""
    m = len(centres)
    if m < 2:
        return np.full((m, 1), m, dtype=np.int64), np.full((m, 1), m, dtype=np.int64)
    # A few more than k, ordered by distance rounded to a nanometre and then index: on a regular
    # grid many are equally far, and the KD-tree's order of equals depends on rounding.
    dist, nb = cKDTree(centres).query(centres, k=min(2 * k + 8, m - 1) + 1, distance_upper_bound=radius)
    dist, nb = np.asarray(dist).reshape(m, -1), np.asarray(nb, dtype=np.int64).reshape(m, -1)
    nb = np.where(nb == np.arange(m)[:, None], m, nb)  # not its own neighbour
    rank = np.lexsort((nb, np.where(nb < m, np.round(dist, 9), np.inf)), axis=1)
    nb = np.take_along_axis(nb, rank, axis=1)
    safe = np.where(nb < m, nb, 0)
    cosine = np.einsum("ij,ikj->ik", normals, normals[safe])
    keep = (nb < m) & posed[safe] & posed[:, None]
    same = keep & (cosine >= math.cos(max_angle))
    fold = keep & ~same & (cosine >= math.cos(fold_angle))
    return _first(nb, same, k, m), _first(nb, fold, k, m)


def _first(nb: np.ndarray, keep: np.ndarray, k: int, m: int) -> np.ndarray:
    """(m, k) the first k entries of each row of nb where keep, in order, padded with m."""
    rank = np.argsort(~keep, axis=1, kind="stable")[:, :k]
    return np.where(np.take_along_axis(keep, rank, axis=1), np.take_along_axis(nb, rank, axis=1), m)


def disagreements(q: np.ndarray, nbrs: np.ndarray, folds: np.ndarray, weights: np.ndarray,
                  ids: np.ndarray | None = None) -> int:
    """How many times a pose of q (m, 6) differs from a neighbour's on its surface (nbrs (m, k),
    padded with m) by more than weights (6,) in some joint, plus from a neighbour's across a fold
    (folds (m, k)) by more than `JUMP` (a configuration change), whole turns aside; counted over the
    SLDs ids (all if None)."""
    ids = np.arange(len(q)) if ids is None else ids
    return _over(q, ids, nbrs[ids], weights) + _over(q, ids, folds[ids], np.full(6, JUMP))


def _over(q: np.ndarray, ids: np.ndarray, nbrs: np.ndarray, limit: np.ndarray) -> int:
    m = len(q)
    has = nbrs < m
    d = q[np.where(has, nbrs, 0)] - q[ids, None, :]
    d = np.abs(d - 2 * math.pi * np.round(d / (2 * math.pi)))
    return int(((d > limit).any(axis=2) & has).sum())


def pose_field(centres: np.ndarray, normals: np.ndarray, q: np.ndarray, posed: np.ndarray, order: np.ndarray,
               arm: PlacedRobot, env: Environment, task: TaskParams, solver: SolverParams,
               progress: Callable[[float], None] | None = None) -> np.ndarray:
    """Poses (m, 6) rad re-chosen towards their same-face neighbours'.

    centres, normals (m, 3) world; q (m, 6) valid poses where `posed` (m,) bool (others are left
    as they are); SLDs are visited in `order` (m,). From `solver`: field_weights (the joint
    thresholds W is made of), field_radius and field_angle (who counts as a same-face neighbour,
    `field_neighbours`), field_sweeps (sweeps per round; 0: poses unchanged), ik (the fallback
    solves). A robot that is not six revolute joints in series keeps its poses. progress, if given, is
    called now and then with the fraction done; an exception it raises stops the work.
    """
    q = np.array(q, dtype=np.float64)
    m, sweeps = len(q), solver.field_sweeps
    chain = Chain.of(arm.model, arm.tool_frame_id)
    if m == 0 or sweeps <= 0 or chain is None:
        return q
    posed = np.asarray(posed, dtype=bool)
    nbrs, folds = field_neighbours(centres, normals, posed, solver.field_radius, solver.field_angle,
                                   solver.field_fold_angle)
    R_bw, t_bw = arm.T_base_world[:3, :3], arm.T_base_world[:3, 3]
    centres_b = np.ascontiguousarray(centres @ R_bw.T + t_bw)
    normals_b = np.ascontiguousarray(normals @ R_bw.T)
    w = np.ascontiguousarray(solver.field_weights, dtype=np.float64)
    task_arrays = (task.standoff_min, task.standoff_max, math.cos(task.max_angle), task.aim_tolerance)
    kinematics = (w, arm.lower, arm.upper, *chain.arrays, *task_arrays)
    order = np.asarray(order, dtype=np.int64)

    def checked(i: int, x: np.ndarray) -> bool:
        y = check_pose(arm, x, aim_ok(arm, x, centres[i], normals[i], task), env, task, only_success=True)
        return isinstance(y, np.ndarray) and not env.segment_blocked(
            arm.fk(y)[:3, 3], centres[i], task.stream_radius, task.stream_ignore_radius)

    def aimed(i: int, seed: np.ndarray) -> np.ndarray | None:
        """A valid pose for SLD i from seed (6,) at one of its candidate aims, those nearest the seed's
        stream first (FALLBACK_AIMS of them), or None."""
        P, D = candidate_aims(centres[i:i + 1], normals[i:i + 1], arm.T_world_base[:3, 3], task, solver)
        stream = arm.fk(seed)[:3, 2]
        for c in np.argsort(-(D[0] @ stream), kind="stable")[:FALLBACK_AIMS]:
            x, conv, _ = solve_aim(arm, R_bw @ P[0, c] + t_bw, R_bw @ D[0, c], seed, solver.ik)
            if conv and checked(i, x):
                return nearest_turns(x, seed, arm.lower, arm.upper)
        return None

    held = ~posed
    report = progress or (lambda f: None)
    report(0.0)
    _regrow(q, held, nbrs, folds, centres, centres_b, normals_b, kinematics, checked, aimed,
            lambda f: report(REGROW_SHARE * f))
    report(REGROW_SHARE)
    _relax_checked(q, held, posed & (nbrs < m).any(axis=1), nbrs, folds, order, centres_b, normals_b, kinematics,
                   sweeps, checked)
    report(1.0)
    return q


def _relax_checked(q: np.ndarray, held: np.ndarray, active: np.ndarray, nbrs: np.ndarray, folds: np.ndarray,
                   order: np.ndarray, centres_b: np.ndarray, normals_b: np.ndarray, kinematics: tuple, sweeps: int,
                   checked) -> None:
    """Rounds of `_relax` on q (m, 6) in place, each followed by `checked(i, pose)` of every changed
    pose: one that fails goes back to its last valid pose and is held (`held` (m,) bool, in place)."""
    m = len(q)
    valid = q.copy()
    for _ in range(ROUNDS):
        changed = np.zeros(m, dtype=bool)
        _relax(q, held, active, nbrs, folds, order, centres_b, normals_b, *kinematics, sweeps, changed)
        failed = np.array([i for i in np.nonzero(changed)[0] if not checked(i, q[i])], dtype=np.int64)
        changed[failed] = False
        valid[changed] = q[changed]
        if not len(failed):
            return
        q[failed] = valid[failed]
        held[failed] = True
        active = np.zeros(m, dtype=bool)  # the neighbours of a held pose relax towards it
        around = nbrs[failed]
        active[around[around < m]] = True
        active &= ~held


def _regrow(q: np.ndarray, held: np.ndarray, nbrs: np.ndarray, folds: np.ndarray, centres: np.ndarray,
            centres_b: np.ndarray, normals_b: np.ndarray, kinematics: tuple, checked, aimed,
            progress: Callable[[float], None]) -> None:
    """One branch per surface: each connected part of the same-face graph re-grown (`_grow_checked`)
    from the root, of five (the ends of its two principal axes and its middle), whose unchecked
    growth (`_flood`) leaves the fewest disagreeing neighbours, and kept if the part then disagrees
    less than before. q (m, 6) in place; progress gets the fraction of SLDs whose part is done."""
    m = len(q)
    w = kinematics[0]
    has = nbrs < m
    rows = np.repeat(np.arange(m), nbrs.shape[1])[has.ravel()]
    _, labels = connected_components(coo_matrix((np.ones(len(rows)), (rows, nbrs[has])), shape=(m, m)),
                                     directed=False)
    done = 0
    for ids in _grouped(labels):
        progress(done / m)
        done += len(ids)
        if len(ids) < 2 or held[ids].all():
            continue
        before = disagreements(q, nbrs, folds, w, ids)
        if before == 0:
            continue
        x = centres[ids] - centres[ids].mean(axis=0)
        axes = np.linalg.svd(x, full_matrices=False)[2][:2]
        ends = [ids[f(x @ a)] for a in axes for f in (np.argmin, np.argmax)]
        best = None
        # Sorted, so that a tie goes to the same root in every frame (an axis's sign is arbitrary).
        for root in sorted({*ends, ids[np.argmin(np.linalg.norm(x, axis=1))]}):
            if held[root]:
                continue
            grown, poses = _flood(q, held, nbrs, root, centres_b, normals_b, *kinematics)
            trial = q.copy()
            trial[grown] = poses
            e = disagreements(trial, nbrs, folds, w, ids)
            if best is None or e < best[0]:
                best = (e, grown, poses)
        if best is None or best[0] >= before:
            continue
        trial = q.copy()
        _grow_checked(trial, held, nbrs, best[1][0], centres_b, normals_b, kinematics, checked, aimed)
        if disagreements(trial, nbrs, folds, w, ids) < before:
            q[ids] = trial[ids]


def _grow_checked(q: np.ndarray, held: np.ndarray, nbrs: np.ndarray, root: int, centres_b: np.ndarray,
                  normals_b: np.ndarray, kinematics: tuple, checked, aimed) -> None:
    """`_flood`'s growth from root, each grown pose checked before it seeds others; where the
    projected pose fails, `aimed(v, neighbour's pose)` tries the SLD's own candidate aims from the
    neighbour's pose; an SLD neither gives keeps its old pose and the growth goes round it.
    q (m, 6) in place."""
    m, k = nbrs.shape
    w, lower, upper = kinematics[0], kinematics[1], kinematics[2]
    rest = kinematics[1:]
    grown = np.zeros(m, dtype=bool)
    tried = np.zeros(m, dtype=bool)
    failed = np.zeros(m, dtype=bool)
    grown[root] = tried[root] = True
    queue = deque([root])
    while queue:
        u = queue.popleft()
        for v in nbrs[u]:
            if v >= m or tried[v] or held[v]:
                continue
            near = nbrs[v][(nbrs[v] < m)]
            near = near[grown[near] & (near != u)]
            qbar = np.vstack([q[u], nearest_turns(q[near], q[u], lower, upper)]).mean(axis=0)
            x, ok = _project(q[u].copy(), qbar, centres_b[v], normals_b[v], w * w, *rest)
            if ok and checked(v, x):
                q[v] = nearest_turns(x, q[u], lower, upper)
            elif not failed[v]:
                failed[v] = True  # the candidate aims once per SLD, from the first neighbour that reached it
                x = aimed(v, q[u])
                if x is None:
                    continue
                q[v] = x
            else:
                continue
            grown[v] = tried[v] = True
            queue.append(v)


def _grouped(labels: np.ndarray) -> list[np.ndarray]:
    """Indices (k,) of each label's members, labels 0..L-1 in order."""
    order = np.argsort(labels, kind="stable")
    cuts = np.nonzero(np.diff(labels[order]))[0] + 1
    return np.split(order, cuts)


@numba.njit(cache=True)
def _flood(q, held, nbrs, root, centres, normals, w, lower, upper, rot, trans, axes, tool_r, tool_t, s_min,
           s_max, cos_max, aim_tol):
    """Poses grown breadth-first from SLD root's over its surface (nbrs), checked only against the
    task and the limits: each SLD pulled to the mean of its grown neighbours from the nearest one's
    pose (`_project`); growth stops where a projection fails and at held SLDs. Returns (ids (t,),
    poses (t, 6)), root first."""
    m, k = nbrs.shape
    w2 = w * w
    new = np.empty((m, 6))
    grown = np.zeros(m, dtype=np.bool_)
    queue = np.empty(m, dtype=np.int64)
    x, ok = _project(q[root].copy(), q[root].copy(), centres[root], normals[root], w2, lower, upper, rot, trans, axes,
                     tool_r, tool_t, s_min, s_max, cos_max, aim_tol)
    if not ok:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 6))
    new[root] = _turned(x, q[root], lower, upper)
    grown[root] = True
    queue[0] = root
    head, tail = 0, 1
    while head < tail:
        u = queue[head]
        head += 1
        for t in range(k):
            v = nbrs[u, t]
            if v >= m or grown[v] or held[v]:
                continue
            qbar = new[u].copy()  # u need not be among v's nearest k
            count = 1
            for s in range(k):
                z = nbrs[v, s]
                if z < m and z != u and grown[z]:
                    qbar += _turned(new[z], new[u], lower, upper)
                    count += 1
            qbar /= count
            x, ok = _project(new[u].copy(), qbar, centres[v], normals[v], w2, lower, upper, rot, trans, axes, tool_r,
                             tool_t, s_min, s_max, cos_max, aim_tol)
            if ok:
                new[v] = _turned(x, new[u], lower, upper)
                grown[v] = True
                queue[tail] = v
                tail += 1
    ids = queue[:tail].copy()
    out = np.empty((tail, 6))
    for r in range(tail):
        out[r] = new[ids[r]]
    return ids, out


@numba.njit(cache=True)
def _turned(x, ref, lower, upper):
    """x (6,) shifted by whole turns per joint, within the limits, nearest ref (6,)."""
    out = x.copy()
    two_pi = 2.0 * math.pi
    for j in range(6):
        k = np.round((ref[j] - x[j]) / two_pi)
        lo = math.ceil((lower[j] - x[j]) / two_pi - 1e-12)
        hi = math.floor((upper[j] - x[j]) / two_pi + 1e-12)
        out[j] = x[j] + two_pi * min(max(k, lo), hi)
    return out


@numba.njit(cache=True)
def _gather(q, row, qi, lower, upper, out):
    """The poses of the neighbours in row (k,) (padded with len(q)) into out, each by whole turns
    nearest qi (6,); returns how many."""
    n = 0
    for j in row:
        if j < q.shape[0]:
            out[n] = _turned(q[j], qi, lower, upper)
            n += 1
    return n


@numba.njit(cache=True)
def _jumps(x, F, f):
    """How many of the poses F[:f] (f, 6) across a fold x (6,) differs from by more than JUMP."""
    n = 0
    for t in range(f):
        for j in range(6):
            if abs(F[t, j] - x[j]) > JUMP:
                n += 1
                break
    return n


@numba.njit(cache=True)
def _energy(x, Q, r, w, tie):
    """How many of the neighbour poses Q[:r] (r, 6) x (6,) differs from by more than w (6,) in some
    joint, plus `tie` × the summed squared weighted differences."""
    e = 0.0
    for t in range(r):
        worst = 0.0
        for j in range(6):
            d = abs(Q[t, j] - x[j]) / w[j]
            worst = max(worst, d)
            e += tie * d * d
        if worst > 1.0:
            e += 1.0
    return e


@numba.njit(cache=True)
def _project(q0, qbar, c, n, w2, lower, upper, rot, trans, axes, tool_r, tool_t, s_min, s_max, cos_max, aim_tol):
    """argmin ½ |W (q - q̄)|² over poses that aim at c (3,) within the task and the joint limits, by
    Gauss-Newton from q0 (6,) (within the limits): (pose (6,), True) if it converges, else
    (q0, False). c and n (3,) are the SLD's centre and normal, base frame.

    Constraints: the centre's x, y in the tool frame, Rᵀ (c - p), are 0 (Jacobian
    Rᵀ (-J_v + [c - p]ₓ J_ω)); where a step would leave them, the stand-off (the centre's z)
    is held at its bound and the incidence cosine -n·z at cos_max (Jacobian (n × z)ᵀ J_ω); a
    joint that would leave its limits is held there. Over the free joints F and the active rows,
    dq_F = -(q - q̄)_F - W_F⁻² G_Fᵀ λ with (G_F W_F⁻² G_Fᵀ) λ = g - G_F (q - q̄)_F.
    """
    q = q0.copy()
    free = np.empty(6)
    rows = np.empty((4, 6))
    res = np.empty(4)
    active = np.empty(4, dtype=np.bool_)
    idx = np.empty(4, dtype=np.int64)
    A = np.empty((4, 4))
    rhs = np.empty(4)
    e = np.empty(6)
    dq = np.empty(6)
    v = np.empty(3)
    nz = np.empty(3)
    for _ in range(ITERATIONS):
        R, p, J = fk_jacobian(rot, trans, axes, tool_r, tool_t, q)
        for a in range(3):
            v[a] = c[a] - p[a]
        z0, z1, z2 = R[0, 2], R[1, 2], R[2, 2]
        nz[0], nz[1], nz[2] = n[1] * z2 - n[2] * z1, n[2] * z0 - n[0] * z2, n[0] * z1 - n[1] * z0
        for j in range(6):
            # d(c - p)/dq_j = -J_v[:, j] - ω_j × (c - p) = -J_v[:, j] + (c - p) × ω_j
            wx, wy, wz = J[3, j], J[4, j], J[5, j]
            d0 = -J[0, j] + v[1] * wz - v[2] * wy
            d1 = -J[1, j] + v[2] * wx - v[0] * wz
            d2 = -J[2, j] + v[0] * wy - v[1] * wx
            for a in range(3):
                rows[a, j] = R[0, a] * d0 + R[1, a] * d1 + R[2, a] * d2
            rows[3, j] = nz[0] * wx + nz[1] * wy + nz[2] * wz
        local0 = R[0, 0] * v[0] + R[1, 0] * v[1] + R[2, 0] * v[2]
        local1 = R[0, 1] * v[0] + R[1, 1] * v[1] + R[2, 1] * v[2]
        s = R[0, 2] * v[0] + R[1, 2] * v[1] + R[2, 2] * v[2]
        cosine = -(n[0] * z0 + n[1] * z1 + n[2] * z2)
        res[0], res[1] = local0, local1
        active[:] = False
        active[0] = active[1] = True
        free[:] = 1.0
        for _hold in range(9):
            r = 0
            for a in range(4):
                if active[a]:
                    idx[r] = a
                    r += 1
            for j in range(6):
                e[j] = (q[j] - qbar[j]) * free[j]
            for a in range(r):
                ra = idx[a]
                total = res[ra]
                for j in range(6):
                    total -= rows[ra, j] * e[j]
                rhs[a] = total
                for b in range(r):
                    rb = idx[b]
                    total = 0.0
                    for j in range(6):
                        total += rows[ra, j] * w2[j] * free[j] * rows[rb, j]
                    A[a, b] = total
            if not _solve_in_place(A, rhs, r):
                return q0, False
            size = 0.0
            for j in range(6):
                total = 0.0
                for a in range(r):
                    total += rows[idx[a], j] * rhs[a]
                dq[j] = -e[j] - w2[j] * free[j] * total
                size = max(size, abs(dq[j]))
            if size > MAX_STEP:
                for j in range(6):
                    dq[j] *= MAX_STEP / size
            more = False
            s_next, c_next = s, cosine
            for j in range(6):
                s_next += rows[2, j] * dq[j]
                c_next += rows[3, j] * dq[j]
            if not active[2] and (s_next < s_min or s_next > s_max):
                active[2] = True
                res[2] = s - (s_min + INSIDE if s_next < s_min else s_max - INSIDE)
                more = True
            if not active[3] and c_next < cos_max:
                active[3] = True
                res[3] = cosine - (cos_max + INSIDE)
                more = True
            for j in range(6):
                if free[j] > 0 and not lower[j] <= q[j] + dq[j] <= upper[j]:
                    free[j] = 0.0
                    more = True
            if not more:
                break
        size = 0.0
        for j in range(6):
            size = max(size, abs(dq[j]))
        if size < 1e-4 and local0 * local0 + local1 * local1 < 1e-8:
            off0, off1, off2 = v[0] - s * z0, v[1] - s * z1, v[2] - s * z2
            if not (s_min <= s <= s_max and cosine >= cos_max
                    and math.sqrt(off0 * off0 + off1 * off1 + off2 * off2) <= aim_tol):
                return q0, False
            for j in range(6):  # the last step too: convergence is quadratic, so this is near exact
                q[j] = min(max(q[j] + dq[j], lower[j]), upper[j])
            return q, True
        for j in range(6):
            q[j] = min(max(q[j] + dq[j], lower[j]), upper[j])
    return q0, False


@numba.njit(cache=True)
def _solve_in_place(A, b, r):
    """Solve A[:r, :r] x = b[:r] (symmetric positive semi-definite, r <= 4) into b by Gaussian
    elimination with partial pivoting; False when singular."""
    for col in range(r):
        piv = col
        for row in range(col + 1, r):
            if abs(A[row, col]) > abs(A[piv, col]):
                piv = row
        if abs(A[piv, col]) < 1e-15:
            return False
        if piv != col:
            for k in range(r):
                A[col, k], A[piv, k] = A[piv, k], A[col, k]
            b[col], b[piv] = b[piv], b[col]
        for row in range(col + 1, r):
            f = A[row, col] / A[col, col]
            for k in range(col, r):
                A[row, k] -= f * A[col, k]
            b[row] -= f * b[col]
    for col in range(r - 1, -1, -1):
        total = b[col]
        for k in range(col + 1, r):
            total -= A[col, k] * b[k]
        b[col] = total / A[col, col]
    return True


@numba.njit(cache=True)
def _relax(q, held, active, nbrs, folds, order, centres, normals, w, lower, upper, rot, trans, axes, tool_r, tool_t,
           s_min, s_max, cos_max, aim_tol, sweeps, changed):
    """Sweeps of the field over q (m, 6) in place (base frame centres, normals (m, 3)); marks
    `changed` (m,). Visits, in `order`, SLDs active and not held; a change activates the SLD and
    its neighbours for the next sweep."""
    m, k = nbrs.shape
    kf = folds.shape[1]
    w2 = w * w
    Q = np.empty((k, 6))
    F = np.empty((kf, 6))
    spread = np.empty(k)
    active = active.copy()
    for _ in range(sweeps):
        next_active = np.zeros(m, dtype=np.bool_)
        moved = False
        for oi in range(m):
            i = order[oi]
            if not active[i] or held[i]:
                continue
            qi = q[i].copy()
            r = _gather(q, nbrs[i], qi, lower, upper, Q)
            if r == 0:
                continue
            f = _gather(q, folds[i], qi, lower, upper, F)
            for t in range(r):
                s = 0.0
                for j in range(5):  # joint 6 is the roll: no branch of its own
                    s = max(s, abs(Q[t, j] - qi[j]) / w[j])
                spread[t] = s
            best = qi
            best_e = _energy(qi, Q, r, w, TIE) + _jumps(qi, F, f)
            found = False
            # Proposal 0: the own branch, from qi. Proposal 1: across the seam, from its nearest pose.
            far = -1
            for t in range(r):
                if spread[t] >= BRANCH and (far < 0 or spread[t] < spread[far]):
                    far = t
            for proposal in range(2 if far >= 0 else 1):
                qbar = np.zeros(6)
                count = 0
                for t in range(r):
                    if proposal == 0:
                        inside = spread[t] < BRANCH
                    else:
                        s = 0.0
                        for j in range(5):
                            s = max(s, abs(Q[t, j] - Q[far, j]) / w[j])
                        inside = s < BRANCH
                    if inside:
                        qbar += Q[t]
                        count += 1
                if count == 0:
                    continue
                qbar /= count
                start = qi if proposal == 0 else Q[far].copy()
                x, ok = _project(start, qbar, centres[i], normals[i], w2, lower, upper, rot, trans, axes, tool_r,
                                 tool_t, s_min, s_max, cos_max, aim_tol)
                if not ok:
                    continue
                x = _turned(x, qi, lower, upper)
                e = _energy(x, Q, r, w, TIE) + _jumps(x, F, f)
                if e < best_e - MIN_GAIN:
                    best, best_e, found = x, e, True
            if found:
                q[i] = best
                changed[i] = True
                moved = True
                next_active[i] = True
                for t in range(k):
                    if nbrs[i, t] < m:
                        next_active[nbrs[i, t]] = True
                for t in range(kf):
                    if folds[i, t] < m:
                        next_active[folds[i, t]] = True
        active = next_active
        if not moved:
            break
