"""Task-specific pose selection: one collision-free nozzle pose per SLD.

For each SLD the nozzle exit must sit on a ray from the SLD centre, at a stand-off in
[standoff_min, standoff_max], the ray at most `max_angle` from the SLD normal, with the
stream (the ray reversed) free of other surface points, the arm within its joint limits,
free of self-collision and at least `clearance` from the environment.

The search is deterministic. Candidate aims are a fixed list (nominal stand-off straight
on first, then tilts about the SLD normal, azimuth 0 tilting towards the robot). Neighbouring
SLDs must get similar poses (one arm configuration), which the joint-space graph of section
3.1.4 relies on: poses grow as regions over the SLDs' proximity graph from the SLD nearest the
robot, each SLD seeded from a solved neighbour's pose and aimed first along its preferred
stream (`consistency.preferred_streams`: the averaged normals, so faces meeting at an edge
lean towards each other), then like that neighbour (`consistency.propagated_aim`);
SLDs no neighbour's aim reaches get the full search (solved neighbour's pose, then a fixed
seed set, over the candidate aims) once growth stops, and start new regions. Full-search
poses take the wrist equivalent nearest their neighbours, and a few sweeps of iterated
conditional modes (`consistency.smooth`) re-pick poses that still jump.

Cheap batched work comes first: a reach bound over all SLDs x candidates, then the stream
test on the KD-tree. Only the survivors reach the per-SLD IK and coal checks.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import IntEnum

import coal
import numba
import numpy as np
import pinocchio as pin
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from sldseg.core.adjacency import adjacency
from sldseg.core.robot.consistency import (
    equivalents,
    nearest_turns,
    neighbour_edges,
    pose_distance,
    preferred_streams,
    propagated_aim,
    smooth,
    smooth_patches,
)
from sldseg.core.robot.environment import Environment
from sldseg.core.robot.ik import IKParams, aim_seed_joint1, solve_aim
from sldseg.core.robot.model import Robot
from sldseg.core.robot.pose_pool import PosePool
from sldseg.core.robot.regions import pose_regions
from sldseg.core.robot.task import TaskParams


class PoseError(ValueError):
    """Inputs to pose selection that cannot be used (shapes, NaN, bad parameters)."""


class Status(IntEnum):
    """Why an SLD has, or has no, pose. Failures report the furthest stage any aim reached."""

    OK = 0
    OUT_OF_REACH = 1
    JOINT_LIMITS = 2
    SELF_COLLISION = 3
    ENVIRONMENT_COLLISION = 4
    STREAM_BLOCKED = 5


STATUS_NAMES: tuple[str, ...] = tuple(s.name.lower() for s in Status)
# Depth of each failure in the check pipeline: a deeper failure is the more telling one.
_DEPTH = {Status.OUT_OF_REACH: 1, Status.STREAM_BLOCKED: 2, Status.JOINT_LIMITS: 3,
          Status.SELF_COLLISION: 4, Status.ENVIRONMENT_COLLISION: 5}
# Plain ints for the per-SLD loops: an Enum member lookup costs a microsecond each in Python 3.11.
_OK = int(Status.OK)
_ENV_DEPTH = _DEPTH[Status.ENVIRONMENT_COLLISION]


@dataclass(frozen=True)
class SolverParams:
    """How hard and in what order the pose search looks."""

    k: int = 1
    """Distinct valid solutions kept per SLD (for later optimisation)."""
    neighbour_seeding: bool = True
    """Seed each SLD from its nearest solved neighbour before the fixed seeds."""
    seed_radius: float = 0.12
    """SLDs closer than this (m) count as neighbours for seeding and solve order."""
    n_fixed_seeds: int = 6
    """Fixed seeds: home plus n - 1 deterministic samples within the joint limits."""
    tilts: tuple[float, ...] = (0.0, 0.5, 0.9)
    """Stream tilts tried, as fractions of TaskParams.max_angle."""
    n_azimuths: int = 6
    """Directions of each non-zero tilt about the SLD normal."""
    max_attempts: int = 40
    """IK solves per SLD before giving up."""
    propagate_aim: bool = True
    """Try first the seeding neighbour's stream, turned into this SLD's cone, from its pose."""
    aim_relax: float = 0.2
    """Fraction of its angle off straight-on that a propagated stream loses per SLD."""
    aim_radius: float = 0.3
    """Normals are averaged over this radius (m) for each SLD's preferred stream, tried first
    (0: not at all). On the corrugated scene 0.3 m cuts the baseline's joint moves over 1 rad
    by a third; at a 90° edge both faces' streams lean 30° towards each other."""
    max_propagations: int = 3
    """Propagated aims (from different solved neighbours) tried per SLD before the full search."""
    smoothing_sweeps: int = 2
    """Sweeps of iterated conditional modes that re-pick poses jumping from their neighbours'."""
    smoothing_propagations: int = 0
    """Poses aimed like disagreeing neighbours added to the candidates per visit (IK each)."""
    patch_passes: int = 3
    """Passes moving whole patches of one wrist class to their wrist equivalent or by whole turns of
    joint 4 or 1 (`consistency.smooth_patches`), before the per-SLD sweeps."""
    jump: float = 1.0
    """A joint move (rad) to a neighbour's pose above which a pose is reconsidered."""
    distinct_tolerance: float = 0.3
    """Two solutions are distinct when some joint differs by more than this (rad)."""
    octree_resolution: float = 0.02
    """Leaf edge (m) of the environment octree."""
    region_slds: int = 5000
    """Components of the seeding graph with more SLDs than this are cut into parts of at most this
    many, solved apart (in parallel with workers > 1) and stitched by smoothing across the cuts. The
    bundled scenes stay whole (at most 1,835 SLDs at the default mu). On the 455k-point sheet of
    bench_poses at mu 20 mm (21,555 SLDs), 5,000 against 2,000: 7.9 s against 9.3 s in one process,
    4.6 s against 6.0 s with 2 workers, 7 % fewer joint jumps between neighbours."""
    ik: IKParams = field(default_factory=lambda: IKParams(max_iterations=30))

    def __post_init__(self) -> None:
        if not isinstance(self.k, (int, np.integer)) or self.k < 1:
            raise PoseError(f"k must be a positive integer, got {self.k!r}")
        if not self.seed_radius > 0:
            raise PoseError(f"seed_radius must be positive, got {self.seed_radius!r}")
        if not isinstance(self.region_slds, (int, np.integer)) or self.region_slds < 1:
            raise PoseError(f"region_slds must be a positive integer, got {self.region_slds!r}")
        if self.n_fixed_seeds < 1 or self.max_attempts < 1 or self.n_azimuths < 1:
            raise PoseError("n_fixed_seeds, max_attempts and n_azimuths must be at least 1")
        if any(not (0.0 <= t <= 1.0) for t in self.tilts) or not self.tilts:
            raise PoseError(f"tilts are fractions of max_angle in [0, 1], got {self.tilts!r}")


@dataclass(frozen=True)
class Poses:
    """Result of pose selection for m SLDs.

    q: (m, 6) rad, NaN rows where no pose exists. status: (m,) int8 `Status` codes.
    solutions: (m, k, 6) rad, up to k distinct valid poses each (NaN-padded), q = solutions[:, 0].
    standoff: (m,) m and angle: (m,) rad of q's stream (NaN where none). order: (m,) the
    order the SLDs were solved in.
    """

    q: np.ndarray
    status: np.ndarray
    solutions: np.ndarray
    standoff: np.ndarray
    angle: np.ndarray
    order: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return self.status == Status.OK

    def take(self, ids: np.ndarray) -> Poses:
        """The poses of SLDs ids (k,), in that order; `order` keeps their relative solve order."""
        ids = np.asarray(ids, dtype=np.int64)
        rank = np.empty(len(self.order), dtype=np.int64)
        rank[self.order] = np.arange(len(self.order))
        return Poses(self.q[ids], self.status[ids], self.solutions[ids], self.standoff[ids], self.angle[ids],
                     np.argsort(rank[ids], kind="stable"))

    def counts(self) -> dict[str, int]:
        """Number of SLDs per status name."""
        return {name: int(np.sum(self.status == code)) for code, name in enumerate(STATUS_NAMES)}


@dataclass(frozen=True)
class Discs:
    """The least `select_poses` takes: centres (m, 3) m and unit normals (m, 3) of SLDs."""

    centres: np.ndarray
    normals: np.ndarray


def select_poses(slds: object, robot: Robot, environment_points: np.ndarray | Environment,
                 task: TaskParams = TaskParams(), solver: SolverParams = SolverParams(),
                 progress: Callable[[float], None] | None = None, workers: int | PosePool = 1) -> Poses:
    """Pick a nozzle pose for every SLD.

    slds: anything with `centres` (m, 3) and `normals` (m, 3) (unit, out of the surface),
    world frame, metres. environment_points: (n, 3) cloud in the world frame, or a prebuilt
    `Environment`. progress, if given, is called now and then with the fraction of SLDs
    done; an exception it raises stops the search (that is how a caller cancels).
    workers: processes to solve the parts (`regions.pose_regions`) in, or a running
    `PosePool` for this robot and environment; the answer is the same for any number. Returns
    `Poses`.
    """
    centres, normals = _check_slds(slds)
    env = environment_points if isinstance(environment_points, Environment) else \
        Environment(environment_points, solver.octree_resolution)
    m = len(centres)
    q_out = np.full((m, solver.k, 6), np.nan)
    status = np.full(m, Status.OUT_OF_REACH, dtype=np.int8)
    if m == 0:
        return Poses(q_out[:, 0], status, q_out, np.zeros(0), np.zeros(0), np.zeros(0, int))
    # 1 mrad inside the cone, so the IK's direction tolerance cannot land outside it.
    preferred = preferred_streams(centres, normals, solver.aim_radius, max(task.max_angle - 1e-3, 0.0)) \
        if solver.aim_radius > 0 else None
    parts, cut = pose_regions(centres, robot.T_world_base[:3, 3], solver.seed_radius, solver.region_slds)

    order = np.empty(m, dtype=np.int64)
    offset = 0

    def store(part: np.ndarray, result: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        nonlocal offset
        q_out[part], status[part] = result[0], result[1]
        order[offset:offset + len(part)] = part[result[2]]
        offset += len(part)

    def args(part: np.ndarray) -> tuple:
        return centres[part], normals[part], None if preferred is None else preferred[part]

    own = isinstance(workers, int) and workers > 1 and len(parts) > 1
    pool = PosePool(robot, env, min(workers, len(parts))) if own else workers
    try:
        if isinstance(pool, PosePool) and len(parts) > 1:
            pool.check(robot, env)
            for part, result in zip(parts, pool.solve([args(p) for p in parts], robot.T_world_base, task, solver,
                                                      progress)):
                store(part, result)
        else:
            for part, report in zip(parts, _part_progress(progress, parts, m)):
                store(part, _solve_region(*args(part), robot, env, task, solver, report))
    finally:
        if own:
            pool.close()
    if cut and solver.neighbour_seeding and solver.propagate_aim and solver.smoothing_sweeps:
        # Stitch: the parts of a cut component were smoothed apart, so smooth again where they meet:
        # the patches holding, and the SLDs of, the band of SLDs with a neighbour in another part.
        aiming = _Aiming(robot, env, task, solver, _ReachBound(robot))
        rank = np.empty(m, dtype=np.int64)
        rank[order] = np.arange(m)
        part_of = np.empty(m, dtype=np.int64)
        for k, part in enumerate(parts):
            part_of[part] = k
        for comp in cut:
            _, nbrs = _solve_order(centres[comp], robot.T_world_base[:3, 3], solver.seed_radius)
            padded = np.r_[part_of[comp], -1]  # nbrs pads with len(comp)
            band = ((padded[nbrs] != padded[:-1, None]) & (nbrs < len(comp))).any(axis=1)
            q, st = q_out[comp], status[comp]
            _smooth(q, st, np.argsort(rank[comp], kind="stable"), nbrs, centres[comp], normals[comp], aiming, band)
            q_out[comp] = q
    standoff, angle = aim_of(robot, q_out[:, 0], centres, normals)
    return Poses(q_out[:, 0].copy(), status, q_out, standoff, angle, order)


def within_reach(centres: np.ndarray, normals: np.ndarray, robot: Robot, task: TaskParams = TaskParams(),
                 solver: SolverParams = SolverParams()) -> np.ndarray:
    """(m,) bool: SLDs (centres, normals (m, 3), world) with some candidate aim inside the arm's reach
    bound at the robot's base; no IK, a necessary condition for a pose (microseconds per SLD)."""
    P, D = _candidate_aims(np.asarray(centres, dtype=np.float64), np.asarray(normals, dtype=np.float64),
                           robot.T_world_base[:3, 3], task, solver)
    R_bw, t_bw = robot.T_base_world[:3, :3], robot.T_base_world[:3, 3]
    return _ReachBound(robot)(P @ R_bw.T + t_bw, D @ R_bw.T).any(axis=1)


def _part_progress(progress: Callable[[float], None] | None, parts: list[np.ndarray], m: int) -> list:
    """One progress callback per part, taking the part's own fraction done and reporting the
    fraction of all m SLDs done."""
    if progress is None:
        return [None] * len(parts)
    sizes = [len(p) for p in parts]
    starts = np.cumsum([0] + sizes)
    return [lambda f, a=a, n=n: progress((a + f * n) / m) for a, n in zip(starts, sizes)]


def _solve_region(centres: np.ndarray, normals: np.ndarray, preferred: np.ndarray | None, robot: Robot,
                  env: Environment, task: TaskParams, solver: SolverParams,
                  progress: Callable[[float], None] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses for one part of the SLDs, solved apart from all others (their seeding graph is cut).

    centres, normals (m, 3); preferred (m, 3) streams or None. Returns q_out (m, k, 6) rad,
    status (m,) int8 and the solve order (m,), all in the part's own indexing.
    """
    m = len(centres)
    k = solver.k
    q_out = np.full((m, k, 6), np.nan)
    status = np.full(m, Status.OUT_OF_REACH, dtype=np.int8)

    # Candidate aims, world frame: nozzle exit P (m, c, 3) and stream direction D (m, c, 3).
    P, D = _candidate_aims(centres, normals, robot.T_world_base[:3, 3], task, solver)
    R_bw, t_bw = robot.T_base_world[:3, :3], robot.T_base_world[:3, 3]
    Pb = P @ R_bw.T + t_bw
    Db = D @ R_bw.T
    reach_bound = _ReachBound(robot)
    reach = reach_bound(Pb, Db)
    # Stream test: batched for the first reachable aim of every SLD now, for the other aims
    # of an SLD only when its earlier aims fail (most SLDs never need them).
    first = np.argmax(reach, axis=1)
    has = reach.any(axis=1)
    first_blocked = np.zeros(m, dtype=bool)
    first_blocked[has] = env.segments_blocked(P[has, first[has]], centres[has], task.stream_radius,
                                              task.stream_ignore_radius)

    def usable_aims(i: int, rest: bool) -> np.ndarray:
        if not rest:
            return np.array([first[i]]) if not first_blocked[i] else np.zeros(0, dtype=int)
        c = np.nonzero(reach[i])[0]
        c = c[c != first[i]]
        return c[~env.segments_blocked(P[i, c], np.repeat(centres[i:i + 1], len(c), 0),
                                       task.stream_radius, task.stream_ignore_radius)]

    bfs, nbrs = _solve_order(centres, robot.T_world_base[:3, 3], solver.seed_radius)
    fixed = _fixed_seeds(robot, solver.n_fixed_seeds)
    unclamped = replace(solver.ik, clamp=False)
    nozzle_hit = _nozzle_prober(robot, env, task, solver.ik)
    aiming = _Aiming(robot, env, task, solver, reach_bound)

    def search(i: int, found0: list[np.ndarray]) -> None:
        """The full search for SLD i: seeds (solved neighbour, fixed) over the candidate aims."""
        seeds: list[np.ndarray | None] = []
        if solver.neighbour_seeding:
            nb = next((j for j in nbrs[i] if j < m and status[j] == _OK), None)
            if nb is not None:
                seeds.append(q_out[nb, 0])
        seeds += [None] * len(fixed)  # fixed seeds, joint 1 re-aimed per candidate
        found = list(found0)
        depth = _DEPTH[Status.STREAM_BLOCKED]
        worst = Status.STREAM_BLOCKED
        attempts = 0
        first_aims = usable_aims(i, rest=False)
        rest_aims: np.ndarray | None = None
        doomed: dict[int, bool] = {}  # aim -> nozzle proven in collision whatever the IK finds
        # Trial order: each seed in turn (the neighbour's first) over every usable aim,
        # the first aim first. The other aims' stream test waits until they are needed.
        stop = False
        for s_idx, seed in enumerate(seeds):
            fixed_idx = s_idx - (len(seeds) - len(fixed))
            for part in (0, 1):
                if part == 1 and rest_aims is None:
                    rest_aims = usable_aims(i, rest=True)
                for c in (first_aims if part == 0 else rest_aims):
                    if attempts >= solver.max_attempts or len(found) >= k:
                        stop = True
                        break
                    attempts += 1
                    if depth == _ENV_DEPTH and nozzle_hit is not None:
                        # The deepest failure is already known, so an attempt at an aim where the
                        # nozzle alone collides can neither succeed nor change the reason: skip its IK.
                        if c not in doomed:
                            doomed[c] = nozzle_hit(P[i, c], D[i, c])
                        if doomed[c]:
                            continue
                    q0 = seed if seed is not None else aim_seed_joint1(robot, fixed[fixed_idx], Pb[i, c])
                    q, conv, _ = solve_aim(robot, Pb[i, c], Db[i, c], q0, solver.ik)
                    fail = _check(robot, q, conv and _aim_ok(robot, q, centres[i], normals[i], task),
                                  env, task, only_success=depth == _ENV_DEPTH)
                    if isinstance(fail, Status):
                        if _DEPTH[fail] > depth:
                            depth, worst = _DEPTH[fail], fail
                        continue
                    if all(np.abs(fail - f).max() > solver.distinct_tolerance for f in found):
                        found.append(fail)
                    if k == 1:
                        stop = True
                        break
                if stop:
                    break
            if stop:
                break
        cands = np.concatenate([first_aims, rest_aims if rest_aims is not None else np.zeros(0, int)])
        if not found and len(cands) == 0 and first_blocked[i]:
            status[i] = Status.STREAM_BLOCKED
            return
        if found:
            status[i] = Status.OK
            q_out[i, :len(found)] = found
            if solver.neighbour_seeding and not found0:
                solved = [j for j in nbrs[i] if j < m and status[j] == _OK and j != i]
                if solved:
                    q_out[i, 0] = _nearest_equivalent(robot, q_out[i, 0], q_out[solved, 0], env, task)
            return
        if depth < _DEPTH[Status.JOINT_LIMITS]:
            # Nothing converged within the limits: unclamped solves from the fixed seeds tell
            # "beyond the joint limits" apart from "beyond the arm's reach", and one that
            # lands within the limits after whole turns is a pose the clamped search missed.
            c = cands[0] if len(cands) else first[i]
            for seed in fixed:
                q0 = aim_seed_joint1(robot, seed, Pb[i, c])
                q, conv, _ = solve_aim(robot, Pb[i, c], Db[i, c], q0, unclamped)
                if not conv:
                    continue
                fail = _check(robot, q, _aim_ok(robot, q, centres[i], normals[i], task), env, task)
                if not isinstance(fail, Status):
                    if len(cands):  # an aim whose stream was tested free
                        found.append(fail)
                        break
                    continue
                if _DEPTH[fail] > depth:
                    depth, worst = _DEPTH[fail], fail
            if found:
                status[i] = Status.OK
                q_out[i, 0] = found[0]
                return
        status[i] = worst if depth > _DEPTH[Status.STREAM_BLOCKED] else Status.OUT_OF_REACH

    def propagate(i: int) -> np.ndarray | None:
        """A pose for SLD i aimed like one of its solved neighbours' not yet tried, or None."""
        for j in nbrs[i]:
            if tries[i] >= solver.max_propagations:
                break
            if j < m and status[j] == _OK and j not in tried[i]:
                tried[i].add(j)
                tries[i] += 1
                if preferred is not None:
                    q = aiming.propagated(q_out[j, 0], centres[i], normals[i], preferred[i])
                    if q is not None:
                        return q
                q = aiming.propagated(q_out[j, 0], centres[i], normals[i])
                if q is not None:
                    return q
        return None

    # Region growing: poses spread from solved SLDs to their neighbours by propagated aims
    # only, so one arm configuration covers all it can reach; an SLD none reaches waits
    # until the growth stops, then gets the full search (and starts a new region).
    propagating = solver.neighbour_seeding and solver.propagate_aim
    done = np.zeros(m, dtype=bool)
    tries = np.zeros(m, dtype=np.int64)
    tried: list[set[int]] = [set() for _ in range(m)]
    order = np.empty(m, dtype=np.int64)
    n_done = 0
    queue: deque[int] = deque()
    pointer = 0

    def finish(i: int) -> None:
        nonlocal n_done
        done[i] = True
        order[n_done] = i
        n_done += 1
        if progress is not None and n_done % 64 == 0:
            progress(n_done / m)
        if status[i] == _OK:
            queue.extend(j for j in nbrs[i] if j < m and not done[j])

    while n_done < m:
        while propagating and queue:
            i = queue.popleft()
            if done[i] or not has[i]:
                continue
            q = propagate(i)
            if q is not None:
                status[i] = Status.OK
                q_out[i, 0] = q
                if k > 1:
                    search(i, [q])
                finish(i)
        while pointer < m and done[bfs[pointer]]:
            pointer += 1
        if pointer == m:
            break
        i = bfs[pointer]
        if has[i]:  # else OUT_OF_REACH
            search(i, [])
        finish(i)

    if propagating and solver.smoothing_sweeps:
        _smooth(q_out, status, order, nbrs, centres, normals, aiming)
    return q_out, status, order


def _smooth(q_out: np.ndarray, status: np.ndarray, order: np.ndarray, nbrs: np.ndarray, centres: np.ndarray,
            normals: np.ndarray, aiming: _Aiming, only: np.ndarray | None = None) -> None:
    """Re-pick poses q_out[:, 0] (m, 6) in place that jump from their neighbours' (nbrs (m, r), padded
    with m): whole patches first (`consistency.smooth_patches`), then per SLD in `order`
    (`consistency.smooth`); with `only` (m,) bool, just the patches holding and the SLDs that are True."""
    robot, env, task, solver = aiming.robot, aiming.env, aiming.task, aiming.solver
    m = len(q_out)

    def candidates(i: int) -> tuple[np.ndarray, np.ndarray]:
        out, flips = [], []
        sources = [q_out[i, 0]]
        # Poses aimed like the neighbours this one disagrees with, nearest first.
        for j in nbrs[i]:
            if len(sources) > solver.smoothing_propagations:
                break
            if j < m and status[j] == _OK and np.abs(q_out[j, 0] - q_out[i, 0]).max() > solver.jump:
                q = aiming.propagated(q_out[j, 0], centres[i], normals[i])
                if q is not None:
                    sources.append(q)
        for q in sources:
            eq, flipped = equivalents(q, robot.lower, robot.upper)
            out.append(eq)
            flips.append(~flipped)
        return np.concatenate(out), np.concatenate(flips)

    def valid(i: int, q: np.ndarray) -> bool:
        return not (robot.self_collision(q) or robot.environment_collision(q, env, task.clearance))

    def valid_many(ids: np.ndarray, qs: np.ndarray) -> np.ndarray:
        return np.array([_aim_ok(robot, x, centres[i], normals[i], task) and valid(i, x) for i, x in zip(ids, qs)],
                        dtype=bool)

    q0 = q_out[:, 0].copy()
    edges = neighbour_edges(nbrs, status == _OK)
    smooth_patches(q0, edges, robot.lower, robot.upper, valid_many, solver.jump, solver.patch_passes, only)
    smooth(q0, order if only is None else order[only[order]], nbrs, candidates, valid, solver.smoothing_sweeps,
           solver.jump)
    q_out[:, 0] = q0


def aim_of(robot: Robot, q: np.ndarray, centres: np.ndarray, normals: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Stand-off (m,) m along the stream and angle (m,) rad to the inverse normal, by FK of q (m, 6)."""
    T = robot.fk_many(q)
    p, z = T[:, :3, 3], T[:, :3, 2]
    standoff = np.einsum("ij,ij->i", centres - p, z)
    angle = np.arccos(np.clip(np.einsum("ij,ij->i", -normals, z), -1.0, 1.0))
    return standoff, angle


def _aim_ok(robot: Robot, q: np.ndarray, centre: np.ndarray, normal: np.ndarray,
            task: TaskParams) -> bool:
    """Whether q's stream meets the task (stand-off, angle, aim), by FK: guards the solver."""
    T = robot.fk(q)
    p, z = T[:3, 3], T[:3, 2]
    v = centre - p
    s = v @ z
    return (task.standoff_min <= s <= task.standoff_max
            and -normal @ z >= math.cos(task.max_angle)
            and np.linalg.norm(v - s * z) <= task.aim_tolerance)


@dataclass(frozen=True)
class _Aiming:
    """What a propagated aim needs, taken once per `select_poses` call."""

    robot: Robot
    env: Environment
    task: TaskParams
    solver: SolverParams
    reach: _ReachBound
    R_bw: np.ndarray = field(init=False)
    t_bw: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        T = self.robot.T_base_world
        object.__setattr__(self, "R_bw", T[:3, :3].copy())
        object.__setattr__(self, "t_bw", T[:3, 3].copy())

    def propagated(self, q_nb: np.ndarray, centre: np.ndarray, normal: np.ndarray,
                   stream: np.ndarray | None = None) -> np.ndarray | None:
        """A valid pose (6,) for the SLD aimed like the neighbour's pose q_nb (6,) (its stand-off, and
        its stream unless `stream` (3,) is given), seeded from q_nb, or None."""
        robot, task, env = self.robot, self.task, self.env
        T = robot.fk(q_nb)
        inset = min(1e-3, (task.standoff_max - task.standoff_min) / 4)
        s = float(np.clip((centre - T[:3, 3]) @ T[:3, 2], task.standoff_min + inset, task.standoff_max - inset))
        # 1 mrad inside the cone, so the IK's direction tolerance cannot land outside it.
        if stream is None:
            P, D = propagated_aim(T[:3, 2], s, centre, normal, max(task.max_angle - 1e-3, 0.0),
                                  self.solver.aim_relax)
        else:
            P, D = centre - s * stream, stream
        Pb, Db = self.R_bw @ P + self.t_bw, self.R_bw @ D
        if not self.reach.one(Pb, Db):
            return None
        if env.segment_blocked(P, centre, task.stream_radius, task.stream_ignore_radius):
            return None
        q, conv, _ = solve_aim(robot, Pb, Db, q_nb, self.solver.ik)
        fail = _check(robot, q, conv and _aim_ok(robot, q, centre, normal, task), env, task, only_success=True)
        return None if isinstance(fail, Status) else nearest_turns(fail, q_nb, robot.lower, robot.upper)


def _nozzle_prober(robot: Robot, env: Environment, task: TaskParams, ik: IKParams
                   ) -> Callable[[np.ndarray, np.ndarray], bool] | None:
    """A test, before any IK, that an aim (nozzle exit P (3,), stream D (3,), world) is doomed to an
    environment collision, or None when it cannot be had.

    The nozzle's collision shapes that are cylinders, capsules or spheres on the tool frame's
    stream axis look the same at every roll about the stream, so where they sit is fixed by the
    aim alone. A converged IK pose puts the tool within the position tolerance and its axis within
    the direction tolerance of the aim, which moves no point of those shapes by more than
    `pos_tol + dir_tol * extent`. So if they come within clearance - 2 * that - 0.1 mm of the
    environment at the ideal aim, every converged pose at that aim fails `environment_collision`
    (which only asks whether some link is within the clearance): conservative, no false "doomed".
    """
    if env.empty or not task.clearance > 0:
        return None
    model, data = robot.model, robot.data
    frame = model.frames[robot.tool_frame_id]
    pin.forwardKinematics(model, data, robot.home)
    M_tool = pin.updateFramePlacement(model, data, robot.tool_frame_id)
    pin.updateGeometryPlacements(model, data, robot.geom_model, robot.geom_data, robot.home)
    shapes: list[tuple[object, np.ndarray, np.ndarray]] = []
    extent = 0.0
    for i in robot.moving_geoms:
        obj = robot.geom_model.geometryObjects[i]
        g = obj.geometry
        if obj.parentJoint != frame.parentJoint or not isinstance(g, (coal.Cylinder, coal.Capsule, coal.Sphere)):
            continue
        M = M_tool.actInv(robot.geom_data.oMg[i])  # shape placement in the tool frame
        R, t = np.array(M.rotation), np.array(M.translation)
        if abs(t[0]) > 1e-9 or abs(t[1]) > 1e-9:
            continue
        if isinstance(g, coal.Sphere):
            reach = abs(t[2]) + g.radius
        else:
            if abs(abs(R[2, 2]) - 1.0) > 1e-12:
                continue
            reach = abs(t[2]) + math.hypot(g.radius, g.halfLength) + (g.radius if isinstance(g, coal.Capsule) else 0.0)
        extent = max(extent, reach)
        shapes.append((g, None if np.array_equal(R, np.eye(3)) else R, float(t[2])))
    margin = task.clearance - 2.0 * (ik.position_tolerance + ik.direction_tolerance * extent) - 1e-4
    if not shapes or margin <= 0:
        return None
    shapes.sort(key=lambda s: abs(s[2]))  # nearest the exit (and the surface) first: fails fastest
    req = coal.CollisionRequest()
    req.security_margin = float(margin)
    req.num_max_contacts = 1
    res = coal.CollisionResult()

    def hit(P: np.ndarray, D: np.ndarray) -> bool:
        zx, zy, zz = float(D[0]), float(D[1]), float(D[2])
        x = (zy, -zx, 0.0) if abs(zz) < 0.9 else (0.0, zz, -zy)  # z x e_z, or z x e_x near vertical
        n = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
        x0, x1, x2 = x[0] / n, x[1] / n, x[2] / n
        # Any roll about z: the shapes do not see it.
        R_wt = np.array([[x0, zy * x2 - zz * x1, zx],
                         [x1, zz * x0 - zx * x2, zy],
                         [x2, zx * x1 - zy * x0, zz]])
        for g, R, tz in shapes:  # shape placed at R_wt R, P + tz D (it sits on the stream axis)
            res.clear()
            M = coal.Transform3s(R_wt if R is None else R_wt @ R, P + tz * D)
            if coal.collide(g, M, env.octree, env.identity, req, res):
                return True
        return False

    return hit


def _nearest_equivalent(robot: Robot, q: np.ndarray, ref: np.ndarray, env: Environment,
                        task: TaskParams) -> np.ndarray:
    """Of q's (6,) equivalents (same stream axis), the collision-free one nearest ref (r, 6)."""
    eq, flipped = equivalents(q, robot.lower, robot.upper)
    cost = pose_distance(eq, ref)
    for e in np.argsort(cost, kind="stable"):
        if not flipped[e] or not (robot.self_collision(eq[e])
                                  or robot.environment_collision(eq[e], env, task.clearance)):
            return eq[e]
    return q


def _check(robot: Robot, q: np.ndarray, converged: bool, env: Environment,
           task: TaskParams, only_success: bool = False) -> Status | np.ndarray:
    """The failing stage of an IK result, or the result wrapped into the joint limits.

    only_success: the caller needs no failure reason (it has the deepest one already, or
    keeps none), so the environment, which fails most, is checked before the self-collision.
    """
    if not converged:
        return Status.OUT_OF_REACH
    qw = robot.into_limits(q)
    if qw is None:
        return Status.JOINT_LIMITS
    if only_success and robot.environment_collision(qw, env, task.clearance):
        return Status.ENVIRONMENT_COLLISION
    if robot.self_collision(qw):
        return Status.SELF_COLLISION
    if not only_success and robot.environment_collision(qw, env, task.clearance):
        return Status.ENVIRONMENT_COLLISION
    return qw


def _check_slds(slds: object) -> tuple[np.ndarray, np.ndarray]:
    try:
        c = np.asarray(slds.centres, dtype=np.float64)
        n = np.asarray(slds.normals, dtype=np.float64)
    except AttributeError:
        raise PoseError(f"slds must have `centres` and `normals` arrays, got {type(slds).__name__}") from None
    if c.ndim != 2 or c.shape[1] != 3 or n.shape != c.shape:
        raise PoseError(f"SLD centres and normals must both be (m, 3), got {c.shape} and {n.shape}")
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(n))):
        raise PoseError("SLD centres or normals contain NaN or inf")
    norm = np.linalg.norm(n, axis=1)
    if np.any(norm < 1e-9):
        raise PoseError("some SLD normals have zero length")
    return c, n / norm[:, None]


def _candidate_aims(centres: np.ndarray, normals: np.ndarray, base_pos: np.ndarray,
                    task: TaskParams, solver: SolverParams) -> tuple[np.ndarray, np.ndarray]:
    """Nozzle exits P (m, c, 3) and stream directions D (m, c, 3), world frame, in trial order."""
    spec: list[tuple[float, float, float]] = [(task.standoff_nominal, 0.0, 0.0)]
    az = [2 * math.pi * j / solver.n_azimuths for j in range(solver.n_azimuths)]
    nonzero = [t * task.max_angle for t in solver.tilts if t > 0]
    # Range ends pulled in by 1 mm so IK's 0.1 mm tolerance cannot land outside the range.
    inset = min(1e-3, (task.standoff_max - task.standoff_min) / 4)
    others = sorted({task.standoff_min + inset, task.standoff_max - inset} - {task.standoff_nominal})
    if nonzero:
        spec += [(task.standoff_nominal, nonzero[0], a) for a in az]
    spec += [(s, 0.0, 0.0) for s in others]
    for t in nonzero[1:]:
        spec += [(task.standoff_nominal, t, a) for a in az]
        spec += [(s, t, a) for s in others for a in az]
    s, t, a = (np.array(v) for v in zip(*spec))
    # In-plane reference: towards the robot base, so azimuth 0 tilts the nozzle back to the robot.
    u = base_pos - centres
    u -= np.einsum("ij,ij->i", u, normals)[:, None] * normals
    bad = np.linalg.norm(u, axis=1) < 1e-9
    if bad.any():
        helper = np.where(np.abs(normals[bad, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
        u[bad] = np.cross(normals[bad], helper)
    u /= np.linalg.norm(u, axis=1)[:, None]
    v = np.cross(normals, u)
    out_dir = (np.cos(t)[None, :, None] * normals[:, None, :]
               + (np.sin(t) * np.cos(a))[None, :, None] * u[:, None, :]
               + (np.sin(t) * np.sin(a))[None, :, None] * v[:, None, :])
    P = centres[:, None, :] + s[None, :, None] * out_dir
    return P, -out_dir


class _ReachBound:
    """Necessary reach condition for base-frame nozzle exits and stream directions.

    The last joint's origin lies on a circle about the stream axis fixed by the tool
    geometry; it must be within the summed link lengths of the shoulder circle that joint
    2's origin sweeps about joint 1. Always True for non-serial trees. The robot's constants
    are taken once, at construction.
    """

    def __init__(self, robot: Robot) -> None:
        model, data = robot.model, robot.data
        self.serial = all(model.parents[j] == j - 1 for j in range(1, 7))
        pin.forwardKinematics(model, data, robot.home)
        M_tool = pin.updateFramePlacement(model, data, robot.tool_frame_id)
        w = M_tool.actInv(data.oMi[6].translation)  # last joint origin in the tool frame
        self.w_z, self.w_r = float(w[2]), math.hypot(w[0], w[1])
        self.arm = float(sum(np.linalg.norm(model.jointPlacements[j].translation) for j in range(3, 7)))
        o1 = data.oMi[1]
        self.axis = o1.rotation @ robot.joint_axes[0]
        o2 = data.oMi[2].translation - o1.translation
        h2 = o2 @ self.axis
        self.rho2 = float(np.linalg.norm(o2 - h2 * self.axis))
        self.centre = o1.translation + h2 * self.axis

    def __call__(self, Pb: np.ndarray, Db: np.ndarray) -> np.ndarray:
        """(m, c) bool for Pb, Db (m, c, 3)."""
        if not self.serial:
            return np.ones(Pb.shape[:2], dtype=bool)
        x = Pb + self.w_z * Db - self.centre
        h = x @ self.axis
        rho = np.linalg.norm(x - h[..., None] * self.axis, axis=-1)
        return np.sqrt(h ** 2 + (rho - self.rho2) ** 2) - self.w_r <= self.arm + 1e-3

    def one(self, Pb: np.ndarray, Db: np.ndarray) -> bool:
        """The same test for one aim, Pb and Db (3,)."""
        if not self.serial:
            return True
        x = Pb + self.w_z * Db - self.centre
        h = float(x @ self.axis)
        r = x - h * self.axis
        rho = math.sqrt(r @ r)
        return math.sqrt(h * h + (rho - self.rho2) ** 2) - self.w_r <= self.arm + 1e-3


def _solve_order(centres: np.ndarray, base_pos: np.ndarray, radius: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Breadth-first order over the radius graph, components by distance of their root to the base.

    Also returns each SLD's up to 8 nearest neighbours within `radius` (m, 8), nearest
    first, padded with m.
    """
    tree = cKDTree(centres)
    pairs = tree.query_pairs(radius, output_type="ndarray")
    m = len(centres)
    g = adjacency(m, pairs[:, 0], pairs[:, 1])
    n_comp, labels = connected_components(g, directed=False)
    d_base = np.linalg.norm(centres - base_pos, axis=1)
    # Each component's root is its SLD nearest the base (lowest index on ties); components
    # are taken in order of their roots' distance. One pass, however many components.
    by_comp = np.lexsort((np.arange(m), d_base, labels))
    roots = by_comp[np.r_[True, labels[by_comp][1:] != labels[by_comp][:-1]]]
    roots = roots[np.lexsort((roots, d_base[roots]))]
    order = _bfs_forest(g.indptr, g.indices, roots)
    _, nbrs = tree.query(centres, k=min(9, m), distance_upper_bound=radius)
    nbrs = np.asarray(nbrs).reshape(m, -1)[:, 1:]  # drop self; m marks "no neighbour"
    return order, nbrs


@numba.njit(cache=True)
def _bfs_forest(indptr, indices, roots):
    """Breadth-first order of a CSR graph from each root in turn (as scipy's
    breadth_first_order, neighbours in stored order), skipping nodes already visited."""
    m = indptr.shape[0] - 1
    seen = np.zeros(m, dtype=np.bool_)
    order = np.empty(m, dtype=np.int64)
    tail = 0
    for r in roots:
        if seen[r]:
            continue
        seen[r] = True
        head = tail
        order[tail] = r
        tail += 1
        while head < tail:
            p = order[head]
            head += 1
            for e in range(indptr[p], indptr[p + 1]):
                c = indices[e]
                if not seen[c]:
                    seen[c] = True
                    order[tail] = c
                    tail += 1
    return order[:tail]


def _fixed_seeds(robot: Robot, n: int) -> list[np.ndarray]:
    """Home plus n - 1 samples within the limits (clipped to +-pi), from a fixed RNG seed."""
    rng = np.random.default_rng(12345)
    lo, up = np.maximum(robot.lower, -math.pi), np.minimum(robot.upper, math.pi)
    return [robot.home.copy()] + [rng.uniform(lo, up) for _ in range(n - 1)]
