"""Conditions: how an episode's sensors are degraded.

``grid``: the named test conditions (``PAPER_GRID``), fog levels, schedules, composites and their kinds;
``parts``: one degradation of a composite condition; ``regions``: where in the frame a part applies.
Everything is re-exported here (``uno_gym.conditions.resolve``, ``uno_gym.conditions.Part``, ...).
"""

from __future__ import annotations

from .grid import (  # noqa: F401  (_FOG_RE: the fog-name pattern plugins refuse as names)
    _FOG_RE,
    CONDITION_KINDS,
    DEFAULT_SEVERITY,
    FOG_RANGE,
    OOD_CONDITIONS,
    PAPER_GRID,
    SCHEDULES,
    TRAIN_CONDITIONS,
    Condition,
    Part,
    check_fog,
    check_name,
    check_severity,
    composite,
    condition_kind,
    corrupt,
    degraded_masks,
    degraded_sensors,
    effective_fog,
    fog_condition,
    is_out_of_distribution,
    is_schedule_name,
    names,
    parse_part,
    part_only_names,
    resolve,
    resolve_schedule,
    stages,
    stream_view,
    valid_parts,
)
from .regions import REGIONS, HalfPlane, MaskRegion, Patch, Rect, Region, register_region

__all__ = ["CONDITION_KINDS", "Condition", "DEFAULT_SEVERITY", "FOG_RANGE", "HalfPlane", "MaskRegion", "OOD_CONDITIONS",
           "PAPER_GRID", "Part", "Patch", "REGIONS", "Rect", "Region", "SCHEDULES", "TRAIN_CONDITIONS", "check_fog",
           "check_name", "check_severity", "composite", "condition_kind", "corrupt", "degraded_masks",
           "degraded_sensors", "effective_fog", "fog_condition", "is_out_of_distribution", "is_schedule_name", "names",
           "parse_part", "part_only_names", "register_region", "resolve", "resolve_schedule", "stages", "stream_view",
           "valid_parts"]
