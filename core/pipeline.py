"""The method end to end, each stage cached by the parameters it depends on.

cloud ─▶ SLDs (μ, n_min, planarity, seed) ─▶ poses (+ robot base, task) ─▶ pair criteria
(+ pair radius; + the partition test, the first time ``separate_across_surfaces`` is on) ─▶
labels and plans (+ τθ, τd, τp, τq, combined graphs, the partition switch, plan parameters)

Moving a τ or the partition switch re-runs only the last stage; moving μ re-runs everything
after the cloud; moving the robot's base re-runs poses onward. A ``Pipeline`` holds one cloud and one robot; it is
not thread-safe (the app runs one at a time per session).

Normals of unknown side: when the cloud has no normals (``Cloud.normals is None``), SLD
generation gives signs that agree between neighbours but whose overall sign is arbitrary (and
changes with μ), so the SLDs stay independent of the base and the pose stage, which knows the
base, turns them towards it (`sldseg.core.clouds.orient.orient_towards`: smooth patches flipped
as a whole by the majority facing the base). Those normals are used by pose selection, graphs
and plans, and are the ones the `Result`'s SLDs carry. On the bundled scenes without their
normals this gives the file's signs on every SLD at μ 30-60 mm, and the same posed counts.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from sldseg.core.adjacency import PairSet
from sldseg.core.clouds.cloud import Cloud, thinned
from sldseg.core.clouds.orient import orient_towards
from sldseg.core.clouds.sld import SLDs, generate_slds
from sldseg.core.errors import SldsegError
from sldseg.core.params import Params
from sldseg.core.plans.coverage import CoverageReport, facing_normals, plan_coverage, point_areas
from sldseg.core.plans.executable import Executable, executable_plan
from sldseg.core.plans.links import LinkParams
from sldseg.core.plans.motion import MotionParams
from sldseg.core.plans.pass_plan import pass_waypoints
from sldseg.core.plans.plan import Plan, PlanParams, plan_blasting
from sldseg.core.robot.environment import Environment
from sldseg.core.robot.model import Robot
from sldseg.core.robot.placed import PlacedRobot, check_base
from sldseg.core.robot.pose_pool import PosePool
from sldseg.core.robot.poses import Poses, SolverParams, select_poses
from sldseg.core.robot.task import TaskParams
from sldseg.core.segments.barriers import BarrierParams
from sldseg.core.segments.clustering import cluster
from sldseg.core.segments.graphs import PairCriteria, combined_edges, pair_criteria, with_barriers

#: Params fields that SLD generation depends on; the others only affect graphs.
SLD_FIELDS = ("radius", "n_min", "min_planarity", "plane_tolerance", "seed_attempts", "seed")

#: Most cloud points the coverage is evaluated at: a seeded random subset of larger clouds
#: (``thinned``, the same points the app previews), so its shares are estimates there.
COVERAGE_POINTS = 1_000_000

#: Most cloud points the partition test looks at: a seeded random subset of larger clouds, still
#: denser than its 8 mm reach (a 5M-point scan of a 3 m × 2 m wall thinned to 1M: 2.4 mm apart).
BARRIER_POINTS = 1_000_000

Progress = Callable[[str, float], None]
"""Called with a stage name and its completed fraction in [0, 1]."""


@dataclass(frozen=True)
class Result:
    """Everything one run of the pipeline produced."""

    params: Params
    slds: SLDs
    """The SLDs as used: for a cloud without normals, their normals face the robot's base."""
    poses: Poses
    criteria: PairCriteria
    edges: tuple[np.ndarray, np.ndarray]
    """The combined graph B: (k,) arrays i < j of its edges."""
    labels: np.ndarray
    """(m,) segment labels: 0.. by size, ISOLATED (-1), NO_POSE (-2)."""
    plan: Plan
    seconds: dict[str, float]
    """Wall time of each stage that ran (cached stages are absent)."""
    coverage: CoverageReport | None = None
    """Blast coverage of the default plan, when the routing solver's plans were asked for, over
    the cloud's points ``thinned(n, COVERAGE_POINTS)`` (all of them up to a million)."""
    only_key: object = None
    """The ``key`` of the `SLDFilter` that chose the SLDs, None if they are all of the cloud's."""
    executable: Executable | None = None
    """The default plan made into a program the controller can run, and its replay
    (`Pipeline.executable`); None until asked for. ``plan`` and ``coverage`` are then of it."""

    @property
    def n_segments(self) -> int:
        return int(self.labels.max(initial=-1) + 1)

    @property
    def n_isolated(self) -> int:
        return int(np.count_nonzero(self.labels == -1))


class SLDFilter(Protocol):
    """Which of a cloud's SLDs a pipeline poses and plans (a campaign station's share)."""

    key: object
    """Hashable; the same key means the same choice."""

    def ids(self, slds: SLDs) -> np.ndarray:
        """(k,) ascending ids of the chosen SLDs."""


class Pipeline:
    """Runs and caches the method's stages for one cloud and one robot."""

    def __init__(self, cloud: Cloud, robot: Robot, T_world_base: np.ndarray, task: TaskParams = TaskParams(),
                 solver: SolverParams = SolverParams(), plan_params: PlanParams = PlanParams(),
                 pair_radius: float = 0.0, environment: Environment | None = None,
                 barriers: BarrierParams | None = None, pose_workers: int = 1) -> None:
        """``robot`` stands at ``T_world_base`` (4, 4) in the cloud's frame (`set_base` moves it).
        ``pair_radius`` (m): candidate pairs are kept up to max(τd, pair_radius), so that
        raising τd up to it needs no new KD-tree query. ``environment``: the cloud's collision
        model if the caller has one (it is built from the cloud at the first pose stage otherwise).
        ``barriers``: geometry of the test ``Params.separate_across_surfaces`` applies (None: the
        defaults), run once per pose set on every candidate pair, the first time the rule is on.
        ``pose_workers``: processes for pose selection (the same poses for any number); above 1 they
        are started the first time a cloud has more than one part (`SolverParams.region_slds`) and
        kept until `close()`."""
        self.cloud = cloud
        self.environment = environment
        self.robot = robot
        self.T_world_base = check_base(T_world_base)
        self.task = task
        self.solver = solver
        self.plan_params = plan_params
        self.pair_radius = float(pair_radius)
        if not isinstance(pose_workers, int) or pose_workers < 1:
            raise SldsegError(f"pose_workers must be a positive integer, got {pose_workers!r}")
        self.pose_workers = pose_workers
        self._pose_pool: PosePool | None = None
        self.only: SLDFilter | None = None
        """The SLDs posed and planned, None: every one."""
        self._slds: tuple[tuple, SLDs] | None = None
        self._poses: tuple[tuple, SLDs, Poses] | None = None
        self._criteria: tuple[tuple, PairCriteria] | None = None
        self._result: tuple[tuple, Result] | None = None
        self._executable: tuple[tuple, Result] | None = None
        self.barriers = barriers or BarrierParams()
        self._barriers_of: BarrierParams | None = None
        """The geometry the cached criteria's ``blocked`` was computed with."""

    def use_pose_workers(self, n: int) -> None:
        """Run pose selection in n processes from now on (the poses do not change)."""
        if not isinstance(n, int) or n < 1:
            raise SldsegError(f"pose_workers must be a positive integer, got {n!r}")
        if n != self.pose_workers:
            self.close()
            self.pose_workers = n

    def close(self) -> None:
        """Stop the pose worker processes, if any were started (a later run starts them again)."""
        if self._pose_pool is not None:
            self._pose_pool.close()
            self._pose_pool = None

    def reuse_poses(self, params: Params, slds: SLDs, poses: Poses) -> None:
        """Take ``slds`` (made with ``params``) and ``poses``, selected for them at this pipeline's
        base with this pipeline's task and solver, as the SLD and pose stages' results (a campaign
        poses each station's share of a span before planning it)."""
        self._slds = (sld_key(params), slds)
        self._poses = (self._poses_key(sld_key(params)), slds, poses)

    def reuse_slds(self, params: Params, slds: SLDs) -> None:
        """Take ``slds``, made by ``generate_slds`` from this cloud with ``params``, as the SLD
        stage's result (the app places the robot by them before the pipeline runs)."""
        self._slds = (sld_key(params), slds)

    def set_base(self, T_world_base: np.ndarray) -> None:
        """Stand the robot at T_world_base (4, 4) in the cloud's frame; poses are recomputed next run."""
        self.T_world_base = check_base(T_world_base)

    def set_task(self, task: TaskParams) -> None:
        self.task = task

    def set_only(self, only: SLDFilter | None) -> None:
        """Pose and plan only the SLDs ``only`` chooses (None: all); poses are recomputed next run
        unless the choice is the same (equal ``key``)."""
        self.only = only

    def _poses_key(self, slds_key: tuple) -> tuple:
        only = None if self.only is None else self.only.key
        return slds_key, self.T_world_base.tobytes(), self.task, self.solver, only

    def run(self, params: Params = Params(), progress: Progress | None = None, optimise: bool = True,
            cancelled: Callable[[], bool] | None = None) -> Result:
        """Run what the parameters require, reusing every stage whose inputs did not change.

        ``optimise=False`` leaves out the routing solver's plans (seconds at thousands of
        SLDs), so that a τ change answers at once; a second call with ``optimise=True`` adds
        them, reusing every other stage. ``cancelled`` stops the routing solver early once it
        returns True; the progress report after the plans then lets the caller abandon the run
        (an exception it raises keeps the cut-short plans out of the cache).
        """
        report = progress or (lambda stage, fraction: None)
        seconds: dict[str, float] = {}

        slds_key = sld_key(params)
        if self._slds is None or self._slds[0] != slds_key:
            report("slds", 0.0)
            t = time.perf_counter()
            self._slds = (slds_key, generate_slds(self.cloud.points, self.cloud.normals, params,
                                                  progress=lambda f: report("slds", f)))
            seconds["slds"] = time.perf_counter() - t

        poses_key = self._poses_key(slds_key)
        if self._poses is None or self._poses[0] != poses_key:
            report("poses", 0.0)
            t = time.perf_counter()
            slds = self._slds[1]
            if self.only is not None:
                slds = slds.take(self.only.ids(slds))
            if self.cloud.normals is None:  # no known side: face the robot
                slds = facing_base(slds, self.T_world_base[:3, 3])
            if self.environment is None:
                self.environment = Environment(self.cloud.points, self.solver.octree_resolution)
            if self.pose_workers > 1 and self._pose_pool is None:
                self._pose_pool = PosePool(self.robot, self.environment, self.pose_workers)
            self._poses = (poses_key, slds, select_poses(slds, self.robot, self.T_world_base, self.environment,
                                                        self.task, self.solver,
                                                        progress=lambda f: report("poses", f),
                                                        workers=self._pose_pool or 1))
            seconds["poses"] = time.perf_counter() - t
        slds, poses = self._poses[1], self._poses[2]

        radius = max(params.tau_d, self.pair_radius)
        cached = self._criteria
        if cached is None or cached[0][0] != poses_key or cached[1].radius < params.tau_d:
            report("graphs", 0.0)
            t = time.perf_counter()
            self._criteria = ((poses_key, radius), pair_criteria(slds.centres, slds.normals, poses.q, radius))
            seconds["pairs"] = time.perf_counter() - t
        criteria = self._criteria[1]
        if params.separate_across_surfaces and (criteria.blocked is None or self._barriers_of != self.barriers):
            # Once per pose set, for every candidate pair: a τ change or the switch is a mask.
            report("barriers", 0.0)
            t = time.perf_counter()
            env = self.environment
            keep = thinned(len(env.points), BARRIER_POINTS)  # the collision model's tree, if all of them
            points, tree = (env.points, env.tree) if isinstance(keep, slice) else (env.points[keep], None)
            exits = nozzle_exits(self.robot.at(self.T_world_base), poses.q)
            criteria = with_barriers(criteria, points, slds.centres, slds.normals, exits, self.barriers, tree=tree,
                                     progress=lambda f: report("barriers", f))
            self._criteria, self._barriers_of = (self._criteria[0], criteria), self.barriers
            seconds["barriers"] = time.perf_counter() - t

        result_key = (self._criteria[0], params, self.plan_params, optimise, self._barriers_of)
        if self._result is not None and self._result[0] == result_key:
            return self._result[1]
        report("segments", 0.0)
        t = time.perf_counter()
        i, j = combined_edges(criteria, params)
        labels = cluster(criteria.n, i, j, posed=poses.ok)
        seconds["segments"] = time.perf_counter() - t
        report("optimising plans" if optimise else "plans", 0.0)
        t = time.perf_counter()
        blocked = stream_cuts(criteria)
        passes = None
        if optimise:  # the pass plan poses every waypoint: with the slower plans, not the quick answer
            report("passes", 0.0)
            passes = pass_waypoints(self.cloud.points, slds.point_labels, slds.centres, slds.normals, poses.q, labels,
                                    params.radius, self.plan_params.rates(params.radius, self.robot.velocity_limit,
                                                                          params.dose),
                                    self.robot.at(self.T_world_base), self.environment, self.task, self.solver,
                                    self.plan_params.passes, progress=lambda f: report("passes", f))
            seconds["passes"] = time.perf_counter() - t
        plan = plan_blasting(slds.centres, slds.normals, poses.q, labels, params, self.robot.velocity_limit,
                             self.plan_params, edges=(i, j), optimise=optimise, cancelled=cancelled, blocked=blocked,
                             passes=passes)
        seconds["plan"] = time.perf_counter() - t - seconds.get("passes", 0.0)
        report("plans", 1.0)
        coverage = None
        if optimise:  # every plan's coverage, which chooses the default; the quick first answer goes without
            t = time.perf_counter()
            reports = plans_coverage(self.cloud, plan, slds, poses, labels, report)
            plan = plan.with_coverage({name: r.summary() for name, r in reports.items()})
            coverage = reports[plan.default]
            seconds["coverage"] = time.perf_counter() - t
        report("done", 1.0)
        result = Result(params=params, slds=slds, poses=poses, criteria=criteria, edges=(i, j), labels=labels,
                        plan=plan, seconds=seconds, coverage=coverage, only_key=poses_key[-1])
        self._result = (result_key, result)
        return result


    def executable(self, result: Result, progress: Progress | None = None, motion: MotionParams | None = None,
                   links: LinkParams | None = None) -> Result:
        """`executable_result` of `result` (this pipeline's latest) with this pipeline's cloud, robot,
        base, environment and pose workers; cached, so asking again for the same result costs nothing."""
        if result.executable is not None:
            return result
        if self._result is None or self._result[1] is not result:
            raise SldsegError("Pipeline.executable takes this pipeline's latest result")
        key = (self._result[0], motion, links)
        if self._executable is None or self._executable[0] != key:
            if self.pose_workers > 1 and self._pose_pool is None:  # the five plans in parallel
                self._pose_pool = PosePool(self.robot, self.environment, self.pose_workers)
            made = executable_result(result, self.cloud, self.robot, self.T_world_base, self.environment, self.task,
                                     progress, motion, links, workers=self._pose_pool)
            self._executable = (key, made)
        return self._executable[1]


def plans_coverage(cloud: Cloud, plan: Plan, slds: SLDs, poses: Poses, labels: np.ndarray,
                   report: Progress) -> dict[str, CoverageReport]:
    """The blast coverage of every plan of `plan` over the cloud's points ``thinned(n, COVERAGE_POINTS)``,
    by one spot model: name → report."""
    keep = thinned(len(cloud.points), COVERAGE_POINTS)
    points, point_labels = cloud.points[keep], slds.point_labels[keep]
    normals = facing_normals(points, None if cloud.normals is None else cloud.normals[keep], point_labels,
                             slds.centres, slds.normals)
    out, names = {}, list(plan.schedules)
    area = point_areas(points, plan.rates.radius)  # the same for every plan
    for k, name in enumerate(names):
        report("coverage", k / len(names))
        waypoints = plan.schedules[name].waypoints(slds.centres, slds.normals, poses.q, labels)
        out[name] = plan_coverage(points, waypoints, point_labels, labels, poses.ok, plan.rates.radius,
                                  plan.rates.spot_speed, plan.rates.first_disc_s, normals,
                                  progress=lambda f, k=k: report("coverage", (k + f) / len(names)),
                                  target=plan.rates.target, area=area)
    report("coverage", 1.0)
    return out


def executable_result(result: Result, cloud: Cloud, robot: Robot, T_world_base: np.ndarray, env: Environment,
                      task: TaskParams, progress: Progress | None = None, motion: MotionParams | None = None,
                      links: LinkParams | None = None, workers: PosePool | None = None) -> Result:
    """`result` with every plan made into a program the controller can run by the same rules
    (`executable.executable_plan`: runs split where a ``LIN`` cannot keep the planned joints, failing
    links planned around the steel, all re-costed), every plan's coverage recomputed and the default
    chosen again by it (if it had one), and the default's replay in ``executable``. ``motion``
    defaults to the check at the task's clearance. Reads the shared `env` only, so it may run beside
    the pipeline's own thread. A plan without waypoints (a cloud with no SLD posed) comes back as it
    is, its ``executable`` None."""
    if result.executable is not None or not len(result.plan.chosen.order):  # a plan with no waypoints runs nothing
        return result
    motion = motion or MotionParams(clearance=task.clearance, sample_step=task.clearance / 2)
    report = progress or (lambda stage, fraction: None)
    t = time.perf_counter()
    reports: dict[str, CoverageReport] = {}
    spent = {"coverage": 0.0}

    def cover(runnable: Plan) -> dict[str, dict]:  # the runnable plans' times move the dose
        started = time.perf_counter()
        reports.update(plans_coverage(cloud, runnable, result.slds, result.poses, result.labels, report))
        spent["coverage"] = time.perf_counter() - started
        return {name: r.summary() for name, r in reports.items()}

    plan, made = executable_plan(result.plan, result.slds.centres, result.poses.q, robot, T_world_base, env,
                                 motion=motion, links=links, workers=workers,
                                 progress=lambda stage, f: report(f"program: {stage}", f),
                                 coverage=cover if result.coverage is not None else None)
    seconds = {**result.seconds, "program": time.perf_counter() - t - spent["coverage"]}
    coverage = reports.get(plan.default)
    if coverage is not None:
        seconds["coverage"] = spent["coverage"]
    report("done", 1.0)
    return replace(result, plan=plan, coverage=coverage, executable=made, seconds=seconds)


def stream_cuts(criteria: PairCriteria) -> PairSet | None:
    """The stream rule's cut pairs of ``criteria``: those another surface separates (the partition
    test's, when it ran), and a plate's two faces (SLDs facing away from each other); None: none."""
    cut = criteria.blocked
    if criteria.facing_away is not None and criteria.facing_away.any():
        cut = criteria.facing_away if cut is None else cut | criteria.facing_away
    return None if cut is None else PairSet(criteria.i[cut], criteria.j[cut], criteria.n)


def sld_key(params: Params) -> tuple:
    """The values of the ``SLD_FIELDS`` of ``params``: equal keys give the same SLDs."""
    return tuple(getattr(params, f) for f in SLD_FIELDS)


def facing_base(slds: SLDs, base: np.ndarray) -> SLDs:
    """A copy of ``slds`` whose normals of unknown sign face the robot's base (3,) m.

    Patches rather than single SLDs are flipped (`orient_towards`), linking SLDs within 2μ
    as SLD generation does: a disc whose plane passes near the base (a stiffener rib seen
    edge-on, the far end of a curved plate) follows its patch instead of a cosine near
    zero. Signs matching the file's, on the bundled scenes stripped of normals, μ 30-80 mm:
    per-SLD flips 88-92 % on the girder (its ribs), whole connected components 87-93 % on
    the channel, patches 100 % on all but 5 discs at μ 80 mm (tops of the channel's upper
    flanges, which the scanner saw from above, not from the base's side).
    """
    if len(slds) == 0:
        return slds
    return replace(slds, normals=orient_towards(slds.centres, slds.normals, base, link_radius=2.0 * slds.radius))


def nozzle_exits(arm: PlacedRobot, q: np.ndarray) -> np.ndarray:
    """(m, 3) m nozzle exit of each pose q (m, 6) rad in the cloud's frame, NaN rows where q is."""
    return arm.fk_many(q)[:, :3, 3].copy()


def robot_description(robot: Robot, T_world_base: np.ndarray) -> dict:
    """What a plan file records of the robot standing at T_world_base (4, 4) (no local paths: the
    URDF's file name only)."""
    return {
        "urdf": robot.urdf_path.name,
        "tool_frame": robot.tool_frame,
        "joint_names": list(robot.joint_names),
        "T_world_base": np.asarray(T_world_base, dtype=np.float64).tolist(),
        "lower_rad": robot.lower.tolist(),
        "upper_rad": robot.upper.tolist(),
        "velocity_limit_rad_s": robot.velocity_limit.tolist(),
    }

