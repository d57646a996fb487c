"""The partition rule (sldseg.core.segments.barriers): another surface between two SLDs cuts their edge.

Ribs in front of a wall and on the bundled girder partition; smooth surfaces (plane, convex
cylinder, corrugated sheet) do not; the fast KD-tree walk agrees with a dense brute force.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from sldseg.core.adjacency import PairSet
from sldseg.core.bundled import bundled
from sldseg.core.clouds.cloud import Cloud, load_cloud
from sldseg.core.params import Params, ParamsError
from sldseg.core.pipeline import Pipeline
from sldseg.core.plans.cost import stream_rule
from sldseg.core.robot.model import Robot, base_pose
from sldseg.core.segments.barriers import BarrierParams, blocked_pairs, sheet_reach
from sldseg.core.segments.graphs import combined_mask
from sldseg.core.simulation.scan import read_ply_labels, sld_parts
from sldseg.core.simulation.scenes import PARTS, make_scene
from tests import surfaces

RULE_OFF = Params(separate_across_surfaces=False)
FACING_Y = base_pose(0.0, 0.0, 0.0, math.pi / 2)  # the robot looks along +y, as at the girder
WALL_Y = 1.05  # the girder's web is this far in front of axis A1
RIBS_X = (-0.4, 0.4)


def as_cloud(points: np.ndarray, normals: np.ndarray) -> Cloud:
    return Cloud(points=points, normals=normals, path=Path("synthetic.npy"), source_format="npy", normals_from="file")


def grid(u0: float, u1: float, v0: float, v1: float, step: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
    u, v = np.meshgrid(np.arange(u0, u1 + 1e-9, step), np.arange(v0, v1 + 1e-9, step), indexing="ij")
    return u.ravel(), v.ravel()


def ribbed_wall(rng: np.random.Generator, rib_height: float = 0.15, thickness: float = 0.010):
    """A 2 m x 1 m wall (y = WALL_Y, facing -y) on a 5 mm grid with two vertical ribs at RIBS_X
    standing rib_height towards the robot: both faces and the end of each, 1 mm noise."""
    z = (0.15, 1.15)
    u, v = grid(-1.0, 1.0, *z)
    keep = np.all([np.abs(u - x) > thickness / 2 for x in RIBS_X], axis=0)
    parts = [(np.c_[u[keep], np.full(keep.sum(), WALL_Y), v[keep]], (0.0, -1.0, 0.0))]
    for x in RIBS_X:
        w, v = grid(WALL_Y - rib_height, WALL_Y, *z)
        for side in (-1.0, 1.0):
            parts.append((np.c_[np.full(len(w), x + side * thickness / 2), w, v], (side, 0.0, 0.0)))
        e, v = grid(x - thickness / 2, x + thickness / 2, *z)
        parts.append((np.c_[e, np.full(len(e), WALL_Y - rib_height), v], (0.0, -1.0, 0.0)))
    points = np.concatenate([p for p, _ in parts])
    normals = np.concatenate([np.tile(n, (len(p), 1)) for p, n in parts])
    return points + normals * rng.normal(0.0, 0.001, (len(points), 1)), normals


def spanning(labels: np.ndarray, member: np.ndarray, side: np.ndarray) -> list[int]:
    """Segments holding SLDs where ``member`` is set on more than one ``side``."""
    return [s for s in range(labels.max(initial=-1) + 1) if len(np.unique(side[(labels == s) & member])) > 1]


# ------------------------------------------------------------------- a wall with two ribs


@pytest.fixture(scope="module")
def rib_wall_runs():
    points, normals = ribbed_wall(np.random.default_rng(0))
    pipeline = Pipeline(as_cloud(points, normals), Robot.default(), FACING_Y)
    on = pipeline.run(Params(), optimise=False)
    off = pipeline.run(RULE_OFF, optimise=False)
    return on, off


def test_ribs_give_the_wall_between_them_segments_of_its_own(rib_wall_runs):
    on, off = rib_wall_runs
    c, n = on.slds.centres, on.slds.normals
    assert on.poses.ok.mean() >= 0.9
    wall = (n[:, 1] < -0.9) & (c[:, 1] > WALL_Y - 0.01)
    side = np.digitize(c[:, 0], RIBS_X)
    assert np.bincount(side[wall & on.poses.ok]).min() >= 200  # plenty of wall on each side
    assert spanning(off.labels, wall, side), "the control: without the rule, B joins the wall across a rib"
    assert spanning(on.labels, wall, side) == []
    # The wall between the ribs is still segmented, not scattered into isolated discs.
    middle = wall & (side == 1) & on.poses.ok
    assert (on.labels[middle] >= 0).mean() >= 0.98
    # Computed once for the pose set: switching the rule was a mask.
    assert "barriers" in on.seconds and not {"slds", "poses", "pairs", "barriers"} & set(off.seconds)
    assert off.criteria is on.criteria


def test_the_stream_never_stays_on_across_a_rib_with_the_rule(rib_wall_runs):
    """The stream rule follows the partition: no plan of the rule's result blasts across a rib;
    without the rule, the plans do (the control)."""
    on, off = rib_wall_runs
    c, n = on.slds.centres, on.slds.normals
    wall = (n[:, 1] < -0.9) & (c[:, 1] > WALL_Y - 0.01)
    side = np.digitize(c[:, 0], RIBS_X)

    def blasted_across(result) -> int:
        count = 0
        for s in result.plan.schedules.values():
            a, b = s.order[:-1], s.order[1:]
            count += int((s.stream_on[1:] & wall[a] & wall[b] & (side[a] != side[b])).sum())
        return count

    assert blasted_across(off) > 0
    assert blasted_across(on) == 0
    # The rule itself, on the pairs it cut that the stream rule alone would blast across.
    crit = on.criteria
    a, b = crit.i[crit.blocked], crit.j[crit.blocked]
    free = stream_rule(a, b, c, n, on.poses.q, Params())
    assert free.sum() > 50
    cut = stream_rule(a, b, c, n, on.poses.q, Params(), blocked=PairSet(a, b, crit.n))
    assert not cut.any()
    assert np.array_equal(stream_rule(a, b, c, n, on.poses.q, RULE_OFF, blocked=PairSet(a, b, crit.n)), free)


def test_only_edges_across_a_rib_are_cut(rib_wall_runs):
    on, _ = rib_wall_runs
    crit, c, n = on.criteria, on.slds.centres, on.slds.normals
    wall = (n[:, 1] < -0.9) & (c[:, 1] > WALL_Y - 0.01)
    side = np.digitize(c[:, 0], RIBS_X)
    edges = combined_mask(crit, RULE_OFF) & wall[crit.i] & wall[crit.j]  # B's edges between wall discs
    across = side[crit.i] != side[crit.j]
    assert (edges & across).sum() > 50
    assert crit.blocked[edges & across].all()
    assert crit.blocked[edges & ~across].sum() <= 0.001 * (edges & ~across).sum()


def test_a_rib_lower_than_the_lift_does_not_partition():
    """Straight-on streams 0.2 m long over a wall's discs: a 0.15 m rib cuts every pair across
    it and none beside it; a 0.03 m rib (below lift + radius) cuts nothing."""
    rng = np.random.default_rng(1)
    rib = RIBS_X[1]
    xs, zs = np.meshgrid(rib + np.arange(-0.225, 0.226, 0.05), np.arange(0.3, 0.501, 0.05))
    centres = np.c_[xs.ravel(), np.full(xs.size, WALL_Y), zs.ravel()]
    normals = np.tile([0.0, -1.0, 0.0], (len(centres), 1))
    pairs = cKDTree(centres).query_pairs(0.2, output_type="ndarray")
    across = (centres[pairs[:, 0], 0] < rib) != (centres[pairs[:, 1], 0] < rib)
    assert across.sum() > 50 and (~across).sum() > 50
    for height, expect in ((0.15, across), (0.03, np.zeros(len(pairs), dtype=bool))):
        points, _ = ribbed_wall(rng, rib_height=height)
        got = blocked_pairs(points, centres, normals, centres + 0.2 * normals, pairs[:, 0], pairs[:, 1])
        assert np.array_equal(got, expect), height


# ------------------------------------------------------------------- smooth surfaces


def wall_plane(rng):
    """tests.surfaces.plane stood up as a wall in front of the robot (2 mm noise, 1 cm spacing)."""
    pts, _ = surfaces.plane(rng, size=1.6)
    return np.c_[pts[:, 0] - 0.8, WALL_Y - pts[:, 2], pts[:, 1] - 0.4], np.tile([0.0, -1.0, 0.0], (len(pts), 1))


def convex_cylinder(rng):
    """tests.surfaces.cylinder (r = 0.3 m, vertical axis), its front 1.05 m from the robot: the
    half a scanner at the robot sees."""
    pts, normal_at = surfaces.cylinder(rng, radius=0.3, length=1.0)
    normals = normal_at(pts)
    front = normals[:, 1] < 0.0
    return pts[front] + [0.0, WALL_Y + 0.3, 0.2], normals[front]


def corrugated_sheet(rng, pitch=0.6, depth=0.2, trough=0.2, crest=0.2, low=1.7):
    """A trapezoidal corrugated roof over the robot (the corrugated scene's dimensions): troughs
    at z = low, crests depth higher, corrugations along y; 5 mm spacing, 2 mm noise, normals down."""
    side = (pitch - trough - crest) / 2
    xs = np.arange(-0.9, 0.9, 0.0005)
    f = np.mod(xs + trough / 2, pitch)
    rise = np.clip((f - trough) / side, 0, 1) - np.clip((f - trough - side - crest) / side, 0, 1)
    zs = low + depth * rise
    arc = np.r_[0.0, np.cumsum(np.hypot(np.diff(xs), np.diff(zs)))]
    s = np.arange(0.0, arc[-1], 0.005)
    px, pz = np.interp(s, arc, xs), np.interp(s, arc, zs)
    tx, tz = np.gradient(px), np.gradient(pz)
    nx, nz = tz, -tx  # the tangent turned towards -z
    length = np.hypot(nx, nz)
    u, y = np.meshgrid(np.arange(len(s)), np.arange(-0.6, 0.6, 0.005), indexing="ij")
    u, y = u.ravel(), y.ravel()
    normals = np.c_[nx[u] / length[u], np.zeros(len(u)), nz[u] / length[u]]
    points = np.c_[px[u], y, pz[u]] + normals * rng.normal(0.0, 0.002, (len(u), 1))
    return points, normals


@pytest.mark.parametrize("surface, base", [(wall_plane, FACING_Y), (convex_cylinder, FACING_Y),
                                           (corrugated_sheet, np.eye(4))])
def test_smooth_surfaces_are_not_partitioned(surface, base):
    points, normals = surface(np.random.default_rng(2))
    result = Pipeline(as_cloud(points, normals), Robot.default(), base).run(Params(), optimise=False)
    crit = result.criteria
    edges = combined_mask(crit, RULE_OFF)
    assert result.poses.ok.mean() >= 0.9 and edges.sum() > 1000
    print(f"\n{surface.__name__}: {crit.blocked.sum()} of {len(crit.i)} candidate pairs blocked, "
          f"{(edges & crit.blocked).sum()} of {edges.sum()} edges of B")
    assert (edges & crit.blocked).sum() == 0
    assert crit.blocked.sum() <= 0.001 * len(crit.i)


# ------------------------------------------------------------------- against brute force


def reference_corners(centres, normals, nozzles, lift):
    """Sheet corners from the rule's words: where each stream is lift above its disc's plane
    (the lifted normal without a nozzle), and the nozzle exits."""
    up = nozzles - centres
    length = np.linalg.norm(up, axis=1, keepdims=True)
    has = np.isfinite(length[:, 0])
    unit = np.where(has[:, None], up / np.where(has[:, None], length, 1.0), normals)
    foot = centres + unit * (lift / np.einsum("ij,ij->i", unit, normals))[:, None]
    return foot, np.where(has[:, None], nozzles, foot)


def test_the_fast_test_agrees_with_a_dense_brute_force():
    rng = np.random.default_rng(3)
    params = BarrierParams()
    r, outer = params.radius, sheet_reach(params)
    # Discs on a noisy floor z = 0 with normals up to about 45° off +z (so that many points near
    # a sheet lie behind one of its two planes), streams within 30° of them, 0.15-0.3 m long.
    m = 240
    centres = np.c_[rng.uniform(0.0, 1.0, (m, 2)), rng.normal(0.0, 0.002, m)]
    normals = np.c_[rng.uniform(-1.0, 1.0, (m, 2)), np.ones(m)]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    tilt, azimuth = rng.uniform(0.0, math.radians(30.0), m), rng.uniform(0.0, 2 * math.pi, m)
    helper = np.cross(normals, [1.0, 0.0, 0.0])
    helper /= np.linalg.norm(helper, axis=1, keepdims=True)
    other = np.cross(normals, helper)
    streams = (np.cos(tilt)[:, None] * normals + np.sin(tilt)[:, None]
               * (np.cos(azimuth)[:, None] * helper + np.sin(azimuth)[:, None] * other))
    nozzles = centres + rng.uniform(0.15, 0.3, (m, 1)) * streams
    nozzles[rng.random(m) < 0.1] = np.nan  # some without a pose: the lifted spot path alone
    # The floor itself (to be ignored), a plate standing on it, and loose points above it.
    fx, fy = grid(-0.2, 1.2, -0.2, 1.2, 0.01)
    floor = np.c_[fx, fy, rng.normal(0.0, 0.002, len(fx))]
    px, pz = grid(0.0, 1.0, 0.0, 0.2, 0.005)
    plate = np.c_[px, 0.55 + 0.3 * (px - 0.5), pz]
    loose = rng.uniform([0.0, 0.0, 0.0], [1.0, 1.0, 0.35], (300, 3))
    points = np.concatenate([floor, plate, loose])
    pairs = cKDTree(centres).query_pairs(0.3, output_type="ndarray")
    pairs = pairs[rng.choice(len(pairs), 400, replace=False)]
    i, j = pairs[:, 0], pairs[:, 1]
    got = blocked_pairs(points, centres, normals, nozzles, i, j, params)

    foot, top = reference_corners(centres, normals, nozzles, params.lift)
    side = 121
    s, t = (a.ravel()[:, None] for a in np.meshgrid(np.linspace(0, 1, side), np.linspace(0, 1, side), indexing="ij"))
    sure, never = np.zeros(len(i), bool), np.zeros(len(i), bool)
    for k, (a, b) in enumerate(zip(i, j)):
        samples = (1 - s) * ((1 - t) * foot[a] + t * foot[b]) + s * ((1 - t) * top[a] + t * top[b])
        q = samples.reshape(side, side, 3)
        grid_step = max(np.linalg.norm(q[1:, 1:] - q[:-1, :-1], axis=2).max(),
                        np.linalg.norm(q[1:, :-1] - q[:-1, 1:], axis=2).max())  # a sample cell's diameter
        reach = outer + grid_step  # every point of the sheet is within a step of a sample
        ahead = (((points - centres[a]) @ normals[a] > params.margin)
                 & ((points - centres[b]) @ normals[b] > params.margin)
                 & np.all((points > samples.min(axis=0) - reach) & (points < samples.max(axis=0) + reach), axis=1))
        d = cKDTree(points[ahead]).query(samples, distance_upper_bound=reach)[0] if ahead.any() else np.full(1, np.inf)
        sure[k] = (d <= r).any()  # a sample is a point of the sheet
        never[k] = not (d <= reach).any()
    print(f"\nbrute force: {sure.sum()} surely blocked, {never.sum()} never, {(~sure & ~never).sum()} in the band")
    assert sure.sum() >= 40 and never.sum() >= 40, (sure.sum(), never.sum())
    assert got[sure].all(), np.flatnonzero(sure & ~got)
    assert not got[never].any(), np.flatnonzero(never & got)
    assert (~sure & ~never).sum() <= 0.2 * len(i)  # few pairs in the band between r and the outer reach


# ------------------------------------------------------------------- the bundled girder


def test_the_girder_web_is_cut_at_its_ribs():
    path = bundled("scenes", "ribbed_girder.ply")
    scene = make_scene("ribbed_girder")
    pipeline = Pipeline(load_cloud(path), Robot.default(), scene.T_world_base)
    on = pipeline.run(Params(), optimise=False)
    off = pipeline.run(RULE_OFF, optimise=False)
    parts = sld_parts(on.slds.point_labels, read_ply_labels(path)["part"], len(on.slds))
    web = parts == PARTS.index("web")
    half = scene.params.rib_spacing / 2
    side = np.digitize(on.slds.centres[:, 0], [-half, half])
    assert web.sum() > 900 and np.bincount(side[web]).min() > 100
    assert len(spanning(off.labels, web, side)) >= 1  # experiment 3's finding: a web segment across
    assert spanning(on.labels, web, side) == []
    assert on.n_segments > off.n_segments
    print(f"\ngirder: {on.criteria.blocked.sum()} of {len(on.criteria.i)} pairs blocked in "
          f"{on.seconds['barriers']:.2f} s; segments {off.n_segments} -> {on.n_segments}")


# ------------------------------------------------------------------- parameters and plumbing


def test_parameters_refuse_nonsense():
    with pytest.raises(ParamsError, match="separate_across_surfaces must be True or False"):
        Params(separate_across_surfaces="yes")
    assert Params().separate_across_surfaces is True
    with pytest.raises(ParamsError, match="margin \\+ radius must be below lift"):
        BarrierParams(lift=0.02)
    with pytest.raises(ParamsError, match="radius must be a positive"):
        BarrierParams(radius=-0.01)
    assert sheet_reach(BarrierParams()) == pytest.approx(0.010)  # the stream tube pose selection keeps free

