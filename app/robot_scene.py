"""The arm in the 3D scene: its base frame, its meshes (viser's ViserUrdf), its rest pose and the base gizmo."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np
import viser
from scipy.spatial.transform import Rotation
from viser.extras import ViserUrdf

from sldseg.app.robot_view import load_display_urdf
from sldseg.core.robot.model import Robot, base_pose

#: Arm folds the scene may rest the robot in between moves, (A2, A3, A5) in degrees, preferred first:
#: upper arm upright and forearm folded down (reach 0.56 m), leant back (0.48 m), low (top 1.1 m),
#: and the planner's home (forearm level, 1.4 m reach); none collides with itself. Display only: the
#: planner's home and seeds stay the robot's own.
REST_FOLDS_DEG = ((-90.0, 150.0, 30.0), (-120.0, 150.0, 60.0), (-140.0, 154.0, 0.0), (-90.0, 90.0, 0.0))
#: A1 turns (degrees) tried with each fold.
REST_TURNS_DEG = (0.0, 45.0, 90.0, 135.0, 180.0, -135.0, -90.0, -45.0)
#: Points sampled over the shown meshes' surface, to measure what the robot hides (about 2 cm apart).
SURFACE_SAMPLES = 12_000


class RobotScene:
    """The robot drawn at its base; posed by disc clicks, by the blast-path player, and at rest by the view."""

    def __init__(self, server: viser.ViserServer, robot: Robot) -> None:
        self.server = server
        self.frame = server.scene.add_frame("/robot", show_axes=False)
        self._model = load_display_urdf(robot)
        self.urdf = ViserUrdf(server, self._model, root_node_name="/robot/arm")
        self.urdf.update_cfg(robot.home)
        self.q = np.array(robot.home, dtype=np.float64)
        """(6,) rad: the joint configuration shown."""
        self._samples = surface_samples(self._model.scene, SURFACE_SAMPLES)
        self.rest_poses = rest_candidates(robot)
        """(k, 6) rad: the poses the view may rest the arm in (`LayersPanel`), preferred first."""
        shoulder = self._model.actuated_joints[1].child  # the link A2 turns: its origin is on A2's axis
        self.shoulder = self._model.get_transform(shoulder, self._model.base_link)[:3, 3].copy()
        """(3,) m: the shoulder (A2's axis) in the base frame."""
        self._lock = threading.Lock()  # the play thread and disc clicks both pose the robot
        self.base_control: viser.TransformControlsHandle | None = None
        self.origin = np.zeros(3)
        """(3,) m the scene is drawn about (`visuals.view_origin`): subtracted from the base's position."""

    def pose(self, q: np.ndarray) -> None:
        """Show the arm in joint configuration q (6,) rad."""
        with self._lock:
            self.urdf.update_cfg(q)
            self.q = np.array(q, dtype=np.float64)

    def surface_points(self, q: np.ndarray) -> np.ndarray:
        """(m, 3) m: points on the shown meshes' surface at joint configuration q (6,) rad, in the
        base frame. The scene keeps showing its own pose (only ``update_cfg`` sends poses)."""
        with self._lock:
            self._model.update_cfg(np.asarray(q, dtype=np.float64))
            placed = [(self._model.scene.graph.get(node)[0], local) for node, local in self._samples.items()]
        return np.concatenate([local @ T[:3, :3].T + T[:3, 3] for T, local in placed])

    def place(self, T_world_base: np.ndarray, visible: bool) -> None:
        """Move the base to T_world_base (4, 4); the gizmo, when shown, follows."""
        self.frame.position = T_world_base[:3, 3] - self.origin
        self.frame.wxyz = wxyz(T_world_base)
        self.frame.visible = visible
        if self.base_control is not None:
            self.base_control.position = T_world_base[:3, 3] - self.origin
            self.base_control.wxyz = wxyz(T_world_base)

    def show_base_control(self, T_world_base: np.ndarray, on_release: Callable[[np.ndarray], None]) -> None:
        """A gizmo on the base; on release, ``on_release`` gets the new upright T_world_base (4, 4)."""
        self.hide_base_control()
        control = self.server.scene.add_transform_controls(
            "/base_control", scale=0.6, position=T_world_base[:3, 3] - self.origin, wxyz=wxyz(T_world_base),
            disable_rotations=False, active_axes=(True, True, True))
        self.base_control = control

        def released(_) -> None:
            w, x, y, z = control.wxyz
            yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))  # keep the base upright
            on_release(base_pose(*(np.asarray(control.position) + self.origin), yaw))

        control.on_drag_end(released)

    def hide_base_control(self) -> None:
        if self.base_control is not None:
            self.base_control.remove()
            self.base_control = None


def rest_candidates(robot: Robot) -> np.ndarray:
    """(k, 6) rad: every fold of `REST_FOLDS_DEG` at every A1 turn of `REST_TURNS_DEG`, in that order;
    poses outside the robot's joint limits are left out."""
    folds = [np.radians([0.0, a2, a3, 0.0, a5, 0.0]) for a2, a3, a5 in REST_FOLDS_DEG]
    poses = [q + np.radians([turn, 0, 0, 0, 0, 0]) for q in folds for turn in REST_TURNS_DEG]
    return np.array([q for q in poses if robot.within_limits(q)])


def surface_samples(scene, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """About n points spread by (drawn) area over a trimesh scene's meshes: per geometry node, (k, 3)
    in the mesh's own coordinates (the node's transform, scale included, places them)."""
    rng = np.random.default_rng(seed)
    nodes = scene.graph.nodes_geometry
    placed = [scene.graph.get(node) for node in nodes]
    scales = [float(np.cbrt(abs(np.linalg.det(T[:3, :3])))) for T, _ in placed]
    areas = np.array([scene.geometry[name].area * s**2 for (_, name), s in zip(placed, scales)])
    counts = np.maximum(1, np.round(n * areas / areas.sum())).astype(int)
    samples = {}
    for node, (_, name), k in zip(nodes, placed, counts):
        mesh = scene.geometry[name]
        triangles = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
        area = np.asarray(mesh.area_faces, dtype=np.float64)
        face = rng.choice(len(triangles), size=k, p=area / area.sum())
        u, v = rng.random((2, k))
        flip = u + v > 1.0  # fold the unit square onto the triangle
        u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
        t = triangles[face]
        points = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
        samples[node] = points
    return samples


def wxyz(T: np.ndarray) -> np.ndarray:
    """viser's (4,) w, x, y, z quaternion of the rotation of T (4, 4)."""
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return np.array([w, x, y, z])
