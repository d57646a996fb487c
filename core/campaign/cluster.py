"""Candidate bases tried on a Dask distributed cluster.

Dask rather than Ray, by measurement on this 2-core machine: a local Dask cluster of 2 worker
processes starts in 1.7 s against Ray's 8.1 s, and installs in 142 MB against 364 MB; per task
Ray is faster (200 trivial tasks in 0.28 s against 0.47 s), which does not matter for jobs of a
tenth of a second to seconds each. The robot and the collision model are scattered to every
worker once and kept there; each job moves the robot to its base, so a worker runs one job at a
time (a lock per worker process; start workers with one thread each to use every core).
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np

from sldseg.core.robot.environment import Environment
from sldseg.core.robot.model import Robot
from sldseg.core.robot.poses import Discs, Poses, select_poses

_LOCK = threading.Lock()  # in a worker process: one job at a time moves its robot


def _select_on_worker(robot: Robot, env: Environment, T_world_base: np.ndarray, centres: np.ndarray,
                      normals: np.ndarray, task, solver) -> Poses:
    with _LOCK:
        robot.T_world_base = T_world_base
        return select_poses(Discs(centres, normals), robot, env, task, solver)


def select_on_cluster(address: str, robot: Robot, env: Environment, jobs: list[tuple[np.ndarray, ...]], task, solver,
                      progress: Callable[[float], None] | None = None, timeout: float = 10.0) -> list[Poses]:
    """`select_poses` of each job (T_world_base (4, 4), centres (m, 3), normals (m, 3)) on the Dask
    scheduler at `address` (e.g. "tcp://10.0.0.5:8786"), in order. progress gets the share of jobs
    done; an exception it raises cancels the rest. Raises ValueError if no scheduler answers there
    within `timeout` (s)."""
    from distributed import Client, as_completed

    try:
        client = Client(address, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"no Dask scheduler answers at {address}: {exc}") from None
    try:
        robot_f = client.scatter(robot, broadcast=True, hash=False)
        env_f = client.scatter(env, broadcast=True, hash=False)
        futures = [client.submit(_select_on_worker, robot_f, env_f, T, c, n, task, solver, pure=False)
                   for T, c, n in jobs]
        try:
            for done, _ in enumerate(as_completed(futures), start=1):
                if progress is not None:
                    progress(done / len(futures))
        except BaseException:
            client.cancel(futures)
            raise
        return client.gather(futures)
    finally:
        client.close()
