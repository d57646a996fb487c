"""Shared fixtures: the real scans bundled in assets/scans; the app run in-process."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from pathlib import Path

import pytest

from sldseg.core.clouds.cloud import Cloud, load_cloud

SCANS = Path(__file__).resolve().parent.parent / "assets" / "scans"


@pytest.fixture(scope="session")
def panel() -> Cloud:
    """The scanned curved panel (mesh; normals from its faces)."""
    return load_cloud(SCANS / "scanned_panel_with_hole.ply")


@pytest.fixture(scope="session")
def beams() -> Cloud:
    """The terrestrial laser scan of two steel beams, 18 m from the origin, with normals."""
    return load_cloud(SCANS / "steel_beams_tls.txt")


@contextlib.contextmanager
def running_app(tmp: Path, data_dir: Path, cloud: Path | None = None):
    """The app without a browser (viser on a free port), listing data_dir and writing under tmp;
    with ``cloud``, opened and its result published before it is yielded."""
    import viser

    from sldseg.app.server import App, ServerConfig
    from tests.test_browser import free_port

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = App(server, ServerConfig(data_dirs=(data_dir,), out_dir=tmp / "plans", upload_dir=tmp / "uploads"))
    try:
        if cloud is not None:
            published(app, lambda: app.open(cloud))
        yield app
    finally:
        server.stop()


def published(app, act: Callable[[], object]) -> None:
    """Do ``act()`` and wait until the app's session has handled it and published a result."""
    shown = threading.Event()
    inner = app.publish
    app.session._publish = lambda p: (inner(p), shown.set())
    act()
    assert app.session.wait_idle(180) and shown.is_set()
