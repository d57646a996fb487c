"""Session logic without a browser: what re-runs, superseding, bad clouds."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest

from sldseg.app.session import Request, Session
from sldseg.core.params import Params
from sldseg.core.robot.model import base_pose
from tests.conftest import SCANS

PANEL = SCANS / "scanned_panel_with_hole.ply"
BEAMS = SCANS / "steel_beams_tls.txt"


class Recorder:
    def __init__(self):
        self.published, self.notes, self.stages = [], [], []
        self.lock = threading.Lock()

    def publish(self, p):
        with self.lock:
            self.published.append(p)

    def notify(self, title, message):
        with self.lock:
            self.notes.append((title, message))

    def progress(self, stage, fraction):
        with self.lock:
            self.stages.append(stage)


@pytest.fixture
def session():
    rec = Recorder()
    s = Session(rec.publish, rec.notify, rec.progress)
    s.submit(Request(cloud_path=PANEL))
    assert s.wait_idle(120)
    # The first answer comes at once, the routing solver's plans follow in a second one.
    assert len(rec.published) == 2
    fast, refined = rec.published
    assert not fast.result.plan.optimised and refined.result.plan.optimised
    assert fast.generation == refined.generation and s.latest is refined
    return s, rec


def test_a_tau_change_recomputes_graphs_only_and_a_radius_change_everything(session):
    s, rec = session
    s.submit(Request(params=dataclasses.replace(Params(), tau_d=0.1)))
    assert s.wait_idle(60)
    tau = rec.published[-1].result
    assert set(tau.seconds) == {"segments", "passes", "plan", "coverage"}  # the refined answer adds them
    assert tau.params.tau_d == 0.1
    s.submit(Request(params=dataclasses.replace(Params(), radius=0.05)))
    assert s.wait_idle(60)
    mu = rec.published[-1].result
    assert {"slds", "poses"} <= set(mu.seconds)
    assert mu.params.tau_d == 0.2 and mu.params.radius == 0.05


def test_a_superseded_job_is_never_published(session):
    s, rec = session
    before = len(rec.published)
    rec.stages.clear()
    first = s.submit(Request(params=Params(radius=0.03)))  # slow: new SLDs and poses
    deadline = time.monotonic() + 30
    while "poses" not in rec.stages and time.monotonic() < deadline:  # the first job is running
        time.sleep(0.001)
    assert "poses" in rec.stages
    last = s.submit(Request(params=Params(radius=0.06)))
    assert s.wait_idle(120)
    generations = [p.generation for p in rec.published[before:]]
    assert generations == [last, last]  # its first answer, then the optimised plans
    assert first not in generations
    assert rec.published[-1].result.params.radius == 0.06


def test_a_newer_request_cancels_the_optimisation_of_the_older_one(session):
    s, rec = session
    before = len(rec.published)
    rec.stages.clear()
    first = s.submit(Request(params=dataclasses.replace(Params(), tau_d=0.1)))
    deadline = time.monotonic() + 30
    while "optimising plans" not in rec.stages and time.monotonic() < deadline:
        time.sleep(0.001)
    last = s.submit(Request(params=dataclasses.replace(Params(), tau_d=0.15)))
    assert s.wait_idle(60)
    published = rec.published[before:]
    assert [p.generation for p in published][-2:] == [last, last]
    assert all(not p.result.plan.optimised for p in published if p.generation == first)
    assert published[-1].result.plan.optimised and published[-1].result.params.tau_d == 0.15


def test_a_base_change_reruns_poses_and_keeps_other_settings(session):
    s, rec = session
    s.submit(Request(params=dataclasses.replace(Params(), tau_p=0.02)))
    moved = rec.published[-1].T_world_base.copy() if rec.published else np.eye(4)
    moved[0, 3] += 0.05
    s.submit(Request(T_world_base=moved))
    assert s.wait_idle(60)
    last = rec.published[-1]
    assert np.allclose(last.T_world_base, moved)
    assert "poses" in last.result.seconds and "slds" not in last.result.seconds
    assert last.result.params.tau_p == 0.02


def test_a_bad_cloud_leaves_the_previous_result_in_place(session, tmp_path):
    s, rec = session
    good = rec.published[-1]
    broken = tmp_path / "broken.ply"
    broken.write_bytes(PANEL.read_bytes()[:5000])
    s.submit(Request(cloud_path=broken))
    assert s.wait_idle(60)
    assert rec.published[-1] is good and s.latest is good  # shown again, unchanged
    title, message = rec.notes[-1]
    assert "broken.ply" in message
    # The session still works, on the old cloud.
    s.submit(Request(params=dataclasses.replace(Params(), tau_d=0.15)))
    assert s.wait_idle(60)
    assert rec.published[-1].cloud_path == PANEL
    assert rec.published[-1].result.params.tau_d == 0.15


def test_a_new_cloud_gets_its_own_base(session):
    s, rec = session
    s.submit(Request(T_world_base=base_pose(5.0, 5.0, 0.0)))
    s.submit(Request(cloud_path=BEAMS))
    assert s.wait_idle(120)
    last = rec.published[-1]
    assert last.cloud_path == BEAMS
    assert np.linalg.norm(last.T_world_base[:3, 3] - last.cloud.points.mean(axis=0)) < 2.5
    assert last.result.poses.ok.mean() > 0.3


def test_a_cloud_that_loads_but_cannot_be_computed_keeps_the_session_working(session, tmp_path):
    s, rec = session
    good = rec.published[-1]
    points = np.vstack([good.cloud.points, [[1e6, 1e6, 1e6]]])  # one wild outlier: far too big a grid
    odd = tmp_path / "outlier.xyz"
    np.savetxt(odd, points)
    n_published = len(rec.published)
    s.submit(Request(cloud_path=odd))
    assert s.wait_idle(60)
    assert "outlier.xyz" in rec.notes[-1][1] and "too large a grid" in rec.notes[-1][1]
    # The screen is told what is current again: the old result, republished.
    assert len(rec.published) == n_published + 1 and rec.published[-1] is good
    assert "failed" in rec.stages
    s.submit(Request(params=dataclasses.replace(Params(), tau_d=0.12)))
    assert s.wait_idle(60)
    assert rec.published[-1].cloud_path == PANEL and rec.published[-1].result.params.tau_d == 0.12
    assert len(rec.notes) == 1


def test_a_mesh_is_sampled_again_when_mu_changes_and_keeps_its_base(tmp_path):
    from tests.test_cloud import write_stl
    from tests.test_cloud_hostile import box_mesh

    verts, tris = box_mesh()
    plate = write_stl(tmp_path / "plate.stl", verts + [1.0, 0.0, 0.5], tris)
    rec = Recorder()
    s = Session(rec.publish, rec.notify, rec.progress)
    s.submit(Request(cloud_path=plate))
    assert s.wait_idle(180)
    first = rec.published[-1]
    assert first.cloud.sampled_for == (8, 0.04)
    s.submit(Request(params=dataclasses.replace(Params(), radius=0.02)))
    assert s.wait_idle(180)
    finer = rec.published[-1]
    assert finer.cloud.sampled_for == (8, 0.02) and finer.result.params.radius == 0.02
    # Sampled for μ: a quarter of the disc area needs four times the points.
    assert 3.5 < len(finer.cloud) / len(first.cloud) < 4.5
    assert np.array_equal(finer.T_world_base, first.T_world_base)  # the robot stays where it was
    s.submit(Request(params=dataclasses.replace(Params(), radius=0.02, tau_d=0.1)))
    assert s.wait_idle(60)
    assert rec.published[-1].cloud is finer.cloud  # a τ change reuses the sampled cloud


def test_a_scale_change_opens_the_cloud_again_in_metres(tmp_path):
    from sldseg.core.clouds.cloud import load_cloud

    metres = load_cloud(PANEL)
    in_mm = tmp_path / "panel_mm.npy"
    np.save(in_mm, np.c_[metres.points * 1000.0, metres.normals])
    rec = Recorder()
    s = Session(rec.publish, rec.notify, rec.progress)
    s.submit(Request(cloud_path=in_mm))
    assert s.wait_idle(180)
    raw = rec.published[-1] if rec.published else None
    s.submit(Request(scale=0.001))
    assert s.wait_idle(180)
    scaled = rec.published[-1]
    assert scaled is not raw and s.scale == 0.001
    np.testing.assert_allclose(scaled.cloud.points, metres.points, rtol=0, atol=1e-12)
    reference = Session(rec.publish, rec.notify)
    reference.submit(Request(cloud_path=PANEL))
    assert reference.wait_idle(180)
    assert len(scaled.result.slds) == len(reference.latest.result.slds)
    # A scale that makes the file unusable leaves it open at the last good one, and in the list.
    failed = Recorder()
    s._notify, s._unusable = failed.notify, lambda path: failed.notes.append(("unusable", str(path)))
    s.submit(Request(scale=1e30))  # coordinates of 10^27 m cannot be voxelised
    assert s.wait_idle(60)
    assert s.latest.cloud is scaled.cloud and s.scale == 0.001 and in_mm.exists()
    assert [title for title, _ in failed.notes] == ["Cannot open the cloud"]


def test_slds_report_progress_in_blocks_and_give_the_same_discs():
    from sldseg.core.clouds import sld

    rng = np.random.default_rng(3)
    points = np.c_[rng.uniform(0, 4, 600_000), rng.uniform(0, 2, 600_000), rng.normal(0, 0.001, 600_000)]
    fractions = []
    with_progress = sld.generate_slds(points, params=Params(), progress=fractions.append)
    plain = sld.generate_slds(points, params=Params())
    assert np.array_equal(with_progress.centres, plain.centres)
    assert np.array_equal(with_progress.point_labels, plain.point_labels)
    # After the voxel grid, then once per block of points: 600k points are three blocks.
    assert len(fractions) == 1 + int(np.ceil(600_000 / sld._PROGRESS_POINTS))
    assert fractions == sorted(fractions) and fractions[-1] == 1.0

    class Stop(Exception):
        pass

    def stop_after_grid(fraction):
        if fraction > 0.2:
            raise Stop

    with pytest.raises(Stop):
        sld.generate_slds(points, params=Params(), progress=stop_after_grid)


def test_pose_workers_apply_from_the_next_job_and_leave_the_poses(session):
    """The wiring only: this scan is one part (335 SLDs), so poses stay in-process; tests/test_pose_workers.py
    runs a pipeline whose poses go to two processes."""
    s, rec = session
    first = rec.published[-1]
    with pytest.raises(ValueError):
        s.set_pose_workers(0)
    s.set_pose_workers(2)
    moved = first.T_world_base.copy()
    moved[0, 3] += 0.05
    s.submit(Request(T_world_base=moved))
    assert s.wait_idle(60)
    assert s._pipeline.pose_workers == 2
    s.submit(Request(T_world_base=first.T_world_base))
    assert s.wait_idle(60)
    again = rec.published[-1].result.poses
    np.testing.assert_array_equal(again.status, first.result.poses.status)
    np.testing.assert_array_equal(again.q, first.result.poses.q)
