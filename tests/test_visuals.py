"""The app's pure drawing helpers: disc orientation, colours, graph images, histograms."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sldseg.app import visuals
from sldseg.core.clouds.cloud import thinned
from sldseg.core.params import Params
from sldseg.core.plans.waypoints import Waypoints
from sldseg.core.segments.clustering import ISOLATED, NO_POSE
from sldseg.core.segments.graphs import pair_criteria


def test_disc_rotations_turn_z_onto_each_normal():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n = np.vstack([n, [[0, 0, 1.0], [0, 0, -1.0]]])
    wxyz = visuals.disc_rotations(n)
    R = Rotation.from_quat(wxyz[:, [1, 2, 3, 0]])  # scipy is xyzw
    assert np.allclose(R.apply([0.0, 0.0, 1.0]), n, atol=1e-9)


def test_label_colours_are_distinct_and_neutral_for_isolated_and_unposed():
    labels = np.array([0, 1, 2, 3, 4, ISOLATED, NO_POSE, 0])
    c = visuals.label_colors(labels)
    assert len({tuple(x) for x in c[:5]}) == 5
    assert (c[0] == c[7]).all()
    assert (c[5] == visuals.ISOLATED_RGB).all() and (c[6] == visuals.NO_POSE_RGB).all()
    for grey in (visuals.ISOLATED_RGB, visuals.NO_POSE_RGB):  # neutral: no hue
        assert np.ptp(grey.astype(int)) <= 10


def test_graph_images_order_slds_by_segment_and_mark_edges():
    # Two segments of three SLDs each, interleaved in index order, far apart.
    centres = np.array([[0, 0, 0], [5, 0, 0], [0.05, 0, 0], [5.05, 0, 0], [0.1, 0, 0], [5.1, 0, 0]], float)
    normals = np.tile([0, 0, 1.0], (6, 1))
    q = np.zeros((6, 6))
    labels = np.array([0, 1, 0, 1, 0, 1])
    images = visuals.graph_images(pair_criteria(centres, normals, q, 0.2), Params(), labels, size=6)
    B = images["B"][:, :, 0] == 0
    expected = np.zeros((6, 6), bool)
    expected[:3, :3] = expected[3:, 3:] = True  # blocks, once ordered by segment
    np.fill_diagonal(expected, False)
    assert np.array_equal(B, expected)


def test_path_segments_split_blasting_from_linking():
    centres = np.c_[np.arange(5.0), np.zeros(5), np.zeros(5)]
    on = np.array([False, True, True, False, False])
    w = Waypoints(q=np.zeros((5, 6)), t_s=np.arange(5.0), stream_on=on, run=np.array([0, 0, 0, 1, 2]),
                  segment=np.array([0, 0, 0, ISOLATED, 1]), sld_id=np.array([0, 1, 2, 4, 3]),
                  centres=centres[[0, 1, 2, 4, 3]], normals=np.tile([0.0, 0.0, 1.0], (5, 1)))
    blast, link = visuals.path_segments(w)
    assert blast.shape == (2, 2, 3) and link.shape == (2, 2, 3)
    assert np.allclose(link[:, :, 0], [[2, 4], [4, 3]])
    assert [list(w.sld_id[s]) for s in w.run_slices()] == [[0, 1, 2], [4], [3]]
    colors = visuals.path_colors(w)  # each pass in its segment's disc colour, darkened
    assert colors.shape == (2, 2, 3) and np.all(colors == (visuals.label_colors(np.array([0])) * 0.6).astype(np.uint8))


def test_the_neutral_colouring_is_grey_and_lighter_higher_up():
    points = np.c_[np.zeros((3, 2)), [0.0, 1.0, 2.0]]
    c = visuals.neutral_colors(points)
    assert np.all(c[:, 0] == c[:, 1]) and np.all(c[:, 1] == c[:, 2]) and c[0, 0] < c[1, 0] < c[2, 0]


def test_a_reopened_plan_file_shows_the_same_waypoints_as_the_computed_plan(tmp_path, panel):
    from sldseg.app.plan_view import result_waypoints
    from sldseg.core.pipeline import Pipeline, robot_description
    from sldseg.core.plans.formats.plan_file import PlanContext, load_plan, plan_document, write_plan
    from sldseg.core.plans.waypoints import plan_waypoints
    from sldseg.core.robot.model import Robot, base_pose
    from sldseg.core.robot.task import TaskParams

    robot = Robot.default()
    T = base_pose(-0.2, 0.07, 0.0, np.pi / 2)
    r = Pipeline(panel, robot, T).run(Params(), optimise=False)
    ctx = PlanContext(n_points=len(panel.points), centres=r.slds.centres, normals=r.slds.normals, q=r.poses.q,
                      status_names=("ok",) * len(r.slds), params=r.params, task=TaskParams(),
                      robot=robot_description(robot, T))
    computed = result_waypoints(r)
    reopened = plan_waypoints(load_plan(write_plan(plan_document(r.plan, ctx), tmp_path)[0]))
    for field in ("sld_id", "segment", "stream_on", "run"):
        assert np.array_equal(getattr(computed, field), getattr(reopened, field)), field
    for field in ("q", "t_s", "centres", "normals"):
        assert np.allclose(getattr(computed, field), getattr(reopened, field)), field


def test_playback_follows_the_plans_timing():
    t = np.array([0.0, 1.0, 3.0])
    q = np.array([[0.0] * 6, [1.0] * 6, [3.0] * 6])
    wall, frames = visuals.playback(t, q, speedup=2.0, fps=4.0)
    assert wall[-1] == pytest.approx(1.5) and np.allclose(np.diff(wall), 0.25)
    assert np.allclose(frames[:, 0], 2.0 * wall)  # q rises 1 rad per plan second here
    assert np.allclose(frames[-1], q[-1])


def test_joint_histograms_count_every_pose_once_per_joint():
    q = np.radians(np.array([[10, -170, 179, 0, 0, 0], [12, 190, -181, 0, 0, 0]], float))
    counts, edges = visuals.joint_histograms(q, bins=36)
    assert counts.shape == (6, 36) and (counts.sum(axis=1) == 2).all()
    # Angles are wrapped into [-180°, 180°): 190° is -170° and -181° is 179°.
    assert counts[1, 1] == 2 and counts[2, 35] == 2 and counts[0, 19] == 2


def test_the_browser_gets_a_bounded_seeded_preview_of_big_clouds():
    assert thinned(10, 20) == slice(None)
    keep = thinned(5_000_000, 1_000_000)
    assert len(keep) == 1_000_000 and len(np.unique(keep)) == 1_000_000 and np.all(np.diff(keep) > 0)
    assert np.array_equal(keep, thinned(5_000_000, 1_000_000))
    # Evenly thinned: each tenth of the cloud keeps about a tenth of the preview.
    assert np.allclose(np.histogram(keep, bins=10, range=(0, 5_000_000))[0], 100_000, rtol=0.02)


def test_dose_colours_follow_the_classes_and_the_legend_gives_their_shares():
    ratio = np.array([0.0, 0.5, 0.95, 1.0, 1.9, 2.5, 3.0, 0.4])
    maintained = np.array([True] * 7 + [False])
    c = visuals.dose_colors(ratio, maintained, under_below=0.9, over_above=2.0).astype(int)
    hue = np.argmax(c, axis=1)  # 2: blue (under), 1: green (on target), 0: red (over)
    assert hue[:2].tolist() == [2, 2] and hue[2:5].tolist() == [1, 1, 1] and hue[5:7].tolist() == [0, 0]
    assert c[3].sum() > c[4].sum() and c[6].sum() < c[5].sum()  # darker away from the target
    assert np.ptp(c[7]) == 0  # not maintained: a grey
    summary = {"share_ok": 0.5, "share_under": 0.25, "share_over": 0.25, "target_dose_s_m2": 125.0,
               "dose_median": 1.2, "overspray": 0.1}
    legend = visuals.dose_legend(summary)
    assert "on target 50 %" in legend and "under target 25 %" in legend and "overspray 10 %" in legend


def test_view_origin_is_zero_near_the_frame_origin_and_a_whole_metre_centre_far_from_it():
    from sldseg.app.visuals import LOCAL_ORIGIN_BEYOND, local, view_origin

    near = np.array([[-LOCAL_ORIGIN_BEYOND, 0.0, 3.0], [5.0, LOCAL_ORIGIN_BEYOND, -2.0]])
    assert np.all(view_origin(near) == 0.0) and np.all(view_origin(np.zeros((0, 3))) == 0.0)
    far = np.array([[700_000.25, 5_000_000.5, 10.0], [700_010.75, 5_000_004.5, 12.0]])
    origin = view_origin(far)
    np.testing.assert_array_equal(origin, [700_006.0, 5_000_002.0, 11.0])
    drawn = local(far, origin)
    assert drawn.dtype == np.float32
    np.testing.assert_allclose(drawn.astype(np.float64) + origin, far, atol=1e-6)


def test_pose_status_colours_legend_and_summary_count_every_status():
    from sldseg.core.robot.poses import STATUS_NAMES, Status

    status = np.array([Status.OK] * 5 + [Status.ENVIRONMENT_COLLISION] * 3 + [Status.JOINT_LIMITS] * 2
                      + [Status.STREAM_BLOCKED], dtype=np.int8)
    colors = visuals.status_colors(status)
    assert colors.shape == (11, 3) and colors.dtype == np.uint8
    assert len({tuple(c) for c in visuals.STATUS_RGB.tolist()}) == len(STATUS_NAMES)  # one colour each
    np.testing.assert_array_equal(colors[5], visuals.STATUS_RGB[Status.ENVIRONMENT_COLLISION])
    legend = visuals.status_legend(status)
    assert "<" not in legend  # viser's markdown shows no inline HTML: swatches are characters
    for name, n in (("ok", 5), ("environment collision", 3), ("joint limits", 2), ("stream blocked", 1),
                    ("out of reach", 0), ("self collision", 0)):
        assert f"{name}: {n}" in legend
    assert visuals.failure_summary(status) == "; 6 without: 3 environment collision, 2 joint limits, 1 stream blocked"
    assert visuals.failure_summary(status[:5]) == ""


def test_the_frame_top_and_side_views_fit_the_discs_from_where_they_say():
    from types import SimpleNamespace

    from sldseg.app.panels.layers import FILL, PANEL_SHARE, Framing, heading, screen, turned, view_from
    from sldseg.core.robot.model import base_pose

    rng = np.random.default_rng(0)
    points = rng.uniform([2.0, -1.0, 1.0], [4.0, 1.0, 2.0], (500, 3))
    base = base_pose(0.0, 0.0, 0.0)  # the robot on the -x side of the cloud
    framing = Framing(points, 0.04, turned(heading(points, base), np.radians(35.0), np.radians(30.0)))
    np.testing.assert_allclose(heading(points, base), [-1.0, 0.0, 0.0], atol=0.02)
    fov, width, height = np.radians(60.0), 1600, 900
    for view in ("frame", "top", "side"):
        client = SimpleNamespace(camera=SimpleNamespace(fov=fov, image_width=width, image_height=height))
        view_from(client, framing, base, view, origin=np.array([1.0, 0.0, 0.0]))
        cam = client.camera
        position, look_at = np.asarray(cam.position) + [1.0, 0.0, 0.0], np.asarray(cam.look_at) + [1.0, 0.0, 0.0]
        offset = position - look_at
        if view == "top":
            np.testing.assert_allclose(offset[:2], 0.0, atol=1e-9)
            assert offset[2] > 1.0 and np.asarray(cam.up_direction)[0] > 0.99  # robot (-x) at the bottom
        elif view == "side":
            assert abs(offset[2]) < 1e-9 and offset[0] < -1.0  # level, from the robot's side
        else:
            assert offset[0] < 0.0 and offset[2] > 0.0  # from the robot's side, from above
            np.testing.assert_allclose(offset / np.linalg.norm(offset), framing.direction, atol=1e-9)
        # Every point shows in the free view (left of the panel), as close as that allows.
        at, depth = screen(points, position, look_at, np.asarray(cam.up_direction), fov, width / height)
        assert np.all(depth > 0)
        free_x = (at[:, 0] + PANEL_SHARE) / (1.0 - PANEL_SHARE)  # -1 to 1 across the free view
        assert np.all(np.abs(free_x) <= FILL + 1e-9) and np.all(np.abs(at[:, 1]) <= FILL + 1e-9)
        assert max(np.ptp(free_x), np.ptp(at[:, 1])) > 2.0 * FILL - 0.1, view  # the points fill it
    with pytest.raises(ValueError, match="unknown view"):
        view_from(SimpleNamespace(camera=SimpleNamespace()), framing, base, "under")


def test_the_frame_view_and_rest_pose_keep_the_robot_out_of_the_picture():
    from sldseg.app.panels.layers import NOMINAL_ASPECT, NOMINAL_FOV, UP, choose_framing, fit, hidden_share
    from sldseg.core.robot.model import base_pose

    rng = np.random.default_rng(1)
    wall = np.c_[np.full(400, 2.0), rng.uniform(-1.0, 1.0, 400), rng.uniform(1.0, 2.0, 400)]  # facing -x
    base = base_pose(0.8, 0.0, 0.0)
    shoulder = np.array([0.0, 0.0, 0.7])
    # Candidate "robots": a column reaching up in front of the wall, and one bent away, low.
    column = rng.uniform([1.6, -0.15, 0.0], [1.9, 0.15, 2.5], (2000, 3))
    low = np.c_[np.linspace(0.4, 0.8, 200), np.full(200, -0.5), np.full(200, 0.3)]
    framing, k, hidden = choose_framing(wall, 0.04, base, shoulder, [column, low], np.zeros(2))
    assert k == 1 and hidden == 0.0
    assert framing.direction[0] < 0.0 and framing.direction[2] > 0.0  # from the robot's side, above
    position, look_at = fit(wall, 0.04, framing.direction, UP, NOMINAL_FOV, NOMINAL_ASPECT)
    assert position[2] >= 0.7 + 0.3  # above the shoulder
    assert hidden_share(wall, column, position, look_at, UP, NOMINAL_FOV, NOMINAL_ASPECT) > 0.05
    # A pose touching the structure loses even when it hides less.
    _, k, _ = choose_framing(wall, 0.04, base, shoulder, [column, low], np.array([0.0, 0.5]))
    assert k == 0


def test_the_rest_poses_are_within_limits_and_free_of_self_collision():
    from sldseg.app.robot_scene import REST_FOLDS_DEG, REST_TURNS_DEG, rest_candidates
    from sldseg.core.robot.model import Robot

    robot = Robot.default()
    poses = rest_candidates(robot)
    assert len(poses) == len(REST_FOLDS_DEG) * len(REST_TURNS_DEG)
    arm = robot.at(np.eye(4))
    assert all(robot.within_limits(q) and not arm.self_collision(q) for q in poses)


def test_segment_and_height_legends_count_what_the_colours_hold():
    labels = np.array([0, 0, 0, 1, 1, 2, ISOLATED, ISOLATED, NO_POSE])
    legend = visuals.segment_legend(labels)
    assert "**3 segments**" in legend and "largest 3, 2, 1 SLDs" in legend
    assert "isolated: 2" in legend and "no pose: 1" in legend
    assert "**0 segments**" in visuals.segment_legend(np.array([ISOLATED]))
    points = np.array([[0.0, 0.0, 0.25], [1.0, 1.0, 1.75]])
    assert visuals.height_legend(points) == "**Height** 🟦 0.25 m → 🟨 1.75 m"


def test_program_segments_trace_the_tip_along_joint_moves_and_every_failing_motion():
    from sldseg.core.plans.motion import MotionParams, Transition

    def move(kind, q, **found):
        clean = dict(contact_at=None, self_collision_at=None, limit_excess=0.0, speed_ratio=0.5,
                     min_abs_a5=np.nan, deviation=0.0, tracked=True)
        return Transition(kind, 0, 1, np.asarray(q, dtype=np.float64), **{**clean, **found})

    line = np.linspace(0.0, 1.0, 200)[:, None] * np.ones(6)  # 200 samples of a joint move
    moves = [move("approach", line), move("lin", line[:5]), move("lin", line[:3], speed_ratio=2.0),
             move("link", line[:2], contact_at=0.3), move("retreat", line[::-1])]
    tcp = lambda q: q[:, :3] * [1.0, 2.0, 3.0]  # noqa: E731 - a stand-in FK, linear and known
    origin = np.array([0.5, 0.0, 0.0])
    passing, failing = visuals.program_segments(moves, MotionParams(), tcp, origin, most=64)
    assert passing.dtype == np.float32 and passing.shape == (2 * 63, 2, 3)  # approach and retreat, 64 points each
    assert failing.shape == (2 + 1, 2, 3)  # the too-fast LIN (3 samples) and the touching link (2)
    np.testing.assert_allclose(passing[0, 0], tcp(line[:1])[0] - origin, atol=1e-6)
    np.testing.assert_allclose(passing[62, 1], tcp(line[-1:])[0] - origin, atol=1e-6)  # the approach's end kept
    np.testing.assert_allclose(failing[:2].reshape(-1, 3)[[0, 1, 3]], tcp(line[:3]) - origin, atol=1e-6)
    none, also_none = visuals.program_segments([], MotionParams(), tcp)
    assert none.shape == also_none.shape == (0, 2, 3)
