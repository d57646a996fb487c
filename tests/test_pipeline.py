"""The cached pipeline: each stage re-runs only when its own inputs change."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from sldseg.core.clouds.cloud import load_cloud
from sldseg.core.params import Params
from sldseg.core.pipeline import Pipeline
from sldseg.core.plans.plan import SLD_PLANS
from sldseg.core.robot.model import Robot, base_pose
from sldseg.core.robot.placement import sidecar_base
from sldseg.core.segments.clustering import NO_POSE


@pytest.fixture(scope="module")
def pipeline(panel):
    return Pipeline(panel, Robot.default(), np.eye(4), pair_radius=0.3)


def test_a_tau_change_reuses_slds_poses_and_pairs(pipeline):
    first = pipeline.run(Params())
    second = pipeline.run(dataclasses.replace(Params(), tau_d=0.1, tau_p=0.005))
    assert {"segments", "plan"} <= set(second.seconds)  # and what follows the plan (coverage)
    assert not {"slds", "poses", "pairs", "barriers"} & set(second.seconds)
    assert second.poses is first.poses and second.criteria is first.criteria
    assert second.n_segments != first.n_segments or not np.array_equal(second.labels, first.labels)
    assert pipeline.run(Params()).labels.tolist() == first.labels.tolist()


def test_a_radius_change_recomputes_everything(pipeline):
    first = pipeline.run(Params())
    second = pipeline.run(Params(radius=0.05))
    assert {"slds", "poses", "pairs"} <= set(second.seconds)
    assert len(second.slds) < len(first.slds)


def test_moving_the_base_recomputes_poses_not_slds(pipeline):
    first = pipeline.run(Params())
    pipeline.set_base(base_pose(0.1, 0.0, 0.0, 0.0))
    try:
        second = pipeline.run(Params())
        assert "slds" not in second.seconds and "poses" in second.seconds
        assert second.slds is first.slds
        assert not np.array_equal(np.nan_to_num(second.poses.q), np.nan_to_num(first.poses.q))
    finally:
        pipeline.set_base(np.eye(4))


def test_the_partition_test_runs_once_per_pose_set_and_only_when_asked(panel, pipeline):
    first = pipeline.run(Params())
    assert first.criteria.blocked is not None and len(first.criteria.blocked) == len(first.criteria.i)
    off = pipeline.run(Params(separate_across_surfaces=False))
    tau = pipeline.run(dataclasses.replace(Params(), tau_p=0.02))
    early = {"slds", "poses", "pairs", "barriers"}
    assert not early & set(off.seconds) and not early & set(tau.seconds)
    assert off.criteria is first.criteria and tau.criteria is first.criteria
    pipeline.set_base(base_pose(0.1, 0.0, 0.0, 0.0))
    try:
        assert {"poses", "pairs", "barriers"} <= set(pipeline.run(Params()).seconds)  # a new pose set
    finally:
        pipeline.set_base(np.eye(4))
    # With the rule off from the start the test is not run, until it is switched on.
    fresh = Pipeline(panel, Robot.default(), np.eye(4))
    without = fresh.run(Params(separate_across_surfaces=False), optimise=False)
    assert without.criteria.blocked is None and "barriers" not in without.seconds
    switched = fresh.run(Params(), optimise=False)
    assert "barriers" in switched.seconds and not {"slds", "poses", "pairs"} & set(switched.seconds)


def test_labels_and_plan_agree_with_poses(pipeline):
    result = pipeline.run(Params())
    assert ((result.labels == NO_POSE) == ~result.poses.ok).all()
    for name in SLD_PLANS:  # each visits every posed SLD once
        assert np.array_equal(np.sort(result.plan.schedules[name].order), np.flatnonzero(result.poses.ok)), name
    # The exported plan (the pass plan, here) passes within μ of every posed SLD, over its own segment.
    w = result.plan.chosen.waypoints(result.slds.centres, result.slds.normals, result.poses.q, result.labels)
    for k in np.flatnonzero(result.poses.ok):
        mine = w.segment == result.labels[k]
        assert np.linalg.norm(w.centres[mine] - result.slds.centres[k], axis=1).min() <= result.params.radius, k


# ----------------------------------------------------------------- clouds without normals

SCENES = Path(__file__).resolve().parent.parent / "assets" / "scenes"


@pytest.fixture(scope="module")
def channel():
    path = SCENES / "channel.ply"
    cloud = load_cloud(path)
    return cloud, dataclasses.replace(cloud, normals=None, normals_from=None), sidecar_base(path)


@pytest.mark.parametrize("mu", [0.04, 0.05])
def test_a_cloud_without_normals_poses_nearly_as_many_slds_as_with_them(channel, mu):
    cloud, bare, T = channel
    results = []
    for c in (cloud, bare):
        robot = Robot.default()
        results.append(Pipeline(c, robot, T).run(Params(radius=mu), optimise=False))
    with_normals, without = results
    assert np.array_equal(without.slds.centres, with_normals.slds.centres)
    assert without.poses.ok.sum() >= 0.95 * with_normals.poses.ok.sum()
    # The result carries the normals that were used, and they are the file's.
    agree = np.einsum("ij,ij->i", without.slds.normals, with_normals.slds.normals) > 0.0
    assert agree.mean() >= 0.99


def test_moving_the_base_turns_normals_of_unknown_side_without_new_slds(channel):
    _, bare, T = channel
    robot = Robot.default()
    pipeline = Pipeline(bare, robot, T)
    first = pipeline.run(Params(radius=0.05), optimise=False)
    above = np.eye(4)
    above[:3, 3] = first.slds.centres.mean(axis=0) + [0.0, 0.0, 3.0]  # over the deck
    pipeline.set_base(above)
    second = pipeline.run(Params(radius=0.05), optimise=False)
    assert "slds" not in second.seconds and "poses" in second.seconds
    assert np.array_equal(second.slds.centres, first.slds.centres)
    # The deck's soffit, seen from below at first, now faces up, towards the base.
    deck = first.slds.centres[:, 2] > first.slds.centres[:, 2].max() - 0.02
    assert (first.slds.normals[deck, 2] < -0.9).all() and (second.slds.normals[deck, 2] > 0.9).all()
