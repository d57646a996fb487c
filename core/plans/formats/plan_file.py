"""The segment plan a robot cell runs: a versioned JSON file and a CSV of timed joint waypoints.

``plan.json`` holds the default plan's runs (with each waypoint's time), the rates it was
costed with, and ``metrics``: every plan's cost (``plans``), which one is exported
(``default``), and the paper-style ``before`` (one boustrophedon) and ``after`` (the default).
``waypoints.csv`` is the default plan as a trajectory: one row per SLD in execution order,
``t_s`` the time the spot finishes it and ``stream_on`` 1 where the stream stays on from the
previous row. ``plan.json`` also records its cloud (file name, SHA-256), when it was made
(``created``, ISO 8601 UTC) and the SHA-256 of the ``waypoints.csv`` written with it. A plan made
executable (version 3) also holds ``links``, the via points (rad) of the links planned around the
steel, keyed by the positions in execution order they join (-1: HOME), and ``motion_check``.

The pair is written as one unit (see ``write_plan``): ``plan.json`` is the commit point and names
its ``waypoints.csv`` by checksum, so a pair torn by a crash is detected and refused, never read as
one plan. ``load_plan`` checks the format, the version and the whole document (``schema``).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json
import os
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sldseg.core.atomic import create_temporary, fsync_file, fsync_folder, stale_temporaries
from sldseg.core.errors import SldsegError
from sldseg.core.hashing import bytes_sha256, file_sha256
from sldseg.core.plans.formats.schema import SchemaError, check_plan
from sldseg.core.segments.labels import ISOLATED

if TYPE_CHECKING:  # the readers of plan files need none of the planning behind these
    from sldseg.core.plans.cost import PlanCost
    from sldseg.core.plans.executable import Executable
    from sldseg.core.plans.plan import Plan

PLAN_FORMAT = "sldseg-plan"
PLAN_VERSION = 3
PLAN_FILE, WAYPOINTS_FILE = "plan.json", "waypoints.csv"
#: The coverage figures ``metrics.plans`` gives each plan beside its cost.
COVERAGE_SHARES = ("maintained_area_m2", "share_ok", "share_under", "share_over", "dose_median", "overspray")
REQUIRED_KEYS = ("format", "version", "n_points", "n_slds", "n_with_pose", "n_segments", "n_isolated",
                 "params", "robot", "runs", "baseline_order", "metrics")
CSV_COLUMNS = ("step", "run", "segment", "sld_id", "x", "y", "z", "nx", "ny", "nz",
               "q1", "q2", "q3", "q4", "q5", "q6", "t_s", "stream_on")


class PlanFileError(SldsegError):
    """A plan file that cannot be read: missing, not a plan, another version, incomplete."""


@dataclasses.dataclass(frozen=True)
class PlanContext:
    """What a plan file records besides the plan: where it came from and how it was made."""

    n_points: int
    """Points in the cloud."""
    centres: np.ndarray
    """(m, 3) SLD centres (m)."""
    normals: np.ndarray
    """(m, 3) SLD unit normals."""
    q: np.ndarray
    """(m, 6) poses (rad), NaN rows for SLDs without one."""
    status_names: tuple[str, ...]
    """(m,) pose status name of each SLD."""
    params: Any
    """sldseg.core.params.Params."""
    task: Any
    """sldseg.core.robot.task.TaskParams."""
    robot: dict
    """Robot description: name, tool_frame, joint_names, T_world_base (4, 4), limits."""
    cloud_name: str = ""
    """File name of the cloud the plan was made from (no folder), to reopen the plan over it."""
    cloud_sha256: str = ""
    """SHA-256 of that cloud file (``core.hashing.file_sha256``), "" if not known."""
    coverage: dict | None = None
    """The plan's blast coverage (``CoverageReport.summary()``), if it was computed."""
    campaign_sld_ids: np.ndarray | None = None
    """(m,) each SLD's id in the campaign it is a station's share of (``campaign.json``'s ``sld_ids``),
    written as ``campaign_sld_ids`` and as the ``campaign_sld_id`` column of ``waypoints.csv``."""

    @staticmethod
    def cloud_digest(path: str | os.PathLike[str]) -> str:
        """``cloud_sha256`` of the cloud file at ``path``: its SHA-256, "" if it cannot be read."""
        try:
            return file_sha256(path)
        except OSError:
            return ""


def plan_document(plan: Plan, ctx: PlanContext, created: datetime | None = None,
                  executable: Executable | None = None) -> dict:
    """The plan as a JSON-ready dict (the layout ``write_plan`` saves), made at ``created`` (default now).

    ``executable`` (``Result.executable``: ``plan`` is then the executable one) adds ``links``, the
    via points of every link planned around the steel, and ``motion_check``, what its replay found.
    """
    chosen = plan.chosen
    w = chosen.waypoints(ctx.centres, ctx.normals, ctx.q, plan.labels)
    passes = chosen.points is not None  # a pass plan's ids: the SLD each waypoint is nearest, repeated

    def kind(sl: slice) -> str:
        if passes:  # a run may go on from an isolated SLD into a pass
            return "isolated" if np.all(w.segment[sl] == ISOLATED) else "pass"
        return "isolated" if w.segment[sl.start] == ISOLATED else "segment"

    runs = [
        {
            "run": k,
            "kind": kind(sl),
            "segment": int(w.segment[sl.start]),
            "sld_ids": w.sld_id[sl].tolist(),
            "centres": w.centres[sl].tolist(),
            "normals": w.normals[sl].tolist(),
            "q": w.q[sl].tolist(),
            "t_s": w.t_s[sl].tolist(),
        }
        for k, sl in enumerate(w.run_slices())
    ]
    rates = plan.rates
    posed = np.isfinite(ctx.q).all(axis=1)
    unposed = np.flatnonzero(~posed)
    return {
        "format": PLAN_FORMAT,
        "version": PLAN_VERSION,
        "units": {"length": "m", "angle": "rad", "time": "s", "mass": "kg"},
        "created": utc_timestamp(created or datetime.now(UTC)),
        "cloud": {"file": ctx.cloud_name, "n_points": int(ctx.n_points), "sha256": ctx.cloud_sha256},
        "n_points": int(ctx.n_points),
        "n_slds": int(len(ctx.centres)),
        "n_with_pose": int(posed.sum()),
        "n_segments": int(plan.labels.max(initial=-1)) + 1,
        "n_isolated": int(np.count_nonzero(plan.labels == ISOLATED)),
        "params": _jsonable(dataclasses.asdict(ctx.params)),
        "task": _jsonable(dataclasses.asdict(ctx.task)),
        "robot": _jsonable(ctx.robot),
        "runs": runs,
        "baseline_order": plan.baseline.tolist(),
        "without_pose": [{"sld_id": int(k), "status": ctx.status_names[k]} for k in unposed],
        "rates": {"radius_m": rates.radius, "spot_speed_m_s": rates.spot_speed,
                  "abrasive_per_metre_kg_m": rates.abrasive_per_metre, "halt_overhead_s": rates.halt_overhead,
                  "configuration_change_rad": rates.configuration_change,
                  "target_dose_s_m2": rates.target,
                  "velocity_limit_rad_s": rates.velocity_limit.tolist(),
                  "acceleration_limit_rad_s2": rates.acceleration_limit.tolist()},
        "metrics": plan_metrics(plan),
        **({"coverage": _jsonable(ctx.coverage)} if ctx.coverage is not None else {}),
        **({"campaign_sld_ids": np.asarray(ctx.campaign_sld_ids, dtype=np.int64).tolist()}
           if ctx.campaign_sld_ids is not None else {}),
        **(_executable_document(executable) if executable is not None else {}),
    }


def _executable_document(e: Executable) -> dict:
    p = e.params
    return {
        "links": [{"start": a, "end": b, "q": np.asarray(v).tolist()} for (a, b), v in sorted(e.program.vias.items())],
        "motion_check": {
            "clearance_m": p.clearance, "sample_step_m": p.sample_step, "wrist_margin_rad": p.wrist_margin,
            "deviation_rad": p.deviation, "motions": len(e.transitions), "runs_split": e.splits,
            "links_planned": e.planned,
            "links_not_planned": [{"start": a, "end": b, "reason": why} for a, b, why in e.unplanned],
            "problems": [{"kind": t.kind, "start": t.start, "end": t.end, "what": found} for t, found in e.problems()],
            "seconds": {k: round(v, 3) for k, v in e.seconds.items()},
        },
    }


def utc_timestamp(moment: datetime) -> str:
    """``moment`` in ISO 8601, UTC, to the second: ``2025-01-31T12:00:00Z``."""
    if moment.tzinfo is None:
        raise PlanFileError("a plan's time needs a time zone")
    return moment.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def plan_metrics(plan: Plan) -> dict:
    """Every plan's cost as the plan file records it: ``default``, ``plans`` (name → numbers),
    the paper-style ``before`` (a) and ``after`` (the default), and ``optimised``."""
    coverage = plan.coverage or {}
    return {
        "default": plan.default,
        "why": plan.why,
        "plans": {name: metrics_document(s.cost) | ({"coverage": coverage_shares(coverage[name])}
                                                     if name in coverage else {})
                  for name, s in plan.schedules.items()},
        "before": metrics_document(plan.before),
        "after": metrics_document(plan.after),
        "optimised": plan.optimised,
        "solver_seconds": {name: round(s, 3) for name, s in plan.solver_seconds.items()},
    }


def coverage_shares(summary: dict) -> dict:
    """What ``metrics.plans`` records of a plan's coverage (``CoverageReport.summary()``)."""
    return {key: summary[key] for key in COVERAGE_SHARES if key in summary}


def metrics_document(c: PlanCost) -> dict:
    """A plan's cost as plain numbers (s, m, rad, kg); joint figures per joint."""
    return {
        "cycle_time_s": c.cycle_time_s,
        "stream_on_travel_m": c.stream_on_travel_m,
        "stream_off_travel_m": c.stream_off_travel_m,
        "halts": c.halts,
        "runs": c.runs,
        "joint_blasting_rad": c.joint_blasting_rad.tolist(),
        "joint_linking_rad": c.joint_linking_rad.tolist(),
        "joint_travel_total_rad": c.joint_travel_total_rad,
        "configuration_changes": c.configuration_changes,
        "blasting_time_s": c.blasting_time_s,
        "linking_time_s": c.linking_time_s,
        "halt_time_s": c.halt_time_s,
        "abrasive_kg": c.abrasive_kg,
    }


def write_plan(document: dict, out_dir: str | os.PathLike[str]) -> tuple[Path, Path]:
    """Write ``plan.json`` and ``waypoints.csv`` into ``out_dir`` as one unit; returns both paths.

    Both files are serialised first (a document JSON cannot hold changes nothing), then written to
    temporary files beside the targets and flushed to disk; then ``waypoints.csv`` is renamed into
    place and ``plan.json`` right after it. ``plan.json`` is the commit point: it records the
    SHA-256 of the CSV it was written with, and never replaces the old one before its CSV is in
    place, so a new ``plan.json`` never stands beside an old ``waypoints.csv``. Killed before the
    first rename, the folder holds the old pair; after the second, the new pair; between the two
    renames (no I/O between them) the old ``plan.json`` stands beside the new CSV, and ``load_plan``
    refuses that pair by its checksum instead of reading it as one plan. A power cut on a
    filesystem that reorders renames ends the same way: refused, never accepted.

    Why not swap in a folder written aside (``renameat2(RENAME_EXCHANGE)``): it replaces the folder
    itself, so files beside the plan (robot programs, a user's own), an ``--out .``, a mount point,
    open handles into it and non-Linux or network filesystems would all need their own handling.
    Writers of one folder are serialised by an advisory lock on it (where ``fcntl`` exists), and
    each removes the temporary files a killed writer left there before writing.
    """
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    json_path, csv_path = folder / PLAN_FILE, folder / WAYPOINTS_FILE
    csv_bytes = waypoints_csv(document)
    committed = dict(document, waypoints={"file": WAYPOINTS_FILE, "sha256": bytes_sha256(csv_bytes),
                                          "rows": csv_bytes.count(b"\n") - 1})
    json_bytes = (json.dumps(committed, indent=1, allow_nan=False) + "\n").encode()
    with _folder_lock(folder):
        for stale in (*stale_temporaries(json_path), *stale_temporaries(csv_path)):
            with contextlib.suppress(FileNotFoundError):
                stale.unlink()
        _replace_pair([(csv_path, csv_bytes), (json_path, json_bytes)])
    return json_path, csv_path


def _replace_pair(files: list[tuple[Path, bytes]]) -> None:
    """Stage every file, flushed, then rename them into place in the order given."""
    staged: list[Path] = []
    try:
        for target, data in files:
            staged.append(create_temporary(target))
            staged[-1].write_bytes(data)
            fsync_file(staged[-1])
        for tmp, (target, _) in zip(staged, files):
            os.replace(tmp, target)
    except BaseException:
        for tmp in staged:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        raise
    fsync_folder(files[0][0].parent)


@contextlib.contextmanager
def _folder_lock(folder: Path) -> Iterator[None]:
    """Hold an exclusive advisory lock on ``folder`` (none where the platform has no ``flock``)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on Linux or macOS
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing drops the lock


def waypoints_csv(document: dict) -> bytes:
    """``waypoints.csv`` of ``document``: the header ``CSV_COLUMNS``, then ``waypoint_rows``; a campaign
    station's plan adds the column ``campaign_sld_id`` (each waypoint's SLD as ``campaign.json`` numbers it)."""
    text = io.StringIO(newline="")
    writer = csv.writer(text)
    rows = waypoint_rows(document)
    if "campaign_sld_ids" in document:
        ids = document["campaign_sld_ids"]
        writer.writerow((*CSV_COLUMNS, "campaign_sld_id"))
        writer.writerows([*row, ids[row[3]]] for row in rows)
    else:
        writer.writerow(CSV_COLUMNS)
        writer.writerows(rows)
    return text.getvalue().encode()


def waypoint_rows(document: dict) -> list[list]:
    """One row per waypoint in execution order, columns ``CSV_COLUMNS``."""
    rows = []
    step = 0
    for run in document["runs"]:
        for k, (sld, c, n, q, t) in enumerate(zip(run["sld_ids"], run["centres"], run["normals"], run["q"],
                                                 run["t_s"])):
            rows.append([step, run["run"], run["segment"], sld, *(f"{v:.9g}" for v in (*c, *n, *q)),
                         f"{t:.6f}", int(k > 0)])
            step += 1
    return rows


def load_plan(path: str | os.PathLike[str]) -> dict:
    """Read a ``plan.json`` written by ``write_plan``: its format, version and whole layout checked
    (``schema.check_plan``) and, for a ``plan.json`` with its ``waypoints.csv`` beside it, that the
    two were written together. Raises ``PlanFileError`` naming the file and the bad field."""
    source = Path(path)
    if not source.is_file():
        raise PlanFileError(f"{source}: no such plan file")
    document = _parse(source)
    if not isinstance(document, dict) or document.get("format") != PLAN_FORMAT:
        found = document.get("format") if isinstance(document, dict) else None
        raise PlanFileError(f"{source}: not an sldseg plan (format {found!r:.40})")
    version = document.get("version")
    if type(version) is not int or version != PLAN_VERSION:
        raise PlanFileError(f"{source}: plan version {version!r:.40}, this sldseg reads {PLAN_VERSION}")
    missing = [k for k in REQUIRED_KEYS if k not in document]
    if missing:
        raise PlanFileError(f"{source}: plan is missing {missing}")
    try:
        check_plan(document)
    except SchemaError as exc:
        raise PlanFileError(f"{source}: {exc}") from None
    check_waypoints(source, document)
    return document


def check_waypoints(source: Path, document: dict) -> None:
    """Refuse a ``plan.json`` whose ``waypoints.csv`` beside it is not the one written with it.

    Only the pair ``write_plan`` makes is checked: a plan under another name (an upload) or one whose
    CSV is gone stands alone, and plans from before the checksum (no ``waypoints``) are read as before.
    """
    recorded = document.get("waypoints")
    csv_path = source.parent / WAYPOINTS_FILE
    if source.name != PLAN_FILE or recorded is None or not csv_path.is_file():
        return
    try:
        found = file_sha256(csv_path)
    except OSError as exc:
        raise PlanFileError(f"{csv_path}: cannot be read ({exc.strerror or exc})") from None
    if found != recorded["sha256"]:
        raise PlanFileError(f"{source}: waypoints.sha256: {WAYPOINTS_FILE} beside it is not the one written with it "
                            f"(SHA-256 {found[:12]}..., plan records {recorded['sha256'][:12]}...); the pair was "
                            "torn by an interrupted write or edited: write the plan again")
    # The checksum proves the pair was written together, not what was written: a CSV edited with its
    # checksum updated must still be, row for row, the (schema-checked) plan's own waypoints.
    wanted_bytes = waypoints_csv(document)
    if csv_path.stat().st_size > 2 * len(wanted_bytes) + 4096:  # not read into memory: it cannot be the plan's
        raise PlanFileError(f"{csv_path}: not the waypoints of {source.name} ({csv_path.stat().st_size:,} bytes, "
                            f"the plan's waypoints are {len(wanted_bytes):,}); it was edited: write the plan again")
    rows, expected = csv_path.read_bytes().splitlines(), wanted_bytes.splitlines()
    if rows != expected:
        shorter = min(len(rows), len(expected))
        k = next((i for i, (a, b) in enumerate(zip(rows, expected)) if a != b), shorter)
        if k == shorter:
            what = f"{len(rows) - 1} rows, the plan has {len(expected) - 1} waypoints"
        else:
            found, wanted, names = rows[k].split(b","), expected[k].split(b","), expected[0].decode().split(",")
            j = next((j for j, (a, b) in enumerate(zip(found, wanted)) if a != b), min(len(found), len(wanted)))
            column = names[j] if j < len(names) and len(found) == len(wanted) else "its columns"
            got = found[j][:40].decode(errors="replace") if j < len(found) else "(missing)"
            what = f"row {k}, {column}: {got!r}, the plan's is {wanted[j].decode() if j < len(wanted) else '(none)'!r}"
        raise PlanFileError(f"{csv_path}: not the waypoints of {source.name} ({what}); it was edited: write the "
                            "plan again")


def _parse(source: Path) -> Any:
    """The JSON value in ``source``; PlanFileError for anything that is not JSON or nests too deeply."""
    try:
        return json.loads(source.read_bytes().decode("utf-8"))
    except RecursionError:
        raise PlanFileError(f"{source}: not a JSON plan (nested too deeply)") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise PlanFileError(f"{source}: not a JSON plan ({str(exc)[:200]})") from None
    except OSError as exc:
        raise PlanFileError(f"{source}: cannot be read ({exc.strerror or exc})") from None


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.integer, np.floating, np.bool_)):
        return value.item()
    return value
