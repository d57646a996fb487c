"""A serial chain of six revolute joints as plain arrays, for kinematics inside numba kernels.

Pinocchio is the kinematics of record; this copy of its model lets a compiled loop (the pose
field's thousands of small projections) take forward kinematics and the Jacobian without a
Python call per step. `tests/test_pose_field.py` checks it against pinocchio.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import pinocchio as pin

_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class Chain:
    """rotations (6, 3, 3) and translations (6, 3) m: each joint's frame in its parent's at q = 0;
    axes (6, 3): each joint's unit axis in its own frame; tool_rotation (3, 3) and tool_translation
    (3,) m: the tool frame in the last joint's frame. Base frame."""

    rotations: np.ndarray
    translations: np.ndarray
    axes: np.ndarray
    tool_rotation: np.ndarray
    tool_translation: np.ndarray

    @property
    def arrays(self) -> tuple[np.ndarray, ...]:
        """The fields in order, as the kernels take them."""
        return self.rotations, self.translations, self.axes, self.tool_rotation, self.tool_translation

    @classmethod
    def of(cls, model: pin.Model, tool_frame_id: int) -> Chain | None:
        """The chain of a pinocchio model, or None unless it is six revolute joints in series with
        the tool on the last."""
        if model.njoints != 7 or model.nq != 6 or list(model.parents) != [0, 0, 1, 2, 3, 4, 5]:
            return None
        axes = []
        for joint in list(model.joints)[1:]:
            name = joint.shortname()
            if name in _AXES:
                axes.append(_AXES[name])
            elif name == "JointModelRevoluteUnaligned":
                axes.append(tuple(joint.extract().axis))
            else:
                return None
        frame = model.frames[tool_frame_id]
        if frame.parentJoint != 6:
            return None
        placements = [model.jointPlacements[i] for i in range(1, 7)]
        return cls(np.ascontiguousarray([M.rotation for M in placements]),
                   np.ascontiguousarray([M.translation for M in placements]), np.array(axes, dtype=np.float64),
                   np.ascontiguousarray(frame.placement.rotation), np.ascontiguousarray(frame.placement.translation))

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tool rotation (3, 3), position (3,) m and Jacobian (6, 6) at q (6,) rad, base frame
        (linear rows first, pinocchio's LOCAL_WORLD_ALIGNED)."""
        return fk_jacobian(*self.arrays, np.asarray(q, dtype=np.float64))


@numba.njit(cache=True)
def fk_jacobian(rotations, translations, axes, tool_rotation, tool_translation, q):
    """`Chain.fk_jacobian` on the arrays: (R (3, 3), p (3,), J (6, 6)). Plain loops: numba's matrix
    products call BLAS, whose overhead on 3 × 3 dominated."""
    R = np.eye(3)
    p = np.zeros(3)
    origins = np.empty((6, 3))
    zs = np.empty((6, 3))
    M = np.empty((3, 3))
    for i in range(6):
        for a in range(3):
            p[a] += R[a, 0] * translations[i, 0] + R[a, 1] * translations[i, 1] + R[a, 2] * translations[i, 2]
        _times(R, rotations[i], M)
        R[:] = M
        origins[i] = p
        x, y, z = axes[i, 0], axes[i, 1], axes[i, 2]
        for a in range(3):
            zs[i, a] = R[a, 0] * x + R[a, 1] * y + R[a, 2] * z
        c, s = math.cos(q[i]), math.sin(q[i])
        t = 1.0 - c
        rot = np.array([[t * x * x + c, t * x * y - s * z, t * x * z + s * y],
                        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
                        [t * x * z - s * y, t * y * z + s * x, t * z * z + c]])
        _times(R, rot, M)
        R[:] = M
    p_tool = np.empty(3)
    for a in range(3):
        p_tool[a] = p[a] + R[a, 0] * tool_translation[0] + R[a, 1] * tool_translation[1] + R[a, 2] * tool_translation[2]
    R_tool = np.empty((3, 3))
    _times(R, tool_rotation, R_tool)
    J = np.empty((6, 6))
    for i in range(6):
        r0, r1, r2 = p_tool[0] - origins[i, 0], p_tool[1] - origins[i, 1], p_tool[2] - origins[i, 2]
        z0, z1, z2 = zs[i, 0], zs[i, 1], zs[i, 2]
        J[0, i] = z1 * r2 - z2 * r1
        J[1, i] = z2 * r0 - z0 * r2
        J[2, i] = z0 * r1 - z1 * r0
        J[3, i], J[4, i], J[5, i] = z0, z1, z2
    return R_tool, p_tool, J


@numba.njit(cache=True)
def _times(A, B, out):
    """out = A B for 3 × 3 arrays."""
    for a in range(3):
        for b in range(3):
            out[a, b] = A[a, 0] * B[0, b] + A[a, 1] * B[1, b] + A[a, 2] * B[2, b]
