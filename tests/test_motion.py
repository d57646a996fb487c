"""The program's motion replayed as a KRC runs it (`core/plans/motion.py`), against independent truths:
FK of every geometry's box corners for the sampling bound, the straight TCP line for LIN, a hand-built
wall a joint move sweeps through, a wrist flip a LIN cannot make, and the channel scene's plan."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from sldseg.core.bundled import bundled
from sldseg.core.clouds.cloud import load_cloud
from sldseg.core.params import Params
from sldseg.core.pipeline import Pipeline
from sldseg.core.plans.motion import (
    MotionParams,
    Program,
    check_program,
    lin_path,
    program_transitions,
    ptp_path,
    reach_radii,
)
from sldseg.core.plans.plan import PlanParams
from sldseg.core.robot.environment import Environment
from sldseg.core.robot.model import Robot
from sldseg.core.robot.placement import sidecar_base
from tests.robot_checks import ARC_END, ARC_START, arc_wall


@pytest.fixture(scope="module")
def robot():
    return Robot.default()


def _corners(arm, q) -> np.ndarray:
    """(k, 3) world corners of every moving geometry's local AABB at q: points the bound must cover."""
    out = []
    for i, T in zip(range(len(arm.geom_model.geometryObjects)), arm.geometry_placements(q)):
        g = arm.geom_model.geometryObjects[i]
        if g.parentJoint == 0:
            continue
        g.geometry.computeLocalAABB()
        lo, hi = np.asarray(g.geometry.aabb_local.min_), np.asarray(g.geometry.aabb_local.max_)
        for c in itertools.product(*zip(lo, hi)):
            out.append(T[:3, :3] @ np.array(c) + T[:3, 3])
    return np.array(out)


def test_no_geometry_point_moves_more_than_the_reach_radii_allow(robot):
    arm = robot.at(np.eye(4))
    radii = reach_radii(robot)
    assert np.all(radii > 0) and radii[0] > radii[-1]
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(300):
        q0 = rng.uniform(np.maximum(robot.lower, -math.pi), np.minimum(robot.upper, math.pi))
        dq = rng.normal(size=6) * rng.uniform(0.001, 0.3)
        moved = np.linalg.norm(_corners(arm, q0 + dq) - _corners(arm, q0), axis=1).max()
        bound = float(np.abs(dq) @ radii)
        assert moved <= bound + 1e-12
        worst = max(worst, moved / bound)
    assert worst > 0.3  # the bound is not loose by orders of magnitude


def test_ptp_samples_keep_every_link_within_the_step(robot):
    params = MotionParams(sample_step=0.01)
    radii = reach_radii(robot)
    q0, q1 = robot.home, robot.home + np.radians([80, 20, -30, 90, 40, -120])
    q = ptp_path(q0, q1, radii, params)
    np.testing.assert_allclose(q[[0, -1]], [q0, q1])
    steps = np.abs(np.diff(q, axis=0)) @ radii
    assert steps.max() <= params.sample_step + 1e-12 and len(q) > 20
    # joint-linear: every joint is at the same fraction of its move at every sample
    fraction = (q - q0) / (q1 - q0)
    np.testing.assert_allclose(fraction, np.repeat(fraction[:, :1], 6, axis=1), atol=1e-12)


def test_a_lin_keeps_the_tcp_on_the_straight_line_and_ends_at_the_planned_joints(robot):
    arm = robot.at(np.eye(4))
    params = MotionParams(sample_step=0.005)
    q0 = np.radians([10, -80, 100, 20, 40, -10])
    q1 = np.radians([25, -70, 95, 25, 35, 0])
    q, tracked, s = lin_path(arm, q0, q1, reach_radii(robot), params)
    assert tracked and s[0] == 0.0 and s[-1] == 1.0 and np.all(np.diff(s) > 0)
    T0, T1 = arm.fk(q0), arm.fk(q1)
    line = T1[:3, 3] - T0[:3, 3]
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]])))
    for qi, si in zip(q, s):
        T = arm.fk(qi)
        np.testing.assert_allclose(T[:3, 3], T0[:3, 3] + si * line, atol=1e-5)
        np.testing.assert_allclose(T[:3, :3], slerp([si]).as_matrix()[0], atol=1e-5)
    np.testing.assert_allclose(q[-1], q1, atol=1e-4)
    assert (np.abs(np.diff(q, axis=0)) @ reach_radii(robot)).max() <= params.sample_step + 1e-12


def test_a_joint_move_through_a_wall_is_caught_though_both_ends_are_clear(robot):
    arm = robot.at(np.eye(4))
    q0, q1 = ARC_START, ARC_END
    env = Environment(arc_wall(arm))  # across the nozzle's arc at joint 1 = 0, away from both ends
    params = MotionParams()
    assert not arm.environment_collision(q0, env, params.clearance)
    assert not arm.environment_collision(q1, env, params.clearance)
    q = ptp_path(q0, q1, reach_radii(robot), params)
    hits = [i / (len(q) - 1) for i in range(len(q)) if arm.environment_collision(q[i], env, params.clearance)]
    assert hits and 0.3 < hits[0] < 0.5  # entering the wall before the middle of the arc


def test_a_lin_to_the_flipped_wrist_stays_where_it_is_and_is_reported(robot):
    arm = robot.at(np.eye(4))
    q0 = np.radians([10, -80, 100, 20, 40, -10])
    flipped = q0 + np.array([0.0, 0.0, 0.0, math.pi, -2 * q0[4], math.pi])  # the same TCP, the other wrist
    np.testing.assert_allclose(arm.fk(flipped), arm.fk(q0), atol=1e-9)
    q, tracked, _ = lin_path(arm, q0, flipped, reach_radii(robot))
    assert np.abs(q - q0).max() < 1e-6  # the controller keeps its configuration: the line has no length
    assert np.abs(q[-1] - flipped).max() > 3.0


def test_the_channel_plan_replayed_as_a_krc_runs_it():
    path = bundled("scenes", "channel.ply")
    robot, T = Robot.default(), sidecar_base(path)
    pipeline = Pipeline(load_cloud(path), robot, T, plan_params=PlanParams(optimiser_time_limit=0.5))
    r = pipeline.run(Params(), optimise=False)
    c = r.plan.chosen
    w = c.waypoints(r.slds.centres, r.slds.normals, r.poses.q, r.labels)
    params = MotionParams()
    moves = check_program(robot, T, pipeline.environment, Program.of(w, robot.home), params)
    assert [(m.kind, m.start, m.end) for m in moves] == program_transitions(w)
    assert len(moves) == len(w) + 1 and moves[0].start == moves[-1].end == -1
    for m in moves:
        if m.kind != "lin":  # a PTP ends exactly at its AXIS point
            target = robot.home if m.end < 0 else w.q[m.end]
            np.testing.assert_allclose(m.q[-1], target, atol=1e-12)
        else:
            assert m.speed_ratio >= 0 and m.min_abs_a5 >= 0
        assert all(isinstance(p, str) and p for p in m.problems(params))
    lins = [m for m in moves if m.kind == "lin"]
    # Most LIN steps between neighbouring discs end on the planned joints; the replay names the rest.
    assert sum(m.deviation <= params.deviation for m in lins) > 0.9 * len(lins)


def test_a_link_through_via_points_is_replayed_through_them(robot):
    q0, q1 = ARC_START, ARC_END
    arm = robot.at(np.eye(4))
    env = Environment(arc_wall(arm))
    q = np.stack([q0, q1])
    straight = Program(q=q, t_s=np.array([1.0, 5.0]), stream_on=np.array([False, False]), home=q0)
    around = Program(q=q, t_s=straight.t_s, stream_on=straight.stream_on, home=q0,
                     vias={(0, 1): np.radians([[-60, -90, 60, 0, 40, 0], [60, -90, 60, 0, 40, 0]])})
    params = MotionParams()
    link = check_program(robot, np.eye(4), env, straight, params)[1]
    assert link.kind == "link" and link.contact_at is not None
    planned = check_program(robot, np.eye(4), env, around, params)[1]
    assert planned.contact_at is None and planned.problems(params) == []
    # the replay passed through both via points, in order
    for via in around.vias[(0, 1)]:
        assert np.abs(planned.q - via).max(axis=1).min() < 1e-12


def test_a_lin_to_a_frame_other_than_the_planned_joints_ends_off_them(robot):
    arm = robot.at(np.eye(4))
    q = np.radians([[10, -80, 100, 20, 40, -10], [25, -70, 95, 25, 35, 0]])
    frames = np.stack([arm.fk(q[0]), arm.fk(q[1])])
    frames[1, :3, 3] += [0.0, 0.0, 0.05]  # the file's FRAME is 5 cm above the TCP of its AXIS point
    p = Program(q=q, t_s=np.array([1.0, 3.0]), stream_on=np.array([False, True]), home=robot.home,
                lin_targets=frames)
    lin = check_program(robot, np.eye(4), Environment(np.zeros((0, 3))), p)[2 - 1]
    assert lin.kind == "lin" and lin.tracked and lin.deviation > 0.01
    np.testing.assert_allclose(arm.fk(lin.q[-1])[:3, 3], frames[1, :3, 3], atol=1e-5)
    with pytest.raises(ValueError, match="stream_on"):
        Program(q=q, t_s=p.t_s, stream_on=np.array([True, True]), home=robot.home)


def _wrist_jacobian_det(arm, q: np.ndarray, h: float = 1e-6) -> float:
    """det of the wrist centre's (3,) positional Jacobian over A1-A3, by central differences of FK."""
    def wrist(qq):
        arm.fk(qq)  # places every joint of the arm's data
        return arm.data.oMi[5].translation.copy()
    J = np.stack([(wrist(q + h * e) - wrist(q - h * e)) / (2 * h) for e in np.eye(6)[:3]], axis=1)
    return float(np.linalg.det(J))


def test_the_singularity_distances_vanish_where_the_arm_loses_a_direction(robot):
    # The independent truth: the wrist centre's Jacobian over A1-A3 is singular exactly at the overhead
    # (wrist centre on A1's axis) and the elbow (A2, A3 and the wrist centre in line) singularities.
    from scipy.optimize import minimize, minimize_scalar

    from sldseg.core.plans.motion import singularity_distances

    arm = robot.at(np.eye(4))
    generic = np.radians([10, -80, 100, 20, 40, -10])
    overhead, elbow = singularity_distances(arm, generic[None])
    assert overhead[0] > 0.3 and elbow[0] > math.radians(20)
    # Turning A1, A4, A5 or A6 moves neither the wrist centre off its radius nor the elbow.
    turned = generic + np.radians([70, 0, 0, -50, 30, 90])
    np.testing.assert_allclose(np.ravel(singularity_distances(arm, turned[None])), np.r_[overhead, elbow], atol=1e-9)
    scale = abs(_wrist_jacobian_det(arm, generic))
    assert scale > 1e-3

    def with_elbow(a3):
        return np.r_[generic[:2], a3, generic[3:]]

    stretched = minimize_scalar(lambda a3: singularity_distances(arm, with_elbow(a3)[None])[1][0],
                                bounds=(-0.5, 0.5), method="bounded", options={"xatol": 1e-10}).x
    assert singularity_distances(arm, with_elbow(stretched)[None])[1][0] < 1e-6
    assert abs(_wrist_jacobian_det(arm, with_elbow(stretched))) < 1e-4 * scale

    def with_shoulder(a23):
        return np.r_[generic[0], a23, generic[3:]]

    found = minimize(lambda a23: singularity_distances(arm, with_shoulder(a23)[None])[0][0] ** 2,
                     x0=np.radians([-100, 60]), method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-16}).x
    assert singularity_distances(arm, with_shoulder(found)[None])[0][0] < 1e-5
    assert abs(_wrist_jacobian_det(arm, with_shoulder(found))) < 1e-4 * scale
    # Near either, a LIN is reported; the margins are the check's.
    step = Program(q=np.stack([generic, generic + np.radians([0, 0, 2, 0, 0, 0])]), t_s=np.array([0.0, 2.0]),
                   stream_on=np.array([False, True]), home=robot.home)
    lin = check_program(robot, np.eye(4), Environment(np.array([[5.0, 5.0, 5.0]])), step)[1]
    assert lin.kind == "lin" and lin.min_overhead > 0.3 and lin.min_elbow > math.radians(20)
    near = MotionParams(overhead_margin=1.0 + lin.min_overhead, elbow_margin=math.radians(90))
    found_problems = " / ".join(lin.problems(near))
    assert "from A1's axis" in found_problems and "from stretched or folded" in found_problems
    assert not [p for p in lin.problems(MotionParams()) if "A1" in p or "stretched" in p]
