"""UNOFusion: composition of experts, uncertainty, deviation ratios and fusion (uno_gym.uno)."""

from __future__ import annotations

import pytest
import torch

from uno_gym.fusion import noisy_or, soft_mult
from uno_gym.models import ModelConfig, build
from uno_gym.uncertainty import CalibrationStats
from uno_gym.uno import UNOFusion, fit_calibration, per_image_metrics

C = 5
TINY = ModelConfig(width=4, depth=2, tempnet_width=2, fusenet_width=4, ssma_width=4)
INPUTS = {"rgb": "rgb", "depth": "depth"}
ALL_METRICS = ("temperature", "entropy", "predictive_entropy", "mutual_information")


@pytest.fixture(scope="module")
def parts():
    torch.manual_seed(0)
    experts = {"rgb": build("rgb", TINY, C).eval(), "depth": build("depth", TINY, C).eval()}
    tempnets = {"rgb": build("tempnet_rgb", TINY).eval(), "depth": build("tempnet_depth", TINY).eval()}
    leak = build("ssma", TINY, C).eval()
    return experts, tempnets, leak


@pytest.fixture(scope="module")
def data():
    g = torch.Generator().manual_seed(1)
    return [(torch.rand(4, 3, 16, 16, generator=g), torch.rand(4, 1, 16, 16, generator=g)) for _ in range(3)]


@pytest.fixture(scope="module")
def stats(parts, data):
    experts, tempnets, _ = parts
    uno = UNOFusion(experts, INPUTS, tempnets, mc_samples=4)
    return fit_calibration(uno, data, metrics=ALL_METRICS)


def _crafted_stats(entropy_mean: float) -> CalibrationStats:
    m = {e: {"entropy": entropy_mean, "temperature": 1e-3} for e in INPUTS}
    s = {e: {"entropy": entropy_mean / 10, "temperature": 1e-4} for e in INPUTS}
    return CalibrationStats(num_classes=C, mean=m, std=s)


@torch.no_grad()
def test_output_is_a_distribution_and_deltas_in_range(parts, data, stats):
    experts, tempnets, leak = parts
    uno = UNOFusion(experts, INPUTS, tempnets, stats, leak=leak, metrics=ALL_METRICS, mc_samples=4)
    rgb, depth = data[0]
    probs, deltas = uno(rgb, depth)
    assert probs.shape == (4, C, 16, 16) and (probs >= 0).all()
    assert torch.allclose(probs.sum(1), torch.ones(()), atol=1e-5)
    assert set(deltas) == {"rgb", "depth", "leak"}
    for d in deltas.values():
        assert d.shape == (4,) and (d > 0).all() and (d <= 1).all()
    assert torch.allclose(deltas["leak"], torch.minimum(deltas["rgb"], deltas["depth"]))


@torch.no_grad()
def test_delta_near_one_on_calibration_data(parts, data, stats):
    # deterministic metrics: on the calibration images themselves no image is far beyond mu + sigma
    experts, tempnets, _ = parts
    uno = UNOFusion(experts, INPUTS, tempnets, stats, metrics=("temperature", "entropy"))
    for rgb, depth in data:
        _, deltas = uno(rgb, depth)
        for d in deltas.values():
            assert d.min() > 0.9


@torch.no_grad()
def test_delta_below_one_out_of_distribution(parts, data):
    experts, tempnets, _ = parts
    rgb, depth = data[0]
    # the calibration set was (pretend) near-certain: an untrained expert's ~log(5) entropy is far out
    uno = UNOFusion(experts, INPUTS, tempnets, _crafted_stats(0.05), metrics=("entropy",))
    probs, deltas = uno(rgb, depth)
    assert all((d < 0.1).all() for d in deltas.values())
    flat = torch.full_like(probs, 1.0 / C)
    assert (probs - flat).abs().max() < 0.05  # softened experts give a near-uniform fusion
    # a generous calibration keeps delta at 1
    _, deltas = UNOFusion(experts, INPUTS, tempnets, _crafted_stats(10.0), metrics=("entropy",))(rgb, depth)
    assert all(torch.equal(d, torch.ones(4)) for d in deltas.values())


@torch.no_grad()
def test_forward_is_the_papers_composition(parts, data):
    experts, tempnets, leak = parts
    rgb, depth = data[1]
    stats = _crafted_stats(1.0)  # some images beyond mu + sigma, some not
    uno = UNOFusion(experts, INPUTS, tempnets, stats, leak=leak, metrics=("entropy", "temperature"))
    probs, deltas = uno(rgb, depth)
    manual = {}
    for name, x in (("rgb", rgb), ("depth", depth)):
        z = experts[name](x)
        e = per_image_metrics(experts[name], tempnets[name], x, ("entropy", "temperature"))
        d = torch.minimum(stats.ratio(name, "entropy", e["entropy"]), stats.ratio(name, "temperature", e["temperature"]))
        assert torch.allclose(deltas[name], d, atol=1e-6)
        manual[name] = torch.softmax(z * d[:, None, None, None], 1)
    d_leak = torch.minimum(deltas["rgb"], deltas["depth"])
    p_leak = torch.softmax(leak(rgb, depth) * d_leak[:, None, None, None], 1)
    assert torch.allclose(probs, noisy_or(manual, leak=p_leak), atol=1e-6)


@torch.no_grad()
def test_without_stats_it_is_plain_fusion(parts, data):
    experts, _, leak = parts
    rgb, depth = data[1]
    p_rgb, p_depth = torch.softmax(experts["rgb"](rgb), 1), torch.softmax(experts["depth"](depth), 1)
    probs, deltas = UNOFusion(experts, INPUTS)(rgb, depth)
    assert torch.allclose(probs, noisy_or({"rgb": p_rgb, "depth": p_depth}), atol=1e-6)
    assert all(torch.equal(d, torch.ones(4)) for d in deltas.values())
    probs, _ = UNOFusion(experts, INPUTS, fusion="soft_mult", metrics=())(rgb, depth)
    assert torch.allclose(probs, soft_mult({"rgb": p_rgb, "depth": p_depth}), atol=1e-6)
    probs, deltas = UNOFusion(experts, INPUTS, leak=leak)(rgb, depth)
    p_leak = torch.softmax(leak(rgb, depth), 1)
    assert torch.allclose(probs, noisy_or({"rgb": p_rgb, "depth": p_depth}, leak=p_leak), atol=1e-6)


@torch.no_grad()
def test_fixed_temperatures(parts, data):
    experts, _, _ = parts
    rgb, depth = data[0]
    uno = UNOFusion(experts, INPUTS, temperatures={"rgb": 2.0, "depth": 0.5}, fusion="soft_mult")
    probs, _ = uno(rgb, depth)
    ref = soft_mult(
        {
            "rgb": torch.softmax(experts["rgb"](rgb) / 2.0, 1),
            "depth": torch.softmax(experts["depth"](depth) / 0.5, 1),
        }
    )
    assert torch.allclose(probs, ref, atol=1e-6)
    with pytest.raises(ValueError, match="positive"):
        UNOFusion(experts, INPUTS, temperatures={"rgb": 0.0})
    with pytest.raises(ValueError, match="lidar"):
        UNOFusion(experts, INPUTS, temperatures={"lidar": 1.0})


@torch.no_grad()
def test_drop_an_expert(parts, data, stats):
    experts, tempnets, leak = parts
    rgb, depth = data[0]
    uno = UNOFusion(experts, INPUTS, tempnets, stats, leak=leak)
    probs, deltas = uno(rgb, depth, drop=["depth"])
    assert set(deltas) == {"rgb", "leak"} and torch.equal(deltas["leak"], deltas["rgb"])
    assert torch.allclose(probs.sum(1), torch.ones(()), atol=1e-5)
    probs, deltas = uno(rgb, None, drop=["depth", "leak"])
    assert set(deltas) == {"rgb"}
    ref = torch.softmax(experts["rgb"](rgb) * deltas["rgb"][:, None, None, None], 1)
    assert torch.allclose(probs, ref, atol=1e-6)
    with pytest.raises(ValueError, match="lidar"):
        uno(rgb, depth, drop=["lidar"])
    with pytest.raises(ValueError, match="every expert was dropped"):
        uno(rgb, depth, drop=["rgb", "depth", "leak"])
    with pytest.raises(ValueError, match="depth"):
        uno(rgb, None, drop=["leak"])


@torch.no_grad()
def test_per_image_metrics_and_lazy_mc(parts, data):
    experts, tempnets, _ = parts
    rgb, _ = data[0]
    calls = []
    expert = experts["rgb"]
    original = expert.mc_samples

    def spy(x, T):
        calls.append(T)
        return original(x, T)

    expert.mc_samples = spy
    try:
        out = per_image_metrics(expert, tempnets["rgb"], rgb, ("temperature", "entropy"))
        assert set(out) == {"temperature", "entropy"} and not calls
        out = per_image_metrics(expert, None, rgb, ("predictive_entropy", "mutual_information"), mc_samples=3)
        assert calls == [3] and all(v.shape == (4,) for v in out.values())
    finally:
        del expert.mc_samples
    assert (out["mutual_information"] >= 0).all()
    with pytest.raises(ValueError, match="TempNet"):
        per_image_metrics(expert, None, rgb, ("temperature",))
    with pytest.raises(ValueError, match="unknown uncertainty metric"):
        per_image_metrics(expert, None, rgb, ("variance",))


def test_constructor_validation(parts, stats):
    experts, tempnets, _ = parts
    with pytest.raises(ValueError, match="TempNet"):
        UNOFusion(experts, INPUTS, {"rgb": tempnets["rgb"]}, stats)
    with pytest.raises(ValueError, match="'lidar'"):
        UNOFusion({**experts, "lidar": experts["rgb"]}, {**INPUTS, "lidar": "rgb"}, tempnets, stats)
    with pytest.raises(ValueError, match="input"):
        UNOFusion(experts, {"rgb": "rgb", "depth": "thermal"})
    with pytest.raises(ValueError, match="fusion rule"):
        UNOFusion(experts, INPUTS, fusion="max")
    with pytest.raises(ValueError, match="at least one expert"):
        UNOFusion({}, {})
    with pytest.raises(ValueError, match="reserved"):
        UNOFusion({"leak": experts["rgb"]}, {"leak": "rgb"})


@torch.no_grad()
def test_class_count_mismatch(parts, data, stats):
    experts, tempnets, _ = parts
    rgb, depth = data[0]
    wrong = CalibrationStats(num_classes=C + 1, mean=stats.mean, std=stats.std)
    with pytest.raises(ValueError, match="classes"):
        UNOFusion(experts, INPUTS, tempnets, wrong)(rgb, depth)
    other = {"rgb": experts["rgb"], "depth": build("depth", TINY, C + 1).eval()}
    with pytest.raises(ValueError, match="'depth' logits"):
        UNOFusion(other, INPUTS)(rgb, depth)


def test_stats_json_round_trip_through_uno(tmp_path, parts, data, stats):
    experts, tempnets, _ = parts
    path = tmp_path / "calibration.json"
    stats.save(path)
    loaded = CalibrationStats.load(path, experts=list(experts), num_classes=C)
    assert loaded == stats
    rgb, depth = data[2]
    with torch.no_grad():
        a, _ = UNOFusion(experts, INPUTS, tempnets, stats)(rgb, depth)
        b, _ = UNOFusion(experts, INPUTS, tempnets, loaded)(rgb, depth)
    assert torch.allclose(a, b)
    with pytest.raises(ValueError, match="lidar"):
        CalibrationStats.load(path, experts=["rgb", "lidar"])
    with pytest.raises(ValueError, match="classes"):
        CalibrationStats.load(path, num_classes=C + 2)
