"""The ``sldseg`` command line."""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from pathlib import Path

from sldseg import __version__
from sldseg.core.bundled import bundled
from sldseg.core.params import GRAPH_NAMES, Params, ParamsError

DEMO_CLOUD = bundled("scans", "scanned_panel_with_hole.ply")


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``sldseg`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(message)s")
    try:
        return int(args.run(args))
    except (ValueError, OSError) as exc:  # our typed errors are ValueErrors with clear messages
        print(f"sldseg {args.command}: error: {exc}", file=sys.stderr)
        return 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sldseg", description=__doc__)
    parser.add_argument("--version", action="version", version=f"sldseg {__version__}")
    commands = parser.add_subparsers(dest="command", required=True)
    _add_slds_parser(commands)
    # Imported here: the subcommand modules reuse this module's shared options.
    from sldseg.app import cli_campaign, cli_export, cli_plan, cli_poses, cli_scan, cli_serve, cli_verify

    cli_scan.add_parser(commands)
    cli_poses.add_parser(commands)
    cli_plan.add_parser(commands)
    cli_campaign.add_parser(commands)
    cli_export.add_parser(commands)
    cli_verify.add_parser(commands)
    cli_serve.add_parser(commands)
    return parser


def add_sld_arguments(parser: argparse.ArgumentParser) -> None:
    """The cloud and the options of SLD generation, shared by every command that makes SLDs."""
    parser.add_argument("cloud", nargs="?", type=Path, default=DEMO_CLOUD,
                        help="point cloud or mesh file (PLY, PCD, OBJ, STL, XYZ/XYZN/PTS/TXT, NPY/NPZ, LAS/LAZ); "
                             "default: the bundled scanned panel")
    defaults = Params()
    parser.add_argument("--radius", type=float, default=defaults.radius, metavar="M",
                        help=f"SLD radius μ in metres (default {defaults.radius})")
    parser.add_argument("--n-min", type=int, default=defaults.n_min,
                        help=f"fewest points behind an SLD (default {defaults.n_min})")
    parser.add_argument("--min-planarity", type=float, default=defaults.min_planarity,
                        help="smallest eigenvalue ratio λ_mid/λ_min of a planar group "
                             f"(default {defaults.min_planarity})")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="seed of the seed-point choice (default 0)")
    parser.add_argument("--scale", type=float, default=1.0, metavar="S",
                        help="multiply the cloud's coordinates by S to get metres, e.g. 0.001 for millimetres "
                             "(default 1)")


def add_graph_arguments(parser: argparse.ArgumentParser) -> None:
    """Thresholds of the connectivity graphs (section 3.1), in the paper's units."""
    d = Params()
    parser.add_argument("--tau-theta", type=float, default=math.degrees(d.tau_theta), metavar="DEG",
                        help="largest normal angle of connected SLDs, degrees (default 5)")
    parser.add_argument("--tau-d", type=float, default=d.tau_d, metavar="M",
                        help="largest centre distance of connected SLDs, metres (default 0.2)")
    parser.add_argument("--tau-p", type=float, default=d.tau_p, metavar="M",
                        help="largest mean centre-to-plane distance, metres (default 0.05)")
    parser.add_argument("--tau-q", type=float, nargs=6, default=d.tau_q_deg, metavar="DEG",
                        help="largest joint differences, degrees (default 9 10 13 20 20 120)")
    parser.add_argument("--combine", nargs="+", default=list(d.combine), choices=GRAPH_NAMES,
                        help="graphs intersected into the combined graph (default d p q, equation 20)")
    parser.add_argument("--dose", type=float, default=d.dose, metavar="X",
                        help="target blast dose as a multiple of 1/(2μv), the dose of rows 2μ apart at the spot "
                             "speed: the coverage judges every plan by it, the pass plan's speeds follow it "
                             f"(default {d.dose:g})")


def params_from_args(args: argparse.Namespace) -> Params:
    """Params from the SLD options, and from the graph options where the command has them."""
    kwargs = dict(radius=args.radius, n_min=args.n_min, min_planarity=args.min_planarity, seed=args.seed)
    if hasattr(args, "tau_d"):
        kwargs.update(tau_theta=math.radians(args.tau_theta), tau_d=args.tau_d, tau_p=args.tau_p,
                      tau_q=tuple(math.radians(t) for t in args.tau_q), combine=tuple(args.combine),
                      dose=args.dose)
    try:
        return Params(**kwargs)
    except ParamsError as exc:
        raise ParamsError(f"bad parameter: {exc}") from None


def _add_slds_parser(commands) -> None:
    p = commands.add_parser("slds", help="reduce a cloud to Scale-Like Discs and print a summary",
                            description="Reduce a point cloud to Scale-Like Discs (paper section 2.2).")
    add_sld_arguments(p)
    p.add_argument("--out", type=Path, action="append", default=[], metavar="FILE",
                   help="write the SLDs to FILE: .npz (all fields) or .ply (disc mesh); may be repeated")
    p.set_defaults(run=_run_slds)


def _run_slds(args: argparse.Namespace) -> int:
    from sldseg.core.clouds.cloud import load_cloud
    from sldseg.core.clouds.hints import sparse_result_hint
    from sldseg.core.clouds.sld import generate_slds
    from sldseg.core.clouds.sld_io import save_slds

    params = params_from_args(args)
    for out in args.out:
        if out.suffix.lower() not in (".npz", ".ply"):
            raise ValueError(f"{out}: unknown SLD file type {out.suffix!r}; use .npz or .ply")
    t0 = time.perf_counter()
    cloud = load_cloud(args.cloud, n_min=params.n_min, radius=params.radius, scale=args.scale)
    t1 = time.perf_counter()
    slds = generate_slds(cloud.points, cloud.normals, params)
    t2 = time.perf_counter()
    n = len(cloud.points)
    print(f"cloud             {args.cloud}")
    print(f"points            {n}" + (f" ({cloud.n_dropped} non-finite rows dropped)" if cloud.n_dropped else ""))
    print(f"point normals     {'from the file' if cloud.normals is not None else 'none (signs made consistent)'}")
    print(f"radius μ          {params.radius * 1000:.1f} mm (voxel {params.voxel_size * 1000:.1f} mm)")
    print(f"SLDs              {len(slds)}")
    print(f"unregistered      {slds.n_unregistered} ({100.0 * slds.n_unregistered / n:.2f}% of points)")
    print(f"planarity rejects {slds.n_planarity_rejects}")
    print(f"too-few rejects   {slds.n_too_few_rejects} (groups under n_min = {params.n_min})")
    print(f"time              load {t1 - t0:.2f} s, SLDs {t2 - t1:.2f} s")
    if hint := sparse_result_hint(cloud.points, params, slds):
        print(f"hint              {hint}")
    for out in args.out:
        save_slds(slds, out)
        print(f"wrote             {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
