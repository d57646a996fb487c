"""The first view of a newly loaded cloud, end to end: the real steel-beam scan served and looked at
in headless Chromium (Debian's, as `tests/test_browser.py` does).

The discs are told apart from everything else by the pixels: each view is shot with only the
discs shown and with only the robot shown, against a shot with neither, and only the part of the
canvas the control panel leaves free is measured. Screenshots go to the test's folder; the first
view also to test-output/framing.png. Also in-process: a new μ does not move the camera, a new
cloud does.
"""

from __future__ import annotations

import dataclasses
import io
import shutil
import time

import numpy as np
import pytest

from tests.conftest import SCANS, published, running_app
from tests.test_browser import CHROMIUM, CHROMIUM_ARGS, ROOT, serving

VIEWPORT = {"width": 1400, "height": 900}
#: A pixel differing from the empty scene by more than this (sum over RGB) is drawn.
DRAWN = 40


def shot(page, path=None) -> np.ndarray:
    """(h, w, 3) uint8 of the 3D canvas once two shots agree (software GL draws slowly, more so on a busy machine)."""
    from PIL import Image

    clip = page.locator("canvas").first.bounding_box()  # a page shot: no waiting for a stable element
    last = None
    deadline = time.monotonic() + 20
    while True:
        image = np.asarray(Image.open(io.BytesIO(page.screenshot(clip=clip))).convert("RGB"))
        if last is not None and (drawn(image, last).mean() < 0.002 or time.monotonic() > deadline):
            break
        last = image
        time.sleep(0.3)
    if path is not None:
        Image.fromarray(image).save(path)
    return image


def drawn(image: np.ndarray, empty: np.ndarray) -> np.ndarray:
    """(h, w) where image (h, w, 3) differs from the empty scene (h, w, 3)."""
    return np.abs(image.astype(int) - empty.astype(int)).sum(axis=2) > DRAWN


def toggle(page, layer: str, on: bool) -> None:
    box = page.get_by_role("checkbox", name=layer, exact=True)
    if box.is_checked() != on:
        box.click()


def only(page, shown: tuple[str, ...]) -> None:
    """Show only the named layers."""
    for layer in LAYERS:
        toggle(page, layer, layer in shown)


def measure(discs: np.ndarray, robot: np.ndarray | None, width: int, height: int) -> dict:
    """The discs' (h, free) pixel box (rows, columns), its span as shares of the canvas (width, height)
    and of the free view's width, and the share of the box the robot's pixels (h, free) cover."""
    rows, cols = np.nonzero(discs)
    assert len(rows) > 1000, f"only {len(rows)} disc pixels"
    r0, r1 = np.percentile(rows, [0.2, 99.8]).astype(int)
    c0, c1 = np.percentile(cols, [0.2, 99.8]).astype(int)
    return {"box": (r0, r1, c0, c1), "width": (c1 - c0) / width, "height": (r1 - r0) / height,
            "free width": (c1 - c0) / discs.shape[1],
            "robot": float(robot[r0:r1 + 1, c0:c1 + 1].mean()) if robot is not None else float("nan")}


LAYERS = ("Cloud", "SLD discs", "Blast paths", "Robot")
#: The axes gizmo in the canvas' lower left corner turns with the view: left out of the masks.
GIZMO = 100


def test_the_beam_scan_opens_framed_and_the_views_keep_the_discs_in_view(tmp_path):
    from playwright.sync_api import sync_playwright

    started = time.monotonic()
    with serving(tmp_path, "assets/scans/steel_beams_tls.txt") as url, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_context(viewport=VIEWPORT).new_page()
        page.goto(url)
        page.wait_for_selector("text=/\\d+ segments/", timeout=180_000)
        for close in page.locator(".mantine-Notification-closeButton").all():
            close.click()  # the software-WebGL notice covers the canvas' corner
        free = int(page.locator(".mantine-Paper-root", has_text="Layers").first.bounding_box()["x"])
        first = shot(page, tmp_path / "frame.png")
        height, width = first.shape[:2]
        assert 0.6 * width < free < width
        keep = ROOT / "test-output"
        keep.mkdir(exist_ok=True)
        shutil.copy(tmp_path / "frame.png", keep / "framing.png")

        only(page, ())
        empty = shot(page)

        def mask(image):
            m = drawn(image, empty)[:, :free]
            m[-GIZMO:, :GIZMO] = False
            return m

        pictures, views = {"Frame": first}, {}
        for view in ("Frame", "Top", "Side", "Frame again"):
            if view != "Frame":
                only(page, LAYERS)
                page.get_by_role("button", name=view.split()[0], exact=True).click()
                pictures[view] = shot(page, tmp_path / f"{view.lower().replace(' ', '_')}.png")
            only(page, ("SLD discs",))
            discs = mask(shot(page))
            robot = None
            if view == "Frame":
                only(page, ("Robot",))
                robot = mask(shot(page))
            views[view] = measure(discs, robot, width, height)
        browser.close()
    for name, m in views.items():
        print(f"{name:6s} discs span {m['width']:.0%} of the canvas' width ({m['free width']:.0%} of the free "
              f"view's), {m['height']:.0%} of its height; robot covers {m['robot']:.1%} of their box")
    print(f"free view: {free} of {width} px; test took {time.monotonic() - started:.0f} s")

    frame = views["Frame"]
    # The discs fill most of the view the panel leaves free, and none are under it.
    assert max(frame["free width"], frame["height"]) >= 0.8, frame
    assert max(frame["width"], frame["height"]) >= 0.55, frame
    assert frame["box"][3] < free - 5, "discs under the control panel"
    assert frame["robot"] <= 0.1, frame  # the robot keeps out of the discs' picture

    def changed(a, b) -> float:
        return float(drawn(a, b)[:, :free].mean())

    for name in ("Top", "Side"):
        m = views[name]
        assert changed(pictures[name], first) > 0.1, f"{name} looks like the frame view"
        assert max(m["free width"], m["height"]) >= 0.6, (name, m)  # the discs are still in view, large
        r0, r1, c0, c1 = m["box"]
        assert r0 > 0 and c0 > 0 and r1 < height - 1 and c1 < free - 1, (name, m)  # and none cut off
    # Frame returns to the first view: the discs' box within 1 % of the canvas of where it was (the
    # pixels themselves differ in a few per cent, along thin lines and dots drawn a pixel apart).
    again = np.array(views["Frame again"]["box"]) - np.array(frame["box"])
    assert np.all(np.abs(again) <= 0.01 * np.array([height, height, width, width])), (frame, views["Frame again"])


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    with running_app(tmp_path_factory.mktemp("app"), SCANS) as app:
        yield app


def open_and_wait(app, **request) -> None:
    from sldseg.app.session import Request

    published(app, lambda: app.session.submit(Request(**request)))


def test_a_new_cloud_is_framed_and_a_new_mu_keeps_the_camera(app, monkeypatch):
    looks = []
    inner = app.layers.look
    monkeypatch.setattr(app.layers, "look", lambda client, view: (looks.append(view), inner(client, view)))
    open_and_wait(app, cloud_path=SCANS / "scanned_panel_with_hole.ply")  # a mesh: sampled again for a new μ
    assert looks == ["frame"]
    framing, pose = app.layers.framing, app.robot.q.copy()
    np.testing.assert_allclose(framing.subject, app.shown.result.slds.centres)
    assert any(np.allclose(pose, q) for q in app.robot.rest_poses)

    params = app.shown.result.params
    open_and_wait(app, params=dataclasses.replace(params, radius=params.radius + 0.01))
    assert app.shown.result.params.radius == pytest.approx(params.radius + 0.01)
    assert looks == ["frame"] and app.layers.framing is framing  # the camera stays where it was
    np.testing.assert_allclose(app.robot.q, pose)

    open_and_wait(app, cloud_path=SCANS / "steel_beams_tls.txt")
    assert looks == ["frame", "frame"] and app.layers.framing is not framing
