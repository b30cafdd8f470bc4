"""The v1 grid as data: families, their conditions, and disjointness from the validation degradations."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from uno_gym import catalog
from uno_gym import conditions as cond_lib

ROOT = Path(__file__).resolve().parents[1]
VALIDATION = {*catalog.VALIDATION_DEGRADATIONS, *catalog.VALIDATION_SENSOR_FAILURES}
FAMILIES = ("clean", "rgb", "depth", "joint", "complementary")


def _stage_conditions(name: str) -> list[cond_lib.Condition]:
    return [c for _, c in cond_lib.stages(name)]


def _parts(name: str) -> set[str]:
    return {p.part_name for c in _stage_conditions(name) for p in c.degradations}


def _sensors(name: str) -> set[str]:
    hit = set()
    for c in _stage_conditions(name):
        hit.update(c.modalities)
        if c.fog not in catalog.TRAIN_FOGS:
            hit.add("rgb")
    return hit


def test_the_v1_grid_by_family():
    grid = catalog.PROTOCOL_GRIDS["v1"]
    assert tuple(grid) == FAMILIES
    assert grid["clean"] == ("fog_0", "fog_50")
    assert len(grid["joint"]) >= 4 and len(grid["complementary"]) >= 2
    for name in catalog.protocol_grid("v1"):
        cond_lib.check_name(name)
    assert all(not _sensors(n) for n in grid["clean"])
    assert all(_sensors(n) == {"rgb"} for n in grid["rgb"])
    assert all(_sensors(n) == {"depth"} for n in grid["depth"])
    assert all(_sensors(n) == {"rgb", "depth"} for n in (*grid["joint"], *grid["complementary"]))
    paper = {c.name for c in cond_lib.PAPER_GRID}
    assert paper <= set(catalog.protocol_grid("v1"))  # the paper's twelve stay in the grid


def test_validation_counterpart_has_the_same_failure_families():
    val = catalog.VALIDATION_GRIDS["v1"]
    assert set(val) == {"rgb", "depth", "joint", "complementary"}
    assert len(val["joint"]) >= 4 and len(val["complementary"]) >= 2
    for name in catalog.protocol_grid("v1", validation=True):
        cond_lib.check_name(name)
    assert all(_sensors(n) == {"rgb", "depth"} for n in (*val["joint"], *val["complementary"]))
    with pytest.raises(ValueError, match="unknown grid version"):
        catalog.protocol_grid("v0")


def test_the_v1_grid_is_disjoint_from_the_validation_degradations():
    study, validation = catalog.protocol_grid("v1"), catalog.protocol_grid("v1", validation=True)
    assert not set(study) & set(validation)
    study_parts = set().union(*(_parts(n) for n in study))
    validation_parts = set().union(*(_parts(n) for n in validation))
    assert not study_parts & VALIDATION, study_parts & VALIDATION
    assert validation_parts <= VALIDATION, validation_parts - VALIDATION


def test_complementary_failures_kill_each_sensor_in_a_moving_region():
    for name in (*catalog.PROTOCOL_GRIDS["v1"]["complementary"], *catalog.VALIDATION_GRIDS["v1"]["complementary"]):
        c = cond_lib.resolve(name)
        shares = set()
        for seed in range(6):
            m = cond_lib.degraded_masks(c, 32, 32, seed)
            assert not (m["rgb"] & m["depth"]).any() and (m["rgb"] | m["depth"]).all()
            assert 0 < m["rgb"].mean() < 1
            shares.add(round(float(m["rgb"].mean()), 3))
        assert len(shares) > 1  # the split moves between episodes
        assert {p.severity for p in c.parts} == {5}  # dead sensors


def test_joint_severities_are_the_committed_choice():
    """The catalogue's joint conditions are what benchmarks/choose_joint_severities.py chose (committed output)."""
    res = json.loads((ROOT / "docs/results/v1_grid/severities.json").read_text())
    assert res["split"] == "val" and res["experts"] == ["rgb", "depth"]
    for grid in (catalog.PROTOCOL_GRIDS["v1"], catalog.VALIDATION_GRIDS["v1"]):
        for name in grid["joint"]:
            assert res["joint"][name]["chosen"], name
            assert catalog.COMPOSITE_CONDITIONS[name] == res["joint"][name]["spec"], name
            c = cond_lib.resolve(name)
            assert c.modalities == ("rgb", "depth")
