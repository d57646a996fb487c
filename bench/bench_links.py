"""Joint-space links planned around the steel (`core.plans.links`) on the bundled demo scenes.

    .venv/bin/python bench/bench_links.py [--scenes channel corrugated ribbed_girder] [--workers 2]
                                          [--planning-time 2.0]

Per scene: the default plan as tests/test_motion.py builds it (the scene's sidecar base,
``Pipeline.run(optimise=False)``) and its links: HOME to the first waypoint, each run's last
waypoint to the next run's first, the last back to HOME. Printed: the straight-line check per
second (each straight link sampled with `ptp_path` and every sample checked, the peer of the
planner on the same machine), how many straight links fail it, how many the planner fixes, its
links per second and its time per failing link (over the straight check's: the ratio), the via
points and the seconds of motion (ruckig, `link_times`) the detours add; then `plan_links` in
one process against a `PosePool` of ``--workers`` processes (pool started beforehand, its start
time printed apart): the speed-up and whether the answers are identical.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from sldseg.core.bundled import bundled
from sldseg.core.clouds.cloud import load_cloud
from sldseg.core.params import Params
from sldseg.core.pipeline import Pipeline
from sldseg.core.plans.links import LinkParams, link_times, plan_link, plan_links
from sldseg.core.plans.motion import ptp_path, reach_radii
from sldseg.core.plans.plan import PlanParams
from sldseg.core.robot.model import Robot
from sldseg.core.robot.placement import sidecar_base
from sldseg.core.robot.pose_pool import PosePool


def scene_links(robot: Robot, name: str):
    """The scene's base (4, 4), environment and the default plan's link pairs [(q0, q1) (6,) rad]."""
    path = bundled("scenes", f"{name}.ply")
    T = sidecar_base(path)
    pipeline = Pipeline(load_cloud(path), robot, T, plan_params=PlanParams(optimiser_time_limit=0.5))
    r = pipeline.run(Params(), optimise=False)
    c = r.plan.chosen
    w = c.waypoints(r.slds.centres, r.slds.normals, r.poses.q, r.labels)
    starts = np.flatnonzero(~w.stream_on)
    pairs = [(robot.home, w.q[0]), *((w.q[k - 1], w.q[k]) for k in starts[1:]), (w.q[-1], robot.home)]
    return T, pipeline.environment, pairs


def straight_ok(arm, env, q0, q1, radii, params: LinkParams) -> bool:
    """The straight link's motion check, as `core.plans.motion` replays a PTP."""
    for q in ptp_path(q0, q1, radii, params.motion):
        if (arm.environment_collision(q, env, params.clearance) or arm.self_collision(q)
                or np.any(q < arm.lower) or np.any(q > arm.upper)):
            return False
    return True


def bench_scene(robot: Robot, name: str, params: LinkParams, workers: int) -> None:
    T, env, pairs = scene_links(robot, name)
    arm, radii = robot.at(T), reach_radii(robot)
    v = robot.velocity_limit
    a = v / PlanParams().acceleration_time

    t = time.perf_counter()
    clean = [straight_ok(arm, env, q0, q1, radii, params) for q0, q1 in pairs]
    t_check = time.perf_counter() - t
    failing = [p for p, ok in zip(pairs, clean) if not ok]
    print(f"{name}: {len(env.points)} points, {len(pairs)} links; straight check {len(pairs) / t_check:.0f} "
          f"links/s ({1e3 * t_check / len(pairs):.1f} ms each); {len(failing)} fail it")

    t = time.perf_counter()
    fixed = [plan_link(arm, env, q0, q1, params) for q0, q1 in failing]
    t_fix = time.perf_counter() - t
    ok = [f for f in fixed if f.ok]
    if failing:
        per = t_fix / len(failing)
        vias = np.mean([len(f.q) - 2 for f in ok]) if ok else float("nan")
        added = np.mean([link_times(f.q, v, a).sum() - link_times(f.q[[0, -1]], v, a).sum() for f in ok]) \
            if ok else float("nan")
        slowest = max(f.planning_s for f in fixed)
        print(f"  planner: fixes {len(ok)} of {len(failing)}; {len(failing) / t_fix:.1f} failing links/s "
              f"({per:.2f} s each, the slowest {slowest:.2f} s; ratio to the straight check "
              f"{per / (t_check / len(pairs)):.0f}); {vias:.1f} via points and +{added:.2f} s of motion per fix")
        for f in fixed:
            if not f.ok:
                print(f"    not fixed: {f.reason}")

    load = os.getloadavg()[0]
    t = time.perf_counter()
    serial = plan_links(robot, T, env, pairs, params)
    t_serial = time.perf_counter() - t
    t = time.perf_counter()
    with PosePool(robot, env, workers) as pool:
        pool.warm()
        t_start = time.perf_counter() - t
        t = time.perf_counter()
        parallel = plan_links(robot, T, env, pairs, params, workers=pool)
        t_parallel = time.perf_counter() - t
    same = all(s.ok == p.ok and np.array_equal(s.q, p.q) for s, p in zip(serial, parallel))
    cpu_serial, cpu_parallel = (sum(f.planning_s for f in r) for r in (serial, parallel))
    print(f"  plan_links, all {len(pairs)} links: one process {t_serial:.2f} s ({len(pairs) / t_serial:.1f} links/s), "
          f"{workers} workers {t_parallel:.2f} s ({len(pairs) / t_parallel:.1f} links/s; pool started in "
          f"{t_start:.1f} s beforehand); speed-up {t_serial / t_parallel:.2f}; same answers: {same}")
    print(f"    planning CPU time summed over the links: one process {cpu_serial:.2f} s, {workers} workers "
          f"{cpu_parallel:.2f} s; load average {load:.1f} before, {os.getloadavg()[0]:.1f} after on "
          f"{os.cpu_count()} cores (other work on the machine shows here)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=["channel", "corrugated", "ribbed_girder"])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--planning-time", type=float, default=LinkParams().planning_time)
    args = parser.parse_args()
    robot = Robot.default()
    params = LinkParams(planning_time=args.planning_time)
    for name in args.scenes:
        bench_scene(robot, name, params, args.workers)


if __name__ == "__main__":
    main()
