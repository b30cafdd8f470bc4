"""Smoke tests of the cheap benchmark scripts (the timed ones run outside CI, see README "Benchmarks")."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

ROOT = Path(__file__).resolve().parents[1]


def _module(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_conv_macs_counts_every_convolution():
    macs = _module("model_macs").conv_macs
    net = nn.Sequential(nn.Conv2d(3, 8, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2), nn.Conv2d(8, 4, 1, groups=2))
    expected = 16 * 16 * 8 * 3 * 9 + 8 * 8 * 4 * 4 * 1
    assert macs(net, torch.zeros(1, 3, 16, 16)) == expected


def test_model_macs_script_reports_the_tempnet_share():
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "model_macs.py"), "--env", "Navigate"],
                         capture_output=True, text=True, check=True, timeout=300).stdout
    assert "| tempnet_rgb |" in out and "TempNets / experts" in out


def test_perception_cost_retimes_the_cost_column_only(tiny_study, tmp_path, capsys):
    import json
    import shutil

    root, _, _ = tiny_study
    out = tmp_path / "eval"
    shutil.copytree(root / "eval", out)
    before = json.loads((out / "results.json").read_text())
    _module("perception_cost").main(["uno_gym/Navigate-v0", "--data", str(root / "data"), "--results", str(out),
                                     "--weights", str(root / "weights")])
    after = json.loads((out / "results.json").read_text())
    assert after["miou"] == before["miou"] and set(after["cost"]) == set(before["cost"])
    assert all(c["ms_per_frame"] > 0 for c in after["cost"].values())
    assert "uno++-gdc" in capsys.readouterr().out and "uno++-gdc" in (out / "tables.md").read_text()


def test_backend_agreement_compares_eager_and_fast_frame_by_frame(tiny_study, tmp_path, capsys):
    import json

    root, _, _ = tiny_study
    out = tmp_path / "agreement.json"
    report = _module("backend_agreement").main(["uno_gym/Navigate-v0", "--data", str(root / "data"), "--frames", "2",
                                                "--front-ends", "depth,uno++", "--weights", str(root / "weights"),
                                                "--out", str(out)])
    assert set(report) == {"depth", "uno++"} and json.loads(out.read_text())["results"] == report
    for per_fog in report.values():
        for s in per_fog.values():
            assert s["frames"] == 2 and 0.0 <= s["argmax_agree_min"] <= s["argmax_agree_mean"] <= 1.0
    assert {"max_dd_rgb", "max_dd_depth"} <= set(next(iter(report["uno++"].values())))
    assert "| uno++ (" in capsys.readouterr().out
    with pytest.raises(ValueError, match="--frames"):
        _module("backend_agreement").main(["uno_gym/Navigate-v0", "--data", str(root / "data"), "--frames", "0"])
