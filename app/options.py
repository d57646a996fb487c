"""Command-line options shared by the subcommands that need a robot and a task."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from sldseg.core.robot.task import TaskParams


def add_workers_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=positive_int, default=available_cores(), metavar="N",
                   help="processes for pose selection; the poses are the same for any number "
                        f"(default: all cores, here {available_cores()})")


def available_cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def add_robot_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", type=Path, default=None, metavar="URDF",
                   help="6-DOF URDF (default: KUKA KR16-2 from rtb-data with the venturi nozzle)")
    p.add_argument("--tool-frame", default=None, metavar="NAME",
                   help="TCP frame, stream along its +z (default nozzle_exit; required with --robot "
                        "unless --mount-nozzle-on is given)")
    p.add_argument("--mount-nozzle-on", default=None, metavar="FRAME",
                   help="with --robot: mount assets/robots/venturi_nozzle.urdf on this flange frame")
    p.add_argument("--base", type=float, nargs=4, default=(0.0, 0.0, 0.0, 0.0),
                   metavar=("X", "Y", "Z", "YAW"),
                   help="robot base in the cloud frame: position (m) and yaw about z (degrees)")


def robot_from_args(args: argparse.Namespace):
    """The robot the options describe, placed at ``--base``."""
    from sldseg.core.robot.model import NOZZLE_TCP, Robot, base_pose

    x, y, z, yaw = args.base
    T = base_pose(x, y, z, math.radians(yaw))
    if args.robot is None:
        robot = Robot.default(T)
        if args.tool_frame not in (None, NOZZLE_TCP):
            robot = Robot(robot.urdf_path, args.tool_frame, mount_nozzle_on="tool0", T_world_base=T,
                          home=robot.home)
        return robot
    tool = args.tool_frame or (NOZZLE_TCP if args.mount_nozzle_on else None)
    if tool is None:
        raise ValueError("--robot needs --tool-frame NAME (or --mount-nozzle-on FRAME)")
    return Robot(args.robot, tool, mount_nozzle_on=args.mount_nozzle_on, T_world_base=T)


def add_task_arguments(p: argparse.ArgumentParser) -> None:
    t = TaskParams()
    p.add_argument("--standoff", type=float, nargs=3, metavar=("MIN", "NOMINAL", "MAX"),
                   default=(t.standoff_min, t.standoff_nominal, t.standoff_max),
                   help="stream length range in metres (default 0.15 0.20 0.30)")
    p.add_argument("--max-angle", type=float, default=math.degrees(t.max_angle), metavar="DEG",
                   help="largest angle between stream and inverse normal, degrees (default 30)")
    p.add_argument("--clearance", type=float, default=t.clearance, metavar="M",
                   help="clearance of arm and nozzle to the cloud, metres (default 0.03)")


def task_from_args(args: argparse.Namespace) -> TaskParams:
    return TaskParams(standoff_min=args.standoff[0], standoff_nominal=args.standoff[1],
                      standoff_max=args.standoff[2], max_angle=math.radians(args.max_angle),
                      clearance=args.clearance)
