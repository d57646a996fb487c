"""Pose selection's early exits change no answer.

`select_poses` rules out, before any IK, aims where the nozzle alone is proven to hit the
environment (`aims.nozzle_prober`), once an SLD's failure reason is already the deepest one.
These tests check that (a) the poses and statuses on the demo scenes and the bundled scans are
those of the code before the early exits, stored in tests/data/poses_reference.npz (written by
`python tests/test_poses_speed.py --write` from the code before the change), (b) the prober
never calls an aim doomed whose converged pose is free, and (c) with the prober switched off
(the path before) the answers on a scene with many hidden discs are the same. All of it is of the
search (`SEARCH`): the pose field that follows it re-poses SLDs on purpose (tests/test_pose_field.py).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from sldseg.core.robot import aims as aims_mod
from sldseg.core.robot import region_search as region_search_mod
from sldseg.core.robot.environment import Environment
from sldseg.core.robot.ik import solve_aim
from sldseg.core.robot.model import Robot, base_pose
from sldseg.core.robot.poses import SolverParams, Status, select_poses
from sldseg.core.robot.task import TaskParams
from tests.robot_checks import independent_aim, independent_self_collision, point_clearance

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "tests" / "data" / "poses_reference.npz"
#: The search alone, without the pose field after it: what the reference holds.
SEARCH = SolverParams(field_sweeps=0)
CASES = ("channel", "corrugated", "ribbed_girder", "panel", "beams")


def case(name: str):
    """(SLDs, robot, T_world_base, environment) as the pipeline builds them for one demo scene or scan."""
    from sldseg.core.clouds.cloud import load_cloud
    from sldseg.core.clouds.sld import generate_slds
    from sldseg.core.params import Params
    from sldseg.core.pipeline import facing_base
    from sldseg.core.robot.placement import sidecar_base

    if name in ("channel", "corrugated", "ribbed_girder"):
        path = ROOT / "assets" / "scenes" / f"{name}.ply"
        T = sidecar_base(path)
    elif name == "panel":
        path, T = ROOT / "assets" / "scans" / "scanned_panel_with_hole.ply", base_pose(-0.2, 0.07, 0.0, math.pi / 2)
    else:
        path, T = ROOT / "assets" / "scans" / "steel_beams_tls.txt", base_pose(-1.2, 18.5, 4.9, 0.0)
    cloud = load_cloud(path)
    slds = generate_slds(cloud.points, cloud.normals, Params())
    robot = Robot.default()
    if cloud.normals is None:
        slds = facing_base(slds, T[:3, 3])
    return slds, robot, T, Environment(cloud.points, SolverParams().octree_resolution)


@pytest.fixture(scope="module")
def reference():
    if not REFERENCE.is_file():
        pytest.skip(f"no reference {REFERENCE}")
    return np.load(REFERENCE)


@pytest.mark.parametrize("name", CASES)
def test_same_answers_as_before(name, reference):
    slds, robot, T, env = case(name)
    np.testing.assert_allclose(slds.centres, reference[f"{name}_centres"], atol=1e-5)  # same inputs
    p = select_poses(slds, robot, T, env, solver=SEARCH)
    ref_q, ref_status = reference[f"{name}_q"], reference[f"{name}_status"]
    same = (p.status == ref_status) & (np.isnan(p.q).all(1) == np.isnan(ref_q).all(1))
    ok = same & (p.status == Status.OK)
    assert np.abs(p.q[ok] - ref_q[ok]).max(initial=0.0) <= 1e-9
    # Anything that differs must be a pose the old code missed, and it must pass the FK re-check.
    tree = env.tree
    task = TaskParams()
    arm = robot.at(T)
    for i in np.nonzero(~same)[0]:
        assert ref_status[i] != Status.OK and p.status[i] == Status.OK, (i, ref_status[i], p.status[i])
        s, ang, miss = independent_aim(arm, p.q[i], slds.centres[i], slds.normals[i])
        assert task.standoff_min - 1e-6 <= s <= task.standoff_max + 1e-6 and ang <= task.max_angle + 1e-6
        assert miss <= task.aim_tolerance and robot.within_limits(p.q[i])
        assert not independent_self_collision(robot, p.q[i])
        assert point_clearance(arm, p.q[i], tree) >= task.clearance - 1e-6


def _plate_scene():
    """A wall 1.3 m ahead with a plate 0.3 m in front of a band of it: many discs cannot be posed."""
    rng = np.random.default_rng(3)
    n = 20_000
    wall = np.c_[np.full(n, 1.3), rng.uniform(-0.5, 0.5, n), rng.uniform(0.5, 1.3, n)]
    plate = np.c_[np.full(n // 2, 1.0), rng.uniform(-0.5, 0.5, n // 2), rng.uniform(0.8, 1.0, n // 2)]

    @dataclass(frozen=True)
    class Discs:
        centres: np.ndarray
        normals: np.ndarray

    m = 300
    c = np.c_[np.full(m, 1.3), rng.uniform(-0.45, 0.45, m), rng.uniform(0.55, 1.25, m)]
    return Discs(c, np.tile([-1.0, 0.0, 0.0], (m, 1))), Environment(np.r_[wall, plate], 0.02)


def test_prober_off_gives_same_answers(monkeypatch):
    robot = Robot.default()
    discs, env = _plate_scene()
    new = select_poses(discs, robot, np.eye(4), env, solver=SEARCH)
    assert (new.status == Status.ENVIRONMENT_COLLISION).sum() > 5  # the early exit has work to do
    monkeypatch.setattr(region_search_mod, "nozzle_prober", lambda *a, **k: None)
    old = select_poses(discs, robot, np.eye(4), env, solver=SEARCH)
    np.testing.assert_array_equal(new.status, old.status)
    np.testing.assert_array_equal(np.isnan(new.q), np.isnan(old.q))
    ok = new.ok
    assert np.abs(new.q[ok] - old.q[ok]).max(initial=0.0) <= 1e-9


def test_prober_is_conservative():
    """Every converged pose at an aim the prober calls doomed does collide with the environment."""
    robot = Robot.default().at(np.eye(4))
    discs, env = _plate_scene()
    task, ik = TaskParams(), SolverParams().ik
    hit = aims_mod.nozzle_prober(robot, env, task, ik)
    assert hit is not None
    P, D = aims_mod.candidate_aims(discs.centres, discs.normals, robot.T_world_base[:3, 3], task, SolverParams())
    R_bw, t_bw = robot.T_base_world[:3, :3], robot.T_base_world[:3, 3]
    n_doomed = n_checked = 0
    for i in range(0, len(P), 3):
        for c in range(0, P.shape[1], 2):
            doomed = hit(P[i, c], D[i, c])
            n_doomed += doomed
            if not doomed:
                continue
            q, conv, _ = solve_aim(robot, R_bw @ P[i, c] + t_bw, R_bw @ D[i, c], robot.home, ik)
            if conv:
                n_checked += 1
                assert robot.environment_collision(q, env, task.clearance), (i, c)
    assert n_doomed > 0 and n_checked > 0
    # Far from everything nothing is doomed.
    assert not hit(np.array([0.5, 0.0, 3.0]), np.array([0.0, 0.0, 1.0]))


def write_reference() -> None:
    out = {}
    for name in CASES:
        slds, robot, T, env = case(name)
        p = select_poses(slds, robot, T, env, solver=SEARCH)
        out[f"{name}_q"], out[f"{name}_status"] = p.q, p.status
        out[f"{name}_centres"] = slds.centres.astype(np.float32)
        print(name, len(slds.centres), p.counts())
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(REFERENCE, **out)


if __name__ == "__main__" and "--write" in sys.argv:
    sys.path.insert(0, str(ROOT))
    write_reference()


def test_clearance_check_in_one_call_matches_a_coal_call_per_link():
    """`environment_collision` (one pinocchio computeCollisions over links + octree) against coal
    called link by link, on random poses near a plate scene, for two margins and a moved base."""
    import coal
    import pinocchio as pin

    robot = Robot.default()
    _, env = _plate_scene()
    rng = np.random.default_rng(2)
    Q = rng.uniform(np.maximum(robot.lower, -3.0), np.minimum(robot.upper, 3.0), (600, 6))
    objs = robot.geom_model.geometryObjects
    for T in (np.eye(4), base_pose(0.3, -0.2, 0.1, 0.7)):
        arm = robot.at(T)
        for margin in (0.03, 0.0):
            req = coal.CollisionRequest()
            req.security_margin = margin
            hits = 0
            for q in Q:
                pin.updateGeometryPlacements(arm.model, arm.data, arm.geom_model, arm.geom_data, q)
                expected = False
                for i in robot.moving_geoms:
                    M = T @ arm.geom_data.oMg[i].homogeneous
                    res = coal.CollisionResult()
                    if coal.collide(objs[i].geometry, coal.Transform3s(M[:3, :3].copy(), M[:3, 3].copy()),
                                    env.octree, coal.Transform3s(), req, res):
                        expected = True
                        break
                hits += expected
                assert arm.environment_collision(q, env, margin) == expected
            assert 20 < hits < len(Q) - 20  # both answers are exercised


def test_one_segment_stream_test_matches_the_batch():
    _, env = _plate_scene()
    rng = np.random.default_rng(4)
    ends = np.c_[np.full(2000, 1.3), rng.uniform(-0.5, 0.5, 2000), rng.uniform(0.7, 1.1, 2000)]
    d = rng.normal(size=(2000, 3)) * [0.1, 0.3, 0.3] - [1.0, 0.0, 0.0]
    starts = ends + rng.uniform(0.03, 0.45, (2000, 1)) * d / np.linalg.norm(d, axis=1)[:, None]
    r, ign = TaskParams().stream_radius, TaskParams().stream_ignore_radius
    one = np.array([env.segment_blocked(s, e, r, ign) for s, e in zip(starts, ends)])
    batch = np.array([env.segments_blocked(s[None], e[None], r, ign)[0] for s, e in zip(starts, ends)])
    np.testing.assert_array_equal(one, batch)
    assert 100 < one.sum() < 1900


def test_preferred_streams_match_a_numpy_reference():
    from scipy.spatial import cKDTree

    from sldseg.core.robot.consistency import into_cones, preferred_streams

    rng = np.random.default_rng(6)
    centres = rng.uniform(0.0, 1.0, (1500, 3)) * [1.0, 1.0, 0.1]
    normals = rng.normal(size=(1500, 3)) * 0.2 + [0.0, 0.0, 1.0]
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    pairs = cKDTree(centres).query_pairs(0.3, output_type="ndarray")
    w = 1.0 - np.linalg.norm(centres[pairs[:, 0]] - centres[pairs[:, 1]], axis=1) / 0.3
    mean = normals.copy()
    np.add.at(mean, pairs[:, 0], w[:, None] * normals[pairs[:, 1]])
    np.add.at(mean, pairs[:, 1], w[:, None] * normals[pairs[:, 0]])
    np.testing.assert_allclose(preferred_streams(centres, normals, 0.3, 0.5), into_cones(-mean, -normals, 0.5),
                               atol=1e-12)
