"""The app's I/O failures: a notification naming the file and the reason, no server paths, the
shown result kept. The server runs in-process (viser on a free port); write failures are
injected, since the tests run as root, which no read-only folder stops."""

from __future__ import annotations

import errno
import io
from types import SimpleNamespace

import numpy as np
import pytest

from sldseg.app.panels.campaign import NO_STATION
from tests.conftest import SCANS, running_app

CLIENT = 7


class Note:
    """A notification handle: ``remove`` takes it off the tab."""

    def __init__(self, notes: list, content: tuple[str, str]) -> None:
        self.notes, self.content, self.removed = notes, content, False

    def remove(self) -> None:
        self.removed = True


class Client:
    """Records what the app tells one browser tab."""

    def __init__(self) -> None:
        self.notes: list[tuple[str, str]] = []
        self.working: list[Note] = []
        self.downloads: list[str] = []

    def add_notification(self, title, body, **options):
        note = Note(self.notes, (title, body))
        if not options.get("loading"):  # a "working…" note is shown while it lasts; the others stay
            self.notes.append((title, body))
        else:
            self.working.append(note)
        return note

    def send_file_download(self, name, content, **_):
        self.downloads.append(name)


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    with running_app(tmp_path_factory.mktemp("app"), SCANS, SCANS / "scanned_panel_with_hole.ply") as app:
        yield app


def full_disk(path):
    raise OSError(errno.ENOSPC, "No space left on device", str(path))


class FullDisk(io.FileIO):
    """A partial upload file on a full disk: it is created, but no byte fits."""

    def write(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")


def upload(app, button, transfer: str, name: str, content: bytes, part_bytes: int = 256 * 1024,
           size: int | None = None) -> None:
    """Send ``content`` to the upload ``button`` as the browser does: an announcement (of ``size``
    bytes, default its length), then its parts, through every registered handler."""
    from viser import _messages

    handlers = app.server.gui._websock_interface._incoming_handlers
    parts = [content[i:i + part_bytes] for i in range(0, len(content), part_bytes)]
    start = _messages.FileTransferStartUpload(source_component_uuid=button._impl.uuid, transfer_uuid=transfer,
                                              filename=name, mime_type="application/octet-stream",
                                              part_count=len(parts), size_bytes=len(content) if size is None else size)
    for handler in handlers[_messages.FileTransferStartUpload]:
        handler(CLIENT, start)
    for i, content in enumerate(parts):
        part = _messages.FileTransferPart(source_component_uuid=button._impl.uuid, transfer_uuid=transfer,
                                          part_index=i, content=content)
        for handler in handlers[_messages.FileTransferPart]:
            handler(CLIENT, part)


def upload_files(app) -> list[str]:
    return sorted(p.name for p in app.config.upload_dir.iterdir()) if app.config.upload_dir.is_dir() else []


def test_an_export_onto_a_full_disk_is_a_notification_and_keeps_the_result(app, monkeypatch):
    import sldseg.app.panels.results as results

    before = app.shown
    monkeypatch.setattr(results, "write_plan", lambda document, folder: full_disk(folder / "plan.json"))
    client = Client()
    app.results._on_export(SimpleNamespace(client=client))
    assert app.results.wait_idle(60)  # exports run on the panel's own thread
    (title, body), = client.notes
    assert title == "Export failed" and body == "plan.json: cannot be written (No space left on device)"
    assert str(app.config.out_dir) not in body and client.downloads == []
    assert [n.removed for n in client.working] == [True]  # the "Exporting…" note is gone
    assert app.shown is before


def test_check_program_shows_the_runnable_plan_its_checked_motions_and_a_failing_one_in_red(app, monkeypatch):
    import dataclasses

    import sldseg.app.panels.results as results

    assert app.session.wait_idle(180)
    shown, real = app.shown, results.executable_result

    def approach_touches(*args, **kwargs):  # the real check, then the approach from HOME marked as touching
        r = real(*args, **kwargs)
        e = r.executable
        marked = tuple(dataclasses.replace(t, contact_at=0.5) if t.kind == "approach" else t for t in e.transitions)
        return dataclasses.replace(r, executable=dataclasses.replace(e, transitions=marked))

    monkeypatch.setattr(results, "executable_result", approach_touches)
    client = Client()
    app.results._on_check(SimpleNamespace(client=client))
    assert app.results.wait_idle(300)
    made = app.shown
    e = made.result.executable
    assert made is not shown and e is not None and made.result.slds is shown.result.slds
    assert [n.removed for n in client.working] == [True] and client.notes == []
    report = app.results.program_report.content
    assert "**1 motions fail** (red)" in report, report
    assert "| 0.0 | approach | HOME | waypoint 1 | within 0.030 m of the cloud at 50 % |" in report, report
    assert not app.results.program_progress.visible
    # What is drawn is the nozzle tip along the replayed joints (an FK re-check), about the view origin.
    robot, origin = app.session.robot, app.layers.origin
    arm = robot.at(made.T_world_base)
    home_tip, first_tip = arm.fk(robot.home)[:3, 3] - origin, arm.fk(e.program.q[0])[:3, 3] - origin
    failing = np.asarray(app.layers._handles["failing"].points, dtype=np.float64)
    passing = np.asarray(app.layers._handles["motions"].points, dtype=np.float64)
    np.testing.assert_allclose(failing[0, 0], home_tip, atol=1e-4)
    np.testing.assert_allclose(failing[-1, 1], first_tip, atol=1e-4)
    np.testing.assert_allclose(failing[1:, 0], failing[:-1, 1])  # one unbroken line
    np.testing.assert_allclose(passing[-1, 1], home_tip, atol=1e-4)  # the retreat ends at HOME
    joint_moves = [t for t in e.transitions if t.kind in ("link", "retreat")]
    assert len(passing) >= len(joint_moves)
    # A new result clears the check's lines and report.
    tau_p = app.settings.tau_p.value
    app.settings.tau_p.value = tau_p * 0.9
    app.settings.submit_params()
    assert app.session.wait_idle(180) and app.shown.result.executable is None
    assert "motions" not in app.layers._handles and "failing" not in app.layers._handles
    assert app.results.program_report.content == ""
    app.settings.tau_p.value = tau_p
    app.settings.submit_params()
    assert app.session.wait_idle(180)


def test_an_upload_onto_a_full_disk_is_a_notification_and_keeps_the_result(app, monkeypatch):
    before, files = app.shown, upload_files(app)
    client = Client()
    monkeypatch.setattr(app.server, "get_clients", lambda: {CLIENT: client})
    monkeypatch.setattr(app.uploads, "opener", lambda path: FullDisk(path, "xb"))
    upload(app, app.clouds.upload, "full", "scan.ply", (SCANS / "scanned_panel_with_hole.ply").read_bytes())
    assert app.uploads.wait_idle(30)
    (title, body), = client.notes
    assert title == "Upload failed" and body == "scan.ply: cannot be stored (No space left on device)"
    assert str(app.config.upload_dir) not in body and upload_files(app) == files  # no partial file left
    assert "full" not in app.uploads.transfers
    assert app.shown is before and app.session.generation == before.generation


def test_an_oversized_upload_is_refused_when_announced_with_no_part_buffered(app, monkeypatch):
    from viser import _messages

    gui = app.server.gui
    ws = gui._websock_interface
    handlers = ws._incoming_handlers
    button = app.clouds.upload._impl.uuid
    client = Client()
    monkeypatch.setattr(app.server, "get_clients", lambda: {CLIENT: client})
    files = upload_files(app)

    def announce(transfer: str, name: str, size: int) -> None:
        message = _messages.FileTransferStartUpload(source_component_uuid=button, transfer_uuid=transfer,
                                                    filename=name, mime_type="application/octet-stream",
                                                    part_count=max(size // 10**6, 1), size_bytes=size)
        for handler in handlers[_messages.FileTransferStartUpload]:
            handler(CLIENT, message)

    def send_part(transfer: str) -> None:
        part = _messages.FileTransferPart(source_component_uuid=button, transfer_uuid=transfer, part_index=0,
                                          content=b"\0" * 10**6)
        for handler in handlers[_messages.FileTransferPart]:
            handler(CLIENT, part)

    announce("huge", "scan.ply", 10**9)  # 1 GB against the 200 MB limit
    send_part("huge")
    assert "huge" not in gui._current_file_upload_states and "huge" not in app.uploads.transfers
    assert client.notes == [("Upload refused", "'scan.ply' is 1000.0 MB; the limit is 200 MB")]
    assert upload_files(app) == files  # nothing written either
    announce("fine", "scan.ply", 5 * 10**6)
    assert "fine" in app.uploads.transfers and "fine" not in gui._current_file_upload_states  # goes ahead, streamed
    ws._client_disconnect_cb[-1](SimpleNamespace(client_id=CLIENT))  # the tab goes: its partial file too
    assert "fine" not in app.uploads.transfers and upload_files(app) == files
    assert app.upload_refusal(button, "scan.ply", 10**9) == "'scan.ply' is 1000.0 MB; the limit is 200 MB"
    assert app.upload_refusal(button, "notes.docx", 10).startswith("'notes.docx': unknown cloud format")
    assert app.upload_refusal(app.review.upload._impl.uuid, "plan.json", 10) is None


def test_a_slider_value_outside_its_range_from_a_client_is_put_back_not_computed(app, monkeypatch):
    import asyncio
    import time

    from viser import _messages

    assert app.session.wait_idle(180)
    client, gui = Client(), app.server.gui
    monkeypatch.setattr(app.server, "get_clients", lambda: {CLIENT: client})
    monkeypatch.setattr(gui, "_resolve_client", lambda client_id: client)
    generation, radius = app.session.generation, app.shown.result.params.radius
    for value in (1e-6, float("nan"), 1e9):  # what a hand-made websocket client can send for μ (mm)
        message = _messages.GuiUpdateMessage(uuid=app.settings.mu._impl.uuid, updates={"value": value})
        asyncio.run(gui._handle_gui_updates(CLIENT, message))
        deadline = time.monotonic() + 10
        while not (client.notes and 15.0 <= app.settings.mu.value <= 120.0) and time.monotonic() < deadline:
            time.sleep(0.05)
        title, body = client.notes.pop()
        assert title == "Value out of range" and body.startswith("μ radius (mm):") and "15 to 120" in body, body
    assert app.session.wait_idle(180)
    assert all(0.015 <= r <= 0.120 for r in (app.shown.result.params.radius, app.settings.params().radius))
    assert app.session.generation > generation  # the put-back values were computed, not the sent ones
    app.settings.mu.value = radius * 1000.0
    assert app.session.wait_idle(180)


def test_an_upload_aimed_at_a_slider_is_refused_and_nothing_is_buffered(app, monkeypatch):
    client = Client()
    monkeypatch.setattr(app.server, "get_clients", lambda: {CLIENT: client})
    value = app.settings.tau_d.value
    upload(app, app.settings.tau_d, "at-a-slider", "big.bin", b"\0" * 300_000, part_bytes=100_000)
    assert "at-a-slider" not in app.server.gui._current_file_upload_states  # viser's buffer for it is gone
    assert "at-a-slider" not in app.uploads.transfers
    assert client.notes == [("Upload refused", "'big.bin': not sent to an upload button")]
    assert app.settings.tau_d.value == value


def test_an_uploaded_cloud_that_cannot_be_opened_leaves_the_folder_and_the_list(app):
    before, files = app.shown, upload_files(app)
    upload(app, app.clouds.upload, "broken", "broken.ply", b"ply\nformat ascii 1.0\nelement vertex 5\nend_header\n")
    assert app.uploads.wait_idle(30) and app.session.wait_idle(60)
    assert upload_files(app) == files
    assert not any(p.suffix == ".ply" for p in app.config.upload_dir.glob("*"))
    assert not any("broken" in name for name in app.clouds.choices)
    assert app.shown is before and app.shown.cloud_path.name == "scanned_panel_with_hole.ply"


def test_an_uploaded_plan_is_stored_and_shown_without_recomputing(app):
    (plan, _), files = app.results.export_plan("plan")[:2], upload_files(app)
    generation = app.session.generation
    upload(app, app.review.upload, "plan", "my plan.json", plan.read_bytes(), part_bytes=64 * 1024)
    assert app.uploads.wait_idle(30)
    (stored,) = set(upload_files(app)) - set(files)
    assert stored.startswith("plan-") and stored.endswith(".json")
    assert (app.config.upload_dir / stored).read_bytes() == plan.read_bytes()
    assert app.reviewing == app.config.upload_dir / stored and app.session.generation == generation
    assert "Showing `my plan.json` as exported" in app.review.info.content


def test_an_uploaded_cloud_is_stored_listed_and_opened(app):
    """Last in this module: the uploaded cloud becomes the one shown."""
    content, files = (SCANS / "scanned_panel_with_hole.ply").read_bytes(), upload_files(app)
    upload(app, app.clouds.upload, "good", "my scan.ply", content)
    assert app.uploads.wait_idle(30)
    (stored,) = set(upload_files(app)) - set(files)
    path = app.config.upload_dir / stored
    assert stored.startswith("upload-") and stored.endswith("-my_scan.ply") and path.read_bytes() == content
    assert app.clouds.choices[stored] == path
    assert app.session.wait_idle(120) and app.shown.cloud_path == path


def test_the_units_choice_opens_the_shown_cloud_again_at_that_scale(app):
    """After the upload test: the shown cloud is an uploaded copy of the panel, in metres."""
    metres = app.shown
    app.clouds.units.value = "cm"  # a programmatic change runs the callbacks as a user's does
    assert app.session.wait_idle(120)
    assert app.session.scale == 0.01 and app.shown.cloud_path == metres.cloud_path
    np.testing.assert_allclose(app.shown.cloud.points, metres.cloud.points * 0.01)
    app.clouds.units.value = "m"
    assert app.session.wait_idle(120)
    assert app.session.scale == 1.0 and len(app.shown.result.slds) == len(metres.result.slds)


def test_a_cloud_in_survey_coordinates_is_drawn_about_a_local_origin(app, tmp_path):
    """Eastings and northings of 10^6 m keep float64 in core; the scene gets coordinates about a
    local origin, so float32 keeps them to 0.1 mm (the raw float32 coordinates would be off by up to 25 cm)."""
    from sldseg.core.clouds.cloud import load_cloud, thinned
    from sldseg.core.pipeline import COVERAGE_POINTS

    panel = load_cloud(SCANS / "scanned_panel_with_hole.ply")
    offset = np.array([512_345.678, 6_123_456.789, 42.0])
    path = tmp_path / "survey.xyzn"
    np.savetxt(path, np.c_[panel.points + offset, panel.normals], fmt="%.7f")
    try:
        app.open(path)
        assert app.session.wait_idle(180)
        shown = app.shown
        assert shown.cloud_path == path
        origin = app.layers.origin
        assert np.all(origin == np.round(origin)) and np.abs(origin - offset).max() < 2.0
        drawn = np.asarray(app.layers._handles["cloud"].points)
        assert drawn.dtype == np.float32 and np.abs(drawn).max() < 10.0
        truth = shown.cloud.points[thinned(len(shown.cloud.points), COVERAGE_POINTS)]
        assert np.abs(drawn.astype(np.float64) + origin - truth).max() < 1e-4
        assert np.abs(truth.astype(np.float32).astype(np.float64) - truth).max() > 0.01  # what it saves
        np.testing.assert_allclose(np.asarray(app.robot.frame.position), shown.T_world_base[:3, 3] - origin,
                                   atol=1e-4)
        assert shown.result.poses.ok.sum() > 0.8 * len(shown.result.slds)  # the method runs as near the origin
    finally:
        app.open(SCANS / "scanned_panel_with_hole.ply")
        assert app.session.wait_idle(180)
    assert np.all(app.layers.origin == 0.0)


def test_a_campaign_over_the_shown_cloud_draws_its_stations_and_sends_the_robot_to_one(app):
    """The Campaign panel on the panel scan: a 1 m rail through the robot's base, three candidates."""
    base = app.shown.T_world_base[:3, 3]
    panel = app.campaign
    panel.rail_start.value = tuple(base - [0.5, 0.0, 0.0])
    panel.rail_end.value = tuple(base + [0.5, 0.0, 0.0])
    panel.spacing.value = 0.5
    campaign = panel.start().result(timeout=300)
    assert campaign is not None and len(campaign.reach.bases) == 3
    n = len(campaign.stations)
    assert 1 <= n <= 3 and campaign.n_covered == campaign.n_coverable > 0
    assert f"**{n} stations**" in panel.summary.content and "coverage" in panel.summary.content
    frames = [h for h in panel._handles if type(h).__name__ == "FrameHandle"]
    assert len(frames) == n
    for frame, s in zip(frames, campaign.stations):
        np.testing.assert_allclose(np.asarray(frame.position), s.T_world_base[:3, 3] - app.layers.origin, atol=1e-9)
    assert len(panel.station.options) == n + 1 and not panel.station.disabled
    # Picking a station replans there with the ordinary pipeline.
    before = app.session.generation
    panel.station.value = panel.station.options[1]
    panel._pick()  # what the dropdown's update does in a browser
    assert app.session.generation > before and app.session.wait_idle(180)
    np.testing.assert_allclose(app.shown.T_world_base, campaign.stations[0].T_world_base)
    # ... its share alone, and the totals count the replanned station.
    station = campaign.stations[0]
    np.testing.assert_array_equal(app.shown.result.slds.centres, campaign.centres[station.ids])
    assert app.shown.result.plan.optimised and "replanned here: station 1" in panel.summary.content
    panel.station.value = NO_STATION
    panel._pick()
    assert app.session.wait_idle(180) and len(app.shown.result.slds) == len(campaign.centres)
    # A second run while one is going is refused, not queued.
    first = panel.start()
    assert panel.start() is None
    first.result(timeout=300)


def test_settings_saved_a_slider_moved_and_loaded_bring_the_slider_back_and_plan_the_same_from_the_cli(
        app, tmp_path):
    import json

    from sldseg.app.cli import main
    from sldseg.core.plans.formats.plan_file import load_plan

    panel = app.settings
    panel.tau_d.value = 0.15  # a tuned station (the handler submits it, as a browser's change does)
    panel.submit_params()
    assert app.session.wait_idle(180)
    saved = {}
    client = SimpleNamespace(send_file_download=lambda name, content, **_: saved.update({name: content}))
    panel._on_save(client)
    data = saved["sldseg-settings.json"]
    assert json.loads(data)["params"]["tau_d"] == 0.15
    panel.tau_d.value = 0.3
    panel.submit_params()
    assert app.session.wait_idle(180) and app.shown.result.params.tau_d == 0.3
    upload(app, panel.load, "settings-1", "station-7.json", data)
    assert app.uploads.wait_idle(30)
    assert panel.tau_d.value == 0.15 and not list(app.config.upload_dir.glob("settings-*"))  # read once, not kept
    assert app.session.wait_idle(180)
    shown = app.shown
    assert shown.result.params.tau_d == 0.15 and shown.result.plan.optimised
    # The command line, given the same file, plans the same.
    settings_file = tmp_path / "station-7.json"
    settings_file.write_bytes(data)
    out = tmp_path / "plan"
    assert main(["plan", str(shown.cloud_path), "--settings", str(settings_file), "--workers", "1",
                 "--out", str(out)]) == 0
    doc = load_plan(out / "plan.json")
    r = shown.result
    assert doc["n_slds"] == len(r.slds) and doc["n_with_pose"] == int(r.poses.ok.sum())
    assert doc["n_segments"] == r.n_segments
    np.testing.assert_allclose(doc["robot"]["T_world_base"], shown.T_world_base)
    runnable = app.results.runnable(shown).result.plan  # what the app exports: made runnable as the CLI does
    for name in ("boustrophedon", "segments_boustrophedon", "segments_graph_walk"):  # the deterministic plans
        assert doc["metrics"]["plans"][name]["cycle_time_s"] == pytest.approx(
            runnable.schedules[name].cost.cycle_time_s, rel=1e-9)
    # A bad file is a notification, the sliders stay and nothing is recomputed.
    bad = json.loads(data)
    bad["params"]["radius"] = -1
    generation = app.session.generation
    upload(app, panel.load, "settings-2", "bad.json", json.dumps(bad).encode())
    assert app.uploads.wait_idle(30)
    assert panel.tau_d.value == 0.15 and app.session.generation == generation


def test_reset_to_table_1_puts_every_slider_back(app):
    from sldseg.core.params import Params
    from sldseg.core.robot.task import TaskParams
    from sldseg.core.settings import Settings

    panel = app.settings
    panel.tau_p.value, panel.clearance.value = 0.1, 0.05
    panel.apply(Settings())
    assert app.session.wait_idle(180)
    assert panel.params() == Params() and panel.task() == TaskParams()
    assert app.shown.result.params == Params()


def test_discs_coloured_by_pose_status_have_a_legend_with_counts(app):
    from sldseg.app import visuals

    layers = app.layers
    try:
        layers.disc_color_by.value = "pose status"
        layers.redraw()
        r = app.shown.result
        np.testing.assert_array_equal(np.asarray(layers._handles["discs"].batched_colors),
                                      visuals.status_colors(r.poses.status))
        assert f"ok: {int(r.poses.ok.sum()):,}" in layers.disc_legend.content
        assert visuals.failure_summary(r.poses.status) in app.status.content
    finally:
        layers.disc_color_by.value = "segment"
        layers.redraw()
    assert f"**{app.shown.result.n_segments} segments**" in layers.disc_legend.content
    assert layers.legend.content.startswith("**Neutral grey**")  # the cloud's colouring has its legend too
