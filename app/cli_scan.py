"""The ``sldseg scan`` subcommand: scan a bridge scene with the simulated end-effector scanner."""

from __future__ import annotations

import argparse
from pathlib import Path

from sldseg.core.simulation.scan import ScanParams
from sldseg.core.simulation.scenes import SCENE_NAMES


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register `scan` on an argparse subparsers object."""
    d = ScanParams()
    p = subparsers.add_parser(
        "scan", help="simulate the end-effector laser scan of a bridge scene",
        description="Scan a bridge scene with the simulated tilting line scanner on the robot's flange "
                    "(paper section 2.1) from every robot station of the scene (girder_span: every "
                    "station along its rail), fuse the viewpoints on the scene's map voxel, crop to the "
                    "stations' work envelopes and write a binary PLY with normals.")
    p.add_argument("--scene", required=True, choices=SCENE_NAMES)
    p.add_argument("--noise", type=float, default=d.range_noise, metavar="SIGMA",
                   help=f"range noise σ in metres (default {d.range_noise})")
    p.add_argument("--dropout", type=float, default=d.dropout,
                   help=f"probability a return is lost (default {d.dropout})")
    p.add_argument("--voxel", type=float, default=None, metavar="M",
                   help="fusion voxel edge in metres (default: the scene's map voxel)")
    p.add_argument("--no-crop", action="store_true", help="keep the points outside the work envelopes")
    p.add_argument("--seed", type=int, default=0, help="seed of noise and dropouts (default 0)")
    p.add_argument("--out", type=Path, required=True, metavar="FILE", help="output .ply file")
    p.set_defaults(run=run)
    return p


def run(args: argparse.Namespace) -> int:
    from sldseg.core.simulation.scan import ScanError, crop, fuse, merge, scan_stations, write_ply
    from sldseg.core.simulation.scenes import make_scene

    if args.out.suffix.lower() != ".ply":
        raise ScanError(f"{args.out}: the scan is written as .ply, got {args.out.suffix!r}")
    params = ScanParams(range_noise=args.noise, dropout=args.dropout)
    scene = make_scene(args.scene)
    voxel = scene.map_voxel if args.voxel is None else args.voxel
    # Fused station by station (the same map as fusing the whole scan), so a long rail's raw
    # points are never all held at once.
    fused, n_raw, n_lines = [], 0, 0
    for station in scan_stations(scene, params=params, seed=args.seed):
        n_raw += len(station)
        n_lines += len(station.configurations)
        fused.append(fuse(station, voxel))
    cloud = fuse(merge(fused), voxel)
    if not args.no_crop:
        cloud = crop(cloud, scene.envelopes)
    write_ply(cloud, args.out, scene)
    print(f"scene             {scene.name}: {scene.description}")
    if len(scene.stations) > 1:
        xs = [T[0, 3] for T in scene.stations]
        print(f"stations          {len(scene.stations)} along x from {min(xs):.2f} to {max(xs):.2f} m")
    print(f"viewpoints        {len(scene.viewpoints)}" + (" per station" if len(scene.stations) > 1 else "")
          + f" ({n_lines} scan lines)")
    print(f"raw points        {n_raw}")
    print(f"map points        {len(cloud)}" + ("" if args.no_crop else
                                                " (in the work envelope" + ("s)" if len(scene.stations) > 1 else ")")))
    print(f"wrote             {args.out}")
    return 0
