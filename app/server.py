"""The viser inspection and planning app: GUI and 3D scene over a ``Session``.

Every control submits a request to the session; the session computes on its own thread and
hands back a result, which is drawn inside ``server.atomic()``. All browser tabs share one
session and one GUI, so two tabs see and steer the same plan.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import math
import threading
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import viser
from viser.extras import ViserUrdf

from app import visuals
from app.robot_view import load_display_urdf
from app.session import Published, Request, Session
from app.uploads import UploadError, list_clouds, store_upload
from core.export import PlanContext, plan_document, write_plan
from core.params import Params
from core.pipeline import robot_description
from core.poses import STATUS_NAMES
from core.robot import base_pose
from core.task import TaskParams

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class ServerConfig:
    """Where the app finds and keeps files, and its limits."""

    data_dirs: tuple[Path, ...]
    """Folders whose clouds the GUI lists."""
    out_dir: Path
    """Exported plans go in subfolders here."""
    upload_dir: Path
    """Uploaded clouds are stored here, under names the server makes up."""
    max_upload_bytes: int = 200 * 1024 * 1024


class App:
    """One viser server, its GUI and the session behind it."""

    def __init__(self, server: viser.ViserServer, config: ServerConfig) -> None:
        self.server = server
        self.config = config
        self._choices: dict[str, Path] = {}
        self._shown: Published | None = None
        self._shown_cloud_id: int | None = None
        self._play_stop = threading.Event()
        self._layers: dict[str, object] = {}  # layer name -> scene handle, for visibility toggles
        self._syncing_choice = False
        self._robot_lock = threading.Lock()  # the play thread and disc clicks both pose the robot
        # Results arrive on the session's thread, GUI events on viser's pool: one lock for drawing.
        self._draw_lock = threading.RLock()
        self._build_gui()
        # Pairs are cached up to τd itself: lowering τd reuses them, raising it re-queries the
        # KD-tree (milliseconds), and memory stays that of the current graph.
        self.session = Session(self._publish, self._notify, self._progress, pair_radius=0.0)
        self.robot_frame = server.scene.add_frame("/robot", show_axes=False)
        self.urdf_view = ViserUrdf(server, load_display_urdf(self.session.robot), root_node_name="/robot/arm")
        self.urdf_view.update_cfg(self.session.robot.home)
        server.on_client_connect(self._on_connect)

    # ---- GUI -------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        d, t = Params(), TaskParams()
        gui.configure_theme(control_width="large")
        self.status = gui.add_markdown("Starting…")
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)

        with gui.add_folder("Cloud"):
            self.cloud_choice = gui.add_dropdown("Cloud", ("(none)",), hint="Clouds of the data folders and uploads")
            self.upload = gui.add_upload_button("Upload cloud", icon=viser.Icon.UPLOAD,
                                                hint=f"PLY, PCD, OBJ, STL, XYZ, PTS, TXT, NPY, NPZ, LAS, LAZ; "
                                                     f"up to {self.config.max_upload_bytes // 2**20} MB")
            self.cloud_info = gui.add_markdown("")
        with gui.add_folder("Layers"):
            self.show_cloud = gui.add_checkbox("Cloud", True)
            self.color_by = gui.add_dropdown("Colour cloud by", ("height", "segment"))
            self.show_discs = gui.add_checkbox("SLD discs", True)
            self.show_edges = gui.add_checkbox("Combined graph", False)
            self.show_paths = gui.add_checkbox("Blast paths", True)
            self.show_robot = gui.add_checkbox("Robot", True)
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
        with gui.add_folder("Task"):
            # From 0.07 m: the stream must be longer than the 5 cm ignored around its target
            # plus its 1 cm radius, or it could never be tested for blocking.
            self.standoff = gui.add_multi_slider("Stand-off (m)", 0.07, 0.6, 0.01,
                                                 (t.standoff_min, t.standoff_max))
            self.max_angle = gui.add_slider("Max incidence (°)", 5.0, 80.0, 1.0, math.degrees(t.max_angle))
            self.clearance = gui.add_slider("Clearance (m)", 0.0, 0.1, 0.005, t.clearance)
            self.move_base = gui.add_checkbox("Drag robot base", False,
                                              hint="Show a gizmo on the robot's base; poses re-run on release")
        with gui.add_folder("Inspect"):
            self.selected = gui.add_markdown("Click a disc to see its pose.")
            self.segment_choice = gui.add_dropdown("Segment", ("(none)",))
            self.play = gui.add_button("Play blast path", icon=viser.Icon.PLAYER_PLAY)
            # Built once; each segment only replaces the bar heights (plotly's figure
            # construction takes ~70 ms, an update under 1 ms).
            self._histogram_figure = histogram_figure()
            self.histogram = gui.add_plotly(self._histogram_figure, aspect=1.2)
        with gui.add_folder("Metrics"):
            self.metrics = gui.add_markdown("")
        with gui.add_folder("Graph images", expand_by_default=False):
            gui.add_markdown("SLDs ordered by segment; black: an edge. Only SLDs within τd are ever "
                             "compared, so θ, p and q show their edges among those.")
            blank = np.full((8, 8, 3), 255, dtype=np.uint8)
            self.graph_images = {name: gui.add_image(blank, label=label) for name, label in
                                 (("theta", "θ normals"), ("d", "d centres"), ("p", "p planes"),
                                  ("q", "q joints"), ("B", "B combined"))}
        with gui.add_folder("Export"):
            gui.add_markdown(f"Plans are written to `{self.config.out_dir.name}/` on the server and downloaded.")
            self.export = gui.add_button("Export plan", icon=viser.Icon.DOWNLOAD)

        for handle in (self.mu, self.n_min, self.tau_theta, self.tau_d, self.tau_p, *self.tau_q,
                       self.use_theta, self.use_p, self.use_q):
            handle.on_update(lambda _: self._submit_params())
        for handle in (self.standoff, self.max_angle, self.clearance):
            handle.on_update(lambda _: self._submit_task())
        self.color_by.on_update(lambda _: self._redraw())
        for handle in (self.show_cloud, self.show_discs, self.show_edges, self.show_paths, self.show_robot):
            handle.on_update(lambda _: self._apply_visibility())
        self.cloud_choice.on_update(lambda _: self._choose_cloud())
        self.upload.on_upload(self._on_upload)
        self.move_base.on_update(lambda _: self._toggle_base_control())
        self.segment_choice.on_update(lambda _: self._show_segment())
        self.play.on_click(lambda _: self._play_segment())
        self.export.on_click(self._on_export)
        self.base_control = None

    def gui_params(self) -> Params:
        """Params as the sliders set them."""
        combine = ["d"] + [n for n, box in (("theta", self.use_theta), ("p", self.use_p), ("q", self.use_q))
                           if box.value]
        return Params(radius=self.mu.value / 1000.0, n_min=int(self.n_min.value),
                      tau_theta=math.radians(self.tau_theta.value), tau_d=self.tau_d.value, tau_p=self.tau_p.value,
                      tau_q=tuple(math.radians(s.value) for s in self.tau_q), combine=tuple(combine))

    def gui_task(self) -> TaskParams:
        lo, hi = self.standoff.value
        hi = max(hi, lo)
        nominal = min(max(TaskParams().standoff_nominal, lo), hi)  # the preferred length, kept in range
        return TaskParams(standoff_min=lo, standoff_nominal=nominal, standoff_max=hi,
                          max_angle=math.radians(self.max_angle.value), clearance=self.clearance.value)

    def _submit_params(self) -> None:
        self.session.submit(Request(params=self.gui_params()))

    def _submit_task(self) -> None:
        try:
            task = self.gui_task()
        except ValueError as exc:
            self._notify("Task not changed", str(exc))
            return
        self.session.submit(Request(task=task))

    # ---- clouds ----------------------------------------------------------------------------
    def refresh_cloud_list(self, select: Path | None = None) -> None:
        """List the clouds of the data and upload folders; open ``select`` if given."""
        clouds = [p for folder in (*self.config.data_dirs, self.config.upload_dir) for p in list_clouds(folder)]
        if select is not None and select not in clouds:
            clouds.append(select)
        self._choices = {p.name: p for p in clouds}
        self._syncing_choice = True  # new options make viser pick one: that is not the user's choice
        try:
            self.cloud_choice.options = tuple(self._choices) or ("(none)",)
            shown = select if select is not None else (self._shown.cloud_path if self._shown else None)
            if shown is not None and shown.name in self._choices:
                self.cloud_choice.value = shown.name
        finally:
            self._syncing_choice = False
        if select is not None:
            self.open(select)

    def open(self, path: Path) -> int:
        """Open a cloud (the session places the robot and computes everything)."""
        return self.session.submit(Request(cloud_path=path, params=self.gui_params(), task=self.gui_task()))

    def _choose_cloud(self) -> None:
        if self._syncing_choice:
            return
        path = self._choices.get(self.cloud_choice.value)
        if path is not None and (self._shown is None or self._shown.cloud_path != path):
            self.open(path)

    def _on_upload(self, event: viser.GuiEvent) -> None:
        uploaded = self.upload.value
        try:
            path = store_upload(uploaded.name, uploaded.content, self.config.upload_dir,
                                self.config.max_upload_bytes)
        except UploadError as exc:
            self._notify("Upload refused", str(exc), event.client)
            return
        self.refresh_cloud_list(select=path)

    # ---- results ---------------------------------------------------------------------------
    def _progress(self, stage: str, fraction: float) -> None:
        if stage in ("done", "failed"):
            self.progress.visible = False
            if stage == "failed" and self._shown is None:
                self.status.content = "No cloud open: pick or upload one."
            return
        self.progress.visible = True
        self.progress.value = float(np.clip(100.0 * fraction, 0.0, 100.0))
        self.status.content = f"Working: **{stage}**…"

    def _notify(self, title: str, message: str, client: viser.ClientHandle | None = None) -> None:
        log.warning("%s: %s", title, message)
        # The browser needs file names, not where the server keeps them.
        for folder in (*self.config.data_dirs, self.config.upload_dir):
            message = message.replace(f"{folder.resolve()}{os.sep}", "").replace(f"{folder}{os.sep}", "")
        for c in [client] if client is not None else self.server.get_clients().values():
            c.add_notification(title, message, color="red", auto_close_seconds=12.0)

    def _publish(self, published: Published) -> None:
        with self._draw_lock:
            self._publish_locked(published)

    def _publish_locked(self, published: Published) -> None:
        self._play_stop.set()
        self._shown = published
        r = published.result
        counts = r.poses.counts()
        if len(r.slds) == 0:
            self._notify("No SLDs", f"{published.cloud_path.name}: no planar patch of {r.params.n_min} points "
                         f"within μ = {r.params.radius * 1000:.0f} mm; check the units (metres) or raise μ")
        with self.server.atomic():
            self.progress.visible = False
            self.status.content = (f"**{r.n_segments} segments**, {r.n_isolated} isolated, "
                                   f"{int(r.poses.ok.sum())}/{len(r.slds)} SLDs posed")
            self.cloud_info.content = (
                f"`{published.cloud_path.name}`: {len(published.cloud.points):,} points, "
                f"{len(r.slds):,} SLDs, {r.slds.n_unregistered:,} points unregistered, "
                f"{r.slds.n_planarity_rejects} planarity rejects  \n"
                + ", ".join(f"{name.replace('_', ' ')} {n}" for name, n in counts.items() if n))
            self.metrics.content = visuals.metrics_markdown(r.plan.before, r.plan.after, r.n_segments,
                                                            r.n_isolated, len(r.slds), int(r.poses.ok.sum()))
            names = tuple(f"segment {k + 1} ({int(np.sum(r.labels == k))} SLDs)" for k in range(r.n_segments))
            self.segment_choice.options = names or ("(none)",)
            if published.cloud_path.name in self._choices and self.cloud_choice.value != published.cloud_path.name:
                self._syncing_choice = True
                try:
                    self.cloud_choice.value = published.cloud_path.name
                finally:
                    self._syncing_choice = False
            for name, image in visuals.graph_images(r.criteria, r.params, r.labels).items():
                self.graph_images[name].image = image
            self._draw_scene(published)
        self._show_segment()

    def _redraw(self) -> None:
        """Colour-by changed: send the cloud again. Layer toggles only show or hide nodes."""
        with self._draw_lock:
            if self._shown is None:
                return
            with self.server.atomic():
                self._draw_scene(self._shown, force_cloud=True)

    def _apply_visibility(self) -> None:
        with self._draw_lock:
            for name, box in (("cloud", self.show_cloud), ("discs", self.show_discs), ("graph", self.show_edges),
                              ("blast", self.show_paths), ("link", self.show_paths)):
                handle = self._layers.get(name)
                if handle is not None:
                    handle.visible = box.value
            self.robot_frame.visible = self.show_robot.value

    def _draw_scene(self, published: Published, force_cloud: bool = False) -> None:
        scene = self.server.scene
        r = published.result
        cloud = published.cloud
        layers = self._layers
        if force_cloud or self._shown_cloud_id != id(cloud) or self.color_by.value == "segment":
            colors = (visuals.point_colors_by_segment(r.slds.point_labels, r.labels)
                      if self.color_by.value == "segment" else visuals.height_colors(cloud.points))
            layers["cloud"] = scene.add_point_cloud("/cloud", cloud.points.astype(np.float32), colors,
                                                    point_size=0.003, precision="float32",
                                                    visible=self.show_cloud.value)
            if self._shown_cloud_id != id(cloud):
                for client in self.server.get_clients().values():
                    self._frame_camera(client, cloud.points, published.T_world_base)
            self._shown_cloud_id = id(cloud)
        if layers.get("discs") is not None:
            layers.pop("discs").remove()  # an empty SLD set must not leave the old discs shown
        if len(r.slds):
            vertices, faces = visuals.unit_disc()
            layers["discs"] = scene.add_batched_meshes_simple(
                "/slds", vertices, faces, batched_wxyzs=visuals.disc_rotations(r.slds.normals),
                # Lifted 3 mm along the normal, so the discs are not buried in their own points.
                batched_positions=(r.slds.centres + 0.003 * r.slds.normals).astype(np.float32),
                batched_scales=np.full(len(r.slds), r.slds.radius, dtype=np.float32),
                batched_colors=visuals.label_colors(r.labels), side="double", visible=self.show_discs.value)
            layers["discs"].on_click(self._on_disc_click)
        i, j = r.edges
        layers["graph"] = scene.add_line_segments("/graph", visuals.edge_segments(r.slds.centres, i, j),
                                                  visuals.EDGE_RGB, thickness=0.002, visible=self.show_edges.value)
        blast, link = visuals.path_segments(r.plan, r.slds.centres)
        layers["blast"] = scene.add_line_segments("/paths/blast", blast, visuals.BLAST_RGB, thickness=0.004,
                                                  visible=self.show_paths.value)
        layers["link"] = scene.add_line_segments("/paths/link", link, visuals.LINK_RGB, thickness=0.0015,
                                                 visible=self.show_paths.value)
        self._place_robot(published.T_world_base)
        T = published.T_world_base
        if self.base_control is not None:
            self.base_control.position, self.base_control.wxyz = T[:3, 3], _wxyz(T)

    # ---- inspection ------------------------------------------------------------------------
    def _on_disc_click(self, event) -> None:
        shown = self._shown
        k = event.instance_index
        if shown is None or k is None or k >= len(shown.result.slds):
            return
        r = shown.result
        q = r.poses.q[k]
        label = int(r.labels[k])
        segment = f"segment {label + 1}" if label >= 0 else ("isolated" if label == -1 else "no pose")
        joints = ", ".join(f"{math.degrees(v):.1f}" for v in q) if np.isfinite(q).all() else "–"
        self._play_stop.set()
        self.selected.content = (f"SLD **{k}**: {segment}, status **{STATUS_NAMES[r.poses.status[k]]}**  \n"
                                 f"centre {np.round(r.slds.centres[k], 3).tolist()} m  \n"
                                 f"joints (°): {joints}")
        if np.isfinite(q).all():
            self._pose_robot(q)

    def _segment_ids(self, shown: Published | None) -> np.ndarray | None:
        """The picked segment's SLDs in blasting order (all its runs), from one shown result."""
        if shown is None or not self.segment_choice.value.startswith("segment "):
            return None
        label = int(self.segment_choice.value.split()[1]) - 1
        pieces = [r.sld_ids for r in shown.result.plan.runs if r.segment == label]
        return np.concatenate(pieces) if pieces else None

    def _pose_robot(self, q: np.ndarray) -> None:
        with self._robot_lock:
            self.urdf_view.update_cfg(q)

    def _show_segment(self) -> None:
        with self._draw_lock:
            self._show_segment_locked()

    def _show_segment_locked(self) -> None:
        shown = self._shown
        ids = self._segment_ids(shown)
        q = shown.result.poses.q[ids] if ids is not None else np.zeros((0, 6))
        counts, _ = visuals.joint_histograms(q)
        fig = self._histogram_figure
        with fig.batch_update():
            for k in range(6):
                fig.data[k].y = counts[k]
            fig.layout.title.text = (f"Joint angles (°) of the {len(q)} poses of {self.segment_choice.value}"
                                     if ids is not None else "Pick a segment for its joint histograms")
        self.histogram.figure = fig

    def _play_segment(self) -> None:
        shown = self._shown
        ids = self._segment_ids(shown)
        if ids is None:
            return
        q = shown.result.poses.q[ids]
        self._play_stop.set()
        stop = threading.Event()
        self._play_stop = stop

        def play() -> None:
            for row in q:
                if stop.is_set():
                    return
                self._pose_robot(row)
                time.sleep(0.04)

        threading.Thread(target=play, daemon=True, name="sldseg-play").start()

    # ---- robot base ------------------------------------------------------------------------
    def _toggle_base_control(self) -> None:
        if not self.move_base.value:
            if self.base_control is not None:
                self.base_control.remove()
                self.base_control = None
            return
        T = self._shown.T_world_base if self._shown is not None else self.session.robot.T_world_base
        self.base_control = self.server.scene.add_transform_controls(
            "/base_control", scale=0.6, position=T[:3, 3], wxyz=_wxyz(T),
            disable_rotations=False, active_axes=(True, True, True))
        self.base_control.on_drag_end(lambda _: self._base_moved())

    def _base_moved(self) -> None:
        c = self.base_control
        if c is None:
            return
        w, x, y, z = c.wxyz
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))  # keep the base upright
        T = base_pose(*c.position, yaw)
        self._place_robot(T)
        self.session.submit(Request(T_world_base=T))

    def _place_robot(self, T: np.ndarray) -> None:
        self.robot_frame.position = T[:3, 3]
        self.robot_frame.wxyz = _wxyz(T)
        self.robot_frame.visible = self.show_robot.value

    # ---- export ----------------------------------------------------------------------------
    def export_plan(self) -> tuple[Path, Path] | None:
        """Write the shown plan into a new folder of the output directory."""
        shown = self._shown
        if shown is None:
            return None
        r = shown.result
        ctx = PlanContext(n_points=len(shown.cloud.points), centres=r.slds.centres, normals=r.slds.normals,
                          q=r.poses.q, status_names=tuple(STATUS_NAMES[s] for s in r.poses.status),
                          params=r.params, task=shown.task,
                          robot=dict(robot_description(self.session.robot), T_world_base=shown.T_world_base.tolist()))
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        folder = self.config.out_dir / f"{shown.cloud_path.stem}-{stamp}"
        for k in range(2, 1000):  # two exports within a second must not overwrite each other
            if not folder.exists():
                break
            folder = self.config.out_dir / f"{shown.cloud_path.stem}-{stamp}-{k}"
        return write_plan(plan_document(r.plan, ctx), folder)

    def _on_export(self, event: viser.GuiEvent) -> None:
        written = self.export_plan()
        if written is None:
            self._notify("Nothing to export", "Open a cloud first.", event.client)
            return
        for path in written:
            event.client.send_file_download(path.name, path.read_bytes(), save_immediately=True)
        event.client.add_notification("Plan exported", f"{written[0].parent.name}/ on the server",
                                      auto_close_seconds=6.0)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        if self._shown is not None:
            self._frame_camera(client, self._shown.cloud.points, self._shown.T_world_base)

    @staticmethod
    def _frame_camera(client: viser.ClientHandle, points: np.ndarray, T_world_base: np.ndarray) -> None:
        """Look at the cloud from the robot's side of it, from off to one side, so both show."""
        centre = points.mean(axis=0)
        extent = max(float(np.linalg.norm(np.ptp(points, axis=0))), 0.5)
        towards_robot = T_world_base[:3, 3] - centre
        towards_robot /= max(np.linalg.norm(towards_robot), 1e-9)
        side = np.cross(towards_robot, [0.0, 0.0, 1.0])
        side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-6 else np.array([1.0, 0.0, 0.0])
        client.camera.position = centre + extent * (0.9 * towards_robot + 1.0 * side + [0.0, 0.0, -0.3])
        client.camera.look_at = centre


def _wxyz(T: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return np.array([w, x, y, z])


def histogram_figure():
    """Six empty per-joint angle histograms (the paper's figure 10), bars filled in later."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    counts, edges = visuals.joint_histograms(np.zeros((0, 6)))
    centres = 0.5 * (edges[:-1] + edges[1:])
    fig = make_subplots(rows=3, cols=2, subplot_titles=[f"q{k + 1}" for k in range(6)], vertical_spacing=0.12)
    for k in range(6):
        fig.add_trace(go.Bar(x=centres, y=counts[k], width=edges[1] - edges[0], marker_color="#e6501e",
                             showlegend=False), row=k // 2 + 1, col=k % 2 + 1)
    fig.update_xaxes(range=[-180, 180], tickvals=[-180, -90, 0, 90, 180])
    fig.update_layout(margin=dict(l=10, r=10, t=40, b=10), title="Pick a segment for its joint histograms",
                      title_font_size=12)
    return fig


def serve(cloud: Path | None, host: str, port: int, config: ServerConfig) -> None:
    """Run the app until interrupted."""
    server = viser.ViserServer(host=host, port=port, label="sldseg")
    app = App(server, config)
    app.refresh_cloud_list(select=cloud)
    if cloud is None and app._choices:
        app.refresh_cloud_list(select=next(iter(app._choices.values())))
    print(f"sldseg is serving at http://{host}:{port}", flush=True)
    try:
        server.sleep_forever()
    except KeyboardInterrupt:
        server.stop()
