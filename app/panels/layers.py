"""The Layers panel and the 3D scene it shows: cloud, SLD discs, combined graph, blast paths, robot."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import viser

from sldseg.app import visuals
from sldseg.app.session import Published
from sldseg.core.clouds.cloud import Cloud, thinned
from sldseg.core.pipeline import COVERAGE_POINTS
from sldseg.core.plans.waypoints import Waypoints

if TYPE_CHECKING:
    from sldseg.app.server import App


#: Most cloud points sent to the browser: a seeded, evenly thinned preview of larger clouds (the
#: method works on every point, the coverage on as many as this, so a large cloud's preview is
#: the points its dose is known at). A million float32 points are 12 MB per tab.
MAX_DISPLAY_POINTS = COVERAGE_POINTS


class LayersPanel:
    """One scene node per layer (all discs in one batched mesh); toggles only show or hide them."""

    def __init__(self, app: App) -> None:
        self.app = app
        self._handles: dict[str, object] = {}  # layer name -> scene handle
        self._cloud_id: int | None = None  # the cloud object whose points were last sent
        self.origin = np.zeros(3)  # what the scene is drawn about (visuals.view_origin)
        gui = app.server.gui
        with gui.add_folder("Layers"):
            self.show_cloud = gui.add_checkbox("Cloud", True)
            self.color_by = gui.add_dropdown("Colour cloud by", ("height", "segment", "blast dose"),
                                             hint="blast dose: the abrasive each point gets from the plan, "
                                                  "against the dose of rows 2μ apart at the spot speed")
            self.legend = gui.add_markdown("")
            self.show_discs = gui.add_checkbox("SLD discs", True)
            self.disc_color_by = gui.add_dropdown("Colour discs by", ("segment", "pose status"),
                                                  hint="pose status: why an SLD has no pose, at a glance")
            self.disc_legend = gui.add_markdown("")
            self.show_edges = gui.add_checkbox("Combined graph", False)
            self.show_paths = gui.add_checkbox("Blast paths", True)
            self.show_robot = gui.add_checkbox("Robot", True)
            self.views = gui.add_button_group("View", ("Frame", "Top", "Side"),
                                              hint="Frame: the cloud from the robot's side; Top: from above; "
                                                   "Side: level, from the robot's side")
        self.color_by.on_update(lambda _: self.redraw())
        self.views.on_click(lambda event: self.look(event.client, event.target.value.lower()))
        self.disc_color_by.on_update(lambda _: self.redraw())
        for handle in (self.show_cloud, self.show_discs, self.show_edges, self.show_paths, self.show_robot):
            handle.on_update(lambda _: self.apply_visibility())

    def _disc_colors(self, r) -> np.ndarray:
        """Disc colours of a result by the chosen quantity, and their legend."""
        if self.disc_color_by.value == "pose status":
            self.disc_legend.content = visuals.status_legend(r.poses.status)
            return visuals.status_colors(r.poses.status)
        self.disc_legend.content = visuals.segment_legend(r.labels)
        return visuals.label_colors(r.labels)

    def _cloud_colors(self, published: Published, keep) -> np.ndarray:
        """Colours of the shown points ``keep`` (an index or slice) by the chosen quantity, and its legend."""
        r, by = published.result, self.color_by.value
        self.legend.content = ""
        if by == "segment":
            self.legend.content = visuals.segment_legend(r.labels) + "  \nlight grey: points on no disc"
            return visuals.point_colors_by_segment(r.slds.point_labels[keep], r.labels)
        if by == "blast dose" and r.coverage is not None:
            c = r.coverage
            summary = c.summary()
            self.legend.content = visuals.dose_legend(summary)
            at = keep if c.n_points == len(published.cloud.points) else slice(None)  # else thinned alike
            return visuals.dose_colors(c.dose[at] / c.target, c.maintained[at], summary["under_below"],
                                       summary["over_above"])
        if by == "blast dose":
            self.legend.content = "The blast dose follows with the optimised plans…"
        else:
            self.legend.content = visuals.height_legend(published.cloud.points[keep])
        return visuals.height_colors(published.cloud.points[keep])

    def redraw(self) -> None:
        """Colour-by changed: send the cloud again."""
        app = self.app
        with app.draw_lock:
            if app.shown is None:
                return
            with app.server.atomic():
                self.draw(app.shown, force_cloud=True)

    def apply_visibility(self) -> None:
        with self.app.draw_lock:
            for name, box in (("cloud", self.show_cloud), ("discs", self.show_discs), ("graph", self.show_edges),
                              ("blast", self.show_paths), ("link", self.show_paths)):
                handle = self._handles.get(name)
                if handle is not None:
                    handle.visible = box.value
            self.app.robot.frame.visible = self.show_robot.value

    def draw(self, published: Published, force_cloud: bool = False) -> None:
        """Draw a result; the cloud's points are sent again only when they or their colours change."""
        app = self.app
        scene = app.server.scene
        r = published.result
        cloud = published.cloud
        layers = self._handles
        if force_cloud or self._cloud_id != id(cloud) or self.color_by.value != "height":
            if self._cloud_id != id(cloud):
                self.set_origin(visuals.view_origin(cloud.points))
            keep = thinned(len(cloud.points), MAX_DISPLAY_POINTS)
            colors = self._cloud_colors(published, keep)
            layers["cloud"] = scene.add_point_cloud("/cloud", visuals.local(cloud.points[keep], self.origin), colors,
                                                    point_size=0.003, precision="float32",
                                                    visible=self.show_cloud.value)
            if self._cloud_id != id(cloud):
                for client in app.server.get_clients().values():
                    frame_camera(client, cloud.points, published.T_world_base, self.origin)
            self._cloud_id = id(cloud)
        if layers.get("discs") is not None:
            layers.pop("discs").remove()  # an empty SLD set must not leave the old discs shown
        if len(r.slds):
            vertices, faces = visuals.unit_disc()
            layers["discs"] = scene.add_batched_meshes_simple(
                "/slds", vertices, faces, batched_wxyzs=visuals.disc_rotations(r.slds.normals),
                # Lifted 3 mm along the normal, so the discs are not buried in their own points.
                batched_positions=visuals.local(r.slds.centres + 0.003 * r.slds.normals, self.origin),
                batched_scales=np.full(len(r.slds), r.slds.radius, dtype=np.float32),
                batched_colors=self._disc_colors(r), side="double", visible=self.show_discs.value)
            layers["discs"].on_click(app.inspect.on_disc_click)
        i, j = r.edges
        layers["graph"] = scene.add_line_segments("/graph", visuals.edge_segments(r.slds.centres, i, j, self.origin),
                                                  visuals.EDGE_RGB, thickness=0.002, visible=self.show_edges.value)
        self._draw_paths(app.view)
        app.robot.place(published.T_world_base, self.show_robot.value)

    def draw_review(self, view: Waypoints, cloud: Cloud | None, T_world_base: np.ndarray, radius: float) -> None:
        """A reopened plan: its cloud (if found), a disc per waypoint by segment, its paths, the robot."""
        app = self.app
        scene = app.server.scene
        layers = self._handles
        for name in ("cloud", "discs", "graph"):
            if layers.get(name) is not None:
                layers.pop(name).remove()
        self._cloud_id = None
        self.set_origin(visuals.view_origin(cloud.points if cloud is not None else view.centres))
        if cloud is not None:
            points = cloud.points[thinned(len(cloud.points), MAX_DISPLAY_POINTS)]
            layers["cloud"] = scene.add_point_cloud("/cloud", visuals.local(points, self.origin),
                                                    visuals.height_colors(points),
                                                    point_size=0.003, precision="float32",
                                                    visible=self.show_cloud.value)
        if len(view.centres):
            vertices, faces = visuals.unit_disc()
            layers["discs"] = scene.add_batched_meshes_simple(
                "/slds", vertices, faces, batched_wxyzs=visuals.disc_rotations(view.normals),
                batched_positions=visuals.local(view.centres + 0.003 * view.normals, self.origin),
                batched_scales=np.full(len(view.centres), radius, dtype=np.float32),
                batched_colors=visuals.label_colors(view.segment), side="double", visible=self.show_discs.value)
            layers["discs"].on_click(app.inspect.on_disc_click)
        self._draw_paths(view)
        app.robot.place(T_world_base, self.show_robot.value)
        points = cloud.points if cloud is not None else view.centres
        if len(points):
            for client in app.server.get_clients().values():
                frame_camera(client, points, T_world_base, self.origin)

    def _draw_paths(self, view: Waypoints) -> None:
        blast, link = visuals.path_segments(view, self.origin)
        scene, layers = self.app.server.scene, self._handles
        layers["blast"] = scene.add_line_segments("/paths/blast", blast, visuals.BLAST_RGB, thickness=0.004,
                                                  visible=self.show_paths.value)
        layers["link"] = scene.add_line_segments("/paths/link", link, visuals.LINK_RGB, thickness=0.0015,
                                                 visible=self.show_paths.value)

    def on_connect(self, client: viser.ClientHandle) -> None:
        shown = self.app.shown
        if shown is not None:
            frame_camera(client, shown.cloud.points, shown.T_world_base, self.origin)

    def look(self, client: viser.ClientHandle | None, view: str) -> None:
        """Move one tab's camera (all tabs' when client is None) to the view "frame", "top" or "side"."""
        shown = self.app.shown
        if shown is None:
            return
        clients = [client] if client is not None else list(self.app.server.get_clients().values())
        for c in clients:
            view_from(c, shown.cloud.points, shown.T_world_base, view, self.origin)

    def set_origin(self, origin: np.ndarray) -> None:
        """Draw everything about `origin` (3,) m from now on (`visuals.view_origin`), the robot too."""
        self.origin = np.asarray(origin, dtype=np.float64)
        self.app.robot.origin = self.origin


def frame_camera(client: viser.ClientHandle, points: np.ndarray, T_world_base: np.ndarray,
                 origin: np.ndarray = visuals.NO_ORIGIN) -> None:
    """Look at the cloud (n, 3) from the robot's side of it, from off to one side, so both show; the
    scene is drawn about `origin` (3,)."""
    centre = points.mean(axis=0) - origin
    T_world_base = T_world_base.copy()
    T_world_base[:3, 3] -= origin
    extent = max(float(np.linalg.norm(np.ptp(points, axis=0))), 0.5)
    towards_robot = T_world_base[:3, 3] - centre
    towards_robot /= max(np.linalg.norm(towards_robot), 1e-9)
    side = np.cross(towards_robot, [0.0, 0.0, 1.0])
    side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-6 else np.array([1.0, 0.0, 0.0])
    client.camera.position = centre + extent * (0.9 * towards_robot + 1.0 * side + [0.0, 0.0, -0.3])
    client.camera.look_at = centre


def view_from(client: viser.ClientHandle, points: np.ndarray, T_world_base: np.ndarray, view: str,
              origin: np.ndarray = visuals.NO_ORIGIN) -> None:
    """Put the camera on the cloud (n, 3): "frame" (`frame_camera`), "top" (straight down, the robot's
    side at the bottom of the picture) or "side" (level, from the robot's side)."""
    if view == "frame":
        frame_camera(client, points, T_world_base, origin)
        return
    centre = points.mean(axis=0) - origin
    extent = max(float(np.linalg.norm(np.ptp(points, axis=0))), 0.5)
    towards_robot = T_world_base[:3, 3] - origin - centre
    towards_robot[2] = 0.0
    n = np.linalg.norm(towards_robot)
    towards_robot = towards_robot / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
    if view == "top":
        client.camera.up_direction = -towards_robot  # screen up points away: the robot's side at the bottom
        client.camera.position = centre + [0.0, 0.0, 1.6 * extent]
    elif view == "side":
        client.camera.up_direction = (0.0, 0.0, 1.0)
        client.camera.position = centre + 1.6 * extent * towards_robot
    else:
        raise ValueError(f"unknown view {view!r}: frame, top or side")
    client.camera.look_at = centre
