"""The Campaign panel: robot stations along a rail over the shown cloud, and one picked to replan."""

from __future__ import annotations

import pickle
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TYPE_CHECKING

import numpy as np
import viser

from sldseg.app import visuals
from sldseg.app.robot_scene import wxyz
from sldseg.app.session import Published, Request
from sldseg.core.campaign.rail import rail_bases
from sldseg.core.campaign.stations import Campaign, CampaignParams, plan_campaign

if TYPE_CHECKING:
    from sldseg.app.server import App

NO_STATION = "(none)"


class CampaignPanel:
    """Plans a campaign over the shown cloud and its SLDs on a thread of its own (the session goes on
    answering sliders), draws the stations as frames on the rail and the SLDs by station, and sends
    the robot to a picked station, where the ordinary pipeline replans and the sliders tune it."""

    def __init__(self, app: App) -> None:
        self.app = app
        gui = app.server.gui
        d = CampaignParams()
        with gui.add_folder("Campaign", expand_by_default=False):
            self.rail_start = gui.add_vector3("Rail start (m)", (0.0, 0.0, 0.0), step=0.05)
            self.rail_end = gui.add_vector3("Rail end (m)", (2.0, 0.0, 0.0), step=0.05)
            self.spacing = gui.add_number("Base spacing (m)", d.spacing, min=0.05, max=10.0, step=0.05)
            self.coverage = gui.add_slider("Coverage", 0.5, 1.0, 0.005, d.coverage,
                                           hint="Share of the SLDs some candidate base poses that the stations "
                                                "must pose; below 1 often needs far fewer stations")
            self.run = gui.add_button("Plan campaign", icon=viser.Icon.ROUTE)
            self.summary = gui.add_markdown("Stations along a rail: set its ends in the cloud's frame.")
            self.station = gui.add_dropdown("Station", (NO_STATION,), disabled=True,
                                            hint="Move the robot to this station: poses and plan follow")
        self.run.on_click(lambda _: self.start())
        self.station.on_update(lambda _: self._pick())
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sldseg-campaign")
        self._lock = threading.Lock()
        self.future: Future | None = None
        self.campaign: Campaign | None = None
        self._handles: list = []

    def start(self) -> Future | None:
        """Plan a campaign for the shown result with the panel's rail; None if it cannot start."""
        shown = self.app.shown
        env = self.app.session.environment
        if shown is None or env is None or self.app.reviewing is not None:
            self.app.notify("No campaign", "Open a cloud first: a campaign plans the shown cloud's SLDs.")
            return None
        with self._lock:
            if self.future is not None and not self.future.done():
                self.app.notify("Campaign running", "A campaign is being planned; wait for it to finish.")
                return None
            start, end = np.array(self.rail_start.value, float), np.array(self.rail_end.value, float)
            try:
                bases, along = rail_bases(start, end, float(self.spacing.value), shown.result.slds.centres.mean(axis=0))
                params = CampaignParams(spacing=float(self.spacing.value), coverage=float(self.coverage.value))
            except ValueError as exc:
                self.app.notify("No campaign", str(exc))
                return None
            # Its own robot: the session's moves with every job.
            robot = pickle.loads(pickle.dumps(self.app.session.robot))
            self.run.disabled = True
            self.summary.content = f"Working: **candidates** 0 % ({len(bases)} bases)…"
            self.future = self._executor.submit(self._plan, shown, robot, env, bases, along, params)
            return self.future

    def _plan(self, shown: Published, robot, env, bases, along, params: CampaignParams) -> Campaign | None:
        def progress(stage: str, fraction: float) -> None:
            name = "candidates" if stage == "reach" else "stations"
            self.summary.content = f"Working: **{name}** {100 * fraction:.0f} % ({len(bases)} bases)…"

        r = shown.result
        try:
            campaign = plan_campaign(shown.cloud, r.slds, robot, bases, along, r.params, shown.task, campaign=params,
                                     environment=env, workers=self.app.config.pose_workers, progress=progress)
        except Exception as exc:  # shown as a notification; the panel stays usable
            self.summary.content = "The campaign failed."
            self.app.notify("Campaign failed", f"{type(exc).__name__}: {exc}")
            return None
        finally:
            self.run.disabled = False
        self.campaign = campaign
        with self.app.draw_lock:
            self._draw(campaign, r.slds.centres)
        return campaign

    def _draw(self, campaign: Campaign, centres: np.ndarray) -> None:
        scene, origin = self.app.server.scene, self.app.layers.origin
        for handle in self._handles:
            handle.remove()
        self._handles = []
        for k, s in enumerate(campaign.stations):
            position = s.T_world_base[:3, 3] - origin
            self._handles.append(scene.add_frame(f"/campaign/station_{k + 1}", axes_length=0.25, axes_radius=0.012,
                                                 position=position, wxyz=wxyz(s.T_world_base)))
            scene.add_label(f"/campaign/station_{k + 1}/label", f"{k + 1}", position=(0.0, 0.0, 0.3))  # goes with it
        self._handles.append(scene.add_point_cloud("/campaign/slds", visuals.local(centres, origin),
                                                   visuals.label_colors(campaign.station_of), point_size=0.02))
        n, c = len(campaign.stations), campaign.n_coverable
        share = campaign.n_covered / c if c else 1.0
        self.summary.content = "\n".join([
            f"**{n} stations** from {len(campaign.reach.bases)} candidate bases",
            f"- coverage {campaign.n_covered:,} of the {c:,} SLDs some base poses ({100 * share:.1f} %)",
            f"- SLDs no station poses: {int((campaign.station_of < 0).sum()):,}",
            f"- cycle time {campaign.cycle_time_s / 3600:.2f} h over the stations"])
        options = tuple(f"{k + 1}: {s.along:.2f} m, {len(s.ids)} SLDs" for k, s in enumerate(campaign.stations))
        self.station.options = (NO_STATION, *options)
        self.station.value = NO_STATION
        self.station.disabled = not options

    def _pick(self) -> None:
        campaign, value = self.campaign, self.station.value
        if campaign is None or value == NO_STATION:
            return
        s = campaign.stations[int(value.split(":")[0]) - 1]
        self.app.robot.place(s.T_world_base, self.app.layers.show_robot.value)
        self.app.session.submit(Request(T_world_base=s.T_world_base.copy()))
