"""The one pass of the experts over frames (``uno_gym.perception.expert_pass``) and the one owner of
``calibration_loop.json`` (``uno_gym.perception.loop_calibration``): each gives what its callers computed (and
wrote) before they were merged, on seeded frames through the shipped Drive weights."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from uno_gym.perception.weights import load_models, shipped_dir

WEIGHTS = shipped_dir("Drive")


@pytest.fixture(scope="module")
def frames():
    rng = np.random.default_rng(0)
    return (rng.integers(0, 256, (5, 64, 64, 3), dtype=np.uint8),
            rng.uniform(0, 40, (5, 64, 64, 1)).astype(np.float32))


def _batches(rgb, depth, max_depth, batch=2):
    """The batching every caller did by hand."""
    from uno_gym.preprocess import to_tensors

    for i in range(0, len(rgb), batch):
        yield to_tensors(rgb[i : i + batch], depth[i : i + batch].astype(np.float32), max_depth)


def _equal(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for k in a:
        if isinstance(a[k], dict):
            _equal(a[k], b[k])
        else:
            np.testing.assert_array_equal(a[k], b[k])


def test_expert_metrics_is_the_old_diagnose_pass(frames):
    """``inspect diagnose`` / ``calibrate loop``: per_image_metrics of each expert (was ``diagnose.frame_metrics``)."""
    from uno_gym.perception.expert_pass import expert_metrics
    from uno_gym.uno import per_image_metrics

    models, manifest = load_models(WEIGHTS)
    old: dict = {}
    with torch.no_grad():
        for r, d in _batches(*frames, float(manifest["max_depth"])):
            for expert, x in (("rgb", r), ("depth", d)):
                for m, v in per_image_metrics(models[expert], models[f"tempnet_{expert}"], x,
                                              ("entropy", "temperature")).items():
                    old.setdefault(expert, {}).setdefault(m, []).append(v.numpy())
    old = {e: {m: np.concatenate(v) for m, v in per.items()} for e, per in old.items()}
    _equal(expert_metrics(WEIGHTS, *frames, batch=2), old)


def test_frame_deltas_and_disagreement_are_the_old_passes(frames):
    """``inspect delta-profile`` (δ, peak entropy, consistency ratio) and ``calibrate consistency`` (disagreement)."""
    from uno_gym import catalog, links
    from uno_gym.agents.calibrate.consistency import LINK, frame_disagreement
    from uno_gym.agents.inspect.delta_profile import GDC_LINK, frame_deltas, region_peak
    from uno_gym.perception.loader import load_loop_calibration
    from uno_gym.uncertainty import DeltaCalibrator, entropy, image_mean

    models, manifest = load_models(WEIGHTS)
    loop = load_loop_calibration(WEIGHTS, len(manifest["class_names"]), required=True)
    cal = DeltaCalibrator(loop.stats, ("rgb", "depth"), ("entropy", "temperature"))
    cons = links.statistic_calibrator(GDC_LINK, loop.statistics(catalog.link_type(GDC_LINK)))
    statistic = links.link_maths(LINK).statistic
    old: dict = {}
    disagreement = []
    with torch.no_grad():
        for r, d in _batches(*frames, float(manifest["max_depth"])):
            values, peaks, logits = [], {}, []
            for name, x in (("rgb", r), ("depth", d)):
                z = models[name](x)
                h = entropy(z)
                logits.append(z)
                values.append(torch.stack([image_mean(h), image_mean(models[f"tempnet_{name}"](x))]))
                peaks[name] = region_peak(h.numpy())
            delta = cal(torch.stack(values)).numpy()
            old.setdefault("consistency", []).append(links.statistic_ratio(GDC_LINK, cons, torch.stack(logits)).numpy())
            for j, name in enumerate(("rgb", "depth")):
                old.setdefault(name, []).append(delta[j])
                old.setdefault(f"{name}_peak", []).append(peaks[name])
            disagreement.append(statistic(torch.stack(logits)).numpy())
    _equal(frame_deltas(WEIGHTS, *frames, batch=2), {k: np.concatenate(v) for k, v in old.items()})
    np.testing.assert_array_equal(frame_disagreement(WEIGHTS, *frames, batch=2), np.concatenate(disagreement))


def _old_write(weights, data, command, key):
    """What each writer did before ``loop_calibration`` owned the file: dump sorted, then the manifest's record."""
    from uno_gym.provenance import sha256_file, write_json_atomic

    path = weights / "calibration_loop.json"
    write_json_atomic(path, data, sort_keys=True, newline=True)
    manifest = json.loads((weights / "manifest.json").read_text())
    manifest.setdefault("sha256", {})[path.name] = sha256_file(path)
    if command is not None:
        manifest[key] = command
    write_json_atomic(weights / "manifest.json", manifest, newline=True)


def test_loop_calibration_writes_the_bytes_the_jobs_wrote(tmp_path):
    """``calibrate loop`` replaces the file, ``calibrate consistency`` and ``calibrate link`` update keys: through
    the owner the file and the manifest come out byte for byte as the jobs wrote them themselves."""
    from uno_gym.agents.calibrate.choose_link import write_choice
    from uno_gym.agents.calibrate.consistency import fit_consistency, write_consistency
    from uno_gym.agents.calibrate.loop import write_loop_calibration
    from uno_gym.perception import loop_calibration
    from uno_gym.uncertainty import CalibrationStats

    new, old = tmp_path / "new", tmp_path / "old"
    for d in (new, old):
        shutil.copytree(WEIGHTS, d)
    shipped = loop_calibration.read(WEIGHTS)
    stats = CalibrationStats.from_dict(shipped)
    cons = fit_consistency(np.array([0.1, 0.2, 0.4]), stats.num_classes)

    def same():
        for name in ("calibration_loop.json", "manifest.json"):
            assert (new / name).read_bytes() == (old / name).read_bytes(), name

    write_loop_calibration(new, stats, 1.5, {"rule": "x"}, {"command": "loop cmd"})
    _old_write(old, {**stats.to_dict(), "link_power": 1.5, "link_selection": {"rule": "x"},
                     "source": {"command": "loop cmd"}}, "loop cmd", "loop_calibration")
    same()
    write_consistency(new, cons, {"command": "cons cmd"})
    data = json.loads((old / "calibration_loop.json").read_text())
    _old_write(old, {**data, "consistency": cons.to_dict(), "consistency_source": {"command": "cons cmd"}},
               "cons cmd", "consistency")
    same()
    for k, selection, front_end, stem in ((6.0, {"rule": "y", "command": "link cmd"}, "uno++-gd", "relative_link"),
                                          (2.0, {"rule": "z"}, "uno++-gdc", "consistency_link")):
        write_choice(new, k, selection, front_end)
        data = json.loads((old / "calibration_loop.json").read_text())
        _old_write(old, {**data, f"{stem}_power": k, f"{stem}_selection": selection}, selection.get("command"), stem)
        same()
    # the manifest's record follows the file, and the loader reads what was written
    manifest = json.loads((new / "manifest.json").read_text())
    from uno_gym.provenance import sha256_file

    assert manifest["sha256"]["calibration_loop.json"] == sha256_file(new / "calibration_loop.json")
    loop = loop_calibration.load(new, stats.num_classes, required=True, experts=("rgb", "depth"))
    assert (loop.link_power, loop.relative_link_power, loop.consistency_link_power) == (1.5, 6.0, 2.0)
    # a key dropped, the rest kept; no file: the writers' message
    loop_calibration.update(new, {}, drop=["relative_link_power"])
    assert "relative_link_power" not in loop_calibration.read(new) and "consistency" in loop_calibration.read(new)
    (new / "calibration_loop.json").unlink()
    with pytest.raises(ValueError, match="calibrate loop` first"):
        write_choice(new, 1.0, {})
