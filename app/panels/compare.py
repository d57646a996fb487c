"""The Compare panel: pin one result's metrics and settings, then change the settings and see
both side by side (``core.plans.compare``), until the pin is cleared or another cloud opens."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

import viser

from sldseg.app.session import Published
from sldseg.core.plans.compare import Snapshot, compare_rows, compare_table, snapshot

if TYPE_CHECKING:
    from sldseg.app.server import App

HELP = "Pin a result, then move μ, a τ or the task limits: its metrics stay beside each new result's."


@dataclasses.dataclass(frozen=True)
class Pin:
    """A pinned result: its snapshot, which published result it is, and the cloud it belongs to."""

    snapshot: Snapshot
    generation: int
    optimised: bool
    cloud: tuple[Path, float]
    """The cloud's file and the scale it was opened at: another of either is another cloud."""


class ComparePanel:
    """Pinned metrics against the shown result's, refreshed with every result published."""

    def __init__(self, app: App) -> None:
        self.app = app
        gui = app.server.gui
        with gui.add_folder("Compare", expand_by_default=False):
            self.pin_button = gui.add_button("Pin these metrics", icon=viser.Icon.PIN,
                                             hint="Keep the shown result's metrics and settings to compare "
                                                  "every later result of this cloud with them")
            self.clear_button = gui.add_button("Clear pin", icon=viser.Icon.PINNED_OFF, disabled=True)
            self.table = gui.add_markdown(HELP)
        self.pinned: Pin | None = None
        self._shown: tuple[Published, tuple[Path, float]] | None = None
        self.pin_button.on_click(lambda event: self._on_pin(event.client))
        self.clear_button.on_click(lambda _: self.clear())

    def show(self, published: Published) -> None:
        """A new result: compare it with the pin, upgrade the pin to its own optimised plans, or drop
        the pin if the result is of another cloud. Called on the session's thread, under the draw lock."""
        # Read here, where the scale is the published result's (the session sets it just before).
        cloud = (published.cloud_path, self.app.session.scale)
        self._shown = (published, cloud)
        pin = self.pinned
        if pin is None:
            return
        if pin.cloud != cloud:
            self._set(None, f"*Pin cleared: `{published.cloud_path.name}` was opened.* {HELP}")
            return
        current = self._snapshot(published)
        if pin.generation == published.generation and published.result.plan.optimised and not pin.optimised:
            pin = self.pinned = dataclasses.replace(pin, snapshot=current, optimised=True)
        self.table.content = self._markdown(pin, current)

    def pin(self) -> bool:
        """Pin the shown result; False if there is none yet."""
        with self.app.draw_lock:
            if self._shown is None:
                return False
            published, cloud = self._shown
            current = self._snapshot(published)
            pin = Pin(current, published.generation, published.result.plan.optimised, cloud)
            self._set(pin, self._markdown(pin, current))
            return True

    def clear(self) -> None:
        with self.app.draw_lock:
            self._set(None, HELP)

    def _set(self, pin: Pin | None, content: str) -> None:
        self.pinned = pin
        self.clear_button.disabled = pin is None
        self.table.content = content

    def _snapshot(self, published: Published) -> Snapshot:
        return snapshot(published.result, published.task, published.T_world_base)

    def _markdown(self, pin: Pin, current: Snapshot) -> str:
        waiting = ("" if pin.optimised else " Pinned before its optimised plans (…): they replace it if they "
                   "arrive before the next change.")
        head = f"**pinned** against **current**, the result shown of `{pin.cloud[0].name}`; settings in bold differ."
        return head + waiting + "\n\n" + compare_table(compare_rows(pin.snapshot, current))

    def _on_pin(self, client: viser.ClientHandle | None) -> None:
        if not self.pin():
            self.app.notify("Nothing to pin", "Open a cloud first: its metrics can then be pinned.", client)
