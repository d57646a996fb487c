"""What pose selection takes and gives: its parameters, the status of each SLD, the poses."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from sldseg.core.errors import SldsegError
from sldseg.core.params import TABLE1_TAU_Q_DEG
from sldseg.core.robot.ik import IKParams


class PoseError(SldsegError):
    """Inputs to pose selection that cannot be used (shapes, NaN, bad parameters)."""


class Status(IntEnum):
    """Why an SLD has, or has no, pose. Failures report the furthest stage any aim reached."""

    OK = 0
    OUT_OF_REACH = 1
    JOINT_LIMITS = 2
    SELF_COLLISION = 3
    ENVIRONMENT_COLLISION = 4
    STREAM_BLOCKED = 5


STATUS_NAMES: tuple[str, ...] = tuple(s.name.lower() for s in Status)
# Depth of each failure in the check pipeline: a deeper failure is the more telling one.
DEPTH = {Status.OUT_OF_REACH: 1, Status.STREAM_BLOCKED: 2, Status.JOINT_LIMITS: 3,
          Status.SELF_COLLISION: 4, Status.ENVIRONMENT_COLLISION: 5}


@dataclass(frozen=True)
class SolverParams:
    """How hard and in what order the pose search looks."""

    k: int = 1
    """Distinct valid solutions kept per SLD (for later optimisation)."""
    neighbour_seeding: bool = True
    """Seed each SLD from its nearest solved neighbour before the fixed seeds."""
    seed_radius: float = 0.12
    """SLDs closer than this (m) count as neighbours for seeding and solve order."""
    n_fixed_seeds: int = 6
    """Fixed seeds: home plus n - 1 deterministic samples within the joint limits."""
    tilts: tuple[float, ...] = (0.0, 0.5, 0.9)
    """Stream tilts tried, as fractions of TaskParams.max_angle."""
    n_azimuths: int = 6
    """Directions of each non-zero tilt about the SLD normal."""
    max_attempts: int = 40
    """IK solves per SLD before giving up."""
    propagate_aim: bool = True
    """Try first the seeding neighbour's stream, turned into this SLD's cone, from its pose."""
    aim_relax: float = 0.2
    """Fraction of its angle off straight-on that a propagated stream loses per SLD."""
    aim_radius: float = 0.3
    """Normals are averaged over this radius (m) for each SLD's preferred stream, tried first
    (0: not at all). On the corrugated scene 0.3 m cuts the baseline's joint moves over 1 rad
    by a third; at a 90° edge both faces' streams lean 30° towards each other."""
    max_propagations: int = 3
    """Propagated aims (from different solved neighbours) tried per SLD before the full search."""
    smoothing_sweeps: int = 2
    """Sweeps of iterated conditional modes that re-pick poses jumping from their neighbours'."""
    smoothing_propagations: int = 0
    """Poses aimed like disagreeing neighbours added to the candidates per visit (IK each)."""
    patch_passes: int = 3
    """Passes moving whole patches of one wrist class to their wrist equivalent or by whole turns of
    joint 4 or 1 (`consistency.smooth_patches`), before the per-SLD sweeps."""
    jump: float = 1.0
    """A joint move (rad) to a neighbour's pose above which a pose is reconsidered."""
    field_sweeps: int = 8
    """Sweeps of `pose_field.pose_field` after the search (0: none), re-posing each SLD towards its
    same-face neighbours' poses."""
    field_weights: tuple[float, ...] = tuple(math.radians(d) for d in TABLE1_TAU_Q_DEG)
    """Joint differences (rad) the pose field keeps same-face neighbours within: Table 1's τq,
    fixed here so that moving the τq sliders does not re-pose."""
    field_radius: float = 0.10
    """Same-face neighbours for the pose field lie within this (m): 2.5 Table 1 μ ..."""
    field_angle: float = math.radians(30.0)
    """... with normals within this (rad): one surface, curved or noisy (at 10° a real scan's panel
    falls apart into pieces the field keeps apart: its baseline then halted 88 times against 50). Across
    a fold, to normals within `field_fold_angle`, the field keeps neighbours within 1 rad (no
    configuration change) instead."""
    field_fold_angle: float = math.radians(100.0)
    """Normals further apart than this (rad) are the two faces of a plate, not a fold: no neighbours."""
    distinct_tolerance: float = 0.3
    """Two solutions are distinct when some joint differs by more than this (rad)."""
    octree_resolution: float = 0.02
    """Leaf edge (m) of the environment octree."""
    region_slds: int = 5000
    """Components of the seeding graph with more SLDs than this are cut into parts of at most this
    many, solved apart (in parallel with workers > 1) and stitched by smoothing across the cuts. The
    bundled scenes stay whole (at most 1,835 SLDs at the default mu). On the 455k-point sheet of
    bench_poses at mu 20 mm (21,555 SLDs), 5,000 against 2,000: 7.9 s against 9.3 s in one process,
    4.6 s against 6.0 s with 2 workers, 7 % fewer joint jumps between neighbours."""
    ik: IKParams = field(default_factory=lambda: IKParams(max_iterations=30))

    def __post_init__(self) -> None:
        if not isinstance(self.k, (int, np.integer)) or self.k < 1:
            raise PoseError(f"k must be a positive integer, got {self.k!r}")
        if not self.seed_radius > 0:
            raise PoseError(f"seed_radius must be positive, got {self.seed_radius!r}")
        if not isinstance(self.region_slds, (int, np.integer)) or self.region_slds < 1:
            raise PoseError(f"region_slds must be a positive integer, got {self.region_slds!r}")
        if self.n_fixed_seeds < 1 or self.max_attempts < 1 or self.n_azimuths < 1:
            raise PoseError("n_fixed_seeds, max_attempts and n_azimuths must be at least 1")
        if any(not (0.0 <= t <= 1.0) for t in self.tilts) or not self.tilts:
            raise PoseError(f"tilts are fractions of max_angle in [0, 1], got {self.tilts!r}")
        if not isinstance(self.field_sweeps, (int, np.integer)) or self.field_sweeps < 0:
            raise PoseError(f"field_sweeps must be a non-negative integer, got {self.field_sweeps!r}")
        if len(self.field_weights) != 6 or not all(w > 0 for w in self.field_weights):
            raise PoseError(f"field_weights needs 6 positive joint differences (rad), got {self.field_weights!r}")
        if not self.field_radius > 0 or not 0 < self.field_angle <= self.field_fold_angle <= math.pi:
            raise PoseError("the pose field needs field_radius > 0 and 0 < field_angle <= field_fold_angle <= pi, "
                            f"got {self.field_radius!r}, {self.field_angle!r}, {self.field_fold_angle!r}")


@dataclass(frozen=True)
class Poses:
    """Result of pose selection for m SLDs.

    q: (m, 6) rad, NaN rows where no pose exists. status: (m,) int8 `Status` codes.
    solutions: (m, k, 6) rad, up to k distinct valid poses each (NaN-padded), q = solutions[:, 0].
    standoff: (m,) m and angle: (m,) rad of q's stream (NaN where none). order: (m,) the
    order the SLDs were solved in.
    """

    q: np.ndarray
    status: np.ndarray
    solutions: np.ndarray
    standoff: np.ndarray
    angle: np.ndarray
    order: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return self.status == Status.OK

    def take(self, ids: np.ndarray) -> Poses:
        """The poses of SLDs ids (k,), in that order; `order` keeps their relative solve order."""
        ids = np.asarray(ids, dtype=np.int64)
        rank = np.empty(len(self.order), dtype=np.int64)
        rank[self.order] = np.arange(len(self.order))
        return Poses(self.q[ids], self.status[ids], self.solutions[ids], self.standoff[ids], self.angle[ids],
                     np.argsort(rank[ids], kind="stable"))

    def counts(self) -> dict[str, int]:
        """Number of SLDs per status name."""
        return {name: int(np.sum(self.status == code)) for code, name in enumerate(STATUS_NAMES)}


@dataclass(frozen=True)
class Discs:
    """The least `select_poses` takes: centres (m, 3) m and unit normals (m, 3) of SLDs."""

    centres: np.ndarray
    normals: np.ndarray
