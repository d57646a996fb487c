"""The README's program table (issue 23): each demo scene and bundled real scan planned as `sldseg plan`
plans it, made executable, exported to KRL and ROS 2 and verified from the written files.

    .venv/bin/python scripts/program_check.py [NAME ...]

Per cloud: the default plan's cycle time before and after it was made executable (runs split, links
planned, every plan re-costed alike), what the replay found, the exported files' verification, and
the compute time of each step; the replay per 1,000 waypoints against the same motions checked as
straight joint moves only (the plain check, in the same run).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from sldseg.app.cli import build_parser
from sldseg.app.options import inputs_from_args
from sldseg.core.bundled import bundled
from sldseg.core.pipeline import Pipeline, robot_description
from sldseg.core.plans.formats.plan_file import PlanContext, load_plan, plan_document, write_plan
from sldseg.core.plans.formats.programs import write_program
from sldseg.core.plans.motion import MotionParams, ptp_transition, reach_radii
from sldseg.core.plans.plan import PlanParams
from sldseg.core.plans.verify import read_program, verify_program
from sldseg.core.robot.poses import STATUS_NAMES

CLOUDS = {
    "channel": (bundled("scenes", "channel.ply"), []),
    "corrugated": (bundled("scenes", "corrugated.ply"), []),
    "ribbed_girder": (bundled("scenes", "ribbed_girder.ply"), []),
    "scanned_panel": (bundled("scans", "scanned_panel_with_hole.ply"), ["--base", "-0.2", "0.07", "0", "90"]),
    "steel_beams": (bundled("scans", "steel_beams_tls.txt"), ["--base", "-1.2", "18.5", "4.9", "0"]),
}


def straight_check_s(robot, T, env, program, params: MotionParams) -> float:
    """Seconds to check every motion of ``program`` as one straight joint move (the plain check)."""
    arm, radii = robot.at(T), reach_radii(robot)
    t = time.perf_counter()
    q = [program.home, *program.q, program.home]
    for a, b in zip(q[:-1], q[1:]):
        ptp_transition(arm, env, "link", [a, b], radii, params)
    return time.perf_counter() - t


def main(names: list[str]) -> None:
    rows = []
    for name in names:
        path, extra = CLOUDS[name]
        args = build_parser().parse_args(["plan", str(path), "--out", "x", *extra])
        inputs = inputs_from_args(args)
        pipeline = Pipeline(inputs.cloud, inputs.robot, inputs.T_world_base, inputs.task,
                            plan_params=PlanParams(optimiser_time_limit=args.solver_seconds),
                            environment=inputs.environment, pose_workers=args.workers)
        if inputs.slds is not None:
            pipeline.reuse_slds(inputs.params, inputs.slds)
        t = time.perf_counter()
        raw = pipeline.run(inputs.params)
        plan_s = time.perf_counter() - t
        t = time.perf_counter()
        r = pipeline.executable(raw)
        program_s = time.perf_counter() - t
        e = r.executable
        ctx = PlanContext(n_points=len(inputs.cloud.points), centres=r.slds.centres, normals=r.slds.normals,
                          q=r.poses.q, status_names=tuple(STATUS_NAMES[s] for s in r.poses.status),
                          params=inputs.params, task=inputs.task, robot=robot_description(inputs.robot,
                                                                                          inputs.T_world_base),
                          cloud_name=path.name)
        with tempfile.TemporaryDirectory() as tmp:
            json_path, _ = write_plan(plan_document(r.plan, ctx, executable=e), Path(tmp))
            document = load_plan(json_path)
            files = {}
            for fmt, file in (("krl", "p.src"), ("ros", "p.yaml")):
                t = time.perf_counter()
                written = write_program(fmt, document, Path(tmp) / file, inputs.robot, "plan.json")
                export_s = time.perf_counter() - t
                t = time.perf_counter()
                v = verify_program(read_program(written[0]), inputs.robot, pipeline.environment, e.params)
                files[fmt] = (v, export_s, time.perf_counter() - t)
        plain = straight_check_s(inputs.robot, inputs.T_world_base, pipeline.environment, e.program, e.params)
        n = len(e.program)
        before, after = raw.plan, r.plan
        rows.append((name, n, before.chosen.cost.cycle_time_s, after.chosen.cost.cycle_time_s,
                     before.before.cycle_time_s, after.before.cycle_time_s, e.splits, e.planned, len(e.unplanned),
                     len(e.problems()), files, plan_s, program_s, e.seconds, plain))
        pipeline.close()
        print(f"done {name}", file=sys.stderr, flush=True)

    print("| cloud | waypoints | after (s): plan → runnable | before (s): plan → runnable | runs split | links "
          "planned | not planned | problems | KRL verify | ROS verify |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---|---|")
    for name, n, a0, a1, b0, b1, splits, planned, unplanned, problems, files, *_ in rows:
        cells = []
        for fmt in ("krl", "ros"):
            v, _, _ = files[fmt]
            cells.append("clean" if v.clean else f"{len(v.failing)} motions, {len(v.stream_problems)} stream")
        print(f"| {name} | {n:,} | {a0:.0f} → {a1:.0f} (+{100 * (a1 / a0 - 1):.1f} %) | {b0:.0f} → {b1:.0f} "
              f"(+{100 * (b1 / b0 - 1):.1f} %) | {splits} | {planned} | {unplanned} | {problems} | {cells[0]} | "
              f"{cells[1]} |")
    print()
    print("| cloud | plan (s) | made runnable, every plan (s) | the default's LIN replay + links (s) | its replay per "
          "1,000 waypoints (s) | plain straight check per 1,000 (s) | KRL export + verify (s) | ROS export + "
          "verify (s) |")
    print("|---|---:|---:|---|---:|---:|---:|---:|")
    for name, n, *_, files, plan_s, program_s, seconds, plain in rows:
        k = 1000 / n
        replay = seconds["split"] + seconds["links"]
        print(f"| {name} | {plan_s:.1f} | {program_s:.1f} | {seconds['split']:.1f} + {seconds['links']:.1f} | "
              f"{replay * k:.1f} | {plain * k:.2f} | "
              f"{files['krl'][1]:.1f} + {files['krl'][2]:.1f} | {files['ros'][1]:.1f} + {files['ros'][2]:.1f} |")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", metavar="NAME", help=f"clouds to check (default all: {', '.join(CLOUDS)})")
    names = parser.parse_args().names or list(CLOUDS)
    if unknown := [n for n in names if n not in CLOUDS]:
        parser.error(f"unknown cloud {unknown}; choose from {list(CLOUDS)}")
    main(names)
