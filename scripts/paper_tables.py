"""The README's result tables: every plan on the three demo scenes and both real scans, and the
paper-style Tables 2 and 3 beside the paper's.

    .venv/bin/python scripts/paper_tables.py

Each cloud is planned with Table 1's parameters and the default task limits and plan rates;
the demo scenes with the robot at their stored base pose, the real scans at the bases the
tests use. Every plan is made runnable first, as `sldseg plan` does (runs split where a LIN cannot
keep the planned joints, links planned around the steel). Every number comes from the one cost
model (``sldseg.core.plans.cost``). Prints Markdown.
"""

from __future__ import annotations

from sldseg.app.cli_serve import SCANS, SCENES
from sldseg.core.clouds.cloud import load_cloud
from sldseg.core.params import Params
from sldseg.core.pipeline import Pipeline
from sldseg.core.plans.coverage import result_coverage
from sldseg.core.plans.formats.plan_file import plan_metrics
from sldseg.core.plans.report import percent, plans_table
from sldseg.core.robot.model import Robot, base_pose
from sldseg.core.robot.placement import sidecar_base

#: Section 4: (experiment, scene, SLDs, segments, travel before/after (m), its printed improvement,
#: joints before/after (rad), its printed improvement). The printed percentages are quoted as
#: printed (Table 2's 12% for 39 → 31 m does not follow from the rounded metres).
PAPER = (
    ("1", "channel", 391, 4, (39, 31), "12%", (275, 192), "30%"),
    ("2", "corrugated", 1736, 37, (170, 89), "48%", (2352, 1478), "37%"),
    ("3", "ribbed_girder", 681, 6, (53, 47), "10%", (259, 257), "1%"),
)
#: The real scans, at the bases the tests use (x, y, z m, yaw rad).
REAL = (("scanned_panel_with_hole.ply", (-0.2, 0.07, 0.0, 1.5707963267948966)),
        ("steel_beams_tls.txt", (-1.2, 18.5, 4.9, 0.0)))


def run(path, T):
    """The cloud and its result with every plan made runnable (runs split, links planned around the
    steel, re-costed: `Pipeline.executable`), as `sldseg plan` writes it."""
    cloud = load_cloud(path)
    pipeline = Pipeline(cloud, Robot.default(), T, pose_workers=2)
    try:
        return cloud, pipeline.executable(pipeline.run(Params()))
    finally:
        pipeline.close()


def plans_rows(name: str, result) -> list[str]:
    """The rows of ``report.plans_table`` for one cloud, led by its name."""
    return [f"| {name} {row}" for row in plans_table(plan_metrics(result.plan)).splitlines()[2:]]


def main() -> None:
    scenes = [(*paper, *run(SCENES / f"{paper[1]}.ply", sidecar_base(SCENES / f"{paper[1]}.ply")))
              for paper in PAPER]
    real = [(name, *run(SCANS / name, base_pose(*base))) for name, base in REAL]

    print("| experiment | scene | SLDs paper / ours (posed) | segments paper / ours (isolated) |")
    print("|---|---|---|---|")
    for e, scene, ps, pseg, *_, cloud, r in scenes:
        print(f"| {e} | `{scene}` ({len(cloud.points):,} points) | {ps:,} / {len(r.slds):,} "
              f"({int(r.poses.ok.sum()):,}) | {pseg} / {r.n_segments} ({r.n_isolated}) |")
    for name, cloud, r in real:
        print(f"| real | `{name}` ({len(cloud.points):,} points) | – / {len(r.slds):,} ({int(r.poses.ok.sum()):,}) "
              f"| – / {r.n_segments} ({r.n_isolated}) |")
    print()
    print("Every plan, by the one cost model:")
    print()
    print("| cloud | plan | cycle (min) | stream-on travel (m) | halts | joints blasting + linking (rad) "
          "| config. changes | abrasive (kg) | on target / under / over 2× |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for e, scene, *_, r in scenes:
        print("\n".join(plans_rows(f"{e} `{scene}`", r)))
    for name, _, r in real:
        print("\n".join(plans_rows(f"`{name}`", r)))
    print()
    print("What each plan saves against (a), and (c) against the control (d):")
    print()
    print("| cloud | (b) cycle | (c) cycle | (c) stream-on travel | (c) halts | (c) joints | (c) vs (d) cycle |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for label, r in [(f"{e} `{scene}`", r) for e, scene, *_, r in scenes] + [(f"`{n}`", r) for n, _, r in real]:
        s = r.plan.schedules
        a, b, c = s["boustrophedon"].cost, s["segments_boustrophedon"].cost, s["segments_optimised"].cost
        d = s.get("optimised_no_segments")
        vs_d = percent(d.cost.cycle_time_s, c.cycle_time_s) if d is not None else "–"
        print(f"| {label} | {percent(a.cycle_time_s, b.cycle_time_s)} | {percent(a.cycle_time_s, c.cycle_time_s)} "
              f"| {percent(a.stream_on_travel_m, c.stream_on_travel_m)} | {a.halts} → {c.halts} "
              f"| {percent(a.joint_travel_total_rad, c.joint_travel_total_rad)} | {vs_d} |")
    print()
    print("Table 2, stream-on blast-spot travel (m), before (a) → after (the exported plan):")
    print()
    print("| experiment | paper | ours | paper saved | ours saved | our abrasive saved | our cycle time saved "
          "| our halts |")
    print("|---|---|---|---|---|---|---|---|")
    for e, _scene, _ps, _pseg, pt, ptp, _pj, _pjp, _cloud, r in scenes:
        b, a = r.plan.before, r.plan.after
        print(f"| {e} | {pt[0]} → {pt[1]} | {b.stream_on_travel_m:.0f} → {a.stream_on_travel_m:.0f} | {ptp} | "
              f"{percent(b.stream_on_travel_m, a.stream_on_travel_m)} | {b.abrasive_kg - a.abrasive_kg:.0f} kg | "
              f"{(b.cycle_time_s - a.cycle_time_s) / 60:.0f} min ({percent(b.cycle_time_s, a.cycle_time_s)}) "
              f"| {b.halts} → {a.halts} |")
    print()
    print("Table 3, total joint movement (rad) before → after (ours: blasting + linking, and per joint):")
    print()
    print("| experiment | paper | ours | paper saved | ours saved | ours per joint before → after |")
    print("|---|---|---|---|---|---|")
    for e, _scene, _ps, _pseg, _pt, _ptp, pj, pjp, _cloud, r in scenes:
        b, a = r.plan.before, r.plan.after
        per_joint = ", ".join(f"{x:.0f}→{y:.0f}" for x, y in zip(b.joint_travel_rad, a.joint_travel_rad))
        print(f"| {e} | {pj[0]} → {pj[1]} | {b.joint_travel_total_rad:.0f} → {a.joint_travel_total_rad:.0f} "
              f"({a.joint_blasting_rad.sum():.0f} + {a.joint_linking_rad.sum():.0f}) | {pjp} | "
              f"{percent(b.joint_travel_total_rad, a.joint_travel_total_rad)} | {per_joint} |")

    print()
    print("Blast coverage (`core/plans/coverage.py`: Gaussian spot σ = μ, target = rows 2μ apart at the spot "
          "speed), of (a) and of the exported plan, by one spot model:")
    print()
    print("| cloud | maintained (m²) | plan | on target | under | over 2× | median dose (× target) | overspray |")
    print("|---|---:|---|---:|---:|---:|---:|---:|")
    clouds = [(f"{e} `{sc}`", c, r) for e, sc, *_, c, r in scenes] + [(f"`{n}`", c, r) for n, c, r in real]
    for label, cloud, r in clouds:
        for name, summary in (("(a)", schedule_coverage(cloud, r, r.plan.schedules["boustrophedon"])),
                              ("exported", r.coverage.summary())):
            print(f"| {label} | {summary['maintained_area_m2']:.2f} | {name} | {100 * summary['share_ok']:.0f}% "
                  f"| {100 * summary['share_under']:.0f}% | {100 * summary['share_over']:.0f}% "
                  f"| {summary['dose_median']:.2f} | {100 * summary['overspray']:.0f}% |")


def schedule_coverage(cloud, r, schedule) -> dict:
    """The coverage summary of one of a result's plans."""
    w = schedule.waypoints(r.slds.centres, r.slds.normals, r.poses.q, r.labels)
    return result_coverage(cloud.points, cloud.normals, r.slds.point_labels, r.slds.centres, r.slds.normals,
                           r.labels, r.poses.ok, w, r.plan.rates).summary()


if __name__ == "__main__":
    main()
