"""A 6-DOF arm with a blasting nozzle: pinocchio kinematics, coal collision geometry.

The default robot is the KUKA KR16-2 of the `rtb-data` package with the venturi nozzle of
assets/robots/venturi_nozzle.urdf on its flange. Any 6-DOF URDF works: give its path and
the name of the tool frame (stream along the frame's +z), or a flange frame to mount the
nozzle on.

Frames: pinocchio works in the robot's base frame; every public method takes and returns
world (cloud) coordinates, using `T_world_base` (4, 4).
"""

from __future__ import annotations

import hashlib
import math
import re
import weakref
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from sldseg.core.bundled import bundled
from sldseg.core.robot.environment import Environment

NOZZLE_URDF = bundled("robots", "venturi_nozzle.urdf")
NOZZLE_TCP = "nozzle_exit"
#: KUKA's HOME posture (A2 = -90 deg, A3 = +90 deg): upper arm up, forearm level.
KR16_HOME = (0.0, -math.pi / 2, math.pi / 2, 0.0, 0.0, 0.0)


class RobotError(ValueError):
    """A robot description that cannot be used (missing file, not 6-DOF, unknown frame, ...)."""


def kr16_urdf_path() -> Path:
    """Path of the KUKA KR16-2 URDF shipped in the `rtb-data` package."""
    try:
        import rtbdata
    except ImportError as e:  # pragma: no cover - dependency of the project
        raise RobotError("the default robot needs the PyPI package rtb-data") from e
    p = Path(rtbdata.__file__).parent / "xacro" / "kuka_description" / "kuka_kr16" / "urdf" / "kr16_2.urdf"
    if not p.is_file():
        raise RobotError(f"rtb-data has no KR16-2 URDF at {p}")
    return p


def resolve_package_uris(urdf_text: str, urdf_path: Path) -> str:
    """Replace `package://PKG/REST` mesh URIs by absolute paths.

    Tries, for the URDF's folder and each ancestor A: A/PKG/REST, then A/REST (ROS
    packages are often installed under another folder name, as in rtb-data where
    `kuka_kr16_support` lives in `kuka_kr16`). Raises RobotError naming a URI it cannot find.
    """
    roots = [urdf_path.resolve().parent, *urdf_path.resolve().parents]

    def resolve(match: re.Match[str]) -> str:
        pkg, rest = match.group(1), match.group(2)
        for a in roots:
            for cand in (a / pkg / rest, a / rest):
                if cand.is_file():
                    return str(cand)
        raise RobotError(f"{urdf_path}: cannot resolve package://{pkg}/{rest} near the URDF")

    return re.sub(r"package://([^/\"']+)/([^\"']+)", resolve, urdf_text)


def base_pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    """T_world_base (4, 4) of a robot standing upright at (x, y, z) m, turned `yaw` rad about z."""
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = (x, y, z)
    return T


# Excluded self-collision pairs, by description hash: computed once per process.
_PAIR_CACHE: dict[str, tuple[tuple[str, str], ...]] = {}


class Robot:
    """A 6-DOF arm and its nozzle.

    Public attributes: `model` (pinocchio.Model, base frame), `tool_frame_id` (the nozzle
    TCP frame: origin at the nozzle exit, stream along +z), `T_world_base` (4, 4),
    `geom_model` (pinocchio.GeometryModel, coal shapes), `nozzle_mount` (frame the nozzle of
    assets/robots is mounted on, or None), `lower`/`upper` (6,) rad joint
    limits, `velocity_limit` (6,) rad/s, `home` (6,) rad, `excluded_pairs` (geometry name pairs never self-checked).
    """

    def __init__(self, urdf_path: str | Path, tool_frame: str = NOZZLE_TCP, *,
                 mount_nozzle_on: str | None = "tool0", T_world_base: np.ndarray | None = None,
                 home: np.ndarray | None = None,
                 joint_limits: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        path = Path(urdf_path)
        if not path.is_file():
            raise RobotError(f"robot URDF not found: {path}")
        text = resolve_package_uris(path.read_text(), path)
        try:
            model = pin.buildModelFromXML(text)
            geom = pin.buildGeomFromUrdfString(model, text, pin.COLLISION)
        except Exception as e:  # pinocchio raises plain RuntimeError/ValueError
            raise RobotError(f"{path}: pinocchio cannot load it: {e}") from e
        key_parts = [text]
        if mount_nozzle_on is not None:
            if not model.existFrame(mount_nozzle_on):
                raise RobotError(f"{path}: no frame {mount_nozzle_on!r} to mount the nozzle on; "
                                 f"frames: {[f.name for f in model.frames]}")
            tool_text = NOZZLE_URDF.read_text()
            tmodel = pin.buildModelFromXML(tool_text)
            tgeom = pin.buildGeomFromUrdfString(tmodel, tool_text, pin.COLLISION)
            model, geom = pin.appendModel(model, tmodel, geom, tgeom,
                                          model.getFrameId(mount_nozzle_on), pin.SE3.Identity())
            key_parts += [tool_text, mount_nozzle_on]
        odd = [f"{name} ({j.shortname()})" for name, j in zip(model.names[1:], model.joints[1:])
               if not j.shortname().startswith("JointModelR") or j.nq != 1]
        if odd:  # checked first: a continuous joint has nq = 2 and would read as a 7-DOF arm
            raise RobotError(f"{path}: every joint must be a revolute joint with limits; not so: {odd}")
        if model.nq != 6 or model.nv != 6:
            raise RobotError(f"{path}: expected a 6-DOF arm, the model has {model.nv} joints")
        if not model.existFrame(tool_frame):
            raise RobotError(f"{path}: no tool frame {tool_frame!r}; frames: {[f.name for f in model.frames]}")

        self._args = (path, tool_frame, mount_nozzle_on, home, joint_limits)  # to rebuild it elsewhere
        self.urdf_path = path
        self.nozzle_mount = mount_nozzle_on
        self.model = model
        self.data = model.createData()
        self.geom_model = geom
        self.tool_frame = tool_frame
        self.tool_frame_id = int(model.getFrameId(tool_frame))
        self.joint_names = tuple(model.names[1:])
        if joint_limits is not None:
            lo, up = (np.asarray(a, dtype=np.float64).reshape(6) for a in joint_limits)
            if np.any(lo > up):
                raise RobotError(f"joint limits have lower > upper: {lo} > {up}")
            model.lowerPositionLimit[:] = lo
            model.upperPositionLimit[:] = up
        self.lower = np.array(model.lowerPositionLimit, dtype=np.float64)
        self.upper = np.array(model.upperPositionLimit, dtype=np.float64)
        #: (6,) rad/s joint velocity limits of the URDF (inf where it gives none).
        self.velocity_limit = np.where(np.asarray(model.velocityLimit) > 0, model.velocityLimit, np.inf)
        self.home = np.clip(np.zeros(6) if home is None else np.asarray(home, float).reshape(6),
                            self.lower, self.upper)
        self.T_world_base = np.eye(4) if T_world_base is None else _check_T(T_world_base)
        pin.forwardKinematics(model, self.data, self.home)
        #: (6, 3) unit axis of each joint in its own joint frame.
        self.joint_axes = np.array([np.asarray(self.data.joints[k].S).reshape(6, -1)[3:, 0]
                                    for k in range(1, 7)])

        # Geometry on the universe joint is the fixed base: placing it is the user's call,
        # so it is checked against the arm but not against the environment.
        self.moving_geoms = tuple(i for i, g in enumerate(geom.geometryObjects) if g.parentJoint != 0)
        key_parts += [self.home.tobytes(), self.lower.tobytes(), self.upper.tobytes()]
        key = hashlib.sha1("".join(str(p) for p in key_parts).encode()).hexdigest()
        if key not in _PAIR_CACHE:
            _PAIR_CACHE[key] = _excluded_pairs(model, geom, self.home, self.lower, self.upper)
        self.excluded_pairs = _PAIR_CACHE[key]
        geom.addAllCollisionPairs()
        for a, b in self.excluded_pairs:
            geom.removeCollisionPair(pin.CollisionPair(geom.getGeometryId(a), geom.getGeometryId(b)))
        self.geom_data = pin.GeometryData(geom)
        self._env_requests: dict[float, coal.CollisionRequest] = {}
        self._env_result = coal.CollisionResult()
        # Per environment and margin: the moving geometry and the octree in one pinocchio
        # GeometryModel, so a clearance check is one C++ call (4x faster than a coal call per link).
        self._env_models: weakref.WeakKeyDictionary[Environment, dict[float, _EnvironmentModel]] = \
            weakref.WeakKeyDictionary()

    @classmethod
    def default(cls, T_world_base: np.ndarray | None = None) -> Robot:
        """KUKA KR16-2 (rtb-data) with the venturi nozzle on its flange `tool0`."""
        return cls(kr16_urdf_path(), NOZZLE_TCP, mount_nozzle_on="tool0",
                   T_world_base=T_world_base, home=np.array(KR16_HOME))

    def __reduce__(self):
        """Pickled as its description and base pose: another process builds its own models (the
        excluded pairs come from this process's cache, so they are not sampled again)."""
        return _rebuilt, (self._args, self.T_world_base, dict(_PAIR_CACHE))

    @property
    def T_base_world(self) -> np.ndarray:
        return _inv_T(self.T_world_base)

    # ---- kinematics -----------------------------------------------------------------
    def fk(self, q: np.ndarray) -> np.ndarray:
        """T_world_tool (4, 4) of joint angles q (6,) rad."""
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=np.float64))
        M = pin.updateFramePlacement(self.model, self.data, self.tool_frame_id)
        return self.T_world_base @ M.homogeneous

    def fk_many(self, Q: np.ndarray) -> np.ndarray:
        """T_world_tool (m, 4, 4) for joint angles Q (m, 6) rad; NaN rows give NaN poses."""
        Q = np.asarray(Q, dtype=np.float64).reshape(-1, 6)
        out = np.full((len(Q), 4, 4), np.nan)
        for i, q in enumerate(Q):
            if np.all(np.isfinite(q)):
                out[i] = self.fk(q)
        return out

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        q = np.asarray(q, dtype=np.float64)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    def into_limits(self, q: np.ndarray) -> np.ndarray | None:
        """q shifted by whole turns per joint to lie within the limits, or None if impossible.

        Picks, per joint, the shift closest to the input, so continuity is kept.
        """
        q = np.asarray(q, dtype=np.float64).copy()
        for j in range(6):
            if self.lower[j] <= q[j] <= self.upper[j]:
                continue
            k_lo = math.ceil((self.lower[j] - q[j]) / (2 * math.pi))
            k_hi = math.floor((self.upper[j] - q[j]) / (2 * math.pi))
            if k_lo > k_hi:
                return None
            k = k_lo if abs(k_lo) <= abs(k_hi) else k_hi
            q[j] += 2 * math.pi * k
        return q

    # ---- collision ------------------------------------------------------------------
    def self_collision(self, q: np.ndarray) -> bool:
        """Whether any non-excluded pair of the arm and nozzle geometry touches at q."""
        return bool(pin.computeCollisions(self.model, self.data, self.geom_model, self.geom_data,
                                          np.asarray(q, dtype=np.float64), True))

    def geometry_placements(self, q: np.ndarray) -> list[np.ndarray]:
        """World placement (4, 4) of each collision geometry object at q."""
        pin.updateGeometryPlacements(self.model, self.data, self.geom_model, self.geom_data,
                                     np.asarray(q, dtype=np.float64))
        return [self.T_world_base @ M.homogeneous for M in self.geom_data.oMg]

    def environment_collision(self, q: np.ndarray, env: Environment, margin: float) -> bool:
        """Whether a moving link or the nozzle comes closer than `margin` (m) to `env`."""
        if env.empty:
            return False
        models = self._env_models.setdefault(env, {})
        em = models.get(margin)
        if em is None:
            em = models[margin] = _EnvironmentModel(self, env, margin)
        return em.collides(self, np.asarray(q, dtype=np.float64))

    def base_collision(self, env: Environment, margin: float = 0.0) -> bool:
        """Whether the fixed base (geometry on no joint) comes closer than `margin` (m) to `env`:
        a base standing inside the scanned structure."""
        fixed = [i for i, g in enumerate(self.geom_model.geometryObjects) if g.parentJoint == 0]
        return self._collides(self.home, env, margin, fixed)

    def _collides(self, q: np.ndarray, env: Environment, margin: float, geoms) -> bool:
        if env.empty:
            return False
        req = self._env_requests.get(margin)
        if req is None:
            req = coal.CollisionRequest()
            req.security_margin = float(margin)
            req.num_max_contacts = 1
            self._env_requests[margin] = req
        pin.updateGeometryPlacements(self.model, self.data, self.geom_model, self.geom_data,
                                     np.asarray(q, dtype=np.float64))
        R_wb, t_wb = self.T_world_base[:3, :3], self.T_world_base[:3, 3]
        res = self._env_result
        objs = self.geom_model.geometryObjects
        for i in geoms:
            M = self.geom_data.oMg[i]
            T = coal.Transform3s(R_wb @ M.rotation, R_wb @ M.translation + t_wb)
            res.clear()
            if coal.collide(objs[i].geometry, T, env.octree, env.identity, req, res):
                return True
        return False


def _rebuilt(args: tuple, T_world_base: np.ndarray, pair_cache: dict[str, tuple[tuple[str, str], ...]]) -> Robot:
    path, tool_frame, mount, home, joint_limits = args
    for key, pairs in pair_cache.items():
        _PAIR_CACHE.setdefault(key, pairs)
    return Robot(path, tool_frame, mount_nozzle_on=mount, T_world_base=T_world_base, home=home,
                 joint_limits=joint_limits)


class _EnvironmentModel:
    """The robot's moving geometry (nozzle and wrist first: they fail most often) paired with the
    environment octree, which sits at T_base_world on the universe joint."""

    def __init__(self, robot: Robot, env: Environment, margin: float) -> None:
        gm = pin.GeometryModel()
        for i in reversed(robot.moving_geoms):
            gm.addGeometryObject(pin.GeometryObject(robot.geom_model.geometryObjects[i]))
        self.octree_id = gm.addGeometryObject(
            pin.GeometryObject("environment", 0, 0, pin.SE3(robot.T_base_world), env.octree))
        for i in range(self.octree_id):
            gm.addCollisionPair(pin.CollisionPair(i, self.octree_id))
        self.geom_model, self.geom_data = gm, pin.GeometryData(gm)
        for request in self.geom_data.collisionRequests:
            request.security_margin = float(margin)
        self.T_world_base = robot.T_world_base.copy()

    def collides(self, robot: Robot, q: np.ndarray) -> bool:
        if not np.array_equal(robot.T_world_base, self.T_world_base):  # the robot was moved
            self.geom_model.geometryObjects[self.octree_id].placement = pin.SE3(robot.T_base_world)
            self.T_world_base = robot.T_world_base.copy()
        return bool(pin.computeCollisions(robot.model, robot.data, self.geom_model, self.geom_data, q, True))


def _excluded_pairs(model: pin.Model, geom: pin.GeometryModel, home: np.ndarray,
                    lower: np.ndarray, upper: np.ndarray, n_samples: int = 1000,
                    always: float = 0.95) -> tuple[tuple[str, str], ...]:
    """Geometry pairs an SRDF would disable: Adjacent, Default (touching at home), Always.

    Adjacent: on the same joint or on parent and child joints. Always: touching in at
    least `always` of `n_samples` uniform joint samples (fixed seed, so deterministic).
    'Never' pairs are kept checked: sampling cannot prove a pair never touches.
    """
    objs = geom.geometryObjects
    n = len(objs)
    pairs = [(a, b) for a in range(n) for b in range(a + 1, n)]
    excluded: set[tuple[int, int]] = set()
    for a, b in pairs:
        ja, jb = objs[a].parentJoint, objs[b].parentJoint
        if ja == jb or model.parents[ja] == jb or model.parents[jb] == ja:
            excluded.add((a, b))
    g = pin.GeometryModel()
    for o in objs:
        g.addGeometryObject(o)
    for a, b in pairs:
        if (a, b) not in excluded:
            g.addCollisionPair(pin.CollisionPair(a, b))
    gd = pin.GeometryData(g)
    data = model.createData()

    def colliding(q: np.ndarray) -> set[tuple[int, int]]:
        pin.computeCollisions(model, data, g, gd, q, False)
        out = set()
        for k, cp in enumerate(g.collisionPairs):
            if gd.collisionResults[k].isCollision():
                out.add((cp.first, cp.second))
        return out

    excluded |= colliding(home)
    rng = np.random.default_rng(0)
    lo = np.maximum(lower, -math.pi)
    up = np.minimum(upper, math.pi)
    counts: dict[tuple[int, int], int] = {}
    for q in rng.uniform(lo, up, size=(n_samples, 6)):
        for p in colliding(q):
            counts[p] = counts.get(p, 0) + 1
    excluded |= {p for p, c in counts.items() if c >= always * n_samples}
    return tuple(sorted((objs[a].name, objs[b].name) for a, b in excluded))


def _check_T(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise RobotError(f"T_world_base must be a finite (4, 4) matrix, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise RobotError("T_world_base's rotation block is not a rotation matrix")
    if not np.allclose(T[3], (0, 0, 0, 1)):
        raise RobotError("T_world_base's last row must be 0 0 0 1")
    return T.copy()


def _inv_T(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out
