"""Plan files: every posed SLD once, the whole cost recomputable from waypoints.csv alone, versioned loading."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from sldseg.core.params import Params
from sldseg.core.plans.formats.plan_file import (
    CSV_COLUMNS,
    PlanContext,
    PlanFileError,
    load_plan,
    plan_document,
    write_plan,
)
from sldseg.core.plans.plan import SLD_PLANS, plan_blasting
from sldseg.core.robot.model import Robot
from sldseg.core.robot.task import TaskParams
from sldseg.core.segments.clustering import NO_POSE, segment_slds
from tests.test_plan import VELOCITY, b_edges, two_walls


@pytest.fixture(scope="module")
def document():
    centres, normals, q = two_walls(np.random.default_rng(2))
    q[[5, 40]] = np.nan
    labels = segment_slds(centres, normals, q, Params())
    plan = plan_blasting(centres, normals, q, labels, Params(), VELOCITY, edges=b_edges(centres, normals, q))
    status = tuple("ok" if np.isfinite(r).all() else "out_of_reach" for r in q)
    arm = Robot.default()
    robot = {"urdf": "kr16_2.urdf", "tool_frame": "nozzle_exit", "joint_names": [f"joint_a{k}" for k in range(1, 7)],
             "T_world_base": np.eye(4), "lower_rad": arm.lower, "upper_rad": arm.upper}
    ctx = PlanContext(n_points=12345, centres=centres, normals=normals, q=q, status_names=status,
                      params=Params(), task=TaskParams(), robot=robot)
    return plan_document(plan, ctx), centres, q, labels


def test_plan_round_trips_and_holds_every_posed_sld_once(document, tmp_path):
    doc, centres, q, labels = document
    json_path, csv_path = write_plan(doc, tmp_path / "plan")
    back = load_plan(json_path)
    assert back["n_points"] == 12345
    assert back["n_slds"] == len(centres)
    assert back["n_with_pose"] == len(centres) - 2
    assert back["n_segments"] == labels.max() + 1
    ids = [k for run in back["runs"] for k in run["sld_ids"]]
    assert sorted(ids) == np.flatnonzero(labels != NO_POSE).tolist()
    assert [w["sld_id"] for w in back["without_pose"]] == [5, 40]
    assert not list((tmp_path / "plan").glob(".*")), "temporary files left behind"
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == CSV_COLUMNS
    assert [int(r["sld_id"]) for r in rows] == ids


def test_the_whole_cost_is_recomputed_from_waypoints_csv_alone(document, tmp_path):
    doc, *_ = document
    json_path, csv_path = write_plan(doc, tmp_path)
    back = load_plan(json_path)
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    xyz = np.array([[float(r[k]) for k in ("x", "y", "z")] for r in rows])
    q = np.array([[float(r[f"q{k}"]) for k in range(1, 7)] for r in rows])
    on = np.array([r["stream_on"] == "1" for r in rows])
    t = np.array([float(r["t_s"]) for r in rows])
    rates = back["rates"]
    v, acc = np.array(rates["velocity_limit_rad_s"]), np.array(rates["acceleration_limit_rad_s2"])
    speed, overhead, disc = rates["spot_speed_m_s"], rates["halt_overhead_s"], 2 * rates["radius_m"]

    dist = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    dq = np.abs(np.diff(q, axis=0))
    on = on[1:]
    blast_dt = np.maximum(dist / speed, (dq / v).max(axis=1))
    d = dq[~on]
    link_dt = np.where(d >= v * v / acc, d / v + v / acc, 2 * np.sqrt(d / acc)).max(axis=1)
    dt = np.empty(len(dist))
    dt[on], dt[~on] = blast_dt[on], overhead + link_dt + disc / speed
    assert np.allclose(np.diff(t), dt, atol=2e-6)  # the trajectory's own timing
    halts = int((~on).sum())
    blasting = blast_dt[on].sum() + (halts + 1) * disc / speed
    expected = {
        "stream_on_travel_m": dist[on].sum() + (halts + 1) * disc,
        "stream_off_travel_m": dist[~on].sum(),
        "halts": halts,
        "joint_blasting_rad": dq[on].sum(axis=0),
        "joint_linking_rad": dq[~on].sum(axis=0),
        "configuration_changes": int((dq.max(axis=1) > rates["configuration_change_rad"]).sum()),
        "blasting_time_s": blasting,
        "linking_time_s": link_dt.sum(),
        "cycle_time_s": blasting + link_dt.sum() + halts * overhead,
        "abrasive_kg": blasting * speed * rates["abrasive_per_metre_kg_m"],
    }
    metrics = back["metrics"]
    assert set(metrics["plans"]) == set(SLD_PLANS)
    assert metrics["after"] == metrics["plans"][metrics["default"]]
    for key, value in expected.items():
        assert np.allclose(metrics["after"][key], value, rtol=1e-6), key
    assert t[-1] == pytest.approx(metrics["after"]["cycle_time_s"], rel=1e-6)
    for name, m in metrics["plans"].items():
        assert {"cycle_time_s", "stream_on_travel_m", "halts", "joint_blasting_rad", "joint_linking_rad",
                "configuration_changes", "abrasive_kg"} <= set(m), name


def test_loader_refuses_other_files(tmp_path, document):
    with pytest.raises(PlanFileError, match="no such plan file"):
        load_plan(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(PlanFileError, match="not a JSON plan"):
        load_plan(bad)
    bad.write_text(json.dumps({"format": "other"}))
    with pytest.raises(PlanFileError, match="not an sldseg plan"):
        load_plan(bad)
    doc = dict(document[0], version=1)
    bad.write_text(json.dumps(doc))
    with pytest.raises(PlanFileError, match="plan version 1"):
        load_plan(bad)
    doc = dict(document[0])
    del doc["metrics"]
    bad.write_text(json.dumps(doc))
    with pytest.raises(PlanFileError, match=r"missing \['metrics'\]"):
        load_plan(bad)


def test_a_failed_write_keeps_the_previous_plan(document, tmp_path):
    doc, *_ = document
    json_path, _ = write_plan(doc, tmp_path)
    before = json_path.read_text()
    broken = dict(doc, n_points=float("nan"))  # JSON cannot hold NaN: the write fails
    with pytest.raises(ValueError):
        write_plan(broken, tmp_path)
    assert json_path.read_text() == before
    assert not list(tmp_path.glob(".*"))
