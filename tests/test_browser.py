"""End to end: the real server in headless Chromium (Debian's), driven by Playwright.

Starts ``sldseg serve`` on a free port, waits for the scene, checks the 3D canvas is drawn,
moves the τp slider and sees the segment count change, exports the plan and validates it,
and saves a screenshot (tests' output folder and test-output/app.png).
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from sldseg.core.plans.formats.plan_file import load_plan

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = os.environ.get("SLDSEG_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]
SEGMENTS = re.compile(r"(\d+) segments")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def serving(out: Path, *args: str):
    """`sldseg serve` on a free port with the output folder ``out``; yields its URL."""
    if not Path(CHROMIUM).is_file():
        pytest.fail(f"headless Chromium not found at {CHROMIUM}; scripts/test.sh installs Debian's chromium")
    port = free_port()
    log = open(out / "server.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "sldseg", "serve", *args, "--port", str(port),
                             "--out-dir", str(out)], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                urllib.request.urlopen(url, timeout=1)
                break
            except OSError:
                if proc.poll() is not None:
                    pytest.fail(f"server exited: {(out / 'server.log').read_text()}")
                time.sleep(0.5)
        yield url
    finally:
        proc.terminate()
        proc.wait(10)
        log.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    out = tmp_path_factory.mktemp("serve")
    with serving(out) as url:
        yield url, out


@pytest.fixture(scope="module")
def page(server):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        context = browser.new_context(viewport={"width": 1400, "height": 900}, accept_downloads=True)
        pg = context.new_page()
        pg.goto(server[0])
        yield pg
        browser.close()


def segment_count(page) -> int:
    """The status line's segment count, once it shows one (not while the solver's plans follow)."""
    text = page.locator("text=/\\d+ segments/").first.inner_text(timeout=120_000)
    return int(SEGMENTS.search(text).group(1))


def test_the_app_computes_tunes_and_exports(server, page, tmp_path):
    from PIL import Image

    url, out = server
    page.wait_for_selector("text=/\\d+ segments/", timeout=120_000)
    before = segment_count(page)
    assert before > 0

    # The 3D view is drawn: the canvas holds many colours, not one background.
    time.sleep(2.0)
    shot = np.asarray(Image.open(io.BytesIO(page.locator("canvas").first.screenshot())).convert("RGB"))
    background = np.median(shot.reshape(-1, 3), axis=0)
    drawn = np.abs(shot.astype(int) - background).sum(axis=2) > 40
    assert drawn.mean() > 0.02, f"only {drawn.mean():.1%} of the canvas differs from the background"

    # Hiding the cloud layer changes what the canvas shows; showing it again restores it.
    cloud_box = page.locator("label", has_text="Cloud").nth(1).get_attribute("for")
    page.locator(f'[id="{cloud_box}"]').click()
    time.sleep(1.5)
    hidden = np.asarray(Image.open(io.BytesIO(page.locator("canvas").first.screenshot())).convert("RGB"))
    assert np.abs(hidden.astype(int) - shot.astype(int)).sum(axis=2).astype(bool).mean() > 0.005
    page.locator(f'[id="{cloud_box}"]').click()

    # Picking a segment fills the joint histograms with its poses.
    seg_box = page.locator("label", has_text="Segment").first.get_attribute("for")
    page.locator(f'[id="{seg_box}"]').click()
    page.get_by_role("option").first.click()
    page.locator("text=/poses of segment 1/").first.wait_for(timeout=10_000)

    # Move τp to its minimum: segments split and the segment count changes. (With one pose field the
    # corrugated sheet's 19 segments end at its folds, so τd's maximum no longer merges any.)
    slider_id = page.locator("label", has_text="τp planes (m)").get_attribute("for")
    thumb = page.locator(f'[id="{slider_id}"] [role=slider]')
    thumb.focus()
    thumb.press("Home")
    deadline = time.monotonic() + 30
    while segment_count(page) == before and time.monotonic() < deadline:
        time.sleep(0.2)
    after = segment_count(page)
    assert after != before

    # A second tab joins the same session and sees the same, changed result.
    second = page.context.new_page()
    second.goto(url)
    second.wait_for_selector("text=/\\d+ segments/", timeout=60_000)
    assert segment_count(second) == after
    second.close()

    # Export: a plan lands on the server and in the browser's downloads.
    with page.expect_download(timeout=30_000) as download:
        page.get_by_role("button", name="Export plan").click()
    assert download.value.suggested_filename in ("plan.json", "waypoints.csv")
    plans = sorted((out / "plans").glob("*/plan.json"))
    assert plans, "no plan written on the server"
    plan = load_plan(plans[-1])
    assert plan["n_segments"] == after
    assert abs(plan["params"]["tau_p"] - 0.002) < 1e-9
    default = plan["metrics"]["default"]
    assert len(plan["runs"]) == plan["metrics"]["plans"][default]["runs"]  # the exported plan is the default
    if all(run["kind"] != "pass" for run in plan["runs"]):  # an SLD-centre plan visits every posed SLD once
        assert len([k for run in plan["runs"] for k in run["sld_ids"]]) == plan["n_with_pose"]

    # A broken upload: a notification names the file, without server paths, and the result stays.
    page.locator("input[type=file]").first.set_input_files(
        files=[{"name": "broken.ply", "mimeType": "application/octet-stream",
                "buffer": b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\n"
                          b"property float x\nproperty float y\nproperty float z\nend_header\n" + b"\0" * 100}])
    note = page.locator("text=Cannot open the cloud")
    note.first.wait_for(timeout=30_000)
    body = page.locator(".mantine-Notification-root", has_text="Cannot open the cloud").first.inner_text()
    assert "broken.ply" in body and str(out) not in body
    deadline = time.monotonic() + 10
    while "Working" in page.locator("text=/Working|segments/").first.inner_text() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert segment_count(page) == after

    page.screenshot(path=str(tmp_path / "app.png"))
    keep = ROOT / "test-output"
    keep.mkdir(exist_ok=True)
    shutil.copy(tmp_path / "app.png", keep / "app.png")


def test_the_served_app_refuses_a_websocket_from_another_site(server):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    url, _ = server
    with pytest.raises(InvalidStatus) as refused:  # what a page of evil.example in the engineer's browser opens
        connect(url.replace("http://", "ws://"), origin="http://evil.example", open_timeout=10)
    assert refused.value.response.status_code == 403


def test_an_exported_plan_reopens_without_recomputing_and_exports_krl(tmp_path, page):
    from sldseg.app.cli import main

    planned = tmp_path / "planned"
    assert main(["plan", str(ROOT / "assets" / "scans" / "scanned_panel_with_hole.ply"), "--base", "-0.2", "0.07",
                 "0", "90", "--solver-seconds", "0.2", "--out", str(planned)]) == 0
    document = load_plan(planned / "plan.json")
    out = tmp_path / "serve"
    out.mkdir()
    with serving(out, "--plan", str(planned / "plan.json")) as url:
        tab = page.context.new_page()  # one Playwright per process: the module's browser, a new tab
        tab.goto(url)
        tab.wait_for_selector("text=/Reviewing a plan file/", timeout=120_000)
        status = tab.locator("p", has_text="Reviewing a plan file").first.inner_text()
        assert f"{document['n_segments']} segments" in status
        waypoints = sum(len(run["sld_ids"]) for run in document["runs"])
        assert f"{waypoints} waypoints" in status
        cycle = document["metrics"]["after"]["cycle_time_s"] / 60
        tab.locator(f"text=/{cycle:.1f}/").first.wait_for(timeout=10_000)  # the file's own figures
        format_box = tab.locator("label", has_text="Format").first.get_attribute("for")
        tab.locator(f'[id="{format_box}"]').click()
        tab.get_by_role("option", name="KUKA KRL (.src, .dat)").click()
        with tab.expect_download(timeout=60_000) as download:  # written, read back and replayed first
            tab.get_by_role("button", name="Export plan").click()
        assert download.value.suggested_filename in ("sldseg_plan.src", "sldseg_plan.dat")
        time.sleep(1.0)
        tab.close()
    log = (out / "server.log").read_text()
    assert "Traceback" not in log
    (folder,) = (out / "plans").iterdir()
    assert {p.name for p in folder.iterdir()} >= {"plan.json", "waypoints.csv", "sldseg_plan.src", "sldseg_plan.dat"}
    assert load_plan(folder / "plan.json")["runs"] == document["runs"]  # re-exported as it was, not recomputed


def wall_cloud(path: Path, n: int) -> Path:
    """A corrugated 3 m × 2 m wall of ``n`` points in front of the robot, as a binary PLY."""
    rng = np.random.default_rng(0)
    y, z = rng.uniform(-1.5, 1.5, n), rng.uniform(0.0, 2.0, n)
    x = 1.2 + 0.05 * np.sin(y * 2 * np.pi / 0.3) + rng.normal(0, 0.001, n)
    header = f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\n" \
             "property float x\nproperty float y\nproperty float z\nend_header\n"
    with open(path, "wb") as f:
        f.write(header.encode())
        f.write(np.c_[x, y, z].astype("<f4").tobytes())
    return path


@pytest.mark.alone  # it times the app's answer: not beside another test's load
def test_a_5m_point_cloud_opens_and_a_slider_moved_meanwhile_is_taken_within_2_s(tmp_path, page):
    data = tmp_path / "data"
    data.mkdir()
    shutil.copy(ROOT / "assets" / "scans" / "scanned_panel_with_hole.ply", data / "a_panel.ply")
    wall_cloud(data / "wall_5m.ply", 5_000_000)
    out = tmp_path / "serve"
    out.mkdir()
    with serving(out, "--data-dir", str(data)) as url:
        tab = page.context.new_page()
        tab.goto(url)
        tab.wait_for_selector("text=/\\d+ segments/", timeout=120_000)  # the panel, opened first
        cloud_box = tab.locator("label", has_text="Cloud").first.get_attribute("for")
        tab.locator(f'[id="{cloud_box}"]').click()
        tab.get_by_role("option", name="wall_5m.ply").click()
        status = tab.locator("p", has_text=re.compile("Working|segments")).first
        # While it is processed (the file read, its collision model or the robot's placement):
        deadline = time.monotonic() + 60
        while not (stage := re.search("collision model|placing the robot|slds|poses", status.inner_text())):
            assert time.monotonic() < deadline, status.inner_text()
            time.sleep(0.05)
        stage = stage.group(0)
        thumb = tab.locator(f'[id="{tab.locator("label", has_text="μ radius (mm)").get_attribute("for")}"] '
                            "[role=slider]")
        deadline = time.monotonic() + 10
        while thumb.get_attribute("aria-valuenow") != "120":  # the page re-renders: press until it took
            assert time.monotonic() < deadline, thumb.get_attribute("aria-valuenow")
            thumb.focus()
            thumb.press("End")  # μ = 120 mm
        moved = time.monotonic()  # the slider shows 120 mm: the user's move is made
        while "μ = 120 mm" not in status.inner_text():
            assert time.monotonic() - moved < 2.0, f"moved during {stage!r}: still {status.inner_text()!r} after 2 s"
            time.sleep(0.05)
        print(f"slider moved during {stage!r}: taken after {time.monotonic() - moved:.2f} s")
        # It ends with the 5M-point cloud's result at the new μ, the view thinned to 1M points.
        tab.locator("text=/5,000,000 points \\(the view shows 1,000,000\\)/").first.wait_for(timeout=180_000)
        deadline = time.monotonic() + 180  # then the solver's plans and the coverage
        while not re.search(r"\d+ segments", status.inner_text()):
            assert time.monotonic() < deadline, status.inner_text()
            time.sleep(0.5)
        tab.close()
    log = (out / "server.log").read_text()
    assert "Traceback" not in log
