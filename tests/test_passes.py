"""The pass plan (e): passes laid over analytic surfaces give the target dose, by the coverage
model's own integral (an independent closed form of the footprint), through the one cost model's
times; and on a demo scene every pass waypoint's pose aims the nozzle within the task's limits
(an FK re-check) and the plan is costed and covered beside the others."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sldseg.core.clouds.sld import generate_slds
from sldseg.core.params import Params
from sldseg.core.plans.cost import Rates, timed_cost
from sldseg.core.plans.coverage import blast_dose, target_dose
from sldseg.core.plans.passes import PassParams, foreign_steel, pass_speed, patches, segment_passes
from sldseg.core.plans.plan import PLAN_TITLES
from sldseg.core.plans.waypoints import Waypoints

MU = 0.04
SPEED = 0.03
RATES = Rates(radius=MU, velocity_limit=np.ones(6), acceleration_limit=np.ones(6), spot_speed=SPEED,
              abrasive_per_metre=0.5, halt_overhead=2.0, configuration_change=1.0)


def dose_of_passes(points: np.ndarray, normals: np.ndarray, dose: float = 1.0):
    """Passes over the surface (points, normals (n, 3)) as one run at the speeds a target of ``dose`` ×
    the nominal asks, timed by the cost model (no joint moves: q = 0) and integrated at the points;
    the dose (n,) / that target, and the passes."""
    slds = generate_slds(points, normals, Params(radius=MU))
    own = slds.point_labels >= 0
    foreign = foreign_steel(points, slds.point_labels, slds.normals, PassParams().spacing_per_radius * MU / 2)
    passes = segment_passes(points[own], slds.centres, slds.normals, np.arange(len(slds)), MU, foreign=foreign)
    centres = np.vstack([p.centres for p in passes])
    m = len(centres)
    target = dose * target_dose(MU, SPEED)
    speed = np.concatenate([np.full(len(p.centres), pass_speed(target, p.spacing)) for p in passes])
    on = np.ones(m, dtype=bool)
    on[0] = False
    t_s, _ = timed_cost(np.arange(m), on, centres, np.zeros((m, 6)), RATES, speed=speed)
    w = Waypoints(q=np.zeros((m, 6)), t_s=t_s, stream_on=on, run=np.zeros(m, int), segment=np.zeros(m, int),
                  sld_id=np.zeros(m, int), centres=centres, normals=np.vstack([p.normals for p in passes]))
    return blast_dose(points, w, MU, RATES.first_disc_s, normals) / target, passes


@pytest.mark.parametrize("target", [1.0, 1.5])
def test_a_flat_rectangle_gets_parallel_passes_at_the_spacing_and_the_target_dose_inside(target):
    rng = np.random.default_rng(1)
    points = np.c_[rng.uniform(0, 1.2, 14_000), rng.uniform(0, 0.7, 14_000), rng.normal(0, 0.001, 14_000)]
    normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    dose, passes = dose_of_passes(points, normals, target)  # 1.5: the spot slows to a half more dose
    # One patch, passes along its long side: rows 0.7 m / ceil(0.7 / 2μ) apart, the first and last on its edges.
    assert len(patches(np.array([[0, 0, 0.0]]), np.array([[0, 0, 1.0]]), MU, 0.1)) == 1
    rows = sorted({round(float(p.centres[:, 1].mean()), 4) for p in passes})
    assert len(rows) == math.ceil(0.7 / (2 * MU)) + 1 == len(passes)
    assert np.allclose(np.diff(rows), 0.7 / (len(rows) - 1), atol=2e-3) and rows[0] < 0.01 and rows[-1] > 0.69
    for p in passes:
        assert np.ptp(p.centres[:, 1]) < 2e-3 and abs(p.centres[:, 2]).max() < 3e-3  # straight, on the plane
        assert np.linalg.norm(np.diff(p.centres, axis=0), axis=1).max() <= MU + 1e-9
    inside = (points[:, 0] > 0.15) & (points[:, 0] < 1.05) & (points[:, 1] > 0.15) & (points[:, 1] < 0.55)
    assert np.all(np.abs(dose[inside] - 1.0) < 0.05), (dose[inside].min(), dose[inside].max())
    assert np.mean(dose < 0.9) < 0.03 and np.median(dose) == pytest.approx(1.0, abs=0.03)


def test_a_convex_cylinder_gets_the_target_dose_inside_within_ten_percent():
    rng = np.random.default_rng(2)
    radius, length, arc = 0.5, 0.9, math.radians(100.0)
    n = 30_000
    a = rng.uniform(-arc / 2, arc / 2, n)
    radial = np.c_[np.sin(a), np.zeros(n), np.cos(a)]  # a vault over the y axis, normals outward (up)
    points = radial * radius + np.c_[np.zeros(n), rng.uniform(0, length, n), np.zeros(n)]
    dose, passes = dose_of_passes(points, radial)
    inside = (np.abs(a) < arc / 2 - 0.15 / radius) & (points[:, 1] > 0.15) & (points[:, 1] < length - 0.15)
    # Four patches (normals within 25° of each's seed), whose shared borders are where the dose strays
    # most: 0.99-1.08 of the target measured, 98 % within 5 %.
    assert np.all(np.abs(dose[inside] - 1.0) < 0.10), (dose[inside].min(), dose[inside].max())
    assert np.mean(np.abs(dose[inside] - 1.0) < 0.05) > 0.95
    for p in passes:  # on the surface
        assert np.abs(np.linalg.norm(p.centres[:, [0, 2]], axis=1) - radius).max() < 0.01


@pytest.fixture(scope="module")
def channel_result():
    from sldseg.app.cli_serve import SCENES
    from sldseg.core.clouds.cloud import load_cloud
    from sldseg.core.pipeline import Pipeline
    from sldseg.core.robot.model import Robot
    from sldseg.core.robot.placement import sidecar_base

    path = SCENES / "channel.ply"
    cloud = load_cloud(path)
    robot, T = Robot.default(), sidecar_base(path)
    return cloud, robot, T, Pipeline(cloud, robot, T).run(Params())


def test_every_pass_waypoint_is_aimed_within_the_task_limits_by_fk(channel_result):
    from sldseg.core.robot.poses import aim_of
    from sldseg.core.robot.task import TaskParams

    cloud, robot, T, r = channel_result
    s = r.plan.schedules["segments_passes"]
    p = s.points
    task = TaskParams()
    standoff, angle = aim_of(robot.at(T), p.q, p.centres, p.normals)
    assert np.all((standoff >= task.standoff_min - 1e-6) & (standoff <= task.standoff_max + 1e-6))
    assert np.all(angle <= task.max_angle + 1e-6)
    assert np.all((p.q >= robot.lower - 1e-9) & (p.q <= robot.upper + 1e-9))
    # Every waypoint once; every posed SLD of a segment within μ of one of its segment's waypoints.
    assert np.array_equal(np.sort(s.order), np.arange(len(p)))
    for seg in range(r.n_segments):
        near = np.linalg.norm(r.slds.centres[r.labels == seg][:, None] - p.centres[p.segment == seg][None], axis=2)
        assert near.min(axis=1).max() <= MU + 1e-9, seg


def test_the_pass_plan_is_costed_and_covered_by_the_same_models_as_the_others(channel_result):
    from sldseg.core.plans.coverage import result_coverage

    cloud, robot, T, r = channel_result
    summaries = {}
    for name in ("segments_optimised", "segments_passes"):
        w = r.plan.schedules[name].waypoints(r.slds.centres, r.slds.normals, r.poses.q, r.labels)
        summaries[name] = result_coverage(cloud.points, cloud.normals, r.slds.point_labels, r.slds.centres,
                                          r.slds.normals, r.labels, r.poses.ok, w, r.plan.rates).summary()
    c, e = summaries["segments_optimised"], summaries["segments_passes"]
    # Measured on the channel: (c) 70 % on target, 27 % over 2x, median 1.85x; (e) 94 %, 1 %, 1.21x,
    # and 5 % under: the three small segments beside the web (20-40 % of theirs under 0.9x).
    assert e["share_ok"] >= 0.9 and e["share_over"] < 0.05 and e["share_under"] <= 0.06
    assert 0.9 <= e["dose_median"] <= 1.3 < c["dose_median"]
    plans = r.plan.schedules
    assert plans["segments_passes"].cost.abrasive_kg < plans["segments_optimised"].cost.abrasive_kg


def test_the_plans_table_gives_every_plan_its_coverage_and_the_file_why_its_default(channel_result):
    from sldseg.core.plans.formats.plan_file import plan_metrics
    from sldseg.core.plans.report import plans_table

    cloud, robot, T, r = channel_result
    metrics = plan_metrics(r.plan)
    rows = {line.split(" |")[0].lstrip("| ").split(" **")[0]: line for line in plans_table(metrics).splitlines()[2:]}
    for name, summary in r.plan.coverage.items():
        shares = " / ".join(f"{100 * summary[k]:.0f}" for k in ("share_ok", "share_under", "share_over"))
        row = next(v for k, v in rows.items() if k.startswith(PLAN_TITLES[name]))
        assert row.endswith(f"| {shares} % |"), (name, row)
        assert metrics["plans"][name]["coverage"]["share_ok"] == summary["share_ok"]
    assert metrics["why"] == r.plan.why and "of the maintained area on target" in metrics["why"]


def test_a_pass_plan_file_may_name_an_sld_many_times_but_no_sld_plan_may():
    from sldseg.core.plans.formats.plan_file import PlanContext, plan_document
    from sldseg.core.plans.formats.schema import SchemaError, check_plan
    from sldseg.core.plans.plan import PathPoints, Plan, Schedule
    from sldseg.core.robot.task import TaskParams
    from sldseg.core.segments.clustering import ISOLATED
    from tests.plan_documents import big_document

    # An isolated SLD 0 whose run goes on, stream on, into a pass over SLD 1 (twice) and SLD 2.
    m = 4
    centres = np.c_[np.arange(m) * 0.04, np.zeros(m), np.zeros(m)]
    normals, q = np.tile([0.0, 0.0, 1.0], (m, 1)), np.tile([0.1, -0.5, 0.5, 0.0, 0.3, 0.0], (m, 1))
    points = PathPoints(centres, normals, q, np.full(m, SPEED), np.array([ISOLATED, 0, 0, 0]), np.array([0, 1, 1, 2]))
    on = np.array([False, True, True, True])
    t_s, cost = timed_cost(np.arange(m), on, centres, q, RATES)
    labels = np.array([ISOLATED, 0, 0])
    plan = Plan({"segments_passes": Schedule("segments_passes", np.arange(m), on, t_s, cost, points),
                 "boustrophedon": Schedule("boustrophedon", np.arange(3), on[:3], t_s[:3], cost)},
                "segments_passes", labels, RATES, True)
    template = big_document(0)
    ctx = PlanContext(n_points=10, centres=centres[:3], normals=normals[:3], q=q[:3], status_names=("ok",) * 3,
                      params=Params(), task=TaskParams(), robot=template["robot"])
    document = plan_document(plan, ctx)
    assert [(r["kind"], r["sld_ids"]) for r in document["runs"]] == [("pass", [0, 1, 1, 2])]
    check_plan(document)
    document["runs"][0]["kind"] = "segment"  # the same ids in an SLD-centre run: refused
    with pytest.raises(SchemaError, match="SLD 1 appears twice in the plan"):
        check_plan(document)


def test_the_pass_stage_reports_pass_by_pass_so_a_newer_request_can_stop_it(channel_result):
    from sldseg.core.pipeline import Pipeline

    cloud, robot, T, r = channel_result
    seen = []

    class Stop(Exception):
        pass

    def progress(stage: str, fraction: float) -> None:
        if stage == "passes":
            seen.append(fraction)
            if len(seen) == 5:
                raise Stop

    with pytest.raises(Stop):
        Pipeline(cloud, robot, T).run(Params(), progress=progress)
    assert len(seen) == 5 and seen == sorted(seen) and seen[-1] < 0.8  # stopped while posing its first segments


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_a_target_dose_that_is_no_dose_is_refused(bad):
    from sldseg.core.plans.cost import CostError

    with pytest.raises(CostError, match="target_dose must be a positive dose"):
        Rates(radius=MU, velocity_limit=np.ones(6), acceleration_limit=np.ones(6), spot_speed=SPEED,
              abrasive_per_metre=0.5, halt_overhead=2.0, configuration_change=1.0, target_dose=bad)
    assert RATES.target == pytest.approx(target_dose(MU, SPEED))  # None: the nominal 1 / (2μ v)
