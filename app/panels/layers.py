"""The Layers panel and the 3D scene it shows: cloud, SLD discs, combined graph, blast paths, robot."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import viser
from scipy.spatial import cKDTree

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
        self.framing: Framing | None = None
        """What the views fit, chosen when a cloud (or a plan file) is newly shown."""
        self._framed: tuple | None = None  # (cloud path, scale) the framing was chosen for
        self._base = np.eye(4)  # T_world_base last drawn
        gui = app.server.gui
        with gui.add_folder("Layers"):
            self.show_cloud = gui.add_checkbox("Cloud", True)
            self.color_by = gui.add_dropdown("Colour cloud by", ("neutral", "height", "segment", "blast dose"),
                                             hint="neutral: grey under the coloured discs and passes; blast dose: "
                                                  "the abrasive each point gets from the exported plan, against "
                                                  "the dose of rows 2μ apart at the spot speed")
            self.legend = gui.add_markdown("")
            self.show_discs = gui.add_checkbox("SLD discs", True)
            self.disc_color_by = gui.add_dropdown("Colour discs by", ("segment", "pose status"),
                                                  hint="pose status: why an SLD has no pose, at a glance")
            self.disc_legend = gui.add_markdown("")
            self.show_edges = gui.add_checkbox("Combined graph", False)
            self.show_paths = gui.add_checkbox("Blast paths", True)
            self.show_robot = gui.add_checkbox("Robot", True)
            self.views = gui.add_button_group("View", ("Frame", "Top", "Side"),
                                              hint="Frame: the SLDs from the robot's side, above its shoulder; "
                                                   "Top: from above; Side: level, from the robot's side")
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
        elif by == "height":
            self.legend.content = visuals.height_legend(published.cloud.points[keep])
            return visuals.height_colors(published.cloud.points[keep])
        else:
            self.legend.content = visuals.NEUTRAL_LEGEND
        return visuals.neutral_colors(published.cloud.points[keep])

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
                              ("blast", self.show_paths), ("link", self.show_paths), ("motions", self.show_paths),
                              ("failing", self.show_paths)):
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
        self._base = published.T_world_base
        # A new μ (even a mesh sampled again for it) keeps the camera where the user put it.
        loaded = (published.cloud_path, app.session.scale)
        if loaded != self._framed:
            self._framed = loaded
            self.frame_new(cloud.points, r.slds.centres, r.slds.radius)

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
                                                    visuals.neutral_colors(points),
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
        self._base = T_world_base
        self._framed = None  # the next computed result is framed anew
        points = cloud.points if cloud is not None else view.centres
        if len(points):
            self.frame_new(points, view.centres, radius)

    def frame_new(self, points: np.ndarray, centres: np.ndarray, radius: float) -> None:
        """Newly shown cloud points (n, 3) m with discs of radius (m) at centres (m, 3): choose the
        frame view and the robot's rest pose that keeps it out of the picture; every tab looks."""
        if not len(points) and not len(centres):
            return
        robot = self.app.robot
        rests = [robot.surface_points(q) @ self._base[:3, :3].T + self._base[:3, 3] for q in robot.rest_poses]
        subject, pad = subject_of(points, centres, radius)
        self.framing, k, _ = choose_framing(subject, pad, self._base, robot.shoulder, rests, near_shares(points, rests))
        robot.pose(robot.rest_poses[k])
        self.look(None, "frame")

    def _draw_paths(self, view: Waypoints) -> None:
        blast, link = visuals.path_segments(view, self.origin)
        scene, layers = self.app.server.scene, self._handles
        for name in ("motions", "failing"):  # a program checked for another plan
            if layers.get(name) is not None:
                layers.pop(name).remove()
        layers["blast"] = scene.add_line_segments("/paths/blast", blast, visuals.path_colors(view), thickness=0.004,
                                                  visible=self.show_paths.value)
        layers["link"] = scene.add_line_segments("/paths/link", link, visuals.LINK_RGB, thickness=0.0015,
                                                 visible=self.show_paths.value)

    def draw_program(self, executable, T_world_base: np.ndarray) -> None:
        """The checked program of the shown plan (an `Executable`): the nozzle tip along its joint-space
        motions in teal, along every motion that fails its check in red."""
        arm = self.app.session.robot.at(T_world_base)
        passing, failing = visuals.program_segments(executable.transitions, executable.params,
                                                    lambda q: arm.fk_many(q)[:, :3, 3], self.origin)
        scene, layers = self.app.server.scene, self._handles
        layers["motions"] = scene.add_line_segments("/paths/motions", passing, visuals.MOTION_RGB, thickness=0.003,
                                                    visible=self.show_paths.value)
        layers["failing"] = scene.add_line_segments("/paths/failing", failing, visuals.FAILING_RGB, thickness=0.008,
                                                    visible=self.show_paths.value)

    def on_connect(self, client: viser.ClientHandle) -> None:
        self.look(client, "frame")

    def look(self, client: viser.ClientHandle | None, view: str) -> None:
        """Move one tab's camera (all tabs' when client is None) to the view "frame", "top" or "side"."""
        framing = self.framing
        if framing is None:
            return
        clients = [client] if client is not None else list(self.app.server.get_clients().values())
        for c in clients:
            view_from(c, framing, self._base, view, self.origin)

    def set_origin(self, origin: np.ndarray) -> None:
        """Draw everything about `origin` (3,) m from now on (`visuals.view_origin`), the robot too."""
        self.origin = np.asarray(origin, dtype=np.float64)
        self.app.robot.origin = self.origin


#: viser's default vertical field of view (rad) and a desktop tab's canvas aspect: the frame view and
#: the robot's rest pose are chosen with these, then each tab's camera is fitted with its own lens.
NOMINAL_FOV = np.radians(75.0)
NOMINAL_ASPECT = 1400 / 900
#: Share of a landscape canvas's width the control panel covers on its right: viser's "large" panel
#: (24 em of 16 px, plus margins, ≈ 416 px of a 1400-1600 px window) floats over the canvas. The
#: server knows only the canvas' aspect (its pixel size follows viser's adaptive resolution), so the
#: share is assumed, and the views fit and centre the subject in the rest.
PANEL_SHARE = 0.28
#: How much of the free view's width or height the subject fills.
FILL = 0.92
#: Frame-view directions tried, in order of preference: elevations above the level (deg), each
#: turned this far either way round from the robot's side (deg) so the picture has depth.
FRAME_ELEVATIONS_DEG = (30.0, 15.0, 0.0, -15.0)
FRAME_TURNS_DEG = (35.0, -35.0)
#: The frame view's camera stands at least this far (m) above the robot's shoulder.
ABOVE_SHOULDER = 0.3
#: Screen cells (columns, rows) over the subject's box, to measure how much of it the robot hides.
GRID = (32, 20)
#: Cloud points kept to check that a rest pose stays clear of the structure, and that clearance (m).
CLEARANCE_POINTS = 100_000
CLEARANCE = 0.03
UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Framing:
    """What the views fit, in world coordinates, and the frame view's direction."""

    subject: np.ndarray
    """(n, 3) m: the SLD centres (or, without SLDs, the bulk of the cloud's points)."""
    pad: float
    """m around each subject point (the disc radius)."""
    direction: np.ndarray
    """(3,) unit: from the subject towards the frame view's camera."""


def subject_of(points: np.ndarray, centres: np.ndarray, radius: float) -> tuple[np.ndarray, float]:
    """What the views fit: the disc centres (m, 3) padded by their radius (m), or, with no discs,
    the cloud points (n, 3) within their 1st-99th percentiles on every axis (stray points left out)."""
    if len(centres):
        return np.asarray(centres, dtype=np.float64), float(radius)
    points = np.asarray(points, dtype=np.float64)[thinned(len(points), 50_000)]
    lo, hi = np.percentile(points, [1.0, 99.0], axis=0)
    inside = np.all((points >= lo) & (points <= hi), axis=1)
    return (points[inside] if inside.any() else points), 0.0


def heading(subject: np.ndarray, T_world_base: np.ndarray) -> np.ndarray:
    """(3,) level unit vector from the subject (n, 3) towards the robot's base (x if straight above or below)."""
    towards = T_world_base[:3, 3] - subject.mean(axis=0)
    towards[2] = 0.0
    n = np.linalg.norm(towards)
    return towards / n if n > 1e-6 else np.array([1.0, 0.0, 0.0])


def turned(direction: np.ndarray, turn: float, elevation: float) -> np.ndarray:
    """(3,) unit: the level unit vector direction (3,) turned about z by turn and raised by elevation (rad)."""
    c, s = np.cos(turn), np.sin(turn)
    level = np.array([c * direction[0] - s * direction[1], s * direction[0] + c * direction[1], 0.0])
    return np.cos(elevation) * level + np.sin(elevation) * UP


def basis(direction: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(3, 3) unit rows right, screen up and forward of a camera looking along -direction (3,) with up (3,)."""
    forward = -np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:  # looking along up: any right will do
        right = np.cross(forward, [1.0, 0.0, 0.0] if abs(forward[0]) < 0.9 else [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(right, forward), forward])


def fit(subject: np.ndarray, pad: float, direction: np.ndarray, up: np.ndarray, fov: float, aspect: float,
        share: float = PANEL_SHARE) -> tuple[np.ndarray, np.ndarray]:
    """Camera position and look-at point (3,) m seeing the subject (n, 3), padded by pad (m), from
    direction (3,) with up (3,): the closest camera that keeps every point within FILL of the free
    view (the canvas of vertical field of view fov (rad) and width/height aspect, less the panel's
    share of its width on the right), centred in it; it looks at the subject's middle depth."""
    R = basis(direction, up)
    x, y, z = (subject @ R.T).T  # right, up, depth
    tan_y = np.tan(fov / 2.0)
    tan_x = tan_y * aspect
    # A point (v, z) seen from a camera at offset a across and e back shows at (v - a) / (z + e): in
    # tangents, the free view shrunk by FILL about its centre spans lo..hi. Per axis, every point
    # fits for some offset a once e (hi - lo) >= max(v + pad - hi z) - min(v - pad - lo z); take the
    # least such e over both axes, then the offsets in the middle of what fits.
    bounds = ((x, tan_x * (-share - FILL * (1.0 - share)), tan_x * (-share + FILL * (1.0 - share))),
              (y, -FILL * tan_y, FILL * tan_y))
    limits = [(v + pad - hi * z, v - pad - lo * z, lo, hi) for v, lo, hi in bounds]
    e = max(*((upper.max() - lower.min()) / (hi - lo) for upper, lower, lo, hi in limits), 0.3 - z.min())
    a, b = (((upper - hi * e).max() + (lower - lo * e).min()) / 2.0 for upper, lower, lo, hi in limits)
    position = a * R[0] + b * R[1] - e * R[2]
    return position, position + ((z.min() + z.max()) / 2.0 + e) * R[2]


def screen(points: np.ndarray, position: np.ndarray, look_at: np.ndarray, up: np.ndarray, fov: float,
           aspect: float) -> tuple[np.ndarray, np.ndarray]:
    """Where points (n, 3) show on a camera's canvas: (n, 2) x right and y up, -1 to 1 edge to edge,
    and (n,) their depth before the camera (m; not positive behind it)."""
    R = basis(position - look_at, up)
    local = (points - position) @ R.T
    depth = np.where(local[:, 2] > 1e-6, local[:, 2], 1.0)
    tan_y = np.tan(fov / 2.0)
    return np.stack([local[:, 0] / depth / (tan_y * aspect), local[:, 1] / depth / tan_y], axis=1), local[:, 2]


def hidden_share(subject: np.ndarray, robot: np.ndarray, position: np.ndarray, look_at: np.ndarray,
                 up: np.ndarray, fov: float, aspect: float) -> float:
    """Share of the subject's (n, 3) screen box, in GRID cells, where robot surface points (k, 3) show
    in front of every subject point: 0 when the robot keeps out of the subject's picture."""
    at, depth = screen(subject, position, look_at, up, fov, aspect)
    lo, hi = at.min(axis=0), at.max(axis=0)
    cells = np.array(GRID)

    def nearest(xy: np.ndarray, z: np.ndarray) -> np.ndarray:
        """GRID: the least depth of the points in each cell (inf where none)."""
        ij = np.floor((xy - lo) / np.maximum(hi - lo, 1e-9) * cells).astype(int)
        keep = np.all((ij >= 0) & (ij < cells), axis=1) & (z > 0)
        grid = np.full(GRID, np.inf)
        np.minimum.at(grid, (ij[keep, 0], ij[keep, 1]), z[keep])
        return grid

    robot_at, robot_depth = screen(robot, position, look_at, up, fov, aspect)
    return float(np.mean(nearest(robot_at, robot_depth) < nearest(np.minimum(at, hi - 1e-9), depth)))


def axes(view: str, framing_direction: np.ndarray, level: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Direction from the subject towards the camera (3,) and the screen's up (3,) of the view "frame"
    (the framing's direction), "top" (straight down, the robot's level heading (3,) at the bottom of
    the picture) or "side" (level, from the robot's side)."""
    if view == "frame":
        return framing_direction, UP
    if view == "top":
        return UP, -level  # screen up points away: the robot's side at the bottom
    if view == "side":
        return level, UP
    raise ValueError(f"unknown view {view!r}: frame, top or side")


#: How much the robot hiding the subject in each view weighs when its rest pose is chosen.
VIEW_WEIGHTS = {"frame": 1.0, "top": 0.5, "side": 0.5}


def choose_framing(subject: np.ndarray, pad: float, T_world_base: np.ndarray, shoulder: np.ndarray,
                   rest_points: list[np.ndarray], near_structure: np.ndarray) -> tuple[Framing, int, float]:
    """The frame view and the robot's rest pose that hide least of the subject (n, 3) m, padded by
    pad (m): over the FRAME_ELEVATIONS_DEG × FRAME_TURNS_DEG directions from the robot's side whose
    camera (with the nominal lens) stands ABOVE_SHOULDER over the shoulder (3,) m in the base frame,
    and the rest poses whose surface points (k, 3) m in the world are ``rest_points``, each with the
    share (0-1) of its points within CLEARANCE of the structure ``near_structure`` (poses,). The
    robot is weighed in the frame view and, less, in the top and side views (VIEW_WEIGHTS); earlier
    directions and poses win ties. Returns the framing, the pose's index and its frame view's hidden share."""
    shoulder_z = (T_world_base[:3, :3] @ shoulder + T_world_base[:3, 3])[2]
    level = heading(subject, T_world_base)

    def camera(direction: np.ndarray, up: np.ndarray) -> tuple:
        return (*fit(subject, pad, direction, up, NOMINAL_FOV, NOMINAL_ASPECT), up)

    def hidden(points: np.ndarray, view: tuple) -> float:
        return hidden_share(subject, points, *view, NOMINAL_FOV, NOMINAL_ASPECT)

    frames = [turned(level, np.radians(turn), np.radians(elevation))
              for elevation in FRAME_ELEVATIONS_DEG for turn in FRAME_TURNS_DEG]
    above = [d for d in frames if camera(d, UP)[0][2] >= shoulder_z + ABOVE_SHOULDER]
    others = [camera(*axes(view, level, level)) for view in ("top", "side")]
    # The top and side views do not depend on the frame view: weigh them once per pose.
    fixed = [VIEW_WEIGHTS["top"] * hidden(points, others[0]) + VIEW_WEIGHTS["side"] * hidden(points, others[1])
             for points in rest_points]
    best = None
    for rank, direction in enumerate(above or frames):
        view = camera(direction, UP)
        for k, points in enumerate(rest_points):
            share = hidden(points, view)
            # Touching the structure is worse than hiding discs; a later choice must hide visibly less.
            score = VIEW_WEIGHTS["frame"] * share + fixed[k] + 5.0 * near_structure[k] + 0.02 * rank + 0.005 * k
            if best is None or score < best[0]:
                best = (score, direction, k, share)
    _, direction, k, share = best
    return Framing(subject, pad, direction), k, share


def near_shares(points: np.ndarray, surfaces: list[np.ndarray]) -> np.ndarray:
    """(k,) share of each surface's points (m, 3) within CLEARANCE (m) of the cloud points (n, 3)."""
    tree = cKDTree(np.asarray(points, dtype=np.float64)[thinned(len(points), CLEARANCE_POINTS)])
    return np.array([np.isfinite(tree.query(surface, distance_upper_bound=CLEARANCE)[0]).mean()
                     for surface in surfaces])


def lens(camera) -> tuple[float, float]:
    """A tab camera's vertical field of view (rad) and canvas aspect, nominal until it reports them."""
    try:
        fov, width, height = float(camera.fov), camera.image_width, camera.image_height
    except (AssertionError, AttributeError):  # viser asserts before the tab's first camera message
        return NOMINAL_FOV, NOMINAL_ASPECT
    return (fov if fov > 0 else NOMINAL_FOV), (width / height if width > 0 and height > 0 else NOMINAL_ASPECT)


def view_from(client: viser.ClientHandle, framing: Framing, T_world_base: np.ndarray, view: str,
              origin: np.ndarray = visuals.NO_ORIGIN) -> None:
    """Fit one tab's camera to the framing's subject in the view "frame", "top" or "side" (`axes`); the
    scene is drawn about origin (3,) m."""
    direction, up = axes(view, framing.direction, heading(framing.subject, T_world_base))
    fov, aspect = lens(client.camera)
    position, look_at = fit(framing.subject, framing.pad, direction, up, fov, aspect,
                            PANEL_SHARE if aspect > 1.0 else 0.0)  # a portrait (mobile) tab's panel is below
    camera = client.camera
    if view == "top":  # set up before looking down it, so the camera never looks along its up
        camera.up_direction = up
    camera.position = position - origin
    camera.look_at = look_at - origin
    camera.up_direction = up
