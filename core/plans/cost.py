"""One cost model for every plan (paper section 4): a visiting order with the stream on or off
before each step goes in; travel, halts, joint movement, time and abrasive come out.

A plan visits m posed SLDs in ``order``; ``stream_on[k]`` says whether the stream stays on
over the step from ``order[k-1]`` to ``order[k]`` (``stream_on[0]`` is False: the first SLD
starts a run). Every run also pays one disc diameter 2μ of stream-on travel, the spot's pass
over its first disc, so an isolated SLD is never free. Timing:

- a stream-on step moves the spot at the spot speed, slower only if a joint would exceed its
  velocity limit (then that joint sets the pace);
- a stream-off step is a halt: the valve closes, the arm makes a synchronous joint-space move
  (each joint's rest-to-rest time-optimal trapezoid within its velocity and acceleration
  limits, all joints stretched to the slowest), the valve opens, and the new run's first-disc
  pass follows; each halt also costs ``halt_overhead``;
- abrasive flows only while the stream is on: blasting time × spot speed × abrasive per metre.

``stream_rule`` is the one rule for when the stream may stay on, for every plan alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sldseg.core.adjacency import PairSet
from sldseg.core.errors import SldsegError
from sldseg.core.params import Params
from sldseg.core.robot.joints import joint_differences
from sldseg.core.segments.graphs import criteria_of


class CostError(SldsegError):
    """A plan the cost model cannot evaluate (shapes, unposed SLDs, bad limits)."""


@dataclass(frozen=True)
class Rates:
    """What time and abrasive a plan costs: rates, halt overhead and the arm's limits
    (``PlanParams.rates`` makes one with the paper's defaults)."""

    radius: float
    """SLD radius μ (m): each run pays a first-disc pass of 2μ."""
    velocity_limit: np.ndarray
    """(6,) joint velocity limits (rad/s), the URDF's."""
    acceleration_limit: np.ndarray
    """(6,) joint acceleration limits (rad/s²)."""
    spot_speed: float
    """Blast-spot speed (m/s)."""
    abrasive_per_metre: float
    """Abrasive per metre of spot travel at the spot speed (kg/m)."""
    halt_overhead: float
    """Time added by each halt (s): valve closed, move, valve open."""
    configuration_change: float
    """A step moving any joint by more than this (rad) counts as a configuration change."""
    target_dose: float | None = None
    """The dose every plan is judged against (s/m²); None: the nominal 1 / (2μ v)."""

    def __post_init__(self) -> None:
        for name in ("radius", "spot_speed", "abrasive_per_metre"):
            if not getattr(self, name) > 0:
                raise CostError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not self.halt_overhead >= 0 or not self.configuration_change > 0:
            raise CostError("halt_overhead must be >= 0 and configuration_change > 0")
        if self.target_dose is not None and not (math.isfinite(self.target_dose) and self.target_dose > 0):
            raise CostError(f"target_dose must be a positive dose (s/m²) or None, got {self.target_dose!r}")
        for name in ("velocity_limit", "acceleration_limit"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (6,) or not np.all(v > 0):
                raise CostError(f"{name} must be 6 positive numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)

    @property
    def target(self) -> float:
        """The target dose (s/m²): ``target_dose``, or the mean dose 1 / (2μ v) of rows 2μ apart."""
        return 1.0 / (2.0 * self.radius * self.spot_speed) if self.target_dose is None else float(self.target_dose)

    @property
    def first_disc_s(self) -> float:
        """Time of a run's first-disc pass (s)."""
        return 2.0 * self.radius / self.spot_speed


@dataclass(frozen=True)
class PlanCost:
    """Everything a plan costs; every table, panel and file takes its numbers from here."""

    stream_on_travel_m: float
    """Spot travel with the stream on (m), each run's first-disc pass included."""
    stream_off_travel_m: float
    """Spot travel while halted (m): the straight line between the SLDs a halt joins."""
    halts: int
    """Stream-off steps."""
    runs: int
    """Stream-on passes (halts + 1 for a non-empty plan)."""
    joint_blasting_rad: np.ndarray
    """(6,) joint movement over stream-on steps (rad)."""
    joint_linking_rad: np.ndarray
    """(6,) joint movement over stream-off steps (rad)."""
    configuration_changes: int
    """Steps where some joint moves more than `Rates.configuration_change`."""
    blasting_time_s: float
    """Time with the stream on (s)."""
    linking_time_s: float
    """Time of the joint-space moves between runs (s)."""
    halt_time_s: float
    """halts × halt overhead (s)."""
    abrasive_kg: float
    """Abrasive used (kg)."""

    @property
    def cycle_time_s(self) -> float:
        """Blasting + linking + halt overheads (s)."""
        return self.blasting_time_s + self.linking_time_s + self.halt_time_s

    @property
    def joint_travel_rad(self) -> np.ndarray:
        """(6,) joint movement, blasting plus linking (rad): Table 3's rows."""
        return self.joint_blasting_rad + self.joint_linking_rad

    @property
    def joint_travel_total_rad(self) -> float:
        return float(self.joint_travel_rad.sum())


def stream_rule(a: np.ndarray, b: np.ndarray, centres: np.ndarray, normals: np.ndarray, q: np.ndarray,
                params: Params, continuous: np.ndarray | None = None, blocked: PairSet | None = None,
                sld_of: np.ndarray | None = None) -> np.ndarray:
    """(k,) bool: may the stream stay on over the steps a[k] → b[k]?

    Only when the spot stays on one surface (the two SLDs are joined in the geometric graphs d
    and p: centres within τd, mean centre-to-plane distance within τp), the nozzle does not
    sweep (no joint moves more than its τq) and, when ``params.separate_across_surfaces``, no
    other surface stands between them (the pair is not in ``blocked``, the partition test's
    cut pairs). centres, normals (n, 3); q (n, 6) rad. ``sld_of`` (n,): the SLD each point lies
    nearest, when the points are not SLDs (a pass plan's waypoints): ``blocked`` is judged by those.
    """
    if len(a) == 0:
        return np.zeros(0, dtype=bool)
    _, d, p, dq = criteria_of(centres, normals, q, a, b, continuous)
    if sld_of is not None:
        a, b = sld_of[a], sld_of[b]
    return _stream_on(a, b, d, p, dq, params, blocked)


def _stream_on(a, b, d, p, dq, params: Params, blocked: PairSet | None) -> np.ndarray:
    on = (d <= params.tau_d) & (p <= params.tau_p) & np.all(dq <= np.asarray(params.tau_q), axis=1)
    if blocked is not None and params.separate_across_surfaces and len(blocked):
        on &= ~blocked.contains(a, b)
    return on


def ptp_times(dq: np.ndarray, velocity_limit: np.ndarray, acceleration_limit: np.ndarray) -> np.ndarray:
    """(k,) s of synchronous rest-to-rest joint moves of |dq| (k, 6) rad: the slowest joint's
    time-optimal trapezoid (a triangle when the move is too short to reach full speed)."""
    d = np.abs(np.asarray(dq, dtype=np.float64).reshape(-1, 6))
    v, a = np.asarray(velocity_limit), np.asarray(acceleration_limit)
    full_speed = d >= v * v / a
    t = np.where(full_speed, d / v + v / a, 2.0 * np.sqrt(d / a))
    return t.max(axis=1, initial=0.0)


def blast_times(dist: np.ndarray, dq: np.ndarray, rates: Rates, speed: np.ndarray | None = None) -> np.ndarray:
    """(k,) s of stream-on steps: spot distance (k,) m at the spot speed (or each step's ``speed``
    (k,) m/s, a pass plan's), unless a joint of |dq| (k, 6) rad would exceed its velocity limit,
    which then sets the pace."""
    joint_bound = (np.abs(dq) / rates.velocity_limit).max(axis=1, initial=0.0)
    return np.maximum(np.asarray(dist) / (rates.spot_speed if speed is None else speed), joint_bound)


def step_times(dist: np.ndarray, dq: np.ndarray, on: np.ndarray, rates: Rates) -> np.ndarray:
    """(k,) s of each step: `blast_times` where the stream stays on; halt overhead, the
    joint-space move and the next run's first-disc pass where it is halted."""
    return _step_parts(dist, dq, on, rates)[0]


def _step_parts(dist: np.ndarray, dq: np.ndarray, on: np.ndarray, rates: Rates, speed: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`step_times` (k,) s, and its parts: the blasting times (k_on,) of the stream-on steps and
    the joint-space move times (k_off,) of the halted ones; ``speed`` (k,) m/s per step or None."""
    blast = blast_times(dist[on], dq[on], rates, None if speed is None else speed[on])
    link = ptp_times(dq[~on], rates.velocity_limit, rates.acceleration_limit)
    dt = np.empty(len(dist))
    dt[on], dt[~on] = blast, rates.halt_overhead + link + rates.first_disc_s
    return dt, blast, link


def order_step_times(order: np.ndarray, centres: np.ndarray, normals: np.ndarray, q: np.ndarray, params: Params,
                     rates: Rates, continuous: np.ndarray | None = None, blocked: PairSet | None = None) -> np.ndarray:
    """(m - 1,) s of the steps of ``order`` (m,), the stream on wherever `stream_rule` allows."""
    order = np.asarray(order, dtype=np.int64)
    if len(order) < 2:
        return np.zeros(0)
    dist, dq = _steps(order, centres, q, continuous)
    on = stream_rule(order[:-1], order[1:], centres, normals, q, params, continuous, blocked)
    return step_times(dist, dq, on, rates)


def timed_cost(order: np.ndarray, stream_on: np.ndarray, centres: np.ndarray, q: np.ndarray, rates: Rates,
               continuous: np.ndarray | None = None, vias: dict[int, np.ndarray] | None = None,
               speed: np.ndarray | None = None) -> tuple[np.ndarray, PlanCost]:
    """The trajectory's times and the cost of visiting ``order`` (m,) with ``stream_on`` (m,)
    bool, from one pass over its steps; centres (n, 3) m, q (n, 6) rad; ``speed`` (n,) m/s: the
    spot speed of the stream-on step into each point (a pass plan's), None: the rates'.

    ``vias``: halted step k (from ``order[k]`` to ``order[k + 1]``) → (v, 6) rad the via points of
    its link planned around the steel; such a link costs its rest-to-rest moves through them
    (`ptp_times` of each piece, each via an exact stop) and their joint movement.

    Times (m,) s are when the spot finishes each SLD, from the start: the first SLD at its
    first-disc pass, the last at the cycle time.
    """
    order, on = _check(order, stream_on, centres, q)
    if len(order) == 0:
        zero = np.zeros(6)
        return np.zeros(0), PlanCost(0.0, 0.0, 0, 0, zero, zero.copy(), 0, 0.0, 0.0, 0.0, 0.0)
    dist, dq = _steps(order, centres, q, continuous)
    on = on[1:]
    runs = int(len(order) - on.sum())
    halts = runs - 1
    dt, blast_dt, link_dt = _step_parts(dist, dq, on, rates, None if speed is None else np.asarray(speed)[order[1:]])
    if vias:
        dq, dt, link_dt = dq.copy(), dt.copy(), link_dt.copy()
        halted = np.flatnonzero(~on)
        for k, v in vias.items():
            if not (0 <= k < len(on)) or on[k]:
                raise CostError(f"via points given for step {k}, which is not a halt of the plan")
            corners = np.vstack([q[order[k]], np.asarray(v, dtype=np.float64).reshape(-1, 6), q[order[k + 1]]])
            pieces = joint_differences(corners[:-1], corners[1:], continuous)
            move = float(ptp_times(pieces, rates.velocity_limit, rates.acceleration_limit).sum())
            dq[k] = pieces.sum(axis=0)
            dt[k] += move - link_dt[np.searchsorted(halted, k)]
            link_dt[np.searchsorted(halted, k)] = move
    blasting = float(blast_dt.sum()) + runs * rates.first_disc_s
    cost = PlanCost(
        stream_on_travel_m=float(dist[on].sum()) + runs * 2.0 * rates.radius,
        stream_off_travel_m=float(dist[~on].sum()),
        halts=halts,
        runs=runs,
        joint_blasting_rad=dq[on].sum(axis=0),
        joint_linking_rad=dq[~on].sum(axis=0),
        configuration_changes=int(np.count_nonzero(dq.max(axis=1, initial=0.0) > rates.configuration_change)),
        blasting_time_s=blasting,
        linking_time_s=float(link_dt.sum()),
        halt_time_s=halts * rates.halt_overhead,
        abrasive_kg=blasting * rates.spot_speed * rates.abrasive_per_metre,
    )
    return rates.first_disc_s + np.concatenate([[0.0], np.cumsum(dt)]), cost


def plan_cost(order: np.ndarray, stream_on: np.ndarray, centres: np.ndarray, q: np.ndarray, rates: Rates,
              continuous: np.ndarray | None = None, vias: dict[int, np.ndarray] | None = None) -> PlanCost:
    """The cost of visiting ``order`` (m,) with ``stream_on`` (m,) bool (`timed_cost` without the times)."""
    return timed_cost(order, stream_on, centres, q, rates, continuous, vias)[1]


def step_cost_matrix(ids: np.ndarray, centres: np.ndarray, normals: np.ndarray, q: np.ndarray, params: Params,
                     rates: Rates, continuous: np.ndarray | None = None, block: int = 512,
                     blocked: PairSet | None = None) -> np.ndarray:
    """(k, k) s: `step_times` between every two SLDs of ``ids`` (k,), the stream on where
    `stream_rule` allows; symmetric, zero diagonal. A path's summed cost plus one first-disc
    pass is its cycle time. Built in row blocks to bound memory."""
    ids = np.asarray(ids, dtype=np.int64)
    k = len(ids)
    out = np.zeros((k, k))
    for start in range(0, k, block):
        rows = ids[start:start + block]
        a, b = np.repeat(rows, k), np.tile(ids, len(rows))
        _, d, p, dq = criteria_of(centres, normals, q, a, b, continuous)
        on = _stream_on(a, b, d, p, dq, params, blocked)
        out[start:start + len(rows)] = step_times(d, dq, on, rates).reshape(len(rows), k)
    np.fill_diagonal(out, 0.0)
    return np.maximum(out, out.T)  # both directions cost the same; max guards rounding


def _steps(order: np.ndarray, centres: np.ndarray, q: np.ndarray, continuous) -> tuple[np.ndarray, np.ndarray]:
    dist = np.linalg.norm(np.diff(centres[order], axis=0), axis=1)
    return dist, joint_differences(q[order[:-1]], q[order[1:]], continuous)


def _check(order, stream_on, centres, q) -> tuple[np.ndarray, np.ndarray]:
    order = np.asarray(order, dtype=np.int64).reshape(-1)
    on = np.asarray(stream_on, dtype=bool).reshape(-1)
    if on.shape != order.shape:
        raise CostError(f"order and stream_on must have one entry per step, got {order.shape} and {on.shape}")
    if len(order) and on[0]:
        raise CostError("stream_on[0] must be False: the first SLD starts a run")
    if len(order) and (order.min() < 0 or order.max() >= len(centres)):
        raise CostError("order names SLDs that do not exist")
    if len(np.unique(order)) != len(order):
        raise CostError("order visits some SLD twice")
    if not np.isfinite(np.asarray(q)[order]).all():
        raise CostError("every SLD of a plan needs a finite pose")
    return order, on
