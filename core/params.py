"""Segmentation parameters: the paper's Table 1, in SI units.

Table 1 gives millimetres and degrees; everything here is metres and radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sldseg.core.errors import SldsegError

#: Table 1's joint thresholds in degrees, joints 1 to 6.
TABLE1_TAU_Q_DEG: tuple[float, ...] = (9.0, 10.0, 13.0, 20.0, 20.0, 120.0)


#: The four connectivity graphs of section 3.1, in the paper's order.
GRAPH_NAMES: tuple[str, ...] = ("theta", "d", "p", "q")


class ParamsError(SldsegError):
    """A parameter value that makes no sense (negative radius, wrong length, ...)."""


#: Least SLD radius μ (m): a millimetre disc holds no blast spot, and a finer μ makes voxel grids
#: no memory holds (1e-9 m tried 16.5 GiB).
MIN_RADIUS = 1e-3
#: Range of the target dose, as multiples of the nominal 1 / (2μ v).
MIN_DOSE, MAX_DOSE = 0.25, 4.0
#: Most seed attempts per voxel (the paper's method needs a few; 10**6 tried 9.9 GiB).
MAX_SEED_ATTEMPTS = 1000


@dataclass(frozen=True)
class Params:
    """Parameters of SLD generation and map segmentation.

    Defaults are the paper's Table 1. Angles are radians, lengths metres.
    """

    radius: float = 0.040
    """μ, the SLD radius (m). Also the search radius of a point group."""
    n_min: int = 8
    """Fewest points a point group needs to become an SLD."""
    tau_theta: float = math.radians(5.0)
    """τθ, largest angle between the normals of connected SLDs (rad)."""
    tau_d: float = 0.200
    """τd, largest distance between the centres of connected SLDs (m)."""
    tau_p: float = 0.050
    """τp, largest mean centre-to-plane distance of connected SLDs (m), equation 16."""
    tau_q: tuple[float, ...] = tuple(math.radians(d) for d in TABLE1_TAU_Q_DEG)
    """τq, largest per-joint angle difference of connected SLDs (rad), joints 1 to 6."""
    combine: tuple[str, ...] = ("d", "p", "q")
    """Graphs intersected into the combined graph B of equation 20, from "theta", "d", "p",
    "q". The paper's equation prints d, p and q. "d" is always included: edges exist only
    between SLDs within τd, which is what keeps the graphs sparse."""
    separate_across_surfaces: bool = True
    """Also cut every edge of B across which another scanned surface stands: the rule the
    paper's experiment 3 asks for (a segment spanning both sides of the girder's vertical
    ribs). A pair is cut when cloud points in front of both SLDs' planes lie in the sheet its
    stream sweeps from one pose to the other, lifted off the surface
    (`sldseg.core.segments.barriers`, geometry in ``BarrierParams``). Needs the cloud and the
    poses, so it applies where the pair criteria carry the test (the pipeline's do); computed
    once per pose set, so switching it or moving a τ is a mask."""
    min_planarity: float = 4.0
    """Smallest ratio λ_mid / λ_min of a point group's covariance eigenvalues for the
    group to count as planar (section 2.2); λ_max / λ_min is then larger still. A group
    centred on a 90° edge has a ratio of about 3.6, so 4 rejects it; real scans of thin
    steel plates need a value this low to keep their coverage."""
    plane_tolerance: float | None = None
    """Largest distance (m) from an SLD's plane at which a point is registered to it;
    None means μ, as the paper states."""
    seed_attempts: int = 3
    """Seed points tried in one voxel before it is left without an SLD."""
    seed: int = 0
    """Seed of the random choice of seed points: same input and seed give the same SLDs."""
    dose: float = 1.0
    """Target blast dose, as a multiple of the nominal 1 / (2μ v) (the mean dose of rows 2μ apart at
    the spot speed v): the coverage judges every plan against it and the pass plan's speeds follow it."""

    # Derived, not set by callers.
    voxel_size: float = field(init=False)
    """Voxel edge (m): μ / √3, the largest voxel the paper's rule μ ≥ √3 × voxel allows."""

    def __post_init__(self) -> None:
        check_positive("radius", self.radius)
        if self.radius < MIN_RADIUS:  # a voxel grid of so fine a μ is memory no cloud is worth
            raise ParamsError(f"radius (μ) must be at least {MIN_RADIUS * 1000:g} mm, got {self.radius!r} m")
        if not isinstance(self.n_min, (int, np.integer)) or self.n_min < 3:
            raise ParamsError(f"n_min must be an integer of at least 3 (PCA needs 3 points), got {self.n_min!r}")
        check_positive("tau_theta", self.tau_theta)
        if self.tau_theta > math.pi:
            raise ParamsError(f"tau_theta is an angle in radians up to pi, got {self.tau_theta!r}")
        check_positive("tau_d", self.tau_d)
        check_positive("tau_p", self.tau_p)
        tau_q = tuple(float(t) for t in np.asarray(self.tau_q, dtype=float).ravel())
        if len(tau_q) != 6:
            raise ParamsError(f"tau_q needs one threshold per joint (6), got {len(tau_q)}: {self.tau_q!r}")
        for k, t in enumerate(tau_q, start=1):
            check_positive(f"tau_q[joint {k}]", t)
        object.__setattr__(self, "tau_q", tau_q)
        combine = (self.combine,) if isinstance(self.combine, str) else tuple(self.combine)
        unknown = [c for c in combine if c not in GRAPH_NAMES]
        if unknown:
            raise ParamsError(f"combine names graphs from {GRAPH_NAMES}, got unknown {unknown}")
        if "d" not in combine:
            raise ParamsError("combine must include the centre-distance graph 'd' "
                              f"(edges exist only within tau_d), got {combine}")
        object.__setattr__(self, "combine", tuple(c for c in GRAPH_NAMES if c in combine))
        if not isinstance(self.separate_across_surfaces, (bool, np.bool_)):
            raise ParamsError(f"separate_across_surfaces must be True or False, got {self.separate_across_surfaces!r}")
        object.__setattr__(self, "separate_across_surfaces", bool(self.separate_across_surfaces))
        check_positive("min_planarity", self.min_planarity)
        if self.min_planarity < 1.0:
            raise ParamsError("min_planarity is a ratio λ_mid/λ_min and must be at least 1, "
                              f"got {self.min_planarity!r}")
        if self.plane_tolerance is not None:
            check_positive("plane_tolerance", self.plane_tolerance)
        if not isinstance(self.seed_attempts, (int, np.integer)) or not 1 <= self.seed_attempts <= MAX_SEED_ATTEMPTS:
            raise ParamsError(f"seed_attempts must be an integer from 1 to {MAX_SEED_ATTEMPTS} (one random number "
                              f"per voxel and attempt), got {self.seed_attempts!r}")
        if not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ParamsError(f"seed must be a non-negative integer, got {self.seed!r}")
        check_positive("dose", self.dose)
        if not MIN_DOSE <= self.dose <= MAX_DOSE:
            raise ParamsError(f"dose is a multiple of the nominal target, from {MIN_DOSE} to {MAX_DOSE}, "
                              f"got {self.dose!r}")
        object.__setattr__(self, "voxel_size", self.radius / math.sqrt(3.0))

    @property
    def registration_tolerance(self) -> float:
        """Distance from the plane (m) within which points register to an SLD."""
        return self.radius if self.plane_tolerance is None else self.plane_tolerance

    @property
    def tau_q_deg(self) -> tuple[float, ...]:
        """τq in degrees, for display."""
        return tuple(math.degrees(t) for t in self.tau_q)


def check_positive(name: str, value: object, error: type[ValueError] = ParamsError) -> None:
    """Raise ``error`` naming ``name`` unless ``value`` is a positive finite number."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise error(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise error(f"{name} must be a positive finite number, got {value!r}")
