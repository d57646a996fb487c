"""Blasting order and its cost, before and after segmentation (paper section 4, Tables 2, 3).

Before segmentation the paper blasts every SLD in one boustrophedon over the map, the stream
never halted. After, each segment gets its own boustrophedon, isolated SLDs are blasted one by
one, and the runs are linked with the stream halted. Linking moves are fast and carry no
abrasive, so blast-spot travel counts only moves inside a run; joint movement counts both,
reported apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.graphs import joint_differences
from core.segment import ISOLATED


class PlanError(ValueError):
    """Inputs the planner cannot use."""


@dataclass(frozen=True)
class PlanParams:
    """Row layout of the boustrophedon and the blasting rates of the paper's section 4."""

    row_spacing: float | None = None
    """Distance between boustrophedon rows (m); None tries 1.5μ and 2μ (a blast-spot
    diameter) and keeps the shorter path."""
    spot_speed: float = 0.030
    """Blast-spot speed over the surface (m/s): 30 mm/s for a mid-range nozzle."""
    abrasive_per_metre: float = 0.5
    """Abrasive (garnet) used per metre of spot travel (kg/m)."""

    def __post_init__(self) -> None:
        for name in ("spot_speed", "abrasive_per_metre"):
            if not getattr(self, name) > 0:
                raise PlanError(f"{name} must be positive, got {getattr(self, name)!r}")
        if self.row_spacing is not None and not self.row_spacing > 0:
            raise PlanError(f"row_spacing must be positive, got {self.row_spacing!r}")


@dataclass(frozen=True)
class Run:
    """One stream-on pass: a segment's boustrophedon or a single isolated SLD."""

    segment: int
    """Segment label, or ISOLATED (-1)."""
    sld_ids: np.ndarray
    """(k,) int64 SLDs in blasting order."""


@dataclass(frozen=True)
class Metrics:
    """Cost of a blasting order: the paper's Table 2 (travel) and Table 3 (joints)."""

    blast_travel_m: float
    """Blast-spot travel with the stream on (m)."""
    joint_blasting_rad: np.ndarray
    """(6,) joint movement with the stream on (rad)."""
    joint_linking_rad: np.ndarray
    """(6,) joint movement between runs, stream halted (rad)."""
    stream_halts: int
    """Times the stream is halted to move to the next run."""
    blast_time_s: float
    """Blasting time at the spot speed (s)."""
    abrasive_kg: float
    """Abrasive used (kg)."""

    @property
    def joint_travel_rad(self) -> np.ndarray:
        """(6,) total joint movement, blasting plus linking (rad): Table 3's rows."""
        return self.joint_blasting_rad + self.joint_linking_rad

    @property
    def joint_travel_total_rad(self) -> float:
        return float(self.joint_travel_rad.sum())


@dataclass(frozen=True)
class Plan:
    """The blasting order after segmentation and the paper's baseline order before it."""

    runs: tuple[Run, ...]
    """Runs in execution order."""
    baseline: np.ndarray
    """(m,) int64 every posed SLD in the single boustrophedon of the baseline."""
    before: Metrics
    after: Metrics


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


def plan_blasting(centres: np.ndarray, q: np.ndarray, labels: np.ndarray, radius: float,
                  params: PlanParams = PlanParams(), continuous: np.ndarray | None = None) -> Plan:
    """Order the posed SLDs before and after segmentation and cost both orders.

    centres: (n, 3) m; q: (n, 6) rad; labels: (n,) from ``core.segment`` (segments 0..,
    ISOLATED, NO_POSE: the last are left out); radius: μ (m), for the default row spacing.
    """
    centres = np.asarray(centres, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    if centres.shape != (len(labels), 3) or q.shape != (len(labels), 6):
        raise PlanError(f"centres (n, 3), q (n, 6) and labels (n,) must agree, got "
                        f"{centres.shape}, {q.shape}, {labels.shape}")
    posed = np.flatnonzero(labels >= ISOLATED)
    if not np.isfinite(q[posed]).all():
        raise PlanError("every SLD with a segment label needs a finite pose")
    spacings = (1.5 * radius, 2.0 * radius) if params.row_spacing is None else (params.row_spacing,)

    baseline = shortest_boustrophedon(centres, posed, spacings)
    runs = [Run(int(s), shortest_boustrophedon(centres, np.flatnonzero(labels == s), spacings))
            for s in range(int(labels.max(initial=-1)) + 1)]
    runs += [Run(ISOLATED, np.array([k])) for k in np.flatnonzero(labels == ISOLATED)]
    ordered = link_runs(runs, q, continuous)
    return Plan(
        runs=ordered,
        baseline=baseline,
        before=cost((Run(-1, baseline),) if len(baseline) else (), centres, q, params, continuous),
        after=cost(ordered, centres, q, params, continuous),
    )


def link_runs(runs: list[Run], q: np.ndarray, continuous: np.ndarray | None = None) -> tuple[Run, ...]:
    """Order runs greedily so each linking move is the shortest joint move available.

    Starts with the first run (the largest segment); each next run is the remaining one whose
    first or last pose is nearest (summed absolute joint difference) to the current last pose,
    reversed when entered from its end.
    """
    if not runs:
        return ()
    remaining = list(range(1, len(runs)))
    heads = np.array([q[r.sld_ids[0]] for r in runs])
    tails = np.array([q[r.sld_ids[-1]] for r in runs])
    ordered = [runs[0]]
    exit_pose = tails[0]
    while remaining:
        cand = np.array(remaining)
        to_head = joint_differences(np.broadcast_to(exit_pose, heads[cand].shape), heads[cand], continuous).sum(axis=1)
        to_tail = joint_differences(np.broadcast_to(exit_pose, tails[cand].shape), tails[cand], continuous).sum(axis=1)
        k = int(np.argmin(np.minimum(to_head, to_tail)))
        chosen = runs[cand[k]]
        if to_tail[k] < to_head[k]:
            chosen = Run(chosen.segment, chosen.sld_ids[::-1].copy())
        ordered.append(chosen)
        exit_pose = q[chosen.sld_ids[-1]]
        remaining.pop(k)
    return tuple(ordered)


def cost(runs: tuple[Run, ...] | list[Run], centres: np.ndarray, q: np.ndarray, params: PlanParams = PlanParams(),
         continuous: np.ndarray | None = None) -> Metrics:
    """Metrics of executing ``runs`` in order: stream on inside a run, halted between runs."""
    travel = 0.0
    blasting = np.zeros(6)
    linking = np.zeros(6)
    previous_end = None
    for run in runs:
        ids = run.sld_ids
        travel += float(np.linalg.norm(np.diff(centres[ids], axis=0), axis=1).sum())
        blasting += joint_differences(q[ids[:-1]], q[ids[1:]], continuous).sum(axis=0)
        if previous_end is not None:
            linking += joint_differences(q[[previous_end]], q[[ids[0]]], continuous)[0]
        previous_end = ids[-1]
    return Metrics(
        blast_travel_m=travel,
        joint_blasting_rad=blasting,
        joint_linking_rad=linking,
        stream_halts=max(len(runs) - 1, 0),
        blast_time_s=travel / params.spot_speed,
        abrasive_kg=travel * params.abrasive_per_metre,
    )
