"""Comparing a pinned result with the current one: rows from one metric definition for both
columns, the settings that changed, and the app's Compare panel driven without a browser."""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from sldseg.core.clouds.cloud import load_cloud
from sldseg.core.params import Params
from sldseg.core.pipeline import Pipeline
from sldseg.core.plans.compare import change_text, compare_rows, compare_table, metric_values, snapshot
from sldseg.core.robot.model import Robot
from sldseg.core.robot.placement import sidecar_base
from tests.conftest import running_app

SCENES = Path(__file__).resolve().parent.parent / "assets" / "scenes"
CHANNEL = SCENES / "channel.ply"  # core.simulation.scenes.channel, scanned: 601 SLDs at Table 1


@pytest.fixture(scope="module")
def two():
    """Snapshots of the channel planned at Table 1 and at τd = 0.06 m (5 segments against 7), and both results."""
    robot = Robot.default()
    pipeline = Pipeline(load_cloud(CHANNEL), robot, sidecar_base(CHANNEL))
    a = pipeline.run(Params())
    b = pipeline.run(dataclasses.replace(Params(), tau_d=0.06))
    T = pipeline.T_world_base
    return snapshot(a, pipeline.task, T), snapshot(b, pipeline.task, T), a, b


def by_name(rows):
    return {r.name: r for r in rows}


def test_each_column_holds_its_own_results_metrics(two):
    pinned, current, a, b = two
    rows = compare_rows(pinned, current)
    metrics = [r for r in rows if r.kind == "metric"]
    assert [(r.name, r.pinned) for r in metrics] == [(q.name, q.value) for q in metric_values(pinned)]
    assert [(r.name, r.current) for r in metrics] == [(q.name, q.value) for q in metric_values(current)]
    # ... and those are the results' own numbers, as the Metrics panel reads them.
    row = by_name(rows)
    for r, name in ((a, "pinned"), (b, "current")):
        after, before = r.plan.after, r.plan.before
        assert getattr(row["segments"], name) == r.n_segments
        assert getattr(row["cycle time"], name) == pytest.approx(after.cycle_time_s / 60)
        assert getattr(row["abrasive saved"], name) == pytest.approx(before.abrasive_kg - after.abrasive_kg)
        assert getattr(row["stream halts"], name) == after.halts
        assert getattr(row["coverage on target"], name) == pytest.approx(100 * r.coverage.share_ok)
    assert a.n_segments != b.n_segments and row["segments"].difference == b.n_segments - a.n_segments
    assert row["cycle time"].difference == pytest.approx((b.plan.after.cycle_time_s - a.plan.after.cycle_time_s) / 60)
    assert change_text(row["segments"]) == f"{b.n_segments - a.n_segments:+}"


def test_a_metric_equal_on_both_sides_shows_no_change(two):
    pinned, current, *_ = two
    row = by_name(compare_rows(pinned, current))
    same = row["SLDs"]  # τd changes the graphs, not the SLDs
    assert same.pinned == same.current == 601 and not same.changed and change_text(same) == ""
    assert "| SLDs | 601 | 601 |  |" in compare_table(list(row.values()))
    itself = compare_rows(pinned, pinned)
    assert not any(r.changed for r in itself) and all(r.kind == "metric" for r in itself)
    assert "*no setting changed*" in compare_table(itself)


def test_the_settings_rows_are_exactly_the_changed_fields(two):
    pinned, current, *_ = two
    (tau_d,) = [r for r in compare_rows(pinned, current) if r.kind == "setting"]
    assert (tau_d.name, tau_d.unit, tau_d.pinned, tau_d.current) == ("τd centres", "m", 0.2, 0.06)
    assert "| **τd centres (m)** | 0.200 | 0.060 | -0.140 |" in compare_table(compare_rows(pinned, current))
    T = pinned.T_world_base.copy()
    T[0, 3] += 0.25
    tau_q = list(pinned.params.tau_q)
    tau_q[1] = math.radians(15.0)
    other = dataclasses.replace(pinned, params=dataclasses.replace(pinned.params, radius=0.05, tau_q=tuple(tau_q),
                                                                    combine=("d", "p")),
                                task=dataclasses.replace(pinned.task, clearance=0.05), T_world_base=T)
    settings = by_name(r for r in compare_rows(pinned, other) if r.kind == "setting")
    assert list(settings) == ["μ radius", "τq2 joint 2", "combined graphs", "clearance", "base x"]
    assert (settings["μ radius"].pinned, settings["μ radius"].current) == (40.0, 50.0)
    assert settings["τq2 joint 2"].current == pytest.approx(15.0)
    assert change_text(settings["combined graphs"]) == "changed"
    assert settings["base x"].difference == pytest.approx(0.25)


# ---- the app's Compare panel ------------------------------------------------------------------


def table(content: str) -> dict[str, tuple[str, str, str]]:
    """The Compare panel's table: each row's name → (pinned, current, change) as shown."""
    rows = {}
    for line in content.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and len(cells) == 4 and cells[0] not in ("setting / metric", "*no setting changed*"):
            rows[cells[0].strip("*")] = tuple(cells[1:])
    return rows


def shown_values(published) -> dict[str, str]:
    """What the table shows for a result, formatted as its rows format it."""
    s = snapshot(published.result, published.task, published.T_world_base)
    return {name: cells[0] for name, cells in table(compare_table(compare_rows(s, s))).items()}


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    with running_app(tmp_path_factory.mktemp("compare"), SCENES, CHANNEL) as app:
        yield app


def move(app, **values) -> None:
    """Move Graphs sliders as a browser does, and wait for the refined result."""
    for name, value in values.items():
        getattr(app.settings, name).value = value
    app.settings.submit_params()
    assert app.session.wait_idle(180) and app.shown.result.plan.optimised


def test_a_pin_stays_while_the_taus_move_and_the_current_column_follows(app):
    panel = app.results.compare
    assert panel.pinned is None and panel.clear_button.disabled
    first = app.shown
    assert panel.pin() and not panel.clear_button.disabled
    pinned = shown_values(first)
    assert {name: cells[0] for name, cells in table(panel.table.content).items()} == pinned
    move(app, tau_d=0.06)
    rows = table(panel.table.content)
    second = app.shown
    assert second.result.params.tau_d == 0.06 and second.result.n_segments != first.result.n_segments
    assert rows["τd centres (m)"] == ("0.200", "0.060", "-0.140")
    metrics = {name: cells for name, cells in rows.items() if name != "τd centres (m)"}
    assert {name: cells[0] for name, cells in metrics.items()} == pinned
    assert {name: cells[1] for name, cells in metrics.items()} == shown_values(second)
    assert rows["cycle time (min)"][:2] == (f"{first.result.plan.after.cycle_time_s / 60:.2f}",
                                            f"{second.result.plan.after.cycle_time_s / 60:.2f}")
    assert rows["SLDs"] == ("601", "601", "") and rows["segments"][2] != ""
    move(app, tau_p=0.02)  # a second change: the pinned column is still the first result's
    rows = table(panel.table.content)
    assert set(rows) - set(pinned) == {"τd centres (m)", "τp planes (m)"}
    assert {name: rows[name][0] for name in pinned} == pinned
    panel.clear()
    assert panel.pinned is None and panel.clear_button.disabled and "|" not in panel.table.content
    move(app, tau_d=0.2, tau_p=0.05)


def test_a_pin_of_the_first_answer_takes_its_optimised_plans_when_they_come(app):
    panel = app.results.compare
    shown = app.shown
    quick = Pipeline(shown.cloud, Robot.default(), shown.T_world_base, shown.task).run(shown.result.params,
                                                                                     optimise=False)
    panel.show(dataclasses.replace(shown, result=quick))
    assert panel.pin() and not panel.pinned.optimised
    assert table(panel.table.content)["coverage on target (%)"] == ("…", "…", "")
    panel.show(shown)  # the same job's refined answer
    assert panel.pinned.optimised and panel.pinned.snapshot.coverage is not None
    rows = table(panel.table.content)
    assert rows["coverage on target (%)"][0] == rows["coverage on target (%)"][1] != "…"
    panel.clear()


def test_opening_another_cloud_clears_the_pin_with_a_note(app, tmp_path):
    panel = app.results.compare
    assert panel.pin()
    other = tmp_path / "channel_copy.ply"
    shutil.copy(CHANNEL, other)
    shutil.copy(CHANNEL.with_suffix(".base.json"), other.with_suffix(".base.json"))
    app.open(other)
    assert app.session.wait_idle(180) and app.shown.cloud_path == other
    assert panel.pinned is None and panel.clear_button.disabled
    assert "Pin cleared: `channel_copy.ply` was opened" in panel.table.content
    assert panel.pin() and panel.pinned.cloud[0] == other
    np.testing.assert_array_equal(panel.pinned.snapshot.T_world_base, app.shown.T_world_base)
