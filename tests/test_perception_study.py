"""Perception study end to end at tiny scale: collect -> train -> calibrate -> evaluate, plus resume,
the shipped weights, and clear errors for bad names and damaged files."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch
from conftest import ENV, TINY_MODEL

from uno_gym import catalog, conditions
from uno_gym.models.config import ModelConfig
from uno_gym.perception import load_front_end
from uno_gym.perception.collect import collect
from uno_gym.perception.dataset import completed_chunks, load_split
from uno_gym.perception.evaluate import ABLATION, COMPARISON, SENSITIVITY_METRICS
from uno_gym.perception.frames import condition_frames_and_masks
from uno_gym.perception.metrics import confusion, mean_iou
from uno_gym.perception.train import TrainConfig, train_perception
from uno_gym.perception.weights import shipped_dir
from uno_gym.preprocess import to_tensors
from uno_gym.uno import per_image_metrics

FRONT_END_NAMES = catalog.perceiving_front_ends()


def _load_tiny(root):
    return root / "weights", load_split(root / "data", "test")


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


@pytest.mark.slow
def test_tiny_study_produces_every_table(tiny_study):
    root, manifest, results = tiny_study
    grid = conditions.names()
    assert results["conditions"] == list(grid)
    for c in grid:
        assert set(results["miou"][c]) == set(COMPARISON) | {"privileged-switch"} | {f"ablation:{n}" for n in ABLATION}
        assert set(results["sensitivity"][c]) == {f"{m}/{e}" for m in SENSITIVITY_METRICS for e in ("rgb", "depth")}
    # The figures must be the ones recomputed from the written weights and data, not any numbers in range.
    weights, test = _load_tiny(root)
    for name in ("fog_0", "blackout", "depth_shot_noise"):
        rgb, depth, seg, masks = condition_frames_and_masks(test[0], conditions.resolve(name), test[1].max_depth,
                                                            seed=0)
        for front in ("rgb", "depth", "uno++", "privileged-switch"):
            extra = {"degraded": masks} if front == "privileged-switch" else {}
            probs, deltas = load_front_end(front, weights=weights).predict(rgb, depth, **extra)
            conf = confusion(torch.from_numpy(probs.argmax(1)), torch.from_numpy(seg), probs.shape[1])
            assert results["miou"][name][front] == pytest.approx(mean_iou(conf), abs=1e-6), (name, front)
        healthy = {"fog_0": "noisyor", "blackout": "depth", "depth_shot_noise": "rgb"}[name]
        assert results["miou"][name]["privileged-switch"] == pytest.approx(results["miou"][name][healthy], abs=1e-9)
        uno = load_front_end("uno", weights=weights)
        _, deltas = uno.predict(rgb, depth)
        r, d = to_tensors(rgb, depth, uno.max_depth)
        per_metric = {}
        for e, x in (("rgb", r), ("depth", d)):
            with torch.no_grad():
                values = per_image_metrics(uno.module.experts[e], uno.module.tempnets[e], x, ("temperature", "entropy"))
            for m, v in values.items():  # Table III: the mean deviation ratio per metric and modality
                per_metric[m] = uno.module.stats.ratio(e, m, v)
                assert results["sensitivity"][name][f"{m}/{e}"] == pytest.approx(float(per_metric[m].mean()), abs=1e-5)
            # UNO's delta is the per-image min of the two
            np.testing.assert_allclose(deltas[e], np.minimum(*(per_metric[m].numpy() for m in values)), atol=1e-6)
    out = root / "eval"
    for name, rows in (("ablation", len(ABLATION)), ("comparison", len(COMPARISON) + 1),  # + the privileged switch
                       ("sensitivity", len(SENSITIVITY_METRICS))):
        lines = (out / f"{name}.csv").read_text().strip().splitlines()
        assert len(lines) == rows + 1
        assert all(c in lines[0] for c in grid)
    md = (out / "tables.md").read_text()
    assert "Table I" in md and "Table II" in md and "Table III" in md and "uno++" in md
    assert "| privileged-switch (privileged) |" in md
    versus = {r[0]: r[1:] for r in csv.reader((out / "versus_best.csv").open())}
    assert "privileged-switch" not in versus["best model"]  # a reference, never the best model
    for fig in ("miou_bars.png", "qualitative.png", "temperature_maps.png"):
        assert (out / fig).stat().st_size > 1000
    assert manifest["command"] == "test" and set(manifest["validation"]) >= {"rgb", "depth", "ssma", "fusenet"}


@pytest.mark.slow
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


@pytest.mark.slow
def test_training_resumes_from_checkpoints(tiny_study, tmp_path, monkeypatch):
    """A rerun over finished checkpoints trains no epoch again; a lost checkpoint retrains that model only."""
    import shutil

    import uno_gym.perception.train as train_mod

    root, _, _ = tiny_study
    epochs_run: list[str] = []
    real_tqdm = train_mod.tqdm

    def spy(*args, **kwargs):  # train_model opens one bar per epoch it actually runs: "<kind> epoch i/n"
        epochs_run.append(kwargs.get("desc", ""))
        return real_tqdm(*args, **kwargs)

    monkeypatch.setattr(train_mod, "tqdm", spy)
    shutil.copytree(root / "weights", tmp_path / "w")
    cfg = TrainConfig(epochs=1, tempnet_epochs=1, batch_size=8, mc_samples=2, model=ModelConfig(**TINY_MODEL))
    train_perception(root / "data", tmp_path / "w", cfg, progress=False, command="test")
    assert epochs_run == []
    for kind in ("rgb", "ssma", "tempnet_depth"):
        a = torch.load(root / "weights" / f"{kind}.pt", weights_only=True)
        b = torch.load(tmp_path / "w" / f"{kind}.pt", weights_only=True)
        assert all(torch.equal(a[k], b[k]) for k in a)
    (tmp_path / "w" / "checkpoints" / "ssma.pt").unlink()
    train_perception(root / "data", tmp_path / "w", cfg, progress=False, command="test")
    assert epochs_run == ["ssma epoch 1/1"]


def _damaged_copy(root, tmp_path, name):
    import shutil

    bad = tmp_path / name
    shutil.copytree(root / "weights", bad)
    return bad


def _drop_sha256(path):
    manifest = json.loads((path / "manifest.json").read_text())
    manifest.pop("sha256")
    (path / "manifest.json").write_text(json.dumps(manifest))


@pytest.mark.slow
def test_unknown_and_damaged_inputs_raise_clear_errors(tiny_study, tmp_path):
    root, _, _ = tiny_study
    with pytest.raises(ValueError, match="unknown front-end 'unoo'.*uno\\+\\+"):
        load_front_end("unoo", weights=root / "weights")
    with pytest.raises(ValueError, match="front-end 'oracle' reads ground truth.*learned ones: .*ssma"):
        load_front_end("oracle", weights=root / "weights")
    with pytest.raises(ValueError, match="unknown environment 'Fly'; valid: .*Drive.*Navigate"):
        load_front_end("uno", env="Fly")
    with pytest.raises(ValueError, match="unknown device 'gpu0'; valid: 'cpu', 'cuda'"):
        load_front_end("uno", weights=root / "weights", device="gpu0")
    # a damaged file is caught by its sha256 record, naming the file ...
    bad = _damaged_copy(root, tmp_path, "sha")
    (bad / "ssma.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"sha256 mismatch for .*ssma\.pt"):
        load_front_end("rgb", weights=bad)
    # ... and, for directories without records, by the loader itself; each damage in its own copy so the match
    # names the one file that can cause it
    bad = _damaged_copy(root, tmp_path, "corrupt")
    _drop_sha256(bad)
    (bad / "ssma.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"corrupted weights file .*ssma\.pt"):
        load_front_end("ssma", weights=bad)
    bad = _damaged_copy(root, tmp_path, "wrong_model")
    _drop_sha256(bad)
    torch.save(torch.load(root / "weights" / "rgb.pt", weights_only=True), bad / "depth.pt")  # wrong model
    with pytest.raises(ValueError, match=r"weights file .*depth\.pt does not match the depth model"):
        load_front_end("depth", weights=bad)
    bad = _damaged_copy(root, tmp_path, "classes")
    manifest = json.loads((bad / "manifest.json").read_text())
    manifest["class_names"] = manifest["class_names"][:-1]  # the manifest no longer fits the weights files
    (bad / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"weights file .*rgb\.pt does not match the rgb model of .*manifest\.json"):
        load_front_end("rgb", weights=bad)
    bad = _damaged_copy(root, tmp_path, "calibration")
    (bad / "calibration.json").unlink()
    with pytest.raises(ValueError, match=r"calibration\.json listed in .*manifest\.json is missing"):
        load_front_end("uno", weights=bad)
    bad = _damaged_copy(root, tmp_path, "keys")
    (bad / "manifest.json").write_text(json.dumps({"class_names": ["a"]}))
    with pytest.raises(ValueError, match=r"manifest .*manifest\.json lacks max_depth, model_config, temperatures"):
        load_front_end("rgb", weights=bad)
    with pytest.raises(ValueError, match="no perception weights"):
        load_front_end("rgb", weights=tmp_path / "missing")
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="no perception weights .*not a directory"):
        load_front_end("rgb", weights=tmp_path / "file")


@pytest.mark.slow
def test_save_weights_records_sha256_of_every_file(tiny_study):
    from uno_gym.perception.weights import sha256_file

    root, manifest, _ = tiny_study
    written = json.loads((root / "weights" / "manifest.json").read_text())
    files = {f"{k}.pt" for k in ("rgb", "depth", "fusenet", "ssma", "tempnet_rgb", "tempnet_depth")} | {"calibration.json"}
    assert set(written["sha256"]) == files | {"calibration_loop.json"}  # the loop calibration's record is added
    for name, digest in written["sha256"].items():
        assert digest == sha256_file(root / "weights" / name)


@pytest.mark.parametrize("env", ["Drive", "Navigate"])
def test_shipped_weights_are_verified(env, tmp_path, monkeypatch):
    """The shipped manifests carry sha256 records that match, and a shipped file that does not is refused."""
    import shutil

    import uno_gym.perception.weights as weights_mod
    from uno_gym.perception.weights import sha256_file

    path = shipped_dir(env)
    if env != "Drive" and not (path / "manifest.json").exists():
        pytest.skip(f"no shipped weights for {env} in this checkout")
    manifest = json.loads((path / "manifest.json").read_text())
    assert set(manifest["sha256"]) == {*manifest["files"], "calibration.json", "calibration_loop.json"}
    for name, digest in manifest["sha256"].items():
        assert sha256_file(path / name) == digest, name
    fake = tmp_path / "weights"
    shutil.copytree(path.parent, fake)
    monkeypatch.setattr(weights_mod, "SHIPPED", fake)  # a copy that counts as shipped
    (fake / path.name / "tempnet_rgb.pt").write_bytes(b"tampered")
    with pytest.raises(ValueError, match=r"sha256 mismatch for .*tempnet_rgb\.pt"):
        load_front_end("uno", env=env)
    unrecorded = json.loads((fake / path.name / "manifest.json").read_text())
    unrecorded.pop("sha256")
    (fake / path.name / "manifest.json").write_text(json.dumps(unrecorded))
    with pytest.raises(ValueError, match="has no 'sha256' records"):
        load_front_end("rgb", env=env)


class _DeviceTensor:
    """Stands in for a CUDA result tensor: ``.numpy()`` refuses, as torch does off the CPU, until ``.cpu()``."""

    moved = 0

    def __init__(self, t: torch.Tensor) -> None:
        self.t = t

    def detach(self):
        return self

    def cpu(self) -> torch.Tensor:
        _DeviceTensor.moved += 1
        return self.t

    def numpy(self):
        raise TypeError("can't convert cuda:0 device type tensor to numpy. Use Tensor.cpu() first")


@pytest.mark.slow
def test_front_end_device(tiny_study, monkeypatch):
    from uno_gym.perception.loader import LearnedFrontEnd

    root, _, _ = tiny_study
    rgb = np.random.default_rng(1).integers(0, 255, (2, 32, 32, 3), dtype=np.uint8)
    depth = np.full((2, 32, 32, 1), 4.0, np.float32)
    cpu = load_front_end("uno", weights=root / "weights", device="cpu", backend="eager")  # the module itself runs
    assert cpu.device == torch.device("cpu") and next(cpu.module.parameters()).device.type == "cpu"
    probs, deltas = cpu.predict(rgb, depth)
    # results that live on another device come back through .cpu(): wrap the module's outputs as if on CUDA
    inner = cpu.module
    wrapped = LearnedFrontEnd("uno", inner, cpu.num_classes, cpu.max_depth, cpu.class_names, device="cpu",
                              backend="eager")
    monkeypatch.setattr(wrapped, "module", lambda r, d: (lambda p, dl: (_DeviceTensor(p), {
        k: _DeviceTensor(v) for k, v in dl.items()}))(*inner(r, d)))
    _DeviceTensor.moved = 0
    p2, d2 = wrapped.predict(rgb, depth)
    assert _DeviceTensor.moved == 1 + len(deltas)
    np.testing.assert_array_equal(p2, probs)
    assert p2.dtype == np.float32 and set(d2) == set(deltas)
    # on the meta device the networks and their inputs move there (shapes only, no data)
    meta = load_front_end("rgb", weights=root / "weights", device="meta")
    assert next(meta.module.parameters()).device.type == "meta"
    out, _ = meta.predict_tensors(*to_tensors(rgb, depth, meta.max_depth))
    assert out.device.type == "meta" and tuple(out.shape) == (2, 6, 32, 32)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="needs CUDA"):
            load_front_end("rgb", weights=root / "weights", device="cuda")


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["uno_gym/Drive-v0", "uno_gym/Navigate-v0"])
def test_uno_delta_falls_under_blackout(env_id):
    """Behaviour, not plumbing: the shipped RGB expert + TempNet give delta ~1 on clean frames and well under it
    under blackout (rendered frames; measured 1.00 -> 0.44 on Drive, 0.99 -> 0.40 on Navigate). A 10-epoch tiny
    network trained through the pooling switches does not show it reliably (0.96 under blackout), so this
    holds the trained networks to it."""
    import gymnasium as gym

    from uno_gym.perception.loader import load_front_end

    uno = load_front_end("uno", env_id)
    delta = {}
    for name in ("fog_0", "blackout"):
        env = gym.make(env_id, condition=name)
        frames = [env.reset(seed=1000 + i)[0] for i in range(4)]
        env.close()
        _, d = uno.predict(np.stack([f["rgb"] for f in frames]), np.stack([f["depth"] for f in frames]))
        delta[name] = float(d["rgb"].mean())
    assert delta["fog_0"] > 0.95 and delta["blackout"] < delta["fog_0"] - 0.2, delta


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
