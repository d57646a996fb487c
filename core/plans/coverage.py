"""Blast coverage of a time-parametrised plan: the abrasive dose every cloud point receives.

The paper measures a plan by its spot travel and joint movement and leaves "the improvements in
effective blast coverage" to future work (section 5); this module measures that coverage. It
replays the plan's waypoints (``waypoints.Waypoints``, the times the cost model gave them) as a
moving blast spot and integrates the spot's footprint over time at every point of the cloud.

Spot path. During a run the spot moves in straight lines at constant speed between consecutive
waypoint centres, each step taking ``t_s[k] - t_s[k-1]`` (the cost model's step time, so a step a
joint limit slows down deposits more). At each run's first waypoint the planner charges 2μ of
travel for the first disc (``cost.Rates.first_disc_s`` = 2μ / spot speed, inside the halt step
that precedes the run): it is modelled as a straight sweep of length 2μ centred on that disc's
centre, in the disc's plane, towards the run's next waypoint (a fixed in-plane direction for a
one-waypoint run), lasting ``first_disc_s``; the run's first step then starts from the centre, as
the planner's distances do. Linking steps (stream off) deposit nothing.

Spot model. The footprint integrates to 1 over the plane (1/m²), so the dose, time × footprint,
is exposure time per area (s/m²):

- ``"gaussian"`` (default): exp(-ρ²/2σ²) / (2πσ²) at distance ρ from the spot's centre, with
  σ = μ unless set. Why σ = μ: rows 2μ apart at the spot speed then give a dose that is uniform
  within ±1.44 % (Poisson summation: the ripple is 2·exp(-2π²σ²/(2μ)²) of the mean), so the
  planner's nominal raster is the reference the target below comes from;
- ``"disc"``: 1 / (πμ²) within μ of the spot's centre, 0 outside.

Distances are 3-D, so on a curved or folded surface the footprint is the planar one evaluated at
the chord distance (it spreads onto a neighbouring face across an edge, which is what overspray
measures).

Target dose: the mean dose of the planner's nominal raster, rows 2μ apart at the plan's spot
speed v, which is 1 / (2μ v) (s/m²) for any footprint that integrates to 1. A maintained point is
under-blasted below (1 - ``under_tolerance``) × target, over-blasted above ``over_factor`` ×
target (default 2), and on target in between.

Dose at a point p from one straight piece a → b (length L, duration T, speed u = L / T), with s
the distance along the piece of p's foot and r its distance from the piece's line, 3-D distances:

- Gaussian: exp(-r²/2σ²) / (2√(2π) σ u) · [erf((L - s)/(√2 σ)) + erf(s/(√2 σ))]
  (T · exp(-d²/2σ²) / (2πσ²) for a piece of no length, d the distance to it);
- disc: the time the spot's centre spends within μ of p, the chord of the piece through the ball
  of radius μ about p, divided by πμ² (T · [d ≤ μ] / πμ² for a piece of no length);

both over the part [l0, l1] of the piece the point faces (below): the Gaussian's bracket is
then erf((l1 - s)/(√2 σ)) - erf((l0 - s)/(√2 σ)).

Only points facing the nozzle receive dose: the point's normal n (the cloud's; where it has
none, its SLD's; for points of no SLD, the nearest SLD's) must have a positive dot product with
the direction from the point to the nozzle. The nozzle sits ``standoff`` (the task's nominal
0.2 m) along the waypoint normal from the spot and moves in a straight line between two
waypoints' nozzle positions (the TCP's linear move), so n · (nozzle - p) is linear along a
piece and the point faces the nozzle over one interval of it, found in closed form; the line
integral is taken over that interval only. So the far side of a rib or a plate gets nothing,
and a face seen edge-on gets exactly the part of a pass that sees it. Occlusion by other
surfaces is not modelled.

Evaluation: the points are sorted into voxels of edge 2σ (``voxels.build_voxel_grid``) and a
compiled (numba) loop visits, for each piece, the voxels of its bounding box grown by the reach
(4σ, or μ for the disc) and integrates the points within the reach of the piece: the ball query
per piece, without materialising the point-piece pairs. (A scipy ``cKDTree`` ball query per
piece does the same search, but for the 28 million pairs of a 455,000-point, 5,000-waypoint plan
handing its index lists to numpy alone took 3.5 s, and numpy's arithmetic on them 14 s; this loop
takes about a second of CPU: ``bench/bench_coverage.py``.) erf comes from a table (error below
1.3·10⁻⁷). Points beyond 4σ of a piece get nothing from it: at most exp(-8) ≈ 3·10⁻⁴ of the peak
footprint is cut off.

Shares are by surface area, not by point count (``CoverageParams.weighting``): scans are not
uniform (overlapping scan passes, oblique returns, a mesh's vertices), so each point stands for
the area πR² / c around it, c the number of points within R = μ/2 of it (itself included): an
unbiased estimate of 1 / density on a uniformly sampled surface once a disc of radius R holds
several points. At the border of the cloud it overestimates by up to 2 × (half the disc is
empty), in a band R wide; 3-D distances on a noisy scan undercount a little (about 2 % for 2 mm
noise at μ = 40 mm). ``weighting="count"`` gives shares by point count instead.

Overspray: while each segment's waypoints are blasted, the dose that lands on points not
registered to that segment's SLDs (points of other segments' SLDs, of isolated or unposed SLDs,
or of no SLD), as a share of the dose that segment's waypoints deposit on the cloud (both
weighted by area); an isolated SLD's target is the SLD itself. Each piece counts for the
waypoint it leads to; a step between waypoints of two targets is split at its middle, half to
each, and a first-disc sweep counts for its disc.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numba
import numpy as np
from scipy.spatial import cKDTree
from scipy.special import erf

from sldseg.core.clouds.voxels import VoxelGridError, block_voxels, build_voxel_grid
from sldseg.core.errors import SldsegError
from sldseg.core.plans.cost import Rates
from sldseg.core.plans.waypoints import Waypoints
from sldseg.core.segments.clustering import ISOLATED

SPOTS = ("gaussian", "disc")
WEIGHTINGS = ("area", "count")
#: Gaussian footprints are evaluated out to this many σ from each piece.
CUTOFF_SIGMAS = 4.0
#: Points within this × μ of a point measure the area it stands for (``point_areas``).
AREA_RADIUS_PER_MU = 0.5
#: Edge of the voxels the points are sorted into for the dose, as a fraction of the reach.
CELL_PER_REACH = 0.5
#: Times may disagree with the rates by this much (s): plan files round nothing, CSVs to 1 µs.
TIME_TOLERANCE = 2e-6
#: Pieces of the spot's path integrated between two progress reports.
PIECES_PER_REPORT = 256


class CoverageError(SldsegError):
    """Inputs the coverage model cannot use (shapes, parameters, times that do not fit the rates)."""


@dataclass(frozen=True)
class CoverageParams:
    """The spot model and the thresholds coverage is judged by (SI units)."""

    spot: str = "gaussian"
    """Footprint of the blast spot: ``"gaussian"`` (σ below) or ``"disc"`` (uniform, radius μ)."""
    sigma: float | None = None
    """σ of the Gaussian spot (m); None: μ, for which the planner's raster of rows 2μ apart is
    uniform within ±1.5 % (module docstring)."""
    under_tolerance: float = 0.1
    """A point is under-blasted below (1 - this) × the target dose."""
    over_factor: float = 2.0
    """A point is over-blasted above this × the target dose."""
    standoff: float = 0.20
    """Nozzle distance from the spot along the waypoint normal (m), for the facing test: the
    task's nominal stand-off."""
    weighting: str = "area"
    """What the shares are shares of: ``"area"`` (each point's estimated surface area) or
    ``"count"`` (points)."""

    def __post_init__(self) -> None:
        if self.spot not in SPOTS:
            raise CoverageError(f"spot must be one of {SPOTS}, got {self.spot!r}")
        if self.weighting not in WEIGHTINGS:
            raise CoverageError(f"weighting must be one of {WEIGHTINGS}, got {self.weighting!r}")
        if self.sigma is not None and not _positive(self.sigma):
            raise CoverageError(f"sigma must be None or a positive number of metres, got {self.sigma!r}")
        if not (_finite(self.under_tolerance) and 0.0 <= self.under_tolerance < 1.0):
            raise CoverageError(f"under_tolerance must be in [0, 1), got {self.under_tolerance!r}")
        if not (_finite(self.over_factor) and self.over_factor > 1.0):
            raise CoverageError(f"over_factor must be a number above 1, got {self.over_factor!r}")
        if not _positive(self.standoff):
            raise CoverageError(f"standoff must be a positive number of metres, got {self.standoff!r}")

    def sigma_for(self, radius: float) -> float:
        """σ of the Gaussian spot for SLDs of radius μ (m)."""
        return float(radius if self.sigma is None else self.sigma)


def target_dose(radius: float, spot_speed: float) -> float:
    """The target dose (s/m²): the mean dose 1 / (2μ v) of the planner's nominal raster, rows
    2μ apart at the spot speed v (m/s), for SLDs of radius μ (m)."""
    if not (_positive(radius) and _positive(spot_speed)):
        raise CoverageError(f"radius and spot_speed must be positive, got {radius!r} and {spot_speed!r}")
    return 1.0 / (2.0 * radius * spot_speed)


@dataclass(frozen=True)
class SpotPath:
    """The blast spot's stream-on motion as p straight pieces at constant speed."""

    start: np.ndarray
    """(p, 3) where each piece starts (m)."""
    end: np.ndarray
    """(p, 3) where it ends (m)."""
    duration: np.ndarray
    """(p,) how long it takes (s)."""
    normal_start: np.ndarray
    """(p, 3) waypoint normal at its start: the nozzle is at start + standoff × this, and moves
    in a straight line to end + standoff × ``normal_end`` (unit, except at the middle of a
    split step, where it is the mean of the step's two normals)."""
    normal_end: np.ndarray
    """(p, 3) at its end."""
    waypoint: np.ndarray
    """(p,) the waypoint whose blasting each piece counts for."""
    first_disc: np.ndarray
    """(p,) bool: a run's first-disc sweep."""

    def __len__(self) -> int:
        return len(self.duration)

    @property
    def blasting_s(self) -> float:
        """Stream-on time of the whole path (s)."""
        return float(self.duration.sum())


def spot_path(waypoints: Waypoints, radius: float, first_disc_s: float,
              owner: np.ndarray | None = None) -> SpotPath:
    """The spot's path over ``waypoints``: per run a first-disc sweep of 2μ (``radius`` μ, m)
    lasting ``first_disc_s`` (s, the plan's ``Rates.first_disc_s``), then one piece per step.

    ``owner`` (n_waypoints,) int: what each waypoint blasts (a segment, say); a step between
    waypoints of different owners is split at its middle so each half counts for its own end.
    Raises CoverageError when the plan's times leave a run's first disc less than
    ``first_disc_s`` (rates that are not the plan's) or run backwards.
    """
    w = waypoints
    n = len(w)
    if not (_positive(radius) and _positive(first_disc_s)):
        raise CoverageError(f"radius and first_disc_s must be positive, got {radius!r} and {first_disc_s!r}")
    centres = _array(w.centres, (n, 3), "waypoint centres")
    normals = _unit(_array(w.normals, (n, 3), "waypoint normals"), "waypoint normals")
    t = _array(w.t_s, (n,), "waypoint times")
    on = np.asarray(w.stream_on, dtype=bool).reshape(-1)
    if on.shape != (n,):
        raise CoverageError(f"stream_on must have one entry per waypoint ({n}), got shape {on.shape}")
    if n == 0:
        empty3 = np.zeros((0, 3))
        return SpotPath(empty3, empty3, np.zeros(0), empty3, empty3, np.zeros(0, np.int64), np.zeros(0, bool))
    if on[0]:
        raise CoverageError("stream_on[0] must be False: the first waypoint starts a run")
    first = np.flatnonzero(~on)
    before = np.where(first > 0, t[np.maximum(first - 1, 0)], 0.0)
    short = np.flatnonzero(t[first] - before < first_disc_s - TIME_TOLERANCE)
    if len(short):
        k = int(first[short[0]])
        gap = t[k] - before[short[0]]
        raise CoverageError(f"waypoint {k} starts a run {gap:.6g} s after the one before, less than the first-disc "
                            f"pass of {first_disc_s:.6g} s: are the rates the plan's?")
    steps = np.flatnonzero(on)
    dt = t[steps] - t[steps - 1]
    if np.any(dt < -TIME_TOLERANCE):
        k = int(steps[np.argmax(dt < -TIME_TOLERANCE)])
        raise CoverageError(f"waypoint {k} is finished before waypoint {k - 1}: the times run backwards")

    # First-disc sweeps: 2μ through the disc's centre, in its plane, towards the run's next waypoint.
    nxt = np.minimum(first + 1, n - 1)
    towards = centres[nxt] - centres[first]
    towards[~on[nxt] | (nxt == first)] = 0.0  # one-waypoint runs
    nf = normals[first]
    towards -= nf * np.einsum("ij,ij->i", towards, nf)[:, None]
    length = np.linalg.norm(towards, axis=1)
    fallback = length < 1e-9 * radius
    towards[fallback] = _any_perpendicular(nf[fallback])
    towards /= np.linalg.norm(towards, axis=1, keepdims=True)
    sweep = (centres[first] - radius * towards, centres[first] + radius * towards,
             np.full(len(first), float(first_disc_s)), nf, nf, first, np.ones(len(first), bool))

    a, b = steps - 1, steps
    step_dt = np.maximum(dt, 0.0)
    split = np.zeros(len(steps), dtype=bool)
    if owner is not None:
        owner = np.asarray(owner).reshape(-1)
        if owner.shape != (n,):
            raise CoverageError(f"owner must have one entry per waypoint ({n}), got shape {owner.shape}")
        split = owner[a] != owner[b]
    whole = ~split
    parts = [sweep,
             (centres[a[whole]], centres[b[whole]], step_dt[whole], normals[a[whole]], normals[b[whole]], b[whole],
              np.zeros(int(whole.sum()), bool))]
    if split.any():
        sa, sb = a[split], b[split]
        mid = 0.5 * (centres[sa] + centres[sb])
        mid_normal = 0.5 * (normals[sa] + normals[sb])  # keeps the nozzle on its straight line
        half = 0.5 * step_dt[split]
        no = np.zeros(len(sa), bool)
        parts += [(centres[sa], mid, half, normals[sa], mid_normal, sa, no),
                  (mid, centres[sb], half, mid_normal, normals[sb], sb, no)]
    cols = [np.concatenate([p[k] for p in parts]) for k in range(7)]
    order = np.argsort(cols[5], kind="stable")  # by waypoint: execution order, sweep first
    return SpotPath(*(c[order] for c in cols))


def blast_dose(points: np.ndarray, waypoints: Waypoints, radius: float, first_disc_s: float,
               normals: np.ndarray | None = None, params: CoverageParams | None = None) -> np.ndarray:
    """(n,) dose (s/m²) at each point (n, 3) m of the plan ``waypoints`` (see the module
    docstring); ``normals`` (n, 3) for the facing test (None or zero rows: every point faces)."""
    params = params or CoverageParams()
    pts = _array(points, (-1, 3), "points")
    path = spot_path(waypoints, radius, first_disc_s)
    return _accumulate(pts, _facing(normals, len(pts)), path, radius, params)[0]


@dataclass(frozen=True)
class CoverageReport:
    """Coverage of one plan over one cloud of n points, its m SLDs in S segments.

    Group arrays have S + 1 entries: segments 0..S-1, then the isolated SLDs together (their
    points for the shares; their waypoints, each blasting only its own SLD, for overspray). A
    group without maintained points (or without waypoints) has shares 0.
    """

    params: CoverageParams
    sigma: float
    """σ used (m; the Gaussian's, μ for the disc)."""
    target: float
    """Target dose 1 / (2μ v) (s/m²)."""
    dose: np.ndarray = field(repr=False)
    """(n,) dose at each point (s/m²)."""
    area: np.ndarray = field(repr=False)
    """(n,) estimated surface area of each point (m²)."""
    weight: np.ndarray = field(repr=False)
    """(n,) what each point counts for in the shares: ``area``, or 1 for ``weighting="count"``."""
    group: np.ndarray = field(repr=False)
    """(n,) group of each maintained point (0..S), -1 for the others."""
    n_without_sld: int
    """Points no SLD covers (``point_labels`` -1)."""
    n_unposed: int
    """Points of SLDs without a pose (not maintained: the plan does not blast them)."""
    share_ok: float
    """Share of the maintained area at least at (1 - tol) × target and at most over_factor × target."""
    share_under: float
    """Share below (1 - tol) × target."""
    share_over: float
    """Share above over_factor × target."""
    group_weight: np.ndarray
    """(S + 1,) maintained weight of each group (m² for area weighting)."""
    group_ok: np.ndarray
    group_under: np.ndarray
    group_over: np.ndarray
    deposited: np.ndarray
    """(S + 1,) dose × weight each group's waypoints put on the cloud (s for area weighting)."""
    overspray_dose: np.ndarray
    """(S + 1,) the part of ``deposited`` that lands off the group's own SLDs."""
    blasting_s: np.ndarray
    """(S + 1,) stream-on time of each group's waypoints (s)."""

    @property
    def n_points(self) -> int:
        return len(self.dose)

    @property
    def n_segments(self) -> int:
        return len(self.group_weight) - 1

    @property
    def maintained(self) -> np.ndarray:
        """(n,) bool: points registered to SLDs with a pose."""
        return self.group >= 0

    @property
    def n_maintained(self) -> int:
        return int(np.count_nonzero(self.group >= 0))

    @property
    def maintained_area_m2(self) -> float:
        return float(self.area[self.group >= 0].sum())

    @property
    def overspray(self) -> np.ndarray:
        """(S + 1,) share of each group's deposited dose that lands off its own SLDs."""
        return _ratio(self.overspray_dose, self.deposited)

    @property
    def overspray_total(self) -> float:
        """Share of all deposited dose that lands off the SLDs being blasted at the time."""
        return float(_ratio(self.overspray_dose.sum(), self.deposited.sum()))

    def summary(self) -> dict:
        """Plain numbers for plan.json and the app (shares in [0, 1], doses as multiples of the target)."""
        g = self.group >= 0
        ratio = self.dose[g] / self.target
        groups = []
        for k in range(self.n_segments + 1):
            groups.append({
                "segment": k if k < self.n_segments else ISOLATED,
                "n_points": int(np.count_nonzero(self.group == k)),
                "area_m2": float(self.area[self.group == k].sum()),
                "share_ok": float(self.group_ok[k]), "share_under": float(self.group_under[k]),
                "share_over": float(self.group_over[k]), "overspray": float(self.overspray[k]),
                "blasting_s": float(self.blasting_s[k]),
            })
        return {
            "spot": self.params.spot,
            "sigma_m": self.sigma,
            "target_dose_s_m2": self.target,
            "under_below": 1.0 - self.params.under_tolerance,
            "over_above": self.params.over_factor,
            "weighting": self.params.weighting,
            "n_points": self.n_points,
            "n_maintained": self.n_maintained,
            "n_without_sld": self.n_without_sld,
            "n_unposed": self.n_unposed,
            "maintained_area_m2": self.maintained_area_m2,
            "share_ok": self.share_ok,
            "share_under": self.share_under,
            "share_over": self.share_over,
            "dose_median": float(np.median(ratio)) if len(ratio) else 0.0,
            "dose_p05": float(np.percentile(ratio, 5)) if len(ratio) else 0.0,
            "overspray": self.overspray_total,
            "blasting_s": float(self.blasting_s.sum()),
            "groups": groups,
        }


def plan_coverage(points: np.ndarray, waypoints: Waypoints, point_labels: np.ndarray, sld_labels: np.ndarray,
                  sld_ok: np.ndarray, radius: float, spot_speed: float, first_disc_s: float,
                  facing_normals: np.ndarray | None = None, params: CoverageParams | None = None,
                  progress: Callable[[float], None] | None = None, target: float | None = None,
                  area: np.ndarray | None = None) -> CoverageReport:
    """The coverage report of the plan ``waypoints`` over the cloud ``points`` (n, 3) m.

    point_labels (n,): each point's SLD or -1 (``SLDs.point_labels``); sld_labels (m,): each
    SLD's segment 0.., ISOLATED or NO_POSE; sld_ok (m,) bool: has a pose; radius μ (m);
    spot_speed (m/s) and first_disc_s (s): the plan's rates; facing_normals (n, 3): the normal
    of each point for the facing test (see ``facing_normals``; None: every point faces); target:
    the dose to judge by (s/m², the rates' ``Rates.target``), None: the nominal ``target_dose``;
    area: (n,) ``point_areas(points, radius)`` when the caller has them (several plans, one cloud).
    """
    params = params or CoverageParams()
    pts = _array(points, (-1, 3), "points")
    n = len(pts)
    point_labels = np.asarray(point_labels, dtype=np.int64).reshape(-1)
    sld_labels = np.asarray(sld_labels, dtype=np.int64).reshape(-1)
    sld_ok = np.asarray(sld_ok, dtype=bool).reshape(-1)
    m = len(sld_labels)
    if point_labels.shape != (n,):
        raise CoverageError(f"point_labels must have one entry per point ({n}), got shape {point_labels.shape}")
    if sld_ok.shape != (m,):
        raise CoverageError(f"sld_ok must have one entry per SLD ({m}), got shape {sld_ok.shape}")
    if n and (point_labels.min() < -1 or point_labels.max() >= m):
        raise CoverageError(f"point_labels must be -1 or an SLD index below {m}")
    sld_id = np.asarray(waypoints.sld_id, dtype=np.int64).reshape(-1)
    if len(sld_id) != len(waypoints) or (len(sld_id) and (sld_id.min() < 0 or sld_id.max() >= m)):
        raise CoverageError(f"waypoint sld_id must name SLDs below {m}, one per waypoint")
    if not sld_ok[sld_id].all():
        raise CoverageError("the plan blasts SLDs without a pose")
    target = target_dose(radius, spot_speed) if target is None else float(target)
    if not _positive(target):
        raise CoverageError(f"target must be a positive dose, got {target!r}")

    # Groups: segments 0..S-1, the isolated SLDs together as S. Owners (what a waypoint blasts,
    # what a point belongs to): the segment, or S + the SLD for an isolated one; -1 for points
    # that are not maintained, never equal to a waypoint's owner.
    n_seg = int(sld_labels[sld_ok].max(initial=-1)) + 1
    sld_group = np.where(sld_labels >= 0, sld_labels, n_seg)
    sld_owner = np.where(sld_labels >= 0, sld_labels, n_seg + np.arange(m))
    registered = point_labels >= 0  # none without SLDs (checked above)
    pl = np.where(registered, point_labels, 0)
    maintained = registered & sld_ok[pl] if m else np.zeros(n, dtype=bool)
    point_group = np.where(maintained, sld_group[pl], -1) if m else np.full(n, -1)
    point_owner = np.where(maintained, sld_owner[pl], -1) if m else np.full(n, -1)

    report = progress or (lambda fraction: None)
    area = point_areas(pts, radius) if area is None else _array(area, (n,), "point areas")
    report(0.2)
    weight = area if params.weighting == "area" else np.ones(n)
    path = spot_path(waypoints, radius, first_disc_s, sld_owner[sld_id])
    piece_owner = sld_owner[sld_id[path.waypoint]]
    piece_group = sld_group[sld_id[path.waypoint]]
    dose, deposited, off = _accumulate(pts, _facing(facing_normals, n), path, radius, params, weight,
                                       point_owner, piece_owner, piece_group, n_seg + 1,
                                       progress=lambda f: report(0.2 + 0.8 * f))
    blasting = np.bincount(piece_group, path.duration, minlength=n_seg + 1)

    low, high = (1.0 - params.under_tolerance) * target, params.over_factor * target
    under, over = dose < low, dose > high
    ok = ~under & ~over
    wm = np.where(maintained, weight, 0.0)
    gidx = np.where(maintained, point_group, 0)

    def by_group(mask: np.ndarray) -> np.ndarray:
        return np.bincount(gidx, wm * mask, minlength=n_seg + 1)

    group_weight = by_group(np.ones(n, bool))
    total = float(wm.sum())
    return CoverageReport(
        params=params, sigma=params.sigma_for(radius) if params.spot == "gaussian" else float(radius),
        target=target, dose=dose, area=area, weight=weight, group=point_group,
        n_without_sld=int(np.count_nonzero(~registered)), n_unposed=int(np.count_nonzero(registered & ~maintained)),
        share_ok=float(_ratio(float((wm * ok).sum()), total)),
        share_under=float(_ratio(float((wm * under).sum()), total)),
        share_over=float(_ratio(float((wm * over).sum()), total)),
        group_weight=group_weight, group_ok=_ratio(by_group(ok), group_weight),
        group_under=_ratio(by_group(under), group_weight), group_over=_ratio(by_group(over), group_weight),
        deposited=deposited, overspray_dose=off, blasting_s=blasting)


def result_coverage(points: np.ndarray, point_normals: np.ndarray | None, point_labels: np.ndarray,
                    sld_centres: np.ndarray, sld_normals: np.ndarray, sld_labels: np.ndarray, sld_ok: np.ndarray,
                    waypoints: Waypoints, rates: Rates, params: CoverageParams | None = None,
                    progress: Callable[[float], None] | None = None) -> CoverageReport:
    """``plan_coverage`` from a pipeline result's arrays, in one call::

        result_coverage(cloud.points, cloud.normals, r.slds.point_labels, r.slds.centres, r.slds.normals,
                        r.labels, r.poses.ok, result_waypoints(r), r.plan.rates)

    ``rates`` is the plan's ``cost.Rates`` (μ, spot speed and the first-disc time come from it);
    the facing normals come from ``facing_normals``. ``progress(fraction)`` is called after the
    point areas and after every ``PIECES_PER_REPORT`` pieces of the spot's path; an exception it
    raises stops the work.
    """
    normals = facing_normals(points, point_normals, point_labels, sld_centres, sld_normals)
    return plan_coverage(points, waypoints, point_labels, sld_labels, sld_ok, rates.radius, rates.spot_speed,
                         rates.first_disc_s, normals, params, progress, rates.target)


def facing_normals(points: np.ndarray, point_normals: np.ndarray | None, point_labels: np.ndarray,
                   sld_centres: np.ndarray, sld_normals: np.ndarray) -> np.ndarray:
    """(n, 3) the normal each point is tested with: its own (``point_normals``, zero or
    non-finite rows: none), else its SLD's, else (points of no SLD) the nearest SLD centre's."""
    pts = _array(points, (-1, 3), "points")
    n = len(pts)
    out = np.zeros((n, 3))
    if point_normals is not None:
        given = np.asarray(point_normals, dtype=np.float64)
        if given.shape != (n, 3):
            raise CoverageError(f"point normals must be ({n}, 3) like the points, got shape {given.shape}")
        out = np.where(np.isfinite(given), given, 0.0)
    missing = ~np.any(out != 0.0, axis=1)
    centres = np.asarray(sld_centres, dtype=np.float64).reshape(-1, 3)
    disc_normals = np.asarray(sld_normals, dtype=np.float64).reshape(-1, 3)
    if not missing.any() or len(centres) == 0:
        return out
    labels = np.asarray(point_labels, dtype=np.int64).reshape(-1)
    own = missing & (labels >= 0)
    out[own] = disc_normals[labels[own]]
    rest = missing & (labels < 0)
    if rest.any():
        out[rest] = disc_normals[cKDTree(centres).query(pts[rest])[1]]
    return out


def point_areas(points: np.ndarray, radius: float) -> np.ndarray:
    """(n,) surface area each point stands for (m²): πR² / (points within R = ``radius`` / 2 of
    it, itself included), an unbiased estimate of 1 / density wherever a disc of radius R holds
    a handful of points; at most πR² for a stray point."""
    pts = _array(points, (-1, 3), "points")
    r = AREA_RADIUS_PER_MU * float(radius)
    if len(pts) == 0:
        return np.zeros(0)
    try:
        grid = build_voxel_grid(pts, r)
    except VoxelGridError as exc:
        raise CoverageError(f"the points cannot be gridded for their areas: {exc}") from None
    counts = np.empty(len(pts), dtype=np.int64)
    counts[grid.order] = _count_within(np.ascontiguousarray(pts[grid.order]), grid.keys, grid.starts, grid.strides, r)
    return math.pi * r * r / counts


@numba.njit(cache=True)
def _count_within(pts, keys, starts, strides, r):
    """(n,) points within r of each point (itself included), points sorted by voxels of edge r."""
    r2 = r * r
    out = np.zeros(pts.shape[0], dtype=np.int64)
    block = np.empty(27, dtype=np.int64)
    for v in range(keys.shape[0]):
        block_voxels(keys, keys[v], strides, block)
        for i in range(starts[v], starts[v + 1]):
            c = 0
            for w in block:
                if w < 0:
                    continue
                for j in range(starts[w], starts[w + 1]):
                    dx = pts[j, 0] - pts[i, 0]
                    dy = pts[j, 1] - pts[i, 1]
                    dz = pts[j, 2] - pts[i, 2]
                    if dx * dx + dy * dy + dz * dz <= r2:
                        c += 1
            out[i] = c
    return out


# ----------------------------------------------------------------------------------- kernel


def _accumulate(pts: np.ndarray, normals: np.ndarray | None, path: SpotPath, radius: float, params: CoverageParams,
                weight: np.ndarray | None = None, point_owner: np.ndarray | None = None,
                piece_owner: np.ndarray | None = None, piece_group: np.ndarray | None = None, n_groups: int = 0,
                progress: Callable[[float], None] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dose (n,) at the points of every piece of ``path``; with groups, also the weighted dose
    each group's pieces deposit (n_groups,) and the part of it off their owners' points."""
    n = len(pts)
    dose = np.zeros(n)
    deposited, off = np.zeros(n_groups), np.zeros(n_groups)
    if n == 0 or len(path) == 0:
        return dose, deposited, off
    gaussian = params.spot == "gaussian"
    sigma = params.sigma_for(radius)
    reach = CUTOFF_SIGMAS * sigma if gaussian else float(radius)
    cell = CELL_PER_REACH * reach
    try:
        grid = build_voxel_grid(pts, cell)
    except VoxelGridError as exc:
        raise CoverageError(f"the points cannot be gridded for the dose: {exc}") from None
    order = grid.order
    top = np.floor(pts.max(axis=0) / cell).astype(np.int64) - grid.origin
    none_i = np.zeros(0, dtype=np.int64)
    tracked = n_groups > 0
    sorted_dose = np.zeros(n)
    sorted_pts = np.ascontiguousarray(pts[order])
    sorted_nrm = np.ascontiguousarray(normals[order]) if normals is not None else np.zeros((0, 3))
    sorted_weight = np.ascontiguousarray(weight[order]) if tracked else np.zeros(0)
    sorted_owner = np.ascontiguousarray(point_owner[order], dtype=np.int64) if tracked else none_i
    # Blocks of pieces, the doses added up: the same sums, and a progress report between blocks.
    for a in range(0, len(path), PIECES_PER_REPORT):
        b = slice(a, a + PIECES_PER_REPORT)
        _dose_kernel(
            sorted_pts, sorted_nrm, grid.keys, grid.starts, grid.origin, grid.strides, top, cell,
            np.ascontiguousarray(path.start[b]), np.ascontiguousarray(path.end[b]),
            np.ascontiguousarray(path.duration[b]), np.ascontiguousarray(path.normal_start[b]),
            np.ascontiguousarray(path.normal_end[b]), gaussian, sigma, float(radius), reach, float(params.standoff),
            sorted_weight, sorted_owner,
            np.ascontiguousarray(piece_owner[b], dtype=np.int64) if tracked else none_i,
            np.ascontiguousarray(piece_group[b], dtype=np.int64) if tracked else none_i,
            _ERF_TABLE, sorted_dose, deposited, off)
        if progress is not None:
            progress(min(1.0, (a + PIECES_PER_REPORT) / len(path)))
    dose[order] = sorted_dose
    return dose, deposited, off


#: erf on [-ERF_RANGE, ERF_RANGE] in steps of 1/ERF_STEPS, interpolated linearly (error below
#: 1.3·10⁻⁷; math.erf costs the kernel 40 ns a call, most of its time), ±1 outside.
ERF_RANGE, ERF_STEPS = 6.0, 1000
_ERF_TABLE = erf(np.arange(-ERF_RANGE * ERF_STEPS, ERF_RANGE * ERF_STEPS + 2) / ERF_STEPS)


@numba.njit(cache=True, inline="always")
def _erf(table, x):
    u = (x + ERF_RANGE) * ERF_STEPS
    if u <= 0.0:
        return -1.0
    k = int(u)
    if k >= table.shape[0] - 1:
        return 1.0
    f = u - k
    return table[k] + f * (table[k + 1] - table[k])


@numba.njit(cache=True)
def _dose_kernel(pts, nrm, keys, starts, origin, strides, top, cell, a, b, duration, na, nb, gaussian, sigma, mu,
                 reach, standoff, weight, point_owner, piece_owner, piece_group, erf_table, dose, deposited, off):
    """Add every piece's dose to ``dose`` at the points (sorted by voxel of edge ``cell``) within
    ``reach`` of it (see ``_accumulate``); the voxels come from ``build_voxel_grid``."""
    has_normals = nrm.shape[0] == pts.shape[0]
    tracked = deposited.shape[0] > 0
    n_keys = keys.shape[0]
    reach2 = reach * reach
    two_s2 = 2.0 * sigma * sigma
    erf_scale = math.sqrt(2.0) * sigma
    moving_norm = 1.0 / (2.0 * math.sqrt(2.0 * math.pi) * sigma)
    dwell_norm = 1.0 / (math.pi * two_s2)
    mu2 = mu * mu
    disc_norm = 1.0 / (math.pi * mu2)
    lo = np.empty(3, dtype=np.int64)
    hi = np.empty(3, dtype=np.int64)
    for q in range(a.shape[0]):
        dx = b[q, 0] - a[q, 0]
        dy = b[q, 1] - a[q, 1]
        dz = b[q, 2] - a[q, 2]
        L = math.sqrt(dx * dx + dy * dy + dz * dz)
        moving = L > 1e-9 * mu
        ex = dx / L if moving else 0.0
        ey = dy / L if moving else 0.0
        ez = dz / L if moving else 0.0
        inv_speed = duration[q] / L if moving else 0.0
        T = duration[q]
        for ax in range(3):
            low = (min(a[q, ax], b[q, ax]) - reach) / cell
            high = (max(a[q, ax], b[q, ax]) + reach) / cell
            lo[ax] = max(np.int64(math.floor(max(low, origin[ax] - 1.0))) - origin[ax], 0)
            hi[ax] = min(np.int64(math.floor(min(high, origin[ax] + top[ax] + 1.0))) - origin[ax], top[ax])
        for ix in range(lo[0], hi[0] + 1):
            for iy in range(lo[1], hi[1] + 1):
                base = ix * strides[0] + iy * strides[1]
                j = np.searchsorted(keys, base + lo[2])
                while j < n_keys and keys[j] <= base + hi[2]:
                    for i in range(starts[j], starts[j + 1]):
                        rx = pts[i, 0] - a[q, 0]
                        ry = pts[i, 1] - a[q, 1]
                        rz = pts[i, 2] - a[q, 2]
                        s = rx * ex + ry * ey + rz * ez
                        sc = min(max(s, 0.0), L)
                        px = rx - sc * ex  # from the spot's nearest position to the point
                        py = ry - sc * ey
                        pz = rz - sc * ez
                        if px * px + py * py + pz * pz > reach2:
                            continue
                        # Facing: n · (nozzle - point) > 0, linear along the piece as the nozzle
                        # moves straight from a + h·na to b + h·nb: one interval [l0, l1] of it.
                        l0 = 0.0
                        l1 = L
                        if has_normals:
                            qx, qy, qz = nrm[i, 0], nrm[i, 1], nrm[i, 2]
                            if qx != 0.0 or qy != 0.0 or qz != 0.0:
                                g0 = (qx * (standoff * na[q, 0] - rx) + qy * (standoff * na[q, 1] - ry)
                                      + qz * (standoff * na[q, 2] - rz))
                                g1 = (qx * (standoff * nb[q, 0] + dx - rx) + qy * (standoff * nb[q, 1] + dy - ry)
                                      + qz * (standoff * nb[q, 2] + dz - rz))
                                if g0 <= 0.0 and (g1 <= 0.0 or not moving):
                                    continue
                                if moving and (g0 <= 0.0 or g1 <= 0.0):
                                    cross = g0 / (g0 - g1) * L
                                    if g0 > 0.0:
                                        l1 = cross
                                    else:
                                        l0 = cross
                        if moving:
                            ox = rx - s * ex  # from the piece's line to the point
                            oy = ry - s * ey
                            oz = rz - s * ez
                            r2 = ox * ox + oy * oy + oz * oz
                            if gaussian:
                                v = (math.exp(-r2 / two_s2) * inv_speed * moving_norm
                                     * (_erf(erf_table, (l1 - s) / erf_scale) - _erf(erf_table, (l0 - s) / erf_scale)))
                            elif r2 < mu2:
                                h = math.sqrt(mu2 - r2)
                                v = max(min(s + h, l1) - max(s - h, l0), 0.0) * inv_speed * disc_norm
                            else:
                                v = 0.0
                        else:
                            d2 = rx * rx + ry * ry + rz * rz
                            if gaussian:
                                v = T * math.exp(-d2 / two_s2) * dwell_norm
                            else:
                                v = T * disc_norm if d2 <= mu2 else 0.0
                        if v <= 0.0:
                            continue
                        dose[i] += v
                        if tracked:
                            g = piece_group[q]
                            wv = v * weight[i]
                            deposited[g] += wv
                            if point_owner[i] != piece_owner[q]:
                                off[g] += wv
                    j += 1


# ----------------------------------------------------------------------------------- helpers


def _facing(normals: np.ndarray | None, n: int) -> np.ndarray | None:
    if normals is None:
        return None
    nrm = np.asarray(normals, dtype=np.float64)
    if nrm.shape != (n, 3):
        raise CoverageError(f"normals must be ({n}, 3) like the points, got shape {nrm.shape}")
    return np.where(np.isfinite(nrm), nrm, 0.0)


def _array(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != len(shape) or any(s not in (-1, t) for s, t in zip(shape, arr.shape)):
        raise CoverageError(f"{name} must have shape {tuple('n' if s == -1 else s for s in shape)}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise CoverageError(f"{name} must be finite")
    return arr


def _unit(v: np.ndarray, name: str) -> np.ndarray:
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    if np.any(norm < 1e-12):
        raise CoverageError(f"{name} must not be zero")
    return v / np.maximum(norm, 1e-12)


def _any_perpendicular(n: np.ndarray) -> np.ndarray:
    """(k, 3) a unit vector perpendicular to each unit row of n."""
    axis = np.eye(3)[np.argmin(np.abs(n), axis=1)]
    out = np.cross(n, axis)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _ratio(num, den):
    num, den = np.asarray(num, dtype=np.float64), np.asarray(den, dtype=np.float64)
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)


def _positive(value) -> bool:
    return _finite(value) and float(value) > 0.0


def _finite(value) -> bool:
    try:
        return math.isfinite(float(value)) and not isinstance(value, bool)
    except (TypeError, ValueError):
        return False
