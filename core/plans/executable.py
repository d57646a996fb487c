"""A plan made into a program the controller can run as it is, and proven so by replaying it.

Three steps, each judged by the motion check (`motion`), in this order:

1. **Runs keep the planned configuration** (`split_runs`). Each run's ``LIN`` moves are replayed
   from the joints the arm really has. Where one would fail (contact, self-collision, a joint limit,
   a joint over its speed limit at the planned pace, |A5| under the wrist margin, the TCP line not
   followed, or an end more than ``MotionParams.deviation`` off the planned joints) the run is split
   there: a halt and a ``PTP`` link to the planned joints, which also restores the configuration
   for the rest of the run.
2. **Links planned around the steel.** Every joint-space motion (the approach from HOME, the links
   at halts, the retreat) whose straight joint-linear move fails the check is replanned by
   `links.plan_links` (OMPL) and runs through its via points.
3. **Costed by the one model.** The split schedule with its planned links is re-timed and costed
   by `cost.timed_cost` (a planned link costs its rest-to-rest moves through its via points); the
   default is chosen again from the runnable plans (by their coverage, when the caller gives it).

The replay of the result is the checks that made it, each motion from the joints the arm really
has (a ``LIN``'s end, a ``PTP``'s target), so it is `motion.check_program`'s replay of the program
(a test compares the two); `Executable.problems` lists what is still wrong. A program with problems
is not to be written (`sldseg export`, which replays the written file again, refuses it).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sldseg.core.plans.cost import Rates, timed_cost
from sldseg.core.plans.links import LinkParams, plan_links
from sldseg.core.plans.motion import (
    MotionParams,
    Program,
    Transition,
    lin_transition,
    program_transitions,
    ptp_transition,
    reach_radii,
)
from sldseg.core.plans.plan import Plan, Schedule, choose_default
from sldseg.core.robot.environment import Environment
from sldseg.core.robot.model import Robot
from sldseg.core.robot.pose_pool import PosePool

Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class Executable:
    """A schedule made runnable, and the replay that shows it is."""

    schedule: Schedule
    """The schedule with its runs split where a ``LIN`` cannot keep the planned joints, re-timed and
    re-costed with its planned links (the order is unchanged)."""
    program: Program
    """What the controller is told: the schedule's waypoints from and back to HOME, through the
    planned links' via points."""
    transitions: tuple[Transition, ...]
    """The replay of ``program``, one per motion."""
    splits: int
    """Runs split because a ``LIN`` could not keep the planned joints."""
    planned: int
    """Joint-space motions that failed straight and were planned around the steel."""
    unplanned: tuple[tuple[int, int, str], ...]
    """(start, end, reason) of joint-space motions that failed straight and could not be planned."""
    params: MotionParams
    seconds: dict[str, float]
    """Compute time of each step (s): "split" (the LIN replay), "links" (every joint-space move checked,
    the failing ones planned)."""

    def problems(self) -> list[tuple[Transition, list[str]]]:
        """Every motion of the replay with something wrong, and what; empty when it may be run."""
        return [(t, found) for t in self.transitions if (found := t.problems(self.params))]


def split_runs(robot: Robot, T_world_base: np.ndarray, env: Environment, q: np.ndarray, t_s: np.ndarray,
               stream_on: np.ndarray, params: MotionParams = MotionParams(), progress: Progress | None = None,
               cache: dict | None = None) -> tuple[np.ndarray, dict[int, Transition], np.ndarray]:
    """``stream_on`` (n,) bool with a halt wherever the ``LIN`` into that waypoint, replayed from the
    joints the arm has after the motions before it, would fail the check; q (n, 6) rad, t_s (n,) s.
    Also the replay of every ``LIN`` kept (waypoint k → its `Transition`) and the joints (n, 6) rad
    the arm has at each waypoint (a ``LIN``'s end, or exactly q where a ``PTP`` arrives).

    One pass in execution order: a halt ends with a ``PTP`` exactly at the planned joints, so a split
    also restarts the rest of the run from them. ``cache`` (a dict shared by calls for one robot, base,
    environment and params) keeps each replayed ``LIN`` by its exact start, target and duration: plans
    of the same discs share most of their steps.
    """
    cache = {} if cache is None else cache
    arm = robot.at(T_world_base)
    radii = reach_radii(robot)
    on = np.array(stream_on, dtype=bool)
    reached = np.array(q, dtype=np.float64)
    lins = {}
    for k in range(1, len(on)):
        if progress is not None and k % 200 == 0:
            progress("checking blasting runs", k / len(on))
        if on[k]:
            duration = float(t_s[k] - t_s[k - 1])
            key = (reached[k - 1].tobytes(), q[k].tobytes(), duration)
            if key not in cache:
                cache[key] = lin_transition(arm, env, reached[k - 1], q[k], duration, radii, params)
            lin = dataclasses.replace(cache[key], start=k - 1, end=k)
            if lin.problems(params):
                on[k] = False
            else:
                lins[k] = lin
                reached[k] = lin.q[-1]
    return on, lins, reached


def make_executable(schedule: Schedule, centres: np.ndarray, q: np.ndarray, rates: Rates, robot: Robot,
                    T_world_base: np.ndarray, env: Environment, *, continuous: np.ndarray | None = None,
                    motion: MotionParams = MotionParams(), links: LinkParams | None = None, workers=None,
                    progress: Progress | None = None, cache: dict | None = None) -> Executable:
    """`schedule` (over SLD centres (n, 3) m and poses q (n, 6) rad, costed with ``rates``) made into
    a program `robot` at T_world_base (4, 4) can run against `env`: split, planned, costed, and its
    replay assembled from the checks that made it (each motion from the joints the arm really has,
    as `motion.check_program` replays it). ``links`` defaults to ``LinkParams`` at the motion check's
    clearance and step; ``workers``: a `PosePool` to plan links in, or None; ``cache``: `split_runs`'."""
    links = links or LinkParams(clearance=motion.clearance, sample_step=motion.sample_step)
    if schedule.points is not None:  # a pass plan visits its own waypoints
        centres, q = schedule.points.centres, schedule.points.q
    order = schedule.order
    qw = q[order]
    seconds = {}
    started = time.perf_counter()
    on, lins, reached = split_runs(robot, T_world_base, env, qw, schedule.t_s, schedule.stream_on, motion, progress,
                                   cache)
    seconds["split"] = time.perf_counter() - started

    started = time.perf_counter()
    arm, radii = robot.at(T_world_base), reach_radii(robot)
    home = robot.home
    n = len(order)
    kinds = {(-1, 0): "approach", (n - 1, -1): "retreat"}
    moves = [(-1, 0), *((int(k) - 1, int(k)) for k in np.flatnonzero(~on[1:]) + 1), (n - 1, -1)]
    joint_moves, failing = {}, []
    for a, b in moves:
        qa, qb = (home if a < 0 else reached[a]), (home if b < 0 else qw[b])
        straight = ptp_transition(arm, env, kinds.get((a, b), "link"), [qa, qb], radii, motion, (a, b))
        joint_moves[(a, b)] = straight
        if straight.problems(motion):
            failing.append((a, b, qa, qb))
    paths = plan_links(robot, T_world_base, env, [(qa, qb) for _, _, qa, qb in failing], links, workers=workers,
                       progress=None if progress is None else (lambda f: progress("planning links", f)))
    vias = {(a, b): p.q[1:-1] for (a, b, _, _), p in zip(failing, paths) if p.ok}
    unplanned = tuple((a, b, p.reason) for (a, b, _, _), p in zip(failing, paths) if not p.ok)
    for (a, b), v in vias.items():
        qa, qb = (home if a < 0 else reached[a]), (home if b < 0 else qw[b])
        joint_moves[(a, b)] = ptp_transition(arm, env, kinds.get((a, b), "link"), [qa, *v, qb], radii, motion, (a, b))
    seconds["links"] = time.perf_counter() - started

    step_vias = {a: v for (a, b), v in vias.items() if a >= 0 and b >= 0}
    t_s, cost = timed_cost(order, on, centres, q, rates, continuous, step_vias, speed=schedule.speeds())
    split = Schedule(name=schedule.name, order=order, stream_on=on, t_s=t_s, cost=cost, points=schedule.points)
    program = Program(q=qw, t_s=t_s, stream_on=on, home=home, vias=vias)
    transitions = tuple(lins[end] if kind == "lin" else joint_moves[(start, end)]
                        for kind, start, end in program_transitions(program))
    splits = int(np.count_nonzero(np.asarray(schedule.stream_on) & ~on))
    return Executable(schedule=split, program=program, transitions=transitions, splits=splits, planned=len(vias),
                      unplanned=unplanned, params=motion, seconds=seconds)


def _executable_job(robot: Robot, env: Environment, T_world_base: np.ndarray, schedule: Schedule, centres: np.ndarray,
                    q: np.ndarray, rates: Rates, continuous: np.ndarray | None, motion: MotionParams,
                    links: LinkParams | None) -> Executable:
    """`make_executable` of one schedule in a `PosePool` worker (its own robot and environment)."""
    return make_executable(schedule, centres, q, rates, robot, T_world_base, env, continuous=continuous,
                           motion=motion, links=links)


def executable_plan(plan: Plan, centres: np.ndarray, q: np.ndarray, robot: Robot, T_world_base: np.ndarray,
                    env: Environment, *, continuous: np.ndarray | None = None, motion: MotionParams = MotionParams(),
                    links: LinkParams | None = None, workers=None, progress: Progress | None = None,
                    coverage: Callable[[Plan], dict[str, dict]] | None = None) -> tuple[Plan, Executable]:
    """Every schedule of `plan` made executable by the same rules (so the plan tables compare
    programs that can all be run), the default chosen again (`plan.choose_default`: by
    ``coverage(runnable plan)``, name → ``CoverageReport.summary()``, when given), and the default's
    `Executable`. ``workers``: a `PosePool` for this robot and environment, which makes the schedules
    in parallel (the same answer: link planning is seeded and counted)."""
    names = list(plan.schedules)
    if isinstance(workers, PosePool) and len(names) > 1:
        workers.check(robot, env)
        T = np.asarray(T_world_base, dtype=np.float64)
        jobs = [(T, plan.schedules[n], centres, q, plan.rates, continuous, motion, links) for n in names]
        sizes = [len(plan.schedules[n].order) for n in names]
        made = dict(zip(names, workers.map(_executable_job, jobs, sizes,
                                           None if progress is None else (lambda f: progress("plans", f)))))
    else:
        made, cache = {}, {}
        for i, name in enumerate(names):
            def step(stage: str, fraction: float, i: int = i, name: str = name) -> None:
                if progress is not None:
                    progress(f"{name}: {stage}", (i + fraction) / len(names))
            made[name] = make_executable(plan.schedules[name], centres, q, plan.rates, robot, T_world_base, env,
                                         continuous=continuous, motion=motion, links=links, progress=step,
                                         cache=cache)
    schedules = {name: e.schedule for name, e in made.items()}
    default, why = choose_default(schedules)
    runnable = dataclasses.replace(plan, schedules=schedules, default=default, why=why, coverage=None)
    if coverage is not None:
        runnable = runnable.with_coverage(coverage(runnable))
    return runnable, made[runnable.default]
