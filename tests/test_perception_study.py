"""Perception study end to end at tiny scale: collect -> train -> calibrate -> evaluate, plus resume,
the shipped weights, and clear errors for bad names and damaged files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import ENV, TINY_MODEL

from uno_gym import conditions
from uno_gym.perception import FRONT_END_NAMES, load_front_end
from uno_gym.perception.collect import collect
from uno_gym.perception.dataset import completed_chunks, load_split
from uno_gym.perception.evaluate import ABLATION, COMPARISON, SENSITIVITY_METRICS
from uno_gym.perception.train import TrainConfig, train_perception
from uno_gym.perception.weights import shipped_dir


def test_collection_resumes_without_duplicates(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    collect(ENV, str(full), 20, "train", seed=3, width=32, height=32, chunk_frames=8, progress=False)
    collect(ENV, str(part), 20, "train", seed=3, width=32, height=32, chunk_frames=8, progress=False,
            stop_after_chunks=1)
    assert completed_chunks(part, "train") == [0]
    (part / "train" / "chunk_00001.h5.tmp").write_bytes(b"half-written")  # an interrupted write
    with pytest.raises(ValueError, match="incomplete"):
        load_split(part, "train")
    collect(ENV, str(part), 20, "train", seed=3, width=32, height=32, chunk_frames=8, progress=False)
    a, _ = load_split(full, "train")
    b, meta = load_split(part, "train")
    assert len(b["rgb"]) == 20 == meta.frames
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert set(np.unique(a["fog"])) <= {0.0, 50.0}


def test_collect_refuses_a_different_dataset_in_place(tmp_path):
    collect(ENV, str(tmp_path), 8, "val", seed=0, width=32, height=32, chunk_frames=8, progress=False)
    with pytest.raises(ValueError, match="different dataset"):
        collect(ENV, str(tmp_path), 8, "val", seed=1, width=32, height=32, chunk_frames=8, progress=False)


def test_test_split_renders_each_state_at_every_fog(tmp_path):
    collect(ENV, str(tmp_path), 9, "test", seed=0, width=32, height=32, chunk_frames=9, progress=False)
    d, _ = load_split(tmp_path, "test")
    for s in np.unique(d["state_id"]):
        assert sorted(d["fog"][d["state_id"] == s].tolist()) == [0.0, 50.0, 100.0]
        segs = d["segmentation"][d["state_id"] == s]
        assert (segs == segs[0]).all(), "fog must not change the ground truth"


def test_tiny_study_produces_every_table(tiny_study):
    root, manifest, results = tiny_study
    grid = conditions.names()
    assert results["conditions"] == list(grid)
    for c in grid:
        assert set(results["miou"][c]) == set(COMPARISON) | {f"ablation:{n}" for n in ABLATION}
        assert all(0.0 <= v <= 100.0 for v in results["miou"][c].values())
        assert len(results["sensitivity"][c]) == 2 * len(SENSITIVITY_METRICS)
        assert all(0.0 < v <= 1.0 for v in results["sensitivity"][c].values())
    out = root / "eval"
    for name, rows in (("ablation", len(ABLATION)), ("comparison", len(COMPARISON)),
                       ("sensitivity", len(SENSITIVITY_METRICS))):
        lines = (out / f"{name}.csv").read_text().strip().splitlines()
        assert len(lines) == rows + 1
        assert all(c in lines[0] for c in grid)
    md = (out / "tables.md").read_text()
    assert "Table I" in md and "Table II" in md and "Table III" in md and "uno++" in md
    for fig in ("miou_bars.png", "qualitative.png", "temperature_maps.png"):
        assert (out / fig).stat().st_size > 1000
    assert manifest["command"] == "test" and set(manifest["validation"]) >= {"rgb", "depth", "ssma", "fusenet"}


def test_tiny_weights_give_every_front_end(tiny_study):
    root, _, _ = tiny_study
    rgb = np.random.default_rng(0).integers(0, 255, (2, 32, 32, 3), dtype=np.uint8)
    depth = np.full((2, 32, 32, 1), 4.0, np.float32)
    for name in FRONT_END_NAMES:
        fe = load_front_end(name, weights=root / "weights")
        probs, deltas = fe.predict(rgb, depth)
        assert probs.shape == (2, 6, 32, 32)
        np.testing.assert_allclose(probs.sum(1), 1.0, atol=1e-4)
        if name.startswith("uno"):
            assert set(deltas) >= {"rgb", "depth"} and all(((0 < d) & (d <= 1)).all() for d in deltas.values())
        single, _ = fe.predict(rgb[0], depth[0])
        assert single.shape == (1, 6, 32, 32)


def test_training_resumes_from_checkpoints(tiny_study, tmp_path):
    """A rerun over finished checkpoints trains nothing more and reproduces the same weights."""
    import shutil

    root, _, _ = tiny_study
    from uno_gym.models.config import ModelConfig

    shutil.copytree(root / "weights", tmp_path / "w")
    cfg = TrainConfig(epochs=1, tempnet_epochs=1, batch_size=8, mc_samples=2, model=ModelConfig(**TINY_MODEL))
    train_perception(root / "data", tmp_path / "w", cfg, progress=False, command="test")
    for kind in ("rgb", "ssma", "tempnet_depth"):
        a = torch.load(root / "weights" / f"{kind}.pt", weights_only=True)
        b = torch.load(tmp_path / "w" / f"{kind}.pt", weights_only=True)
        assert all(torch.equal(a[k], b[k]) for k in a)


def test_unknown_and_damaged_inputs_raise_clear_errors(tiny_study, tmp_path):
    import shutil

    root, _, _ = tiny_study
    with pytest.raises(ValueError, match="unknown front-end 'unoo'.*uno\\+\\+"):
        load_front_end("unoo", weights=root / "weights")
    with pytest.raises(ValueError, match="unknown environment"):
        load_front_end("uno", env="Fly")
    bad = tmp_path / "bad"
    shutil.copytree(root / "weights", bad)
    (bad / "ssma.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupted weights file"):
        load_front_end("ssma", weights=bad)
    torch.save(torch.load(root / "weights" / "rgb.pt", weights_only=True), bad / "depth.pt")  # wrong model
    with pytest.raises(ValueError, match="does not match"):
        load_front_end("depth", weights=bad)
    manifest = json.loads((bad / "manifest.json").read_text())
    manifest["class_names"] = manifest["class_names"][:-1]
    (bad / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError):
        load_front_end("rgb", weights=bad)
    with pytest.raises(ValueError, match="no perception weights"):
        load_front_end("rgb", weights=tmp_path / "missing")


@pytest.mark.parametrize("env", ["Drive", "Navigate"])
def test_shipped_weights_load_and_predict(env):
    path = shipped_dir(env)
    if env != "Drive" and not (path / "manifest.json").exists():
        pytest.skip(f"no shipped weights for {env} in this checkout")  # Drive's must always ship
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["command"] and "seed" in manifest and manifest["data"]["train_frames"] > 0
    n = len(manifest["class_names"])
    rgb = np.zeros((64, 64, 3), np.uint8)
    depth = np.full((64, 64, 1), 10.0, np.float32)
    for name in FRONT_END_NAMES:
        probs, _ = load_front_end(name, env=env).predict(rgb, depth)
        assert probs.shape == (1, n, 64, 64) and np.isfinite(probs).all()
        np.testing.assert_allclose(probs.sum(1), 1.0, atol=1e-4)
