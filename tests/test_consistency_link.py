"""The -gdc front-end: the experts' disagreement (cross-modal consistency) sharpens the relative link; its
statistics, its k, and the deviation-ratio profile that motivated it."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from uno_gym.uncertainty import (
    CONSISTENCY_KEY,
    CONSISTENCY_METRIC,
    CalibrationStats,
    DeltaCalibrator,
    expert_disagreement,
)
from uno_gym.uno import UNOFusion, uno_fuse


def _onehot_logits(classes: torch.Tensor, c: int = 4) -> torch.Tensor:
    """Confident logits ``(B, C, H, W)`` whose top class is ``classes`` ``(B, H, W)``."""
    return torch.nn.functional.one_hot(classes, c).permute(0, 3, 1, 2).float() * 6.0


def _stats(mean: float = 0.1, std: float = 0.05) -> CalibrationStats:
    return CalibrationStats(num_classes=4, mean={CONSISTENCY_KEY: {CONSISTENCY_METRIC: mean}},
                            std={CONSISTENCY_KEY: {CONSISTENCY_METRIC: std}})


def _consistency(mean: float = 0.1, std: float = 0.05) -> DeltaCalibrator:
    return DeltaCalibrator(_stats(mean, std), (CONSISTENCY_KEY,), (CONSISTENCY_METRIC,))


def _scene():
    """A 4x4 map and a copy wrong on its top half."""
    g = torch.Generator().manual_seed(0)
    truth = torch.randint(0, 4, (1, 4, 4), generator=g)
    wrong = truth.clone()
    wrong[0, :2] = (truth[0, :2] + 1) % 4
    return truth, wrong


def test_expert_disagreement_counts_contradicted_pixels():
    truth, wrong = _scene()
    logits = torch.stack([_onehot_logits(wrong), _onehot_logits(truth)])  # (E=2, B=1, C, H, W)
    torch.testing.assert_close(expert_disagreement(logits), torch.tensor([0.5]))
    three = torch.stack([_onehot_logits(wrong), _onehot_logits(truth), _onehot_logits(truth)])
    torch.testing.assert_close(expert_disagreement(three), torch.tensor([(0.5 + 0.5 + 0.0) / 3]))  # mean over pairs
    torch.testing.assert_close(expert_disagreement(logits[:1]), torch.zeros(1))  # one expert: nobody to contradict
    with pytest.raises(ValueError, match="5 dimensions"):
        expert_disagreement(logits[0])


def test_conflict_sharpens_the_choice_of_the_more_trusted_expert(fixed_delta):
    truth, wrong = _scene()
    z = torch.stack([_onehot_logits(wrong), _onehot_logits(truth)])
    leak = _onehot_logits(wrong)  # the leak, fed the failing camera, sides with it
    delta = fixed_delta([[0.8], [1.0]])  # fog-like: the camera expert's own uncertainty hardly rises
    plain, _ = uno_fuse(z, {}, delta, leak, link_power=2.0, link="relative")
    checked, d = uno_fuse(z, {}, delta, leak, link_power=2.0, link="consistency", link_calibrator=_consistency())
    torch.testing.assert_close(d, torch.tensor([[0.8], [1.0], [0.8]]))  # δ itself stays the paper's
    # disagreement 0.5 against a clean 0.1 ± 0.05: c = 0.1 / 0.45, power 2 / c = 9, link 0.8^9 = 0.13 (not 0.64)
    assert float((checked.argmax(1) == truth).float().mean()) == 1.0
    wrong_mass = lambda p: float(p.gather(1, wrong[:, None])[:, :, :2].mean())  # noqa: E731
    assert wrong_mass(checked) < 0.5 * wrong_mass(plain)
    # equal δ: nothing tells which sensor fails, so nothing is chosen whatever the conflict
    same = fixed_delta([[0.9], [0.9]])
    sharp, _ = uno_fuse(z, {}, same, leak, link_power=2.0, link="consistency", link_calibrator=_consistency())
    torch.testing.assert_close(sharp, uno_fuse(z, {}, same, leak)[0])


def test_consistency_within_the_clean_band_changes_nothing(fixed_delta):
    g = torch.Generator().manual_seed(1)
    z, leak = torch.randn(2, 3, 4, 5, 5, generator=g), torch.randn(3, 4, 5, 5, generator=g)
    delta = fixed_delta([[0.6, 1.0, 0.9], [1.0, 0.7, 0.9]])
    plain, _ = uno_fuse(z, {}, delta, leak, link_power=6.0, link="relative")
    wide = _consistency(mean=0.5, std=1.0)  # every disagreement lies inside mean + std: c = 1
    same, _ = uno_fuse(z, {}, delta, leak, link_power=6.0, link="consistency", link_calibrator=wide)
    torch.testing.assert_close(same, plain)
    # and without a link (k = 0: the paper's rule) consistency is never read
    paper, _ = uno_fuse(z, {}, delta, leak)
    torch.testing.assert_close(uno_fuse(z, {}, delta, leak, link="consistency", link_calibrator=_consistency())[0], paper)


def test_unofusion_checks_what_consistency_needs():
    experts = {"rgb": torch.nn.Conv2d(3, 4, 1), "depth": torch.nn.Conv2d(1, 4, 1)}
    inputs = {"rgb": "rgb", "depth": "depth"}
    with pytest.raises(ValueError, match="'absolute' reads no statistics"):
        UNOFusion(experts, inputs, metrics=(), link_statistics=_stats(), link_power=2.0)
    with pytest.raises(ValueError, match="only by a link"):
        UNOFusion(experts, inputs, metrics=(), link_statistics=_stats(), link="consistency")
    with pytest.raises(ValueError, match="two experts"):
        UNOFusion({"rgb": experts["rgb"]}, inputs, metrics=(), link_statistics=_stats(), link_power=2.0,
                  link="consistency")
    with pytest.raises(ValueError, match="reads consistency in calibration_loop.json .*calibrate consistency"):
        UNOFusion(experts, inputs, metrics=(), link_power=2.0, link="consistency")
    empty = CalibrationStats(num_classes=4, mean={"rgb": {"entropy": 0.1}}, std={"rgb": {"entropy": 0.1}})
    with pytest.raises(ValueError, match="no expert 'experts'"):
        UNOFusion(experts, inputs, metrics=(), link_statistics=empty, link_power=2.0, link="consistency")
    with pytest.raises(ValueError, match="unknown link type 'sideways'"):
        UNOFusion(experts, inputs, metrics=(), link_power=2.0, link="sideways")
    with pytest.raises(ValueError, match="unknown uncertainty metric"):  # not an expert's own uncertainty
        UNOFusion(experts, inputs, metrics=(CONSISTENCY_METRIC,))


@pytest.mark.slow
def test_gdc_front_end_loads_with_its_statistics_and_k(tiny_study, tmp_path):
    import shutil

    from uno_gym.perception import load_front_end, loop_calibration

    root, _, results = tiny_study
    assert "uno++-gdc" in json.dumps(results)  # in the perception tables
    weights = tmp_path / "w"
    shutil.copytree(root / "weights", weights)
    fe = load_front_end("uno++-gdc", env="Navigate", weights=weights)
    assert fe.module.link_power == 2.0 and fe.module.link_statistics is not None and fe.module.link == "consistency"
    assert load_front_end("uno++-gd", env="Navigate", weights=weights).module.link_statistics is None
    assert load_front_end("uno++-gdc", env="Navigate", weights=weights, link_power=0.0).module.link_statistics is None
    rgb = np.zeros((1, 32, 32, 3), np.uint8)
    probs, deltas = fe.predict(rgb, np.ones((1, 32, 32, 1), np.float32))
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-5)
    loop_calibration.update(weights, {}, drop=["consistency"])
    with pytest.raises(ValueError, match="calibrate consistency|calibrate-consistency"):
        load_front_end("uno++-gdc", env="Navigate", weights=weights)


def test_consistency_statistics_and_choice_are_written_beside_the_loop_calibration(tmp_path):
    from uno_gym.agents.calibrate.choose_link import check_front_end, write_choice
    from uno_gym.agents.calibrate.consistency import fit_consistency, write_consistency

    (tmp_path / "calibration_loop.json").write_text(json.dumps({"link_power": 0.0, "relative_link_power": 2.0}))
    (tmp_path / "manifest.json").write_text(json.dumps({"sha256": {}}))
    stats = fit_consistency(np.array([0.1, 0.3]), num_classes=4)
    assert stats.get(CONSISTENCY_KEY, CONSISTENCY_METRIC) == pytest.approx((0.2, 0.1))
    write_consistency(tmp_path, stats, {"command": "uno-gym calibrate consistency X"})
    write_choice(tmp_path, 6.0, {"command": "uno-gym calibrate link X --front-end uno++-gdc"}, "uno++-gdc")
    data = json.loads((tmp_path / "calibration_loop.json").read_text())
    assert data["consistency_link_power"] == 6.0 and data["relative_link_power"] == 2.0  # -gd's k untouched
    assert CalibrationStats.from_dict(data["consistency"]).get(CONSISTENCY_KEY, CONSISTENCY_METRIC) == pytest.approx(
        (0.2, 0.1))
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["consistency"].startswith("uno-gym calibrate consistency")
    assert manifest["consistency_link"].endswith("--front-end uno++-gdc") and "calibration_loop.json" in manifest["sha256"]
    with pytest.raises(ValueError, match="uno\\+\\+-gdc"):
        check_front_end("uno++")


def test_delta_profile_pure_parts(tmp_path):
    from uno_gym.agents.inspect import delta_profile as dp

    deltas = np.array([[0.5, 1.0], [1.0, 0.25]])
    np.testing.assert_allclose(dp.relative_link(deltas, 2.0), [[0.25, 1.0], [1.0, 0.0625]])
    m = np.zeros((2, 8, 8))
    m[0, :2, :2] = 4.0  # one hot corner region on frame 0
    np.testing.assert_allclose(dp.region_peak(m, 4), [4.0, 0.0])
    with pytest.raises(ValueError, match="regions"):
        dp.region_peak(np.zeros((1, 6, 6)), 4)
    assert [dp.condition_role(c) for c in ("fog_50", "fog_100", "blackout", "contrast", "signal_loss", "pixelate")] == [
        "training", "study", "study", "validation", "validation", "other"]
    assert "fog_rolling_in" in dp.default_conditions()
    frames = {"rgb": np.ones(3), "depth": np.ones(3), "rgb_peak": np.array([0.1, 0.2, 0.3]),
              "depth_peak": np.array([0.1, 0.1, 0.1])}
    foggy = {**frames, "rgb": np.array([0.7, 0.8, 0.9]), "rgb_peak": np.array([2.0, 2.0, 2.0])}
    rows = dp.summarise({"fog_0": frames, "fog_100": foggy}, k=2.0)
    fog = next(r for r in rows if r["condition"] == "fog_100")
    assert fog["role"] == "study" and fog["degrades"] == "rgb"
    assert fog["delta"]["rgb"] == pytest.approx(0.8) and fog["link"]["rgb"] == pytest.approx(np.mean([0.49, 0.64, 0.81]))
    assert fog["peak_delta"]["rgb"] < 0.2 and fog["peak_delta"]["depth"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="training condition"):
        dp.summarise({"fog_100": foggy}, k=2.0)
    report = {"env_id": "uno_gym/Drive-v0", "seeds": [1000, 1002], "stride": 5, "k": 2.0, "k_gdc": None, "frames": 6,
              "command": "uno-gym inspect delta-profile uno_gym/Drive-v0", "rows": rows}
    text = dp.render(report)
    assert "| study | fog_100 | rgb | 0.80 | 1.00 | 0.65 | 1.00 |" in text and "gdc link" not in text
    dp.plot(report, tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 1000
    # with the consistency ratio: under conflict the camera expert's -gdc link falls far below its -gd link
    rows = dp.summarise({"fog_0": {**frames, "consistency": np.ones(3)},
                         "fog_100": {**foggy, "consistency": np.full(3, 0.2)}}, k=2.0, k_gdc=2.0)
    fog = next(r for r in rows if r["condition"] == "fog_100")
    assert fog["consistency"] == pytest.approx(0.2)
    assert fog["gdc_link"]["rgb"] == pytest.approx(np.mean([v ** 10 for v in (0.7, 0.8, 0.9)]))
    assert fog["gdc_link"]["depth"] == pytest.approx(1.0)
    text = dp.render({**report, "k_gdc": 2.0, "rows": rows})
    assert "gdc link rgb" in text and "| study | fog_100 | rgb | 0.80 |" in text
    dp.plot({**report, "k_gdc": 2.0, "rows": rows}, tmp_path / "q.png")
