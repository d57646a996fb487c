"""The exported plan as the app shows and plays it, whether just computed or reopened from a file:
``sldseg.core.plans.waypoints.Waypoints`` either way."""

from __future__ import annotations

from sldseg.core.pipeline import Result
from sldseg.core.plans.waypoints import Waypoints


def result_waypoints(result: Result) -> Waypoints:
    """The default plan of a computed result, as the plan file would hold it."""
    return result.plan.chosen.waypoints(result.slds.centres, result.slds.normals, result.poses.q, result.labels)
