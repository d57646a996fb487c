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

from collections.abc import Callable

import numpy as np

from sldseg.core.plans.passes import PassParams, foreign_steel, pass_speed, segment_passes
from sldseg.core.plans.plan import PathPoints
from sldseg.core.robot.aims import Aiming, ReachBound
from sldseg.core.robot.environment import Environment
from sldseg.core.robot.placed import PlacedRobot
from sldseg.core.robot.pose_types import SolverParams
from sldseg.core.robot.task import TaskParams


def pass_waypoints(points: np.ndarray, point_labels: np.ndarray, centres: np.ndarray, normals: np.ndarray,
                   q: np.ndarray, labels: np.ndarray, radius: float, spot_speed: float, arm: PlacedRobot,
                   env: Environment, task: TaskParams = TaskParams(), solver: SolverParams = SolverParams(),
                   params: PassParams = PassParams(), progress: Callable[[float], None] | None = None
                   ) -> tuple[PathPoints, list[np.ndarray]]:
    """The posed waypoints of every segment's passes, and each segment's chain through them.

    points: (n, 3) the cloud; point_labels: (n,) SLD of each point (-1: none); centres, normals:
    (m, 3) SLDs; q: (m, 6) their poses (rad); labels: (m,) segments (0..); radius: μ (m); spot_speed:
    the rates' (m/s), which rows the layout's spacing apart keep. Returns the waypoints and, per
    segment with any posed, the (k,) indices into them in blasting order.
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
        got = _pose_chain(passes, q, aiming)
        if got is not None:
            c, n, qq, sld, spacing = got
            speed = pass_speed(spot_speed, layout_spacing, spacing)
            parts.append(PathPoints(c, n, qq, speed, np.full(len(c), s, dtype=np.int64), sld))
            chains.append(offset + np.arange(len(c)))
            offset += len(c)
        if progress is not None:
            progress((s + 1) / n_segments)
    return PathPoints.concatenate(parts), chains


def _pose_chain(passes, sld_q: np.ndarray, aiming: Aiming):
    """Poses along one segment's chain of passes: (centres, normals, q, sld ids, row spacing) of the
    posed waypoints in order, or None if none is."""
    keep, poses, previous = [], [], None
    flat = [(p, k) for p in passes for k in range(len(p.centres))]
    for p, k in flat:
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
