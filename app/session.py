"""A working session: the cloud, robot and parameters a user is tuning, and the latest result.

No viser here: the server gives the session three callbacks (publish a result, notify the user,
show progress) and the session runs the pipeline on its own worker thread. The newest request
always wins: a request made while a job runs supersedes it, the running job stops at its next
progress report, and a superseded result is never published. A cloud that cannot be read is
reported and leaves the previous cloud and result in place.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.cloud import Cloud, load_cloud
from core.params import Params
from core.pipeline import Pipeline, Result
from core.placement import suggest_base
from core.robot import Robot
from core.task import TaskParams

log = logging.getLogger(__name__)


class Superseded(Exception):
    """Raised inside a job when a newer request has been made."""


@dataclass(frozen=True)
class Request:
    """A change the user asked for; each field None means 'as before'."""

    cloud_path: Path | None = None
    params: Params | None = None
    task: TaskParams | None = None
    T_world_base: np.ndarray | None = None


@dataclass(frozen=True)
class Published:
    """A result as shown to the user, with the cloud it belongs to."""

    generation: int
    cloud: Cloud
    cloud_path: Path
    result: Result
    T_world_base: np.ndarray
    task: TaskParams


def base_pose_for(cloud_path: Path) -> np.ndarray | None:
    """The robot base stored beside a cloud (``NAME.base.json`` with ``T_world_base``), if any."""
    sidecar = cloud_path.with_suffix(".base.json")
    if not sidecar.is_file():
        return None
    try:
        T = np.asarray(json.loads(sidecar.read_text())["T_world_base"], dtype=np.float64)
    except (ValueError, KeyError, TypeError) as exc:
        log.warning("%s: ignored (%s)", sidecar, exc)
        return None
    return T if T.shape == (4, 4) else None


class Session:
    """Runs the newest request on a worker thread and publishes its result."""

    def __init__(self, publish: Callable[[Published], None], notify: Callable[[str, str], None],
                 progress: Callable[[str, float], None] = lambda stage, fraction: None,
                 robot: Robot | None = None, params: Params = Params(), task: TaskParams = TaskParams(),
                 pair_radius: float = 0.5) -> None:
        """publish(published) shows a result; notify(title, message) tells the user something
        went wrong; progress(stage, fraction) shows work in progress. ``pair_radius`` (m) is
        the largest τd the sliders offer: pairs are cached up to it."""
        self._publish = publish
        self._notify = notify
        self._progress = progress
        self.robot = robot or Robot.default()
        self.params = params
        self.task = task
        self.pair_radius = pair_radius
        self._lock = threading.Condition()
        self._generation = 0
        self._done_generation = 0
        # Everything the user asked for so far, merged: the worker always computes all of it,
        # so a superseded job loses nothing the user set.
        self._desired = Request(params=params, task=task)
        self._busy = False
        self._pipeline: Pipeline | None = None
        self._cloud_path: Path | None = None
        self.latest: Published | None = None
        self._worker = threading.Thread(target=self._run_forever, name="sldseg-session", daemon=True)
        self._worker.start()

    # ---- requests (any thread) ---------------------------------------------------------
    def submit(self, request: Request) -> int:
        """Ask for a new result; returns its generation number."""
        with self._lock:
            self._generation += 1
            self._desired = _merge(self._desired, request)
            self._lock.notify_all()
            return self._generation

    def wait_idle(self, timeout: float = 60.0) -> bool:
        """Block until the newest request has been handled; False on timeout."""
        with self._lock:
            return self._lock.wait_for(lambda: self._done_generation == self._generation and not self._busy,
                                       timeout)

    @property
    def generation(self) -> int:
        return self._generation

    # ---- the worker ------------------------------------------------------------------------
    def _run_forever(self) -> None:
        while True:
            with self._lock:
                self._lock.wait_for(lambda: self._generation != self._done_generation)
                request, generation = self._desired, self._generation
                self._busy = True
            try:
                published = self._run(request, generation)
                with self._lock:
                    if published is not None and generation == self._generation:
                        self.latest = published
                    else:
                        published = None
                if published is not None:
                    self._publish(published)
            except Superseded:
                pass
            except Exception as exc:  # a bug must reach the user, not kill the worker
                log.exception("job %d failed", generation)
                self._notify("Computation failed", f"{type(exc).__name__}: {exc}")
            finally:
                with self._lock:
                    self._busy = False
                    self._done_generation = max(self._done_generation, generation)
                    self._lock.notify_all()

    def _check(self, generation: int) -> None:
        if generation != self._generation:
            raise Superseded

    def _run(self, request: Request, generation: int) -> Published | None:
        new_cloud = request.cloud_path is not None and request.cloud_path != self._cloud_path
        if new_cloud and not self._open_cloud(request.cloud_path, request.params or self.params, generation):
            return None
        if self._pipeline is None:
            return None
        params = request.params or self.params
        task = request.task or self.task
        # A new cloud comes with its own base (stored beside it, or suggested).
        if not new_cloud and request.T_world_base is not None:
            self._pipeline.set_base(request.T_world_base)
        self._pipeline.set_task(task)

        def report(stage: str, fraction: float) -> None:
            self._check(generation)
            self._progress(stage, fraction)

        result = self._pipeline.run(params, progress=report)
        self.params, self.task = params, task
        self._check(generation)
        return Published(generation=generation, cloud=self._pipeline.cloud, cloud_path=self._cloud_path,
                         result=result, T_world_base=self.robot.T_world_base.copy(), task=task)

    def _open_cloud(self, path: Path, params: Params, generation: int) -> bool:
        """Load a cloud and place the robot for it; on failure tell the user and keep the old one."""
        self._progress("loading", 0.0)
        try:
            cloud = load_cloud(path, n_min=params.n_min)
        except ValueError as exc:
            self._notify("Cannot open the cloud", str(exc))
            with self._lock:  # forget the unreadable cloud, keep everything else asked for
                if self._desired.cloud_path == path:
                    self._desired = dataclasses.replace(self._desired, cloud_path=self._cloud_path)
            return False
        self._check(generation)
        T = base_pose_for(path)
        if T is None:
            from core.sld import generate_slds

            self._progress("placing the robot", 0.0)
            slds = generate_slds(cloud.points, cloud.normals, params)
            T, _ = suggest_base(slds.centres, slds.normals, self.robot, cloud.points, self.task)
            self._check(generation)
        with self._lock:  # the previous cloud's base means nothing for this one
            self._desired = dataclasses.replace(self._desired, T_world_base=None)
        self.robot.T_world_base = T
        self._pipeline = Pipeline(cloud, self.robot, self.task, pair_radius=self.pair_radius)
        self._cloud_path = path
        return True


def _merge(old: Request | None, new: Request) -> Request:
    """A pending request updated by a newer one: newer fields win, unset fields are kept."""
    if old is None:
        return new
    return dataclasses.replace(old, **{f.name: getattr(new, f.name) for f in dataclasses.fields(new)
                                       if getattr(new, f.name) is not None})
