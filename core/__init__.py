"""sldseg's method as a library: the front door.

From a scan to a robot program in the paper's order (see examples/ for runnable scripts)::

    import sldseg.core as s

    cloud = s.load_cloud("scan.ply")                          # points (n, 3) m, normals if the file has them
    slds = s.generate_slds(cloud.points, cloud.normals, s.Params())
    robot = s.Robot.default()                                 # an immutable description
    env = s.Environment(cloud.points)
    T, _ = s.automatic_base(slds, cloud.normals is not None, robot, env)   # or s.base_pose(x, y, z, yaw)
    poses = s.select_poses(slds, robot, T, env)               # the base is an argument
    result = s.Pipeline(cloud, robot, T).run(s.Params())      # graphs, segments, the six plans, coverage

Every error sldseg raises on purpose is a `SldsegError` (a ValueError).

The names load on first use (PEP 562), so a program that imports one module of sldseg (the
plan file reader, say) does not pay for the robot, the solvers and Dask.
"""

from __future__ import annotations

import importlib

#: Where each public name lives, module (under sldseg.core) → names.
_HOMES = {
    "campaign.export": ("load_campaign", "write_campaign"),
    "campaign.rail": ("ground_bases", "ground_site", "rail_bases", "rail_site"),
    "campaign.stations": ("Campaign", "CampaignParams", "Station", "plan_campaign"),
    "clouds.cloud": ("Cloud", "load_cloud"),
    "clouds.sld": ("SLDs", "generate_slds"),
    "clouds.sld_io": ("load_slds", "save_slds"),
    "errors": ("RobotError", "SldsegError"),
    "params": ("Params",),
    "pipeline": ("Pipeline", "Result", "robot_description"),
    "plans.cost": ("PlanCost", "Rates"),
    "plans.coverage": ("CoverageParams", "CoverageReport", "plan_coverage"),
    "plans.executable": ("Executable", "executable_plan"),
    "plans.formats.plan_file": ("PlanContext", "load_plan", "plan_document", "write_plan"),
    "plans.formats.programs": ("FORMATS", "write_program"),
    "plans.links": ("LinkParams", "plan_links"),
    "plans.motion": ("MotionParams", "Program", "Transition", "check_program"),
    "plans.pass_plan": ("pass_waypoints",),
    "plans.passes": ("PassParams", "segment_passes"),
    "plans.plan": ("Plan", "PlanParams", "PathPoints", "plan_blasting"),
    "plans.verify": ("read_program", "verify_program"),
    "plans.waypoints": ("Waypoints", "check_robot", "plan_waypoints"),
    "robot.diagnose": ("Diagnosis", "diagnose", "diagnose_sld"),
    "robot.environment": ("Environment",),
    "robot.model": ("Robot", "base_pose"),
    "robot.placed": ("PlacedRobot",),
    "robot.placement": ("automatic_base", "sidecar_base", "suggest_base"),
    "robot.poses": ("STATUS_NAMES", "Discs", "Poses", "SolverParams", "Status", "select_poses", "within_reach"),
    "robot.task": ("TaskParams",),
    "segments.clustering": ("cluster", "segment_slds"),
    "segments.graphs": ("PairCriteria", "combined_edges", "edge_masks", "pair_criteria"),
    "settings": ("Settings", "read_settings", "write_settings"),
}
_MODULE_OF = {name: module for module, names in _HOMES.items() for name in names}


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'sldseg.core' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"sldseg.core.{module}"), name)
    globals()[name] = value  # found once: later lookups are plain attribute reads
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


__all__ = [
    # loading and SLDs
    "Cloud", "load_cloud", "Params", "SLDs", "generate_slds", "save_slds", "load_slds",
    # the robot and its poses
    "Robot", "PlacedRobot", "base_pose", "Environment", "TaskParams", "SolverParams", "Discs", "Poses", "Status",
    "STATUS_NAMES", "select_poses", "within_reach", "suggest_base", "automatic_base", "sidecar_base",
    "Diagnosis", "diagnose", "diagnose_sld",
    # graphs and segments
    "PairCriteria", "pair_criteria", "edge_masks", "combined_edges", "cluster", "segment_slds",
    # plans, their cost and coverage
    "Pipeline", "Result", "PlanParams", "Plan", "plan_blasting", "Rates", "PlanCost", "CoverageParams",
    "CoverageReport", "plan_coverage", "Waypoints", "plan_waypoints", "PassParams", "segment_passes",
    "pass_waypoints", "PathPoints",
    # the program's motion, replayed as the controller runs it
    "MotionParams", "Program", "Transition", "check_program", "Executable", "executable_plan", "LinkParams",
    "plan_links", "read_program", "verify_program",
    # export
    "PlanContext", "plan_document", "write_plan", "load_plan", "robot_description", "check_robot", "FORMATS",
    "write_program",
    # campaigns
    "CampaignParams", "Campaign", "Station", "plan_campaign", "rail_bases", "rail_site", "ground_bases",
    "ground_site", "write_campaign", "load_campaign",
    # settings and errors
    "Settings", "read_settings", "write_settings", "SldsegError", "RobotError",
]
