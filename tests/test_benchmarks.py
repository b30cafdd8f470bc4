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


@pytest.mark.slow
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


@pytest.mark.slow
def test_backend_agreement_compares_every_path_on_rendered_frames(tiny_study, tmp_path, capsys):
    import json

    root, _, _ = tiny_study
    out = tmp_path / "agreement.json"
    result = _module("backend_agreement").main(["uno_gym/Navigate-v0", "--frames", "1", "--front-ends", "depth,uno++",
                                                "--batches", "1,2", "--threads", "1", "--weights", str(root / "weights"),
                                                "--out", str(out)])
    assert json.loads(out.read_text())["results"] == result["results"] and set(result["results"]) == {"depth", "uno++"}
    assert result["frames"] == 3 and result["fogs"] == [0.0, 50.0, 100.0] and len(result["paths"]) == 6
    for s in result["results"].values():
        assert s["paths"] == 6 and 0.0 <= s["argmax_agree_worst"] <= 1.0 and s["max_dp_worst"] >= 0.0
    assert {"versions", "cpu", "threads"} <= set(result["environment"])
    assert "| uno++ |" in capsys.readouterr().out
    with pytest.raises(ValueError, match="--frames"):
        _module("backend_agreement").main(["uno_gym/Navigate-v0", "--frames", "0"])


@pytest.mark.slow
def test_switches_miou_and_layer_diagnosis_and_page(tiny_study, tmp_path):
    import json

    root, _, _ = tiny_study
    folder = tmp_path / "determinism"
    folder.mkdir()
    miou = _module("switches_miou").main(["uno_gym/Navigate-v0", "--data", str(root / "data"), "--front-ends", "depth",
                                          "--weights", str(root / "weights"),
                                          "--out", str(folder / "Navigate-v0-miou.json")])
    row = miou["results"]["depth"]
    assert set(row) == {"plain argmax", "switches"} and 0 <= row["switches"]["in_distribution"] <= 100
    layers = _module("pooling_ties").layer_divergence(torch.nn.Identity(), (torch.zeros(2, 1, 4, 4),), batch=2)
    assert layers["layers"] == [] and layers["first_divergent_layer"] is None
    agreement = _module("backend_agreement").main(["uno_gym/Navigate-v0", "--frames", "1", "--front-ends", "depth",
                                                   "--batches", "1", "--threads", "1", "--weights", str(root / "weights"),
                                                   "--out", str(folder / "Navigate-v0.json")])
    assert agreement["results"]["depth"]["paths"] == 3
    later = {**agreement, "results": {"rgb-later": agreement["results"]["depth"]}}  # a later job on the same paths
    (folder / "Navigate-v0-references.json").write_text(json.dumps(later))
    text = _module("determinism_report").main([str(folder)])
    assert "## Navigate-v0" in text and "| depth |" in text and json.loads((folder / "Navigate-v0.json").read_text())
    assert "| rgb-later |" in text and "later job on the same frames and paths: rgb-later" in text


def test_episode_agreement_compares_every_field_of_every_episode(tmp_path):
    agreement = _module("episode_agreement")
    a = {("fog_0", "ssma", 1): {"success": True, "steps": 10, "return": 1.5},
         ("fog_0", "ssma", 2): {"success": False, "steps": 7, "return": -1.0}}
    b = {**a, ("fog_0", "ssma", 2): {"success": False, "steps": 8, "return": -1.0}}
    row = agreement.compare(a, b)
    assert row["identical"] == 1 and row["differ"][0]["steps"] == [7, 8]
    rounding = {**a, ("fog_0", "ssma", 1): {"success": True, "steps": 10, "return": 1.5 + 1e-8}}
    assert agreement.compare(a, rounding)["identical"] == 2 and agreement.compare(a, rounding)["max_return_gap"] > 0
    with pytest.raises(ValueError, match="different episodes"):
        agreement.compare(a, {k: v for k, v in a.items() if k[2] == 1})
    with pytest.raises(ValueError, match="valid: \\['w1-fast'"):
        agreement.main(["uno_gym/Drive-v0", "--configs", "w3", "--out", str(tmp_path / "x.json")])


@pytest.mark.slow
def test_episode_agreement_runs_each_configuration(tmp_path):
    result = _module("episode_agreement").main(
        ["uno_gym/Navigate-v0", "--conditions", "fog_0", "--front-ends", "oracle", "--seeds", "1000-1000",
         "--configs", "w1-fast,w1-eager-no-onednn", "--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "a.json")])
    assert result["configs"]["w1-eager-no-onednn"]["identical"] == 1


def test_noninferiority_size_script_writes_every_boundary_point(tmp_path):
    out = tmp_path / "size.md"
    _module("noninferiority_size").main(["--draws", "400", "--out", str(out)])
    rows = [line for line in out.read_text().splitlines() if line.startswith("| 0.9")]
    assert len(rows) == 14 and all(float(r.split("|")[4]) <= 0.05 + 3 * 0.011 for r in rows)
    assert "python benchmarks/noninferiority_size.py --draws 400" in out.read_text()
