"""uno_gym.conditions: validation of severities, fog levels, conditions and schedules (NumPy scalars included)."""

from __future__ import annotations

import numpy as np
import pytest

from uno_gym import conditions
from uno_gym.conditions import Condition

VALID_SEVERITIES = [1, 5, np.int64(3), np.int32(1), np.uint8(5), np.int16(2)]
BAD_SEVERITIES = [0, 6, -1, 3.5, 3.0, np.float64(3), True, np.bool_(True), "3", [3]]  # None: the default (valid)


@pytest.mark.parametrize("severity", VALID_SEVERITIES)
def test_numpy_and_python_integer_severities_accepted(severity):
    assert conditions.check_severity(severity) == int(severity)
    c = conditions.resolve("snow", severity=severity)
    assert c.severity == int(severity) and type(c.severity) is int
    assert conditions.resolve("depth_shot_noise").with_severity(severity).severity == int(severity)
    sched = conditions.resolve_schedule("rgb_camera_failing", severity)
    assert all(c.severity == int(severity) for _, c in sched)


@pytest.mark.parametrize("severity", BAD_SEVERITIES)
def test_bad_severities_name_the_valid_range(severity):
    with pytest.raises(ValueError, match="severity must be an integer from 1 to 5"):
        conditions.resolve("snow", severity=severity)
    with pytest.raises(ValueError, match="1 to 5"):
        conditions.resolve("snow").with_severity(severity)
    with pytest.raises(ValueError, match="1 to 5"):
        Condition("x", modality="rgb", corruption="snow", severity=severity)


@pytest.mark.parametrize("fog", [0, 0.0, 1e-5, 12.5, np.float32(33.3), np.float64(99.99999), np.int64(50), 100])
def test_fog_condition_any_level(fog):
    c = conditions.fog_condition(fog)
    assert c.fog == float(fog) and c.corruption is None and c.modality is None
    assert c.in_distribution == (float(fog) in (0.0, 50.0))
    again = conditions.resolve(c.name)  # the name round-trips, exponent notation included
    assert again.fog == pytest.approx(c.fog, rel=1e-5) and again.corruption is None


def test_fog_condition_reuses_the_grid_entries():
    assert conditions.fog_condition(50) is conditions.resolve("fog_50")
    assert conditions.fog_condition(np.float32(0)).name == "fog_0"
    assert conditions.fog_condition(1e-5).name == "fog_1e-05"


@pytest.mark.parametrize("fog", [-1, -1e-9, 100.0001, float("nan"), float("inf"), "50", True, None, [50]])
def test_bad_fog_names_the_valid_range(fog):
    with pytest.raises(ValueError, match=r"fog must be a number within 0\.\.100"):
        conditions.check_fog(fog)
    with pytest.raises(ValueError, match=r"fog must be a number within 0\.\.100"):
        conditions.fog_condition(fog)


@pytest.mark.parametrize("name", ["fog_101", "fog_100.5", "fog_1e3"])
def test_fog_names_out_of_range(name):
    with pytest.raises(ValueError, match=r"0\.\.100"):
        conditions.resolve(name)


@pytest.mark.parametrize("name", ["fog_0", "fog_7", "fog_37.25", "fog_1e-05", "fog_2.5E+01"])
def test_fog_names_in_range(name):
    assert conditions.resolve(name).fog == float(name[4:])


def test_every_grid_condition_resolves_to_itself():
    for c in conditions.PAPER_GRID:
        assert conditions.resolve(c.name) == c
        assert conditions.resolve(c) is c


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"name": ""}, "non-empty str"),
        ({"name": "x", "modality": "thermal", "corruption": "snow"}, r"modality must be one of \['rgb', 'depth'\]"),
        ({"name": "x", "modality": "rgb"}, "given together"),
        ({"name": "x", "corruption": "snow"}, "given together"),
        ({"name": "x", "modality": "rgb", "corruption": "sandstorm"}, "unknown rgb corruption.*valid"),
        ({"name": "x", "modality": "depth", "corruption": "snow"}, "unknown depth corruption.*dropout"),
        ({"name": "x", "fog": 120}, r"fog must be a number within 0\.\.100"),
    ],
)
def test_condition_validates_its_fields(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Condition(**kwargs)


def test_unknown_condition_lists_the_choices():
    with pytest.raises(ValueError, match="unknown condition 'sandstorm'; valid: the paper grid") as e:
        conditions.resolve("sandstorm")
    assert "fog_N" in str(e.value) and "depth_" in str(e.value) and "motion_blur" in str(e.value)
    with pytest.raises(ValueError, match="must be a name"):
        conditions.resolve(3)


def test_schedules_accept_numpy_steps_and_mappings():
    a = conditions.resolve_schedule([(np.int64(0), "fog_0"), (np.uint8(5), "snow")], severity=np.int64(4))
    b = conditions.resolve_schedule({0: "fog_0", 5: "snow"}, severity=4)
    assert a == b and a[1] == (5, conditions.resolve("snow", 4)) and type(a[1][0]) is int
    late = conditions.resolve_schedule([(10, "frost")])
    assert late[0] == (0, conditions.resolve("fog_0")) and late[1][0] == 10


@pytest.mark.parametrize(
    "schedule, match",
    [
        ("meteor", r"unknown schedule 'meteor'; valid: \['fog_rolling_in'"),
        ([], "at least one"),
        (42, "schedule must be a name"),
        ([(0, "snow"), (0, "frost")], "distinct"),
        ([(-1, "snow")], "non-negative integers"),
        ([(1.5, "snow")], "non-negative integers"),
        ([(True, "snow")], "non-negative integers"),
        (["snow"], r"\(step, condition\) pairs"),
        ([(0, "sandstorm")], "unknown condition"),
    ],
)
def test_bad_schedules(schedule, match):
    with pytest.raises(ValueError, match=match):
        conditions.resolve_schedule(schedule)


def test_condition_kinds_and_degraded_sensors_are_one_implementation():
    from uno_gym.agents.benchmark import protocol
    from uno_gym.agents.report import report, stats
    from uno_gym.degrade import checks

    assert stats.condition_kind is conditions.condition_kind and conditions.check_severity is checks.check_severity
    assert not hasattr(protocol, "degraded_sensor") and not hasattr(report, "degraded_sensor")
    kinds = {"fog_0": "clean", "clean": "clean", "fog_50": "in_distribution", "fog_100": "ood", "snow": "ood",
             "fog_25": "ood", "fog_rolling_in": "ood", "joint_snow_shot": "ood", "no_such_condition": "unknown"}
    for name, kind in kinds.items():
        assert conditions.condition_kind(name) == kind, name
        if kind != "unknown":
            assert conditions.is_out_of_distribution(name) == (kind == "ood")
    sensors = {"fog_0": (), "fog_50": (), "fog_25": ("rgb",), "fog_100": ("rgb",), "blackout": ("rgb",),
               "depth_shot_noise": ("depth",), "fog_rolling_in": ("rgb",), "rgb_camera_failing": ("rgb",),
               "depth_sensor_failing": ("depth",), "joint_snow_shot": ("rgb", "depth"),
               "comp_blackout_lr": ("rgb", "depth"), "snow:2+frost@patch50": ("rgb",)}
    for name, want in sensors.items():
        assert conditions.degraded_sensors(name) == want, name
    with pytest.raises(ValueError, match="unknown condition"):
        conditions.degraded_sensors("no_such_condition")
    assert protocol.single_sensor_conditions(("fog_0", "blackout", "depth_sensor_failing", "joint_snow_shot")) == {
        "blackout": "depth", "depth_sensor_failing": "rgb"}
