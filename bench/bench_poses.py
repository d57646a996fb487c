"""Pose selection speed: SLDs solved per second with collision checking, and over worker processes.

Scene: a 2,000-SLD girder section in front of the KR16-2 (web 1.3 m ahead, a top flange
whose underside faces the robot's nozzle, a bottom flange facing up), 100k cloud points,
all checks on (reach, stream, IK, joint limits, self-collision, octree clearance). One core.
Prints SLDs/s with and without neighbour seeding and their ratio, and without the pose field (the
search alone) against with it, and the neighbour pairs beyond τq each leaves; the same girder with a plate
0.3 m in front of a band of the web hiding about a fifth of the discs ("hidden": those fail,
environment collision), its rate and the ratio hidden / all-ok (failures should cost at most
about twice a success); each also with the pre-IK nozzle test switched off (answers identical)
and the after / before ratio; the bundled real scans; and the dense corrugated sheet of
bench_coverage (455,000 points, about 5,400 SLDs, base from `placement.suggest_base`): its
SLDs/s in one process, cut into parts (`SolverParams.region_slds`) and whole, the speed-up with
1 and 2 worker processes (pools started beforehand; their start time printed apart), whether the
answers are identical, and the joint jumps (> 1 rad between neighbours) cut and whole; then the
same sheet at mu 20 mm (about 22,000 SLDs) in one call each, as `sldseg plan` runs it: one
process against 2 workers started inside the call.

    .venv/bin/python bench/bench_poses.py
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from sldseg.core.robot import region_search
from sldseg.core.robot.environment import Environment
from sldseg.core.robot.model import Robot, base_pose
from sldseg.core.robot.pose_pool import PosePool
from sldseg.core.robot.poses import SolverParams, select_poses
from sldseg.core.robot.regions import pose_regions

SCANS = Path(__file__).resolve().parents[1] / "assets" / "scans"


@dataclass(frozen=True)
class Discs:
    centres: np.ndarray
    normals: np.ndarray


def girder(n_points: int = 100_000, n_slds: int = 2000, seed: int = 0):
    rng = np.random.default_rng(seed)
    # Web x = 1.3, y in [-0.8, 0.8], z in [0.3, 1.5]; flanges 0.3 m deep towards the robot.
    a_web, a_fl = 1.6 * 1.2, 1.6 * 0.3
    share = np.array([a_web, a_fl, a_fl]) / (a_web + 2 * a_fl)
    n = (share * n_points).astype(int)
    web = np.c_[np.full(n[0], 1.3), rng.uniform(-0.8, 0.8, n[0]), rng.uniform(0.3, 1.5, n[0])]
    top = np.c_[rng.uniform(1.0, 1.3, n[1]), rng.uniform(-0.8, 0.8, n[1]), np.full(n[1], 1.5)]
    bot = np.c_[rng.uniform(1.0, 1.3, n[2]), rng.uniform(-0.8, 0.8, n[2]), np.full(n[2], 0.3)]
    pts = np.r_[web, top, bot] + rng.normal(0, 0.001, (n.sum(), 3))
    m = (share * n_slds).round().astype(int)
    m[0] += n_slds - m.sum()
    c = np.r_[
        np.c_[np.full(m[0], 1.3), rng.uniform(-0.75, 0.75, m[0]), rng.uniform(0.35, 1.45, m[0])],
        np.c_[rng.uniform(1.03, 1.27, m[1]), rng.uniform(-0.75, 0.75, m[1]), np.full(m[1], 1.5)],
        np.c_[rng.uniform(1.03, 1.27, m[2]), rng.uniform(-0.75, 0.75, m[2]), np.full(m[2], 0.3)]]
    nrm = np.r_[np.tile([-1.0, 0, 0], (m[0], 1)), np.tile([0, 0, -1.0], (m[1], 1)),
                np.tile([0, 0, 1.0], (m[2], 1))]
    return Discs(c, nrm), pts


def hidden(n_plate: int = 11_000, seed: int = 1):
    """The girder plus a plate at x = 1.0 m, z in [0.85, 1.05] m, in front of the web: about 22 %
    of the discs cannot be posed (environment collision), all within reach."""
    discs, pts = girder()
    rng = np.random.default_rng(seed)
    plate = np.c_[np.full(n_plate, 1.0), rng.uniform(-0.8, 0.8, n_plate), rng.uniform(0.85, 1.05, n_plate)]
    return discs, np.r_[pts, plate + rng.normal(0, 0.001, plate.shape)]


def run(discs, robot, T, env, seeding: bool = True, repeats: int = 3, early_exits: bool = True,
        solver: SolverParams = SolverParams(), workers: int | PosePool = 1):
    """Best-of-`repeats` SLDs/s of `robot` at base T (4, 4). early_exits=False switches off the
    pre-IK nozzle test (the path before)."""
    best = math.inf
    prober = region_search.nozzle_prober
    if not early_exits:
        region_search.nozzle_prober = lambda *a, **k: None
    try:
        for _ in range(repeats):
            t = time.perf_counter()
            poses = select_poses(discs, robot, T, env, solver=replace(solver, neighbour_seeding=seeding),
                                 workers=workers)
            best = min(best, time.perf_counter() - t)
    finally:
        region_search.nozzle_prober = prober
    return len(discs.centres) / best, poses


def beyond(poses, centres: np.ndarray, radius: float = 0.1) -> float:
    """Share of posed neighbour pairs within radius (m) whose poses differ by more than Table 1's τq."""
    from scipy.spatial import cKDTree

    from sldseg.core.params import Params

    pairs = cKDTree(centres).query_pairs(radius, output_type="ndarray")
    pairs = pairs[poses.ok[pairs[:, 0]] & poses.ok[pairs[:, 1]]]
    d = np.abs(poses.q[pairs[:, 0]] - poses.q[pairs[:, 1]])
    return float((d > np.asarray(Params().tau_q)).any(axis=1).mean())


def jumps(poses, centres: np.ndarray, radius: float, jump: float = 1.0) -> int:
    """Neighbour pairs (closer than radius) of posed SLDs whose poses move some joint by more than jump."""
    from scipy.spatial import cKDTree

    pairs = cKDTree(centres).query_pairs(radius, output_type="ndarray")
    a, b = pairs[:, 0], pairs[:, 1]
    ok = poses.ok[a] & poses.ok[b]
    return int((np.abs(poses.q[a[ok]] - poses.q[b[ok]]).max(axis=1) > jump).sum())


def dense(robot: Robot) -> None:
    from bench_coverage import dense_sheet

    from sldseg.core.clouds.sld import generate_slds
    from sldseg.core.params import Params
    from sldseg.core.robot.placement import suggest_base

    points, normals, _ = dense_sheet()
    slds = generate_slds(points, normals)
    t = time.perf_counter()
    env = Environment(points, SolverParams().octree_resolution)
    t_env = time.perf_counter() - t
    T, share = suggest_base(slds.centres, slds.normals, robot, env)
    m = len(slds.centres)
    parts, _ = pose_regions(slds.centres, T[:3, 3], SolverParams().seed_radius, SolverParams().region_slds)
    print(f"dense corrugated sheet: {len(points)} points, {m} SLDs, {len(parts)} parts of at most "
          f"{SolverParams().region_slds}; environment built in {t_env:.2f} s; base at "
          f"({T[0, 3]:.2f}, {T[1, 3]:.2f}, {T[2, 3]:.2f}) m ({100 * share:.0f} % of a sample posed there)")
    whole = SolverParams(region_slds=m)
    rate_whole, p_whole = run(slds, robot, T, env, repeats=2, solver=whole)
    rate_one, p_one = run(slds, robot, T, env, repeats=2)
    print(f"  one process, cut: {rate_one:7.0f} SLDs/s  {p_one.counts()}")
    print(f"  one process, whole (the solver before the cut): {rate_whole:7.0f} SLDs/s; "
          f"cut / whole {rate_one / rate_whole:.2f}")
    print(f"  joint jumps > 1 rad between neighbours: cut {jumps(p_one, slds.centres, 0.12)}, "
          f"whole {jumps(p_whole, slds.centres, 0.12)}; posed cut {p_one.ok.sum()}, whole {p_whole.ok.sum()}")
    for n in (1, 2):
        t = time.perf_counter()
        with PosePool(robot, env, n) as pool:
            pool.warm()
            t_start = time.perf_counter() - t
            rate, p = run(slds, robot, T, env, repeats=2, workers=pool)
        same = np.array_equal(p.status, p_one.status) and np.array_equal(p.q, p_one.q, equal_nan=True)
        print(f"  {n} worker process{'es' if n > 1 else ''}: {rate:7.0f} SLDs/s, speed-up {rate / rate_one:.2f} "
              f"over one process (pool started in {t_start:.2f} s beforehand); same answers: {same}")

    # As `sldseg plan` sees it: one call, the pool started inside it, on 4x the SLDs (mu 20 mm).
    fine = generate_slds(points, normals, Params(radius=0.02))
    t = time.perf_counter()
    one = select_poses(fine, robot, T, env)
    t_one = time.perf_counter() - t
    t = time.perf_counter()
    two = select_poses(fine, robot, T, env, workers=2)
    t_two = time.perf_counter() - t
    same = np.array_equal(one.status, two.status) and np.array_equal(one.q, two.q, equal_nan=True)
    print(f"  at mu 20 mm, {len(fine.centres)} SLDs, one call each: one process {t_one:.1f} s, 2 workers "
          f"{t_two:.1f} s with their start, speed-up {t_one / t_two:.2f}; same answers: {same}")


def main() -> None:
    robot = Robot.default()
    T0 = np.eye(4)  # the girder stands in front of a robot at the origin
    discs, pts = girder()
    t = time.perf_counter()
    env = Environment(pts, SolverParams().octree_resolution)
    print(f"girder: {len(pts)} points, octree + KD-tree built in {1e3 * (time.perf_counter() - t):.0f} ms")
    rates, posed = {}, {}
    for seeding in (True, False):
        rate, poses = run(discs, robot, T0, env, seeding)
        rates[seeding], posed[seeding] = rate, poses
        print(f"  seeding {'on ' if seeding else 'off'}: {len(discs.centres)} SLDs, "
              f"{rate:7.0f} SLDs/s  {poses.counts()}")
    print(f"  ratio on/off: {rates[True] / rates[False]:.2f}")
    search_rate, search = run(discs, robot, T0, env, solver=SolverParams(field_sweeps=0))
    print(f"  the search alone (no pose field): {search_rate:7.0f} SLDs/s; with the field / without: "
          f"{rates[True] / search_rate:.2f}; neighbour pairs within 0.1 m beyond Table 1's τq: "
          f"{100 * beyond(search, discs.centres):.1f} % without, {100 * beyond(posed[True], discs.centres):.1f} % with")

    hd, hpts = hidden()
    henv = Environment(hpts, SolverParams().octree_resolution)
    ok_before, _ = run(discs, robot, T0, env, True, early_exits=False)
    h_rate, h_poses = run(hd, robot, T0, henv, True)
    h_before, h_old = run(hd, robot, T0, henv, True, early_exits=False)
    same = np.array_equal(h_poses.status, h_old.status) and np.allclose(h_poses.q, h_old.q, atol=1e-9,
                                                                       equal_nan=True)
    share = 1 - h_poses.ok.mean()
    print(f"hidden (girder + plate, {100 * share:.0f} % without a pose): {h_rate:7.0f} SLDs/s  {h_poses.counts()}")
    print(f"  ratio hidden / all-ok: {h_rate / rates[True]:.2f} (aim >= 0.8); "
          f"before the early exits {h_before / ok_before:.2f}")
    print(f"  after / before: girder {rates[True] / ok_before:.2f} ({ok_before:.0f} SLDs/s before), "
          f"hidden {h_rate / h_before:.2f} ({h_before:.0f} SLDs/s before); same answers: {same}")

    from sldseg.core.clouds.cloud import load_cloud
    from sldseg.core.clouds.sld import generate_slds
    for name, base in (("scanned_panel_with_hole.ply", (-0.2, 0.07, 0.0, math.pi / 2)),
                       ("steel_beams_tls.txt", (-1.2, 18.5, 4.9, 0.0))):
        cloud = load_cloud(SCANS / name)
        slds = generate_slds(cloud.points, cloud.normals)
        env = Environment(cloud.points, SolverParams().octree_resolution)
        for seeding in (True, False):
            rate, poses = run(slds, robot, base_pose(*base), env, seeding)
            print(f"{name}: seeding {'on ' if seeding else 'off'} {len(slds.centres)} SLDs, "
                  f"{rate:7.0f} SLDs/s  ok {poses.counts()['ok']}")

    dense(robot)


if __name__ == "__main__":
    main()
