"""The arm in the 3D scene: its base frame, its meshes (viser's ViserUrdf) and the base gizmo."""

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


class RobotScene:
    """The robot drawn at its base; posed by disc clicks and by the blast-path player."""

    def __init__(self, server: viser.ViserServer, robot: Robot) -> None:
        self.server = server
        self.frame = server.scene.add_frame("/robot", show_axes=False)
        self.urdf = ViserUrdf(server, load_display_urdf(robot), root_node_name="/robot/arm")
        self.urdf.update_cfg(robot.home)
        self._lock = threading.Lock()  # the play thread and disc clicks both pose the robot
        self.base_control: viser.TransformControlsHandle | None = None
        self.origin = np.zeros(3)
        """(3,) m the scene is drawn about (`visuals.view_origin`): subtracted from the base's position."""

    def pose(self, q: np.ndarray) -> None:
        """Show the arm in joint configuration q (6,) rad."""
        with self._lock:
            self.urdf.update_cfg(q)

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


def wxyz(T: np.ndarray) -> np.ndarray:
    """viser's (4,) w, x, y, z quaternion of the rotation of T (4, 4)."""
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return np.array([w, x, y, z])
