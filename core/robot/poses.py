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

Last, `pose_field` re-poses each surface on one arm branch, its poses relaxed towards their
neighbours' within the joint thresholds τq (`SolverParams.field_sweeps`; 0 leaves the search's).

Cheap batched work comes first: a reach bound over all SLDs x candidates, then the stream
test on the KD-tree. Only the survivors reach the per-SLD IK and coal checks.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sldseg.core.robot.aims import Aiming, ReachBound, candidate_aims, solve_order
from sldseg.core.robot.consistency import preferred_streams
from sldseg.core.robot.environment import Environment
from sldseg.core.robot.model import Robot
from sldseg.core.robot.placed import PlacedRobot
from sldseg.core.robot.pose_field import pose_field
from sldseg.core.robot.pose_pool import PosePool
from sldseg.core.robot.pose_types import STATUS_NAMES, Discs, PoseError, Poses, SolverParams, Status
from sldseg.core.robot.region_search import smooth_poses, solve_region
from sldseg.core.robot.regions import pose_regions
from sldseg.core.robot.task import TaskParams

#: The share of `select_poses`'s progress that the search takes; the pose field takes the rest.
SEARCH_SHARE = 0.5

__all__ = ["STATUS_NAMES", "Discs", "PoseError", "Poses", "SolverParams", "Status", "aim_of", "select_poses",
           "within_reach"]


def select_poses(slds: object, robot: Robot, T_world_base: np.ndarray, environment_points: np.ndarray | Environment,
                 task: TaskParams = TaskParams(), solver: SolverParams = SolverParams(),
                 progress: Callable[[float], None] | None = None, workers: int | PosePool = 1) -> Poses:
    """Pick a nozzle pose for every SLD.

    slds: anything with `centres` (m, 3) and `normals` (m, 3) (unit, out of the surface),
    world frame, metres. robot: the description; T_world_base (4, 4): where its base stands.
    environment_points: (n, 3) cloud in the world frame, or a prebuilt `Environment`. progress, if
    given, is called now and then with the fraction of SLDs done; an exception it raises stops the
    search (that is how a caller cancels).
    workers: processes to solve the parts (`regions.pose_regions`) in, or a running
    `PosePool` for this robot and environment; the answer is the same for any number. Returns
    `Poses`.
    """
    centres, normals = _check_slds(slds)
    field_progress = None
    if progress is not None and solver.field_sweeps:  # the search, then the field: about half each
        whole = progress
        progress = lambda f: whole(SEARCH_SHARE * f)  # noqa: E731
        field_progress = lambda f: whole(SEARCH_SHARE + (1.0 - SEARCH_SHARE) * f)  # noqa: E731
    arm = robot.at(T_world_base)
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
    parts, cut = pose_regions(centres, arm.T_world_base[:3, 3], solver.seed_radius, solver.region_slds)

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
            for part, result in zip(parts, pool.solve([args(p) for p in parts], arm.T_world_base, task, solver,
                                                      progress)):
                store(part, result)
        else:
            for part, report in zip(parts, _part_progress(progress, parts, m)):
                store(part, solve_region(*args(part), arm, env, task, solver, report))
    finally:
        if own:
            pool.close()
    if cut and solver.neighbour_seeding and solver.propagate_aim and solver.smoothing_sweeps:
        # Stitch: the parts of a cut component were smoothed apart, so smooth again where they meet:
        # the patches holding, and the SLDs of, the band of SLDs with a neighbour in another part.
        aiming = Aiming(arm, env, task, solver, ReachBound(arm))
        rank = np.empty(m, dtype=np.int64)
        rank[order] = np.arange(m)
        part_of = np.empty(m, dtype=np.int64)
        for k, part in enumerate(parts):
            part_of[part] = k
        for comp in cut:
            _, nbrs = solve_order(centres[comp], arm.T_world_base[:3, 3], solver.seed_radius)
            padded = np.r_[part_of[comp], -1]  # nbrs pads with len(comp)
            band = ((padded[nbrs] != padded[:-1, None]) & (nbrs < len(comp))).any(axis=1)
            q, st = q_out[comp], status[comp]
            smooth_poses(q, st, np.argsort(rank[comp], kind="stable"), nbrs, centres[comp], normals[comp], aiming, band)
            q_out[comp] = q
    if solver.field_sweeps:
        q_out[:, 0] = pose_field(centres, normals, q_out[:, 0], status == Status.OK, order, arm, env, task, solver,
                                 field_progress)
    standoff, angle = aim_of(arm, q_out[:, 0], centres, normals)
    return Poses(q_out[:, 0].copy(), status, q_out, standoff, angle, order)


def within_reach(centres: np.ndarray, normals: np.ndarray, robot: Robot, T_world_base: np.ndarray,
                 task: TaskParams = TaskParams(), solver: SolverParams = SolverParams()) -> np.ndarray:
    """(m,) bool: SLDs (centres, normals (m, 3), world) with some candidate aim inside the arm's reach
    bound at the base T_world_base (4, 4); no IK, a necessary condition for a pose (microseconds per SLD)."""
    arm = robot.at(T_world_base)
    P, D = candidate_aims(np.asarray(centres, dtype=np.float64), np.asarray(normals, dtype=np.float64),
                           arm.T_world_base[:3, 3], task, solver)
    R_bw, t_bw = arm.T_base_world[:3, :3], arm.T_base_world[:3, 3]
    return ReachBound(arm)(P @ R_bw.T + t_bw, D @ R_bw.T).any(axis=1)


def _part_progress(progress: Callable[[float], None] | None, parts: list[np.ndarray], m: int) -> list:
    """One progress callback per part, taking the part's own fraction done and reporting the
    fraction of all m SLDs done."""
    if progress is None:
        return [None] * len(parts)
    sizes = [len(p) for p in parts]
    starts = np.cumsum([0] + sizes)
    return [lambda f, a=a, n=n: progress((a + f * n) / m) for a, n in zip(starts, sizes)]


def aim_of(arm: PlacedRobot, q: np.ndarray, centres: np.ndarray, normals: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Stand-off (m,) m along the stream and angle (m,) rad to the inverse normal, by FK of q (m, 6)."""
    T = arm.fk_many(q)
    p, z = T[:, :3, 3], T[:, :3, 2]
    standoff = np.einsum("ij,ij->i", centres - p, z)
    angle = np.arccos(np.clip(np.einsum("ij,ij->i", -normals, z), -1.0, 1.0))
    return standoff, angle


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
