"""Segments and the plans: connectivity graphs, segments, the blasting orders of the paper (section
4) and the pass plan, all costed by one model and covered by one spot model.

    python examples/03_segments_and_the_plans.py

`Pipeline` runs SLDs, poses, graphs, segments and plans, caching each stage: a new τ re-thresholds
the cached pairs, a new base re-poses. The exported plan is the fastest that puts 90 % of the
maintained area on target (`Plan.why` says which rule chose it).
"""

import dataclasses

import sldseg.core as s
from sldseg.core.bundled import bundled

path = bundled("scenes", "channel.ply")
cloud = s.load_cloud(path)
robot = s.Robot.default()
plan_params = s.PlanParams(optimiser_time_limit=1.0)  # the routing solver's time per optimised plan (s)
pipeline = s.Pipeline(cloud, robot, s.sidecar_base(path), plan_params=plan_params)

params = s.Params()
result = pipeline.run(params)
print(f"{len(result.slds)} SLDs, {int(result.poses.ok.sum())} posed, {result.n_segments} segments, "
      f"{result.n_isolated} isolated")
for name, p in result.plan.schedules.items():
    c, on_target = p.cost, result.plan.coverage[name]["share_ok"]
    mark = "  <- exported" if name == result.plan.default else ""
    print(f"  {name:36s} cycle {c.cycle_time_s / 60:5.1f} min, stream-on travel {c.stream_on_travel_m:5.1f} m, "
          f"{c.halts:3d} halts, {100 * on_target:3.0f} % on target{mark}")
print(f"exported: {result.plan.why}")

tighter = dataclasses.replace(params, tau_d=0.06, tau_q=tuple(t / 2 for t in params.tau_q))
again = pipeline.run(tighter, optimise=False)  # poses and pairs come from the cache
print(f"τd 0.20 -> 0.06 m and every τq halved: {result.n_segments} -> {again.n_segments} segments, "
      f"recomputed in {sum(again.seconds.values()):.2f} s")
