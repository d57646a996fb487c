"""The README's pose-field table: the search's poses against the pose field's, on the three demo scenes
and both real scans, by the issue's measures.

    .venv/bin/python scripts/pose_field_table.py

Each cloud is posed as `scripts/paper_tables.py` poses it (Table 1, default task, the same bases),
once with the search alone (`SolverParams(field_sweeps=0)`) and once as the product does (the
search, then `core/robot/pose_field.py`). "Same face": neighbour pairs within 2.5μ whose normals are
within 10°; "beyond τq": some joint differs by more than Table 1's threshold; "over 1 rad": some
joint moves by more than 1 rad. The baseline (a) is planned at the plan stage from each pose set.
Pose seconds: one process, warm (a first run compiles the kernels). Prints Markdown.
"""

from __future__ import annotations

import math

import numpy as np
from pass_table import CLOUDS, robot_base  # the same clouds and bases (run from scripts/, like every script)
from scipy.spatial import cKDTree

from sldseg.core.clouds.cloud import load_cloud
from sldseg.core.params import Params
from sldseg.core.pipeline import Pipeline
from sldseg.core.robot.model import Robot
from sldseg.core.robot.pose_types import SolverParams


def same_face(centres: np.ndarray, normals: np.ndarray, q: np.ndarray, ok: np.ndarray, params: Params
              ) -> tuple[int, float, int]:
    """(pairs, share beyond τq, pairs over 1 rad) of posed same-face neighbour pairs."""
    pairs = cKDTree(centres).query_pairs(2.5 * params.radius, output_type="ndarray")
    pairs = pairs[ok[pairs[:, 0]] & ok[pairs[:, 1]]]
    cosine = np.einsum("ij,ij->i", normals[pairs[:, 0]], normals[pairs[:, 1]])
    pairs = pairs[cosine > math.cos(math.radians(10.0))]
    d = np.abs(q[pairs[:, 0]] - q[pairs[:, 1]])
    return len(pairs), float((d > np.asarray(params.tau_q)).any(axis=1).mean()), int((d.max(axis=1) > 1.0).sum())


def rows(path, base) -> list[str]:
    cloud = load_cloud(path)
    T = robot_base(path, base)
    params = Params()
    out = []
    for title, solver in (("search", SolverParams(field_sweeps=0)), ("search + field", SolverParams())):
        warm = Pipeline(cloud, Robot.default(), T, solver=solver)
        warm.run(params, optimise=False)  # kernels compiled, the collision model built
        r = Pipeline(cloud, Robot.default(), T, solver=solver, environment=warm.environment).run(
            params, optimise=False)
        n, share, jumps = same_face(r.slds.centres, r.slds.normals, r.poses.q, r.poses.ok, params)
        c = r.plan.schedules["boustrophedon"].cost
        out.append(f"| `{path.stem}` | {title} | {int(r.poses.ok.sum()):,} / {len(r.poses.ok):,} "
                   f"| {r.seconds['poses']:.2f} | {n:,} | {100 * share:.1f} % | {jumps} "
                   f"| {c.configuration_changes} | {c.halts} | {c.cycle_time_s / 60:.1f} |")
    return out


def main() -> None:
    print("| cloud | poses | posed | pose seconds | same-face pairs | beyond τq | over 1 rad "
          "| (a) steps over 1 rad | (a) halts | (a) cycle (min) |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for path, base in CLOUDS:
        print("\n".join(rows(path, base)), flush=True)


if __name__ == "__main__":
    main()
