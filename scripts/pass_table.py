"""The README's pass-plan table: the pass plan (e) beside the exported SLD-centre plan and a control,
on the three demo scenes and both real scans, by one cost model and one coverage model.

    .venv/bin/python scripts/pass_table.py

Each cloud is planned as `scripts/paper_tables.py` plans it (Table 1, default task and rates, the
same bases), at the plan stage (before the plans are made runnable). The control (e') is the same
pass planner with rows μ apart, about the SLD centres' spacing (its speeds balanced to the same dose
like (e)'s): it shows how much of (e)'s gain is the spacing and how much the passes. ★: the exported
default. "Least" is the maintained area × the target
dose 1 / (2μ v): the stream-on time any plan needs to put the mean dose on target. Prints Markdown.
"""

from __future__ import annotations

import numpy as np

from sldseg.app.cli_serve import SCANS, SCENES
from sldseg.core.clouds.cloud import load_cloud
from sldseg.core.params import Params
from sldseg.core.pipeline import Pipeline
from sldseg.core.plans.coverage import result_coverage, target_dose
from sldseg.core.plans.passes import PassParams
from sldseg.core.plans.plan import PLAN_TITLES, PlanParams
from sldseg.core.robot.model import Robot, base_pose
from sldseg.core.robot.placement import sidecar_base

CLOUDS = [(SCENES / f"{name}.ply", None) for name in ("channel", "corrugated", "ribbed_girder")] + [
    (SCANS / "scanned_panel_with_hole.ply", (-0.2, 0.07, 0.0, 1.5707963267948966)),
    (SCANS / "steel_beams_tls.txt", (-1.2, 18.5, 4.9, 0.0))]
"""The clouds the README's tables measure: the demo scenes at their stored bases, the real scans at
the bases the tests use (x, y, z m, yaw rad); `scripts/budget_table.py` measures the same."""


def robot_base(path, base) -> np.ndarray:
    """(4, 4) the base a cloud of CLOUDS is planned at."""
    return sidecar_base(path) if base is None else base_pose(*base)
CONTROL = PassParams(spacing_per_radius=1.0)


def rows(path, base) -> list[str]:
    cloud = load_cloud(path)
    T = robot_base(path, base)
    out = []
    for passes, plans in ((PassParams(), None), (CONTROL, ("segments_passes",))):
        pipeline = Pipeline(cloud, Robot.default(), T, plan_params=PlanParams(passes=passes))
        r = pipeline.run(Params())
        for name in plans or ("segments_optimised", "segments_passes"):
            s = r.plan.schedules[name]
            w = s.waypoints(r.slds.centres, r.slds.normals, r.poses.q, r.labels)
            cov = result_coverage(cloud.points, cloud.normals, r.slds.point_labels, r.slds.centres, r.slds.normals,
                                  r.labels, r.poses.ok, w, r.plan.rates).summary()
            least = cov["maintained_area_m2"] * target_dose(r.params.radius, r.plan.rates.spot_speed)
            c = s.cost
            title = PLAN_TITLES[name].split()[0] if plans is None else "(e') control: rows μ apart"
            title += " ★" if plans is None and name == r.plan.default else ""
            out.append(f"| `{path.stem}` | {title} | {c.cycle_time_s / 60:.1f} | {c.blasting_time_s / least:.2f} "
                       f"| {c.halts} | {c.abrasive_kg:.1f} | {100 * cov['share_ok']:.0f}% "
                       f"| {100 * cov['share_under']:.0f}% | {100 * cov['share_over']:.0f}% "
                       f"| {cov['dose_median']:.2f} | {len(s.order):,} |")
        if plans is None:
            out.append(f"| | (e) passes: layout, poses, balancing {r.seconds['passes']:.2f} s | | | | | | | | | |")
    return out


def main() -> None:
    print("| cloud | plan | cycle (min) | stream-on / least | halts | abrasive (kg) | on target | under "
          "| over 2× | median dose | waypoints |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for path, base in CLOUDS:
        print("\n".join(rows(path, base)), flush=True)


if __name__ == "__main__":
    main()
