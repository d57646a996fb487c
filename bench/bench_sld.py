"""SLD generation against open3d's per-point normal estimation, on the same clouds.

For each size, a corrugated sheet (like a bridge's corrugated deck soffit) is sampled at
10,000 points per square metre (about 1 cm spacing) with 2 mm noise, and each method runs in a
fresh subprocess so that its peak memory (growth of the maximum resident set) is its own. sldseg
runs twice: in tiles (the default, `TILE_POINTS` points at a time) and untiled (one tile of the
whole cloud), whose SLDs are checked equal.

    .venv/bin/python bench/bench_sld.py [--sizes 100000 1000000 3000000]

Prints, per size, both times, their ratio (open3d / sldseg: above 1 means sldseg is faster),
both memory peaks, the growth of time per point relative to the smallest size, and the untiled
run's time and memory as ratios over the tiled run's.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import resource
import subprocess
import sys
import time

import numpy as np

DENSITY = 10_000.0  # points per m²
RADIUS = 0.040  # μ, m


def corrugated_sheet(n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) points on a sheet of area n / DENSITY with 0.3 m corrugation, 2 mm noise."""
    rng = np.random.default_rng(seed)
    side = np.sqrt(n / DENSITY)
    xy = rng.uniform(0.0, side, (n, 2))
    z = 0.05 * np.sin(2.0 * np.pi * xy[:, 0] / 0.3) + rng.normal(0.0, 0.002, n)
    return np.c_[xy, z]


def _max_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_one(method: str, n: int) -> dict:
    """Time one method on one cloud in this process; returns seconds and peak memory growth."""
    points = corrugated_sheet(n)
    if method in ("sldseg", "untiled"):
        from sldseg.core.clouds.sld import TILE_POINTS, generate_slds
        from sldseg.core.params import Params

        params = Params(radius=RADIUS)
        generate_slds(points[:5000], None, params)  # compile (or load the cached compile) first
        before = _max_rss_mib()
        t0 = time.perf_counter()
        slds = generate_slds(points, None, params, tile_points=TILE_POINTS if method == "sldseg" else n)
        seconds = time.perf_counter() - t0
        digest = hashlib.sha256(b"".join(a.tobytes() for a in (slds.centres, slds.normals, slds.point_labels)))
        digest = digest.hexdigest()
        extra = {"slds": len(slds), "unregistered": slds.n_unregistered, "digest": digest}
    else:
        import open3d as o3d

        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        before = _max_rss_mib()
        t0 = time.perf_counter()
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=RADIUS, max_nn=30))
        seconds = time.perf_counter() - t0
        extra = {"normals": len(cloud.normals)}
    return {"seconds": seconds, "peak_mib": _max_rss_mib() - before, **extra}


def measure(method: str, n: int) -> dict:
    out = subprocess.run([sys.executable, __file__, "--one", method, str(n)],
                         check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000, 3_000_000])
    parser.add_argument("--one", nargs=2, metavar=("METHOD", "N"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(run_one(args.one[0], int(args.one[1]))))
        return

    print(f"μ = {RADIUS * 1000:.0f} mm; open3d estimate_normals(radius=μ, max_nn=30); "
          f"sldseg generate_slds; cloud: corrugated sheet, {DENSITY:.0f} points/m², 2 mm noise")
    print(f"{'points':>9} {'SLDs':>7} {'sldseg s':>9} {'open3d s':>9} {'ratio':>6} "
          f"{'sldseg MiB':>10} {'open3d MiB':>10} {'sldseg µs/pt':>12} {'growth':>6} "
          f"{'untiled s ×':>11} {'untiled MiB ×':>13}")
    base = None
    for n in args.sizes:
        ours, theirs, whole = measure("sldseg", n), measure("open3d", n), measure("untiled", n)
        if whole["digest"] != ours["digest"]:
            raise SystemExit(f"{n} points: the untiled SLDs differ from the tiled ones")
        per_point = ours["seconds"] / n * 1e6
        base = base or per_point
        print(f"{n:>9} {ours['slds']:>7} {ours['seconds']:>9.3f} {theirs['seconds']:>9.3f} "
              f"{theirs['seconds'] / ours['seconds']:>6.1f} {ours['peak_mib']:>10.0f} {theirs['peak_mib']:>10.0f} "
              f"{per_point:>12.3f} {per_point / base:>6.2f} {whole['seconds'] / ours['seconds']:>11.2f} "
              f"{whole['peak_mib'] / max(ours['peak_mib'], 1.0):>13.2f}")
    print("ratio = open3d time / sldseg time; growth = sldseg time per point relative to the first size; "
          "untiled × = the untiled run's time and memory over the tiled run's (equal SLDs)")


if __name__ == "__main__":
    main()
