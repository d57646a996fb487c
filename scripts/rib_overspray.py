"""The partition rule's effect on the ribbed girder (the paper's experiment 3), rule off and on.

    .venv/bin/python scripts/rib_overspray.py

For each setting of ``Params.separate_across_surfaces`` the girder is planned as the README's
tables are (Table 1, its stored base, the routing solver's plans) and the exported plan is
replayed as a moving spot (``sldseg.core.plans.coverage``). The scene's part labels are the
ground truth: an SLD belongs to the part most of its points carry, a segment to the web when
most of its SLDs are web. Printed, as Markdown: segments holding web SLDs on both sides of a
rib; the share of the abrasive the web segments' runs put on rib points; the rib area those
runs give at least 10 % of the target dose (blasted in part, inadvertently); the whole plan's
coverage; and its cycle time. Both columns apply one cost model, one stream rule and one spot
model: only the rule differs.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sldseg.core.bundled import bundled
from sldseg.core.clouds.cloud import load_cloud
from sldseg.core.params import Params
from sldseg.core.pipeline import Pipeline
from sldseg.core.plans.coverage import blast_dose, facing_normals, point_areas
from sldseg.core.plans.waypoints import Waypoints
from sldseg.core.robot.model import Robot
from sldseg.core.simulation.scan import read_ply_labels, sld_parts
from sldseg.core.simulation.scenes import PARTS, make_scene

PARTIAL = 0.1
"""A rib point counts as blasted in part from this fraction of the target dose."""


def subset(w: Waypoints, keep: np.ndarray) -> Waypoints:
    """The waypoints ``keep`` (n,) bool of ``w``, the stream on only between two kept neighbours."""
    idx = np.flatnonzero(keep)
    on = w.stream_on[idx] & np.r_[False, np.diff(idx) == 1]
    return dataclasses.replace(w, q=w.q[idx], t_s=w.t_s[idx], stream_on=on, run=np.cumsum(~on) - 1,
                               segment=w.segment[idx], sld_id=w.sld_id[idx], centres=w.centres[idx],
                               normals=w.normals[idx])


def measure(pipeline: Pipeline, params: Params, part: np.ndarray, rib_spacing: float) -> dict:
    r = pipeline.run(params)
    cloud = pipeline.cloud
    parts = sld_parts(r.slds.point_labels, part, len(r.slds))
    web, rib = PARTS.index("web"), PARTS.index("rib")
    side = np.digitize(r.slds.centres[:, 0], [-rib_spacing / 2, rib_spacing / 2])
    spanning = [s for s in range(r.n_segments) if len(set(side[(r.labels == s) & (parts == web)])) > 1]
    web_segments = [s for s in range(r.n_segments) if np.mean(parts[r.labels == s] == web) > 0.5]
    chosen = r.plan.chosen
    w = chosen.waypoints(r.slds.centres, r.slds.normals, r.poses.q, r.labels)
    normals = facing_normals(cloud.points, cloud.normals, r.slds.point_labels, r.slds.centres, r.slds.normals)
    dose = blast_dose(cloud.points, subset(w, np.isin(w.segment, web_segments)), r.params.radius,
                      r.plan.rates.first_disc_s, normals)
    area = point_areas(cloud.points, r.params.radius)
    on_rib = part == rib
    c = r.coverage.summary()
    a, b = chosen.order[:-1], chosen.order[1:]
    crossing = chosen.stream_on[1:] & (side[a] != side[b]) & (parts[a] == web) & (parts[b] == web)
    on_ribs = 100 * (dose * area)[on_rib].sum() / (dose * area).sum()
    return {"segments (isolated)": f"{r.n_segments} ({r.n_isolated})",
            "segments with web SLDs on both sides of a rib": str(len(spanning)),
            "stream-on steps from web to web across a rib": str(int(crossing.sum())),
            "web segments' abrasive landing on ribs": f"{on_ribs:.2f} %",
            f"rib area the web's runs give ≥ {PARTIAL:.0%} of the target":
                f"{area[on_rib & (dose >= PARTIAL * r.coverage.target)].sum():.3f} m² of {area[on_rib].sum():.3f}",
            "plan coverage: on target / under / over 2×":
                f"{100 * c['share_ok']:.0f} / {100 * c['share_under']:.0f} / {100 * c['share_over']:.0f} %",
            "overspray (all segments)": f"{100 * c['overspray']:.1f} %",
            "cycle time (exported plan)": f"{r.plan.after.cycle_time_s / 60:.1f} min"}


def main() -> None:
    path = bundled("scenes", "ribbed_girder.ply")
    scene = make_scene("ribbed_girder")
    pipeline = Pipeline(load_cloud(path), Robot.default(), scene.T_world_base)
    part = read_ply_labels(path)["part"]
    off = measure(pipeline, Params(separate_across_surfaces=False), part, scene.params.rib_spacing)
    on = measure(pipeline, Params(), part, scene.params.rib_spacing)
    print("| ribbed girder | rule off | rule on |\n|---|---:|---:|")
    for key in off:
        print(f"| {key} | {off[key]} | {on[key]} |")


if __name__ == "__main__":
    main()
