"""What the app draws, computed from results as plain arrays and text (no viser here)."""

from __future__ import annotations

import numpy as np

from sldseg.core.clouds.sld_io import disc_mesh
from sldseg.core.params import GRAPH_NAMES, Params
from sldseg.core.plans.report import margins_text, metrics_report, transition_starts, violations_table
from sldseg.core.plans.waypoints import Waypoints
from sldseg.core.robot.poses import STATUS_NAMES
from sldseg.core.segments.clustering import ISOLATED, NO_POSE
from sldseg.core.segments.graphs import PairCriteria, combined_mask, edge_masks

ISOLATED_RGB = np.array([215, 215, 215], dtype=np.uint8)
NO_POSE_RGB = np.array([95, 95, 105], dtype=np.uint8)
BLAST_RGB = (230, 60, 30)
LINK_RGB = (60, 120, 230)
MOTION_RGB = (20, 170, 170)
FAILING_RGB = (235, 20, 20)
EDGE_RGB = (20, 20, 20)


#: Disc colour per pose status (`poses.Status` order): ok, out of reach, joint limits, self-collision,
#: environment collision, stream blocked.
STATUS_RGB = np.array([[60, 170, 90], [40, 40, 40], [240, 160, 30], [150, 80, 200], [220, 50, 50],
                       [50, 120, 230]], dtype=np.uint8)
#: The swatch markdown can show for each (viser's markdown renders no inline HTML colours).
STATUS_SWATCHES = ("🟩", "⬛", "🟧", "🟪", "🟥", "🟦")


def status_colors(status: np.ndarray) -> np.ndarray:
    """(m, 3) uint8 colour of each SLD's pose status (m,) int."""
    return STATUS_RGB[np.asarray(status, dtype=np.int64)]


def status_legend(status: np.ndarray) -> str:
    """Markdown naming each pose status's colour with its count, the failures' reasons after "ok"."""
    counts = np.bincount(np.asarray(status, dtype=np.int64), minlength=len(STATUS_NAMES))
    lines = [f"{swatch} {name.replace('_', ' ')}: {int(n):,}"
             for name, n, swatch in zip(STATUS_NAMES, counts, STATUS_SWATCHES)]
    return "**Discs by pose status**  \n" + "  \n".join(lines)


def segment_legend(labels: np.ndarray) -> str:
    """Markdown naming what the segment colours hold: segments and their largest sizes, isolated
    SLDs (light grey) and SLDs without a pose (dark grey), with counts."""
    labels = np.asarray(labels)
    sizes = np.sort(np.bincount(labels[labels >= 0]))[::-1] if (labels >= 0).any() else np.zeros(0, int)
    largest = ", ".join(f"{int(n):,}" for n in sizes[:5]) + (", …" if len(sizes) > 5 else "")
    return (f"**{len(sizes):,} segments**, one colour each" + (f" (largest {largest} SLDs)" if len(sizes) else "")
            + f"  \n⬜ isolated: {int((labels == ISOLATED).sum()):,}  \n⬛ no pose: {int((labels == NO_POSE).sum()):,}")


def height_legend(points: np.ndarray) -> str:
    """Markdown of the height colouring's ends (m)."""
    if len(points) == 0:
        return ""
    return f"**Height** 🟦 {points[:, 2].min():.2f} m → 🟨 {points[:, 2].max():.2f} m"


def neutral_colors(points: np.ndarray) -> np.ndarray:
    """(n, 3) uint8 light greys, a little lighter higher up (so the shape reads), for a cloud under
    coloured discs and passes: the first view's colouring."""
    z = points[:, 2]
    t = (z - z.min()) / max(float(np.ptp(z)), 1e-9) if len(z) else z
    return np.repeat((150 + 65 * t).astype(np.uint8)[:, None], 3, axis=1)


NEUTRAL_LEGEND = "**Neutral grey**, lighter higher up: the discs and the blast paths carry the colours"


def path_colors(w: Waypoints) -> np.ndarray:
    """(a, 2, 3) uint8 colour of each stream-on move of `path_segments`: its segment's disc colour
    darkened (so a pass shows over its discs), BLAST_RGB for isolated SLDs'."""
    if len(w.centres) < 2:
        return np.zeros((0, 2, 3), dtype=np.uint8)
    segment = np.asarray(w.segment)[1:][np.asarray(w.stream_on)[1:]]
    palette = (segment_palette(int(segment.max(initial=-1)) + 1) * 0.6).astype(np.uint8)
    out = np.tile(np.array(BLAST_RGB, dtype=np.uint8), (len(segment), 1))
    out[segment >= 0] = palette[segment[segment >= 0]]
    return np.repeat(out[:, None], 2, axis=1)


def failure_summary(status: np.ndarray) -> str:
    """"" if every SLD has a pose, else e.g. "; 45 without: 26 environment collision, 19 joint limits"."""
    counts = np.bincount(np.asarray(status, dtype=np.int64), minlength=len(STATUS_NAMES))
    failed = [(int(n), name.replace("_", " ")) for name, n in zip(STATUS_NAMES[1:], counts[1:]) if n]
    if not failed:
        return ""
    return f"; {sum(n for n, _ in failed):,} without: " + ", ".join(f"{n:,} {name}" for n, name in
                                                                  sorted(failed, reverse=True))


def segment_palette(n: int) -> np.ndarray:
    """(n, 3) uint8 distinct, saturated colours (golden-angle hues)."""
    h = (np.arange(n) * 0.618033988749895) % 1.0
    s = np.where(np.arange(n) % 2 == 0, 0.75, 0.55)
    v = np.where(np.arange(n) % 3 == 0, 0.95, 0.8)
    return (_hsv_to_rgb(h, s, v) * 255).astype(np.uint8)


def label_colors(labels: np.ndarray) -> np.ndarray:
    """(m, 3) uint8 colour per SLD: its segment's colour, grey if isolated, dark if no pose."""
    labels = np.asarray(labels)
    out = np.empty((len(labels), 3), dtype=np.uint8)
    palette = segment_palette(int(labels.max(initial=-1)) + 1)
    seg = labels >= 0
    out[seg] = palette[labels[seg]]
    out[labels == ISOLATED] = ISOLATED_RGB
    out[labels == NO_POSE] = NO_POSE_RGB
    return out


def height_colors(points: np.ndarray) -> np.ndarray:
    """(n, 3) uint8 colours by height (z), blue low to yellow high."""
    z = points[:, 2]
    t = (z - z.min()) / max(float(np.ptp(z)), 1e-9)
    return (_hsv_to_rgb(0.66 - 0.5 * t, np.full_like(t, 0.6), np.full_like(t, 0.9)) * 255).astype(np.uint8)


def point_colors_by_segment(point_labels: np.ndarray, sld_labels: np.ndarray) -> np.ndarray:
    """(n, 3) uint8: each point in the colour of the SLD it is registered to (light grey if none)."""
    colors = np.full((len(point_labels), 3), 200, dtype=np.uint8)
    reg = point_labels >= 0
    colors[reg] = label_colors(sld_labels)[point_labels[reg]]
    return colors


#: Dose classes of the coverage layer: (name, RGB) for points off the plan, under, on and over target.
DOSE_CLASSES = (("not maintained", (200, 200, 200)), ("under target", (40, 110, 230)),
                ("on target", (40, 170, 70)), ("over 2× target", (225, 60, 40)))


def dose_colors(dose_ratio: np.ndarray, maintained: np.ndarray, under_below: float, over_above: float) -> np.ndarray:
    """(n, 3) uint8 colour per point by its dose as a multiple of the target (n,): the classes of
    ``DOSE_CLASSES``, darker the further a point is from the target (at 0 and at 3× the darkest);
    points not maintained are grey, lighter the less overspray they get."""
    ratio = np.asarray(dose_ratio, dtype=np.float64)
    cls = np.where(~maintained, 0, np.where(ratio < under_below, 1, np.where(ratio > over_above, 3, 2)))
    base = np.array([rgb for _, rgb in DOSE_CLASSES], dtype=np.float64)[cls]
    off = np.clip(np.abs(ratio - 1.0) / 2.0, 0.0, 1.0)  # 0 on target, 1 at 0x or 3x
    shade = np.where(cls == 0, 1.0 - 0.35 * np.clip(ratio, 0.0, 1.0), 1.0 - 0.45 * off)
    return np.clip(base * shade[:, None], 0, 255).astype(np.uint8)


def dose_legend(summary: dict) -> str:
    """Markdown legend of the coverage layer, with each class's share of the maintained area."""
    shares = {"under target": summary["share_under"], "on target": summary["share_ok"],
              "over 2× target": summary["share_over"]}
    swatches = []
    for (name, _), swatch in zip(DOSE_CLASSES, ("⬜", "🟦", "🟩", "🟥")):  # the layer's hues, as markdown can show
        share = f" {100 * shares[name]:.0f} %" if name in shares else ""
        swatches.append(f"{swatch} {name}{share}")
    return (" · ".join(swatches) + f"  \nTarget {summary['target_dose_s_m2']:.0f} s/m² (rows 2μ apart at the "
            f"spot speed); median {summary['dose_median']:.2f}× target; overspray {100 * summary['overspray']:.0f} %")


def coverage_markdown(summary: dict) -> str:
    """The metrics panel's coverage lines: shares of the maintained area and overspray per segment."""
    rows = [f"**Blast coverage** ({summary['spot']} spot, σ = {1000 * summary['sigma_m']:.0f} mm) of "
            f"{summary['maintained_area_m2']:.2f} m² maintained: on target {100 * summary['share_ok']:.0f} %, "
            f"under {100 * summary['share_under']:.0f} %, over 2× {100 * summary['share_over']:.0f} %; "
            f"overspray {100 * summary['overspray']:.0f} % of the abrasive; {summary['n_without_sld']:,} points "
            "on no SLD", "", "| segment | m² | on | under | over | overspray |", "|---:|---:|---:|---:|---:|---:|"]
    for g in summary["groups"]:
        if g["n_points"] == 0:
            continue
        name = "isolated" if g["segment"] == ISOLATED else str(g["segment"] + 1)
        rows.append(f"| {name} | {g['area_m2']:.2f} | {100 * g['share_ok']:.0f} % | {100 * g['share_under']:.0f} % "
                    f"| {100 * g['share_over']:.0f} % | {100 * g['overspray']:.0f} % |")
    return "\n".join(rows)


def disc_rotations(normals: np.ndarray) -> np.ndarray:
    """(m, 4) wxyz quaternions turning +z onto each unit normal."""
    n = np.asarray(normals, dtype=np.float64)
    w = 1.0 + n[:, 2]
    xyz = np.stack([-n[:, 1], n[:, 0], np.zeros(len(n))], axis=1)  # z × n
    q = np.concatenate([w[:, None], xyz], axis=1)
    flipped = w < 1e-9  # n = -z: half a turn about x
    q[flipped] = [0.0, 1.0, 0.0, 0.0]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def unit_disc(segments: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (segments+1, 3) and faces (segments, 3) of a unit disc in the z = 0 plane."""
    vertices, faces = disc_mesh(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), 1.0, segments)
    return vertices.astype(np.float32), faces.astype(np.uint32)


#: Clouds within this distance (m) of their frame's origin are drawn as they are: float32 keeps
#: 0.06 mm there. Farther ones (survey frames: UTM eastings of 10^5 m and more, where float32's
#: step is 8 mm to 6 cm) are drawn about a local origin.
LOCAL_ORIGIN_BEYOND = 1000.0
#: The view origin of clouds near their frame's origin (read-only).
NO_ORIGIN = np.zeros(3)
NO_ORIGIN.flags.writeable = False


def view_origin(points: np.ndarray) -> np.ndarray:
    """(3,) m subtracted from everything drawn, in float64, before it becomes float32: zeros for
    points (n, 3) within LOCAL_ORIGIN_BEYOND of the origin, else their bounding box centre rounded
    to whole metres."""
    if len(points) == 0 or np.abs(points).max() <= LOCAL_ORIGIN_BEYOND:
        return np.zeros(3)
    return np.round((points.min(axis=0) + points.max(axis=0)) / 2.0)


def local(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """points (..., 3) m less the view origin (3,), as float32 for the scene."""
    return (np.asarray(points, dtype=np.float64) - origin).astype(np.float32)


def edge_segments(centres: np.ndarray, i: np.ndarray, j: np.ndarray, origin: np.ndarray = NO_ORIGIN) -> np.ndarray:
    """(k, 2, 3) float32 line segments between SLD centres, about the view origin (3,)."""
    return local(np.stack([centres[i], centres[j]], axis=1), origin)


def path_segments(w: Waypoints, origin: np.ndarray = NO_ORIGIN) -> tuple[np.ndarray, np.ndarray]:
    """(a, 2, 3) stream-on moves and (b, 2, 3) halted moves of a plan's waypoints, float32, about the
    view origin (3,)."""
    if len(w.centres) < 2:
        empty = np.zeros((0, 2, 3), dtype=np.float32)
        return empty, empty.copy()
    steps = local(np.stack([w.centres[:-1], w.centres[1:]], axis=1), origin)
    on = w.stream_on[1:]
    return steps[on], steps[~on]


def program_segments(transitions, params, tcp, origin: np.ndarray = NO_ORIGIN, most: int = 64
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The checked program as the nozzle's tip draws it, about the view origin (3,): (a, 2, 3) float32
    of its joint-space motions that pass (the approach from HOME, the links at halts, the retreat)
    and (b, 2, 3) of every motion that fails its check (`motion.Transition.problems` at ``params``).
    ``tcp`` maps joints (s, 6) rad to tool positions (s, 3) m; each motion is drawn through at most
    ``most`` of its replayed samples, its ends included."""
    passing, failing = [], []
    for t in transitions:
        bad = bool(t.problems(params))
        if t.kind == "lin" and not bad:  # a clean LIN is the straight blast path already drawn
            continue
        pick = np.unique(np.linspace(0, len(t.q) - 1, min(len(t.q), most)).round().astype(np.int64))
        tip = np.asarray(tcp(t.q[pick]), dtype=np.float64)
        if len(tip) >= 2:
            (failing if bad else passing).append(np.stack([tip[:-1], tip[1:]], axis=1))

    def joined(parts: list[np.ndarray]) -> np.ndarray:
        return local(np.concatenate(parts), origin) if parts else np.zeros((0, 2, 3), dtype=np.float32)

    return joined(passing), joined(failing)


def program_markdown(e, limit: int = 8) -> str:
    """What the program check of an `executable.Executable` found, for the Export panel."""
    kinds: dict[str, int] = {}
    for t in e.transitions:
        kinds[t.kind] = kinds.get(t.kind, 0) + 1
    head = (f"**Program checked**: {len(e.transitions):,} motions replayed as the controller runs them "
            f"({', '.join(f'{n:,} {k}' for k, n in sorted(kinds.items()))}); {e.splits} runs split, "
            f"{e.planned} links planned around the steel (teal). Margins: {margins_text(e.params)}")
    problems = e.problems()
    if not problems:
        return head + ". **Every motion is clean.**"
    starts = transition_starts(e.transitions, e.program.t_s)
    return (head + f". **{len(problems)} motions fail** (red); the program will not be exported:\n\n"
            + violations_table(e.transitions, e.params, starts, limit))


def playback(t_s: np.ndarray, q: np.ndarray, speedup: float, fps: float = 25.0) -> tuple[np.ndarray, np.ndarray]:
    """Frames to show a timed path: (f,) wall-clock seconds from the start and (f, 6) rad
    poses, q (k, 6) interpolated linearly in the plan's time t_s (k,) s, ``speedup`` times faster."""
    t_s = np.asarray(t_s, dtype=np.float64)
    if len(t_s) < 2:
        return np.zeros(len(t_s)), np.asarray(q, dtype=np.float64).reshape(-1, 6)
    span = (t_s[-1] - t_s[0]) / speedup
    wall = np.arange(0.0, span + 0.5 / fps, 1.0 / fps)
    plan_time = t_s[0] + np.minimum(wall, span) * speedup
    return wall, np.stack([np.interp(plan_time, t_s, q[:, k]) for k in range(6)], axis=1)


def graph_order(labels: np.ndarray) -> np.ndarray:
    """(m,) SLD order for graph images: segment by segment, then isolated, then pose-less."""
    key = np.where(labels >= 0, labels, np.where(labels == ISOLATED, 10**9, 10**9 + 1))
    return np.argsort(key, kind="stable")


def graph_images(criteria: PairCriteria, params: Params, labels: np.ndarray, size: int = 360) -> dict[str, np.ndarray]:
    """(s, s, 3) uint8 images of the four binary graphs and B, SLDs ordered by segment.

    Black pixels are edges (the paper's figures 8 and 9). Larger sets are pooled: a pixel is
    black when any pair it covers is connected.
    """
    n = criteria.n
    order = graph_order(labels)
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n)
    masks = edge_masks(criteria, params)
    masks["B"] = combined_mask(criteria, params)  # with the partition rule when it is on
    s = max(1, min(size, n))
    images = {}
    for name in (*GRAPH_NAMES, "B"):
        keep = masks[name]
        a = rank[criteria.i[keep]] * s // max(n, 1)
        b = rank[criteria.j[keep]] * s // max(n, 1)
        img = np.full((s, s), 255, dtype=np.uint8)
        img[a, b] = 0
        img[b, a] = 0
        images[name] = np.repeat(img[:, :, None], 3, axis=2)
    return images


def joint_histograms(q: np.ndarray, bins: int = 36) -> tuple[np.ndarray, np.ndarray]:
    """Counts (6, bins) of joint angles (m, 6) rad over [-180°, 180°), and bin edges (bins+1,) in degrees."""
    edges = np.linspace(-180.0, 180.0, bins + 1)
    deg = np.degrees(np.asarray(q, dtype=np.float64))
    deg = (deg + 180.0) % 360.0 - 180.0
    return np.stack([np.histogram(deg[:, k], edges)[0] for k in range(6)]), edges


def metrics_markdown(metrics: dict, n_segments: int, n_isolated: int, n_slds: int, n_posed: int) -> str:
    """The metrics panel: every plan side by side and the paper's Tables 2 and 3, from
    ``plan_metrics`` of a result or a reopened plan file's ``metrics``."""
    head = f"**{n_segments}** segments, **{n_isolated}** isolated SLDs, {n_posed} of {n_slds} SLDs with a pose"
    return head + "\n\n" + metrics_report(metrics, compact=True)


def _hsv_to_rgb(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    i = np.floor(h * 6.0).astype(int) % 6
    f = h * 6.0 - np.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    table = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)]
    out = np.empty((len(h), 3))
    for k, (r, g, b) in enumerate(table):
        sel = i == k
        out[sel] = np.c_[r[sel], g[sel], b[sel]]
    return out
