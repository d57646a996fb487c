"""The SLDs, Graphs and Task panels: μ, n_min, every τ, the combined graphs, the task limits, the base."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from sldseg.app.options import available_cores
from sldseg.app.session import Request
from sldseg.core.params import Params
from sldseg.core.robot.poses import SolverParams
from sldseg.core.robot.task import TaskParams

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
            self.pose_workers.on_update(lambda _: self.app.session.set_pose_workers(int(self.pose_workers.value)))
        for handle in (self.mu, self.n_min, self.tau_theta, self.tau_d, self.tau_p, *self.tau_q,
                       self.use_theta, self.use_p, self.use_q, self.separate):
            handle.on_update(lambda _: self.submit_params())
        for handle in (self.standoff, self.max_angle, self.clearance):
            handle.on_update(lambda _: self.submit_task())
        self.move_base.on_update(lambda _: self._toggle_base_control())

    def params(self) -> Params:
        """Params as the sliders set them."""
        combine = ["d"] + [n for n, box in (("theta", self.use_theta), ("p", self.use_p), ("q", self.use_q))
                           if box.value]
        return Params(radius=self.mu.value / 1000.0, n_min=int(self.n_min.value),
                      tau_theta=math.radians(self.tau_theta.value), tau_d=self.tau_d.value, tau_p=self.tau_p.value,
                      tau_q=tuple(math.radians(s.value) for s in self.tau_q), combine=tuple(combine),
                      separate_across_surfaces=self.separate.value)

    def task(self) -> TaskParams:
        """TaskParams as the sliders set them; raises TaskError for limits that contradict."""
        lo, hi = self.standoff.value
        hi = max(hi, lo)
        nominal = min(max(TaskParams().standoff_nominal, lo), hi)  # the preferred length, kept in range
        return TaskParams(standoff_min=lo, standoff_nominal=nominal, standoff_max=hi,
                          max_angle=math.radians(self.max_angle.value), clearance=self.clearance.value)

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
        T = shown.T_world_base if shown is not None else self.app.session.robot.T_world_base
        robot.show_base_control(T, self._base_moved)

    def _base_moved(self, T_world_base: np.ndarray) -> None:
        self.app.robot.place(T_world_base, self.app.layers.show_robot.value)
        self.app.session.submit(Request(T_world_base=T_world_base))
