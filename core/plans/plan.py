"""Blasting plans of a segmented SLD map, all costed by one model (paper section 4).

Six plans of the same posed SLDs, the first five visiting every one once:

- ``boustrophedon``: one boustrophedon over all SLDs (the paper's "before");
- ``segments_boustrophedon``: a boustrophedon per segment, isolated SLDs one by one, runs
  linked greedily by the nearest joint-space end (the paper's "after");
- ``segments_graph_walk``: each segment walked along its edges of B from its boustrophedon's
  start, linked the same way;
- ``segments_optimised``: the order of least cycle time that keeps each segment (and each
  isolated SLD) contiguous, by OR-Tools routing in two levels (``optimised_segments``),
  never worse than the best of the two above;
- ``optimised_no_segments``: the order of least cycle time with no segmentation at all, by the
  same solver given the wall time (c) took (at least the same time limit), from its own cheapest-arc
  first solution (the baseline's order if it finds none in time): the control that shows what the
  planner gives without segments (left out above DENSE_LIMIT SLDs);
- ``segments_passes``: parallel passes over each segment spaced by the footprint (`passes`),
  posed along them (`pass_plan`), each segment's chain in one piece, linked like (b): the one
  plan whose waypoints are not the SLD centres (``Schedule.points``), left out without them.

Every plan obeys one stream rule (``cost.stream_rule``) and is costed by ``cost.plan_cost``.
The default plan is chosen by `choose_default`: once the coverage is known, the fastest plan that
puts ON_TARGET of the maintained area on target.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields

import numba
import numpy as np
from scipy.spatial import cKDTree

from sldseg.core.adjacency import PairSet, adjacency
from sldseg.core.errors import SldsegError
from sldseg.core.params import Params
from sldseg.core.plans.cost import (
    PlanCost,
    Rates,
    order_step_times,
    step_cost_matrix,
    stream_rule,
    timed_cost,
)
from sldseg.core.plans.orders import OrderError, optimised_path
from sldseg.core.plans.passes import PassParams
from sldseg.core.robot.joints import joint_differences
from sldseg.core.segments.clustering import ISOLATED

#: Largest set of SLDs the routing solver gets as one dense (k, k) model; the control (d) is
#: left out above it, and larger segments keep their best simple order.
DENSE_LIMIT = 3000
#: Plan names in the order tables list them.
PLAN_NAMES = ("boustrophedon", "segments_boustrophedon", "segments_graph_walk", "segments_optimised",
              "optimised_no_segments", "segments_passes")
#: The plans whose waypoints are the SLDs' centres (each posed SLD once); the pass plan's are its own.
SLD_PLANS = PLAN_NAMES[:-1]
#: The plans that use the segmentation; the default is the fastest of these until coverage is known.
SEGMENT_PLANS = ("segments_boustrophedon", "segments_graph_walk", "segments_optimised")
#: The plans the exported default is chosen from once their coverage is known (`choose_default`).
DEFAULT_CANDIDATES = (*SEGMENT_PLANS, "segments_passes")
#: Least share of the maintained area on target (0.9-2x the target dose) of the default, if any plan reaches it.
ON_TARGET = 0.9
PLAN_TITLES = {
    "boustrophedon": "(a) boustrophedon, all SLDs",
    "segments_boustrophedon": "(b) segments, boustrophedon each",
    "segments_graph_walk": "(b') segments, walk along B",
    "segments_optimised": "(c) segments, optimised order",
    "optimised_no_segments": "(d) no segments, optimised order",
    "segments_passes": "(e) segments, passes spaced by the footprint",
}


class PlanError(SldsegError):
    """Inputs the planner cannot use."""


@dataclass(frozen=True)
class PlanParams:
    """Row layout, rates and limits of planning (section 4's rates as defaults)."""

    row_spacing: float | None = None
    """Distance between boustrophedon rows (m); None tries 1.5μ and 2μ (a blast-spot
    diameter) and keeps the shorter path."""
    spot_speed: float = 0.030
    """Blast-spot speed over the surface (m/s): 30 mm/s for a mid-range nozzle."""
    abrasive_per_metre: float = 0.5
    """Abrasive (garnet) used per metre of spot travel at the spot speed (kg/m)."""
    halt_overhead: float = 2.0
    """Time each halt adds (s): valve closed, move, valve open."""
    acceleration_time: float = 0.5
    """Time a joint takes to reach its velocity limit from rest (s): the acceleration limits
    are the URDF's velocity limits divided by this."""
    configuration_change: float = 1.0
    """A step moving some joint more than this (rad) counts as a configuration change."""
    optimiser_time_limit: float = 1.0
    """Time the routing solver may search for each optimised plan (s)."""
    passes: PassParams = PassParams()
    """How the pass plan (e) lays its passes."""

    def __post_init__(self) -> None:
        for name in ("spot_speed", "abrasive_per_metre", "acceleration_time", "configuration_change",
                     "optimiser_time_limit"):
            if not getattr(self, name) > 0:
                raise PlanError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not self.halt_overhead >= 0:
            raise PlanError(f"halt_overhead must be at least 0, got {self.halt_overhead!r}")
        if self.row_spacing is not None and not self.row_spacing > 0:
            raise PlanError(f"row_spacing must be positive, got {self.row_spacing!r}")

    def rates(self, radius: float, velocity_limit: np.ndarray, dose: float = 1.0) -> Rates:
        """The cost model's rates for SLDs of radius μ (m), joint velocity limits (6,) rad/s and a target
        dose of ``dose`` × the nominal 1 / (2μ v) (`Params.dose`)."""
        v = np.asarray(velocity_limit, dtype=np.float64)
        return Rates(radius=radius, velocity_limit=v, acceleration_limit=v / self.acceleration_time,
                     spot_speed=self.spot_speed, abrasive_per_metre=self.abrasive_per_metre,
                     halt_overhead=self.halt_overhead, configuration_change=self.configuration_change,
                     target_dose=None if dose == 1.0 else dose / (2.0 * radius * self.spot_speed))


@dataclass(frozen=True)
class Run:
    """One stream-on pass of a plan."""

    segment: int
    """Segment label of its first SLD, or ISOLATED (-1)."""
    sld_ids: np.ndarray
    """(k,) int64 SLDs in blasting order."""


@dataclass(frozen=True)
class PathPoints:
    """The waypoints of a plan that are not SLD centres (a pass plan's, `passes`), p of them."""

    centres: np.ndarray
    """(p, 3) spot positions (m)."""
    normals: np.ndarray
    """(p, 3) unit surface normals there."""
    q: np.ndarray
    """(p, 6) poses (rad)."""
    speed: np.ndarray
    """(p,) spot speed of the stream-on step into each (m/s)."""
    segment: np.ndarray
    """(p,) int64 segment each blasts (ISOLATED for an isolated SLD's)."""
    sld_id: np.ndarray
    """(p,) int64 the SLD nearest each."""

    def __len__(self) -> int:
        return len(self.segment)

    @staticmethod
    def concatenate(parts: list[PathPoints]) -> PathPoints:
        if not parts:
            return PathPoints(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 6)), np.zeros(0),
                              np.zeros(0, np.int64), np.zeros(0, np.int64))
        return PathPoints(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(PathPoints)))


@dataclass(frozen=True)
class Schedule:
    """One executable plan: every posed SLD (or, with ``points``, every waypoint) once, the
    stream on or halted before each."""

    name: str
    order: np.ndarray
    """(m,) int64 SLDs in execution order (with ``points``: indices into them)."""
    stream_on: np.ndarray
    """(m,) bool: the stream stays on from the previous SLD to this one (False at the first)."""
    t_s: np.ndarray
    """(m,) s: when the spot finishes each SLD, from the start."""
    cost: PlanCost
    points: PathPoints | None = field(default=None, repr=False)
    """The waypoints ``order`` indexes when they are not SLD centres (a pass plan), else None."""

    def runs(self, labels: np.ndarray) -> tuple[Run, ...]:
        """The stream-on passes, split at every halt; labels (n,) give each run's segment (with
        ``points``: the points' own, and ``sld_ids`` are the points' indices)."""
        pieces = np.split(self.order, np.flatnonzero(~self.stream_on[1:]) + 1) if len(self.order) else []
        segment = labels if self.points is None else self.points.segment
        return tuple(Run(int(segment[p[0]]), p) for p in pieces)

    def arrays(self, centres: np.ndarray, normals: np.ndarray, q: np.ndarray, labels: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What ``order`` indexes: the SLDs' centres, normals (n, 3), poses (n, 6) and labels (n,)
        with their ids, or the ``points``' own; as (centres, normals, q, segment, sld_id)."""
        if self.points is None:
            return centres, normals, q, labels, np.arange(len(labels))
        p = self.points
        return p.centres, p.normals, p.q, p.segment, p.sld_id

    def speeds(self) -> np.ndarray | None:
        """(p,) m/s the points' spot speeds for `cost.timed_cost`, None for an SLD plan (the rates')."""
        return None if self.points is None else self.points.speed

    def waypoints(self, centres: np.ndarray, normals: np.ndarray, q: np.ndarray, labels: np.ndarray):
        """The schedule as `waypoints.Waypoints` in execution order, over the SLDs' arrays (see `arrays`)."""
        from sldseg.core.plans.waypoints import Waypoints  # the robot model's import stays out of plan files

        c, n, qq, seg, sld = self.arrays(centres, normals, q, labels)
        order = self.order
        return Waypoints(q=qq[order], t_s=self.t_s, stream_on=self.stream_on, run=np.cumsum(~self.stream_on) - 1,
                         segment=seg[order], sld_id=sld[order], centres=c[order], normals=n[order])


@dataclass(frozen=True)
class Plan:
    """The plans of one segmentation; ``default`` names the one exported."""

    schedules: dict[str, Schedule]
    default: str
    labels: np.ndarray = field(repr=False)
    """(n,) segment labels the plans were made for."""
    rates: Rates
    """What the plans were costed with."""
    optimised: bool
    """Whether the routing solver's plans were asked for (they take a second or two)."""
    coverage: dict[str, dict] | None = field(default=None, repr=False)
    """Each plan's blast coverage (``CoverageReport.summary()``), when it was computed (`with_coverage`)."""
    why: str = ""
    """Why ``default`` is the one exported (`choose_default`)."""
    solver_seconds: dict[str, float] = field(default_factory=dict, repr=False)
    """Measured wall time (s) of each routing-solver plan, its step-time matrices included."""

    def with_coverage(self, coverage: dict[str, dict]) -> Plan:
        """These plans with their coverage summaries (name → ``CoverageReport.summary()``) and the
        default chosen by them (`choose_default`)."""
        default, why = choose_default(self.schedules, coverage)
        return dataclasses.replace(self, coverage=dict(coverage), default=default, why=why)

    @property
    def chosen(self) -> Schedule:
        return self.schedules[self.default]

    @property
    def runs(self) -> tuple[Run, ...]:
        """The default plan's stream-on passes."""
        return self.chosen.runs(self.labels)

    @property
    def baseline(self) -> np.ndarray:
        """(m,) the paper's "before" order: one boustrophedon over all SLDs."""
        return self.schedules["boustrophedon"].order

    @property
    def before(self) -> PlanCost:
        """Cost of the paper's "before" plan (Tables 2 and 3)."""
        return self.schedules["boustrophedon"].cost

    @property
    def after(self) -> PlanCost:
        """Cost of the default plan (Tables 2 and 3's "after")."""
        return self.chosen.cost


def boustrophedon(centres: np.ndarray, ids: np.ndarray, row_spacing: float, rows_along: int = 0) -> np.ndarray:
    """Order SLDs ``ids`` (k,) in rows on their principal plane, alternating direction.

    The rows run along the centres' first principal axis (``rows_along=0``) or second (1)
    and are stacked along the other, ``row_spacing`` (m) apart. Returns the reordered ids.
    """
    ids = np.asarray(ids, dtype=np.int64)
    if len(ids) <= 2:
        return ids.copy()
    c = centres[ids]
    rel = c - c.mean(axis=0)
    _, _, axes = np.linalg.svd(rel, full_matrices=False)
    along, across = rel @ axes[rows_along], rel @ axes[1 - rows_along]
    row = np.floor((across - across.min()) / row_spacing).astype(np.int64)
    direction = np.where(row % 2 == 0, 1.0, -1.0)
    return ids[np.lexsort((direction * along, row))]


def shortest_boustrophedon(centres: np.ndarray, ids: np.ndarray, spacings: tuple[float, ...]) -> np.ndarray:
    """The boustrophedon of ``ids`` with the least spot travel over the given row spacings (m)
    and both row directions. Used alike for the baseline and for each segment."""
    best, best_travel = None, np.inf
    for spacing in spacings:
        for rows_along in (0, 1):
            order = boustrophedon(centres, ids, spacing, rows_along)
            travel = float(np.linalg.norm(np.diff(centres[order], axis=0), axis=1).sum())
            if travel < best_travel:
                best, best_travel = order, travel
    return best


def plan_blasting(centres: np.ndarray, normals: np.ndarray, q: np.ndarray, labels: np.ndarray, params: Params,
                  velocity_limit: np.ndarray, plan_params: PlanParams = PlanParams(),
                  continuous: np.ndarray | None = None, edges: tuple[np.ndarray, np.ndarray] | None = None,
                  optimise: bool = True, cancelled: Callable[[], bool] | None = None,
                  blocked: PairSet | None = None,
                  passes: tuple[PathPoints, list[np.ndarray]] | None = None) -> Plan:
    """Every plan of the posed SLDs, each costed by the one model.

    centres, normals: (n, 3); q: (n, 6) rad; labels: (n,) from ``sldseg.core.segments.clustering``
    (segments 0.., ISOLATED, NO_POSE: the last are left out); params: μ, the τ thresholds of
    the stream rule; velocity_limit: (6,) rad/s; edges: B as (k,) arrays i < j, for the walk
    (without them the walk plan is left out). ``optimise=False`` leaves out the two routing
    plans (a τ change then answers in milliseconds; they can follow); ``cancelled``, asked
    while they are searched, stops the search early once it returns True (the caller then
    discards the plan). ``blocked``: pairs another surface stands between (the partition
    test's), over which the stream is never on when ``params.separate_across_surfaces``.
    ``passes``: the posed waypoints of every segment's passes and each segment's chain through them
    (`pass_plan.pass_waypoints`), for the pass plan (e); left out without them.
    """
    centres = np.asarray(centres, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    n = len(labels)
    if centres.shape != (n, 3) or normals.shape != (n, 3) or q.shape != (n, 6):
        raise PlanError(f"centres (n, 3), normals (n, 3), q (n, 6) and labels (n,) must agree, got "
                        f"{centres.shape}, {normals.shape}, {q.shape}, {labels.shape}")
    posed = np.flatnonzero(labels >= ISOLATED)
    if not np.isfinite(q[posed]).all():
        raise PlanError("every SLD with a segment label needs a finite pose")
    radius = params.radius
    rates = plan_params.rates(radius, velocity_limit, params.dose)
    spacings = (1.5 * radius, 2.0 * radius) if plan_params.row_spacing is None else (plan_params.row_spacing,)

    def make(name: str, order: np.ndarray) -> Schedule:
        return schedule(name, order, centres, normals, q, params, rates, continuous, blocked)

    def step(ids: np.ndarray) -> np.ndarray:
        return step_cost_matrix(ids, centres, normals, q, params, rates, continuous, blocked=blocked)

    def path_time(ids: np.ndarray) -> float:
        return float(order_step_times(ids, centres, normals, q, params, rates, continuous, blocked).sum())

    n_segments = int(labels.max(initial=-1)) + 1
    isolated = [Run(ISOLATED, np.array([k])) for k in np.flatnonzero(labels == ISOLATED)]
    rows = [Run(s, shortest_boustrophedon(centres, np.flatnonzero(labels == s), spacings)) for s in range(n_segments)]
    orders = {"boustrophedon": shortest_boustrophedon(centres, posed, spacings),
              "segments_boustrophedon": _concatenate(link_runs(rows + isolated, q, continuous))}
    walks = None
    if edges is not None:
        graph = adjacency(n, *edges)
        walks = [Run(r.segment, follow_graph(r.sld_ids, centres, graph.indptr, graph.indices)) for r in rows]
        orders["segments_graph_walk"] = _concatenate(link_runs(walks + isolated, q, continuous))
    schedules = {name: make(name, order) for name, order in orders.items()}
    if passes is not None:
        alone = np.union1d(np.flatnonzero(labels == ISOLATED), off_passes(passes[0], centres, labels, radius))
        schedules["segments_passes"] = pass_schedule(*passes, alone, centres, normals, q, labels, params, rates,
                                                     continuous, blocked)
    solver_seconds = {}
    if optimise and len(posed) > 0:
        budget = plan_params.optimiser_time_limit
        started = time.perf_counter()
        pieces = [min((r for r in (row, walk) if r is not None), key=lambda r: path_time(r.sld_ids))
                  for row, walk in zip(rows, walks or [None] * len(rows))]
        optimised = make("segments_optimised", optimised_segments(pieces, isolated, step, budget, cancelled))
        solver_seconds["segments_optimised"] = time.perf_counter() - started
        # Like the solver itself, never worse than where it started: the best segment plan.
        start = min((schedules[k] for k in SEGMENT_PLANS if k in schedules), key=lambda s: s.cost.cycle_time_s)
        if start.cost.cycle_time_s < optimised.cost.cycle_time_s:
            optimised = make("segments_optimised", start.order)
        schedules["segments_optimised"] = optimised
        if len(posed) <= DENSE_LIMIT:
            started = time.perf_counter()
            costs = step(posed)
            # The control gets the wall time (c) took, its step times and both levels included, so
            # the two are compared at one compute budget (at least the stated one).
            limit = max(budget, solver_seconds["segments_optimised"] - (time.perf_counter() - started))
            try:  # from its own cheapest-arc start: warm-started from (a), it barely left (a)
                path = optimised_path(costs, time_limit=limit, cancelled=cancelled)
            except OrderError:  # nothing found in time (a loaded machine): the baseline's order
                path = np.searchsorted(posed, np.asarray(schedules["boustrophedon"].order))
            schedules["optimised_no_segments"] = make("optimised_no_segments", posed[path])
            solver_seconds["optimised_no_segments"] = time.perf_counter() - started
    schedules = {name: schedules[name] for name in PLAN_NAMES if name in schedules}
    default, why = choose_default(schedules)
    return Plan(schedules=schedules, default=default, labels=labels, rates=rates, optimised=optimise, why=why,
                solver_seconds=solver_seconds)


def choose_default(schedules: dict[str, Schedule], coverage: dict[str, dict] | None = None) -> tuple[str, str]:
    """The plan to export and why: of the segment plans and the pass plan, the fastest that puts at
    least ON_TARGET of the maintained area on target; if none does, the one with most on target
    (the dose is what blasting is for; time breaks ties). Without ``coverage`` (name →
    ``CoverageReport.summary()``; a τ change's first answer) the fastest segment plan."""
    time = {name: s.cost.cycle_time_s for name, s in schedules.items()}
    if not coverage:
        name = min((n for n in SEGMENT_PLANS if n in schedules), key=time.__getitem__)
        return name, "the fastest segment plan (coverage not yet computed)"
    candidates = [n for n in DEFAULT_CANDIDATES if n in schedules and n in coverage]
    share = {n: float(coverage[n]["share_ok"]) for n in candidates}
    good = [n for n in candidates if share[n] >= ON_TARGET]
    if good:
        name = min(good, key=time.__getitem__)
        return name, (f"the fastest plan with at least {ON_TARGET:.0%} of the maintained area on target "
                      f"({share[name]:.0%}, {time[name] / 60:.1f} min)")
    name = min(candidates, key=lambda n: (-share[n], time[n]))
    return name, (f"no plan puts {ON_TARGET:.0%} of the maintained area on target: the one with most "
                  f"({share[name]:.0%}, {time[name] / 60:.1f} min)")


def schedule(name: str, order: np.ndarray, centres: np.ndarray, normals: np.ndarray, q: np.ndarray, params: Params,
             rates: Rates, continuous: np.ndarray | None = None, blocked: PairSet | None = None) -> Schedule:
    """``order`` (m,) as an executable plan: the stream on wherever the stream rule allows."""
    order = np.asarray(order, dtype=np.int64)
    on = np.zeros(len(order), dtype=bool)
    on[1:] = stream_rule(order[:-1], order[1:], centres, normals, q, params, continuous, blocked)
    t_s, cost = timed_cost(order, on, centres, q, rates, continuous)
    return Schedule(name=name, order=order, stream_on=on, t_s=t_s, cost=cost)


def off_passes(points: PathPoints, centres: np.ndarray, labels: np.ndarray, radius: float) -> np.ndarray:
    """(k,) ids of the segments' SLDs (centres (n, 3), labels (n,)) with no pass waypoint of their
    segment within μ (``radius``, m) of their centre: where no pass could be posed."""
    ids = np.flatnonzero(labels >= 0)
    if len(points) == 0:
        return ids
    near = cKDTree(points.centres).query_ball_point(centres[ids], radius)
    return ids[[not np.any(points.segment[h] == labels[k]) for k, h in zip(ids, near)]]


def pass_schedule(points: PathPoints, chains: list[np.ndarray], alone: np.ndarray, centres: np.ndarray,
                  normals: np.ndarray, q: np.ndarray, labels: np.ndarray, params: Params, rates: Rates,
                  continuous: np.ndarray | None = None, blocked: PairSet | None = None) -> Schedule:
    """The pass plan (e): each segment's chain of passes over ``points`` (p waypoints) as one
    piece, the SLDs ``alone`` (k,: the isolated ones and those no pass covers, `off_passes`) one by
    one at their centres, linked like the other segment plans (`link_runs`), the stream on wherever
    `stream_rule` allows, the cut pairs judged by the SLDs the two waypoints lie nearest."""
    iso = np.asarray(alone, dtype=np.int64)
    every = PathPoints.concatenate([points, PathPoints(centres[iso], normals[iso], q[iso],
                                                       np.full(len(iso), rates.spot_speed),
                                                       np.asarray(labels, dtype=np.int64)[iso], iso)])
    runs = [Run(int(points.segment[c[0]]), np.asarray(c, dtype=np.int64)) for c in chains if len(c)]
    runs += [Run(int(every.segment[len(points) + k]), np.array([len(points) + k])) for k in range(len(iso))]
    order = _concatenate(link_runs(runs, every.q, continuous))
    on = np.zeros(len(order), dtype=bool)
    on[1:] = stream_rule(order[:-1], order[1:], every.centres, every.normals, every.q, params, continuous, blocked,
                         sld_of=every.sld_id)
    t_s, cost = timed_cost(order, on, every.centres, every.q, rates, continuous, speed=every.speed)
    return Schedule(name="segments_passes", order=order, stream_on=on, t_s=t_s, cost=cost, points=every)


def optimised_segments(pieces: list[Run], isolated: list[Run], step: Callable[[np.ndarray], np.ndarray],
                       time_limit: float, cancelled: Callable[[], bool] | None = None) -> np.ndarray:
    """(m,) order of least cycle time that blasts each segment in one piece, by the routing solver.

    Two levels, each solved by ``optimised_path``: the open path through each segment's SLDs
    (free ends, from the segment's given order; segments over DENSE_LIMIT keep it), then the
    order of all runs and the end each is entered by (every run's two ends a contiguous pair
    joined at no cost, so the solver chooses where each run is entered and left). ``step(ids)``
    gives the (k, k) step times (s) between SLDs ``ids``; ``time_limit`` (s) is shared out by size;
    once ``cancelled()`` is True the remaining segments keep their given order.
    """
    total = sum(len(r.sld_ids) for r in pieces + isolated)
    paths = []
    for r in pieces:
        ids = r.sld_ids
        if 3 < len(ids) <= DENSE_LIMIT and not (cancelled is not None and cancelled()):
            share = max(0.7 * time_limit * len(ids) / total, 0.02)
            ids = ids[optimised_path(step(ids), initial=np.arange(len(ids)), time_limit=share, cancelled=cancelled)]
        paths.append(ids)
    paths += [r.sld_ids for r in isolated]
    if len(paths) <= 1:
        return _concatenate([Run(0, p) for p in paths])
    # Linking: one node per run end; a run's head and tail form a cluster, joined at no cost.
    ends = np.array([e for p in paths for e in ((p[0], p[-1]) if len(p) > 1 else (p[0],))])
    run_of = np.array([k for k, p in enumerate(paths) for _ in range(min(len(p), 2))])
    costs = step(ends)
    pair = np.flatnonzero(run_of[1:] == run_of[:-1])
    costs[pair, pair + 1] = costs[pair + 1, pair] = 0.0
    # Warm-started from the runs in their given order (each run's ends together), so a solver that
    # finds nothing in its share of the budget keeps that order instead of failing.
    route = optimised_path(costs, clusters=run_of, initial=np.arange(len(ends)), time_limit=0.3 * time_limit,
                           cancelled=cancelled)
    order, seen = [], set()
    for node in route:
        k = int(run_of[node])
        if k in seen:
            continue
        seen.add(k)
        p = paths[k]
        order.append(p if ends[node] == p[0] else p[::-1])
    return np.concatenate(order)


def _concatenate(runs: tuple[Run, ...]) -> np.ndarray:
    return np.concatenate([r.sld_ids for r in runs]) if runs else np.zeros(0, dtype=np.int64)


def follow_graph(order: np.ndarray, centres: np.ndarray, indptr: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Reorder SLDs ``order`` (k,) into a walk along B that halts the stream rarely.

    From the first SLD of ``order``, the walk moves to the nearest unvisited neighbour in B
    (CSR ``indptr``, ``indices``; centres (n, 3) m; ties go to the earlier in ``order``); with
    no unvisited neighbour it jumps, stream halted, to the first unvisited SLD of ``order``.
    On the demo scenes this blasts with less spot travel and joint movement than cutting the
    boustrophedon at every gap, with a third of its halts.
    """
    order = np.asarray(order, dtype=np.int64)
    rank = np.full(len(indptr) - 1, -1, dtype=np.int64)
    rank[order] = np.arange(len(order))
    return _walk(order, rank, np.asarray(centres, dtype=np.float64), indptr, indices)


@numba.njit(cache=True)
def _walk(order, rank, centres, indptr, indices):
    k = order.shape[0]
    out = np.empty(k, dtype=np.int64)
    seen = np.zeros(k, dtype=np.bool_)  # by rank
    first_unseen = 0
    for step in range(k):
        best = -1
        best_d2 = np.inf
        if step > 0:
            current = out[step - 1]
            for e in range(indptr[current], indptr[current + 1]):
                c = indices[e]
                r = rank[c]
                if r < 0 or seen[r]:
                    continue
                d2 = 0.0
                for x in range(3):
                    d2 += (centres[c, x] - centres[current, x]) ** 2
                if d2 < best_d2 or (d2 == best_d2 and r < best):
                    best, best_d2 = r, d2
        if best < 0:
            while seen[first_unseen]:
                first_unseen += 1
            best = first_unseen
        seen[best] = True
        out[step] = order[best]
    return out


def link_runs(runs: list[Run], q: np.ndarray, continuous: np.ndarray | None = None) -> tuple[Run, ...]:
    """Order runs greedily so each linking move is the shortest joint move available.

    Starts with the first run (the largest segment); each next run is the remaining one whose
    first or last pose is nearest (summed absolute joint difference) to the current last pose,
    reversed when entered from its end. A KD-tree in the L1 metric finds the nearest end, so
    tens of thousands of runs (isolated SLDs) link in well under a second; with continuous
    joints, whose differences wrap, every end is compared instead.
    """
    if not runs:
        return ()
    ends = np.array([q[r.sld_ids[e]] for r in runs for e in (0, -1)])  # (2R, 6): head, tail, ...
    wraps = continuous is not None and bool(np.any(continuous))
    nearest = _brute_nearest(ends, continuous) if wraps else _tree_nearest(ends)
    used = np.zeros(len(runs), dtype=bool)
    used[0] = True
    ordered = [runs[0]]
    for _ in range(len(runs) - 1):
        k = nearest(q[ordered[-1].sld_ids[-1]], used)
        chosen = runs[k // 2]
        if k % 2 == 1:  # entered from its tail
            chosen = Run(chosen.segment, chosen.sld_ids[::-1].copy())
        used[k // 2] = True
        ordered.append(chosen)
    return tuple(ordered)


def _brute_nearest(ends: np.ndarray, continuous: np.ndarray | None):
    def nearest(pose: np.ndarray, used: np.ndarray) -> int:
        d = joint_differences(np.broadcast_to(pose, ends.shape), ends, continuous).sum(axis=1)
        d[np.repeat(used, 2)] = np.inf
        return int(np.argmin(d))
    return nearest


def _tree_nearest(ends: np.ndarray):
    """Nearest unused end by L1 distance; the tree is rebuilt over the unused ends whenever
    half of those it holds are used, so each query looks at few used ones."""
    state = {"ids": np.arange(len(ends)), "tree": cKDTree(ends), "picked": 0}

    def nearest(pose: np.ndarray, used: np.ndarray) -> int:
        ids = state["ids"]
        if 4 * state["picked"] > len(ids):  # each pick uses two ends: half the tree is used
            ids = np.flatnonzero(~np.repeat(used, 2))
            state["ids"], state["tree"], state["picked"] = ids, cKDTree(ends[ids]), 0
        state["picked"] += 1
        k = 8
        while True:
            k = min(k, len(ids))
            _, hits = state["tree"].query(pose, k=k, p=1)
            hits = np.atleast_1d(hits)
            free = hits[~used[ids[hits] // 2]]
            if len(free):
                return int(ids[free[0]])
            k *= 4
    return nearest
