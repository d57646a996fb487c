"""The pass plan's waypoints: `passes` laid over every segment, posed one after another along them.

Poses come from the pose stage's own solver and checks (`aims.Aiming.propagated`: stand-off,
incidence, clearance, the stream's line of sight, joint limits, self-collision), each seeded from
the previous waypoint's pose along the segment's chain of passes, turnarounds included, so the
joints stay continuous and in the configuration the chain starts in; the first waypoint (and any
the previous pose cannot reach) is seeded from its nearest SLD's pose, aimed like it and then
along its very stream. A waypoint none of these poses is left out: past a segment's edge where
the stream would hit other steel, say, so a pass ends where the stream rule and the checks allow;
an SLD no posed waypoint of its segment comes within μ of is blasted on its own
(`plan.off_passes`), so the pass plan leaves no posed SLD out.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from sldseg.core.clouds.cloud import thinned
from sldseg.core.plans.cost import Rates, timed_cost
from sldseg.core.plans.passes import PassParams, foreign_steel, pass_speed, segment_passes
from sldseg.core.plans.plan import PathPoints
from sldseg.core.robot.aims import Aiming, ReachBound
from sldseg.core.robot.environment import Environment
from sldseg.core.robot.placed import PlacedRobot
from sldseg.core.robot.pose_types import SolverParams
from sldseg.core.robot.task import TaskParams

#: Share of `pass_waypoints`' progress that is posing (the rest is the speed balancing).
POSING = 0.8
#: Most registered points `balanced_speeds` replays the dose at (a seeded subset of more).
BALANCE_POINTS = 200_000
#: Largest factor one sweep of `balanced_speeds` changes a waypoint's speed by.
BALANCE_STEP = 1.5
#: `balanced_speeds` brings the median dose near each waypoint to this × the target: 1.15x keeps the
#: spread of a folded surface's dose inside the on-target window 0.9-2x (a median aimed at 1.0 left
#: 7-10 % of the channel and the corrugated sheet under 0.9x, the 20 % quantile at 1.0 5-7 %).
BALANCE_AIM = 1.15
#: ... and never speeds a waypoint up so far that the lowest tenth of the dose near it falls below this.
BALANCE_FLOOR = 0.95


def pass_waypoints(points: np.ndarray, point_labels: np.ndarray, centres: np.ndarray, normals: np.ndarray,
                   q: np.ndarray, labels: np.ndarray, radius: float, rates: Rates, arm: PlacedRobot,
                   env: Environment, task: TaskParams = TaskParams(), solver: SolverParams = SolverParams(),
                   params: PassParams = PassParams(), progress: Callable[[float], None] | None = None
                   ) -> tuple[PathPoints, list[np.ndarray]]:
    """The posed waypoints of every segment's passes, and each segment's chain through them.

    points: (n, 3) the cloud; point_labels: (n,) SLD of each point (-1: none); centres, normals:
    (m, 3) SLDs; q: (m, 6) their poses (rad); labels: (m,) segments (0..); radius: μ (m); rates: the
    plan's (its target dose sets each pass's speed, `passes.pass_speed`). Returns the waypoints and,
    per segment with any posed, the (k,) indices into them in blasting order.
    """
    labels = np.asarray(labels, dtype=np.int64)
    point_labels = np.asarray(point_labels, dtype=np.int64)
    n_segments = int(labels.max(initial=-1)) + 1
    point_segment = np.full(len(point_labels), -1, dtype=np.int64)
    registered = point_labels >= 0
    point_segment[registered] = labels[point_labels[registered]]
    by_segment = np.argsort(point_segment, kind="stable")
    bounds = np.searchsorted(point_segment[by_segment], np.arange(n_segments + 1))
    aiming = Aiming(arm, env, task, solver, ReachBound(arm))
    layout_spacing = params.spacing_per_radius * radius
    foreign = foreign_steel(points, point_labels, normals, layout_spacing / 2)
    parts, chains, offset = [], [], 0
    for s in range(n_segments):
        ids = np.flatnonzero(labels == s)
        if len(ids) == 0:
            continue
        mine = by_segment[bounds[s]:bounds[s + 1]]
        passes = segment_passes(points[mine], centres[ids], normals[ids], ids, radius, params, foreign)
        # Reported pass by pass: a caller cancels by raising from progress, so it is asked often.
        done = None if progress is None else (lambda f, s=s: progress(POSING * (s + f) / n_segments))
        got = _pose_chain(passes, q, aiming, done)
        if got is not None:
            c, n, qq, sld, spacing = got
            speed = pass_speed(rates.target, spacing)
            parts.append(PathPoints(c, n, qq, speed, np.full(len(c), s, dtype=np.int64), sld))
            chains.append(offset + np.arange(len(c)))
            offset += len(c)
        if progress is not None:
            progress(POSING * (s + 1) / n_segments)
    points_out = PathPoints.concatenate(parts)
    if len(points_out) and params.balance_sweeps:
        points_out = balanced_speeds(points_out, chains, points, point_labels, normals, labels, rates,
                                     params.balance_sweeps,
                                     None if progress is None else (lambda f: progress(POSING + (1 - POSING) * f)))
    return points_out, chains


def balanced_speeds(path: PathPoints, chains: list[np.ndarray], points: np.ndarray, point_labels: np.ndarray,
                    sld_normals: np.ndarray, labels: np.ndarray, rates: Rates, sweeps: int,
                    progress: Callable[[float], None] | None = None) -> PathPoints:
    """``path`` with its spot speeds scaled so the dose on each segment's own steel is the target.

    A footprint spreads across folds and onto neighbouring patches, so passes laid for their own
    patch alone put 1.3-1.8x the target on a corrugated sheet's facets (their own share is 1.0-1.1x).
    Each sweep times every chain as one stream-on run by the cost model (`cost.timed_cost`) and
    replays it (`coverage.blast_dose`, σ = μ) over the
    segments' registered points (at most BALANCE_POINTS of them, their SLDs' normals for the facing
    test) and scales each waypoint's speed by the median dose of the points of its segment within μ
    of it over BALANCE_AIM × the target (by at most BALANCE_STEP either way; none near: unchanged),
    since the dose is time per area. The plan's own costing and coverage then judge the result like
    any other plan's. ``progress`` gets the fraction of sweeps done after each.
    """
    from sldseg.core.plans.coverage import blast_dose  # the numba kernels load only when asked
    from sldseg.core.plans.waypoints import Waypoints

    point_labels = np.asarray(point_labels, dtype=np.int64)
    mine = np.flatnonzero(point_labels >= 0)
    mine = mine[labels[point_labels[mine]] >= 0]
    mine = mine[thinned(len(mine), BALANCE_POINTS)]
    if len(mine) == 0:
        return path
    pts, nrm, seg = points[mine], sld_normals[point_labels[mine]], labels[point_labels[mine]]
    order = np.arange(len(path))  # the chains lie one after another in ``path``
    on = np.ones(len(path), dtype=bool)
    on[[c[0] for c in chains]] = False
    radius, target = rates.radius, rates.target
    # (point, waypoint) pairs within μ, over the same segment, grouped by waypoint.
    near = cKDTree(path.centres).query_ball_point(pts, radius)
    pk = np.repeat(np.arange(len(pts)), [len(h) for h in near])
    ph = np.fromiter((h for hits in near for h in hits), dtype=np.int64, count=len(pk))
    same = path.segment[ph] == seg[pk]
    pk, ph = pk[same], ph[same]
    counts = np.bincount(ph, minlength=len(path))
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    speed = path.speed.copy()
    for sweep in range(sweeps):
        t_s, _ = timed_cost(order, on, path.centres, path.q, rates, speed=speed)
        w = Waypoints(q=path.q, t_s=t_s, stream_on=on, run=np.cumsum(~on) - 1, segment=path.segment,
                      sld_id=path.sld_id, centres=path.centres, normals=path.normals)
        ratio = blast_dose(pts, w, radius, rates.first_disc_s, nrm) / target
        r = ratio[pk]
        ranked = r[np.lexsort((r, ph))]  # each waypoint's doses, ascending, waypoint after waypoint
        scale = np.minimum(_group_quantile(ranked, starts, counts, 0.5) / BALANCE_AIM,
                           _group_quantile(ranked, starts, counts, 0.1) / BALANCE_FLOOR)
        speed *= np.where(counts > 0, np.clip(scale, 1.0 / BALANCE_STEP, BALANCE_STEP), 1.0)
        if progress is not None:
            progress((sweep + 1) / sweeps)
    return dataclasses.replace(path, speed=speed)


def _group_quantile(ranked: np.ndarray, starts: np.ndarray, counts: np.ndarray, f: float) -> np.ndarray:
    """(g,) the ``f`` quantile (linear, as numpy's) of each group ``ranked[starts[i]:starts[i] + counts[i]]``
    (each ascending); 1 for an empty group."""
    at = starts + f * np.maximum(counts - 1, 0)
    lo = np.floor(at).astype(np.int64)
    hi = np.minimum(lo + 1, starts + np.maximum(counts - 1, 0))
    if len(ranked) == 0:
        return np.ones(len(counts))
    lo, hi = np.minimum(lo, len(ranked) - 1), np.minimum(hi, len(ranked) - 1)
    value = ranked[lo] + (at - lo) * (ranked[hi] - ranked[lo])
    return np.where(counts > 0, value, 1.0)


def _pose_chain(passes, sld_q: np.ndarray, aiming: Aiming, progress: Callable[[float], None] | None = None):
    """Poses along one segment's chain of passes: (centres, normals, q, sld ids, row spacing) of the
    posed waypoints in order, or None if none is; ``progress`` gets the fraction done after each pass."""
    keep, poses, previous = [], [], None
    flat = [(p, k) for p in passes for k in range(len(p.centres))]
    for j, (p, k) in enumerate(flat):
        if progress is not None and k == 0 and j:
            progress(j / len(flat))
        centre, normal, sld = p.centres[k], p.normals[k], int(p.sld_ids[k])
        pose = None if previous is None else aiming.propagated(previous, centre, normal)
        if pose is None and np.isfinite(sld_q[sld]).all():
            pose = aiming.propagated(sld_q[sld], centre, normal)
            if pose is None:  # the SLD's own stream, which its search found clear
                pose = aiming.propagated(sld_q[sld], centre, normal, aiming.arm.fk(sld_q[sld])[:3, 2])
        if pose is not None:
            keep.append((p, k))
            poses.append(pose)
            previous = pose
    if not keep:
        return None
    return (np.array([p.centres[k] for p, k in keep]), np.array([p.normals[k] for p, k in keep]), np.array(poses),
            np.array([p.sld_ids[k] for p, k in keep], dtype=np.int64), np.array([p.spacing for p, _ in keep]))
