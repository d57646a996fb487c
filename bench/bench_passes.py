"""The pass plan's cost in compute: laying, posing and balancing passes, against the SLD-centre plans.

    .venv/bin/python bench/bench_passes.py

On the three demo scenes and both real scans (the bases `scripts/paper_tables.py` uses), one process,
warm: the pipeline runs to its poses and segments once, then, in the same run and on the same
segmentation, the pass waypoints (`pass_plan.pass_waypoints`: layout, poses, speed balancing) and
the SLD-centre plans a τ change waits for (`plan_blasting` with ``optimise=False``: (a), (b), (b')),
each the best of three. Printed: both times, per segment and per 1,000 SLDs, and their ratio.
"""

from __future__ import annotations

import time

from sldseg.app.cli_serve import SCANS, SCENES
from sldseg.core.clouds.cloud import load_cloud
from sldseg.core.params import Params
from sldseg.core.pipeline import Pipeline
from sldseg.core.plans.pass_plan import pass_waypoints
from sldseg.core.plans.plan import PlanParams, plan_blasting
from sldseg.core.robot.model import Robot, base_pose
from sldseg.core.robot.placement import sidecar_base

CLOUDS = [(SCENES / f"{name}.ply", None) for name in ("channel", "corrugated", "ribbed_girder")] + [
    (SCANS / "scanned_panel_with_hole.ply", (-0.2, 0.07, 0.0, 1.5707963267948966)),
    (SCANS / "steel_beams_tls.txt", (-1.2, 18.5, 4.9, 0.0))]


def best_of(n: int, fn) -> float:
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def row(path, base, robot: Robot, plan_params: PlanParams) -> str:
    """One cloud's table row."""
    cloud = load_cloud(path)
    T = sidecar_base(path) if base is None else base_pose(*base)
    pipeline = Pipeline(cloud, robot, T)
    r = pipeline.run(Params(), optimise=False)
    rates = plan_params.rates(r.params.radius, robot.velocity_limit, r.params.dose)
    arm, env = robot.at(T), pipeline.environment

    def passes():
        return pass_waypoints(cloud.points, r.slds.point_labels, r.slds.centres, r.slds.normals, r.poses.q,
                              r.labels, r.params.radius, rates, arm, env)

    def sld_plans():
        return plan_blasting(r.slds.centres, r.slds.normals, r.poses.q, r.labels, r.params, robot.velocity_limit,
                             plan_params, edges=r.edges, optimise=False)

    t_passes, t_plans = best_of(3, passes), best_of(3, sld_plans)
    posed, n_seg, n_way = int(r.poses.ok.sum()), r.n_segments, len(passes()[0])
    return (f"| `{path.stem}` | {posed:,} | {n_seg} | {n_way:,} | {t_passes:.2f} | {t_plans:.2f} "
            f"| {t_passes / t_plans:.1f}x | {1000 * t_passes / max(n_seg, 1):.0f} "
            f"| {1000 * t_passes / max(posed, 1):.2f} |")


def main() -> None:
    print("| cloud | SLDs posed | segments | pass waypoints | passes (s) | SLD plans, no solver (s) | ratio "
          "| passes per segment (ms) | passes per 1,000 SLDs (s) |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    robot, plan_params = Robot.default(), PlanParams()
    for path, base in CLOUDS:
        print(row(path, base, robot, plan_params), flush=True)


if __name__ == "__main__":
    main()
