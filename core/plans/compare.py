"""Two results side by side: a pinned result's metrics and the current one's, and the settings
that differ between them, as rows and as a Markdown table (the app's Compare panel).

Both columns come from one definition: ``metric_values`` of a ``Snapshot``, whose numbers are
``plan_metrics`` of the plan (what the Metrics panel shows) and the coverage summary; settings
likewise from ``setting_values``. A pinned column is never computed any other way.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from sldseg.core.params import Params
from sldseg.core.plans.formats.plan_file import plan_metrics
from sldseg.core.plans.plan import PLAN_TITLES
from sldseg.core.robot.task import TaskParams

Value = float | int | bool | str | None
"""A compared value: a number in its row's unit, a flag, a name, or None (not computed yet)."""


class Quantity(NamedTuple):
    """One named value of a snapshot, in ``unit``, shown to ``digits`` decimals."""

    name: str
    unit: str
    digits: int
    value: Value


@dataclass(frozen=True)
class Snapshot:
    """What is compared of one result: the Metrics panel's numbers and the settings behind them."""

    metrics: dict
    """``plan_metrics`` of the result's plan."""
    coverage: dict | None
    """``CoverageReport.summary()`` of it, None until the optimised plans' coverage is computed."""
    counts: dict[str, int]
    """``n_slds``, ``n_posed``, ``n_segments``, ``n_isolated``."""
    params: Params
    task: TaskParams
    T_world_base: np.ndarray
    """(4, 4) robot base in the cloud's frame."""


def snapshot(result: Any, task: TaskParams, T_world_base: np.ndarray) -> Snapshot:
    """The snapshot of a ``core.pipeline.Result`` computed with ``task`` at base ``T_world_base`` (4, 4)."""
    counts = {"n_slds": len(result.slds), "n_posed": int(result.poses.ok.sum()),
              "n_segments": result.n_segments, "n_isolated": result.n_isolated}
    return Snapshot(plan_metrics(result.plan), None if result.coverage is None else result.coverage.summary(),
                    counts, result.params, task, np.array(T_world_base, dtype=np.float64))


@dataclass(frozen=True)
class Row:
    """One line of the comparison: a setting or a metric, pinned and current, in ``unit``."""

    kind: str
    """"setting" or "metric"."""
    name: str
    unit: str
    digits: int
    pinned: Value
    current: Value

    @property
    def difference(self) -> float | None:
        """current − pinned (in ``unit``) where both are numbers, else None."""
        if _number(self.pinned) and _number(self.current):
            return self.current - self.pinned
        return None

    @property
    def changed(self) -> bool:
        return self.pinned != self.current


def _number(v: Value) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _joints(m: dict) -> float:
    """Joint movement (rad), blasting plus linking, summed over the joints of a ``metrics_document``."""
    return float(sum(m["joint_blasting_rad"]) + sum(m["joint_linking_rad"]))


def metric_values(s: Snapshot) -> list[Quantity]:
    """The compared metrics of ``s``: its counts, the exported plan's Table 2 and 3 figures and what
    it saves against (a), one boustrophedon, and its blast coverage (None until computed)."""
    before, after, c, n = s.metrics["before"], s.metrics["after"], s.coverage, s.counts

    def saved(key: str, scale: float = 1.0) -> float:
        return (before[key] - after[key]) / scale

    def share(key: str) -> float | None:
        return None if c is None else 100.0 * c[key]

    default = s.metrics["default"]
    return [
        Quantity("segments", "", 0, n["n_segments"]),
        Quantity("isolated SLDs", "", 0, n["n_isolated"]),
        Quantity("SLDs", "", 0, n["n_slds"]),
        Quantity("SLDs with a pose", "", 0, n["n_posed"]),
        Quantity("exported plan", "", 0, PLAN_TITLES.get(default, default).split()[0]
                 + ("" if s.metrics.get("optimised", True) else " (not optimised yet)")),
        Quantity("cycle time", "min", 2, after["cycle_time_s"] / 60.0),
        Quantity("cycle time saved vs (a)", "min", 2, saved("cycle_time_s", 60.0)),
        Quantity("stream-on travel", "m", 2, after["stream_on_travel_m"]),
        Quantity("stream-on travel saved", "m", 2, saved("stream_on_travel_m")),
        Quantity("blasting time", "min", 2, after["blasting_time_s"] / 60.0),
        Quantity("blasting time saved", "min", 2, saved("blasting_time_s", 60.0)),
        Quantity("abrasive", "kg", 2, after["abrasive_kg"]),
        Quantity("abrasive saved", "kg", 2, saved("abrasive_kg")),
        Quantity("stream halts", "", 0, after["halts"]),
        Quantity("joint movement", "rad", 1, _joints(after)),
        Quantity("joint movement saved", "rad", 1, _joints(before) - _joints(after)),
        Quantity("configuration changes", "", 0, after["configuration_changes"]),
        Quantity("maintained area", "m²", 2, None if c is None else c["maintained_area_m2"]),
        Quantity("coverage on target", "%", 1, share("share_ok")),
        Quantity("coverage under target", "%", 1, share("share_under")),
        Quantity("coverage over 2× target", "%", 1, share("share_over")),
        Quantity("overspray", "%", 1, share("overspray")),
    ]


#: Display of a settings field: label, unit, digits, factor from SI (None: shown as it is).
PARAM_LABELS = {
    "radius": ("μ radius", "mm", 0, 1000.0), "n_min": ("n_min", "points", 0, None),
    "tau_theta": ("τθ normals", "°", 1, math.degrees(1.0)), "tau_d": ("τd centres", "m", 3, 1.0),
    "tau_p": ("τp planes", "m", 3, 1.0), "combine": ("combined graphs", "", 0, None),
    "separate_across_surfaces": ("separate across surfaces", "", 0, None),
    "min_planarity": ("min planarity", "ratio", 2, 1.0), "plane_tolerance": ("plane tolerance", "m", 3, 1.0),
    "seed_attempts": ("seed attempts", "", 0, None), "seed": ("seed", "", 0, None),
    "dose": ("target dose", "× 1/2μv", 2, 1.0),
}
TASK_LABELS = {
    "standoff_min": ("stand-off min", "m", 3, 1.0), "standoff_nominal": ("stand-off nominal", "m", 3, 1.0),
    "standoff_max": ("stand-off max", "m", 3, 1.0), "max_angle": ("max incidence", "°", 1, math.degrees(1.0)),
    "clearance": ("clearance", "m", 3, 1.0), "aim_tolerance": ("aim tolerance", "m", 3, 1.0),
    "stream_radius": ("stream radius", "m", 3, 1.0), "stream_ignore_radius": ("stream ignored within", "m", 3, 1.0),
}


def _field_values(obj: Any, labels: dict) -> list[Quantity]:
    """Every init field of the dataclass ``obj`` as quantities (τq one per joint); fields
    without a label are shown under their own name, as they are."""
    out = []
    for f in dataclasses.fields(obj):
        if not f.init:
            continue
        v = getattr(obj, f.name)
        name, unit, digits, factor = labels.get(f.name, (f.name, "", 3, None))
        if f.name == "tau_q":
            out += [Quantity(f"τq{k} joint {k}", "°", 1, math.degrees(t)) for k, t in enumerate(v, start=1)]
        elif f.name == "combine":
            out.append(Quantity(name, unit, digits, " + ".join(v)))
        elif f.name == "plane_tolerance" and v is None:
            out.append(Quantity(name, unit, digits, "= μ"))
        else:
            out.append(Quantity(name, unit, digits, v * factor if factor is not None and _number(v) else v))
    return out


def base_values(T_world_base: np.ndarray) -> list[Quantity]:
    """The base pose (4, 4) as position (m) and Z-Y-X Euler angles yaw, pitch, roll (°)."""
    T = np.asarray(T_world_base, dtype=np.float64)
    R = T[:3, :3]
    yaw = math.degrees(math.atan2(R[1, 0], R[0, 0]))
    pitch = math.degrees(math.asin(float(np.clip(-R[2, 0], -1.0, 1.0))))
    roll = math.degrees(math.atan2(R[2, 1], R[2, 2]))
    position = [Quantity(f"base {axis}", "m", 3, float(x)) for axis, x in zip("xyz", T[:3, 3])]
    return position + [Quantity("base yaw", "°", 1, yaw), Quantity("base pitch", "°", 1, pitch),
                       Quantity("base roll", "°", 1, roll)]


def setting_values(s: Snapshot) -> list[Quantity]:
    """Every setting of ``s``: each Params field, each TaskParams field, the base pose."""
    return _field_values(s.params, PARAM_LABELS) + _field_values(s.task, TASK_LABELS) + base_values(s.T_world_base)


def compare_rows(pinned: Snapshot, current: Snapshot) -> list[Row]:
    """The settings that differ between the two snapshots, then every metric of both."""
    def rows(kind: str, a: list[Quantity], b: list[Quantity]) -> list[Row]:
        return [Row(kind, x.name, x.unit, x.digits, x.value, y.value) for x, y in zip(a, b, strict=True)]

    changed = [r for r in rows("setting", setting_values(pinned), setting_values(current)) if r.changed]
    return changed + rows("metric", metric_values(pinned), metric_values(current))


def _shown(v: Value, digits: int) -> str:
    if v is None:
        return "…"
    if isinstance(v, (bool, np.bool_)):
        return "on" if v else "off"
    if isinstance(v, (int, np.integer)):
        return f"{v:,}"
    if isinstance(v, (float, np.floating)):
        return f"{v:,.{digits}f}"
    return str(v)


def change_text(row: Row) -> str:
    """The change column: "" where nothing changed, the signed difference of numbers, else "changed"."""
    if not row.changed:
        return ""
    d = row.difference
    if d is None:
        return "changed"
    return f"{d:+,}" if isinstance(d, (int, np.integer)) else f"{d:+,.{row.digits}f}"


def compare_table(rows: list[Row]) -> str:
    """Markdown of ``compare_rows``: setting/metric | pinned | current | change, settings first."""
    lines = ["| setting / metric | pinned | current | change |", "|---|---:|---:|---:|"]
    settings = [r for r in rows if r.kind == "setting"]
    if not settings:
        lines.append("| *no setting changed* | | | |")
    for r in rows:
        name = f"{r.name} ({r.unit})" if r.unit else r.name
        name = f"**{name}**" if r.kind == "setting" else name
        lines.append(f"| {name} | {_shown(r.pinned, r.digits)} | {_shown(r.current, r.digits)} | {change_text(r)} |")
    return "\n".join(lines)
