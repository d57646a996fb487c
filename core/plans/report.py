"""The plans side by side, and the paper-style Tables 2 and 3, as Markdown for the app and the CLI.

Every number comes from ``PlanCost``, through the plan file's own layout (``formats.plan_file.plan_metrics``),
so a reopened plan file shows exactly what was computed: the same cost model and stream rule
for every plan.
"""

from __future__ import annotations

import numpy as np

from sldseg.core.plans.executable import Executable
from sldseg.core.plans.formats.plan_file import plan_metrics
from sldseg.core.plans.plan import PLAN_TITLES, Plan

ACCOUNTING = ("One cost model for every plan: the stream stays on only where the stream rule allows "
              "(SLDs joined in d and p, no joint beyond its τq), every run also pays its first disc (2μ); "
              "cycle time = blasting at the spot speed + joint-space links + a halt overhead per halt.")


def percent(before: float, after: float) -> str:
    """Saving from before to after, or "–" where before is too small to say (below 0.05)."""
    return f"{round(100.0 * (before - after) / before)}%" if before > 0.05 else "–"


def plans_table(metrics: dict, compact: bool = False) -> str:
    """One row per plan of ``plan_metrics``: cycle time, stream-on travel, halts, joint movement,
    configuration changes, abrasive, and, once the plans' coverage is known, the shares of the
    maintained area on target, under and over 2× the target. ``compact`` names plans by letter (a
    legend follows) and sums the joints, for a narrow panel."""
    covered = any("coverage" in c for c in metrics["plans"].values())
    extra = (" ok/under/over % |" if compact else " on target / under / over 2× |") if covered else ""
    rule = "|---|---:|---:|---:|---:|---:|---:|" + ("---:|" if covered else "")
    if compact:
        lines = ["| | cycle min | on m | halts | joints rad | config. | abrasive kg |" + extra, rule]
    else:
        lines = ["| plan | cycle (min) | stream-on travel (m) | halts | joints blasting + linking (rad) "
                 "| config. changes | abrasive (kg) |" + extra, rule]
    for name, c in metrics["plans"].items():
        title = PLAN_TITLES.get(name, name)
        title = title.split()[0] if compact else title
        mark = (" ★" if compact else " **(exported)**") if name == metrics["default"] else ""
        blasting, linking = sum(c["joint_blasting_rad"]), sum(c["joint_linking_rad"])
        joints = f"{blasting + linking:.0f}" if compact else f"{blasting:.0f} + {linking:.0f}"
        shares = ""
        if covered:
            cov = c.get("coverage")
            shares = (" – |" if cov is None else " " + " / ".join(f"{100 * cov[k]:.0f}" for k in
                                                                  ("share_ok", "share_under", "share_over"))
                      + ("" if compact else " %") + " |")
        lines.append(f"| {title}{mark} | {c['cycle_time_s'] / 60:.1f} | {c['stream_on_travel_m']:.1f} "
                     f"| {c['halts']} | {joints} | {c['configuration_changes']} | {c['abrasive_kg']:.1f} |{shares}")
    if not metrics.get("optimised", True):
        lines.append("| (c), (d), (e) | *computing…* | | | | | |")
    if compact:
        lines += ["", "; ".join(PLAN_TITLES.get(name, name) for name in metrics["plans"]) + "; ★ exported."]
    return "\n".join(lines)


def table2(before: dict, after: dict) -> str:
    """The paper's Table 2: stream-on spot travel before (one boustrophedon) and after (the
    exported plan), from two entries of ``plan_metrics``."""
    def row(name: str, key: str, scale: float = 1.0, saved=percent) -> str:
        b, a = before[key] / scale, after[key] / scale
        return f"| {name} | {b:.1f} | {a:.1f} | {saved(b, a)} |"

    return "\n".join([
        "| Table 2: blast spot travel | before | after | saved |",
        "|---|---:|---:|---:|",
        row("stream-on travel (m)", "stream_on_travel_m"),
        row("blasting time (min)", "blasting_time_s", 60.0, lambda b, a: f"{b - a:.1f}"),
        row("abrasive (kg)", "abrasive_kg", 1.0, lambda b, a: f"{b - a:.1f}"),
        f"| stream halts | {before['halts']} | {after['halts']} | |",
        row("cycle time (min)", "cycle_time_s", 60.0),
    ])


def table3(before: dict, after: dict) -> str:
    """The paper's Table 3: joint movement per joint, blasting plus linking, before and after."""
    def travel(m: dict) -> np.ndarray:
        return np.asarray(m["joint_blasting_rad"]) + np.asarray(m["joint_linking_rad"])

    def row(name: str, v: np.ndarray) -> str:
        return f"| {name} | " + " | ".join(f"{x:.0f}" for x in v) + f" | {np.sum(v):.0f} |"

    b, a = travel(before), travel(after)
    saved = " | ".join(percent(x, y) for x, y in zip(b, a))
    return "\n".join([
        "| Table 3: joint movement (rad) | 1 | 2 | 3 | 4 | 5 | 6 | all |",
        "|---|" + "---:|" * 7,
        row("before", b),
        row("after", a),
        row("after, of which linking", np.asarray(after["joint_linking_rad"])),
        f"| saved | {saved} | {percent(b.sum(), a.sum())} |",
    ])


def metrics_report(metrics: dict, compact: bool = False) -> str:
    """Everything the metrics panel (``compact``) and ``sldseg plan`` show, from ``plan_metrics``
    or a plan file's ``metrics``."""
    return "\n\n".join([plans_table(metrics, compact), table2(metrics["before"], metrics["after"]),
                        table3(metrics["before"], metrics["after"]),
                        f"Before: (a); after: the exported plan. {ACCOUNTING}"])


def plan_report(plan: Plan, compact: bool = False) -> str:
    """``metrics_report`` of a plan."""
    return metrics_report(plan_metrics(plan), compact)


def motion_summary(e: Executable, limit: int = 10) -> str:
    """What making the default plan executable did and what its replay found, a few lines of text."""
    p = e.params
    kinds = {}
    for t in e.transitions:
        kinds[t.kind] = kinds.get(t.kind, 0) + 1
    lines = [f"program check     {len(e.transitions)} motions replayed as the controller runs them "
             f"({', '.join(f'{n} {k}' for k, n in sorted(kinds.items()))})",
             f"                  {margins_text(p)}",
             f"                  {e.splits} runs split where a LIN would leave the planned joints, "
             f"{e.planned} links planned around the steel"
             + (f", {len(e.unplanned)} links the planner could not fix" if e.unplanned else ""),
             "                  " + ", ".join(f"{k} {v:.1f} s" for k, v in e.seconds.items())]
    problems = e.problems()
    lines.append("                  every motion clean" if not problems else violations_table(
        e.transitions, e.params, transition_starts(e.transitions, e.program.t_s), limit))
    return "\n".join(lines)


def margins_text(params) -> str:
    """The margins a replay (`motion.MotionParams`) holds every motion to, in one line."""
    return (f"clearance {1000 * params.clearance:.0f} mm; along a LIN |A5| >= {np.degrees(params.wrist_margin):.0f}°, "
            f"the wrist centre >= {1000 * params.overhead_margin:.0f} mm from A1's axis, the elbow >= "
            f"{np.degrees(params.elbow_margin):.0f}° from stretched; a LIN ends within {params.deviation} rad of the "
            "planned joints")


def transition_starts(transitions, t_s: np.ndarray) -> list[float]:
    """Plan time (s) each motion starts: the time of the waypoint it leaves (t_s (n,) s), 0 from HOME."""
    return [0.0 if t.start < 0 else float(t_s[t.start]) for t in transitions]


def violations_table(transitions, params, starts: list[float], limit: int | None = None) -> str:
    """A Markdown table of every motion of a replay (`motion.Transition`s) with something wrong: the
    plan time it starts (``starts``, s, one per transition), its kind, waypoints and what is wrong."""
    rows = [(t, s, found) for t, s in zip(transitions, starts) if (found := t.problems(params))]
    lines = ["| time (s) | motion | from | to | what |", "|---:|---|---|---|---|"]
    for t, start, found in rows[:limit]:
        where = "HOME" if t.start < 0 else f"waypoint {t.start + 1}"
        to = "HOME" if t.end < 0 else f"waypoint {t.end + 1}"
        lines.append(f"| {start:.1f} | {t.kind} | {where} | {to} | {'; '.join(found)} |")
    if limit is not None and len(rows) > limit:
        lines.append(f"| | ... | | | and {len(rows) - limit} more |")
    return "\n".join(lines)
