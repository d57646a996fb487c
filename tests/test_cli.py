"""The sldseg command line, run in-process."""

from __future__ import annotations

import re

import numpy as np
import pytest

from sldseg.app.cli import main
from sldseg.core.clouds.cloud import load_cloud
from sldseg.core.clouds.sld import generate_slds
from sldseg.core.clouds.sld_io import load_slds
from sldseg.core.params import Params
from tests.conftest import SCANS


def test_slds_prints_the_summary_and_writes_both_files(tmp_path, capsys):
    npz, ply = tmp_path / "out" / "panel.npz", tmp_path / "out" / "panel.ply"
    assert main(["slds", str(SCANS / "scanned_panel_with_hole.ply"), "--out", str(npz), "--out", str(ply)]) == 0
    out = capsys.readouterr().out
    cloud = load_cloud(SCANS / "scanned_panel_with_hole.ply")
    expected = generate_slds(cloud.points, cloud.normals, Params())
    assert re.search(rf"^points\s+{len(cloud.points)}$", out, re.M)
    assert re.search(rf"^SLDs\s+{len(expected)}$", out, re.M)
    assert re.search(rf"^unregistered\s+{expected.n_unregistered} ", out, re.M)
    assert re.search(rf"^planarity rejects\s+{expected.n_planarity_rejects}$", out, re.M)
    assert np.array_equal(load_slds(npz).centres, expected.centres)
    assert ply.stat().st_size > 0


def test_slds_radius_option_changes_the_result(capsys):
    assert main(["slds", str(SCANS / "steel_beams_tls.txt"), "--radius", "0.08"]) == 0
    coarse = int(re.search(r"^SLDs\s+(\d+)$", capsys.readouterr().out, re.M).group(1))
    assert main(["slds", str(SCANS / "steel_beams_tls.txt")]) == 0
    fine = int(re.search(r"^SLDs\s+(\d+)$", capsys.readouterr().out, re.M).group(1))
    assert coarse < fine


def test_slds_reports_errors_without_a_traceback(tmp_path, capsys):
    assert main(["slds", str(tmp_path / "nothing.ply")]) == 2
    err = capsys.readouterr().err
    assert "nothing.ply" in err and "Traceback" not in err
    assert main(["slds", str(SCANS / "steel_beams_tls.txt"), "--radius", "-1"]) == 2
    assert "radius must be a positive" in capsys.readouterr().err
    assert main(["slds", str(SCANS / "steel_beams_tls.txt"), "--out", str(tmp_path / "x.csv")]) == 2
    assert "unknown SLD file type" in capsys.readouterr().err


def test_plan_writes_a_valid_plan_and_prints_both_tables(tmp_path, capsys):
    from sldseg.core.plans.formats.plan_file import load_plan

    out = tmp_path / "plan"
    assert main(["plan", str(SCANS / "scanned_panel_with_hole.ply"), "--base", "-0.2", "0.07", "0", "90",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Table 2: blast spot travel" in text and "Table 3: joint movement" in text
    doc = load_plan(out / "plan.json")
    assert doc["n_points"] == 29768
    assert doc["n_with_pose"] <= doc["n_slds"]
    assert doc["n_with_pose"] > 0.9 * doc["n_slds"]
    assert re.search(rf"^segments\s+{doc['n_segments']}, isolated SLDs {doc['n_isolated']}$", text, re.M)
    for when in ("before", "after"):
        m = doc["metrics"][when]
        assert len(m["joint_blasting_rad"]) == 6 and len(m["joint_linking_rad"]) == 6
        assert m["joint_travel_total_rad"] == pytest.approx(sum(m["joint_blasting_rad"]) + sum(m["joint_linking_rad"]))
    assert doc["metrics"]["after"]["cycle_time_s"] <= doc["metrics"]["before"]["cycle_time_s"]
    assert "(c) segments, optimised order" in text and "(d) no segments, optimised order" in text
    assert (out / "waypoints.csv").read_text().count("\n") == sum(len(r["sld_ids"]) for r in doc["runs"]) + 1
    # The default follows its rule from the file's own numbers: the fastest plan with 90 % on target.
    plans, default = doc["metrics"]["plans"], doc["metrics"]["default"]
    good = [n for n, m in plans.items() if n != "boustrophedon" and n != "optimised_no_segments"
            and m["coverage"]["share_ok"] >= 0.9]
    assert good and default == min(good, key=lambda n: plans[n]["cycle_time_s"]), (default, good)
    assert doc["coverage"]["share_ok"] == pytest.approx(plans[default]["coverage"]["share_ok"])
    assert "the fastest plan with at least 90% of the maintained area on target" in doc["metrics"]["why"]


def test_a_cloud_with_no_sld_plans_nothing_and_exports_nothing(tmp_path, capsys):
    # 50 scattered points: no planar patch of n_min points within μ, so no SLD, no waypoint. Planning,
    # its coverage and its program check used to end in an IndexError.
    rng = np.random.default_rng(0)
    cloud = tmp_path / "few.xyz"
    np.savetxt(cloud, rng.uniform(0.0, 1.0, (50, 3)) + [1.0, 0.0, 0.0])
    assert main(["plan", str(cloud), "--base", "0", "0", "0", "0", "--out", str(tmp_path / "plan")]) == 0
    out = capsys.readouterr().out
    assert "program check     no waypoints: there is no program to run" in out
    from sldseg.core.plans.formats.plan_file import load_plan

    assert load_plan(tmp_path / "plan" / "plan.json")["runs"] == []
    for fmt in ("krl", "ros", "csv"):
        assert main(["export", str(tmp_path / "plan" / "plan.json"), "--to", fmt,
                     "--out", str(tmp_path / f"p.{fmt}")]) == 2
        assert "the plan has no waypoints" in capsys.readouterr().err
    assert not list(tmp_path.glob("p.*"))


def test_a_solver_budget_too_short_for_any_route_keeps_the_warm_start(tmp_path, capsys):
    # 1 ms finds no route on a loaded machine (a test once failed at 0.2 s under the parallel suite):
    # the no-segment control and the run linking start from orders they keep, instead of failing.
    out = tmp_path / "plan"
    assert main(["plan", str(SCANS / "scanned_panel_with_hole.ply"), "--base", "-0.2", "0.07", "0", "90",
                 "--solver-seconds", "0.001", "--workers", "1", "--out", str(out)]) == 0
    from sldseg.core.plans.formats.plan_file import load_plan

    plans = load_plan(out / "plan.json")["metrics"]["plans"]
    assert {"segments_optimised", "optimised_no_segments"} <= set(plans)
