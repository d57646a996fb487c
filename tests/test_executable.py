"""A plan made executable (`core/plans/executable.py`): a hand-built obstacle between two runs, whose
straight link the replay catches and whose planned link it passes; a LIN the arm cannot make split
into a link; planned links costed by the one cost model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sldseg.core.plans.cost import ptp_times, timed_cost
from sldseg.core.plans.executable import make_executable, split_runs
from sldseg.core.plans.motion import MotionParams, Program, check_program
from sldseg.core.plans.plan import PlanParams, Schedule
from sldseg.core.robot.environment import Environment
from sldseg.core.robot.model import Robot
from tests.robot_checks import ARC_END, ARC_START, arc_wall

Q0, Q1 = ARC_START, ARC_END


@pytest.fixture(scope="module")
def robot():
    return Robot.default()


@pytest.fixture(scope="module")
def wall(robot):
    """Points across the nozzle's arc between Q0 and Q1, clear of both."""
    return Environment(arc_wall(robot.at(np.eye(4))))


def _schedule(q: np.ndarray, on: np.ndarray, centres: np.ndarray, rates) -> Schedule:
    order = np.arange(len(q))
    t_s, cost = timed_cost(order, on, centres, q, rates)
    return Schedule("test", order, on, t_s, cost)


def test_a_link_through_an_obstacle_is_planned_around_it_and_costed_as_planned(robot, wall):
    q = np.stack([Q0, Q1])
    centres = np.stack([robot.at(np.eye(4)).fk(x)[:3, 3] for x in q])
    rates = PlanParams().rates(0.03, robot.velocity_limit)
    schedule = _schedule(q, np.array([False, False]), centres, rates)
    motion = MotionParams()
    straight = check_program(robot, np.eye(4), wall, Program(q, schedule.t_s, schedule.stream_on, robot.home), motion)
    assert straight[1].kind == "link" and straight[1].contact_at is not None

    e = make_executable(schedule, centres, q, rates, robot, np.eye(4), wall, motion=motion)
    assert e.planned >= 1 and (0, 1) in e.program.vias and not e.unplanned
    assert e.problems() == [], e.problems()
    _same_replay(e.transitions, check_program(robot, np.eye(4), wall, e.program, motion))
    # The verifier tells them apart: the same program without the via points fails.
    bare = Program(e.program.q, e.program.t_s, e.program.stream_on, e.program.home)
    assert check_program(robot, np.eye(4), wall, bare, motion)[1].contact_at is not None
    # One cost model: the planned link costs its rest-to-rest moves through the via points.
    corners = np.vstack([Q0, e.program.vias[(0, 1)], Q1])
    moves = ptp_times(np.abs(np.diff(corners, axis=0)), rates.velocity_limit, rates.acceleration_limit)
    assert e.schedule.cost.linking_time_s == pytest.approx(moves.sum(), rel=1e-12)
    assert e.schedule.cost.linking_time_s > schedule.cost.linking_time_s
    assert e.schedule.cost.cycle_time_s - schedule.cost.cycle_time_s == pytest.approx(
        moves.sum() - schedule.cost.linking_time_s, rel=1e-9)
    np.testing.assert_allclose(e.schedule.cost.joint_linking_rad, np.abs(np.diff(corners, axis=0)).sum(axis=0))


def test_a_lin_the_wrist_cannot_follow_is_split_into_a_halt_and_a_link(robot):
    arm = robot.at(np.eye(4))
    q0 = np.radians([10, -80, 100, 20, 40, -10])
    near = np.radians([12, -79, 99, 21, 39, -8])  # a small, clean LIN
    flipped = near + np.array([0.0, 0.0, 0.0, math.pi, -2 * near[4], math.pi])  # the same TCP, other wrist
    q = np.stack([q0, near, flipped])
    centres = np.stack([arm.fk(x)[:3, 3] for x in q])
    rates = PlanParams().rates(0.03, robot.velocity_limit)
    schedule = _schedule(q, np.array([False, True, True]), centres, rates)
    empty = Environment(np.zeros((0, 3)))
    on, lins, reached = split_runs(robot, np.eye(4), empty, q, schedule.t_s, schedule.stream_on)
    np.testing.assert_array_equal(on, [False, True, False])  # the LIN into the flipped wrist becomes a link
    assert set(lins) == {1} and np.abs(reached[2] - flipped).max() == 0.0  # a PTP arrives exactly
    e = make_executable(schedule, centres, q, rates, robot, np.eye(4), empty)
    assert e.splits == 1 and e.schedule.cost.halts == schedule.cost.halts + 1
    assert e.problems() == []
    assert e.schedule.cost.cycle_time_s > schedule.cost.cycle_time_s  # a halt costs its overhead and dwell


def _same_replay(assembled, replayed) -> None:
    """The replay `make_executable` assembles from its checks is `check_program`'s, motion by motion."""
    assert [(t.kind, t.start, t.end) for t in assembled] == [(t.kind, t.start, t.end) for t in replayed]
    for a, b in zip(assembled, replayed):
        np.testing.assert_array_equal(a.q, b.q)
        assert (a.contact_at, a.self_collision_at, a.limit_excess, a.deviation, a.tracked) == \
               (b.contact_at, b.self_collision_at, b.limit_excess, b.deviation, b.tracked)


def test_a_runnable_plan_of_a_real_scene_replays_as_check_program_does(robot):
    from sldseg.core.bundled import bundled
    from sldseg.core.clouds.cloud import load_cloud
    from sldseg.core.params import Params
    from sldseg.core.pipeline import Pipeline
    from sldseg.core.robot.placement import sidecar_base

    # The girder: on the channel one pose field leaves no run that a LIN would take off its joints.
    path = bundled("scenes", "ribbed_girder.ply")
    T = sidecar_base(path)
    pipeline = Pipeline(load_cloud(path), robot, T)
    r = pipeline.run(Params(), optimise=False)
    c = r.plan.chosen
    e = make_executable(c, r.slds.centres, r.poses.q, r.plan.rates, robot, T, pipeline.environment)
    assert e.splits > 0 and e.planned > 0 and e.problems() == []
    _same_replay(e.transitions, check_program(robot, T, pipeline.environment, e.program))


def test_via_points_on_a_step_that_is_not_a_halt_are_refused(robot):
    q = np.stack([Q0, Q1])
    rates = PlanParams().rates(0.03, robot.velocity_limit)
    with pytest.raises(ValueError, match="not a halt"):
        timed_cost(np.arange(2), np.array([False, True]), np.zeros((2, 3)), q, rates, vias={0: Q0[None]})
