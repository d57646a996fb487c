"""The Cloud panel: the clouds of the data folders and uploads, and the upload button."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import viser

from sldseg.app.panels.layers import MAX_DISPLAY_POINTS
from sldseg.app.session import Published, Request
from sldseg.app.uploads import cloud_upload_name, list_clouds

if TYPE_CHECKING:
    from sldseg.app.server import App


#: The file's length unit -> metres per unit.
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}


class CloudPanel:
    """Choosing a cloud opens it: the session places the robot and computes everything."""

    def __init__(self, app: App) -> None:
        self.app = app
        self.choices: dict[str, Path] = {}
        self._syncing = False  # new options make viser pick one: that is not the user's choice
        gui = app.server.gui
        with gui.add_folder("Cloud"):
            self.choice = gui.add_dropdown("Cloud", ("(none)",), hint="Clouds of the data folders and uploads")
            self.upload = gui.add_upload_button(
                "Upload cloud", icon=viser.Icon.UPLOAD,
                hint=f"PLY, PCD, OBJ, STL, XYZ, PTS, TXT, NPY, NPZ, LAS, LAZ; "
                     f"up to {app.config.max_upload_bytes / 1e6:.0f} MB")
            self.units = gui.add_dropdown("Units", tuple(UNITS), initial_value="m",
                                          hint="What the file's coordinates are in; sldseg works in metres")
            self.info = gui.add_markdown("")
        self.choice.on_update(lambda _: self._choose())
        self.units.on_update(lambda _: self._units_changed())
        app.uploads.register(self.upload, cloud_upload_name, self._on_upload)

    def refresh(self, select: Path | None = None) -> None:
        """List the clouds of the data and upload folders; open ``select`` if given."""
        config = self.app.config
        clouds = [p for folder in (*config.data_dirs, config.upload_dir) for p in list_clouds(folder)]
        if select is not None and select not in clouds:
            clouds.append(select)
        self.choices = {p.name: p for p in clouds}
        shown = self.app.shown
        with self._syncing_choice():
            self.choice.options = tuple(self.choices) or ("(none)",)
            current = select if select is not None else (shown.cloud_path if shown else None)
            if current is not None and current.name in self.choices:
                self.choice.value = current.name
        if select is not None:
            self.open(select)

    def open(self, path: Path) -> int:
        """Submit ``path`` with the current settings; returns the request's number."""
        settings = self.app.settings
        return self.app.session.submit(Request(cloud_path=path, params=settings.params(), task=settings.task(),
                                               scale=UNITS[self.units.value]))

    def _units_changed(self) -> None:
        """The shown cloud is opened again in the new units (and the robot placed again)."""
        if self.app.shown is not None:
            self.app.session.submit(Request(scale=UNITS[self.units.value]))

    def show(self, published: Published) -> None:
        """The shown cloud's counts, and the list pointing at it."""
        r = published.result
        counts = r.poses.counts()
        name = published.cloud_path.name
        self.mark(name)
        n = len(published.cloud.points)
        shown = (f" (the view shows {MAX_DISPLAY_POINTS:,})" if n > MAX_DISPLAY_POINTS else "")
        self.info.content = (
            f"`{name}`: {n:,} points{shown}, "
            f"{len(r.slds):,} SLDs, {r.slds.n_unregistered:,} points unregistered, "
            f"{r.slds.n_planarity_rejects} planarity rejects  \n"
            + ", ".join(f"{status.replace('_', ' ')} {n}" for status, n in counts.items() if n))

    def mark(self, name: str) -> None:
        """Point the list at the cloud on screen, without opening it again."""
        if name in self.choices and self.choice.value != name:
            with self._syncing_choice():
                self.choice.value = name

    @contextlib.contextmanager
    def _syncing_choice(self) -> Iterator[None]:
        self._syncing = True
        try:
            yield
        finally:
            self._syncing = False

    def _choose(self) -> None:
        if self._syncing:
            return
        path = self.choices.get(self.choice.value)
        shown = self.app.shown
        if path is None:
            return
        if shown is None or shown.cloud_path != path:
            self.open(path)
        elif self.app.reviewing is not None:  # back from a reopened plan to the computed one
            self.app.publish(shown)

    def _on_upload(self, client: viser.ClientHandle | None, name: str, path: Path) -> None:
        """An uploaded cloud, stored at ``path`` (``name`` as the browser called it): list and open it."""
        self.refresh(select=path)
