"""The README's solver-budget table: the optimised segment plan (c) against its control (d) at 1, 10
and 30 s budgets, on the three demo scenes and both real scans, by the one cost model.

    .venv/bin/python scripts/budget_table.py [--budgets 1 10 30]

Each cloud is posed and segmented once (Table 1, the bases `scripts/paper_tables.py` uses); then, on
that segmentation, the plans are made at each budget. (d) is given the wall time (c) measured, so
both get one compute budget; both walls are printed as measured (one process, 2 cores). The plans
are costed at the plan stage (before they are made runnable). Prints Markdown.
"""

from __future__ import annotations

import argparse

from pass_table import CLOUDS, robot_base  # the same clouds and bases (run from scripts/, like every script)

from sldseg.core.clouds.cloud import load_cloud
from sldseg.core.params import Params
from sldseg.core.pipeline import Pipeline, stream_cuts
from sldseg.core.plans.plan import PlanParams, plan_blasting
from sldseg.core.robot.model import Robot


def rows(path, base, budgets: list[float], robot: Robot) -> list[str]:
    cloud = load_cloud(path)
    T = robot_base(path, base)
    r = Pipeline(cloud, robot, T).run(Params(), optimise=False)
    out = []
    for budget in budgets:
        plan = plan_blasting(r.slds.centres, r.slds.normals, r.poses.q, r.labels, r.params, robot.velocity_limit,
                             PlanParams(optimiser_time_limit=budget), edges=r.edges, blocked=stream_cuts(r.criteria))
        c, d = plan.schedules["segments_optimised"].cost, plan.schedules.get("optimised_no_segments")
        b = plan.schedules["segments_boustrophedon"].cost.cycle_time_s
        ws = plan.solver_seconds
        d_text = "–" if d is None else f"{d.cost.cycle_time_s / 60:.2f} | {ws['optimised_no_segments']:.1f}"
        saved = "–" if d is None else f"{100 * (1 - c.cycle_time_s / d.cost.cycle_time_s):+.1f} %"
        out.append(f"| `{path.stem}` | {budget:g} | {b / 60:.2f} | {c.cycle_time_s / 60:.2f} "
                   f"| {ws['segments_optimised']:.1f} | {d_text} | {saved} |")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budgets", type=float, nargs="+", default=[1.0, 10.0, 30.0])
    args = parser.parse_args()
    print("| cloud | budget (s) | (b) cycle (min) | (c) cycle (min) | (c) wall (s) | (d) cycle (min) | (d) wall (s) "
          "| (c) against (d) |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    robot = Robot.default()
    for path, base in CLOUDS:
        print("\n".join(rows(path, base, args.budgets, robot)), flush=True)


if __name__ == "__main__":
    main()
