"""Uncertainty metrics, deviation ratio and calibration statistics (uno_gym.uncertainty)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from uno_gym.uncertainty import (
    DELTA_FLOOR,
    METRIC_DIRECTION,
    CalibrationStats,
    combine_min,
    deviation_ratio,
    entropy,
    image_mean,
    mean_entropy,
    mean_entropy_with_probs,
    mutual_information,
    predictive_entropy,
)

FAST = settings(max_examples=50, deadline=None)
finite = st.floats(min_value=-1e30, max_value=1e30, allow_nan=False, allow_infinity=False)


# ---------------------------------------------------------------- per-pixel metrics


def test_entropy_uniform_and_confident():
    uniform = torch.zeros(2, 4, 3, 5)
    assert torch.allclose(entropy(uniform), torch.full((2, 3, 5), math.log(4)))
    confident = torch.zeros(1, 4, 2, 2)
    confident[:, 0] = 1e4
    h = entropy(confident)
    assert torch.isfinite(h).all() and h.abs().max() < 1e-6


def test_entropy_matches_naive_formula():
    torch.manual_seed(0)
    z = torch.randn(3, 6, 4, 4) * 3
    p = torch.softmax(z, dim=1)
    assert torch.allclose(entropy(z), -(p * p.log()).sum(1), atol=1e-5)


def test_entropy_extreme_logits_are_finite():
    z = torch.tensor([1e4, -1e4, 0.0, -1e4]).reshape(1, 4, 1, 1)
    assert torch.isfinite(entropy(z)).all()
    with pytest.raises(ValueError, match="4 dimensions"):
        entropy(torch.zeros(4, 3))


def test_predictive_entropy_and_mi_hand_values():
    # two MC samples, each certain but of different classes: mean p = [.5, .5, 0]
    s = torch.full((2, 1, 3, 1, 1), -1e4)
    s[0, 0, 0] = 1e4
    s[1, 0, 1] = 1e4
    assert torch.allclose(predictive_entropy(s), torch.full((1, 1, 1), math.log(2)), atol=1e-5)
    assert torch.allclose(mutual_information(s), torch.full((1, 1, 1), math.log(2)), atol=1e-5)
    # identical samples: PE equals the deterministic entropy, MI vanishes
    torch.manual_seed(1)
    z = torch.randn(2, 5, 3, 3)
    same = z.expand(4, *z.shape)
    assert torch.allclose(predictive_entropy(same), entropy(z), atol=1e-5)
    assert mutual_information(same).abs().max() < 1e-5


def test_predictive_entropy_matches_naive_formula():
    torch.manual_seed(2)
    s = torch.randn(6, 2, 4, 3, 3) * 2
    p = torch.softmax(s, dim=2)
    pm = p.mean(0)
    pe = -(pm * pm.log()).sum(1)
    mi = pe + (p * p.log()).sum(2).mean(0)
    assert torch.allclose(predictive_entropy(s), pe, atol=1e-5)
    assert torch.allclose(mutual_information(s), mi, atol=1e-5)
    assert (mutual_information(s) >= 0).all()


def test_mean_entropy_matches_image_mean_of_entropy():
    torch.manual_seed(3)
    z = torch.randn(3, 5, 4, 6) * 4
    h, p = mean_entropy_with_probs(z)
    assert torch.allclose(h, image_mean(entropy(z)), atol=1e-6)
    assert torch.allclose(p, torch.softmax(z, 1)) and torch.equal(mean_entropy(z), h)


def test_image_mean():
    x = torch.arange(8.0).reshape(2, 2, 2)
    assert torch.equal(image_mean(x), torch.tensor([1.5, 5.5]))
    assert image_mean(torch.ones(3, 1, 4, 4)).shape == (3,)


# ---------------------------------------------------------------- deviation ratio


def test_deviation_ratio_rises_by_hand():
    # mu = .5, sigma = .1: delta = .5 / (.5 + max(0, e - .6))
    e = torch.tensor([0.2, 0.55, 0.6, 0.8, 1.1])
    expected = torch.tensor([1.0, 1.0, 1.0, 0.5 / 0.7, 0.5])
    assert torch.allclose(deviation_ratio(e, 0.5, 0.1, "rises"), expected)


def test_deviation_ratio_falls_by_hand():
    # mu_T = 2, sigma_T = .5: delta = (2 + min(0, t + .5 - 2)) / 2
    t = torch.tensor([3.0, 1.8, 1.5, 1.0, 0.2, -5.0])
    expected = torch.tensor([1.0, 1.0, 1.0, 0.75, 0.35, DELTA_FLOOR])
    assert torch.allclose(deviation_ratio(t, 2.0, 0.5, "falls"), expected)


def test_deviation_ratio_guards():
    # mu <= 0 is guarded with a tiny epsilon: any rise above it is maximally out of distribution (the floor) ...
    assert deviation_ratio(torch.tensor([5.0]), 0.0, 0.0, "rises").item() == pytest.approx(DELTA_FLOOR)
    assert deviation_ratio(torch.tensor([0.0]), 0.0, 0.0, "rises").item() == 1.0
    # ... and for a falling metric a value above the (guarded) mean is in distribution, one below it is not
    assert deviation_ratio(torch.tensor([5.0]), -1.0, 0.0, "falls").item() == 1.0
    assert deviation_ratio(torch.tensor([-5.0]), -1.0, 0.0, "falls").item() == pytest.approx(DELTA_FLOOR)
    assert deviation_ratio(torch.tensor([5.0]), 0.0, 0.0, "rises", floor=0.2).item() == pytest.approx(0.2)
    assert deviation_ratio(torch.tensor([float("nan")]), 1.0, 0.1, "rises").item() == pytest.approx(DELTA_FLOOR)
    assert deviation_ratio(1.0, 1.0, 0.0, "rises").shape == ()
    with pytest.raises(ValueError, match="direction"):
        deviation_ratio(1.0, 1.0, 0.1, "up")


@FAST
@given(mu=st.floats(1e-3, 1e3), sigma=st.floats(0, 1e3), a=finite, b=finite)
def test_deviation_ratio_rises_properties(mu, sigma, a, b):
    lo, hi = sorted((a, b))
    d = deviation_ratio(torch.tensor([lo, hi], dtype=torch.float64), mu, sigma, "rises")
    assert torch.isfinite(d).all() and (d > 0).all() and (d <= 1).all()
    assert d[1] <= d[0]  # non-increasing in the metric
    inside = deviation_ratio(torch.tensor(min(hi, mu + sigma), dtype=torch.float64), mu, sigma, "rises")
    assert inside.item() == 1.0


@FAST
@given(mu=st.floats(1e-3, 1e3), sigma=st.floats(0, 1e3), a=finite, b=finite)
def test_deviation_ratio_falls_properties(mu, sigma, a, b):
    lo, hi = sorted((a, b))
    d = deviation_ratio(torch.tensor([lo, hi], dtype=torch.float64), mu, sigma, "falls")
    assert torch.isfinite(d).all() and (d > 0).all() and (d <= 1).all()
    assert d[0] <= d[1]  # the lower the temperature, the smaller delta
    inside = deviation_ratio(torch.tensor(max(lo, mu - sigma), dtype=torch.float64), mu, sigma, "falls")
    assert inside.item() == 1.0


def test_deviation_ratio_keeps_float32():
    d = deviation_ratio(torch.tensor([1e38, -1e38], dtype=torch.float32), 1.0, 0.1, "rises")
    assert d.dtype == torch.float32 and torch.isfinite(d).all() and (d > 0).all()


def test_metric_directions():
    assert METRIC_DIRECTION["temperature"] == "falls"
    assert {METRIC_DIRECTION[m] for m in ("entropy", "predictive_entropy", "mutual_information")} == {"rises"}


def test_combine_min():
    r = {
        "temperature": torch.tensor([1.0, 0.3]),
        "entropy": torch.tensor([0.5, 0.9]),
        "mutual_information": torch.zeros(2),
    }
    assert torch.equal(combine_min(r, ["temperature", "entropy"]), torch.tensor([0.5, 0.3]))
    with pytest.raises(ValueError, match="predictive_entropy"):
        combine_min(r, ["predictive_entropy"])
    with pytest.raises(ValueError, match="at least one"):
        combine_min(r, [])


# ---------------------------------------------------------------- calibration statistics


def _batches(rng, sizes, offset=0.0):
    out = []
    for n in sizes:
        out.append(
            {
                "rgb": {"entropy": torch.from_numpy(offset + rng.normal(1.0, 0.2, n))},
                "depth": {"temperature": torch.from_numpy(offset + rng.normal(2.0, 0.5, n))},
            }
        )
    return out


def test_calibration_stats_fit_matches_numpy():
    rng = np.random.default_rng(0)
    batches = _batches(rng, [5, 1, 17, 3])
    stats = CalibrationStats.fit(batches, num_classes=6)
    all_e = torch.cat([b["rgb"]["entropy"] for b in batches]).numpy()
    mu, sigma = stats.get("rgb", "entropy")
    assert mu == pytest.approx(all_e.mean(), rel=1e-12) and sigma == pytest.approx(all_e.std(), rel=1e-9)
    assert stats.count["rgb"]["entropy"] == 26 and stats.experts == ["depth", "rgb"]


def test_calibration_stats_fit_is_numerically_sound():
    # a large offset with small spread: the naive E[x^2] - E[x]^2 would lose every digit
    rng = np.random.default_rng(1)
    batches = _batches(rng, [50] * 20, offset=1e8)
    stats = CalibrationStats.fit(batches, num_classes=3)
    all_e = torch.cat([b["rgb"]["entropy"] for b in batches]).numpy()
    assert stats.get("rgb", "entropy")[1] == pytest.approx(all_e.std(), rel=1e-6)


def test_calibration_stats_errors():
    with pytest.raises(ValueError, match="no values"):
        CalibrationStats.fit([], num_classes=3)
    with pytest.raises(ValueError, match="unknown metric"):
        CalibrationStats.fit([{"rgb": {"bogus": torch.ones(2)}}], num_classes=3)
    with pytest.raises(ValueError, match="finite"):
        CalibrationStats.fit([{"rgb": {"entropy": torch.tensor([float("nan")])}}], num_classes=3)
    stats = CalibrationStats.fit([{"rgb": {"entropy": torch.ones(2)}}], num_classes=3)
    with pytest.raises(ValueError, match="depth"):
        stats.get("depth", "entropy")
    with pytest.raises(ValueError, match="temperature"):
        stats.get("rgb", "temperature")


def test_calibration_stats_json_round_trip(tmp_path):
    stats = CalibrationStats.fit(_batches(np.random.default_rng(2), [4, 4]), num_classes=6)
    path = tmp_path / "stats.json"
    stats.save(path)
    loaded = CalibrationStats.load(path, experts=["rgb", "depth"], num_classes=6)
    assert loaded == stats
    assert '"entropy"' in path.read_text() and '"rgb"' in path.read_text()


def test_calibration_stats_load_refuses_mismatch(tmp_path):
    stats = CalibrationStats.fit(_batches(np.random.default_rng(3), [4]), num_classes=6)
    path = tmp_path / "stats.json"
    stats.save(path)
    with pytest.raises(ValueError, match="lidar"):
        CalibrationStats.load(path, experts=["rgb", "lidar"])
    with pytest.raises(ValueError, match="6 classes, expected 9"):
        CalibrationStats.load(path, num_classes=9)
    path.write_text('{"experts": {}}')
    with pytest.raises(ValueError, match="malformed"):
        CalibrationStats.load(path)


def test_delta_min_matches_per_metric_ratios():
    stats = CalibrationStats.fit(_batches(np.random.default_rng(4), [6]), num_classes=6)
    stats.mean["rgb"]["temperature"], stats.std["rgb"]["temperature"] = 2.0, 0.5
    stats.mean["depth"]["entropy"], stats.std["depth"]["entropy"] = 0.5, 0.1
    values = {
        "rgb": {"entropy": torch.tensor([0.9, 3.0, 1.0]), "temperature": torch.tensor([2.0, 1.9, 0.2])},
        "depth": {"entropy": torch.tensor([0.5, 1.1, 0.3]), "temperature": torch.tensor([1.0, 2.5, 0.1])},
    }
    metrics = ["entropy", "temperature"]
    got = stats.delta_min(values, metrics)
    for e, per in values.items():
        ratios = {m: stats.ratio(e, m, per[m]) for m in metrics}
        assert torch.allclose(got[e], combine_min(ratios, metrics)), e
    assert got["rgb"].dtype == torch.float32 and (got["rgb"] < 1).any()
    with pytest.raises(ValueError, match="mutual_information"):
        stats.delta_min(values, ["mutual_information"])


def test_calibration_stats_ratio():
    stats = CalibrationStats(num_classes=2, mean={"rgb": {"entropy": 0.5}}, std={"rgb": {"entropy": 0.1}})
    assert torch.allclose(stats.ratio("rgb", "entropy", torch.tensor([0.5, 1.1])), torch.tensor([1.0, 0.5]))
