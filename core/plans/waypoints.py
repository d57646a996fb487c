"""The exported plan flattened to arrays in execution order, and the check that it fits a robot.

Every writer of a robot program (KRL, ROS 2, CSV) starts from ``plan_waypoints`` so all three
walk the same waypoints with the same stream state and times.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sldseg.core.errors import SldsegError
from sldseg.core.robot.model import Robot


@dataclasses.dataclass(frozen=True)
class Waypoints:
    """The plan's waypoints in execution order (n of them)."""

    q: np.ndarray
    """(n, 6) joint angles (rad)."""
    t_s: np.ndarray
    """(n,) time the spot finishes each waypoint (s from the start)."""
    stream_on: np.ndarray
    """(n,) True where the stream stays on from the previous waypoint (False at each run's first)."""
    run: np.ndarray
    """(n,) run index."""
    segment: np.ndarray
    """(n,) segment of each waypoint (-1 for isolated SLDs)."""
    sld_id: np.ndarray
    """(n,) SLD id."""
    centres: np.ndarray
    """(n, 3) spot centres in the world (cloud) frame (m)."""
    normals: np.ndarray
    """(n, 3) unit surface normals in the world frame."""

    def __len__(self) -> int:
        return len(self.t_s)

    def run_slices(self) -> list[slice]:
        """One slice per run, in order."""
        starts = np.flatnonzero(~self.stream_on).tolist()
        return [slice(a, b) for a, b in zip(starts, [*starts[1:], len(self)])]


def plan_waypoints(plan: dict) -> Waypoints:
    """The runs of a loaded plan dict as flat arrays."""
    runs = plan["runs"]
    sizes = [len(r["sld_ids"]) for r in runs]
    if not sum(sizes):
        raise SldsegError("the plan has no waypoints")

    def cat(key: str, width: int) -> np.ndarray:
        return np.concatenate([np.asarray(r[key], dtype=np.float64).reshape(-1, width) for r in runs])

    first = np.zeros(sum(sizes), dtype=bool)
    first[np.cumsum([0, *sizes[:-1]])] = True
    q = cat("q", 6)
    if not np.isfinite(q).all():
        raise SldsegError("the plan has waypoints without a pose")
    return Waypoints(
        q=q, t_s=cat("t_s", 1)[:, 0], stream_on=~first,
        run=np.repeat([r["run"] for r in runs], sizes), segment=np.repeat([r["segment"] for r in runs], sizes),
        sld_id=np.concatenate([np.asarray(r["sld_ids"], dtype=np.int64) for r in runs]),
        centres=cat("centres", 3), normals=cat("normals", 3))


def plan_vias(plan: dict) -> dict[tuple[int, int], np.ndarray]:
    """The via points of a loaded plan's planned links: (start, end) positions in execution order
    (-1: HOME) → (m, 6) rad (`motion.Program.vias`); empty for a plan without planned links."""
    out = {}
    for link in plan.get("links", []):
        key = (int(link["start"]), int(link["end"]))
        if key in out:
            raise SldsegError(f"the plan has two links from {key[0]} to {key[1]}")
        out[key] = np.asarray(link["q"], dtype=np.float64).reshape(-1, 6)
    return out


#: How far (rad, rad/s) a plan's recorded joint limits may differ from the loaded robot's: the file's
#: rounding of the same URDF values, nothing more.
LIMITS_AGREE = 1e-9


def check_robot(plan: dict, robot: Robot, source: str) -> None:
    """Raise ValueError naming ``source`` and the field unless the plan's robot (its URDF's name, joint
    names, tool frame, joint limits and speed limits) is ``robot``: a program is checked against the
    loaded robot's limits, and a plan recording others was made for another robot (or tampered with)."""
    mine = plan.get("robot", {})
    loaded = {"urdf": robot.urdf_path.name, "joint_names": list(robot.joint_names), "tool_frame": robot.tool_frame}
    for key, value in loaded.items():
        if _as_list(mine.get(key)) != value:
            raise SldsegError(f"{source}: plan is for robot {key} {mine.get(key)!r}, the loaded robot has {value!r}")
    limits = {"lower_rad": robot.lower, "upper_rad": robot.upper, "velocity_limit_rad_s": robot.velocity_limit}
    for key, value in limits.items():
        if key not in mine and key == "velocity_limit_rad_s":  # optional in the schema
            continue
        recorded = np.asarray(mine.get(key), dtype=np.float64)
        if recorded.shape != value.shape or not np.all(np.abs(recorded - value) <= LIMITS_AGREE):
            raise SldsegError(f"{source}: plan's robot.{key} {np.round(recorded, 6).tolist()} are not the loaded "
                              f"robot's {np.round(value, 6).tolist()}: it was made for another robot or edited")
    # The plan was timed with its rates: joints faster than the robot's own limits make times it cannot
    # keep (a rate rounded in the file, 1e-4 over, makes no time it cannot).
    rates = np.asarray(plan.get("rates", {}).get("velocity_limit_rad_s", robot.velocity_limit), dtype=np.float64)
    if rates.shape != (6,) or np.any(rates > robot.velocity_limit * (1 + 1e-4)):
        raise SldsegError(f"{source}: plan's rates.velocity_limit_rad_s {np.round(rates, 3).tolist()} exceed the "
                          f"loaded robot's {np.round(robot.velocity_limit, 3).tolist()}: its times cannot be kept")


def _as_list(value):
    """Tuples and lists compare as lists."""
    return list(value) if isinstance(value, (list, tuple)) else value
