"""Candidate robot bases along a rail."""

from __future__ import annotations

import math

import numpy as np

from sldseg.core.robot.model import base_pose


class RailError(ValueError):
    """A rail or spacing that gives no usable bases."""


def rail_bases(start: np.ndarray, end: np.ndarray, spacing: float, towards: np.ndarray,
               yaw: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Upright bases T_world_base (k, 4, 4) every `spacing` (m) or less from `start` to `end` (3,) m,
    both ends included, and each base's distance along the rail (k,) m.

    Each base faces, in the ground plane, the side of the rail that `towards` (3,) (e.g. the
    SLDs' centroid) is on, square to the rail, unless `yaw` (rad, about world z) is given.
    """
    start, end = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    if start.shape != (3,) or end.shape != (3,) or not (np.isfinite(start).all() and np.isfinite(end).all()):
        raise RailError(f"rail ends must be finite 3-vectors, got {start!r} and {end!r}")
    if not (math.isfinite(spacing) and spacing > 0):
        raise RailError(f"base spacing must be a positive number of metres, got {spacing!r}")
    length = float(np.linalg.norm(end - start))
    n = max(2, math.ceil(length / spacing) + 1) if length > 0 else 1
    along = np.linspace(0.0, length, n)
    if yaw is None:
        d = end - start
        if math.hypot(d[0], d[1]) < 1e-9:
            raise RailError("a vertical or zero-length rail needs --yaw")
        normal = np.array([-d[1], d[0]]) / math.hypot(d[0], d[1])
        side = np.asarray(towards, dtype=np.float64)[:2] - (start[:2] + end[:2]) / 2
        if normal @ side < 0:
            normal = -normal
        yaw = math.atan2(normal[1], normal[0])
    unit = (end - start) / length if length > 0 else np.zeros(3)
    bases = np.stack([base_pose(*(start + a * unit), yaw) for a in along])
    return bases, along
