"""Scene-level bootstrap of the perception tables, and the scene-based collector it rests on."""

from __future__ import annotations

import numpy as np
import pytest

from uno_gym import catalog
from uno_gym.perception import bootstrap as boot
from uno_gym.perception.collect import collect, scene_seed
from uno_gym.perception.dataset import LEGACY_SCENE, load_split
from uno_gym.perception.metrics import confusion, mean_iou

ENV = "uno_gym/Drive-v0"


def test_unit_confusion_splits_the_confusion_by_unit():
    rng = np.random.default_rng(0)
    pred, target = rng.integers(0, 3, (6, 4, 4)), rng.integers(0, 3, (6, 4, 4))
    units = np.array([0, 0, 1, 2, 2, 2])
    per_unit = boot.unit_confusion(pred, target, units, 3, 3)
    assert per_unit.shape == (3, 3, 3)
    for u in range(3):
        np.testing.assert_array_equal(per_unit[u], confusion(pred[units == u], target[units == u], 3))
    np.testing.assert_array_equal(per_unit.sum(0), confusion(pred, target, 3))


def test_miou_samples_match_mean_iou_and_skip_absent_classes():
    confs = np.array([[[5, 1, 0], [2, 3, 0], [0, 0, 0]], [[1, 0, 0], [0, 0, 0], [0, 4, 2]]], float)
    np.testing.assert_allclose(boot.miou_samples(confs), [mean_iou(c) for c in confs])
    # hand-worked: classes 0, 1 present in the first: IoU 5/8 and 3/6 -> 56.25 %
    assert boot.miou_samples(confs)[0] == pytest.approx(100 * (5 / 8 + 3 / 6) / 2)


def test_resample_weights_are_deterministic_multinomial_counts():
    w = boot.resample_weights(7, draws=50, seed=3)
    assert w.shape == (50, 7) and np.all(w.sum(1) == 7) and np.all(w >= 0)
    np.testing.assert_array_equal(w, boot.resample_weights(7, draws=50, seed=3))
    assert not np.array_equal(w, boot.resample_weights(7, draws=50, seed=4))
    with pytest.raises(ValueError, match="at least one scene"):
        boot.resample_weights(0)


def test_scene_bootstrap_is_wider_than_a_frame_bootstrap_when_scenes_cluster():
    """10 scenes of 10 frames, each scene all right or all wrong (5 of each): the scene bootstrap sees 10
    independent units (interval about +-0.31 on accuracy), a frame bootstrap wrongly sees 100 (about +-0.10)."""
    scenes, frames = 10, 10
    correct = np.repeat(np.arange(scenes) % 2 == 0, frames)  # per frame
    target = np.zeros((scenes * frames, 1, 1), np.int64)
    pred = np.where(correct[:, None, None], 0, 1)
    by_scene = boot.unit_confusion(pred, target, np.repeat(np.arange(scenes), frames), scenes, 2)
    by_frame = boot.unit_confusion(pred, target, np.arange(scenes * frames), scenes * frames, 2)

    def accuracy_interval(unit_conf):
        w = boot.resample_weights(len(unit_conf), draws=2000, seed=0)
        c = boot.resampled_confusions(unit_conf, w)
        return boot.interval(c[:, 0, 0] / c[:, 0].sum(1))

    lo_s, hi_s = accuracy_interval(by_scene)
    lo_f, hi_f = accuracy_interval(by_frame)
    assert lo_s <= 0.5 <= hi_s and lo_f <= 0.5 <= hi_f
    assert hi_s - lo_s > 2.5 * (hi_f - lo_f)  # sqrt(10) ~ 3.2 in theory
    assert 0.5 < hi_s - lo_s < 0.75


def test_ratio_of_sums_and_interval_edge_cases():
    num, den = np.array([1.0, 3.0]), np.array([2.0, 2.0])
    w = np.array([[2.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    np.testing.assert_allclose(boot.ratio_of_sums(num, den, w), [0.5, 1.5, 1.0])
    assert boot.interval(np.full(10, 0.3)) == pytest.approx([0.3, 0.3])
    assert boot.interval(np.full(5, np.nan)) is None


def test_scene_units_use_scenes_and_fall_back_to_states_for_legacy_splits():
    units, n, name = boot.scene_units(np.array([9, 9, 4, 7]), np.array([0, 1, 2, 3]))
    assert (n, name) == (3, "scene") and units.tolist() == [2, 2, 0, 1]
    units, n, name = boot.scene_units(np.full(4, LEGACY_SCENE), np.array([5, 5, 6, 8]))
    assert (n, name) == (3, "state") and units.tolist() == [0, 0, 1, 2]


def test_collect_draws_scenes_from_the_split_block_and_chunking_does_not_change_frames(tmp_path):
    """Scene j of a split resets with its block's seed; chunks cutting scenes in the middle give the same frames."""
    a, b = tmp_path / "a", tmp_path / "b"
    collect(ENV, str(a), 15, "test", seed=0, width=16, height=16, chunk_frames=15, progress=False)
    collect(ENV, str(b), 15, "test", seed=0, width=16, height=16, chunk_frames=4, progress=False)
    da, meta = load_split(a, "test")
    db, _ = load_split(b, "test")
    for k in da:
        np.testing.assert_array_equal(da[k], db[k], err_msg=k)
    assert meta.scene_frames == 6
    block = catalog.seed_block("perception_test")
    assert np.unique(da["scene"]).tolist() == [block.start, block.start + 1, block.start + 2]  # ceil(15 / 6)
    for s in np.unique(da["state_id"]):  # a state is whole at every fog, inside one scene
        assert sorted(da["fog"][da["state_id"] == s].tolist()) == [0.0, 50.0, 100.0][: int((da["state_id"] == s).sum())]
        assert len(np.unique(da["scene"][da["state_id"] == s])) == 1
    assert scene_seed("val", 2, 5) == catalog.seed_block("perception_val").start + 200_005


def test_collect_rejects_scene_sizes_that_split_a_state_and_seeds_outside_the_block(tmp_path):
    with pytest.raises(ValueError, match="multiple of 3"):
        collect(ENV, str(tmp_path), 12, "test", seed=0, width=16, height=16, scene_frames=4, progress=False)
    with pytest.raises(ValueError, match="perception_val block"):
        collect(ENV, str(tmp_path), 12, "val", seed=10_000, width=16, height=16, progress=False)


@pytest.mark.slow
def test_evaluation_records_scenes_and_intervals_shaped_like_the_tables(tiny_study):
    _, _, results = tiny_study
    assert set(results["scenes"]) == {"train", "val", "test"}
    assert results["scenes"]["test"] == results["bootstrap"]["units"] and results["bootstrap"]["unit"] == "scene"
    assert results["scenes"]["val"] >= 2
    for c, row in results["miou"].items():
        assert set(results["miou_ci95"][c]) == set(row)
        for name, (lo, hi) in results["miou_ci95"][c].items():
            assert 0.0 <= lo <= hi <= 100.0, (c, name)
        assert set(results["class_iou_ci95"][c]) == set(results["class_iou"][c])
        assert set(results["sensitivity_ci95"][c]) == set(results["sensitivity"][c])
    iv = results["intervals"]
    assert {"average", "ood_average", "in_dist_average", "headline_ratio", "headline_gap"} <= set(iv)
    for c, (lo, hi) in iv["headline_gap"].items():
        assert lo <= hi, c
        assert hi <= 1e-9, c  # UNO++ minus the best model (UNO++ included) is never positive within a draw
