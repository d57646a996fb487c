"""The SLDs, Graphs, Task, Computation and Presets panels: μ, n_min, every τ, the combined graphs, the
task limits, the base, the pose workers, and settings reset to Table 1, saved and loaded."""

from __future__ import annotations

import json
import math
import uuid
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import viser

from sldseg.app.options import available_cores
from sldseg.app.session import Request
from sldseg.core.params import MAX_DOSE, MIN_DOSE, Params
from sldseg.core.robot.poses import SolverParams
from sldseg.core.robot.task import TaskParams
from sldseg.core.settings import Settings, SettingsError, read_settings, settings_document

if TYPE_CHECKING:
    from sldseg.app.server import App


class SettingsPanel:
    """Sliders and toggles; each change submits the parameters it sets to the session."""

    def __init__(self, app: App) -> None:
        self.app = app
        gui = app.server.gui
        d, t = Params(), TaskParams()
        with gui.add_folder("SLDs"):
            self.mu = gui.add_slider("μ radius (mm)", 15.0, 120.0, 1.0, d.radius * 1000)
            self.n_min = gui.add_slider("n_min points", 3, 40, 1, d.n_min)
        with gui.add_folder("Graphs"):
            self.tau_theta = gui.add_slider("τθ normals (°)", 0.5, 45.0, 0.5, math.degrees(d.tau_theta))
            self.tau_d = gui.add_slider("τd centres (m)", 0.02, 0.5, 0.005, d.tau_d)
            self.tau_p = gui.add_slider("τp planes (m)", 0.002, 0.2, 0.001, d.tau_p)
            self.tau_q = [gui.add_slider(f"τq{k + 1} joint {k + 1} (°)", 1.0, 180.0, 1.0, v)
                          for k, v in enumerate(d.tau_q_deg)]
            self.use_theta = gui.add_checkbox("Combine θ graph", "theta" in d.combine)
            self.use_d = gui.add_checkbox("Combine d graph", True, disabled=True,
                                          hint="Always on: edges only exist within τd")
            self.use_p = gui.add_checkbox("Combine p graph", "p" in d.combine)
            self.use_q = gui.add_checkbox("Combine q graph", "q" in d.combine)
            self.separate = gui.add_checkbox("Separate across surfaces", d.separate_across_surfaces,
                                             hint="Cut an edge of B where another surface (a rib) stands in the "
                                                  "stream swept between the two poses")
        with gui.add_folder("Plan"):
            self.dose = gui.add_slider("Target dose (× 1/2μv)", MIN_DOSE, MAX_DOSE, 0.05, d.dose,
                                       hint="The dose every plan's coverage is judged by, as a multiple of the "
                                            "dose of rows 2μ apart at the spot speed; the pass plan's speeds "
                                            "follow it")
        with gui.add_folder("Task"):
            # From 0.07 m: the stream must be longer than the 5 cm ignored around its target
            # plus its 1 cm radius, or it could never be tested for blocking.
            self.standoff = gui.add_multi_slider("Stand-off (m)", 0.07, 0.6, 0.01,
                                                 (t.standoff_min, t.standoff_max))
            self.max_angle = gui.add_slider("Max incidence (°)", 5.0, 80.0, 1.0, math.degrees(t.max_angle))
            self.clearance = gui.add_slider("Clearance (m)", 0.0, 0.1, 0.005, t.clearance)
            self.move_base = gui.add_checkbox("Drag robot base", False,
                                              hint="Show a gizmo on the robot's base; poses re-run on release")
        with gui.add_folder("Computation", expand_by_default=False):
            self.pose_workers = gui.add_number(
                "Pose workers", app.config.pose_workers, min=1, max=max(available_cores(), app.config.pose_workers),
                step=1, hint="Processes for pose selection, used for clouds of more than "
                             f"{SolverParams().region_slds:,} SLDs; the poses are the same for any number")
            self.pose_workers.on_update(lambda event: self._changed(
                event.target, lambda: self.app.session.set_pose_workers(int(self.pose_workers.value))))
        with gui.add_folder("Presets", expand_by_default=False):
            self.reset = gui.add_button("Reset to Table 1", hint="Every slider and toggle back to the paper's Table 1 "
                                                                 "and the default task limits")
            self.save = gui.add_button("Save settings", icon=viser.Icon.DOWNLOAD,
                                       hint="Download every parameter, the task limits and the base pose as JSON "
                                            "(also read by sldseg plan --settings FILE)")
            self.load = gui.add_upload_button("Load settings", icon=viser.Icon.FILE_UPLOAD, mime_type=".json")
        app.uploads.register(self.load, settings_upload_name, self._on_load)
        self.reset.on_click(lambda _: self.apply(Settings()))
        self.save.on_click(lambda event: self._on_save(event.client))
        # What the sliders do not show comes from the last settings applied (defaults at first).
        self._params_base, self._task_base = Params(), TaskParams()
        self._applying = False  # a settings file moves many sliders: one request for all of them
        for handle in (self.mu, self.n_min, self.tau_theta, self.tau_d, self.tau_p, *self.tau_q,
                       self.use_theta, self.use_p, self.use_q, self.separate, self.dose):
            handle.on_update(lambda event: self._changed(event.target, self.submit_params))
        for handle in (self.standoff, self.max_angle, self.clearance):
            handle.on_update(lambda event: self._changed(event.target, self.submit_task))
        self.move_base.on_update(lambda _: self._toggle_base_control())

    def _changed(self, handle, submit) -> None:
        """A control moved: ``submit()`` its new value, unless settings are being applied or the value is
        outside the control's range (`in_range` puts it back, and that change submits)."""
        if not self._applying and in_range(handle, self.app.notify):
            submit()

    def params(self) -> Params:
        """Params as the sliders set them."""
        combine = ["d"] + [n for n, box in (("theta", self.use_theta), ("p", self.use_p), ("q", self.use_q))
                           if box.value]
        return replace(self._params_base, radius=self.mu.value / 1000.0, n_min=int(self.n_min.value),
                       tau_theta=math.radians(self.tau_theta.value), tau_d=self.tau_d.value, tau_p=self.tau_p.value,
                       tau_q=tuple(math.radians(s.value) for s in self.tau_q), combine=tuple(combine),
                       separate_across_surfaces=self.separate.value, dose=float(self.dose.value))

    def task(self) -> TaskParams:
        """TaskParams as the sliders set them; raises TaskError for limits that contradict."""
        lo, hi = self.standoff.value
        hi = max(hi, lo)
        nominal = min(max(self._task_base.standoff_nominal, lo), hi)  # the preferred length, kept in range
        return replace(self._task_base, standoff_min=lo, standoff_nominal=nominal, standoff_max=hi,
                       max_angle=math.radians(self.max_angle.value), clearance=self.clearance.value)

    def settings(self) -> Settings:
        """Everything the panel sets, and the shown base pose."""
        shown = self.app.shown
        base = shown.T_world_base if shown is not None else self.app.session.T_world_base
        return Settings(self.params(), self.task(), np.array(base, dtype=np.float64))

    def apply(self, settings: Settings) -> int:
        """Move every slider and toggle to `settings` and ask for them (and its base, if it has one) at once."""
        p, t = settings.params, settings.task
        self._params_base, self._task_base = p, t
        self._applying = True
        try:
            self.mu.value, self.n_min.value = p.radius * 1000.0, p.n_min
            self.tau_theta.value, self.tau_d.value, self.tau_p.value = math.degrees(p.tau_theta), p.tau_d, p.tau_p
            for slider, v in zip(self.tau_q, p.tau_q):
                slider.value = math.degrees(v)
            self.use_theta.value, self.use_p.value, self.use_q.value = (n in p.combine for n in ("theta", "p", "q"))
            self.separate.value = p.separate_across_surfaces
            self.dose.value = p.dose
            self.standoff.value = (t.standoff_min, t.standoff_max)
            self.max_angle.value, self.clearance.value = math.degrees(t.max_angle), t.clearance
        finally:
            self._applying = False
        base = None if settings.T_world_base is None else np.array(settings.T_world_base, dtype=np.float64)
        # The file's values themselves: a slider may hold a value only to its step or range.
        return self.app.session.submit(Request(params=p, task=t, T_world_base=base))

    def _on_save(self, client) -> None:
        data = (json.dumps(settings_document(self.settings()), indent=1) + "\n").encode()
        if client is not None:
            client.send_file_download("sldseg-settings.json", data, save_immediately=True)

    def _on_load(self, client, name: str, path: Path) -> None:
        try:
            settings = read_settings(path)
        except SettingsError as exc:
            self.app.notify("Settings not loaded", str(exc).replace(str(path), name))
            return
        finally:
            path.unlink(missing_ok=True)  # a settings file is read once, never kept
        self.apply(settings)

    def submit_params(self) -> int:
        return self.app.session.submit(Request(params=self.params()))

    def submit_task(self) -> None:
        try:
            task = self.task()
        except ValueError as exc:
            self.app.notify("Task not changed", str(exc))
            return
        self.app.session.submit(Request(task=task))

    def _toggle_base_control(self) -> None:
        robot = self.app.robot
        if not self.move_base.value:
            robot.hide_base_control()
            return
        shown = self.app.shown
        T = shown.T_world_base if shown is not None else self.app.session.T_world_base
        robot.show_base_control(T, self._base_moved)

    def _base_moved(self, T_world_base: np.ndarray) -> None:
        self.app.robot.place(T_world_base, self.app.layers.show_robot.value)
        self.app.session.submit(Request(T_world_base=T_world_base))


def in_range(handle, notify) -> bool:
    """Whether a control's value is within its range (a browser shows only values in it, but any client
    may send any number: μ = 1e-6 mm would try a 16.5 GiB allocation). If not, the value is put back
    within the range (which runs the control's callbacks again) and ``notify(title, message)`` says so.
    Controls without a range (checkboxes) are always in range."""
    lo, hi = getattr(handle, "min", None), getattr(handle, "max", None)
    if lo is None or hi is None:
        return True
    values = handle.value if isinstance(handle.value, tuple) else (handle.value,)
    if all(isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi for v in values):
        return True
    kept = tuple(min(max(v, lo), hi) if isinstance(v, (int, float)) and math.isfinite(v) else lo for v in values)
    shown = kept if len(kept) > 1 else kept[0]
    notify("Value out of range", f"{handle.label}: {handle.value!r:.40} is outside {lo:g} to {hi:g}; set to {shown}")
    handle.value = kept if isinstance(handle.value, tuple) else type(handle.value)(kept[0])
    return False


def settings_upload_name(name: str) -> str:
    """The stored name of an uploaded settings file: ``settings-<hex>.json``, fresh each call."""
    return f"settings-{uuid.uuid4().hex[:8]}.json"
