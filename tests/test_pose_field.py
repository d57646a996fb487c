"""The pose field: neighbouring SLDs of one surface get poses within the joint thresholds.

Checked against independent truths: the compiled chain against pinocchio's kinematics, each
projection against scipy's SLSQP on the same problem, every returned pose by a fresh FK, limit,
self-collision and point-distance check (`tests/robot_checks`), and the agreement it buys on a
plane and on the ribbed girder against the search alone.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import minimize
from scipy.spatial import cKDTree

from sldseg.core.params import Params
from sldseg.core.robot import pose_field as pf
from sldseg.core.robot.chain import Chain
from sldseg.core.robot.model import Robot
from sldseg.core.robot.poses import Discs, SolverParams, select_poses
from sldseg.core.robot.task import TaskParams
from tests.test_poses import assert_valid, plane_patch

TASK = TaskParams()
SEARCH = SolverParams(field_sweeps=0)
W = np.asarray(SolverParams().field_weights)


def same_surface_share(centres, normals, q, ok, radius=0.1, angle=10.0):
    """Share of neighbour pairs within radius (m) with normals within angle (deg) whose poses differ
    by more than Table 1's τq in some joint: the issue's measure, computed here from scratch."""
    pairs = cKDTree(centres).query_pairs(radius, output_type="ndarray")
    pairs = pairs[ok[pairs[:, 0]] & ok[pairs[:, 1]]]
    pairs = pairs[np.einsum("ij,ij->i", normals[pairs[:, 0]], normals[pairs[:, 1]]) > math.cos(math.radians(angle))]
    d = np.abs(q[pairs[:, 0]] - q[pairs[:, 1]])
    return float((d > np.asarray(Params().tau_q)).any(axis=1).mean())


def test_chain_matches_pinocchio():
    robot = Robot.default()
    chain = Chain.of(robot.model, robot.tool_frame_id)
    data = robot.model.createData()
    rng = np.random.default_rng(4)
    for q in rng.uniform(robot.lower, robot.upper, (20, 6)):
        J = pin.computeFrameJacobian(robot.model, data, q, robot.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)
        M = pin.updateFramePlacement(robot.model, data, robot.tool_frame_id)
        R, p, Jc = chain.fk_jacobian(q)
        np.testing.assert_allclose(R, M.rotation, atol=1e-12)
        np.testing.assert_allclose(p, M.translation, atol=1e-12)
        np.testing.assert_allclose(Jc, J, atol=1e-12)


def test_a_chain_is_only_six_revolute_joints_in_series():
    urdf = """<robot name="slide"><link name="a"/><link name="b"/>
      <joint name="j" type="prismatic"><parent link="a"/><child link="b"/><axis xyz="1 0 0"/>
      <limit lower="0" upper="1" effort="1" velocity="1"/></joint></robot>"""
    model = pin.buildModelFromXML(urdf)
    assert Chain.of(model, model.getFrameId("b")) is None


@pytest.fixture(scope="module")
def wall():
    """test_poses' 0.8 m square wall 1.3 m in front of a robot off the world origin, discs 40 mm apart."""
    robot, T, discs, pts, _ = plane_patch()
    return robot, T, discs, pts


def test_projection_is_the_constrained_minimiser(wall):
    robot, T, discs, pts = wall
    arm = robot.at(T)
    poses = select_poses(discs, robot, T, pts, solver=SEARCH)
    chain = Chain.of(arm.model, arm.tool_frame_id)
    R_bw, t_bw = arm.T_base_world[:3, :3], arm.T_base_world[:3, 3]
    cos_max = math.cos(TASK.max_angle)
    args = (W * W, arm.lower, arm.upper, *chain.arrays, TASK.standoff_min, TASK.standoff_max, cos_max,
            TASK.aim_tolerance)
    rng = np.random.default_rng(1)
    compared = 0
    for i in rng.choice(len(discs.centres), 12, replace=False):
        j = (i + 1) % len(discs.centres)
        c, n = R_bw @ discs.centres[i] + t_bw, R_bw @ discs.normals[i]
        qbar = poses.q[j] + rng.normal(0.0, 0.05, 6)  # a neighbour's pose, disturbed
        x, ok = pf._project(poses.q[i].copy(), qbar, c, n, *args)
        assert ok
        s, ang, miss = _aim(arm, x, discs.centres[i], discs.normals[i])
        assert TASK.standoff_min <= s <= TASK.standoff_max and ang <= TASK.max_angle and miss <= 1e-4
        assert np.all(x >= arm.lower) and np.all(x <= arm.upper)

        def local(q, centre=discs.centres[i]):
            M = arm.fk(q)
            return M[:3, :3].T @ (centre - M[:3, 3]), M[:3, 2]

        normal = discs.normals[i]
        constraints = [
            {"type": "eq", "fun": lambda q: local(q)[0][:2]},
            {"type": "ineq", "fun": lambda q: local(q)[0][2] - TASK.standoff_min},
            {"type": "ineq", "fun": lambda q: TASK.standoff_max - local(q)[0][2]},
            {"type": "ineq", "fun": lambda q, n=normal: -n @ local(q)[1] - cos_max}]
        ref = minimize(lambda q, target=qbar: 0.5 * np.sum(((q - target) / W) ** 2), poses.q[i], method="SLSQP",
                       bounds=list(zip(arm.lower, arm.upper)), constraints=constraints,
                       options={"ftol": 1e-12, "maxiter": 200})
        if not ref.success:
            continue
        compared += 1
        ours = 0.5 * np.sum(((x - qbar) / W) ** 2)
        assert ours <= ref.fun * (1 + 1e-4) + 1e-9, (i, ours, ref.fun)
    assert compared >= 8


def _aim(arm, q, centre, normal):
    """Stand-off (m), incidence angle (rad) and miss distance (m) of q's stream, by pinocchio FK."""
    M = arm.fk(q)
    v = centre - M[:3, 3]
    s = v @ M[:3, 2]
    return s, math.acos(min(1.0, -normal @ M[:3, 2])), float(np.linalg.norm(v - s * M[:3, 2]))


def test_field_on_a_wall_keeps_every_pose_valid_and_agrees(wall):
    robot, T, discs, pts = wall
    before = select_poses(discs, robot, T, pts, solver=SEARCH)
    after = select_poses(discs, robot, T, pts)
    np.testing.assert_array_equal(after.status, before.status)  # the field poses what the search posed
    assert_valid(robot, T, after, discs, pts)
    share = same_surface_share(discs.centres, discs.normals, after.q, after.ok)
    assert share <= same_surface_share(discs.centres, discs.normals, before.q, before.ok)
    assert share <= 0.02


def test_field_on_the_ribbed_girder():
    from sldseg.app.cli_serve import SCENES
    from sldseg.core.clouds.cloud import load_cloud
    from sldseg.core.clouds.sld import generate_slds
    from sldseg.core.robot.environment import Environment
    from sldseg.core.robot.placement import sidecar_base

    path = SCENES / "ribbed_girder.ply"
    cloud = load_cloud(path)
    robot, T = Robot.default(), sidecar_base(path)
    slds = generate_slds(cloud.points, cloud.normals, Params())
    env = Environment(cloud.points)
    before = select_poses(slds, robot, T, env, solver=SEARCH)
    after = select_poses(slds, robot, T, env)
    np.testing.assert_array_equal(after.status, before.status)
    share_before = same_surface_share(slds.centres, slds.normals, before.q, before.ok)
    share_after = same_surface_share(slds.centres, slds.normals, after.q, after.ok)
    print(f"\nribbed girder: same-face pairs beyond τq {100 * share_before:.1f} % -> {100 * share_after:.1f} %")
    assert share_before > 0.35 and share_after < 0.12
    changed = np.nonzero((np.abs(after.q - before.q) > 0).any(axis=1))[0]
    assert len(changed) > 0.5 * after.ok.sum()
    assert_valid(robot, T, after.take(changed), Discs(slds.centres[changed], slds.normals[changed]), cloud.points,
                 clearance_every=5)


def test_progress_covers_the_field_and_cancels_it(wall):
    from sldseg.core.robot.poses import SEARCH_SHARE

    robot, T, discs, pts = wall
    seen = []
    select_poses(discs, robot, T, pts, progress=seen.append)
    assert seen == sorted(seen) and seen[-1] == 1.0 and any(SEARCH_SHARE < f < 1.0 for f in seen)

    class Stop(Exception):
        pass

    def stop_in_the_field(f):
        if f > SEARCH_SHARE:
            raise Stop

    with pytest.raises(Stop):
        select_poses(discs, robot, T, pts, progress=stop_in_the_field)


def test_field_parameters_refuse_nonsense():
    from sldseg.core.robot.poses import PoseError

    for bad in (dict(field_sweeps=-1), dict(field_sweeps=1.5), dict(field_weights=(0.1,) * 5),
                dict(field_weights=(0.1, 0.1, 0.1, 0.1, 0.1, 0.0)), dict(field_radius=0.0),
                dict(field_angle=0.0), dict(field_angle=1.0, field_fold_angle=0.5), dict(field_fold_angle=4.0)):
        with pytest.raises(PoseError):
            SolverParams(**bad)
