"""A whole span end to end: a 10M-point girder_span cloud loaded, reduced to SLDs and planned as a campaign.

The cloud: the girder_span scene's surfaces sampled uniformly (open3d) at 10 million points with
their face normals, written as a binary PLY. Timed in one run: `load_cloud`, `generate_slds`, the
collision model, and `plan_campaign` with candidate bases every `--spacing` m on the scene's rail
in 2 local worker processes, with the peak memory of this process and of its workers. Then the
speed-up of the candidate stage (`reachability`) on the first `--candidates` candidates, in one
process, with 1 and 2 local worker processes (pools started inside the call, as the CLI does) and
on a local Dask cluster of 2 single-threaded workers (started beforehand), as ratios over the
one-process time; every run's answer is checked equal to the one-process one.

    .venv/bin/python bench/bench_campaign.py [--points 10000000] [--spacing 1.0] [--candidates 6] [--end-to-end-only]

The cloud is written by a child process, so that this process's peak memory is the run's own.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def peak_mb(who: int) -> float:
    return resource.getrusage(who).ru_maxrss / 1024.0


class FootprintPeak:
    """The highest summed resident memory of this process and all its descendants (MB), sampled every 0.2 s
    on a thread from `start()` to `stop()`: the number that must fit the machine."""

    def start(self) -> FootprintPeak:
        import threading

        self.peak, self._stop = 0.0, threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self) -> None:
        import psutil  # a dependency of dask distributed

        me = psutil.Process()
        while not self._stop.wait(0.2):
            total = 0
            for p in [me, *me.children(recursive=True)]:
                try:
                    total += p.memory_info().rss
                except psutil.Error:
                    pass
            self.peak = max(self.peak, total / 1e6)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def span_cloud(n: int, path: Path) -> None:
    import open3d as o3d

    from sldseg.core.simulation.scenes import make_scene

    o3d.utility.random.seed(0)  # the same cloud every run
    mesh = make_scene("girder_span").to_open3d()
    mesh.compute_triangle_normals()
    pcd = mesh.sample_points_uniformly(number_of_points=n, use_triangle_normal=True)
    o3d.io.write_point_cloud(str(path), pcd, write_ascii=False)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=10_000_000)
    parser.add_argument("--spacing", type=float, default=1.0)
    parser.add_argument("--candidates", type=int, default=6)
    parser.add_argument("--end-to-end-only", action="store_true", help="skip the speed-up runs")
    parser.add_argument("--write", nargs=2, metavar=("PATH", "N"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.write:
        span_cloud(int(args.write[1]), Path(args.write[0]))
        return

    from sldseg.core.campaign.rail import rail_bases
    from sldseg.core.campaign.stations import CampaignParams, plan_campaign, reachability
    from sldseg.core.clouds.cloud import load_cloud
    from sldseg.core.clouds.sld import generate_slds
    from sldseg.core.robot.environment import Environment
    from sldseg.core.robot.model import Robot
    from sldseg.core.simulation.scenes import GirderSpanParams

    span = GirderSpanParams()
    rail = (np.array([-span.length / 2, 0.0, 0.0]), np.array([span.length / 2, 0.0, 0.0]))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "girder_span_dense.ply"
        t = time.perf_counter()
        subprocess.run([sys.executable, __file__, "--write", str(path), str(args.points)], check=True)
        print(f"wrote a {args.points:,}-point girder_span cloud ({path.stat().st_size / 1e6:.0f} MB) "
              f"in {time.perf_counter() - t:.1f} s (not counted below)")
        base_mb = peak_mb(resource.RUSAGE_SELF)
        footprint = FootprintPeak().start()
        t0 = time.perf_counter()
        cloud = load_cloud(path)
        t1 = time.perf_counter()
    slds = generate_slds(cloud.points, cloud.normals)
    t2 = time.perf_counter()
    env = Environment(cloud.points)
    t3 = time.perf_counter()
    robot = Robot.default()
    bases, along = rail_bases(*rail, args.spacing, slds.centres.mean(axis=0))
    stage_start: dict[str, float] = {}

    def progress(stage: str, fraction: float) -> None:
        stage_start.setdefault(stage, time.perf_counter())

    campaign = plan_campaign(cloud, slds, robot, bases, along, campaign=CampaignParams(spacing=args.spacing),
                             environment=env, workers=2, progress=progress)
    t4 = time.perf_counter()
    footprint.stop()
    print(f"end to end, {len(cloud.points):,} points, {len(slds):,} SLDs, {len(bases)} candidates "
          f"{args.spacing} m apart: load {t1 - t0:.1f} s, SLDs {t2 - t1:.1f} s, collision model {t3 - t2:.1f} s, "
          f"campaign (2 workers) {t4 - t3:.1f} s (candidates {stage_start['stations'] - t3:.1f} s, "
          f"station plans {t4 - stage_start['stations']:.1f} s); total {t4 - t0:.1f} s")
    print(f"  {len(campaign.stations)} stations, coverage {campaign.n_covered} / {campaign.n_coverable}; "
          f"peak memory: this process {peak_mb(resource.RUSAGE_SELF):.0f} MB (before loading {base_mb:.0f} MB), "
          f"largest child {peak_mb(resource.RUSAGE_CHILDREN):.0f} MB (the cloud writer included); "
          f"highest sum over this process and its workers {footprint.peak:.0f} MB")
    if args.end_to_end_only:
        return

    k = min(args.candidates, len(bases))
    mid = len(bases) // 2 - k // 2
    sub = bases[mid:mid + k]
    c, n = slds.centres, slds.normals
    t = time.perf_counter()
    one = reachability(c, n, robot, env, sub)
    t_one = time.perf_counter() - t

    def same(r) -> bool:
        return np.array_equal(r.posable, one.posable) and all(
            np.array_equal(a.q, b.q, equal_nan=True) for a, b in zip(r.poses, one.poses))

    print(f"candidate stage on {k} candidates ({sum(len(x) for x in one.tried):,} SLD trials): "
          f"one process {t_one:.1f} s")
    for w in (1, 2):
        t = time.perf_counter()
        r = reachability(c, n, robot, env, sub, workers=w)
        dt = time.perf_counter() - t
        print(f"  {w} local worker{'s' if w > 1 else ''}: {dt:.1f} s, speed-up {t_one / dt:.2f}; same: {same(r)}")
    from distributed import LocalCluster

    t = time.perf_counter()
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        t_start = time.perf_counter() - t
        t = time.perf_counter()
        r = reachability(c, n, robot, env, sub, cluster=cluster.scheduler_address)
        dt = time.perf_counter() - t
    print(f"  local Dask cluster, 2 workers (started in {t_start:.1f} s beforehand): {dt:.1f} s, "
          f"speed-up {t_one / dt:.2f}; same: {same(r)}")


if __name__ == "__main__":
    main()
