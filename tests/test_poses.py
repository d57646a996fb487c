"""sldseg.core.robot.poses, .environment and .joint_thresholds: every pose re-checked independently."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scipy.spatial import cKDTree

from sldseg.core.params import TABLE1_TAU_Q_DEG, Params
from sldseg.core.robot.environment import Environment
from sldseg.core.robot.joint_thresholds import ThresholdError, derive_joint_thresholds
from sldseg.core.robot.model import Robot, base_pose
from sldseg.core.robot.poses import STATUS_NAMES, Discs, PoseError, SolverParams, Status, select_poses
from sldseg.core.robot.task import TaskError, TaskParams
from tests.robot_checks import independent_aim, independent_self_collision, point_clearance

TASK = TaskParams()


def _wall(rng, x, y0, y1, z0, z1, density=20000.0, noise=0.001):
    n = int(density * (y1 - y0) * (z1 - z0))
    return np.c_[x + rng.normal(0, noise, n), rng.uniform(y0, y1, n), rng.uniform(z0, z1, n)]


def _transform(T, pts):
    return pts @ T[:3, :3].T + T[:3, 3]


def assert_valid(robot, T_world_base, poses, discs, points, task=TASK, clearance_every=1):
    """Re-check each OK pose of `robot` standing at T_world_base by fresh FK, joint limits,
    self-collision and coal point distance."""
    arm = robot.at(T_world_base)
    tree = cKDTree(points) if len(points) else None
    ok = np.nonzero(poses.status == Status.OK)[0]
    for n, i in enumerate(ok):
        for q in poses.solutions[i]:
            if np.isnan(q).any():
                continue
            s, ang, miss = independent_aim(arm, q, discs.centres[i], discs.normals[i])
            assert task.standoff_min - 1e-6 <= s <= task.standoff_max + 1e-6, (i, s)
            assert ang <= task.max_angle + 1e-6, (i, math.degrees(ang))
            assert miss <= task.aim_tolerance, (i, miss)
            assert np.all(q >= robot.lower) and np.all(q <= robot.upper), (i, q)
            assert not independent_self_collision(robot, q), i
            if tree is not None and n % clearance_every == 0:
                d = point_clearance(arm, q, tree, cutoff=task.clearance + 0.01)
                assert d >= task.clearance - 1e-6, (i, d)
    assert np.all(np.isnan(poses.q[poses.status != Status.OK]))


@pytest.fixture(scope="module")
def plane_scene():
    return plane_patch()


def plane_patch():
    """A 0.8 m square wall patch 1.3 m in front of a robot whose base is not the world origin:
    (robot, T_world_base, discs 40 mm apart, wall points, the discs' grid shape)."""
    rng = np.random.default_rng(0)
    T = base_pose(2.0, -1.0, 0.5, math.radians(30.0))
    pts_b = _wall(rng, 1.3, -0.6, 0.6, 0.1, 1.7)
    ys, zs = np.meshgrid(np.arange(-0.4, 0.4001, 0.04), np.arange(0.5, 1.3001, 0.04))
    c_b = np.c_[np.full(ys.size, 1.3), ys.ravel(), zs.ravel()]
    n_b = np.tile([-1.0, 0.0, 0.0], (len(c_b), 1))
    discs = Discs(_transform(T, c_b), n_b @ T[:3, :3].T)
    robot = Robot.default()
    return robot, T, discs, _transform(T, pts_b), ys.shape


def _neighbour_diffs(q, shape):
    Q = q.reshape(*shape, 6)
    d = np.concatenate([np.abs(np.diff(Q, axis=0)).reshape(-1, 6), np.abs(np.diff(Q, axis=1)).reshape(-1, 6)])
    return d[np.all(np.isfinite(d), axis=1)]


def test_plane_patch_all_reachable_sl_ds_get_valid_similar_poses(plane_scene):
    robot, T, discs, pts, shape = plane_scene
    poses = select_poses(discs, robot, T, pts)
    assert poses.counts()["ok"] == len(discs.centres)
    assert_valid(robot, T, poses, discs, pts)
    d = _neighbour_diffs(poses.q, shape)
    med = np.degrees(np.median(d.max(axis=1)))
    per_joint = np.degrees(np.median(d, axis=0))
    print(f"\nplane: {len(discs.centres)} SLDs 4 cm apart, median largest joint step "
          f"{med:.2f} deg, per joint {np.round(per_joint, 2)} deg")
    assert med < 5.0
    # Neighbours' poses stay within Table 1's thresholds almost everywhere.
    tau = np.radians(TABLE1_TAU_Q_DEG)
    assert np.mean(np.all(d <= tau, axis=1)) > 0.95


def test_plane_patch_without_neighbour_seeding(plane_scene):
    robot, T, discs, pts, shape = plane_scene
    poses = select_poses(discs, robot, T, pts, solver=SolverParams(neighbour_seeding=False))
    assert poses.counts()["ok"] == len(discs.centres)
    d = _neighbour_diffs(poses.q, shape)
    print(f"\nplane, no seeding: median largest joint step {np.degrees(np.median(d.max(axis=1))):.2f} deg")


def test_known_failures_get_their_status():
    rng = np.random.default_rng(5)
    robot = Robot.default()
    front = _wall(rng, 1.3, -0.6, 0.6, 0.2, 1.6)
    plate = _wall(rng, 1.2, -0.52, -0.28, 0.88, 1.12)  # 10 cm in front of the blocked target
    discs = Discs(np.array([[3.5, 0.0, 1.0], [1.3, -0.4, 1.0], [1.3, 0.3, 1.0]]),
                  np.array([[-1.0, 0, 0], [-1.0, 0, 0], [-1.0, 0, 0]]))
    poses = select_poses(discs, robot, np.eye(4), np.r_[front, plate])
    assert [STATUS_NAMES[s] for s in poses.status] == ["out_of_reach", "stream_blocked", "ok"]
    assert_valid(robot, np.eye(4), poses, discs, np.r_[front, plate])
    # The plate is the reason: without it the blocked target is fine.
    assert select_poses(Discs(discs.centres[1:2], discs.normals[1:2]), robot, np.eye(4), front).status[0] == Status.OK

    # Facing away: the back face of a wall between the robot and the target. Alone in free
    # space the arm can reach round to it; with the wall there, the arm would pass through it.
    wall = _wall(rng, 0.6, -1.5, 1.5, -0.5, 2.5, density=8000.0)
    away = Discs(np.array([[0.602, 0.3, 0.7]]), np.array([[1.0, 0.0, 0.0]]))
    assert select_poses(away, robot, np.eye(4), np.zeros((0, 3))).status[0] == Status.OK
    assert select_poses(away, robot, np.eye(4), wall).status[0] == Status.ENVIRONMENT_COLLISION


def test_joint_limits_status():
    robot = Robot.default()
    behind = Discs(np.array([[-1.2, 0.1, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    assert select_poses(behind, robot, np.eye(4), np.zeros((0, 3))).status[0] == Status.OK
    # Joint 1 within ±60° alone still reaches behind by flipping the arm over its top
    # (A2 about -108°, A3 about -104°): a real pose, which the search must find.
    lo, up = robot.lower.copy(), robot.upper.copy()
    lo[0], up[0] = -math.radians(60), math.radians(60)
    turned = select_poses(behind, Robot(robot.urdf_path, joint_limits=(lo, up), home=robot.home), np.eye(4),
                          np.zeros((0, 3)))
    assert turned.status[0] == Status.OK
    assert lo[0] <= turned.q[0, 0] <= up[0]
    # Forbidding the elbow's backward bend as well leaves no pose within the limits.
    lo[2] = 0.0
    narrow = Robot(robot.urdf_path, joint_limits=(lo, up), home=robot.home)
    assert select_poses(behind, narrow, np.eye(4), np.zeros((0, 3))).status[0] == Status.JOINT_LIMITS


def test_k_distinct_solutions_are_all_valid(plane_scene):
    robot, T, discs, pts, _ = plane_scene
    sub = Discs(discs.centres[::40], discs.normals[::40])
    poses = select_poses(sub, robot, T, pts, solver=SolverParams(k=3, max_attempts=60))
    assert np.all(poses.ok)
    n_found = np.sum(np.all(np.isfinite(poses.solutions), axis=2), axis=1)
    assert np.all(n_found >= 2)
    for sols in poses.solutions:
        sols = sols[np.all(np.isfinite(sols), axis=1)]
        for a in range(len(sols)):
            for b in range(a + 1, len(sols)):
                assert np.abs(sols[a] - sols[b]).max() > 0.3
    assert_valid(robot, T, poses, sub, pts)


def test_deterministic_and_frame_invariant(plane_scene):
    robot, T, discs, pts, _ = plane_scene
    sub = Discs(discs.centres[::7], discs.normals[::7])
    a = select_poses(sub, robot, T, pts)
    b = select_poses(sub, robot, T, pts)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.order, b.order)
    # Moving robot, cloud and SLDs together by one rigid motion changes nothing in joint space.
    M = base_pose(-20.0, 18.0, 6.0, math.radians(-75.0))
    moved = Robot.default()
    c = select_poses(Discs(_transform(M, sub.centres), sub.normals @ M[:3, :3].T), moved, M @ T, _transform(M, pts))
    np.testing.assert_array_equal(c.status, a.status)
    np.testing.assert_allclose(c.q, a.q, atol=1e-6)


def test_segments_blocked_matches_brute_force():
    rng = np.random.default_rng(7)
    pts = rng.uniform(-1, 1, (3000, 3))
    env = Environment(pts, 0.02)
    ends = rng.uniform(-1, 1, (300, 3))
    starts = ends + rng.normal(0, 1, (300, 3)) * 0.3
    r, ign = 0.03, 0.05
    got = env.segments_blocked(starts, ends, r, ign)
    # Brute force: a point blocks when within r of the segment and farther than ign from the end.
    v = starts - ends
    L = np.linalg.norm(v, axis=1)
    u = v / L[:, None]
    w = pts[None] - ends[:, None]
    t = np.clip(np.einsum("mnk,mk->mn", w, u), 0, L[:, None])
    dist = np.linalg.norm(w - t[..., None] * u[:, None], axis=2)
    far = np.linalg.norm(w, axis=2) > ign + r  # the sampled part starts at ign + r
    sure = np.any((dist <= r) & far & (t > ign + r), axis=1)  # anywhere inside the tube
    never = ~np.any((dist < 1.031 * r) & (np.linalg.norm(w, axis=2) > ign), axis=1)
    assert np.all(got[sure]) and not np.any(got[never])
    assert sure.sum() > 20 and never.sum() > 20


def test_real_scans_get_poses_for_most_sl_ds(panel, beams):
    from sldseg.core.clouds.sld import generate_slds

    cases = [("panel", panel, base_pose(-0.2, 0.07, 0.0, math.pi / 2), 0.95),
             ("beams", beams, base_pose(-1.2, 18.5, 4.9, 0.0), 0.85)]
    for name, cloud, T, need in cases:
        slds = generate_slds(cloud.points, cloud.normals)
        robot = Robot.default()
        poses = select_poses(slds, robot, T, cloud.points)
        counts = poses.counts()
        print(f"\n{name}: {len(slds.centres)} SLDs, {counts}")
        assert counts["ok"] >= need * len(slds.centres)
        assert_valid(robot, T, poses, slds, cloud.points, clearance_every=4)


def test_derived_joint_thresholds_match_brute_force_fk(plane_scene):
    robot, T, discs, pts, _ = plane_scene
    poses = select_poses(Discs(discs.centres[::20], discs.normals[::20]), robot, T, np.zeros((0, 3)))
    q = poses.q[poses.ok]
    p = Params()
    tau = derive_joint_thresholds(robot, p.radius, p.tau_d, q[:1])
    budget = p.tau_d - p.radius
    q0 = q[0]
    arm = robot.at(T)
    p0 = arm.fk(q0)[:3, 3]
    for k in range(6):
        if tau[k] >= math.pi - 1e-9:
            continue
        for sign in (1, -1):
            for frac, inside in ((0.999, True), (1.001, False)):
                dq = np.zeros(6)
                dq[k] = sign * frac * tau[k]
                moved = np.linalg.norm(arm.fk(q0 + dq)[:3, 3] - p0)
                assert (moved <= budget) == inside
    med = derive_joint_thresholds(robot, p.radius, p.tau_d, q)
    print("\nderived τq (deg):", np.round(np.degrees(med), 1), "Table 1:", TABLE1_TAU_Q_DEG)
    # Lower joints move the tool most, so their thresholds are the smallest, as the paper notes.
    assert med[0] < med[3] and med[1] < med[4] and med[5] >= med[4]
    with pytest.raises(ThresholdError):
        derive_joint_thresholds(robot, 0.3, 0.2)


def test_bad_inputs_raise_typed_errors():
    robot = Robot.default()
    with pytest.raises(PoseError, match="centres"):
        select_poses(object(), robot, np.eye(4), np.zeros((0, 3)))
    with pytest.raises(PoseError, match=r"\(m, 3\)"):
        select_poses(Discs(np.zeros((3, 2)), np.zeros((3, 2))), robot, np.eye(4), np.zeros((0, 3)))
    with pytest.raises(PoseError, match="NaN"):
        select_poses(Discs(np.full((1, 3), np.nan), np.ones((1, 3))), robot, np.eye(4), np.zeros((0, 3)))
    with pytest.raises(TaskError, match="min <= nominal <= max"):
        TaskParams(standoff_min=0.3, standoff_nominal=0.2)
    with pytest.raises(TaskError, match=r"stream_ignore_radius \+ stream_radius must be shorter"):
        TaskParams(stream_ignore_radius=0.14, stream_radius=0.02)  # no stream would ever be tested
    with pytest.raises(PoseError, match="k must"):
        SolverParams(k=0)
    empty = select_poses(Discs(np.zeros((0, 3)), np.zeros((0, 3))), robot, np.eye(4), np.zeros((0, 3)))
    assert empty.q.shape == (0, 6)


def test_cli_poses_writes_npz(tmp_path, capsys):
    import argparse

    from sldseg.app import cli_poses

    parser = argparse.ArgumentParser()
    cli_poses.add_parser(parser.add_subparsers(dest="command"))
    out = tmp_path / "poses.npz"
    args = parser.parse_args(["poses", "--base", "-0.2", "0.07", "0", "90", "--out", str(out)])
    assert cli_poses.run(args) == 0
    text = capsys.readouterr().out
    d = np.load(out)
    assert d["q"].shape == (len(d["status"]), 6)
    assert list(d["status_names"]) == list(STATUS_NAMES)
    n_ok = int(np.sum(d["status"] == Status.OK))
    assert re.search(rf"^\s*ok\s+{n_ok}\s", text, re.M) and n_ok > 0.9 * len(d["status"])
    assert np.all(np.isnan(d["q"][d["status"] != Status.OK]))
    with pytest.raises(ValueError, match="--tool-frame"):
        cli_poses.run(parser.parse_args(["poses", "--robot", "x.urdf"]))


def test_segments_blocked_catches_points_at_the_rim_of_the_tube():
    """Points just inside the tube's radius block wherever they sit between samples;
    points just outside do not."""
    rng = np.random.default_rng(3)
    k = 200
    r, ign = 0.03, 0.05
    x = np.arange(k) * 1.0  # parallel vertical streams 1 m apart, each with one point
    ends = np.c_[x, np.zeros(k), np.zeros(k)]
    starts = ends + [0.0, 0.0, 0.3]
    phi = rng.uniform(0, 2 * np.pi, k)
    z = rng.uniform(ign + r + 0.01, 0.29, k)

    def ring(scale):
        return np.c_[x + scale * r * np.cos(phi), scale * r * np.sin(phi), z]

    assert Environment(ring(0.98), 0.02).segments_blocked(starts, ends, r, ign).all()
    assert not Environment(ring(1.05), 0.02).segments_blocked(starts, ends, r, ign).any()


def test_wrist_equivalents_keep_the_stream_axis_by_fk():
    from sldseg.core.robot.consistency import equivalents

    robot = Robot.default()
    q = np.array([0.3, -1.2, 1.9, 2.0, 0.7, -0.4])
    eq, flipped = equivalents(q, robot.lower, robot.upper)
    assert flipped.any() and (~flipped).sum() >= 2  # q4 has room for a whole turn
    arm = robot.at(np.eye(4))
    T0 = arm.fk(q)
    for e in eq:
        assert np.all(e >= robot.lower) and np.all(e <= robot.upper)
        T = arm.fk(e)
        assert np.allclose(T[:3, 3], T0[:3, 3], atol=1e-9)
        assert np.allclose(T[:3, 2], T0[:3, 2], atol=1e-9)
    # Whole turns leave every link where it was; the flip does not (so it is re-checked).
    for e in eq[~flipped]:
        for A, B in zip(arm.geometry_placements(e), arm.geometry_placements(q)):
            assert np.allclose(A, B, atol=1e-9)


def test_propagated_aim_stays_in_the_cone():
    from sldseg.core.robot.consistency import propagated_aim

    rng = np.random.default_rng(3)
    for _ in range(200):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        c = rng.normal(size=3)
        P, D = propagated_aim(d, 0.2, c, n, TASK.max_angle, 0.2)
        assert abs(np.linalg.norm(D) - 1) < 1e-9
        assert math.acos(np.clip(-n @ D, -1, 1)) <= TASK.max_angle + 1e-9
        assert np.allclose(c - P, 0.2 * D)
        # A stream already inside the cone and no relaxing: kept as it is.
        if math.acos(np.clip(-n @ d, -1, 1)) < TASK.max_angle:
            assert np.allclose(propagated_aim(d, 0.2, c, n, TASK.max_angle, 0.0)[1], d)


@pytest.fixture(scope="module")
def girder_poses():
    from sldseg.app.cli_serve import SCENES
    from sldseg.core.clouds.cloud import load_cloud
    from sldseg.core.pipeline import Pipeline
    from sldseg.core.robot.placement import sidecar_base

    path = SCENES / "ribbed_girder.ply"
    cloud = load_cloud(path)
    robot, T = Robot.default(), sidecar_base(path)
    r = Pipeline(cloud, robot, T).run(Params())
    return robot, T, r.slds, r.poses, cloud.points


def test_girder_neighbours_share_arm_configuration(girder_poses):
    robot, T, slds, poses, pts = girder_poses
    assert poses.ok.sum() >= 1470  # was 1477 before consistency work; may not fall by over 1 %
    pairs = cKDTree(slds.centres).query_pairs(0.1, output_type="ndarray")
    dq = np.abs(poses.q[pairs[:, 0]] - poses.q[pairs[:, 1]])
    dq = dq[np.isfinite(dq).all(axis=1)]
    jumps = int(np.sum(dq.max(axis=1) > 1.0))
    print(f"\ngirder: {len(dq)} neighbour pairs within 0.1 m, {jumps} move a joint by over 1 rad")
    assert jumps < 2600  # 3715 with nearest-neighbour seeding alone, 2985 before whole patches were moved
    # Every pose (changed ones included) still passes every check, re-done independently.
    assert_valid(robot, T, poses, slds, pts, clearance_every=7)


def test_no_propagation_reproduces_plain_seeding(plane_scene):
    robot, T, discs, pts, shape = plane_scene
    a = select_poses(discs, robot, T, pts, solver=SolverParams(propagate_aim=False))
    b = select_poses(discs, robot, T, pts)
    assert a.counts()["ok"] == b.counts()["ok"] == len(discs.centres)
    assert_valid(robot, T, b, discs, pts)


def test_preferred_streams_stay_in_the_cone_and_meet_at_an_edge():
    from sldseg.core.robot.consistency import preferred_streams

    # Two faces meeting at a 90 degree edge along z: x = 0 (normal -x) and y = 0 (normal -y).
    s = np.linspace(0.02, 0.6, 30)
    z = np.linspace(0.0, 0.3, 4)
    a = np.array([(0.0, y, h) for y in s for h in z])
    b = np.array([(x, 0.0, h) for x in s for h in z])
    centres = np.concatenate([a, b])
    normals = np.concatenate([np.tile([-1.0, 0, 0], (len(a), 1)), np.tile([0, -1.0, 0], (len(b), 1))])
    d = preferred_streams(centres, normals, 0.3, TASK.max_angle)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    off = np.arccos(np.clip(np.einsum("ij,ij->i", d, -normals), -1, 1))
    assert off.max() <= TASK.max_angle + 1e-9
    # Next to the edge both sides lean over to each other: 90 - 2 * 30 degrees apart.
    first_a, first_b = d[0], d[len(a)]
    assert math.degrees(math.acos(first_a @ first_b)) == pytest.approx(30.0, abs=0.5)
    # Far from the edge (beyond the radius) the stream is straight on.
    far = centres[:, :2].max(axis=1) > 0.35  # distance from the edge
    assert off[far].max() < 1e-9


def test_corrugated_neighbours_share_arm_configuration():
    from sldseg.app.cli_serve import SCENES
    from sldseg.core.clouds.cloud import load_cloud
    from sldseg.core.pipeline import Pipeline
    from sldseg.core.robot.placement import sidecar_base

    path = SCENES / "corrugated.ply"
    cloud = load_cloud(path)
    robot, T = Robot.default(), sidecar_base(path)
    r = Pipeline(cloud, robot, T).run(Params(), optimise=False)
    poses, slds = r.poses, r.slds
    assert poses.ok.sum() >= 1713  # 1730 before consistency work; may not fall by over 1 %
    pairs = cKDTree(slds.centres).query_pairs(0.1, output_type="ndarray")
    dq = np.abs(poses.q[pairs[:, 0]] - poses.q[pairs[:, 1]])
    dq = dq[np.isfinite(dq).all(axis=1)]
    jumps = int(np.sum(dq.max(axis=1) > 1.0))
    print(f"\ncorrugated: {len(dq)} neighbour pairs within 0.1 m, {jumps} move a joint by over 1 rad")
    assert jumps < 1600  # 1982 with propagated aims alone (SolverParams(aim_radius=0))
    assert_valid(robot, T, poses, slds, cloud.points, clearance_every=7)


def test_patch_moves_keep_the_stream_axis_by_fk():
    from sldseg.core.robot.consistency import patch_moves

    robot = Robot.default()
    rng = np.random.default_rng(3)
    q = rng.uniform(np.maximum(robot.lower, -3.0), np.minimum(robot.upper, 3.0), (20, 6))
    q[:2, 0] = (3.2, -3.2)  # joint 1 (+-185 degrees) can turn by 2 pi only past +-175
    moves, flipped = patch_moves(q, robot.lower, robot.upper)
    assert flipped.any() and (~flipped).any()
    arm = robot.at(np.eye(4))
    T0 = arm.fk_many(q)
    for x in moves:
        ok = np.isfinite(x).all(axis=1)
        assert ok.any()
        assert np.all(x[ok] >= robot.lower) and np.all(x[ok] <= robot.upper)
        T = arm.fk_many(x[ok])
        assert np.allclose(T[:, :3, 3], T0[ok, :3, 3], atol=1e-9)
        assert np.allclose(T[:, :3, 2], T0[ok, :3, 2], atol=1e-9)


def test_smooth_patches_flips_the_smaller_patch_unless_invalid():
    from sldseg.core.robot.consistency import smooth_patches

    robot = Robot.default()
    # A row of 30 poses drifting smoothly; the middle 8 have the other wrist class.
    t = np.linspace(0.0, 0.5, 30)
    q = np.c_[t, -1.0 + t, 1.5 + 0.2 * t, 0.5 + t, 0.8 + 0.1 * t, np.zeros(30)]
    flip = np.arange(30)[10:18]
    q[flip, 3] += math.pi
    q[flip, 4] *= -1
    edges = np.c_[np.arange(29), np.arange(1, 30)]
    truth = np.c_[t, -1.0 + t, 1.5 + 0.2 * t, 0.5 + t, 0.8 + 0.1 * t, np.zeros(30)]
    checked = []

    def valid(ids, poses):
        checked.extend(ids.tolist())
        return np.ones(len(ids), dtype=bool)

    a = q.copy()
    assert smooth_patches(a, edges, robot.lower, robot.upper, valid, 1.0, 3) == 8
    assert np.allclose(a, truth)
    assert sorted(checked) == flip.tolist()  # every flipped pose, and only those, was re-checked
    # Flipped poses that fail the check stay as they were; so does the patch if that no longer helps.
    b = q.copy()
    assert smooth_patches(b, edges, robot.lower, robot.upper, lambda ids, p: np.zeros(len(ids), bool), 1.0, 3) == 0
    assert np.array_equal(b, q)
