"""A small declarative checker for plan files: each ``Check`` takes a value and where it sits
("runs[3].q[2]") and raises ``SchemaError`` naming that place if the value does not fit.

Combinators (``integer``, ``number``, ``vector``, ``array``, ``record`` ...) build the layout of
``plan.json`` in ``plan_schema``; what a layout cannot say (joint limits read from the plan itself,
equal lengths within a run, times that increase, SLD ids in range, and unique outside pass runs) is
checked by ``check_plan`` in code. ``check_tree`` runs first: without recursion it bounds the nesting and
finds any non-finite number anywhere, so no later check recurses deeper than the layout.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from datetime import datetime
from typing import Any

from sldseg.core.errors import SldsegError

Check = Callable[[Any, str], None]

MAX_DEPTH = 32
"""Deepest nesting a plan file may have (plan.json needs 5)."""
N_JOINTS = 6
"""Joints per pose: waypoints.csv has columns q1..q6."""
LIMIT_TOLERANCE = 1e-6
"""How far (rad) a recorded joint angle may sit outside the recorded limits (rounding)."""
SHA256 = re.compile(r"[0-9a-f]{64}")


class SchemaError(SldsegError):
    """A value in a plan file that does not fit its layout; ``where`` names it."""

    def __init__(self, where: str, message: str):
        super().__init__(f"{where or 'the document'}: {message}")
        self.where = where


def at(where: str, key: str | int) -> str:
    """The place of ``key`` inside ``where``: ``a.b``, ``a[3]``."""
    if isinstance(key, int):
        return f"{where}[{key}]"
    return f"{where}.{key}" if where else key


def check_tree(value: Any, max_depth: int = MAX_DEPTH) -> None:
    """Refuse nesting deeper than ``max_depth`` and any NaN or infinity, iteratively."""
    stack = [(value, "", 0)] if isinstance(value, (dict, list)) else []
    while stack:
        node, where, depth = stack.pop()
        if depth >= max_depth:
            raise SchemaError(where, f"nested deeper than {max_depth} levels")
        for key, v in node.items() if isinstance(node, dict) else enumerate(node):
            if isinstance(v, (dict, list)):
                stack.append((v, at(where, key), depth + 1))
            elif isinstance(v, float) and not math.isfinite(v):
                raise SchemaError(at(where, key), f"{v} is not a finite number")


def _kind(v: Any) -> str:
    return "null" if v is None else type(v).__name__


def integer(minimum: int | None = None, maximum: int | None = None) -> Check:
    """An int (not a bool, not 2.0) within ``[minimum, maximum]``."""
    def check(v: Any, where: str) -> None:
        if type(v) is not int:
            raise SchemaError(where, f"expected an integer, found {_kind(v)} {v!r:.40}")
        _within(v, minimum, maximum, where)
    return check


def number(minimum: float | None = None, maximum: float | None = None) -> Check:
    """A finite int or float (not a bool) within ``[minimum, maximum]``."""
    def check(v: Any, where: str) -> None:
        if type(v) not in (int, float):
            raise SchemaError(where, f"expected a number, found {_kind(v)} {v!r:.40}")
        if not math.isfinite(v):
            raise SchemaError(where, f"{v} is not a finite number")
        _within(v, minimum, maximum, where)
    return check


def _within(v: float, minimum: float | None, maximum: float | None, where: str) -> None:
    if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        bounds = f"[{minimum}, {maximum}]" if minimum is not None and maximum is not None else (
            f"below {minimum}" if minimum is not None else f"above {maximum}")
        raise SchemaError(where, f"{v!r:.40} outside {bounds}" if "[" in bounds else f"{v!r:.40} is {bounds}")


def string(choices: tuple[str, ...] | None = None, pattern: re.Pattern | None = None) -> Check:
    """A str, one of ``choices`` or matching ``pattern`` if given."""
    def check(v: Any, where: str) -> None:
        if type(v) is not str:
            raise SchemaError(where, f"expected a string, found {_kind(v)} {v!r:.40}")
        if choices is not None and v not in choices:
            raise SchemaError(where, f"{v!r:.40} is not one of {list(choices)}")
        if pattern is not None and not pattern.fullmatch(v):
            raise SchemaError(where, f"{v!r:.80} is not of the form {pattern.pattern}")
    return check


def boolean() -> Check:
    """True or False."""
    def check(v: Any, where: str) -> None:
        if type(v) is not bool:
            raise SchemaError(where, f"expected true or false, found {_kind(v)} {v!r:.40}")
    return check


def timestamp() -> Check:
    """An ISO 8601 date and time with its UTC offset."""
    def check(v: Any, where: str) -> None:
        string()(v, where)
        try:
            stamp = datetime.fromisoformat(v.replace("Z", "+00:00"))
        except ValueError:
            raise SchemaError(where, f"{v!r:.40} is not an ISO 8601 time") from None
        if stamp.utcoffset() is None:
            raise SchemaError(where, f"{v!r:.40} has no time zone")
    return check


def anything() -> Check:
    """Any value (``check_tree`` has bounded it already)."""
    return lambda v, where: None


def nullable(inner: Check) -> Check:
    """None or a value ``inner`` accepts."""
    def check(v: Any, where: str) -> None:
        if v is not None:
            inner(v, where)
    return check


def array(item: Check, length: int | None = None) -> Check:
    """A list (of exactly ``length`` items if given) whose every item ``item`` accepts."""
    def check(v: Any, where: str) -> None:
        if type(v) is not list:
            raise SchemaError(where, f"expected a list, found {_kind(v)} {v!r:.40}")
        if length is not None and len(v) != length:
            raise SchemaError(where, f"expected {length} items, found {len(v)}")
        for k, x in enumerate(v):
            item(x, at(where, k))
    return check


def vector(length: int, minimum: float | None = None) -> Check:
    """A list of ``length`` finite numbers (each at least ``minimum`` if given)."""
    low = -math.inf if minimum is None else minimum
    return bounded_vector([low] * length, [math.inf] * length)


def bounded_vector(lower: list[float], upper: list[float], tolerance: float = 0.0) -> Check:
    """A list of finite numbers, item k within ``[lower[k], upper[k]]`` (give or take ``tolerance``)."""
    lows, highs = [lo - tolerance for lo in lower], [hi + tolerance for hi in upper]
    items = [number(None if lo == -math.inf else lo, None if hi == math.inf else hi) for lo, hi in zip(lows, highs)]
    slow = array(anything(), len(items))

    def check(v: Any, where: str) -> None:
        if (type(v) is list and len(v) == len(items) and all(type(x) is float or type(x) is int for x in v)
                and all(lo <= x <= hi for lo, x, hi in zip(lows, v, highs))):
            return  # the common case, without building a place per item (inf and NaN fail the bounds)
        slow(v, where)
        for k, (x, item) in enumerate(zip(v, items)):
            item(x, at(where, k))
    return check


def record(required: dict[str, Check], optional: dict[str, Check] | None = None) -> Check:
    """A dict holding every ``required`` key, each value fitting its check; other keys are allowed
    (later versions may add some) but those in ``optional`` must fit theirs when present."""
    optional = optional or {}

    def check(v: Any, where: str) -> None:
        if type(v) is not dict:
            raise SchemaError(where, f"expected an object, found {_kind(v)} {v!r:.40}")
        missing = [k for k in required if k not in v]
        if missing:
            raise SchemaError(where, f"missing {missing}")
        for key, inner in (*required.items(), *optional.items()):
            if key in v:
                inner(v[key], at(where, key))
    return check


def mapping(value: Check) -> Check:
    """A dict from strings to values ``value`` accepts."""
    def check(v: Any, where: str) -> None:
        record({})(v, where)
        for key, x in v.items():
            value(x, at(where, key))
    return check


def metrics_schema() -> Check:
    """One plan's cost (``plan_file.metrics_document``)."""
    amount, count, per_joint = number(0), integer(0), vector(N_JOINTS, 0)
    return record({"cycle_time_s": amount, "stream_on_travel_m": amount, "stream_off_travel_m": amount,
                   "halts": count, "runs": count, "joint_blasting_rad": per_joint, "joint_linking_rad": per_joint,
                   "joint_travel_total_rad": amount, "configuration_changes": count, "blasting_time_s": amount,
                   "linking_time_s": amount, "halt_time_s": amount, "abrasive_kg": amount},
                  {"coverage": record({}, {"maintained_area_m2": amount, "share_ok": number(0, 1),
                                           "share_under": number(0, 1), "share_over": number(0, 1),
                                           "dose_median": amount, "overspray": number(0, 1)})})


def robot_schema() -> Check:
    """The robot a plan was made for, its joint limits included."""
    return record({"joint_names": array(string(), N_JOINTS), "T_world_base": array(vector(4), 4),
                   "lower_rad": vector(N_JOINTS), "upper_rad": vector(N_JOINTS)},
                  {"urdf": string(), "tool_frame": string(), "velocity_limit_rad_s": vector(N_JOINTS, 0)})


#: Largest count or index a plan may hold: far above any real plan, and exact in a float and an int64,
#: so no id overflows the arrays it indexes (an SLD id of 10**30 used to end in a traceback).
MAX_COUNT = 2**53
#: Least value of a rate a plan divides by (a spot speed, a joint's speed or acceleration limit, μ).
LEAST_RATE = 1e-6


def run_schema(lower: list[float], upper: list[float]) -> Check:
    """One run of the plan; its poses within the joint limits ``lower``/``upper``."""
    return record({"run": integer(0, MAX_COUNT), "kind": string(("segment", "isolated", "pass")),
                   "segment": integer(-1, MAX_COUNT), "sld_ids": array(integer(0, MAX_COUNT)),
                   "centres": array(vector(3)), "normals": array(vector(3)),
                   "q": array(bounded_vector(lower, upper, LIMIT_TOLERANCE)), "t_s": array(number(0))})


def plan_schema(lower: list[float], upper: list[float]) -> Check:
    """The layout of ``plan.json`` (version 3) for a robot with joint limits ``lower``/``upper``."""
    count, positive, rate = integer(0, MAX_COUNT), number(0), number(LEAST_RATE)
    digest = string(pattern=re.compile(f"(?:{SHA256.pattern})?"))
    rates = record({"radius_m": number(LEAST_RATE, 10.0), "spot_speed_m_s": rate, "abrasive_per_metre_kg_m": positive,
                    "halt_overhead_s": positive, "configuration_change_rad": positive, "target_dose_s_m2": rate,
                    "velocity_limit_rad_s": vector(N_JOINTS, LEAST_RATE),
                    "acceleration_limit_rad_s2": vector(N_JOINTS, LEAST_RATE)})
    metrics = record({"default": string(), "plans": mapping(metrics_schema()), "before": metrics_schema(),
                      "after": metrics_schema()}, {"optimised": boolean(), "why": string()})
    return record(
        {"format": string(), "version": integer(), "n_points": count, "n_slds": count, "n_with_pose": count,
         "n_segments": count, "n_isolated": count, "params": record({}), "robot": robot_schema(),
         "runs": array(run_schema(lower, upper)), "baseline_order": array(count), "metrics": metrics},
        {"units": mapping(string()), "task": record({}), "created": timestamp(),
         "cloud": record({}, {"file": string(), "n_points": count, "sha256": digest}),
         "without_pose": array(record({"sld_id": count, "status": string()})), "rates": rates,
         "waypoints": record({"file": string(), "sha256": string(pattern=SHA256), "rows": count}),
         "coverage": coverage_schema(), "campaign_sld_ids": array(count),
         "links": array(record({"start": integer(-1, MAX_COUNT), "end": integer(-1, MAX_COUNT),
                                "q": array(bounded_vector(lower, upper, LIMIT_TOLERANCE))})),
         "motion_check": record({})})


def coverage_schema() -> Check:
    """The ``coverage`` summary of a plan (``sldseg.core.plans.coverage.CoverageReport.summary``)."""
    share, count, positive = number(0, 1), integer(0), number(0)
    group = record({"segment": integer(), "n_points": count, "area_m2": positive, "share_ok": share,
                    "share_under": share, "share_over": share, "overspray": share, "blasting_s": positive})
    return record({"spot": string(), "sigma_m": positive, "target_dose_s_m2": positive, "n_points": count,
                   "n_maintained": count, "share_ok": share, "share_under": share, "share_over": share,
                   "overspray": share, "groups": array(group)},
                  {"maintained_area_m2": positive, "dose_median": positive, "dose_p05": positive,
                   "blasting_s": positive, "n_without_sld": count, "n_unposed": count})


def check_plan(document: Any) -> None:
    """Refuse a plan document that does not fit ``plan_schema`` or contradicts itself."""
    check_tree(document)
    record({"robot": robot_schema()})(document, "")
    robot = document["robot"]
    for k, (lo, hi) in enumerate(zip(robot["lower_rad"], robot["upper_rad"])):
        if lo > hi:
            raise SchemaError(f"robot.upper_rad[{k}]", f"{hi} below lower_rad[{k}] {lo}")
    plan_schema(robot["lower_rad"], robot["upper_rad"])(document, "")
    _check_runs(document["runs"], document["n_slds"])
    for where, ids in (("baseline_order", document["baseline_order"]),
                       ("without_pose", [w["sld_id"] for w in document.get("without_pose", [])])):
        _check_ids(ids, document["n_slds"], where)
    _check_links(document.get("links", []), sum(len(r["sld_ids"]) for r in document["runs"]))
    if "campaign_sld_ids" in document and len(document["campaign_sld_ids"]) != document["n_slds"]:
        raise SchemaError("campaign_sld_ids", f"{len(document['campaign_sld_ids'])} ids for n_slds "
                                              f"{document['n_slds']}")
    metrics = document["metrics"]
    if metrics["default"] not in metrics["plans"]:
        raise SchemaError("metrics.default", f"{metrics['default']!r:.40} is not one of metrics.plans")
    for key in ("n_with_pose", "n_isolated"):
        if document[key] > document["n_slds"]:
            raise SchemaError(key, f"{document[key]} exceeds n_slds {document['n_slds']}")


def _check_links(links: list[dict], n: int) -> None:
    """Each planned link joins two positions of the n waypoints in execution order (-1: HOME) where
    the program makes a joint-space move: from HOME to the first, between neighbours, to HOME."""
    seen = set()
    for k, link in enumerate(links):
        a, b = link["start"], link["end"]
        if not ((a, b) == (-1, 0) or (a, b) == (n - 1, -1) or (0 <= a < n - 1 and b == a + 1)):
            raise SchemaError(at("links", k), f"a link from {a} to {b} does not join neighbours of {n} waypoints")
        if (a, b) in seen:
            raise SchemaError(at("links", k), f"a second link from {a} to {b}")
        seen.add((a, b))


def _check_runs(runs: list[dict], n_slds: int) -> None:
    seen: set[int] = set()
    previous = -math.inf
    for k, run in enumerate(runs):
        where = at("runs", k)
        if run["run"] != k:
            raise SchemaError(at(where, "run"), f"{run['run']} where run {k} belongs")
        n = len(run["sld_ids"])
        for key in ("centres", "normals", "q", "t_s"):
            if len(run[key]) != n:
                raise SchemaError(at(where, key), f"{len(run[key])} items for {n} sld_ids")
        for j, sld in enumerate(run["sld_ids"]):
            if sld >= n_slds:
                raise SchemaError(at(at(where, "sld_ids"), j), f"SLD {sld} beyond n_slds {n_slds}")
            if run["kind"] == "pass":  # a pass's waypoints name the SLD each is nearest: many may share one
                continue
            if sld in seen:
                raise SchemaError(at(at(where, "sld_ids"), j), f"SLD {sld} appears twice in the plan")
            seen.add(sld)
        for j, t in enumerate(run["t_s"]):
            if t <= previous:
                raise SchemaError(at(at(where, "t_s"), j), f"{t} not after the previous waypoint's {previous}")
            previous = t


def _check_ids(ids: list[int], n_slds: int, where: str) -> None:
    for j, sld in enumerate(ids):
        if sld >= n_slds:
            raise SchemaError(at(where, j), f"SLD {sld} beyond n_slds {n_slds}")
